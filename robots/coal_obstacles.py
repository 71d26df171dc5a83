"""Obstacles as coal collision objects, built once per obstacle value.

coal's shapes follow URDF's conventions too: ``coal.Box`` takes full edge
lengths, ``coal.Capsule`` and ``coal.Cylinder`` the radius and the length of
the cylindrical part along z, ``coal.Halfspace(n, d)`` the solid ``n . x <= d``.
"""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin

from .obstacles import Box, Capsule, Cylinder, HalfSpace, Obstacle, Sphere, pose_matrix


def coal_shape(obstacle: Obstacle) -> coal.CollisionGeometry:
    """Return the coal shape of an obstacle, in the obstacle's own frame."""
    if isinstance(obstacle, Sphere):
        return coal.Sphere(obstacle.radius)
    if isinstance(obstacle, Box):
        return coal.Box(*obstacle.size)
    if isinstance(obstacle, Capsule):
        return coal.Capsule(obstacle.radius, obstacle.length)
    if isinstance(obstacle, Cylinder):
        return coal.Cylinder(obstacle.radius, obstacle.length)
    if isinstance(obstacle, HalfSpace):
        return coal.Halfspace(np.array(obstacle.normal), obstacle.offset)
    raise TypeError(f"not an obstacle: {type(obstacle).__name__}")


class CoalObstacles:
    """One robot's cache of obstacles as coal shapes placed in Pinocchio's world.

    Keyed by the obstacle value, and holding only the obstacles of the last
    call: a static scene is converted once, while a moving obstacle (a new
    value each step) is converted each step without the cache growing.

    Attributes:
        transform_world_base: Pose of the robot's base frame in Pinocchio's world.
    """

    def __init__(self, transform_world_base: np.ndarray) -> None:
        self.transform_world_base = pin.SE3(transform_world_base)
        self._shapes: dict[Obstacle, tuple[coal.CollisionGeometry, pin.SE3]] = {}
        self._last: tuple[Obstacle, ...] | None = None
        self._placed: list[tuple[coal.CollisionGeometry, pin.SE3]] = []

    def placed(
        self, obstacles: tuple[Obstacle, ...]
    ) -> list[tuple[coal.CollisionGeometry, pin.SE3]]:
        """Return each obstacle's coal shape and its pose in Pinocchio's world."""
        if obstacles == self._last:  # the same scene as the last call: saves 10 us of hashing
            return self._placed
        previous, self._shapes = self._shapes, {}
        for obstacle in obstacles:
            if obstacle not in self._shapes:
                self._shapes[obstacle] = previous.get(obstacle) or (
                    coal_shape(obstacle),
                    self.transform_world_base * pin.SE3(pose_matrix(obstacle)),
                )
        self._last, self._placed = obstacles, [self._shapes[obstacle] for obstacle in obstacles]
        return self._placed
