r"""What every limit provides: box bounds on ``dq``, or rows ``G dq <= h``.

A limit gives one of two forms, and says which by the class it derives from:

* a :class:`BoxLimit` gives ``lower <= dq <= upper`` (:meth:`BoxLimit.compute_bounds`),
  which the backends take as bounds: the step intersects every box, and where
  two boxes contradict each other the softer is relaxed (see ``hardness``);
* a :class:`RowLimit` gives general rows ``G dq <= h``
  (:meth:`RowLimit.compute_constraint`), stacked into the QP's ``G, h``. A row
  limit that has nothing to say this step returns ``Constraint()``
  (:attr:`Constraint.inactive`): it adds no row, and a step without rows is
  the box-only QP.

Rows are never relaxed: rows that contradict each other or the bounds make
the step fail with :class:`~qpik.solvers.NoSolution`.
"""

from __future__ import annotations

import abc
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

if TYPE_CHECKING:
    from ..kinematics import Kinematics


class Constraint(NamedTuple):
    """Linear inequalities ``G dq <= h`` on the joint displacement [rad or m].

    ``Constraint()`` (both None) is the inactive constraint: no rows.

    Attributes:
        G: Constraint matrix (m, n), or None.
        h: Right-hand side (m,) [units of ``G dq``], or None.
    """

    G: np.ndarray | None = None
    h: np.ndarray | None = None

    @property
    def inactive(self) -> bool:
        """Whether the constraint has no rows."""
        return self.G is None or self.G.shape[0] == 0


class Bounds(NamedTuple):
    """Box bounds ``lower <= dq <= upper`` on the joint displacement [rad or m].

    ``-inf`` / ``inf`` where a joint is not bounded.
    """

    lower: np.ndarray
    upper: np.ndarray


class Limit:
    """A limit on the joint displacement ``dq`` over one step ``dt``.

    Derive from :class:`BoxLimit` or :class:`RowLimit` (see the module docstring).

    Attributes:
        name: Short name used in reports (``"configuration"``, ``"velocity"``, ...).
        hardness: When two box limits contradict each other on a joint, the
            softer one (lower hardness) is relaxed just enough to meet the harder one.
        dof: Number of joints the limit applies to.
    """

    name: str = "limit"
    hardness: int = 0

    def __init__(self, dof: int) -> None:
        self.dof = dof


class BoxLimit(Limit, abc.ABC):
    """A limit that is a box ``lower <= dq <= upper``."""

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


class RowLimit(Limit, abc.ABC):
    """A limit given as general rows ``G dq <= h``."""

    @abc.abstractmethod
    def compute_constraint(
        self, kinematics: Kinematics, dt: float, velocity_previous: np.ndarray | None
    ) -> Constraint:
        """Return the rows ``G dq <= h`` (``G`` (m, dof)) for a step of ``dt`` [s].

        Args:
            kinematics: The robot at the step's configuration (``kinematics.q``);
                a frame's Jacobian read from it is shared with the step's tasks.
            dt: Step duration [s], > 0.
            velocity_previous: Joint velocity of the previous step (dof,) [rad/s],
                or None when the robot starts at rest.

        Returns:
            The rows, or ``Constraint()`` when the limit adds none this step.
        """
