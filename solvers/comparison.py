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
import weakref
from collections.abc import Sequence
from typing import NamedTuple, Protocol

import numpy as np
from qpik.robots import Robot

from . import closed_form
from .lazy_property import lazy_property
from .levels import AnswerErrors, EvaluatedTask
from .limits.collision_limit import CollisionCheck, CollisionLimit
from .problem import ActiveLimit, BoxBounds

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


class QPAnswer(Protocol):
    """What the comparison reads of the QP's step (a :class:`~qpik.solvers.StepResult`)."""

    q: np.ndarray
    dq: np.ndarray
    dt: float
    damping: float
    velocity: np.ndarray
    q_next: np.ndarray
    evaluated: tuple[EvaluatedTask, ...]
    box: BoxBounds
    tolerance: float

    @property
    def active_limits(self) -> tuple[ActiveLimit, ...]:
        """The bounds the answer touches."""
        ...


#: The column of the QP's answer in a step's :class:`~qpik.solvers.levels.AnswerErrors`
#: (0 is ``dq = 0``); ``StepResult.ANSWER``.
QP_ANSWER = 1


class PseudoInverseAnswer:
    """The closed-form answer for the step's tasks (treat as read-only).

    ``task_errors``, ``limit_violations`` and ``residuals`` are computed on first
    access, from the tasks' own errors and Jacobians (not the step's workspace).

    Attributes:
        velocity: Joint velocity (n,) [rad/s].
        dq: Joint displacement (n,) [rad].
        q_next: ``q + dq`` (n,).
        task_errors: Per task (order given), ``||e - J dq||`` predicted after the step.
        limit_violations: Where it breaks the robot's position or velocity limits.
        residuals: Per priority level, ``||A_p dq - b_p||`` [cost].
        collision: The distances at ``q_next`` within the step's collision limit's
            detection distance, and the pairs it would make overlap (None
            when the step has no :class:`~qpik.solvers.CollisionLimit`).
        top_singular_values: The singular values of the priority-0 level's stacked
            weighted Jacobian ``A_0`` (descending), from the SVD the closed form
            computed for its null space; None when it needed none (one level only).
    """

    def __init__(
        self,
        robot: Robot,
        evaluated: Sequence[EvaluatedTask],
        dq: np.ndarray,
        velocity: np.ndarray,
        q_next: np.ndarray,
        members: Sequence[Sequence[int]] | None = None,
        top_singular_values: np.ndarray | None = None,
        collision_limit: CollisionLimit | None = None,
        answer_errors: AnswerErrors | None = None,
        within_limits: bool = False,
    ) -> None:
        """Hold the answer; ``within_limits`` says whether the caller checked it.

        True when the caller found that the answer breaks no limit by more than
        :data:`VIOLATION_TOLERANCE` (the compiled kernel checks it with its step):
        then ``limit_violations`` is ``()`` without its pass over the joints.
        """
        if within_limits:
            self.limit_violations = ()
        self._robot = robot
        if answer_errors is None:
            answer_errors = AnswerErrors(evaluated, dq.shape[0])
        self._answer_errors = answer_errors
        self._column = answer_errors.add(dq)
        self._collision_limit = collision_limit
        self._evaluated = evaluated
        self._members = members  # per level, its tasks' indices in ``evaluated``; None: one
        self.dq = dq
        self.velocity = velocity
        self.q_next = q_next
        self.top_singular_values = top_singular_values

    def __repr__(self) -> str:
        return f"PseudoInverseAnswer(velocity={self.velocity!r}, residuals={self.residuals!r})"

    @lazy_property
    def task_errors(self) -> tuple[float, ...]:
        """Per task (order given), ``||e - J dq||`` over the rows with non-zero cost."""
        return self._answer_errors.predicted_errors(self._column)

    @lazy_property
    def limit_violations(self) -> tuple[LimitViolation, ...]:
        """Where ``q_next`` leaves the position range or ``velocity`` the velocity limit."""
        return limit_violations(self._robot, self.q_next, self.velocity)

    @lazy_property
    def collision(self) -> CollisionCheck | None:
        """Where the pseudo-inverse step would take the bodies (one distance query)."""
        limit = self._collision_limit
        return None if limit is None else limit.check(self.q_next)

    @lazy_property
    def residuals(self) -> tuple[float, ...]:
        """Per priority level, ``sqrt(sum_k ||W_k (J_k dq - alpha_k e_k)||^2)`` over its tasks."""
        members = self._members
        levels = [range(len(self._evaluated))] if members is None else members
        errors, column = self._answer_errors, self._column
        return tuple([errors.residual_norm(level, column) for level in levels])


