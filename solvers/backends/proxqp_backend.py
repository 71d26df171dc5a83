"""ProxQP (proxsuite, dense) called directly: one workspace per problem shape, warm-started."""

from __future__ import annotations

from typing import Any

import numpy as np
import proxsuite

from ..problem import Problem
from .backend import Backend

_Key = tuple[int, int, bool]


class ProxqpBackend(Backend):
    """proxsuite's dense ProxQP with box constraints passed as box constraints.

    The first problem of a shape ``(n, m, bounds)`` calls ``init`` and solves
    cold; every later one calls ``update`` and solves warm-started from the
    previous result (``WARM_START_WITH_PREVIOUS_RESULT``), the preconditioner
    kept. A failed solve drops the workspace, so the next one starts afresh.

    Args:
        eps_abs: Absolute stopping tolerance (default 1e-12: ProxQP stops on scaled
            residuals, and on these small problems its answer was seen up to
            ``1e4 eps_abs`` from the exact one; 1e-12 costs ~3 more iterations).
        eps_rel: Relative stopping tolerance (default 0).
        max_iter: Iteration cap of a cold solve (default 200).
        max_warm_iter: Iteration cap of a warm-started solve (default 100); when
            it is reached the problem is solved again cold (ProxQP at
            ``eps_abs = 1e-12`` converges cold in ~15 iterations on the step
            problem, but a warm start from a dissimilar problem can take 1000+).
        max_iter_in: Cap on the inner (semi-smooth Newton) iterations of each
            outer one (default 20; ProxQP's own is 1500). The step problems take
            one or two; data that overflows (a cost of 1e150) takes every one, and
            the strict cascade's levels under collision rows (rows with ``h = 0``)
            took up to 47,000 in all, 0.5 s, before ProxQP gave up: ``max_iter *
            max_iter_in`` bounds such a solve to about 30 ms, after which the
            backend's recovery hands the problem to DAQP.
    """

    name = "proxqp"

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.eps_abs = float(options.get("eps_abs", 1e-12))
        self.eps_rel = float(options.get("eps_rel", 0.0))
        self.max_iter = int(options.get("max_iter", 200))
        self.max_warm_iter = int(options.get("max_warm_iter", 100))
        self.max_iter_in = int(options.get("max_iter_in", 20))
        self.tolerance = max(1e4 * self.eps_abs, 1e-9)
        self._workspaces: dict[_Key, Any] = {}

    def reset(self) -> None:
        """Drop every workspace."""
        self._workspaces.clear()

    def _new(self, problem: Problem) -> Any:
        qp = proxsuite.proxqp.dense.QP(
            problem.n, 0, problem.n_inequalities, box_constraints=problem.has_bounds
        )
        settings = qp.settings
        settings.eps_abs = self.eps_abs
        settings.eps_rel = self.eps_rel
        settings.max_iter = self.max_iter
        settings.max_iter_in = self.max_iter_in
        settings.verbose = False
        qp.init(
            problem.H,
            problem.c,
            None,
            None,
            problem.G,
            None,
            problem.h,
            problem.lower,
            problem.upper,
        )
        return qp

    def _solve(self, problem: Problem) -> tuple[np.ndarray | None, bool, str, int | None]:
        key = (problem.n, problem.n_inequalities, problem.has_bounds)
        qp = self._workspaces.get(key)
        if qp is not None:
            x, found, status, iterations = self._solve_in(qp, key, problem, warm=True)
            if found:
                return x, found, status, iterations
            # A warm start from a dissimilar problem can stall: solve this one cold.
            x, found, status, cold = self._solve_in(self._new(problem), key, problem, warm=False)
            return x, found, status, iterations + cold
        return self._solve_in(self._new(problem), key, problem, warm=False)

    def _solve_in(
        self, qp: Any, key: _Key, problem: Problem, warm: bool
    ) -> tuple[np.ndarray | None, bool, str, int]:
        if warm:
            qp.update(
                H=problem.H,
                g=problem.c,
                C=problem.G,
                u=problem.h,
                l_box=problem.lower,
                u_box=problem.upper,
            )
        qp.settings.max_iter = self.max_warm_iter if warm else self.max_iter
        qp.solve()
        info = qp.results.info
        status = info.status
        found = status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
        if found and key not in self._workspaces:
            # Only now: proxsuite 0.8 crashes when asked to warm-start before any result.
            qp.settings.initial_guess = (
                proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            )
            self._workspaces[key] = qp
        elif not found:
            # A bad warm start must not poison the next step: start this shape afresh.
            self._workspaces.pop(key, None)
        return qp.results.x.copy(), found, status.name, int(info.iter)
