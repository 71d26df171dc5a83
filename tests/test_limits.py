"""Limits: their bounds, their rows, the QP never breaking them, and recovery from outside."""

from __future__ import annotations

import numpy as np
import pytest
from qpik.robots import InvalidInput, Robot
from qpik.solvers import (
    AccelerationLimit,
    ConfigurationLimit,
    DiffIK,
    FrameTask,
    PostureTask,
    VelocityLimit,
)
from qpik.solvers.comparison import limit_violations

DT = 0.01


def far_target(robot: Robot, rng: np.random.Generator) -> np.ndarray:
    """A target well away from the start: the pseudo-inverse answer breaks limits there."""
    return robot.fk(robot.random(rng))


# -- bounds ----------------------------------------------------------------------------------


def test_configuration_limit_bounds_are_gain_times_the_distance_to_each_limit(panda, rng):
    q = panda.random(rng)
    limit = ConfigurationLimit(panda, gain=0.5)
    lower, upper = limit.compute_bounds(q, DT, None)
    np.testing.assert_allclose(lower, 0.5 * (panda.lower - q))
    np.testing.assert_allclose(upper, 0.5 * (panda.upper - q))
    margin = ConfigurationLimit(panda, gain=1.0, margin=0.1)
    lower, upper = margin.compute_bounds(q, DT, None)
    np.testing.assert_allclose(lower, panda.lower + 0.1 - q)
    np.testing.assert_allclose(upper, panda.upper - 0.1 - q)


def test_velocity_limit_bounds_scale_with_dt_and_are_not_writable(panda):
    limit = VelocityLimit(panda)
    lower, upper = limit.compute_bounds(panda.middle(), DT, None)
    np.testing.assert_allclose(upper, panda.velocity_limit * DT)
    np.testing.assert_allclose(lower, -panda.velocity_limit * DT)
    with pytest.raises(ValueError):
        upper[0] = 1.0
    lower, upper = limit.compute_bounds(panda.middle(), 2 * DT, None)
    np.testing.assert_allclose(upper, 2 * DT * panda.velocity_limit)
    np.testing.assert_allclose(VelocityLimit(panda, 0.5).compute_bounds(None, 1.0, None)[1], 0.5)


def test_acceleration_limit_bounds_are_centred_on_the_previous_velocity(panda, rng):
    limit = AccelerationLimit(panda, 10.0)
    v_prev = rng.uniform(-1, 1, 7)
    lower, upper = limit.compute_bounds(panda.middle(), DT, v_prev)
    np.testing.assert_allclose(lower / DT, v_prev - 10.0 * DT)
    np.testing.assert_allclose(upper / DT, v_prev + 10.0 * DT)
    lower, upper = limit.compute_bounds(panda.middle(), DT, None)
    np.testing.assert_allclose(upper, 10.0 * DT * DT)


def test_rows_describe_the_same_box_as_the_bounds(panda, rng):
    limits = [
        ConfigurationLimit(panda),
        VelocityLimit(panda, [1.0, np.inf, 1.0, 1.0, np.inf, 1.0, 1.0]),
        AccelerationLimit(panda, 5.0),
    ]
    for limit in limits:
        q = panda.random(rng)
        lower, upper = limit.compute_bounds(q, DT, None)
        G, h = limit.compute_qp_inequalities(q, DT)
        assert G.shape[0] == np.isfinite(lower).sum() + np.isfinite(upper).sum()
        for _ in range(50):
            dq = rng.uniform(-0.05, 0.05, 7)
            inside = bool(np.all(lower <= dq) and np.all(dq <= upper))
            assert inside == bool(np.all(G @ dq <= h))


@pytest.mark.parametrize(
    ("build", "field"),
    [
        (lambda r: ConfigurationLimit(r, gain=0.0), "gain"),
        (lambda r: ConfigurationLimit(r, gain=1.5), "gain"),
        (lambda r: ConfigurationLimit(r, margin=-0.1), "margin"),
        (lambda r: ConfigurationLimit(r, margin=10.0), "margin"),
        (lambda r: VelocityLimit(r, -1.0), "velocity_limit"),
        (lambda r: VelocityLimit(r, [1.0, 2.0]), "velocity_limit"),
        (lambda r: VelocityLimit(r, np.nan), "velocity_limit"),
        (lambda r: AccelerationLimit(r, 0.0), "acceleration_limit"),
        (lambda r: AccelerationLimit(r, "fast"), "acceleration_limit"),
    ],
)
def test_limit_constructors_check_their_input(panda, build, field):
    with pytest.raises(InvalidInput) as info:
        build(panda)
    assert info.value.field == field


