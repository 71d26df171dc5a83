r"""``solve_ik``: position IK by iterated QP steps, with random restarts in a time budget.

Each iteration is the QP of one :class:`~qpik.solvers.DiffIK` step toward the
target pose with ``dt = 1``, built from the same parts (run without the
per-step reports, which IK does not read): a
:class:`~qpik.solvers.tasks.FrameTask` of gain 1 (a
Gauss-Newton step on ``e = [p_t - p; log3(R_t R^T)]`` with its exact Jacobian),
Levenberg-Marquardt damping ``lambda = lambda_0 + mu ||e||^2`` (strong far from
the target, vanishing at it, so the last iterations converge quadratically),
the position limits with gain 1 (every iterate stays within them) and a
trust region ``|dq_i| <= max_step``. An attempt that stops making progress is
abandoned for a random configuration within the limits, until the budget runs
out; the best iterate is returned either way.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from qpik.robots import Robot
from qpik.robots.errors import InvalidInput

from .backends import DEFAULT_SOLVER, make_backend
from .checks import as_scalar
from .damping import ErrorAdaptiveDamping
from .errors import NoSolution
from .kinematics import Kinematics
from .limits import ConfigurationLimit, VelocityLimit
from .problem import Problem
from .tasks import FrameTask

#: Largest joint change of one iteration [rad or m].
MAX_STEP = 0.5

#: Levenberg-Marquardt damping ``lambda_0 + mu ||e||^2``.
LM_BASE = 1e-10
LM_SCALE = 1e-3

#: An attempt is abandoned when ``STALL_ITERATIONS`` iterations in a row each cut
#: the error by less than ``1 - STALL_RATIO``, or after ``MAX_ATTEMPT_ITERATIONS``
#: (on panda and ur5, 99 % of the attempts that converge do so within 20 iterations;
#: restarting from a random configuration beats restarting near the stalled one).
STALL_ITERATIONS = 3
STALL_RATIO = 0.9
MAX_ATTEMPT_ITERATIONS = 20


@dataclass(frozen=True)
class IKSolution:
    """The answer of :func:`solve_ik`.

    Attributes:
        success: Whether both errors are within the tolerance.
        q: The configuration found, or the best iterate when unsuccessful (within
            the position limits) [rad or m].
        iterations: QP steps taken, over all attempts.
        restarts: Random restarts used.
        position_error: ``||p_t - p(q)||`` [m].
        orientation_error: ``||log3(R_t R(q)^T)||`` [rad].
        time_ms: Wall time [ms].
        status: ``"converged"``, ``"timeout"`` (budget spent without converging).
    """

    success: bool
    q: np.ndarray
    iterations: int
    restarts: int
    position_error: float
    orientation_error: float
    time_ms: float
    status: str


def solve_ik(
    robot: Robot,
    target: Any,
    *,
    frame: str | None = None,
    seed: Any = None,
    tolerance: float = 1e-5,
    timeout_ms: float = 5.0,
    rng: np.random.Generator | int | None = 0,
    solver: str = DEFAULT_SOLVER,
    max_step: float = MAX_STEP,
) -> IKSolution:
    """Find ``q`` within the position limits that puts ``frame`` at the pose ``target``.

    Args:
        robot: The robot.
        target: 4x4 target pose of ``frame`` in the base frame [m].
        frame: The frame to place (default: the robot's tip frame).
        seed: First configuration tried (default: the middle of the joint ranges);
            clipped into the limits.
        tolerance: Largest accepted position error [m] and orientation error [rad].
        timeout_ms: Time budget [ms], > 0.
        rng: Generator or seed of the random restarts.
        solver: QP backend name.
        max_step: Trust region: largest joint change per iteration [rad or m].

    Returns:
        The :class:`IKSolution` (``success`` False with the best iterate when the
        budget runs out).

    Raises:
        InvalidInput: A malformed argument.
        UnknownFrame: No such frame.
        UnknownSolver: No such solver.
    """
    start = time.perf_counter()
    frame_name = robot.tip_frame if frame is None else frame
    robot.frame_id(frame_name, field="frame")
    task = FrameTask(frame_name, target, gain=1.0)  # checks the target
    tol = as_scalar(tolerance, "tolerance", minimum=0.0, strict_minimum=True)
    budget = as_scalar(timeout_ms, "timeout_ms", minimum=0.0, strict_minimum=True) * 1e-3
    step = as_scalar(max_step, "max_step", minimum=0.0, strict_minimum=True)
    q = robot.middle() if seed is None else robot.check_configuration(seed, "seed")
    q = np.clip(q, robot.lower, robot.upper)
    _check_rng(rng)
    generator: np.random.Generator | None = None  # built at the first restart
    deadline = start + budget

    configuration_limit = ConfigurationLimit(robot, gain=1.0)
    step_limit = VelocityLimit(robot, step)
    damping = ErrorAdaptiveDamping(scale=LM_SCALE, base=LM_BASE)
    backend = make_backend(solver)
    n = robot.dof
    problem = Problem(H=np.empty((n, n)), c=np.empty(n))
    lower_q, upper_q = robot.lower, robot.upper
    best_q, best = q, (math.inf, math.inf, math.inf)
    iterations = restarts = 0
    attempt = stalled = 0
    previous = math.inf
    status = "timeout"
    while True:
        # One QP step of DiffIK (same task, limits, damping, backend), without its reports.
        error, jacobian = task.compute_error_and_jacobian(Kinematics(robot, q))
        iterations += 1
        ex, ey, ez, rx, ry, rz = error.tolist()
        position = math.sqrt(ex * ex + ey * ey + ez * ez)
        orientation = math.sqrt(rx * rx + ry * ry + rz * rz)
        size = math.hypot(position, orientation)
        if size < best[0]:
            best_q, best = q, (size, position, orientation)
        if position <= tol and orientation <= tol:
            status = "converged"
            break
        if time.perf_counter() >= deadline:
            break
        stalled = stalled + 1 if size > STALL_RATIO * previous else 0
        attempt += 1
        if stalled >= STALL_ITERATIONS or attempt >= MAX_ATTEMPT_ITERATIONS:
            if generator is None:
                generator = (
                    rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
                )
            q = robot.random(generator)
            restarts += 1
            attempt = stalled = 0
            previous = math.inf
            continue
        previous = size
        lam = damping.compute(
            jacobian, error
        )  # the residual (W J, alpha W e) with W = I, alpha = 1
        H, c = problem.H, problem.c
        H.fill(0.0)
        c.fill(0.0)
        task.add_qp_objective(error, jacobian, H, c)
        H.ravel()[:: n + 1] += lam
        box = configuration_limit.compute_bounds(q, 1.0, None)
        trust = step_limit.compute_bounds(q, 1.0, None)
        problem.lower = np.maximum(box.lower, trust.lower)
        problem.upper = np.minimum(box.upper, trust.upper)
        result = backend.solve(problem)
        if not result.found:
            raise NoSolution(
                f"{backend.name} found no solution to an IK step: {result.status}",
                status=result.status,
                problem=problem.copy(),
            )
        # Rounding may leave q + dq an ulp outside: every iterate stays within the limits.
        q = np.minimum(np.maximum(q + result.x, lower_q), upper_q)
    return IKSolution(
        success=status == "converged",
        q=np.array(best_q, dtype=float),
        iterations=iterations,
        restarts=restarts,
        position_error=best[1],
        orientation_error=best[2],
        time_ms=(time.perf_counter() - start) * 1e3,
        status=status,
    )


def _check_rng(rng: Any) -> None:
    if isinstance(rng, np.random.Generator) or rng is None:
        return
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return
    raise InvalidInput("rng", "a numpy Generator, an int seed or None", type(rng).__name__)
