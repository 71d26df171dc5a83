"""The tabletop scene the collision tests step through, shared by their files."""

from __future__ import annotations

import numpy as np
from qpik.robots import Box, HalfSpace, Sphere


def pose(position: list[float]) -> np.ndarray:
    """A translation by ``position`` [m] as a 4x4 pose."""
    transform = np.eye(4)
    transform[:3, 3] = position
    return transform


#: A tabletop scene in front of both arms: floor under the base, a table, a ball.
SCENE = (
    HalfSpace([0.0, 0.0, 1.0], -0.1, name="floor"),
    Sphere([0.45, 0.0, 0.45], 0.08, name="ball"),
    Box(pose([0.5, 0.0, 0.1]), [0.3, 0.6, 0.05], name="table"),
)

#: Collision-free starts of the sweep, arm above the table.
STARTS = {
    "panda": [0.0, 0.0, 0.0, -1.5708, 0.0, 1.8675, 0.0],
    "ur5": [2.673, -1.744, -1.335, -1.633, 1.571, -2.039],
}