class Comparison:
    """The QP answer of a step against the pseudo-inverse answer (treat as read-only).

    Everything but ``pinv`` and ``velocity_difference`` is computed on first
    access, from the step's own data (the same numbers its ``StepResult`` reports).

    Attributes:
        pinv: The pseudo-inverse answer.
        velocity_difference: ``||v_qp - v_pinv||`` [rad/s].
        qp_task_errors: Per task, the QP's predicted error after the step.
        qp_limit_violations: Where the QP breaks a limit (empty, to solver tolerance).
        active_constraints: The QP bounds that are active.
    """

    def __init__(
        self,
        pinv: PseudoInverseAnswer,
        velocity_difference: float,
        result: QPAnswer,
        robot: Robot,
        answer_errors: AnswerErrors,
        qp_within_limits: bool = False,
    ) -> None:
        """Hold both answers; ``qp_within_limits``: as the pinv answer's ``within_limits``.

        ``answer_errors``: the step's, with the QP's answer in column :data:`QP_ANSWER`.
        """
        if qp_within_limits:
            self.qp_limit_violations = ()
        self.pinv = pinv
        self.velocity_difference = velocity_difference
        # The step's result holds this comparison: a strong reference back would make a
        # cycle, which only the garbage collector frees (its pauses came every few dozen
        # compared steps). The QP's numbers are kept instead, and the result, while it
        # lives, lends its active limits so they are found once.
        self._result = weakref.ref(result)
        self._answer_errors = answer_errors
        self._q_next, self._velocity = result.q_next, result.velocity
        self._box, self._dq, self._tolerance = result.box, result.dq, result.tolerance
        self._robot = robot

    def __repr__(self) -> str:
        return f"Comparison(velocity_difference={self.velocity_difference!r}, pinv={self.pinv!r})"

    @lazy_property
    def qp_task_errors(self) -> tuple[float, ...]:
        """Per task, the QP's predicted error (the step's ``TaskReport.error_after``)."""
        return self._answer_errors.predicted_errors(QP_ANSWER)

    @lazy_property
    def qp_limit_violations(self) -> tuple[LimitViolation, ...]:
        """Where the QP's answer breaks a robot limit (empty, to solver tolerance)."""
        return limit_violations(self._robot, self._q_next, self._velocity)

    @lazy_property
    def active_constraints(self) -> tuple[ActiveLimit, ...]:
        """The QP bounds that are active (the step's ``active_limits``)."""
        result = self._result()
        if result is not None:
            return result.active_limits
        return self._box.active(self._dq, self._tolerance)


def limit_violations(
    robot: Robot, q_next: np.ndarray, velocity: np.ndarray, tolerance: float = VIOLATION_TOLERANCE
) -> tuple[LimitViolation, ...]:
    """Return where ``q_next`` leaves ``[lower, upper]`` or ``|velocity|`` exceeds the limit.

    One pass over Python floats (for a handful of joints cheaper than the numpy
    calls of a vectorised test; the excesses are the same IEEE differences). The
    order: position below, above, then velocity below, above, each in joint order.
    """
    names = robot.joint_names
    position_low: list[LimitViolation] = []
    position_high: list[LimitViolation] = []
    velocity_low: list[LimitViolation] = []
    velocity_high: list[LimitViolation] = []
    for i, (x, v, lo, hi, v_max) in enumerate(
        zip(
            q_next.tolist(),
            velocity.tolist(),
            robot.lower.tolist(),
            robot.upper.tolist(),
            robot.velocity_limit.tolist(),
            strict=True,
        )
    ):
        if lo - x > tolerance:
            position_low.append(LimitViolation(names[i], "position", "lower", x, lo, lo - x))
        if x - hi > tolerance:
            position_high.append(LimitViolation(names[i], "position", "upper", x, hi, x - hi))
        if -v_max - v > tolerance:
            velocity_low.append(
                LimitViolation(names[i], "velocity", "lower", v, -v_max, -v_max - v)
            )
        if v - v_max > tolerance:
            velocity_high.append(LimitViolation(names[i], "velocity", "upper", v, v_max, v - v_max))
    if not (position_low or position_high or velocity_low or velocity_high):
        return ()
    return (*position_low, *position_high, *velocity_low, *velocity_high)


def compare_with_pseudo_inverse(
    result: QPAnswer,
    chain: closed_form.NullSpaceChain,
    targets: Sequence[np.ndarray],
    robot: Robot,
    members: Sequence[Sequence[int]] | None = None,
    collision_limit: CollisionLimit | None = None,
    answer_errors: AnswerErrors | None = None,
) -> Comparison:
    """Solve a step's tasks by pseudo-inverse and set the answer beside the QP's.

    Only ``dq`` (and what costs one vector operation: the velocity, ``q_next``,
    the velocity difference) is computed here; every other report waits for
    its first reading and reads the tasks' own arrays, never the levels.

    Args:
        result: The QP step (its configuration, duration, damping, tasks and answer).
        chain: The step's levels ``A_p`` and their SVDs, highest first (those the
            strict cascade computed are reused); they may be the step's
            workspace: they are read here, not later.
        targets: Per level, the stacked ``b_p``.
        robot: The robot (joint names, limits).
        members: Per level, the indices (in ``result.evaluated``) of its tasks;
            None: every task is in the one level.
        collision_limit: The step's collision limit, whose distances the
            answer's ``collision`` reports (None: the step has none).
        answer_errors: The step's :class:`~qpik.solvers.levels.AnswerErrors`, to
            which the pseudo-inverse's answer is added (None: its own).
    """
    if answer_errors is None:
        answer_errors = AnswerErrors(result.evaluated, result.dq.shape[0])
        answer_errors.add(result.dq)  # column QP_ANSWER
    dq, _ = closed_form.prioritized_dq(chain, targets, math.sqrt(result.damping))
    spectrum = chain.svd(0).s if chain.has_svd(0) else None
    velocity = dq / result.dt
    pinv = PseudoInverseAnswer(
        robot,
        result.evaluated,
        dq,
        velocity,
        result.q + dq,
        members,
        spectrum,
        collision_limit,
        answer_errors,
    )
    difference = result.velocity - velocity
    return Comparison(
        pinv, math.sqrt(float(difference @ difference)), result, robot, answer_errors
    )
