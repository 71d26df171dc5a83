"""The base class of every task: an error, its Jacobian, and the QP objective derived once."""

from __future__ import annotations

import abc
from typing import Any, NamedTuple

import numpy as np
from qpik.robots.errors import InvalidInput

from ..checks import as_cost, as_gain, as_priority
from ..kinematics import Kinematics


class Residual(NamedTuple):
    """A task's cost as a least-squares residual: ``1/2 ||A dq - b||^2``.

    Attributes:
        A: Weighted Jacobian ``W J`` (k, n).
        b: Weighted, gained error ``W alpha e`` (k,).
    """

    A: np.ndarray
    b: np.ndarray


class Task(abc.ABC):
    r"""A task: drive an error ``e(q)`` to zero with first-order dynamics.

    Sign convention: ``e`` is what the task still wants, target minus current
    (for a frame, :func:`qpik.solvers.pose_error`), and ``J = -de/dq``, so that
    ``e(q + dq) ~= e(q) - J dq``. A step asks ``J dq = alpha e``, which leaves
    ``(1 - alpha) e`` to first order. The task's cost is

    .. math:: \frac{1}{2} \| W (J\,dq - \alpha e) \|^2 = \frac{1}{2} \| A\,dq - b \|^2,
       \quad A = W J, \; b = \alpha W e, \; W = \mathrm{diag}(\mathrm{cost}),

    which is ``||W (J dq + alpha e')||^2`` with ``e' = -e``, mink's and pink's sign.
    As a QP objective this is ``H = A^T A``, ``c = -A^T b``.

    Subclasses implement :meth:`compute_error` and :meth:`compute_jacobian`
    (and may override :meth:`compute_error_and_jacobian` to share work); the
    residual ``(A, b)`` and with it the objective are derived here and nowhere else.

    Attributes:
        cost: Weight of each error coordinate (``W`` diagonal) [1/unit of e];
            a 0-d array when one cost applies to every coordinate.
        gain: ``alpha`` in ``[0, 1]``: 1 is dead-beat, smaller values low-pass.
        priority: 0 is the highest. Weighted mode ignores it in the QP (cost
            decides); strict mode and the pseudo-inverse comparison honour it.
        name: Label used in reports (defaults to the task kind).
    """

    kind: str = "task"

    def __init__(self, cost: np.ndarray, *, gain: Any, priority: Any, name: Any) -> None:
        self._cost = cost
        self._gain = as_gain(gain)
        self._refresh()
        self.priority = as_priority(priority)
        if name is not None and not isinstance(name, str):
            raise InvalidInput("name", "a string or None", type(name).__name__)
        self.name: str = self.kind if name is None else name

    @property
    def cost(self) -> np.ndarray:
        """``diag(W)``: a vector, or a 0-d array for one cost on every coordinate."""
        return self._cost

    @cost.setter
    def cost(self, value: Any) -> None:
        size = None if self._cost.ndim == 0 else self._cost.shape[0]
        self._cost = as_cost(value, size, "cost")
        self._refresh()

    @property
    def gain(self) -> float:
        """``alpha`` in ``[0, 1]``."""
        return self._gain

    @gain.setter
    def gain(self, value: Any) -> None:
        self._gain = as_gain(value)
        self._refresh()

    def _refresh(self) -> None:
        """Derive, at each change of cost or gain, the scales of ``A = W J``, ``b = alpha W e``."""
        cost = self._cost
        self._jacobian_scale: float | np.ndarray = float(cost) if cost.ndim == 0 else cost[:, None]
        self._error_scale: float | np.ndarray = self._gain * (
            float(cost) if cost.ndim == 0 else cost
        )
        self._weighs_every_row = bool(np.all(cost > 0.0))
        # W = I and alpha = 1: the residual is the error and Jacobian themselves.
        self._unit_residual = self._gain == 1.0 and bool(np.all(cost == 1.0))
        self._report_weights: dict[int, np.ndarray] = {}
        first = float(cost) if cost.ndim == 0 else float(cost[0]) if cost.size else 0.0
        self._uniform_cost: float | None = (
            first if first > 0.0 and (cost.ndim == 0 or bool(np.all(cost == first))) else None
        )

    @property
    def weighs_every_row(self) -> bool:
        """Whether every error coordinate has a non-zero cost (no row is left out)."""
        return self._weighs_every_row

    @property
    def uniform_cost(self) -> float | None:
        """The one cost of every error coordinate when they all share one ``> 0``, else None.

        Then ``A = c J``: the singular values of ``A`` are ``c`` times ``J``'s.
        """
        return self._uniform_cost

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, priority={self.priority})"

    @abc.abstractmethod
    def compute_error(self, kinematics: Kinematics) -> np.ndarray:
        """Return the task error ``e`` (k,) at the configuration of ``kinematics``."""

    @abc.abstractmethod
    def compute_jacobian(self, kinematics: Kinematics) -> np.ndarray:
        """Return ``J = -de/dq`` (k, n) at the configuration of ``kinematics``."""

    def compute_error_and_jacobian(self, kinematics: Kinematics) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(compute_error(k), compute_jacobian(k))``; the step calls this once per task.

        A subclass whose error and Jacobian share work (a frame's rotation error
        ``E``) overrides it with the same numbers computed once; a test holds
        every built-in task's override equal to its two methods.
        """
        return self.compute_error(kinematics), self.compute_jacobian(kinematics)

    def check_cost_size(self, dimension: int) -> None:
        """Raise :class:`InvalidInput` (field ``cost``) unless the cost fits ``dimension`` rows."""
        cost = self._cost
        if cost.ndim and cost.shape[0] != dimension:
            raise InvalidInput("cost", f"one float or {dimension}", f"{cost.shape[0]} floats")

    def weights(self, dimension: int) -> np.ndarray:
        """Return ``diag(W)`` as a vector of the error's ``dimension``."""
        if self.cost.ndim == 0:
            return np.full(dimension, float(self.cost))
        if self.cost.shape[0] != dimension:
            raise InvalidInput(
                "cost", f"{dimension} costs for this robot", f"{self.cost.shape[0]} costs"
            )
        return self.cost

    def compute_qp_residual(self, error: np.ndarray, jacobian: np.ndarray) -> Residual:
        """Return ``(A, b) = (W J, alpha W e)`` for an error and Jacobian of this task."""
        return Residual(self._jacobian_scale * jacobian, self._error_scale * error)

    def report_weights(self, dimension: int) -> np.ndarray:
        """Return ``[m; w^2]`` (2, k): the mask of rows with cost, and the squared costs.

        With ``r = e - J dq`` per row, ``m^T r^2`` is the squared predicted error
        and, for gain 1, ``w^2^T r^2`` the squared QP residual. Made once per size.
        """
        weights = self._report_weights.get(dimension)
        if weights is None:
            cost = self.weights(dimension)
            weights = np.array([(cost > 0.0).astype(float), cost * cost])
            self._report_weights[dimension] = weights
        return weights

    def qp_residual_squared(self, error: np.ndarray, JD: np.ndarray) -> np.ndarray:
        """Per column of ``JD = J [dq_1 ... dq_m]`` (k, m), ``||W (J dq_j - alpha e)||^2`` (m,).

        ``error`` is ``e`` as a column (k, 1).
        """
        rest = JD - self._gain * error
        cost = self._cost
        rest *= cost if cost.ndim == 0 else cost[:, None]
        return np.einsum("ij,ij->j", rest, rest)

    def write_qp_residual(
        self, error: np.ndarray, jacobian: np.ndarray, A_out: np.ndarray, b_out: np.ndarray
    ) -> None:
        """Write :meth:`compute_qp_residual` into ``A_out`` (k, n) and ``b_out`` (k,), in place.

        The solvers' hot path: ``DiffIK`` stacks every task's residual into one
        preallocated ``(A, b)`` and derives the QP from it in one product
        (``H = A^T A``, ``c = -A^T b``). Subclasses with structure may override it
        (``PostureTask`` does, for ``J = I``), keeping the same result.
        """
        if self._unit_residual:  # the same numbers as the products, without the multiplies
            A_out[...] = jacobian
            b_out[...] = error
            return
        np.multiply(self._jacobian_scale, jacobian, out=A_out)
        np.multiply(self._error_scale, error, out=b_out)
