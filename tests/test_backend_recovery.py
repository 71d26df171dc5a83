"""A solve the solver does not report as solved is checked, then answered by a fallback.

* At and near the singular configurations of every bundled robot, every
  backend's DiffIK steps (weighted and strict, damped and not) return a finite
  velocity within the velocity and configuration limits: where the solver
  stops short (OSQP "solved inaccurate", ProxQP calling a degenerate feasible
  set infeasible), the status names the fallback that answered.
* The mechanism itself, on real solvers held to an iteration cap they cannot
  solve within: the answer equals an independent one (bounded least squares by
  BVLS), the status says what was done, the lean ``solve_box`` path recovers
  cold and warm; a real unconverged answer is kept only when it passes the KKT
  check; an empty box and contradictory rows are still reported as not found.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
import qpsolvers
from qpik.robots import Robot, available, load
from qpik.solvers import DiffIK, FrameTask, PostureTask
from qpik.solvers.backends import make_backend
from qpik.solvers.backends.backend import FALLBACKS
from qpik.solvers.problem import Problem
from scipy.optimize import lsq_linear
from singular_configurations import near_singular_targets, singular_configuration

pytestmark = [
    pytest.mark.filterwarnings("ignore::qpsolvers.warnings.SparseConversionWarning"),
    pytest.mark.filterwarnings("ignore:Clarabel.rs terminated:UserWarning"),
    # qpsolvers' own call of OSQP's solve(), not ours (ours passes raise_error=False)
    pytest.mark.filterwarnings("ignore:The default value of raise_error:PendingDeprecationWarning"),
    # qpsolvers warns of every OSQP failure: the failures are what these tests recover from
    pytest.mark.filterwarnings("ignore:OSQP exited with status:UserWarning"),
]

#: qpsolvers' OSQP is always there (OSQP is a qpik dependency); Clarabel when installed.
VIA_QPSOLVERS = tuple(
    f"qpsolvers:{name}" for name in ("osqp", "clarabel") if name in qpsolvers.available_solvers
)
BACKENDS = ("daqp", "proxqp", "osqp") + VIA_QPSOLVERS

#: The end of a status when a fallback answered.
FELL_BACK = re.compile(r" -> (daqp: solved|proxqp: PROXQP_SOLVED)$")
#: The end of a status when the solver's own unconverged answer passed the KKT check.
CHECKED = re.compile(r" \(checked: KKT residual \d(\.\d+)?e[+-]\d+\)$")

DT = 0.01  # [s]
DISTANCES = (0.0, 1e-6, 1e-3, 1e-1)  # from the singular configuration [rad or m]

#: Caps that no solver meets on :func:`far_reaching_problem`: an active-set method
#: adds one constraint per iteration and the answer has at least 3 active bounds;
#: one ADMM, proximal or interior-point iteration does not reach 1e-9.
CAPPED = {
    "daqp": ({"iter_limit": 2}, "iteration_limit"),
    "proxqp": ({"max_iter": 1, "max_warm_iter": 1}, "PROXQP_MAX_ITER_REACHED"),
    "osqp": ({"max_iter": 1}, "maximum iterations reached"),
    **{name: ({"max_iter": 1}, "not found") for name in VIA_QPSOLVERS},
}


@pytest.fixture(scope="module", params=available())
def singular(request: pytest.FixtureRequest) -> tuple[Robot, np.ndarray]:
    """Each bundled robot and a configuration where its Jacobian loses rank."""
    robot = load(request.param)
    return robot, singular_configuration(robot)


@pytest.mark.parametrize("solver", BACKENDS)
def test_steps_at_and_near_singularities_stay_within_the_limits(singular, solver):
    robot, q_singular = singular
    iks = [DiffIK(robot, solver, compare=False), DiffIK(robot, solver, damping=0.0, compare=False)]
    # Every backend's answer is within 10x its own tolerance of the bounds (a fallback's
    # tolerance, 1e-9 for DAQP and 1e-8 for ProxQP, is at most that of any backend).
    slack = 10 * max(iks[0].backend.tolerance, 1e-8)  # [rad or m]
    dq_max = robot.velocity_limit * DT
    steps = 0
    for distance, q, target in near_singular_targets(robot, q_singular, DISTANCES):
        tasks = [
            FrameTask(robot.tip_frame, target),
            PostureTask(robot.middle(), cost=1e-2, priority=1),
        ]
        for ik in iks:
            for mode in ("weighted", "strict"):
                result = ik.step(q, tasks, DT, mode=mode)
                where = (robot.name, distance, solver, mode, ik.damping)
                assert np.all(np.isfinite(result.velocity)), where
                assert np.all(np.abs(result.dq) <= dq_max + slack), (where, result.dq)
                assert np.all(q + result.dq >= robot.lower - slack), where
                assert np.all(q + result.dq <= robot.upper + slack), where
                np.testing.assert_allclose(result.velocity, result.dq / DT, rtol=1e-15)
                for level in result.levels:
                    if " -> " in level.status:  # the solver failed: a fallback answered
                        assert FELL_BACK.search(level.status), (where, level.status)
                steps += 1
    assert steps == len(DISTANCES) * 2 * len(iks) * 2


def far_reaching_problem(robot: Robot) -> Problem:
    """A real, well-conditioned step QP whose answer presses on several velocity bounds.

    A posture cost of 1 keeps ``H >= I`` (so an answer that is nearly optimal is
    also near the optimum); a target 0.4 m away asks more than one step allows.
    """
    q = robot.middle()
    target = robot.fk(q)
    target[:3, 3] += [0.3, -0.2, 0.2]
    tasks = [FrameTask(robot.tip_frame, target), PostureTask(q, cost=1.0)]
    return DiffIK(robot).build(q, tasks, DT)


def bvls(problem: Problem) -> np.ndarray:
    """The box QP's answer, independent of every backend: bounded least squares by BVLS.

    With ``H = L L^T``, ``1/2 x^T H x + c^T x = 1/2 ||L^T x + L^-1 c||^2 - const``.
    """
    assert problem.lower is not None and problem.upper is not None
    L = np.linalg.cholesky(problem.H)
    solved = lsq_linear(
        L.T,
        -np.linalg.solve(L, problem.c),
        bounds=(problem.lower, problem.upper),
        method="bvls",
        tol=1e-14,
    )
    return solved.x


def active_bounds(problem: Problem, x: np.ndarray) -> int:
    assert problem.lower is not None and problem.upper is not None
    return int(np.count_nonzero((x - problem.lower <= 1e-12) | (problem.upper - x <= 1e-12)))


@pytest.fixture(scope="module")
def far(panda) -> tuple[Problem, np.ndarray]:
    problem = far_reaching_problem(panda)
    expected = bvls(problem)
    assert active_bounds(problem, expected) >= 3  # what makes the caps of CAPPED bite
    return problem, expected


def say_what_was_done(failed: str, status: str) -> str:
    """Check ``status`` against the two recoveries; return the fallback's name, or ``""``."""
    assert status.startswith(failed), status
    fell_back = FELL_BACK.search(status)
    assert fell_back or CHECKED.search(status), status
    return fell_back.group(1).split(":")[0] if fell_back else ""


