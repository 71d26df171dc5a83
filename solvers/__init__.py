"""Differential inverse kinematics: closed form, QP formulation, tasks, limits, backends."""

from . import backends, closed_form, kernel, limits, secondary, tasks
from .backends import available_solvers
from .closed_form import (
    AdaptiveDamping,
    ClosedFormResult,
    PrioritizedResult,
    SingularValueFilter,
)
from .comparison import Comparison, LimitViolation, PseudoInverseAnswer
from .damping import ConstantDamping, Damping, ErrorAdaptiveDamping, SingularValueDamping
from .diff_ik import DiffIK
from .errors import DeadlineExceeded, NoSolution, UnknownSolver
from .ik_solution import IKSolution
from .iterative_ik import iterative_ik
from .limits import (
    AccelerationLimit,
    BoxLimit,
    BrakingLimit,
    CollisionCheck,
    CollisionLimit,
    CollisionReport,
    ConfigurationLimit,
    Constraint,
    FrameVelocityLimit,
    Limit,
    RowLimit,
    VelocityLimit,
)
from .pose_error import pose_error
from .position_ik import solve_ik
from .problem import ActiveLimit, Problem, RelaxedLimit
from .step_result import (
    ActiveRows,
    InequalityRows,
    LevelReport,
    SingularityReport,
    StepResult,
    TaskReport,
)
from .tasks import (
    FrameTask,
    JointLimitTask,
    ManipulabilityTask,
    PostureTask,
    RelativeFrameTask,
    Task,
)

__all__ = [
    "AccelerationLimit",
    "ActiveLimit",
    "ActiveRows",
    "AdaptiveDamping",
    "BoxLimit",
    "BrakingLimit",
    "ClosedFormResult",
    "CollisionCheck",
    "CollisionLimit",
    "CollisionReport",
    "Comparison",
    "ConfigurationLimit",
    "ConstantDamping",
    "Constraint",
    "Damping",
    "DeadlineExceeded",
    "DiffIK",
    "ErrorAdaptiveDamping",
    "FrameTask",
    "FrameVelocityLimit",
    "IKSolution",
    "InequalityRows",
    "JointLimitTask",
    "LevelReport",
    "Limit",
    "LimitViolation",
    "ManipulabilityTask",
    "NoSolution",
    "PostureTask",
    "PrioritizedResult",
    "Problem",
    "PseudoInverseAnswer",
    "RelativeFrameTask",
    "RelaxedLimit",
    "RowLimit",
    "SingularValueDamping",
    "SingularValueFilter",
    "SingularityReport",
    "StepResult",
    "Task",
    "TaskReport",
    "UnknownSolver",
    "VelocityLimit",
    "available_solvers",
    "backends",
    "closed_form",
    "iterative_ik",
    "kernel",
    "limits",
    "pose_error",
    "secondary",
    "solve_ik",
    "tasks",
]
