"""``RelativeFrameTask``: bring a frame to a target pose relative to another frame."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
from qpik.robots.spatial import skew

from ..checks import as_pose
from ..kinematics import Kinematics
from .frame_task import rotation_error_and_jacobian
from .pose_task import PoseOptions, PoseTask, check_frame_name

if TYPE_CHECKING:
    from typing_extensions import Unpack


class RelativeFrameTask(PoseTask):
    """Drive the pose of ``frame`` expressed in ``root`` to ``target``.

    With ``T_r``, ``T_f`` the poses of root and frame in the base frame,
    ``T_rf = T_r^-1 T_f = (R_r^T R_f, R_r^T (p_f - p_r))``. Error (6,) [m, rad]
    in root axes: ``e = [p_t - p_rf; log3(R_t R_rf^T)]``. Differentiating,

    * ``d p_rf = R_r^T (J_v,f - J_v,r + [p_f - p_r]x J_w,r) dq``,
    * ``d R_rf = [w]x R_rf`` with ``w = R_r^T (J_w,f - J_w,r) dq`` (root axes),

    so ``J = [R_r^T (J_v,f - J_v,r + [p_f - p_r]x J_w,r); Jlog3(R_t R_rf^T) w-map]``.

    Args:
        frame: The frame to move.
        root: The frame the target is expressed in (both may move).
        target: 4x4 target pose of ``frame`` in ``root`` [m].
        **options: ``position_cost``, ``orientation_cost``, ``gain``, ``priority``,
            ``name`` (default ``"relative_frame"``), as :class:`~.pose_task.PoseTask`
            takes them.

    Raises:
        InvalidInput: A malformed argument (the field is named).
    """

    kind = "relative_frame"

    def __init__(self, frame: str, root: str, target: Any, **options: Unpack[PoseOptions]) -> None:
        super().__init__(frame, **options)
        self.root = check_frame_name(root, "root")
        self.target = as_pose(target, "target")

    def set_target(self, target: Any) -> None:
        """Replace the target pose of ``frame`` in ``root`` [m]; the task keeps a checked copy.

        Raises:
            InvalidInput: ``target`` is not a rigid transform.
        """
        self.target = as_pose(target, "target")

    def _relative(
        self, kinematics: Kinematics
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return ``R_r^T``, ``p_f - p_r``, ``R_rf`` and the two frames' Jacobians."""
        pose_f, J_f = kinematics.frame(self.frame, field="frame")
        pose_r, J_r = kinematics.frame(self.root, field="root")
        R_r_T = pose_r[:3, :3].T
        return R_r_T, pose_f[:3, 3] - pose_r[:3, 3], R_r_T @ pose_f[:3, :3], J_f, J_r

    def compute_error(self, kinematics: Kinematics) -> np.ndarray:
        """Return ``[p_t - p_rf; log3(R_t R_rf^T)]`` (6,) [m, rad], root axes."""
        R_r_T, offset, rotation_rf, _, _ = self._relative(kinematics)
        error = np.empty(6)
        error[:3] = self.target[:3, 3] - R_r_T @ offset
        error[3:] = pin.log3(self.target[:3, :3] @ rotation_rf.T)
        return error

    def compute_jacobian(self, kinematics: Kinematics) -> np.ndarray:
        """Return ``-de/dq`` (6, n)."""
        R_r_T, offset, rotation_rf, J_f, J_r = self._relative(kinematics)
        jacobian = np.empty_like(J_f)
        jacobian[:3] = R_r_T @ (J_f[:3] - J_r[:3] + skew(offset) @ J_r[3:])
        E = self.target[:3, :3] @ rotation_rf.T
        jacobian[3:] = pin.Jlog3(E) @ (R_r_T @ (J_f[3:] - J_r[3:]))
        return jacobian

    def compute_error_and_jacobian(self, kinematics: Kinematics) -> tuple[np.ndarray, np.ndarray]:
        """Return the error and the Jacobian from one reading of the two frames."""
        R_r_T, offset, rotation_rf, J_f, J_r = self._relative(kinematics)
        error = np.empty(6)
        jacobian = np.empty_like(J_f)
        error[:3] = self.target[:3, 3] - R_r_T @ offset
        jacobian[:3] = R_r_T @ (J_f[:3] - J_r[:3] + skew(offset) @ J_r[3:])
        rotation_error_and_jacobian(
            self.target[:3, :3], rotation_rf, R_r_T @ (J_f[3:] - J_r[3:]), error[3:], jacobian[3:]
        )
        return error, jacobian
