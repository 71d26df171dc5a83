"""CollisionLimit: the velocity damper rows, the step's collision reports, and the sweeps.

The rows are held to finite differences of the robot's own distances; the
sweeps check every QP step against an independent distance query over every
pair (no detection cut-off, no broad phase), on real robots, every backend and
both modes, while the pseudo-inverse comparison reports the penetration it
would make.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from collision_scene import SCENE, STARTS, pose
from qpik.robots import Capsule, InvalidInput, Robot, Sphere, load
from qpik.solvers import (
    CollisionLimit,
    ConfigurationLimit,
    DiffIK,
    FrameTask,
    PostureTask,
    VelocityLimit,
)
from qpik.solvers.backends import available_solvers
from qpik.solvers.kinematics import Kinematics

pytestmark = [
    pytest.mark.filterwarnings("ignore::qpsolvers.warnings.SparseConversionWarning"),
    pytest.mark.filterwarnings("ignore:The default value of raise_error:PendingDeprecationWarning"),
]

DT = 0.01

#: What the sweeps allow below the minimum distance [m]: the rows are exact to
#: first order, so each step may end a little inside (docs/formulation.md).
TOLERANCE = 1e-3

BACKENDS = tuple(
    s
    for s in available_solvers()
    if s in ("daqp", "proxqp", "osqp", "qpsolvers:quadprog", "qpsolvers:clarabel")
)


def sweep_target(start: np.ndarray, s: float) -> np.ndarray:
    """The tool's target at ``s`` in [0, 1]: across, through the ball, then into the table."""
    if s < 0.5:
        u = s / 0.5
        position = (1 - u) * np.array([0.45, -0.35, 0.45]) + u * np.array([0.45, 0.35, 0.45])
    else:
        u = (s - 0.5) / 0.5
        position = (1 - u) * np.array([0.45, 0.35, 0.45]) + u * np.array([0.5, 0.0, 0.05])
    target = start.copy()
    target[:3, 3] = position
    return target


def min_distance(robot: Robot, q: np.ndarray, obstacles: tuple = SCENE) -> float:
    """Every pair, no cut-off: the independent check of a step."""
    return min(pair.distance for pair in robot.distances(q, obstacles, self_collision=True))


@pytest.fixture(scope="module", params=["panda", "ur5"])
def arm(request: pytest.FixtureRequest) -> Robot:
    return load(request.param)


# -- the rows ---------------------------------------------------------------------------------


#: Central-difference step [rad]: coal's GJK gives distances to ~1e-7 m (spheres,
#: cylinders and convex hulls alike), so a shorter step measures its noise, and a hull
#: switches features within a longer one: the tolerance is 1 mm/rad and 2 %.
FD_STEP = 1e-3


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_each_row_is_the_rate_of_its_distance(name: str) -> None:
    """``g^T u = -d/ds d(q + s u)`` at ``s = 0`` by central differences, links and obstacles."""
    robot = load(name)
    limit = CollisionLimit(robot, SCENE)
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(6):
        q = robot.random(rng)
        for pair in robot.distances(q, SCENE, max_distance=0.3):
            if pair.distance < 1e-3:  # overlapping or touching convex hulls: not smooth
                continue
            (g,), _ = limit.damper_rows(Kinematics(robot, q), [pair], DT)
            u = rng.normal(size=robot.dof)
            u /= np.linalg.norm(u)
            step = FD_STEP

            def distance(x: np.ndarray, pair=pair) -> float:
                (found,) = [p for p in robot.distances(x, SCENE) if (p.a, p.b) == (pair.a, pair.b)]
                return found.distance

            rate = (distance(q + step * u) - distance(q - step * u)) / (2 * step)
            assert -g @ u == pytest.approx(rate, abs=1e-3 + 2e-2 * abs(rate)), (pair.a, pair.b)
            checked += 1
    assert checked > 20


def test_rows_below_the_minimum_distance_ask_for_separation(panda: Robot) -> None:
    """``h = gain (d - d_min)`` above ``d_min``; below, ``max(gain (d - d_min), -v_rec dt)``."""
    limit = CollisionLimit(panda, SCENE, gain=0.5, recovery_speed=0.02)
    q = np.array(STARTS["panda"])
    kinematics = Kinematics(panda, q)
    (pair,) = [p for p in panda.distances(q, SCENE) if p.b == "ball"][:1]
    shifted = [
        type(pair)(pair.a, pair.b, d, pair.point_a, pair.point_b, pair.normal)
        for d in (0.05, 0.005, 0.0048, -0.01)
    ]
    _, h = limit.damper_rows(kinematics, shifted, DT)
    assert h.tolist() == pytest.approx([0.5 * 0.045, 0.0, -0.5 * 0.0002, -0.02 * DT])


# -- the sweeps -------------------------------------------------------------------------------


