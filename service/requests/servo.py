"""The ``servo`` request, which opens a session, and the messages a session reads.

The open request (:data:`SERVO_FIELDS`) gives the start configuration, the
kind of command the session follows, its rate and its limits. A session then
reads three kinds of message, each declared here like a request (its parser
and its JSON Schema come from the one declaration):

* on its command key, a command of the session's kind (:data:`COMMAND_FIELDS`:
  a twist, a pose target or joint velocities), or a close request
  (:data:`CLOSE_FIELDS`);
* on its state key, the measured configuration (:data:`STATE_FIELDS`).

A message that fails its check raises :class:`~qpik.robots.errors.InvalidInput`
naming the field; the session reports it and keeps its last good command.
JSON has no NaN, so a command that holds one is not JSON; it is read all the
same (the standard library's parser takes the literal) so that the error names
the field that holds it rather than the whole message.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from qpik.robots import Obstacle, Robot
from qpik.robots.errors import InvalidInput
from qpik.solvers import AccelerationLimit, BrakingLimit, ConfigurationLimit, VelocityLimit

from ..codec import decode, pose_from_json
from .collision import STEP_COLLISION, CollisionRequest, collision_fields, collision_request
from .fields import (
    CONFIGURATION,
    FRAME,
    JOINT_VECTOR,
    VECTOR3,
    Field,
    Fields,
    Kind,
    choice,
    number,
    number_schema,
    obj,
    optional,
    passed_on,
    ref,
)
from .step import POSITION_LIMIT_FIELDS, VELOCITY_LIMIT_FIELDS

#: The kinds of command a session follows, the request's ``command``.
COMMANDS = ("twist", "pose", "joint_velocity")

#: The frames a twist may be expressed in: the robot's base, or the controlled frame itself.
TWIST_FRAMES = ("base", "tool")

#: Fastest rate a session runs at [Hz].
MAX_RATE_HZ = 1000.0

#: Rate of a session that gives none [Hz] (MoveIt Servo's default).
DEFAULT_RATE_HZ = 100.0

#: Command watchdog of a session that gives none [ms] (MoveIt Servo's default).
DEFAULT_COMMAND_TIMEOUT_MS = 100.0

#: Longest command watchdog [ms]: a session with no command for :data:`IDLE_CLOSE_S` closes.
MAX_COMMAND_TIMEOUT_MS = 10_000.0

#: A session closes after this long without a command [s].
IDLE_CLOSE_S = 10.0

#: Joint acceleration limit of a session that gives none [rad/s^2 or m/s^2]. URDFs carry
#: none; this is below every joint's of the bundled arms' data sheets.
DEFAULT_ACCELERATION = 10.0

#: Condition numbers of the primary Jacobian where a session starts slowing down, and
#: where it halts, when its motion goes towards a singularity (MoveIt Servo's defaults).
SLOW_DOWN_CONDITION = 17.0
HALT_CONDITION = 30.0

#: Rate at which the collision limit lets a gap close by default [1/s]: its gain is this
#: times the period, so that the approach slows smoothly at any rate (a step's default gain,
#: 0.85 of the gap per tick, would let the arm arrive at full speed and stop in one tick).
COLLISION_RATE = 10.0

#: Most setpoints one setpoint message may hold (the current one and the future ones).
MAX_HORIZON = 50

#: Largest command sequence number (JSON's exact integers).
MAX_SEQ = 2**53


def _integer(minimum: int, maximum: int, what: str) -> Kind:
    """An integer in ``[minimum, maximum]`` (a float with an integer value is refused)."""
    expected = f"an integer in [{minimum}, {maximum}]"

    def check(robot: Robot, value: Any, at: str) -> int:
        if type(value) is not int or not minimum <= value <= maximum:
            raise InvalidInput(at, expected, repr(value))
        return value

    schema = {"description": what, **number_schema(minimum, None, maximum, kind="integer")}
    return Kind(check, schema)


def _singularity(values: dict[str, Any]) -> tuple[float, float]:
    """``(slow, halt)``; a halt below the slow-down is a halt without slowing down first."""
    halt = values["halt_condition"]
    return min(values["slow_down_condition"], halt), halt


#: ``singularity``: the condition numbers where the motion towards a singularity slows, halts.
SINGULARITY = obj(
    Fields(
        (
            Field(
                "slow_down_condition",
                number(minimum=1),
                default=SLOW_DOWN_CONDITION,
                description="Condition number where the motion towards a singularity slows.",
            ),
            Field(
                "halt_condition",
                number(minimum=1),
                default=HALT_CONDITION,
                description="Condition number where it stops.",
            ),
        )
    ),
    '{"slow_down_condition"?, "halt_condition"?}',
    _singularity,
)


@dataclass(frozen=True)
class ServoLimits:
    """The options of a session's position and velocity limits (None: the robot's own).

    Attributes:
        position: ``gain`` and ``margin`` of the position limit, those given.
        max_velocity: [rad/s or m/s] (one number or one per joint), or None.
    """

    position: dict[str, Any]
    max_velocity: Any


def _limits(values: dict[str, Any]) -> ServoLimits:
    position = {k: v for k, v in values["position"].items() if v is not None}
    return ServoLimits(position, values["velocity"].get("max_velocity"))


@dataclass(frozen=True)
class ServoLimitSet:
    """The box limits of every step of a session, built.

    Attributes:
        position: The position limit.
        velocity: The velocity limit.
        braking: The position limit as a bound on the velocity (room left to stop).
        acceleration: The acceleration limit, against the previous setpoint's velocity.
    """

    position: ConfigurationLimit
    velocity: VelocityLimit
    braking: BrakingLimit
    acceleration: AccelerationLimit


def build_limits(robot: Robot, options: ServoLimits, acceleration: Any) -> ServoLimitSet:
    """Build a session's limits, each error named by the request's field.

    Raises:
        InvalidInput: ``limits.position.<option>``, ``limits.velocity.max_velocity`` or
            ``acceleration_limit``.
    """
    position = _built(lambda: ConfigurationLimit(robot, **options.position), "limits.position")
    velocity = _built(lambda: VelocityLimit(robot, options.max_velocity), "limits.velocity")
    accelerations = _built(lambda: AccelerationLimit(robot, acceleration), "")
    margin = position.margin
    braking = BrakingLimit(robot, accelerations.acceleration_limit, margin=margin)
    return ServoLimitSet(position, velocity, braking, accelerations)


_T = TypeVar("_T")


def _built(build: Callable[[], _T], at: str) -> _T:
    try:
        return build()
    except InvalidInput as exc:
        field = {"velocity_limit": "max_velocity"}.get(exc.field or "", exc.field or "")
        raise InvalidInput(f"{at}.{field}" if at else field, exc.expected, exc.got) from exc


#: ``limits``: the position limit's options and the velocity limit; neither can be turned off.
LIMITS = obj(
    Fields(
        (
            Field(
                "position",
                obj(POSITION_LIMIT_FIELDS, '{"gain"?, "margin"?}'),
                default={},
                description="Options of the position limit.",
            ),
            Field(
                "velocity",
                obj(VELOCITY_LIMIT_FIELDS, '{"max_velocity"?}'),
                default={},
                description="Absent max_velocity: the robot's.",
            ),
        )
    ),
    '{"position"?, "velocity"?}',
    _limits,
)

_STEP_OPTIONS = STEP_COLLISION.fields[0]

#: The ``collision`` options of a session: a step's, but the gain's default follows the rate.
SERVO_COLLISION = obj(
    Fields(
        (
            *(f for f in _STEP_OPTIONS if f.name != "gain"),
            Field(
                "gain",
                optional(number(exclusive_minimum=0, maximum=1)),
                description=f"Fraction of the gap one tick may close (absent: "
                f"{COLLISION_RATE:g} / rate_hz, at most 1).",
            ),
        )
    ),
    '{"minimum_distance"?, "detection_distance"?, "gain"?}',
)

#: A joint acceleration limit: one number, or one per joint (the library checks them).
ACCELERATION = passed_on(
    {"oneOf": [number_schema(exclusive_minimum=0), ref("vector")]}, numbers=True
)

#: The fields of a ``servo`` request, which opens a session.
SERVO_FIELDS = Fields(
    (
        Field("q", CONFIGURATION, required=True, description="Measured start configuration."),
        Field("frame", FRAME, description="The frame commanded (absent: the tip frame)."),
        Field("command", choice(COMMANDS), default="twist", description="The commands' kind."),
        Field(
            "rate_hz",
            number(exclusive_minimum=0, maximum=MAX_RATE_HZ, unit="Hz"),
            default=DEFAULT_RATE_HZ,
            description="Setpoints per second [Hz].",
        ),
        Field(
            "command_timeout_ms",
            number(exclusive_minimum=0, maximum=MAX_COMMAND_TIMEOUT_MS, unit="ms"),
            default=DEFAULT_COMMAND_TIMEOUT_MS,
            description="Without a new command for this long the arm stops [ms].",
        ),
        Field("limits", LIMITS, default={}, description="Position and velocity limits."),
        Field(
            "acceleration_limit",
            ACCELERATION,
            default=DEFAULT_ACCELERATION,
            description="Joint acceleration limit [rad/s^2 or m/s^2].",
        ),
        *collision_fields(
            SERVO_COLLISION, "Also keep the links apart (default false: only obstacles)."
        ),
        Field("singularity", SINGULARITY, default={}, description="Slow-down near singularities."),
        Field(
            "horizon",
            _integer(1, MAX_HORIZON, "Setpoints per message: the current one and the future."),
            default=1,
        ),
    )
)


@dataclass(frozen=True)
class ServoRequest:
    """A checked ``servo`` request.

    Attributes:
        q: Start configuration [rad or m].
        frame: The frame the commands move (twist, pose).
        command: ``"twist"``, ``"pose"`` or ``"joint_velocity"``.
        rate_hz: Setpoints per second [Hz].
        command_timeout_ms: Command watchdog [ms].
        limits: The box limits, built.
        collision: What the collision limit is built from, or None.
        slow_down_condition: Condition number where the motion towards a singularity slows.
        halt_condition: Condition number where it stops.
        horizon: Setpoints per message.
    """

    q: np.ndarray
    frame: str
    command: str
    rate_hz: float
    command_timeout_ms: float
    limits: ServoLimitSet
    collision: CollisionRequest | None
    slow_down_condition: float
    halt_condition: float
    horizon: int


def parse_servo(robot: Robot, body: dict[str, Any]) -> ServoRequest:
    """Check a ``servo`` request (:data:`SERVO_FIELDS`).

    Raises:
        InvalidInput: A missing, unknown or bad field, named.
        UnknownFrame: ``frame`` is not a frame of the robot.
    """
    values = SERVO_FIELDS.read(robot, body)
    obstacles: tuple[Obstacle, ...] = values["obstacles"]
    slow, halt = values["singularity"]
    options = dict(values["collision"])
    if options["gain"] is None:
        options["gain"] = min(1.0, COLLISION_RATE / values["rate_hz"])
    return ServoRequest(
        q=values["q"],
        frame=values["frame"],
        command=values["command"],
        rate_hz=values["rate_hz"],
        command_timeout_ms=values["command_timeout_ms"],
        limits=build_limits(robot, values["limits"], values["acceleration_limit"]),
        collision=collision_request(obstacles, values["self_collision"], options),
        slow_down_condition=slow,
        halt_condition=halt,
        horizon=values["horizon"],
    )


# -- the messages of a session ---------------------------------------------------------------

_SEQ = Field(
    "seq",
    _integer(0, MAX_SEQ, "The command's number, echoed as command_seq by the setpoints using it."),
    required=True,
)

_POSE = Kind(lambda robot, value, at: pose_from_json(value, at), ref("pose"))

#: The fields of each kind of command, by the session's ``command``.
COMMAND_FIELDS: dict[str, Fields] = {
    "twist": Fields(
        (
            _SEQ,
            Field("linear", VECTOR3, default=[0.0, 0.0, 0.0], description="[m/s]."),
            Field("angular", VECTOR3, default=[0.0, 0.0, 0.0], description="[rad/s]."),
            Field(
                "frame",
                choice(TWIST_FRAMES),
                default="base",
                description="Axes of the twist: the base's, or the commanded frame's (tool).",
            ),
        )
    ),
    "pose": Fields(
        (_SEQ, Field("target", _POSE, required=True, description="Where the frame goes [m].")),
    ),
    "joint_velocity": Fields(
        (
            _SEQ,
            Field("velocity", JOINT_VECTOR, required=True, description="[rad/s or m/s]."),
        )
    ),
}

#: A close request, on the command key.
CLOSE_FIELDS = Fields(
    (Field("close", passed_on({"const": True}), required=True, description="Ends the session."),)
)

#: The measured configuration, on the state key: the session goes on from it.
STATE_FIELDS = Fields(
    (Field("q", CONFIGURATION, required=True, description="Measured configuration."),)
)


@dataclass(frozen=True)
class Command:
    """A checked command.

    Attributes:
        seq: Its sequence number.
        kind: ``"twist"``, ``"pose"`` or ``"joint_velocity"``.
        twist: ``[linear; angular]`` (6,) [m/s, rad/s] of a twist, else None.
        tool_axes: Whether the twist is in the commanded frame's axes (else the base's).
        target: The 4x4 target pose of a pose command [m], else None.
        velocity: Joint velocities of a joint_velocity command (n,) [rad/s], else None.
    """

    seq: int
    kind: str
    twist: np.ndarray | None = None
    tool_axes: bool = False
    target: np.ndarray | None = None
    velocity: np.ndarray | None = None


def read_message(payload: bytes | None, field: str) -> dict[str, Any]:
    """Return the JSON object of a session message; a NaN or Infinity literal is read.

    Raises:
        InvalidInput: Not a JSON object (named ``field``).
    """
    try:
        return decode(payload, field=field)
    except InvalidInput as exc:
        if payload is None or b"NaN" not in payload and b"Infinity" not in payload:
            raise
        try:
            value = json.loads(payload)
        except ValueError:
            raise exc from None
        if type(value) is not dict:
            raise
        return value


def parse_command(robot: Robot, kind: str, payload: bytes | None) -> Command | None:
    """Return the command in ``payload``, or None for a close request.

    Raises:
        InvalidInput: Not a command of ``kind`` nor a close request, naming the field.
    """
    body = read_message(payload, "command")
    if "close" in body:
        CLOSE_FIELDS.read(robot, body)
        if body["close"] is not True:
            raise InvalidInput("close", "true", repr(body["close"]))
        return None
    values = COMMAND_FIELDS[kind].read(robot, body)
    if kind == "twist":
        twist = np.concatenate([values["linear"], values["angular"]])
        return Command(values["seq"], kind, twist=twist, tool_axes=values["frame"] == "tool")
    if kind == "pose":
        return Command(values["seq"], kind, target=values["target"])
    return Command(values["seq"], kind, velocity=values["velocity"])


def parse_state(robot: Robot, payload: bytes | None) -> np.ndarray:
    """Return the configuration of a state message.

    Raises:
        InvalidInput: Not ``{"q": [dof numbers]}``, naming the field.
    """
    return STATE_FIELDS.read(robot, read_message(payload, "state"))["q"]
