"""Values <-> JSON: poses, vectors, matrices, and floats that may be infinite.

A pose on the wire is ``{"position": [x, y, z], "orientation": {"w", "x", "y", "z"}}``
(unit quaternion, scalar first) or ``{"matrix": [[...] x 4]}``, in the robot's
base frame [m]. JSON has no infinity and no NaN: a quantity that may be
infinite (a condition number, a missing joint limit) is sent as ``null``, and
a NaN is never sent (:func:`encode` refuses it, which the worker turns into an
``internal`` error rather than a silent wrong answer). Nor is one accepted:
:func:`decode` refuses the ``NaN`` and ``Infinity`` literals and any number
literal that overflows a float64 (``1e400``, an integer of 400 digits), so no
infinity reaches a handler through a field that forgot to check.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pinocchio as pin
from qpik.robots.errors import InvalidInput
from qpik.robots.validation import as_transform, as_vector

#: Largest accepted ``| ||quaternion|| - 1 |``; within it the quaternion is normalised.
QUATERNION_NORM_TOLERANCE = 1e-4

_QUATERNION_KEYS = ("w", "x", "y", "z")

#: Integers beyond this magnitude are not exactly representable as float64 and are
#: decoded as floats (so that an integer literal of 400 digits is refused like ``1e400``).
_EXACT_INTEGER = 2**53


#: One encoder for every reply (``json.dumps`` with options builds one per call). A body is
#: built afresh from plain values, so it holds no cycle: the check for one is left out.
_ENCODER = json.JSONEncoder(allow_nan=False, separators=(",", ":"), check_circular=False)


def encode(body: dict[str, Any]) -> bytes:
    """Return ``body`` as compact UTF-8 JSON.

    Raises:
        ValueError: ``body`` holds a NaN or an infinity (never valid JSON).
    """
    return _ENCODER.encode(body).encode()


def decode(
    payload: bytes | None, field: str = "request", max_bytes: int | None = None
) -> dict[str, Any]:
    """Return the JSON object in ``payload`` (an empty payload is ``{}``).

    Args:
        payload: UTF-8 JSON text.
        field: Name used in error messages.
        max_bytes: Largest accepted payload [bytes] (None: no cap); checked before parsing.

    Raises:
        InvalidInput: Over ``max_bytes``, not UTF-8 JSON, not an object, nested
            deeper than Python's recursion limit, a NaN / Infinity literal, or a
            number that overflows a float64.
    """
    if not payload:
        return {}
    if max_bytes is not None and len(payload) > max_bytes:
        raise InvalidInput(
            field, f"a payload of at most {max_bytes} bytes", f"{len(payload)} bytes"
        )
    try:
        # What json.loads does with bytes, with a decoder made once.
        value = _DECODER.decode(payload.decode(json.detect_encoding(payload), "surrogatepass"))
    except (UnicodeDecodeError, json.JSONDecodeError, ValueError, OverflowError) as exc:
        raise InvalidInput(field, "a UTF-8 JSON object", f"invalid JSON ({exc})") from exc
    except RecursionError as exc:
        raise InvalidInput(field, "a UTF-8 JSON object", "JSON nested too deeply") from exc
    if not isinstance(value, dict):
        raise InvalidInput(field, "a JSON object", type(value).__name__)
    return value


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not JSON")


def _finite_float(text: str) -> float:
    value = float(text)
    if value - value != 0.0:  # inf - inf is nan; cheaper than math.isfinite on the hot path
        raise ValueError(f"{text[:32]} overflows a float64")
    return value


def _integer(text: str) -> int | float:
    value = int(text)
    if -_EXACT_INTEGER <= value <= _EXACT_INTEGER:
        return value
    try:
        return float(value)
    except OverflowError as exc:
        raise ValueError(f"an integer of {len(text)} digits overflows a float64") from exc


#: One decoder for every payload (``json.loads`` with hooks builds a new one per call).
_DECODER = json.JSONDecoder(
    parse_constant=_reject_constant, parse_float=_finite_float, parse_int=_integer
)


def check_numbers(value: Any, field: str) -> Any:
    """Return ``value`` unless it is, or holds at any depth of lists, a boolean or a string.

    JSON has a number type and the protocol's numeric fields take only it; numpy
    would read ``true`` as 1.0 and ``"0.5"`` as 0.5 and so let a wrongly typed
    request through. Everything else (shapes, finiteness, ``null``, objects) is
    left to the field's own check, which names what it expected.

    Raises:
        InvalidInput: Naming the entry, e.g. ``q[3]``, and its JSON type.
    """
    kind = type(value)
    if kind is float or kind is int:
        return value
    if kind is list:
        for index, item in enumerate(value):
            if type(item) is not float and type(item) is not int:
                check_numbers(item, f"{field}[{index}]")
        return value
    if kind is bool or kind is str:
        raise InvalidInput(field, "a number or a list of numbers", _JSON_TYPES[kind])
    return value


_JSON_TYPES = {bool: "a boolean", str: "a string"}


def finite_or_none(value: float) -> float | None:
    """Return ``value`` as a float, or None when it is infinite (JSON ``null``)."""
    value = float(value)
    return value if math.isfinite(value) else None


def floats_or_none(values: np.ndarray) -> list[float | None]:
    """Return a vector as a list of floats with ``null`` for each infinite entry."""
    return [finite_or_none(v) for v in values.tolist()]


def none_to_inf(values: list[float | None], sign: float) -> np.ndarray:
    """Return a list with ``null`` entries as an array with ``sign * inf`` there."""
    return np.array([sign * math.inf if v is None else v for v in values], dtype=float)


def pose_to_json(transform: np.ndarray) -> dict[str, Any]:
    """Return a 4x4 pose as ``{"position", "orientation": {w, x, y, z}}`` (``w >= 0``).

    The quaternion is Pinocchio's, through ``pin.SE3ToXYZQUAT`` (a few times faster
    than the numpy route on the hot path); the tests hold it equal to
    :func:`qpik.robots.orientation_rates.matrix_to_quaternion`. Not
    ``pin.Quaternion(R)``: in pinocchio 4.1 that constructor leaks about 80 bytes
    per call, which the 100,000-query soak showed as a worker growing without end.
    """
    px, py, pz, x, y, z, w = pin.SE3ToXYZQUAT(pin.SE3(transform)).tolist()
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    return {"position": [px, py, pz], "orientation": {"w": w, "x": x, "y": y, "z": z}}


def pose_from_json(value: Any, field: str) -> np.ndarray:
    """Return the 4x4 transform of a wire pose.

    Accepts ``{"position", "orientation": {w, x, y, z}}`` (the quaternion is
    normalised when its norm is within :data:`QUATERNION_NORM_TOLERANCE` of 1)
    or ``{"matrix": 4x4}`` (a proper rigid transform, to 1e-6).

    Raises:
        InvalidInput: Any other shape, naming the sub-field at fault.
    """
    expected = 'a pose {"position": [x, y, z], "orientation": {"w", "x", "y", "z"}} or {"matrix"}'
    if not isinstance(value, dict):
        raise InvalidInput(field, expected, type(value).__name__)
    if "matrix" in value:
        if set(value) != {"matrix"}:
            raise InvalidInput(field, '{"matrix"} alone', f"keys {sorted(value)}")
        matrix = check_numbers(value["matrix"], f"{field}.matrix")
        return as_transform(matrix, f"{field}.matrix")
    if set(value) != {"position", "orientation"}:
        raise InvalidInput(field, expected, f"keys {sorted(value)}")
    position = (
        finite_floats(value["position"], 3)
        or as_vector(
            check_numbers(value["position"], f"{field}.position"), 3, f"{field}.position"
        ).tolist()
    )
    orientation = value["orientation"]
    if not isinstance(orientation, dict) or set(orientation) != set(_QUATERNION_KEYS):
        raise InvalidInput(
            f"{field}.orientation",
            'a unit quaternion {"w", "x", "y", "z"}',
            f"keys {sorted(orientation)}" if isinstance(orientation, dict) else None,
        )
    values = [orientation[k] for k in _QUATERNION_KEYS]
    w, x, y, z = (
        finite_floats(values, 4)
        or as_vector(
            [check_numbers(orientation[k], f"{field}.orientation.{k}") for k in _QUATERNION_KEYS],
            4,
            f"{field}.orientation",
        ).tolist()
    )
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise InvalidInput(
            f"{field}.orientation",
            f"a unit quaternion (norm within {QUATERNION_NORM_TOLERANCE:g} of 1)",
            f"norm {norm:.6g}",
        )
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    # Eigen's Quaternion::toRotationMatrix, term for term (the same floats), in one array.
    tx, ty, tz = 2.0 * x, 2.0 * y, 2.0 * z
    twx, twy, twz = tx * w, ty * w, tz * w
    txx, txy, txz = tx * x, ty * x, tz * x
    tyy, tyz, tzz = ty * y, tz * y, tz * z
    px, py, pz = position
    return np.array(
        [
            [1.0 - (tyy + tzz), txy - twz, txz + twy, px],
            [txy + twz, 1.0 - (txx + tzz), tyz - twx, py],
            [txz - twy, tyz + twx, 1.0 - (txx + tyy), pz],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def finite_floats(value: Any, size: int) -> list[float] | None:
    """Return ``value`` as ``size`` finite floats if it is a plain JSON list of them, else None.

    The hot path of request parsing, in plain Python (numpy's checks cost more than the
    work on a handful of numbers); for None, the caller goes on to the full check
    (:func:`check_numbers`, then :func:`as_vector`), which accepts or names what is wrong.
    """
    if type(value) is not list or len(value) != size:
        return None
    for v in value:
        if type(v) is not float and (type(v) is not int):
            return None
        if not math.isfinite(v):
            return None
    return [float(v) for v in value]
