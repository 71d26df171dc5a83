"""The pose error that drives a frame toward a target, and its norms."""

from __future__ import annotations

import numpy as np
import pinocchio as pin


def pose_error(transform_base_frame: np.ndarray, transform_base_target: np.ndarray) -> np.ndarray:
    """Return ``e = [p_t - p; log3(R_t R^T)]`` (6,), in base axes [m, rad].

    ``J dq = e`` with the ``world_aligned`` Jacobian of the frame moves the
    frame toward the target to first order: the linear part is the position
    error, the angular part the rotation vector that turns the current
    orientation onto the target one, expressed in the base frame.
    """
    e = np.empty(6)
    e[:3] = transform_base_target[:3, 3] - transform_base_frame[:3, 3]
    e[3:] = pin.log3(transform_base_target[:3, :3] @ transform_base_frame[:3, :3].T)
    return e
