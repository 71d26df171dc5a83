"""General inequalities ``G dq <= h``: the backends, the row limits, DiffIK and the cascade.

Real solvers and robots, seeded. The QP of (a) is checked against two
independent computations (a KKT certificate with non-negative multipliers
fitted by NNLS, and SciPy's SLSQP); :class:`FrameVelocityLimit` against the
frame's own Jacobian from the robot's public API, on every bundled robot and
kinematics backend.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import scipy.optimize
from qpik.robots import InvalidInput, Robot, UnknownFrame
from qpik.solvers import (
    ActiveRows,
    BoxLimit,
    ConfigurationLimit,
    Constraint,
    DiffIK,
    FrameTask,
    FrameVelocityLimit,
    Limit,
    NoSolution,
    PostureTask,
    Problem,
    RowLimit,
    VelocityLimit,
)
from qpik.solvers.backends import available_solvers, make_backend
from qpik.solvers.kinematics import Kinematics
from qpik.solvers.limits.frame_velocity_limit import INSCRIBED_FRACTION, dodecahedron_normals

pytestmark = [
    pytest.mark.filterwarnings("ignore::qpsolvers.warnings.SparseConversionWarning"),
    pytest.mark.filterwarnings("ignore:The default value of raise_error:PendingDeprecationWarning"),
]

DT = 0.01
DIRECT = ("daqp", "proxqp", "osqp")
QPSOLVERS = tuple(
    s
    for s in available_solvers()
    if s in ("qpsolvers:quadprog", "qpsolvers:clarabel", "qpsolvers:piqp")
)


def interior(robot: Robot, rng: np.random.Generator) -> np.ndarray:
    span = np.where(np.isfinite(robot.upper - robot.lower), robot.upper - robot.lower, 2 * np.pi)
    lower = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    return lower + rng.uniform(0.3, 0.7, robot.dof) * span


def linear_speed(robot: Robot, q: np.ndarray, dq: np.ndarray, frame: str | None = None) -> float:
    """``||J_v dq|| / dt`` [m/s], ``J_v`` from the robot's public Jacobian (base axes)."""
    return float(np.linalg.norm(robot.jacobian(q, frame)[:3] @ dq)) / DT


# -- (a) the backends on a QP with general rows ---------------------------------------------


def general_qp(panda: Robot, rng: np.random.Generator) -> Problem:
    """A real step's ``H, c`` and bounds, and 10 random rows, 3 of them tight at a feasible point.

    The step's unconstrained answer breaks the tight rows, so rows bind at the optimum.
    """
    q = interior(panda, rng)
    tasks = [FrameTask(panda.tip_frame, panda.fk(panda.random(rng))), PostureTask(q, cost=0.1)]
    problem = DiffIK(panda, damping=1e-3).build(q, tasks, 0.1)
    G = rng.normal(size=(10, panda.dof))
    inside = np.clip(np.zeros(panda.dof), problem.lower, problem.upper) * 0.5
    free = np.linalg.solve(problem.H, -problem.c)
    slack = rng.uniform(0.0, 0.02, 10)
    pushed = np.argsort(G @ free - G @ inside)[-3:]  # rows the free answer breaks most
    slack[pushed] = 0.0
    problem.G, problem.h = G, G @ inside + slack
    return problem


def kkt_residual(problem: Problem, x: np.ndarray, active: float) -> tuple[float, float]:
    """Return ``(violation, stationarity)`` of ``x``: both 0 at the QP's optimum.

    Stationarity: ``||H x + c + N^T y|| / ||c||`` for the best ``y >= 0`` (NNLS)
    over the outward normals ``N`` of the constraints within ``active`` of binding.
    """
    assert problem.G is not None and problem.h is not None
    assert problem.lower is not None and problem.upper is not None
    n = problem.n
    violation = max(
        float(np.max(problem.G @ x - problem.h)),
        float(np.max(problem.lower - x)),
        float(np.max(x - problem.upper)),
        0.0,
    )
    eye = np.eye(n)
    normals = [problem.G[problem.G @ x - problem.h >= -active]]
    normals.append(eye[problem.upper - x <= active])
    normals.append(-eye[x - problem.lower <= active])
    N = np.vstack(normals)
    gradient = problem.H @ x + problem.c
    if N.shape[0] == 0:
        return violation, float(np.linalg.norm(gradient)) / float(np.linalg.norm(problem.c))
    _, rest = scipy.optimize.nnls(N.T, -gradient)
    return violation, float(rest) / float(np.linalg.norm(problem.c))


