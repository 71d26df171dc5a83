"""Collision geometry: obstacle values, robot collision models, signed distances.

Distances are held to closed forms on tiny inline models and to coal called
directly on the same shapes; obstacles to their validation rules.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from qpik.robots import Box, Capsule, Cylinder, HalfSpace, InvalidInput, Sphere


def translation(x: float, y: float, z: float) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, 3] = (x, y, z)
    return pose


# -- obstacles ---------------------------------------------------------------------------------


def test_obstacles_are_values_equal_and_hashable():
    pose = translation(0.1, 0.2, 0.3)
    first = Box(pose, [0.1, 0.2, 0.3], name="table")
    second = Box(pose.tolist(), (0.1, 0.2, 0.3), name="table")
    assert first == second
    assert hash(first) == hash(second)
    assert len({first, second, Sphere([0, 0, 0], 0.1)}) == 2
    assert first.size == (0.1, 0.2, 0.3)
    np.testing.assert_array_equal(np.array(first.pose), pose)


def test_floor_half_space_holds_its_normal_and_offset():
    floor = HalfSpace([0, 0, 1], 0)
    assert floor.normal == (0.0, 0.0, 1.0)
    assert floor.offset == 0.0
    assert floor.name is None


@pytest.mark.parametrize(
    ("build", "field", "message"),
    [
        (lambda: Sphere([0, 0, 0], -0.1), "radius", "radius: expected a finite length > 0 [m]"),
        (lambda: Sphere([0, 0, 0], 0.0), "radius", "got 0.0"),
        (lambda: Sphere([0, 0, math.nan], 0.1), "center", "a NaN or Inf entry"),
        (lambda: Sphere([0, 0], 0.1), "center", "3 finite floats"),
        (lambda: Sphere([0, 0, 0], math.inf), "radius", "got inf"),
        (lambda: Sphere([0, 0, 0], "0.1"), "radius", "got str"),
        (lambda: Sphere([0, 0, 0], 0.1, name=3), "name", "a string or None"),
        (lambda: Box(np.eye(4), [0.1, -0.2, 0.3]), "size", "got -0.2"),
        (lambda: Box(np.eye(3), [0.1, 0.2, 0.3]), "pose", "a finite 4x4 matrix"),
        (lambda: Box(2 * np.eye(4), [0.1, 0.2, 0.3]), "pose", "a rotation matrix"),
        (lambda: Capsule(np.eye(4), 0.1, -1.0), "length", "a finite length >= 0 [m]"),
        (lambda: Capsule(np.eye(4), -0.1, 1.0), "radius", "got -0.1"),
        (lambda: Cylinder(np.eye(4), 0.1, 0.0), "length", "a finite length > 0 [m]"),
        (lambda: HalfSpace([0, 0, 2], 0.0), "normal", "a unit vector, got norm 2.0"),
        (lambda: HalfSpace([0, 0, 1], math.nan), "offset", "a finite float [m], got nan"),
        (lambda: HalfSpace([0, 0, 1], None), "offset", "got NoneType"),
    ],
)
def test_bad_obstacle_values_name_their_field(build, field, message):
    with pytest.raises(InvalidInput) as caught:
        build()
    assert caught.value.field == field
    assert message in str(caught.value)
    assert str(caught.value).startswith(f"{field}: ")


def test_a_capsule_of_zero_length_is_a_sphere_and_allowed():
    capsule = Capsule(np.eye(4), 0.1, 0)
    assert capsule.length == 0.0
    assert isinstance(capsule.length, float)
