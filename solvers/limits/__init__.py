"""Limits on the joint displacement of one step: position, velocity, acceleration."""

from .acceleration_limit import AccelerationLimit
from .configuration_limit import ConfigurationLimit
from .limit import Bounds, Constraint, Limit
from .velocity_limit import VelocityLimit

__all__ = [
    "AccelerationLimit",
    "Bounds",
    "ConfigurationLimit",
    "Constraint",
    "Limit",
    "VelocityLimit",
]
