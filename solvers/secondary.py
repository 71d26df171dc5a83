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

#: Default central-difference step for the manipulability gradient [rad or m].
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


def manipulability_gradient(
    robot: Robot,
    q: Any,
    frame: str | None = None,
    *,
    step: float = MANIPULABILITY_STEP,
) -> np.ndarray:
    """Return ``grad w`` (n,) of the manipulability of ``frame``'s world-aligned Jacobian.

    Central differences on the configuration manifold,
    ``dw/dq_i = (w(q (+) h e_i) - w(q (-) h e_i)) / 2h`` (``2n`` Jacobians): the
    truncation error is ``O(h^2)``. ``dq0 = +k grad w`` moves away from singularities.

    Raises:
        InvalidInput: ``q`` malformed, or ``step`` not a positive float.
        UnknownFrame: No such frame.
    """
    q = robot.check_configuration(q)
    frame_id = robot.frame_id(frame)
    if not isinstance(step, (int, float)) or not np.isfinite(step) or step <= 0.0:
        raise InvalidInput("step", "a finite float > 0", repr(step))
    reference = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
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
