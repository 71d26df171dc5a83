"""Robot models and the kinematics of velocity: Jacobians, spatial algebra, statics."""

from .catalog import available, load
from .errors import (
    InvalidInput,
    ModelError,
    QpikError,
    RepresentationSingularity,
    UnknownFrame,
    UnknownRobot,
)
from .jacobian import JointAxes, geometric_jacobian
from .loader import load_urdf
from .mujoco_model import mujoco_model
from .robot import Robot
from .singularity import SingularityAnalysis, analyze

__all__ = [
    "InvalidInput",
    "JointAxes",
    "ModelError",
    "QpikError",
    "RepresentationSingularity",
    "Robot",
    "SingularityAnalysis",
    "UnknownFrame",
    "UnknownRobot",
    "analyze",
    "available",
    "geometric_jacobian",
    "load",
    "load_urdf",
    "mujoco_model",
]