def slsqp(problem: Problem) -> np.ndarray:
    assert problem.G is not None and problem.h is not None
    G, h = problem.G, problem.h
    answer = scipy.optimize.minimize(
        problem.objective,
        np.zeros(problem.n),
        jac=lambda x: problem.H @ x + problem.c,
        bounds=list(zip(problem.lower, problem.upper, strict=True)),
        constraints=[{"type": "ineq", "fun": lambda x: h - G @ x, "jac": lambda x: -G}],
        method="SLSQP",
        options={"ftol": 1e-12, "maxiter": 1000},
    )
    assert answer.success, answer.message
    return answer.x


@pytest.mark.parametrize("solver", DIRECT + QPSOLVERS)
def test_a_general_inequality_qp_meets_an_independent_solution(panda, solver):
    rng = np.random.default_rng(7)
    backend = make_backend(solver)
    accurate = solver != "osqp"  # ADMM: first-order, accurate to its eps_abs = 1e-9
    for _ in range(5):
        problem = general_qp(panda, rng)
        result = backend.solve(problem)
        assert result.found, result.status
        assert result.solver == backend.name  # answered by this solver, not a fallback
        x = result.x
        assert x is not None
        violation, stationarity = kkt_residual(problem, x, active=1e-7)
        assert violation <= (1e-9 if accurate else 1e-7)
        assert stationarity <= (1e-7 if accurate else 1e-4)
        np.testing.assert_allclose(x, slsqp(problem), atol=1e-6)
        assert np.count_nonzero(problem.G @ x - problem.h >= -1e-7) >= 1  # rows do bind


# -- the dodecahedron: inscribed in the ball, containing the ball of radius rho ----------------