@pytest.mark.parametrize("solver", sorted(CAPPED))
def test_a_capped_solver_is_answered_exactly_and_says_how(solver, far):
    problem, expected = far
    options, failed = CAPPED[solver]
    result = make_backend(solver, **options).solve(problem)
    assert result.found and result.x is not None
    fallback = say_what_was_done(failed, result.status)
    assert result.solver == (f"{solver}->{fallback}" if fallback else solver)
    assert fallback in ("", "proxqp" if solver == "daqp" else "daqp")
    # DAQP and BVLS agree to 1e-12 here; ProxQP (DAQP's fallback) to its 1e-8 tolerance.
    np.testing.assert_allclose(result.x, expected, atol=1e-7)
    assert result.solve_time_us > 0.0


@pytest.mark.parametrize("solver", sorted(CAPPED))
def test_the_lean_box_path_recovers_cold_and_warm(solver, far):
    problem, expected = far
    assert problem.lower is not None and problem.upper is not None
    options, failed = CAPPED[solver]
    backend = make_backend(solver, **options)
    H, lower, upper = problem.H, problem.lower, problem.upper
    x, status, _ = backend.solve_box(H, problem.c, lower, upper)  # cold
    say_what_was_done(failed, status)
    np.testing.assert_allclose(x, expected, atol=1e-7)
    # c = 0: x = 0 is inside the box and optimal, within any cap; DAQP keeps that
    # workspace, and the next solve goes through its warm update.
    easy, _, _ = backend.solve_box(H, np.zeros_like(problem.c), lower, upper)
    np.testing.assert_allclose(easy, 0.0, atol=1e-9)
    x, status, _ = backend.solve_box(H, problem.c, lower, upper)  # warm
    say_what_was_done(failed, status)
    np.testing.assert_allclose(x, expected, atol=1e-7)


