r"""Joint position limits that a joint moving at its bounded acceleration can still keep.

A :class:`ConfigurationLimit` bounds where one step lands, not how fast it
arrives: a joint that reaches its limit at speed cannot stop there within an
:class:`AccelerationLimit`, and the step then relaxes the position limit, the
softer of the two. This limit bounds the velocity instead, so that after the
step the joint can still stop within its range at ``a_max``:

.. math:: v\,dt + \frac{v^2}{2 a_{max}} \le D,\qquad v = dq / dt,

with ``D`` the distance left to the limit. Solved for ``dq``:

.. math:: dq \le a_{max}\,dt^2 \left(\sqrt{1 + \frac{2 D}{a_{max}\,dt^2}} - 1\right),

and the same towards the lower limit. It stays feasible step after step: a
step that satisfies it leaves the next one the velocity ``v - a_max dt``,
which satisfies it again (its stopping distance is ``a_max dt^2 / 2`` shorter
than what is left), so with the acceleration limit it never needs relaxing.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from qpik.robots import Robot

from ..checks import as_positive_vector, as_scalar
from .limit import Bounds, BoxLimit


class BrakingLimit(BoxLimit):
    """``v dt + v^2 / (2 a_max) <= D`` per joint: room left to stop before either limit.

    Args:
        robot: The robot whose position limits are kept.
        acceleration_limit: The deceleration each joint can count on
            [rad/s^2 or m/s^2] (a scalar is broadcast; ``inf``: the plain position limit).
        margin: Distance kept from each limit [rad or m], ``>= 0`` (as a
            :class:`ConfigurationLimit`'s, so that the two agree on where the range ends).

    Raises:
        InvalidInput: Wrong length, a non-positive entry, or a negative margin.
    """

    name = "braking"
    hardness = 0

    def __init__(self, robot: Robot, acceleration_limit: Any, *, margin: float = 0.0) -> None:
        super().__init__(robot.dof)
        self.acceleration_limit = as_positive_vector(
            acceleration_limit, robot.dof, "acceleration_limit", allow_inf=True
        )
        self.margin = as_scalar(margin, "margin", minimum=0.0)
        self.lower = robot.lower + self.margin
        self.upper = robot.upper - self.margin
        self._unbounded = bool(np.any(np.isinf(self.lower)) or np.any(np.isinf(self.upper)))
        self._last: tuple[float, np.ndarray] | None = None

    def compute_bounds(
        self, q: np.ndarray, dt: float, velocity_previous: np.ndarray | None
    ) -> Bounds:
        """Return the largest ``dq`` each way that leaves room to stop [rad or m]."""
        room_up = np.maximum(self.upper - q, 0.0)
        room_down = np.maximum(q - self.lower, 0.0)
        return Bounds(-self._reach(room_down, dt), self._reach(room_up, dt))

    def _reach(self, room: np.ndarray, dt: float) -> np.ndarray:
        """``a dt^2 (sqrt(1 + 2 D / (a dt^2)) - 1)``, as ``2 D / (sqrt(1 + k D) + 1)``.

        The same number (``k = 2 / (a dt^2)``), written so that an infinite ``a``
        (``k = 0``) gives ``D`` itself without a special case.
        """
        last = self._last
        if last is None or last[0] != dt:  # a control loop keeps its dt: k is made once
            last = (dt, 2.0 / (self.acceleration_limit * (dt * dt)))
            self._last = last
        reach = 2.0 * room / (np.sqrt(1.0 + last[1] * room) + 1.0)
        if self._unbounded:  # an unlimited joint: infinite room, infinite reach (not inf / inf)
            reach[np.isinf(room)] = np.inf
        return reach
