"""The compiled kernel (qpik.solvers.kernel) held equal to the Python reference.

Every piece against its independent counterpart on seeded random input: the
box QP against DAQP, the kinematics against PinocchioRobot, a step and all its
reports against the Python step, solve_ik's search against the Python search.
The rest of the suite runs on the compiled kernel by default, and the step and
IK test files run again with QPIK_KERNEL=python (the Makefile's test target).
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from collections.abc import Iterator
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from collision_scene import SCENE, STARTS, pose
from qpik.robots import Box, Capsule, Cylinder, PinocchioRobot, Sphere, load
from qpik.robots.errors import InvalidInput, UnknownFrame
from qpik.robots.obstacles import obstacle_label
from qpik.robots.spatial import inverse_transform
from qpik.solvers import (
    AccelerationLimit,
    BrakingLimit,
    CollisionLimit,
    ConfigurationLimit,
    DiffIK,
    ErrorAdaptiveDamping,
    FrameTask,
    FrameVelocityLimit,
    JointLimitTask,
    PostureTask,
    SingularValueDamping,
    VelocityLimit,
    kernel,
    solve_ik,
)
from qpik.solvers.backends import make_backend
from qpik.solvers.problem import Problem

compiled = kernel.compiled
needs_kernel = pytest.mark.skipif(compiled is None, reason=kernel.status())

#: What may differ between two kernels that compute the same step: wall times and
#: the QP solvers' own iteration counts (DAQP's and the kernel's active set).
_UNCOMPARED = {"iterations", "solve_time_us", "time_us", "time_ms", "solver_status", "status"}


def _leaves(value: Any, path: str = "") -> Iterator[tuple[str, Any]]:
    """Every number, string and array inside a result, with where it sits."""
    if isinstance(value, np.ndarray):
        yield path, value
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        for field in dataclasses.fields(value):
            if field.name.startswith("_") or field.name in _UNCOMPARED:
                continue
            yield from _leaves(getattr(value, field.name), f"{path}.{field.name}")
    elif isinstance(value, tuple) and hasattr(value, "_fields"):
        for name in value._fields:
            if name not in _UNCOMPARED:
                yield from _leaves(getattr(value, name), f"{path}.{name}")
    elif isinstance(value, (tuple, list)):
        for index, item in enumerate(value):
            yield from _leaves(item, f"{path}[{index}]")
    elif isinstance(value, dict):
        for key, item in value.items():
            yield from _leaves(item, f"{path}[{key!r}]")
    else:
        yield path, value


def _reports(result: Any) -> dict[str, Any]:
    """A step's velocities and every report it computes on first reading."""
    read = {
        "dq": result.dq,
        "velocity": result.velocity,
        "q_next": result.q_next,
        "status": result.status,
        "tasks": result.tasks,
        "active_limits": result.active_limits,
        "levels": result.levels,
        "singularity": result.singularity,
        "primary_singular_values": result.primary_singular_values,
    }
    comparison = result.comparison
    if comparison is not None:
        pinv = comparison.pinv
        read["comparison"] = (
            pinv.dq,
            pinv.task_errors,
            pinv.limit_violations,
            pinv.residuals,
            comparison.qp_task_errors,
            comparison.qp_limit_violations,
            comparison.active_constraints,
        )
    return read


def assert_same_results(a: Any, b: Any, tolerance: float = 1e-9, dt: float = 1.0) -> None:
    """Every number of two steps' results and reports equal to ``tolerance``.

    The pseudo-inverse comparison's own numbers to 1e-7: its answer is the least-squares
    one at the step's damping (1e-6 here), whose conditioning magnifies the rounding of
    the Jacobians (1e-16) to about 1e-9 relative near a singularity (seen: xArm7, a
    joint limit violated by 384 rad, 1.3e-9 apart). The velocity to ``tolerance / dt``
    (a strict cascade's ``dt``): it is ``dq / dt``, and below the top level a bound is a
    row, which DAQP holds to its primal tolerance (seen: 1e-10 inside, the kernel's
    answer on it), magnified by ``1 / dt``.
    """
    left, right = dict(_leaves(_reports(a))), dict(_leaves(_reports(b)))
    assert left.keys() == right.keys()
    for path, x in left.items():
        y = right[path]
        within = max(tolerance, 1e-7) if path.startswith("['comparison']") else tolerance
        if path == "['velocity']":
            within = tolerance / dt
        if isinstance(x, (np.ndarray, float)) and not isinstance(x, bool):
            x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
            assert x.shape == y.shape, path
            finite = np.isfinite(x)
            assert np.array_equal(finite, np.isfinite(y)), path
            assert np.allclose(x[finite], y[finite], rtol=within, atol=within), (path, x, y)
            assert np.array_equal(x[~finite], y[~finite]), path
        else:
            assert x == y, (path, x, y)


#: How close a strict cascade's answers are held (test_strict_cascade_equals_the_python_step
#: says why it is not 1e-9): 27 times the worst seen.
STRICT_TOLERANCE = 1e-5


# -- the pieces --------------------------------------------------------------------------------


