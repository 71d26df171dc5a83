r"""A step's tasks as evaluated at its configuration, and the priority levels they form.

A step evaluates every task once (:class:`EvaluatedTask`: its error and
Jacobian), stacks their residuals by priority into levels (:class:`Level`:
``(A_p, b_p)``, views of the step workspace's buffers), and solves one QP per
level (:class:`LevelSolve`). The QP,
the pseudo-inverse comparison and every report of the
:class:`~qpik.solvers.StepResult` read these same arrays.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from .lazy_property import lazy_property

if TYPE_CHECKING:
    from .tasks import Task
    from .tasks.task import Residual


class EvaluatedTask(NamedTuple):
    """A task's error ``e`` (k,) and Jacobian ``J`` (k, n) at the step's configuration."""

    task: Task
    error: np.ndarray
    jacobian: np.ndarray

    def rows(self) -> np.ndarray:
        """Mask of the error coordinates with non-zero cost."""
        return self.task.weights(self.error.shape[0]) > 0.0

    def residual(self) -> Residual:
        """Return the task's QP residual ``(A, b)`` (cost ``1/2 ||A dq - b||^2``)."""
        return self.task.compute_qp_residual(self.error, self.jacobian)


class Level(NamedTuple):
    """One priority level: its stacked residual ``1/2 ||A dq - b||^2`` and its tasks.

    Attributes:
        priority: The level's priority (0 the highest).
        A: The level's stacked weighted Jacobians (m, n).
        b: Their stacked weighted errors (m,).
        members: The indices of its tasks among the step's (order given).
    """

    priority: int
    A: np.ndarray
    b: np.ndarray
    members: tuple[int, ...]


class LevelSolve(NamedTuple):
    """A solved level before its report: which tasks it held and the solver's word.

    Attributes:
        priority: The level's priority.
        members: The indices of its tasks among the step's (order given).
        freedom: Number of variables it could still move (``n`` at the top).
        status: The solver's status, or ``"no freedom left"``.
        iterations: Solver iterations (None when not reported).
        solve_time_us: Backend wall time [us].
    """

    priority: int
    members: tuple[int, ...]
    freedom: int
    status: str
    iterations: int | None
    solve_time_us: float


class Predictions:
    r"""Each task's error now and, for each of the step's answers ``dq``, what it predicts.

    For task ``k`` and answer ``j`` (the QP's, then the pseudo-inverse's when
    compared), over the rows with non-zero cost:

    * ``error_before[k] = ||e_k||``,
    * ``error_after[k][j] = ||e_k - J_k dq_j||``,
    * ``residual_squared[k][j] = ||W_k (J_k dq_j - alpha_k e_k)||^2``.

    Every report that needs them (the step's task and level reports, the
    pseudo-inverse answer's task errors and level residuals) reads this one
    object, each table computed at its first reading: with the answers side by
    side as the columns of ``D`` (n, d), a task costs one product ``J_k D`` for
    all of them instead of one per answer and report, and each table one more
    small product per task (a test holds it to the plain computation, task by
    task and answer by answer).

    Args:
        evaluated: The step's tasks, evaluated (order given).
        answers: The answers ``dq`` (n,), the QP's first.
    """

    def __init__(self, evaluated: Sequence[EvaluatedTask], answers: tuple[np.ndarray, ...]) -> None:
        self._evaluated = evaluated
        self._answers = answers

    @lazy_property
    def _products(self) -> list[np.ndarray]:
        """Per task, ``J_k D`` (k, d): every answer's predicted change of the error."""
        answers = self._answers
        D = answers[0][:, None] if len(answers) == 1 else np.column_stack(answers)
        return [jacobian @ D for _, _, jacobian in self._evaluated]

    @lazy_property
    def error_before(self) -> list[float]:
        """Per task, ``||e_k||``."""
        before = []
        for task, error, _ in self._evaluated:
            if not task.weighs_every_row:
                error = error[task.weights(error.shape[0]) > 0.0]
            before.append(math.sqrt(error @ error))
        return before

    @lazy_property
    def error_after(self) -> list[list[float]]:
        """Per task, per answer, ``||e_k - J_k dq_j||``."""
        after = []
        for (task, error, _), JD in zip(self._evaluated, self._products, strict=True):
            rest = error[:, None] - JD
            if not task.weighs_every_row:
                rest = rest[task.weights(error.shape[0]) > 0.0]
            after.append([math.sqrt(x) for x in _column_norms_squared(rest)])
        return after

    @lazy_property
    def residual_squared(self) -> list[list[float]]:
        """Per task, per answer, ``||W_k (J_k dq_j - alpha_k e_k)||^2``."""
        squared = []
        for (task, error, _), JD in zip(self._evaluated, self._products, strict=True):
            weighted = JD - task.gain * error[:, None]
            cost = task.cost
            weighted *= cost if cost.ndim == 0 else cost[:, None]
            squared.append(_column_norms_squared(weighted))
        return squared

    def level_residuals(self, members: Iterable[int], answer: int) -> float:
        """Return ``sqrt(sum_k residual_squared[k][answer])`` over the tasks ``members``."""
        squared = self.residual_squared
        return math.sqrt(sum([squared[k][answer] for k in members]))


def _column_norms_squared(X: np.ndarray) -> list[float]:
    """Return ``||x_j||^2`` for each column ``x_j`` of ``X`` (k, d).

    The diagonal of ``X^T X``, one small product for every column at once.
    """
    gram = (X.T @ X).tolist()
    return [gram[j][j] for j in range(len(gram))]
