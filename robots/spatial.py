"""Spatial algebra: skew matrices, twist and wrench transforms, Jacobian transforms.

Conventions used throughout qpik:

* A twist is ``[v; w]`` (linear velocity [m/s] of a reference point, then
  angular velocity [rad/s]); a wrench is ``[f; n]`` (force [N], then moment
  [N m] about the reference point). This is Pinocchio's ordering.
* ``transform_a_b`` is the 4x4 pose of frame b in frame a, ``(R_ab, p_ab)``,
  so a point in b maps to a as ``x_a = R_ab x_b + p_ab``.
"""

from __future__ import annotations

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """Return the 3x3 skew matrix ``[v x]`` with ``[v x] u = v x u``."""
    return np.array(
        [
            [0.0, -v[2], v[1]],
            [v[2], 0.0, -v[0]],
            [-v[1], v[0], 0.0],
        ]
    )


def rotation_6d(R: np.ndarray) -> np.ndarray:
    """Return ``blockdiag(R, R)``: re-expresses a twist, a wrench or a Jacobian in another frame.

    The reference point is unchanged; only the axes of expression rotate.
    """
    X = np.zeros((6, 6))
    X[:3, :3] = R
    X[3:, 3:] = R
    return X


def shift_reference_point(r: np.ndarray) -> np.ndarray:
    """Return the 6x6 map from the twist at point o to the twist at point o + r on one body.

    ``v_p = v_o + w x r = v_o - [r x] w``, so the map is ``[[I, -[r x]], [0, I]]``.
    Both twists are expressed in the same axes as ``r``.
    """
    X = np.eye(6)
    X[:3, 3:] = -skew(r)
    return X


def twist_transform(transform_a_b: np.ndarray) -> np.ndarray:
    """Return the 6x6 adjoint that maps a twist of one body from frame b to frame a.

    The input twist is at b's origin, in b's axes; the output is the same
    body's twist at a's origin, in a's axes:
    ``v_a = R v_b + p x (R w_b)``, ``w_a = R w_b``, i.e. ``[[R, [p x] R], [0, R]]``.

    Args:
        transform_a_b: Pose of frame b in frame a, 4x4.
    """
    R = transform_a_b[:3, :3]
    p = transform_a_b[:3, 3]
    X = rotation_6d(R)
    X[:3, 3:] = skew(p) @ R
    return X


def wrench_transform(transform_b_c: np.ndarray) -> np.ndarray:
    """Return the 6x6 map of a wrench ``[f; n]`` from frame c to frame b.

    ``f_b = R f_c`` and ``n_b = R n_c + [p x] R f_c`` (the moment about b's
    origin), with ``(R, p)`` the pose of c in b. It is the inverse transpose of
    :func:`twist_transform`, so power ``twist . wrench`` is frame independent.

    Args:
        transform_b_c: Pose of frame c in frame b, 4x4.
    """
    R = transform_b_c[:3, :3]
    p = transform_b_c[:3, 3]
    X = rotation_6d(R)
    X[3:, :3] = skew(p) @ R
    return X


def inverse_transform(transform_a_b: np.ndarray) -> np.ndarray:
    """Return ``transform_b_a``, the inverse of a 4x4 rigid transform."""
    R = transform_a_b[:3, :3]
    p = transform_a_b[:3, 3]
    T = np.eye(4)
    T[:3, :3] = R.T
    T[:3, 3] = -R.T @ p
    return T


def jacobian_in_frame(J: np.ndarray, rotation_l_0: np.ndarray) -> np.ndarray:
    """Re-express a 6xn Jacobian from frame 0's axes to frame L's axes: ``blockdiag(R_L0) J``."""
    return rotation_6d(rotation_l_0) @ J


def jacobian_at_point(J: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Move a Jacobian's velocity reference point by ``r`` on the same rigid body.

    ``J_p = [[I, -[r x]], [0, I]] J_o`` with ``r = p - o`` in the Jacobian's axes.
    """
    return shift_reference_point(r) @ J
