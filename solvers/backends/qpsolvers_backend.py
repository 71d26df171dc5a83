"""Any solver that qpsolvers offers, by name (``quadprog``, ``clarabel``, ``piqp``, ...)."""

from __future__ import annotations

from typing import Any

import numpy as np
import osqp
import qpsolvers

from ..problem import Problem
from .backend import Backend

#: Solvers that take no primal warm start through qpsolvers (it would only warn).
_NO_WARM_START = frozenset({"daqp", "quadprog", "clarabel", "piqp", "ecos", "scs", "cvxopt"})

#: Settings that bring a solver's accuracy to that of the direct backends (overridable).
DEFAULT_OPTIONS: dict[str, dict[str, Any]] = {
    "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": False},
    "proxqp": {"eps_abs": 1e-12, "eps_rel": 0.0},
    "clarabel": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10},
    "piqp": {"eps_abs": 1e-10, "eps_rel": 1e-10},
}


class QpsolversBackend(Backend):
    """Solve through ``qpsolvers.solve_problem`` with one named solver.

    Convenient and general, at the price of qpsolvers' per-call conversion
    (a few to a few hundred microseconds depending on the solver). Infinite
    bounds are passed as they are (every solver qpsolvers 4.13 drives accepts
    them; piqp rejects large finite stand-ins); the previous answer of the same
    shape is passed as ``initvals`` to solvers that use it.

    Args:
        solver: A name from ``qpsolvers.available_solvers``.
        **options: Passed to the solver through qpsolvers.
    """

    def __init__(self, solver: str, **options: Any) -> None:
        super().__init__(**{**DEFAULT_OPTIONS.get(solver, {}), **options})
        self.solver = solver
        self.name = f"qpsolvers:{solver}"
        self.tolerance = 1e-6
        self._previous: dict[tuple[int, int, bool], np.ndarray] = {}

    def reset(self) -> None:
        """Forget the warm starts."""
        self._previous.clear()

    def _solve(self, problem: Problem) -> tuple[np.ndarray | None, bool, str, int | None]:
        key = (problem.n, problem.n_inequalities, problem.has_bounds)
        if problem.has_bounds and np.any(problem.lower > problem.upper):  # type: ignore[operator]
            # OSQP, for one, raises its own exception on an empty box; a compare is
            # nothing next to qpsolvers' conversion of the problem.
            return None, False, "infeasible (lower > upper)", 0
        qp = qpsolvers.Problem(
            problem.H, problem.c, problem.G, problem.h, None, None, problem.lower, problem.upper
        )
        initvals = None if self.solver in _NO_WARM_START else self._previous.get(key)
        try:
            solution = qpsolvers.solve_problem(
                qp, solver=self.solver, initvals=initvals, **self.options
            )
        except (qpsolvers.ProblemError, qpsolvers.SolverError, osqp.OSQPException) as exc:
            # E.g. quadprog refusing an H that overflowed to a non-positive-definite
            # matrix (costs of 1e150), or OSQP's own exception (qpsolvers does not
            # wrap it) on such an H or a NaN: no solution, like any other failure.
            self._previous.pop(key, None)
            return None, False, f"{type(exc).__name__}: {exc}", None
        x = solution.x
        found = bool(solution.found) and x is not None
        if found and x is not None:
            self._previous[key] = x
        else:
            self._previous.pop(key, None)
        return x, found, "solved" if found else "not found", _iterations(solution.extras)


def _iterations(extras: dict[str, Any]) -> int | None:
    """Read an iteration count from a solver's extras, where it reports one."""
    for key in ("iterations", "iter", "num_iter"):
        value = extras.get(key)
        if isinstance(value, (int, np.integer)):
            return int(value)
    info = extras.get("info")
    for attribute in ("iter", "iterations"):
        value = getattr(info, attribute, None)
        if isinstance(value, (int, np.integer)):
            return int(value)
    return None
