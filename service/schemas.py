"""JSON Schemas (draft 2020-12) of every message of the protocol.

A request's schema is generated from its declaration in
:mod:`qpik.service.requests` (the one its parser reads), and so are the shared
definitions its fields name; the replies' are written here. ``docs/protocol.md``
prints each of them: ``python -m qpik.service.schemas docs/protocol.md``
rewrites its schema blocks, and the tests check that they are current and
validate real requests and replies against the schemas. Shared definitions
live in :data:`COMMON` (``$id`` ``urn:qpik:common``) and are referenced as
``urn:qpik:common#/$defs/<name>``.
"""

from __future__ import annotations

import dataclasses
import json
import re
import sys
from pathlib import Path
from typing import Any, Literal, get_args, get_origin, get_type_hints

from qpik.robots import CollisionPairCounts, CollisionShape, PairDistance
from qpik.solvers import CollisionCheck, CollisionReport, IKSolution
from qpik.solvers.ik_solution import Status

from .protocol import ERROR_CLASSES, ROBOT_ENDPOINTS, ROBOTS_ENDPOINT
from .requests import REQUEST_FIELDS
from .requests.fields import COMMON_ID, ID_SCHEMA, TIMEOUT_MS, Schema
from .requests.fields import ref as _ref
from .requests.servo import CLOSE_FIELDS, COMMAND_FIELDS, STATE_FIELDS
from .servo import STATUSES, ServoKeys

DRAFT = "https://json-schema.org/draft/2020-12/schema"


def _object(
    properties: dict[str, Schema], required: tuple[str, ...] = (), *, id_field: bool = True
) -> Schema:
    """An object with exactly these properties (plus the optional request ``id``)."""
    props = dict(properties)
    if id_field:
        props["id"] = _ref("id")
    return {
        "type": "object",
        "properties": props,
        "required": list(required),
        "additionalProperties": False,
    }


def _plain_object(properties: dict[str, Schema], required: tuple[str, ...] = ()) -> Schema:
    """An object with exactly these properties."""
    return _object(properties, required, id_field=False)


_NUMBER = {"type": "number"}
_INTEGER = {"type": "integer"}
_STRING = {"type": "string"}
_BOOLEAN = {"type": "boolean"}

_INFO_PROPERTIES: dict[str, Schema] = {
    "name": _STRING,
    "dof": _INTEGER,
    "joints": {"type": "array", "items": _ref("joint")},
    "frames": {"type": "array", "items": _STRING},
    "tip_frame": _STRING,
    "base_frame": _STRING,
    "backend": _STRING,
    "kernel": {"enum": ["compiled", "python"]},
    "collision": {"oneOf": [{"type": "null"}, _ref("collision_model")]},
}
_INFO_REQUIRED = (
    "name",
    "dof",
    "joints",
    "frames",
    "tip_frame",
    "base_frame",
    "backend",
    "kernel",
    "collision",
)


def _type_schema(annotation: Any) -> Schema:
    """The JSON Schema of a record field's type: a string, an int, a literal, floats."""
    if get_origin(annotation) is Literal:
        return {"enum": list(get_args(annotation))}
    if get_origin(annotation) is tuple and get_args(annotation) == (float, ...):
        return {"type": "array", "items": _NUMBER}
    return {str: _STRING, int: _INTEGER, float: _NUMBER}[annotation]


def _named_tuple(cls: type) -> Schema:
    """The schema of a NamedTuple's JSON object: its fields, each of its type."""
    properties = {name: _type_schema(hint) for name, hint in get_type_hints(cls).items()}
    return _plain_object(properties, tuple(properties))


#: The JSON Schema of each annotation :class:`~qpik.solvers.IKSolution`'s fields carry.
_IK_FIELD_TYPES: dict[str, Schema] = {
    "bool": _BOOLEAN,
    "np.ndarray": _ref("vector"),
    "int": _INTEGER,
    "float": _NUMBER,
    "float | None": {
        "description": "Null when collisions were not asked about, or no pair is within 0.1 m.",
        "type": ["number", "null"],
    },
    "Status": {"description": f"One of {list(get_args(Status))}.", **_STRING},
}

#: One ``ik`` result: the fields of the library's :class:`~qpik.solvers.IKSolution`.
_IK_RESULT_PROPERTIES: dict[str, Schema] = {
    f.name: _IK_FIELD_TYPES[str(f.type)] for f in dataclasses.fields(IKSolution)
}
_IK_RESULT_REQUIRED = tuple(_IK_RESULT_PROPERTIES)

#: One pair of a ``distances`` reply: the fields of :class:`~qpik.robots.PairDistance`.
_PAIR_FIELD_TYPES: dict[str, Schema] = {
    "str": _STRING,
    "float": _NUMBER,
    "np.ndarray": _ref("vector3"),
}
_PAIR_PROPERTIES: dict[str, Schema] = {
    f.name: _PAIR_FIELD_TYPES[str(f.type)] for f in dataclasses.fields(PairDistance)
}

