"""Closed-form inverse velocity kinematics: pseudo-inverses, null space, damping, priorities.

The reference every QP answer is compared against. Everything goes through one
SVD of the (weighted) Jacobian ``J~ = S_x J S_q^-1 = U diag(s) V^T``, so no
singular matrix is ever inverted and the rank, the existence test, the damping
and the null-space projector all come from the same decomposition:

* ``solve`` solves ``J dq = dx``: ``J^-1`` (square, full rank), the left
  pseudo-inverse ``(J^T J)^-1 J^T`` (overdetermined: least squares), the right
  pseudo-inverse ``J^T (J J^T)^-1`` (redundant: minimum norm); any rank through
  the truncated SVD ``J^+ = sum_{s_i > tol} v_i u_i^T / s_i``.
* ``dq0`` adds null-space motion: ``dq = J^# dx + (I - J^# J) dq0``.
* Damped least squares ``J^T (J J^T + lambda^2 I)^-1 dx`` (Nakamura & Hanafusa
  1986, Wampler 1986), adaptive damping (Nakamura & Hanafusa 1986, Chiaverini
  1997) and singular-value filtering (Colome & Torras 2012) keep ``dq``
  bounded near a singularity.
* ``solve_prioritized`` is the recursive null-space projection of
  Siciliano & Slotine (1991) / Nakamura (1987).

See ``docs/closed-form.md`` for each formula, its case, and where it breaks.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import numpy as np
from qpik.robots.errors import InvalidInput
from qpik.robots.validation import as_matrix, as_vector

from . import linalg
from .checks import as_scalar

logger = logging.getLogger(__name__)

Case = Literal["square", "overdetermined", "redundant"]

#: ``exists`` holds when the part of ``dx`` outside the range of ``J`` is at most
#: this fraction of ``||dx||`` (the numerical form of ``rank J = rank [J | dx]``).
EXISTENCE_RTOL = 1e-9

#: A joint-velocity norm above this, from an undamped solve, is logged as a blow-up.
BLOW_UP_NORM = 1e6

_EPS = float(np.finfo(float).eps)

#: ``(S, S^-1)`` with ``S^T S = W``: vectors for a diagonal weight, else matrices.
WeightFactor = tuple[np.ndarray, np.ndarray]


# -- regularisation rules --------------------------------------------------------------------


@dataclass(frozen=True)
class AdaptiveDamping:
    """Damping that is zero away from singularities and grows as ``sigma_min`` falls.

    ``lambda^2 = (1 - (sigma_min / epsilon)^2) lambda_max^2`` for ``sigma_min < epsilon``,
    else 0 (Nakamura & Hanafusa, "Inverse kinematic solutions with singularity
    robustness for robot manipulator control", J. Dyn. Sys. Meas. Control 108, 1986;
    Chiaverini, "Singularity-robust task-priority redundancy resolution", IEEE TRA
    13(3), 1997). ``lambda`` is continuous in ``sigma_min``, reaches ``lambda_max``
    at the singularity, and bounds ``||dq|| <= ||dx|| / (2 lambda)`` there.

    Attributes:
        epsilon: Width of the singular region, in singular-value units
            ([m/rad] for the linear rows of a world-aligned Jacobian).
        lambda_max: Damping at the singularity (same units as ``epsilon``).
    """

    epsilon: float
    lambda_max: float

    def __post_init__(self) -> None:
        as_scalar(self.epsilon, "adaptive.epsilon", minimum=0.0, strict_minimum=True)
        as_scalar(self.lambda_max, "adaptive.lambda_max", minimum=0.0)

    def damping(self, sigma_min: float) -> float:
        """Return ``lambda`` (not squared) for the smallest singular value ``sigma_min``."""
        if sigma_min >= self.epsilon:
            return 0.0
        ratio = sigma_min / self.epsilon
        return self.lambda_max * math.sqrt(1.0 - ratio * ratio)


@dataclass(frozen=True)
class SingularValueFilter:
    """Singular-value filtering: invert ``h(s)`` instead of ``s``.

    ``h(s) = (s^3 + nu s^2 + 2 s + 2 sigma_0) / (s^2 + nu s + 2)``
    (Colome & Torras, "Redundant inverse kinematics: experimental comparative
    review and two enhancements", IROS 2012). ``h(s) = s + 2 sigma_0 / (s^2 + nu s + 2)``
    so ``h(s) > s`` and ``h(0) = sigma_0``; for ``nu sigma_0 <= 2`` the minimum of
    ``h`` is ``sigma_0``, hence ``||J_f^+|| <= 1 / sigma_0``. Large ``nu`` keeps
    ``h(s)`` close to ``s`` above ``sigma_0``. Singular values at or below the rank
    tolerance are dropped rather than filtered: their singular vectors are not
    unique (any basis of the null space will do), so ``1 / h(0)`` would pick an
    arbitrary motion.

    Attributes:
        sigma_0: Smallest filtered singular value.
        nu: Shape factor (``nu sigma_0 <= 2`` required).
    """

    sigma_0: float
    nu: float = 10.0

    def __post_init__(self) -> None:
        as_scalar(self.sigma_0, "filtering.sigma_0", minimum=0.0, strict_minimum=True)
        as_scalar(self.nu, "filtering.nu", minimum=0.0)
        if self.nu * self.sigma_0 > 2.0:
            raise InvalidInput(
                "filtering.nu",
                "nu * sigma_0 <= 2 (else h(s) dips below sigma_0)",
                f"nu * sigma_0 = {self.nu * self.sigma_0:g}",
            )

    def filter(self, s: np.ndarray) -> np.ndarray:
        """Return ``h(s)`` elementwise."""
        return s + 2.0 * self.sigma_0 / (s * s + self.nu * s + 2.0)


# -- results ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class ClosedFormResult:
    """The answer of :func:`solve` and what the SVD says about it.

    Attributes:
        dq: Joint velocity (n,) [rad/s or m/s, per unit of ``dx``].
        case: ``"square"`` (m = n), ``"overdetermined"`` (m > n), ``"redundant"`` (m < n).
        rank: Numerical rank: number of singular values above ``tolerance``.
        exists: Whether ``J dq = dx`` has an exact solution: ``rank J = rank [J | dx]``,
            tested as ``||(I - U_r U_r^T) dx|| <= EXISTENCE_RTOL ||dx||`` (weighted
            by ``S_x`` when task weights are given).
        residual: ``||J dq - dx||`` of the returned ``dq`` (Euclidean, unweighted).
        damping: The ``lambda`` actually used (0 when undamped or filtered).
        singular_values: Singular values of the (weighted) Jacobian, descending.
        tolerance: Rank tolerance: the given one, else numpy's
            ``max(m, n) * eps * sigma_max``.
        projector: Null-space projector ``N = I - J^+ J`` (n x n), exact whatever the
            damping: ``J N = 0``, ``N^2 = N``, symmetric without joint weights.
        filtered: Whether singular-value filtering was applied.
    """

    dq: np.ndarray
    case: Case
    rank: int
    exists: bool
    residual: float
    damping: float
    singular_values: np.ndarray
    tolerance: float
    projector: np.ndarray
    filtered: bool = False

    @property
    def sigma_min(self) -> float:
        """Smallest of the ``min(m, n)`` singular values."""
        return float(self.singular_values[-1])

    @property
    def condition_number(self) -> float:
        """``sigma_max / sigma_min`` (``inf`` at a singularity)."""
        smin = self.sigma_min
        return float(self.singular_values[0]) / smin if smin > 0.0 else math.inf

    @property
    def full_rank(self) -> bool:
        """Whether ``rank == min(m, n)``."""
        return self.rank == self.singular_values.size


@dataclass(frozen=True)
class PrioritizedResult:
    """The answer of :func:`solve_prioritized`.

    Attributes:
        dq: Joint velocity (n,) satisfying each level as well as the higher ones allow.
        residuals: ``||J_k dq - dx_k||`` for each level, highest priority first.
        ranks: Rank of each projected Jacobian ``J_k N_{k-1}``.
        damping: The ``lambda`` used at each level.
        projector: Null-space projector ``N_p`` left after the last level (n x n).
    """

    dq: np.ndarray
    residuals: tuple[float, ...]
    ranks: tuple[int, ...]
    damping: tuple[float, ...]
    projector: np.ndarray


# -- public functions ------------------------------------------------------------------------


def solve(
    J: Any,
    dx: Any,
    *,
    damping: float = 0.0,
    dq0: Any = None,
    task_weights: Any = None,
    joint_weights: Any = None,
    adaptive: AdaptiveDamping | None = None,
    filtering: SingularValueFilter | None = None,
    rank_tolerance: float | None = None,
) -> ClosedFormResult:
    """Solve ``J dq = dx`` in closed form, with optional null-space motion ``dq0``.

    Minimises ``||J dq - dx||^2_Wx + lambda^2 ||dq||^2_Wq`` and, among the minimisers
    (``lambda = 0``), the one of least ``||dq||_Wq``; then adds ``N dq0``:

        dq = J^# dx + (I - J^+ J) dq0,
        J^# = S_q^-1 V diag(g(s)) U^T S_x,   S_x^T S_x = W_x, S_q^T S_q = W_q,

    with ``g(s) = 1/s`` for ``s > tol`` (else 0), ``s / (s^2 + lambda^2)`` when damped,
    ``1 / h(s)`` when filtered. Unweighted and full rank this is ``J^-1``,
    ``(J^T J)^-1 J^T`` or ``J^T (J J^T)^-1``; damped, ``J^T (J J^T + lambda^2 I)^-1``.

    Args:
        J: Jacobian (m x n).
        dx: Task velocity (m,).
        damping: Fixed damping ``lambda >= 0``.
        dq0: Secondary joint velocity (n,) projected into the null space.
        task_weights: ``W_x``: (m,) positive diagonal or (m x m) SPD matrix.
        joint_weights: ``W_q``: (n,) positive diagonal or (n x n) SPD matrix.
        adaptive: Adaptive damping rule (instead of ``damping``).
        filtering: Singular-value filter (instead of damping).
        rank_tolerance: Singular values at or below it count as zero
            (default ``max(m, n) * eps * sigma_max``).

    Raises:
        InvalidInput: A malformed argument, or two regularisations at once.
    """
    J = _check_jacobian(J, "J")
    m, n = J.shape
    dx = as_vector(dx, m, "dx")
    as_scalar(damping, "damping", minimum=0.0)
    _check_regularisation(damping, adaptive, filtering)
    tol_given = _check_tolerance(rank_tolerance)
    task = weight_factor(task_weights, m, "task_weights")
    joint = weight_factor(joint_weights, n, "joint_weights")
    q0 = None if dq0 is None else as_vector(dq0, n, "dq0")
    return solve_checked(
        J,
        dx,
        damping=float(damping),
        dq0=q0,
        task=task,
        joint=joint,
        adaptive=adaptive,
        filtering=filtering,
        rank_tolerance=tol_given,
    )


def solve_checked(
    J: np.ndarray,
    dx: np.ndarray,
    *,
    damping: float,
    dq0: np.ndarray | None,
    task: WeightFactor | None,
    joint: WeightFactor | None,
    adaptive: AdaptiveDamping | None,
    filtering: SingularValueFilter | None,
    rank_tolerance: float | None,
) -> ClosedFormResult:
    """:func:`solve` for arguments already checked (the iterative solvers' inner loop).

    ``task`` and ``joint`` are weight factors from :func:`weight_factor`.
    """
    m, n = J.shape
    b = dx if task is None else _left(task[0], dx)
    svd = _svd_solve(
        _scale(J, task, joint),
        b,
        tolerance=rank_tolerance,
        damping=damping,
        adaptive=adaptive,
        filtering=filtering,
        full_matrices=True,
    )
    y, s, Vt, c, rank, lam = svd.y, svd.s, svd.Vt, svd.c, svd.rank, svd.damping
    N_scaled = Vt[rank:].T @ Vt[rank:]
    if joint is None:
        dq, projector = y, N_scaled
    else:
        dq = _left(joint[1], y)
        projector = _left(joint[1], _right(N_scaled, joint[0]))
    if dq0 is not None:
        dq = dq + projector @ dq0

    outside = float(np.linalg.norm(c[rank:])) if rank < m else 0.0
    exists = outside <= EXISTENCE_RTOL * float(np.linalg.norm(b))
    residual = float(np.linalg.norm(J @ dq - dx))
    if lam == 0.0 and filtering is None and logger.isEnabledFor(logging.DEBUG):
        norm = float(np.linalg.norm(dq))
        if norm > BLOW_UP_NORM:
            logger.debug("undamped solve: ||dq|| = %.3g, sigma_min = %.3g", norm, float(s[-1]))
    return ClosedFormResult(
        dq=dq,
        case=_case(m, n),
        rank=rank,
        exists=exists,
        residual=residual,
        damping=lam,
        singular_values=s,
        tolerance=svd.tolerance,
        projector=projector,
        filtered=filtering is not None,
    )


def step_checked(
    J: np.ndarray,
    dx: np.ndarray,
    *,
    damping: float = 0.0,
    adaptive: AdaptiveDamping | None = None,
    task: WeightFactor | None = None,
) -> np.ndarray:
    """Return only ``dq = J^# dx`` of :func:`solve` for checked arguments (no null space).

    The lean path of the iterative solvers: no projector, no existence test, no
    result object. With a fixed ``damping > 0`` it solves the regularised normal
    equation directly, ``J^T (J J^T + lambda^2 I)^-1 dx`` (m <= n) or
    ``(J^T J + lambda^2 I)^-1 J^T dx`` (m > n): the matrix is positive definite,
    with condition number at most ``1 + (sigma_max / lambda)^2``. Otherwise one
    thin SVD, as in :func:`solve`.
    """
    b = dx if task is None else _left(task[0], dx)
    J_scaled = J if task is None else _left(task[0], J)
    if adaptive is None and damping > 0.0:
        m, n = J_scaled.shape
        lam2 = damping * damping
        if m <= n:
            A = J_scaled @ J_scaled.T
            A.ravel()[:: m + 1] += lam2  # a view of the fresh C-ordered product
            return J_scaled.T @ linalg.solve_positive_definite(A, b)
        A = J_scaled.T @ J_scaled
        A.ravel()[:: n + 1] += lam2
        return linalg.solve_positive_definite(A, J_scaled.T @ b)
    return _svd_solve(
        J_scaled,
        b,
        tolerance=None,
        damping=damping,
        adaptive=adaptive,
        filtering=None,
        full_matrices=False,
    ).y


def pseudo_inverse(
    J: Any,
    *,
    damping: float = 0.0,
    task_weights: Any = None,
    joint_weights: Any = None,
    rank_tolerance: float | None = None,
    adaptive: AdaptiveDamping | None = None,
    filtering: SingularValueFilter | None = None,
) -> np.ndarray:
    """Return the (weighted, damped) pseudo-inverse ``J^#`` (n x m).

    ``J^# = S_q^-1 V diag(g(s)) U^T S_x``: the matrix that maps ``dx`` onto the
    ``dq`` of :func:`solve` (same arguments, same meaning). Unweighted and
    undamped it is the Moore-Penrose inverse ``J^+``.

    Raises:
        InvalidInput: A malformed argument.
    """
    J = _check_jacobian(J, "J")
    m, n = J.shape
    as_scalar(damping, "damping", minimum=0.0)
    _check_regularisation(damping, adaptive, filtering)
    tol_given = _check_tolerance(rank_tolerance)
    task = weight_factor(task_weights, m, "task_weights")
    joint = weight_factor(joint_weights, n, "joint_weights")
    U, s, Vt = linalg.svd(_scale(J, task, joint), full_matrices=False)
    tol = _tolerance(s, m, n, tol_given)
    rank = int(np.count_nonzero(s > tol))
    lam = adaptive.damping(float(s[-1])) if adaptive is not None else float(damping)
    gains = _gains(s, rank, lam, filtering)
    k = gains.size
    pinv = (Vt[:k].T * gains) @ U[:, :k].T
    if task is not None:
        pinv = _right(pinv, task[0])
    if joint is not None:
        pinv = _left(joint[1], pinv)
    return pinv


def null_space_projector(J: Any, J_pinv: Any) -> np.ndarray:
    """Return ``N = I - J^# J`` (n x n) for a Jacobian and one of its generalised inverses.

    For any generalised inverse (``J J^# J = J``) ``J N = 0`` and ``N^2 = N``;
    for the Moore-Penrose inverse ``N`` is also symmetric (an orthogonal projector
    onto the null space). A damped ``J^#`` gives a matrix that is neither.

    Raises:
        InvalidInput: ``J`` is not m x n or ``J_pinv`` not n x m.
    """
    J = _check_jacobian(J, "J")
    m, n = J.shape
    J_pinv = as_matrix(J_pinv, (n, m), "J_pinv")
    return np.eye(n) - J_pinv @ J


def solve_prioritized(
    levels: Sequence[tuple[Any, Any]],
    *,
    damping: float = 0.0,
    adaptive: AdaptiveDamping | None = None,
    rank_tolerance: float | None = None,
) -> PrioritizedResult:
    """Strict task priority by recursive null-space projection.

    For levels ``(J_k, dx_k)``, highest priority first, ``dq_0 = 0``, ``N_0 = I``:

        dq_k = dq_{k-1} + (J_k N_{k-1})^# (dx_k - J_k dq_{k-1})
        N_k  = N_{k-1} - (J_k N_{k-1})^+ (J_k N_{k-1})

    (Siciliano & Slotine, "A general framework for managing multiple tasks in
    highly redundant robotic systems", ICAR 1991; Nakamura, Hanafusa & Yoshikawa,
    "Task-priority based redundancy control of robot manipulators", IJRR 6(2), 1987).
    ``N_{k-1} = Z Z^T`` is kept as an orthonormal basis ``Z`` of the remaining null
    space, so ``(J_k N_{k-1})^# = Z (J_k Z)^#`` and each level costs one SVD of the
    small ``J_k Z``. ``#`` is the truncated (or damped) pseudo-inverse; the
    projector update always uses the exact one, so a lower level never disturbs
    a higher one, damped or not.

    Args:
        levels: ``[(J_1, dx_1), ..., (J_p, dx_p)]``; ``J_k`` is m_k x n.
        damping: Fixed damping ``lambda`` at every level.
        adaptive: Adaptive damping, from the smallest singular value of each ``J_k Z``.
        rank_tolerance: Singular values of ``J_k Z`` at or below it count as zero
            (default ``max(m_k, n) * eps * ||J_k||_F``, relative to ``J_k`` rather
            than to ``J_k Z`` so that a fully conflicting level reads as rank 0).

    Raises:
        InvalidInput: No level, a malformed level, or inconsistent column counts.
    """
    as_scalar(damping, "damping", minimum=0.0)
    _check_regularisation(damping, adaptive, None)
    tol_given = _check_tolerance(rank_tolerance)
    if isinstance(levels, (str, bytes)) or not isinstance(levels, Sequence) or not levels:
        raise InvalidInput("levels", "a non-empty list of (J, dx) pairs", type(levels).__name__)
    checked: list[tuple[np.ndarray, np.ndarray]] = []
    for index, level in enumerate(levels):
        field = f"levels[{index}]"
        if not isinstance(level, (tuple, list)) or len(level) != 2:
            raise InvalidInput(field, "a (J, dx) pair", type(level).__name__)
        J_k = _check_jacobian(level[0], f"{field}.J", checked[0][0].shape[1] if checked else None)
        checked.append((J_k, as_vector(level[1], J_k.shape[0], f"{field}.dx")))
    return solve_prioritized_checked(
        checked, damping=float(damping), adaptive=adaptive, rank_tolerance=tol_given
    )


def solve_prioritized_checked(
    levels: Sequence[tuple[np.ndarray, np.ndarray]],
    *,
    damping: float = 0.0,
    adaptive: AdaptiveDamping | None = None,
    rank_tolerance: float | None = None,
) -> PrioritizedResult:
    """:func:`solve_prioritized` for levels already checked.

    ``levels`` are float64 ``(J_k, dx_k)`` pairs, ``J_k`` (m_k, n) with m_k >= 1 and
    one ``n`` for all, ``dx_k`` (m_k,), all finite; ``damping >= 0`` a float.
    Every level's SVD is computed (for its rank and the final projector), then
    :func:`prioritized_dq` runs the recursion on them.
    """
    chain = NullSpaceChain([J_k for J_k, _ in levels], rank_tolerance)
    ranks = tuple([chain.svd(k).rank for k in range(len(levels))])
    dq, lambdas = prioritized_dq(chain, [dx_k for _, dx_k in levels], damping, adaptive)
    Z = chain.basis(len(levels))
    projector = np.eye(chain.n) if Z is None else Z @ Z.T
    residuals = []
    for J_k, dx_k in levels:
        r = J_k @ dq - dx_k
        residuals.append(math.sqrt(float(r @ r)))
    return PrioritizedResult(
        dq=dq,
        residuals=tuple(residuals),
        ranks=ranks,
        damping=lambdas,
        projector=projector,
    )


def level_rank_tolerance(A: np.ndarray) -> float:
    """Return ``max(m, n) eps ||A||_F``, the rank tolerance of a priority level ``A`` (m, n).

    The singular values of the level projected on what the higher levels left
    free, ``A Z``, at or below it count as zero. It is relative to ``A`` rather
    than to ``A Z``, so that a level in full conflict with the higher ones reads
    as rank 0.
    """
    m, n = A.shape
    return max(m, n) * _EPS * math.sqrt(float(np.vdot(A, A)))


class LevelSVD(NamedTuple):
    """The SVD ``P = U diag(s) V^T`` of one projected level ``P = A Z`` and its rank.

    ``U``, ``s`` and ``Vt`` are None for a level left no freedom (``Z`` has no column).
    """

    U: np.ndarray | None
    s: np.ndarray | None
    Vt: np.ndarray | None
    rank: int


class NullSpaceChain:
    """The projected levels of a priority recursion and their SVDs, each computed once.

    For levels ``A_0, A_1, ...`` (each (m_k, n)), ``Z_0 = I`` and ``Z_{k+1} = Z_k
    V_k[:, rank_k:]`` with ``A_k Z_k = U_k diag(s_k) V_k^T``: an orthonormal basis
    of the joint motions that leave every level up to ``k`` unchanged. The
    strict QP cascade, the closed-form recursion and the singularity report of
    a step read the same chain, so no level is decomposed twice; a level's SVD
    is computed only when someone asks for it (the last level's null space is
    rarely needed).

    The chain reads the level arrays when asked, so they must not change
    meanwhile (a step's workspace: the chain lives for one step).

    Args:
        levels: The levels ``A_k`` (m_k, n), float64 and finite, highest first.
        tolerance: Rank tolerance of every level (None: :func:`level_rank_tolerance`
            of each).
    """

    def __init__(self, levels: Sequence[np.ndarray], tolerance: float | None = None) -> None:
        self.levels = levels
        self.n = levels[0].shape[1]
        self._tolerance = tolerance
        self._projected: list[np.ndarray] = []
        self._svds: list[LevelSVD] = []
        self._bases: list[np.ndarray | None] = [None]  # Z_0 = I

    def basis(self, k: int) -> np.ndarray | None:
        """Return ``Z_k`` (n, r_k), the freedom left to level ``k`` (None: ``I``, at the top)."""
        while len(self._bases) <= k:
            self.svd(len(self._bases) - 1)
        return self._bases[k]

    def projected(self, k: int) -> np.ndarray:
        """Return ``P_k = A_k Z_k`` (m_k, r_k)."""
        while len(self._projected) <= k:
            index = len(self._projected)
            Z = self.basis(index)
            A = self.levels[index]
            self._projected.append(A if Z is None else A @ Z)
        return self._projected[k]

    def has_svd(self, k: int) -> bool:
        """Whether level ``k``'s SVD has been computed."""
        return len(self._svds) > k

    def svd(self, k: int) -> LevelSVD:
        """Return level ``k``'s SVD (computed once, with the higher levels' first)."""
        while len(self._svds) <= k:
            index = len(self._svds)
            P = self.projected(index)
            Z = self._bases[index]
            A = self.levels[index]
            if P.shape[0] == 0 or P.shape[1] == 0:
                self._svds.append(LevelSVD(None, None, None, 0))
                self._bases.append(Z)
                continue
            # V must be complete (its rows beyond the rank span the null space); a thin
            # SVD has it when m_k >= the columns of P, and then costs less (U is m x n).
            U, s, Vt = linalg.svd(P, full_matrices=A.shape[0] < P.shape[1])
            tol = level_rank_tolerance(A) if self._tolerance is None else self._tolerance
            rank = len([x for x in s.tolist() if x > tol])  # s descending
            self._svds.append(LevelSVD(U, s, Vt, rank))
            null = Vt[rank:].T
            self._bases.append(null if Z is None else Z @ null)
        return self._svds[k]


def prioritized_dq(
    chain: NullSpaceChain,
    targets: Sequence[np.ndarray],
    damping: float,
    adaptive: AdaptiveDamping | None = None,
) -> tuple[np.ndarray, tuple[float, ...]]:
    """Return ``dq`` of the recursion of :func:`solve_prioritized`, and each level's ``lambda``.

    ``dq_k = dq_{k-1} + Z_k (P_k)^# (dx_k - A_k dq_{k-1})`` over the levels of
    ``chain`` (``P_k = A_k Z_k``) and their ``targets`` ``dx_k`` (m_k,), with
    the truncated pseudo-inverse damped by ``damping`` (or ``adaptive``, from
    each level's ``sigma_min``).
    """
    dq: np.ndarray | None = None  # None: still zero, before the first level
    lambdas: list[float] = []
    last = len(targets) - 1
    for k, dx_k in enumerate(targets):
        P = chain.projected(k)
        if P.shape[1] == 0:
            lambdas.append(0.0)  # no freedom left: this level cannot move dq
            continue
        r = dx_k if dq is None else dx_k - chain.levels[k] @ dq
        if k == last and adaptive is None and damping > 0.0 and not chain.has_svd(k):
            # No one needs the last level's null space: its damped least squares
            # from the normal equations (one Cholesky of the smaller side, condition
            # number at most 1 + (sigma_max / lambda)^2) saves an SVD, ~8 us on a
            # 7-joint arm. It differs from the truncated SVD step by rounding, and
            # by at most t ||r|| / lambda^2 for singular values under the tolerance t.
            step = step_checked(P, r, damping=damping)
            lam = damping
        else:
            U, s, Vt, rank = chain.svd(k)
            assert U is not None and s is not None and Vt is not None  # P has columns
            lam = adaptive.damping(float(s[-1])) if adaptive is not None else damping
            # The gains over Python floats: the same IEEE operations as numpy's, without
            # its per-call overhead on a handful of values.
            kept = s.tolist()[:rank]
            if lam > 0.0:
                lam2 = lam * lam
                gains = np.array([x / (x * x + lam2) for x in kept])
            else:
                gains = 1.0 / s[:rank]
            step = Vt[:rank].T @ (gains * (U.T @ r)[:rank])
        Z = chain.basis(k)
        if Z is not None:
            step = Z @ step
        dq = step if dq is None else dq + step
        lambdas.append(lam)
    return (np.zeros(chain.n) if dq is None else dq), tuple(lambdas)


# -- internals -------------------------------------------------------------------------------


def _case(m: int, n: int) -> Case:
    if m == n:
        return "square"
    return "overdetermined" if m > n else "redundant"


def _check_jacobian(J: Any, field: str, n: int | None = None) -> np.ndarray:
    J = as_matrix(J, (None, n), field)
    if J.shape[0] == 0 or J.shape[1] == 0:
        raise InvalidInput(field, "a non-empty matrix", f"shape {J.shape}")
    return J


def _check_tolerance(rank_tolerance: float | None) -> float | None:
    if rank_tolerance is None:
        return None
    as_scalar(rank_tolerance, "rank_tolerance", minimum=0.0)
    return float(rank_tolerance)


def _check_regularisation(
    damping: float, adaptive: AdaptiveDamping | None, filtering: SingularValueFilter | None
) -> None:
    if adaptive is not None and not isinstance(adaptive, AdaptiveDamping):
        raise InvalidInput("adaptive", "an AdaptiveDamping or None", type(adaptive).__name__)
    if filtering is not None and not isinstance(filtering, SingularValueFilter):
        raise InvalidInput("filtering", "a SingularValueFilter or None", type(filtering).__name__)
    if (damping > 0) + (adaptive is not None) + (filtering is not None) > 1:
        raise InvalidInput(
            "damping",
            "at most one of damping > 0, adaptive and filtering",
            "several regularisations at once",
        )


def _tolerance(s: np.ndarray, m: int, n: int, given: float | None) -> float:
    return float(max(m, n) * _EPS * s[0]) if given is None else given


class _SVDSolution(NamedTuple):
    """One SVD ``A = U diag(s) V^T`` and the solution ``y = V diag(g(s)) U^T b`` it gives."""

    y: np.ndarray
    s: np.ndarray
    Vt: np.ndarray
    c: np.ndarray  # U^T b
    tolerance: float
    rank: int
    damping: float


def _svd_solve(
    A: np.ndarray,
    b: np.ndarray,
    *,
    tolerance: float | None,
    damping: float,
    adaptive: AdaptiveDamping | None,
    filtering: SingularValueFilter | None,
    full_matrices: bool,
) -> _SVDSolution:
    """Solve ``A y = b`` through one SVD: truncated, damped, adaptive or filtered."""
    U, s, Vt = linalg.svd(A, full_matrices=full_matrices)
    m, n = A.shape
    tol = _tolerance(s, m, n, tolerance)
    rank = int(np.count_nonzero(s > tol))
    lam = adaptive.damping(float(s[-1])) if adaptive is not None else damping
    c = U.T @ b
    gains = _gains(s, rank, lam, filtering)
    k = gains.size
    y = Vt[:k].T @ (gains * c[:k])
    return _SVDSolution(y=y, s=s, Vt=Vt, c=c, tolerance=tol, rank=rank, damping=lam)


def _gains(
    s: np.ndarray, rank: int, lam: float, filtering: SingularValueFilter | None
) -> np.ndarray:
    """Return ``g(s_i)``, the inverse gain of each kept singular direction."""
    kept = s[:rank]
    if filtering is not None:
        return 1.0 / filtering.filter(kept)
    if lam > 0.0:
        return kept / (kept * kept + lam * lam)
    return 1.0 / kept


def weight_factor(weights: Any, size: int, field: str) -> WeightFactor | None:
    """Return ``(S, S^-1)`` with ``S^T S = W``: vectors for a diagonal ``W``, else matrices.

    ``S = sqrt(W)`` for a diagonal ``W``, ``S = L^T`` for the Cholesky factor
    ``W = L L^T`` of a full one.
    """
    if weights is None:
        return None
    array = np.asarray(weights) if not isinstance(weights, np.ndarray) else weights
    if array.ndim == 1:
        w = as_vector(array, size, field)
        if np.any(w <= 0.0):
            raise InvalidInput(field, f"{size} positive weights", "a weight <= 0")
        root = np.sqrt(w)
        return root, 1.0 / root
    W = as_matrix(array, (size, size), field)
    if np.max(np.abs(W - W.T)) > 1e-12 * max(1.0, float(np.max(np.abs(W)))):
        raise InvalidInput(
            field, f"a symmetric positive-definite {size}x{size} matrix", "asymmetric"
        )
    try:
        L = np.linalg.cholesky(W)
    except np.linalg.LinAlgError as exc:
        raise InvalidInput(
            field, f"a symmetric positive-definite {size}x{size} matrix", "not positive definite"
        ) from exc
    S = L.T
    return S, np.linalg.inv(S)


def _left(S: np.ndarray, X: np.ndarray) -> np.ndarray:
    """``S X`` for a diagonal (vector) or full ``S``."""
    if S.ndim == 1:
        return S * X if X.ndim == 1 else S[:, None] * X
    return S @ X


def _right(X: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``X S`` for a diagonal (vector) or full ``S``."""
    return X * S if S.ndim == 1 else X @ S


def _scale(J: np.ndarray, task: WeightFactor | None, joint: WeightFactor | None) -> np.ndarray:
    """``S_x J S_q^-1``."""
    if task is not None:
        J = _left(task[0], J)
    if joint is not None:
        J = _right(J, joint[1])
    return J
