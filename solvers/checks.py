"""Checks of the solvers' own inputs (costs, gains, priorities, limits, steps).

Built on :mod:`qpik.robots.validation`: each check returns a clean value or
raises :class:`~qpik.robots.InvalidInput` naming the field and what it expected.
They run where input enters (constructors, ``DiffIK.step``), never in inner loops.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from qpik.robots.errors import InvalidInput
from qpik.robots.validation import ROTATION_TOLERANCE, as_transform, as_vector

_FLOAT64 = np.dtype(np.float64)


def is_float_vector(value: Any, size: int | None) -> bool:
    """Whether ``value`` is already a finite float64 vector (of ``size``): the per-tick case.

    A fast path in front of :func:`qpik.robots.validation.as_vector` (which
    accepts the same values and returns them unchanged): when this is False the
    caller falls back on the full check, which accepts or raises with its own
    message. Finiteness is tested on the sum, which is finite only if every
    entry is (an overflowing sum of finite entries just takes the full check);
    for the handful of joints of an arm, summing Python floats is the cheapest test.
    """
    return (
        type(value) is np.ndarray
        and value.dtype is _FLOAT64
        and value.ndim == 1
        and (size is None or value.shape[0] == size)
        and math.isfinite(sum(value.tolist()))
    )


def as_float_vector(value: Any, size: int | None, field: str) -> np.ndarray:
    """Return ``value`` as :func:`~qpik.robots.validation.as_vector` does, fast for float64."""
    return value if is_float_vector(value, size) else as_vector(value, size, field)


def _is_real(value: Any) -> bool:
    if type(value) is float:  # the common case, first
        return True
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )


def as_scalar(
    value: Any,
    field: str,
    *,
    minimum: float | None = None,
    maximum: float | None = None,
    strict_minimum: bool = False,
) -> float:
    """Return ``value`` as a finite float within ``[minimum, maximum]``.

    Args:
        value: The input.
        field: Name used in the error message.
        minimum: Lowest accepted value (None: unbounded).
        maximum: Highest accepted value (None: unbounded).
        strict_minimum: Require ``value > minimum`` instead of ``>=``.

    Raises:
        InvalidInput: Not a real number, not finite, or out of range.
    """
    if _is_real(value):
        x = float(value)
        if (
            math.isfinite(x)
            and (minimum is None or (x > minimum if strict_minimum else x >= minimum))
            and (maximum is None or x <= maximum)
        ):
            return x
    low = "" if minimum is None else (f" > {minimum:g}" if strict_minimum else f" >= {minimum:g}")
    high = "" if maximum is None else f" <= {maximum:g}"
    expected = "a finite float" + low + ("," if low and high else "") + high
    raise InvalidInput(field, expected, repr(value))


def as_count(value: Any, field: str, minimum: int = 0) -> int:
    """Return ``value`` as an int ``>= minimum`` (an iteration or restart count).

    Raises:
        InvalidInput: Not an integer (a bool is not one), or below ``minimum``.
    """
    if isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)):
        if value >= minimum:
            return int(value)
    raise InvalidInput(field, f"an int >= {minimum}", repr(value))


def as_cost(value: Any, size: int | None, field: str) -> np.ndarray:
    """Return a non-negative cost as a vector of ``size`` (a scalar is broadcast).

    With ``size=None`` a scalar stays a 0-d array (broadcast later) and a vector
    of any length is accepted.

    Raises:
        InvalidInput: Not finite, negative, or of the wrong length.
    """
    n = "n" if size is None else str(size)
    expected = f"a non-negative finite float or {n} of them"
    if _is_real(value):
        cost = np.array(float(value)) if size is None else np.full(size, float(value))
    else:
        try:
            cost = as_vector(value, size, field)
        except InvalidInput as exc:
            raise InvalidInput(field, expected, exc.got) from exc
    if not np.all(np.isfinite(cost)) or np.any(cost < 0.0):
        raise InvalidInput(field, expected, "a negative or non-finite entry")
    return cost


def as_positive_vector(value: Any, size: int, field: str, *, allow_inf: bool = False) -> np.ndarray:
    """Return ``value`` (a scalar is broadcast) as ``size`` positive floats.

    Args:
        value: Scalar or vector.
        size: Required length.
        field: Name used in the error message.
        allow_inf: Accept ``inf`` entries (no limit on that joint).

    Raises:
        InvalidInput: Wrong length, NaN, non-positive or (unless allowed) infinite entry.
    """
    expected = f"{size} positive floats" + (" (inf: unlimited)" if allow_inf else "")
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(field, expected, type(value).__name__) from exc
    if array.ndim == 0:
        array = np.full(size, float(array))
    if array.shape != (size,):
        raise InvalidInput(field, expected, f"shape {array.shape}")
    bad = np.isnan(array) | (array <= 0.0) | (~np.isfinite(array) & (not allow_inf))
    if np.any(bad):
        raise InvalidInput(field, expected, f"{array[bad][0]!r} at index {int(np.argmax(bad))}")
    return array


def as_priority(value: Any, field: str = "priority") -> int:
    """Return a task priority: an integer >= 0 (0 is the highest)."""
    if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)):
        raise InvalidInput(field, "an integer >= 0 (0 is the highest priority)", repr(value))
    if value < 0:
        raise InvalidInput(field, "an integer >= 0 (0 is the highest priority)", repr(value))
    return int(value)


def as_gain(value: Any, field: str = "gain") -> float:
    """Return a task or limit gain in ``[0, 1]``."""
    return as_scalar(value, field, minimum=0.0, maximum=1.0)


def as_dt(value: Any, field: str = "dt") -> float:
    """Return a step duration [s]: a finite float > 0."""
    return as_scalar(value, field, minimum=0.0, strict_minimum=True)


def as_pose(value: Any, field: str) -> np.ndarray:
    """Return ``value`` as a 4x4 transform, as :func:`qpik.robots.validation.as_transform` does.

    A float64 (4, 4) array takes a fast path (a target arrives at every control
    tick): ``|R^T R - I| <= ROTATION_TOLERANCE``, ``|det R - 1|`` within it, a
    finite translation and the last row ``[0, 0, 0, 1]``, in scalar arithmetic
    (a NaN or infinite entry of ``R`` fails the first tests). Anything else, and
    anything the fast path rejects, goes through ``as_transform``, which accepts or
    raises :class:`~qpik.robots.InvalidInput` with its own message.
    """
    if type(value) is np.ndarray and value.dtype is _FLOAT64 and value.shape == (4, 4):
        (a, b, c, x), (d, e, f, y), (g, h, i, z), last = value.tolist()
        tol = ROTATION_TOLERANCE
        if (
            abs(a * a + d * d + g * g - 1.0) <= tol
            and abs(b * b + e * e + h * h - 1.0) <= tol
            and abs(c * c + f * f + i * i - 1.0) <= tol
            and abs(a * b + d * e + g * h) <= tol
            and abs(a * c + d * f + g * i) <= tol
            and abs(b * c + e * f + h * i) <= tol
            and abs(a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g) - 1.0) <= tol
            and math.isfinite(x + y + z)
            and last == [0.0, 0.0, 0.0, 1.0]
        ):
            return value.copy()
    return as_transform(value, field)
