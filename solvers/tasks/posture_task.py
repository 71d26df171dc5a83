"""``PostureTask``: pull the joints toward a reference configuration."""

from __future__ import annotations

from typing import Any

import numpy as np
from qpik.robots.errors import InvalidInput

from ..checks import as_cost, as_float_vector
from ..kinematics import Kinematics
from .task import Task

#: Read-only identity matrices by size: the posture Jacobian, shared by every step.
_IDENTITY: dict[int, np.ndarray] = {}


def identity(n: int) -> np.ndarray:
    """Return a read-only ``n x n`` identity (allocated once per size)."""
    eye = _IDENTITY.get(n)
    if eye is None:
        eye = np.eye(n)
        eye.setflags(write=False)
        _IDENTITY[n] = eye
    return eye


class PostureTask(Task):
    """Drive the configuration to ``target`` in joint space.

    Error (n,) [rad or m]: ``e = q_t - q``; Jacobian ``J = I``. Usually a
    low-cost, low-priority task that makes a redundant arm's answer unique.

    Args:
        target: Reference configuration (n,) [rad or m].
        cost: Weight [1/rad], a scalar or one per joint, >= 0.
        gain: Task gain ``alpha`` in ``[0, 1]``.
        priority: Priority level, 0 the highest.
        name: Label in reports (default ``"posture"``).

    Raises:
        InvalidInput: A malformed argument; at step time, a ``target`` or ``cost``
            whose length is not the robot's number of joints.
    """

    kind = "posture"
    _weight_matrix: np.ndarray | None  # diag(cost) of the last step's size, or None

    def __init__(
        self,
        target: Any,
        *,
        cost: Any = 1.0,
        gain: Any = 1.0,
        priority: Any = 0,
        name: str | None = None,
    ) -> None:
        super().__init__(as_cost(cost, None, "cost"), gain=gain, priority=priority, name=name)
        self.target = as_float_vector(target, None, "target")

    def set_target(self, target: Any) -> None:
        """Replace the reference configuration [rad or m]."""
        self.target = as_float_vector(target, None, "target")

    def compute_error(self, kinematics: Kinematics) -> np.ndarray:
        """Return ``q_t - q`` (n,) [rad or m]."""
        dof = kinematics.q.shape[0]
        if self.target.shape[0] != dof:
            raise InvalidInput("target", f"{dof} finite floats", f"{self.target.shape[0]} floats")
        self.check_cost_size(dof)
        return self.target - kinematics.q

    def compute_jacobian(self, kinematics: Kinematics) -> np.ndarray:
        """Return the identity (n, n) (read-only, shared)."""
        return identity(kinematics.q.shape[0])

    def compute_error_and_jacobian(self, kinematics: Kinematics) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(q_t - q, I)`` in one call."""
        return self.compute_error(kinematics), identity(kinematics.q.shape[0])

    def write_qp_residual(
        self, error: np.ndarray, jacobian: np.ndarray, A_out: np.ndarray, b_out: np.ndarray
    ) -> None:
        """Write ``A = W`` (diagonal, ``J = I``) and ``b = alpha W e``, without forming ``W I``.

        ``W`` as a matrix is made at the first step after each change of cost
        and copied in whole (one call instead of clearing and filling a diagonal).
        """
        W = self._weight_matrix
        if W is None or W.shape != A_out.shape:
            W = np.diag(np.broadcast_to(self._cost, A_out.shape[:1]))
            self._weight_matrix = W
        A_out[...] = W
        np.multiply(self._error_scale, error, out=b_out)

    def _refresh(self) -> None:
        super()._refresh()
        self._weight_matrix = None  # diag(cost), made when first needed
