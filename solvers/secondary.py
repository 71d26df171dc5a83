"""Secondary objectives for the null-space motion ``dq0``, as gradients.

With ``dq = J^# dx + (I - J^# J) dq0`` (:func:`qpik.solvers.closed_form.solve`) a
redundant arm can pursue a second goal without disturbing the first. The
classic choices (Liegeois, "Automatic supervisory control of the configuration
and behavior of multibody mechanisms", IEEE SMC 7(12), 1977; Yoshikawa,
"Manipulability of robotic mechanisms", IJRR 4(2), 1985; Siciliano et al.,
*Robotics: Modelling, Planning and Control*, section 3.5.1):

* posture: ``c = 1/2 (q - q_r)^T W (q - q_r)``, use ``dq0 = -k grad c``;
* joint-limit avoidance: ``c = 1/(2n) sum_i ((q_i - qbar_i) / (qM_i - qm_i))^2``,
  use ``dq0 = -k grad c``;
* manipulability: ``w = sqrt(det(J J^T))``, use ``dq0 = +k grad w``.

Costs (``*_cost``, ``*_gradient``) are to be decreased, the manipulability to be
increased: the sign of ``k`` is in the list above, not hidden in the functions.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pinocchio as pin
from qpik.robots import Robot
from qpik.robots.errors import InvalidInput
from qpik.robots.validation import as_vector

#: A central-difference step for checking the manipulability gradient numerically [rad or m].
MANIPULABILITY_STEP = 1e-6


def posture_cost(q: Any, q_reference: Any, weights: Any = None) -> float:
    """Return ``c(q) = 1/2 (q - q_r)^T W (q - q_r)`` [rad^2], ``W = diag(weights)``."""
    q, q_reference, w = _posture_inputs(q, q_reference, weights)
    d = q - q_reference
    return 0.5 * float(d @ (w * d))


def posture_gradient(q: Any, q_reference: Any, weights: Any = None) -> np.ndarray:
    """Return ``grad c = W (q - q_r)`` (n,) [rad]: ``dq0 = -k grad c`` pulls toward ``q_r``.

    Args:
        q: Configuration (n,) [rad or m].
        q_reference: Reference configuration (n,), e.g. ``robot.middle()``.
        weights: Nonnegative per-joint weights (n,), default all ones.

    Raises:
        InvalidInput: Mismatched lengths, a non-finite entry or a negative weight.
    """
    q, q_reference, w = _posture_inputs(q, q_reference, weights)
    return w * (q - q_reference)


def joint_limit_cost(q: Any, lower: Any, upper: Any) -> float:
    """Return Liegeois' ``c(q) = 1/(2n) sum_i ((q_i - qbar_i) / (qM_i - qm_i))^2``.

    ``qbar`` is the middle of each range; joints without finite limits add nothing.
    ``c`` is 0 at the middle of every range and ``1/8`` per joint (over ``n``) at a limit.
    """
    q, middle, span = _limit_inputs(q, lower, upper)
    r = (q - middle) / span
    return float(r @ r) / (2.0 * q.size)


def joint_limit_gradient(q: Any, lower: Any, upper: Any) -> np.ndarray:
    """Return ``grad c_i = (q_i - qbar_i) / (n (qM_i - qm_i)^2)`` (n,) [1/rad].

    ``dq0 = -k grad c`` moves each joint toward the middle of its range, harder
    for narrow ranges. Zero for a joint without finite limits.

    Args:
        q: Configuration (n,) [rad or m].
        lower: Lower position limits (n,), ``-inf`` where none.
        upper: Upper position limits (n,), ``inf`` where none.

    Raises:
        InvalidInput: Mismatched lengths, NaN, or ``lower > upper``.
    """
    q, middle, span = _limit_inputs(q, lower, upper)
    return (q - middle) / (q.size * span * span)


def manipulability(J: np.ndarray) -> float:
    """Return Yoshikawa's ``w = sqrt(det(J J^T))`` (``sqrt(det(J^T J))`` when m > n).

    Computed as the product of the singular values, which is the same number
    and stays accurate near a singularity.
    """
    return float(np.prod(np.linalg.svd(J, compute_uv=False)))


def jacobian_derivatives(
    transform_base_frame: np.ndarray, J: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Return ``J`` and ``dJ/dq_i`` stacked as (n, 6, n), from a frame's pose and Jacobian.

    ``J`` is the frame's world-aligned Jacobian (rows linear then angular) at the
    frame's pose ``transform_base_frame`` (4x4). Exact, from the spatial
    (base-origin) Jacobian ``S``, whose column ``j`` is the unit twist
    ``xi_j = [v_j + p x w_j; w_j]`` of joint ``j``: for a joint ``i`` before joint
    ``j`` on the chain (``i < j``: a :class:`~qpik.robots.Robot` is one serial
    chain, joints in chain order), ``d xi_j / dq_i = ad(xi_i) xi_j =
    [w_i x v0_j + v0_i x w_j; w_i x w_j]``, else 0. Then ``J = X(p) S`` with
    ``X(p) = [[I, -[p]x], [0, I]]`` and ``dp/dq_i = J_v[:, i]``, so
    ``dJ_v,j / dq_i = dv0_j - p x dw_j - (dp/dq_i) x w_j`` (the last term for every
    ``j``) and ``dJ_w,j / dq_i = dw_j``.
    """
    n = J.shape[1]
    p = transform_base_frame[:3, 3]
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
    defined at a singularity (where ``w = 0``). ``dJ`` is (n, m, n): ``dJ/dq_i`` for
    each ``i``, as :func:`jacobian_derivatives` gives it (rows selected alike).
    """
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    k = s.size
    others = np.array([np.prod(np.delete(s, index)) for index in range(k)])
    # d sigma_k / dq_i = u_k^T dJ_i v_k for every i (rows) and k (columns).
    dsigma = np.einsum("ak,iab,kb->ik", U[:, :k], dJ, Vt[:k])
    return float(np.prod(s)), dsigma @ others


def manipulability_gradient(
    robot: Robot,
    q: Any,
    frame: str | None = None,
    *,
    step: float | None = None,
) -> np.ndarray:
    """Return ``grad w`` (n,) of the manipulability of ``frame``'s world-aligned Jacobian.

    By default the analytic gradient of :func:`manipulability_and_gradient` (the
    code :class:`~qpik.solvers.tasks.ManipulabilityTask` uses): one kinematics call
    and one SVD. With ``step`` [rad or m], central differences on the
    configuration manifold instead, ``dw/dq_i = (w(q (+) h e_i) - w(q (-) h e_i)) / 2h``
    (``2n`` Jacobians, truncation error ``O(h^2)``): an independent numerical
    check of the analytic one. ``dq0 = +k grad w`` moves away from singularities.

    Raises:
        InvalidInput: ``q`` malformed, or ``step`` not a positive float.
        UnknownFrame: No such frame.
    """
    q = robot.check_configuration(q)
    frame_id = robot.frame_id(frame)
    reference = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    if step is None:
        pose, J = robot.unchecked_jacobian_and_pose(q, frame_id, reference)
        return manipulability_and_gradient(*jacobian_derivatives(pose, J))[1]
    if not isinstance(step, (int, float)) or not np.isfinite(step) or step <= 0.0:
        raise InvalidInput("step", "a finite float > 0", repr(step))
    gradient = np.empty(robot.dof)
    for i, tangent in enumerate(np.eye(robot.dof) * step):
        jacobian_plus = robot.unchecked_jacobian_and_pose(
            robot.integrate(q, tangent), frame_id, reference
        )[1]
        w_plus = manipulability(jacobian_plus)
        jacobian_minus = robot.unchecked_jacobian_and_pose(
            robot.integrate(q, -tangent), frame_id, reference
        )[1]
        gradient[i] = (w_plus - manipulability(jacobian_minus)) / (2.0 * step)
    return gradient


# -- input checks ----------------------------------------------------------------------------


def _posture_inputs(
    q: Any, q_reference: Any, weights: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    q = as_vector(q, None, "q")
    q_reference = as_vector(q_reference, q.size, "q_reference")
    if weights is None:
        return q, q_reference, np.ones(q.size)
    w = as_vector(weights, q.size, "weights")
    if np.any(w < 0.0):
        raise InvalidInput("weights", f"{q.size} nonnegative weights", "a negative weight")
    return q, q_reference, w


def _limit_inputs(q: Any, lower: Any, upper: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    q = as_vector(q, None, "q")
    bounds = []
    for name, value in (("lower", lower), ("upper", upper)):
        expected = f"{q.size} limits (floats, +-inf where none)"
        try:
            bound = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidInput(name, expected, type(value).__name__) from exc
        if bound.shape != q.shape or np.any(np.isnan(bound)):
            raise InvalidInput(name, expected, f"shape {bound.shape} or a NaN")
        bounds.append(bound)
    lower, upper = bounds
    if np.any(lower > upper):
        raise InvalidInput("lower", "lower <= upper for every joint", "lower > upper")
    # A joint without a finite range (or with lower == upper) gets middle = q and
    # span = 1, so it contributes exactly 0 to the cost and its gradient.
    limited = np.isfinite(lower) & np.isfinite(upper) & (upper > lower)
    lo, hi = np.where(limited, lower, 0.0), np.where(limited, upper, 0.0)
    middle = np.where(limited, 0.5 * (lo + hi), q)
    span = np.where(limited, upper - lower, 1.0)
    return q, middle, span