#: The JSON Schema of each annotation the collision reports' fields carry.
_RECORD_FIELD_TYPES: dict[str, Schema] = {
    "float": _ref("nullable_number"),
    "PairDistance | None": {"oneOf": [{"type": "null"}, _ref("pair_distance")]},
    "tuple[PairDistance, ...]": {"type": "array", "items": _ref("pair_distance")},
    "tuple[int, ...]": {"type": "array", "items": _INTEGER},
}


def _record(cls: type, description: str) -> Schema:
    """The schema of a collision report: the fields of the library's dataclass ``cls``."""
    properties = {f.name: _RECORD_FIELD_TYPES[str(f.type)] for f in dataclasses.fields(cls)}
    return {"description": description, **_plain_object(properties, tuple(properties))}


#: Definitions shared by the message schemas.
COMMON: Schema = {
    "$schema": DRAFT,
    "$id": COMMON_ID,
    "$defs": {
        "id": ID_SCHEMA,
        "timeout_ms": TIMEOUT_MS.schema,
        "vector": {"type": "array", "items": _NUMBER},
        "vector3": {"type": "array", "items": _NUMBER, "minItems": 3, "maxItems": 3},
        "nullable_number": {
            "description": "A number, or null where the value is infinite.",
            "type": ["number", "null"],
        },
        "matrix": {"type": "array", "items": {"type": "array", "items": _NUMBER}},
        "quaternion": {
            "description": "Unit quaternion, scalar first; norm within 1e-4 of 1.",
            "type": "object",
            "properties": {"w": _NUMBER, "x": _NUMBER, "y": _NUMBER, "z": _NUMBER},
            "required": ["w", "x", "y", "z"],
            "additionalProperties": False,
        },
        "pose": {
            "description": "A pose in the robot's base frame [m].",
            "oneOf": [
                {
                    "type": "object",
                    "properties": {
                        "position": {"$ref": "#/$defs/vector3"},
                        "orientation": {"$ref": "#/$defs/quaternion"},
                    },
                    "required": ["position", "orientation"],
                    "additionalProperties": False,
                },
                {
                    "type": "object",
                    "properties": {
                        "matrix": {
                            "type": "array",
                            "items": {
                                "type": "array",
                                "items": _NUMBER,
                                "minItems": 4,
                                "maxItems": 4,
                            },
                            "minItems": 4,
                            "maxItems": 4,
                        }
                    },
                    "required": ["matrix"],
                    "additionalProperties": False,
                },
            ],
        },
        "named_bound": _plain_object(
            {
                "joint": _STRING,
                "limit": _STRING,
                "side": {"enum": ["lower", "upper"]},
                "bound": _NUMBER,
            },
            ("joint", "limit", "side", "bound"),
        ),
        "relaxed_limit": _plain_object(
            {
                "joint": _STRING,
                "limit": _STRING,
                "side": {"enum": ["lower", "upper"]},
                "requested": _NUMBER,
                "applied": _NUMBER,
                "amount": _NUMBER,
            },
            ("joint", "limit", "side", "requested", "applied", "amount"),
        ),
        "limit_violation": _plain_object(
            {
                "joint": _STRING,
                "limit": {"enum": ["position", "velocity"]},
                "side": {"enum": ["lower", "upper"]},
                "value": _NUMBER,
                "bound": _NUMBER,
                "amount": _NUMBER,
            },
            ("joint", "limit", "side", "value", "bound", "amount"),
        ),
        "ik_result": _plain_object(_IK_RESULT_PROPERTIES, _IK_RESULT_REQUIRED),
        "pair_distance": {
            "description": "Signed distance [m] between link a and a link or obstacle b, "
            "negative when they overlap; witness points [m] and the unit normal from a to b, "
            "in the base frame.",
            **_plain_object(_PAIR_PROPERTIES, tuple(_PAIR_PROPERTIES)),
        },
        "collision_report": _record(
            CollisionReport,
            "What the step's collision limit did: the distances at q_next (min_distance null "
            "when no pair is within the detection distance), the pairs within it at q (one per "
            "row), the indices of those the answer touches, and the fraction of the answer "
            "taken.",
        ),
        "collision_check": _record(
            CollisionCheck,
            "The distances at the pseudo-inverse answer's q_next, within the detection "
            "distance (min_distance null when no pair is), and the pairs it makes overlap.",
        ),
        "joint": {
            "type": "object",
            "properties": {
                "name": _STRING,
                "lower": {"$ref": "#/$defs/nullable_number"},
                "upper": {"$ref": "#/$defs/nullable_number"},
                "max_velocity": {"$ref": "#/$defs/nullable_number"},
            },
            "required": ["name", "lower", "upper", "max_velocity"],
            "additionalProperties": False,
        },
        "collision_model": {
            "description": "What distances measure: each collision geometry, in model order "
            "(size [m]: a sphere's (radius), a box's full edge lengths, a capsule's or "
            "cylinder's (radius, length); a convex hull's or mesh's bounding box), and how the "
            "pairs of links with geometry divide (checked for self-collision, adjacent, "
            "disabled).",
            **_plain_object(
                {
                    "shapes": {"type": "array", "items": _named_tuple(CollisionShape)},
                    "pairs": _named_tuple(CollisionPairCounts),
                },
                ("shapes", "pairs"),
            ),
        },
        "info": {
            "type": "object",
            "properties": _INFO_PROPERTIES,
            "required": list(_INFO_REQUIRED),
            "additionalProperties": False,
        },
    },
}