def test_an_unconverged_answer_is_kept_only_when_it_passes_the_kkt_check(far):
    problem, expected = far
    backend = make_backend("osqp")
    kept = backend._recover(problem, expected, False, "solved inaccurate", 10000)
    assert kept.x is expected and kept.solver == "osqp"
    assert CHECKED.search(kept.status) and kept.status.startswith("solved inaccurate (checked")
    # 1e-6 off: outside a bound, or off the optimum along a free or a lower-bounded
    # joint; either way the check (tolerance 1e-9) refuses it and DAQP answers.
    replaced = backend._recover(problem, expected + 1e-6, False, "solved inaccurate", 10000)
    assert replaced.status == "solved inaccurate -> daqp: solved"
    assert replaced.solver == "osqp->daqp"
    np.testing.assert_allclose(replaced.x, expected, atol=1e-9)
    non_finite = expected.copy()
    non_finite[0] = np.nan
    assert backend._recover(problem, non_finite, True, "solved", 1).status == (
        "solved (non-finite solution) -> daqp: solved"
    )


def test_a_real_capped_answer_that_is_exact_is_kept(far):
    problem, _ = far
    assert problem.lower is not None and problem.upper is not None
    # c = 0: DAQP's cap of 1 stops it before it can say so, at x = 0, the exact answer.
    easy = Problem(problem.H, np.zeros(problem.n), lower=problem.lower, upper=problem.upper)
    result = make_backend("daqp", iter_limit=1).solve(easy)
    if result.status == "solved":  # a DAQP that certifies an empty working set in one iteration
        pytest.skip("DAQP solved within its cap: nothing to check")
    assert result.status == "iteration_limit (checked: KKT residual 0e+00)"
    assert result.solver == "daqp"
    np.testing.assert_array_equal(result.x, np.zeros(problem.n))


def test_the_kkt_residual_is_zero_at_the_optimum_and_grows_off_it(far):
    problem, expected = far
    assert problem.lower is not None and problem.upper is not None
    assert problem.kkt_residual(expected, 1e-9) <= 1e-12
    free = np.flatnonzero((expected - problem.lower > 1e-6) & (problem.upper - expected > 1e-6))
    assert free.size
    moved = expected.copy()
    moved[free[0]] += 1e-5
    gradient = problem.H @ moved + problem.c
    # Only the moved joint is unbalanced (the active bounds' multipliers take the
    # others' gradient): the residual is its gradient over the largest term.
    scale = max(
        np.abs(problem.H @ moved).max(),
        np.abs(problem.c).max(),
        np.abs(np.delete(gradient, free[0])).max(),
    )
    residual = problem.kkt_residual(moved, 1e-9)
    assert residual == pytest.approx(abs(gradient[free[0]]) / scale, rel=1e-6)
    outside = expected.copy()
    outside[free[0]] = problem.upper[free[0]] + 1e-4
    assert problem.kkt_residual(outside, 1e-9) >= 1e-4
    broken = Problem(problem.H.copy(), problem.c, lower=problem.lower, upper=problem.upper)
    broken.H[1, 2] = broken.H[2, 1] = np.nan
    assert broken.kkt_residual(expected, 1e-9) == np.inf


def test_the_kkt_residual_of_rows_and_of_a_fixed_variable(rng):
    # A QP with rows, solved by quadprog (not a fallback); a variable with lower == upper.
    n = 5
    M = rng.normal(size=(n + 2, n))
    H = M.T @ M + np.eye(n)
    c = rng.normal(size=n)
    G = rng.normal(size=(3, n))
    h = np.full(3, 0.05)
    lower, upper = -np.full(n, 0.1), np.full(n, 0.1)
    lower[2] = upper[2] = 0.03  # a fixed variable: its multiplier takes either sign
    problem = Problem(H, c, G, h, lower, upper)
    x = make_backend("qpsolvers:quadprog").solve(problem).x
    assert x is not None
    assert np.count_nonzero(np.abs(G @ x - h) <= 1e-12) == 1  # a row holds the answer back
    assert problem.kkt_residual(x, 1e-9) <= 1e-9
    # Scaling a row scales its multiplier, not the residual.
    scaled = Problem(H, c, 1e-6 * G, 1e-6 * h, lower, upper)
    assert scaled.kkt_residual(x, 1e-9) <= 1e-9


