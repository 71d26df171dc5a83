"""What every limit provides: box bounds on ``dq`` and/or inequalities ``G dq <= h``."""

from __future__ import annotations

import abc
from typing import NamedTuple

import numpy as np


class Constraint(NamedTuple):
    """Linear inequalities ``G dq <= h`` on the joint displacement [rad or m].

    Attributes:
        G: Constraint matrix (m, n).
        h: Right-hand side (m,).
    """

    G: np.ndarray
    h: np.ndarray


class Bounds(NamedTuple):
    """Box bounds ``lower <= dq <= upper`` on the joint displacement [rad or m].

    ``-inf`` / ``inf`` where a joint is not bounded.
    """

    lower: np.ndarray
    upper: np.ndarray


class Limit(abc.ABC):
    """A limit on the joint displacement ``dq`` over one step ``dt``.

    Every limit of qpik is a box, ``compute_bounds`` giving
    ``lower <= dq <= upper``, which the backends take as bounds (no rows). The
    general form ``G dq <= h`` is derived from it once, here, for callers that
    want rows (mink's and pink's form).

    Attributes:
        name: Short name used in reports (``"configuration"``, ``"velocity"``, ...).
        hardness: When two limits contradict each other on a joint, the softer
            one (lower hardness) is relaxed just enough to meet the harder one.
        dof: Number of joints the limit applies to.
    """

    name: str = "limit"
    hardness: int = 0

    def __init__(self, dof: int) -> None:
        self.dof = dof

    @abc.abstractmethod
    def compute_bounds(
        self, q: np.ndarray, dt: float, velocity_previous: np.ndarray | None
    ) -> Bounds:
        """Return the bounds on ``dq`` at configuration ``q`` for a step of ``dt`` [s].

        Args:
            q: Validated configuration (dof,) [rad or m].
            dt: Step duration [s], > 0.
            velocity_previous: Joint velocity of the previous step (dof,) [rad/s],
                or None when the robot starts at rest.
        """

    def compute_qp_inequalities(
        self, q: np.ndarray, dt: float, velocity_previous: np.ndarray | None = None
    ) -> Constraint:
        """Return the bounds as rows ``[I; -I] dq <= [upper; -lower]``, finite rows only."""
        lower, upper = self.compute_bounds(q, dt, velocity_previous)
        eye = np.eye(self.dof)
        has_upper = np.isfinite(upper)
        has_lower = np.isfinite(lower)
        G = np.vstack([eye[has_upper], -eye[has_lower]])
        h = np.concatenate([upper[has_upper], -lower[has_lower]])
        return Constraint(G, h)
