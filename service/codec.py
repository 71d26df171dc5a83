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

The JSON itself is orjson's (on a panda step: a reply encoded 6x faster, a
request decoded 4x faster than by the standard library's ``json``, guards
included), held to the semantics the codec had on ``json`` where the two
differ: orjson writes a NaN as ``null`` (:func:`encode` looks for one when the
nulls that went out outnumber the body's Nones), keeps integers up to 64 bits
exact (:func:`decode` turns those beyond float64's exact ones into floats) and
nests up to 1024 levels
(:func:`decode` stops at :data:`MAX_JSON_DEPTH`); what orjson cannot write
(a ``numpy.float64``, a key that is not a string) goes through ``json``.
tests/test_codec.py holds the two to the same values.

Both ends use it: the worker decodes requests and encodes replies, the client
encodes requests (``encode(body, arrays=True)``: the caller's numpy arrays
written as lists) and decodes replies, error replies included.
"""

from __future__ import annotations

import json
import math
from operator import countOf
from typing import Any

import numpy as np
import orjson
import pinocchio as pin
from qpik.robots.errors import InvalidInput
from qpik.robots.validation import as_transform, as_vector

#: Largest accepted ``| ||quaternion|| - 1 |``; within it the quaternion is normalised.
QUATERNION_NORM_TOLERANCE = 1e-4

#: Deepest nesting of arrays and objects :func:`decode` accepts. orjson reads up to 1024
#: levels, but a value that deep breaks what recurses over it later under Python's
#: recursion limit of 1000 (``repr`` in an error message, the checks of a field), which
#: would answer ``internal`` where the request is at fault; json stopped near 1000 itself.
MAX_JSON_DEPTH = 512

_QUATERNION_KEYS = ("w", "x", "y", "z")
_QUATERNION_KEY_SET = frozenset(_QUATERNION_KEYS)
_POSE_KEYS = frozenset(("position", "orientation"))

#: Integers beyond this magnitude are not exactly representable as float64 and are
#: decoded as floats (so that an integer literal of 400 digits is refused like ``1e400``).
_EXACT_INTEGER = 2**53

#: A payload with an integer literal of 16 digits or more (2**53 has 16) holds, after
#: ``translate(_DIGITS_AND_STARTS)``, ``_LONG_INTEGER``: what may come before a JSON number
#: (``[,:``, whitespace, a minus sign) becomes ``,`` and every digit ``0``; the ``.`` before a
#: float's fraction stays, so its long run of digits does not match. Two passes in C, five
#: times faster than a regular expression; a match in a string or an exponent only costs a
#: walk that finds nothing.
_DIGITS_AND_STARTS = bytes.maketrans(b"0123456789[,: \t\n\r-", b"0000000000,,,,,,,,")
_LONG_INTEGER = b"," + b"0" * 16

_UTF8_BOM = b"\xef\xbb\xbf"


def encode(body: dict[str, Any], *, arrays: bool = False) -> bytes:
    """Return ``body`` as compact UTF-8 JSON: a worker's reply, a client's request.

    Args:
        body: Plain JSON values (a reply is built from them).
        arrays: Also write numpy arrays and scalars, as lists and numbers (a client's
            request holds the caller's arrays).

    Raises:
        ValueError: ``body`` holds a NaN or an infinity (never valid JSON), naming where.
        TypeError: ``body`` holds a value that is not JSON (e.g. a numpy array, unless
            ``arrays``).
    """
    try:
        if arrays:
            text = orjson.dumps(body, default=_numpy_value, option=_ARRAY_OPTIONS)
        else:
            text = orjson.dumps(body)
    except orjson.JSONEncodeError:
        # What orjson refuses and json wrote (a numpy.float64, an integer past 64 bits, a
        # key that is not a string, a lone surrogate) goes through json, as it always did.
        return (_JSON_ARRAY_ENCODER if arrays else _JSON_ENCODER).encode(body).encode()
    # orjson writes a NaN or an infinity as null: only a body with a null can hold one.
    nulls = text.count(b"null")
    if nulls:
        if arrays:  # the arrays' entries are not walked by _finite: json refuses a NaN there
            return _JSON_ARRAY_ENCODER.encode(body).encode()
        if not _holds_nones(body, nulls) and not _finite(body):
            where, value = _non_finite(body)
            raise ValueError(f"reply{where} is {value!r}, which is not JSON")
    return text


def _numpy_value(value: Any) -> Any:
    """The JSON value of a numpy array (a list) or scalar (a number), for :func:`encode`."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON")


#: orjson's options with ``arrays``: a dataclass or a datetime, which json refused, goes to
#: :func:`_numpy_value` (which refuses it too) rather than being written.
_ARRAY_OPTIONS = orjson.OPT_PASSTHROUGH_DATACLASS | orjson.OPT_PASSTHROUGH_DATETIME


#: The encoder of the replies orjson cannot write (built once: ``json.dumps`` with
#: options builds one per call). A body is built afresh from plain values, so it holds
#: no cycle: the check for one is left out.
_JSON_ENCODER = json.JSONEncoder(allow_nan=False, separators=(",", ":"), check_circular=False)

#: The same with ``arrays``. A request is the caller's values, which may hold a cycle: checked.
_JSON_ARRAY_ENCODER = json.JSONEncoder(allow_nan=False, separators=(",", ":"), default=_numpy_value)


def _finite(value: Any) -> bool:
    """Return whether no float in ``value``, at any depth, is a NaN or an infinity.

    The guard of :func:`encode`, so made for speed: a list of floats is checked by its
    sum in C (a NaN or an infinity makes the sum one; a sum that overflows is looked at
    entry by entry).
    """
    for item in value.values() if type(value) is dict else value:
        kind = type(item)
        if kind is float:
            if item - item != 0.0:  # inf - inf is nan; cheaper than math.isfinite
                return False
        elif kind is list or kind is tuple:
            if item and type(item[0]) is float:
                try:
                    total = sum(item, 0.0)
                except TypeError:  # not numbers only, e.g. floats and nulls
                    total = math.nan
                if total - total == 0.0:
                    continue
            if not _finite(item):
                return False
        elif kind is dict and not _finite(item):
            return False
    return True


def _holds_nones(body: dict[str, Any], count: int) -> bool:
    """Return whether ``body`` holds ``count`` Nones, searching its objects before its lists.

    Each None and each NaN or infinity of a body is one ``null`` of its orjson text (a
    string may hold more), so when the text's ``count`` nulls are all Nones, the body holds
    no NaN and no infinity. A reply's Nones are fields of its objects (a step's two
    ``collision`` fields, ``comparison`` without one), so the search goes down the objects
    first and ends there, before the lists that hold most of the floats, where
    :func:`_finite` walks them all (encoding a step reply: 7.5 against 13.8 us, 3.5 against
    7.5 without its comparison). Nones are counted by ``==``, as no JSON value but None
    equals None; the body has no cycle, or orjson would not have written it.
    """
    found = 0
    objects: list[Any] = [body]
    lists: list[Any] = []
    while objects or lists:
        node = objects.pop() if objects else lists.pop()
        items = node.values() if type(node) is dict else node
        found += countOf(items, None)
        if found >= count:
            return True
        if type(node) is not dict and type(node[0]) is float:
            try:  # numbers only (the common vector): nothing nested
                sum(node, 0.0)
                continue
            except TypeError:
                pass
        for item in items:
            kind = type(item)
            if kind is dict:
                objects.append(item)
            elif (kind is list or kind is tuple) and item:
                lists.append(item)
    return False


def _non_finite(value: Any) -> tuple[str, float]:
    """Return the path (``['a'][3]``) and value of the first NaN or infinity in ``value``."""
    for key, item in value.items() if type(value) is dict else enumerate(value):
        kind = type(item)
        if kind is float and item - item != 0.0:
            return f"[{key!r}]", item
        if (kind is dict or kind is list or kind is tuple) and not _finite(item):
            where, found = _non_finite(item)
            return f"[{key!r}]{where}", found
    raise ValueError("no NaN and no infinity in the value")


def decode(
    payload: bytes | None, field: str = "request", max_bytes: int | None = None
) -> dict[str, Any]:
    """Return the JSON object in ``payload`` (an empty payload is ``{}``).

    Integers within +-2**53 are ints, larger ones floats (as if written ``1.0e20``).

    Args:
        payload: UTF-8 JSON text (a leading byte order mark is ignored).
        field: Name used in error messages.
        max_bytes: Largest accepted payload [bytes] (None: no cap); checked before parsing.

    Raises:
        InvalidInput: Over ``max_bytes``, not UTF-8 JSON, not an object, nested
            deeper than :data:`MAX_JSON_DEPTH`, a NaN / Infinity literal, or a
            number that overflows a float64.
    """
    if not payload:
        return {}
    if max_bytes is not None and len(payload) > max_bytes:
        raise InvalidInput(
            field, f"a payload of at most {max_bytes} bytes", f"{len(payload)} bytes"
        )
    if payload.startswith(_UTF8_BOM):  # which json.loads ignored, and RFC 8259 allows to
        payload = payload[len(_UTF8_BOM) :]
    try:
        value = orjson.loads(payload)
    except orjson.JSONDecodeError as exc:
        raise InvalidInput(field, "a UTF-8 JSON object", _reason(exc, payload)) from exc
    if type(value) is not dict:
        raise InvalidInput(field, "a JSON object", type(value).__name__)
    # Each level takes two bytes and an opening bracket: most payloads skip the walk.
    if (
        len(payload) > 2 * MAX_JSON_DEPTH
        and payload.count(b"[") + payload.count(b"{") > MAX_JSON_DEPTH
        and _deeper_than(value, MAX_JSON_DEPTH)
    ):
        raise InvalidInput(field, "a UTF-8 JSON object", _TOO_DEEP)
    if _LONG_INTEGER in payload.translate(_DIGITS_AND_STARTS):
        _big_integers_to_floats(value)
    return value


_TOO_DEEP = f"JSON nested too deeply (over {MAX_JSON_DEPTH} levels)"


def _deeper_than(value: dict[str, Any], limit: int) -> bool:
    """Return whether arrays and objects nest more than ``limit`` levels in ``value``.

    Without recursion: orjson accepts up to 1024 levels.
    """
    stack: list[tuple[Any, int]] = [(value, 1)]
    while stack:
        node, depth = stack.pop()
        if depth > limit:
            return True
        for item in node.values() if type(node) is dict else node:
            if type(item) is dict or type(item) is list:
                stack.append((item, depth + 1))
    return False


def _reason(exc: orjson.JSONDecodeError, payload: bytes) -> str:
    """Return what is wrong with ``payload`` in words, from orjson's error."""
    message = exc.msg
    if message.startswith("depth limit exceeded"):
        return _TOO_DEEP
    where = f"at char {exc.pos}"
    if message.startswith("number is infinity"):
        return f"invalid JSON (a number that overflows a float64, {where})"
    if message.startswith("str is not valid UTF-8"):
        return "invalid JSON (not valid UTF-8)"
    if payload[exc.pos : exc.pos + 3] in (b"NaN", b"Inf"):
        return f"invalid JSON (NaN and Infinity are not JSON numbers, {where})"
    return f"invalid JSON ({exc})"


def _big_integers_to_floats(value: dict[str, Any] | list[Any]) -> None:
    """Replace, in place, each integer beyond +-2**53 in ``value`` by its float.

    Without recursion: the nesting may be as deep as :data:`MAX_JSON_DEPTH`.
    """
    stack = [value]
    while stack:
        node = stack.pop()
        items = node.items() if type(node) is dict else enumerate(node)
        for key, item in items:
            kind = type(item)
            if kind is int:
                if not -_EXACT_INTEGER <= item <= _EXACT_INTEGER:
                    node[key] = float(item)  # type: ignore[index]
            elif kind is dict or kind is list:
                stack.append(item)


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
    # A dict's keys view compares with a set without building one from the dict.
    if value.keys() != _POSE_KEYS:
        raise InvalidInput(field, expected, f"keys {sorted(value)}")
    position = (
        finite_floats(value["position"], 3)
        or as_vector(
            check_numbers(value["position"], f"{field}.position"), 3, f"{field}.position"
        ).tolist()
    )
    orientation = value["orientation"]
    if not isinstance(orientation, dict) or orientation.keys() != _QUATERNION_KEY_SET:
        raise InvalidInput(
            f"{field}.orientation",
            'a unit quaternion {"w", "x", "y", "z"}',
            f"keys {sorted(orientation)}" if isinstance(orientation, dict) else None,
        )
    values = [orientation["w"], orientation["x"], orientation["y"], orientation["z"]]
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
    # Eigen's Quaternion::toRotationMatrix, term for term (the same floats), in one array
    # made flat and reshaped (0.5 us less than from nested lists, the same array).
    tx, ty, tz = 2.0 * x, 2.0 * y, 2.0 * z
    twx, twy, twz = tx * w, ty * w, tz * w
    txx, txy, txz = tx * x, ty * x, tz * x
    tyy, tyz, tzz = ty * y, tz * y, tz * z
    px, py, pz = position
    # fmt: off
    transform = np.array([
        1.0 - (tyy + tzz), txy - twz, txz + twy, px,
        txy + twz, 1.0 - (txx + tzz), tyz - twx, py,
        txz - twy, tyz + twx, 1.0 - (txx + tyy), pz,
        0.0, 0.0, 0.0, 1.0,
    ])
    # fmt: on
    transform.shape = (4, 4)
    return transform


def finite_floats(value: Any, size: int) -> list[float] | None:
    """Return ``value`` as ``size`` finite floats if it is a plain JSON list of them, else None.

    The hot path of request parsing, in plain Python (numpy's checks cost more than the
    work on a handful of numbers); for None, the caller goes on to the full check
    (:func:`check_numbers`, then :func:`as_vector`), which accepts or names what is wrong.
    """
    if type(value) is not list or len(value) != size:
        return None
    # Floats only (the common list), checked in C: 0.4 us less on a configuration.
    if countOf(map(type, value), float) == size:
        total = sum(value, 0.0)  # a NaN or an infinity makes it one; so may an overflow
        if total - total == 0.0:
            return value.copy()
    for v in value:
        if type(v) is not float and (type(v) is not int):
            return None
        if not math.isfinite(v):
            return None
    return [float(v) for v in value]