def run_sweep(
    robot: Robot, solver: str, mode: str, ticks: int = 500
) -> tuple[float, int, int, list[str]]:
    """Drive the tool through the ball and into the table; check every step independently.

    Returns the smallest distance of any QP step, the pinv steps that would
    penetrate, the steps whose pinv report disagreed with an independent query,
    and the statuses seen.
    """
    limit = CollisionLimit(robot, SCENE)
    ik = DiffIK(robot, solver, limits=[ConfigurationLimit(robot), VelocityLimit(robot), limit])
    q = np.array(STARTS[robot.name])
    start = Kinematics(robot, q).frame(robot.tip_frame)[0].copy()
    task = FrameTask(robot.tip_frame, start, orientation_cost=0.1)
    posture = PostureTask(q, cost=1e-3, priority=1 if mode == "strict" else 0)
    worst = math.inf
    penetrating = disagreeing = 0
    statuses = []
    for tick in range(ticks):
        task.set_target(sweep_target(start, tick / (ticks - 1)))
        result = ik.step(q, [task, posture], DT, mode=mode)
        assert result.comparison is not None
        statuses.append(result.status)
        q = result.q_next
        worst = min(worst, min_distance(robot, q))
        pinv = result.comparison.pinv.collision
        assert pinv is not None
        if pinv.penetrating:
            penetrating += 1
            if pinv.min_distance != pytest.approx(
                min_distance(robot, result.comparison.pinv.q_next), abs=1e-9
            ):
                disagreeing += 1
    return worst, penetrating, disagreeing, statuses


@pytest.mark.parametrize("solver", BACKENDS)
def test_sweep_keeps_every_pair_apart(arm: Robot, solver: str) -> None:
    worst, penetrating, disagreeing, statuses = run_sweep(arm, solver, "weighted")
    assert worst >= CollisionLimit(arm).minimum_distance - TOLERANCE
    assert penetrating > 50  # the pseudo-inverse would go through the ball and the table
    assert disagreeing == 0
    assert set(statuses) == {"ok"}


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_sweep_keeps_every_pair_apart_on_mujoco(name: str) -> None:
    """The same sweep on the MuJoCo backend: MuJoCo's kinematics and its own distances."""
    robot = load(name, backend="mujoco")
    worst, penetrating, disagreeing, _ = run_sweep(robot, "daqp", "weighted")
    assert worst >= CollisionLimit(robot).minimum_distance - TOLERANCE
    assert penetrating > 50 and disagreeing == 0


@pytest.mark.parametrize("solver", ["daqp", "proxqp"])
def test_sweep_keeps_every_pair_apart_in_the_cascade(arm: Robot, solver: str) -> None:
    worst, penetrating, _, _ = run_sweep(arm, solver, "strict")
    assert worst >= CollisionLimit(arm).minimum_distance - TOLERANCE
    assert penetrating > 50


#: Where each arm's tool is driven to fold it onto itself: beside its own base.
FOLD_GOALS = {"panda": [0.05, 0.0, 0.3], "ur5": [0.0, 0.0, 0.2]}


@pytest.mark.parametrize("mode", ["weighted", "strict"])
def test_folding_onto_itself_keeps_the_links_apart(arm: Robot, mode: str) -> None:
    """The tool driven to the arm's own base over 300 ticks, held there 200 more."""
    limit = CollisionLimit(arm, self_collision=True)
    ik = DiffIK(arm, limits=[ConfigurationLimit(arm), VelocityLimit(arm), limit])
    q = np.array(STARTS[arm.name])
    start = Kinematics(arm, q).frame(arm.tip_frame)[0].copy()
    task = FrameTask(arm.tip_frame, start, orientation_cost=0.0)
    posture = PostureTask(q.copy(), cost=1e-3, priority=1 if mode == "strict" else 0)
    goal = np.array(FOLD_GOALS[arm.name])
    worst, penetrating = math.inf, 0
    for tick in range(500):
        s = min(1.0, tick / 300)
        target = start.copy()
        target[:3, 3] = (1 - s) * start[:3, 3] + s * goal
        task.set_target(target)
        result = ik.step(q, [task, posture], DT, mode=mode)
        q = result.q_next
        worst = min(worst, min_distance(arm, q, ()))
        assert result.comparison is not None and result.comparison.pinv.collision is not None
        penetrating += bool(result.comparison.pinv.collision.penetrating)
    assert worst >= limit.minimum_distance - TOLERANCE
    assert penetrating > 50


# -- a start in collision, and the reports ----------------------------------------------------


def test_a_start_in_collision_is_reported_and_separates(panda: Robot) -> None:
    q = np.array(STARTS["panda"])
    hand = Kinematics(panda, q).frame("panda_hand")[0][:3, 3]
    ball = Sphere(hand + [0.0, 0.0, 0.05], 0.06, name="ball")  # through the hand
    limit = CollisionLimit(panda, [ball])
    ik = DiffIK(panda, limits=[ConfigurationLimit(panda), VelocityLimit(panda), limit])
    posture = PostureTask(q, cost=1.0)
    before = min_distance(panda, q, (ball,))
    assert before < -0.01
    result = ik.step(q, [posture], DT)
    assert result.status == "recovered"
    report = result.collision
    assert report is not None and report.penetrating
    assert any(pair.distance < 0 for pair in report.active_pairs)
    assert report.min_distance == pytest.approx(min_distance(panda, result.q_next, (ball,)))
    distances = [before]
    for _ in range(200):
        q = ik.step(q, [posture], DT).q_next
        distances.append(min_distance(panda, q, (ball,)))
    # never closer than it was (to the check's slack), and out in the end
    assert all(b >= a - 1.1e-4 for a, b in zip(distances, distances[1:], strict=False))
    assert distances[-1] >= limit.minimum_distance - TOLERANCE


