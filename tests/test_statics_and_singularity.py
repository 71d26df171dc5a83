"""Statics two ways (and against Pinocchio's RNEA), wrench transforms, singularity analysis."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from qpik.robots import analyze, load
from qpik.robots.jacobian import geometric_jacobian
from qpik.robots.spatial import (
    inverse_transform,
    jacobian_at_point,
    skew,
    twist_transform,
    wrench_transform,
)
from qpik.robots.statics import joint_torques, joint_torques_recursive


def random_transform(rng):
    T = np.eye(4)
    T[:3, :3] = pin.exp3(rng.normal(size=3))
    T[:3, 3] = rng.normal(size=3)
    return T


def test_skew_is_the_cross_product(rng):
    a, b = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(skew(a) @ b, np.cross(a, b), atol=1e-15)
    np.testing.assert_allclose(skew(a), -skew(a).T)


def test_twist_transform_is_pinocchio_action(rng):
    for _ in range(20):
        T = random_transform(rng)
        np.testing.assert_allclose(
            twist_transform(T), pin.SE3(T[:3, :3], T[:3, 3]).action, atol=1e-12
        )
        np.testing.assert_allclose(
            twist_transform(inverse_transform(T)), np.linalg.inv(twist_transform(T)), atol=1e-12
        )


def test_wrench_transform_is_the_dual_of_the_twist_transform(rng):
    for _ in range(20):
        T = random_transform(rng)
        X = wrench_transform(T)
        np.testing.assert_allclose(X, np.linalg.inv(twist_transform(T)).T, atol=1e-12)
        np.testing.assert_allclose(X, pin.SE3(T[:3, :3], T[:3, 3]).dualAction, atol=1e-12)
        twist_c, wrench_c = rng.normal(size=6), rng.normal(size=6)
        # power is the same in either frame: V_b . F_b = V_c . F_c
        power_b = (np.linalg.inv(twist_transform(inverse_transform(T))) @ twist_c) @ (X @ wrench_c)
        np.testing.assert_allclose(power_b, twist_c @ wrench_c, atol=1e-10)


def test_both_torque_computations_agree(robot, rng):
    for _ in range(20):
        q = robot.random(rng)
        force, moment = rng.normal(size=3) * 10, rng.normal(size=3)
        tip = robot.fk(q)[:3, 3]
        tau = joint_torques(robot.jacobian(q), np.concatenate([force, moment]))
        np.testing.assert_allclose(
            joint_torques_recursive(robot.joint_axes(q), tip, force, moment), tau, atol=1e-10
        )


def test_torques_equal_pinocchio_rnea_with_an_external_force(pin_robot, rng):
    """RNEA at rest without gravity, external force f on the tip body: tau = -J^T f."""
    robot = pin_robot
    model = pin.Model(robot.model)
    model.gravity = pin.Motion.Zero()
    data = model.createData()
    frame = model.frames[robot.frame_id(None)]
    for _ in range(10):
        q = robot.random(rng)
        wrench_world = rng.normal(size=6)  # at the tip point, base axes (base = world here)
        pin.framesForwardKinematics(model, data, q)
        T_tip = robot.transform_world_base @ robot.fk(q)
        # the same wrench about the parent joint's origin, in its local axes
        transform_joint_tip = data.oMi[frame.parentJoint].inverse().homogeneous @ T_tip
        aligned_tip = np.eye(4)
        aligned_tip[:3, :3] = T_tip[:3, :3].T
        f_local = (
            wrench_transform(transform_joint_tip) @ wrench_transform(aligned_tip) @ wrench_world
        )
        fext = [pin.Force.Zero() for _ in range(model.njoints)]
        fext[frame.parentJoint] = pin.Force(f_local)
        zeros = np.zeros(model.nv)
        tau_rnea = pin.rnea(model, data, q, zeros, zeros, fext)
        J_world_aligned = robot.jacobian(q)
        R_wb = robot.transform_world_base[:3, :3]
        wrench_base = np.concatenate([R_wb.T @ wrench_world[:3], R_wb.T @ wrench_world[3:]])
        np.testing.assert_allclose(
            -joint_torques(J_world_aligned, wrench_base), tau_rnea, atol=1e-9
        )


def test_wrench_moved_to_another_point_gives_the_same_torques(robot, rng):
    """tau = J_tip^T F_tip = J_p^T F_p when F_p is F_tip moved to p by the wrench transform."""
    for _ in range(10):
        q = robot.random(rng)
        tip = robot.fk(q)[:3, 3]
        point = tip + rng.normal(size=3) * 0.3  # any point on the tip body
        F_tip = rng.normal(size=6)
        transform_point_tip = np.eye(4)
        transform_point_tip[:3, 3] = tip - point  # same axes, origin moved
        F_point = wrench_transform(transform_point_tip) @ F_tip
        J_tip = robot.jacobian(q)
        J_point = jacobian_at_point(J_tip, point - tip)
        np.testing.assert_allclose(
            J_point, geometric_jacobian(robot.joint_axes(q), point), atol=1e-12
        )
        np.testing.assert_allclose(
            joint_torques(J_point, F_point), joint_torques(J_tip, F_tip), atol=1e-10
        )


def test_singularity_analysis_against_numpy(rng):
    for m, n, r in [(6, 7, 6), (6, 7, 4), (6, 6, 5), (6, 3, 3), (3, 7, 2), (6, 6, 6)]:
        J = rng.normal(size=(m, r)) @ rng.normal(size=(r, n))
        a = analyze(J)
        assert a.rank == np.linalg.matrix_rank(J) == r
        np.testing.assert_allclose(a.singular_values, np.linalg.svd(J, compute_uv=False))
        np.testing.assert_allclose(J @ a.null_space, 0.0, atol=1e-10)
        assert a.null_space.shape == (n, n - r)
        np.testing.assert_allclose(a.null_space.T @ a.null_space, np.eye(n - r), atol=1e-12)
        np.testing.assert_allclose(a.range_space.T @ a.range_space, np.eye(r), atol=1e-12)
        # the range basis spans J's columns
        projector = a.range_space @ a.range_space.T
        np.testing.assert_allclose(projector @ J, J, atol=1e-10)
        if m <= n and r == m:
            np.testing.assert_allclose(a.manipulability, np.sqrt(np.linalg.det(J @ J.T)), rtol=1e-6)
        elif r < min(m, n):
            assert a.manipulability < 1e-10
        if r < min(m, n):
            assert a.condition_number > 1e12 or np.isinf(a.condition_number)


def test_ur5_elbow_straight_loses_rank():
    ur5 = load("ur5")
    base = np.array([0.3, -1.2, 0.0, -1.0, 1.1, 0.4])
    manipulability = []
    for elbow in (0.8, 0.3, 0.1, 0.01, 0.0):
        q = base.copy()
        q[2] = elbow
        a = analyze(ur5.jacobian(q), tolerance=1e-9)
        manipulability.append(a.manipulability)
    assert all(x > y for x, y in zip(manipulability, manipulability[1:], strict=False))
    assert manipulability[-1] < 1e-12
    assert analyze(ur5.jacobian(base), tolerance=1e-9).rank == 5
    q = base.copy()
    q[2] = 0.5
    assert analyze(ur5.jacobian(q), tolerance=1e-9).rank == 6


def test_panda_stretched_out_loses_rank():
    panda = load("panda")
    q = np.zeros(7)  # every link in line along z
    a = analyze(panda.jacobian(q), tolerance=1e-9)
    assert a.rank < 6 and a.manipulability < 1e-12
