"""``PoseTask``: what the tasks on a frame's pose share (costs, gain, priority, name, frame)."""

from __future__ import annotations

from typing import Any, TypedDict

import numpy as np
from qpik.robots.errors import InvalidInput

from ..checks import as_cost
from .task import Task


def check_frame_name(value: Any, field: str) -> str:
    """Return a frame name, or raise :class:`InvalidInput` (existence is checked per robot)."""
    if not isinstance(value, str) or not value:
        raise InvalidInput(field, "a frame name (non-empty string)", repr(value))
    return value


def frame_costs(position_cost: Any, orientation_cost: Any) -> np.ndarray:
    """Return the 6 costs ``[position x3, orientation x3]``, each part a scalar or 3 floats."""
    cost = np.empty(6)
    cost[:3] = as_cost(position_cost, 3, "position_cost")
    cost[3:] = as_cost(orientation_cost, 3, "orientation_cost")
    return cost


class PoseOptions(TypedDict, total=False):
    """The keyword arguments of every pose task (see :class:`PoseTask`)."""

    position_cost: Any
    orientation_cost: Any
    gain: Any
    priority: Any
    name: str | None


class PoseTask(Task):
    """The base of the tasks on one frame's pose (6 rows: position, then orientation).

    It checks, in this order, the costs, the gain, the priority, the name and the
    frame's name; a subclass then checks what is its own (a root frame, a target).

    Args:
        frame: Name of the robot frame to move.
        position_cost: Weight of the position error [1/m] (scalar or 3 floats, >= 0).
        orientation_cost: Weight of the orientation error [1/rad] (scalar or 3, >= 0).
        gain: Task gain ``alpha`` in ``[0, 1]``.
        priority: Priority level, 0 the highest.
        name: Label in reports (default: the task's kind).

    Raises:
        InvalidInput: A malformed argument (the field is named).
    """

    def __init__(
        self,
        frame: str,
        *,
        position_cost: Any = 1.0,
        orientation_cost: Any = 1.0,
        gain: Any = 1.0,
        priority: Any = 0,
        name: str | None = None,
    ) -> None:
        super().__init__(
            frame_costs(position_cost, orientation_cost), gain=gain, priority=priority, name=name
        )
        self.frame = check_frame_name(frame, "frame")
