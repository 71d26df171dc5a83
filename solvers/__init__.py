"""Differential inverse kinematics: closed form, QP formulation, tasks, limits, backends."""

from . import closed_form, secondary
from .closed_form import (
    AdaptiveDamping,
    ClosedFormResult,
    PrioritizedResult,
    SingularValueFilter,
)
from .errors import DeadlineExceeded, NoSolution, UnknownSolver
from .iterative_ik import IKResult, iterative_ik
from .pose_error import pose_error

__all__ = [
    "AdaptiveDamping",
    "ClosedFormResult",
    "DeadlineExceeded",
    "IKResult",
    "NoSolution",
    "PrioritizedResult",
    "SingularValueFilter",
    "UnknownSolver",
    "closed_form",
    "iterative_ik",
    "pose_error",
    "secondary",
]
