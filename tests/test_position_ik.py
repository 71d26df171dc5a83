"""solve_ik: the TRAC-IK protocol on panda and ur5 (checked by FK), failures, input checks."""

from __future__ import annotations

import numpy as np
import pytest
from qpik.robots import InvalidInput, PinocchioRobot, Robot, UnknownFrame
from qpik.solvers import IKSolution, UnknownSolver, pose_error, solve_ik
from qpik.solvers.position_ik import _wrap

TOLERANCE = 1e-5
TARGETS = 15
#: Generous: the tests check answers, not speed (``python -m bench ik`` times the 5 ms protocol).
BUDGET_MS = 500.0


def within_limits(robot: Robot, q: np.ndarray) -> bool:
    return bool(np.all(q >= robot.lower) and np.all(q <= robot.upper))


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_trac_ik_protocol_targets_are_reached_within_the_limits(name, panda, ur5, rng):
    robot = panda if name == "panda" else ur5
    for _ in range(TARGETS):
        target = robot.fk(robot.random(rng))
        solution = solve_ik(robot, target, tolerance=TOLERANCE, timeout_ms=BUDGET_MS, rng=rng)
        assert solution.success and solution.status == "converged"
        assert within_limits(robot, solution.q)
        # checked independently, by forward kinematics of the answer
        error = pose_error(robot.fk(solution.q), target)
        assert np.linalg.norm(error[:3]) <= TOLERANCE
        assert np.linalg.norm(error[3:]) <= TOLERANCE
        assert solution.position_error == pytest.approx(np.linalg.norm(error[:3]), abs=1e-12)
        assert solution.orientation_error == pytest.approx(np.linalg.norm(error[3:]), abs=1e-12)
        assert solution.iterations >= 1 and solution.time_ms > 0.0


def test_a_seed_at_the_answer_converges_at_once(panda, rng):
    q = panda.random(rng)
    solution = solve_ik(panda, panda.fk(q), seed=q)
    assert solution.success and solution.iterations == 1 and solution.restarts == 0
    np.testing.assert_array_equal(solution.q, q)


def test_another_frame_can_be_placed(panda, rng):
    frame = "panda_link5"
    q = panda.random(rng)
    solution = solve_ik(panda, panda.fk(q, frame), frame=frame, timeout_ms=BUDGET_MS)
    assert solution.success
    np.testing.assert_allclose(panda.fk(solution.q, frame), panda.fk(q, frame), atol=1e-5)


def test_an_unreachable_target_returns_the_best_iterate_within_the_limits(ur5):
    target = np.eye(4)
    target[:3, 3] = [3.0, 0.0, 0.5]  # 3 m away: beyond a UR5's reach
    solution = solve_ik(ur5, target, timeout_ms=20.0)
    assert isinstance(solution, IKSolution)
    assert not solution.success and solution.status == "timeout"
    assert within_limits(ur5, solution.q)
    # the best iterate: stretched toward the target, about 3 m minus the reach away
    reached = ur5.fk(solution.q)[:3, 3]
    assert solution.position_error == pytest.approx(np.linalg.norm(target[:3, 3] - reached))
    assert 2.0 < solution.position_error < 3.0
    assert solution.restarts >= 1


def test_a_seed_outside_the_limits_is_clipped(panda, rng):
    q = panda.random(rng)
    seed = panda.upper + 1.0
    solution = solve_ik(panda, panda.fk(q), seed=seed, timeout_ms=BUDGET_MS)
    assert solution.success and within_limits(panda, solution.q)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"target": np.eye(3)}, "target"),
        ({"tolerance": 0.0}, "tolerance"),
        ({"timeout_ms": -1.0}, "timeout_ms"),
        ({"max_step": 0.0}, "max_step"),
        ({"seed": [0.0, 1.0]}, "seed"),
        ({"rng": "seed"}, "rng"),
    ],
)
def test_bad_input_raises_invalid_input(panda, kwargs, field):
    arguments = {"target": np.eye(4), **kwargs}
    with pytest.raises(InvalidInput) as info:
        solve_ik(panda, **arguments)
    assert info.value.field == field


def test_unknown_frame_and_solver(panda):
    with pytest.raises(UnknownFrame) as info:
        solve_ik(panda, np.eye(4), frame="nowhere")
    assert info.value.field == "frame"
    with pytest.raises(UnknownSolver):
        solve_ik(panda, np.eye(4), solver="nope")