#: One schema per message, named ``<endpoint>.request`` / ``<endpoint>.reply``, and ``error``.
SCHEMAS: dict[str, Schema] = {
    "robots.reply": _object({"robots": {"type": "array", "items": _ref("info")}}, ("robots",)),
    "info.reply": _object(_INFO_PROPERTIES, _INFO_REQUIRED),
    "fk.reply": _object(
        {"poses": {"type": "object", "additionalProperties": _ref("pose")}}, ("poses",)
    ),
    "jacobian.reply": _object(
        {
            "jacobian": _ref("matrix"),
            "singular_values": _ref("vector"),
            "rank": _INTEGER,
            "manipulability": _NUMBER,
            "condition_number": _ref("nullable_number"),
        },
        ("jacobian", "singular_values", "rank", "manipulability", "condition_number"),
    ),
    "statics.reply": _object({"tau": _ref("vector")}, ("tau",)),
    "distances.reply": _object(
        {
            "min_distance": _ref("nullable_number"),
            "closest_pair": {"oneOf": [{"type": "null"}, _ref("pair_distance")]},
            "pairs": {"type": "array", "items": _ref("pair_distance")},
        },
        ("min_distance", "closest_pair", "pairs"),
    ),
    "step.reply": _object(
        {
            "velocity": _ref("vector"),
            "q_next": _ref("vector"),
            "status": {"enum": ["ok", "recovered"]},
            "solver": _STRING,
            "solve_time_us": _NUMBER,
            "active_limits": {"type": "array", "items": _ref("named_bound")},
            "relaxed_limits": {"type": "array", "items": _ref("relaxed_limit")},
            "outside_limits": {"type": "array", "items": _STRING},
            "active_rows": {
                "type": "array",
                "items": _plain_object(
                    {"limit": _STRING, "rows": {"type": "array", "items": _INTEGER}},
                    ("limit", "rows"),
                ),
            },
            "tasks": {
                "type": "array",
                "items": _object(
                    {
                        "name": _STRING,
                        "kind": _STRING,
                        "priority": _INTEGER,
                        "error_before": _NUMBER,
                        "error_after": _NUMBER,
                    },
                    ("name", "kind", "priority", "error_before", "error_after"),
                    id_field=False,
                ),
            },
            "singularity": _object(
                {
                    "manipulability": _NUMBER,
                    "condition_number": _ref("nullable_number"),
                    "sigma_min": _NUMBER,
                    "damping": _NUMBER,
                },
                ("manipulability", "condition_number", "sigma_min", "damping"),
                id_field=False,
            ),
            "collision": {"oneOf": [{"type": "null"}, _ref("collision_report")]},
            "comparison": {
                "oneOf": [
                    {"type": "null"},
                    _object(
                        {
                            "pinv": _object(
                                {
                                    "velocity": _ref("vector"),
                                    "q_next": _ref("vector"),
                                    "limit_violations": {
                                        "type": "array",
                                        "items": _ref("limit_violation"),
                                    },
                                    "task_errors": _ref("vector"),
                                    "collision": {
                                        "oneOf": [{"type": "null"}, _ref("collision_check")]
                                    },
                                },
                                (
                                    "velocity",
                                    "q_next",
                                    "limit_violations",
                                    "task_errors",
                                    "collision",
                                ),
                                id_field=False,
                            ),
                            "velocity_difference": _NUMBER,
                        },
                        ("pinv", "velocity_difference"),
                        id_field=False,
                    ),
                ]
            },
        },
        (
            "velocity",
            "q_next",
            "status",
            "solver",
            "solve_time_us",
            "active_limits",
            "relaxed_limits",
            "outside_limits",
            "active_rows",
            "tasks",
            "singularity",
            "collision",
            "comparison",
        ),
    ),
    "ik.reply": {
        "oneOf": [
            _object(_IK_RESULT_PROPERTIES, _IK_RESULT_REQUIRED),
            _object({"results": {"type": "array", "items": _ref("ik_result")}}, ("results",)),
        ]
    },
    "error": _object(
        {
            "error": _object(
                {
                    "code": {"enum": list(ERROR_CLASSES)},
                    "message": _STRING,
                    "field": _STRING,
                },
                ("code", "message"),
                id_field=False,
            ),
        },
        ("error",),
    ),
}


