"""What one differential-IK step returns: the velocity, and everything needed to trust it."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np

from . import linalg
from .comparison import QP_ANSWER, Comparison
from .lazy_property import lazy_property
from .levels import AnswerErrors, EvaluatedTask, LevelSolve
from .limits.collision_limit import CollisionReport, CollisionRows
from .problem import ActiveLimit, BoxBounds, RelaxedLimit

Mode = Literal["weighted", "strict"]


class TaskReport(NamedTuple):
    """How far one task is from its target, before the step and after it.

    Attributes:
        name: The task's name.
        kind: The task's kind (``"frame"``, ``"posture"``, ...).
        priority: Its priority level.
        error_before: ``||e(q)||`` over the coordinates with non-zero cost [unit of e].
        error_after: ``||e(q) - J dq||``: the error left after the step, to first order.
    """

    name: str
    kind: str
    priority: int
    error_before: float
    error_after: float


@dataclass(frozen=True)
class SingularityReport:
    """How close the primary tasks are to a singularity.

    Attributes:
        manipulability: Product of the singular values of the primary Jacobian
            (rows with non-zero cost of the priority-0 tasks, stacked).
        condition_number: ``sigma_max / sigma_min`` (``inf`` at a singularity).
        sigma_min: Smallest singular value.
        damping: The QP damping ``lambda`` this step used.
    """

    manipulability: float
    condition_number: float
    sigma_min: float
    damping: float


@dataclass(frozen=True)
class LevelReport:
    """One QP of a step (weighted mode has one; strict mode one per priority level).

    Attributes:
        priority: The priority level solved (the highest present, in weighted mode).
        residual: ``||A dq - b||`` of the level's tasks at the final ``dq`` [cost].
        freedom: Number of variables the level could still move (``n`` at the top).
        status: The solver's status, or ``"no freedom left"`` when none was.
        iterations: Solver iterations (None when not reported).
        solve_time_us: Backend wall time [us].
    """

    priority: int
    residual: float
    freedom: int
    status: str
    iterations: int | None
    solve_time_us: float


class ActiveRows(NamedTuple):
    """The rows of one row limit that the answer touches.

    Attributes:
        limit: The row limit's name (e.g. ``"frame_velocity"``).
        rows: Indices of the touching rows among that limit's own rows.
    """

    limit: str
    rows: tuple[int, ...]


class InequalityRows(NamedTuple):
    """The general inequalities ``G dq <= h`` of a step and the limit of each block of rows.

    Attributes:
        G: The stacked rows (m, n).
        h: Their right-hand sides (m,).
        limit_names: Per row limit that gave rows, its name.
        stops: Per such limit, the end of its block in ``G`` (its rows are
            ``G[stops[k-1]:stops[k]]``, from 0).
    """

    G: np.ndarray
    h: np.ndarray
    limit_names: tuple[str, ...]
    stops: tuple[int, ...]

    def with_block(self, limit: str, h: np.ndarray) -> InequalityRows:
        """Return the rows with the right-hand sides of ``limit``'s block replaced by ``h``."""
        k = self.limit_names.index(limit)
        start = self.stops[k - 1] if k else 0
        sides = self.h.copy()
        sides[start : self.stops[k]] = h
        return self._replace(h=sides)

    def active(self, x: np.ndarray, tolerance: float) -> tuple[ActiveRows, ...]:
        """Return, per limit with any, the rows ``x`` (n,) touches to ``tolerance``.

        A row touches when ``x`` lies within ``tolerance`` [units of x] of its
        plane: ``h_i - g_i^T x <= tolerance ||g_i||`` (a zero row only if ``h_i <= 0``).
        """
        slack = self.h - self.G @ x
        touching = slack <= tolerance * np.linalg.norm(self.G, axis=1)
        active = []
        start = 0
        for name, stop in zip(self.limit_names, self.stops, strict=True):
            rows = np.flatnonzero(touching[start:stop])
            if rows.size:
                active.append(ActiveRows(name, tuple(rows.tolist())))
            start = stop
        return tuple(active)


