r"""The QP answer next to the closed-form pseudo-inverse answer to the same tasks.

For the same tasks, priorities and damping, the closed form is the recursive
null-space projection of :func:`qpik.solvers.closed_form.solve_prioritized`:
the priority-0 tasks stacked by damped pseudo-inverse, each lower level
through the null-space projector of the higher ones, with closed-form damping
``sqrt(lambda)`` (the QP's ``1/2 lambda ||dq||^2`` is the closed form's
``lambda_cf^2 ||dq||^2``). It ignores every limit; :class:`Comparison` says
where that matters: the joints where its answer leaves the position range or
exceeds the velocity limit, and by how much.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from qpik.robots import Robot

from . import closed_form
from .problem import ActiveLimit
from .step_result import EvaluatedTask

#: Violations smaller than this are not reported [rad, rad/s].
VIOLATION_TOLERANCE = 1e-6


class LimitViolation(NamedTuple):
    """A joint that an answer takes beyond one of the robot's limits.

    Attributes:
        joint: Joint name.
        limit: ``"position"`` (of ``q_next``) or ``"velocity"``.
        side: ``"lower"`` or ``"upper"``.
        value: The offending position [rad] or velocity [rad/s].
        bound: The limit it breaks (same unit).
        amount: ``|value - bound|`` (same unit).
    """

    joint: str
    limit: str
    side: str
    value: float
    bound: float
    amount: float


@dataclass(frozen=True)
class PseudoInverseAnswer:
    """The closed-form answer for the step's tasks.

    Attributes:
        velocity: Joint velocity (n,) [rad/s].
        dq: Joint displacement (n,) [rad].
        q_next: ``q + dq`` (n,).
        task_errors: Per task (order given), ``||e - J dq||`` predicted after the step.
        limit_violations: Where it breaks the robot's position or velocity limits.
        residuals: Per priority level, ``||A_p dq - b_p||`` [cost].
    """

    velocity: np.ndarray
    dq: np.ndarray
    q_next: np.ndarray
    task_errors: tuple[float, ...]
    limit_violations: tuple[LimitViolation, ...]
    residuals: tuple[float, ...]


@dataclass(frozen=True)
class Comparison:
    """The QP answer of a step against the pseudo-inverse answer.

    Attributes:
        pinv: The pseudo-inverse answer.
        velocity_difference: ``||v_qp - v_pinv||`` [rad/s].
        qp_task_errors: Per task, the QP's predicted error after the step.
        qp_limit_violations: Where the QP breaks a limit (empty, to solver tolerance).
        active_constraints: The QP bounds that are active.
    """

    pinv: PseudoInverseAnswer
    velocity_difference: float
    qp_task_errors: tuple[float, ...]
    qp_limit_violations: tuple[LimitViolation, ...]
    active_constraints: tuple[ActiveLimit, ...]


def limit_violations(
    robot: Robot, q_next: np.ndarray, velocity: np.ndarray, tolerance: float = VIOLATION_TOLERANCE
) -> tuple[LimitViolation, ...]:
    """Return where ``q_next`` leaves ``[lower, upper]`` or ``|velocity|`` exceeds the limit.

    One vectorised test first (``max(lower - q, q - upper, |v| - v_max) <= tolerance``
    is the usual answer, an empty tuple); the violations are itemised only when there are any.
    """
    lower, upper, v_max = robot.lower, robot.upper, robot.velocity_limit
    position = np.maximum(lower - q_next, q_next - upper)
    speed = np.abs(velocity) - v_max
    if float(position.max()) <= tolerance and float(speed.max()) <= tolerance:
        return ()
    # Rows: position below, above; velocity below, above (the order of the report).
    excess = np.array([lower - q_next, q_next - upper, -v_max - velocity, velocity - v_max])
    n = q_next.shape[0]
    sides = (
        ("position", "lower", q_next, lower),
        ("position", "upper", q_next, upper),
        ("velocity", "lower", velocity, -v_max),
        ("velocity", "upper", velocity, v_max),
    )
    found = []
    for flat in np.flatnonzero(excess > tolerance).tolist():
        row, i = divmod(flat, n)
        limit, side, value, bound = sides[row]
        found.append(
            LimitViolation(
                robot.joint_names[i],
                limit,
                side,
                float(value[i]),
                float(bound[i]),
                float(excess[row, i]),
            )
        )
    return tuple(found)


def pseudo_inverse_step(
    levels: Sequence[tuple[np.ndarray, np.ndarray]], damping: float
) -> closed_form.PrioritizedResult:
    """Return the closed-form prioritized answer for the QP levels ``(A_p, b_p)``.

    The levels come from a step, already checked (float64, finite, one column
    count), so this calls :func:`closed_form.solve_prioritized_checked`: the
    same recursion as :func:`closed_form.solve_prioritized`, one SVD per level,
    without re-validating them.

    Args:
        levels: Per priority level, highest first, the stacked ``(A_p, b_p)``.
        damping: The QP damping ``lambda``; the closed form gets ``sqrt(lambda)``.
    """
    return closed_form.solve_prioritized_checked(levels, damping=math.sqrt(damping))


def compare_with_pseudo_inverse(
    robot: Robot,
    q: np.ndarray,
    dt: float,
    levels: Sequence[tuple[np.ndarray, np.ndarray]],
    evaluated: Sequence[EvaluatedTask],
    damping: float,
    dq_qp: np.ndarray,
    active: tuple[ActiveLimit, ...],
    qp_task_errors: tuple[float, ...] | None = None,
) -> Comparison:
    """Solve the step's tasks by pseudo-inverse and set the answer beside the QP's.

    Args:
        robot: The robot (joint names, limits).
        q: Start configuration (n,).
        dt: Step duration [s].
        levels: Per priority level, highest first, the stacked ``(A_p, b_p)``
            (checked arrays: the step's own, see :func:`pseudo_inverse_step`).
        evaluated: Each task's error and Jacobian at ``q``.
        damping: The QP damping ``lambda``.
        dq_qp: The QP's displacement (n,).
        active: The QP's active bounds.
        qp_task_errors: The QP's predicted error per task, when the caller has
            them already (the step's ``TaskReport.error_after``); else computed.
    """
    answer = pseudo_inverse_step(levels, damping)
    dq = answer.dq
    velocity = dq / dt
    q_next = q + dq
    velocity_qp = dq_qp / dt
    pinv = PseudoInverseAnswer(
        velocity=velocity,
        dq=dq,
        q_next=q_next,
        task_errors=tuple([item.predicted_error(dq) for item in evaluated]),
        limit_violations=limit_violations(robot, q_next, velocity),
        residuals=answer.residuals,
    )
    if qp_task_errors is None:
        qp_task_errors = tuple([item.predicted_error(dq_qp) for item in evaluated])
    difference = velocity_qp - velocity
    return Comparison(
        pinv=pinv,
        velocity_difference=math.sqrt(float(difference @ difference)),
        qp_task_errors=qp_task_errors,
        qp_limit_violations=limit_violations(robot, q + dq_qp, velocity_qp),
        active_constraints=active,
    )
