"""Tasks of differential IK: each an error ``e(q)`` and its Jacobian ``J = -de/dq``."""

from .frame_task import FrameTask
from .joint_limit_task import JointLimitTask
from .manipulability_task import ManipulabilityTask
from .posture_task import PostureTask
from .relative_frame_task import RelativeFrameTask
from .task import Residual, Task

__all__ = [
    "FrameTask",
    "JointLimitTask",
    "ManipulabilityTask",
    "PostureTask",
    "RelativeFrameTask",
    "Residual",
    "Task",
]
