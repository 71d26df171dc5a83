"""``PairDistance``: the signed distance between two bodies and where it is reached."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PairDistance:
    """The distance between two bodies, a robot link and a link or an obstacle.

    Attributes:
        a: Name of the first side (a link of the robot).
        b: Name of the second side (a link, or an obstacle's name, or
            ``obstacles[i]`` for an unnamed one).
        distance: Signed distance [m]: the gap between them, negative (the
            penetration depth) when they overlap.
        point_a: Witness point on ``a`` in the base frame [m].
        point_b: Witness point on ``b`` in the base frame [m]; apart,
            ``|point_b - point_a| = distance``.
        normal: Unit vector from ``a`` to ``b`` in the base frame: moving
            ``a`` along ``-normal`` opens the gap.
    """

    a: str
    b: str
    distance: float
    point_a: np.ndarray
    point_b: np.ndarray
    normal: np.ndarray
