"""Closed-form inverse velocity kinematics against independent numpy computations."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from qpik.robots import InvalidInput, Robot
from qpik.solvers import AdaptiveDamping, SingularValueFilter, closed_form

# (m, n) pairs covering square, overdetermined and redundant systems.
SHAPES = [(1, 1), (3, 3), (6, 6), (7, 5), (9, 4), (6, 1), (1, 6), (3, 7), (6, 7), (5, 9)]


def random_matrix(rng: np.random.Generator, m: int, n: int, rank: int) -> np.ndarray:
    """An m x n matrix of exactly ``rank`` (0 <= rank <= min(m, n))."""
    if rank == 0:
        return np.zeros((m, n))
    return rng.standard_normal((m, rank)) @ rng.standard_normal((rank, n))


def shapes_and_ranks() -> list[tuple[int, int, int]]:
    return [(m, n, r) for m, n in SHAPES for r in sorted({0, 1, min(m, n) - 1, min(m, n)})]


def random_spd(rng: np.random.Generator, size: int) -> np.ndarray:
    A = rng.standard_normal((size, size))
    return A @ A.T + size * np.eye(size)


# -- the three cases and every rank ---------------------------------------------------------


@pytest.mark.parametrize(("m", "n", "rank"), shapes_and_ranks())
def test_solve_matches_numpy_lstsq_and_pinv(m: int, n: int, rank: int, rng) -> None:
    for _ in range(5):
        J = random_matrix(rng, m, n, rank)
        dx = rng.standard_normal(m)
        result = closed_form.solve(J, dx)
        expected, *_ = np.linalg.lstsq(J, dx, rcond=None)
        np.testing.assert_allclose(result.dq, expected, atol=1e-9)
        np.testing.assert_allclose(result.dq, np.linalg.pinv(J) @ dx, atol=1e-9)
        np.testing.assert_allclose(closed_form.pseudo_inverse(J), np.linalg.pinv(J), atol=1e-9)
        assert result.rank == np.linalg.matrix_rank(J) == rank
        assert result.case == ("square" if m == n else "overdetermined" if m > n else "redundant")
        assert result.residual == pytest.approx(np.linalg.norm(J @ expected - dx), abs=1e-9)
        assert result.damping == 0.0
        np.testing.assert_allclose(result.singular_values, np.linalg.svd(J, compute_uv=False))


@pytest.mark.parametrize(("m", "n", "rank"), shapes_and_ranks())
def test_exists_is_the_rank_test_on_the_augmented_matrix(m: int, n: int, rank: int, rng) -> None:
    for _ in range(5):
        J = random_matrix(rng, m, n, rank)
        for dx in (J @ rng.standard_normal(n), rng.standard_normal(m)):
            result = closed_form.solve(J, dx)
            augmented = np.linalg.matrix_rank(np.column_stack([J, dx]), tol=1e-8)
            assert result.exists == (np.linalg.matrix_rank(J, tol=1e-8) == augmented)
            # An exact solution exists iff the least-squares residual vanishes.
            assert result.exists == (result.residual < 1e-8)


def test_exists_boundary_is_relative_to_dx() -> None:
    J = np.diag([1.0, 1.0, 0.0])
    below = closed_form.solve(J, [1.0, 0.0, 0.5 * closed_form.EXISTENCE_RTOL])
    above = closed_form.solve(J, [1.0, 0.0, 2.0 * closed_form.EXISTENCE_RTOL])
    assert below.exists and not above.exists
    assert closed_form.solve(J, np.zeros(3)).exists


def test_full_rank_cases_are_the_textbook_inverses(rng) -> None:
    J = rng.standard_normal((6, 6))
    dx = rng.standard_normal(6)
    np.testing.assert_allclose(closed_form.solve(J, dx).dq, np.linalg.solve(J, dx), atol=1e-10)
    np.testing.assert_allclose(closed_form.pseudo_inverse(J), np.linalg.inv(J), atol=1e-10)

    J = rng.standard_normal((6, 4))  # left pseudo-inverse (J^T J)^-1 J^T
    left = np.linalg.solve(J.T @ J, J.T)
    result = closed_form.solve(J, dx)
    np.testing.assert_allclose(result.dq, left @ dx, atol=1e-10)
    assert result.case == "overdetermined" and not result.exists and result.residual > 0.1

    J = rng.standard_normal((4, 7))  # right pseudo-inverse J^T (J J^T)^-1
    right = J.T @ np.linalg.inv(J @ J.T)
    result = closed_form.solve(J, dx[:4])
    np.testing.assert_allclose(result.dq, right @ dx[:4], atol=1e-10)
    assert result.case == "redundant" and result.exists and result.residual < 1e-12


def test_rank_tolerance_truncates_small_singular_values(rng) -> None:
    U, _ = np.linalg.qr(rng.standard_normal((4, 4)))
    V, _ = np.linalg.qr(rng.standard_normal((6, 6)))
    s = np.array([2.0, 1.0, 1e-4, 1e-6])
    J = U @ np.diag(s) @ V[:, :4].T
    dx = U[:, 3]  # only the weakest direction
    plain = closed_form.solve(J, dx)
    truncated = closed_form.solve(J, dx, rank_tolerance=1e-3)
    assert plain.rank == 4 and plain.exists
    assert np.linalg.norm(plain.dq) == pytest.approx(1e6, rel=1e-6)
    assert truncated.rank == 2 and not truncated.exists and truncated.tolerance == 1e-3
    np.testing.assert_allclose(truncated.dq, np.zeros(6), atol=1e-12)
    np.testing.assert_allclose(truncated.dq, np.linalg.pinv(J, rcond=1e-3 / 2.0) @ dx, atol=1e-9)


# -- the null space --------------------------------------------------------------------------


@pytest.mark.parametrize(("m", "n", "rank"), shapes_and_ranks())
def test_projector_properties(m: int, n: int, rank: int, rng) -> None:
    J = random_matrix(rng, m, n, rank)
    result = closed_form.solve(J, rng.standard_normal(m))
    N = result.projector
    np.testing.assert_allclose(J @ N, np.zeros((m, n)), atol=1e-9)
    np.testing.assert_allclose(N @ N, N, atol=1e-10)
    np.testing.assert_allclose(N, N.T, atol=1e-12)
    assert np.linalg.matrix_rank(N) == n - rank
    J_pinv = np.linalg.pinv(J)
    np.testing.assert_allclose(N, closed_form.null_space_projector(J, J_pinv), atol=1e-9)


@pytest.mark.parametrize(("m", "n", "rank"), shapes_and_ranks())
def test_secondary_motion_leaves_the_primary_task_unchanged(m: int, n: int, rank: int, rng) -> None:
    J = random_matrix(rng, m, n, rank)
    dx = rng.standard_normal(m)
    primary = closed_form.solve(J, dx)
    for _ in range(3):
        dq0 = 10.0 * rng.standard_normal(n)
        result = closed_form.solve(J, dx, dq0=dq0)
        N = np.eye(n) - np.linalg.pinv(J) @ J
        np.testing.assert_allclose(result.dq, np.linalg.pinv(J) @ dx + N @ dq0, atol=1e-9)
        np.testing.assert_allclose(J @ (N @ dq0), np.zeros(m), atol=1e-8)
        np.testing.assert_allclose(J @ result.dq, J @ primary.dq, atol=1e-8)
        assert result.residual == pytest.approx(primary.residual, abs=1e-8)


def test_secondary_motion_with_damping_uses_the_exact_projector(rng) -> None:
    J = rng.standard_normal((6, 7))
    dx, dq0 = rng.standard_normal(6), rng.standard_normal(7)
    damped = closed_form.solve(J, dx, damping=0.3)
    with_dq0 = closed_form.solve(J, dx, damping=0.3, dq0=dq0)
    np.testing.assert_allclose(J @ with_dq0.dq, J @ damped.dq, atol=1e-10)
    assert np.linalg.norm(with_dq0.dq - damped.dq) > 0.1  # the motion is really there


def test_minimum_norm_solution_has_no_null_space_component(rng) -> None:
    J = random_matrix(rng, 4, 7, 3)
    result = closed_form.solve(J, rng.standard_normal(4))
    np.testing.assert_allclose(result.projector @ result.dq, np.zeros(7), atol=1e-10)


# -- damping, adaptive damping, filtering -----------------------------------------------------


@pytest.mark.parametrize(("m", "n", "rank"), shapes_and_ranks())
def test_damped_least_squares_is_the_regularised_minimiser(m: int, n: int, rank: int, rng) -> None:
    for lam in (1e-2, 0.1, 2.0):
        J = random_matrix(rng, m, n, rank)
        dx = rng.standard_normal(m)
        result = closed_form.solve(J, dx, damping=lam)
        # Normal equation of ||J dq - dx||^2 + lam^2 ||dq||^2, solved independently;
        # its condition number is about (sigma_max / lam)^2, hence the relative tolerance.
        normal = np.linalg.solve(J.T @ J + lam**2 * np.eye(n), J.T @ dx)
        stacked, *_ = np.linalg.lstsq(np.vstack([J, lam * np.eye(n)]), np.r_[dx, np.zeros(n)])
        np.testing.assert_allclose(result.dq, normal, rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(result.dq, stacked, rtol=1e-9, atol=1e-10)
        # The task-space form J^T (J J^T + lam^2 I)^-1 dx of the same solution.
        task_form = J.T @ np.linalg.solve(J @ J.T + lam**2 * np.eye(m), dx)
        np.testing.assert_allclose(result.dq, task_form, rtol=1e-7, atol=1e-9)
        assert result.damping == lam
        np.testing.assert_allclose(
            closed_form.pseudo_inverse(J, damping=lam) @ dx, result.dq, atol=1e-10
        )
        assert np.linalg.norm(result.dq) <= np.linalg.norm(dx) / (2 * lam) + 1e-12


@pytest.mark.parametrize(
    ("m", "n", "rank"), [(6, 7, 6), (6, 7, 4), (6, 6, 6), (6, 5, 5), (3, 7, 3)]
)
def test_lean_step_is_the_same_solution(m: int, n: int, rank: int, rng) -> None:
    J = random_matrix(rng, m, n, rank)
    dx = rng.standard_normal(m)
    weights = rng.uniform(0.5, 2.0, m)
    task = closed_form.weight_factor(weights, m, "task_weights")
    rule = AdaptiveDamping(10.0, 0.1)
    for options in ({}, {"damping": 0.05}, {"adaptive": rule}):
        for task_factor, task_weights in ((None, None), (task, weights)):
            lean = closed_form.step_checked(J, dx, task=task_factor, **options)
            full = closed_form.solve(J, dx, task_weights=task_weights, **options)
            np.testing.assert_allclose(lean, full.dq, rtol=1e-9, atol=1e-10)


def test_adaptive_damping_rule() -> None:
    rule = AdaptiveDamping(epsilon=0.1, lambda_max=0.2)
    assert rule.damping(0.1) == 0.0 and rule.damping(0.5) == 0.0
    assert rule.damping(0.0) == 0.2
    assert rule.damping(0.05) == pytest.approx(np.sqrt((1 - 0.5**2) * 0.2**2))
    # Continuous at the border of the singular region.
    assert rule.damping(0.1 - 1e-9) < 1e-4


def test_adaptive_damping_uses_the_smallest_singular_value(rng) -> None:
    U, _ = np.linalg.qr(rng.standard_normal((6, 6)))
    V, _ = np.linalg.qr(rng.standard_normal((7, 7)))
    rule = AdaptiveDamping(epsilon=0.1, lambda_max=0.2)
    dx = rng.standard_normal(6)
    for sigma_min in (0.5, 0.1, 0.06, 1e-3, 0.0):
        s = np.array([2.0, 1.5, 1.0, 0.8, 0.7, sigma_min])
        J = U @ np.diag(s) @ V[:, :6].T
        result = closed_form.solve(J, dx, adaptive=rule)
        expected = 0.0 if sigma_min >= 0.1 else 0.2 * np.sqrt(1 - (sigma_min / 0.1) ** 2)
        assert result.damping == pytest.approx(expected, abs=1e-12)
        reference = closed_form.solve(J, dx, damping=expected)
        np.testing.assert_allclose(result.dq, reference.dq, atol=1e-12)


def test_singular_value_filtering_inverts_the_filtered_jacobian(rng) -> None:
    svf = SingularValueFilter(sigma_0=0.05, nu=10.0)
    s = np.array([1.5, 0.5, 0.01, 1e-6])
    np.testing.assert_allclose(
        svf.filter(s), (s**3 + 10 * s**2 + 2 * s + 2 * 0.05) / (s**2 + 10 * s + 2)
    )
    assert np.all(svf.filter(np.linspace(0, 3, 301)) >= 0.05)
    U, _ = np.linalg.qr(rng.standard_normal((4, 4)))
    V, _ = np.linalg.qr(rng.standard_normal((6, 6)))
    J = U @ np.diag(s) @ V[:, :4].T
    dx = rng.standard_normal(4)
    result = closed_form.solve(J, dx, filtering=svf)
    J_filtered = U @ np.diag(svf.filter(s)) @ V[:, :4].T
    np.testing.assert_allclose(result.dq, np.linalg.pinv(J_filtered) @ dx, atol=1e-10)
    assert result.filtered and result.damping == 0.0 and result.rank == 4
    assert np.linalg.norm(result.dq) <= np.linalg.norm(dx) / 0.05
    # An exactly zero singular value has no unique singular vectors: it is dropped.
    J_singular = U @ np.diag([1.5, 0.5, 0.01, 0.0]) @ V[:, :4].T
    singular = closed_form.solve(J_singular, dx, filtering=svf)
    J_filtered = U[:, :3] @ np.diag(svf.filter(s[:3])) @ V[:, :3].T
    np.testing.assert_allclose(singular.dq, np.linalg.pinv(J_filtered) @ dx, atol=1e-10)
    assert singular.rank == 3


# -- weighted pseudo-inverses ----------------------------------------------------------------


def test_joint_weights_give_the_weighted_minimum_norm_solution(rng) -> None:
    J = rng.standard_normal((4, 7))
    dx = rng.standard_normal(4)
    for W in (np.diag(rng.uniform(0.5, 4.0, 7)), random_spd(rng, 7)):
        weights = np.diag(W) if np.count_nonzero(W - np.diag(np.diag(W))) == 0 else W
        result = closed_form.solve(J, dx, joint_weights=weights)
        W_inv = np.linalg.inv(W)
        expected = W_inv @ J.T @ np.linalg.solve(J @ W_inv @ J.T, dx)
        np.testing.assert_allclose(result.dq, expected, atol=1e-10)
        # Among all exact solutions it has the least dq^T W dq.
        other = expected + result.projector @ rng.standard_normal(7)
        assert expected @ W @ expected <= other @ W @ other
        N = result.projector
        np.testing.assert_allclose(J @ N, np.zeros((4, 7)), atol=1e-10)
        np.testing.assert_allclose(N @ N, N, atol=1e-10)
        J_pinv = closed_form.pseudo_inverse(J, joint_weights=weights)
        np.testing.assert_allclose(N, closed_form.null_space_projector(J, J_pinv), atol=1e-10)
    assert not np.allclose(N, N.T)  # oblique, not orthogonal, with a full weight matrix


def test_task_weights_give_the_weighted_least_squares_solution(rng) -> None:
    J = rng.standard_normal((7, 4))
    dx = rng.standard_normal(7)
    for W in (np.diag(rng.uniform(0.5, 4.0, 7)), random_spd(rng, 7)):
        diagonal = np.count_nonzero(W - np.diag(np.diag(W))) == 0
        result = closed_form.solve(J, dx, task_weights=np.diag(W) if diagonal else W)
        expected = np.linalg.solve(J.T @ W @ J, J.T @ W @ dx)
        np.testing.assert_allclose(result.dq, expected, atol=1e-10)
        assert result.residual == pytest.approx(np.linalg.norm(J @ expected - dx))


def test_weighted_damped_least_squares(rng) -> None:
    J = random_matrix(rng, 6, 7, 5)
    dx = rng.standard_normal(6)
    Wx, Wq, lam = random_spd(rng, 6), random_spd(rng, 7), 0.2
    result = closed_form.solve(J, dx, damping=lam, task_weights=Wx, joint_weights=Wq)
    expected = np.linalg.solve(J.T @ Wx @ J + lam**2 * Wq, J.T @ Wx @ dx)
    np.testing.assert_allclose(result.dq, expected, atol=1e-10)
    J_pinv = closed_form.pseudo_inverse(J, damping=lam, task_weights=Wx, joint_weights=Wq)
    np.testing.assert_allclose(J_pinv @ dx, expected, atol=1e-10)


def test_task_weights_do_not_change_an_exact_solution(rng) -> None:
    J = rng.standard_normal((5, 7))
    dx = rng.standard_normal(5)
    plain = closed_form.solve(J, dx)
    weighted = closed_form.solve(J, dx, task_weights=rng.uniform(0.1, 10.0, 5))
    np.testing.assert_allclose(weighted.dq, plain.dq, atol=1e-10)


# -- real robots at and near a singularity ----------------------------------------------------

# UR5 with the elbow straight (elbow_joint = 0); Panda fully stretched upright (q = 0; its
# elbow limit stops 0.07 rad short of this pose, the Jacobian is evaluated there anyway).
UR5_ELBOW_STRAIGHT = np.array([0.3, -1.0, 0.0, -1.2, 1.0, 0.4])
PANDA_STRETCHED = np.zeros(7)


@pytest.mark.parametrize(
    ("name", "q_singular", "joint"), [("ur5", UR5_ELBOW_STRAIGHT, 2), ("panda", PANDA_STRETCHED, 1)]
)
def test_damping_bounds_the_velocity_at_a_singularity(
    name: str, q_singular: np.ndarray, joint: int, request, rng
) -> None:
    robot: Robot = request.getfixturevalue(name)
    J = robot.jacobian(q_singular)
    lost = np.linalg.svd(J)[0][:, -1]  # the task direction the arm cannot move in
    exact = closed_form.solve(J, lost)
    assert exact.rank == 5 and not exact.exists
    assert exact.residual == pytest.approx(1.0, abs=1e-9)
    assert np.linalg.norm(exact.dq) < 1e-6  # truncated: the SVD never inverts sigma = 0

    near = q_singular.copy()
    near[joint] += 1e-7
    J_near = robot.jacobian(near)
    dx = lost + 0.1 * rng.standard_normal(6)
    undamped = closed_form.solve(J_near, dx)
    lam = 0.05
    damped = closed_form.solve(J_near, dx, damping=lam)
    adaptive = closed_form.solve(J_near, dx, adaptive=AdaptiveDamping(0.05, lam))
    bound = np.linalg.norm(dx) / (2 * lam)
    assert undamped.rank == 6 and undamped.exists  # honest: exact, but huge
    assert np.linalg.norm(undamped.dq) > 1e5
    assert undamped.condition_number > 1e6
    assert np.linalg.norm(damped.dq) <= bound
    assert np.linalg.norm(adaptive.dq) <= bound
    assert adaptive.damping == pytest.approx(lam, rel=1e-6)


def test_adaptive_damping_is_zero_far_from_singularities(robot: Robot, rng) -> None:
    rule = AdaptiveDamping(epsilon=0.02, lambda_max=0.1)
    checked = 0
    for _ in range(20):
        q = robot.random(rng)
        J = robot.jacobian(q)
        if np.linalg.svd(J, compute_uv=False)[-1] < 0.05:
            continue  # close to a singularity: not what this test is about
        dx = rng.standard_normal(6)
        result = closed_form.solve(J, dx, adaptive=rule)
        assert result.damping == 0.0
        np.testing.assert_allclose(result.dq, closed_form.solve(J, dx).dq, atol=1e-12)
        checked += 1
    assert checked >= 5


# -- strict priorities -----------------------------------------------------------------------


def explicit_priority(levels: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """The recursion written out with numpy's pinv and explicit n x n projectors."""
    n = levels[0][0].shape[1]
    dq, N = np.zeros(n), np.eye(n)
    for J, dx in levels:
        P = np.linalg.pinv(J @ N, rcond=1e-10)
        dq = dq + P @ (dx - J @ dq)
        N = N - P @ (J @ N)
    return dq


