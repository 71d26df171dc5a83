r"""``DiffIK``: differential inverse kinematics as a QP, one call per control step.

One step at configuration ``q`` over ``dt`` solves for the joint displacement
``dq`` (velocity ``v = dq / dt``):

.. math::
   \min_{dq} \; \sum_k \tfrac12 \| W_k (J_k\,dq - \alpha_k e_k) \|^2 + \tfrac12 \lambda \|dq\|^2
   \quad \text{s.t.} \quad \mathrm{lower}(q, dt) \le dq \le \mathrm{upper}(q, dt),

with the tasks' errors and Jacobians (:mod:`qpik.solvers.tasks`), the damping
``lambda`` (:mod:`qpik.solvers.damping`), the limits as bounds
(:mod:`qpik.solvers.limits`), weighted or strict priorities
(:mod:`qpik.solvers.priorities`) and a QP backend
(:mod:`qpik.solvers.backends`). See ``docs/formulation.md``.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from qpik.robots import Robot
from qpik.robots.errors import InvalidInput, UnknownFrame
from qpik.robots.validation import as_vector

from .backends import DEFAULT_SOLVER, make_backend
from .checks import as_dt
from .comparison import compare_with_pseudo_inverse
from .damping import Damping, as_damping
from .kinematics import Kinematics
from .limits import Bounds, ConfigurationLimit, Limit, VelocityLimit
from .priorities import (
    fill_objective,
    group_levels,
    solve_strict,
    solve_weighted,
    stack_residuals,
)
from .problem import BoxBounds, Problem, RelaxedLimit
from .step_result import EvaluatedTask, Mode, StepResult
from .tasks import Task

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


class _Prepared:
    """A step up to the QP: input checked, tasks evaluated, bounds merged, damping chosen."""

    __slots__ = ("damping", "dt", "evaluated", "mode", "outside", "priorities", "problem", "q")

    def __init__(
        self,
        q: np.ndarray,
        dt: float,
        mode: Mode,
        evaluated: tuple[EvaluatedTask, ...],
        priorities: tuple[int, ...],
        problem: Problem,
        outside: tuple[str, ...],
        damping: float,
    ) -> None:
        self.q = q
        self.dt = dt
        self.mode = mode
        self.evaluated = evaluated
        self.priorities = priorities
        self.problem = problem
        self.outside = outside
        self.damping = damping


class DiffIK:
    """Differential IK for one robot, with warm QP workspaces kept between steps.

    Owns, explicitly: the backend (and through it the solvers' workspaces and
    warm starts) and one preallocated joint-space :class:`Problem` whose ``H``
    and ``c`` every step overwrites. Not thread-safe: one ``DiffIK`` per thread,
    like the robot it drives.

    Args:
        robot: The robot.
        solver: Backend name (see :func:`qpik.solvers.backends.available_solvers`);
            default ``"daqp"``, the fastest in ``python -m bench step`` that
            passes every backend test.
        limits: Limits applied at every step (default: the robot's
            :class:`ConfigurationLimit` and :class:`VelocityLimit`); ``[]`` for none.
        damping: A float ``lambda >= 0`` (constant), or a rule from
            :mod:`qpik.solvers.damping` (default ``1e-6``).
        mode: ``"weighted"`` (one QP, costs decide) or ``"strict"`` (a cascade).
        compare: Whether steps also compute the pseudo-inverse comparison.
        solver_options: Settings passed to the backend.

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
    ) -> None:
        if not isinstance(robot, Robot):
            raise InvalidInput("robot", "a qpik.robots.Robot", type(robot).__name__)
        self.robot = robot
        self.backend = make_backend(solver, **(solver_options or {}))
        self.solver = self.backend.name
        if limits is None:
            self.limits: tuple[Limit, ...] = (ConfigurationLimit(robot), VelocityLimit(robot))
        else:
            self.limits = self._check_limits(limits)
        self._names = tuple(limit.name for limit in self.limits)
        self.damping = as_damping(damping)
        self.mode = _check_mode(mode)
        self.compare = bool(compare)
        n = robot.dof
        self._problem = Problem(H=np.zeros((n, n)), c=np.zeros(n))
        self._shape = (n,)
        self._outside_lower = robot.lower - OUTSIDE_TOLERANCE
        self._outside_upper = robot.upper + OUTSIDE_TOLERANCE

    def __repr__(self) -> str:
        return (
            f"DiffIK(robot={self.robot.name!r}, solver={self.solver!r}, mode={self.mode!r}, "
            f"limits={[limit.name for limit in self.limits]}, damping={self.damping!r})"
        )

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
            UnknownFrame: A task names a frame the robot lacks.
            NoSolution: The backend failed; a copy of the problem and its status are attached.
        """
        start = time.perf_counter_ns()
        prepared = self._prepare(q, tasks, dt, limits, velocity_previous, mode)
        problem = prepared.problem
        priorities = prepared.priorities
        top = min(priorities)
        if prepared.mode == "weighted" or top == max(priorities):
            outcome = solve_weighted(
                prepared.evaluated, prepared.damping, problem, self.backend, top
            )
        else:
            levels = group_levels(prepared.evaluated)
            outcome = solve_strict(levels, prepared.damping, problem, self.backend)
        dq = outcome.dq
        box = problem.box
        assert box is not None  # set by _bounds
        result = StepResult(
            velocity=dq / prepared.dt,
            dq=dq,
            q=prepared.q,
            q_next=prepared.q + dq,
            dt=prepared.dt,
            status="recovered" if box.relaxed or prepared.outside else "ok",
            mode=prepared.mode,
            solver=self.solver,
            solver_status=outcome.status,
            iterations=outcome.iterations,
            solve_time_us=outcome.solve_time_us,
            time_us=0.0,
            damping=prepared.damping,
            relaxed_limits=box.relaxed,
            outside_limits=prepared.outside,
            box=box,
            tolerance=self.backend.tolerance,
            evaluated=prepared.evaluated,
            level_solves=outcome.levels,
        )
        if result.status != "ok":
            logger.info(
                "step recovered: outside %s, relaxed %s",
                prepared.outside,
                [(r.joint, r.limit, r.side) for r in box.relaxed],
            )
        if self.compare if compare is None else compare:
            levels = group_levels(prepared.evaluated)
            result.comparison = compare_with_pseudo_inverse(
                self.robot,
                prepared.q,
                prepared.dt,
                [(level.A, level.b) for level in levels],
                prepared.evaluated,
                prepared.damping,
                dq,
                result.active_limits,
            )
        result.time_us = (time.perf_counter_ns() - start) * 1e-3
        return result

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
        solves this problem with only the priority-0 tasks first).
        """
        prepared = self._prepare(q, tasks, dt, limits, velocity_previous, "weighted")
        fill_objective(prepared.problem, prepared.evaluated, prepared.damping)
        return prepared.problem.copy()

    def reset(self) -> None:
        """Drop the backend's workspaces and warm starts."""
        self.backend.reset()

    # -- the step up to the QP ---------------------------------------------------------------

    def _prepare(
        self,
        q: Any,
        tasks: Sequence[Task],
        dt: Any,
        limits: Sequence[Limit] | None,
        velocity_previous: Any,
        mode: Mode | None,
    ) -> _Prepared:
        """Check the input once, evaluate every task, merge the limits, choose the damping."""
        robot = self.robot
        q = self._check_configuration(q)
        dt = as_dt(dt)
        tasks = _check_tasks(tasks)
        chosen_limits = self.limits if limits is None else self._check_limits(limits)
        chosen_mode = self.mode if mode is None else _check_mode(mode)
        v_prev = (
            None
            if velocity_previous is None
            else as_vector(velocity_previous, robot.dof, "velocity_previous")
        )
        kinematics = Kinematics(robot, q)
        dof = robot.dof
        evaluated = tuple([_evaluate(task, kinematics, i, dof) for i, task in enumerate(tasks)])
        priorities = tuple([task.priority for task in tasks])
        problem = self._problem
        self._bounds(problem, q, dt, v_prev, chosen_limits)
        damping = self.damping.constant
        if damping is None:
            top = min(priorities)
            primary = [item.residual() for item in evaluated if item.task.priority == top]
            damping = self.damping.compute(*stack_residuals(primary))
        return _Prepared(
            q=q,
            dt=dt,
            mode=chosen_mode,
            evaluated=evaluated,
            priorities=priorities,
            problem=problem,
            outside=self._outside(q),
            damping=damping if damping > MIN_DAMPING else MIN_DAMPING,
        )

    def _check_configuration(self, q: Any) -> np.ndarray:
        """Return ``q`` checked; a float64 vector of the right size takes the fast path."""
        if (
            type(q) is np.ndarray
            and q.dtype == np.float64
            and q.shape == self._shape
            and math.isfinite(float(np.add.reduce(q)))
        ):
            return q
        return self.robot.check_configuration(q)

    def _check_limits(self, limits: Any) -> tuple[Limit, ...]:
        if isinstance(limits, Limit) or not isinstance(limits, Sequence):
            raise InvalidInput("limits", "a list of Limit objects", type(limits).__name__)
        for index, limit in enumerate(limits):
            if not isinstance(limit, Limit):
                raise InvalidInput(f"limits[{index}]", "a Limit", type(limit).__name__)
            if limit.dof != self.robot.dof:
                raise InvalidInput(
                    f"limits[{index}]", f"a limit for {self.robot.dof} joints", f"{limit.dof}"
                )
        return tuple(limits)

    def _bounds(
        self,
        problem: Problem,
        q: np.ndarray,
        dt: float,
        velocity_previous: np.ndarray | None,
        limits: tuple[Limit, ...],
    ) -> None:
        """Intersect the limits' boxes into ``problem``; relax contradictions.

        ``lower = max_k lower_k``, ``upper = min_k upper_k``; ``problem.box``
        keeps each limit's own box so that an active bound can be named later.
        """
        names = self._names if limits is self.limits else tuple(limit.name for limit in limits)
        if not limits:
            n = self.robot.dof
            lower, upper = np.full(n, -np.inf), np.full(n, np.inf)
            boxes: tuple[Bounds, ...] = ()
        else:
            boxes = tuple([limit.compute_bounds(q, dt, velocity_previous) for limit in limits])
            lower, upper = boxes[0]
            for box in boxes[1:]:
                lower = np.maximum(lower, box.lower)
                upper = np.minimum(upper, box.upper)
        relaxed: tuple[RelaxedLimit, ...] = ()
        if len(boxes) > 1 and (lower > upper).any():
            lower, upper = lower.copy(), upper.copy()
            relaxed = self._relax((lower > upper).nonzero()[0], boxes, limits, lower, upper)
        problem.lower = lower
        problem.upper = upper
        problem.box = BoxBounds(lower, upper, self.robot.joint_names, names, boxes, relaxed)

    def _relax(
        self,
        joints: np.ndarray,
        boxes: tuple[Bounds, ...],
        limits: tuple[Limit, ...],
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

    def _outside(self, q: np.ndarray) -> tuple[str, ...]:
        outside = (q < self._outside_lower) | (q > self._outside_upper)
        if not outside.any():
            return ()
        return tuple(self.robot.joint_names[i] for i in outside.nonzero()[0])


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


def _evaluate(task: Task, kinematics: Kinematics, index: int, dof: int) -> EvaluatedTask:
    """Return the task's error and Jacobian, input errors renamed ``tasks[index].field``."""
    try:
        error, jacobian = task.compute_error_and_jacobian(kinematics)
    except UnknownFrame as exc:
        raise UnknownFrame(exc.name, exc.robot, field=f"tasks[{index}].{exc.field}") from exc
    except InvalidInput as exc:
        raise InvalidInput(f"tasks[{index}].{exc.field}", exc.expected, exc.got) from exc
    if error.ndim != 1 or jacobian.shape != (error.shape[0], dof):
        raise InvalidInput(
            f"tasks[{index}]",
            f"an error (k,) and a Jacobian (k, {dof})",
            f"{error.shape} and {jacobian.shape}",
        )
    cost = task.cost
    if cost.ndim and cost.shape[0] != error.shape[0]:
        raise InvalidInput(
            f"tasks[{index}].cost", f"one float or {error.shape[0]}", f"{cost.shape[0]} floats"
        )
    return EvaluatedTask(task, error, jacobian)
