"""Limits on the joint displacement of one step: box bounds and general rows."""

from .acceleration_limit import AccelerationLimit
from .braking_limit import BrakingLimit
from .collision_limit import CollisionCheck, CollisionLimit, CollisionReport, CollisionRows
from .configuration_limit import ConfigurationLimit
from .frame_velocity_limit import FrameVelocityLimit
from .limit import Bounds, BoxLimit, Constraint, Limit, RowLimit
from .velocity_limit import VelocityLimit

__all__ = [
    "AccelerationLimit",
    "Bounds",
    "BoxLimit",
    "BrakingLimit",
    "CollisionCheck",
    "CollisionLimit",
    "CollisionReport",
    "CollisionRows",
    "ConfigurationLimit",
    "Constraint",
    "FrameVelocityLimit",
    "Limit",
    "RowLimit",
    "VelocityLimit",
]
