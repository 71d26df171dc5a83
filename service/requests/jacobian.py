"""The ``jacobian`` request: the Jacobian of a frame at a configuration, in a reference."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from qpik.robots import Robot
from qpik.robots.robot import Reference

from .fields import CONFIGURATION, FRAME, Field, Fields, choice

#: Jacobian references (Pinocchio's meaning, with the base frame as world).
REFERENCES: tuple[Reference, ...] = ("local", "world", "world_aligned")

#: A Jacobian reference, shared with ``statics``.
REFERENCE = choice(REFERENCES, name="reference")

#: The fields of a ``jacobian`` request.
JACOBIAN_FIELDS = Fields(
    (
        Field("q", CONFIGURATION, required=True, description="Configuration [rad or m]."),
        Field("frame", FRAME, description="Frame (absent: the tip frame)."),
        Field("reference", REFERENCE, default="world_aligned"),
    )
)


@dataclass(frozen=True)
class JacobianRequest:
    """``jacobian``: the 6 x dof Jacobian of ``frame`` at ``q`` in ``reference``."""

    q: np.ndarray
    frame: str
    reference: Reference


def parse_jacobian(robot: Robot, body: dict[str, Any]) -> JacobianRequest:
    """Check a ``jacobian`` request (:data:`JACOBIAN_FIELDS`)."""
    values = JACOBIAN_FIELDS.read(robot, body)
    return JacobianRequest(values["q"], values["frame"], cast(Reference, values["reference"]))
