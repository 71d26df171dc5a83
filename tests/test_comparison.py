"""The pseudo-inverse comparison's lean path against the checked closed form, and its reports."""

from __future__ import annotations

import math

import numpy as np
import pytest
from qpik.robots import Robot
from qpik.solvers import DiffIK, FrameTask, PostureTask, closed_form
from qpik.solvers.comparison import LimitViolation, limit_violations
from qpik.solvers.kinematics import Kinematics

DT = 0.01
N = 7


def lean(levels: list[tuple[np.ndarray, np.ndarray]], damping: float) -> np.ndarray:
    """The step's comparison path: a fresh chain, so the last level goes by Cholesky."""
    chain = closed_form.NullSpaceChain([J for J, _ in levels])
    return closed_form.prioritized_dq(chain, [dx for _, dx in levels], damping)[0]


def random_levels(
    rng: np.random.Generator, rows: list[int], rank_deficient: bool = False
) -> list[tuple[np.ndarray, np.ndarray]]:
    levels = []
    for m in rows:
        J = rng.normal(size=(m, N))
        if rank_deficient and m > 1:
            J[-1] = J[0] + J[1 % m]  # a dependent row: the level loses a rank
        levels.append((J, rng.normal(size=m)))
    return levels


@pytest.mark.parametrize(
    "rows",
    [[6], [13], [3], [6, 7], [3, 3, 7], [6, 1], [2, 2, 2, 7], [7, 3]],
    ids=lambda r: "x".join(map(str, r)),
)
@pytest.mark.parametrize("damping", [1e-3, 3e-2, 0.3])
@pytest.mark.parametrize("rank_deficient", [False, True])
def test_lean_path_equals_the_checked_recursion(rng, rows, damping, rank_deficient):
    for _ in range(5):
        levels = random_levels(rng, rows, rank_deficient)
        fast = lean(levels, damping)
        checked = closed_form.solve_prioritized(levels, damping=damping)
        # The last level is solved by Cholesky instead of SVD: equal to rounding, the
        # rounding bounded by the condition number 1 + (sigma_max / damping)^2.
        scale = max(1.0, float(np.max(np.abs(checked.dq))))
        np.testing.assert_allclose(fast, checked.dq, rtol=0, atol=1e-9 * scale)


def test_lean_path_without_damping_is_the_svd_recursion_itself(rng):
    for rows in ([6], [6, 7], [3, 3, 7]):
        levels = random_levels(rng, rows)
        np.testing.assert_allclose(
            lean(levels, 0.0), closed_form.solve_prioritized(levels).dq, rtol=0, atol=1e-12
        )


def test_a_level_left_without_freedom_changes_nothing(rng):
    J0 = rng.normal(size=(N, N))  # full rank: nothing left for the next level
    levels = [(J0, rng.normal(size=N)), (rng.normal(size=(3, N)), rng.normal(size=3))]
    dq = lean(levels, 0.0)
    np.testing.assert_allclose(dq, np.linalg.solve(J0, levels[0][1]), atol=1e-10)
    np.testing.assert_allclose(dq, closed_form.solve_prioritized(levels).dq, atol=1e-12)


def interior(robot: Robot, rng: np.random.Generator) -> np.ndarray:
    span = np.where(np.isfinite(robot.upper - robot.lower), robot.upper - robot.lower, 2 * np.pi)
    lower = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    return lower + rng.uniform(0.2, 0.8, robot.dof) * span


@pytest.mark.parametrize("posture_priority", [0, 1])
def test_every_robot_s_comparison_is_the_checked_closed_form(robot, rng, posture_priority):
    damping = 1e-5
    ik = DiffIK(robot, damping=damping)
    q = interior(robot, rng)
    frame = FrameTask(robot.tip_frame, robot.fk(robot.random(rng)), position_cost=[1, 2, 1])
    posture = PostureTask(robot.middle(), cost=0.05, priority=posture_priority, gain=0.5)
    result = ik.step(q, [frame, posture], DT)
    kinematics = Kinematics(robot, q)
    residuals = [
        task.compute_qp_residual(*task.compute_error_and_jacobian(kinematics))
        for task in (frame, posture)
    ]
    if posture_priority == 0:
        levels = [(np.vstack([r[0] for r in residuals]), np.concatenate([r[1] for r in residuals]))]
    else:
        levels = residuals
    checked = closed_form.solve_prioritized(levels, damping=math.sqrt(damping))
    comparison = result.comparison
    assert comparison is not None
    scale = max(1.0, float(np.max(np.abs(checked.dq))))
    np.testing.assert_allclose(comparison.pinv.dq, checked.dq, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(comparison.pinv.residuals, checked.residuals, atol=1e-9 * scale)
    np.testing.assert_allclose(comparison.pinv.velocity, comparison.pinv.dq / DT)
    np.testing.assert_allclose(comparison.pinv.q_next, q + comparison.pinv.dq)
    assert comparison.velocity_difference == pytest.approx(
        float(np.linalg.norm(result.velocity - comparison.pinv.velocity))
    )


def test_limit_violations_match_a_joint_by_joint_test(panda, rng):
    lower, upper, v_max = panda.lower, panda.upper, panda.velocity_limit
    for _ in range(50):
        q_next = rng.uniform(lower - 0.3, upper + 0.3)
        velocity = rng.uniform(-1.5 * v_max, 1.5 * v_max)
        expected = []
        for limit, side, value, bound, excess in (
            ("position", "lower", q_next, lower, lower - q_next),
            ("position", "upper", q_next, upper, q_next - upper),
            ("velocity", "lower", velocity, -v_max, -v_max - velocity),
            ("velocity", "upper", velocity, v_max, velocity - v_max),
        ):
            for i in range(panda.dof):
                if excess[i] > 1e-6:
                    expected.append(
                        LimitViolation(
                            panda.joint_names[i], limit, side, value[i], bound[i], excess[i]
                        )
                    )
        assert limit_violations(panda, q_next, velocity) == tuple(expected)
    assert limit_violations(panda, panda.middle(), np.zeros(panda.dof)) == ()


def test_a_level_s_svd_is_made_once_and_shared(rng):
    levels = random_levels(rng, [6, 3, 7])
    chain = closed_form.NullSpaceChain([J for J, _ in levels])
    first = chain.svd(0)
    assert chain.svd(0) is first and not chain.has_svd(1)
    Z = chain.basis(2)  # the cascade asks for the freedom left to the last level
    assert Z is not None and chain.has_svd(1) and not chain.has_svd(2)
    for J, _ in levels[:2]:
        np.testing.assert_allclose(J @ Z, 0.0, atol=1e-12)
    np.testing.assert_allclose(Z.T @ Z, np.eye(Z.shape[1]), atol=1e-12)
    # the recursion on a chain whose SVDs were made already is the one on a fresh chain
    targets = [dx for _, dx in levels]
    shared = closed_form.prioritized_dq(chain, targets, 1e-3)[0]
    np.testing.assert_array_equal(shared, lean(levels, 1e-3))


def test_the_rank_tolerance_is_max_m_n_eps_frobenius(rng):
    A = rng.normal(size=(3, 7))
    expected = 7 * np.finfo(float).eps * np.linalg.norm(A)
    assert closed_form.level_rank_tolerance(A) == pytest.approx(expected, rel=1e-14)
