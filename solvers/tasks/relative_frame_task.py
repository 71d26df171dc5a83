"""``RelativeFrameTask``: bring a frame to a target pose relative to another frame."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from qpik.robots.spatial import skew

from ..checks import as_pose
from ..kinematics import Kinematics
from .frame_task import rotation_error_and_jacobian
from .pose_task import PoseOptions, PoseTask, check_frame_name, target_pose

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
    checks_own_output = True  # 6 (or 1) rows, the costs checked at construction

    def __init__(
        self, frame: str, root: str, target: Any, **options: Unpack[PoseOptions]
    ) -> None:
        super().__init__(frame, **options)
        self.root = check_frame_name(root, "root")
        self.target = as_pose(target, "target")

    def set_target(self, target: Any, *, checked: bool = False) -> None:
        """Replace the target pose of ``frame`` in ``root`` [m].

        ``checked`` as :meth:`FrameTask.set_target <qpik.solvers.FrameTask.set_target>`
        takes it: True hands over a target the caller has already checked.
        """
        self.target = target_pose(target, checked)

    def compute_error(self, kinematics: Kinematics) -> np.ndarray:
        """Return ``[p_t - p_rf; log3(R_t R_rf^T)]`` (6,) [m, rad], root axes."""
        return self.compute_error_and_jacobian(kinematics)[0]

    def compute_jacobian(self, kinematics: Kinematics) -> np.ndarray:
        """Return ``-de/dq`` (6, n)."""
        return self.compute_error_and_jacobian(kinematics)[1]

    def compute_error_and_jacobian(self, kinematics: Kinematics) -> tuple[np.ndarray, np.ndarray]:
        """Return the error and the Jacobian from the two frames' poses and Jacobians."""
        pose_f, J_f = kinematics.frame(self.frame, field="frame")
        pose_r, J_r = kinematics.frame(self.root, field="root")
        R_r_T = pose_r[:3, :3].T
        offset = pose_f[:3, 3] - pose_r[:3, 3]
        rotation_rf = R_r_T @ pose_f[:3, :3]
        error = np.empty(6)
        jacobian = np.empty_like(J_f)
        error[:3] = self.target[:3, 3] - R_r_T @ offset
        jacobian[:3] = R_r_T @ (J_f[:3] - J_r[:3] + skew(offset) @ J_r[3:])
        rotation_error_and_jacobian(
            self.target[:3, :3], rotation_rf, R_r_T @ (J_f[3:] - J_r[3:]), error[3:], jacobian[3:]
        )
        return error, jacobian
