"""QP backends: the registry, optimality (KKT) on random problems, warm workspaces, failures."""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers
from qpik.solvers import DiffIK, UnknownSolver
from qpik.solvers.backends import (
    DEFAULT_SOLVER,
    DaqpBackend,
    OsqpBackend,
    ProxqpBackend,
    QpsolversBackend,
    available_solvers,
    make_backend,
)
from qpik.solvers.problem import Problem

# qpsolvers converts dense matrices for the sparse solvers, and clarabel warns on infeasibility.
pytestmark = [
    pytest.mark.filterwarnings("ignore::qpsolvers.warnings.SparseConversionWarning"),
    pytest.mark.filterwarnings("ignore:Clarabel.rs terminated:UserWarning"),
    # qpsolvers' own call of OSQP's solve(), not ours (ours passes raise_error=False)
    pytest.mark.filterwarnings("ignore:The default value of raise_error:PendingDeprecationWarning"),
]

DIRECT = ("daqp", "proxqp", "osqp")
VIA_QPSOLVERS = tuple(f"qpsolvers:{name}" for name in qpsolvers.available_solvers)
ALL = DIRECT + VIA_QPSOLVERS


def random_problem(
    rng: np.random.Generator, n: int = 7, rows: int = 0, bounds: bool = True
) -> Problem:
    """A strictly convex QP whose optimum has some active constraints; x = 0 is feasible."""
    M = rng.normal(size=(n + 3, n))
    H = M.T @ M + 1e-3 * np.eye(n)
    c = rng.normal(size=n)
    G = h = lower = upper = None
    if rows:
        G = rng.normal(size=(rows, n))
        h = rng.uniform(0.01, 0.1, rows)
    if bounds:
        lower = -rng.uniform(0.01, 0.2, n)
        upper = rng.uniform(0.01, 0.2, n)
        lower[0], upper[0] = -np.inf, np.inf  # an unbounded variable
    return Problem(H, c, G, h, lower, upper)


def kkt_residual(problem: Problem, x: np.ndarray) -> float:
    """Largest violation of the KKT conditions at ``x``: multipliers fitted by NNLS on the actives.

    Independent of every solver: stationarity ``H x + c + G_a^T y + s = 0`` with
    ``y >= 0`` on the active rows and bound multipliers of the right sign.
    """
    from scipy.optimize import nnls

    gradient = problem.H @ x + problem.c
    columns = []
    tol = 1e-6
    if problem.G is not None and problem.h is not None:
        for g, h in zip(problem.G, problem.h, strict=True):
            if g @ x >= h - tol:
                columns.append(g)
    if problem.lower is not None and problem.upper is not None:
        for i in range(problem.n):
            unit = np.zeros(problem.n)
            unit[i] = 1.0
            if x[i] >= problem.upper[i] - tol:
                columns.append(unit)
            if x[i] <= problem.lower[i] + tol:
                columns.append(-unit)
    if not columns:
        return float(np.max(np.abs(gradient)))
    _, residual = nnls(np.column_stack(columns), -gradient)
    return float(residual)


def test_registry_names_and_aliases():
    names = available_solvers()
    assert list(names) == sorted(names)
    assert set(DIRECT) <= set(names)
    assert {"proxsuite", "quadprog", "qpsolvers:quadprog"} <= set(names)
    assert DEFAULT_SOLVER in names
    assert isinstance(make_backend("daqp"), DaqpBackend)
    assert isinstance(make_backend("proxsuite"), ProxqpBackend)
    assert isinstance(make_backend("osqp"), OsqpBackend)
    backend = make_backend("qpsolvers:osqp")
    assert isinstance(backend, QpsolversBackend) and backend.name == "qpsolvers:osqp"
    assert make_backend("quadprog").name == "qpsolvers:quadprog"


@pytest.mark.parametrize("name", ["gurobi-not-here", "", 3, None])
def test_unknown_solvers_raise_a_typed_error_listing_the_known_ones(name):
    with pytest.raises(UnknownSolver) as info:
        make_backend(name)
    assert info.value.code == "unknown_solver"
    assert info.value.field == "solver"
    assert "daqp" in info.value.known and "proxqp" in info.value.known
    assert "expected one of" in info.value.message


def test_diff_ik_raises_unknown_solver(panda):
    with pytest.raises(UnknownSolver, match="nope"):
        DiffIK(panda, solver="nope")


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize(("rows", "bounds"), [(0, True), (4, True), (5, False)])
def test_every_backend_reaches_the_kkt_point(name, rows, bounds, rng):
    backend = make_backend(name)
    reference = make_backend("qpsolvers:quadprog")
    for _ in range(4):
        problem = random_problem(rng, rows=rows, bounds=bounds)
        result = backend.solve(problem)
        assert result.found, result.status
        assert result.x is not None and result.solver == backend.name
        assert result.solve_time_us > 0.0
        assert problem.violation(result.x) <= 10 * backend.tolerance + 1e-9
        # Interior-point solvers through qpsolvers stop a little short of the vertex.
        kkt = 1e-6 if name in DIRECT else 1e-4
        assert kkt_residual(problem, result.x) < kkt
        expected = reference.solve(problem).x
        assert expected is not None
        np.testing.assert_allclose(result.x, expected, atol=1e-7 if name in DIRECT else 1e-5)


