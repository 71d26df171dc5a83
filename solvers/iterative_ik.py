"""Iterative position inverse kinematics on top of the closed-form velocity solution.

Each iteration linearises the pose error of one frame and takes a closed-form step:

    e   = [p_t - p; log3(R_t R^T)]                 (qpik.solvers.pose_error, base axes)
    W   = diag(w_p I3, w_o I3)                     (cost 1/2 e^T W e, the lecture's weights)
    dq  = J^-1 e          "newton"   (square J only)
        = J^# e           "pinv"     (least squares in the W norm, minimum ||dq||)
        = (J^T W J + lambda^2 I)^-1 J^T W e        "dls" (fixed or adaptive lambda)
        = alpha J^T W e   "gradient" (steepest descent on 1/2 e^T W e)
    q  <- clip(q + s dq, lower, upper),  s = min(1, max_step / ||dq||_inf)

with the world-aligned Jacobian ``J`` of the frame, so ``J dq = e`` drives the
error to zero to first order. The gradient step ``alpha`` defaults to the exact
line search of the linearised cost, ``alpha = g^T g / ||J g||_W^2`` with
``g = J^T W e`` (Wolovich & Elliott 1984; Buss 2004).

A position target (a 3-vector, :mod:`qpik.solvers.ik_target`) keeps the three
position rows alone: ``e = p_t - p``, ``J = J_v``, as a zero orientation weight
does, and success is judged on the position error.

An attempt stops on convergence (both errors within ``tolerance``), after
``max_iterations``, or when it stalls (no 1 % improvement of the cost in
``stall_iterations`` iterations: a local minimum or a joint limit). Random
restarts from configurations drawn within the limits (TRAC-IK's "KDL-RR"
strategy) use an explicit, seeded generator and run until success, the
restart count or the time budget is spent. The best configuration seen is
returned, with ``success`` telling whether it meets the tolerance.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any, Literal

import numpy as np
import pinocchio as pin
from qpik.robots import Robot
from qpik.robots.errors import InvalidInput

from . import closed_form
from .checks import as_count, as_scalar
from .ik_solution import IKSolution, Status
from .ik_target import as_ik_target, as_tolerance_pair
from .pose_error import pose_error

logger = logging.getLogger(__name__)

Method = Literal["newton", "pinv", "dls", "gradient"]

METHODS: tuple[str, ...] = ("newton", "pinv", "dls", "gradient")

#: An attempt has stalled when its cost has not fallen by ``STALL_FACTOR`` in
#: ``stall_iterations`` iterations; the default count for each method (gradient
#: descent converges linearly, slowly on an ill-conditioned arm, so it gets more).
STALL_ITERATIONS: dict[str, int] = {"newton": 5, "pinv": 5, "dls": 5, "gradient": 200}
STALL_FACTOR = 0.99

#: How far outside its limits a seed may lie and still be clipped in, rather than refused.
SEED_LIMIT_SLACK = 1e-9

_REFERENCE = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def iterative_ik(
    robot: Robot,
    target: Any,
    *,
    frame: str | None = None,
    seed: Any = None,
    method: Method = "dls",
    position_weight: float = 1.0,
    orientation_weight: float = 1.0,
    tolerance: tuple[float, float] = (1e-5, 1e-5),
    max_iterations: int = 100,
    timeout_ms: float | None = None,
    max_step: float | None = 0.5,
    damping: float = 1e-3,
    adaptive: closed_form.AdaptiveDamping | None = None,
    step_size: float | None = None,
    restarts: int | None = 0,
    rng: np.random.Generator | int = 0,
    joint_clamping: bool = True,
    stall_iterations: int | None = None,
) -> IKSolution:
    """Find ``q`` within the joint limits that puts ``frame`` at ``target``.

    Args:
        robot: The arm.
        target: A 4x4 pose of the target in the base frame [m], or a 3-vector
            position ``[x, y, z]`` [m] for position-only IK.
        frame: Frame to place (default: the robot's tip frame).
        seed: Initial configuration (default: the middle of each joint range).
        method: ``"newton"``, ``"pinv"``, ``"dls"`` or ``"gradient"`` (module docstring).
        position_weight: ``w_p`` [1/m^2]; 0 ignores the position.
        orientation_weight: ``w_o`` [1/rad^2]; 0 ignores the orientation (unused
            for a position target).
        tolerance: ``(position [m], orientation [rad])`` errors to reach (the
            orientation part unused for a position target).
        max_iterations: Iteration cap of each attempt.
        timeout_ms: Wall-time budget over all attempts [ms] (None: no budget).
        max_step: Largest joint change per iteration [rad or m] (None: unlimited).
        damping: ``lambda`` of ``"dls"``.
        adaptive: Adaptive damping for ``"dls"`` instead of the fixed ``damping``.
        step_size: ``alpha`` of ``"gradient"`` (None: exact line search).
        restarts: Random restarts after a failed attempt (None: until the time budget).
        rng: Generator or seed for the restarts.
        joint_clamping: Hold a joint that would cross a limit at that limit and
            re-solve with the others (else: only clip the iterate).
        stall_iterations: Iterations without a 1 % cost decrease after which an
            attempt counts as stalled (None: ``STALL_ITERATIONS[method]``).

    Raises:
        InvalidInput: A malformed argument; ``"newton"`` on a non-square problem.
        UnknownFrame: No such frame.
    """
    start = time.perf_counter()
    transform_base_target, position_only = as_ik_target(target, "target")
    frame_id = robot.frame_id(frame)
    if method not in METHODS:
        raise InvalidInput("method", f"one of {list(METHODS)}", repr(method))
    w_p = _nonnegative(position_weight, "position_weight")
    w_o = _nonnegative(orientation_weight, "orientation_weight")
    if position_only:
        w_o = 0.0  # the orientation rows leave the problem, as with a zero weight
        if w_p == 0.0:
            raise InvalidInput("position_weight", "a weight > 0 with a position target", "0")
    if w_p == 0.0 and w_o == 0.0:
        raise InvalidInput("orientation_weight", "a weight > 0 for position or orientation")
    tol_p, tol_o = as_tolerance_pair(tolerance, "tolerance")
    rows = np.array([w_p > 0.0] * 3 + [w_o > 0.0] * 3)
    if method == "newton" and int(rows.sum()) != robot.dof:
        raise InvalidInput(
            "method",
            f"'newton' needs a square Jacobian ({int(rows.sum())} task rows for "
            f"{robot.dof} joints); use 'pinv' or 'dls'",
            repr(method),
        )
    max_iterations = as_count(max_iterations, "max_iterations", minimum=1)
    if stall_iterations is None:
        stall = STALL_ITERATIONS[method]
    else:
        stall = as_count(stall_iterations, "stall_iterations", minimum=1)
    deadline = math.inf
    if timeout_ms is not None:
        deadline = start + _positive(timeout_ms, "timeout_ms") / 1e3
    step_limit = math.inf if max_step is None else _positive(max_step, "max_step")
    lam = _nonnegative(damping, "damping") if method == "dls" else 0.0
    if adaptive is not None and not isinstance(adaptive, closed_form.AdaptiveDamping):
        raise InvalidInput("adaptive", "an AdaptiveDamping or None", type(adaptive).__name__)
    if method == "dls" and adaptive is not None:
        lam = 0.0
    else:
        adaptive = None
    alpha = None if step_size is None else _positive(step_size, "step_size")
    if restarts is None:
        if timeout_ms is None:
            raise InvalidInput("restarts", "a count when timeout_ms is None (else it never ends)")
        max_restarts = math.inf
    else:
        max_restarts = as_count(restarts, "restarts")
    generator = rng if isinstance(rng, np.random.Generator) else _generator(rng)
    q = _seed(robot, seed)

    weights = np.array([w_p] * 3 + [w_o] * 3)[rows]
    # Unit weights (the default) scale nothing: skip the weighting in the inner loop.
    task = (
        None
        if np.all(weights == 1.0)
        else closed_form.weight_factor(weights, weights.size, "weights")
    )
    solver = _Stepper(
        robot,
        frame_id,
        transform_base_target,
        rows=rows,
        weights=weights,
        task=task,
        method=method,
        stall_iterations=stall,
        clamping=bool(joint_clamping),
        lam=lam,
        adaptive=adaptive,
        alpha=alpha,
    )

    best_q, best = q, solver.measure(q)
    iterations, restart_count = 0, 0
    status: Status = "max_iterations"
    while True:
        status, q_attempt, done = solver.attempt(
            q, max_iterations, deadline, tol_p, tol_o, step_limit
        )
        iterations += done
        measured = solver.measure(q_attempt)
        if measured[0] < best[0]:
            best_q, best = q_attempt, measured
        if status in ("converged", "timeout") or restart_count >= max_restarts:
            break
        if time.perf_counter() >= deadline:
            status = "timeout"
            break
        restart_count += 1
        q = robot.random(generator)

    _, position_error, orientation_error = best
    success = (w_p == 0.0 or position_error <= tol_p) and (w_o == 0.0 or orientation_error <= tol_o)
    if success:
        status = "converged"
    elapsed_ms = (time.perf_counter() - start) * 1e3
    logger.debug(
        "iterative_ik %s on %s: %s after %d iterations, %d restarts, %.3f ms",
        method,
        robot.name,
        status,
        iterations,
        restart_count,
        elapsed_ms,
    )
    return IKSolution(
        success=success,
        q=best_q.copy(),
        iterations=iterations,
        position_error=position_error,
        orientation_error=orientation_error,
        time_ms=elapsed_ms,
        restarts=restart_count,
        status=status,
    )


class _Stepper:
    """The per-call state of the iteration: target, weights, and the method's step."""

    def __init__(
        self,
        robot: Robot,
        frame_id: int,
        transform_base_target: np.ndarray,
        *,
        rows: np.ndarray,
        weights: np.ndarray,
        task: closed_form.WeightFactor | None,
        method: str,
        stall_iterations: int,
        clamping: bool,
        lam: float,
        adaptive: closed_form.AdaptiveDamping | None,
        alpha: float | None,
    ) -> None:
        self.method = method
        self.stall_iterations = stall_iterations
        self.clamping = clamping
        self.lam = lam
        self.adaptive = adaptive
        self.alpha = alpha
        self.robot = robot
        self.frame_id = frame_id
        self.target = transform_base_target
        self.rows = rows
        self.all_rows = bool(rows.all())
        self.weights = weights
        self.task = task
        self.lower = robot.lower
        self.upper = robot.upper

    def evaluate(
        self, q: np.ndarray, keep: bool = False
    ) -> tuple[np.ndarray, np.ndarray, float, float, float]:
        """Return ``(J, e, cost, position error, orientation error)`` at ``q``.

        ``J`` may be the robot's workspace, overwritten by the next evaluation,
        unless ``keep`` asks for a copy.
        """
        pose, J = self.robot.unchecked_jacobian_and_pose(q, self.frame_id, _REFERENCE)
        if keep and self.all_rows:
            J = J.copy()
        e = pose_error(pose, self.target)
        position_error = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
        orientation_error = math.sqrt(e[3] * e[3] + e[4] * e[4] + e[5] * e[5])
        if not self.all_rows:
            J, e = J[self.rows], e[self.rows]
        cost = 0.5 * float(e @ (self.weights * e))
        return J, e, cost, position_error, orientation_error

    def measure(self, q: np.ndarray) -> tuple[float, float, float]:
        """Return ``(cost, position error, orientation error)`` at ``q``."""
        _, _, cost, position_error, orientation_error = self.evaluate(q)
        return cost, position_error, orientation_error

    def step(self, J: np.ndarray, e: np.ndarray) -> np.ndarray:
        """Return the method's ``dq`` for the linearised error ``J dq = e``."""
        if self.method == "gradient":
            g = J.T @ (self.weights * e)
            if self.alpha is not None:
                return self.alpha * g
            Jg = J @ g
            curvature = float(Jg @ (self.weights * Jg))
            return (float(g @ g) / curvature) * g if curvature > 0.0 else g
        return closed_form.step_checked(
            J, e, damping=self.lam, adaptive=self.adaptive, task=self.task
        )

    def attempt(
        self,
        q: np.ndarray,
        max_iterations: int,
        deadline: float,
        tol_p: float,
        tol_o: float,
        step_limit: float,
    ) -> tuple[Status, np.ndarray, int]:
        """Iterate from ``q``; return ``(status, best q, iterations done)``."""
        check_p, check_o = bool(self.rows[0]), bool(self.rows[3])
        best_q, best_cost = q, math.inf
        reference_cost, since = math.inf, 0
        current = self.evaluate(q)
        for iteration in range(max_iterations + 1):
            J, e, cost, position_error, orientation_error = current
            if cost < best_cost:
                best_q, best_cost = q, cost
            if (not check_p or position_error <= tol_p) and (
                not check_o or orientation_error <= tol_o
            ):
                return "converged", q, iteration
            if iteration == max_iterations:
                break
            if time.perf_counter() >= deadline:
                return "timeout", best_q, iteration
            if cost < STALL_FACTOR * reference_cost:
                reference_cost, since = cost, 0
            else:
                since += 1
                if since >= self.stall_iterations:
                    return "stalled", best_q, iteration
            dq = _limited(self.step(J, e), step_limit)
            q_next = self.robot.integrate(q, dq)
            outside = (q_next < self.lower) | (q_next > self.upper)
            q_clipped = np.clip(q_next, self.lower, self.upper)
            if self.clamping and outside.any():
                # Keep the clamped step if it lowers the cost, else fall back on the merely
                # clipped one: with few free joints the clamped re-solve can be the worse one.
                q_clamped = np.clip(
                    self.clamped(q, J, e, q_next, outside, step_limit), self.lower, self.upper
                )
                clamped = self.evaluate(q_clamped)
                if clamped[2] < cost:
                    q, current = q_clamped, clamped
                else:
                    q = q_clipped
                    current = self.evaluate(q)
            else:
                q = q_clipped
                current = self.evaluate(q)
        return "max_iterations", best_q, max_iterations

    def clamped(
        self,
        q: np.ndarray,
        J: np.ndarray,
        e: np.ndarray,
        q_next: np.ndarray,
        clamped: np.ndarray,
        step_limit: float,
    ) -> np.ndarray:
        """Return the next iterate with joints that would leave their range held at the limit.

        Joint clamping (Baerlocher & Boulic, "An inverse kinematics architecture
        enforcing an arbitrary number of strict priority levels", The Visual
        Computer 20, 2004): a joint whose step crosses a limit moves to it, its
        column leaves the Jacobian, and the free joints solve for the error that
        remains, ``J_free dq_free = e - J_clamped dq_clamped``; repeated while
        free joints cross limits.
        """
        for _ in range(q.size):
            free = ~clamped
            if not free.any():
                break
            dq = np.clip(q_next, self.lower, self.upper) - q
            remaining = e - J[:, clamped] @ dq[clamped]
            dq[free] = _limited(self.step(J[:, free], remaining), step_limit)
            q_next = q + dq
            crossing = free & ((q_next < self.lower) | (q_next > self.upper))
            if not crossing.any():
                break
            clamped = clamped | crossing
        return q_next


def _limited(dq: np.ndarray, step_limit: float) -> np.ndarray:
    """Scale ``dq`` down uniformly so that ``||dq||_inf <= step_limit``."""
    largest = float(np.max(np.abs(dq)))
    return dq * (step_limit / largest) if largest > step_limit else dq


# -- input checks ----------------------------------------------------------------------------


def _seed(robot: Robot, seed: Any) -> np.ndarray:
    if seed is None:
        return robot.middle()
    q = robot.check_configuration(seed, field="seed")
    if np.any(q < robot.lower - SEED_LIMIT_SLACK) or np.any(q > robot.upper + SEED_LIMIT_SLACK):
        raise InvalidInput("seed", "a configuration within the joint limits", "one outside")
    return np.clip(q, robot.lower, robot.upper)


def _generator(seed: Any) -> np.random.Generator:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvalidInput("rng", "a numpy Generator or a seed int >= 0", repr(seed))
    return np.random.default_rng(int(seed))


def _positive(value: Any, field: str) -> float:
    return as_scalar(value, field, minimum=0.0, strict_minimum=True)


def _nonnegative(value: Any, field: str) -> float:
    return as_scalar(value, field, minimum=0.0)