def test_reports_name_the_binding_pairs(panda: Robot) -> None:
    limit = CollisionLimit(panda, SCENE)
    ik = DiffIK(panda, limits=[ConfigurationLimit(panda), VelocityLimit(panda), limit])
    q = np.array(STARTS["panda"])
    start = Kinematics(panda, q).frame(panda.tip_frame)[0].copy()
    target = start.copy()
    target[:3, 3] = [0.45, 0.0, 0.45]  # the ball's centre
    task = FrameTask(panda.tip_frame, target)
    bound = 0
    for _ in range(60):
        result = ik.step(q, [task], DT)
        report = result.collision
        assert report is not None
        G, h = result.collision_rows.constraint if result.collision_rows else (None, None)
        for index in report.binding:
            pair = report.active_pairs[index]
            assert pair.b in {"ball", "table", "floor"} or pair.b.startswith("panda_")
            assert G is not None and h is not None
            assert G[index] @ result.dq == pytest.approx(h[index], abs=1e-6)
        bound += bool(report.binding)
        assert report.step_scale in (1.0, 0.5, 0.25, 0.125, 0.0)
        q = result.q_next
    assert bound > 10
    assert DiffIK(panda).step(q, [task], DT).collision is None
    comparison = DiffIK(panda).step(q, [task], DT).comparison
    assert comparison is not None and comparison.pinv.collision is None


# -- input ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"gain": 0.0}, "gain"),
        ({"gain": 1.5}, "gain"),
        ({"gain": math.nan}, "gain"),
        ({"minimum_distance": 0.2}, "detection_distance"),
        ({"detection_distance": "far"}, "detection_distance"),
        ({"recovery_speed": -1.0}, "recovery_speed"),
        ({"self_collision": "yes"}, "self_collision"),
        ({"obstacles": Sphere([0, 0, 0], 0.1)}, "obstacles"),
        ({"obstacles": [Sphere([0, 0, 0], 0.1), "wall"]}, "obstacles[1]"),
        ({"obstacles": [Sphere([0, 0, 0], 0.1, name="panda_link3")]}, "obstacles[0].name"),
    ],
)
def test_bad_arguments_name_the_field(panda: Robot, options: dict, field: str) -> None:
    with pytest.raises(InvalidInput) as raised:
        CollisionLimit(panda, **options)
    assert raised.value.field == field


def test_one_collision_limit_per_step(panda: Robot) -> None:
    with pytest.raises(InvalidInput) as raised:
        DiffIK(panda, limits=[CollisionLimit(panda), CollisionLimit(panda, SCENE)])
    assert raised.value.field == "limits[1]"
    assert "one CollisionLimit" in str(raised.value)


# -- collision-free IK --------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_ik_success_is_collision_free(name: str) -> None:
    """Targets from random collision-free configurations; every success checked independently."""
    from qpik.solvers import solve_ik

    robot = load(name)
    scene = (*SCENE[1:], Capsule(pose([0.3, -0.4, 0.5]), 0.05, 0.3, name="post"))
    rng = np.random.default_rng(3)
    successes = targets = 0
    while targets < 30:
        q = robot.random(rng)
        if min_distance(robot, q, scene) < 0.02:
            continue
        targets += 1
        solution = solve_ik(
            robot, robot.fk(q), obstacles=scene, self_collision=True, timeout_ms=50.0, rng=targets
        )
        nearest = min_distance(robot, solution.q, scene)
        assert solution.min_distance == (pytest.approx(nearest) if nearest <= 0.1 else math.inf)
        if solution.success:
            successes += 1
            assert solution.status == "converged"
            assert min_distance(robot, solution.q, scene) >= 0.005
        else:
            assert solution.status in ("collision", "timeout")
    assert successes >= 27


def test_ik_reports_collision_when_every_solution_collides(panda: Robot) -> None:
    from qpik.solvers import solve_ik

    q = np.array(STARTS["panda"])
    target = panda.fk(q)
    ball = Sphere(target[:3, 3], 0.05, name="ball")  # around the target itself
    solution = solve_ik(panda, target, obstacles=[ball], timeout_ms=20.0)
    assert not solution.success and solution.status == "collision"
    assert solution.position_error <= 1e-5 and solution.min_distance is not None
    assert solution.min_distance < 0.005
    free = solve_ik(panda, target, timeout_ms=20.0)
    assert free.success and free.min_distance is None