def test_diff_ik_checks_limits_and_step_inputs(panda, ur5):
    with pytest.raises(InvalidInput, match="limits"):
        DiffIK(panda, limits=VelocityLimit(panda))
    with pytest.raises(InvalidInput, match=r"limits\[0\]"):
        DiffIK(panda, limits=[VelocityLimit(ur5)])
    ik = DiffIK(panda)
    task = PostureTask(panda.middle())
    with pytest.raises(InvalidInput, match=r"^dt: expected a finite float > 0"):
        ik.step(panda.middle(), [task], 0.0)
    with pytest.raises(InvalidInput, match=r"^q: expected 7 finite floats"):
        ik.step(np.zeros(6), [task], DT)
    with pytest.raises(InvalidInput, match="velocity_previous"):
        ik.step(panda.middle(), [task], DT, velocity_previous=[1.0])
    with pytest.raises(InvalidInput, match=r"^tasks: expected a non-empty list"):
        ik.step(panda.middle(), [], DT)
    with pytest.raises(InvalidInput, match=r"^tasks\[1\]: expected a Task"):
        ik.step(panda.middle(), [task, "frame"], DT)
    with pytest.raises(InvalidInput, match="mode"):
        ik.step(panda.middle(), [task], DT, mode="lexicographic")


# -- the QP keeps every limit; the pseudo-inverse does not ------------------------------------


def test_qp_never_breaks_a_limit_while_the_pseudo_inverse_does(robot, rng):
    ik = DiffIK(robot)
    pinv_broke = 0
    for _ in range(5):
        q = robot.random(rng)
        tasks = [
            FrameTask(robot.tip_frame, far_target(robot, rng)),
            PostureTask(robot.middle(), cost=1e-2),
        ]
        result = ik.step(q, tasks, DT)
        assert result.status == "ok"
        tolerance = 1e-7
        assert np.all(result.q_next >= robot.lower - tolerance)
        assert np.all(result.q_next <= robot.upper + tolerance)
        assert np.all(np.abs(result.velocity) <= robot.velocity_limit * (1 + 1e-6) + tolerance)
        comparison = result.comparison
        assert comparison is not None
        assert comparison.qp_limit_violations == ()
        assert comparison.pinv.limit_violations == limit_violations(
            robot, comparison.pinv.q_next, comparison.pinv.velocity
        )
        pinv_broke += bool(comparison.pinv.limit_violations)
    assert pinv_broke > 0  # far targets: the pseudo-inverse exceeds the velocity limits


def test_limit_violations_name_the_joint_the_limit_and_the_amount(panda):
    q_next = panda.middle()
    q_next[2] = panda.upper[2] + 0.3
    velocity = np.zeros(7)
    velocity[5] = -panda.velocity_limit[5] - 1.0
    (position, speed) = limit_violations(panda, q_next, velocity)
    assert (position.joint, position.limit, position.side) == ("panda_joint3", "position", "upper")
    assert position.amount == pytest.approx(0.3)
    assert (speed.joint, speed.limit, speed.side) == ("panda_joint6", "velocity", "lower")
    assert speed.amount == pytest.approx(1.0)
    assert speed.bound == pytest.approx(-panda.velocity_limit[5])


