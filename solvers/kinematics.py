"""``Kinematics``: what the tasks of one step read from the robot, computed once per frame."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from qpik.robots import Robot

_WORLD_ALIGNED = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


class Kinematics:
    """The robot at one configuration: frame poses and Jacobians, each computed once.

    A step builds one ``Kinematics`` and hands it to every task, so a frame that
    several tasks use costs one kinematics pass (Pinocchio's
    ``computeFrameJacobian``, which also places the frame). It holds no state
    beyond the step that built it.

    Attributes:
        robot: The robot (its workspace is used; one thread per robot).
        q: The validated configuration (dof,) [rad or m].
        frame_ids: Frame name -> the robot's frame id, filled as frames are asked
            for; a caller that steps the same robot many times (``DiffIK``) passes
            its own dict, so each name is looked up once, not once per step.
    """

    __slots__ = ("_frames", "frame_ids", "q", "robot")

    def __init__(
        self, robot: Robot, q: np.ndarray, frame_ids: dict[str, int] | None = None
    ) -> None:
        self.robot = robot
        self.q = q
        self.frame_ids: dict[str, int] = {} if frame_ids is None else frame_ids
        self._frames: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def frame(self, name: str, field: str = "frame") -> tuple[np.ndarray, np.ndarray]:
        """Return ``(transform_base_frame, jacobian_world_aligned)`` of frame ``name``.

        The pose is the 4x4 transform of the frame in the base frame [m]; the
        Jacobian (6, dof) maps ``dq`` onto the frame origin's linear and angular
        velocity in base axes. Treat both as read-only: tasks share them.

        Raises:
            UnknownFrame: The robot has no such frame (``field`` names the input).
        """
        cached = self._frames.get(name)
        if cached is None:
            frame_id = self.frame_ids.get(name)
            if frame_id is None:
                frame_id = self.frame_ids[name] = self.robot.frame_id(name, field=field)
            cached = self.robot.unchecked_jacobian_and_pose(self.q, frame_id, _WORLD_ALIGNED)
            self._frames[name] = cached
        return cached
