r"""``DiffIK``: differential inverse kinematics as a QP, one call per control step.

One step at configuration ``q`` over ``dt`` solves for the joint displacement
``dq`` (velocity ``v = dq / dt``):

.. math::
   \min_{dq} \; \sum_k \tfrac12 \| W_k (J_k\,dq - \alpha_k e_k) \|^2 + \tfrac12 \lambda \|dq\|^2
   \quad \text{s.t.} \quad \mathrm{lower}(q, dt) \le dq \le \mathrm{upper}(q, dt),
   \quad G(q, dt)\, dq \le h(q, dt),

with the tasks' errors and Jacobians (:mod:`qpik.solvers.tasks`), the damping
``lambda`` (:mod:`qpik.solvers.damping`), the box limits as bounds and the row
limits as rows ``G dq <= h`` (:mod:`qpik.solvers.limits`), weighted or strict priorities
(:mod:`qpik.solvers.priorities`) and a QP backend
(:mod:`qpik.solvers.backends`). See ``docs/formulation.md``.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any, NamedTuple

import numpy as np
from qpik.robots import Obstacle, PairDistance, PinocchioRobot, Robot
from qpik.robots.errors import InvalidInput, UnknownFrame
from qpik.robots.obstacles import obstacle_label

from . import kernel as kernels
from .backends import DEFAULT_SOLVER, make_backend
from .checks import as_dt, as_float_vector
from .closed_form import NullSpaceChain
from .comparison import (
    VIOLATION_TOLERANCE,
    Comparison,
    PseudoInverseAnswer,
    compare_with_pseudo_inverse,
)
from .damping import Damping, ErrorAdaptiveDamping, SingularValueDamping, as_damping
from .errors import NoSolution
from .kinematics import Kinematics
from .levels import AnswerErrors, EvaluatedTask, Level, LevelSolve
from .limits import (
    AccelerationLimit,
    Bounds,
    BoxLimit,
    BrakingLimit,
    CollisionLimit,
    ConfigurationLimit,
    FrameVelocityLimit,
    Limit,
    RowLimit,
    VelocityLimit,
)
from .limits.collision_limit import STILL_ROW, VERIFY_MARGIN, VERIFY_SLACK, CollisionRows
from .limits.frame_velocity_limit import FACES
from .limits.limit import Constraint
from .priorities import Outcome, solve_strict, solve_weighted
from .problem import BoxBounds, Problem, RelaxedLimit
from .step_result import InequalityRows, Mode, StepResult
from .step_workspace import Layout, StepWorkspace
from .tasks import FrameTask, JointLimitTask, PostureTask, Task
from .tasks.posture_task import identity

logger = logging.getLogger(__name__)

#: Damping used when none is given: small against any task's scale, yet enough
#: to keep ``H`` well conditioned when a redundant arm has only a frame task.
DEFAULT_DAMPING = 1e-6

#: Damping never goes below this: with a task of fewer rows than joints ``H`` is
#: singular without it, and DAQP's Cholesky factorisation needs
#: ``cond(H) = sigma_max^2 / lambda`` well inside double precision.
MIN_DAMPING = 1e-9

#: A joint further than this outside its range counts as outside [rad or m].
OUTSIDE_TOLERANCE = 1e-9

_MODES = ("weighted", "strict")

_FLOAT64 = np.dtype(np.float64)

#: ``any`` of a small boolean array without ``ndarray.any``'s Python-level wrapper.
_any = np.logical_or.reduce


class DiffIK:
    """Differential IK for one robot, with warm QP workspaces kept between steps.

    Owns, explicitly: the backend (and through it the solvers' workspaces and
    warm starts) and one preallocated joint-space :class:`Problem` whose ``H``,
    ``c``, bounds and rows every step overwrites. Not thread-safe: one ``DiffIK`` per thread,
    like the robot it drives.

    Args:
        robot: The robot.
        solver: Backend name (see :func:`qpik.solvers.backends.available_solvers`);
            default ``"daqp"``, the fastest in ``python -m bench step`` that
            passes every backend test.
        limits: Limits applied at every step (default: the robot's
            :class:`ConfigurationLimit` and :class:`VelocityLimit`); ``[]`` for none.
            Box limits become bounds, row limits rows (:mod:`qpik.solvers.limits`).
        damping: A float ``lambda >= 0`` (constant), or a rule from
            :mod:`qpik.solvers.damping` (default ``1e-6``).
        mode: ``"weighted"`` (one QP, costs decide) or ``"strict"`` (a cascade).
        compare: Whether steps also compute the pseudo-inverse comparison.
        solver_options: Settings passed to the backend.
        kernel: ``"compiled"`` or ``"python"`` (:mod:`qpik.solvers.kernel`); None
            takes the compiled one wherever it runs (a Pinocchio robot, solver
            ``"daqp"``). The compiled kernel takes the steps it covers (frame,
            posture and joint-limit tasks, box limits, a constant damping, one
            priority level or weighted mode) and leaves every other step to the
            Python one.

    Raises:
        UnknownSolver: The solver is unknown or not installed.
        InvalidInput: Another malformed argument.
    """

    def __init__(
        self,
        robot: Robot,
        solver: str = DEFAULT_SOLVER,
        *,
        limits: Sequence[Limit] | None = None,
        damping: float | Damping = DEFAULT_DAMPING,
        mode: Mode = "weighted",
        compare: bool = True,
        solver_options: dict[str, Any] | None = None,
        kernel: str | None = None,
    ) -> None:
        if not isinstance(robot, Robot):
            raise InvalidInput("robot", "a qpik.robots.Robot", type(robot).__name__)
        self.robot = robot
        self.backend = make_backend(solver, **(solver_options or {}))
        self.solver = self.backend.name
        if limits is None:
            limits = (ConfigurationLimit(robot), VelocityLimit(robot))
        self.limits = limits  # the setter checks them and splits boxes from rows
        self.damping = damping  # the setter checks and converts
        self.mode = _check_mode(mode)
        self.compare = bool(compare)
        n = robot.dof
        self._workspace = StepWorkspace(n)
        self._dof = n
        self._shape = (n,)
        self._outside_lower = (robot.lower - OUTSIDE_TOLERANCE).tolist()
        self._outside_upper = (robot.upper + OUTSIDE_TOLERANCE).tolist()
        self._joints = range(n)
        self._checked_tasks: tuple[Task, ...] = ()
        self._frame_ids: dict[str, int] = {}  # each task frame's id, looked up once
        self.kernel = kernels.choose(kernel, robot, self.solver)
        if self.kernel == "compiled":
            # The kernel's copy of the model takes ~2 ms to make: here, not in a first
            # step that a control loop (a servo session at 500 Hz) would then miss.
            kernels.arm(robot)
        self._plan: _KernelPlan | None = None  # the compiled kernel's set-up for _checked_tasks

    def __repr__(self) -> str:
        return (
            f"DiffIK(robot={self.robot.name!r}, solver={self.solver!r}, mode={self.mode!r}, "
            f"limits={[limit.name for limit in self.limits]}, damping={self.damping!r})"
        )

    @property
    def limits(self) -> tuple[Limit, ...]:
        """The limits of every step (a list may be assigned: it is checked)."""
        return self._limits

    @limits.setter
    def limits(self, value: Sequence[Limit]) -> None:
        self._split = self._check_limits(value)  # box limits, and row limits with their index
        self._limits = tuple(value)
        self._names = tuple(limit.name for limit in self._split[0])

    @property
    def damping(self) -> Damping:
        """The damping rule (a float or a rule may be assigned: it is checked)."""
        return self._damping

    @damping.setter
    def damping(self, value: float | Damping) -> None:
        self._damping = as_damping(value)
        self._constant_damping = self._damping.constant

    # -- public API --------------------------------------------------------------------------

    def step(
        self,
        q: Any,
        tasks: Sequence[Task],
        dt: Any,
        *,
        limits: Sequence[Limit] | None = None,
        velocity_previous: Any = None,
        mode: Mode | None = None,
        compare: bool | None = None,
    ) -> StepResult:
        """Solve one step: the joint velocity that best serves ``tasks`` within the limits.

        Args:
            q: Current configuration (n,) [rad or m].
            tasks: The tasks (at least one).
            dt: Step duration [s], > 0.
            limits: Limits for this step instead of the constructor's.
            velocity_previous: Previous joint velocity (n,) [rad/s], for an
                :class:`AccelerationLimit` (None: at rest).
            mode: ``"weighted"`` or ``"strict"`` for this step.
            compare: Whether to compute the pseudo-inverse comparison this step.

        Returns:
            The :class:`StepResult`.

        Raises:
            InvalidInput: Malformed input (the field is named, e.g. ``tasks[1].target``).
            UnknownFrame: A task or a limit names a frame the robot lacks.
            NoSolution: The backend failed, or the rows contradict each other or
                the bounds; a copy of the problem and its status are attached.
        """
        start = time.perf_counter_ns()
        checked = self._check_input(q, tasks, dt, limits, velocity_previous)
        if self.kernel == "compiled":
            result = self._step_compiled(start, checked, mode, compare)
            if result is not None:
                return result
        q, dt, evaluated, layout, damping, outside, inequalities, collision = self._prepare(checked)
        chosen_mode = self.mode if mode is None else _check_mode(mode)
        workspace = self._workspace
        levels = layout.levels
        comparing = self.compare if compare is None else compare
        strict = chosen_mode == "strict" and len(levels) > 1
        # The levels' SVDs, made when first needed and shared by the cascade and the
        # comparison (none when neither runs: the plain weighted step needs no SVD).
        chain = NullSpaceChain(layout.matrices) if strict or comparing else None
        try:
            outcome = self._solve(strict, levels, layout, damping, chain)
        except NoSolution:
            held = None if collision is None else CollisionLimit.held(collision)
            if held is None or held.constraint.h is None or inequalities is None:
                raise
            # The pairs below the minimum distance cannot all separate within the
            # other limits: hold them instead, which dq = 0 satisfies.
            logger.info("step: collision recovery infeasible, pairs held")
            collision = held
            inequalities = inequalities.with_block(held.limit.name, held.constraint.h)
            workspace.problem.h = inequalities.h
            outcome = self._solve(strict, levels, layout, damping, chain)
        box = workspace.problem.box
        assert box is not None  # set by _bounds
        relaxed = box.relaxed
        dq = outcome.dq
        scale = 1.0
        if collision is not None and collision.pairs:
            scale = collision.limit.verify(collision, q, dq)
            if scale != 1.0:
                logger.info("step shortened to %g of the QP's answer by the true distances", scale)
                dq = dq * scale
        # Shared with the comparison, whose answer joins the same products; a step
        # without one makes its own when a report is first read (StepResult._errors).
        answer_errors = None
        if chain is not None and comparing:
            answer_errors = AnswerErrors(evaluated, self._dof)
            answer_errors.add(dq)
        # A start in collision is reported like one outside the position limits:
        # its rows let the overlapping pairs separate, never close further.
        colliding = collision is not None and any([pair.distance < 0.0 for pair in collision.pairs])
        result = StepResult(
            velocity=dq / dt,
            dq=dq,
            q=q,
            q_next=q + dq,
            dt=dt,
            status="recovered" if relaxed or outside or colliding else "ok",
            mode=chosen_mode,
            solver=self.solver,
            solver_status=outcome.status,
            iterations=outcome.iterations,
            solve_time_us=outcome.solve_time_us,
            time_us=0.0,
            damping=damping,
            relaxed_limits=relaxed,
            outside_limits=outside,
            box=box,
            tolerance=self.backend.tolerance,
            evaluated=evaluated,
            level_solves=outcome.levels,
            inequalities=inequalities,
            collision_rows=collision,
            collision_scale=scale,
            answer_errors=answer_errors,
        )
        if relaxed or outside:
            _log_recovered(outside, relaxed)
        if chain is not None and comparing:
            self._compare(
                result, chain, levels, None if collision is None else collision.limit, answer_errors
            )
        if chain is not None and chain.has_svd(0):
            result.primary_singular_values = chain.svd(0).s
        result.time_us = (time.perf_counter_ns() - start) * 1e-3
        return result

    def _compare(
        self,
        result: StepResult,
        chain: NullSpaceChain,
        levels: tuple[Level, ...],
        collision: CollisionLimit | None,
        answer_errors: AnswerErrors | None,
    ) -> None:
        """Attach the pseudo-inverse comparison of ``result`` (the levels' SVDs in ``chain``)."""
        result.comparison = compare_with_pseudo_inverse(
            result,
            chain,
            [level.b for level in levels],
            self.robot,
            [level.members for level in levels],
            collision,
            answer_errors,
        )

    def _solve(
        self,
        strict: bool,
        levels: tuple[Level, ...],
        layout: Layout,
        damping: float,
        chain: NullSpaceChain | None,
    ) -> Outcome:
        """Solve the step's problem (in the workspace): the cascade, or one weighted QP."""
        if chain is not None and strict:
            return solve_strict(levels, damping, self._workspace, self.backend, chain)
        return solve_weighted(self._workspace, layout.weighted, damping, self.backend)

    def build(
        self,
        q: Any,
        tasks: Sequence[Task],
        dt: Any,
        *,
        limits: Sequence[Limit] | None = None,
        velocity_previous: Any = None,
    ) -> Problem:
        """Return the weighted QP of a step (a copy that owns its arrays), without solving it.

        Every task is included, weighted by its cost (in strict mode, ``step``
        solves this problem with only the priority-0 tasks first); the row
        limits' rows are ``G, h`` (None when none gave rows).
        """
        checked = self._check_input(q, tasks, dt, limits, velocity_previous)
        _, _, _, layout, damping, _, _, _ = self._prepare(checked)
        return self._workspace.fill(layout.A, layout.b, damping).copy()

    def reset(self) -> None:
        """Drop the backend's workspaces and warm starts (and the compiled kernel's)."""
        self.backend.reset()
        if self._plan is not None:
            self._plan.kernel.reset()

    # -- the compiled kernel's step ----------------------------------------------------------

    def _step_compiled(
        self, start: int, checked: _Input, mode: Mode | None, compare: bool | None
    ) -> StepResult | None:
        """The step on the compiled kernel, or None when it does not cover it.

        The kernel computes what :meth:`_prepare`, :meth:`_solve` and the
        comparison do for the tasks and limits :meth:`_kernel_plan` covers, with
        a damping rule of this module's, weighted or strict; the result, its
        reports and the comparison are built from its numbers as the Python step
        builds them from its own. A step it declines (bad input, contradicting
        limits, a failed QP) goes to the Python step, which raises, relaxes or
        recovers as it always does.
        """
        robot = self.robot
        q, outside, dt, tasks, box_limits, row_limits, v_prev = checked
        chosen_mode = self.mode if mode is None else _check_mode(mode)
        damping = self._constant_damping
        rule = None
        if damping is None:  # the kernel computes the rule's damping on the primary tasks
            rule = _kernel_damping_rule(self._damping)
            if rule is None:
                return None
            damping = 0.0
        priorities = tuple([task.priority for task in tasks])
        one_level = min(priorities) == max(priorities)
        plan = self._kernel_plan(tasks, box_limits, row_limits)
        if plan is None:
            return None
        speeds = [limit.face_speed for limit in plan.speed_limits] if plan.speed_limits else None
        n = self._dof
        damping = damping if damping > MIN_DAMPING else MIN_DAMPING
        box: BoxBounds | None = None
        if plan.own_bounds:
            given: tuple[np.ndarray | None, np.ndarray | None] = (None, None)
        else:  # other box limits: intersected (and relaxed) here, one implementation for all
            problem = self._workspace.problem
            self._bounds(problem, q, dt, v_prev, box_limits)
            box = problem.box
            given = (problem.lower, problem.upper)
        # The collision limit's scene: the kernel measures its pairs near q, makes their
        # rows and checks the answer against the true distances.
        collision = plan.collision
        settings = None
        if collision is not None:
            settings = plan.collision_settings()
            if settings is None:
                return None
        # solve_time_us times the whole kernel call: its kinematics and tasks come with the QP.
        solve_start = time.perf_counter_ns()
        comparing = self.compare if compare is None else compare
        # Several levels: each level's tasks' indices, for the cascade in strict mode, a
        # damping rule (the primary tasks') and the comparison (its recursion). On one
        # level the pseudo-inverse answer is the QP's unconstrained minimiser, from H's
        # Cholesky; the kernel reports on either answer with the step.
        levels = None if one_level else plan.levels(priorities)
        strict = chosen_mode == "strict" and not one_level
        code, motion, errors, jacobians, bounds, report, cascade, damping, rows = plan.kernel.step(
            q, dt, damping, tasks, *given, v_prev, comparing, levels, strict, rule, speeds, settings
        )
        solve_time_us = (time.perf_counter_ns() - solve_start) * 1e-3
        if code < 0:  # the Python step decides: bad input, contradicting limits, a failed QP
            if code not in _KERNEL_DECLINES:
                logger.info("step: the compiled kernel's QP returned %d; Python solves", code)
                plan.kernel.reset()
            return None
        iterations = code
        # Views of the kernel's one array (src/module.cpp); indexing costs a third of unpacking.
        dq, velocity, q_next = motion[0], motion[1], motion[2]
        inequalities = None
        collision_rows = None
        colliding = False
        if rows is not None:
            G, h, kept, measured = rows
            count = 0 if kept is None else kept.count(True)
            inequalities = plan.inequalities(G, h, speeds, count)
            if collision is not None:
                constraint = Constraint(G[-count:], h[-count:]) if count else Constraint()
                collision_rows = CollisionRows._made_later(
                    collision, plan.pairs_maker(kept, measured), constraint
                )
                # A start in collision is reported as the Python step reports it.
                colliding = count > 0 and bool((measured[2][kept] < 0.0).any())
        elif collision is not None:
            collision_rows = CollisionRows(collision, (), Constraint())
        if box is None:
            # Each limit's own box for the report: the configuration limit's as the kernel
            # computed it, the velocity limit's (kept per dt) from the limit.
            boxes = tuple([Bounds(bounds[row], bounds[row + 1]) for row in plan.box_rows])
            box = BoxBounds(bounds[0], bounds[1], robot.joint_names, plan.names, boxes, ())
        relaxed = box.relaxed
        eye = identity(n)  # a posture's Jacobian, shared and read-only as the task's own
        evaluated = tuple(
            [
                EvaluatedTask(task, error, eye if jacobian is None else jacobian)
                for task, error, jacobian in zip(tasks, errors, jacobians)  # noqa: B905 (sizes checked)
            ]
        )
        top_singular_values = None
        if cascade is None:
            level_solves: tuple[LevelSolve, ...] = (
                LevelSolve(min(priorities), plan.members, n, "solved", iterations, solve_time_us),
            )
        else:
            assert levels is not None  # a cascade has several levels
            outcomes, top_singular_values = cascade
            level_solves = tuple(
                [
                    LevelSolve(
                        priorities[members[0]],
                        members,
                        freedom,
                        "solved" if freedom else "no freedom left",
                        level_iterations,
                        level_time_us,
                    )
                    for members, (freedom, level_iterations, level_time_us) in zip(
                        levels,
                        outcomes,
                        strict=True,
                    )
                ]
            )
        answer_errors = None
        singular_values = None
        if report is not None:
            (
                pinv_motion,
                difference,
                predicted,
                residuals,
                singular_values,
                within_limits,
                free_within_limits,
                top_values,
            ) = report
            if top_values is not None:  # several levels: A_0's values, as the chain's SVD
                top_singular_values = top_values
            free, free_velocity, free_q_next = pinv_motion[0], pinv_motion[1], pinv_motion[2]
            answer_errors = AnswerErrors(evaluated, n, (predicted, residuals))
            answer_errors.add(dq)
        elif comparing:
            answer_errors = AnswerErrors(evaluated, n)
            answer_errors.add(dq)
        result = StepResult(
            velocity=velocity,
            dq=dq,
            q=q,
            q_next=q_next,
            dt=dt,
            status="recovered" if relaxed or outside or colliding else "ok",
            mode=chosen_mode,
            solver=self.solver,
            solver_status="solved",
            iterations=iterations,
            solve_time_us=solve_time_us,
            time_us=0.0,
            damping=damping,
            relaxed_limits=relaxed,
            outside_limits=outside,
            box=box,
            tolerance=self.backend.tolerance,
            evaluated=evaluated,
            level_solves=level_solves,
            inequalities=inequalities,
            collision_rows=collision_rows,
            collision_scale=1.0,
            answer_errors=answer_errors,
            primary_singular_values=top_singular_values,
            jacobian_singular_values=singular_values,
        )
        if relaxed or outside:
            _log_recovered(outside, relaxed)
        if report is not None:
            assert answer_errors is not None  # made with the report's numbers above
            pinv = PseudoInverseAnswer(
                robot,
                evaluated,
                free,
                free_velocity,
                free_q_next,
                (plan.members,) if levels is None else levels,
                top_values,
                collision,
                answer_errors=answer_errors,
                within_limits=free_within_limits,
            )
            result.comparison = Comparison(
                pinv, difference, result, robot, answer_errors, within_limits
            )
        elif comparing:
            sizes = tuple([item.error.shape[0] for item in evaluated])
            layout = self._workspace.stack(evaluated, sizes, priorities)
            chain = NullSpaceChain(layout.matrices)
            self._compare(result, chain, layout.levels, collision, answer_errors)
            if chain.has_svd(0):
                result.primary_singular_values = chain.svd(0).s
        result.time_us = (time.perf_counter_ns() - start) * 1e-3
        return result

    def _kernel_plan(
        self,
        tasks: Sequence[Task],
        box_limits: tuple[BoxLimit, ...],
        row_limits: tuple[tuple[int, RowLimit], ...],
    ) -> _KernelPlan | None:
        """The compiled kernel's set-up for ``tasks`` and the limits; None if not covered.

        Covered: every task a :class:`FrameTask`, a :class:`PostureTask` or a
        :class:`JointLimitTask`, every row limit a :class:`FrameVelocityLimit`
        but for a :class:`CollisionLimit` as the last (the classes themselves, not
        subclasses, whose numbers the kernel would not know). With at most one
        :class:`ConfigurationLimit` and one
        :class:`VelocityLimit` as the box limits the kernel computes the bounds
        itself; with any other box limit among them the step computes (and
        relaxes) them as the Python step does and hands them over. Made once per
        list of tasks and limits.
        """
        plan = self._plan
        if (
            plan is not None
            and plan.tasks == tuple(tasks)
            and plan.limits == box_limits
            and plan.row_limits == row_limits
            and plan.same_frames(tasks)
        ):
            return plan
        speed_limits: list[FrameVelocityLimit] = []
        collision: CollisionLimit | None = None
        for _, row_limit in row_limits:
            # The kernel stacks the collision rows after the speed limits': the order
            # DiffIK._rows stacks them in when the collision limit comes last.
            if type(row_limit) is CollisionLimit and row_limit is row_limits[-1][1]:
                assert isinstance(row_limit, CollisionLimit)
                collision = row_limit
            elif type(row_limit) is FrameVelocityLimit:
                assert isinstance(row_limit, FrameVelocityLimit)
                speed_limits.append(row_limit)
            else:
                return None
        # The box limits the kernel computes, at most one of each kind (the classes
        # themselves), in the order of its rows of own boxes (StepKernel::bounds).
        own: dict[type, BoxLimit] = {}
        for limit in box_limits:
            kind = type(limit)
            if kind not in _KERNEL_BOX_KINDS or kind in own:
                own = {}
                break
            own[kind] = limit
        own_bounds = bool(own) or not box_limits
        present: list[type] = [kind for kind in _KERNEL_BOX_KINDS if kind in own]
        box_rows = (
            tuple([2 + 2 * present.index(type(limit)) for limit in box_limits]) if own else ()
        )
        configuration = own.get(ConfigurationLimit)
        velocity = own.get(VelocityLimit)
        acceleration = own.get(AccelerationLimit)
        braking = own.get(BrakingLimit)
        assert configuration is None or isinstance(configuration, ConfigurationLimit)
        assert velocity is None or isinstance(velocity, VelocityLimit)
        assert acceleration is None or isinstance(acceleration, AccelerationLimit)
        assert braking is None or isinstance(braking, BrakingLimit)
        frame_ids = []
        for index, task in enumerate(tasks):
            task_kind = type(task)
            if task_kind is FrameTask:
                assert isinstance(task, FrameTask)
                frame_id = self._frame_ids.get(task.frame)
                if frame_id is None:
                    try:
                        frame_id = self.robot.frame_id(task.frame, field="frame")
                    except UnknownFrame as exc:
                        raise UnknownFrame(
                            exc.name, exc.robot, field=f"tasks[{index}].{exc.field}"
                        ) from exc
                    self._frame_ids[task.frame] = frame_id
                frame_ids.append(frame_id)
            elif task_kind is PostureTask:
                frame_ids.append(_KERNEL_POSTURE)
            elif task_kind is JointLimitTask:
                frame_ids.append(_KERNEL_JOINT_LIMIT)
            else:
                return None
        assert kernels.compiled is not None and isinstance(self.robot, PinocchioRobot)
        robot = self.robot
        kernel = kernels.compiled.StepKernel(
            kernels.arm(robot),
            frame_ids,
            (robot.lower, robot.upper, robot.velocity_limit, VIOLATION_TOLERANCE),
            None
            if configuration is None
            else (
                configuration.gain,
                configuration.gain * configuration.lower,
                configuration.gain * configuration.upper,
            ),
            None if velocity is None else velocity.velocity_limit,
            None if acceleration is None else acceleration.acceleration_limit,
            None if braking is None else (braking.lower, braking.upper, braking.acceleration_limit),
            [robot.frame_id(limit.frame, field="frame") for limit in speed_limits],
        )
        names = tuple([limit.name for limit in box_limits])
        self._plan = plan = _KernelPlan(
            tuple(tasks),
            box_limits,
            row_limits,
            tuple(speed_limits),
            collision,
            names,
            box_rows,
            kernel,
            own_bounds,
        )
        return plan

    # -- the step up to the QP ---------------------------------------------------------------

    def _check_input(
        self,
        q: Any,
        tasks: Any,
        dt: Any,
        limits: Sequence[Limit] | None,
        velocity_previous: Any,
    ) -> _Input:
        """Check a step's input once, for whichever kernel then computes the step."""
        q, outside = self._check_configuration(q)
        if type(dt) is not float or not 0.0 < dt < math.inf:
            dt = as_dt(dt)
        tasks = self._check_tasks(tasks)
        box_limits, row_limits = self._split if limits is None else self._check_limits(limits)
        v_prev = (
            None
            if velocity_previous is None
            else as_float_vector(velocity_previous, self._dof, "velocity_previous")
        )
        return _Input(q, outside, dt, tasks, box_limits, row_limits, v_prev)

    def _prepare(
        self, checked: _Input
    ) -> tuple[
        np.ndarray,
        float,
        tuple[EvaluatedTask, ...],
        Layout,
        float,
        tuple[str, ...],
        InequalityRows | None,
        CollisionRows | None,
    ]:
        """Evaluate and stack every task, merge the limits, choose the damping.

        Returns ``(q, dt, evaluated, layout, damping, outside, inequalities,
        collision)``: the stacked residual is in ``layout`` (the workspace's
        buffers), the bounds and rows in the workspace problem, ``inequalities``
        names the rows (None when there are none) and ``collision`` holds the
        collision limit's pairs (None without a :class:`CollisionLimit`).
        """
        robot = self.robot
        q, outside, dt, tasks, box_limits, row_limits, v_prev = checked
        kinematics = Kinematics(robot, q, self._frame_ids)
        dof = self._dof
        evaluated, rows = _evaluate_all(tasks, kinematics, dof)
        layout = self._workspace.stack(evaluated, rows, tuple([task.priority for task in tasks]))
        problem = self._workspace.problem
        self._bounds(problem, q, dt, v_prev, box_limits)
        inequalities, collision = (
            self._rows(kinematics, dt, v_prev, row_limits) if row_limits else (None, None)
        )
        if inequalities is not None:
            problem.G, problem.h = inequalities.G, inequalities.h
        elif problem.G is not None:  # the reused problem must not keep an earlier step's rows
            problem.G = problem.h = None
        damping = self._constant_damping
        if damping is None:
            top = layout.levels[0]
            damping = self._damping.compute(top.A, top.b)
        return (
            q,
            dt,
            evaluated,
            layout,
            damping if damping > MIN_DAMPING else MIN_DAMPING,
            outside,
            inequalities,
            collision,
        )

    def _check_tasks(self, tasks: Any) -> Sequence[Task]:
        """Return ``tasks`` checked; the same tasks as the previous step's pass at once.

        "The same": a list or tuple of the very objects the last step checked, in
        order (``Task`` compares by identity), as a control loop or the service's
        task cache hands them over at every tick.
        """
        kind = type(tasks)
        if (kind is tuple or kind is list) and tuple(tasks) == self._checked_tasks:
            return tasks
        checked = _check_tasks(tasks)
        self._checked_tasks = tuple(checked)
        return checked

    def _check_limits(
        self, limits: Any
    ) -> tuple[tuple[BoxLimit, ...], tuple[tuple[int, RowLimit], ...]]:
        """Return the box limits and the row limits (each with its index in ``limits``)."""
        if isinstance(limits, Limit) or not isinstance(limits, Sequence):
            raise InvalidInput("limits", "a list of Limit objects", type(limits).__name__)
        boxes: list[BoxLimit] = []
        rows: list[tuple[int, RowLimit]] = []
        collision: int | None = None
        for index, limit in enumerate(limits):
            if isinstance(limit, CollisionLimit):
                if collision is not None:
                    raise InvalidInput(
                        f"limits[{index}]",
                        f"one CollisionLimit (limits[{collision}] is one; give it every obstacle)",
                        "a second",
                    )
                collision = index
            if isinstance(limit, BoxLimit):
                boxes.append(limit)
            elif isinstance(limit, RowLimit):
                rows.append((index, limit))
            else:
                raise InvalidInput(
                    f"limits[{index}]", "a BoxLimit or a RowLimit", type(limit).__name__
                )
            if limit.dof != self.robot.dof:
                raise InvalidInput(
                    f"limits[{index}]", f"a limit for {self.robot.dof} joints", f"{limit.dof}"
                )
        return tuple(boxes), tuple(rows)

    def _rows(
        self,
        kinematics: Kinematics,
        dt: float,
        velocity_previous: np.ndarray | None,
        limits: tuple[tuple[int, RowLimit], ...],
    ) -> tuple[InequalityRows | None, CollisionRows | None]:
        """Return the row limits' rows stacked, each block named after its limit.

        The rows are None when every row limit is inactive this step; the
        collision limit's rows come with their pairs (None without one).

        Raises:
            InvalidInput: A limit's rows are malformed (named ``limits[i]``).
            UnknownFrame: A limit names a frame the robot lacks.
        """
        n = self._dof
        Gs: list[np.ndarray] = []
        hs: list[np.ndarray] = []
        names: list[str] = []
        stops: list[int] = []
        collision: CollisionRows | None = None
        for index, limit in limits:
            try:
                if isinstance(limit, CollisionLimit):  # its pairs name its rows in the report
                    collision = limit.compute_rows(kinematics, dt)
                    G, h = collision.constraint
                else:
                    G, h = limit.compute_constraint(kinematics, dt, velocity_previous)
            except UnknownFrame as exc:
                raise UnknownFrame(
                    exc.name, exc.robot, field=f"limits[{index}].{exc.field}"
                ) from exc
            if G is None or G.shape[0] == 0:  # inactive: no rows this step
                continue
            if G.ndim != 2 or G.shape[1] != n or h is None or h.shape != (G.shape[0],):
                got = f"{G.shape} and {None if h is None else h.shape}"
                raise InvalidInput(f"limits[{index}]", f"rows G (m, {n}) and h (m,)", got)
            Gs.append(G)
            hs.append(h)
            names.append(limit.name)
            stops.append(G.shape[0] + (stops[-1] if stops else 0))
        if not Gs:
            return None, collision
        if len(Gs) == 1:
            return InequalityRows(Gs[0], hs[0], tuple(names), tuple(stops)), collision
        rows = InequalityRows(np.vstack(Gs), np.concatenate(hs), tuple(names), tuple(stops))
        return rows, collision

    def _bounds(
        self,
        problem: Problem,
        q: np.ndarray,
        dt: float,
        velocity_previous: np.ndarray | None,
        limits: tuple[BoxLimit, ...],
    ) -> None:
        """Intersect the box limits' boxes into ``problem``; relax contradictions.

        ``lower = max_k lower_k``, ``upper = min_k upper_k``; ``problem.box``
        keeps each limit's own box so that an active bound can be named later.
        """
        names = self._names if limits is self._split[0] else tuple(limit.name for limit in limits)
        if not limits:
            n = self.robot.dof
            lower, upper = np.full(n, -np.inf), np.full(n, np.inf)
            boxes: tuple[Bounds, ...] = ()
        else:
            boxes = tuple([limit.compute_bounds(q, dt, velocity_previous) for limit in limits])
            lower, upper = boxes[0]
            for box in boxes[1:]:  # the default pair: one pass
                lower = np.maximum(lower, box.lower)
                upper = np.minimum(upper, box.upper)
        relaxed: tuple[RelaxedLimit, ...] = ()
        if len(boxes) > 1 and _any(lower > upper):
            lower, upper = lower.copy(), upper.copy()
            relaxed = self._relax((lower > upper).nonzero()[0], boxes, limits, lower, upper)
        problem.lower = lower
        problem.upper = upper
        problem.box = BoxBounds(lower, upper, self.robot.joint_names, names, boxes, relaxed)

    def _relax(
        self,
        joints: np.ndarray,
        boxes: tuple[Bounds, ...],
        limits: tuple[BoxLimit, ...],
        lower: np.ndarray,
        upper: np.ndarray,
    ) -> tuple[RelaxedLimit, ...]:
        """Meet contradicting limits on each joint, relaxing the softer just enough.

        Starting from the hardest limit's interval, each softer limit is
        intersected in turn; where it does not meet the current interval, the
        end of the interval nearest to it is used (the softer limit moves by
        the least amount that makes the two meet). Writes ``lower``, ``upper``.
        """
        order = sorted(range(len(limits)), key=lambda k: -limits[k].hardness)
        relaxed: list[RelaxedLimit] = []
        for i in joints:
            joint = self.robot.joint_names[i]
            lo, hi = float(boxes[order[0]].lower[i]), float(boxes[order[0]].upper[i])
            for k in order[1:]:
                l_k, u_k = float(boxes[k].lower[i]), float(boxes[k].upper[i])
                if u_k < lo:
                    relaxed.append(RelaxedLimit(joint, limits[k].name, "upper", u_k, lo, lo - u_k))
                    hi = lo
                elif l_k > hi:
                    relaxed.append(RelaxedLimit(joint, limits[k].name, "lower", l_k, hi, l_k - hi))
                    lo = hi
                else:
                    lo, hi = max(lo, l_k), min(hi, u_k)
            lower[i], upper[i] = lo, hi
        return tuple(relaxed)

    def _check_configuration(self, q: Any) -> tuple[np.ndarray, tuple[str, ...]]:
        """Return ``q`` checked and the joints outside their limits (by ``OUTSIDE_TOLERANCE``).

        One pass over Python floats does both for a float64 vector (for a handful
        of joints it is cheaper than the numpy calls of the vectorised tests):
        the sum is finite only if every entry is, and the chained comparison
        fails outside the range. Anything else takes the robot's full check.
        """
        if not (
            type(q) is np.ndarray
            and q.dtype is _FLOAT64
            and q.shape == self._shape
            and math.isfinite(sum(values := q.tolist()))
        ):
            q = self.robot.check_configuration(q)
            values = q.tolist()
        for x, lo, hi in zip(values, self._outside_lower, self._outside_upper, strict=True):
            if not lo <= x <= hi:
                break
        else:
            return q, ()  # the usual case: one pass that stops at nothing
        outside = [
            i
            for i, x, lo, hi in zip(
                self._joints, values, self._outside_lower, self._outside_upper, strict=True
            )
            if not lo <= x <= hi
        ]
        return q, tuple(self.robot.joint_names[i] for i in outside)


class _Input(NamedTuple):
    """A step's input as :meth:`DiffIK._check_input` checked it."""

    q: np.ndarray
    outside: tuple[str, ...]
    dt: float
    tasks: Sequence[Task]
    box_limits: tuple[BoxLimit, ...]
    row_limits: tuple[tuple[int, RowLimit], ...]
    velocity_previous: np.ndarray | None


class _KernelPlan:
    """The compiled kernel's step for one list of tasks and limits."""

    __slots__ = (
        "_labels",
        "_levels",
        "_names",
        "_obstacles",
        "_priorities",
        "box_rows",
        "collision",
        "frames",
        "kernel",
        "limits",
        "members",
        "names",
        "own_bounds",
        "robot",
        "row_limits",
        "speed_limits",
        "tasks",
    )

    def __init__(
        self,
        tasks: tuple[Task, ...],
        limits: tuple[BoxLimit, ...],
        row_limits: tuple[tuple[int, RowLimit], ...],
        speed_limits: tuple[FrameVelocityLimit, ...],
        collision: CollisionLimit | None,
        names: tuple[str, ...],
        box_rows: tuple[int, ...],
        kernel: Any,
        own_bounds: bool,
    ) -> None:
        self.own_bounds = own_bounds  # whether the kernel computes the bounds itself
        self.row_limits = row_limits  # as DiffIK._check_limits gave them
        # The same limits, whose rows the kernel computes: the collision limit's from the
        # pairs measured here (collision_pairs).
        self.speed_limits = speed_limits
        self.collision = collision
        self.robot = collision.robot if collision is not None else None
        self._names: tuple[str, ...] = ()  # each robot geometry's link
        self._labels: tuple[str, ...] = ()  # each obstacle's label
        self._obstacles: tuple[Obstacle, ...] | None = None  # the labels' obstacles
        self.tasks = tasks
        self.members = tuple(range(len(tasks)))
        self.limits = limits
        self.names = names
        # Per box limit (order given), the row of its own lower bounds in the kernel's
        # bounds array (the upper ones the next), when the kernel computes them.
        self.box_rows = box_rows
        self.kernel = kernel
        self.frames = tuple([getattr(task, "frame", None) for task in tasks])
        self._priorities: tuple[int, ...] = ()
        self._levels: tuple[tuple[int, ...], ...] = ()

    def levels(self, priorities: tuple[int, ...]) -> tuple[tuple[int, ...], ...]:
        """Per priority level, highest first, its tasks' indices (order given)."""
        if priorities != self._priorities:
            self._levels = tuple(
                [
                    tuple([k for k, p in enumerate(priorities) if p == level])
                    for level in sorted(set(priorities))
                ]
            )
            self._priorities = priorities
        return self._levels

    def inequalities(
        self, G: np.ndarray, h: np.ndarray, speeds: list[float] | None, collision_rows: int
    ) -> InequalityRows | None:
        """The kernel's rows, named as ``DiffIK._rows`` names them (None: no rows)."""
        names: list[str] = []
        stops: list[int] = []
        for limit, speed in zip(self.speed_limits, speeds or (), strict=True):
            if speed != math.inf:
                names.append(limit.name)
                stops.append(FACES * len(names))
        if collision_rows:
            assert self.collision is not None
            names.append(self.collision.name)
            stops.append((stops[-1] if stops else 0) + collision_rows)
        return InequalityRows(G, h, tuple(names), tuple(stops)) if names else None

    def collision_settings(self) -> tuple[Any, ...] | None:
        """The collision limit as the kernel takes it (src/module.cpp step), or None.

        None when the robot's geometry has a shape the kernel does not build.
        """
        limit, robot = self.collision, self.robot
        assert limit is not None and isinstance(robot, PinocchioRobot)  # the kernel's robots
        scene = kernels.collision_scene(robot, limit.obstacles)
        if scene is None:
            return None
        if limit.obstacles is not self._obstacles:
            self._names = robot.collision_workspace().model.geometry_links
            self._labels = tuple(
                [obstacle_label(item, k) for k, item in enumerate(limit.obstacles)]
            )
            self._obstacles = limit.obstacles
        return (
            scene,
            limit.gain,
            limit.minimum_distance,
            limit.recovery_speed,
            STILL_ROW,
            limit.detection_distance,
            limit.self_collision,
            VERIFY_MARGIN,
            VERIFY_SLACK,
        )

    def pairs_maker(
        self, kept: list[bool], measured: tuple[Any, ...]
    ) -> Callable[[], tuple[PairDistance, ...]]:
        """What makes the pairs the kernel measured and kept a row for, when first read.

        They are named as the limit names them now: they may be made after later steps.
        """
        return partial(_kept_pairs, self._names, self._labels, kept, measured)

    def same_frames(self, tasks: Sequence[Task]) -> bool:
        """Whether each frame task still names the frame the kernel was set up for."""
        frames = [getattr(task, "frame", None) for task in tasks]
        return frames == list(self.frames)


def _kept_pairs(
    names: tuple[str, ...],
    labels: tuple[str, ...],
    kept: list[bool],
    measured: tuple[Any, ...],
) -> tuple[PairDistance, ...]:
    """The pairs of ``measured`` (src/module.cpp pairs_tuple) that ``kept`` keeps.

    ``names``: each robot geometry's link; ``labels``: each obstacle's label.
    """
    geometry_a, other, distance, point_a, point_b, normal = measured
    return tuple(
        [
            PairDistance(
                names[geometry_a[i]],
                names[other[i]] if other[i] >= 0 else labels[-1 - other[i]],
                float(distance[i]),
                point_a[i],
                point_b[i],
                normal[i],
            )
            for i, keep in enumerate(kept)
            if keep
        ]
    )


def _kernel_damping_rule(damping: Damping) -> tuple[int, float, float, float] | None:
    """The compiled kernel's form of a damping rule (src/step.hpp DampingRule), or None.

    The rules it knows are these classes themselves (not subclasses, whose
    ``compute`` it would not know).
    """
    kind = type(damping)
    if kind is ErrorAdaptiveDamping:
        assert isinstance(damping, ErrorAdaptiveDamping)
        return (1, damping.scale, damping.base, MIN_DAMPING)
    if kind is SingularValueDamping:
        assert isinstance(damping, SingularValueDamping)
        return (2, damping.rule.epsilon, damping.rule.lambda_max, MIN_DAMPING)
    return None


#: The compiled kernel's answers that hand a step to the Python one without a
#: failure: a task's data that does not fit (the Python step names the field), box
#: limits that contradict each other on a joint (the Python step relaxes them),
#: rows that no point within the bounds meets (the Python step holds the recovering pairs),
#: and an answer the true distances shorten (the Python step scales it).
_KERNEL_DECLINES = (-3, -4, -7, -8)

#: The box limits the kernel computes, in the order of its rows of own boxes.
_KERNEL_BOX_KINDS = (ConfigurationLimit, VelocityLimit, AccelerationLimit, BrakingLimit)

#: The kernel's task kinds besides a frame id (solvers/kernel/src/step.hpp).
_KERNEL_POSTURE = -1
_KERNEL_JOINT_LIMIT = -2


def _log_recovered(outside: tuple[str, ...], relaxed: tuple[RelaxedLimit, ...]) -> None:
    """Log a step that started outside its limits or relaxed contradicting ones."""
    logger.info(
        "step recovered: outside %s, relaxed %s",
        outside,
        [(r.joint, r.limit, r.side) for r in relaxed],
    )


def _check_mode(mode: Any) -> Mode:
    if mode not in _MODES:
        raise InvalidInput("mode", f"one of {list(_MODES)}", repr(mode))
    return mode


def _check_tasks(tasks: Any) -> Sequence[Task]:
    if isinstance(tasks, Task):
        return (tasks,)
    if type(tasks) not in (list, tuple) and (
        not isinstance(tasks, Sequence) or isinstance(tasks, (str, bytes))
    ):
        raise InvalidInput("tasks", "a non-empty list of Task objects", type(tasks).__name__)
    if not tasks:
        raise InvalidInput("tasks", "a non-empty list of Task objects", "an empty list")
    for index, task in enumerate(tasks):
        if not isinstance(task, Task):
            raise InvalidInput(f"tasks[{index}]", "a Task", type(task).__name__)
    return tasks


def _evaluate_all(
    tasks: Sequence[Task], kinematics: Kinematics, dof: int
) -> tuple[tuple[EvaluatedTask, ...], tuple[int, ...]]:
    """Return every task's error and Jacobian, checked, and each task's number of rows.

    Every task's output is checked: an error (k,), a Jacobian (k, n) and a cost
    that fits k (a few comparisons a task). Input errors are renamed ``tasks[i].field``.
    """
    evaluated = []
    rows = []
    for index, task in enumerate(tasks):
        try:
            error, jacobian = task.compute_error_and_jacobian(kinematics)
        except UnknownFrame as exc:
            raise UnknownFrame(exc.name, exc.robot, field=f"tasks[{index}].{exc.field}") from exc
        except InvalidInput as exc:
            raise InvalidInput(f"tasks[{index}].{exc.field}", exc.expected, exc.got) from exc
        k = error.shape[0]
        evaluated.append(EvaluatedTask(task, error, jacobian))
        rows.append(k)
        if error.ndim != 1 or jacobian.shape != (k, dof):
            raise InvalidInput(
                f"tasks[{index}]",
                f"an error (k,) and a Jacobian (k, {dof})",
                f"{error.shape} and {jacobian.shape}",
            )
        cost = task.cost
        if cost.ndim and cost.shape[0] != k:
            raise InvalidInput(
                f"tasks[{index}].cost", f"one float or {k}", f"{cost.shape[0]} floats"
            )
    return tuple(evaluated), tuple(rows)
