"""Singular and near-singular configurations of a robot, for the numerical-safety tests."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from qpik.robots import Robot
from scipy.optimize import minimize


def singular_configuration(robot: Robot) -> np.ndarray:
    """A configuration within the limits where the Jacobian loses rank (sigma_min < 1e-9)."""
    rank = min(6, robot.dof)

    def sigma_min(q: np.ndarray) -> float:
        values = np.linalg.svd(
            robot.jacobian(np.clip(q, robot.lower, robot.upper)), compute_uv=False
        )
        return float(values[rank - 1])

    best = None
    for seed in (robot.neutral(), robot.middle()):
        found = minimize(
            sigma_min,
            seed,
            method="Nelder-Mead",
            options={"xatol": 1e-10, "fatol": 1e-14, "maxiter": 4000},
        )
        q = np.clip(found.x, robot.lower, robot.upper)
        if best is None or sigma_min(q) < sigma_min(best):
            best = q
    assert best is not None and sigma_min(best) < 1e-9, f"{robot.name}: {sigma_min(best)}"
    return best


def near_singular_targets(
    robot: Robot, q_singular: np.ndarray, distances: tuple[float, ...]
) -> Iterator[tuple[float, np.ndarray, np.ndarray]]:
    """Yield ``(distance, q, target)``: ``q`` that far from ``q_singular`` (seeded, clipped
    to the limits), the target 0.3 m away along the lost direction, then a random one.
    """
    rng = np.random.default_rng(11)
    lost = np.linalg.svd(robot.jacobian(q_singular))[0][:, min(6, robot.dof) - 1]
    for distance in distances:
        q = np.clip(
            q_singular + distance * rng.standard_normal(robot.dof), robot.lower, robot.upper
        )
        pose = robot.fk(q)
        for direction in (lost, rng.standard_normal(6)):
            target = pose.copy()
            target[:3, 3] += 0.3 * direction[:3] / max(np.linalg.norm(direction[:3]), 1e-12)
            yield distance, q, target
