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

    def predicted_error(self, dq: np.ndarray) -> float:
        """Return ``||e - J dq||`` over the rows with non-zero cost."""
        rest = self.error - self.jacobian @ dq
        if not self.task.weighs_every_row:
            rest = rest[self.rows()]
        return math.sqrt(float(rest @ rest))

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


def residual_norm(
    evaluated: Sequence[EvaluatedTask], members: Iterable[int], dq: np.ndarray
) -> float:
    """Return ``sqrt(sum_k ||W_k (J_k dq - alpha_k e_k)||^2)`` over the tasks ``members``."""
    squared = 0.0
    for k in members:
        item = evaluated[k]
        squared += item.task.qp_residual_squared(item.error, item.jacobian, dq)
    return math.sqrt(squared)
