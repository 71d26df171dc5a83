"""The interface every QP backend implements, and what a solve reports."""

from __future__ import annotations

import abc
import math
import time
from typing import Any, NamedTuple

import numpy as np

from ..problem import Problem


class BackendResult(NamedTuple):
    """What a backend says about one solve.

    Attributes:
        x: The solution (n,), or None when the solver found none.
        found: Whether the solver reports success.
        status: The solver's own status string.
        iterations: Iterations the solver reports (None when it reports none).
        solve_time_us: Wall time of the backend call, data transfer included [us].
        solver: Backend name.
    """

    x: np.ndarray | None
    found: bool
    status: str
    iterations: int | None
    solve_time_us: float
    solver: str


class Backend(abc.ABC):
    """A QP solver behind one interface: ``solve(Problem) -> BackendResult``.

    A backend owns its workspaces (one per problem shape) and warm-starts each
    from the previous solve of the same shape, which is what makes a control
    loop of similar problems fast. It is not thread-safe: one per thread,
    like the :class:`~qpik.robots.Robot` it serves.

    Attributes:
        name: Registry name of the backend.
        tolerance: Accuracy the backend achieves [units of x]; a bound within
            ``tolerance`` of the answer counts as active.
    """

    name: str = "backend"
    tolerance: float = 1e-9
    #: Whether :meth:`solve` checks the answer for NaN/Inf (an exact active-set
    #: solver fed finite data returns finite numbers or fails).
    checks_finite: bool = True

    def __init__(self, **options: Any) -> None:
        self.options = options

    def solve(self, problem: Problem) -> BackendResult:
        """Solve ``problem`` and time the call."""
        start = time.perf_counter_ns()
        x, found, status, iterations = self._solve(problem)
        elapsed = (time.perf_counter_ns() - start) * 1e-3
        if found and (x is None or (self.checks_finite and not math.isfinite(float(x @ x)))):
            found, status = False, f"{status} (non-finite solution)"
        return BackendResult(x if found else None, found, status, iterations, elapsed, self.name)

    def solve_box(
        self, H: np.ndarray, c: np.ndarray, lower: np.ndarray, upper: np.ndarray
    ) -> tuple[np.ndarray | None, str, int | None]:
        """Solve ``min 1/2 x^T H x + c^T x  s.t.  lower <= x <= upper``: the lean path.

        What a differential-IK step and an IK iteration solve (every qpik limit
        is a box): no :class:`Problem` kept, no timing, no result object, the
        same workspaces and warm starts as :meth:`solve`. Returns
        ``(x, status, iterations)``, ``x`` None when the solver found no answer.
        Backends with a cheaper direct call override it.
        """
        x, found, status, iterations = self._solve(Problem(H, c, lower=lower, upper=upper))
        if found and (x is None or (self.checks_finite and not math.isfinite(float(x @ x)))):
            return None, f"{status} (non-finite solution)", iterations
        return (x if found else None), status, iterations

    @abc.abstractmethod
    def _solve(self, problem: Problem) -> tuple[np.ndarray | None, bool, str, int | None]:
        """Return ``(x, found, status, iterations)``."""

    @abc.abstractmethod
    def reset(self) -> None:
        """Forget every workspace and warm start."""