@pytest.mark.parametrize("name", DIRECT)
def test_warm_workspaces_follow_changing_problems_and_shapes(name, rng):
    backend = make_backend(name)
    for size, rows in [(7, 0), (7, 3), (6, 0), (7, 0), (3, 2)]:
        for _ in range(3):
            problem = random_problem(rng, n=size, rows=rows)
            result = backend.solve(problem)
            assert result.found
            assert kkt_residual(problem, result.x) < 1e-5
    backend.reset()
    problem = random_problem(rng)
    assert backend.solve(problem).found


def test_a_direct_backend_warm_starts_a_repeated_problem(rng):
    for name in ("daqp", "proxqp"):
        backend = make_backend(name)
        problem = random_problem(rng)
        first = backend.solve(problem)
        again = backend.solve(problem)
        assert again.iterations is not None and first.iterations is not None
        assert again.iterations <= first.iterations
        np.testing.assert_allclose(again.x, first.x, atol=1e-7)


@pytest.mark.parametrize("name", DIRECT + ("qpsolvers:quadprog", "qpsolvers:clarabel"))
def test_infeasible_problems_are_reported_not_returned(name, rng):
    problem = random_problem(rng, rows=0)
    problem.lower = problem.lower.copy()
    problem.lower[3] = problem.upper[3] + 0.5  # empty box
    result = make_backend(name).solve(problem)
    assert not result.found
    assert result.x is None
    assert result.status


def test_daqp_refuses_a_singular_hessian_and_proxqp_answers_for_it(rng):
    problem = random_problem(rng)
    problem.H = np.zeros((7, 7))
    problem.H[0, 0] = 1.0  # semidefinite: x_1..x_6 go to the bound their c pushes them to
    result = make_backend("daqp").solve(problem)
    assert result.found and result.x is not None
    assert result.status.startswith("setup: nonconvex -> proxqp: PROXQP_SOLVED"), result.status
    assert result.solver == "daqp->proxqp"
    expected = np.where(problem.c > 0, problem.lower, problem.upper)
    expected[0] = -problem.c[0]
    np.testing.assert_allclose(result.x, expected, atol=1e-7)


def test_solver_options_reach_the_solver(rng):
    backend = make_backend("osqp", max_iter=1, eps_abs=1e-12, eps_rel=1e-12)
    result = backend.solve(random_problem(rng, rows=4))
    # One iteration cannot reach 1e-12: OSQP stops at its cap and DAQP answers for it.
    assert result.status.startswith("maximum iterations reached -> daqp: solved"), result.status
    assert result.found and result.solver == "osqp->daqp"


def test_problem_copy_owns_its_arrays(rng):
    problem = random_problem(rng, rows=2)
    copy = problem.copy()
    problem.H[0, 0] += 1.0
    assert problem.lower is not None and copy.lower is not None
    problem.lower[1] -= 1.0
    assert copy.H[0, 0] != problem.H[0, 0]
    assert copy.lower[1] != problem.lower[1]
    x = rng.normal(size=7)
    assert copy.objective(x) == pytest.approx(0.5 * x @ copy.H @ x + copy.c @ x)


@pytest.mark.parametrize("name", ALL)
def test_the_lean_box_path_gives_the_same_answer_as_solve(name, rng):
    backend = make_backend(name)
    lean = make_backend(name)
    for _ in range(4):  # a warm workspace too, from the second problem on
        problem = random_problem(rng, rows=0)
        reference = backend.solve(problem)
        assert problem.lower is not None and problem.upper is not None
        x, status, _ = lean.solve_box(problem.H, problem.c, problem.lower, problem.upper)
        assert reference.x is not None and x is not None, status
        np.testing.assert_allclose(x, reference.x, atol=max(backend.tolerance, 1e-6) * 10)
        assert kkt_residual(problem, x) <= 1e-5


@pytest.mark.parametrize("name", DIRECT)
def test_the_lean_box_path_reports_an_infeasible_box(name, rng):
    backend = make_backend(name)
    problem = random_problem(rng, rows=0)
    assert problem.lower is not None and problem.upper is not None
    for _ in range(2):  # cold, then on the warm workspace of the feasible problem
        lower = problem.lower.copy()
        lower[1] = 1.0  # above its upper bound (< 0.2)
        x, status, _ = backend.solve_box(problem.H, problem.c, lower, problem.upper)
        assert x is None and status
        x, _, _ = backend.solve_box(problem.H, problem.c, problem.lower, problem.upper)
        assert x is not None and kkt_residual(problem, x) <= 1e-5


def test_daqp_warm_workspace_with_a_changed_pattern_of_infinite_bounds() -> None:
    """DAQP fixes at set-up which bounds exist: a warm update that makes a finite bound
    infinite (or the reverse) answered NaN as "solved". Each answer must be the fresh one's."""
    from qpik.solvers.backends import make_backend
    from qpik.solvers.problem import Problem

    rng = np.random.default_rng(3)
    warm = make_backend("daqp")
    for _ in range(200):
        A = rng.normal(size=(7, 6))
        H, c = A.T @ A + 1e-2 * np.eye(6), rng.normal(size=6)
        lower, upper = -rng.uniform(0.1, 1.0, 6), rng.uniform(0.1, 1.0, 6)
        lower[rng.random(6) < 0.3] = -np.inf
        upper[rng.random(6) < 0.3] = np.inf
        fresh, status, _ = make_backend("daqp").solve_box(H, c, lower, upper)
        assert status == "solved" and np.all(np.isfinite(fresh))
        x, status, _ = warm.solve_box(H, c, lower, upper)
        np.testing.assert_allclose(x, fresh, rtol=0, atol=1e-10)
        solved = warm.solve(Problem(H, c, lower=lower, upper=upper))
        np.testing.assert_allclose(solved.x, fresh, rtol=0, atol=1e-10)
