"""``Problem``: one differential-IK step as a plain quadratic program, before any solver."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np

from .limits import Bounds


class ActiveLimit(NamedTuple):
    """A bound that the answer touches.

    Attributes:
        joint: Joint name.
        limit: Name of the limit that set the bound (``"configuration"``, ``"velocity"``, ...).
        side: ``"lower"`` or ``"upper"``.
        bound: The bound on the joint displacement ``dq`` [rad or m].
    """

    joint: str
    limit: str
    side: str
    bound: float


class RelaxedLimit(NamedTuple):
    """A limit that was relaxed because a harder one contradicted it on a joint.

    Attributes:
        joint: Joint name.
        limit: The relaxed limit (e.g. ``"configuration"``).
        side: Which of its bounds moved (``"lower"`` or ``"upper"``).
        requested: The bound it asked for on ``dq`` [rad or m].
        applied: The bound used instead [rad or m].
        amount: ``|requested - applied|`` [rad or m].
    """

    joint: str
    limit: str
    side: str
    requested: float
    applied: float
    amount: float


class BoxBounds(NamedTuple):
    """The joint-space bounds of a step and where each came from.

    ``lower = max_k boxes[k].lower`` and ``upper = min_k boxes[k].upper`` over the
    limits, except on joints where limits contradicted each other and the softer
    one was relaxed (``relaxed``).

    Attributes:
        lower: Lower bounds on ``dq`` (n,) [rad or m].
        upper: Upper bounds on ``dq`` (n,).
        joint_names: Joint names, in ``dq`` order.
        limit_names: Name of each limit.
        boxes: Each limit's own box, in the same order.
        relaxed: The relaxations applied.
    """

    lower: np.ndarray
    upper: np.ndarray
    joint_names: tuple[str, ...]
    limit_names: tuple[str, ...]
    boxes: tuple[Bounds, ...]
    relaxed: tuple[RelaxedLimit, ...]

    def source(self, joint: int, side: str) -> str:
        """Return the name of the limit that set one bound of one joint."""
        bounds = self.lower if side == "lower" else self.upper
        own = [box.lower if side == "lower" else box.upper for box in self.boxes]
        return self.named_source(joint, side, float(bounds[joint]), own)

    def active(self, x: np.ndarray, tolerance: float) -> tuple[ActiveLimit, ...]:
        """Return the bounds that ``x`` (n,) touches to ``tolerance``, named after their limit.

        Lower bounds first, then upper, each in joint order; the source of each is
        found as :meth:`source` does (a relaxation, else the first limit whose own
        bound equals the merged one). All over Python floats: for a handful of
        joints one pass over three lists costs less than the numpy calls of a
        vectorised test, and the differences are the same IEEE operations.
        """
        values = x.tolist()
        lower = self.lower.tolist()
        upper = self.upper.tolist()
        indices = range(len(values))
        below = [i for i, v, lo in zip(indices, values, lower, strict=True) if v - lo <= tolerance]
        above = [i for i, v, hi in zip(indices, values, upper, strict=True) if hi - v <= tolerance]
        if not below and not above:
            return ()
        active: list[ActiveLimit] = []
        for side, joints, bounds, end in (("lower", below, lower, 0), ("upper", above, upper, 1)):
            if not joints:
                continue
            own = [box[end].tolist() for box in self.boxes]  # Bounds: (lower, upper)
            for i in joints:
                active.append(
                    ActiveLimit(
                        self.joint_names[i],
                        self.named_source(i, side, bounds[i], own),
                        side,
                        bounds[i],
                    )
                )
        return tuple(active)

    def named_source(self, joint: int, side: str, value: float, own: Sequence[Any]) -> str:
        """:meth:`source` for a bound ``value`` and each limit's ``own`` bounds of that side.

        ``own`` holds one array or list of floats per limit.
        """
        for relaxation in self.relaxed:
            if relaxation.side == side and relaxation.joint == self.joint_names[joint]:
                return relaxation.limit
        for name, bound in zip(self.limit_names, own, strict=True):
            if bound[joint] == value:
                return name
        return "bound"


@dataclass(eq=False)
class Problem:
    r"""The QP ``min 1/2 x^T H x + c^T x  s.t.  G x <= h,  lower <= x <= upper``.

    Built by :class:`~qpik.solvers.DiffIK` (see ``DiffIK.build``), solved by a
    backend (:mod:`qpik.solvers.backends`). ``x`` is the joint displacement
    ``dq`` [rad or m] for a weighted step or the first level of a strict one; a
    lower level of a strict cascade solves for the coordinates ``z`` of ``dq``
    in the remaining null space, with rows ``G, h`` only.

    Attributes:
        H: Hessian (n, n), symmetric positive definite.
        c: Linear term (n,).
        G: Inequality matrix (m, n), or None.
        h: Inequality right-hand side (m,), or None.
        lower: Lower bounds (n,) (``-inf`` where none), or None.
        upper: Upper bounds (n,) (``inf`` where none), or None.
        box: Where the bounds came from (the metadata that names active limits).
    """

    H: np.ndarray
    c: np.ndarray
    G: np.ndarray | None = None
    h: np.ndarray | None = None
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None
    box: BoxBounds | None = None

    @property
    def n(self) -> int:
        """Number of variables."""
        return int(self.c.shape[0])

    @property
    def n_inequalities(self) -> int:
        """Number of rows of ``G`` (bounds not counted)."""
        return 0 if self.G is None else int(self.G.shape[0])

    @property
    def has_bounds(self) -> bool:
        """Whether the problem has box bounds."""
        return self.lower is not None

    def copy(self) -> Problem:
        """Return a copy that owns its arrays (a step's workspace is reused by the next)."""

        def dup(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a.copy()

        return replace(
            self,
            H=self.H.copy(),
            c=self.c.copy(),
            G=dup(self.G),
            h=dup(self.h),
            lower=dup(self.lower),
            upper=dup(self.upper),
        )

    def objective(self, x: np.ndarray) -> float:
        """Return ``1/2 x^T H x + c^T x``."""
        return float(0.5 * x @ self.H @ x + self.c @ x)

    def violation(self, x: np.ndarray) -> float:
        """Return the largest constraint violation of ``x`` (0 when feasible)."""
        worst = 0.0
        if self.G is not None and self.h is not None and self.G.shape[0]:
            worst = max(worst, float(np.max(self.G @ x - self.h)))
        if self.lower is not None and self.upper is not None:
            worst = max(worst, float(np.max(self.lower - x)), float(np.max(x - self.upper)))
        return worst

    def kkt_residual(self, x: np.ndarray, active: float) -> float:
        r"""Return how far ``x`` (n,) is from the optimum: 0 at a KKT point.

        The larger of the primal violation ``max_i (g_i^T x - h_i) / ||g_i||``
        over the rows ``g_i`` of ``G`` (each scaled to unit norm, so that it is a
        distance) and the bounds [units of x], and the relative stationarity
        residual

        .. math:: \|H x + c + N y\|_\infty \,/\, \max(\|H x\|_\infty, \|c\|_\infty, \|N y\|_\infty)

        where ``N`` holds the outward unit normals of the constraints within
        ``active`` of their bound (so complementarity holds to ``active``) and
        ``y >= 0`` their multipliers, fitted by least squares and clipped at 0
        (a bound active on both sides fixes its variable: one multiplier of
        either sign). Any ``y >= 0`` certifies the residual it gives, so the
        value can only overstate the true residual (when active normals are
        linearly dependent), never understate it.

        Args:
            x: A point, finite.
            active: Distance under which a constraint counts as active [units of x].
        """
        n = self.n
        with np.errstate(over="ignore", invalid="ignore"):  # an overflow is an inf residual
            gradient = self.H @ x + self.c
        G, h = self.G, self.h
        if G is None or h is None or not G.shape[0]:
            G = h = None
        elif not (np.all(np.isfinite(G)) and np.all(np.isfinite(h))):
            return math.inf  # no multipliers balance a NaN or an overflow
        if not np.all(np.isfinite(gradient)):
            return math.inf
        normals: list[np.ndarray] = []
        signed: list[np.ndarray] = []  # whether each multiplier must be >= 0
        violations = [0.0]
        if G is not None and h is not None:
            norms = np.linalg.norm(G, axis=1)
            norms[norms == 0.0] = 1.0  # a zero row: its "distance" is -h, the violation of 0 <= h
            distance = (G @ x - h) / norms
            violations.append(float(np.max(distance)))
            near = distance >= -active
            normals.append((G[near] / norms[near, None]).T)
            signed.append(np.ones(int(np.count_nonzero(near)), dtype=bool))
        if self.lower is not None and self.upper is not None:
            above_lower = x - self.lower
            below_upper = self.upper - x
            violations.append(-float(np.min(above_lower, initial=np.inf)))
            violations.append(-float(np.min(below_upper, initial=np.inf)))
            at_lower = above_lower <= active
            at_upper = below_upper <= active
            fixed = at_lower & at_upper
            identity = np.eye(n)
            for columns, sign in (
                (identity[:, at_upper & ~fixed], True),
                (-identity[:, at_lower & ~fixed], True),
                (identity[:, fixed], False),
            ):
                normals.append(columns)
                signed.append(np.full(columns.shape[1], sign))
        N = np.hstack(normals) if normals else np.zeros((n, 0))
        if N.shape[1]:
            y = np.linalg.lstsq(N, -gradient, rcond=None)[0]
            restricted = np.concatenate(signed)
            y[restricted] = np.maximum(y[restricted], 0.0)
            balance = N @ y
        else:
            balance = np.zeros(n)
        scale = max(
            float(np.max(np.abs(gradient - self.c), initial=0.0)),  # ||H x||
            float(np.max(np.abs(self.c), initial=0.0)),
            float(np.max(np.abs(balance), initial=0.0)),
        )
        unbalanced = float(np.max(np.abs(gradient + balance), initial=0.0))
        violations.append(unbalanced / scale if scale > 0.0 else 0.0)
        residual = float(np.max(violations))  # np.max, unlike max, keeps a NaN (a NaN bound)
        return residual if math.isfinite(residual) else math.inf

    def active_limits(self, x: np.ndarray, tolerance: float) -> tuple[ActiveLimit, ...]:
        """Return the bounds ``x`` touches, named after their limits (see :class:`BoxBounds`)."""
        return () if self.box is None else self.box.active(x, tolerance)
