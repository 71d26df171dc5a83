"""The ``step`` request: tasks, limits and damping from JSON into the solvers' own objects.

Every field is checked here or by the solver classes it builds; errors of a
task's constructor are renamed ``tasks[i].<field>`` so that the reply names
the exact place. Defaults (``docs/protocol.md`` lists them too): the robot's
position and velocity limits, the solvers' default damping, ``weighted``
priorities, the solvers' default QP backend, and the pseudo-inverse
comparison on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np
from qpik.robots import Robot
from qpik.robots.errors import InvalidInput, UnknownFrame
from qpik.robots.validation import as_vector
from qpik.solvers import (
    AccelerationLimit,
    ConfigurationLimit,
    ConstantDamping,
    Damping,
    ErrorAdaptiveDamping,
    FrameTask,
    JointLimitTask,
    Limit,
    ManipulabilityTask,
    PostureTask,
    RelativeFrameTask,
    SingularValueDamping,
    Task,
    VelocityLimit,
)
from qpik.solvers.backends import DEFAULT_SOLVER
from qpik.solvers.diff_ik import DEFAULT_DAMPING

from .codec import check_numbers, pose_from_json
from .protocol import MAX_TASKS, check_fields, configuration, frame_name

#: Priority modes, the protocol's ``priorities``.
PRIORITIES = ("weighted", "strict")

#: Fields every task may carry beside its own.
_COMMON_TASK_FIELDS = ("type", "gain", "priority", "name")

#: Task fields that take JSON numbers only (beside the number ``target`` of some types).
_NUMERIC_TASK_FIELDS = ("gain", "priority", "cost", "position_cost", "orientation_cost", "margin")

#: Task types whose ``target`` is numbers (the others' is a pose).
_NUMERIC_TARGETS = ("posture", "manipulability")


@dataclass(frozen=True)
class StepRequest:
    """A checked ``step`` request.

    Attributes:
        q: Configuration [rad or m].
        dt: Step duration [s] (checked > 0 by the solver).
        tasks: The tasks, built.
        limits: The limits of this step, or None for the default (position and velocity).
        velocity_previous: Previous joint velocity [rad/s] (acceleration limit), or None.
        damping: The damping rule.
        mode: ``"weighted"`` or ``"strict"``.
        solver: QP backend name.
        compare: Whether to compute the pseudo-inverse comparison.
    """

    q: np.ndarray
    dt: Any
    tasks: tuple[Task, ...]
    limits: tuple[Limit, ...] | None
    velocity_previous: np.ndarray | None
    damping: Damping
    mode: str
    solver: str
    compare: bool


def _renamed(at: str, build: Callable[[], Task]) -> Task:
    """Build a task, naming its fields ``<at>.<field>`` in any error of its constructor."""
    try:
        return build()
    except UnknownFrame as exc:
        if (exc.field or "").startswith(at):
            raise
        raise UnknownFrame(exc.name, exc.robot, field=f"{at}.{exc.field}") from exc
    except InvalidInput as exc:
        if (exc.field or "").startswith(at):
            raise
        raise InvalidInput(f"{at}.{exc.field}", exc.expected, exc.got) from exc


def _common(task: dict[str, Any]) -> dict[str, Any]:
    return {k: task[k] for k in ("gain", "priority", "name") if k in task}


def _frame_task(robot: Robot, task: dict[str, Any], at: str) -> Task:
    check_fields(
        task,
        (*_COMMON_TASK_FIELDS, "frame", "target", "position_cost", "orientation_cost"),
        ("target",),
        at,
    )
    frame = frame_name(robot, task.get("frame"), f"{at}.frame")
    costs = {k: task[k] for k in ("position_cost", "orientation_cost") if k in task}
    target = pose_from_json(task["target"], f"{at}.target")
    return FrameTask(frame, target, **costs, **_common(task))


def _relative_frame_task(robot: Robot, task: dict[str, Any], at: str) -> Task:
    allowed = (*_COMMON_TASK_FIELDS, "frame", "root", "target", "position_cost", "orientation_cost")
    check_fields(task, allowed, ("frame", "root", "target"), at)
    frame = frame_name(robot, task["frame"], f"{at}.frame")
    root = frame_name(robot, task["root"], f"{at}.root")
    costs = {k: task[k] for k in ("position_cost", "orientation_cost") if k in task}
    target = pose_from_json(task["target"], f"{at}.target")
    return RelativeFrameTask(frame, root, target, **costs, **_common(task))


def _posture_task(robot: Robot, task: dict[str, Any], at: str) -> Task:
    check_fields(task, (*_COMMON_TASK_FIELDS, "target", "cost"), ("target",), at)
    # PostureTask checks the values, and the step their number (as tasks[i].target).
    options = {k: task[k] for k in ("cost",) if k in task}
    return PostureTask(task["target"], **options, **_common(task))


def _joint_limit_task(robot: Robot, task: dict[str, Any], at: str) -> Task:
    check_fields(task, (*_COMMON_TASK_FIELDS, "cost", "margin"), (), at)
    return JointLimitTask(**{k: task[k] for k in ("cost", "margin") if k in task}, **_common(task))


def _manipulability_task(robot: Robot, task: dict[str, Any], at: str) -> Task:
    allowed = (*_COMMON_TASK_FIELDS, "frame", "target", "part", "cost", "one_sided")
    check_fields(task, allowed, ("target",), at)
    frame = frame_name(robot, task.get("frame"), f"{at}.frame")
    one_sided = task.get("one_sided", True)
    if not isinstance(one_sided, bool):
        raise InvalidInput(f"{at}.one_sided", "true or false", repr(one_sided))
    options = {k: task[k] for k in ("part", "cost") if k in task}
    return ManipulabilityTask(
        frame, task["target"], one_sided=one_sided, **options, **_common(task)
    )


#: Task builders by the protocol's ``type``.
TASK_TYPES: dict[str, Callable[[Robot, dict[str, Any], str], Task]] = {
    "frame": _frame_task,
    "posture": _posture_task,
    "relative_frame": _relative_frame_task,
    "joint_limit": _joint_limit_task,
    "manipulability": _manipulability_task,
}

#: Task types whose pose ``target`` is not part of a cached task's key: it is checked
#: and set (``set_target``) at every request, since it changes at every control tick.
_RETARGETED = ("frame", "relative_frame")

#: Most tasks a :class:`TaskCache` keeps.
TASK_CACHE_SIZE = 256


class TaskCache:
    """The tasks built for earlier ``step`` requests of one robot, by the fields they came from.

    A control loop sends the same tasks at every tick, only the frame targets
    change. Building a task checks every option again in the solvers'
    constructors (costs, gain, priority, name: 15 to 20 us a task); a cached task
    skips them and, for a frame or relative frame task, gets the request's target
    (parsed and checked as always) through ``set_target``. The key is the task's
    fields, each value with its type (``1`` and ``1.0`` are one key only where
    every solver check reads them alike: inside the lists of numbers), without
    that target. Only tasks that were built without an error are kept, so a key
    found stands for fields that passed every check. A task holds no state of
    its own besides its options and target, so reusing one changes no answer.

    Not thread-safe: a robot's cache is used under its lock, like its solvers.

    Args:
        capacity: Most tasks kept; the oldest goes when a new one comes.
    """

    def __init__(self, capacity: int = TASK_CACHE_SIZE) -> None:
        self.capacity = capacity
        self._tasks: dict[tuple[Any, ...], Task] = {}

    def __len__(self) -> int:
        return len(self._tasks)

    def build(self, robot: Robot, task: dict[str, Any], at: str) -> Task:
        """Return the task of ``task`` (its ``type`` checked), cached or built and kept."""
        kind = task["type"]
        retarget = kind in _RETARGETED
        key = _cache_key(task, "target" if retarget else None)
        cached = None if key is None else self._tasks.get(key)
        if cached is None or (retarget and "target" not in task):
            built = _renamed(at, partial(TASK_TYPES[kind], robot, task, at))
            if key is not None:
                if len(self._tasks) >= self.capacity:
                    del self._tasks[next(iter(self._tasks))]
                self._tasks[key] = built
            return built
        if retarget:
            target = pose_from_json(task["target"], f"{at}.target")
            assert isinstance(cached, (FrameTask, RelativeFrameTask))  # _RETARGETED's classes
            _renamed(at, partial(_retargeted, cached, target))
        return cached


def _retargeted(task: FrameTask | RelativeFrameTask, target: np.ndarray) -> Task:
    task.set_target(target)
    return task


def _cache_key(task: dict[str, Any], skip: str | None) -> tuple[Any, ...] | None:
    """Return ``task``'s fields (but ``skip``) with their types, or None if they do not hash."""
    key = tuple(
        [
            (name, type(value), tuple(value) if type(value) is list else value)
            for name, value in task.items()
            if name != skip
        ]
    )
    try:
        hash(key)
    except TypeError:  # an object or nested lists (a malformed field: the build refuses it)
        return None
    return key