def test_active_limits_are_named_after_the_limit_that_set_them(panda, rng):
    ik = DiffIK(panda, limits=[ConfigurationLimit(panda, gain=1.0), VelocityLimit(panda, 0.5)])
    q = panda.middle()
    q[3] = panda.upper[3] - 1e-3  # joint 4 nearly at its upper limit
    target = panda.fk(panda.random(rng))
    result = ik.step(q, [FrameTask(panda.tip_frame, target)], 1.0)
    assert result.active_limits
    for active in result.active_limits:
        index = panda.joint_names.index(active.joint)
        assert result.dq[index] == pytest.approx(active.bound, abs=1e-8)
        position = (panda.upper if active.side == "upper" else panda.lower)[index] - q[index]
        speed = 0.5 if active.side == "upper" else -0.5
        if active.limit == "configuration":
            assert active.bound == pytest.approx(position) and abs(position) <= 0.5
        else:
            assert active.limit == "velocity"
            assert active.bound == pytest.approx(speed) and abs(position) >= 0.5
    assert any(
        a.limit == "configuration" and a.joint == "panda_joint4" for a in result.active_limits
    )
    assert result.comparison is not None
    assert result.comparison.active_constraints == result.active_limits


def test_acceleration_limit_is_respected_from_the_previous_velocity(panda, rng):
    accel = 5.0
    ik = DiffIK(
        panda,
        limits=[ConfigurationLimit(panda), VelocityLimit(panda), AccelerationLimit(panda, accel)],
    )
    q = panda.middle()
    task = FrameTask(panda.tip_frame, far_target(panda, rng))
    velocity = np.zeros(7)
    for _ in range(5):
        result = ik.step(q, [task], DT, velocity_previous=velocity)
        assert np.all(np.abs(result.velocity - velocity) <= accel * DT * (1 + 1e-6))
        velocity, q = result.velocity, result.q_next
    assert np.max(np.abs(velocity)) == pytest.approx(5 * accel * DT, rel=1e-6)


# -- outside the limits: recover, say so, never crash (pink issue 206) -------------------------


def test_a_start_outside_the_limits_recovers_and_says_so(panda, rng):
    ik = DiffIK(panda)
    q = panda.middle()
    q[1] = panda.upper[1] + 0.01  # slightly outside: the QP brings it back at gain 0.95
    task = FrameTask(panda.tip_frame, panda.fk(panda.middle()))
    result = ik.step(q, [task], DT)
    assert result.status == "recovered"
    assert result.outside_limits == ("panda_joint2",)
    assert result.relaxed_limits == ()
    assert result.dq[1] <= 0.95 * (panda.upper[1] - q[1]) + 1e-9
    assert result.q_next[1] < q[1]


def test_contradicting_limits_relax_the_softer_one_just_enough(panda):
    ik = DiffIK(panda)
    q = panda.middle()
    q[0] = panda.upper[0] + 1.0  # far outside: returning at gain 0.95 would need 0.95 rad
    task = PostureTask(panda.middle(), cost=1e-2)
    result = ik.step(q, [task], DT)
    assert result.status == "recovered"
    assert result.outside_limits == ("panda_joint1",)
    (relaxed,) = result.relaxed_limits
    speed = panda.velocity_limit[0] * DT
    assert (relaxed.joint, relaxed.limit, relaxed.side) == (
        "panda_joint1",
        "configuration",
        "upper",
    )
    assert relaxed.requested == pytest.approx(0.95 * (panda.upper[0] - q[0]))
    assert relaxed.applied == pytest.approx(-speed)
    assert relaxed.amount == pytest.approx(abs(relaxed.requested + speed))
    # Moves back inside as fast as the velocity limit allows.
    assert result.dq[0] == pytest.approx(-speed, abs=1e-9)
    # Pinned to one value: the velocity limit sets the lower bound, the relaxed one the upper.
    pinned = {(a.side, a.limit) for a in result.active_limits if a.joint == "panda_joint1"}
    assert pinned == {("lower", "velocity"), ("upper", "configuration")}


def test_velocity_beyond_the_limit_relaxes_the_acceleration_limit(panda):
    ik = DiffIK(panda, limits=[VelocityLimit(panda), AccelerationLimit(panda, 1.0)])
    previous = np.zeros(7)
    previous[2] = 3 * panda.velocity_limit[2]
    result = ik.step(panda.middle(), [PostureTask(panda.middle())], DT, velocity_previous=previous)
    (relaxed,) = result.relaxed_limits
    assert (relaxed.joint, relaxed.limit, relaxed.side) == ("panda_joint3", "acceleration", "lower")
    assert result.velocity[2] == pytest.approx(panda.velocity_limit[2])
