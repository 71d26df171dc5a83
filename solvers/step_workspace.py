r"""``StepWorkspace``: the arrays one :class:`~qpik.solvers.DiffIK` reuses from step to step.

A step stacks every task's residual ``1/2 ||A_k dq - b_k||^2`` into one
``(A, b)``, the tasks sorted by priority (stable), so that each priority level
is a contiguous block of rows:

.. math:: A = \begin{bmatrix} A_{k_1} \\ \vdots \\ A_{k_T} \end{bmatrix},\quad
   H = A^T A + \lambda I,\quad c = -A^T b,

one matrix product for the whole weighted objective, and the levels
``(A_p, b_p)`` of the strict cascade and of the pseudo-inverse comparison are
views of it, not copies (:class:`~qpik.solvers.levels.Level`). The workspace
keeps those buffers, their views and the QP's ``H`` and ``c`` between steps,
and rebuilds them only when the tasks' row counts or priorities change.
Nothing a :class:`~qpik.solvers.StepResult` keeps points into it (the next
step overwrites it).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from .levels import EvaluatedTask, Level
from .problem import Problem


class Layout(NamedTuple):
    """Where each task's rows sit in the stacked residual.

    Attributes:
        A: The stacked weighted Jacobians (rows, n), tasks in priority order.
        b: The stacked weighted errors (rows,).
        blocks: Per task, in the order given to the step, its views ``(A_k, b_k)``.
        levels: Per priority level, highest first, its :class:`Level` (views of ``A``, ``b``).
        weighted: Every task as one level (all of ``A``, ``b``), at the highest
            priority present: the weighted QP's.
        matrices: Each level's ``A_p``, highest first.
    """

    A: np.ndarray
    b: np.ndarray
    blocks: tuple[tuple[np.ndarray, np.ndarray], ...]
    levels: tuple[Level, ...]
    weighted: Level
    matrices: tuple[np.ndarray, ...]


def make_layout(rows: Sequence[int], priorities: Sequence[int], n: int) -> Layout:
    """Return fresh buffers and views for tasks of ``rows`` rows and ``priorities``."""
    order = sorted(range(len(rows)), key=lambda k: priorities[k])
    A = np.zeros((sum(rows), n))
    b = np.zeros(A.shape[0])
    offsets = [0] * len(rows)
    start = 0
    for k in order:
        offsets[k] = start
        start += rows[k]
    blocks = tuple(
        (A[offsets[k] : offsets[k] + rows[k]], b[offsets[k] : offsets[k] + rows[k]])
        for k in range(len(rows))
    )
    levels = []
    start = 0
    for p in sorted(set(priorities)):
        members = tuple(k for k in order if priorities[k] == p)
        stop = start + sum(rows[k] for k in members)
        levels.append(Level(p, A[start:stop], b[start:stop], members))
        start = stop
    weighted = Level(levels[0].priority, A, b, tuple(range(len(rows))))
    return Layout(A, b, blocks, tuple(levels), weighted, tuple(level.A for level in levels))


class StepWorkspace:
    """The preallocated QP and stacked residual of one ``DiffIK`` (not thread-safe).

    Attributes:
        problem: The joint-space QP whose ``H`` and ``c`` every step overwrites.
        diagonal: A view of ``H``'s diagonal (where the damping goes).
    """

    __slots__ = ("_key", "_layout", "diagonal", "n", "problem")

    def __init__(self, n: int) -> None:
        self.n = n
        self.problem = Problem(H=np.zeros((n, n)), c=np.zeros(n))
        self.diagonal = self.problem.H.ravel()[:: n + 1]
        self._key: tuple[tuple[int, ...], tuple[int, ...]] | None = None
        self._layout: Layout | None = None

    def stack(
        self,
        evaluated: Sequence[EvaluatedTask],
        rows: tuple[int, ...],
        priorities: tuple[int, ...],
    ) -> Layout:
        """Write every task's residual into the stacked ``(A, b)`` and return the layout.

        ``rows`` and ``priorities`` are each task's (order given). Each task
        writes its own rows (:meth:`Task.write_qp_residual
        <qpik.solvers.tasks.Task.write_qp_residual>`), in place.
        """
        key = (rows, priorities)
        layout = self._layout
        if layout is None or key != self._key:
            layout = self._layout = make_layout(rows, priorities, self.n)
            self._key = key
        for item, (A_k, b_k) in zip(evaluated, layout.blocks, strict=True):
            item.task.write_qp_residual(item.error, item.jacobian, A_k, b_k)
        return layout

    def fill(self, A: np.ndarray, b: np.ndarray, damping: float) -> Problem:
        """Write ``H = A^T A + lambda I`` and ``c = -A^T b`` into the problem and return it."""
        problem = self.problem
        H, c = problem.H, problem.c
        np.dot(A.T, A, out=H)
        np.dot(b, A, out=c)
        np.negative(c, out=c)
        self.diagonal += damping
        return problem
