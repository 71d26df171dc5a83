"""E_r maps against finite differences of each representation (scipy as the independent side)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from qpik.robots import RepresentationSingularity
from qpik.robots import orientation_rates as rates
from scipy.spatial.transform import Rotation

H = 1e-6


def along_rotation(R0: np.ndarray, w: np.ndarray, t: float) -> np.ndarray:
    """R(t) = exp([w] t) R0: a rotation with constant angular velocity w in base axes."""
    return pin.exp3(w * t) @ R0


def zyz(R):
    return Rotation.from_matrix(R).as_euler("ZYZ")  # intrinsic: Rz(a) Ry(b) Rz(c)


def rpy(R):
    return Rotation.from_matrix(R).as_euler("ZYX")  # intrinsic: Rz(a) Ry(b) Rx(c)


def quat(R):
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    q = np.array([w, x, y, z])
    return q if q[0] >= 0 else -q


def random_rotation(rng):
    return pin.exp3(rng.normal(size=3))


def numerical_rate(representation, R0, w):
    return (
        representation(along_rotation(R0, w, H)) - representation(along_rotation(R0, w, -H))
    ) / (2 * H)


def test_rotation_matrix_map(rng):
    for _ in range(50):
        R0, w = random_rotation(rng), rng.normal(size=3)
        E = rates.rotation_matrix_rate_map(R0)
        expected = numerical_rate(lambda R: R.flatten(order="F"), R0, w)
        np.testing.assert_allclose(E @ w, expected, atol=1e-8)
        np.testing.assert_allclose(np.linalg.pinv(E), E.T / 2, atol=1e-12)


def test_zyz_map(rng):
    for _ in range(50):
        R0, w = random_rotation(rng), rng.normal(size=3)
        angles = zyz(R0)
        np.testing.assert_allclose(rates.zyz_to_matrix(angles), R0, atol=1e-12)
        if abs(np.sin(angles[1])) < 1e-2:
            continue
        E = rates.zyz_rate_map(angles)
        np.testing.assert_allclose(E @ w, numerical_rate(zyz, R0, w), atol=1e-6)
        np.testing.assert_allclose(E @ rates.zyz_angular_velocity_map(angles), np.eye(3), atol=1e-9)


def test_rpy_map(rng):
    for _ in range(50):
        R0, w = random_rotation(rng), rng.normal(size=3)
        angles = rpy(R0)
        np.testing.assert_allclose(rates.rpy_to_matrix(angles), R0, atol=1e-12)
        if abs(np.cos(angles[1])) < 1e-2:
            continue
        E = rates.rpy_rate_map(angles)
        np.testing.assert_allclose(E @ w, numerical_rate(rpy, R0, w), atol=1e-6)
        np.testing.assert_allclose(E @ rates.rpy_angular_velocity_map(angles), np.eye(3), atol=1e-9)


def test_quaternion_map(rng):
    for _ in range(50):
        R0, w = random_rotation(rng), rng.normal(size=3)
        q = quat(R0)
        np.testing.assert_allclose(rates.matrix_to_quaternion(R0), q, atol=1e-12)
        np.testing.assert_allclose(rates.quaternion_to_matrix(q), R0, atol=1e-12)
        E = rates.quaternion_rate_map(q)
        np.testing.assert_allclose(E @ w, numerical_rate(quat, R0, w), atol=1e-8)
        # With the factor 1/2 inside E_r, the left pseudo-inverse is 4 E_r^T (= 2 G^T).
        np.testing.assert_allclose(np.linalg.pinv(E), 4 * E.T, atol=1e-12)
        np.testing.assert_allclose(4 * E.T @ E, np.eye(3), atol=1e-12)


def test_matrix_to_quaternion_all_branches():
    for R in (np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1]), np.eye(3)):
        np.testing.assert_allclose(rates.quaternion_to_matrix(rates.matrix_to_quaternion(R)), R)


@pytest.mark.parametrize(
    ("rate_map", "angles", "name"),
    [
        (rates.zyz_rate_map, [0.4, 0.0, -0.3], "zyz"),
        (rates.zyz_rate_map, [0.4, np.pi, -0.3], "zyz"),
        (rates.rpy_rate_map, [0.4, np.pi / 2, -0.3], "rpy"),
        (rates.rpy_rate_map, [0.4, -np.pi / 2, -0.3], "rpy"),
    ],
)
def test_euler_singularities_are_detected(rate_map, angles, name):
    with pytest.raises(RepresentationSingularity, match=name) as info:
        rate_map(np.array(angles))
    assert info.value.representation == name
    assert info.value.code == "invalid_request"


def test_near_singular_euler_map_is_finite_and_large():
    E = rates.zyz_rate_map(np.array([0.1, 1e-6, 0.2]))
    assert np.all(np.isfinite(E)) and np.max(np.abs(E)) > 1e5


def test_analytic_jacobian_matches_finite_differences_of_zyz(robot, rng):
    for _ in range(10):
        q = robot.random(rng)
        T = robot.fk(q)
        angles = zyz(T[:3, :3])
        if abs(np.sin(angles[1])) < 1e-2:
            continue
        J_a = rates.analytic_jacobian(robot.jacobian(q), rates.zyz_rate_map(angles))
        numerical = np.zeros_like(J_a)
        for j in range(robot.dof):
            step = np.zeros(robot.dof)
            step[j] = H
            T_plus, T_minus = robot.fk(q + step), robot.fk(q - step)
            x_plus = np.concatenate([T_plus[:3, 3], zyz(T_plus[:3, :3])])
            x_minus = np.concatenate([T_minus[:3, 3], zyz(T_minus[:3, :3])])
            numerical[:, j] = (x_plus - x_minus) / (2 * H)
        np.testing.assert_allclose(J_a, numerical, atol=1e-5)
