"""The wire protocol's keys and error bodies.

The requests themselves (their fields, checks and typed values) are in
:mod:`qpik.service.requests`, one module per endpoint; ``docs/protocol.md`` is
the specification, and the tests hold it, the schemas and the code together.
"""

from __future__ import annotations

from typing import Any

from qpik.robots.errors import InvalidInput, QpikError, UnknownFrame, UnknownRobot
from qpik.solvers.errors import DeadlineExceeded, NoSolution, UnknownSolver

#: Endpoints under ``<prefix>/<robot>/``, in the order of the protocol document.
ROBOT_ENDPOINTS = ("info", "fk", "jacobian", "statics", "distances", "step", "ik", "servo")

#: The endpoint that opens a servo session (:mod:`qpik.service.servo`).
SERVO_ENDPOINT = "servo"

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

#: Characters a key expression chunk may not hold.
_KEY_FORBIDDEN = set("/*$?#@ ")

#: Largest request payload a worker reads [bytes] (``qpik serve --max-payload``).
MAX_PAYLOAD_BYTES = 1 << 20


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


def check_key_chunk(name: str, field: str) -> str:
    """Return ``name`` if it can be one chunk of a key expression (a robot name, a prefix part).

    Raises:
        InvalidInput: Empty, or holds ``/ * $ ? # @`` or a space.
    """
    if not isinstance(name, str) or not name or set(name) & _KEY_FORBIDDEN:
        raise InvalidInput(field, "a non-empty name without '/', '*', '$', '?', '#', '@', ' '")
    return name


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
