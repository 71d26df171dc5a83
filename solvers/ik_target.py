"""What an IK call aims at: a pose or a position alone, and the tolerance of each error.

:func:`~qpik.solvers.solve_ik` and :func:`~qpik.solvers.iterative_ik` read
their ``target`` and ``tolerance`` here, so the two spell them the same way:

* a 4x4 homogeneous transform is a **pose** target: both errors count;
* a 3-vector ``[x, y, z]`` [m] is a **position** target (position-only IK):
  only ``||p_t - p(q)||`` drives the solver and decides success. The
  orientation error is still reported, for information, against the base
  frame's axes (``R_t = I``): ``||log3(R(q)^T)||`` [rad], the angle by which
  the frame is turned from the base frame.

A tolerance is a pair ``(position [m], orientation [rad])`` (``solve_ik``
also takes one number for both), each part a finite number > 0. A large
orientation part is accepted, but it does not make the IK position-only: with a
pose target the solver still minimises both errors and only stops with the
orientation further off. Position-only IK is asked for by giving a position.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from qpik.robots.errors import InvalidInput
from qpik.robots.validation import as_vector

from .checks import as_pose, as_scalar

_EXPECTED = "a position [x, y, z] [m] (position-only IK) or a 4x4 pose"


class IKTarget(NamedTuple):
    """A checked IK target.

    Attributes:
        transform_base_target: 4x4 target pose in the base frame [m]; for a
            position target its rotation block is the identity (what the
            reported orientation error is measured against).
        position_only: Whether only the position counts (the target was a 3-vector).
    """

    transform_base_target: np.ndarray
    position_only: bool


def as_ik_target(value: Any, field: str = "target") -> IKTarget:
    """Return the :class:`IKTarget` of a 3-vector position [m] or a 4x4 pose.

    Raises:
        InvalidInput: Neither shape, a NaN or infinite entry, or a 4x4 that is not a
            rigid transform; naming ``field``.
    """
    if type(value) is np.ndarray and value.shape == (4, 4):  # the common case, first
        return IKTarget(as_pose(value, field), False)
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(field, _EXPECTED, type(value).__name__) from exc
    if array.ndim == 2:
        return IKTarget(as_pose(array, field), False)
    if array.shape != (3,):
        raise InvalidInput(field, _EXPECTED, _shape(value, array))
    transform = np.eye(4)
    transform[:3, 3] = as_vector(array, 3, field)
    return IKTarget(transform, True)


def _shape(value: Any, array: np.ndarray) -> str:
    """Say what a target of the wrong shape was: its length, its shape, or its type."""
    if array.ndim == 0:
        return type(value).__name__
    if array.ndim == 1:
        return f"{array.shape[0]} numbers"
    return f"shape {array.shape}"


def as_tolerance(value: Any, field: str = "tolerance") -> tuple[float, float]:
    """Return ``(position [m], orientation [rad])`` of one number (both) or of a pair.

    Raises:
        InvalidInput: Neither, or a part not finite and > 0.
    """
    if isinstance(value, (tuple, list)) or (isinstance(value, np.ndarray) and value.ndim == 1):
        return as_tolerance_pair(value, field)
    tolerance = _positive(value, field)
    return tolerance, tolerance


def as_tolerance_pair(value: Any, field: str = "tolerance") -> tuple[float, float]:
    """Return the pair ``(position [m], orientation [rad])``, each finite and > 0.

    Raises:
        InvalidInput: Not a pair, or a part not finite and > 0.
    """
    try:
        position, orientation = value
    except (TypeError, ValueError) as exc:
        raise InvalidInput(field, "(position [m], orientation [rad]) > 0", repr(value)) from exc
    return _positive(position, field), _positive(orientation, field)


def _positive(value: Any, field: str) -> float:
    return as_scalar(value, field, minimum=0.0, strict_minimum=True)
