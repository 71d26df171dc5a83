"""Tasks: each error's Jacobian against finite differences, the QP terms, and input checks."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from qpik.robots import InvalidInput, Robot, UnknownFrame
from qpik.solvers import DiffIK, pose_error, secondary
from qpik.solvers.kinematics import Kinematics
from qpik.solvers.tasks import (
    FrameTask,
    JointLimitTask,
    ManipulabilityTask,
    PostureTask,
    RelativeFrameTask,
    Task,
)
from qpik.solvers.tasks.manipulability_task import manipulability_and_gradient

N_CONFIGURATIONS = 3
STEP = 1e-6


def finite_difference(robot: Robot, task: Task, q: np.ndarray, h: float = STEP) -> np.ndarray:
    """``-de/dq`` by central differences of the task error along ``robot.integrate``."""
    columns = []
    for j in range(robot.dof):
        dq = np.zeros(robot.dof)
        dq[j] = h
        e_plus = task.compute_error(Kinematics(robot, robot.integrate(q, dq)))
        e_minus = task.compute_error(Kinematics(robot, robot.integrate(q, -dq)))
        columns.append(-(e_plus - e_minus) / (2 * h))
    return np.column_stack(columns)


def interior(robot: Robot, rng: np.random.Generator) -> np.ndarray:
    """A configuration at least 5 % of each range away from the limits."""
    span = np.where(np.isfinite(robot.upper - robot.lower), robot.upper - robot.lower, 2 * np.pi)
    lower = np.where(np.isfinite(robot.lower), robot.lower, -np.pi) + 0.05 * span
    return lower + rng.uniform(0.0, 0.9, robot.dof) * span


def middle_frame(robot: Robot) -> str:
    """A frame part-way along the chain (moved by some joints, not all)."""
    return robot.frames[len(robot.frames) // 2]


def random_target(robot: Robot, rng: np.random.Generator, frame: str | None = None) -> np.ndarray:
    return robot.fk(robot.random(rng), frame)


# -- Jacobians against finite differences, every robot and backend ---------------------------


def test_frame_task_error_is_pose_error_and_jacobian_is_its_derivative(robot, rng):
    for _ in range(N_CONFIGURATIONS):
        q = interior(robot, rng)
        target = random_target(robot, rng)
        task = FrameTask(robot.tip_frame, target)
        error, jacobian = task.compute_error_and_jacobian(Kinematics(robot, q))
        np.testing.assert_allclose(error, pose_error(robot.fk(q), target), atol=1e-12)
        np.testing.assert_allclose(jacobian, finite_difference(robot, task, q), atol=1e-6)


def test_frame_task_jacobian_at_the_target_is_the_geometric_jacobian(robot, rng):
    q = interior(robot, rng)
    task = FrameTask(robot.tip_frame, robot.fk(q))
    _, jacobian = task.compute_error_and_jacobian(Kinematics(robot, q))
    np.testing.assert_allclose(jacobian, robot.jacobian(q), atol=1e-12)


def test_relative_frame_task_jacobian_is_the_derivative_of_its_error(robot, rng):
    root = middle_frame(robot)
    for _ in range(N_CONFIGURATIONS):
        q = interior(robot, rng)
        q_target = robot.random(rng)
        target = np.linalg.inv(robot.fk(q_target, root)) @ robot.fk(q_target)
        task = RelativeFrameTask(robot.tip_frame, root, target)
        error, jacobian = task.compute_error_and_jacobian(Kinematics(robot, q))
        relative = np.linalg.inv(robot.fk(q, root)) @ robot.fk(q)
        np.testing.assert_allclose(error, pose_error(relative, target), atol=1e-12)
        np.testing.assert_allclose(jacobian, finite_difference(robot, task, q), atol=1e-6)


def test_relative_frame_task_with_a_fixed_root_is_a_frame_task(panda, rng):
    q = panda.random(rng)
    target = random_target(panda, rng)
    base = RelativeFrameTask(panda.tip_frame, panda.base_frame, target)
    plain = FrameTask(panda.tip_frame, target)
    e1, J1 = base.compute_error_and_jacobian(Kinematics(panda, q))
    e2, J2 = plain.compute_error_and_jacobian(Kinematics(panda, q))
    np.testing.assert_allclose(e1, e2, atol=1e-12)
    np.testing.assert_allclose(J1, J2, atol=1e-12)


def test_posture_task_error_and_jacobian(robot, rng):
    q, target = robot.random(rng), robot.random(rng)
    task = PostureTask(target, cost=0.5)
    error, jacobian = task.compute_error_and_jacobian(Kinematics(robot, q))
    np.testing.assert_allclose(error, target - q)
    np.testing.assert_allclose(jacobian, finite_difference(robot, task, q), atol=1e-8)


def test_joint_limit_task_is_silent_inside_and_pushes_back_in_the_bands(panda):
    task = JointLimitTask(margin=0.1)
    span = panda.upper - panda.lower
    q = panda.middle()
    error, jacobian = task.compute_error_and_jacobian(Kinematics(panda, q))
    assert not error.any() and not jacobian.any()
    q_near = q.copy()
    q_near[0] = panda.upper[0] - 0.02 * span[0]  # inside the upper band
    q_near[3] = panda.lower[3] + 0.05 * span[3]  # inside the lower band
    error, jacobian = task.compute_error_and_jacobian(Kinematics(panda, q_near))
    assert error[0] == pytest.approx(-0.08 * span[0])
    assert error[3] == pytest.approx(0.05 * span[3])
    assert np.count_nonzero(error) == 2
    np.testing.assert_array_equal(np.diag(jacobian), [1, 0, 0, 1, 0, 0, 0])
    np.testing.assert_allclose(jacobian, finite_difference(panda, task, q_near), atol=1e-8)


def test_manipulability_gradient_matches_finite_differences_of_sqrt_det(robot, rng):
    for _ in range(N_CONFIGURATIONS):
        q = interior(robot, rng)
        task = ManipulabilityTask(robot.tip_frame, target=1e3, one_sided=False)
        w, gradient = task.manipulability(Kinematics(robot, q))
        J = robot.jacobian(q)
        expected = np.sqrt(np.linalg.det(J @ J.T)) if robot.dof >= 6 else None
        if expected is not None:
            assert w == pytest.approx(expected, rel=1e-9)
        # Independent: central differences of prod(sigma) along the manifold.
        numerical = secondary.manipulability_gradient(
            robot, q, robot.tip_frame, step=secondary.MANIPULABILITY_STEP
        )
        np.testing.assert_allclose(gradient, numerical, atol=1e-7)
        # and the library's gradient is this very code
        np.testing.assert_array_equal(
            gradient, secondary.manipulability_gradient(robot, q, robot.tip_frame)
        )
        error, jacobian = task.compute_error_and_jacobian(Kinematics(robot, q))
        np.testing.assert_allclose(error, [1e3 - w])
        np.testing.assert_allclose(jacobian, finite_difference(robot, task, q), atol=1e-6)


def test_manipulability_of_the_position_rows(panda, rng):
    q = interior(panda, rng)
    task = ManipulabilityTask(panda.tip_frame, target=1.0, part="position", one_sided=False)
    w, gradient = task.manipulability(Kinematics(panda, q))
    J = panda.jacobian(q)[:3]
    assert w == pytest.approx(np.sqrt(np.linalg.det(J @ J.T)), rel=1e-9)
    np.testing.assert_allclose(gradient[None, :], finite_difference(panda, task, q), atol=1e-6)


def test_manipulability_gradient_is_defined_at_a_singularity():
    # d sigma_k = u_k^T dJ v_k: with J = diag(2, 0), w = 0 and dw = 2 * dJ[1, 1].
    J = np.diag([2.0, 0.0])
    dJ = np.zeros((1, 2, 2))
    dJ[0, 1, 1] = 1.0
    w, gradient = manipulability_and_gradient(J, dJ)
    assert w == 0.0
    np.testing.assert_allclose(gradient, [2.0])


def test_one_sided_manipulability_task_is_silent_above_its_target(panda, rng):
    q = interior(panda, rng)
    w, _ = ManipulabilityTask(panda.tip_frame, 1.0).manipulability(Kinematics(panda, q))
    above = ManipulabilityTask(panda.tip_frame, target=w / 2)
    error, jacobian = above.compute_error_and_jacobian(Kinematics(panda, q))
    assert not error.any() and not jacobian.any()
    below = ManipulabilityTask(panda.tip_frame, target=2 * w)
    error, jacobian = below.compute_error_and_jacobian(Kinematics(panda, q))
    assert error[0] == pytest.approx(w) and np.any(jacobian)


def test_a_manipulability_step_raises_the_manipulability(panda, rng):
    ik = DiffIK(panda, limits=[], compare=False)
    q = interior(panda, rng)
    task = ManipulabilityTask(panda.tip_frame, target=10.0, gain=0.01)
    w0, _ = task.manipulability(Kinematics(panda, q))
    result = ik.step(q, [task], dt=0.01)
    w1, _ = task.manipulability(Kinematics(panda, result.q_next))
    assert w1 > w0


# -- the QP terms derived in the base class --------------------------------------------------


def every_task(robot: Robot, rng: np.random.Generator) -> list[Task]:
    return [
        FrameTask(robot.tip_frame, random_target(robot, rng), position_cost=[1, 2, 3], gain=0.7),
        RelativeFrameTask(robot.tip_frame, middle_frame(robot), np.eye(4), orientation_cost=0.2),
        PostureTask(robot.random(rng), cost=rng.uniform(0.1, 1.0, robot.dof), gain=0.5),
        PostureTask(robot.random(rng), cost=0.3),
        JointLimitTask(cost=2.0, margin=0.5),
        ManipulabilityTask(robot.tip_frame, target=1e3, cost=0.5),
    ]


def test_objective_is_the_expanded_weighted_residual(panda, rng):
    q = panda.random(rng)
    for task in every_task(panda, rng):
        kinematics = Kinematics(panda, q)
        error, jacobian = task.compute_error_and_jacobian(kinematics)
        W = np.diag(task.weights(error.shape[0]))
        A, b = task.compute_qp_residual(error, jacobian)
        H, c = A.T @ A, -(A.T @ b)  # the step's objective of the task (StepWorkspace.fill)
        for _ in range(3):
            dq = rng.normal(size=7)
            residual = W @ (jacobian @ dq - task.gain * error)
            constant = 0.5 * np.sum((W @ (task.gain * error)) ** 2)
            assert 0.5 * dq @ H @ dq + c @ dq + constant == pytest.approx(
                0.5 * residual @ residual, rel=1e-10, abs=1e-12
            )


def test_a_position_only_task_ignores_orientation(panda, rng):
    q = panda.random(rng)
    target = panda.fk(panda.random(rng))
    position_only = FrameTask(panda.tip_frame, target, orientation_cost=0.0)
    error, jacobian = position_only.compute_error_and_jacobian(Kinematics(panda, q))
    A, b = position_only.compute_qp_residual(error, jacobian)
    assert not A[3:].any() and not b[3:].any()
    np.testing.assert_allclose(A[:3], panda.jacobian(q)[:3], atol=1e-12)
    result = DiffIK(panda, limits=[], damping=0.0, compare=False).step(q, [position_only], dt=1.0)
    (report,) = result.tasks
    assert report.error_before == pytest.approx(np.linalg.norm(error[:3]))
    assert report.error_after < 1e-6 * report.error_before


def test_cost_and_gain_setters_validate_and_refresh(panda, rng):
    task = FrameTask(panda.tip_frame, np.eye(4))
    task.gain = 0.5
    task.cost = np.arange(6.0)
    error, jacobian = rng.normal(size=6), rng.normal(size=(6, 7))
    A, b = task.compute_qp_residual(error, jacobian)
    np.testing.assert_allclose(A, np.arange(6.0)[:, None] * jacobian)
    np.testing.assert_allclose(b, 0.5 * np.arange(6.0) * error)
    with pytest.raises(InvalidInput, match="gain"):
        task.gain = 1.5
    with pytest.raises(InvalidInput, match="cost"):
        task.cost = [1.0, 2.0]


# -- input checks ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("build", "field"),
    [
        (lambda: FrameTask("tip", np.eye(3)), "target"),
        (lambda: FrameTask("tip", np.full((4, 4), np.nan)), "target"),
        (lambda: FrameTask("tip", 2 * np.eye(4)), "target"),
        (lambda: FrameTask("tip", np.eye(4), position_cost=-1.0), "position_cost"),
        (lambda: FrameTask("tip", np.eye(4), orientation_cost=[1.0, 2.0]), "orientation_cost"),
        (lambda: FrameTask("tip", np.eye(4), gain=2.0), "gain"),
        (lambda: FrameTask("tip", np.eye(4), priority=-1), "priority"),
        (lambda: FrameTask("tip", np.eye(4), priority=True), "priority"),
        (lambda: FrameTask("tip", np.eye(4), priority=0.5), "priority"),
        (lambda: FrameTask("", np.eye(4)), "frame"),
        (lambda: FrameTask(3, np.eye(4)), "frame"),
        (lambda: FrameTask("tip", np.eye(4), name=5), "name"),
        (lambda: RelativeFrameTask("a", None, np.eye(4)), "root"),
        (lambda: PostureTask([0.0, np.inf]), "target"),
        (lambda: PostureTask([0.0, 1.0], cost=[-1.0, 1.0]), "cost"),
        (lambda: PostureTask([0.0], gain=-0.1), "gain"),
        (lambda: JointLimitTask(margin=0.0), "margin"),
        (lambda: JointLimitTask(margin=0.7), "margin"),
        (lambda: ManipulabilityTask("tip", target=0.0), "target"),
        (lambda: ManipulabilityTask("tip", target=1.0, part="wrist"), "part"),
    ],
)
def test_constructors_raise_invalid_input_naming_the_field(build, field):
    with pytest.raises(InvalidInput) as info:
        build()
    assert info.value.field == field
    assert info.value.code == "invalid_request"
    assert info.value.message.startswith(f"{field}: expected")


def test_unknown_frames_and_sizes_are_reported_at_step_time_with_the_task_index(panda):
    ik = DiffIK(panda)
    q = panda.middle()
    with pytest.raises(UnknownFrame) as info:
        ik.step(q, [PostureTask(q), FrameTask("no_such_frame", np.eye(4))], 0.01)
    assert info.value.field == "tasks[1].frame"
    assert info.value.code == "unknown_frame"
    assert "no_such_frame" in info.value.message
    with pytest.raises(UnknownFrame) as info:
        ik.step(q, [RelativeFrameTask(panda.tip_frame, "nope", np.eye(4))], 0.01)
    assert info.value.field == "tasks[0].root"
    with pytest.raises(InvalidInput) as info:
        ik.step(q, [PostureTask(np.zeros(3))], 0.01)
    assert info.value.field == "tasks[0].target"
    assert "7 finite floats" in info.value.message
    with pytest.raises(InvalidInput) as info:
        ik.step(q, [PostureTask(q, cost=np.ones(3))], 0.01)
    assert info.value.field == "tasks[0].cost"


def test_tasks_have_kind_name_and_priority(panda):
    task = FrameTask(panda.tip_frame, np.eye(4), priority=2, name="reach")
    assert (task.kind, task.name, task.priority) == ("frame", "reach", 2)
    assert PostureTask(np.zeros(7)).name == "posture"
    assert "priority=2" in repr(task)


def test_frame_task_set_target_replaces_and_checks(panda):
    task = FrameTask(panda.tip_frame, np.eye(4))
    target = panda.fk(panda.middle())
    task.set_target(target)
    error = task.compute_error(Kinematics(panda, panda.middle()))
    np.testing.assert_allclose(error, 0.0, atol=1e-12)
    with pytest.raises(InvalidInput, match="target"):
        task.set_target(np.zeros((4, 4)))
    assert pin.log3(task.target[:3, :3]) is not None


@pytest.mark.parametrize("kind", ["frame", "relative_frame"])
def test_set_target_keeps_a_checked_copy_of_any_pose(panda, rng, kind):
    def build() -> FrameTask | RelativeFrameTask:
        if kind == "frame":
            return FrameTask(panda.tip_frame, np.eye(4))
        return RelativeFrameTask(panda.tip_frame, panda.base_frame, np.eye(4))

    task = build()
    target = panda.fk(panda.random(rng))
    task.set_target(target)
    assert task.target is not target  # a copy the task owns
    np.testing.assert_array_equal(task.target, target)
    for bad in (np.zeros((4, 4)).tolist(), np.eye(3), np.eye(4, dtype=np.float32) * 2):
        with pytest.raises(InvalidInput) as info:
            task.set_target(bad)
        assert info.value.field == "target"
    task.set_target(np.eye(4).tolist())  # a good list: checked, converted
    np.testing.assert_array_equal(task.target, np.eye(4))


def test_each_task_s_fused_evaluation_is_its_error_and_its_jacobian(robot, rng):
    tasks = [
        FrameTask(robot.tip_frame, random_target(robot, rng), position_cost=[1, 2, 3]),
        RelativeFrameTask(robot.tip_frame, middle_frame(robot), random_target(robot, rng)),
        PostureTask(robot.random(rng), cost=0.3),
        JointLimitTask(cost=2.0, margin=0.5),
        ManipulabilityTask(robot.tip_frame, target=1e3, cost=0.5),
        ManipulabilityTask(robot.tip_frame, target=1e-9, part="position"),  # silent
    ]
    for _ in range(3):
        q = robot.random(rng)
        for task in tasks:
            error, jacobian = task.compute_error_and_jacobian(Kinematics(robot, q))
            kinematics = Kinematics(robot, q)
            scale = max(1.0, float(np.max(np.abs(error))))
            np.testing.assert_allclose(
                task.compute_error(kinematics), error, rtol=0, atol=1e-12 * scale
            )
            scale = max(1.0, float(np.max(np.abs(jacobian))))
            np.testing.assert_allclose(
                task.compute_jacobian(kinematics), jacobian, rtol=0, atol=1e-12 * scale
            )


def test_the_fast_pose_check_accepts_and_rejects_what_as_transform_does(rng):
    from qpik.robots.validation import as_transform
    from qpik.solvers.checks import as_pose

    candidates = []
    for _ in range(50):
        T = np.eye(4)
        T[:3, :3] = pin.exp3(rng.normal(size=3))
        T[:3, 3] = rng.normal(size=3)
        candidates.append(T)
        for scale in (1e-7, 1e-5):  # inside and outside the 1e-6 rotation tolerance
            noisy = T.copy()
            noisy[:3, :3] += scale * rng.normal(size=(3, 3))
            candidates.append(noisy)
        flipped = T.copy()
        flipped[:3, 0] *= -1.0  # det -1
        candidates.append(flipped)
    candidates += [np.eye(4).tolist(), np.eye(4, dtype=np.float32), np.eye(3)]
    for T in candidates:
        try:
            expected = as_transform(T, "target")
        except InvalidInput as exc:
            with pytest.raises(InvalidInput) as info:
                as_pose(T, "target")
            assert info.value.message == exc.message
        else:
            np.testing.assert_array_equal(as_pose(T, "target"), expected)