@needs_kernel
def test_box_qp_matches_daqp_on_random_problems() -> None:
    """Random strictly convex box QPs, warm-started in sequence: the minimiser of both."""
    rng = np.random.default_rng(7)
    daqp = make_backend("daqp")
    for n in (1, 3, 6, 7, 12):
        qp = compiled.BoxQP(n)
        for _ in range(300):
            A = rng.normal(size=(rng.integers(1, n + 2), n))
            H = A.T @ A + rng.choice([1e-9, 1e-6, 1e-2]) * np.eye(n)
            c = rng.normal(size=n) * rng.choice([1e-3, 1.0, 1e3])
            lower = -rng.uniform(0.0, 1.0, n)
            upper = rng.uniform(0.0, 1.0, n)
            lower[rng.random(n) < 0.15] = -np.inf
            upper[rng.random(n) < 0.15] = np.inf
            pinned = rng.random(n) < 0.1
            lower[pinned] = upper[pinned] = np.where(np.isfinite(upper[pinned]), upper[pinned], 0.0)
            x, iterations = qp.solve(H, c, lower, upper)
            expected, status, _ = daqp.solve_box(H, c, lower, upper)
            assert iterations > 0 and status == "solved"
            assert np.all(x >= lower) and np.all(x <= upper)
            # Both exact: they differ by rounding, which the conditioning of H magnifies.
            eigenvalues = np.linalg.eigvalsh(H)
            scale = (1.0 + np.abs(expected).max()) * eigenvalues[-1] / eigenvalues[0]  # cond(H)
            assert np.allclose(x, expected, rtol=0.0, atol=1e-10 + 1e-13 * scale), (n, x - expected)
            condition = eigenvalues[-1] / eigenvalues[0]
            objective = 0.5 * x @ H @ x + c @ x
            reference = 0.5 * expected @ H @ expected + c @ expected
            # DAQP may stand 1e-9 outside a bound (its primal tolerance), a hair lower.
            assert objective <= reference + (1e-9 + 1e-15 * condition) * (1.0 + abs(reference))


@needs_kernel
def test_row_qp_matches_daqp_on_strict_levels() -> None:
    """A strict cascade's lower-level QPs: rows ``[Z; -Z]`` of a random orthonormal basis."""
    rng = np.random.default_rng(3)
    daqp = make_backend("daqp")
    qp = compiled.RowQP()
    for trial in range(1500):
        n = int(rng.integers(2, 9))
        r = int(rng.integers(1, n + 1))
        Z = np.linalg.qr(rng.normal(size=(n, n)))[0][:, :r]
        P = rng.normal(size=(int(rng.integers(1, 8)), r)) * rng.choice([1e-3, 1.0])
        H = P.T @ P + rng.choice([1e-6, 1e-4, 1e-2]) * np.eye(r)
        c = rng.normal(size=r) * rng.choice([1e-3, 1e-1, 1.0])
        span = rng.uniform(0.001, 0.1, n)
        dq = rng.uniform(-1.0, 1.0, n) * span
        if trial % 4 == 0:
            dq[0] = span[0]  # a bound active at the higher levels' answer
        G = np.vstack([Z, -Z])
        h = np.maximum(np.concatenate([span - dq, dq + span]), 0.0)
        x, iterations = qp.solve(H, c, G, h)
        expected = daqp.solve(Problem(H, c, G, h))
        assert iterations > 0 and expected.x is not None
        assert np.all(G @ x <= h + 1e-15)  # on its rows to rounding
        # DAQP stands within its primal tolerance (1e-9) of a row (seen: 4e-10 outside,
        # 7e-10 apart); ten times that, and the rounding H's conditioning magnifies.
        eigenvalues = np.linalg.eigvalsh(H)
        condition = eigenvalues[-1] / eigenvalues[0]
        assert np.allclose(x, expected.x, rtol=0.0, atol=1e-8 + 1e-13 * condition), trial
        objective = 0.5 * x @ H @ x + c @ x
        reference = 0.5 * expected.x @ H @ expected.x + c @ expected.x
        assert objective <= reference + 1e-9 * (1.0 + abs(reference))


@needs_kernel
def test_row_qp_with_bounds_matches_daqp_from_any_start() -> None:
    """Bounds and rows, a step's QP: rows that 0 clipped into the bounds meets, and rows it
    breaks (a pair below the minimum distance), which the elastic form solves exactly."""
    rng = np.random.default_rng(4)
    daqp = make_backend("daqp")
    qp = compiled.RowQP()
    broken = infeasible = 0
    for trial in range(1500):
        n = int(rng.integers(2, 9))
        P = rng.normal(size=(n + 2, n)) * rng.choice([1e-2, 1.0])
        H = P.T @ P + rng.choice([1e-6, 1e-3]) * np.eye(n)
        c = rng.normal(size=n) * rng.choice([1e-2, 1.0])
        lower = -rng.uniform(0.0, 0.2, n)
        upper = rng.uniform(0.0, 0.2, n)
        if trial % 5 == 0:  # a joint held (equal bounds): two rows on one face
            lower[0] = upper[0] = rng.uniform(-0.05, 0.05)
        m = int(rng.integers(1, 6))
        G = rng.normal(size=(m, n)) * rng.choice([0.1, 1.0], size=(m, 1))
        h = rng.uniform(-0.02, 0.05, m) if trial % 2 else rng.uniform(0.0, 0.05, m)
        start = np.clip(np.zeros(n), lower, upper)
        broken += bool((G @ start > h).any())
        x, iterations = qp.solve_bounded(H, c, lower, upper, G, h)
        expected = daqp.solve(Problem(H, c, G, h, lower, upper))
        if expected.x is None:  # DAQP found no point: neither does the kernel
            infeasible += 1
            assert iterations == -4, trial
            continue
        assert iterations > 0, trial
        assert np.all(x >= lower) and np.all(x <= upper)
        assert np.all(G @ x <= h + 1e-12), trial
        eigenvalues = np.linalg.eigvalsh(H)
        condition = eigenvalues[-1] / eigenvalues[0]
        assert np.allclose(x, expected.x, rtol=0.0, atol=1e-8 + 1e-13 * condition), trial
        # The same problem again: the last working rows hold its minimiser, checked in one
        # solve on their faces (every problem before started from another's rows).
        again, iterations = qp.solve_bounded(H, c, lower, upper, G, h)
        assert iterations == 1
        np.testing.assert_allclose(again, x, rtol=0.0, atol=1e-13)
    assert broken > 300 and infeasible < broken / 4


