"""Checks of user input at the place it enters: shapes, finiteness, rotations.

Each check returns a clean ``float64`` array or raises :class:`InvalidInput`
naming the field and the expected shape. Nothing here uses ``assert``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .errors import InvalidInput

#: Largest accepted deviation of R^T R from I and of det(R) from 1.
ROTATION_TOLERANCE = 1e-6


def _describe(value: Any, array: np.ndarray | None = None) -> str:
    """Say what a bad input was: a flat list by its length, anything else by its shape."""
    if isinstance(value, (list, tuple)) and (array is None or array.ndim == 1):
        return f"{type(value).__name__} of length {len(value)}"
    if array is not None:
        return f"array of shape {array.shape}"
    if isinstance(value, np.ndarray):
        return f"array of shape {value.shape}"
    return type(value).__name__


def as_vector(value: Any, size: int | None, field: str) -> np.ndarray:
    """Return ``value`` as a finite float vector of length ``size``.

    Args:
        value: Array-like input.
        size: Required length, or None for any length.
        field: Name used in the error message.

    Raises:
        InvalidInput: Wrong type, wrong length, or a NaN / Inf entry.
    """
    expected = f"{size} finite floats" if size is not None else "a vector of finite floats"
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(field, expected, _describe(value)) from exc
    if array.ndim != 1 or (size is not None and array.shape[0] != size):
        raise InvalidInput(field, expected, _describe(value, array))
    if not np.all(np.isfinite(array)):
        raise InvalidInput(field, expected, "a NaN or Inf entry")
    return array


def as_matrix(value: Any, shape: tuple[int | None, int | None], field: str) -> np.ndarray:
    """Return ``value`` as a finite float matrix of ``shape`` (None: any size)."""
    rows, cols = ("m" if shape[0] is None else shape[0]), ("n" if shape[1] is None else shape[1])
    expected = f"a finite {rows}x{cols} matrix"
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(field, expected, _describe(value)) from exc
    if array.ndim != 2 or any(
        s is not None and a != s for a, s in zip(array.shape, shape, strict=True)
    ):
        raise InvalidInput(field, expected, _describe(value, array))
    if not np.all(np.isfinite(array)):
        raise InvalidInput(field, expected, "a NaN or Inf entry")
    return array


def as_rotation(value: Any, field: str) -> np.ndarray:
    """Return ``value`` as a 3x3 rotation matrix (orthonormal, det +1, to 1e-6)."""
    R = as_matrix(value, (3, 3), field)
    if (
        np.max(np.abs(R.T @ R - np.eye(3))) > ROTATION_TOLERANCE
        or abs(np.linalg.det(R) - 1.0) > ROTATION_TOLERANCE
    ):
        raise InvalidInput(field, "a rotation matrix (R^T R = I, det R = +1)", "a non-rotation")
    return R


def as_transform(value: Any, field: str) -> np.ndarray:
    """Return ``value`` as a 4x4 homogeneous transform with a proper rotation block."""
    T = as_matrix(value, (4, 4), field)
    as_rotation(T[:3, :3], field)
    if np.max(np.abs(T[3] - np.array([0.0, 0.0, 0.0, 1.0]))) > ROTATION_TOLERANCE:
        raise InvalidInput(field, "a homogeneous transform with last row [0, 0, 0, 1]")
    return T
