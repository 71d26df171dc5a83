"""Joint velocity limits as bounds on the joint displacement."""

from __future__ import annotations

from typing import Any

import numpy as np
from qpik.robots import Robot

from ..checks import as_positive_vector
from .limit import Bounds, BoxLimit


class VelocityLimit(BoxLimit):
    """``|dq| <= v_max dt``: no joint faster than its velocity limit.

    Args:
        robot: The robot; its ``velocity_limit`` is the default.
        velocity_limit: Maximum speed per joint [rad/s or m/s] (a scalar is
            broadcast; ``inf`` leaves a joint unlimited).

    Raises:
        InvalidInput: Wrong length, or a non-positive entry.
    """

    name = "velocity"
    hardness = 2

    def __init__(self, robot: Robot, velocity_limit: Any = None) -> None:
        super().__init__(robot.dof)
        value = robot.velocity_limit if velocity_limit is None else velocity_limit
        self.velocity_limit = as_positive_vector(value, robot.dof, "velocity_limit", allow_inf=True)
        self.velocity_limit.setflags(write=False)
        self._last: tuple[float, Bounds] | None = None

    def compute_bounds(
        self, q: np.ndarray, dt: float, velocity_previous: np.ndarray | None
    ) -> Bounds:
        """Return ``-v_max dt <= dq <= v_max dt`` [rad or m] (read-only arrays).

        A control loop steps with one ``dt``, so the bounds of the last ``dt``
        are kept and returned again.
        """
        last = self._last
        if last is not None and last[0] == dt:
            return last[1]
        upper = self.velocity_limit * dt
        lower = -upper
        upper.setflags(write=False)
        lower.setflags(write=False)
        bounds = Bounds(lower, upper)
        self._last = (dt, bounds)
        return bounds
