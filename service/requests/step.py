"""The ``step`` request: tasks, limits and damping from JSON into the solvers' own objects.

Every field is checked here or by the solver classes it builds; errors of a
task's constructor are renamed ``tasks[i].<field>`` so that the reply names
the exact place. Defaults (``docs/protocol.md`` lists them too): the robot's
position and velocity limits, no collision limit (no obstacles, and
self-collision off, so that a request without these fields keeps the meaning
it had before the protocol had them), the solvers' default damping,
``weighted`` priorities, the solvers' default QP backend, and the
pseudo-inverse comparison on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from qpik.robots import Robot
from qpik.robots.errors import InvalidInput, UnknownFrame
from qpik.solvers import (
    AccelerationLimit,
    ConfigurationLimit,
    ConstantDamping,
    Damping,
    ErrorAdaptiveDamping,
    FrameTask,
    FrameVelocityLimit,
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

from ..codec import check_numbers, pose_from_json
from .collision import STEP_COLLISION, CollisionRequest, collision_fields, collision_request
from .fields import (
    BOOLEAN,
    CONFIGURATION,
    JOINT_VECTOR,
    Field,
    Fields,
    Kind,
    Schema,
    check_fields,
    checks_numbers,
    choice,
    frame_name,
    number_schema,
    of_type,
    optional,
    passed_on,
    ref,
    string,
)
from .obstacles import ObstacleCache, request_obstacles

_Built = TypeVar("_Built")
_Kept = TypeVar("_Kept")

#: Priority modes, the protocol's ``priorities``.
PRIORITIES = ("weighted", "strict")

#: Most tasks one ``step`` request may hold.
MAX_TASKS = 64

# -- the declarations: tasks, limits, damping ----------------------------------------------
# Their ranges are the solver classes' own checks (whose messages the replies carry); stated
# here for the schema, and held to the solvers' by tests/test_request_declarations.py.

_VECTOR: Schema = ref("vector")


def _number(**bounds: Any) -> Kind:
    """A number in a range (:func:`number_schema`'s bounds) that a solver class checks."""
    return passed_on(number_schema(**bounds), numbers=True)


#: A weight >= 0: one number, or one per error coordinate.
COST = passed_on(
    {
        "description": "A weight >= 0: one number, or one per error coordinate.",
        "oneOf": [number_schema(minimum=0), _VECTOR],
    },
    numbers=True,
    name="cost",
)

_POSE = passed_on(ref("pose"))  # the builder reads it (pose_from_json)
_FRAME = passed_on({"type": "string"})


def _task_fields(kind: str, *own: Field) -> Fields:
    """A task type's fields: ``type``, its own, and the ``gain``, ``priority``, ``name`` of all."""
    return Fields(
        (
            Field("type", passed_on({"const": kind}), required=True),
            *own,
            Field("gain", _number(minimum=0, maximum=1)),
            Field("priority", _number(minimum=0, kind="integer")),
            Field("name", passed_on({"type": "string"})),
        )
    )


#: The fields of each task type, by the protocol's ``type``.
TASK_FIELDS: dict[str, Fields] = {
    "frame": _task_fields(
        "frame",
        Field("frame", _FRAME),
        Field("target", _POSE, required=True),
        Field("position_cost", COST),
        Field("orientation_cost", COST),
    ),
    "posture": _task_fields(
        "posture",
        Field("target", passed_on(_VECTOR, numbers=True), required=True),
        Field("cost", COST),
    ),
    "relative_frame": _task_fields(
        "relative_frame",
        Field("frame", _FRAME, required=True),
        Field("root", _FRAME, required=True),
        Field("target", _POSE, required=True),
        Field("position_cost", COST),
        Field("orientation_cost", COST),
    ),
    "joint_limit": _task_fields(
        "joint_limit",
        Field("cost", COST),
        Field("margin", _number(exclusive_minimum=0, maximum=0.5)),
    ),
    "manipulability": _task_fields(
        "manipulability",
        Field("frame", _FRAME),
        Field("target", _number(exclusive_minimum=0), required=True),
        Field("part", passed_on({"enum": ["full", "position", "orientation"]})),
        Field("cost", _number(minimum=0)),
        Field("one_sided", BOOLEAN, default=True),
    ),
}

#: Per task type, the fields whose JSON numbers the parser checks before the constructor.
_NUMERIC_FIELDS: dict[str, tuple[str, ...]] = {
    kind: tuple(f.name for f in fields if checks_numbers(f.kind))
    for kind, fields in TASK_FIELDS.items()
}

#: A position limit's options.
POSITION_LIMIT_FIELDS = Fields(
    (
        Field("gain", _number(exclusive_minimum=0, maximum=1)),
        Field("margin", _number(minimum=0)),
    )
)

_RATE = passed_on(
    {"oneOf": [number_schema(exclusive_minimum=0), _VECTOR]},
    numbers=True,
)

#: A velocity limit's options.
VELOCITY_LIMIT_FIELDS = Fields((Field("max_velocity", _RATE),))

#: An acceleration limit's options.
ACCELERATION_LIMIT_FIELDS = Fields((Field("max_acceleration", _RATE, required=True),))

#: A frame velocity limit's options.
FRAME_VELOCITY_LIMIT_FIELDS = Fields(
    (
        Field("frame", _FRAME, description="The frame whose origin is limited (absent: the tip)."),
        Field(
            "max_linear_speed",
            _number(exclusive_minimum=0),
            required=True,
            description="Largest speed of the frame's origin [m/s].",
        ),
    )
)


def _damping_fields(kind: str, *options: Field) -> Fields:
    """A damping rule's fields: ``type`` and its options."""
    return Fields((Field("type", passed_on({"const": kind}), required=True), *options))


#: Damping rules by the protocol's ``damping.type``: the class and its fields.
DAMPING_TYPES: dict[str, tuple[type[Damping], Fields]] = {
    "constant": (
        ConstantDamping,
        _damping_fields("constant", Field("value", _number(minimum=0), required=True)),
    ),
    "error_adaptive": (
        ErrorAdaptiveDamping,
        _damping_fields(
            "error_adaptive",
            Field("scale", _number(minimum=0)),
            Field("base", _number(minimum=0)),
        ),
    ),
    "singular_value": (
        SingularValueDamping,
        _damping_fields(
            "singular_value",
            Field("epsilon", _number(exclusive_minimum=0)),
            Field("lambda_max", _number(minimum=0)),
        ),
    ),
}


@dataclass(frozen=True)
class StepRequest:
    """A checked ``step`` request.

    Attributes:
        q: Configuration [rad or m].
        dt: Step duration [s] (checked > 0 by the solver).
        tasks: The tasks, built.
        limits: The limits of this step, or None for the default (position and velocity).
        velocity_previous: Previous joint velocity [rad/s] (acceleration limit), or None.
        collision: What the step's collision limit is built from, or None: no
            obstacles and no self-collision, no collision limit.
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
    collision: CollisionRequest | None
    damping: Damping
    mode: str
    solver: str
    compare: bool


def _renamed(at: str, build: Callable[..., _Built], *args: Any) -> _Built:
    """Return ``build(*args)`` (a task, or a task's ``set_target``), errors renamed.

    Any error names its field ``<at>.<field>``.
    """
    try:
        return build(*args)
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


def _check_task_fields(task: dict[str, Any], at: str) -> None:
    fields = TASK_FIELDS[task["type"]]
    check_fields(task, fields.names, fields.required, at)


def _frame_task(robot: Robot, task: dict[str, Any], at: str) -> Task:
    _check_task_fields(task, at)
    frame = frame_name(robot, task.get("frame"), f"{at}.frame")
    costs = {k: task[k] for k in ("position_cost", "orientation_cost") if k in task}
    target = pose_from_json(task["target"], f"{at}.target")
    return FrameTask(frame, target, **costs, **_common(task))


def _relative_frame_task(robot: Robot, task: dict[str, Any], at: str) -> Task:
    _check_task_fields(task, at)
    frame = frame_name(robot, task["frame"], f"{at}.frame")
    root = frame_name(robot, task["root"], f"{at}.root")
    costs = {k: task[k] for k in ("position_cost", "orientation_cost") if k in task}
    target = pose_from_json(task["target"], f"{at}.target")
    return RelativeFrameTask(frame, root, target, **costs, **_common(task))


def _posture_task(robot: Robot, task: dict[str, Any], at: str) -> Task:
    _check_task_fields(task, at)
    # PostureTask checks the values, and the step their number (as tasks[i].target).
    options = {k: task[k] for k in ("cost",) if k in task}
    return PostureTask(task["target"], **options, **_common(task))


def _joint_limit_task(robot: Robot, task: dict[str, Any], at: str) -> Task:
    _check_task_fields(task, at)
    return JointLimitTask(**{k: task[k] for k in ("cost", "margin") if k in task}, **_common(task))


def _manipulability_task(robot: Robot, task: dict[str, Any], at: str) -> Task:
    _check_task_fields(task, at)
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
    fields, each value with its type and a list's entries with theirs (``true``
    equals ``1`` in Python, and only one of them is a number), without that
    target. Only tasks that were built without an error are kept, so a key found
    stands for fields that passed every check, the parser's too: a task found is
    not checked again. A whole ``tasks`` list is kept too, by its tasks' keys: a
    list found skips :func:`parse_tasks`' checks (each task's, and no two alike),
    and has only its targets read. A task holds no state of its own besides its
    options and target, so reusing one changes no answer.

    Not thread-safe: a robot's cache is used under its lock, like its solvers.

    Args:
        capacity: Most tasks kept, and most lists; the oldest goes when a new one comes.
    """

    def __init__(self, capacity: int = TASK_CACHE_SIZE) -> None:
        self.capacity = capacity
        self._tasks: dict[tuple[Any, ...], Task] = {}
        self._lists: dict[tuple[tuple[Any, ...], ...], tuple[Task, ...]] = {}

    def __len__(self) -> int:
        return len(self._tasks)

    def get(self, task: Any, at: str) -> Task | None:
        """Return the task kept for ``task``'s fields, its target set from ``task``; else None.

        None also for a frame or relative frame task without a target, which a
        build refuses (naming the field).

        Raises:
            InvalidInput: The target of a task found is not a pose (``<at>.target...``).
        """
        cached = _find(self._tasks, _reuse_key(task))
        if cached is not None:
            _retarget(cached, task, at)
        return cached

    def build(self, robot: Robot, task: dict[str, Any], at: str) -> Task:
        """Return the task of ``task`` (its ``type`` checked), cached or built and kept."""
        cached = self.get(task, at)
        return self.add(robot, task, at) if cached is None else cached

    def add(self, robot: Robot, task: dict[str, Any], at: str) -> Task:
        """Build the task of ``task`` (its ``type`` checked) and keep it, the oldest going."""
        kind = task["type"]
        built = _renamed(at, TASK_TYPES[kind], robot, task, at)
        _keep(
            self._tasks,
            _cache_key(task, "target" if kind in _RETARGETED else None),
            built,
            self.capacity,
        )
        return built

    def get_list(self, value: Any) -> tuple[Task, ...] | None:
        """Return the tasks kept for a whole ``tasks`` list, targets set from it; else None.

        A list kept passed all of :func:`parse_tasks`' checks (no two tasks alike
        included), so a list found has only its targets read.

        Raises:
            InvalidInput: A target is not a pose (``tasks[i].target...``).
        """
        if type(value) is not list:
            return None
        keys = []
        for task in value:
            key = _reuse_key(task)
            if key is None:
                return None
            keys.append(key)
        tasks = _find(self._lists, tuple(keys))
        if tasks is not None:
            for index, (task, built) in enumerate(zip(value, tasks, strict=True)):
                _retarget(built, task, f"tasks[{index}]")
        return tasks

    def add_list(self, value: list[Any], tasks: tuple[Task, ...]) -> None:
        """Keep ``tasks``, parsed from ``value`` without an error, for :meth:`get_list`."""
        keys = [_reuse_key(task) for task in value]
        if None not in keys:
            _keep(self._lists, tuple(keys), tasks, self.capacity)


def _find(kept: dict[Any, _Kept], key: Any) -> _Kept | None:
    """``kept.get(key)``; None too for a key that does not hash.

    A key holds a task's fields as they came: an object or nested lists in one
    (a malformed field, which a build refuses) do not hash. Looked up without a
    hash check first, which would hash the key twice.
    """
    if key is None:
        return None
    try:
        return kept.get(key)
    except TypeError:
        return None


def _keep(kept: dict[Any, _Kept], key: Any, value: _Kept, capacity: int) -> None:
    """``kept[key] = value``, the oldest going first if full; nothing for a key without a hash."""
    try:
        hash(key)
    except TypeError:
        return
    if len(kept) >= capacity:
        del kept[next(iter(kept))]
    kept[key] = value


def _reuse_key(task: Any) -> tuple[Any, ...] | None:
    """The key of a task object in a :class:`TaskCache`; None where none may stand for it.

    None for what is not an object, or is a frame or relative frame task without
    its target (which a build refuses, naming the field).
    """
    if type(task) is not dict:
        return None
    retarget = task.get("type") in _RETARGETED
    if retarget and "target" not in task:
        return None
    return _cache_key(task, "target" if retarget else None)


def _retarget(cached: Task, task: dict[str, Any], at: str) -> None:
    """Set the target of a kept frame or relative frame task from ``task`` (at ``at``)."""
    if task["type"] in _RETARGETED:
        target = pose_from_json(task["target"], f"{at}.target")
        assert isinstance(cached, (FrameTask, RelativeFrameTask))  # _RETARGETED's classes
        _renamed(at, cached.set_target, target)


def _cache_key(task: dict[str, Any], skip: str | None) -> tuple[Any, ...]:
    """Return ``task``'s fields (but ``skip``) with their types, a list's entries with theirs.

    ``[true]`` and ``[1]`` are equal tuples, their types are not. The key may not
    hash (:func:`_find`).
    """
    return tuple(
        [
            (
                name,
                type(value),
                (tuple(value), tuple(map(type, value))) if type(value) is list else value,
            )
            for name, value in task.items()
            if name != skip
        ]
    )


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
    if cache is not None:
        # A list that passed every check below once is not checked again: 4 us of a frame and
        # posture request's 19.
        reused = cache.get_list(value)
        if reused is not None:
            return reused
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
        tasks.append(parse_task(robot, task, at, cache))
        kind = task["type"]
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
    parsed = tuple(tasks)
    if cache is not None:
        cache.add_list(value, parsed)
    return parsed


def parse_task(robot: Robot, task: Any, at: str = "task", cache: TaskCache | None = None) -> Task:
    """Return the task of one entry of ``tasks`` (at ``at``), from ``cache`` if it has it.

    Raises:
        InvalidInput: Not a task object, an unknown ``type``, or a bad field, named
            ``<at>.<field>``.
    """
    if cache is not None:
        cached = cache.get(task, at)  # fields that passed every check below once: not again
        if cached is not None:
            return cached
    build = of_type(TASK_TYPES, task, at, "a task")
    for key in _NUMERIC_FIELDS[task["type"]]:
        value = task.get(key)  # absent or null: check_numbers passes None on
        # A number passes check_numbers as it is: its field's name is not made.
        if value is not None and type(value) is not float and type(value) is not int:
            check_numbers(value, f"{at}.{key}")
    if cache is None:
        return _renamed(at, build, robot, task, at)
    return cache.add(robot, task, at)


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
            "limits",
            '{"position"?, "velocity"?, "acceleration"?, "frame_velocity"?}',
            type(value).__name__,
        )
    check_fields(value, LIMITS_FIELDS.names, LIMITS_FIELDS.required, "limits")
    limits: list[Limit] = []
    defaults = {f.name: f.default for f in LIMITS_FIELDS}
    position = _switch(value.get("position", defaults["position"]), "limits.position")
    if position is not None:
        check_fields(position, *_names(POSITION_LIMIT_FIELDS), "limits.position")
        for key, number in position.items():
            check_numbers(number, f"limits.position.{key}")
        limits.append(_limit(lambda: ConfigurationLimit(robot, **position), "limits.position"))
    velocity = _switch(value.get("velocity", defaults["velocity"]), "limits.velocity")
    if velocity is not None:
        check_fields(velocity, *_names(VELOCITY_LIMIT_FIELDS), "limits.velocity")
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
        check_fields(acceleration, *_names(ACCELERATION_LIMIT_FIELDS), "limits.acceleration")
        check_numbers(acceleration["max_acceleration"], "limits.acceleration.max_acceleration")
        limits.append(
            _limit(
                lambda: AccelerationLimit(robot, acceleration["max_acceleration"]),
                "limits.acceleration",
            )
        )
    frame_velocity = value.get("frame_velocity")
    if frame_velocity is not None:
        limits.append(_frame_velocity_limit(robot, frame_velocity, "limits.frame_velocity"))
    return tuple(limits)


def _frame_velocity_limit(robot: Robot, value: Any, at: str) -> Limit:
    """The :class:`~qpik.solvers.FrameVelocityLimit` of ``{"frame"?, "max_linear_speed"}``."""
    if not isinstance(value, dict):
        raise InvalidInput(at, '{"frame"?, "max_linear_speed"}', type(value).__name__)
    check_fields(value, *_names(FRAME_VELOCITY_LIMIT_FIELDS), at)
    frame = frame_name(robot, value.get("frame"), f"{at}.frame")
    speed = check_numbers(value["max_linear_speed"], f"{at}.max_linear_speed")
    return _limit(lambda: FrameVelocityLimit(robot, frame, max_linear_speed=speed), at)


def _names(fields: Fields) -> tuple[tuple[str, ...], tuple[str, ...]]:
    return fields.names, fields.required


def _limit(build: Callable[[], Limit], at: str) -> Limit:
    try:
        return build()
    except InvalidInput as exc:
        field = exc.field or ""
        renamed = {"velocity_limit": "max_velocity", "acceleration_limit": "max_acceleration"}
        raise InvalidInput(f"{at}.{renamed.get(field, field)}", exc.expected, exc.got) from exc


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
    cls, fields = DAMPING_TYPES[kind]
    check_fields(value, fields.names, fields.required, "damping")
    options = fields.names[1:]  # after "type"
    for option in options:
        if option in value:
            check_numbers(value[option], f"damping.{option}")
    try:
        return cls(**{k: value[k] for k in options if k in value})
    except InvalidInput as exc:
        # The classes name an option their own way ("damping", "adaptive.epsilon"): the
        # reply names the request's field.
        name = (exc.field or "").rpartition(".")[2]
        if name not in options and len(options) == 1:
            name = options[0]
        raise InvalidInput(f"damping.{name}", exc.expected, exc.got) from exc


def _tasks(robot: Robot, value: Any, at: str) -> tuple[Task, ...]:
    return parse_tasks(robot, value)


def _limits(robot: Robot, value: Any, at: str) -> tuple[Limit, ...] | None:
    return parse_limits(robot, value)


def _damping(robot: Robot, value: Any, at: str) -> Damping:
    return parse_damping(value)


#: One task, of any type.
TASK = Kind(
    parse_task,
    {"oneOf": [fields.object_schema(request=False) for fields in TASK_FIELDS.values()]},
    name="task",
    fields=tuple(TASK_FIELDS.values()),
)

#: The fields of ``limits``: each limit on (``true``, its defaults), off, or its options.
LIMITS_FIELDS = Fields(
    (
        Field(
            "position",
            passed_on(
                {"oneOf": [{"type": "boolean"}, POSITION_LIMIT_FIELDS.object_schema(request=False)]}
            ),
            default=True,
        ),
        Field(
            "velocity",
            passed_on(
                {"oneOf": [{"type": "boolean"}, VELOCITY_LIMIT_FIELDS.object_schema(request=False)]}
            ),
            default=True,
        ),
        Field("acceleration", passed_on(ACCELERATION_LIMIT_FIELDS.object_schema(request=False))),
        Field(
            "frame_velocity",
            passed_on(FRAME_VELOCITY_LIMIT_FIELDS.object_schema(request=False)),
        ),
    )
)

#: The fields of a ``step`` request (see the module docstring for the defaults).
STEP_FIELDS = Fields(
    (
        Field("q", CONFIGURATION, required=True, description="Configuration [rad or m]."),
        Field(
            "dt",
            _number(exclusive_minimum=0),
            required=True,
            description="Step duration [s].",
        ),
        Field(
            "tasks",
            Kind(
                _tasks,
                {"type": "array", "items": ref("task"), "minItems": 1, "maxItems": MAX_TASKS},
                items=TASK,
            ),
            required=True,
        ),
        Field(
            "limits",
            Kind(
                _limits,
                LIMITS_FIELDS.object_schema(request=False),
                name="limits",
                fields=(LIMITS_FIELDS,),
            ),
            description="Absent: the robot's position and velocity limits.",
        ),
        *collision_fields(
            STEP_COLLISION,
            "Also keep the links apart (default false: only obstacles are avoided).",
        ),
        Field(
            "velocity_previous",
            optional(JOINT_VECTOR),
            description="Previous joint velocity, for the acceleration limit [rad/s].",
        ),
        Field(
            "damping",
            Kind(
                _damping,
                {
                    "oneOf": [
                        number_schema(minimum=0),
                        *(
                            fields.object_schema(request=False)
                            for _, fields in DAMPING_TYPES.values()
                        ),
                    ]
                },
                name="damping",
                fields=tuple(fields for _, fields in DAMPING_TYPES.values()),
            ),
            description=f"A number: constant damping (absent: {DEFAULT_DAMPING:g}).",
        ),
        Field("priorities", choice(PRIORITIES), default="weighted"),
        Field("solver", string("a solver name"), default=DEFAULT_SOLVER),
        Field("compare", BOOLEAN, default=True, description="Compare with the pseudo-inverse."),
    )
)


def parse_step(
    robot: Robot,
    body: dict[str, Any],
    cache: TaskCache | None = None,
    obstacles: ObstacleCache | None = None,
) -> StepRequest:
    """Check a ``step`` request (:data:`STEP_FIELDS`; the module docstring lists the defaults).

    ``cache`` holds tasks built for earlier requests of ``robot`` (see :class:`TaskCache`),
    ``obstacles`` the obstacle sets read for them (see :class:`ObstacleCache`); None
    builds and reads anew.
    """
    values = STEP_FIELDS.read(robot, body, skip=("tasks", "obstacles"))
    collision = collision_request(
        request_obstacles(robot, body, obstacles), values["self_collision"], values["collision"]
    )
    return _step_request(
        {
            "q": values["q"],
            "dt": values["dt"],
            "tasks": parse_tasks(robot, body["tasks"], cache),
            "limits": values["limits"],
            "velocity_previous": values["velocity_previous"],
            "collision": collision,
            "damping": values["damping"],
            "mode": values["priorities"],
            "solver": values["solver"],
            "compare": values["compare"],
        }
    )


def _step_request(fields: dict[str, Any]) -> StepRequest:
    """``StepRequest(**fields)`` (every field, by name), made about 2 us faster.

    A frozen dataclass's ``__init__`` sets each of the ten fields through
    ``object.__setattr__``; the instance's ``__dict__`` takes them at once.
    """
    request = object.__new__(StepRequest)
    request.__dict__.update(fields)
    return request
