"""Collision avoidance in a control loop: qpik's ``CollisionLimit`` against mink's.

The scene, the same for both: the Panda, its self-collision and five obstacles
in the base frame (:func:`scene`): a floor (a half-space; a plane in MuJoCo),
a table (a box), and a sphere, a capsule and a cylinder where the tool passes.
The robot's geometry is the URDF's collision primitives (spheres and
cylinders), through coal for qpik and compiled by MuJoCo for mink, the
obstacles added to mink's model as mocap geoms. The pairs are qpik's: every
geometry pair of the links checked for self-collision (not adjacent, less the
SRDF's disabled pairs), and every robot geometry against every obstacle;
mink gets exactly these geometry pairs, and its own filter then drops the
base link's pairs with the obstacles (both on bodies welded to the world),
whose distances no joint changes. Both keep ``d >= d_min`` by a velocity
damper, ``n^T (J_b - J_a) dq >= -gain (d - d_min)`` for each geometry pair
within the detection distance, with mink's defaults for gain and minimum
distance (:data:`GAIN`, :data:`MINIMUM_DISTANCE`) and :data:`DETECTION_DISTANCE`.
Below ``d_min`` mink holds a pair, qpik pushes it apart (at most its
``recovery_speed``); qpik also checks each step against the true distances and
halves it where the first-order rows were wrong, a second distance query.

The problem is the step suite's (:mod:`bench.step`): a frame task on the tip
(unit costs), a posture task toward the start (cost 1e-2), position limits
(gain 0.95) and velocity limits, damping 1e-6, ``dt = 10 ms``; mink solves
with DAQP, its fastest solver in the step suite. The target sweeps the tool
through the sphere and then down into the table and along it, through the
capsule and the cylinder (:func:`sweep`); each system starts at the same
configuration and integrates its own ``q``, so each follows the sweep as far as
its limits let it.

Systems:

* ``qpik daqp, collision``: :class:`qpik.solvers.DiffIK` with
  :class:`~qpik.solvers.CollisionLimit` (``compare=False``, the control loop's path);
* ``mink daqp, collision``: ``mink.solve_ik`` with ``CollisionAvoidanceLimit`` as
  its users call it, ``gain=0.85``. mink bounds the displacement ``G dq`` by
  ``gain (d - d_min) / dt``: a velocity where qpik has a length, so at ``dt = 10
  ms`` its damper lets a gap close ``1/dt = 100`` times as far per step;
* ``mink daqp, collision, gain x dt``: the same given ``gain = 0.85 dt``, whose
  rows are qpik's for every pair at or above ``d_min``;
* ``qpik daqp, no collision`` and ``mink daqp, no collision``: the same tasks and
  limits without the collision limit, for reference.

The headline ratio divides qpik's collision step by the faster of the two mink
configurations with collision, in the same run. Timing follows
:mod:`bench.common`: warm-up first, all systems in the same run, interleaved
tick by tick (order rotated), then each alone over the whole sweep. Every
system's configurations are then measured with the same yardstick, qpik's
``Robot.distances`` on the same primitives; before the run the two models'
distances are checked to agree. qpik's time is split, by replaying its
configurations, into the distances, the collision limit's rows and the QP solve.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import mink
import mujoco
import numpy as np
import pinocchio as pin
from matplotlib.figure import Figure
from qpik.robots import (
    Box,
    Capsule,
    Cylinder,
    HalfSpace,
    Obstacle,
    PinocchioRobot,
    Robot,
    Sphere,
    load,
    mujoco_model,
)
from qpik.robots.mujoco_collision import geom_pose_base, mujoco_shape
from qpik.robots.mujoco_model import compile_chain, mujoco_spec
from qpik.robots.obstacles import obstacle_label
from qpik.solvers import (
    CollisionLimit,
    ConfigurationLimit,
    DiffIK,
    FrameTask,
    NoSolution,
    PostureTask,
    StepResult,
    VelocityLimit,
)
from qpik.solvers import kernel as kernels

from . import common, report, step
from .common import Row

logger = logging.getLogger(__name__)

SUITE = "collision"

#: The robot the scene is built for.
ROBOT = "panda"

#: Ticks of the sweep, and untimed warm-up ticks (the sweep's first) before it.
TICKS, QUICK_TICKS = 500, 40
WARMUP, QUICK_WARMUP = 50, 5
#: Rounds of the "alone" timing (each system over the whole sweep per round).
ALONE_ROUNDS, QUICK_ALONE_ROUNDS = 3, 1

DT = step.DT  # [s]
DAMPING = step.DAMPING
POSTURE_COST = step.POSTURE_COST
CONFIGURATION_GAIN = step.CONFIGURATION_GAIN

#: The damper's settings, the same for both systems (mink's defaults for the first two).
GAIN = 0.85
MINIMUM_DISTANCE = 0.005  # [m]
DETECTION_DISTANCE = 0.1  # [m]

#: mink's solver: its fastest in the step suite.
MINK_SOLVER = "daqp"
QPIK_SOLVER = "daqp"

QPIK = "qpik daqp, collision"
MINK = "mink daqp, collision"
#: mink's damper given ``gain * dt``: its rows are then qpik's above ``d_min`` (see the
#: module docstring).
MINK_SCALED = "mink daqp, collision, gain x dt"
MINK_SYSTEMS = (MINK, MINK_SCALED)
#: The same without the collision limit, named apart from the step suite's systems
#: (:mod:`bench.summary` reads every suite's rows by system, robot and metric).
QPIK_FREE = "qpik daqp, no collision"
MINK_FREE = "mink daqp, no collision"

SYSTEMS = (QPIK, MINK, MINK_SCALED, QPIK_FREE, MINK_FREE)

#: The times that ratios are given for.
TIMES = ("step_time_median", "step_time_p90", "step_time_alone_median")

#: The headline ratio: qpik's collision step, alone, over mink's fastest with collision.
HEADLINE = "step_time_alone_median_ratio_to_fastest mink"

#: The goals: the collision step this many times faster than mink's, and no pair
#: closer than ``d_min`` less this margin [m] anywhere on the sweep.
GOAL_SPEEDUP = 20.0
GOAL_MARGIN = 1e-3

#: The two models' distances must agree to this [m] before anything is counted.
SCENE_TOLERANCE = 1e-5
SCENE_CHECKS = 20
#: Deeper overlaps than this [m] are not compared: there the two libraries' penetration
#: depths (EPA's and MuJoCo's) differ by centimetres, and no step of the sweep goes there.
SCENE_DEPTH = 0.01

#: The start configuration: the Panda's usual home, hand down over the table.
Q_START = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])

#: Waypoints of the tool [m] (base frame) and the ticks spent on each leg (fractions).
WAYPOINTS = (
    (0.45, -0.25, 0.45),  # beside the sphere
    (0.45, 0.25, 0.45),  # through it
    (0.45, 0.25, 0.12),  # down into the table
    (0.45, -0.30, 0.12),  # along the table, through the cylinder and the capsule
)
LEGS = (0.1, 0.35, 0.2, 0.35)


def pose(position: Sequence[float], rotation: np.ndarray | None = None) -> np.ndarray:
    """Return the 4x4 transform with ``rotation`` (default identity) and ``position`` [m]."""
    transform = np.eye(4)
    if rotation is not None:
        transform[:3, :3] = rotation
    transform[:3, 3] = position
    return transform


def scene() -> tuple[Obstacle, ...]:
    """Return the five obstacles in the Panda's base frame [m].

    The floor is 0.1 m below the base, where the base link's and the first
    link's spheres (which reach 9 cm below the base) stay 1 cm clear of it.
    """
    along_x = pin.rpy.rpyToMatrix(0.0, math.pi / 2, 0.0)  # z axis along x
    return (
        HalfSpace((0.0, 0.0, 1.0), -0.1, name="floor"),
        Box(pose((0.55, 0.0, 0.1)), (0.4, 0.9, 0.2), name="table"),
        Sphere((0.45, 0.0, 0.45), 0.07, name="sphere"),
        Capsule(pose((0.5, -0.15, 0.24), along_x), 0.04, 0.25, name="capsule"),
        Cylinder(pose((0.45, 0.05, 0.28)), 0.04, 0.16, name="cylinder"),
    )


def sweep(robot: Robot, ticks: int) -> list[np.ndarray]:
    """Return the tool's target pose at each tick (base frame): the waypoints, eased.

    The orientation is the start's throughout; the position goes from the
    start's through :data:`WAYPOINTS`, each leg eased (``(1 - cos(pi s)) / 2``)
    over its share :data:`LEGS` of the ticks.
    """
    start = robot.fk(Q_START)
    points = [start[:3, 3], *(np.array(w) for w in WAYPOINTS)]
    ends = np.cumsum(LEGS) / sum(LEGS) * ticks
    targets = []
    for k in range(ticks):
        leg = min(int(np.searchsorted(ends, k + 1, side="left")), len(LEGS) - 1)
        begin = 0.0 if leg == 0 else ends[leg - 1]
        s = min(1.0, (k + 1 - begin) / (ends[leg] - begin))
        eased = (1.0 - math.cos(math.pi * s)) / 2.0
        targets.append(pose(points[leg] + eased * (points[leg + 1] - points[leg]), start[:3, :3]))
    return targets


# -- the MuJoCo scene ------------------------------------------------------------------------


def mink_scene(robot: PinocchioRobot, obstacles: Sequence[Obstacle]) -> mujoco.MjModel:
    """Return mink's model: the robot's chain and collision geoms, each obstacle a mocap geom.

    The robot's part is ``qpik.robots.mujoco_model``'s, the geoms of the same
    collision URDF that qpik's distances measure.
    """
    spec = mujoco_spec(robot)
    transform_world_base = robot.transform_world_base
    for index, obstacle in enumerate(obstacles):
        kind, size = mujoco_shape(obstacle)
        transform = transform_world_base @ geom_pose_base(obstacle)
        body = spec.worldbody.add_body(
            name=obstacle_label(obstacle, index),
            mocap=True,
            pos=transform[:3, 3],
            quat=pin.Quaternion(transform[:3, :3]).coeffs()[[3, 0, 1, 2]],
        )
        body.add_geom(name=obstacle_label(obstacle, index), type=mujoco.mjtGeom(kind), size=size)
    return compile_chain(spec, robot)


def robot_geoms(model: mujoco.MjModel) -> dict[str, list[int]]:
    """Return each robot body's colliding geoms (the obstacles' mocap bodies left out)."""
    geoms: dict[str, list[int]] = {}
    for g in range(model.ngeom):
        body = int(model.geom_bodyid[g])
        colliding = model.geom_contype[g] or model.geom_conaffinity[g]
        if colliding and model.body_mocapid[body] < 0:
            geoms.setdefault(model.body(body).name, []).append(g)
    return geoms


def geometry_pairs(
    robot: Robot, model: mujoco.MjModel, obstacles: Sequence[Obstacle]
) -> list[tuple[list[int], list[int]]]:
    """Return qpik's geometry pairs as mink's ``geom_pairs``, one geom in each group.

    Self-collision: every geom of ``a`` with every geom of ``b`` for each link
    pair that ``robot.distances`` reports; obstacles: every robot geom with each.
    """
    geoms = robot_geoms(model)
    link_pairs = [(pair.a, pair.b) for pair in robot.distances(robot.middle())]
    pairs = [([g_a], [g_b]) for a, b in link_pairs for g_a in geoms[a] for g_b in geoms[b]]
    for index, obstacle in enumerate(obstacles):
        o = model.geom(obstacle_label(obstacle, index)).id
        pairs += [([g], [o]) for link in geoms.values() for g in link]
    return pairs


def mink_drops(model: mujoco.MjModel, pairs: Sequence[tuple[list[int], list[int]]]) -> set:
    """Return the geom id pairs (sorted) of ``pairs`` that mink's own filter leaves out.

    mink drops a pair whose bodies are welded together or whose welds are
    parent and child: of qpik's pairs, those of a link welded to the world
    (the base) with the obstacles (mocap bodies, children of the world).
    """
    return {
        (min(a[0], b[0]), max(a[0], b[0]))
        for a, b in pairs
        if model.body_mocapid[model.geom_bodyid[b[0]]] >= 0
        and model.body_weldid[model.geom_bodyid[a[0]]] == 0
    }


def pair_links(model: mujoco.MjModel, geom_id_pairs: Sequence[tuple[int, int]]) -> Counter:
    """Count geom pairs by the (unordered) pair of bodies they join, by name."""
    return Counter(
        frozenset((model.body(model.geom_bodyid[a]).name, model.body(model.geom_bodyid[b]).name))
        for a, b in geom_id_pairs
    )


# -- systems ---------------------------------------------------------------------------------


class Loop:
    """One system following the sweep from :data:`Q_START`, integrating its own ``q``.

    Calling it with a tick's target takes one step: ``q <- q + v dt``. A step
    the solver cannot solve leaves ``q`` where it is and is counted.

    Attributes:
        q: The current configuration [rad].
        history: Every ``q`` after a step, in order.
        failures: Steps without a solution.
        results: What each step returned (qpik's ``StepResult``; mink's velocity).
    """

    def __init__(self, solve: Callable[[np.ndarray, np.ndarray], Any], keep: bool = False) -> None:
        self._solve = solve
        self._keep = keep
        self.reset()

    def reset(self) -> None:
        """Return to the start, forgetting the history."""
        self.q = Q_START.copy()
        self.history: list[np.ndarray] = []
        self.failures = 0
        self.results: list[Any] = []

    def __call__(self, target: np.ndarray) -> None:
        try:
            answer = self._solve(self.q, target)
        except (NoSolution, mink.NoSolutionFound):
            self.failures += 1
            answer = None
        if answer is not None:
            velocity = answer.velocity if isinstance(answer, StepResult) else answer
            self.q = self.q + velocity * DT
        self.history.append(self.q)
        if self._keep:
            self.results.append(answer)


def qpik_system(
    robot: Robot, limit: CollisionLimit | None, compare: bool = False
) -> Callable[[np.ndarray, np.ndarray], StepResult]:
    """``DiffIK.step`` with the suite's tasks and limits, the collision limit if given.

    ``compare`` sets the pseudo-inverse beside each step (the agreement suite's use).
    """
    limits = [ConfigurationLimit(robot, gain=CONFIGURATION_GAIN), VelocityLimit(robot)]
    if limit is not None:
        limits.append(limit)
    ik = DiffIK(robot, QPIK_SOLVER, limits=limits, damping=DAMPING, compare=compare)
    frame = FrameTask(robot.tip_frame, np.eye(4), position_cost=1.0, orientation_cost=1.0)
    posture = PostureTask(Q_START, cost=POSTURE_COST)
    tasks = [frame, posture]

    def solve(q: np.ndarray, target: np.ndarray) -> StepResult:
        frame.set_target(target)
        return ik.step(q, tasks, DT)

    return solve


def mink_system(
    robot: PinocchioRobot, model: mujoco.MjModel, limit: mink.CollisionAvoidanceLimit | None
) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """``mink.solve_ik`` with the same tasks and limits, on ``model``."""
    solve = step.MinkStep(robot, MINK_SOLVER, model=model, limits=[] if limit is None else [limit])

    def call(q: np.ndarray, target: np.ndarray) -> np.ndarray:
        return solve(step.Case(q, target, Q_START))

    return call


def collision_limit(robot: Robot, obstacles: Sequence[Obstacle]) -> CollisionLimit:
    """qpik's collision limit with the suite's settings."""
    return CollisionLimit(
        robot,
        obstacles,
        self_collision=True,
        minimum_distance=MINIMUM_DISTANCE,
        detection_distance=DETECTION_DISTANCE,
        gain=GAIN,
    )


def mink_collision_limit(
    model: mujoco.MjModel, pairs: Sequence[tuple[list[int], list[int]]], gain: float = GAIN
) -> mink.CollisionAvoidanceLimit:
    """mink's collision limit with the suite's settings, ``gain`` as mink takes it."""
    return mink.CollisionAvoidanceLimit(
        model,
        pairs,
        gain=gain,
        minimum_distance_from_collisions=MINIMUM_DISTANCE,
        collision_detection_distance=DETECTION_DISTANCE,
    )


# -- checks and measures ---------------------------------------------------------------------


def check_same_scene(
    robot: Robot,
    obstacles: Sequence[Obstacle],
    model: mujoco.MjModel,
    pairs: Sequence[tuple[list[int], list[int]]],
    limit: mink.CollisionAvoidanceLimit,
    configurations: Sequence[np.ndarray],
) -> tuple[int, float]:
    """Raise unless mink's model and pairs are qpik's; return the pairs dropped and the gap.

    ``pairs`` must join the same bodies as often as qpik's geometry pairs
    (``unchecked_distances(..., per_geometry=True)``, what the collision limit
    reads); mink must keep every one of them but those :func:`mink_drops`; and
    at each configuration, each pair of bodies' smallest distance through
    ``mj_geomDistance`` must equal ``robot.distances``' to :data:`SCENE_TOLERANCE`
    (where qpik's is above ``-SCENE_DEPTH``).

    Returns:
        The number of pairs mink's filter dropped, and the largest gap found [m].
    """
    qpik_pairs = robot.unchecked_distances(
        robot.middle(), tuple(obstacles), True, math.inf, per_geometry=True
    )
    expected = Counter(frozenset((pair.a, pair.b)) for pair in qpik_pairs)
    given = pair_links(model, [(a[0], b[0]) for a, b in pairs])
    if given != expected:
        raise RuntimeError(
            f"mink is given {dict(given - expected)} beyond qpik's pairs, and lacks "
            f"{dict(expected - given)}"
        )
    wanted = {(min(a[0], b[0]), max(a[0], b[0])) for a, b in pairs}
    dropped = mink_drops(model, pairs)
    if set(limit.geom_id_pairs) != wanted - dropped:
        raise RuntimeError(
            f"mink kept {len(limit.geom_id_pairs)} geom pairs, expected {len(wanted - dropped)}"
        )
    bodies = {
        (a, b): frozenset(model.body(model.geom_bodyid[g]).name for g in (a, b))
        for a, b in limit.geom_id_pairs
    }
    data = mujoco.MjData(model)
    fromto = np.empty(6)
    worst = 0.0
    for q in configurations:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mink_best: dict[frozenset[str], float] = {}
        for a, b in limit.geom_id_pairs:
            d = mujoco.mj_geomDistance(model, data, a, b, 10.0, fromto)
            key = bodies[(a, b)]
            mink_best[key] = min(d, mink_best.get(key, math.inf))
        for pair in robot.distances(q, obstacles):
            key = frozenset((pair.a, pair.b))
            if key in mink_best and pair.distance >= -SCENE_DEPTH:
                gap = abs(mink_best[key] - pair.distance)
                worst = max(worst, gap)
                if gap > SCENE_TOLERANCE:
                    raise RuntimeError(
                        f"{pair.a}-{pair.b}: MuJoCo {mink_best[key]:.6g} m, qpik "
                        f"{pair.distance:.6g} m at q={np.round(q, 4).tolist()}"
                    )
    return len(dropped), worst


def min_distances(
    robot: Robot, obstacles: Sequence[Obstacle], history: Sequence[np.ndarray]
) -> np.ndarray:
    """Return the smallest signed distance [m] over every pair at each configuration."""
    return np.array([min(pair.distance for pair in robot.distances(q, obstacles)) for q in history])


def tracking_errors(
    robot: Robot, targets: Sequence[np.ndarray], history: Sequence[np.ndarray]
) -> np.ndarray:
    """Return the tool's distance [m] from each tick's target after the step."""
    return np.array(
        [
            np.linalg.norm(robot.fk(q)[:3, 3] - t[:3, 3])
            for q, t in zip(history, targets, strict=True)
        ]
    )


def split_qpik(
    robot: Robot,
    limit: CollisionLimit,
    results: Sequence[StepResult | None],
    step_seconds: np.ndarray,
) -> dict[str, np.ndarray]:
    """Replay qpik's steps: time the collision step's parts at each step's ``q`` [s].

    ``distances`` is the query the step makes (per geometry pair, within the
    detection distance): the compiled kernel's own where it runs, else the
    robot's. ``kernel`` is the kernel call as the step recorded it (its
    ``solve_time_us``: on the compiled kernel the whole call, that query, the
    rows, the QP and the check against the true distances; on the Python kernel
    the QP alone), ``rows_and_qp`` that call less the query, tick by tick, and
    ``python`` what the step (``step_seconds``: timed alone, as the replay is, on
    the same ticks) took beyond the kernel call: checking the input, reading the
    tasks' targets, building the result.
    """
    scene = (
        kernels.collision_scene(robot, limit.obstacles)
        if kernels.choose(None, robot, QPIK_SOLVER) == "compiled"
        else None
    )
    distances, kernel, python = [], [], []
    for result, seconds in zip(results, step_seconds, strict=True):
        if result is None:
            continue
        start = time.perf_counter_ns()
        if scene is not None:
            scene.distances(result.q, DETECTION_DISTANCE, True, limit.self_collision)
        else:
            robot.unchecked_distances(
                result.q,
                limit.obstacles,
                limit.self_collision,
                DETECTION_DISTANCE,
                per_geometry=True,
            )
        distances.append((time.perf_counter_ns() - start) * 1e-9)
        kernel.append(sum(level.solve_time_us for level in result.levels) * 1e-6)
        python.append(seconds - kernel[-1])
    return {
        "distances": np.array(distances),
        "kernel": np.array(kernel),
        "rows_and_qp": np.array(kernel) - np.array(distances),
        "python": np.array(python),
    }


def time_mink_limit(
    limit: mink.CollisionAvoidanceLimit, model: mujoco.MjModel, history: Sequence[np.ndarray]
) -> np.ndarray:
    """Time mink's ``compute_qp_inequalities`` at each configuration of its run [s]."""
    configuration = mink.Configuration(model)
    seconds = []
    for q in [Q_START, *history[:-1]]:
        configuration.update(q)
        start = time.perf_counter_ns()
        limit.compute_qp_inequalities(configuration, DT)
        seconds.append((time.perf_counter_ns() - start) * 1e-9)
    return np.array(seconds)


# -- the suite -------------------------------------------------------------------------------


def measure(ticks: int, warmup: int, rounds: int, seed: int) -> tuple[list[Row], dict[str, Any]]:
    """Run the sweep for every system; return the rows and the plot's series."""
    robot = load(ROBOT)
    assert isinstance(robot, PinocchioRobot)  # bundled robots load from URDF
    obstacles = scene()
    targets = sweep(robot, ticks)
    model = mink_scene(robot, obstacles)
    pairs = geometry_pairs(robot, model, obstacles)
    mink_limits = {
        MINK: mink_collision_limit(model, pairs),
        MINK_SCALED: mink_collision_limit(model, pairs, GAIN * DT),
    }
    rng = np.random.default_rng(seed)
    dropped, scene_gap = check_same_scene(
        robot,
        obstacles,
        model,
        pairs,
        mink_limits[MINK],
        [robot.random(rng) for _ in range(SCENE_CHECKS)],
    )
    qpik_robot = robot.copy()
    loops = {
        QPIK: Loop(qpik_system(qpik_robot, collision_limit(qpik_robot, obstacles)), keep=True),
        **{name: Loop(mink_system(robot, model, limit)) for name, limit in mink_limits.items()},
        QPIK_FREE: Loop(qpik_system(robot.copy(), None)),
        MINK_FREE: Loop(mink_system(robot, mujoco_model(robot), None)),
    }
    for target in targets[:warmup]:
        for loop in loops.values():
            loop(target)
    for loop in loops.values():
        loop.reset()
    timed = common.interleave(targets, loops, desc="collision")
    runs = {name: (loop.history, loop.failures, loop.results) for name, loop in loops.items()}
    alone = common.alone(targets, loops, rounds, reset=lambda name: loops[name].reset())
    rows: list[Row] = []
    series: dict[str, Any] = {}
    for name, (seconds, _) in timed.items():
        history, failures, _ = runs[name]
        us = seconds * 1e6
        rows += common.summary_rows(SUITE, name, ROBOT, "step_time", us, "us")
        rows += common.summary_rows(SUITE, name, ROBOT, "step_time_alone", alone[name] * 1e6, "us")
        distance = min_distances(robot, obstacles, history)
        rows += sweep_rows(name, distance, tracking_errors(robot, targets, history), failures)
        series[name] = {
            "step_time_us": np.percentile(us, np.arange(0, 101, 2)).round(3).tolist(),
            "min_distance_m": [round(float(d), 5) for d in distance],
        }
    split_robot = robot.copy()
    split = split_qpik(
        split_robot, collision_limit(split_robot, obstacles), runs[QPIK][2], alone[QPIK]
    )
    for part, seconds in split.items():
        rows += common.summary_rows(SUITE, QPIK, ROBOT, f"{part}_time", seconds * 1e6, "us")
    for name, limit in mink_limits.items():
        seconds = time_mink_limit(limit, model, runs[name][0])
        rows += common.summary_rows(SUITE, name, ROBOT, "collision_limit_time", seconds * 1e6, "us")
    rows += [
        common.row(SUITE, QPIK, ROBOT, "geometry_pairs", float(len(pairs)), "1"),
        *(
            common.row(SUITE, name, ROBOT, "geometry_pairs", float(len(limit.geom_id_pairs)), "1")
            for name, limit in mink_limits.items()
        ),
        common.row(SUITE, MINK, ROBOT, "geometry_pairs_dropped_by_mink", float(dropped), "1"),
        common.row(SUITE, MINK, ROBOT, "scene_distance_gap_max", scene_gap, "m"),
    ]
    rows += ratio_rows(rows)
    return rows, series


def sweep_rows(name: str, distance: np.ndarray, error: np.ndarray, failures: int) -> list[Row]:
    """Rows of one system's sweep: its smallest distance, how often it overlapped, its tracking.

    Args:
        name: The system.
        distance: The smallest signed distance over every pair after each step [m].
        error: The tool's distance from the target after each step [m].
        failures: Steps the solver found no solution for.
    """
    below = distance < MINIMUM_DISTANCE - GOAL_MARGIN
    return [
        common.row(SUITE, name, ROBOT, "min_distance", float(distance.min()), "m"),
        common.row(
            SUITE, name, ROBOT, "penetrating_ticks", 100.0 * float(np.mean(distance < 0)), "%"
        ),
        common.row(
            SUITE, name, ROBOT, "ticks_below_d_min_less_1_mm", 100.0 * float(np.mean(below)), "%"
        ),
        common.row(SUITE, name, ROBOT, "tracking_error_median", float(np.median(error)), "m"),
        common.row(SUITE, name, ROBOT, "tracking_error_max", float(np.max(error)), "m"),
        common.row(SUITE, name, ROBOT, "failed_steps", float(failures), "1"),
    ]


def ratio_rows(rows: Sequence[Row]) -> list[Row]:
    """The times' ratios, from the rows of one run.

    With the collision limit, ``<time>_ratio_to_fastest mink`` divides by the
    faster of :data:`MINK_SYSTEMS`; without, ``<time>_ratio_to_mink daqp`` by
    :data:`MINK_FREE`. :mod:`bench.summary` derives the same rows from a results
    file that lacks them.
    """
    with_collision = [r for r in rows if r["system"] in (QPIK, *MINK_SYSTEMS)]
    without = [r for r in rows if r["system"] in (QPIK_FREE, MINK_FREE)]
    return common.ratio_to_fastest_rows(with_collision, "mink", TIMES) + common.ratio_rows(
        without, MINK_FREE, TIMES
    )


def plot(figure: Figure, rows: Sequence[Row], series: Any) -> None:
    """Median step time per system, and each system's smallest distance along the sweep."""
    left, right = figure.subplots(1, 2, width_ratios=[2, 3])
    report.grouped_bars(
        left, [r for r in rows if r["metric"] == "step_time_alone_median"], log=True
    )
    left.set_ylabel("median step time, alone [us]")
    left.set_title("one step, with and without collision avoidance", fontsize=9)
    left.legend(fontsize=6)
    for k, name in enumerate(SYSTEMS):
        if name in series:  # qpik's line thicker and on top: mink's scaled one follows it closely
            distance = np.asarray(series[name]["min_distance_m"]) * 1e3
            wide = name == QPIK
            right.plot(
                distance,
                label=name,
                color=f"C{k}",
                lw=2.0 if wide else 1.0,
                zorder=3 if wide else 2,
            )
    right.axhline(MINIMUM_DISTANCE * 1e3, color="black", ls=":", lw=1.0, label="d_min")
    right.axhline(0.0, color="grey", lw=0.8)
    right.set_xlabel("tick")
    right.set_ylabel("smallest distance over all pairs [mm]")
    right.set_ylim(bottom=-40.0, top=15.0)  # the first link stays 10 mm above the floor
    right.legend(fontsize=6)
    right.set_title("the sweep (each system integrates its own q)", fontsize=9)


def run(robots: Sequence[str], quick: bool, out: Path, seed: int = 8) -> list[Row]:
    """Run the sweep on the Panda; write ``collision.json``, ``collision.png`` and the report.

    ``robots`` is ignored: the scene is the Panda's.
    """
    ticks = QUICK_TICKS if quick else TICKS
    warmup = QUICK_WARMUP if quick else WARMUP
    rounds = QUICK_ALONE_ROUNDS if quick else ALONE_ROUNDS
    rows, series = measure(ticks, warmup, rounds, seed)
    meta = common.meta(
        SUITE,
        {
            "robots": [ROBOT],
            "quick": quick,
            "ticks": ticks,
            "warmup_ticks": warmup,
            "alone_rounds": rounds,
            "dt_s": DT,
            "damping": DAMPING,
            "posture_cost": POSTURE_COST,
            "configuration_gain": CONFIGURATION_GAIN,
            "gain": GAIN,
            "minimum_distance_m": MINIMUM_DISTANCE,
            "detection_distance_m": DETECTION_DISTANCE,
            "mink_solver": MINK_SOLVER,
            "obstacles": [repr(o) for o in scene()],
            "waypoints_m": [list(w) for w in WAYPOINTS],
            "rng_seed": seed,
        },
        notes=[
            "The same scene for both: the Panda's collision URDF primitives (coal for qpik, "
            "MuJoCo for mink, the obstacles mocap geoms there), qpik's geometry pairs given to "
            "mink; scene_distance_gap_max is the largest gap between the two models' distances "
            "at random configurations, checked before the run.",
            "mink's filter drops the base link's pairs with the obstacles (both welded to the "
            "world; geometry_pairs_dropped_by_mink), whose distances no joint changes.",
            f"{MINK}: mink as its users call it, gain {GAIN:g}; mink bounds the displacement by "
            "gain (d - d_min) / dt, so at dt = 10 ms the damper lets a gap close 1/dt = 100 "
            f"times as far per step as qpik's. {MINK_SCALED}: given gain {GAIN:g} x dt, its "
            "rows are qpik's above d_min (below, mink holds a pair, qpik pushes it apart).",
            "step_time: all systems interleaved tick by tick, each integrating its own q; "
            "step_time_alone: each system alone over the whole sweep from the start, "
            f"{rounds} round(s), median per tick. The headline ratio divides qpik's collision "
            "step by the faster mink configuration with collision, in the same run.",
            "min_distance: the smallest signed distance over every pair (self-collision and "
            "obstacles) after each step, measured for every system by qpik's Robot.distances; "
            "the first link stays 10 mm above the floor throughout, which caps it.",
            "qpik's split, replayed at its own configurations: distances (the query the "
            "step makes, per geometry pair within the detection distance: the compiled "
            "kernel's own), kernel (the kernel call as the step recorded it: that query, "
            "the damper rows, the QP and the check against the true distances), "
            "rows_and_qp (the difference, tick by tick), python (the step timed alone less "
            "the kernel call, tick by tick: input checks, the tasks' targets, the result). "
            "mink's collision_limit_time: compute_qp_inequalities, timed the same way.",
        ],
    )
    report.write_suite(out, SUITE, rows, meta, series=series, plot=plot)
    return rows
