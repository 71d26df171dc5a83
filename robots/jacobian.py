"""The geometric Jacobian of a serial chain, built column by column.

Joint ``i`` (lecture numbering: its axis ``z_{i-1}`` passes through
``p_{i-1}``) moves the reference point ``p`` of the tip body with

* revolute: ``[z_{i-1} x (p - p_{i-1}); z_{i-1}]``,
* prismatic: ``[z_{i-1}; 0]``,

all vectors in the base frame, rows linear then angular. This is the
first-principles computation that ``Robot.geometric_jacobian`` exposes and the
tests hold against Pinocchio's ``computeFrameJacobian`` and finite differences.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class JointAxes:
    """Joint axes of a chain at one configuration, in the base frame.

    Attributes:
        axes: ``(n, 3)`` unit joint axes ``z_{i-1}``.
        origins: ``(n, 3)`` points ``p_{i-1}`` on each axis [m].
        prismatic: ``(n,)`` True where the joint is prismatic.
    """

    axes: np.ndarray
    origins: np.ndarray
    prismatic: np.ndarray


def geometric_jacobian(joints: JointAxes, point: np.ndarray) -> np.ndarray:
    """Return the 6xn geometric Jacobian of ``point`` (on the tip body), base axes.

    Args:
        joints: Joint axes and origins in the base frame.
        point: Reference point ``p_N`` [m], in the base frame.

    Returns:
        ``J`` with ``[v; w] = J dq``: v the velocity of ``point`` [m/s], w the
        angular velocity of the tip body [rad/s], both in base axes.
    """
    z = joints.axes
    revolute = ~joints.prismatic
    J = np.zeros((6, z.shape[0]))
    J[:3, revolute] = np.cross(z[revolute], point - joints.origins[revolute]).T
    J[3:, revolute] = z[revolute].T
    J[:3, joints.prismatic] = z[joints.prismatic].T
    return J
