"""JSON Schemas (draft 2020-12) of every message of the protocol.

``docs/protocol.md`` prints each of them; the tests check that the document
and :data:`SCHEMAS` agree and validate real requests and replies against
them. Shared definitions live in :data:`COMMON` (``$id`` ``urn:qpik:common``)
and are referenced as ``urn:qpik:common#/$defs/<name>``.
"""

from __future__ import annotations

from typing import Any

from .protocol import ERROR_CLASSES

Schema = dict[str, Any]

DRAFT = "https://json-schema.org/draft/2020-12/schema"


def _ref(name: str) -> Schema:
    return {"$ref": f"urn:qpik:common#/$defs/{name}"}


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
}
_INFO_REQUIRED = ("name", "dof", "joints", "frames", "tip_frame", "base_frame", "backend")

#: Definitions shared by the message schemas.
COMMON: Schema = {
    "$schema": DRAFT,
    "$id": "urn:qpik:common",
    "$defs": {
        "id": {
            "description": "Optional request id, echoed in the reply and in the worker log.",
            "type": ["string", "integer"],
            "maxLength": 128,
        },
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
        "reference": {"enum": ["world_aligned", "local", "world"]},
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
        "info": {
            "type": "object",
            "properties": _INFO_PROPERTIES,
            "required": list(_INFO_REQUIRED),
            "additionalProperties": False,
        },
    },
}

_EMPTY_REQUEST = _object({})

#: One schema per message, named ``<endpoint>.request`` / ``<endpoint>.reply``, and ``error``.
SCHEMAS: dict[str, Schema] = {
    "robots.request": _EMPTY_REQUEST,
    "robots.reply": _object({"robots": {"type": "array", "items": _ref("info")}}, ("robots",)),
    "info.request": _EMPTY_REQUEST,
    "info.reply": _object(_INFO_PROPERTIES, _INFO_REQUIRED),
    "fk.request": _object(
        {"q": _ref("vector"), "frames": {"type": "array", "items": _STRING, "minItems": 1}},
        ("q",),
    ),
    "fk.reply": _object(
        {"poses": {"type": "object", "additionalProperties": _ref("pose")}}, ("poses",)
    ),
    "jacobian.request": _object(
        {"q": _ref("vector"), "frame": _STRING, "reference": _ref("reference")}, ("q",)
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
    "statics.request": _object(
        {
            "q": _ref("vector"),
            "frame": _STRING,
            "wrench": _object(
                {"force": _ref("vector3"), "torque": _ref("vector3")},
                ("force", "torque"),
                id_field=False,
            ),
            "reference": _ref("reference"),
        },
        ("q", "wrench"),
    ),
    "statics.reply": _object({"tau": _ref("vector")}, ("tau",)),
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