@needs_kernel
def test_box_qp_refuses_an_indefinite_hessian() -> None:
    qp = compiled.BoxQP(2)
    _, iterations = qp.solve(np.diag([1.0, -1.0]), np.ones(2), -np.ones(2), np.ones(2))
    assert iterations == -1


@needs_kernel
def test_arm_kinematics_equal_the_robots(pin_robot: PinocchioRobot) -> None:
    """Pose and world-aligned Jacobian, in base axes, of every frame (kinova: a moved base)."""
    arm = compiled.Arm(
        pin_robot.model.saveToString(), inverse_transform(pin_robot.transform_world_base)
    )
    rng = np.random.default_rng(3)
    frames = sorted(set(range(pin_robot.model.nframes)) - {0})
    for _ in range(10):
        q = pin_robot.random(rng)
        for frame_id in frames[:: max(1, len(frames) // 8)]:
            pose, J = arm.pose_and_jacobian(q, frame_id)
            expected_pose, expected_J = pin_robot.unchecked_jacobian_and_pose(
                q, frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
            )
            np.testing.assert_allclose(pose, expected_pose, rtol=0, atol=1e-14)
            np.testing.assert_allclose(J, expected_J, rtol=0, atol=1e-14)


# -- the step ----------------------------------------------------------------------------------


def _pair(robot: PinocchioRobot, **options: Any) -> tuple[DiffIK, DiffIK]:
    return DiffIK(robot, kernel="compiled", **options), DiffIK(robot, kernel="python", **options)


@needs_kernel
@pytest.mark.parametrize("compare", [False, True], ids=["plain", "compare"])
def test_step_and_every_report_equal_the_python_step(
    pin_robot: PinocchioRobot, compare: bool
) -> None:
    """Seeded configurations and targets on every bundled robot; some steps at the limits."""
    fast, reference = _pair(pin_robot, compare=compare)
    rng = np.random.default_rng(11)
    frame = FrameTask(pin_robot.tip_frame, np.eye(4), position_cost=[1.0, 2.0, 0.5])
    posture = PostureTask(pin_robot.middle(), cost=1e-2, gain=0.5)
    tasks = [frame, posture]
    for tick in range(40):
        q = pin_robot.random(rng)
        if tick % 5 == 0:  # at a limit, and outside one: bounds active, the start recovered
            q[tick % pin_robot.dof] = pin_robot.upper[tick % pin_robot.dof] + (tick % 10) * 1e-3
        frame.set_target(pin_robot.fk(pin_robot.random(rng)))
        # Weighted mode: one QP either way; the comparison honours a second level.
        posture.priority = tick % 2
        dt = float(rng.choice([0.002, 0.01, 0.1]))
        a = fast.step(q, tasks, dt)
        b = reference.step(q, tasks, dt)
        assert a.iterations is not None and a.level_solves[0].status == "solved"
        assert_same_results(a, b)


@needs_kernel
def test_compared_steps_report_the_limits_each_answer_breaks(pin_robot: PinocchioRobot) -> None:
    """The kernel says whether an answer breaks a limit; the reports list the same breaks.

    A start far outside a position limit stays outside after a short step (the QP's
    answer breaks it); a far target makes the pseudo-inverse's answer exceed the
    velocity limit; a near one breaks nothing. Each case must occur.
    """
    fast, reference = _pair(pin_robot, compare=True)
    rng = np.random.default_rng(17)
    frame = FrameTask(pin_robot.tip_frame, np.eye(4))
    seen = set()
    for tick in range(12):
        q = pin_robot.middle() + 0.1 * rng.normal(size=pin_robot.dof)
        q = np.clip(q, pin_robot.lower, pin_robot.upper)
        if tick % 3 == 0:
            q[0] = pin_robot.upper[0] + 0.5
        near = tick % 3 == 2
        frame.set_target(pin_robot.fk(q + (0.001 if near else 1.0) * rng.normal(size=q.shape)))
        a = fast.step(q, [frame], 0.002)
        assert_same_results(a, reference.step(q, [frame], 0.002))
        assert a.comparison is not None
        breaks = (bool(a.comparison.qp_limit_violations), bool(a.comparison.pinv.limit_violations))
        seen.add(breaks)
    assert {(True, True), (False, True), (False, False)} <= seen, seen


@needs_kernel
def test_step_with_several_frames_and_an_acceleration_limit(panda: PinocchioRobot) -> None:
    """Two frame tasks, a posture with a cost per joint, a third box limit needing v_prev.

    With a box limit the kernel does not compute, the step intersects (and relaxes) the
    bounds as the Python step does and hands them to the kernel.
    """
    limits = [ConfigurationLimit(panda), VelocityLimit(panda), AccelerationLimit(panda, 20.0)]
    fast, reference = _pair(panda, limits=limits, damping=1e-4)
    rng = np.random.default_rng(5)
    hand = FrameTask("panda_hand", np.eye(4), orientation_cost=0.0)
    link = FrameTask("panda_link4", np.eye(4), position_cost=0.3, orientation_cost=0.0, gain=0.2)
    posture = PostureTask(panda.middle(), cost=np.linspace(0.01, 0.07, 7))
    v_prev = np.zeros(7)
    for tick in range(30):
        q = panda.random(rng)
        if tick % 4 == 0:  # outside a limit: the limits contradict and one is relaxed
            q[2] = panda.upper[2] + 0.05
        hand.set_target(panda.fk(panda.random(rng), "panda_hand"))
        link.set_target(panda.fk(q, "panda_link4") @ _translation(rng.normal(size=3) * 0.05))
        a = fast.step(q, [hand, link, posture], 0.01, velocity_previous=v_prev)
        b = reference.step(q, [hand, link, posture], 0.01, velocity_previous=v_prev)
        assert_same_results(a, b)
        assert a.relaxed_limits == b.relaxed_limits and (tick % 4 != 0 or a.relaxed_limits)
        v_prev = a.velocity


@needs_kernel
def test_servo_like_limits_equal_the_python_step(pin_robot: PinocchioRobot) -> None:
    """Position, velocity, braking and acceleration limits against the previous velocity.

    A posture beyond each joint's upper limit pulls it there from near it, at speed: it
    accelerates, then brakes to a stop at the limit. The steps chain their velocities;
    now and then one starts from rest. Every bound is named as the Python step names it.
    """
    limits = [
        ConfigurationLimit(pin_robot),
        VelocityLimit(pin_robot),
        BrakingLimit(pin_robot, 5.0),
        AccelerationLimit(pin_robot, 5.0),
    ]
    fast, reference = _pair(pin_robot, limits=limits)
    counter = None
    posture = PostureTask(pin_robot.middle(), cost=1.0)
    frame = FrameTask(pin_robot.tip_frame, np.eye(4), position_cost=0.01, orientation_cost=0.0)
    frame.set_target(pin_robot.fk(pin_robot.middle()))
    q = pin_robot.middle()
    v_prev = np.zeros(pin_robot.dof)
    named: set[str] = set()
    for tick in range(30 * min(pin_robot.dof, 3)):
        joint = tick // 30
        if tick % 30 == 0 and np.isfinite(pin_robot.upper[joint]):
            beyond = q.copy()
            beyond[joint] = pin_robot.upper[joint] + 1.0
            posture.set_target(beyond)
            q = q.copy()
            q[joint] = pin_robot.upper[joint] - 0.15
            v_prev = v_prev.copy()
            v_prev[joint] = 0.5
        previous = None if tick % 13 == 12 else v_prev  # now and then from rest
        a = fast.step(q, [frame, posture], 0.01, velocity_previous=previous)
        b = reference.step(q, [frame, posture], 0.01, velocity_previous=previous)
        if counter is None:
            assert fast._plan is not None and fast._plan.own_bounds
            counter = _CountingKernel(fast._plan.kernel)
            fast._plan.kernel = counter
        assert_same_results(a, b, dt=0.01)
        assert a.relaxed_limits == b.relaxed_limits
        named.update(active.limit for active in a.active_limits)
        q, v_prev = b.q_next, b.velocity
    assert {"acceleration", "braking"} <= named  # both held some bound
    assert counter is not None and counter.answered > 20  # most steps on the kernel


class PoseTaskSubclass(FrameTask):
    """A FrameTask subclass: the kernel cannot know what a subclass computes."""


class SpeedLimitSubclass(FrameVelocityLimit):
    """A row limit of the user's: the kernel cannot know what its rows are."""


class DampingSubclass(ErrorAdaptiveDamping):
    """A rule of the user's: the kernel cannot know what its ``compute`` does."""

    def compute(self, A: np.ndarray, b: np.ndarray) -> float:
        return 2e-4 + super().compute(A, b)


@needs_kernel
def test_joint_limit_tasks_equal_the_python_step(pin_robot: PinocchioRobot) -> None:
    """Starts inside the bands (and outside a limit): the task active on some joints."""
    fast, reference = _pair(pin_robot)
    rng = np.random.default_rng(29)
    frame = FrameTask(pin_robot.tip_frame, np.eye(4))
    bands = JointLimitTask(cost=np.linspace(0.5, 1.5, pin_robot.dof), margin=0.2, gain=0.7)
    for tick in range(20):
        q = pin_robot.random(rng)
        frame.set_target(pin_robot.fk(pin_robot.random(rng)))
        if tick % 3 == 0:
            q[0] = pin_robot.upper[0] - 0.01 * (pin_robot.upper[0] - pin_robot.lower[0])
        tasks = [frame, bands] if tick % 2 else [bands, frame, JointLimitTask(margin=0.5)]
        a = fast.step(q, tasks, 0.01)
        assert fast._plan is not None and fast._plan.tasks == tuple(tasks)
        assert_same_results(a, reference.step(q, tasks, 0.01))


@needs_kernel
@pytest.mark.parametrize("compare", [False, True], ids=["plain", "compare"])
def test_strict_cascade_equals_the_python_step(pin_robot: PinocchioRobot, compare: bool) -> None:
    """Two and three levels, starts at and outside limits, levels left no freedom.

    The frame task fills 6 of the arm's joints: on a 6-joint arm the posture below it
    has no freedom left; a position-only frame leaves the lower levels some.

    To 1e-5: a lower level's answer can be sensitive to the top level's. With bounds
    active below the top, ``z`` solves ``Z_W z = h_W - ...`` for the rows of the
    null-space basis at those joints, which can be ill-conditioned. Measured on 1,400
    such steps over the bundled robots: 1,397 within 1e-9, the worst 3.7e-7 (xArm7,
    four bounds active at the second level, from top answers 7e-12 apart: the box QP's
    and DAQP's, both exact, at cond(H) = 6.5e5). Each level's QP itself agrees to
    1e-16 when both are handed the same problem.
    """
    fast, reference = _pair(pin_robot, mode="strict", compare=compare)
    rng = np.random.default_rng(23)
    frame = FrameTask(pin_robot.tip_frame, np.eye(4), position_cost=[1.0, 2.0, 0.5])
    reach = FrameTask(pin_robot.tip_frame, np.eye(4), orientation_cost=0.0)
    posture = PostureTask(pin_robot.middle(), cost=np.linspace(0.5, 1.0, pin_robot.dof), priority=1)
    bands = JointLimitTask(margin=0.3, priority=2)
    for tick in range(30):
        q = pin_robot.random(rng)
        if tick % 5 == 0:
            q[tick % pin_robot.dof] = pin_robot.upper[tick % pin_robot.dof] + (tick % 3) * 1e-3
        target = pin_robot.fk(pin_robot.random(rng))
        frame.set_target(target)
        reach.set_target(target)
        posture.set_target(pin_robot.random(rng))
        tasks = [[frame, posture], [reach, posture, bands], [bands, reach, posture]][tick % 3]
        dt = float(rng.choice([0.002, 0.01, 0.1]))
        a = fast.step(q, tasks, dt)
        b = reference.step(q, tasks, dt)
        assert fast._plan is not None and fast._plan.tasks == tuple(tasks)
        assert [level.freedom for level in a.level_solves] == [
            level.freedom for level in b.level_solves
        ]
        assert_same_results(a, b, tolerance=STRICT_TOLERANCE, dt=dt)


@needs_kernel
@pytest.mark.parametrize("mode", ["weighted", "strict"])
def test_damping_rules_equal_the_python_step(pin_robot: PinocchioRobot, mode: str) -> None:
    """Levenberg-Marquardt and singular-value damping on the primary tasks, near singularities.

    Configurations near a singularity (the singular-value rule's region) come from
    scaling a random one towards the zero configuration, where most arms are straight.
    """
    rng = np.random.default_rng(31)
    frame = FrameTask(pin_robot.tip_frame, np.eye(4))
    posture = PostureTask(pin_robot.middle(), cost=0.1, priority=1)
    rules = [ErrorAdaptiveDamping(scale=1e-2, base=1e-6), SingularValueDamping(0.2, 0.1)]
    for rule in rules:
        fast, reference = _pair(pin_robot, damping=rule, mode=mode, compare=True)
        damped = 0
        for tick in range(20):
            q = pin_robot.random(rng) * (0.02 if tick % 2 else 1.0)
            q = np.clip(q, pin_robot.lower, pin_robot.upper)
            frame.set_target(pin_robot.fk(pin_robot.random(rng)))
            posture.priority = tick % 3 // 2
            a = fast.step(q, [frame, posture], 0.01)
            b = reference.step(q, [frame, posture], 0.01)
            assert fast._plan is not None and fast._plan.tasks == (frame, posture)
            assert np.isclose(a.damping, b.damping, rtol=1e-12, atol=0.0)
            damped += a.damping > 1e-6
            assert_same_results(
                a, b, tolerance=STRICT_TOLERANCE if mode == "strict" else 1e-9, dt=0.01
            )
        assert damped > 0  # the rule did damp some steps


@needs_kernel
@pytest.mark.parametrize("mode", ["weighted", "strict"])
def test_frame_velocity_rows_equal_the_python_step(pin_robot: PinocchioRobot, mode: str) -> None:
    """Two frames' speed limits, one switched off (inf): rows active, at every level.

    To 1e-9 (STRICT_TOLERANCE in strict mode, as the cascade's test says why); seen on
    300 steps per robot: 5e-13 apart weighted, 2e-11 strict.
    """
    frames = [pin_robot.tip_frame, pin_robot.model.frames[pin_robot.model.nframes // 2].name]
    slow = FrameVelocityLimit(pin_robot, max_linear_speed=0.05)
    other = FrameVelocityLimit(pin_robot, frames[1], max_linear_speed=math.inf)
    limits = [ConfigurationLimit(pin_robot), VelocityLimit(pin_robot), slow, other]
    fast, reference = _pair(pin_robot, limits=limits, mode=mode, compare=True)
    rng = np.random.default_rng(37)
    frame = FrameTask(pin_robot.tip_frame, np.eye(4))
    posture = PostureTask(pin_robot.middle(), cost=0.1, priority=1)
    touched = 0
    for tick in range(20):
        q = np.clip(pin_robot.random(rng), pin_robot.lower, pin_robot.upper)
        frame.set_target(pin_robot.fk(pin_robot.random(rng)))
        other.max_linear_speed = math.inf if tick % 2 else 0.3
        dt = float(rng.choice([0.01, 0.1]))
        a = fast.step(q, [frame, posture], dt)
        b = reference.step(q, [frame, posture], dt)
        assert fast._plan is not None and fast._plan.speed_limits == (slow, other)
        assert a.inequalities is not None and b.inequalities is not None
        assert a.inequalities.limit_names == b.inequalities.limit_names
        assert a.inequalities.stops == b.inequalities.stops
        np.testing.assert_allclose(a.inequalities.G, b.inequalities.G, rtol=0.0, atol=1e-14)
        np.testing.assert_array_equal(a.inequalities.h, b.inequalities.h)
        assert_same_results(a, b, tolerance=STRICT_TOLERANCE if mode == "strict" else 1e-9, dt=dt)
        assert a.active_rows == b.active_rows
        touched += bool(a.active_rows)
    assert touched > 0  # the speed limit held some steps


def _translation(offset: np.ndarray) -> np.ndarray:
    transform = np.eye(4)
    transform[:3, 3] = offset
    return transform


class _CountingKernel:
    """A step kernel that counts the steps it answered (not declined)."""

    def __init__(self, kernel: Any) -> None:
        self.kernel = kernel
        self.answered = 0

    def step(self, *args: Any) -> Any:
        out = self.kernel.step(*args)
        self.answered += out[0] >= 0
        return out

    def reset(self) -> None:
        self.kernel.reset()


@needs_kernel
@pytest.mark.parametrize("name", ["panda", "ur5"])
@pytest.mark.parametrize("mode", ["weighted", "strict"])
def test_collision_rows_equal_the_python_step(name: str, mode: str) -> None:
    """A target down through the ball: pairs near, rows active, reports equal.

    Each step starts from the Python step's ``q``. The kernel makes the rows of the
    pairs the limit measured and solves with them; a step whose start is below the
    minimum distance, or that the true distances shorten, goes to the Python step.
    """
    robot = load(name)
    limit = CollisionLimit(robot, SCENE)
    speed = FrameVelocityLimit(robot, max_linear_speed=1.0)
    limits = [ConfigurationLimit(robot), VelocityLimit(robot), speed, limit]
    fast, reference = _pair(robot, limits=limits, mode=mode, compare=True)
    q = np.array(STARTS[name])
    start = robot.fk(q)
    frame = FrameTask(robot.tip_frame, start)
    posture = PostureTask(q.copy(), cost=1e-2, priority=1)
    fast.step(q, [frame, posture], 0.01)
    assert fast._plan is not None and fast._plan.collision is limit
    counter = _CountingKernel(fast._plan.kernel)
    fast._plan.kernel = counter
    held = 0
    for tick in range(60):
        target = start.copy()  # down through the ball, swaying
        target[:3, 3] = [0.45, 0.1 * math.cos(tick / 8), 0.57 - 0.01 * tick]
        frame.set_target(target)
        a = fast.step(q, [frame, posture], 0.01)
        b = reference.step(q, [frame, posture], 0.01)
        assert_same_results(a, b, tolerance=STRICT_TOLERANCE if mode == "strict" else 1e-9, dt=0.01)
        assert a.collision_rows is not None and b.collision_rows is not None
        assert [(p.a, p.b) for p in a.collision_rows.pairs] == [
            (p.a, p.b) for p in b.collision_rows.pairs
        ]
        # the kernel's pairs, built when first read, are the limit's own
        for made, measured in zip(a.collision_rows.pairs, b.collision_rows.pairs, strict=True):
            assert abs(made.distance - measured.distance) <= 1e-10
            for side in ("point_a", "point_b", "normal"):
                np.testing.assert_allclose(
                    getattr(made, side), getattr(measured, side), rtol=0.0, atol=1e-10
                )
        assert a.active_rows == b.active_rows
        assert a.collision is not None and b.collision is not None
        assert a.collision.binding == b.collision.binding
        assert a.collision.step_scale == b.collision.step_scale
        assert math.isclose(a.collision.min_distance, b.collision.min_distance, abs_tol=1e-9)
        assert a.comparison is not None and b.comparison is not None
        after_a, after_b = a.comparison.pinv.collision, b.comparison.pinv.collision
        assert after_a is not None and after_b is not None
        assert math.isclose(after_a.min_distance, after_b.min_distance, abs_tol=1e-7)
        assert len(after_a.penetrating) == len(after_b.penetrating)
        held += any(active.limit == "collision" for active in a.active_rows)
        q = b.q_next
    assert held > 0  # the collision rows held some steps
    assert counter.answered > 40  # most steps on the kernel


#: The tests' tabletop scene, plus a capsule and an unnamed cylinder near both arms and a
#: second obstacle named as the ball (pairs of one name share a floor in verify).
_EVERY_KIND = (
    *SCENE,
    Capsule(pose([0.3, 0.3, 0.5]), 0.05, 0.2, name="bar"),
    Cylinder(pose([0.3, -0.3, 0.5]), 0.05, 0.2),
    Sphere([-0.3, 0.2, 0.6], 0.05, name="ball"),
)


@needs_kernel
def test_collision_distances_equal_the_robots(pin_robot: PinocchioRobot) -> None:
    """The kernel's distance query is ``robot.distances``: the same pairs, numbers to 1e-10.

    On seeded configurations, with self-collision and without, every geometry pair
    within reach and each link pair's closest, a reach wide enough to skip the
    broad phase's refinement and one below zero (a minimum distance that allows overlap).
    Both run coal's GJK on the same shapes; here they agree to the bit, and the margin is
    for placements that another compiler rounds otherwise (GJK then ends elsewhere
    within rounding).
    """
    robot = pin_robot
    scene = kernel.collision_scene(robot, _EVERY_KIND)
    assert scene is not None  # every bundled robot's shapes are the kernel's
    links = robot.collision_workspace().model.geometry_links
    labels = [obstacle_label(obstacle, k) for k, obstacle in enumerate(_EVERY_KIND)]
    rng = np.random.default_rng(5)
    compared = 0
    for _ in range(25):
        q = rng.uniform(np.maximum(robot.lower, -3.0), np.minimum(robot.upper, 3.0))
        for per_geometry, reach in (
            (True, 0.1),
            (False, 0.1),
            (False, 0.005),
            (True, 0.5),
            (False, -0.01),
        ):
            for self_collision in (True, False):
                expected = robot.unchecked_distances(
                    q, _EVERY_KIND, self_collision, reach, per_geometry=per_geometry
                )
                geometry_a, other, distance, point_a, point_b, normal = scene.distances(
                    q, reach, per_geometry, self_collision
                )
                names = [
                    (links[a], links[b] if b >= 0 else labels[-1 - b])
                    for a, b in zip(geometry_a, other, strict=True)
                ]
                assert names == [(pair.a, pair.b) for pair in expected]
                for k, pair in enumerate(expected):
                    assert abs(distance[k] - pair.distance) <= 1e-10
                    np.testing.assert_allclose(point_a[k], pair.point_a, rtol=0, atol=1e-10)
                    np.testing.assert_allclose(point_b[k], pair.point_b, rtol=0, atol=1e-10)
                    np.testing.assert_allclose(normal[k], pair.normal, rtol=0, atol=1e-10)
                compared += len(expected)
    assert compared > 100


@needs_kernel
def test_a_step_the_true_distances_shorten_goes_to_python(panda: PinocchioRobot) -> None:
    """A wrist tilting on the table breaks its first-order row: the Python step scales it.

    The kernel checks its answer against the true distances as CollisionLimit.verify
    does; where they break the floor it declines, and the step is the Python one's.
    """
    table = Box(pose([0.5, 0.0, 0.2]), [0.6, 0.8, 0.05], name="table")
    limit = CollisionLimit(panda, [table], self_collision=False, gain=1.0)
    limits = [ConfigurationLimit(panda), VelocityLimit(panda), limit]
    fast, reference = _pair(panda, limits=limits, compare=False)
    q = np.array(STARTS["panda"])
    frame = FrameTask(panda.tip_frame, panda.fk(q))
    fast.step(q, [frame], 0.01)
    assert fast._plan is not None
    codes: list[int] = []
    recording = _RecordingKernel(fast._plan.kernel, codes)
    fast._plan.kernel = recording
    start = panda.fk(q)
    for tick in range(120):  # down onto the table, then pressed on it while turning
        target = start.copy()
        target[:3, 3] = [0.5, 0.05 * math.sin(tick / 6), max(0.1, 0.45 - 0.01 * tick)]
        target[:3, :3] = start[:3, :3] @ pin.rpy.rpyToMatrix(0.6 * math.sin(tick / 9), 0.0, 0.0)
        frame.set_target(target)
        a = fast.step(q, [frame], 0.01)
        b = reference.step(q, [frame], 0.01)
        assert_same_results(a, b, tolerance=1e-9, dt=0.01)
        q = b.q_next
    assert -8 in codes  # the kernel's check declined some step
    assert codes.count(-8) < len(codes) / 2


class _RecordingKernel:
    """A StepKernel that records the code of each step."""

    def __init__(self, kernel: Any, codes: list[int]) -> None:
        self.kernel, self.codes = kernel, codes

    def step(self, *args: Any) -> Any:
        out = self.kernel.step(*args)
        self.codes.append(out[0])
        return out

    def reset(self) -> None:
        self.kernel.reset()


@needs_kernel
def test_steps_the_kernel_does_not_cover_run_on_python(panda: PinocchioRobot) -> None:
    """A damping rule of the user's, another task kind, row limits: the Python step."""
    rng = np.random.default_rng(2)
    frame = FrameTask(panda.tip_frame, panda.fk(panda.random(rng)))
    cases: list[tuple[dict[str, Any], list[Any]]] = [
        ({"damping": DampingSubclass(1e-3)}, [frame]),
        ({}, [frame, PoseTaskSubclass(panda.tip_frame, panda.fk(panda.middle()))]),
        (
            {
                "limits": [
                    ConfigurationLimit(panda),
                    SpeedLimitSubclass(panda, max_linear_speed=0.2),
                ]
            },
            [frame],
        ),
        (  # the collision rows before another row limit's: stacked otherwise by the kernel
            {
                "limits": [
                    ConfigurationLimit(panda),
                    CollisionLimit(panda, [Sphere([0.3, 0.0, 0.5], 0.1)]),
                    FrameVelocityLimit(panda, max_linear_speed=0.5),
                ]
            },
            [frame],
        ),
    ]
    for options, tasks in cases:
        fast, reference = _pair(panda, **options)
        for _ in range(5):
            q = panda.random(rng)
            assert_same_results(fast.step(q, tasks, 0.01), reference.step(q, tasks, 0.01))
        assert fast._plan is None or fast._plan.tasks != tuple(tasks)


@needs_kernel
def test_bad_input_gets_the_python_steps_error(panda: PinocchioRobot) -> None:
    fast = DiffIK(panda, kernel="compiled")
    frame = FrameTask(panda.tip_frame, np.eye(4))
    with pytest.raises(InvalidInput, match=r"tasks\[1\]\.target"):
        fast.step(panda.middle(), [frame, PostureTask(np.zeros(3))], 0.01)
    with pytest.raises(UnknownFrame, match=r"tasks\[0\]\.frame"):
        fast.step(panda.middle(), [FrameTask("no_such_frame", np.eye(4))], 0.01)
    with pytest.raises(InvalidInput, match="q"):
        fast.step(np.full(7, np.nan), [frame], 0.01)
    # and it keeps stepping afterwards
    assert np.all(np.isfinite(fast.step(panda.middle(), [frame], 0.01).dq))


def test_kernel_choice_is_checked() -> None:
    panda = load("panda")
    with pytest.raises(InvalidInput, match="kernel"):
        DiffIK(panda, kernel="fast")
    with pytest.raises(InvalidInput, match="kernel"):
        DiffIK(load("panda", backend="mujoco"), kernel="compiled")
    if compiled is not None:
        with pytest.raises(InvalidInput, match="kernel"):
            DiffIK(panda, "osqp", kernel="compiled")
        assert DiffIK(panda, "osqp").kernel == "python"
    assert DiffIK(load("panda", backend="mujoco")).kernel == "python"
    assert kernel.status().startswith("compiled" if compiled is not None else "python (")


# -- solve_ik ------------------------------------------------------------------------------


@needs_kernel
@pytest.mark.parametrize("position_only", [False, True], ids=["pose", "position"])
def test_solve_ik_search_takes_the_python_searchs_decisions(
    pin_robot: PinocchioRobot, position_only: bool
) -> None:
    """Same status, iterations and restarts; the answers equal while the paths agree.

    Both searches draw their restarts from the same seeded generator; a budget far
    above what they use keeps the deadline out of the comparison. Where the task has
    as many rows as the arm has joints, the answer agrees to 1e-9 (measured here: at
    most 2e-12 in q). Where it has fewer (Panda, xArm, any arm on a position), the
    Levenberg-Marquardt damping of 1e-10 leaves the null-space direction conditioned
    at about 1e10, so rounding (another CPU's BLAS) moves the configuration along it:
    up to 2e-4 rad was seen on 200 Panda targets, with the same decisions and the
    pose within 3e-11. There the pose is held to 1e-8 and the configuration to 1e-3.
    """
    rng = np.random.default_rng(17)
    for index in range(25):
        pose = pin_robot.fk(pin_robot.random(rng))
        target = pose[:3, 3] if position_only else pose
        a = solve_ik(pin_robot, target, kernel="compiled", timeout_ms=2000.0, rng=index)
        b = solve_ik(pin_robot, target, kernel="python", timeout_ms=2000.0, rng=index)
        assert (a.status, a.iterations, a.restarts) == (b.status, b.iterations, b.restarts)
        assert a.success == b.success
        reached_a, reached_b = pin_robot.fk(a.q), pin_robot.fk(b.q)
        if position_only:
            reached_a, reached_b = reached_a[:3, 3], reached_b[:3, 3]
        redundant = pin_robot.dof > (3 if position_only else 6)
        np.testing.assert_allclose(reached_a, reached_b, rtol=0, atol=1e-8 if redundant else 1e-9)
        np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-3 if redundant else 1e-9)
        assert math.isclose(a.position_error, b.position_error, rel_tol=1e-3, abs_tol=1e-12)


@needs_kernel
def test_solve_ik_collision_free_on_both_kernels(panda: PinocchioRobot) -> None:
    """With obstacles the kernel calls back for each on-target configuration's check.

    Targets come from configurations 5 mm clear, so both searches end converged
    (a search that only finds colliding answers ends at its deadline, a time).
    """
    obstacles = (
        Sphere(center=[0.45, 0.0, 0.45], radius=0.08),
        Box(pose=_translation(np.array([-0.45, 0.3, 0.3])), size=[0.1, 0.2, 0.3]),
    )
    rng = np.random.default_rng(23)
    compared = 0
    for _ in range(200):
        if compared == 8:
            break
        q = panda.random(rng)
        if (
            min(pair.distance for pair in panda.distances(q, obstacles, self_collision=True))
            < 0.005
        ):
            continue
        options: dict[str, Any] = {
            "obstacles": obstacles,
            "self_collision": True,
            "timeout_ms": 2000.0,
            "rng": compared,
        }
        a = solve_ik(panda, panda.fk(q), kernel="compiled", **options)
        b = solve_ik(panda, panda.fk(q), kernel="python", **options)
        assert a.success and b.success
        assert (a.iterations, a.restarts) == (b.iterations, b.restarts)
        pairs = panda.distances(a.q, obstacles, self_collision=True)
        assert min(pair.distance for pair in pairs) >= 0.005
        compared += 1
    assert compared == 8


@needs_kernel
def test_solve_ik_compiled_keeps_its_deadline(ur5: PinocchioRobot) -> None:
    """An unreachable target: the search stops at the budget, measured against its own lateness."""
    target = _translation(np.array([3.0, 0.0, 0.0]))
    for budget in (1.0, 5.0):
        solution = solve_ik(ur5, target, kernel="compiled", timeout_ms=budget)
        assert solution.status == "timeout" and not solution.success
        # One iteration past the deadline at most: a few tens of microseconds, not a budget.
        assert solution.time_ms < budget + 5.0


def test_without_the_compiled_module_everything_runs_on_python() -> None:
    """An install without a compiler: qpik imports, says why once, steps and solves in Python.

    A fresh interpreter in which ``qpik_kernel`` cannot be imported (as when it was never
    built); the worker's ``info`` says ``"python"`` too.
    """
    script = """
import sys
sys.modules["qpik_kernel"] = None  # what an install without a C++ compiler leaves
import numpy as np
from qpik.robots import load
from qpik.service.handlers import robot_info
from qpik.solvers import DiffIK, FrameTask, kernel, solve_ik
from qpik.robots.errors import InvalidInput
assert not kernel.available() and kernel.status().startswith("python (the compiled kernel")
robot = load("panda")
ik = DiffIK(robot)
assert ik.kernel == "python"
target = robot.fk(robot.random(np.random.default_rng(1)))
assert np.all(np.isfinite(ik.step(robot.middle(), [FrameTask(robot.tip_frame, target)], 0.01).dq))
assert solve_ik(robot, target, timeout_ms=1000.0).success
assert robot_info(robot)["kernel"] == "python"
try:
    DiffIK(robot, kernel="compiled")
except InvalidInput as exc:
    assert "not built" in str(exc)
else:
    raise AssertionError("kernel='compiled' without the module must be refused")
print("ok")
"""
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stdout + done.stderr


@needs_kernel
def test_info_says_which_kernel_a_robot_runs_on() -> None:
    from qpik.service.handlers import robot_info

    assert robot_info(load("panda"))["kernel"] == "compiled"
    assert robot_info(load("panda", backend="mujoco"))["kernel"] == "python"
