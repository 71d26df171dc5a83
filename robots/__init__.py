"""Robot models and the kinematics of velocity: Jacobians, spatial algebra, statics."""

from .catalog import BACKENDS, available, load
from .collision_pairs import CollisionPairCounts
from .collision_shape import CollisionShape
from .errors import (
    InvalidInput,
    MissingTipFrame,
    ModelError,
    QpikError,
    RepresentationSingularity,
    UnknownFrame,
    UnknownRobot,
)
from .jacobian import JointAxes, geometric_jacobian
from .loader import load_urdf, urdf_tip_candidates
from .mujoco_model import mujoco_model
from .mujoco_robot import MujocoRobot, load_mjcf, mjcf_tip_candidates
from .obstacles import Box, Capsule, Cylinder, HalfSpace, Obstacle, Sphere
from .pair_distance import PairDistance
from .pinocchio_robot import PinocchioRobot
from .robot import Robot
from .singularity import SingularityAnalysis, analyze

__all__ = [
    "BACKENDS",
    "Box",
    "Capsule",
    "CollisionPairCounts",
    "CollisionShape",
    "Cylinder",
    "HalfSpace",
    "InvalidInput",
    "JointAxes",
    "MissingTipFrame",
    "ModelError",
    "MujocoRobot",
    "Obstacle",
    "PairDistance",
    "PinocchioRobot",
    "QpikError",
    "RepresentationSingularity",
    "Robot",
    "SingularityAnalysis",
    "Sphere",
    "UnknownFrame",
    "UnknownRobot",
    "analyze",
    "available",
    "geometric_jacobian",
    "load",
    "load_mjcf",
    "load_urdf",
    "mjcf_tip_candidates",
    "mujoco_model",
    "urdf_tip_candidates",
]
