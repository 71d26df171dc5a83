"""The solvers on the MuJoCo backend: the same steps as on Pinocchio, and mink's own answer."""

from __future__ import annotations

import mink
import numpy as np
import pytest
from qpik.robots import available, load, mujoco_model
from qpik.solvers import DiffIK, FrameTask, PostureTask

DT = 0.01
DAMPING = 1e-6
OFFSET = 1e-6  # [rad]: the two formulations differ by O(offset) relative (1e-5: 1e-4)


def near_target(robot, rng, offset):
    q = robot.random(rng)
    q = np.clip(q, robot.lower + 0.2, robot.upper - 0.2)
    return q, robot.fk(q + rng.uniform(-offset, offset, robot.dof))


@pytest.mark.parametrize("name", available())
def test_steps_agree_across_backends(name, rng):
    pinocchio, mujoco = load(name), load(name, backend="mujoco")
    ik_pin, ik_mj = DiffIK(pinocchio, damping=DAMPING), DiffIK(mujoco, damping=DAMPING)
    for _ in range(10):
        q = pinocchio.random(rng)
        target = pinocchio.fk(pinocchio.random(rng))  # far: limits become active
        tasks = [
            FrameTask(pinocchio.tip_frame, target, position_cost=1.0, orientation_cost=0.5),
            PostureTask(pinocchio.middle(), cost=1e-2, priority=1),
        ]
        for mode in ("weighted", "strict"):
            a = ik_pin.step(q, tasks, DT, mode=mode)
            b = ik_mj.step(q, tasks, DT, mode=mode)
            np.testing.assert_allclose(b.velocity, a.velocity, atol=1e-7, rtol=1e-7)
            assert [(x.joint, x.limit, x.side) for x in a.active_limits] == [
                (x.joint, x.limit, x.side) for x in b.active_limits
            ]


@pytest.mark.parametrize("name", available())
def test_weighted_qp_equals_mink_solve_ik(name, rng):
    """mink's solve_ik on the MuJoCo model and qpik's weighted QP, the same problem.

    The two pose errors differ only at second order (qpik: position error and
    log3 in base axes; mink: the SE(3) log in the tip frame): their relative gap
    shrinks with the offset (measured: 1e-4 at 1e-5 rad, 3e-6 at 1e-6 rad, 4e-8
    at 1e-7 rad), so targets lie 1e-6 rad of joint motion away and the answers
    must agree to 1e-5.
    """
    robot = load(name, backend="mujoco")
    model = mujoco_model(load(name))
    configuration = mink.Configuration(model)
    frame_task = mink.FrameTask(robot.tip_frame, "site", position_cost=1.0, orientation_cost=1.0)
    posture_task = mink.PostureTask(model, cost=1e-2)
    limits = [
        mink.ConfigurationLimit(model, gain=0.95),
        mink.VelocityLimit(model, dict(zip(robot.joint_names, robot.velocity_limit, strict=True))),
    ]
    ik = DiffIK(robot, solver="daqp", damping=DAMPING)
    configuration.update(robot.neutral())
    world_base = configuration.get_transform_frame_to_world(robot.base_frame, "body").as_matrix()
    for _ in range(20):
        q, target = near_target(robot, rng, OFFSET)
        posture = q + rng.uniform(-1e-3, 1e-3, robot.dof)
        configuration.update(q)
        frame_task.set_target(mink.SE3.from_matrix(world_base @ target))
        posture_task.set_target(posture)
        theirs = mink.solve_ik(
            configuration, [frame_task, posture_task], DT, "daqp", damping=DAMPING, limits=limits
        )
        ours = ik.step(
            q,
            [
                FrameTask(robot.tip_frame, target, position_cost=1.0, orientation_cost=1.0),
                PostureTask(posture, cost=1e-2),
            ],
            DT,
        ).velocity
        scale = max(np.max(np.abs(theirs)), 1e-12)
        assert np.max(np.abs(ours - theirs)) / scale < 1e-5
