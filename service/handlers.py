"""One function per endpoint: a checked request dict in, a reply dict out, no transport.

Each handler takes the robot, the request body and its deadline
(``time.perf_counter()`` [s]; only ``ik`` runs long enough to use it, the
dispatcher checks it before any handler starts), parses its request with
:mod:`qpik.service.requests`, calls the library, and returns plain
JSON-ready values (lists of floats, ``None`` for an infinity). Errors are the
library's own exceptions; the dispatcher turns them into error replies. The
worker and the in-process tests call the very same functions.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from qpik.robots import Robot, analyze
from qpik.robots.errors import QpikError
from qpik.robots.robot import Reference
from qpik.robots.statics import joint_torques
from qpik.solvers import (
    DeadlineExceeded,
    IKSolution,
    StepResult,
    iterative_ik,
    kernel,
    solve_ik,
)
from qpik.solvers.backends import DEFAULT_SOLVER

from .codec import finite_or_none, pose_to_json
from .replies import distances_to_json, ik_to_json, step_to_json
from .requests import parse_empty, parse_fk, parse_jacobian, parse_statics
from .requests.distances import parse_distances
from .requests.ik import IkRequest, parse_ik
from .requests.step import StepRequest, parse_step
from .served_robot import ServedRobot


def robot_info(robot: Robot) -> dict[str, Any]:
    """Return the ``info`` reply of ``robot`` (``null`` for a missing limit)."""
    joints = [
        {
            "name": name,
            "lower": finite_or_none(lower),
            "upper": finite_or_none(upper),
            "max_velocity": finite_or_none(velocity),
        }
        for name, lower, upper, velocity in zip(
            robot.joint_names,
            robot.lower.tolist(),
            robot.upper.tolist(),
            robot.velocity_limit.tolist(),
            strict=True,
        )
    ]
    return {
        "name": robot.name,
        "dof": robot.dof,
        "joints": joints,
        "frames": list(robot.frames),
        "tip_frame": robot.tip_frame,
        "base_frame": robot.base_frame,
        "backend": robot.backend,
        # What a default step or ik request on this robot runs on (qpik.solvers.kernel).
        "kernel": kernel.choose(None, robot, DEFAULT_SOLVER),
        "collision": collision_model(robot),
    }


def collision_model(robot: Robot) -> dict[str, Any] | None:
    """Return ``info.collision``: each collision geometry and the pair counts; None without any.

    From :meth:`Robot.collision_shapes <qpik.robots.Robot.collision_shapes>` and
    :meth:`Robot.collision_pair_counts <qpik.robots.Robot.collision_pair_counts>`,
    by their fields' names.
    """
    try:
        shapes = robot.collision_shapes()
        counts = robot.collision_pair_counts()
    except QpikError:  # no collision geometry (ModelError): the rest of info stands
        return None
    return {
        "shapes": [{**shape._asdict(), "size": list(shape.size)} for shape in shapes],
        "pairs": counts._asdict(),
    }


def robots(served: list[ServedRobot], body: dict[str, Any]) -> dict[str, Any]:
    """``<prefix>/robots``: ``{"robots": [info, ...]}``, sorted by name."""
    parse_empty(body)
    return {"robots": [robot_info(s.robot) for s in sorted(served, key=lambda s: s.name)]}


def info(served: ServedRobot, body: dict[str, Any], deadline: float) -> dict[str, Any]:
    """``<prefix>/<robot>/info``: names, joint limits and frames of the robot."""
    parse_empty(body)
    return robot_info(served.robot)


def fk(served: ServedRobot, body: dict[str, Any], deadline: float) -> dict[str, Any]:
    """``fk``: ``{"poses": {frame: pose}}``, each pose in the base frame [m]."""
    robot = served.robot
    request = parse_fk(robot, body)
    # q and the frames are checked: the robot's unchecked kinematics, read before the next call.
    return {
        "poses": {
            frame: pose_to_json(robot.unchecked_pose(request.q, robot.frame_id(frame)))
            for frame in request.frames
        }
    }


def jacobian(served: ServedRobot, body: dict[str, Any], deadline: float) -> dict[str, Any]:
    """``jacobian``: ``J`` (rows linear then angular) and its singularity analysis.

    ``manipulability = prod(sigma_i)`` (Yoshikawa's ``sqrt(det(J J^T))``),
    ``condition_number = sigma_max / sigma_min`` (``null`` when infinite).
    """
    request = parse_jacobian(served.robot, body)
    J = _jacobian(served.robot, request.q, request.frame, request.reference)
    analysis = analyze(J)
    return {
        "jacobian": J.tolist(),
        "singular_values": analysis.singular_values.tolist(),
        "rank": analysis.rank,
        "manipulability": analysis.manipulability,
        "condition_number": finite_or_none(analysis.condition_number),
    }


def statics(served: ServedRobot, body: dict[str, Any], deadline: float) -> dict[str, Any]:
    """``statics``: ``tau = J^T [f; n]`` [N m or N], ``J`` of ``frame`` in ``reference``."""
    request = parse_statics(served.robot, body)
    J = _jacobian(served.robot, request.q, request.frame, request.reference)
    return {"tau": joint_torques(J, request.wrench).tolist()}


def _jacobian(robot: Robot, q: np.ndarray, frame: str, reference: Reference) -> np.ndarray:
    """``robot.jacobian`` for a request's checked ``q`` and ``frame`` (no second check).

    The array may be the robot's workspace: it is read before the robot is used again.
    """
    _, J = robot.unchecked_jacobian_and_pose(
        q, robot.frame_id(frame), robot.check_reference(reference)
    )
    return J


def distances(served: ServedRobot, body: dict[str, Any], deadline: float) -> dict[str, Any]:
    """``distances``: :meth:`Robot.distances <qpik.robots.Robot.distances>`, least first at the top.

    The obstacle set is read through the robot's cache, and the collision backend
    keeps its objects per set of shapes, so a scene sent again costs neither again.
    """
    robot = served.robot
    request = parse_distances(robot, body, served.obstacles)
    # Every argument is checked: the robot's unchecked entry, no second check.
    pairs = robot.unchecked_distances(
        request.q, request.obstacles, request.self_collision, request.max_distance
    )
    return distances_to_json(pairs)


def step(served: ServedRobot, body: dict[str, Any], deadline: float) -> dict[str, Any]:
    """``step``: one :meth:`DiffIK.step <qpik.solvers.DiffIK.step>`, with its diagnostics."""
    request = parse_step(served.robot, body, served.tasks, served.obstacles)
    return step_to_json(solve_step(served, request))


def solve_step(served: ServedRobot, request: StepRequest) -> StepResult:
    """Solve a checked ``step`` request with the robot's ``DiffIK`` for its solver.

    The robot's ``DiffIK`` for the requested solver is kept between requests
    (its QP workspaces and warm starts), and so are the tasks built from the
    same fields (:class:`~qpik.service.requests.step.TaskCache`), and the
    collision limits built for the same scene
    (:class:`~qpik.service.requests.collision.CollisionLimitCache`); the request's
    damping rule and targets are set on them before each step, so no setting
    of one request outlives it. A collision limit joins the request's limits
    (the default ones when it gives none).
    """
    ik = served.diff_ik(request.solver)
    ik.damping = request.damping
    limits = request.limits
    if request.collision is not None:
        collision = served.collision_limits.get(served.robot, request.collision)
        limits = (*(ik.limits if limits is None else limits), collision)
    return ik.step(
        request.q,
        request.tasks,
        request.dt,
        limits=limits,
        velocity_previous=request.velocity_previous,
        mode=request.mode,  # type: ignore[arg-type]
        compare=request.compare,
    )


def ik(served: ServedRobot, body: dict[str, Any], deadline: float) -> dict[str, Any]:
    """``ik``: position IK of one target (a pose or a position), or of a batch sharing one budget.

    The budget is what is left of the request's deadline (``timeout_ms`` after
    the worker received it, so time spent waiting for the robot counts).
    """
    request = parse_ik(served.robot, body, served.obstacles)
    results = []
    count = len(request.targets)
    for index, target in enumerate(request.targets):
        left_ms = (deadline - time.perf_counter()) * 1e3
        if left_ms <= 0.0:
            raise DeadlineExceeded(
                f"timeout_ms: the budget of {request.timeout_ms:g} ms ran out after "
                f"{index} of {count} targets",
                field="timeout_ms",
            )
        results.append(solve_one(served.robot, request, target, left_ms / (count - index)))
    if request.batch:
        return {"results": results}
    return results[0]


def solve_one(robot: Robot, request: IkRequest, target: Any, budget_ms: float) -> dict[str, Any]:
    """Solve one target of an ``ik`` request within ``budget_ms`` [ms].

    The library judges ``success`` against the request's two tolerances (the
    position's alone for a position target).
    """
    tolerance = request.tolerance
    solution: IKSolution
    if request.method == "qp":
        collision = request.collision
        avoid: dict[str, Any] = {}
        if collision is not None:
            avoid = {
                "obstacles": collision.obstacles,
                "self_collision": collision.self_collision,
                "minimum_distance": collision.minimum_distance,
            }
        solution = solve_ik(
            robot,
            target,
            frame=request.frame,
            seed=request.seed,
            tolerance=tolerance,
            timeout_ms=budget_ms,
            solver=request.solver or DEFAULT_SOLVER,
            **avoid,
        )
    else:
        solution = iterative_ik(
            robot,
            target,
            frame=request.frame,
            seed=request.seed,
            method=request.method,  # type: ignore[arg-type]
            tolerance=tolerance,
            timeout_ms=budget_ms,
            restarts=None,
        )
    return ik_to_json(solution)


def fault(served: ServedRobot, body: dict[str, Any], deadline: float) -> dict[str, Any]:
    """``fault`` (only with ``qpik serve --debug-fault``): raise, to exercise the error path."""
    raise RuntimeError(f"deliberate fault on {served.name!r} (qpik serve --debug-fault)")
