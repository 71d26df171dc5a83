r"""``solve_ik``: position IK by Levenberg-Marquardt box-QP steps, with random restarts in a budget.

Each iteration takes one kinematics call at ``q`` (the frame's pose and
world-aligned Jacobian) and one small box-constrained QP:

.. math::
   e = \begin{bmatrix} p_t - p \\ \log_3(R_t R^T) \end{bmatrix},\quad
   J_e = \begin{bmatrix} J_v \\ \mathrm{Jlog_3}(R_t R^T)\, J_\omega \end{bmatrix},\quad
   \min_{dq}\ \tfrac12 \|J_e\,dq - e\|^2 + \tfrac12 \lambda \|dq\|^2
   \ \ \text{s.t.}\ \ \max(q_{min} - q, -\Delta) \le dq \le \min(q_{max} - q, \Delta),

the frame error of :class:`~qpik.solvers.tasks.FrameTask` with its exact
Jacobian (the same code); for a position target (a 3-vector, position-only
IK) the same loop with the three position rows alone, ``e = p_t - p`` and
``J_e = J_v``. Levenberg-Marquardt damping
``lambda = lambda_0 + mu ||e||^2`` (:class:`~qpik.solvers.ErrorAdaptiveDamping`:
strong far from the target, vanishing at it, so the last iterations are
Gauss-Newton and converge quadratically), the joint limits and a trust region
``|dq_i| <= max_step`` as the QP's bounds, so every iterate lies within the
limits. This is the QP of a :class:`~qpik.solvers.DiffIK` step with ``dt = 1``
and gain 1, solved without building a step's reports: the loop owns its arrays
and keeps one warm QP workspace for the whole call.

Revolute joints whose range spans a full turn or more (UR arms: +-2 pi) get no
limit in the QP, only the trust region: a step that would take one past a
limit moves it by 2 pi instead, to the same pose, inside the range. Clamped at
the limit, such an arm otherwise stalls on targets that lie "the other way
round" (on UR5, two thirds of the failed attempts ended against a limit).

An attempt that stops making progress (``STALL_ITERATIONS`` iterations in a
row each cutting the error by less than ``1 - STALL_RATIO``, or, after
``SLOW_AFTER`` iterations, less than halving it over the last ``SLOW_WINDOW``,
or a QP step that promises less than ``MIN_PROMISED_DECREASE``), or runs
``MAX_ATTEMPT_ITERATIONS``, is abandoned for a configuration drawn
uniformly within the limits, until the budget runs out; the best iterate is
returned either way. An attempt abandoned with a clamped joint of nearly a
full turn at a limit (``TURN_GAP``: the Panda's joints 1, 3, 5, 7) is first
followed by one that starts from the same configuration with that joint at
the other end of its range, the angle the QP was pushing it toward across the
gap the limits leave out. See ``docs/formulation.md`` for the measurements behind
the rule.

With obstacles or self-collision asked for, the iterates may pass through
collision; a configuration on target counts only if every pair of
:meth:`Robot.distances <qpik.robots.Robot.distances>` is at least
``minimum_distance`` apart. One that is not is kept (the best such is returned,
status ``"collision"``, if the budget ends with nothing better) and the search
goes on from a random configuration.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import pinocchio as pin
from qpik.robots import Obstacle, PinocchioRobot, Robot
from qpik.robots.errors import InvalidInput
from qpik.robots.robot import check_obstacles

from . import kernel as kernels
from .backends import DEFAULT_SOLVER, Backend, make_backend, solver_name
from .checks import as_scalar
from .damping import ErrorAdaptiveDamping
from .ik_solution import IKSolution, Status
from .ik_target import as_ik_target, as_tolerance
from .limits.collision_limit import DETECTION_DISTANCE, MINIMUM_DISTANCE
from .tasks.frame_task import rotation_error_and_jacobian

logger = logging.getLogger(__name__)

#: Largest joint change of one iteration [rad or m].
MAX_STEP = 0.5

#: Levenberg-Marquardt damping ``lambda_0 + mu ||e||^2``.
LM_BASE = 1e-10
LM_SCALE = 1e-3

#: An attempt is abandoned when ``STALL_ITERATIONS`` iterations in a row each cut
#: the error by less than ``1 - STALL_RATIO``, or after ``MAX_ATTEMPT_ITERATIONS``;
#: the next starts from a random configuration (docs/formulation.md, Restarts).
STALL_ITERATIONS = 3
STALL_RATIO = 0.9
MAX_ATTEMPT_ITERATIONS = 20

#: ... or, from iteration ``SLOW_AFTER`` on, when the error has not at least halved
#: (``SLOW_FACTOR``) over the last ``SLOW_WINDOW`` iterations: a crawl, typically near
#: a singular configuration.
SLOW_AFTER = 8
SLOW_WINDOW = 6
SLOW_FACTOR = 0.5
SLOW_FACTOR_SQUARED = SLOW_FACTOR * SLOW_FACTOR

#: ... or at once when the QP's step promises to cut ``1/2 ||e||^2`` by less than
#: this times ``||e||^2`` (to first order; a full Gauss-Newton step promises about 1):
#: pinned against the limits.
MIN_PROMISED_DECREASE = 0.2

#: A revolute joint whose range is at least this wide is wrapped rather than clamped [rad].
FULL_TURN = 2.0 * math.pi

#: A clamped revolute joint whose range falls short of a full turn by at most this
#: (the Panda's joints 1, 3, 5 and 7: 5.8 rad, short by 0.48) is "turned over" when an
#: attempt is abandoned with it at a limit: it goes to the other end of its range, the
#: other joints stay, and a new attempt starts there [rad]. At its lower limit ``l``
#: the other end ``u = l + range`` is the angle ``l - gap`` (modulo 2 pi): the joint
#: goes on the way the QP was pushing it, across the gap the limits leave out, which
#: the iterates may not cross. It is tried once per random start (what it gains:
#: docs/formulation.md, Turning over).
TURN_GAP = 1.0

#: A joint this close to a limit counts as at it (the QP's own tolerance is 1e-9) [rad].
AT_LIMIT = 1e-7

_WORLD_ALIGNED = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def solve_ik(
    robot: Robot,
    target: Any,
    *,
    frame: str | None = None,
    seed: Any = None,
    tolerance: float | tuple[float, float] = 1e-5,
    timeout_ms: float = 5.0,
    rng: np.random.Generator | int | None = 0,
    solver: str = DEFAULT_SOLVER,
    max_step: float = MAX_STEP,
    obstacles: Sequence[Obstacle] = (),
    self_collision: bool = False,
    minimum_distance: float = MINIMUM_DISTANCE,
    kernel: str | None = None,
) -> IKSolution:
    """Find ``q`` within the position limits that puts ``frame`` at ``target``.

    Args:
        robot: The robot.
        target: Where to put ``frame``, in the base frame: a 4x4 pose [m], or a
            3-vector position ``[x, y, z]`` [m] for position-only IK (only the
            position is solved for and judged; see :mod:`qpik.solvers.ik_target`).
        frame: The frame to place (default: the robot's tip frame).
        seed: First configuration tried (default: the middle of the joint ranges);
            clipped into the limits.
        tolerance: Largest accepted errors: one number for both, or ``(position [m],
            orientation [rad])``; the orientation part is unused for a position target.
        timeout_ms: Time budget [ms], > 0.
        rng: Generator or seed of the random restarts.
        solver: QP backend name.
        max_step: Trust region: largest joint change per iteration [rad or m].
        obstacles: Obstacles in the base frame (:mod:`qpik.robots.obstacles`): a
            solution must keep every link ``minimum_distance`` from each.
        self_collision: Whether a solution must keep the links apart too
            (the pairs of :meth:`Robot.distances <qpik.robots.Robot.distances>`).
        minimum_distance: The gap a solution keeps [m], when obstacles are given
            or ``self_collision`` is set.
        kernel: ``"compiled"`` (the search in C++, :mod:`qpik.solvers.kernel`) or
            ``"python"`` (this module's loop, the reference); None takes the compiled
            one wherever it runs (a Pinocchio robot, solver ``"daqp"``).

    Returns:
        The :class:`IKSolution` (``success`` False with the best iterate when the
        budget runs out; status ``"collision"`` when every solution found collides,
        the best of them returned).

    Raises:
        InvalidInput: A malformed argument.
        UnknownFrame: No such frame.
        UnknownSolver: No such solver.
        ModelError: Collisions are asked about and the robot has no collision geometry
            (raised when it is first needed).
    """
    start = time.perf_counter()
    frame_id = robot.frame_id(robot.tip_frame if frame is None else frame, field="frame")
    transform_base_target, position_only = as_ik_target(target, "target")
    position_tolerance, orientation_tolerance = as_tolerance(tolerance, "tolerance")
    budget = as_scalar(timeout_ms, "timeout_ms", minimum=0.0, strict_minimum=True) * 1e-3
    step = as_scalar(max_step, "max_step", minimum=0.0, strict_minimum=True)
    # The middle of the ranges lies within them; a seed is clipped into them.
    if seed is None:
        q = robot.middle()
    else:
        q = np.clip(robot.check_configuration(seed, "seed"), robot.lower, robot.upper)
    _check_rng(rng)
    chosen = kernels.choose(kernel, robot, solver_name(solver))
    clearance = _clearance(robot, obstacles, self_collision, minimum_distance)
    restarts = _Restarts(robot, rng)
    squared_tolerances = (position_tolerance**2, orientation_tolerance**2)
    if chosen == "compiled":
        searcher = _compiled_search(robot, frame_id, position_only, step)
        searcher.set_target(transform_base_target[:3, 3], transform_base_target[:3, :3])
        status, best_q, squared_position, squared_orientation, iterations = searcher.run(
            q,
            *squared_tolerances,
            start + budget,
            restarts.draw,
            None if clearance is None else clearance.is_clear,
        )
        if position_only:
            squared_orientation = squared_orientation_error(
                robot, frame_id, transform_base_target, best_q
            )
        position, orientation = math.sqrt(squared_position), math.sqrt(squared_orientation)
    else:
        search = _Search(
            robot,
            frame_id,
            transform_base_target,
            position_only,
            step,
            make_backend(solver),  # the compiled search needs none
            restarts,
            clearance,
        )
        status, best_q, position, orientation = search.run(q, *squared_tolerances, start + budget)
        iterations = search.iterations
    min_distance = None if clearance is None else clearance.min_distance(best_q)
    return IKSolution(
        success=status == "converged",
        q=np.array(best_q, dtype=float),
        iterations=iterations,
        restarts=restarts.count,
        position_error=position,
        orientation_error=orientation,
        time_ms=(time.perf_counter() - start) * 1e3,
        status=status,
        min_distance=min_distance,
    )


class _Search:
    """The state of one :func:`solve_ik` call: its target, its arrays and its warm QP.

    Everything the inner loop touches is allocated here, once per call; the
    loop itself (:meth:`run`) makes one kinematics call and one box QP per
    iteration and builds no report.
    """

    def __init__(
        self,
        robot: Robot,
        frame_id: int,
        transform_base_target: np.ndarray,
        position_only: bool,
        max_step: float,
        backend: Backend,
        restarts: _Restarts,
        clearance: _Clearance | None = None,
    ) -> None:
        n = robot.dof
        self.clearance = clearance
        self.robot = robot
        self.frame_id = frame_id
        self.position_target = transform_base_target[:3, 3]  # the checked copy's own views
        self.rotation_target = transform_base_target[:3, :3]
        self.transform_base_target = transform_base_target
        self.position_only = position_only
        self.backend = backend
        self.restart = restarts.draw
        self.damping = ErrorAdaptiveDamping(scale=LM_SCALE, base=LM_BASE)
        self.lower, self.upper = robot.lower, robot.upper
        self.wrapped, self.box_lower, self.box_upper, self.turnable = _joint_ranges(robot)
        self.lm_base, self.lm_scale = self.damping.base, self.damping.scale
        self.trust_upper = np.full(n, max_step)
        self.trust_lower = -self.trust_upper
        self.error = np.empty(3 if position_only else 6)  # the task's rows
        self.H = np.empty((n, n))
        self.diagonal = self.H.ravel()[:: n + 1]
        self.c = np.empty(n)
        self.y_lower = np.empty(n)
        self.y_upper = np.empty(n)
        self.iterations = 0

    def turn_over(self, q: np.ndarray, probe: np.ndarray) -> np.ndarray | None:
        """Return ``q``, each near-full-turn joint that ``probe`` has at a limit at its other end.

        ``q`` lies within the limits; ``probe`` is where the attempt ended or was
        heading (its next step, unclipped). None when no such joint is at a limit
        (``AT_LIMIT``), or the robot has none (``TURN_GAP``). Every other joint keeps
        its value in ``q``, so the result lies within the limits too.
        """
        turnable = self.turnable
        if turnable is None:
            return None
        lower, upper = self.lower, self.upper
        at_lower = turnable & (probe <= lower + AT_LIMIT)
        at_upper = turnable & (probe >= upper - AT_LIMIT)
        if not _any(at_lower | at_upper):
            return None
        return np.where(at_lower, upper, np.where(at_upper, lower, q))

    def next_attempt(
        self, q: np.ndarray, probe: np.ndarray, turned: bool
    ) -> tuple[np.ndarray, bool]:
        """Return where the next attempt starts and whether it is a turn-over.

        ``q`` turned over (:meth:`turn_over`, judged on ``probe``) unless the attempt
        given up was itself one (``turned``) or nothing turns; else a random restart.
        """
        turned_q = None if turned else self.turn_over(q, probe)
        if turned_q is None:
            return self.restart(), False
        return turned_q, True

    def run(
        self,
        q: np.ndarray,
        squared_position_tolerance: float,
        squared_orientation_tolerance: float,
        deadline: float,
    ) -> tuple[Status, np.ndarray, float, float]:
        """Iterate from ``q`` until the task's errors are within tolerance or ``deadline`` passes.

        The task is the pose (6 rows), or the position alone (3 rows, ``position_only``:
        its orientation error counts as 0 in the loop and is measured once, at the end).

        Returns ``(status, best q, its position error [m], its orientation error [rad])``.
        """
        robot, frame_id = self.robot, self.frame_id
        position_target, rotation_target = self.position_target, self.rotation_target
        position_only = self.position_only
        error, H, c, diagonal = self.error, self.H, self.c, self.diagonal
        y_lower, y_upper = self.y_lower, self.y_upper
        box_lower, box_upper = self.box_lower, self.box_upper
        trust_lower, trust_upper = self.trust_lower, self.trust_upper
        lower, upper, wrapped = self.lower, self.upper, self.wrapped
        solve_box = self.backend.solve_box
        lm_base, lm_scale = self.lm_base, self.lm_scale  # ErrorAdaptiveDamping, inlined
        subtract, maximum, minimum, dot = np.subtract, np.maximum, np.minimum, np.dot
        clock = time.perf_counter
        best = (math.inf, q, math.inf, math.inf)
        iterations = attempt = stalled = 0
        previous = math.inf
        history: list[float] = []  # this attempt's squared errors
        turned = False  # whether this attempt started from a turn-over (TURN_GAP)
        status: Status = "timeout"
        clearance = self.clearance
        colliding = None  # the best solution that collides, as ``best``
        while True:
            pose, J = robot.unchecked_jacobian_and_pose(q, frame_id, _WORLD_ALIGNED)
            iterations += 1
            subtract(position_target, pose[:3, 3], out=error[:3])
            if position_only:
                # J_v is read (H, c) before the next kinematics call: a view, no copy.
                jacobian = J[:3]
                ex, ey, ez = error.tolist()
                squared_orientation = 0.0
            else:
                jacobian = J.copy()
                rotation_error_and_jacobian(
                    rotation_target, pose[:3, :3], J[3:], error[3:], jacobian[3:]
                )
                ex, ey, ez, rx, ry, rz = error.tolist()
                squared_orientation = rx * rx + ry * ry + rz * rz
            squared_position = ex * ex + ey * ey + ez * ez
            squared = squared_position + squared_orientation
            if squared < best[0]:
                best = (squared, q, squared_position, squared_orientation)
            if (
                squared_position <= squared_position_tolerance
                and squared_orientation <= squared_orientation_tolerance
            ):
                if clearance is None or clearance.is_clear(q):
                    status = "converged"
                    break
                # On target, but in collision: keep it, and look elsewhere.
                if colliding is None or squared < colliding[0]:
                    colliding = (squared, q, squared_position, squared_orientation)
                if clock() >= deadline:
                    break
                q, turned = self.restart(), False
                attempt = stalled = 0
                previous = math.inf
                history = []
                continue
            if clock() >= deadline:
                break
            # Stalled: the error fell by less than 1 - STALL_RATIO (compared squared).
            stalled = stalled + 1 if squared > STALL_RATIO * STALL_RATIO * previous else 0
            attempt += 1
            history.append(squared)
            if (
                stalled >= STALL_ITERATIONS
                or attempt >= MAX_ATTEMPT_ITERATIONS
                or (
                    attempt > SLOW_AFTER
                    and squared > SLOW_FACTOR_SQUARED * history[-1 - SLOW_WINDOW]
                )
            ):
                q, turned = self.next_attempt(q, q, turned)
                attempt = stalled = 0
                previous = math.inf
                history = []
                continue
            previous = squared
            # min 1/2 |J_e dq - e|^2 + 1/2 lambda |dq|^2 over y = -dq (saves negating c):
            # min 1/2 y^T H y + c^T y,  H = J_e^T J_e + lambda I,  c = J_e^T e,
            # max(q - box_upper, -max_step) <= y <= min(q - box_lower, max_step).
            dot(jacobian.T, jacobian, out=H)
            diagonal += lm_base + lm_scale * squared
            dot(error, jacobian, out=c)
            maximum(subtract(q, box_upper, out=y_lower), trust_lower, out=y_lower)
            minimum(subtract(q, box_lower, out=y_upper), trust_upper, out=y_upper)
            y, qp_status, _ = solve_box(H, c, y_lower, y_upper)
            if y is None:  # a numerical failure of the QP: abandon the attempt
                logger.debug("solve_ik: %s failed on an IK step (%s)", self.backend.name, qp_status)
                turned = False
                q = self.restart()
                attempt = stalled = 0
                previous = math.inf
                history = []
                continue
            # The step promises too little (first order, -c^T y = e^T J_e dq, of 1/2 |e|^2):
            # the box has pinned the attempt against the limits.
            if -float(c @ y) < MIN_PROMISED_DECREASE * squared:
                q, turned = self.next_attempt(q, q - y, turned)
                attempt = stalled = 0
                previous = math.inf
                history = []
                continue
            q_next = q - y
            q = minimum(maximum(q_next, lower), upper)  # the QP's tolerance may leave it a hair out
            if wrapped is not None and _any(q != q_next):
                q = _wrap(q_next, q, lower, upper, wrapped)
        self.iterations = iterations
        if status != "converged" and colliding is not None:
            status = "collision"
            _, q, squared_position, squared_orientation = colliding
        elif status != "converged":
            _, q, squared_position, squared_orientation = best
        if position_only:
            squared_orientation = squared_orientation_error(
                self.robot, self.frame_id, self.transform_base_target, q
            )
        return status, q, math.sqrt(squared_position), math.sqrt(squared_orientation)


#: ``any`` of a small boolean array without ``ndarray.any``'s Python-level wrapper.
_any = np.logical_or.reduce


def _wrap(
    q_next: np.ndarray,
    clipped: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    wrapped: np.ndarray,
) -> np.ndarray:
    """Return ``clipped``, with each wrapped joint that left its range turned back by 2 pi.

    ``q_next`` is the unclipped iterate. A joint of range ``>= 2 pi`` that passed
    ``upper`` by ``d`` goes to ``q_next - 2 pi k``, ``k = ceil(d / 2 pi)`` the least
    number of turns that brings it inside (one for any trust region up to 2 pi),
    and likewise below ``lower``: the same pose.
    """
    turns = np.ceil(np.maximum(q_next - upper, 0.0) / FULL_TURN) - np.ceil(
        np.maximum(lower - q_next, 0.0) / FULL_TURN
    )
    q = np.where(wrapped, q_next - FULL_TURN * turns, clipped)
    return np.minimum(np.maximum(q, lower), upper)


class _Clearance:
    """Whether a configuration keeps the bodies ``minimum_distance`` apart."""

    def __init__(
        self,
        robot: Robot,
        obstacles: tuple[Obstacle, ...],
        self_collision: bool,
        minimum_distance: float,
    ) -> None:
        self.robot = robot
        self.obstacles = obstacles
        self.self_collision = self_collision
        self.minimum_distance = minimum_distance

    def is_clear(self, q: np.ndarray) -> bool:
        """Whether every pair is at least ``minimum_distance`` apart at ``q``."""
        d_min = self.minimum_distance
        pairs = self.robot.unchecked_distances(q, self.obstacles, self.self_collision, d_min)
        return all([pair.distance >= d_min for pair in pairs])

    def min_distance(self, q: np.ndarray) -> float:
        """The smallest signed distance at ``q`` [m] (``inf``: none within 0.1 m).

        Cut off at ``DETECTION_DISTANCE``, as a step's collision report: a third of
        the cost of every pair on the UR5.
        """
        pairs = self.robot.unchecked_distances(
            q, self.obstacles, self.self_collision, DETECTION_DISTANCE
        )
        return min([pair.distance for pair in pairs], default=math.inf)


def _clearance(
    robot: Robot, obstacles: Any, self_collision: Any, minimum_distance: Any
) -> _Clearance | None:
    """Return the collision check of a solution, or None when none is asked for.

    Raises:
        InvalidInput: A malformed obstacle, flag or distance (the field is named).
        ModelError: The robot has no collision geometry.
    """
    checked = check_obstacles(obstacles)
    if not isinstance(self_collision, (bool, np.bool_)):
        raise InvalidInput("self_collision", "a bool", type(self_collision).__name__)
    d_min = as_scalar(minimum_distance, "minimum_distance")
    if not checked and not self_collision:
        return None
    return _Clearance(robot, checked, bool(self_collision), d_min)


def _check_rng(rng: Any) -> None:
    if isinstance(rng, np.random.Generator) or rng is None:
        return
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return
    raise InvalidInput("rng", "a numpy Generator, an int seed or None", type(rng).__name__)


def squared_orientation_error(
    robot: Robot, frame_id: int, transform_base_target: np.ndarray, q: np.ndarray
) -> float:
    """Return ``||log3(R_t R(q)^T)||^2`` [rad^2] (one kinematics call)."""
    rotation = robot.unchecked_pose(q, frame_id)[:3, :3]
    rx, ry, rz = pin.log3(np.dot(transform_base_target[:3, :3], rotation.T)).tolist()
    return rx * rx + ry * ry + rz * rz


def _joint_ranges(
    robot: Robot,
) -> tuple[np.ndarray | None, np.ndarray, np.ndarray, np.ndarray | None]:
    """Return ``(wrapped, box_lower, box_upper, turnable)`` of the search (module docstring).

    ``wrapped``: the revolute joints of a full turn or more (None when there are none);
    the QP's bounds are the limits, none for a wrapped joint (the trust region stays);
    ``turnable``: the clamped near-full-turn joints (``TURN_GAP``), None when there are none.
    """
    lower, upper = robot.lower, robot.upper
    wrapped = (upper - lower >= FULL_TURN) & ~robot.prismatic
    box_lower, box_upper = lower, upper
    if _any(wrapped):
        box_lower = np.where(wrapped, -np.inf, lower)
        box_upper = np.where(wrapped, np.inf, upper)
    turnable = (upper - lower >= FULL_TURN - TURN_GAP) & ~wrapped & ~robot.prismatic
    return (
        wrapped if _any(wrapped) else None,
        box_lower,
        box_upper,
        turnable if _any(turnable) else None,
    )


class _Restarts:
    """The random restarts of one call, drawn from its generator (made at the first draw)."""

    __slots__ = ("count", "generator", "rng", "robot", "sample_lower", "sample_span")

    def __init__(self, robot: Robot, rng: np.random.Generator | int | None) -> None:
        self.robot = robot
        self.rng = rng
        self.generator: np.random.Generator | None = None
        self.count = 0

    def draw(self) -> np.ndarray:
        """Return a configuration drawn uniformly within the limits, as ``Robot.random`` does.

        ``lower + (upper - lower) u`` with ``u = generator.random(n)`` is what
        ``generator.uniform(lower, upper)`` computes, value for value, without its
        broadcasting machinery; an unlimited joint is drawn in ``[-pi, pi]``.
        """
        if self.generator is None:
            rng = self.rng
            self.generator = (
                rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
            )
            robot = self.robot
            finite = np.isfinite(robot.lower) & np.isfinite(robot.upper)
            self.sample_lower = np.where(finite, robot.lower, -np.pi)
            self.sample_span = np.where(finite, robot.upper, np.pi) - self.sample_lower
        self.count += 1
        return self.sample_lower + self.sample_span * self.generator.random(
            self.sample_span.shape[0]
        )


def _compiled_search(robot: Robot, frame_id: int, position_only: bool, max_step: float) -> Any:
    """The compiled kernel's search (:meth:`_Search.run` in C++) for these settings.

    Made once per robot object, frame and settings (:func:`qpik.solvers.kernel.cached`);
    each call sets its own target. The constants are this module's.
    """

    def make() -> Any:
        compiled = kernels.compiled
        assert compiled is not None and isinstance(robot, PinocchioRobot)
        settings = compiled.IKSettings()
        settings.frame_id = frame_id
        settings.position_only = position_only
        settings.lower, settings.upper = robot.lower, robot.upper
        wrapped, settings.box_lower, settings.box_upper, turnable = _joint_ranges(robot)
        if wrapped is not None:
            settings.wrapped = wrapped
        if turnable is not None:
            settings.turnable = turnable
        settings.max_step = max_step
        settings.lm_base, settings.lm_scale = LM_BASE, LM_SCALE
        settings.stall_iterations = STALL_ITERATIONS
        settings.stall_ratio = STALL_RATIO
        settings.max_attempt_iterations = MAX_ATTEMPT_ITERATIONS
        settings.slow_after, settings.slow_window = SLOW_AFTER, SLOW_WINDOW
        settings.slow_factor_squared = SLOW_FACTOR_SQUARED
        settings.min_promised_decrease = MIN_PROMISED_DECREASE
        settings.at_limit = AT_LIMIT
        settings.full_turn = FULL_TURN
        return compiled.IKSearch(kernels.arm(robot), settings)

    return kernels.cached(robot, ("ik", frame_id, position_only, max_step), make)