def test_prioritized_matches_the_explicit_recursion(rng) -> None:
    for rows in [(3, 3), (2, 2, 2), (3, 2, 4), (6, 3), (1, 1, 1, 1, 1, 1, 1)]:
        levels = [(rng.standard_normal((m, 7)), rng.standard_normal(m)) for m in rows]
        result = closed_form.solve_prioritized(levels)
        np.testing.assert_allclose(result.dq, explicit_priority(levels), atol=1e-9)
        N = result.projector
        np.testing.assert_allclose(N @ N, N, atol=1e-10)
        np.testing.assert_allclose(N, N.T, atol=1e-12)
        remaining = max(0, 7 - sum(rows))
        assert np.linalg.matrix_rank(N) == remaining
        assert sum(result.ranks) == 7 - remaining
        for J, _ in levels:
            np.testing.assert_allclose(J @ N, np.zeros_like(J), atol=1e-9)


def test_prioritized_single_level_is_solve(rng) -> None:
    for m, n, rank in [(6, 7, 6), (6, 7, 4), (7, 5, 5), (6, 6, 6)]:
        J = random_matrix(rng, m, n, rank)
        dx = rng.standard_normal(m)
        result = closed_form.solve_prioritized([(J, dx)])
        single = closed_form.solve(J, dx)
        np.testing.assert_allclose(result.dq, single.dq, atol=1e-10)
        np.testing.assert_allclose(result.projector, single.projector, atol=1e-10)
        assert result.ranks == (single.rank,)
        assert result.residuals[0] == pytest.approx(single.residual, abs=1e-10)


