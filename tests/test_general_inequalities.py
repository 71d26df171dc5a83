"""General inequalities ``G dq <= h``: the backends, the row limits, DiffIK and the cascade.

Real solvers and robots, seeded. The QP of (a) is checked against two
independent computations (a KKT certificate with non-negative multipliers
fitted by NNLS, and SciPy's SLSQP).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize
from qpik.robots import InvalidInput, Robot, UnknownFrame
from qpik.solvers import (
    ActiveRows,
    ConfigurationLimit,
    Constraint,
    DiffIK,
    FrameTask,
    NoSolution,
    PostureTask,
    Problem,
    RowLimit,
    VelocityLimit,
)
from qpik.solvers.backends import available_solvers, make_backend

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
    idle = [Silent(panda), Silent(panda)]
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
    """No rows: ``solve_box``; a slack row added: the general ``solve``. Same answer."""
    rng = np.random.default_rng(12)
    box = [ConfigurationLimit(panda), VelocityLimit(panda)]
    for _ in range(5):
        q = interior(panda, rng)
        tasks = [FrameTask(panda.tip_frame, panda.fk(panda.random(rng)))]
        shortcut = DiffIK(panda, limits=box).step(q, tasks, DT)
        problem = DiffIK(panda, limits=box).build(q, tasks, DT)
        problem.G, problem.h = np.zeros((1, panda.dof)), np.ones(1)
        general = make_backend("daqp").solve(problem)
        assert general.x is not None
        np.testing.assert_allclose(shortcut.dq, general.x, rtol=0, atol=1e-12)


# -- the rows in the step's problem and result ----------------------------------------------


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


# -- (e) bad input is a typed error naming the field ----------------------------------------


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
