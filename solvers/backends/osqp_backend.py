"""OSQP called directly: one workspace per problem shape, updated in place, warm-started."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import osqp
import scipy.sparse as sp

from ..problem import Problem
from .backend import Backend


@dataclass
class _Workspace:
    """One OSQP solver and the fixed sparsity pattern its matrices are read through."""

    solver: Any
    P_rows: np.ndarray
    P_cols: np.ndarray
    A_rows: np.ndarray
    A_cols: np.ndarray
    lower: np.ndarray
    upper: np.ndarray


def _upper_triangle_pattern(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices of a dense upper triangle, in CSC order."""
    cols = np.repeat(np.arange(n), np.arange(1, n + 1))
    rows = np.concatenate([np.arange(j + 1) for j in range(n)]) if n else np.zeros(0, int)
    return rows, cols


def _stacked_pattern(n: int, m: int, bounds: bool) -> tuple[np.ndarray, np.ndarray]:
    """Indices of ``[I; G]`` (identity only where ``bounds``, ``G`` dense), in CSC order."""
    rows: list[int] = []
    cols: list[int] = []
    offset = n if bounds else 0
    for j in range(n):
        if bounds:
            rows.append(j)
            cols.append(j)
        rows.extend(range(offset, offset + m))
        cols.extend([j] * m)
    return np.array(rows, dtype=int), np.array(cols, dtype=int)


class OsqpBackend(Backend):
    """OSQP (Stellato et al. 2020) with a fixed dense pattern per problem shape.

    Constraints go to OSQP as ``l <= [I; G] x <= u``. The first problem of a
    shape sets the solver up; later ones update ``P``, ``q``, ``A``, ``l``, ``u``
    in place and OSQP warm-starts from its previous iterate. Polishing is off
    by default: OSQP 1.1 prints to stdout whenever it has nothing to polish,
    and tight tolerances reach ~1e-10 on these small problems in 25-150
    iterations anyway.

    Args:
        eps_abs: Absolute tolerance (default 1e-9).
        eps_rel: Relative tolerance (default 1e-9).
        max_iter: Iteration cap (default 10000).
        polishing: Solution polishing (default False).
    """

    name = "osqp"

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.settings = {
            "eps_abs": float(options.get("eps_abs", 1e-9)),
            "eps_rel": float(options.get("eps_rel", 1e-9)),
            "max_iter": int(options.get("max_iter", 10000)),
            "polishing": bool(options.get("polishing", False)),
            "verbose": False,
        }
        self.tolerance = max(self.settings["eps_abs"], 1e-9)
        self._workspaces: dict[tuple[int, int, bool], _Workspace] = {}

    def reset(self) -> None:
        """Drop every workspace."""
        self._workspaces.clear()

    def _constraint_matrix(self, problem: Problem) -> np.ndarray:
        n = problem.n
        blocks = []
        if problem.has_bounds:
            blocks.append(np.eye(n))
        if problem.G is not None and problem.G.shape[0]:
            blocks.append(problem.G)
        return np.vstack(blocks) if blocks else np.zeros((0, n))

    def _fill_bounds(self, problem: Problem, workspace: _Workspace) -> None:
        n = problem.n
        offset = 0
        if problem.has_bounds:
            workspace.lower[:n] = problem.lower
            workspace.upper[:n] = problem.upper
            offset = n
        if problem.h is not None:
            workspace.upper[offset:] = problem.h

    def _new(self, problem: Problem) -> _Workspace:
        n, m, bounds = problem.n, problem.n_inequalities, problem.has_bounds
        P_rows, P_cols = _upper_triangle_pattern(n)
        A_rows, A_cols = _stacked_pattern(n, m, bounds)
        total = m + (n if bounds else 0)
        A = self._constraint_matrix(problem)
        P = sp.csc_matrix((problem.H[P_rows, P_cols], (P_rows, P_cols)), shape=(n, n))
        Asp = sp.csc_matrix((A[A_rows, A_cols], (A_rows, A_cols)), shape=(total, n))
        workspace = _Workspace(
            solver=osqp.OSQP(),
            P_rows=P_rows,
            P_cols=P_cols,
            A_rows=A_rows,
            A_cols=A_cols,
            lower=np.full(total, -np.inf),
            upper=np.full(total, np.inf),
        )
        self._fill_bounds(problem, workspace)
        workspace.solver.setup(P, problem.c, Asp, workspace.lower, workspace.upper, **self.settings)
        return workspace

    def _solve(self, problem: Problem) -> tuple[np.ndarray | None, bool, str, int | None]:
        key = (problem.n, problem.n_inequalities, problem.has_bounds)
        if problem.has_bounds and np.any(problem.lower > problem.upper):  # type: ignore[operator]
            return None, False, "primal infeasible (lower > upper)", 0
        workspace = self._workspaces.get(key)
        if workspace is None:
            try:
                workspace = self._new(problem)
            except (osqp.OSQPException, ValueError) as exc:
                return None, False, f"setup failed: {exc}", 0
            self._workspaces[key] = workspace
        else:
            self._fill_bounds(problem, workspace)
            update: dict[str, Any] = {
                "Px": problem.H[workspace.P_rows, workspace.P_cols],
                "q": problem.c,
                "l": workspace.lower,
                "u": workspace.upper,
            }
            if problem.n_inequalities:
                A = self._constraint_matrix(problem)
                update["Ax"] = A[workspace.A_rows, workspace.A_cols]
            workspace.solver.update(**update)
        result = workspace.solver.solve(raise_error=False)  # failures are statuses, not raises
        status = str(result.info.status)
        found = result.info.status_val == osqp.SolverStatus.OSQP_SOLVED
        if not found:
            del self._workspaces[key]
        x = None if result.x is None else np.array(result.x, dtype=float)
        return x, found, status, int(result.info.iter)