def test_posture_as_second_level_is_null_space_motion(rng) -> None:
    J = rng.standard_normal((6, 7))
    dx, dq0 = rng.standard_normal(6), rng.standard_normal(7)
    result = closed_form.solve_prioritized([(J, dx), (np.eye(7), dq0)])
    np.testing.assert_allclose(result.dq, closed_form.solve(J, dx, dq0=dq0).dq, atol=1e-10)
    np.testing.assert_allclose(result.projector, np.zeros((7, 7)), atol=1e-12)


def test_lower_levels_never_disturb_higher_ones(rng) -> None:
    J1 = rng.standard_normal((4, 7))
    dx1 = rng.standard_normal(4)
    J2 = np.vstack([J1[:2], rng.standard_normal((3, 7))])  # conflicts with level 1
    dx2 = rng.standard_normal(5)
    for damping in (0.0, 0.1):
        alone = closed_form.solve_prioritized([(J1, dx1)], damping=damping)
        both = closed_form.solve_prioritized([(J1, dx1), (J2, dx2)], damping=damping)
        np.testing.assert_allclose(J1 @ both.dq, J1 @ alone.dq, atol=1e-10)
        assert both.ranks[1] == 3  # two rows of J2 lie in the span of J1
    # A level entirely inside the span of the higher ones has projected rank 0.
    result = closed_form.solve_prioritized([(J1, dx1), (J1[1:3], rng.standard_normal(2))])
    assert result.ranks == (4, 0)