def parse_tasks(robot: Robot, value: Any, cache: TaskCache | None = None) -> tuple[Task, ...]:
    """Return the tasks of a request's ``tasks`` list (1 to :data:`MAX_TASKS`, none twice).

    Args:
        robot: The robot the tasks are for.
        value: The request's ``tasks``.
        cache: Tasks built for earlier requests of ``robot``, reused where their
            fields match (None: every task is built anew).

    Raises:
        InvalidInput: Besides a malformed task, a second task of one type on the
            same frame(s) at the same priority (its error is the first's: the two
            are one task with a blended target, or contradict each other), or two
            tasks with the same explicit ``name``.
    """
    if not isinstance(value, list) or not 1 <= len(value) <= MAX_TASKS:
        raise InvalidInput(
            "tasks",
            f"a list of 1 to {MAX_TASKS} task objects",
            f"list of length {len(value)}" if isinstance(value, list) else type(value).__name__,
        )
    tasks = []
    seen: dict[tuple[Any, ...], int] = {}
    names: dict[str, int] = {}
    for index, task in enumerate(value):
        at = f"tasks[{index}]"
        if not isinstance(task, dict):
            raise InvalidInput(at, 'a task object {"type", ...}', type(task).__name__)
        kind = task.get("type")
        build = TASK_TYPES.get(kind) if isinstance(kind, str) else None
        if build is None:
            raise InvalidInput(f"{at}.type", f"one of {list(TASK_TYPES)}", repr(kind))
        for key in _NUMERIC_TASK_FIELDS:
            if key in task:
                check_numbers(task[key], f"{at}.{key}")
        if kind in _NUMERIC_TARGETS and "target" in task:
            check_numbers(task["target"], f"{at}.target")
        if cache is None:
            tasks.append(_renamed(at, partial(build, robot, task, at)))
        else:
            tasks.append(cache.build(robot, task, at))
        signature = _signature(robot, task)
        if signature in seen:
            raise InvalidInput(
                at,
                f"no second {kind} task on the same frame at the same priority "
                f"(merge it into tasks[{seen[signature]}])",
                "a duplicate",
            )
        seen[signature] = index
        name = task.get("name")
        if name is not None:
            if name in names:
                raise InvalidInput(
                    f"{at}.name", f"a name that tasks[{names[name]}] does not have", repr(name)
                )
            names[name] = index
    return tuple(tasks)


