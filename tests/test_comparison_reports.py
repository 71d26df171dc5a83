"""A step's cheap reports against an independent recomputation with numpy's SVD and lstsq.

The reports share work (the comparison's SVD of the primary level serves the
singularity report) and run over Python floats where that is cheaper; here
every number is recomputed from the tasks' errors and Jacobians alone, by
``numpy.linalg`` and plain array arithmetic, and must agree to 1e-12. The
damping is large enough (``sqrt(lambda) = 0.1``) that the closed form's normal
equations are well conditioned, so 1e-12 measures the code, not the rounding.
"""

from __future__ import annotations

import gc
import math
from typing import Any

import numpy as np
import pytest
from qpik.robots import Robot
from qpik.solvers import DiffIK, FrameTask, PostureTask, StepResult, Task
from qpik.solvers import kernel as kernels
from qpik.solvers.comparison import VIOLATION_TOLERANCE
from qpik.solvers.kinematics import Kinematics

DT = 0.01
DAMPING = 1e-2  # the QP's lambda; the closed form's damping is sqrt(lambda)
TOL = 1e-12

#: Frame costs: one (the comparison's SVD is shared), a uniform two (shared, divided),
#: unequal (the singularity report makes its own SVD).
FRAME_COSTS: dict[str, dict[str, Any]] = {
    "unit": {},
    "uniform": {"position_cost": 2.0, "orientation_cost": 2.0},
    "unequal": {"position_cost": [1.0, 2.0, 1.0], "orientation_cost": 0.5},
}


def interior(robot: Robot, rng: np.random.Generator) -> np.ndarray:
    lower = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    upper = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    return lower + rng.uniform(0.2, 0.8, robot.dof) * (upper - lower)


def evaluate(robot: Robot, q: np.ndarray, tasks: list[Task]) -> list[dict[str, np.ndarray]]:
    """Each task's error, Jacobian, rows with non-zero cost and QP residual, from scratch."""
    kinematics = Kinematics(robot, q)
    out = []
    for task in tasks:
        e, J = task.compute_error_and_jacobian(kinematics)
        w = np.broadcast_to(task.cost, e.shape).astype(float)
        out.append({"e": e, "J": J, "rows": w > 0, "A": w[:, None] * J, "b": task.gain * w * e})
    return out


def closed_form(levels: list[tuple[np.ndarray, np.ndarray]], n: int, damping: float) -> np.ndarray:
    """The prioritized damped least squares by ``lstsq`` and numpy's SVD for the null spaces."""
    mu = math.sqrt(damping)
    dq = np.zeros(n)
    Z = np.eye(n)
    for A_p, b_p in levels:
        P = A_p @ Z
        if P.shape[1] == 0:
            break
        k = P.shape[1]
        augmented = np.vstack([P, mu * np.eye(k)])
        y = np.linalg.lstsq(augmented, np.concatenate([b_p - A_p @ dq, np.zeros(k)]), rcond=None)[0]
        dq = dq + Z @ y
        _, s, Vt = np.linalg.svd(P)
        tol = max(A_p.shape[0], n) * np.finfo(float).eps * np.linalg.norm(A_p)
        Z = Z @ Vt[int(np.sum(s > tol)) :].T
    return dq


def violations(robot: Robot, q_next: np.ndarray, velocity: np.ndarray) -> list[tuple]:
    rows = [
        ("position", "lower", q_next, robot.lower, robot.lower - q_next),
        ("position", "upper", q_next, robot.upper, q_next - robot.upper),
        ("velocity", "lower", velocity, -robot.velocity_limit, -robot.velocity_limit - velocity),
        ("velocity", "upper", velocity, robot.velocity_limit, velocity - robot.velocity_limit),
    ]
    return [
        (robot.joint_names[i], limit, side, value[i], bound[i], excess[i])
        for limit, side, value, bound, excess in rows
        for i in np.flatnonzero(excess > VIOLATION_TOLERANCE)
    ]


