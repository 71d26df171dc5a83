"""Differential inverse kinematics: closed form, QP formulation, tasks, limits, backends."""

from .errors import DeadlineExceeded, NoSolution, UnknownSolver
from .pose_error import pose_error

__all__ = [
    "DeadlineExceeded",
    "NoSolution",
    "UnknownSolver",
    "pose_error",
]
