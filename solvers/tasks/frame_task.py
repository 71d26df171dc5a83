"""``FrameTask``: bring a frame to a target pose (position, orientation, or both)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from ..kinematics import Kinematics
from .pose_task import PoseOptions, PoseTask, target_pose

if TYPE_CHECKING:
    from typing_extensions import Unpack


def rotation_error_and_jacobian(
    rotation_target: np.ndarray,
    rotation: np.ndarray,
    jacobian_angular: np.ndarray,
    error_out: np.ndarray,
    jacobian_out: np.ndarray,
) -> None:
    """Write ``e_R = log3(R_t R^T)`` to ``error_out``, ``Jlog3(R_t R^T) J_w`` to ``jacobian_out``.

    With ``dR = [w]x R`` (``w = J_w dq``, same axes as ``R``),
    ``R_t (R + dR)^T = E exp(-[w]x)`` for ``E = R_t R^T``, so
    ``log3(E exp(-w)) ~= log3(E) - Jlog3(E) w``: the rotation error falls by
    ``Jlog3(E) J_w dq``, Pinocchio's ``Jlog3`` being the derivative of ``log3``
    under a right perturbation. ``jacobian_out`` must be C-contiguous (rows of a
    C-ordered array) and not overlap ``jacobian_angular``.
    """
    E = np.dot(rotation_target, rotation.T)  # np.dot: less call overhead than @ on 3x3
    error_out[:] = pin.log3(E)
    np.dot(pin.Jlog3(E), jacobian_angular, out=jacobian_out)


class FrameTask(PoseTask):
    """Drive a frame's pose to a target pose, both in the robot's base frame.

    Error (6,) [m, rad], in base axes: ``e = [p_t - p; log3(R_t R^T)]``.
    Jacobian: ``J = [J_v; Jlog3(R_t R^T) J_w]`` with ``(J_v; J_w)`` the frame's
    world-aligned Jacobian, the exact derivative ``-de/dq`` (see
    :func:`rotation_error_and_jacobian`). A zero ``orientation_cost`` makes it a
    position task, a zero ``position_cost`` an orientation task.

    Args:
        frame: Name of the robot frame to move.
        target: 4x4 target pose of that frame in the base frame [m].
        **options: ``position_cost``, ``orientation_cost``, ``gain``, ``priority``,
            ``name`` (default ``"frame"``), as :class:`~.pose_task.PoseTask` takes them.

    Raises:
        InvalidInput: A malformed argument (the field is named).
    """

    kind = "frame"
    checks_own_output = True  # 6 (or 1) rows, the costs checked at construction

    def __init__(self, frame: str, target: Any, **options: Unpack[PoseOptions]) -> None:
        super().__init__(frame, **options)
        self.set_target(target)

    def set_target(self, target: Any, *, checked: bool = False) -> None:
        """Replace the target pose (4x4, base frame) [m].

        Args:
            target: The pose, checked as a rigid transform and copied unless ``checked``.
            checked: The caller has already checked ``target`` as ``as_pose`` does
                (a request parser) and hands the array over: if it is a float64
                4x4 array the task keeps it as it is, without testing its rotation
                or copying it, so the caller must not change it afterwards. Anything
                else is checked as usual.

        Raises:
            InvalidInput: ``target`` is not a rigid transform.
        """
        self.target = target_pose(target, checked)  # a copy the task owns: views of it follow it
        self._position_target = self.target[:3, 3]
        self._rotation_target = self.target[:3, :3]

    def compute_error(self, kinematics: Kinematics) -> np.ndarray:
        """Return ``[p_t - p; log3(R_t R^T)]`` (6,) [m, rad]."""
        return self.compute_error_and_jacobian(kinematics)[0]

    def compute_jacobian(self, kinematics: Kinematics) -> np.ndarray:
        """Return ``[J_v; Jlog3(R_t R^T) J_w]`` (6, n)."""
        return self.compute_error_and_jacobian(kinematics)[1]

    def compute_error_and_jacobian(self, kinematics: Kinematics) -> tuple[np.ndarray, np.ndarray]:
        """Return the error and the Jacobian from one frame lookup."""
        pose, J = kinematics.frame(self.frame)
        error = np.empty(6)
        np.subtract(self._position_target, pose[:3, 3], out=error[:3])
        jacobian = J.copy()
        rotation_error_and_jacobian(
            self._rotation_target, pose[:3, :3], J[3:], error[3:], jacobian[3:]
        )
        return error, jacobian
