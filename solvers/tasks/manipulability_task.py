"""``ManipulabilityTask``: keep Yoshikawa's manipulability of a frame above a target."""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from qpik.robots.errors import InvalidInput

from ..checks import as_cost, as_scalar
from ..kinematics import Kinematics
from .frame_task import check_frame_name
from .task import Task

Part = Literal["full", "position", "orientation"]
_ROWS: dict[str, slice] = {"full": slice(0, 6), "position": slice(0, 3), "orientation": slice(3, 6)}


def jacobian_derivatives(kinematics: Kinematics, frame: str) -> tuple[np.ndarray, np.ndarray]:
    """Return the frame's world-aligned Jacobian ``J`` and ``dJ/dq_i`` stacked as (n, 6, n).

    Exact, from the spatial (base-origin) Jacobian ``S``, whose column ``j`` is the
    unit twist ``xi_j = [v_j + p x w_j; w_j]`` of joint ``j``: for a joint ``i``
    before joint ``j`` on the chain (``i < j``: a :class:`~qpik.robots.Robot` is one
    serial chain, joints in chain order), ``d xi_j / dq_i = ad(xi_i) xi_j =
    [w_i x v0_j + v0_i x w_j; w_i x w_j]``, else 0. Then ``J = X(p) S`` with
    ``X(p) = [[I, -[p]x], [0, I]]`` and ``dp/dq_i = J_v[:, i]``, so
    ``dJ_v,j / dq_i = dv0_j - p x dw_j - (dp/dq_i) x w_j`` (the last term for every
    ``j``) and ``dJ_w,j / dq_i = dw_j``.
    """
    pose, J = kinematics.frame(frame)
    n = J.shape[1]
    p = pose[:3, 3]
    w = J[3:].T  # (n, 3) angular part of each column
    v0 = J[:3].T + np.cross(p, w)  # (n, 3) linear part of each spatial twist
    dJ = np.zeros((n, 6, n))
    for i in range(n):
        # X(p) moves with p for every column: -(dp/dq_i) x w_j.
        dJ[i][:3] = -np.cross(J[:3, i], w).T
        if i + 1 < n:
            children = np.arange(i + 1, n)
            dw = np.cross(w[i], w[children])
            dv0 = np.cross(w[i], v0[children]) + np.cross(v0[i], w[children])
            dJ[i][:3, children] += (dv0 - np.cross(p, dw)).T
            dJ[i][3:, children] = dw.T
    return J, dJ


def manipulability_and_gradient(J: np.ndarray, dJ: np.ndarray) -> tuple[float, np.ndarray]:
    """Return ``w = prod(sigma_k)`` (``sqrt(det(J J^T))``, or ``sqrt(det(J^T J))``) and ``dw/dq``.

    From ``J = U S V^T``: ``d sigma_k = u_k^T dJ v_k``, hence
    ``dw/dq_i = sum_k (prod_{l != k} sigma_l) u_k^T (dJ/dq_i) v_k``, which stays
    defined at a singularity (where ``w = 0``).
    """
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    k = s.size
    others = np.array([np.prod(np.delete(s, index)) for index in range(k)])
    # d sigma_k / dq_i = u_k^T dJ_i v_k for every i (rows) and k (columns).
    dsigma = np.einsum("ak,iab,kb->ik", U[:, :k], dJ, Vt[:k])
    return float(np.prod(s)), dsigma @ others


class ManipulabilityTask(Task):
    """Raise a frame's manipulability ``w(q) = sqrt(det(J J^T))`` toward ``target``.

    A one-row task: ``e = w_t - w(q)``, ``J = dw/dq`` (1, n) (see
    :func:`manipulability_and_gradient`), so a step moves along the gradient of
    ``w``. ``one_sided`` (default) makes it silent above the target (``e = 0``,
    ``J = 0``): a guard against singularities that does not fight the other tasks
    when the arm is well conditioned.

    Args:
        frame: Name of the frame whose world-aligned Jacobian is measured.
        target: Manipulability to reach, > 0 (units of the Jacobian's rows,
            multiplied: [m^3] for ``part="position"``).
        part: Rows of the Jacobian: ``"full"``, ``"position"`` or ``"orientation"``.
        cost: Weight [1/unit of w], >= 0.
        one_sided: Only push up, never pull down to the target.
        gain: Task gain ``alpha`` in ``[0, 1]``.
        priority: Priority level, 0 the highest.
        name: Label in reports (default ``"manipulability"``).

    Raises:
        InvalidInput: A malformed argument.
    """

    kind = "manipulability"

    def __init__(
        self,
        frame: str,
        target: Any,
        *,
        part: Part = "full",
        cost: Any = 1.0,
        one_sided: bool = True,
        gain: Any = 1.0,
        priority: Any = 0,
        name: str | None = None,
    ) -> None:
        super().__init__(as_cost(cost, 1, "cost"), gain=gain, priority=priority, name=name)
        self.frame = check_frame_name(frame, "frame")
        self.target = as_scalar(target, "target", minimum=0.0, strict_minimum=True)
        if part not in _ROWS:
            raise InvalidInput("part", f"one of {sorted(_ROWS)}", repr(part))
        self.part: Part = part
        self.one_sided = bool(one_sided)

    def manipulability(self, kinematics: Kinematics) -> tuple[float, np.ndarray]:
        """Return ``w(q)`` and its gradient ``dw/dq`` (n,)."""
        J, dJ = jacobian_derivatives(kinematics, self.frame)
        rows = _ROWS[self.part]
        return manipulability_and_gradient(J[rows], dJ[:, rows, :])

    def compute_error(self, kinematics: Kinematics) -> np.ndarray:
        """Return ``[w_t - w]`` (1,), or ``[0]`` above the target when one-sided."""
        return self.compute_error_and_jacobian(kinematics)[0]

    def compute_jacobian(self, kinematics: Kinematics) -> np.ndarray:
        """Return ``dw/dq`` as a (1, n) row (zeros when silent)."""
        return self.compute_error_and_jacobian(kinematics)[1]

    def compute_error_and_jacobian(self, kinematics: Kinematics) -> tuple[np.ndarray, np.ndarray]:
        """Return the error and the Jacobian from one SVD."""
        w, gradient = self.manipulability(kinematics)
        if self.one_sided and w >= self.target:
            return np.zeros(1), np.zeros((1, gradient.shape[0]))
        return np.array([self.target - w]), gradient[None, :]
