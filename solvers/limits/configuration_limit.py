"""Joint position limits as bounds on the joint displacement."""

from __future__ import annotations

import numpy as np
from qpik.robots import Robot
from qpik.robots.errors import InvalidInput

from ..checks import as_scalar
from .limit import Bounds, BoxLimit


class ConfigurationLimit(BoxLimit):
    """``q_min <= q + dq <= q_max``, approached at a rate set by ``gain``.

    Implements ``gain (q_min + margin - q) <= dq <= gain (q_max - margin - q)``:
    with ``gain = 1`` a single step may land on the limit; with a smaller gain
    the joint slows down geometrically as it nears the limit, which keeps the
    first-order model honest. When ``q`` is already outside the range the
    same formula asks ``dq`` to bring it back (by ``gain`` times the overshoot);
    if a harder limit (velocity) forbids that much, ``DiffIK`` relaxes this one
    just enough and says so in the result.

    Args:
        robot: The robot whose position limits are used.
        gain: Fraction of the remaining distance a step may use, in ``(0, 1]``.
        margin: Distance kept from each limit [rad or m], ``>= 0``.

    Raises:
        InvalidInput: ``gain`` outside ``(0, 1]``, negative ``margin``, or a margin
            larger than half a joint's range.
    """

    name = "configuration"
    hardness = 0

    def __init__(self, robot: Robot, *, gain: float = 0.95, margin: float = 0.0) -> None:
        super().__init__(robot.dof)
        self.gain = as_scalar(gain, "gain", minimum=0.0, maximum=1.0, strict_minimum=True)
        self.margin = as_scalar(margin, "margin", minimum=0.0)
        self.lower = robot.lower + self.margin
        self.upper = robot.upper - self.margin
        if np.any(self.lower > self.upper):
            raise InvalidInput("margin", "at most half of every joint range", f"{margin!r}")
        self._gain_lower = self.gain * self.lower
        self._gain_upper = self.gain * self.upper

    def compute_bounds(
        self, q: np.ndarray, dt: float, velocity_previous: np.ndarray | None
    ) -> Bounds:
        """Return ``gain (q_min - q) <= dq <= gain (q_max - q)`` [rad or m]."""
        gain_q = self.gain * q
        return Bounds(self._gain_lower - gain_q, self._gain_upper - gain_q)