def test_prioritized_adaptive_damping_per_level(rng) -> None:
    J1 = rng.standard_normal((3, 7))
    # Level 2 almost inside the span of level 1: an algorithmic singularity.
    J2 = J1[:1] + 1e-6 * rng.standard_normal((1, 7))
    rule = AdaptiveDamping(epsilon=0.01, lambda_max=0.05)
    levels = [(J1, rng.standard_normal(3)), (J2, np.array([1.0]))]
    result = closed_form.solve_prioritized(levels, adaptive=rule)
    undamped = closed_form.solve_prioritized(levels)
    assert result.damping[0] == 0.0 and result.damping[1] > 0.04
    assert np.linalg.norm(undamped.dq) > 1e3
    assert np.linalg.norm(result.dq) < 1e2
    np.testing.assert_allclose(J1 @ result.dq, levels[0][1], atol=1e-10)


def test_prioritized_on_a_real_arm(panda: Robot, rng) -> None:
    for _ in range(5):
        q = panda.random(rng)
        J = panda.jacobian(q)
        levels = [
            (J[:3], rng.standard_normal(3)),
            (J[3:], rng.standard_normal(3)),
            (np.eye(7), panda.middle() - q),
        ]
        result = closed_form.solve_prioritized(levels)
        np.testing.assert_allclose(result.dq, explicit_priority(levels), atol=1e-9)
        assert result.residuals[0] < 1e-10 and result.residuals[1] < 1e-9
        assert result.ranks == (3, 3, 1)