@dataclass(eq=False)
class StepResult:
    """The answer of :meth:`DiffIK.step <qpik.solvers.DiffIK.step>` (treat as read-only).

    Attributes:
        velocity: Joint velocity ``dq / dt`` (n,) [rad/s or m/s].
        dq: Joint displacement over the step (n,) [rad or m].
        q: Configuration the step started from (n,).
        q_next: ``q + dq`` (n,).
        dt: Step duration [s].
        status: ``"ok"``, or ``"recovered"`` when the start was outside the position
            limits, a limit had to be relaxed (see ``outside_limits``,
            ``relaxed_limits``) or two bodies overlapped at the start (see ``collision``).
        mode: ``"weighted"`` or ``"strict"``.
        solver: Backend name.
        solver_status: The backend's status of the last QP.
        iterations: Iterations summed over the QPs (None when the solver reports none).
        solve_time_us: Backend time summed over the QPs [us].
        time_us: Wall time of the whole step, from input checks to this result [us].
        damping: The QP damping ``lambda`` used [cost^2 / rad^2].
        relaxed_limits: Limits relaxed to keep the QP feasible.
        outside_limits: Joints that started outside their position limits.
        comparison: The pseudo-inverse answer to the same tasks, when asked for.
        box: The joint-space bounds of the step and their sources.
        tolerance: Distance to a bound under which it counts as active [rad or m].
        inequalities: The step's general rows ``G dq <= h`` and their limits
            (None when no row limit gave rows).
        collision_rows: The collision limit's rows and the pair of each (None
            without a :class:`~qpik.solvers.CollisionLimit`).
        collision_scale: The fraction of the QP's answer taken: 1, unless the true
            distances at ``q + dq`` broke what the first-order rows promised
            (:meth:`CollisionLimit.verify <qpik.solvers.CollisionLimit.verify>`).

        evaluated: Each task's error and Jacobian at ``q`` (order given).
        level_solves: Each QP solved, with the indices of its level's tasks.
        answer_errors: The tasks' errors after this step's answers (its own in
            column :attr:`ANSWER`; the comparison adds its own), computed at once on
            first reading.
        primary_singular_values: The singular values of the priority-0 level's
            stacked weighted Jacobian ``A_0``, when the step computed its SVD
            (None otherwise); the singularity report reuses them.
        jacobian_singular_values: The singular values of the priority-0 tasks'
            stacked Jacobian (rows with non-zero cost) when the step computed them
            (the compiled kernel does with a comparison), else None: the singularity
            report's own numbers.

    The diagnostics below are computed on first access, so a control loop that
    reads only ``velocity`` does not pay for them: ``active_limits``,
    ``active_rows``, ``tasks``, ``singularity``, ``levels``, ``collision``.
    """

    velocity: np.ndarray
    dq: np.ndarray
    q: np.ndarray
    q_next: np.ndarray
    dt: float
    status: str
    mode: Mode
    solver: str
    solver_status: str
    iterations: int | None
    solve_time_us: float
    time_us: float
    damping: float
    relaxed_limits: tuple[RelaxedLimit, ...]
    outside_limits: tuple[str, ...]
    box: BoxBounds = field(repr=False)
    tolerance: float = field(repr=False)
    evaluated: tuple[EvaluatedTask, ...] = field(default=(), repr=False)
    level_solves: tuple[LevelSolve, ...] = field(default=(), repr=False)
    inequalities: InequalityRows | None = field(default=None, repr=False)
    collision_rows: CollisionRows | None = field(default=None, repr=False)
    collision_scale: float = field(default=1.0, repr=False)
    primary_singular_values: np.ndarray | None = field(default=None, repr=False)
    jacobian_singular_values: np.ndarray | None = field(default=None, repr=False)
    comparison: Comparison | None = None
    answer_errors: AnswerErrors | None = field(default=None, repr=False)

    #: The column of the step's own answer in ``answer_errors`` (0 is ``dq = 0``).
    ANSWER = QP_ANSWER

    def _errors(self) -> AnswerErrors:
        errors = self.answer_errors
        if errors is None:
            errors = self.answer_errors = AnswerErrors(self.evaluated, self.dq.shape[0])
            errors.add(self.dq)
        return errors

    @lazy_property
    def active_limits(self) -> tuple[ActiveLimit, ...]:
        """The bounds the answer touches, each named after its limit."""
        return self.box.active(self.dq, self.tolerance)

    @lazy_property
    def active_rows(self) -> tuple[ActiveRows, ...]:
        """Per row limit, the rows ``G dq <= h`` the answer touches (see ``InequalityRows``)."""
        rows = self.inequalities
        return () if rows is None else rows.active(self.dq, self.tolerance)

    @lazy_property
    def collision(self) -> CollisionReport | None:
        """The distances at ``q_next`` and the pairs the collision limit held (None without one).

        One distance query at ``q_next``, on first access.
        """
        rows = self.collision_rows
        if rows is None:
            return None
        limit = rows.limit
        binding = next(
            (active.rows for active in self.active_rows if active.limit == limit.name), ()
        )
        return limit.report(rows, limit.check(self.q_next), binding, self.collision_scale)

    @lazy_property
    def tasks(self) -> tuple[TaskReport, ...]:
        """Per task (in the order given): error before and predicted error after.

        ``||e||`` and ``||e - J dq||`` over the rows with non-zero cost
        (:class:`~qpik.solvers.levels.AnswerErrors`: the error before is the answer ``0``'s).
        """
        errors = self._errors()
        before = errors.predicted_errors(0)
        after = errors.predicted_errors(self.ANSWER)
        return tuple(
            [
                TaskReport(
                    name=item.task.name,
                    kind=item.task.kind,
                    priority=item.task.priority,
                    error_before=error_before,
                    error_after=error_after,
                )
                for item, error_before, error_after in zip(
                    self.evaluated, before, after, strict=True
                )
            ]
        )

    @lazy_property
    def levels(self) -> tuple[LevelReport, ...]:
        """One report per QP solved (per priority level in strict mode)."""
        errors = self._errors()
        reports = []
        for level in self.level_solves:
            reports.append(
                LevelReport(
                    priority=level.priority,
                    residual=errors.residual_norm(level.members, self.ANSWER),
                    freedom=level.freedom,
                    status=level.status,
                    iterations=level.iterations,
                    solve_time_us=level.solve_time_us,
                )
            )
        return tuple(reports)

    @lazy_property
    def singularity(self) -> SingularityReport:
        """SVD of the primary tasks' stacked Jacobian (rows with non-zero cost).

        The step's own values when it has them (``jacobian_singular_values``);
        else, when it has the singular values of the primary level's weighted
        ``A_0`` and every primary task weighs all its rows with one same cost
        ``c`` (the usual frame task: costs 1), ``A_0 = c J``, so its values divided
        by ``c`` are ``J``'s and no second SVD is made.
        """
        s = self.jacobian_singular_values
        if s is None:
            s = self._singular_values()
        if s is None:
            return SingularityReport(0.0, math.inf, 0.0, self.damping)
        values = s.tolist()
        sigma_max, sigma_min = values[0], values[-1]
        return SingularityReport(
            manipulability=math.prod(values),  # np.prod's call costs 4 us, this 0.2
            condition_number=sigma_max / sigma_min if sigma_min > 0.0 else math.inf,
            sigma_min=sigma_min,
            damping=self.damping,
        )

    def _singular_values(self) -> np.ndarray | None:
        """The primary tasks' stacked Jacobian's singular values (None: it has no row)."""
        evaluated = self.evaluated
        top = min([item.task.priority for item in evaluated], default=0)
        primary = [item for item in evaluated if item.task.priority == top]
        s = _unweighted(self.primary_singular_values, primary)
        if s is not None:
            return s
        blocks = [
            item.jacobian if item.task.weighs_every_row else item.jacobian[item.rows()]
            for item in primary
        ]
        J = (
            blocks[0]
            if len(blocks) == 1
            else np.concatenate(blocks)  # vstack of 2-d blocks, without its Python layer
            if blocks
            else np.zeros((0, self.dq.shape[0]))
        )
        if J.shape[0] == 0:
            return None
        # Only the singular values are needed (qpik.robots.analyze also builds the subspaces).
        return linalg.singular_values(J)


def _unweighted(spectrum: np.ndarray | None, primary: list[EvaluatedTask]) -> np.ndarray | None:
    """The primary Jacobian's singular values from ``A_0``'s, when one cost weighs every row."""
    if spectrum is None or not primary:
        return None
    cost = primary[0].task.uniform_cost
    if cost is None:
        return None
    for item in primary[1:]:
        if item.task.uniform_cost != cost:
            return None
    return spectrum if cost == 1.0 else spectrum / cost
