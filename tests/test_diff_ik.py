"""DiffIK: the weighted QP against the closed form, the step result, damping, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from qpik.robots import Robot, analyze
from qpik.solvers import (
    AdaptiveDamping,
    ConfigurationLimit,
    DiffIK,
    ErrorAdaptiveDamping,
    FrameTask,
    NoSolution,
    PostureTask,
    SingularValueDamping,
    VelocityLimit,
    closed_form,
)
from qpik.solvers.backends import available_solvers
from qpik.solvers.kinematics import Kinematics

# qpsolvers converts dense matrices for the sparse solvers, and clarabel warns on infeasibility.
pytestmark = [
    pytest.mark.filterwarnings("ignore::qpsolvers.warnings.SparseConversionWarning"),
    pytest.mark.filterwarnings("ignore:Clarabel.rs terminated:UserWarning"),
    # qpsolvers' own call of OSQP's solve(), not ours (ours passes raise_error=False)
    pytest.mark.filterwarnings("ignore:The default value of raise_error:PendingDeprecationWarning"),
]

DIRECT = ("daqp", "proxqp", "osqp")
DT = 0.01


def near_target(robot: Robot, q: np.ndarray, rng: np.random.Generator, size: float = 1e-3):
    """A target a small step away: no limit is active for a 10 ms step toward it."""
    return robot.fk(robot.integrate(q, rng.uniform(-size, size, robot.dof)))


def interior(robot: Robot, rng: np.random.Generator) -> np.ndarray:
    span = np.where(np.isfinite(robot.upper - robot.lower), robot.upper - robot.lower, 2 * np.pi)
    lower = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    return lower + rng.uniform(0.2, 0.8, robot.dof) * span


# -- the weighted QP equals the closed form where no limit is active ------------------------


@pytest.mark.parametrize("solver", DIRECT)
def test_one_task_without_active_limits_equals_damped_least_squares(robot, rng, solver):
    damping = 1e-4
    ik = DiffIK(robot, solver, damping=damping)
    for _ in range(3):
        q = interior(robot, rng)
        task = FrameTask(robot.tip_frame, near_target(robot, q, rng), gain=0.8)
        result = ik.step(q, [task], DT)
        assert result.active_limits == ()
        e, J = task.compute_error_and_jacobian(Kinematics(robot, q))
        expected = closed_form.solve(J, 0.8 * e, damping=math.sqrt(damping))
        np.testing.assert_allclose(result.dq, expected.dq, atol=1e-6)
        # and by the normal equations, independently of both
        normal = np.linalg.solve(J.T @ J + damping * np.eye(robot.dof), J.T @ (0.8 * e))
        np.testing.assert_allclose(result.dq, normal, atol=1e-6)
        assert result.comparison is not None
        assert result.comparison.velocity_difference == pytest.approx(0.0, abs=1e-4)


def test_weighted_tasks_without_active_limits_solve_the_normal_equations(robot, rng):
    ik = DiffIK(robot, damping=1e-6)
    q = interior(robot, rng)
    frame = FrameTask(robot.tip_frame, near_target(robot, q, rng, 1e-4), position_cost=[1, 2, 3])
    posture = PostureTask(
        q + rng.uniform(-0.1, 0.1, robot.dof), cost=np.linspace(0.01, 0.1, robot.dof), gain=0.01
    )
    result = ik.step(q, [frame, posture], DT)
    assert result.active_limits == ()
    H = np.zeros((robot.dof, robot.dof))
    g = np.zeros(robot.dof)
    for task in (frame, posture):
        e, J = task.compute_error_and_jacobian(Kinematics(robot, q))
        W = np.diag(task.weights(e.shape[0]))
        H += J.T @ W @ W @ J
        g += J.T @ W @ W @ (task.gain * e)
    expected = np.linalg.solve(H + 1e-6 * np.eye(robot.dof), g)
    np.testing.assert_allclose(result.dq, expected, atol=1e-7)


@pytest.mark.parametrize("solver", [s for s in available_solvers() if s.startswith("qpsolvers:")])
def test_every_qpsolvers_backend_gives_the_same_step(panda, rng, solver):
    q = interior(panda, rng)
    tasks = [
        FrameTask(panda.tip_frame, panda.fk(panda.random(rng))),
        PostureTask(panda.middle(), cost=1e-2),
    ]
    reference = DiffIK(panda, "daqp", compare=False).step(q, tasks, DT)
    result = DiffIK(panda, solver, compare=False).step(q, tasks, DT)
    assert result.solver == solver
    np.testing.assert_allclose(result.dq, reference.dq, atol=1e-5)


# -- what a step returns ----------------------------------------------------------------------


def test_step_result_carries_what_the_service_sends(panda, rng):
    ik = DiffIK(panda)
    q = interior(panda, rng)
    frame = FrameTask(panda.tip_frame, panda.fk(panda.random(rng)), name="reach")
    posture = PostureTask(panda.middle(), cost=1e-2, priority=1)
    result = ik.step(q, [frame, posture], DT)
    np.testing.assert_allclose(result.velocity, result.dq / DT)
    np.testing.assert_allclose(result.q_next, q + result.dq)
    assert result.status == "ok" and result.mode == "weighted"
    assert result.solver == "daqp" and result.solver_status == "solved"
    assert result.iterations is not None and result.iterations >= 0
    assert 0.0 < result.solve_time_us < result.time_us
    assert result.damping == pytest.approx(1e-6)
    # every field under its own name (the step builds the result positionally)
    np.testing.assert_array_equal(result.q, q)
    assert result.dt == DT and result.tolerance == ik.backend.tolerance
    assert result.relaxed_limits == () and result.outside_limits == ()
    assert result.box.limit_names == ("configuration", "velocity")
    assert [item.task for item in result.evaluated] == [frame, posture]
    assert [solve.priority for solve in result.level_solves] == [0]
    # tasks: error before, and the first-order error after
    reach, rest = result.tasks
    assert (reach.name, reach.kind, reach.priority) == ("reach", "frame", 0)
    e, J = frame.compute_error_and_jacobian(Kinematics(panda, q))
    assert reach.error_before == pytest.approx(np.linalg.norm(e))
    assert reach.error_after == pytest.approx(np.linalg.norm(e - J @ result.dq))
    assert rest.error_before == pytest.approx(np.linalg.norm(panda.middle() - q))
    # singularity of the primary (priority 0) tasks
    analysis = analyze(J)
    assert result.singularity.manipulability == pytest.approx(analysis.manipulability)
    assert result.singularity.condition_number == pytest.approx(analysis.condition_number)
    assert result.singularity.damping == result.damping
    # one QP in weighted mode
    (level,) = result.levels
    assert level.freedom == 7 and level.status == "solved"
    # comparison
    comparison = result.comparison
    assert comparison is not None
    pinv = closed_form.solve_prioritized(
        [
            frame.compute_qp_residual(e, J),
            posture.compute_qp_residual(panda.middle() - q, np.eye(7)),
        ],
        damping=math.sqrt(result.damping),
    )
    np.testing.assert_allclose(comparison.pinv.dq, pinv.dq, atol=1e-12)
    np.testing.assert_allclose(comparison.pinv.velocity, pinv.dq / DT, atol=1e-10)
    assert comparison.velocity_difference == pytest.approx(
        np.linalg.norm(result.velocity - comparison.pinv.velocity)
    )
    assert comparison.pinv.task_errors[0] == pytest.approx(np.linalg.norm(e - J @ pinv.dq))
    assert comparison.qp_task_errors == (reach.error_after, rest.error_after)


def test_compare_false_skips_the_comparison(panda, rng):
    q = interior(panda, rng)
    task = FrameTask(panda.tip_frame, near_target(panda, q, rng))
    assert DiffIK(panda, compare=False).step(q, [task], DT).comparison is None
    assert DiffIK(panda).step(q, [task], DT, compare=False).comparison is None
    assert DiffIK(panda, compare=False).step(q, [task], DT, compare=True).comparison is not None


def test_build_returns_the_problem_that_step_solves(panda, rng):
    ik = DiffIK(panda, solver="daqp")
    q = interior(panda, rng)
    tasks = [FrameTask(panda.tip_frame, panda.fk(panda.random(rng))), PostureTask(q, cost=0.1)]
    problem = ik.build(q, tasks, DT)
    result = ik.step(q, tasks, DT)
    from qpik.solvers.backends import make_backend

    again = make_backend("qpsolvers:quadprog").solve(problem)
    assert again.x is not None
    np.testing.assert_allclose(again.x, result.dq, atol=1e-7)
    assert problem.box is not None and problem.box.limit_names == ("configuration", "velocity")
    # the copy does not move with the workspace
    H = problem.H.copy()
    ik.step(panda.random(rng), tasks, DT)
    np.testing.assert_array_equal(problem.H, H)


def test_a_frame_task_converges_under_repeated_steps(robot, rng):
    ik = DiffIK(robot, compare=False)
    q = interior(robot, rng)
    task = FrameTask(robot.tip_frame, robot.fk(q), gain=0.5)
    task.set_target(robot.fk(robot.integrate(q, np.full(robot.dof, 0.05))))
    for _ in range(200):
        result = ik.step(q, [task], DT)
        q = result.q_next
    assert result.tasks[0].error_after < 1e-6


# -- damping ----------------------------------------------------------------------------------


def test_error_adaptive_damping_is_reported_as_used(panda, rng):
    ik = DiffIK(panda, damping=ErrorAdaptiveDamping(scale=1e-2, base=1e-5), compare=False)
    q = interior(panda, rng)
    task = FrameTask(panda.tip_frame, panda.fk(panda.random(rng)), position_cost=2.0, gain=0.5)
    result = ik.step(q, [task, PostureTask(q, cost=0.1, priority=1)], DT)
    e, _ = task.compute_error_and_jacobian(Kinematics(panda, q))
    b = 0.5 * task.weights(6) * e
    assert result.damping == pytest.approx(1e-5 + 1e-2 * b @ b)


def singular_ur5(ur5: Robot) -> np.ndarray:
    """UR5 with the wrist joint 5 at zero: joints 4 and 6 align (a wrist singularity)."""
    q = np.array([0.3, -1.2, 1.4, -0.9, 0.0, 0.5])
    return q


def test_singular_value_damping_follows_the_closed_form_rule(ur5, rng):
    rule = AdaptiveDamping(epsilon=0.1, lambda_max=0.05)
    ik = DiffIK(ur5, damping=rule, compare=True)  # a closed-form rule is accepted as is
    assert isinstance(ik.damping, SingularValueDamping)
    q = singular_ur5(ur5)
    task = FrameTask(ur5.tip_frame, near_target(ur5, q, rng, 1e-2))
    result = ik.step(q, [task], DT)
    _, J = task.compute_error_and_jacobian(Kinematics(ur5, q))
    sigma_min = np.linalg.svd(J, compute_uv=False)[-1]
    assert sigma_min < 1e-6
    assert result.damping == pytest.approx(rule.damping(sigma_min) ** 2)
    assert result.singularity.sigma_min == pytest.approx(sigma_min, abs=1e-9)
    assert result.singularity.condition_number > 1e6
    # Away from the singularity the rule gives no damping (only the floor).
    q_far = q.copy()
    q_far[4] = 1.2
    assert ik.step(q_far, [task], DT).damping == pytest.approx(1e-9)


def test_near_a_singularity_the_qp_step_stays_bounded(ur5, rng):
    q = singular_ur5(ur5)
    q[4] = 1e-4
    task = FrameTask(ur5.tip_frame, near_target(ur5, q, rng, 5e-2))
    undamped = DiffIK(ur5, limits=[], damping=0.0).step(q, [task], DT)
    limited = DiffIK(ur5, damping=0.0).step(q, [task], DT)
    assert np.max(np.abs(undamped.velocity)) > 10 * np.max(ur5.velocity_limit)
    assert np.all(np.abs(limited.velocity) <= ur5.velocity_limit * (1 + 1e-6))
    assert limited.comparison is not None and limited.comparison.pinv.limit_violations


@pytest.mark.parametrize("value", [-1.0, "large", None])
def test_bad_damping_raises_invalid_input(panda, value):
    from qpik.robots import InvalidInput

    with pytest.raises(InvalidInput) as info:
        DiffIK(panda, damping=value)
    assert info.value.field == "damping"


# -- failure is a typed error carrying the problem ----------------------------------------------


def test_a_solver_stopped_early_is_answered_by_the_exact_fallback(panda, rng):
    ik = DiffIK(panda, "osqp", solver_options={"max_iter": 1, "eps_abs": 1e-14, "eps_rel": 1e-14})
    q = interior(panda, rng)
    task = FrameTask(panda.tip_frame, panda.fk(panda.random(rng)))
    result = ik.step(q, [task], DT)
    assert result.solver_status == "maximum iterations reached -> daqp: solved"
    exact = DiffIK(panda, "daqp").step(q, [task], DT)
    np.testing.assert_allclose(result.velocity, exact.velocity, atol=1e-9)


@pytest.mark.parametrize("solver", ["daqp", "proxqp", "osqp"])
def test_a_huge_damping_holds_the_arm_still(panda, rng, solver):
    # lambda = 1e200 is a feasible, strictly convex QP whose answer is dq = 0 (to 1e-200).
    task = FrameTask(panda.tip_frame, panda.fk(panda.random(rng)))
    result = DiffIK(panda, solver, damping=1e200).step(panda.middle(), [task], DT)
    np.testing.assert_allclose(result.velocity, 0.0, atol=1e-12)


def test_solver_failure_raises_no_solution_with_the_problem_and_status(panda, rng):
    # A cost of 1e200 squares past the largest float: H is not finite, no backend takes it.
    ik = DiffIK(panda, "osqp")
    q = interior(panda, rng)
    task = FrameTask(panda.tip_frame, panda.fk(panda.random(rng)), position_cost=1e200)
    with pytest.raises(NoSolution) as info:
        ik.step(q, [task], DT)
    error = info.value
    assert error.code == "infeasible"
    assert "-> daqp" in error.status and "-> proxqp" in error.status  # every fallback tried
    assert error.problem is not None and error.problem.H.shape == (7, 7)
    assert error.problem.lower is not None
    np.testing.assert_allclose(
        error.problem.upper, np.minimum(0.95 * (panda.upper - q), panda.velocity_limit * DT)
    )


def test_a_robot_without_limits_configured_still_steps(panda, rng):
    ik = DiffIK(panda, limits=[], compare=False)
    q = interior(panda, rng)
    result = ik.step(q, [FrameTask(panda.tip_frame, panda.fk(panda.random(rng)))], DT)
    assert result.active_limits == ()
    assert result.box.limit_names == ()


def test_limits_can_change_per_step(panda, rng):
    ik = DiffIK(panda, compare=False)
    q = interior(panda, rng)
    task = FrameTask(panda.tip_frame, panda.fk(panda.random(rng)))
    slow = ik.step(q, [task], DT, limits=[ConfigurationLimit(panda), VelocityLimit(panda, 0.1)])
    assert np.max(np.abs(slow.velocity)) <= 0.1 + 1e-9
    fast = ik.step(q, [task], DT)
    assert np.max(np.abs(fast.velocity)) > 0.1