@pytest.mark.parametrize("solver", BACKENDS)
def test_an_empty_box_is_still_not_found(solver, far):
    problem, _ = far
    assert problem.lower is not None and problem.upper is not None
    lower = problem.lower.copy()
    lower[2] = problem.upper[2] + 0.1
    backend = make_backend(solver)
    result = backend.solve(Problem(problem.H, problem.c, lower=lower, upper=problem.upper))
    assert not result.found and result.x is None and result.solver == solver
    assert " -> " not in result.status and "solved" not in result.status.lower(), result.status
    for c in (problem.c, problem.c):  # cold, then with whatever workspace the first left
        x, status, _ = backend.solve_box(problem.H, c, lower, problem.upper)
        assert x is None and " -> " not in status, status


@pytest.mark.parametrize("solver", BACKENDS)
@pytest.mark.parametrize("bounds", [True, False])
def test_contradictory_rows_are_still_not_found(solver, bounds, far):
    problem, _ = far
    n = problem.n
    G = np.zeros((2, n))
    G[0, 0], G[1, 0] = 1.0, -1.0
    h = np.array([-0.1, -0.1])  # x_0 <= -0.1 and x_0 >= 0.1
    contradictory = Problem(
        problem.H,
        problem.c,
        G,
        h,
        problem.lower if bounds else None,
        problem.upper if bounds else None,
    )
    result = make_backend(solver).solve(contradictory)
    assert not result.found and result.x is None and result.solver == solver
    for name, _ in FALLBACKS:
        if name != solver:
            assert f" -> {name}: " in result.status, result.status
    assert not FELL_BACK.search(result.status)


@pytest.mark.parametrize("solver", [name for name in BACKENDS if name != "proxqp"])
def test_data_no_solver_can_use_is_refused_in_bounded_time(solver, panda):
    # A cost of 1e200 squares past the largest float: H is not finite and every backend
    # and fallback refuses it, the fallbacks within their caps (ProxQP as the chosen
    # backend, at its own defaults, takes seconds: not tested here).
    q = panda.middle()
    target = panda.fk(q)
    target[:3, 3] += [0.02, -0.01, 0.01]
    task = FrameTask(panda.tip_frame, target, position_cost=1e200)
    problem = DiffIK(panda).build(q, [task], DT)
    assert not np.isfinite(problem.H).all()
    result = make_backend(solver).solve(problem)
    assert not result.found and result.x is None
    for name, _ in FALLBACKS:
        if name != solver:
            assert f" -> {name}: " in result.status, result.status
    assert result.solve_time_us < 1e6  # ~15 ms measured: 550 capped ProxQP iterations


@pytest.mark.parametrize("solver", BACKENDS)
def test_an_objective_of_huge_scale_is_solved_at_unit_scale(solver, panda):
    # Costs of 1e150 square to entries of 1e300 in H, past what the solvers' tolerances
    # and factorisations take; divided by its largest diagonal entry it is the ordinary
    # problem of the same tasks at costs 1 and 0.1 (the damping is then 1e-309 of it).
    q = panda.middle()
    target = panda.fk(q)
    target[:3, 3] += [0.02, -0.01, 0.01]

    def tasks(scale: float) -> list:
        frame = FrameTask(panda.tip_frame, target, position_cost=scale, orientation_cost=scale)
        return [frame, PostureTask(panda.neutral(), cost=0.1 * scale)]

    huge = DiffIK(panda, solver).build(q, tasks(1e150), DT)
    plain = DiffIK(panda, "daqp", damping=0.0).build(q, tasks(1.0), DT)
    assert np.diag(huge.H).max() > 1e299
    result = make_backend(solver).solve(huge)
    assert result.found, result.status
    expected = make_backend("daqp").solve(plain).x
    np.testing.assert_allclose(result.x, expected, atol=1e-8)
