"""The ``statics`` request: the joint torques that balance a wrench at a frame."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from qpik.robots import Robot
from qpik.robots.robot import Reference

from .fields import CONFIGURATION, FRAME, VECTOR3, Field, Fields, obj
from .jacobian import REFERENCE


def _wrench(values: dict[str, Any]) -> np.ndarray:
    return np.concatenate([values["force"], values["torque"]])


#: A wrench ``[f; n]`` (6,), from ``{"force", "torque"}``.
WRENCH = obj(
    Fields(
        (
            Field("force", VECTOR3, required=True, description="Force [N]."),
            Field("torque", VECTOR3, required=True, description="Torque [N m]."),
        )
    ),
    '{"force": [3], "torque": [3]}',
    _wrench,
)

#: The fields of a ``statics`` request.
STATICS_FIELDS = Fields(
    (
        Field("q", CONFIGURATION, required=True, description="Configuration [rad or m]."),
        Field("frame", FRAME, description="Frame the wrench acts at (absent: the tip frame)."),
        Field("wrench", WRENCH, required=True, description="Wrench, in `reference`'s axes."),
        Field("reference", REFERENCE, default="world_aligned"),
    )
)


@dataclass(frozen=True)
class StaticsRequest:
    """``statics``: the joint torques ``tau = J^T [f; n]`` balancing a wrench at ``frame``."""

    q: np.ndarray
    frame: str
    wrench: np.ndarray
    reference: Reference


def parse_statics(robot: Robot, body: dict[str, Any]) -> StaticsRequest:
    """Check a ``statics`` request (:data:`STATICS_FIELDS`)."""
    values = STATICS_FIELDS.read(robot, body)
    return StaticsRequest(values["q"], values["frame"], values["wrench"], values["reference"])
