"""``ServedRobot``: one robot a worker serves, with the workspaces its handlers use."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

from qpik.robots import Robot
from qpik.solvers import DiffIK

from .requests.collision import CollisionLimitCache
from .requests.obstacles import ObstacleCache
from .requests.step import TaskCache


@dataclass
class ServedRobot:
    """A robot and the state that belongs to serving it.

    zenoh calls query callbacks from its own threads, possibly several at
    once, while a :class:`~qpik.robots.Robot` (its Pinocchio workspace) and the
    solvers' warm workspaces are not thread-safe: every handler runs under
    ``lock`` (re-entrant: the worker may hold it around a whole request, which
    the dispatcher then takes again). Requests are independent of each other: nothing a request does
    changes the answer to the next (warm starts only change how fast it comes).

    Attributes:
        robot: The robot model and its workspace.
        lock: Held while a handler uses ``robot`` or ``solvers``.
        solvers: Differential-IK objects by QP solver name, made on first use.
        tasks: The tasks built for earlier ``step`` requests, reused when a request's
            match (see :class:`~qpik.service.requests.step.TaskCache`).
        obstacles: The obstacle sets read for earlier requests, by their JSON text
            (see :class:`~qpik.service.requests.obstacles.ObstacleCache`).
        collision_limits: The collision limits built for earlier ``step`` requests
            (see :class:`~qpik.service.requests.collision.CollisionLimitCache`).
    """

    robot: Robot
    lock: threading.RLock = field(default_factory=threading.RLock)
    solvers: dict[str, DiffIK] = field(default_factory=dict)
    tasks: TaskCache = field(default_factory=TaskCache)
    obstacles: ObstacleCache = field(default_factory=ObstacleCache)
    collision_limits: CollisionLimitCache = field(default_factory=CollisionLimitCache)

    def diff_ik(self, solver: str) -> DiffIK:
        """Return this robot's :class:`~qpik.solvers.DiffIK` for ``solver`` (made once).

        Raises:
            UnknownSolver: No such solver, or not installed.
        """
        ik = self.solvers.get(solver)
        if ik is None:
            ik = DiffIK(self.robot, solver)
            self.solvers[solver] = ik
        return ik

    @property
    def name(self) -> str:
        """The robot's name, its key chunk in ``<prefix>/<robot>/<endpoint>``."""
        return self.robot.name