def check_against_numpy(robot: Robot, result: StepResult, tasks: list[Task]) -> int:
    """Assert every report of ``result``; return how many pinv violations there were."""
    n = robot.dof
    items = evaluate(robot, result.q, tasks)
    priorities = sorted({task.priority for task in tasks})
    levels = [
        (
            np.vstack([it["A"] for it, t in zip(items, tasks, strict=True) if t.priority == p]),
            np.concatenate(
                [it["b"] for it, t in zip(items, tasks, strict=True) if t.priority == p]
            ),
        )
        for p in priorities
    ]
    # tasks: error before, and predicted after, over the rows with non-zero cost
    for report, it in zip(result.tasks, items, strict=True):
        rows = it["rows"]
        assert report.error_before == pytest.approx(np.linalg.norm(it["e"][rows]), abs=TOL)
        after = np.linalg.norm((it["e"] - it["J"] @ result.dq)[rows])
        assert report.error_after == pytest.approx(after, abs=TOL)
    # singularity: numpy's singular values of the primary rows with non-zero cost
    primary = np.vstack(
        [it["J"][it["rows"]] for it, t in zip(items, tasks, strict=True) if t.priority == 0]
    )
    s = np.linalg.svd(primary, compute_uv=False)
    report = result.singularity
    assert report.sigma_min == pytest.approx(s[-1], abs=TOL * s[0])
    assert report.manipulability == pytest.approx(np.prod(s), rel=TOL * s[0] / s[-1])
    assert report.condition_number == pytest.approx(s[0] / s[-1], rel=TOL * s[0] / s[-1])
    assert report.damping == result.damping
    # active limits: the merged bounds that dq touches, lower first, named after their limit
    box = result.box
    expected_active = [
        (box.joint_names[i], side, bounds[i])
        for side, touching, bounds in (
            ("lower", result.dq - box.lower <= result.tolerance, box.lower),
            ("upper", box.upper - result.dq <= result.tolerance, box.upper),
        )
        for i in np.flatnonzero(touching)
    ]
    assert [(a.joint, a.side, a.bound) for a in result.active_limits] == expected_active
    for active in result.active_limits:
        i = box.joint_names.index(active.joint)
        own = [b.lower[i] if active.side == "lower" else b.upper[i] for b in box.boxes]
        assert active.limit == box.limit_names[own.index(active.bound)]
    # the comparison: the closed form's dq and everything read from it
    comparison = result.comparison
    assert comparison is not None
    pinv = comparison.pinv
    dq = closed_form(levels, n, result.damping)
    scale = max(1.0, float(np.max(np.abs(dq))))
    np.testing.assert_allclose(pinv.dq, dq, rtol=0, atol=TOL * scale)
    np.testing.assert_allclose(pinv.velocity, pinv.dq / result.dt, rtol=1e-15)
    np.testing.assert_array_equal(pinv.q_next, result.q + pinv.dq)
    assert comparison.velocity_difference == pytest.approx(
        np.linalg.norm(result.velocity - pinv.velocity), abs=TOL
    )
    for error, it in zip(pinv.task_errors, items, strict=True):
        rows = it["rows"]
        expected = np.linalg.norm((it["e"] - it["J"] @ pinv.dq)[rows])
        assert error == pytest.approx(expected, abs=TOL * scale)
    for residual, (A_p, b_p) in zip(pinv.residuals, levels, strict=True):
        assert residual == pytest.approx(np.linalg.norm(A_p @ pinv.dq - b_p), abs=TOL * scale)
    expected_violations = violations(robot, pinv.q_next, pinv.velocity)
    assert len(pinv.limit_violations) == len(expected_violations)
    for got, want in zip(pinv.limit_violations, expected_violations, strict=True):
        assert got[:3] == want[:3]
        np.testing.assert_allclose(got[3:], want[3:], rtol=0, atol=1e-15 * max(1.0, abs(want[3])))
    if pinv.top_singular_values is not None:
        A_0 = levels[0][0]
        np.testing.assert_allclose(
            pinv.top_singular_values, np.linalg.svd(A_0, compute_uv=False), atol=TOL * s[0]
        )
    return len(pinv.limit_violations)