def test_the_polytope_of_the_rows_is_inscribed_in_the_ball_with_the_stated_ratio():
    normals = dodecahedron_normals()
    assert normals.shape == (12, 3)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, rtol=0, atol=1e-15)
    # Every vertex of {x : a_i.x <= rho}: the intersection of three planes that meets all 12.
    vertices = []
    for rows in itertools.combinations(range(12), 3):
        M = normals[list(rows)]
        if abs(np.linalg.det(M)) < 1e-9:
            continue
        x = np.linalg.solve(M, np.full(3, INSCRIBED_FRACTION))
        if np.all(normals @ x <= INSCRIBED_FRACTION + 1e-12):
            vertices.append(x)
    vertices = np.unique(np.round(vertices, 12), axis=0)
    assert len(vertices) == 20  # a dodecahedron
    np.testing.assert_allclose(np.linalg.norm(vertices, axis=1), 1.0, rtol=0, atol=1e-12)
    # The face distance is the inscribed radius: the speed guaranteed in every direction.
    assert INSCRIBED_FRACTION == pytest.approx(math.sqrt((5 + 2 * math.sqrt(5)) / 15), abs=1e-15)
    assert INSCRIBED_FRACTION == pytest.approx(0.7947, abs=1e-4)
    directions = np.random.default_rng(3).normal(size=(2000, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    reach = INSCRIBED_FRACTION / np.max(directions @ normals.T, axis=1)  # along each direction
    assert np.min(reach) >= INSCRIBED_FRACTION - 1e-15 and np.max(reach) <= 1.0 + 1e-12


def test_the_rows_are_the_normals_on_the_frames_linear_jacobian(robot, rng):
    limit = FrameVelocityLimit(robot, max_linear_speed=0.25)
    q = interior(robot, rng)
    G, h = limit.compute_constraint(Kinematics(robot, q), DT, None)
    np.testing.assert_allclose(G, dodecahedron_normals() @ robot.jacobian(q)[:3], atol=1e-12)
    np.testing.assert_allclose(h, INSCRIBED_FRACTION * 0.25 * DT, rtol=1e-15)
    # To first order, J_v dq is the frame's displacement over the step.
    dq = rng.uniform(-1e-4, 1e-4, robot.dof)
    moved = robot.fk(robot.integrate(q, dq))[:3, 3] - robot.fk(q)[:3, 3]
    np.testing.assert_allclose(robot.jacobian(q)[:3] @ dq, moved, atol=1e-7)


# -- (b) a frame's speed limit over a trajectory --------------------------------------------


def test_the_frame_speed_never_exceeds_the_limit_while_the_pseudo_inverse_does(robot, rng):
    speed = 0.1  # [m/s], within every bundled arm's joint velocity limits
    limit = FrameVelocityLimit(robot, max_linear_speed=speed)
    ik = DiffIK(robot, limits=[ConfigurationLimit(robot), VelocityLimit(robot), limit])
    q = interior(robot, rng)
    target = robot.fk(robot.random(rng))
    tasks = [FrameTask(robot.tip_frame, target, gain=1.0), PostureTask(q, cost=1e-3)]
    reached = []
    pinv_faster = 0
    for _ in range(30):
        result = ik.step(q, tasks, DT)
        reached.append(linear_speed(robot, q, result.dq))
        assert reached[-1] <= speed * (1 + 1e-9)
        assert result.comparison is not None
        pinv_faster += linear_speed(robot, q, result.comparison.pinv.dq) > speed
        q = result.q_next
    assert pinv_faster == 30  # a far target at gain 1: the unlimited answer is fast
    assert max(reached) >= INSCRIBED_FRACTION * speed * (1 - 1e-9)
    assert any(active.limit == "frame_velocity" for active in result.active_rows)


def test_a_limit_on_another_frame_holds_that_frame(panda, rng):
    limit = FrameVelocityLimit(panda, "panda_link4", max_linear_speed=0.05)
    ik = DiffIK(panda, limits=[ConfigurationLimit(panda), VelocityLimit(panda), limit])
    q = interior(panda, rng)
    tasks = [FrameTask(panda.tip_frame, panda.fk(panda.random(rng)), gain=1.0)]
    fastest = 0.0
    for _ in range(10):
        result = ik.step(q, tasks, DT)
        fastest = max(fastest, linear_speed(panda, q, result.dq, "panda_link4"))
        q = result.q_next
    assert INSCRIBED_FRACTION * 0.05 * (1 - 1e-9) <= fastest <= 0.05 * (1 + 1e-9)


@pytest.mark.parametrize("solver", DIRECT + QPSOLVERS)
def test_every_backend_keeps_the_frame_speed_within_its_tolerance(panda, rng, solver):
    speed = 0.1
    limit = FrameVelocityLimit(panda, max_linear_speed=speed)
    ik = DiffIK(panda, solver, limits=[ConfigurationLimit(panda), VelocityLimit(panda), limit])
    q = interior(panda, rng)
    tasks = [FrameTask(panda.tip_frame, panda.fk(panda.random(rng)), gain=1.0)]
    slack = ik.backend.tolerance / DT  # a row broken by the solver's tolerance [m/s]
    for _ in range(10):
        result = ik.step(q, tasks, DT)
        assert linear_speed(panda, q, result.dq) <= speed * (1 + 1e-9) + slack
        q = result.q_next


# -- (c) the strict cascade carries the rows to every level ---------------------------------


def cascade(robot: Robot, q: np.ndarray, rng: np.random.Generator, *, position_first: bool):
    """Three levels toward a far pose: the frame speed binds at level 0 or at level 1."""
    target = robot.fk(robot.random(rng))
    position = FrameTask(robot.tip_frame, target, orientation_cost=0.0, gain=1.0)
    orientation = FrameTask(robot.tip_frame, target, position_cost=0.0, gain=1.0)
    position.priority, orientation.priority = (0, 1) if position_first else (1, 0)
    posture = PostureTask(robot.middle(), priority=2, gain=1.0)
    return [position, orientation, posture]


@pytest.mark.parametrize("position_first", [True, False])
def test_the_strict_cascade_never_breaks_the_frame_speed(robot, rng, position_first):
    speed = 0.05
    box = [ConfigurationLimit(robot), VelocityLimit(robot)]
    limited = box + [FrameVelocityLimit(robot, max_linear_speed=speed)]
    strict = DiffIK(robot, damping=1e-4, mode="strict", limits=limited)
    for _ in range(3):
        q = interior(robot, rng)
        tasks = cascade(robot, q, rng, position_first=position_first)
        result = strict.step(q, tasks, DT)
        assert len(result.levels) == 3
        assert linear_speed(robot, q, result.dq) <= speed * (1 + 1e-9)
        assert result.active_rows and result.active_rows[0].limit == "frame_velocity"
        # The lower levels never undo what the top level achieved within the same limits.
        top = [t for t in tasks if t.priority == 0]
        alone = DiffIK(robot, damping=1e-4, limits=limited).step(q, top, DT)
        for item in result.evaluated:
            if item.task.priority == 0:
                A, _ = item.residual()
                np.testing.assert_allclose(A @ result.dq, A @ alone.dq, atol=1e-6)


def test_a_slack_frame_speed_leaves_the_strict_cascade_unchanged(robot, rng):
    box = [ConfigurationLimit(robot), VelocityLimit(robot)]
    slack = DiffIK(
        robot,
        damping=1e-4,
        mode="strict",
        limits=box + [FrameVelocityLimit(robot, max_linear_speed=1e3)],
    )
    plain = DiffIK(robot, damping=1e-4, mode="strict", limits=box)
    for _ in range(3):
        q = interior(robot, rng)
        tasks = cascade(robot, q, rng, position_first=True)
        for task in tasks:  # a near target: limits inactive
            if isinstance(task, FrameTask):
                task.set_target(robot.fk(robot.integrate(q, rng.uniform(-1e-3, 1e-3, robot.dof))))
        with_rows = slack.step(q, tasks, DT)
        assert with_rows.inequalities is not None and with_rows.active_rows == ()
        np.testing.assert_allclose(with_rows.dq, plain.step(q, tasks, DT).dq, rtol=0, atol=1e-9)


# -- (d) a row limit without rows costs nothing and changes nothing --------------------------


class Silent(RowLimit):
    """A row limit that never has rows."""

    name = "silent"

    def __init__(self, robot: Robot) -> None:
        super().__init__(robot.dof)

    def compute_constraint(self, kinematics, dt, velocity_previous) -> Constraint:
        return Constraint()


@pytest.mark.parametrize("solver", DIRECT)
@pytest.mark.parametrize("mode", ["weighted", "strict"])
def test_row_limits_without_rows_give_the_box_only_step(panda, solver, mode):
    rng = np.random.default_rng(11)
    box = [ConfigurationLimit(panda), VelocityLimit(panda)]
    idle = [FrameVelocityLimit(panda, max_linear_speed=math.inf), Silent(panda)]
    with_idle = DiffIK(panda, solver, mode=mode, limits=box + idle)
    plain = DiffIK(panda, solver, mode=mode, limits=box)
    for _ in range(5):
        q = interior(panda, rng)
        target = panda.fk(panda.random(rng))
        tasks = [
            FrameTask(panda.tip_frame, target, orientation_cost=0.0),
            PostureTask(panda.middle(), cost=1e-2, priority=1),
        ]
        a, b = with_idle.step(q, tasks, DT), plain.step(q, tasks, DT)
        assert a.inequalities is None and a.active_rows == ()
        np.testing.assert_allclose(a.dq, b.dq, rtol=0, atol=1e-12)
        assert a.active_limits == b.active_limits
        assert with_idle.build(q, tasks, DT).G is None


def test_the_box_only_shortcut_equals_solving_the_problem_with_rows(panda):
    """No rows: DAQP's ``solve_box``; a slack row added: its general ``solve``. Same answer.

    The compiled kernel's box QP (another exact solver) gives it too, to DAQP's
    primal tolerance: it puts an active bound exactly where DAQP may stop 1e-9 short.
    """
    rng = np.random.default_rng(12)
    box = [ConfigurationLimit(panda), VelocityLimit(panda)]
    for _ in range(5):
        q = interior(panda, rng)
        tasks = [FrameTask(panda.tip_frame, panda.fk(panda.random(rng)))]
        shortcut = DiffIK(panda, limits=box, kernel="python").step(q, tasks, DT)
        problem = DiffIK(panda, limits=box).build(q, tasks, DT)
        problem.G, problem.h = np.zeros((1, panda.dof)), np.ones(1)
        general = make_backend("daqp").solve(problem)
        assert general.x is not None
        np.testing.assert_allclose(shortcut.dq, general.x, rtol=0, atol=1e-12)
        compiled = DiffIK(panda, limits=box).step(q, tasks, DT)
        np.testing.assert_allclose(compiled.dq, general.x, rtol=0, atol=1e-9)


# -- the rows in the step's problem and result ----------------------------------------------


def test_build_and_the_result_carry_the_rows_and_name_the_binding_ones(panda, rng):
    speed = 0.1
    limits = [VelocityLimit(panda), FrameVelocityLimit(panda, max_linear_speed=speed)]
    ik = DiffIK(panda, limits=limits)
    q = interior(panda, rng)
    tasks = [FrameTask(panda.tip_frame, panda.fk(panda.random(rng)), gain=1.0)]
    problem = ik.build(q, tasks, DT)
    assert problem.G is not None and problem.h is not None and problem.G.shape == (12, 7)
    np.testing.assert_allclose(problem.G, dodecahedron_normals() @ panda.jacobian(q)[:3])
    assert problem.box is not None and problem.box.limit_names == ("velocity",)
    result = ik.step(q, tasks, DT)
    again = make_backend("qpsolvers:quadprog").solve(problem)
    assert again.x is not None
    np.testing.assert_allclose(again.x, result.dq, atol=1e-7)
    assert result.inequalities is not None
    assert result.inequalities.limit_names == ("frame_velocity",)
    (active,) = result.active_rows
    assert isinstance(active, ActiveRows) and active.limit == "frame_velocity"
    slack = problem.h - problem.G @ result.dq
    assert active.rows == tuple(np.flatnonzero(slack <= 1e-9 * np.linalg.norm(problem.G, axis=1)))
    assert 1 <= len(active.rows) <= 3  # a face, an edge or a vertex of the polytope


def test_two_row_limits_stack_their_rows_in_order(panda, rng):
    slow = FrameVelocityLimit(panda, max_linear_speed=0.02)
    elbow = FrameVelocityLimit(panda, "panda_link4", max_linear_speed=5.0)
    ik = DiffIK(panda, limits=[elbow, VelocityLimit(panda), slow])
    q = interior(panda, rng)
    result = ik.step(q, [FrameTask(panda.tip_frame, panda.fk(panda.random(rng)))], DT)
    rows = result.inequalities
    assert rows is not None and rows.G.shape == (24, 7) and rows.stops == (12, 24)
    np.testing.assert_allclose(
        rows.G[:12], dodecahedron_normals() @ panda.jacobian(q, "panda_link4")[:3]
    )
    assert [a.limit for a in result.active_rows] == ["frame_velocity"]
    assert linear_speed(panda, q, result.dq) <= 0.02 * (1 + 1e-9)


class Plane(RowLimit):
    """``sum(dq) <= bound``: one fixed row."""

    name = "plane"

    def __init__(self, robot: Robot, bound: float) -> None:
        super().__init__(robot.dof)
        self.row = np.ones((1, robot.dof))
        self.bound = np.array([bound])

    def compute_constraint(self, kinematics, dt, velocity_previous) -> Constraint:
        return Constraint(self.row, self.bound)


@pytest.mark.parametrize("mode", ["weighted", "strict"])
def test_a_row_limit_binds_in_the_step_as_in_its_problem(panda, mode):
    rng = np.random.default_rng(13)
    ik = DiffIK(panda, mode=mode, limits=[VelocityLimit(panda), Plane(panda, 1e-3)])
    for _ in range(3):
        q = interior(panda, rng)
        tasks = [
            FrameTask(panda.tip_frame, panda.fk(panda.random(rng)), gain=1.0),
            PostureTask(panda.middle(), cost=1e-2, priority=1),
        ]
        result = ik.step(q, tasks, DT)
        assert float(np.sum(result.dq)) <= 1e-3 + 1e-12
        assert result.active_rows == (ActiveRows("plane", (0,)),)
        if mode == "weighted":
            again = make_backend("qpsolvers:quadprog").solve(ik.build(q, tasks, DT))
            assert again.x is not None
            np.testing.assert_allclose(again.x, result.dq, atol=1e-7)


def test_contradicting_rows_raise_no_solution(panda):
    class Contradiction(Silent):
        name = "contradiction"

        def compute_constraint(self, kinematics, dt, velocity_previous) -> Constraint:
            row = np.zeros((2, 7))
            row[0, 0], row[1, 0] = 1.0, -1.0
            return Constraint(row, np.array([-0.01, -0.01]))  # dq_0 <= -0.01 and >= 0.01

    ik = DiffIK(panda, limits=[VelocityLimit(panda), Contradiction(panda)])
    with pytest.raises(NoSolution) as info:
        ik.step(panda.middle(), [PostureTask(panda.middle())], DT)
    assert info.value.problem is not None and info.value.problem.G is not None


def test_assigned_limits_are_checked_and_split(panda, rng):
    ik = DiffIK(panda)
    ik.limits = [FrameVelocityLimit(panda, max_linear_speed=0.01)]
    q = interior(panda, rng)
    result = ik.step(q, [FrameTask(panda.tip_frame, panda.fk(panda.random(rng)))], DT)
    assert linear_speed(panda, q, result.dq) <= 0.01 * (1 + 1e-9)
    assert result.box.limit_names == ()
    with pytest.raises(InvalidInput, match=r"limits\[0\]"):
        ik.limits = ["fast"]


# -- (e) bad input is a typed error naming the field ----------------------------------------


@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, -math.inf, "fast", True, None])
def test_a_bad_speed_is_refused(panda, value):
    with pytest.raises(InvalidInput) as info:
        FrameVelocityLimit(panda, max_linear_speed=value)
    assert info.value.field == "max_linear_speed"


