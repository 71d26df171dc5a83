"""The ``fk`` request: poses of one or more frames at a configuration."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from qpik.robots import Robot
from qpik.robots.errors import InvalidInput

from .fields import CONFIGURATION, Field, Fields, Kind, frame_name


def _frames(robot: Robot, value: Any, at: str) -> tuple[str, ...]:
    """Distinct frames of ``robot`` (None: its tip frame alone)."""
    if value is None:
        return (robot.tip_frame,)
    if not isinstance(value, list) or not value:
        raise InvalidInput(at, "a non-empty list of frame names", type(value).__name__)
    names = tuple(frame_name(robot, f, field=f"{at}[{i}]") for i, f in enumerate(value))
    if len(set(names)) != len(names):
        first = next(i for i, name in enumerate(names) if name in names[:i])
        raise InvalidInput(f"{at}[{first}]", "distinct frame names", f"{names[first]!r} again")
    return names


#: Frame names, none twice.
FRAMES = Kind(
    _frames,
    {"type": "array", "items": {"type": "string"}, "minItems": 1, "uniqueItems": True},
    robot_default=True,
)

#: The fields of an ``fk`` request.
FK_FIELDS = Fields(
    (
        Field("q", CONFIGURATION, required=True, description="Configuration [rad or m]."),
        Field("frames", FRAMES, description="Frames to place (absent: the tip frame)."),
    )
)


@dataclass(frozen=True)
class FkRequest:
    """``fk``: poses of ``frames`` at ``q``."""

    q: np.ndarray
    frames: tuple[str, ...]


def parse_fk(robot: Robot, body: dict[str, Any]) -> FkRequest:
    """Check an ``fk`` request (:data:`FK_FIELDS`)."""
    values = FK_FIELDS.read(robot, body)
    return FkRequest(values["q"], values["frames"])
