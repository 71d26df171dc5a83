"""``IKSolution``: what :func:`solve_ik` and :func:`iterative_ik` return."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

#: Why a solve stopped: ``"converged"``, ``"timeout"`` (the budget spent without
#: converging), ``"collision"`` (for :func:`~qpik.solvers.solve_ik` with obstacles
#: or self-collision: the budget spent with only solutions that collide), or, for
#: :func:`~qpik.solvers.iterative_ik`, why its last attempt ended:
#: ``"max_iterations"`` or ``"stalled"``.
Status = Literal["converged", "collision", "max_iterations", "stalled", "timeout"]


@dataclass(frozen=True)
class IKSolution:
    """The answer of :func:`~qpik.solvers.solve_ik` and :func:`~qpik.solvers.iterative_ik`.

    Attributes:
        success: Whether the position error, and for a pose target the orientation
            error, are within their tolerances (the position's alone for a
            position target or a zero orientation weight), and, when collisions
            were asked about, every pair is at least the minimum distance apart.
        q: The configuration found, or the best iterate when unsuccessful (within
            the position limits) [rad or m].
        iterations: Iterations over all attempts (for ``solve_ik``, kinematics
            evaluations: one per QP step, plus one per start).
        restarts: Random restarts used.
        position_error: ``||p_t - p(q)||`` [m].
        orientation_error: ``||log3(R_t R(q)^T)||`` [rad]; for a position target
            ``R_t = I``, reported for information only.
        time_ms: Wall time [ms].
        status: Why it stopped (:data:`Status`).
        min_distance: When collisions were asked about, the smallest signed
            distance between the bodies at ``q`` [m], ``inf`` when no pair is within
            0.1 m (the collision limit's detection distance); None otherwise.
    """

    success: bool
    q: np.ndarray
    iterations: int
    restarts: int
    position_error: float
    orientation_error: float
    time_ms: float
    status: Status
    min_distance: float | None = None