def test_bad_frames_and_robots_are_refused(panda):
    with pytest.raises(UnknownFrame) as unknown:
        FrameVelocityLimit(panda, "elbow", max_linear_speed=1.0)
    assert unknown.value.field == "frame" and unknown.value.name == "elbow"
    with pytest.raises(InvalidInput) as frame:
        FrameVelocityLimit(panda, 3, max_linear_speed=1.0)
    assert frame.value.field == "frame"
    with pytest.raises(InvalidInput) as robot:
        FrameVelocityLimit("panda", max_linear_speed=1.0)
    assert robot.value.field == "robot"
    assert (
        FrameVelocityLimit(panda, max_linear_speed=math.inf)
        .compute_constraint(Kinematics(panda, panda.middle()), DT, None)
        .inactive
    )


def test_malformed_rows_and_missing_frames_are_named_after_the_limit(panda):
    class Crooked(Silent):
        def compute_constraint(self, kinematics, dt, velocity_previous) -> Constraint:
            return Constraint(np.zeros((2, 6)), np.zeros(2))

    class Elsewhere(Silent):
        def compute_constraint(self, kinematics, dt, velocity_previous) -> Constraint:
            kinematics.frame("elbow")
            return Constraint()

    task = PostureTask(panda.middle())
    with pytest.raises(InvalidInput) as crooked:
        DiffIK(panda).step(
            panda.middle(), [task], DT, limits=[VelocityLimit(panda), Crooked(panda)]
        )
    assert crooked.value.field == "limits[1]"
    with pytest.raises(UnknownFrame) as elsewhere:
        DiffIK(panda, limits=[Elsewhere(panda)]).step(panda.middle(), [task], DT)
    assert elsewhere.value.field == "limits[0].frame"