_KEYS = tuple(f.name for f in dataclasses.fields(ServoKeys))

#: The messages of a servo session after its open request, in the document's order: the
#: reply, what the client publishes (a command of the session's kind, a close request, its
#: measured state), and what the worker publishes (setpoints and statuses).
SERVO_MESSAGES: dict[str, Schema] = {
    "servo.reply": _object(
        {
            "session": _STRING,
            "keys": _plain_object({name: _STRING for name in _KEYS}, _KEYS),
            "rate_hz": _NUMBER,
            "frame": _STRING,
        },
        ("session", "keys", "rate_hz", "frame"),
    ),
    **{
        f"servo.{kind}": fields.object_schema(request=False)
        for kind, fields in COMMAND_FIELDS.items()
    },
    "servo.close": CLOSE_FIELDS.object_schema(request=False),
    "servo.state": STATE_FIELDS.object_schema(request=False),
    "servo.setpoint": _plain_object(
        {
            "tick": {"description": "The deadline's index: t_0 + tick / rate_hz.", **_INTEGER},
            "command_seq": {
                "description": "The seq of the command used; null before the first.",
                "type": ["integer", "null"],
            },
            "q": _ref("vector"),
            "velocity": _ref("vector"),
            "status": {"enum": [s for s in STATUSES if s != "closed"]},
            "stamp": {"description": "Wall-clock time of the setpoint [s since 1970].", **_NUMBER},
            "future": {
                "description": "The next horizon - 1 setpoints, if the command stays.",
                "type": "array",
                "items": _plain_object(
                    {"q": _ref("vector"), "velocity": _ref("vector")}, ("q", "velocity")
                ),
            },
        },
        ("tick", "command_seq", "q", "velocity", "status", "stamp"),
    ),
    "servo.status": _plain_object(
        {
            "status": {"enum": list(STATUSES)},
            "tick": _INTEGER,
            "command_seq": {"type": ["integer", "null"]},
            "key": {
                "description": "Where a refused message came (error).",
                "enum": ["command", "state"],
            },
            "message": {"description": "Why it was refused (error).", **_STRING},
            "field": {"description": "The field at fault (error).", **_STRING},
            "reason": {"description": "Why the session ended (closed).", **_STRING},
        },
        ("status", "tick", "command_seq"),
    ),
}
SCHEMAS.update(SERVO_MESSAGES)


def _shared_definitions() -> dict[str, Schema]:
    """The named kinds of every declared request (``reference``, ...), by name."""
    found: dict[str, Schema] = {}
    for fields in REQUEST_FIELDS.values():
        for kind in fields.kinds():
            if kind.name and kind.name not in found:
                found[kind.name] = kind.schema
    return found


for _name, _schema in _shared_definitions().items():
    COMMON["$defs"].setdefault(_name, _schema)
for _endpoint, _fields in REQUEST_FIELDS.items():
    SCHEMAS[f"{_endpoint}.request"] = _fields.object_schema(request=True)
#: The document's order: each endpoint's request, then its reply; the error last.
_ORDER = [
    f"{endpoint}.{message}"
    for endpoint in (ROBOTS_ENDPOINT, *ROBOT_ENDPOINTS)
    for message in ("request", "reply")
]
_ORDER = [*_ORDER, *(name for name in SERVO_MESSAGES if name not in _ORDER), "error"]
SCHEMAS = dict(sorted(SCHEMAS.items(), key=lambda item: _ORDER.index(item[0])))


_BLOCK = re.compile(r"(<!-- schema: ([\w.]+) -->\s*```json\n)(.*?)(```)", flags=re.S)


def render(text: str) -> str:
    """Return the document ``text`` with each schema block rewritten from :data:`SCHEMAS`.

    A block is ``<!-- schema: <name> -->`` then a fenced JSON block; ``common`` is
    :data:`COMMON`.

    Raises:
        KeyError: A block names no schema.
    """

    def block(match: re.Match[str]) -> str:
        name = match.group(2)
        schema = COMMON if name == "common" else SCHEMAS[name]
        return f"{match.group(1)}{json.dumps(schema, indent=2)}\n{match.group(4)}"

    return _BLOCK.sub(block, text)


def main(argv: list[str]) -> int:
    """``python -m qpik.service.schemas DOC...``: rewrite the schema blocks of each document."""
    for name in argv:
        path = Path(name)
        path.write_text(render(path.read_text()))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
