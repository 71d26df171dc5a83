"""Solver errors, in the one hierarchy rooted at :class:`qpik.robots.QpikError`."""

from __future__ import annotations

from typing import Any

from qpik.robots.errors import QpikError


class UnknownSolver(QpikError, LookupError):
    """A QP solver name that qpik does not know or that is not installed."""

    code = "unknown_solver"

    def __init__(
        self, name: str, known: list[str] | tuple[str, ...], field: str = "solver"
    ) -> None:
        super().__init__(
            f"{field}: unknown or unavailable solver {name!r}; expected one of {sorted(known)}",
            field=field,
        )
        self.name = name
        self.known = tuple(known)


class NoSolution(QpikError):
    """The QP has no solution: contradictory limits, or the solver failed.

    Attributes:
        status: The solver's own status string.
        problem: The QP that failed (a ``qpik.solvers`` problem object), for diagnosis.
    """

    code = "infeasible"

    def __init__(self, message: str, *, status: str, problem: Any = None) -> None:
        super().__init__(message)
        self.status = status
        self.problem = problem


class DeadlineExceeded(QpikError, TimeoutError):
    """A computation ran out of its time budget before it had any answer to give."""

    code = "timeout"
