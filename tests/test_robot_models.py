"""Bundled robots, URDF loading rules, and typed errors for bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from qpik.robots import (
    InvalidInput,
    ModelError,
    QpikError,
    UnknownFrame,
    UnknownRobot,
    available,
    load,
    load_urdf,
)
from qpik.robots.catalog import robots_folder

EXPECTED_DOF = {"panda": 7, "ur3": 6, "ur5": 6, "ur10": 6, "xarm7": 7, "kinova": 6, "z1": 6}


def test_bundled_robots_include_the_required_arms():
    names = available()
    assert names == sorted(names)
    assert {"panda", "ur5", "ur10"} <= set(names)
    for name, dof in EXPECTED_DOF.items():
        assert load(name).dof == dof, name


def test_urdfs_come_from_the_installed_package():
    folder = robots_folder()
    assert (folder / "panda_description" / "urdf" / "panda.urdf").is_file()
    assert "site-packages" in str(folder) or "dist-packages" in str(folder)


def test_panda_chain(panda):
    assert panda.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert panda.tip_frame == "panda_hand_tcp" and panda.base_frame == "panda_link0"
    assert panda.locked_joints == {"panda_finger_joint1": 0.04, "panda_finger_joint2": 0.04}
    np.testing.assert_allclose(panda.upper[0], 2.8973)
    np.testing.assert_allclose(panda.velocity_limit[:4], 2.175)
    # the TCP sits 0.1034 m beyond the hand along the hand's z axis
    q = panda.neutral()
    hand, tcp = panda.fk(q, "panda_hand"), panda.fk(q)
    np.testing.assert_allclose(np.linalg.inv(hand) @ tcp[:, 3], [0, 0, 0.1034, 1], atol=1e-9)


def test_every_robot_has_consistent_facts(robot, rng):
    assert len(robot.joint_names) == robot.dof
    assert robot.tip_frame in robot.frames and robot.base_frame in robot.frames
    assert np.all(robot.lower < robot.upper)
    assert np.all(robot.velocity_limit > 0)
    for _ in range(20):
        q = robot.random(rng)
        assert np.all(q >= robot.lower) and np.all(q <= robot.upper)
    n = robot.neutral()
    assert np.all(n >= robot.lower) and np.all(n <= robot.upper)
    np.testing.assert_allclose(robot.fk(robot.neutral(), robot.base_frame), np.eye(4), atol=1e-12)


def test_copies_have_their_own_workspace(panda, rng):
    other = panda.copy()
    assert other.data is not panda.data and other.model is panda.model
    q1, q2 = panda.random(rng), panda.random(rng)
    T1 = panda.fk(q1)
    other.fk(q2)
    np.testing.assert_allclose(panda.fk(q1), T1)


ARM_URDF = """<robot name="tiny">
  <link name="base"/>
  <link name="l1"><visual><geometry>
    <mesh filename="package://nowhere/missing.stl"/></geometry></visual></link>
  <link name="l2"/><link name="tip"/><link name="finger"/>
  <joint name="spin" type="continuous"><parent link="base"/><child link="l1"/>
    <axis xyz="0 0 1"/></joint>
  <joint name="lift" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0 0 0.2"/><axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="1"/></joint>
  <joint name="wrist" type="revolute"><parent link="l2"/><child link="tip"/>
    <origin xyz="0.3 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" effort="1" velocity="1.5"/></joint>
  <joint name="grip" type="prismatic"><parent link="tip"/><child link="finger"/>
    <axis xyz="1 0 0"/><limit lower="0" upper="0.05" effort="1" velocity="0.1"/></joint>
</robot>"""


def test_urdf_rules_continuous_missing_meshes_missing_velocity(tmp_path):
    path = tmp_path / "tiny.urdf"
    path.write_text(ARM_URDF)
    for source in (ARM_URDF, path, str(path)):
        robot = load_urdf(source, "tip")
        assert robot.name == "tiny"
        assert robot.joint_names == ("spin", "lift", "wrist")  # grip is off the chain: locked
        np.testing.assert_allclose(robot.lower[0], -math.pi)  # continuous: [-pi, pi]
        np.testing.assert_allclose(robot.upper[0], math.pi)
        assert np.isinf(robot.velocity_limit[0]) and np.isinf(robot.velocity_limit[1])
        np.testing.assert_allclose(robot.velocity_limit[2], 1.5)
        assert robot.locked_joints == {"grip": 0.0}


def test_locked_joint_values_are_applied():
    at_zero = load_urdf(ARM_URDF, "finger")
    assert at_zero.joint_names == ("spin", "lift", "wrist", "grip")
    locked = load_urdf(ARM_URDF, "tip", locked_joints={"grip": 0.03})
    assert locked.locked_joints == {"grip": 0.03}
    bad = {"nope": 1.0}
    with pytest.raises(InvalidInput, match="locked_joints"):
        load_urdf(ARM_URDF, "tip", locked_joints=bad)
    with pytest.raises(InvalidInput, match="'lift' is on it"):
        load_urdf(ARM_URDF, "tip", locked_joints={"lift": 0.1})


def test_bad_models_raise_model_errors(tmp_path):
    with pytest.raises(ModelError, match="not valid URDF XML"):
        load_urdf("<robot name='x'><link", "tip")
    with pytest.raises(ModelError, match="cannot read URDF file"):
        load_urdf(tmp_path / "absent.urdf", "tip")
    with pytest.raises(UnknownFrame, match="no frame 'nowhere'") as info:
        load_urdf(ARM_URDF, "nowhere")
    assert info.value.field == "tip_frame"
    with pytest.raises(ModelError, match="no joint moves"):
        load_urdf(ARM_URDF, "base")


def test_unknown_robot():
    with pytest.raises(UnknownRobot, match="unknown robot 'r2d2'") as info:
        load("r2d2")
    assert info.value.code == "unknown_robot" and "panda" in info.value.known
    assert isinstance(info.value, QpikError)


@pytest.mark.parametrize(
    ("q", "got"),
    [
        ([0.0] * 6, "list of length 6"),
        ([0.0] * 8, "list of length 8"),
        ([0.0] * 6 + [float("nan")], "a NaN or Inf entry"),
        ([0.0] * 6 + [float("inf")], "a NaN or Inf entry"),
        ("seven", "got str"),
        ([[0.0] * 7], "array of shape (1, 7)"),
        (None, "array of shape ()"),
    ],
)
def test_bad_configuration_names_the_field_and_shape(panda, q, got):
    for call in (panda.fk, panda.jacobian, panda.geometric_jacobian, panda.joint_axes):
        with pytest.raises(InvalidInput) as info:
            call(q)
        assert info.value.field == "q"
        assert info.value.code == "invalid_request"
        assert str(info.value).startswith("q: expected 7 finite floats")
        assert got in str(info.value)


def test_unknown_frame_and_reference(panda):
    q = panda.neutral()
    with pytest.raises(UnknownFrame, match="robot 'panda' has no frame 'tool9'") as info:
        panda.fk(q, "tool9")
    assert info.value.code == "unknown_frame" and info.value.field == "frame"
    with pytest.raises(InvalidInput, match="reference: expected one of") as bad:
        panda.jacobian(q, reference="global")
    assert bad.value.field == "reference"
    with pytest.raises(UnknownFrame):
        panda.fk_many(q, ["panda_hand", "nope"])
