"""The MuJoCo backend: the same kinematics as Pinocchio, and MJCF models of its own."""

from __future__ import annotations

import numpy as np
import pytest
from qpik.robots import (
    InvalidInput,
    ModelError,
    MujocoRobot,
    UnknownFrame,
    available,
    load,
    load_mjcf,
)

REFERENCES = ("world", "local", "world_aligned")


@pytest.mark.parametrize("name", available())
def test_both_backends_agree(name, rng):
    pinocchio, mujoco = load(name), load(name, backend="mujoco")
    assert isinstance(mujoco, MujocoRobot) and mujoco.backend == "mujoco"
    assert pinocchio.joint_names == mujoco.joint_names
    np.testing.assert_allclose(pinocchio.lower, mujoco.lower, atol=1e-12)
    np.testing.assert_allclose(pinocchio.upper, mujoco.upper, atol=1e-12)
    np.testing.assert_array_equal(pinocchio.velocity_limit, mujoco.velocity_limit)
    for _ in range(20):
        q = pinocchio.random(rng)
        np.testing.assert_allclose(mujoco.fk(q), pinocchio.fk(q), atol=1e-9)
        for reference in REFERENCES:
            np.testing.assert_allclose(
                mujoco.jacobian(q, reference=reference),
                pinocchio.jacobian(q, reference=reference),
                atol=1e-9,
            )


ARM_MJCF = """<mujoco model="slider_arm">
  <compiler angle="radian"/>
  <worldbody>
    <body name="base" pos="0 0 0.1">
      <geom name="base_geom" type="box" size="0.05 0.05 0.05"/>
      <body name="link1" pos="0 0 0.2">
        <joint name="yaw" type="hinge" axis="0 0 1" range="-2 2"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.02"/>
        <body name="link2" pos="0.3 0 0" euler="0.3 0 0">
          <joint name="slide" type="slide" axis="1 0 0" range="0 0.2"/>
          <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.02"/>
          <body name="link3" pos="0.2 0 0">
            <joint name="pitch" type="hinge" axis="0 1 0" limited="false"/>
            <geom name="finger" type="box" pos="0.05 0.01 0" size="0.05 0.01 0.01"/>
            <site name="tool" pos="0.1 0 0.02" euler="0 0.5 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def finite_difference_jacobian(robot, q, frame, h=1e-6):
    import pinocchio as pin

    J = np.zeros((6, robot.dof))
    T = robot.fk(q, frame)
    for j in range(robot.dof):
        step = np.zeros(robot.dof)
        step[j] = h
        T_plus, T_minus = robot.fk(q + step, frame), robot.fk(q - step, frame)
        J[:3, j] = (T_plus[:3, 3] - T_minus[:3, 3]) / (2 * h)
        J[3:, j] = (
            pin.log3(T_plus[:3, :3] @ T[:3, :3].T) - pin.log3(T_minus[:3, :3] @ T[:3, :3].T)
        ) / (2 * h)
    return J


def test_mjcf_model_sites_bodies_geoms(tmp_path, rng):
    path = tmp_path / "arm.xml"
    path.write_text(ARM_MJCF)
    for source in (ARM_MJCF, path):
        robot = load_mjcf(source, "tool", velocity_limits={"yaw": 1.0, "slide": 0.5})
        assert robot.name == "slider_arm"
        assert robot.joint_names == ("yaw", "slide", "pitch")
        assert robot.prismatic.tolist() == [False, True, False]
        np.testing.assert_allclose(robot.lower[:2], [-2, 0])
        assert np.isinf(robot.lower[2]) and np.isinf(robot.upper[2])  # limited="false"
        np.testing.assert_allclose(robot.velocity_limit[:2], [1.0, 0.5])
        assert np.isinf(robot.velocity_limit[2])  # MJCF has none, none was given
    for frame in ("tool", "link3", "finger", "link2"):
        for _ in range(10):
            q = robot.random(rng)
            J = robot.jacobian(q, frame)
            np.testing.assert_allclose(finite_difference_jacobian(robot, q, frame), J, atol=1e-6)
            for reference in REFERENCES:
                np.testing.assert_allclose(
                    robot.geometric_jacobian(q, frame, reference),
                    robot.jacobian(q, frame, reference),
                    atol=1e-12,
                )
    # the base geom does not move; link2 is not moved by "pitch"
    assert not robot.carriers(robot.frame_id("base_geom")).any()
    assert robot.carriers(robot.frame_id("link2")).tolist() == [True, True, False]


def test_mjcf_base_frame(rng):
    world = load_mjcf(ARM_MJCF, "tool")
    based = load_mjcf(ARM_MJCF, "tool", base_frame="base")
    for _ in range(5):
        q = world.random(rng)
        T = based.fk(q)
        expected = np.linalg.inv(world.fk(q, "base")) @ world.fk(q)
        np.testing.assert_allclose(T, expected, atol=1e-12)
        np.testing.assert_allclose(based.fk(q, "base"), np.eye(4), atol=1e-12)
    # joints that move the base are off the chain: locked, at 0 clipped into range
    above = load_mjcf(ARM_MJCF, "tool", base_frame="link2")
    assert above.joint_names == ("pitch",) and above.locked_joints == {"yaw": 0.0, "slide": 0.0}


@pytest.mark.parametrize(
    ("joint", "message"),
    [
        ('<freejoint name="float"/>', "free and ball joints are not supported"),
        ('<joint name="shoulder" type="ball"/>', "free and ball joints are not supported"),
    ],
)
def test_free_and_ball_joints_are_rejected(joint, message):
    xml = f"""<mujoco><worldbody><body name="b">{joint}
      <geom type="sphere" size="0.1"/><site name="tip"/></body></worldbody></mujoco>"""
    with pytest.raises(ModelError, match=message):
        load_mjcf(xml, "tip")


def test_bad_mjcf_input():
    with pytest.raises(ModelError, match="MuJoCo cannot compile"):
        load_mjcf("<mujoco><worldbody><body></mujoco>", "tip")
    with pytest.raises(UnknownFrame, match="no frame 'nope'"):
        load_mjcf(ARM_MJCF, "nope")
    with pytest.raises(InvalidInput, match="velocity_limits"):
        load_mjcf(ARM_MJCF, "tool", velocity_limits={"elbow": 1.0})
    with pytest.raises(InvalidInput, match="backend: expected one of"):
        load("panda", backend="bullet")


def test_copies_are_independent(rng):
    robot = load("panda", backend="mujoco")
    other = robot.copy()
    q1, q2 = robot.random(rng), robot.random(rng)
    T1 = robot.fk(q1)
    other.fk(q2)
    np.testing.assert_allclose(robot.fk(q1), T1)
    assert other.configuration is not robot.configuration