# -- bad input -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"J": np.ones(3)}, "J"),
        ({"J": np.zeros((0, 3)), "dx": np.zeros(0)}, "J"),
        ({"J": [[1.0, np.nan]]}, "J"),
        ({"dx": np.ones(4)}, "dx"),
        ({"damping": -0.1}, "damping"),
        ({"damping": float("inf")}, "damping"),
        ({"damping": "0.1"}, "damping"),
        ({"dq0": np.ones(2)}, "dq0"),
        ({"task_weights": [1.0, -1.0, 1.0]}, "task_weights"),
        ({"task_weights": np.ones((3, 2))}, "task_weights"),
        ({"joint_weights": -np.eye(4)}, "joint_weights"),
        ({"joint_weights": np.triu(np.ones((4, 4)))}, "joint_weights"),
        ({"rank_tolerance": -1.0}, "rank_tolerance"),
        ({"damping": 0.1, "adaptive": AdaptiveDamping(0.1, 0.1)}, "damping"),
        ({"adaptive": 0.1}, "adaptive"),
        ({"filtering": 0.1}, "filtering"),
    ],
)
def test_bad_input_names_the_field(kwargs: dict, field: str) -> None:
    arguments = {"J": np.ones((3, 4)), "dx": np.ones(3)} | kwargs
    with pytest.raises(InvalidInput) as info:
        closed_form.solve(arguments.pop("J"), arguments.pop("dx"), **arguments)
    assert info.value.field == field
    assert info.value.code == "invalid_request"
    assert str(info.value).startswith(f"{field}: expected")