def test_same_seed_same_answer(ur5, rng):
    target = ur5.fk(ur5.random(rng))
    first = solve_ik(ur5, target, rng=7, timeout_ms=BUDGET_MS)
    second = solve_ik(ur5, target, rng=7, timeout_ms=BUDGET_MS)
    np.testing.assert_array_equal(first.q, second.q)
    assert first.iterations == second.iterations


class RecordingRobot(PinocchioRobot):
    """The same model, recording every configuration the solver evaluates (a test spy)."""

    def __init__(self, source: PinocchioRobot) -> None:
        super().__init__(
            source.model, name=source.name, tip_frame=source.tip_frame, base_frame=source.base_frame
        )
        self.seen: list[np.ndarray] = []

    def unchecked_jacobian_and_pose(self, q, frame_id, reference):
        self.seen.append(np.array(q))
        return super().unchecked_jacobian_and_pose(q, frame_id, reference)


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_every_iterate_lies_within_the_limits(name, panda, ur5, rng):
    recording = RecordingRobot(panda if name == "panda" else ur5)
    for _ in range(10):
        target = recording.fk(recording.random(rng))
        solution = solve_ik(recording, target, timeout_ms=BUDGET_MS, rng=rng)
        assert solution.success
    seen = np.array(recording.seen)
    assert len(seen) > 50
    assert np.all(seen >= recording.lower) and np.all(seen <= recording.upper)


def test_a_full_turn_joint_is_wrapped_rather_than_clamped(ur5):
    # The seed has the shoulder a hair below +2 pi; the target needs it 0.4 rad further on,
    # past the limit: the same pose as 0.3 rad. A clamped solver must go most of a turn back.
    recording = RecordingRobot(ur5)
    seed = np.array([2 * np.pi - 0.1, -1.2, 1.4, -1.0, 1.1, 0.3])
    beyond = seed.copy()
    beyond[0] += 0.4
    target = ur5.fk(beyond - np.array([2 * np.pi, 0, 0, 0, 0, 0]))
    solution = solve_ik(recording, target, seed=seed, rng=0)
    assert solution.success and solution.restarts == 0
    assert solution.q[0] == pytest.approx(0.3, abs=1e-4)  # one turn back, inside the range
    np.testing.assert_allclose(solution.q[1:], beyond[1:], atol=1e-4)
    shoulder = np.array(recording.seen)[:, 0]
    assert shoulder.max() <= ur5.upper[0] and shoulder.min() >= 0.0  # wrapped once, not swept


def test_a_near_full_turn_joint_at_a_limit_is_turned_over(panda):
    # Joint 7 (5.8 rad of range) starts a hair above its lower limit; the target needs it
    # near the upper one, which is 0.58 rad further down the short way round, across the
    # 0.48 rad the limits leave out. The attempt is pinned at the lower limit; turned
    # over to the other end, the joint converges there, without a random restart.
    recording = RecordingRobot(panda)
    seed = panda.middle()
    seed[6] = panda.lower[6] + 0.05
    goal = seed.copy()
    goal[6] = panda.upper[6] - 0.1
    solution = solve_ik(recording, panda.fk(goal), seed=seed, rng=0, timeout_ms=BUDGET_MS)
    assert solution.success and solution.restarts == 0
    np.testing.assert_allclose(solution.q, goal, atol=1e-2)
    wrist = np.array(recording.seen)[:, 6]
    assert panda.upper[6] in wrist  # the turn-over: the other end, exactly
    seen = np.array(recording.seen)
    assert np.all(seen >= panda.lower) and np.all(seen <= panda.upper)


def test_wrap_turns_only_the_wrapped_joints_back_inside():
    lower = np.array([-2 * np.pi, -1.0, -np.pi])
    upper = np.array([2 * np.pi, 1.0, np.pi])
    wrapped = np.array([True, False, True])
    q_next = np.array([2 * np.pi + 0.2, 1.0 + 1e-12, -np.pi - 0.5])
    clipped = np.clip(q_next, lower, upper)
    q = _wrap(q_next, clipped, lower, upper, wrapped)
    np.testing.assert_allclose(q, [0.2, 1.0, np.pi - 0.5])
    assert np.all(q >= lower) and np.all(q <= upper)