@pytest.mark.parametrize("costs", list(FRAME_COSTS), ids=list(FRAME_COSTS))
@pytest.mark.parametrize("mode", ["weighted", "strict"])
def test_every_report_equals_numpy_s_recomputation(robot, rng, costs, mode):
    ik = DiffIK(robot, damping=DAMPING, mode=mode)
    frame = FrameTask(robot.tip_frame, np.eye(4), **FRAME_COSTS[costs])
    posture = PostureTask(robot.middle(), cost=0.1, priority=1)
    tasks = [frame, posture]
    seen = 0
    for k in range(4):
        q = interior(robot, rng)
        # near targets (no limit active) and far ones (the closed form breaks the limits)
        target = robot.fk(
            interior(robot, rng) if k % 2 else np.clip(q + 0.01, robot.lower, robot.upper)
        )
        frame.set_target(target)
        result = ik.step(q, tasks, DT)
        # two levels: the primary one was solved by SVD, whose spectrum is shared
        assert result.comparison is not None
        assert result.comparison.pinv.top_singular_values is not None
        seen += check_against_numpy(robot, result, tasks)
    assert seen > 0  # the far targets did exercise the violations


def test_one_level_has_no_shared_spectrum_and_still_reports_right(robot, rng):
    ik = DiffIK(robot, damping=DAMPING)
    tasks: list[Task] = [
        FrameTask(robot.tip_frame, robot.fk(interior(robot, rng))),
        PostureTask(robot.middle(), cost=0.1),
    ]
    result = ik.step(interior(robot, rng), tasks, DT)
    assert result.comparison is not None
    assert result.comparison.pinv.top_singular_values is None  # solved by Cholesky
    check_against_numpy(robot, result, tasks)


def test_the_singularity_report_is_the_same_with_and_without_the_comparison(robot, rng):
    tasks = [
        FrameTask(robot.tip_frame, robot.fk(interior(robot, rng))),
        PostureTask(robot.middle(), cost=0.1, priority=1),
    ]
    q = interior(robot, rng)
    shared = DiffIK(robot, damping=DAMPING).step(q, tasks, DT).singularity
    alone = DiffIK(robot, damping=DAMPING, compare=False).step(q, tasks, DT).singularity
    assert shared.sigma_min == pytest.approx(alone.sigma_min, rel=TOL)
    assert shared.manipulability == pytest.approx(alone.manipulability, rel=TOL)
    assert shared.condition_number == pytest.approx(alone.condition_number, rel=TOL)


@pytest.mark.parametrize("kernel", ["compiled", "python"])
def test_a_compared_step_leaves_no_cycle_and_its_comparison_outlives_it(
    panda: Robot, kernel: str
) -> None:
    """A compared step is freed by reference counting alone, no garbage collector pass.

    The comparison keeps the QP's numbers rather than the result (which holds it): a
    comparison kept after its result is gone reports what it did while both lived.
    """
    if kernel == "compiled" and not kernels.available():
        pytest.skip(kernels.status())
    ik = DiffIK(panda, compare=True, kernel=kernel)
    rng = np.random.default_rng(7)
    frame = FrameTask(panda.tip_frame, np.eye(4))
    # A far target: the answer meets its velocity bounds, so there are active limits.
    q = panda.middle()
    frame.set_target(panda.fk(panda.random(rng)))
    read = ik.step(q, [frame], 0.01).comparison
    assert read is not None
    seen = (read.qp_task_errors, read.qp_limit_violations, read.active_constraints)
    assert seen[2]  # the far target drives some joint onto a bound
    gc.collect()
    gc.disable()
    try:
        for _ in range(20):
            result = ik.step(q, [frame], 0.01)
            comparison = result.comparison
            assert comparison is not None
            _ = (result.tasks, result.active_limits, comparison.pinv.task_errors)
        del result
        kept = comparison  # the last step's comparison, its result gone
        assert gc.collect() == 0
    finally:
        gc.enable()
    assert kept.active_constraints == seen[2]
    assert kept.qp_task_errors == seen[0]
    assert kept.qp_limit_violations == seen[1]
