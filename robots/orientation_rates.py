"""Orientation-rate maps ``E_r`` with ``dx_r/dt = E_r(x_r) w``, and the analytic Jacobian.

``w`` is the angular velocity [rad/s] in the base frame (the angular rows of
the geometric Jacobian with reference ``world_aligned``).

===================  =========  ================================  =========================
representation       x_r        E_r                               left pseudo-inverse
===================  =========  ================================  =========================
rotation matrix      vec(R), 9  ``[-[c1 x]; -[c2 x]; -[c3 x]]``    ``E_r^T / 2``
ZYZ Euler            (a, b, c)  ``T(a, b)^-1``, 3x3               (square) singular: sin b = 0
roll-pitch-yaw Z-Y-X (a, b, c)  ``T(a, b)^-1``, 3x3               (square) singular: cos b = 0
unit quaternion      (w,x,y,z)  ``1/2 [-v^T; w I - [v x]]``, 4x3  ``4 E_r^T = 2 G^T``
===================  =========  ================================  =========================

``vec(R)`` stacks the columns ``c1, c2, c3`` of R. For the quaternion, the
lecture notes write the pseudo-inverse as ``2 E_r^T``; that holds for the map
``G = 2 E_r`` without the factor one half (``G^T G = I``); with the half it is
``4 E_r^T``, as the tests check against ``numpy.linalg.pinv``.

Euler angles: ZYZ is ``R = Rz(a) Ry(b) Rz(c)``; roll-pitch-yaw is the Z-Y-X
sequence ``R = Rz(a) Ry(b) Rx(c)`` (a: yaw about z, b: pitch about y, c: roll
about x), the lecture's ordering. Their rate maps are singular where the first
and third axes align; there :class:`~qpik.robots.errors.RepresentationSingularity`
is raised instead of returning an infinite matrix.
"""

from __future__ import annotations

import numpy as np

from .errors import RepresentationSingularity
from .spatial import skew

#: Below this value of |sin b| (ZYZ) or |cos b| (RPY) the Euler rate map is singular.
EULER_SINGULARITY_TOLERANCE = 1e-9


def rotation_matrix_rate_map(R: np.ndarray) -> np.ndarray:
    """Return the 9x3 ``E_r`` with ``d vec(R)/dt = E_r w`` (columns stacked).

    Each column obeys ``dc_j/dt = w x c_j = -[c_j x] w``.
    """
    return np.vstack([-skew(R[:, j]) for j in range(3)])


def zyz_angular_velocity_map(angles: np.ndarray) -> np.ndarray:
    """Return ``T`` with ``w = T(a, b) [da, db, dc]`` for ZYZ Euler angles (always defined)."""
    a, b, _ = angles
    return np.array(
        [
            [0.0, -np.sin(a), np.cos(a) * np.sin(b)],
            [0.0, np.cos(a), np.sin(a) * np.sin(b)],
            [1.0, 0.0, np.cos(b)],
        ]
    )


def zyz_rate_map(angles: np.ndarray) -> np.ndarray:
    """Return ``E_r = T^-1`` for ZYZ Euler angles ``(a, b, c)``.

    Raises:
        RepresentationSingularity: ``|sin b|`` below ``EULER_SINGULARITY_TOLERANCE``.
    """
    a, b, _ = angles
    sb = np.sin(b)
    if abs(sb) < EULER_SINGULARITY_TOLERANCE:
        raise RepresentationSingularity("zyz", sb)
    ca, sa, cb = np.cos(a), np.sin(a), np.cos(b)
    return np.array(
        [
            [-ca * cb / sb, -sa * cb / sb, 1.0],
            [-sa, ca, 0.0],
            [ca / sb, sa / sb, 0.0],
        ]
    )


def rpy_angular_velocity_map(angles: np.ndarray) -> np.ndarray:
    """Return ``T`` with ``w = T(a, b) [da, db, dc]`` for Z-Y-X angles (always defined)."""
    a, b, _ = angles
    return np.array(
        [
            [0.0, -np.sin(a), np.cos(a) * np.cos(b)],
            [0.0, np.cos(a), np.sin(a) * np.cos(b)],
            [1.0, 0.0, -np.sin(b)],
        ]
    )


def rpy_rate_map(angles: np.ndarray) -> np.ndarray:
    """Return ``E_r = T^-1`` for roll-pitch-yaw (Z-Y-X) angles ``(a, b, c)``.

    Raises:
        RepresentationSingularity: ``|cos b|`` below ``EULER_SINGULARITY_TOLERANCE``.
    """
    a, b, _ = angles
    cb = np.cos(b)
    if abs(cb) < EULER_SINGULARITY_TOLERANCE:
        raise RepresentationSingularity("rpy", cb)
    ca, sa, sb = np.cos(a), np.sin(a), np.sin(b)
    return np.array(
        [
            [ca * sb / cb, sa * sb / cb, 1.0],
            [-sa, ca, 0.0],
            [ca / cb, sa / cb, 0.0],
        ]
    )


def quaternion_rate_map(quaternion: np.ndarray) -> np.ndarray:
    """Return the 4x3 ``E_r`` with ``dq/dt = 1/2 (0, w) * q`` for ``q = (w, x, y, z)``.

    ``E_r = 1/2 [-v^T; w I - [v x]]`` with ``v = (x, y, z)``; ``E_r^T E_r = I / 4``.
    """
    w = quaternion[0]
    v = quaternion[1:]
    return 0.5 * np.vstack([-v[None, :], w * np.eye(3) - skew(v)])


def analytic_jacobian(J: np.ndarray, rate_map: np.ndarray) -> np.ndarray:
    """Return ``J_a = blockdiag(I_3, E_r) J`` for a geometric Jacobian in base axes.

    Args:
        J: 6xn geometric Jacobian, rows linear then angular (``world_aligned``).
        rate_map: ``E_r`` of the orientation representation (k x 3).

    Returns:
        ``(3 + k) x n`` Jacobian of ``[p; x_r]``.
    """
    return np.vstack([J[:3], rate_map @ J[3:]])


def _rotation(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def zyz_to_matrix(angles: np.ndarray) -> np.ndarray:
    """Return ``Rz(a) Ry(b) Rz(c)``."""
    a, b, c = angles
    return _rotation(2, a) @ _rotation(1, b) @ _rotation(2, c)


def rpy_to_matrix(angles: np.ndarray) -> np.ndarray:
    """Return ``Rz(a) Ry(b) Rx(c)``."""
    a, b, c = angles
    return _rotation(2, a) @ _rotation(1, b) @ _rotation(0, c)


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Return the unit quaternion ``(w, x, y, z)`` of R with ``w >= 0`` (Shepperd's method)."""
    trace = np.trace(R)
    if trace > 0.0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = np.array(
            [s / 4, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
        )
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = np.empty(4)
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = s / 4
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q /= np.linalg.norm(q)
    return q if q[0] >= 0.0 else -q


def quaternion_to_matrix(quaternion: np.ndarray) -> np.ndarray:
    """Return the rotation matrix of a unit quaternion ``(w, x, y, z)``."""
    w, x, y, z = quaternion / np.linalg.norm(quaternion)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
