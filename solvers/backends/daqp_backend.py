"""DAQP called directly: a dual active-set solver, exact on small dense problems."""

from __future__ import annotations

from typing import Any

import daqp
import numpy as np

from ..problem import Problem
from .backend import Backend

#: DAQP exit flags and their meaning (its documentation).
EXIT_FLAGS = {
    1: "solved",
    2: "soft_optimal",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration_limit",
    -5: "nonconvex",
    -6: "initial_infeasible",
}


class DaqpBackend(Backend):
    """DAQP (Arnstrom, Bemporad, Axehill 2022) with bounds as simple bounds.

    One ``daqp.Model`` workspace per problem shape ``(n, rows, bounds)`` and pattern
    of infinite bounds (see :func:`_infinite`): the
    first problem of a shape calls ``setup``, later ones ``update`` and solve
    from the previous working set (DAQP keeps it in the workspace), so a
    control loop of similar steps usually solves in one or two iterations.
    DAQP needs ``H`` positive definite (``DiffIK`` keeps ``lambda >= 1e-12``;
    ``eps_prox`` adds proximal regularisation for a semidefinite one).
    Infinite bounds are passed as they are (DAQP treats them as absent).

    Args:
        primal_tol: Primal feasibility tolerance (default 1e-9).
        eps_prox: DAQP's proximal weight (default 0: H must be positive definite).
        iter_limit: Iteration cap.
        dual_tol: Dual feasibility tolerance.
    """

    name = "daqp"
    checks_finite = False

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.settings: dict[str, Any] = {
            "primal_tol": float(options.get("primal_tol", 1e-9)),
            "eps_prox": float(options.get("eps_prox", 0.0)),
        }
        for key in ("iter_limit", "dual_tol"):
            if key in options:
                self.settings[key] = options[key]
        self.tolerance = self.settings["primal_tol"]
        self._models: dict[tuple[int, bytes] | tuple[int, int, bool, bytes], Any] = {}

    def reset(self) -> None:
        """Drop every workspace."""
        self._models.clear()

    def solve_box(
        self, H: np.ndarray, c: np.ndarray, lower: np.ndarray, upper: np.ndarray
    ) -> tuple[np.ndarray | None, str, int | None]:
        """Update the bounds-only workspace of this size and solve (:meth:`Backend.solve_box`).

        A failure goes through :meth:`Backend._recover`, as in the base class.
        """
        key = (c.shape[0], _infinite(lower, upper))
        model = self._models.get(key)
        if model is None:
            return super().solve_box(H, c, lower, upper)  # sets the workspace up
        iterations: int | None
        flag = model.update(H, c, None, upper, lower)
        if flag < 0:
            del self._models[key]
            status, iterations, x = f"setup: {EXIT_FLAGS.get(int(flag), str(flag))}", 0, None
        else:
            x, _, exitflag, info = model.solve()
            if exitflag == 1:
                return x, "solved", info["iterations"]
            if exitflag > 0:
                return x, EXIT_FLAGS[exitflag], info["iterations"]
            del self._models[key]  # start the next problem of this size afresh
            status, iterations = EXIT_FLAGS.get(int(exitflag), str(exitflag)), info["iterations"]
        problem = Problem(H, c, lower=lower, upper=upper)
        x, status, iterations, _ = self._recover(problem, x, False, status, iterations)
        return x, status, iterations

    def _solve(self, problem: Problem) -> tuple[np.ndarray | None, bool, str, int | None]:
        G = problem.G
        lower, upper = problem.lower, problem.upper
        if G is None and lower is not None and upper is not None:  # the step's usual shape
            key: tuple[int, bytes] | tuple[int, int, bool, bytes] = (
                problem.c.shape[0],
                _infinite(lower, upper),
            )
            model = self._models.get(key)
            if model is not None:
                flag = model.update(problem.H, problem.c, None, upper, lower)
                return self._finish(model, key, flag)
        n = problem.n
        rows = 0 if G is None else G.shape[0]
        bounds = lower is not None and upper is not None
        h = problem.h if rows and problem.h is not None else np.zeros(0)
        if lower is not None and upper is not None:
            if rows:
                upper = np.concatenate([upper, h])
                lower = np.concatenate([lower, np.full(rows, -np.inf)])
        else:
            upper = h
            lower = np.full(rows, -np.inf)
        infinite = _infinite(lower, upper)
        key = (n, infinite) if rows == 0 and bounds else (n, rows, bounds, infinite)
        model = self._models.get(key)
        if model is None:
            model = daqp.Model()
            model.settings = self.settings
            A = G if rows else np.zeros((0, n))
            sense = np.zeros(upper.shape[0], dtype=np.intc)  # C int, as DAQP reads it
            flag, _ = model.setup(problem.H, problem.c, A, upper, lower, sense)
            self._models[key] = model
        elif rows:
            flag = model.update(H=problem.H, f=problem.c, A=G, bupper=upper, blower=lower)
        else:
            flag = model.update(H=problem.H, f=problem.c, bupper=upper, blower=lower)
        return self._finish(model, key, flag)

    def _finish(
        self, model: Any, key: tuple[int, bytes] | tuple[int, int, bool, bytes], flag: int
    ) -> tuple[np.ndarray | None, bool, str, int | None]:
        if flag < 0:  # setup or update refused the data (e.g. H not positive definite)
            del self._models[key]
            return None, False, f"setup: {EXIT_FLAGS.get(int(flag), str(flag))}", 0
        x, _, exitflag, info = model.solve()
        if exitflag > 0:
            return x, True, "solved" if exitflag == 1 else EXIT_FLAGS[exitflag], info["iterations"]
        del self._models[key]  # start the next problem of this shape afresh
        return x, False, EXIT_FLAGS.get(int(exitflag), str(exitflag)), info["iterations"]


def _infinite(lower: np.ndarray, upper: np.ndarray) -> bytes:
    """Which bounds are infinite, as a workspace key.

    DAQP decides at set-up which bounds exist: a workspace updated with a bound
    infinite where its set-up's was finite, or the reverse, answered NaN or a
    wrong point with exit flag 1 ("solved"). Each pattern therefore gets its own
    workspace; ``tests/test_backends.py`` holds the case.
    """
    return np.isinf(lower).tobytes() + np.isinf(upper).tobytes()
