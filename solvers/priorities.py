r"""Priorities between tasks: one weighted QP, or a strict cascade of QPs.

Both take the tasks' residuals ``1/2 ||A_k dq - b_k||^2`` (see
:class:`~qpik.solvers.tasks.Task`), the damping ``lambda``, the joint-space
bounds ``lower <= dq <= upper`` of the box limits and the rows ``G dq <= h``
of the row limits.

**Weighted** (what mink and pink do): every task in one QP, the costs deciding,

.. math:: \min_{dq} \tfrac12 \textstyle\sum_k \|A_k dq - b_k\|^2 + \tfrac12 \lambda \|dq\|^2
   \quad \text{s.t.} \quad \mathrm{lower} \le dq \le \mathrm{upper}, \quad G\,dq \le h.

**Strict**: one QP per priority level ``p = 0, 1, ...`` (the stacked tasks of
that level as ``(A_p, b_p)``). Level ``p`` minimises its own residual and the
damping subject to every limit and to the residuals of all higher levels held
at their optimum. Since each higher level's optimal set is
``{dq : A_j dq = A_j dq*_j}`` (its cost is strictly convex in ``A_j dq``), the
cascade writes ``dq = dq_{p-1} + Z_p z`` with ``Z_p`` an orthonormal basis of
``null([A_0; ...; A_{p-1}])``, built recursively by SVD: the
:class:`~qpik.solvers.closed_form.NullSpaceChain` of
:func:`qpik.solvers.closed_form.solve_prioritized` (same rank tolerance,
:func:`~qpik.solvers.closed_form.level_rank_tolerance`):

.. math:: \min_z \tfrac12 \|A_p (dq_{p-1} + Z_p z) - b_p\|^2
   + \tfrac12 \lambda \|dq_{p-1} + Z_p z\|^2
   \quad \text{s.t.} \quad \mathrm{lower} - dq_{p-1} \le Z_p z \le \mathrm{upper} - dq_{p-1},
   \quad G Z_p z \le h - G\,dq_{p-1}.

Every limit is carried to every level as rows on ``z`` (the bounds become
``[Z_p; -Z_p]``, finite sides only), each right-hand side clipped at 0 so that
``z = 0``, the higher levels' answer, stays feasible when a solver left
``dq_{p-1}`` a hair outside.

Without active limits ``dq_{p-1}`` lies in the row space of the higher levels
(``Z_p^T dq_{p-1} = 0``), so the damping splits, ``z`` is the damped
least-squares answer of ``A_p Z_p z = b_p - A_p dq_{p-1}``, and the cascade is
exactly the recursive null-space projection (Siciliano & Slotine 1991) with
``closed_form`` damping ``sqrt(lambda)``. With active limits it is its
limit-respecting analogue; ``z = 0`` is always feasible, so no level below
the top can make the problem infeasible.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from .backends import Backend, BackendResult
from .closed_form import NullSpaceChain
from .errors import NoSolution
from .levels import Level, LevelSolve
from .problem import Problem
from .step_workspace import StepWorkspace


class Outcome(NamedTuple):
    """What a priority scheme returns: the displacement and each QP it solved."""

    dq: np.ndarray
    levels: tuple[LevelSolve, ...]
    status: str
    iterations: int | None
    solve_time_us: float


def _solve(backend: Backend, problem: Problem, what: str) -> BackendResult:
    result = backend.solve(problem)
    if not result.found or result.x is None:
        raise NoSolution(
            f"{backend.name} found no solution to the {what}: {result.status}",
            status=result.status,
            problem=problem.copy(),
        )
    return result


def solve_weighted(
    workspace: StepWorkspace,
    level: Level,
    damping: float,
    backend: Backend,
) -> Outcome:
    """Solve the weighted QP of ``level``'s residual within the bounds of the workspace problem.

    Args:
        workspace: The caller's workspace: ``H`` and ``c`` are overwritten
            (:meth:`StepWorkspace.fill`), the bounds used as they are.
        level: The stacked residual and its tasks (every task in weighted mode,
            the priority-0 ones at the top of a strict cascade); its priority is
            the one reported.
        damping: ``lambda >= 0``.
        backend: The QP solver.

    Raises:
        NoSolution: The backend failed (a copy of the problem is attached).
    """
    problem = workspace.fill(level.A, level.b, damping)
    start = time.perf_counter_ns()
    if problem.G is None and problem.lower is not None and problem.upper is not None:
        # Bounds only (the usual step): the backend's lean call skips the Problem
        # copy and the result object of ``solve``, ~2 us; the same solver, the same answer.
        dq, status, iterations = backend.solve_box(
            problem.H, problem.c, problem.lower, problem.upper
        )
    else:
        solved = backend.solve(problem)
        dq, status, iterations = solved.x, solved.status, solved.iterations
    solve_time_us = (time.perf_counter_ns() - start) * 1e-3
    if dq is None:
        raise NoSolution(
            f"{backend.name} found no solution to the weighted QP: {status}",
            status=status,
            problem=problem.copy(),
        )
    solved_level = LevelSolve(
        priority=level.priority,
        members=level.members,
        freedom=workspace.n,
        status=status,
        iterations=iterations,
        solve_time_us=solve_time_us,
    )
    return Outcome(dq, (solved_level,), status, iterations, solve_time_us)


def solve_strict(
    levels: Sequence[Level],
    damping: float,
    workspace: StepWorkspace,
    backend: Backend,
    chain: NullSpaceChain,
) -> Outcome:
    """Solve the strict cascade, one QP per level (see the module docstring).

    ``chain`` holds the levels' ``A_p`` (the same arrays as ``levels``): the
    null-space bases ``Z_p`` come from its SVDs, which a pseudo-inverse
    comparison of the same step then reuses.

    Raises:
        NoSolution: A backend failed (the failing level's problem is attached).
    """
    first = levels[0]
    top = solve_weighted(workspace, first, damping, backend)
    problem = workspace.problem
    dq = top.dq
    solves = list(top.levels)
    iterations = top.iterations
    solve_time = top.solve_time_us
    status = top.status
    for p, level in enumerate(levels[1:], start=1):
        Z = chain.basis(p)
        assert Z is not None  # below the top level
        r = Z.shape[1]
        if r == 0:
            solves.append(
                LevelSolve(
                    priority=level.priority,
                    members=level.members,
                    freedom=0,
                    status="no freedom left",
                    iterations=0,
                    solve_time_us=0.0,
                )
            )
            continue
        AZ = chain.projected(p)
        H = AZ.T @ AZ
        H.ravel()[:: r + 1] += damping
        c = AZ.T @ (level.A @ dq - level.b) + damping * (Z.T @ dq)
        G, h = _shifted_rows(Z, dq, problem)
        result = _solve(backend, Problem(H, c, G, h), f"strict QP of priority {level.priority}")
        assert result.x is not None  # _solve raised otherwise
        dq = dq + Z @ result.x
        status = result.status
        iterations = (
            None
            if iterations is None or result.iterations is None
            else iterations + result.iterations
        )
        solve_time += result.solve_time_us
        solves.append(
            LevelSolve(
                priority=level.priority,
                members=level.members,
                freedom=r,
                status=result.status,
                iterations=result.iterations,
                solve_time_us=result.solve_time_us,
            )
        )
    return Outcome(dq, tuple(solves), status, iterations, solve_time)


def _shifted_rows(
    Z: np.ndarray, dq: np.ndarray, problem: Problem
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Return ``G_z z <= h_z`` for the limits of ``problem`` on ``dq + Z z``.

    ``lower <= dq + Z z <= upper`` (finite sides only) and ``G (dq + Z z) <= h``.
    The right-hand sides are clipped at 0 so that ``z = 0`` (the higher levels'
    answer) stays feasible when the solver left ``dq`` a hair outside a limit.
    """
    blocks: list[np.ndarray] = []
    sides: list[np.ndarray] = []
    lower, upper = problem.lower, problem.upper
    if lower is not None and upper is not None:
        has_upper = np.isfinite(upper)
        has_lower = np.isfinite(lower)
        blocks += [Z[has_upper], -Z[has_lower]]
        sides += [upper[has_upper] - dq[has_upper], dq[has_lower] - lower[has_lower]]
    if problem.G is not None and problem.h is not None:
        blocks.append(problem.G @ Z)
        sides.append(problem.h - problem.G @ dq)
    G = np.vstack(blocks) if blocks else np.zeros((0, Z.shape[1]))
    if G.shape[0] == 0:
        return None, None
    return G, np.maximum(np.concatenate(sides), 0.0)
