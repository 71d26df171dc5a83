"""The interface every QP backend implements, what a solve reports, how a failure recovers."""

from __future__ import annotations

import abc
import logging
import math
import time
from dataclasses import replace
from typing import Any, NamedTuple

import numpy as np

from ..problem import Problem

logger = logging.getLogger(__name__)

#: Backends that answer a problem another backend failed on, tried in this order
#: (skipping the failed one itself), with their settings: DAQP is an exact
#: active-set method, ProxQP the other solver qpik always installs. ProxQP's caps
#: are 4x the ~12 iterations (one inner each) it takes on the failed step problems
#: measured; at its defaults it spent 1.5 million inner iterations (16 s) refusing
#: a cost of 1e150, at these 550 (~7 ms).
FALLBACKS: tuple[tuple[str, dict[str, Any]], ...] = (
    ("daqp", {}),
    ("proxqp", {"max_iter": 50, "max_iter_in": 10}),
)


#: The largest diagonal entry of ``H`` beyond which a failed problem is rescaled before
#: the fallbacks solve it.
HUGE_OBJECTIVE = 1e8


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


class _Recovery(NamedTuple):
    """What :meth:`Backend._recover` made of a failed solve.

    Attributes:
        x: The answer (n,), or None when no backend found one.
        status: The failed solver's status and what was done about it.
        iterations: Iterations of every attempt (None when one reports none).
        solver: Who produced ``x``: the backend's name, or ``"<name>-><fallback>"``.
    """

    x: np.ndarray | None
    status: str
    iterations: int | None
    solver: str


class Backend(abc.ABC):
    """A QP solver behind one interface: ``solve(Problem) -> BackendResult``.

    A backend owns its workspaces (one per problem shape) and warm-starts each
    from the previous solve of the same shape, which is what makes a control
    loop of similar problems fast. It is not thread-safe: one per thread,
    like the :class:`~qpik.robots.Robot` it serves.

    A solve the solver does not report as solved goes through :meth:`_recover`
    (both :meth:`solve` and :meth:`solve_box`) before anyone sees a failure; a
    solve reported as solved is returned as it is, with no check added.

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
        """Solve ``problem`` and time the call (recovery included)."""
        start = time.perf_counter_ns()
        x, found, status, iterations = self._solve(problem)
        solver = self.name
        if not found or x is None or (self.checks_finite and not math.isfinite(float(x @ x))):
            x, status, iterations, solver = self._recover(problem, x, found, status, iterations)
            found = x is not None
        elapsed = (time.perf_counter_ns() - start) * 1e-3
        return BackendResult(x, found, status, iterations, elapsed, solver)

    def solve_box(
        self, H: np.ndarray, c: np.ndarray, lower: np.ndarray, upper: np.ndarray
    ) -> tuple[np.ndarray | None, str, int | None]:
        """Solve ``min 1/2 x^T H x + c^T x  s.t.  lower <= x <= upper``: the lean path.

        What a differential-IK step and an IK iteration solve (every qpik limit
        is a box): no :class:`Problem` kept, no timing, no result object, the
        same workspaces and warm starts and the same :meth:`_recover` as
        :meth:`solve` (a fallback backend is named in the status). Returns
        ``(x, status, iterations)``, ``x`` None when no backend found an answer.
        Backends with a cheaper direct call override it.
        """
        problem = Problem(H, c, lower=lower, upper=upper)
        x, found, status, iterations = self._solve(problem)
        if found and x is not None and (not self.checks_finite or math.isfinite(float(x @ x))):
            return x, status, iterations
        x, status, iterations, _ = self._recover(problem, x, found, status, iterations)
        return x, status, iterations

    def _recover(
        self,
        problem: Problem,
        x: np.ndarray | None,
        found: bool,
        status: str,
        iterations: int | None,
    ) -> _Recovery:
        """Make the most of a solve the solver did not report as solved.

        A convex QP with ``lower <= upper`` may be feasible however the solver
        ended (OSQP stops "solved inaccurate" or at its iteration cap, ProxQP
        calls a degenerate feasible set infeasible, an active-set method
        cycles), so its verdict is not taken as the answer:

        1. An empty box (``lower > upper`` somewhere) is infeasible: reported as is.
        2. The solver's own ``x``, when finite, is accepted if its
           :meth:`~qpik.solvers.problem.Problem.kkt_residual` (bounds and rows
           violated by at most ``tolerance``, stationarity within ``tolerance``
           relative to the gradient) is at most :attr:`tolerance`; the status
           says ``"<status> (checked: KKT residual 3e-10)"``.
        3. Otherwise each backend of :data:`FALLBACKS` other than this one
           solves the problem afresh (no workspace kept) until one reports it
           solved; the status says ``"<status> -> daqp: solved"`` and the solver
           ``"<name>->daqp"``. A second try of the failed solver with other
           settings (polishing, more iterations) is left out: on the step
           problems OSQP failed on, it cost ~25x a cold DAQP solve and passed the
           check less than half the time (docs/formulation.md, Backends).
        4. When no fallback solves it either, the problem is reported as not
           solved, with every attempt's status.

        Args:
            problem: The problem the solver failed on.
            x: The solver's answer (n,), or None.
            found: Whether the solver reported success (with a non-finite ``x``).
            status: The solver's status.
            iterations: Its iterations.
        """
        if found:
            status = f"{status} (non-finite solution)"
        lower, upper = problem.lower, problem.upper
        if lower is not None and upper is not None and np.any(lower > upper):
            return _Recovery(None, status, iterations, self.name)
        if x is not None and x.shape == (problem.n,) and bool(np.all(np.isfinite(x))):
            residual = problem.kkt_residual(x, self.tolerance)
            if residual <= self.tolerance:
                checked = f"{status} (checked: KKT residual {residual:.0e})"
                return _Recovery(x, checked, iterations, self.name)
        # The registry imports every backend, this module included.
        from .registry import make_backend

        # Dividing H and c by one positive number leaves the minimiser as it is: an
        # objective of a huge scale (a damping of 1e200, a cost of 1e150) breaks DAQP's
        # factorisation and stalls ProxQP, and is brought to unit scale. Objectives of
        # ordinary scale are left as they are, with the tolerances the solvers were given.
        scale = float(np.max(np.abs(np.diag(problem.H)))) if problem.n else 1.0
        if HUGE_OBJECTIVE < scale < math.inf:
            problem = replace(problem, H=problem.H / scale, c=problem.c / scale)
        for name, options in FALLBACKS:
            if name == self.name:
                continue
            fallback = make_backend(name, **options)
            y, solved, fallback_status, more = fallback._solve(problem)
            finite = y is not None and bool(np.all(np.isfinite(y)))
            if solved and not finite:
                solved, fallback_status = False, f"{fallback_status} (non-finite solution)"
            status = f"{status} -> {name}: {fallback_status}"
            iterations = None if iterations is None or more is None else iterations + more
            if solved:
                logger.info("%s failed on a QP, %s solved it: %s", self.name, name, status)
                return _Recovery(y, status, iterations, f"{self.name}->{name}")
        logger.info("%s failed on a QP and so did every fallback: %s", self.name, status)
        return _Recovery(None, status, iterations, self.name)

    @abc.abstractmethod
    def _solve(self, problem: Problem) -> tuple[np.ndarray | None, bool, str, int | None]:
        """Return ``(x, found, status, iterations)``."""

    @abc.abstractmethod
    def reset(self) -> None:
        """Forget every workspace and warm start."""