def _signature(robot: Robot, task: dict[str, Any]) -> tuple[Any, ...]:
    """What makes two tasks the same task: type, frame(s), part, and priority level."""
    kind = task["type"]
    frame = task.get("frame") or robot.tip_frame
    where: tuple[Any, ...] = ()
    if kind == "frame":
        where = (frame,)
    elif kind == "relative_frame":
        where = (task["frame"], task["root"])
    elif kind == "manipulability":
        where = (frame, task.get("part", "full"))
    return (kind, *where, task.get("priority", 0))


def _switch(value: Any, field: str) -> dict[str, Any] | None:
    """``true`` -> ``{}`` (on, defaults), ``false`` -> None (off), an object -> its options."""
    if value is True:
        return {}
    if value is False:
        return None
    if isinstance(value, dict):
        return value
    raise InvalidInput(field, "true, false or an options object", type(value).__name__)


def parse_limits(robot: Robot, value: Any) -> tuple[Limit, ...] | None:
    """Return the limits of ``"limits"`` (None: the default position and velocity limits)."""
    if value is None:
        return None
    if not isinstance(value, dict):
        raise InvalidInput(
            "limits", '{"position"?, "velocity"?, "acceleration"?}', type(value).__name__
        )
    check_fields(value, ("position", "velocity", "acceleration"), (), "limits")
    limits: list[Limit] = []
    position = _switch(value.get("position", True), "limits.position")
    if position is not None:
        check_fields(position, ("gain", "margin"), (), "limits.position")
        for key, number in position.items():
            check_numbers(number, f"limits.position.{key}")
        limits.append(_limit(lambda: ConfigurationLimit(robot, **position), "limits.position"))
    velocity = _switch(value.get("velocity", True), "limits.velocity")
    if velocity is not None:
        check_fields(velocity, ("max_velocity",), (), "limits.velocity")
        if "max_velocity" in velocity:
            check_numbers(velocity["max_velocity"], "limits.velocity.max_velocity")
        limits.append(
            _limit(lambda: VelocityLimit(robot, velocity.get("max_velocity")), "limits.velocity")
        )
    acceleration = value.get("acceleration")
    if acceleration is not None:
        if not isinstance(acceleration, dict):
            raise InvalidInput(
                "limits.acceleration", '{"max_acceleration"}', type(acceleration).__name__
            )
        check_fields(
            acceleration, ("max_acceleration",), ("max_acceleration",), "limits.acceleration"
        )
        check_numbers(acceleration["max_acceleration"], "limits.acceleration.max_acceleration")
        limits.append(
            _limit(
                lambda: AccelerationLimit(robot, acceleration["max_acceleration"]),
                "limits.acceleration",
            )
        )
    return tuple(limits)


