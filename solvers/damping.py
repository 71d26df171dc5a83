r"""Damping of the QP: the ``1/2 lambda ||dq||^2`` term, constant or adaptive.

``lambda`` here is the weight in the QP cost, so the unconstrained answer of one
task is ``dq = (A^T A + lambda I)^-1 A^T b = A^T (A A^T + lambda I)^-1 b``: the
damped least squares of :func:`qpik.solvers.closed_form.solve` with its
``damping = sqrt(lambda)``. Three rules, each computed once per step from the
primary (priority 0) residual ``(A, b)``:

* :class:`ConstantDamping`: Tikhonov, ``lambda = lambda_0``.
* :class:`ErrorAdaptiveDamping`: Levenberg-Marquardt, ``lambda = lambda_0 + mu ||b||^2``
  (Sugihara 2011; mink's and pink's ``lm_damping``): strong far from the target,
  vanishing at it, so the last iterations are Gauss-Newton.
* :class:`SingularValueDamping`: ``sqrt(lambda)`` from the closed-form rule
  :class:`~qpik.solvers.closed_form.AdaptiveDamping` (Nakamura & Hanafusa 1986,
  Chiaverini 1997) applied to ``sigma_min(A)``: zero away from singularities.
"""

from __future__ import annotations

import abc
from typing import Any

import numpy as np
from qpik.robots.errors import InvalidInput

from .checks import as_scalar
from .closed_form import AdaptiveDamping


class Damping(abc.ABC):
    """A rule that gives the QP damping ``lambda >= 0`` of one step.

    Attributes:
        constant: The value when the rule does not depend on the step (then the
            solver skips building the primary residual for it), else None.
    """

    constant: float | None = None

    @abc.abstractmethod
    def compute(self, A: np.ndarray, b: np.ndarray) -> float:
        """Return ``lambda`` for the primary residual ``1/2 ||A dq - b||^2``."""


class ConstantDamping(Damping):
    """``lambda = value`` (Tikhonov regularisation).

    Args:
        value: ``lambda >= 0`` [cost^2 / rad^2].
    """

    def __init__(self, value: Any) -> None:
        self.value = as_scalar(value, "damping", minimum=0.0)
        self.constant = self.value

    def __repr__(self) -> str:
        return f"ConstantDamping({self.value!r})"

    def compute(self, A: np.ndarray, b: np.ndarray) -> float:
        """Return the constant."""
        return self.value


class ErrorAdaptiveDamping(Damping):
    """``lambda = base + scale ||b||^2`` (Levenberg-Marquardt on the primary error).

    Args:
        scale: ``mu >= 0``, unitless.
        base: ``lambda_0 >= 0`` added everywhere.
    """

    def __init__(self, scale: Any = 1e-3, base: Any = 0.0) -> None:
        self.scale = as_scalar(scale, "damping.scale", minimum=0.0)
        self.base = as_scalar(base, "damping.base", minimum=0.0)

    def __repr__(self) -> str:
        return f"ErrorAdaptiveDamping(scale={self.scale!r}, base={self.base!r})"

    def compute(self, A: np.ndarray, b: np.ndarray) -> float:
        """Return ``base + scale * b^T b``."""
        return self.of_squared_error(float(b @ b))

    def of_squared_error(self, squared: float) -> float:
        """Return ``base + scale * squared`` for ``squared = ||b||^2`` (IK's inner loop has it)."""
        return self.base + self.scale * squared


class SingularValueDamping(Damping):
    """``lambda = rule(sigma_min(A))^2``: zero until the primary Jacobian nears a singularity.

    ``rule`` is the closed-form engineer's
    :class:`~qpik.solvers.closed_form.AdaptiveDamping`:
    ``rule^2 = (1 - (sigma_min / epsilon)^2) lambda_max^2`` below ``epsilon``.

    Args:
        epsilon: Width of the singular region [singular-value units].
        lambda_max: Closed-form damping at the singularity (QP ``lambda = lambda_max^2``).
    """

    def __init__(self, epsilon: Any = 0.05, lambda_max: Any = 0.05) -> None:
        self.rule = AdaptiveDamping(epsilon=epsilon, lambda_max=lambda_max)

    def __repr__(self) -> str:
        rule = self.rule
        return f"SingularValueDamping(epsilon={rule.epsilon!r}, lambda_max={rule.lambda_max!r})"

    def compute(self, A: np.ndarray, b: np.ndarray) -> float:
        """Return ``rule.damping(sigma_min)^2``, ``sigma_min`` over ``min(m, n)`` values."""
        if A.shape[0] == 0:
            return 0.0
        s = np.linalg.svd(A, compute_uv=False)
        return self.rule.damping(float(s[-1])) ** 2


def as_damping(value: Any) -> Damping:
    """Return a :class:`Damping` from a rule, a closed-form ``AdaptiveDamping`` or a float.

    Raises:
        InvalidInput: Anything else, or a negative float.
    """
    if isinstance(value, Damping):
        return value
    if isinstance(value, AdaptiveDamping):
        return SingularValueDamping(value.epsilon, value.lambda_max)
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        return ConstantDamping(value)
    raise InvalidInput(
        "damping",
        "a float >= 0, a Damping rule or a closed_form.AdaptiveDamping",
        type(value).__name__,
    )
