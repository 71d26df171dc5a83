"""Iterative position IK: convergence on every robot, honest failure, limits, budget, input."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from qpik.robots import InvalidInput, Robot, UnknownFrame
from qpik.solvers import IKSolution, closed_form, iterative_ik


def pose_errors(robot: Robot, q: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """Position [m] and rotation angle [rad] between FK(q) and the target, from first principles."""
    pose = robot.fk(q)
    position = float(np.linalg.norm(pose[:3, 3] - target[:3, 3]))
    cosine = (np.trace(target[:3, :3].T @ pose[:3, :3]) - 1.0) / 2.0
    return position, float(np.arccos(np.clip(cosine, -1.0, 1.0)))


def within_limits(robot: Robot, q: np.ndarray) -> bool:
    return bool(np.all(q >= robot.lower) and np.all(q <= robot.upper))


def near_seed(robot: Robot, q: np.ndarray, rng: np.random.Generator, spread: float = 0.1):
    return np.clip(q + spread * rng.standard_normal(robot.dof), robot.lower, robot.upper)


class RecordingRobot:
    """Delegates to a robot and records every configuration the solver evaluates."""

    def __init__(self, robot: Robot) -> None:
        self._robot = robot
        self.evaluated: list[np.ndarray] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self._robot, name)

    def unchecked_jacobian_and_pose(self, q, frame_id, reference):
        self.evaluated.append(np.array(q, copy=True))
        return self._robot.unchecked_jacobian_and_pose(q, frame_id, reference)


def methods_for(robot: Robot) -> list[str]:
    return ["dls", "pinv"] + (["newton"] if robot.dof == 6 else [])


def regular_configuration(robot: Robot, rng: np.random.Generator, sigma_min: float) -> np.ndarray:
    """A random configuration whose Jacobian's smallest singular value is at least ``sigma_min``.

    Near a singularity the Newton-type iterations slow down to a crawl (and the
    stall test ends the attempt); those poses are the restarts' business, not
    what "converges from a nearby seed" is about.
    """
    while True:
        q = robot.random(rng)
        if np.linalg.svd(robot.jacobian(q), compute_uv=False)[-1] >= sigma_min:
            return q


def test_converges_from_a_nearby_seed_on_every_robot(robot: Robot, rng) -> None:
    for method in methods_for(robot):
        for _ in range(3):
            q_true = regular_configuration(robot, rng, 0.02)
            target = robot.fk(q_true)
            result = iterative_ik(robot, target, seed=near_seed(robot, q_true, rng), method=method)
            assert result.success, (method, result)
            assert result.status == "converged"
            position, angle = pose_errors(robot, result.q, target)
            assert position <= 1e-5 and angle <= 1e-5
            assert result.position_error == pytest.approx(position, abs=1e-9)
            assert result.orientation_error == pytest.approx(angle, abs=1e-7)
            assert within_limits(robot, result.q)
            assert 1 <= result.iterations <= 100 and result.restarts == 0


def test_gradient_descent_converges_from_a_nearby_seed(robot: Robot, rng) -> None:
    # J^T descent converges linearly at a rate set by cond(J)^2: pick a well-conditioned
    # pose (near a singularity it crawls, which the docs state).
    q_true = regular_configuration(robot, rng, 0.05)
    target = robot.fk(q_true)
    seed = near_seed(robot, q_true, rng, spread=0.05)
    result = iterative_ik(
        robot, target, seed=seed, method="gradient", tolerance=(1e-4, 1e-3), max_iterations=3000
    )
    assert result.success, result
    position, angle = pose_errors(robot, result.q, target)
    assert position <= 1e-4 and angle <= 1e-3
    # A fixed step converges too when below 2 / sigma_max^2 (stability of the iteration).
    sigma_max = np.linalg.svd(robot.jacobian(q_true), compute_uv=False)[0]
    fixed = iterative_ik(
        robot,
        target,
        seed=seed,
        method="gradient",
        step_size=1.0 / sigma_max**2,
        tolerance=(1e-3, 1e-2),
        max_iterations=3000,
    )
    assert fixed.success, fixed


def test_unreachable_target_is_reported_as_a_failure(robot: Robot) -> None:
    target = np.eye(4)
    target[:3, 3] = [10.0, 0.0, 0.0]  # far beyond every bundled arm's reach
    result = iterative_ik(robot, target, restarts=2, max_iterations=50)
    assert not result.success
    assert result.status in ("stalled", "max_iterations")
    assert result.restarts == 2
    position, _ = pose_errors(robot, result.q, target)
    assert result.position_error == pytest.approx(position, abs=1e-9)
    assert result.position_error > 8.0
    assert within_limits(robot, result.q)


def test_every_iterate_respects_the_joint_limits(panda: Robot, rng) -> None:
    recording = RecordingRobot(panda)
    for _ in range(5):
        target = panda.fk(panda.random(rng))
        target[:3, 3] *= 1.6  # mostly out of reach: the iteration leans on the limits
        iterative_ik(recording, target, method="pinv", max_step=None, restarts=1)  # type: ignore[arg-type]
    lower, upper = panda.lower, panda.upper
    assert len(recording.evaluated) > 50
    for q in recording.evaluated:
        assert np.all(q >= lower) and np.all(q <= upper)
    at_limit = [q for q in recording.evaluated if np.any((q == lower) | (q == upper))]
    assert at_limit  # the limits were really met, and held


def test_joint_clamping_converges_where_clipping_alone_stalls(panda: Robot, rng) -> None:
    # Targets whose solution sits at a joint limit: clamping re-solves with the free
    # joints, clipping alone keeps throwing the step away.
    outcomes = {True: 0, False: 0}
    for _ in range(10):
        q_true = panda.random(rng)
        q_true[3] = panda.upper[3]  # the elbow at its limit
        target = panda.fk(q_true)
        seed = near_seed(panda, q_true, rng, spread=0.2)
        for clamping in (True, False):
            result = iterative_ik(panda, target, seed=seed, joint_clamping=clamping)
            outcomes[clamping] += result.success
            assert within_limits(panda, result.q)
    assert outcomes[True] >= outcomes[False]
    assert outcomes[True] >= 8


def test_position_only_and_orientation_only(robot: Robot, rng) -> None:
    q_true = robot.random(rng)
    target = robot.fk(q_true)
    rotated = target.copy()
    rotated[:3, :3] = target[:3, :3] @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0, 0, 1]])
    seed = near_seed(robot, q_true, rng)
    position_only = iterative_ik(robot, rotated, seed=seed, orientation_weight=0.0)
    assert position_only.success and position_only.position_error <= 1e-5
    position, _ = pose_errors(robot, position_only.q, rotated)
    assert position <= 1e-5
    orientation_only = iterative_ik(robot, target, seed=seed, position_weight=0.0)
    assert orientation_only.success and orientation_only.orientation_error <= 1e-5


def test_five_joints_cannot_reach_an_arbitrary_pose_and_say_so(rng) -> None:
    from qpik.robots import load

    so101 = load("so101")
    target = so101.fk(so101.random(rng))
    axis = np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0)
    angle = 0.8
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    target[:3, :3] = target[:3, :3] @ (np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K)
    result = iterative_ik(so101, target, restarts=3)
    assert not result.success
    assert result.orientation_error > 1e-3


def test_restarts_are_reproducible_and_rng_is_explicit(ur5: Robot, rng) -> None:
    target = ur5.fk(ur5.random(rng))
    seed = ur5.middle()
    runs = [iterative_ik(ur5, target, seed=seed, restarts=5, max_iterations=3, rng=7) for _ in "ab"]
    np.testing.assert_array_equal(runs[0].q, runs[1].q)
    assert runs[0].iterations == runs[1].iterations and runs[0].restarts == runs[1].restarts
    generator = np.random.default_rng(7)
    from_generator = iterative_ik(
        ur5, target, seed=seed, restarts=5, max_iterations=3, rng=generator
    )
    np.testing.assert_array_equal(from_generator.q, runs[0].q)


def test_iteration_cap_and_time_budget(ur5: Robot, rng) -> None:
    target = ur5.fk(ur5.random(rng))
    capped = iterative_ik(ur5, target, method="gradient", step_size=1e-3, max_iterations=3)
    assert not capped.success and capped.status == "max_iterations" and capped.iterations == 3
    far = np.eye(4)
    far[:3, 3] = [5.0, 0.0, 0.0]
    budget = iterative_ik(ur5, far, timeout_ms=20.0, restarts=None)  # a restart fits when loaded
    assert not budget.success and budget.status == "timeout"
    assert budget.restarts >= 1 and budget.iterations > 0
    assert isinstance(budget, IKSolution) and budget.time_ms >= 20.0


def test_adaptive_damping_is_accepted_and_converges(panda: Robot, rng) -> None:
    q_true = panda.random(rng)
    result = iterative_ik(
        panda,
        panda.fk(q_true),
        seed=near_seed(panda, q_true, rng),
        method="dls",
        adaptive=closed_form.AdaptiveDamping(0.05, 0.05),
    )
    assert result.success


def test_a_seed_at_the_solution_needs_no_iteration(robot: Robot, rng) -> None:
    q_true = robot.random(rng)
    result = iterative_ik(robot, robot.fk(q_true), seed=q_true)
    assert result.success and result.iterations == 0
    np.testing.assert_array_equal(result.q, q_true)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"target": np.eye(3)}, "target"),
        ({"target": 2 * np.eye(4)}, "target"),
        ({"method": "levenberg"}, "method"),
        ({"method": "newton"}, "method"),  # panda: 6 task rows, 7 joints
        ({"seed": np.zeros(3)}, "seed"),
        ({"seed": np.full(7, 10.0)}, "seed"),
        ({"position_weight": -1.0}, "position_weight"),
        ({"position_weight": 0.0, "orientation_weight": 0.0}, "orientation_weight"),
        ({"tolerance": 1e-5}, "tolerance"),
        ({"tolerance": (1e-5, 0.0)}, "tolerance"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"max_iterations": 2.5}, "max_iterations"),
        ({"timeout_ms": -1.0}, "timeout_ms"),
        ({"max_step": 0.0}, "max_step"),
        ({"damping": float("nan")}, "damping"),
        ({"step_size": 0.0, "method": "gradient"}, "step_size"),
        ({"restarts": None}, "restarts"),
        ({"restarts": -1}, "restarts"),
        ({"rng": "seed"}, "rng"),
        ({"adaptive": 0.1}, "adaptive"),
    ],
)
def test_bad_input_names_the_field(panda: Robot, kwargs: dict, field: str) -> None:
    arguments = {"target": panda.fk(panda.middle())} | kwargs
    with pytest.raises(InvalidInput) as info:
        iterative_ik(panda, arguments.pop("target"), **arguments)
    assert info.value.field == field
    assert str(info.value).startswith(f"{field}: expected")


def test_unknown_frame(panda: Robot) -> None:
    with pytest.raises(UnknownFrame) as info:
        iterative_ik(panda, np.eye(4), frame="no_such_frame")
    assert info.value.field == "frame"
