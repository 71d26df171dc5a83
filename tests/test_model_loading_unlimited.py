"""Unlimited joints (URDF revolute without bounds, MJCF ``limited="false"``): no warnings.

Kinova's Gen3 URDF has such joints, and a worker calls ``Robot.middle`` on
every robot at start-up, where ``-inf + inf`` is NaN and a RuntimeWarning.
Every test here turns warnings into errors, so any inf arithmetic in loading
or basic use fails it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from qpik.robots import MujocoRobot, Robot, load_mjcf, load_urdf, mujoco_model

pytestmark = pytest.mark.filterwarnings("error")

#: A continuous joint (bounded to [-pi, pi]), a revolute joint whose <limit> has
#: no lower/upper (URDF reads 0 and 0: no range, so unlimited), a limited one.
UNLIMITED_URDF = """<robot name="gen3_like">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="tip"/>
  <joint name="spin" type="continuous"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.15"/><axis xyz="0 0 1"/><limit effort="39" velocity="1.39"/></joint>
  <joint name="free_turn" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0 0 0.2"/><axis xyz="0 1 0"/><limit effort="39" velocity="1.39"/></joint>
  <joint name="elbow" type="revolute"><parent link="l2"/><child link="tip"/>
    <origin xyz="0.3 0 0"/><axis xyz="0 1 0"/><limit lower="-2.4" upper="1.0" effort="9"/></joint>
</robot>"""

UNLIMITED_MJCF = """<mujoco model="unlimited_mjcf">
  <compiler angle="radian"/>
  <worldbody>
    <body name="l1" pos="0 0 0.15">
      <joint name="spin" axis="0 0 1" limited="false"/>
      <geom type="sphere" size="0.03"/>
      <body name="l2" pos="0 0 0.2">
        <joint name="free_turn" axis="0 1 0"/>
        <geom type="sphere" size="0.03"/>
        <body name="l3" pos="0.3 0 0">
          <joint name="elbow" axis="0 1 0" range="-2.4 1.0"/>
          <geom type="sphere" size="0.03"/>
          <site name="tip"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def urdf_pinocchio() -> Robot:
    return load_urdf(UNLIMITED_URDF, "tip")


def urdf_mujoco() -> Robot:
    robot = load_urdf(UNLIMITED_URDF, "tip")
    return MujocoRobot(mujoco_model(robot), name=robot.name, tip_frame="tip")


def mjcf_mujoco() -> Robot:
    return load_mjcf(UNLIMITED_MJCF, "tip")


LOADERS = {"urdf-pinocchio": urdf_pinocchio, "urdf-mujoco": urdf_mujoco, "mjcf": mjcf_mujoco}

#: Expected ranges [rad]: the URDF's continuous joint is bounded to [-pi, pi]
#: by load_urdf; MJCF's limited="false" stays unlimited.
EXPECTED_LOWER = {
    "urdf-pinocchio": [-math.pi, -np.inf, -2.4],
    "urdf-mujoco": [-math.pi, -np.inf, -2.4],
    "mjcf": [-np.inf, -np.inf, -2.4],
}


@pytest.fixture(params=sorted(LOADERS))
def loaded(request: pytest.FixtureRequest) -> tuple[str, Robot]:
    return request.param, LOADERS[request.param]()


def test_the_warnings_filter_is_on():
    with pytest.raises(RuntimeWarning):
        np.add(np.array([-np.inf]), np.array([np.inf]))


def test_ranges_of_unlimited_joints(loaded):
    case, robot = loaded
    np.testing.assert_array_equal(robot.lower, EXPECTED_LOWER[case])
    np.testing.assert_array_equal(robot.upper, -np.array(EXPECTED_LOWER[case][:2] + [-1.0]))


def test_middle_is_the_range_centre_or_the_neutral_value(loaded):
    case, robot = loaded
    # [-pi, pi] -> 0; unlimited -> 0 (no middle: the neutral value); [-2.4, 1.0] -> -0.7
    np.testing.assert_allclose(robot.middle(), [0.0, 0.0, -0.7], atol=1e-15)
    np.testing.assert_array_equal(robot.neutral(), [0.0, 0.0, 0.0])


@pytest.mark.parametrize(
    ("lower", "upper", "expected"),
    [
        ([1.0, -np.inf, -np.inf], [np.inf, -0.5, np.inf], [1.0, -0.5, 0.0]),  # half-bounded: clip 0
        ([-1.0, 0.2], [3.0, 0.6], [1.0, 0.4]),
    ],
)
def test_middle_of_half_bounded_ranges(lower, upper, expected):
    robot = urdf_pinocchio()
    robot.lower, robot.upper = np.array(lower), np.array(upper)
    np.testing.assert_allclose(robot.middle(), expected, atol=1e-15)


def test_basic_use_raises_no_warning(loaded, rng):
    _, robot = loaded
    q_middle = robot.middle()
    for q in [q_middle, robot.neutral()] + [robot.random(rng) for _ in range(10)]:
        assert np.all(np.abs(q[:2]) <= math.pi)  # unlimited joints sampled in [-pi, pi]
        pose, J = robot.fk(q), robot.jacobian(q)
        np.testing.assert_allclose(robot.geometric_jacobian(q), J, atol=1e-12)
        assert np.all(np.isfinite(pose)) and np.all(np.isfinite(J))
    # the tip is 0.3 m out along l2's x axis, 0.35 m up, at the middle
    np.testing.assert_allclose(robot.fk(q_middle)[:3, 3], [0.3, 0.0, 0.35], atol=1e-12)
    robot.copy().fk(q_middle)
