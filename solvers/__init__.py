"""Differential inverse kinematics: closed form, QP formulation, tasks, limits, backends."""

from . import closed_form, secondary
from .closed_form import (
    AdaptiveDamping,
    ClosedFormResult,
    PrioritizedResult,
    SingularValueFilter,
)
from .errors import DeadlineExceeded, NoSolution, UnknownSolver
from .pose_error import pose_error

__all__ = [
    "AdaptiveDamping",
    "ClosedFormResult",
    "DeadlineExceeded",
    "NoSolution",
    "PrioritizedResult",
    "SingularValueFilter",
    "UnknownSolver",
    "closed_form",
    "pose_error",
    "secondary",
]
