"""Obstacles in the base frame, as typed values with URDF's conventions.

Each obstacle is a frozen dataclass checked when it is built: a bad radius, a
non-unit normal or a NaN raises :class:`~qpik.robots.errors.InvalidInput`
naming the field. The numbers are stored as tuples of floats, so an obstacle
is hashable and equal to another with the same values: the collision backends
key their cache of collision objects on it.

* ``Sphere(center, radius)``;
* ``Box(pose, size)``: ``size`` the full edge lengths along the pose's axes;
* ``Capsule(pose, radius, length)`` and ``Cylinder(pose, radius, length)``:
  axis along the pose's z, ``length`` that of the cylindrical part (a
  capsule adds a hemisphere of ``radius`` at each end);
* ``HalfSpace(normal, offset)``: the solid side is ``{x : normal . x <= offset}``,
  so ``HalfSpace([0, 0, 1], 0)`` is a floor at z = 0.

``pose`` is the 4x4 transform of the obstacle's frame in the base frame [m].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import InvalidInput
from .validation import as_transform, as_vector

#: Largest accepted deviation of a half-space normal's norm from 1.
NORMAL_TOLERANCE = 1e-9

Vector3 = tuple[float, float, float]
Pose = tuple[tuple[float, ...], ...]


def _vector3(value: Any, field: str) -> Vector3:
    x, y, z = (float(v) for v in as_vector(value, 3, field))
    return (x, y, z)


def _pose(value: Any, field: str) -> Pose:
    return tuple(tuple(float(v) for v in row) for row in as_transform(value, field))


def _length(value: Any, field: str, *, positive: bool) -> float:
    """Return a finite length [m], > 0 if ``positive`` else >= 0, or raise InvalidInput."""
    expected = "a finite length > 0 [m]" if positive else "a finite length >= 0 [m]"
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise InvalidInput(field, expected, type(value).__name__)
    number = float(value)
    if not math.isfinite(number) or number < 0.0 or (positive and number == 0.0):
        raise InvalidInput(field, expected, repr(number))
    return number


def _name(value: Any) -> str | None:
    if value is not None and not isinstance(value, str):
        raise InvalidInput("name", "a string or None", type(value).__name__)
    return value


def _set(obstacle: object, **values: Any) -> None:
    """Store checked values on a frozen dataclass (its one sanctioned write)."""
    for key, value in values.items():
        object.__setattr__(obstacle, key, value)


def _set_axial(obstacle: Capsule | Cylinder, *, positive_length: bool) -> None:
    """Check and store the pose, radius, length and name of a capsule or cylinder."""
    _set(
        obstacle,
        pose=_pose(obstacle.pose, "pose"),
        radius=_length(obstacle.radius, "radius", positive=True),
        length=_length(obstacle.length, "length", positive=positive_length),
        name=_name(obstacle.name),
    )


@dataclass(frozen=True)
class Sphere:
    """A ball of ``radius`` [m] about ``center`` [m] (base frame)."""

    center: Vector3
    radius: float
    name: str | None = None

    def __post_init__(self) -> None:
        _set(
            self,
            center=_vector3(self.center, "center"),
            radius=_length(self.radius, "radius", positive=True),
            name=_name(self.name),
        )


@dataclass(frozen=True)
class Box:
    """A box of full edge lengths ``size`` [m] along the axes of ``pose``, centred on it."""

    pose: Pose
    size: Vector3
    name: str | None = None

    def __post_init__(self) -> None:
        size = _vector3(self.size, "size")
        for length in size:
            _length(length, "size", positive=True)
        _set(self, pose=_pose(self.pose, "pose"), size=size, name=_name(self.name))


@dataclass(frozen=True)
class Capsule:
    """The points within ``radius`` [m] of a segment of ``length`` [m] on the pose's z axis.

    The segment runs from ``z = -length/2`` to ``z = +length/2`` in the pose's frame.
    """

    pose: Pose
    radius: float
    length: float
    name: str | None = None

    def __post_init__(self) -> None:
        _set_axial(self, positive_length=False)  # length 0: a sphere, still a capsule


@dataclass(frozen=True)
class Cylinder:
    """A solid cylinder of ``radius`` [m], ``length`` [m] along the pose's z, centred on it."""

    pose: Pose
    radius: float
    length: float
    name: str | None = None

    def __post_init__(self) -> None:
        _set_axial(self, positive_length=True)


@dataclass(frozen=True)
class HalfSpace:
    """The solid ``{x : normal . x <= offset}`` (base frame); ``normal`` unit, pointing out.

    Attributes:
        normal: Unit outward normal (to 1e-9; it is not normalised for you,
            since a scaled normal would silently scale ``offset``).
        offset: Signed distance [m] of the boundary plane from the base origin
            along ``normal``.
    """

    normal: Vector3
    offset: float
    name: str | None = None

    def __post_init__(self) -> None:
        normal = _vector3(self.normal, "normal")
        norm = math.sqrt(sum(n * n for n in normal))
        if abs(norm - 1.0) > NORMAL_TOLERANCE:
            raise InvalidInput("normal", "a unit vector", f"norm {norm!r}")
        if isinstance(self.offset, bool) or not isinstance(
            self.offset, (int, float, np.floating, np.integer)
        ):
            raise InvalidInput("offset", "a finite float [m]", type(self.offset).__name__)
        offset = float(self.offset)
        if not math.isfinite(offset):
            raise InvalidInput("offset", "a finite float [m]", repr(offset))
        _set(self, normal=normal, offset=offset, name=_name(self.name))


Obstacle = Sphere | Box | Capsule | Cylinder | HalfSpace

#: The obstacle types, for ``isinstance`` checks.
OBSTACLE_TYPES = (Sphere, Box, Capsule, Cylinder, HalfSpace)


def pose_matrix(obstacle: Obstacle) -> np.ndarray:
    """Return the obstacle's frame in the base frame as a 4x4 array [m].

    A sphere's frame is its centre with base axes. A half-space's is the base
    frame itself: its normal and offset already place it.
    """
    pose = np.eye(4)
    if isinstance(obstacle, Sphere):
        pose[:3, 3] = obstacle.center
    elif not isinstance(obstacle, HalfSpace):
        pose[:] = obstacle.pose
    return pose


def plane_pose(half_space: HalfSpace) -> np.ndarray:
    """Return a 4x4 frame [m] on a half-space's plane: origin ``offset * normal``, z ``normal``.

    The solid side is the frame's ``z <= 0``; x and y are any unit vectors
    that complete a right-handed frame.
    """
    z = np.array(half_space.normal)
    helper = np.eye(3)[int(np.argmin(np.abs(z)))]
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    pose[:3, 3] = half_space.offset * z
    return pose


def obstacle_label(obstacle: Obstacle, index: int) -> str:
    """Return the obstacle's name, or ``obstacles[index]`` for an unnamed one."""
    return obstacle.name if obstacle.name is not None else f"obstacles[{index}]"
