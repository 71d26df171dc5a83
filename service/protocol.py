"""The wire protocol: keys, request parsing into typed values, error bodies, JSON Schemas.

Every request is a JSON object; :func:`parse_fk` and its siblings check it
field by field against the robot it is for and return a typed request, or
raise the library's own errors (:class:`~qpik.robots.errors.InvalidInput`,
:class:`~qpik.robots.errors.UnknownFrame`, ...) naming the field and what was
expected. Unknown fields are refused too, so that a misspelt option is an
error rather than a silently ignored default. ``docs/protocol.md`` is the
specification; the tests hold it, :data:`SCHEMAS` and the code together.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from qpik.robots import Robot
from qpik.robots.errors import InvalidInput, QpikError, UnknownFrame, UnknownRobot
from qpik.robots.robot import Reference
from qpik.robots.validation import as_vector
from qpik.solvers.errors import DeadlineExceeded, NoSolution, UnknownSolver

from .codec import check_numbers, finite_floats

#: Endpoints under ``<prefix>/<robot>/``, in the order of the protocol document.
ROBOT_ENDPOINTS = ("info", "fk", "jacobian", "statics", "step", "ik")

#: Endpoint under ``<prefix>/`` itself.
ROBOTS_ENDPOINT = "robots"

#: The endpoint ``qpik serve --debug-fault`` adds: its handler raises on purpose.
FAULT_ENDPOINT = "fault"

#: Chunk under ``<prefix>/`` of the workers' liveliness tokens.
WORKERS_CHUNK = "@workers"

#: Every error code a reply can carry, and the library class a client raises for it.
ERROR_CLASSES: dict[str, type[QpikError]] = {
    "invalid_request": InvalidInput,
    "unknown_robot": UnknownRobot,
    "unknown_frame": UnknownFrame,
    "unknown_solver": UnknownSolver,
    "infeasible": NoSolution,
    "timeout": DeadlineExceeded,
    "internal": QpikError,
}

#: Jacobian references (Pinocchio's meaning, with the base frame as world).
REFERENCES = ("local", "world", "world_aligned")

#: Largest accepted request id (characters).
MAX_ID_LENGTH = 128

#: Characters a key expression chunk may not hold.
_KEY_FORBIDDEN = set("/*$?#@ ")

#: Largest request payload a worker reads [bytes] (``qpik serve --max-payload``).
MAX_PAYLOAD_BYTES = 1 << 20

#: Deadline of a request that gives no ``timeout_ms`` [ms] (``ik`` has its own default).
DEFAULT_TIMEOUT_MS = 1000.0

#: Largest ``timeout_ms`` a request may ask for [ms].
MAX_TIMEOUT_MS = 60_000.0

#: Fields every request may carry at its top level, beside its endpoint's own.
COMMON_FIELDS = ("id", "timeout_ms")

#: Most tasks one ``step`` request may hold.
MAX_TASKS = 64


# -- keys ------------------------------------------------------------------------------------


def worker_token(prefix: str, zid: str) -> str:
    """The liveliness token a worker holds while it lives: ``<prefix>/@workers/<zid>``."""
    return f"{prefix}/{WORKERS_CHUNK}/{zid}"


def robot_token(prefix: str, zid: str, robot: str) -> str:
    """The token saying that ``zid`` serves ``robot`` (``<prefix>/@workers/<zid>/<robot>``)."""
    return f"{prefix}/{WORKERS_CHUNK}/{zid}/{robot}"


def worker_key(prefix: str, robot: str, endpoint: str, zid: str) -> str:
    """One worker's own key of an endpoint: ``<prefix>/<robot>/<endpoint>/<zid>``.

    The same endpoint as ``<prefix>/<robot>/<endpoint>``, answered by that worker
    only: a client that knows the workers (from their tokens) picks one with it.
    """
    return f"{prefix}/{robot}/{endpoint}/{zid}"


# -- typed requests --------------------------------------------------------------------------


@dataclass(frozen=True)
class FkRequest:
    """``fk``: poses of ``frames`` at ``q``."""

    q: np.ndarray
    frames: tuple[str, ...]


@dataclass(frozen=True)
class JacobianRequest:
    """``jacobian``: the 6 x dof Jacobian of ``frame`` at ``q`` in ``reference``."""

    q: np.ndarray
    frame: str
    reference: Reference


@dataclass(frozen=True)
class StaticsRequest:
    """``statics``: the joint torques ``tau = J^T [f; n]`` balancing a wrench at ``frame``."""

    q: np.ndarray
    frame: str
    wrench: np.ndarray
    reference: Reference


# -- field checks ----------------------------------------------------------------------------


def check_fields(
    body: dict[str, Any], allowed: tuple[str, ...], required: tuple[str, ...], field: str = ""
) -> None:
    """Refuse a missing required field or a field outside ``allowed``.

    Raises:
        InvalidInput: Naming the first missing or unknown field.
    """
    prefix = f"{field}." if field else ""
    for name in required:
        if name not in body:
            raise InvalidInput(f"{prefix}{name}", "this required field", "nothing")
    # A nested object (a task, a wrench, ...) takes only its own fields.
    common = () if field else COMMON_FIELDS
    for name in body:  # the common case, no unknown field, without building sets
        if name not in allowed and name not in common:
            break
    else:
        return
    unknown = sorted(set(body) - set(allowed) - set(common))
    if unknown:
        name = unknown[0]
        # A key that cannot be read as a path step (empty, spaces, dots...) is quoted.
        at = f"{prefix}{name}" if name.isidentifier() else f"{field}[{json.dumps(name)}]"
        raise InvalidInput(at, f"no such field; known fields are {sorted(allowed)}")


def request_id(body: dict[str, Any]) -> str | None:
    """Return the request's own ``"id"`` (a string or an integer), or None.

    Raises:
        InvalidInput: ``id`` is neither a string of at most 128 characters nor an integer.
    """
    value = body.get("id")
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (str, int)):
        raise InvalidInput("id", "a string or an integer", type(value).__name__)
    text = str(value)
    if len(text) > MAX_ID_LENGTH:
        raise InvalidInput("id", f"at most {MAX_ID_LENGTH} characters", f"{len(text)}")
    return text


def request_timeout_ms(body: dict[str, Any], default: float) -> float:
    """Return the request's ``timeout_ms`` [ms]: its deadline, counted from its arrival.

    Raises:
        InvalidInput: Not a number in (0, :data:`MAX_TIMEOUT_MS`].
    """
    value = body.get("timeout_ms")
    if value is None:
        return default
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InvalidInput("timeout_ms", f"a number in (0, {MAX_TIMEOUT_MS:g}] [ms]", repr(value))
    number = float(value)
    if not 0.0 < number <= MAX_TIMEOUT_MS:  # also refuses NaN
        raise InvalidInput("timeout_ms", f"a number in (0, {MAX_TIMEOUT_MS:g}] [ms]", repr(value))
    return number


def configuration(robot: Robot, value: Any, field: str = "q") -> np.ndarray:
    """Return a configuration of ``robot``: ``dof`` finite JSON numbers [rad or m].

    Raises:
        InvalidInput: Wrong length, a NaN or infinity, or a boolean or string entry.
    """
    values = finite_floats(value, robot.dof)  # the common case, without numpy's checks
    if values is not None:
        return np.array(values)
    return robot.check_configuration(check_numbers(value, field), field)


def frame_name(robot: Robot, value: Any, field: str = "frame") -> str:
    """Return a frame of ``robot`` (None: its tip frame).

    Raises:
        InvalidInput: Not a string.
        UnknownFrame: The robot has no such frame.
    """
    if value is None:
        return robot.tip_frame
    if not isinstance(value, str):
        raise InvalidInput(field, "a frame name (a string)", type(value).__name__)
    robot.frame_id(value, field=field)
    return value


def reference_name(value: Any, field: str = "reference") -> Reference:
    """Return a Jacobian reference (None: ``"world_aligned"``)."""
    if value is None:
        return "world_aligned"
    if not isinstance(value, str) or value not in REFERENCES:
        raise InvalidInput(field, f"one of {list(REFERENCES)}", repr(value))
    return cast(Reference, value)


def check_key_chunk(name: str, field: str) -> str:
    """Return ``name`` if it can be one chunk of a key expression (a robot name, a prefix part).

    Raises:
        InvalidInput: Empty, or holds ``/ * $ ? # @`` or a space.
    """
    if not isinstance(name, str) or not name or set(name) & _KEY_FORBIDDEN:
        raise InvalidInput(field, "a non-empty name without '/', '*', '$', '?', '#', '@', ' '")
    return name


# -- parsers ---------------------------------------------------------------------------------


def parse_fk(robot: Robot, body: dict[str, Any]) -> FkRequest:
    """Check an ``fk`` request: ``{"q", "frames"?}``."""
    check_fields(body, ("q", "frames"), ("q",))
    q = configuration(robot, body["q"])
    frames = body.get("frames")
    if frames is None:
        return FkRequest(q, (robot.tip_frame,))
    if not isinstance(frames, list) or not frames:
        raise InvalidInput("frames", "a non-empty list of frame names", type(frames).__name__)
    names = tuple(frame_name(robot, f, field=f"frames[{i}]") for i, f in enumerate(frames))
    if len(set(names)) != len(names):
        first = next(i for i, name in enumerate(names) if name in names[:i])
        raise InvalidInput(f"frames[{first}]", "distinct frame names", f"{names[first]!r} again")
    return FkRequest(q, names)


def parse_jacobian(robot: Robot, body: dict[str, Any]) -> JacobianRequest:
    """Check a ``jacobian`` request: ``{"q", "frame"?, "reference"?}``."""
    check_fields(body, ("q", "frame", "reference"), ("q",))
    q = configuration(robot, body["q"])
    return JacobianRequest(
        q, frame_name(robot, body.get("frame")), reference_name(body.get("reference"))
    )


def parse_statics(robot: Robot, body: dict[str, Any]) -> StaticsRequest:
    """Check a ``statics`` request: ``{"q", "frame"?, "wrench": {"force", "torque"}, ...}``."""
    check_fields(body, ("q", "frame", "wrench", "reference"), ("q", "wrench"))
    q = configuration(robot, body["q"])
    wrench = body["wrench"]
    if not isinstance(wrench, dict):
        raise InvalidInput("wrench", '{"force": [3], "torque": [3]}', type(wrench).__name__)
    check_fields(wrench, ("force", "torque"), ("force", "torque"), field="wrench")
    force = as_vector(check_numbers(wrench["force"], "wrench.force"), 3, "wrench.force")
    torque = as_vector(check_numbers(wrench["torque"], "wrench.torque"), 3, "wrench.torque")
    return StaticsRequest(
        q,
        frame_name(robot, body.get("frame")),
        np.concatenate([force, torque]),
        reference_name(body.get("reference")),
    )


def parse_empty(body: dict[str, Any]) -> None:
    """Check a request that takes no fields (``robots``, ``info``): ``{}`` or no payload."""
    check_fields(body, (), ())


# -- errors ----------------------------------------------------------------------------------


def error_body(error: QpikError, request: str | None) -> dict[str, Any]:
    """Return the error reply ``{"error": {"code", "message", "field"?}, "id"?}``."""
    body: dict[str, Any] = {"error": error.to_dict()}
    if request is not None:
        body["id"] = request
    return body


def error_from_body(body: Any) -> QpikError:
    """Return the library exception that an error reply stands for.

    The class is the one whose ``code`` the reply carries (:data:`ERROR_CLASSES`);
    its ``message`` and ``field`` are the reply's. Class-specific attributes
    that the wire does not carry (``InvalidInput.expected``, ``NoSolution.status``,
    ...) are None. A reply that is not a well-formed error body becomes a plain
    :class:`QpikError` with code ``internal``.
    """
    error = body.get("error") if isinstance(body, dict) else None
    if not isinstance(error, dict) or not isinstance(error.get("message"), str):
        return QpikError(f"malformed error reply: {body!r}")
    cls = ERROR_CLASSES.get(str(error.get("code")), QpikError)
    field = error.get("field")
    exc = cls.__new__(cls)
    QpikError.__init__(exc, error["message"], field=field if isinstance(field, str) else None)
    for name in _CLASS_ATTRIBUTES.get(cls, ()):
        setattr(exc, name, None)
    return exc


#: Attributes each class's constructor sets, which a rebuilt error has as None.
_CLASS_ATTRIBUTES: dict[type[QpikError], tuple[str, ...]] = {
    InvalidInput: ("expected", "got"),
    UnknownRobot: ("name", "known"),
    UnknownFrame: ("name", "robot"),
    UnknownSolver: ("name", "known"),
    NoSolution: ("status", "problem"),
}