def _limit(build: Callable[[], Limit], at: str) -> Limit:
    try:
        return build()
    except InvalidInput as exc:
        field = exc.field or ""
        renamed = {"velocity_limit": "max_velocity", "acceleration_limit": "max_acceleration"}
        raise InvalidInput(f"{at}.{renamed.get(field, field)}", exc.expected, exc.got) from exc


#: Damping rules by the protocol's ``damping.type``, with their option names.
DAMPING_TYPES: dict[str, tuple[type[Damping], tuple[str, ...]]] = {
    "constant": (ConstantDamping, ("value",)),
    "error_adaptive": (ErrorAdaptiveDamping, ("scale", "base")),
    "singular_value": (SingularValueDamping, ("epsilon", "lambda_max")),
}


#: The rule of a request without ``"damping"`` (a damping rule holds only its options).
_DEFAULT_DAMPING = ConstantDamping(DEFAULT_DAMPING)


def parse_damping(value: Any) -> Damping:
    """Return the damping rule of ``"damping"``: a number (constant) or ``{"type", ...}``."""
    if value is None:
        return _DEFAULT_DAMPING
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return ConstantDamping(value)
    if not isinstance(value, dict):
        raise InvalidInput("damping", 'a number or {"type", ...}', type(value).__name__)
    kind = value.get("type")
    if not isinstance(kind, str) or kind not in DAMPING_TYPES:
        raise InvalidInput("damping.type", f"one of {list(DAMPING_TYPES)}", repr(kind))
    cls, options = DAMPING_TYPES[kind]
    check_fields(value, ("type", *options), ("value",) if kind == "constant" else (), "damping")
    for option in options:
        if option in value:
            check_numbers(value[option], f"damping.{option}")
    try:
        return cls(**{k: value[k] for k in options if k in value})
    except InvalidInput as exc:
        field = exc.field or ""
        field = field if field.startswith("damping") else f"damping.{field}"
        raise InvalidInput(field, exc.expected, exc.got) from exc


def parse_step(robot: Robot, body: dict[str, Any], cache: TaskCache | None = None) -> StepRequest:
    """Check a ``step`` request (see the module docstring for the defaults).

    ``cache`` holds tasks built for earlier requests of ``robot`` (see :class:`TaskCache`).
    """
    allowed = (
        "q",
        "dt",
        "tasks",
        "limits",
        "velocity_previous",
        "damping",
        "priorities",
        "solver",
        "compare",
    )
    check_fields(body, allowed, ("q", "dt", "tasks"))
    q = configuration(robot, body["q"])
    previous = body.get("velocity_previous")
    mode = body.get("priorities", "weighted")
    if mode not in PRIORITIES:
        raise InvalidInput("priorities", f"one of {list(PRIORITIES)}", repr(mode))
    solver = body.get("solver", DEFAULT_SOLVER)
    if not isinstance(solver, str):
        raise InvalidInput("solver", "a solver name (a string)", type(solver).__name__)
    compare = body.get("compare", True)
    if not isinstance(compare, bool):
        raise InvalidInput("compare", "true or false", repr(compare))
    return StepRequest(
        q=q,
        dt=check_numbers(body["dt"], "dt"),
        tasks=parse_tasks(robot, body["tasks"], cache),
        limits=parse_limits(robot, body.get("limits")),
        velocity_previous=None
        if previous is None
        else as_vector(
            check_numbers(previous, "velocity_previous"), robot.dof, "velocity_previous"
        ),
        damping=parse_damping(body.get("damping")),
        mode=mode,
        solver=solver,
        compare=compare,
    )
