"""Secondary objectives: each gradient against finite differences or an analytic Hessian."""

from __future__ import annotations

import numpy as np
import pytest
from qpik.robots import InvalidInput, Robot, analyze
from qpik.solvers import closed_form, secondary


def central_difference(f, q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    return np.array([(f(q + h * e) - f(q - h * e)) / (2 * h) for e in np.eye(q.size)])


def jacobian_derivatives(robot: Robot, q: np.ndarray) -> np.ndarray:
    """``dJ/dq_i`` (n x 6 x n) of the world-aligned Jacobian of an all-revolute arm.

    From the joint axes ``z_j`` and origins ``o_j`` alone (no Pinocchio Jacobian):
    ``J_j = [z_j x (p - o_j); z_j]``, ``dz_j/dq_i = z_i x z_j`` (i < j),
    ``d(p - o_j)/dq_i = z_i x (p - o_j)`` for i < j and ``z_i x (p - o_i)`` for i >= j.
    """
    axes = robot.joint_axes(q)
    z, o = axes.axes, axes.origins
    p = robot.fk(q)[:3, 3]
    n = robot.dof
    dJ = np.zeros((n, 6, n))
    for i in range(n):
        for j in range(n):
            dz = np.cross(z[i], z[j]) if i < j else np.zeros(3)
            dr = np.cross(z[i], p - o[j]) if i < j else np.cross(z[i], p - o[i])
            dJ[i, :3, j] = np.cross(dz, p - o[j]) + np.cross(z[j], dr)
            dJ[i, 3:, j] = dz
    return dJ


def test_posture_gradient_is_the_derivative_of_its_cost(rng) -> None:
    q, q_ref, w = rng.standard_normal(7), rng.standard_normal(7), rng.uniform(0, 3, 7)
    gradient = secondary.posture_gradient(q, q_ref, w)
    np.testing.assert_allclose(gradient, w * (q - q_ref))
    numeric = central_difference(lambda x: secondary.posture_cost(x, q_ref, w), q)
    np.testing.assert_allclose(gradient, numeric, atol=1e-7)
    np.testing.assert_allclose(secondary.posture_gradient(q, q_ref), q - q_ref)


def test_joint_limit_gradient_is_the_derivative_of_its_cost(robot: Robot, rng) -> None:
    q = robot.random(rng)
    gradient = secondary.joint_limit_gradient(q, robot.lower, robot.upper)
    numeric = central_difference(
        lambda x: secondary.joint_limit_cost(x, robot.lower, robot.upper), q
    )
    np.testing.assert_allclose(gradient, numeric, atol=1e-8)
    assert secondary.joint_limit_cost(robot.middle(), robot.lower, robot.upper) == 0.0
    # At the upper limit of every joint: ((1/2)^2 per joint) / 2 = 1/8.
    assert secondary.joint_limit_cost(robot.upper, robot.lower, robot.upper) == pytest.approx(1 / 8)


def test_joint_limit_gradient_values_and_unlimited_joints() -> None:
    lower = np.array([-1.0, 0.0, -np.inf])
    upper = np.array([1.0, 4.0, np.inf])
    q = np.array([0.5, 1.0, 100.0])
    gradient = secondary.joint_limit_gradient(q, lower, upper)
    np.testing.assert_allclose(gradient, [0.5 / (3 * 4.0), -1.0 / (3 * 16.0), 0.0])


def test_manipulability_is_yoshikawas_measure(robot: Robot, rng) -> None:
    J = robot.jacobian(robot.random(rng))
    m, n = J.shape
    gram = J @ J.T if m <= n else J.T @ J
    assert secondary.manipulability(J) == pytest.approx(np.sqrt(np.linalg.det(gram)), rel=1e-9)
    assert secondary.manipulability(J) == pytest.approx(analyze(J).manipulability, rel=1e-12)


def test_manipulability_gradient_matches_the_analytic_derivative(robot: Robot, rng) -> None:
    # d w / d q_i = w tr(J^+ dJ/dq_i) for a full-rank J (m <= n and m > n alike).
    assert not np.any(robot.prismatic)
    for _ in range(3):
        q = robot.random(rng)
        J = robot.jacobian(q)
        w = secondary.manipulability(J)
        J_pinv = np.linalg.pinv(J)
        expected = np.array([w * np.trace(J_pinv @ dJ) for dJ in jacobian_derivatives(robot, q)])
        gradient = secondary.manipulability_gradient(robot, q)
        np.testing.assert_allclose(gradient, expected, rtol=1e-5, atol=1e-7 * max(w, 1e-3))


def test_secondary_motions_improve_their_objective_without_moving_the_task(
    panda: Robot, rng
) -> None:
    for _ in range(5):
        q = panda.random(rng)
        J = panda.jacobian(q)
        dx = np.zeros(6)
        for dq0, measure, sign in [
            (
                -secondary.posture_gradient(q, panda.middle()),
                lambda x: secondary.posture_cost(x, panda.middle()),
                -1,
            ),
            (
                -secondary.joint_limit_gradient(q, panda.lower, panda.upper),
                lambda x: secondary.joint_limit_cost(x, panda.lower, panda.upper),
                -1,
            ),
            (
                secondary.manipulability_gradient(panda, q),
                lambda x: secondary.manipulability(panda.jacobian(x)),
                +1,
            ),
        ]:
            dq = closed_form.solve(J, dx, dq0=dq0).dq
            np.testing.assert_allclose(J @ dq, np.zeros(6), atol=1e-12)
            # dq = N dq0 with N an orthogonal projector: the first-order change
            # grad . dq = dq0^T N dq0 (up to sign) is >= 0 in the improving direction.
            h = 1e-4 / max(np.linalg.norm(dq), 1e-12)
            change = measure(q + h * dq) - measure(q)
            assert sign * change >= -1e-12


@pytest.mark.parametrize(
    ("call", "field"),
    [
        (lambda: secondary.posture_gradient([0.0, 0.0], [0.0]), "q_reference"),
        (lambda: secondary.posture_gradient([0.0, 0.0], [0.0, 0.0], [1.0, -1.0]), "weights"),
        (lambda: secondary.posture_cost([np.nan], [0.0]), "q"),
        (lambda: secondary.joint_limit_gradient([0.0], [0.0, 1.0], [1.0]), "lower"),
        (lambda: secondary.joint_limit_gradient([0.0], [1.0], [0.0]), "lower"),
        (lambda: secondary.joint_limit_gradient([0.0], [0.0], [np.nan]), "upper"),
        (lambda: secondary.joint_limit_cost([0.0], ["a"], [1.0]), "lower"),
    ],
)
def test_bad_input_names_the_field(call, field: str) -> None:
    with pytest.raises(InvalidInput) as info:
        call()
    assert info.value.field == field


def test_manipulability_gradient_bad_input(panda: Robot) -> None:
    with pytest.raises(InvalidInput) as info:
        secondary.manipulability_gradient(panda, np.zeros(3))
    assert info.value.field == "q"
    with pytest.raises(InvalidInput) as info:
        secondary.manipulability_gradient(panda, panda.middle(), step=0.0)
    assert info.value.field == "step"
