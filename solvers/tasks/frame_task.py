"""``FrameTask``: bring a frame to a target pose (position, orientation, or both)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from ..checks import as_pose
from ..kinematics import Kinematics
from .pose_task import PoseOptions, PoseTask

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

    def __init__(self, frame: str, target: Any, **options: Unpack[PoseOptions]) -> None:
        super().__init__(frame, **options)
        self.set_target(target)

    def set_target(self, target: Any) -> None:
        """Replace the target pose (4x4, base frame) [m]; the task keeps a checked copy.

        Raises:
            InvalidInput: ``target`` is not a rigid transform.
        """
        self.target = as_pose(target, "target")  # a copy the task owns: views of it follow it
        self._position_target = self.target[:3, 3]
        self._rotation_target = self.target[:3, :3]

    def compute_error(self, kinematics: Kinematics) -> np.ndarray:
        """Return ``[p_t - p; log3(R_t R^T)]`` (6,) [m, rad]."""
        pose, _ = kinematics.frame(self.frame)
        error = np.empty(6)
        np.subtract(self._position_target, pose[:3, 3], out=error[:3])
        error[3:] = pin.log3(np.dot(self._rotation_target, pose[:3, :3].T))
        return error

    def compute_jacobian(self, kinematics: Kinematics) -> np.ndarray:
        """Return ``[J_v; Jlog3(R_t R^T) J_w]`` (6, n)."""
        pose, J = kinematics.frame(self.frame)
        jacobian = J.copy()
        E = np.dot(self._rotation_target, pose[:3, :3].T)
        np.dot(pin.Jlog3(E), J[3:], out=jacobian[3:])
        return jacobian

    def compute_error_and_jacobian(self, kinematics: Kinematics) -> tuple[np.ndarray, np.ndarray]:
        """Return the error and the Jacobian with one ``E = R_t R^T`` for both."""
        pose, J = kinematics.frame(self.frame)
        error = np.empty(6)
        np.subtract(self._position_target, pose[:3, 3], out=error[:3])
        jacobian = J.copy()
        rotation_error_and_jacobian(
            self._rotation_target, pose[:3, :3], J[3:], error[3:], jacobian[3:]
        )
        return error, jacobian
