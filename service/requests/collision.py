"""Collision avoidance in ``step`` and ``ik``: the obstacles, self-collision, and the options.

A ``step`` with ``obstacles`` or ``"self_collision": true`` adds a
:class:`~qpik.solvers.CollisionLimit` to its limits, with the options of its
``collision`` object (``minimum_distance``, ``detection_distance``, ``gain``;
the defaults are the limit's own, read from its signature). An ``ik`` with
either passes them to :func:`~qpik.solvers.solve_ik`, with the
``minimum_distance`` of its ``collision`` object.

Building a limit checks its obstacles against the robot's frames and builds
the collision geometry with one distance query (a millisecond on panda), so
a :class:`CollisionLimitCache` keeps the limits built for earlier requests by
what they were built from: a control loop that sends the same scene at every
tick builds its limit once.
"""

from __future__ import annotations

import inspect
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

from qpik.robots import Obstacle, Robot
from qpik.robots.errors import InvalidInput
from qpik.solvers import CollisionLimit, solve_ik

from .fields import BOOLEAN, Field, Fields, Kind, number, obj
from .obstacles import OBSTACLES

_LIMIT = inspect.signature(CollisionLimit).parameters

#: The collision limit's defaults [m, m, fraction], read from its signature so that the
#: protocol's cannot drift from the library's.
MINIMUM_DISTANCE: float = _LIMIT["minimum_distance"].default
DETECTION_DISTANCE: float = _LIMIT["detection_distance"].default
GAIN: float = _LIMIT["gain"].default

#: ``solve_ik``'s minimum distance [m].
IK_MINIMUM_DISTANCE: float = inspect.signature(solve_ik).parameters["minimum_distance"].default


@dataclass(frozen=True)
class CollisionRequest:
    """What a request's collision limit is built from (hashable: a cache key).

    Attributes:
        obstacles: Obstacles in the base frame.
        self_collision: Whether link-link pairs are kept apart too.
        minimum_distance: The gap to keep [m]; negative allows that much overlap.
        detection_distance: Pairs farther apart add no row [m] (``step`` only).
        gain: Fraction of the gap above ``minimum_distance`` one step may close
            (``step`` only).
    """

    obstacles: tuple[Obstacle, ...]
    self_collision: bool
    minimum_distance: float
    detection_distance: float = DETECTION_DISTANCE
    gain: float = GAIN


def _minimum_distance(default: float) -> Field:
    return Field(
        "minimum_distance",
        number(unit="m"),
        default=default,
        description="The gap to keep [m]; negative allows that much overlap.",
    )


#: The ``collision`` options of a ``step``: the collision limit's own.
STEP_COLLISION = obj(
    Fields(
        (
            _minimum_distance(MINIMUM_DISTANCE),
            Field(
                "detection_distance",
                number(unit="m"),
                default=DETECTION_DISTANCE,
                description="Pairs farther apart add no row [m]; > minimum_distance.",
            ),
            Field(
                "gain",
                number(exclusive_minimum=0, maximum=1),
                default=GAIN,
                description="Fraction of the gap above minimum_distance one step may close.",
            ),
        )
    ),
    '{"minimum_distance"?, "detection_distance"?, "gain"?}',
)

#: The ``collision`` options of an ``ik``: the gap a solution keeps.
IK_COLLISION = obj(Fields((_minimum_distance(IK_MINIMUM_DISTANCE),)), '{"minimum_distance"?}')


def collision_fields(options: Kind, self_collision: str) -> tuple[Field, ...]:
    """The fields ``obstacles``, ``self_collision`` (default false) and ``collision``."""
    return (
        Field("obstacles", OBSTACLES, default=[], description="Obstacles in the base frame."),
        Field("self_collision", BOOLEAN, default=False, description=self_collision),
        Field(
            "collision",
            options,
            default={},
            description="Options, used when there are obstacles or self_collision is true.",
        ),
    )


def collision_request(
    obstacles: tuple[Obstacle, ...], self_collision: bool, options: dict[str, Any]
) -> CollisionRequest | None:
    """The request's collision limit, or None when it has nothing to keep apart."""
    if not obstacles and not self_collision:
        return None
    return CollisionRequest(obstacles, self_collision, **options)


#: Most collision limits a :class:`CollisionLimitCache` keeps.
COLLISION_CACHE_SIZE = 16


class CollisionLimitCache:
    """The collision limits built for earlier ``step`` requests, by their :class:`CollisionRequest`.

    A limit holds only what it was built from (no state from one step to the
    next), so reusing one changes no answer. Only limits built without an
    error are kept. Not thread-safe: a robot's cache is used under its lock.

    Args:
        capacity: Most limits kept; the least recently used goes when a new one comes.
    """

    def __init__(self, capacity: int = COLLISION_CACHE_SIZE) -> None:
        self.capacity = capacity
        self._limits: OrderedDict[CollisionRequest, CollisionLimit] = OrderedDict()

    def __len__(self) -> int:
        return len(self._limits)

    def get(self, robot: Robot, request: CollisionRequest) -> CollisionLimit:
        """Return the limit of ``request`` on ``robot``, cached or built and kept.

        Raises:
            InvalidInput: An option the limit refuses, named ``collision.<option>``,
                or an obstacle named like a frame of the robot (``obstacles[i].name``).
            ModelError: The robot has no collision geometry.
        """
        limit = self._limits.get(request)
        if limit is not None:
            self._limits.move_to_end(request)
            return limit
        limit = build_collision_limit(robot, request)
        self._limits[request] = limit
        if len(self._limits) > self.capacity:
            self._limits.popitem(last=False)
        return limit


def build_collision_limit(robot: Robot, request: CollisionRequest) -> CollisionLimit:
    """Return a new :class:`~qpik.solvers.CollisionLimit` of ``request``, errors renamed."""
    try:
        return CollisionLimit(
            robot,
            request.obstacles,
            request.self_collision,
            minimum_distance=request.minimum_distance,
            detection_distance=request.detection_distance,
            gain=request.gain,
        )
    except InvalidInput as exc:
        field = exc.field or ""
        if field in ("minimum_distance", "detection_distance", "gain"):
            raise InvalidInput(f"collision.{field}", exc.expected, exc.got) from exc
        raise
