"""The ``distances`` request: signed distances between the links, and to obstacles, at ``q``."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from qpik.robots import Obstacle, Robot

from .fields import BOOLEAN, CONFIGURATION, Field, Fields, number, optional
from .obstacles import OBSTACLES, ObstacleCache, request_obstacles

#: The fields of a ``distances`` request.
DISTANCES_FIELDS = Fields(
    (
        Field("q", CONFIGURATION, required=True, description="Configuration [rad or m]."),
        Field("obstacles", OBSTACLES, default=[], description="Obstacles in the base frame."),
        Field(
            "self_collision",
            BOOLEAN,
            default=True,
            description="Also report the pairs of links that may collide.",
        ),
        Field(
            "max_distance",
            optional(number(unit="m")),
            description="Leave out the pairs farther apart than this [m] (absent: none).",
        ),
    )
)


@dataclass(frozen=True)
class DistancesRequest:
    """``distances``: the pairs of :meth:`Robot.distances <qpik.robots.Robot.distances>`.

    Attributes:
        q: Configuration [rad or m].
        obstacles: Obstacles in the base frame.
        self_collision: Whether to report link-link pairs.
        max_distance: Pairs farther apart are left out [m] (``inf``: none is).
    """

    q: np.ndarray
    obstacles: tuple[Obstacle, ...]
    self_collision: bool
    max_distance: float


def parse_distances(
    robot: Robot, body: dict[str, Any], cache: ObstacleCache | None = None
) -> DistancesRequest:
    """Check a ``distances`` request (:data:`DISTANCES_FIELDS`).

    ``cache`` holds the obstacle sets read for earlier requests (see
    :class:`~qpik.service.requests.obstacles.ObstacleCache`); None reads them anew.
    """
    values = DISTANCES_FIELDS.read(robot, body, skip=("obstacles",))
    limit = values["max_distance"]
    return DistancesRequest(
        q=values["q"],
        obstacles=request_obstacles(robot, body, cache),
        self_collision=values["self_collision"],
        max_distance=math.inf if limit is None else limit,
    )
