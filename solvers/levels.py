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


#: Per task, a value per answer column.
Table = Sequence[Sequence[float]]


class AnswerErrors:
    """Each task's predicted error and QP residual for several answers to one step, at once.

    A step's reports need, per task and per answer ``dq`` (the QP's, and the
    pseudo-inverse's when compared): ``||e - J dq||`` over the rows with
    non-zero cost and ``||W (J dq - alpha e)||^2`` (:meth:`Task.qp_residual_squared
    <qpik.solvers.tasks.Task.qp_residual_squared>`). One product ``J [0 dq_qp dq_pinv]``
    per task serves the error before, the errors after and the residuals, where
    one product per report and answer made five: it saves about 25 us of a step's
    reports on the Panda. A test holds it equal to the plain computation.

    Column 0 is ``dq = 0``, whose predicted error is ``||e||`` itself: the
    report's error before the step comes with the same product.

    Attributes:
        answers: The answers ``dq`` (n,), in column order: ``0``, then each
            :meth:`add` ed (all before the first reading).
    """

    def __init__(
        self,
        evaluated: Sequence[EvaluatedTask],
        dof: int,
        known: tuple[Table, Table] | None = None,
    ) -> None:
        """Take a step's tasks (and their dimension ``dof``), and perhaps the table itself.

        Args:
            evaluated: The step's tasks, as evaluated.
            dof: The number of joint coordinates ``n``.
            known: ``(errors, residuals)`` computed elsewhere (the compiled kernel
                computes them with its step), per task a row over the columns: ``0``,
                then the answers that will be added, in their order. None: computed
                here on first reading.
        """
        self._evaluated = evaluated
        self.answers: list[np.ndarray] = [np.zeros(dof)]
        self._errors: Table | None = None
        self._residuals: Table | None = None
        if known is not None:
            self._errors, self._residuals = known

    def add(self, dq: np.ndarray) -> int:
        """Add an answer ``dq`` (n,); return its column."""
        self.answers.append(dq)
        return len(self.answers) - 1

    def _compute(self) -> tuple[Table, Table]:
        D = np.array(self.answers).T  # (n, m)
        sums = []  # per task (2, m): squared error after, squared residual
        for task, error, jacobian in self._evaluated:
            JD = jacobian @ D
            column = error[:, None]
            rest = column - JD
            weights = task.report_weights(error.shape[0])
            if task.gain == 1.0:  # W (J dq - e) = -W r: one product gives both sums
                sums.append(weights @ (rest * rest))
            else:
                sums.append(
                    np.array([weights[0] @ (rest * rest), task.qp_residual_squared(column, JD)])
                )
        stacked = np.array(sums)  # (tasks, 2, m)
        errors = np.sqrt(stacked[:, 0]).tolist()
        residuals = stacked[:, 1].tolist()
        self._errors, self._residuals = errors, residuals
        return errors, residuals

    def predicted_errors(self, answer: int) -> tuple[float, ...]:
        """Per task (order given), ``||e - J dq||`` over the rows with non-zero cost."""
        errors = self._errors if self._errors is not None else self._compute()[0]
        return tuple([row[answer] for row in errors])

    def residual_norm(self, members: Iterable[int], answer: int) -> float:
        """``sqrt(sum_k ||W_k (J_k dq - alpha_k e_k)||^2)`` over the tasks ``members``."""
        residuals = self._residuals if self._residuals is not None else self._compute()[1]
        return math.sqrt(sum([residuals[k][answer] for k in members]))
