"""The step's workspace: stacked residuals against each task's own, and results that outlive it."""

from __future__ import annotations

import numpy as np
import pytest
from qpik.robots import InvalidInput, Robot, analyze
from qpik.solvers import (
    DiffIK,
    FrameTask,
    JointLimitTask,
    ManipulabilityTask,
    PostureTask,
    RelativeFrameTask,
)
from qpik.solvers.kinematics import Kinematics
from qpik.solvers.levels import AnswerErrors, EvaluatedTask
from qpik.solvers.step_workspace import StepWorkspace
from qpik.solvers.tasks import Task

DT = 0.01


def interior(robot: Robot, rng: np.random.Generator) -> np.ndarray:
    span = np.where(np.isfinite(robot.upper - robot.lower), robot.upper - robot.lower, 2 * np.pi)
    lower = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    return lower + rng.uniform(0.2, 0.8, robot.dof) * span


def every_kind(robot: Robot, rng: np.random.Generator) -> list[Task]:
    """One task of each kind, mixed priorities and vector costs, deliberately out of order."""
    middle = robot.frames[len(robot.frames) // 2]
    return [
        FrameTask(
            robot.tip_frame, robot.fk(robot.random(rng)), position_cost=[1, 2, 3], priority=1
        ),
        PostureTask(robot.middle(), cost=np.linspace(0.1, 0.5, robot.dof), gain=0.3),
        JointLimitTask(cost=2.0, margin=0.3, priority=2),
        ManipulabilityTask(robot.tip_frame, target=10.0, one_sided=False, cost=0.5, priority=1),
        RelativeFrameTask(
            robot.tip_frame, middle, np.eye(4), orientation_cost=0.0, gain=0.5, priority=0
        ),
    ]


def test_every_task_writes_the_residual_it_computes_and_its_norm(robot, rng):
    kinematics = Kinematics(robot, interior(robot, rng))
    for task in every_kind(robot, rng):
        error, jacobian = task.compute_error_and_jacobian(kinematics)
        A, b = task.compute_qp_residual(error, jacobian)
        A_out = np.full(A.shape, np.nan)  # whatever was there before must not survive
        b_out = np.full(b.shape, np.nan)
        task.write_qp_residual(error, jacobian, A_out, b_out)
        np.testing.assert_array_equal(A_out, A)
        np.testing.assert_array_equal(b_out, b)
        D = rng.normal(size=(robot.dof, 3))
        squared = task.qp_residual_squared(error[:, None], jacobian @ D)
        for column in range(3):
            assert squared[column] == pytest.approx(
                float(np.sum((A @ D[:, column] - b) ** 2)), rel=1e-12, abs=1e-15
            )


def test_answer_errors_are_the_plain_norms(robot, rng):
    """The fused products equal ||e - J dq|| (rows with cost) and sqrt(sum ||A dq - b||^2)."""
    tasks = every_kind(robot, rng)
    kinematics = Kinematics(robot, interior(robot, rng))
    evaluated = tuple(EvaluatedTask(t, *t.compute_error_and_jacobian(kinematics)) for t in tasks)
    errors = AnswerErrors(evaluated, robot.dof)
    answers = [rng.normal(size=robot.dof) for _ in range(2)]
    columns = [errors.add(dq) for dq in answers]
    for column, dq in zip([0, *columns], [np.zeros(robot.dof), *answers], strict=True):
        plain = []
        for item in evaluated:
            rows = item.task.weights(item.error.shape[0]) > 0.0
            rest = (item.error - item.jacobian @ dq)[rows]
            plain.append(float(np.sqrt(rest @ rest)))
        np.testing.assert_allclose(errors.predicted_errors(column), plain, rtol=1e-12, atol=1e-15)
        members = [0, 2, 3]
        residual = np.sqrt(
            sum(np.sum((A @ dq - b) ** 2) for A, b in (evaluated[k].residual() for k in members))
        )
        assert errors.residual_norm(members, column) == pytest.approx(residual, rel=1e-12)


def test_the_stack_holds_each_task_in_priority_order_and_fills_the_qp(robot, rng):
    tasks = every_kind(robot, rng)
    kinematics = Kinematics(robot, interior(robot, rng))
    pairs = [t.compute_qp_residual(*t.compute_error_and_jacobian(kinematics)) for t in tasks]
    evaluated = tuple(EvaluatedTask(t, *t.compute_error_and_jacobian(kinematics)) for t in tasks)
    workspace = StepWorkspace(robot.dof)
    layout = workspace.stack(
        evaluated, tuple(e.error.shape[0] for e in evaluated), tuple(t.priority for t in tasks)
    )
    for (A_k, b_k), (A, b) in zip(layout.blocks, pairs, strict=True):
        np.testing.assert_array_equal(A_k, A)
        np.testing.assert_array_equal(b_k, b)
    # levels: contiguous row blocks, highest priority first, tasks in the order given
    assert [(p, members) for p, _, _, members in layout.levels] == [
        (0, (1, 4)),
        (1, (0, 3)),
        (2, (2,)),
    ]
    for _, A_p, b_p, members in layout.levels:
        np.testing.assert_array_equal(A_p, np.vstack([pairs[k][0] for k in members]))
        np.testing.assert_array_equal(b_p, np.concatenate([pairs[k][1] for k in members]))
    assert layout.A.shape[0] == sum(A.shape[0] for A, _ in pairs)
    # the weighted QP: H = sum A^T A + lambda I, c = -sum A^T b, by independent sums
    problem = workspace.fill(layout.A, layout.b, 1e-3)
    H = sum(A.T @ A for A, _ in pairs) + 1e-3 * np.eye(robot.dof)
    c = -sum(A.T @ b for A, b in pairs)
    np.testing.assert_allclose(problem.H, H, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(problem.c, c, rtol=1e-12, atol=1e-12)


def test_the_layout_is_kept_while_rows_and_priorities_stay_and_rebuilt_when_they_change(panda, rng):
    ik = DiffIK(panda, compare=False, kernel="python")  # the Python step's workspace
    q = interior(panda, rng)
    frame = FrameTask(panda.tip_frame, panda.fk(panda.random(rng)))
    posture = PostureTask(panda.middle(), cost=1e-2)
    first = ik.step(q, [frame, posture], DT)
    layout = ik._workspace._layout
    ik.step(q, [frame, posture], DT)
    assert ik._workspace._layout is layout  # same buffers, rewritten in place
    posture.priority = 1
    second = ik.step(q, [frame, posture], DT, mode="strict")
    assert ik._workspace._layout is not layout
    assert [level.priority for level in second.levels] == [0, 1]
    # the first result did not move with the workspace
    again = DiffIK(panda, compare=False)
    posture.priority = 0
    np.testing.assert_array_equal(first.dq, again.step(q, [frame, posture], DT).dq)


def test_a_result_reports_the_same_after_later_steps(robot, rng):
    """Reports are computed on first access: they must not read the reused workspace."""
    ik = DiffIK(robot, damping=1e-4)
    tasks = [
        FrameTask(robot.tip_frame, robot.fk(robot.random(rng)), priority=0),
        PostureTask(robot.middle(), cost=0.1, priority=1),
    ]
    q = interior(robot, rng)
    kept = ik.step(q, tasks, DT)
    for _ in range(2):  # overwrite every buffer of the workspace
        ik.step(interior(robot, rng), tasks, DT)
    fresh = DiffIK(robot, damping=1e-4).step(q, tasks, DT)  # same step, read at once
    assert kept.tasks == fresh.tasks
    assert kept.active_limits == fresh.active_limits
    # (solver times differ from run to run; everything computed from the step may not)
    assert [(a.priority, a.residual, a.freedom, a.status) for a in kept.levels] == [
        (b.priority, b.residual, b.freedom, b.status) for b in fresh.levels
    ]
    assert kept.singularity.manipulability == pytest.approx(fresh.singularity.manipulability)
    assert kept.comparison is not None and fresh.comparison is not None
    np.testing.assert_array_equal(kept.comparison.pinv.dq, fresh.comparison.pinv.dq)
    assert kept.comparison.pinv.task_errors == fresh.comparison.pinv.task_errors
    assert kept.comparison.pinv.residuals == fresh.comparison.pinv.residuals
    assert kept.comparison.pinv.limit_violations == fresh.comparison.pinv.limit_violations
    assert kept.comparison.qp_task_errors == tuple(t.error_after for t in kept.tasks)
    assert kept.comparison.active_constraints == kept.active_limits


def test_the_singularity_report_is_the_analysis_of_the_primary_jacobian(robot, rng):
    ik = DiffIK(robot, compare=False)
    q = interior(robot, rng)
    frame = FrameTask(robot.tip_frame, robot.fk(robot.random(rng)), orientation_cost=0.0)
    result = ik.step(q, [frame, PostureTask(robot.middle(), priority=1)], DT)
    _, J = frame.compute_error_and_jacobian(Kinematics(robot, q))
    analysis = analyze(J[:3])  # the rows with non-zero cost of the priority-0 task
    report = result.singularity
    assert report.manipulability == pytest.approx(analysis.manipulability, rel=1e-10)
    assert report.sigma_min == pytest.approx(analysis.sigma_min, rel=1e-10, abs=1e-14)
    assert report.condition_number == pytest.approx(analysis.condition_number, rel=1e-9)


class _ShortPosture(PostureTask):
    """A task whose error has one row too few for its Jacobian."""

    def compute_error(self, kinematics: Kinematics) -> np.ndarray:
        return super().compute_error(kinematics)[:-1]


def test_every_task_s_output_is_checked(panda):
    ik = DiffIK(panda)
    q = panda.middle()
    with pytest.raises(InvalidInput) as info:
        ik.step(q, [FrameTask(panda.tip_frame, np.eye(4)), _ShortPosture(q)], DT)
    assert info.value.field == "tasks[1]"
    assert "an error (k,) and a Jacobian (k, 7)" in info.value.message
    with pytest.raises(InvalidInput) as info:
        ik.step(q, [JointLimitTask(cost=np.ones(3))], DT)
    assert info.value.field == "tasks[0].cost"
    assert "one float or 7" in info.value.message
