"""Strict priorities: the QP cascade against the null-space projection, limits on and off."""

from __future__ import annotations

import math

import numpy as np
import pytest
from qpik.robots import Robot
from qpik.solvers import (
    ConfigurationLimit,
    DiffIK,
    FrameTask,
    PostureTask,
    VelocityLimit,
    closed_form,
)
from qpik.solvers.kinematics import Kinematics
from qpik.solvers.tasks import Task

DT = 0.01
DAMPING = 1e-4


def interior(robot: Robot, rng: np.random.Generator) -> np.ndarray:
    span = np.where(np.isfinite(robot.upper - robot.lower), robot.upper - robot.lower, 2 * np.pi)
    lower = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    return lower + rng.uniform(0.2, 0.8, robot.dof) * span


def three_levels(robot: Robot, q: np.ndarray, rng: np.random.Generator, size: float) -> list[Task]:
    """Position (priority 0), orientation (1), posture (2): targets a small step away."""
    target = robot.fk(robot.integrate(q, rng.uniform(-size, size, robot.dof)))
    return [
        FrameTask(robot.tip_frame, target, orientation_cost=0.0, priority=0),
        FrameTask(robot.tip_frame, target, position_cost=0.0, priority=1, gain=0.5),
        PostureTask(q + rng.uniform(-size, size, robot.dof), priority=2, gain=0.3),
    ]


def levels_of(
    robot: Robot, q: np.ndarray, tasks: list[Task]
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per priority, the stacked residual (A, b) of its tasks, highest first."""
    kinematics = Kinematics(robot, q)
    levels = []
    for priority in sorted({t.priority for t in tasks}):
        pairs = [
            t.compute_qp_residual(*t.compute_error_and_jacobian(kinematics))
            for t in tasks
            if t.priority == priority
        ]
        levels.append((np.vstack([A for A, _ in pairs]), np.concatenate([b for _, b in pairs])))
    return levels


@pytest.mark.parametrize("solver", ["daqp", "proxqp"])
def test_strict_without_active_limits_is_the_null_space_projection(robot, rng, solver):
    ik = DiffIK(robot, solver, damping=DAMPING, mode="strict")
    for _ in range(3):
        q = interior(robot, rng)
        tasks = three_levels(robot, q, rng, 1e-4)
        result = ik.step(q, tasks, DT)
        assert result.active_limits == ()
        expected = closed_form.solve_prioritized(
            levels_of(robot, q, tasks), damping=math.sqrt(DAMPING)
        )
        np.testing.assert_allclose(result.dq, expected.dq, atol=1e-6)
        # The comparison computes that same closed form, so the QP and it coincide here.
        assert result.comparison is not None
        np.testing.assert_allclose(result.comparison.pinv.dq, expected.dq, atol=1e-12)
        assert [level.residual for level in result.levels] == pytest.approx(
            list(expected.residuals), abs=1e-6
        )


def test_two_levels_on_a_redundant_arm_match_the_projection_exactly(panda, rng):
    ik = DiffIK(panda, damping=DAMPING, mode="strict")
    q = interior(panda, rng)
    frame = FrameTask(panda.tip_frame, panda.fk(panda.integrate(q, np.full(7, 1e-4))))
    posture = PostureTask(q + 0.01, cost=0.5, priority=1)
    result = ik.step(q, [frame, posture], DT)
    expected = closed_form.solve_prioritized(
        levels_of(panda, q, [frame, posture]), damping=math.sqrt(DAMPING)
    )
    np.testing.assert_allclose(result.dq, expected.dq, atol=1e-8)
    top, low = result.levels
    assert (top.freedom, low.freedom) == (7, 1)  # one redundant direction for the posture


def test_a_six_joint_arm_leaves_no_freedom_below_a_full_frame_task(ur5, rng):
    ik = DiffIK(ur5, damping=DAMPING, mode="strict")
    q = interior(ur5, rng)
    tasks = [
        FrameTask(ur5.tip_frame, ur5.fk(ur5.integrate(q, np.full(6, 1e-4)))),
        PostureTask(ur5.middle(), priority=1),
    ]
    result = ik.step(q, tasks, DT)
    top, low = result.levels
    assert low.freedom == 0 and low.status == "no freedom left"
    only_top = DiffIK(ur5, damping=DAMPING).step(q, tasks[:1], DT)
    np.testing.assert_allclose(result.dq, only_top.dq, atol=1e-12)


def test_strict_with_active_limits_keeps_them_and_never_disturbs_a_higher_level(robot, rng):
    limits = [ConfigurationLimit(robot), VelocityLimit(robot)]
    strict = DiffIK(robot, damping=DAMPING, mode="strict", limits=limits)
    for _ in range(3):
        q = interior(robot, rng)
        tasks = three_levels(robot, q, rng, 0.5)  # far targets: limits active
        result = strict.step(q, tasks, DT)
        assert result.active_limits
        assert np.all(np.abs(result.velocity) <= robot.velocity_limit * (1 + 1e-6) + 1e-9)
        assert np.all(result.q_next <= robot.upper + 1e-9)
        assert np.all(result.q_next >= robot.lower - 1e-9)
        # Level 0 alone, same limits: the lower levels did not change what it achieves.
        alone = DiffIK(robot, damping=DAMPING, limits=limits).step(q, tasks[:1], DT)
        A0, _ = levels_of(robot, q, tasks)[0]
        np.testing.assert_allclose(A0 @ result.dq, A0 @ alone.dq, atol=1e-6)
        # Level 0 does at least as well as in the weighted QP, which trades it for the others.
        weighted = DiffIK(robot, damping=DAMPING, limits=limits).step(q, tasks, DT)
        assert result.levels[0].residual <= weighted.levels[0].residual + 1e-9


def test_strict_with_one_priority_is_the_weighted_qp(panda, rng):
    q = interior(panda, rng)
    tasks = [
        FrameTask(panda.tip_frame, panda.fk(panda.random(rng))),
        PostureTask(panda.middle(), cost=0.1),
    ]
    strict = DiffIK(panda, mode="strict").step(q, tasks, DT)
    weighted = DiffIK(panda).step(q, tasks, DT)
    np.testing.assert_allclose(strict.dq, weighted.dq, atol=1e-12)
    assert len(strict.levels) == 1


def test_mode_can_be_chosen_per_step(panda, rng):
    ik = DiffIK(panda, damping=DAMPING)
    q = interior(panda, rng)
    tasks = three_levels(panda, q, rng, 0.3)
    assert ik.step(q, tasks, DT, mode="strict").mode == "strict"
    assert len(ik.step(q, tasks, DT, mode="strict").levels) == 3
    assert len(ik.step(q, tasks, DT).levels) == 1
