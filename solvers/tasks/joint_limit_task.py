"""``JointLimitTask``: push joints away from their position limits once they come close."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..checks import as_cost, as_scalar
from ..kinematics import Kinematics
from .task import Task


class JointLimitTask(Task):
    """Keep each joint out of a band of width ``margin * range`` at either limit.

    With ``r_i = q_max,i - q_min,i`` and the band edges ``l_i = q_min,i + margin r_i``,
    ``u_i = q_max,i - margin r_i``, the error (n,) [rad or m] is

    * ``e_i = u_i - q_i`` where ``q_i > u_i`` (move back down),
    * ``e_i = l_i - q_i`` where ``q_i < l_i`` (move back up),
    * ``e_i = 0`` elsewhere, and for joints without limits,

    and ``J = diag(active)`` (``-de/dq``): the task is silent, and leaves the
    joint free, until the joint enters a band. The hard limits stay with
    :class:`~qpik.solvers.limits.ConfigurationLimit`; this is the soft,
    anticipating part (a continuous, piecewise-linear avoidance potential).

    Args:
        cost: Weight [1/rad], a scalar or one per joint, >= 0.
        margin: Band width as a fraction of each joint's range, in ``(0, 0.5]``.
        gain: Task gain ``alpha`` in ``[0, 1]``.
        priority: Priority level, 0 the highest.
        name: Label in reports (default ``"joint_limit"``).

    Raises:
        InvalidInput: A malformed argument.
    """

    kind = "joint_limit"

    def __init__(
        self,
        *,
        cost: Any = 1.0,
        margin: Any = 0.1,
        gain: Any = 1.0,
        priority: Any = 0,
        name: str | None = None,
    ) -> None:
        super().__init__(as_cost(cost, None, "cost"), gain=gain, priority=priority, name=name)
        self.margin = as_scalar(margin, "margin", minimum=0.0, maximum=0.5, strict_minimum=True)

    def _band(self, kinematics: Kinematics) -> tuple[np.ndarray, np.ndarray]:
        robot = kinematics.robot
        span = robot.upper - robot.lower  # inf for an unlimited joint: its band never activates
        with np.errstate(invalid="ignore"):
            lower = np.where(np.isfinite(span), robot.lower + self.margin * span, -np.inf)
            upper = np.where(np.isfinite(span), robot.upper - self.margin * span, np.inf)
        return lower, upper

    def compute_error(self, kinematics: Kinematics) -> np.ndarray:
        """Return the distance back to the band edge for joints inside a band, else 0."""
        self.check_cost_size(kinematics.q.shape[0])
        lower, upper = self._band(kinematics)
        q = kinematics.q
        return np.where(q > upper, upper - q, np.where(q < lower, lower - q, 0.0))

    def compute_jacobian(self, kinematics: Kinematics) -> np.ndarray:
        """Return ``diag(active)`` (n, n): 1 for joints inside a band, else 0."""
        lower, upper = self._band(kinematics)
        q = kinematics.q
        return np.diag(((q > upper) | (q < lower)).astype(float))