def test_bad_rules_and_levels_name_the_field() -> None:
    cases = [
        (lambda: AdaptiveDamping(0.0, 0.1), "adaptive.epsilon"),
        (lambda: AdaptiveDamping(0.1, -1.0), "adaptive.lambda_max"),
        (lambda: SingularValueFilter(-0.1), "filtering.sigma_0"),
        (lambda: SingularValueFilter(0.5, nu=10.0), "filtering.nu"),
        (lambda: closed_form.solve_prioritized([]), "levels"),
        (lambda: closed_form.solve_prioritized([(np.eye(3),)]), "levels[0]"),
        (
            lambda: closed_form.solve_prioritized([(np.eye(3), np.ones(3)), (np.eye(2), [1, 2])]),
            "levels[1].J",
        ),
        (lambda: closed_form.solve_prioritized([(np.eye(3), np.ones(2))]), "levels[0].dx"),
        (lambda: closed_form.null_space_projector(np.eye(3), np.ones((2, 3))), "J_pinv"),
    ]
    for call, field in cases:
        with pytest.raises(InvalidInput) as info:
            call()
        assert info.value.field == field, field


def test_undamped_blow_up_is_finite_and_reported() -> None:
    J = np.diag([1.0, 1e-12])
    result = closed_form.solve(J, [0.0, 1.0])
    assert np.all(np.isfinite(result.dq))
    assert result.rank == 2 and result.condition_number == pytest.approx(1e12)
    assert np.linalg.norm(result.dq) == pytest.approx(1e12)
    singular = closed_form.solve(np.diag([1.0, 0.0]), [0.0, 1.0])
    assert singular.rank == 1 and not singular.exists and singular.condition_number == np.inf
    assert not singular.full_rank and singular.sigma_min == 0.0


def test_every_shape_and_damping_combination_stays_finite(rng) -> None:
    rule = AdaptiveDamping(0.1, 0.1)
    svf = SingularValueFilter(0.01)
    for (m, n), rank in itertools.product([(6, 7), (6, 6), (6, 5)], [0, 3, 5]):
        J = random_matrix(rng, m, n, rank)
        dx = rng.standard_normal(m)
        for options in ({}, {"damping": 0.1}, {"adaptive": rule}, {"filtering": svf}):
            result = closed_form.solve(J, dx, dq0=np.ones(n), **options)
            assert np.all(np.isfinite(result.dq)) and np.isfinite(result.residual)
