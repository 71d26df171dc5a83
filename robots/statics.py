"""Statics: the joint torques that balance a wrench at the tip.

Two independent computations of the same thing:

* :func:`joint_torques`: the principle of virtual work, ``tau = J^T F``;
* :func:`joint_torques_recursive`: force and moment propagated from the tip
  to the base, ``f_i = f_{i+1}``, ``n_i = n_{i+1} + (p_{i+1} - p_i) x f_{i+1}``,
  then ``tau_i = n_i . z_i`` (revolute) or ``f_i . z_i`` (prismatic).
"""

from __future__ import annotations

import numpy as np

from .jacobian import JointAxes


def joint_torques(J: np.ndarray, wrench: np.ndarray) -> np.ndarray:
    """Return ``tau = J^T F`` [N m or N].

    Args:
        J: 6xn Jacobian of the point where the wrench acts, rows linear then angular.
        wrench: ``[f; n]``: force [N] and moment [N m] about that point, same axes as J.
    """
    return J.T @ wrench


def joint_torques_recursive(
    joints: JointAxes, point: np.ndarray, force: np.ndarray, moment: np.ndarray
) -> np.ndarray:
    """Return the joint torques by tip-to-base force and moment propagation.

    Args:
        joints: Joint axes and origins in the base frame.
        point: Where the force acts [m], base frame.
        force: Force the tip applies at ``point`` [N], base axes (the sign
            convention of ``J^T F``).
        moment: Moment about ``point`` [N m], base axes.
    """
    n = joints.axes.shape[0]
    tau = np.zeros(n)
    f = np.asarray(force, dtype=float)
    m = np.asarray(moment, dtype=float)
    previous = np.asarray(point, dtype=float)
    for i in range(n - 1, -1, -1):
        origin = joints.origins[i]
        m = m + np.cross(previous - origin, f)  # moment about joint i's origin
        previous = origin
        tau[i] = joints.axes[i] @ (f if joints.prismatic[i] else m)
    return tau
