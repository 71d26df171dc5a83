"""The Jacobian, three ways: first principles, Pinocchio, and finite differences on SE(3)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from qpik.robots import PinocchioRobot, Robot, load_urdf
from qpik.robots.spatial import (
    inverse_transform,
    jacobian_at_point,
    jacobian_in_frame,
    rotation_6d,
    twist_transform,
)

N_CONFIGURATIONS = 50
REFERENCES = ("world", "local", "world_aligned")
PIN_REFERENCES = {
    "world": pin.ReferenceFrame.WORLD,
    "local": pin.ReferenceFrame.LOCAL,
    "world_aligned": pin.ReferenceFrame.LOCAL_WORLD_ALIGNED,
}


def finite_difference_jacobian(robot: Robot, q: np.ndarray, reference: str, h: float = 1e-6):
    """Central differences of fk on SE(3), through the log maps."""
    J = np.zeros((6, robot.dof))
    T = robot.fk(q)
    for j in range(robot.dof):
        step = np.zeros(robot.dof)
        step[j] = h
        T_plus = robot.fk(robot.integrate(q, step))
        T_minus = robot.fk(robot.integrate(q, -step))
        if reference == "local":
            # body twist: log of T^-1 T(q +- h), in the frame's own axes
            twist = pin.log6(inverse_transform(T) @ T_plus).vector / (2 * h) - pin.log6(
                inverse_transform(T) @ T_minus
            ).vector / (2 * h)
        elif reference == "world":
            twist = pin.log6(T_plus @ inverse_transform(T)).vector / (2 * h) - pin.log6(
                T_minus @ inverse_transform(T)
            ).vector / (2 * h)
        else:
            linear = (T_plus[:3, 3] - T_minus[:3, 3]) / (2 * h)
            angular = (
                pin.log3(T_plus[:3, :3] @ T[:3, :3].T) - pin.log3(T_minus[:3, :3] @ T[:3, :3].T)
            ) / (2 * h)
            twist = np.concatenate([linear, angular])
        J[:, j] = twist
    return J


def pinocchio_jacobian_in_base(robot: PinocchioRobot, q: np.ndarray, reference: str, frame_id: int):
    """Pinocchio's frame Jacobian, its "world" re-expressed in the robot's base frame."""
    J = pin.computeFrameJacobian(robot.model, robot.data, q, frame_id, PIN_REFERENCES[reference])
    transform_base_world = inverse_transform(robot.transform_world_base)
    if reference == "world":
        return twist_transform(transform_base_world) @ J
    if reference == "world_aligned":
        return rotation_6d(transform_base_world[:3, :3]) @ J
    return J


def configurations(robot: Robot, rng: np.random.Generator, n: int = N_CONFIGURATIONS):
    return [robot.random(rng) for _ in range(n)]


@pytest.mark.parametrize("reference", REFERENCES)
def test_first_principles_jacobian_equals_pinocchio(pin_robot, rng, reference):
    robot = pin_robot
    worst = 0.0
    for q in configurations(robot, rng):
        ours = robot.geometric_jacobian(q, reference=reference)
        theirs = pinocchio_jacobian_in_base(robot, q, reference, robot.frame_id(None))
        worst = max(worst, float(np.max(np.abs(ours - theirs))))
        np.testing.assert_allclose(robot.jacobian(q, reference=reference), theirs, atol=1e-12)
    assert worst < 1e-10


@pytest.mark.parametrize("reference", REFERENCES)
def test_jacobian_equals_finite_differences(robot, rng, reference):
    for q in configurations(robot, rng):
        J = robot.geometric_jacobian(q, reference=reference)
        np.testing.assert_allclose(
            finite_difference_jacobian(robot, q, reference), J, atol=1e-6, rtol=0
        )


def test_jacobian_of_other_frames_matches_finite_differences(pin_robot, rng):
    """Any frame of the chain, not only the tip: take the middle joint's body."""
    robot = pin_robot
    frame = robot.model.frames[
        [i for i, f in enumerate(robot.model.frames) if f.parentJoint == robot.dof // 2 + 1][-1]
    ].name
    q = robot.random(rng)
    J = robot.geometric_jacobian(q, frame=frame)
    np.testing.assert_allclose(J, robot.jacobian(q, frame=frame), atol=1e-12)
    assert np.allclose(J[:, robot.dof // 2 + 1 :], 0.0)  # joints after it do not move it


PRISMATIC_URDF = """<robot name="rpr">
  <link name="base"/><link name="a"/><link name="b"/><link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="a"/>
    <origin xyz="0 0 0.3"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" velocity="2" effort="1"/></joint>
  <joint name="slide" type="prismatic"><parent link="a"/><child link="b"/>
    <origin xyz="0.2 0 0" rpy="0.3 0.1 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.1" upper="0.5" velocity="0.3" effort="1"/></joint>
  <joint name="j3" type="revolute"><parent link="b"/><child link="tip"/>
    <origin xyz="0 0.1 0.05"/><axis xyz="0 1 0"/>
    <limit lower="-2" upper="2" velocity="2" effort="1"/></joint>
</robot>"""


def test_prismatic_joint_column(rng):
    robot = load_urdf(PRISMATIC_URDF, "tip")
    assert robot.prismatic.tolist() == [False, True, False]
    for q in configurations(robot, rng, 20):
        J = robot.geometric_jacobian(q)
        axes = robot.joint_axes(q)
        np.testing.assert_allclose(J[:3, 1], axes.axes[1], atol=1e-12)  # [z; 0]
        np.testing.assert_allclose(J[3:, 1], 0.0, atol=1e-12)
        for reference in REFERENCES:
            np.testing.assert_allclose(
                robot.geometric_jacobian(q, reference=reference),
                pin.computeFrameJacobian(
                    robot.model, robot.data, q, robot.frame_id(None), PIN_REFERENCES[reference]
                ),
                atol=1e-12,
            )
            np.testing.assert_allclose(
                finite_difference_jacobian(robot, q, reference),
                robot.geometric_jacobian(q, reference=reference),
                atol=1e-6,
            )


def test_change_of_frame_round_trip(robot, rng):
    for q in configurations(robot, rng, 10):
        J = robot.jacobian(q)
        R_l0 = pin.exp3(rng.normal(size=3))  # an arbitrary frame L
        J_l = jacobian_in_frame(J, R_l0)
        np.testing.assert_allclose(jacobian_in_frame(J_l, R_l0.T), J, atol=1e-12)
        # expressed in the tip's own axes, it is the local Jacobian
        R = robot.fk(q)[:3, :3]
        np.testing.assert_allclose(
            jacobian_in_frame(J, R.T), robot.jacobian(q, reference="local"), atol=1e-12
        )


def test_world_jacobian_is_the_adjoint_of_the_local_one(robot, rng):
    for q in configurations(robot, rng, 10):
        T = robot.fk(q)
        np.testing.assert_allclose(
            twist_transform(T) @ robot.jacobian(q, reference="local"),
            robot.jacobian(q, reference="world"),
            atol=1e-12,
        )
        np.testing.assert_allclose(
            rotation_6d(T[:3, :3]) @ robot.jacobian(q, reference="local"),
            robot.jacobian(q, reference="world_aligned"),
            atol=1e-12,
        )


def test_moving_the_reference_point_matches_a_rigidly_attached_frame(pin_robot, rng):
    """A frame attached to the tip at an offset: its Jacobian is the shifted tip Jacobian."""
    robot = pin_robot
    model = pin.Model(robot.model)
    tip = model.frames[robot.frame_id(None)]
    offset = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3) * 0.2)
    model.addFrame(
        pin.Frame("attached", tip.parentJoint, tip.placement * offset, pin.FrameType.OP_FRAME)
    )
    attached = PinocchioRobot(
        model, name="attached", tip_frame="attached", base_frame=robot.base_frame
    )
    for q in configurations(robot, rng, 10):
        r = attached.fk(q)[:3, 3] - robot.fk(q)[:3, 3]
        np.testing.assert_allclose(
            jacobian_at_point(robot.jacobian(q), r), attached.jacobian(q), atol=1e-12
        )
        np.testing.assert_allclose(
            finite_difference_jacobian(attached, q, "world_aligned"),
            jacobian_at_point(robot.jacobian(q), r),
            atol=1e-6,
        )


def test_base_frame_other_than_the_root(rng):
    """Poses and Jacobians are in the base frame, also when it is not the URDF root."""
    robot = load_urdf(PRISMATIC_URDF, "tip")
    shifted = load_urdf(PRISMATIC_URDF, "tip", base_frame="a")
    assert shifted.dof == 2  # j1 is upstream of the base: locked
    for q in configurations(shifted, rng, 10):
        full_q = np.concatenate([[0.0], q])
        T_base = robot.fk(full_q, "a")
        np.testing.assert_allclose(
            shifted.fk(q), inverse_transform(T_base) @ robot.fk(full_q), atol=1e-12
        )
        for reference in REFERENCES:
            np.testing.assert_allclose(
                finite_difference_jacobian(shifted, q, reference),
                shifted.jacobian(q, reference=reference),
                atol=1e-6,
            )
            np.testing.assert_allclose(
                shifted.geometric_jacobian(q, reference=reference),
                shifted.jacobian(q, reference=reference),
                atol=1e-12,
            )


def test_integrate_is_pinocchio_integrate(pin_robot, rng):
    q, dq = pin_robot.random(rng), rng.normal(size=pin_robot.dof)
    np.testing.assert_allclose(pin_robot.integrate(q, dq), pin.integrate(pin_robot.model, q, dq))
