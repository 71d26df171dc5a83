"""``ManipulabilityTask``: keep Yoshikawa's manipulability of a frame above a target."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from qpik.robots.errors import InvalidInput

from ..checks import as_cost, as_scalar
from ..kinematics import Kinematics
from ..secondary import jacobian_derivatives, manipulability, manipulability_and_gradient
from .pose_task import check_frame_name
from .task import Task

Part = Literal["full", "position", "orientation"]
_ROWS: dict[str, slice] = {"full": slice(0, 6), "position": slice(0, 3), "orientation": slice(3, 6)}


class ManipulabilityTask(Task):
    """Raise a frame's manipulability ``w(q) = sqrt(det(J J^T))`` toward ``target``.

    A one-row task: ``e = w_t - w(q)``, ``J = dw/dq`` (1, n) (the analytic gradient
    of :func:`qpik.solvers.secondary.manipulability_and_gradient`, the same code as
    :func:`~qpik.solvers.secondary.manipulability_gradient`), so a step moves along the gradient of
    ``w``. ``one_sided`` (default) makes it silent above the target (``e = 0``,
    ``J = 0``): a guard against singularities that does not fight the other tasks
    when the arm is well conditioned.

    Args:
        frame: Name of the frame whose world-aligned Jacobian is measured.
        target: Manipulability to reach, > 0 (units of the Jacobian's rows,
            multiplied: [m^3] for ``part="position"``).
        part: Rows of the Jacobian: ``"full"``, ``"position"`` or ``"orientation"``.
        cost: Weight [1/unit of w], >= 0.
        one_sided: Only push up, never pull down to the target.
        gain: Task gain ``alpha`` in ``[0, 1]``.
        priority: Priority level, 0 the highest.
        name: Label in reports (default ``"manipulability"``).

    Raises:
        InvalidInput: A malformed argument.
    """

    kind = "manipulability"

    def __init__(
        self,
        frame: str,
        target: Any,
        *,
        part: Part = "full",
        cost: Any = 1.0,
        one_sided: bool = True,
        gain: Any = 1.0,
        priority: Any = 0,
        name: str | None = None,
    ) -> None:
        super().__init__(as_cost(cost, 1, "cost"), gain=gain, priority=priority, name=name)
        self.frame = check_frame_name(frame, "frame")
        self.target = as_scalar(target, "target", minimum=0.0, strict_minimum=True)
        if part not in _ROWS:
            raise InvalidInput("part", f"one of {sorted(_ROWS)}", repr(part))
        self.part: Part = part
        self.one_sided = bool(one_sided)

    def manipulability(self, kinematics: Kinematics) -> tuple[float, np.ndarray]:
        """Return ``w(q)`` and its gradient ``dw/dq`` (n,)."""
        J, dJ = jacobian_derivatives(*kinematics.frame(self.frame))
        rows = _ROWS[self.part]
        return manipulability_and_gradient(J[rows], dJ[:, rows, :])

    def compute_error(self, kinematics: Kinematics) -> np.ndarray:
        """Return ``[w_t - w]`` (1,), or ``[0]`` above the target when one-sided."""
        _, J = kinematics.frame(self.frame)
        w = manipulability(J[_ROWS[self.part]])  # the singular values alone, no gradient
        return np.zeros(1) if self.one_sided and w >= self.target else np.array([self.target - w])

    def compute_jacobian(self, kinematics: Kinematics) -> np.ndarray:
        """Return ``dw/dq`` as a (1, n) row (zeros when silent)."""
        w, gradient = self.manipulability(kinematics)
        if self.one_sided and w >= self.target:
            return np.zeros((1, gradient.shape[0]))
        return gradient[None, :]

    def compute_error_and_jacobian(self, kinematics: Kinematics) -> tuple[np.ndarray, np.ndarray]:
        """Return the error and the Jacobian from one SVD (the gradient needs ``w`` too)."""
        w, gradient = self.manipulability(kinematics)
        if self.one_sided and w >= self.target:
            return np.zeros(1), np.zeros((1, gradient.shape[0]))
        return np.array([self.target - w]), gradient[None, :]