def test_a_limit_that_gives_neither_form_is_refused(panda):
    class Neither(Limit):
        name = "neither"

    with pytest.raises(InvalidInput) as info:
        DiffIK(panda, limits=[VelocityLimit(panda), Neither(panda.dof)])
    assert info.value.field == "limits[1]" and "BoxLimit or a RowLimit" in str(info.value)
    assert isinstance(VelocityLimit(panda), BoxLimit)
    assert isinstance(FrameVelocityLimit(panda, max_linear_speed=1.0), RowLimit)


def test_the_rows_of_one_step_do_not_linger_in_the_next(panda, rng):
    box = [ConfigurationLimit(panda), VelocityLimit(panda)]
    ik = DiffIK(panda, limits=box)
    plain = DiffIK(panda, limits=box)
    q = interior(panda, rng)
    tasks = [FrameTask(panda.tip_frame, panda.fk(panda.random(rng)), gain=1.0)]
    slow = box + [FrameVelocityLimit(panda, max_linear_speed=0.01)]
    assert ik.step(q, tasks, DT, limits=slow).inequalities is not None
    after = ik.step(q, tasks, DT)
    assert after.inequalities is None and ik.build(q, tasks, DT).G is None
    np.testing.assert_allclose(after.dq, plain.step(q, tasks, DT).dq, rtol=0, atol=1e-12)
    assert linear_speed(panda, q, after.dq) > 0.01  # the limit is gone
