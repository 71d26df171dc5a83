"""Joint acceleration limits, from the previous step's velocity."""

from __future__ import annotations

from typing import Any

import numpy as np
from qpik.robots import Robot

from ..checks import as_positive_vector
from .limit import Bounds, BoxLimit


class AccelerationLimit(BoxLimit):
    """``|dq / dt - v_prev| <= a_max dt``: the velocity changes by at most ``a_max dt``.

    Implements ``(v_prev - a_max dt) dt <= dq <= (v_prev + a_max dt) dt``, with
    ``v_prev`` the velocity of the previous step (passed to ``DiffIK.step`` as
    ``velocity_previous``; None means the robot is at rest).

    Args:
        robot: The robot (for its number of joints; URDFs carry no acceleration limits).
        acceleration_limit: Maximum acceleration per joint [rad/s^2 or m/s^2]
            (a scalar is broadcast; ``inf`` leaves a joint unlimited).

    Raises:
        InvalidInput: Wrong length, or a non-positive entry.
    """

    name = "acceleration"
    hardness = 1

    def __init__(self, robot: Robot, acceleration_limit: Any) -> None:
        super().__init__(robot.dof)
        self.acceleration_limit = as_positive_vector(
            acceleration_limit, robot.dof, "acceleration_limit", allow_inf=True
        )

    def compute_bounds(
        self, q: np.ndarray, dt: float, velocity_previous: np.ndarray | None
    ) -> Bounds:
        """Return ``(v_prev -+ a_max dt) dt`` as the bounds on ``dq`` [rad or m]."""
        reach = self.acceleration_limit * (dt * dt)
        if velocity_previous is None:
            return Bounds(-reach, reach)
        centre = velocity_previous * dt
        return Bounds(centre - reach, centre + reach)
