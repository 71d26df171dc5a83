"""The service's JSON (orjson) held to the semantics it had on the standard library's.

The reference is ``json.loads`` with the hooks the codec used before (integers beyond
+-2**53 as floats, no NaN / Infinity literal, no number that overflows a float64): every
number literal, every JSON value and every refusal is checked against it.
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from qpik.robots.errors import InvalidInput
from qpik.service.codec import MAX_JSON_DEPTH, decode, encode

EXACT = 2**53


def _integer(text: str) -> int | float:
    value = int(text)
    return value if -EXACT <= value <= EXACT else float(value)  # OverflowError past float64


def _finite(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{text} overflows")
    return value


def _constant(name: str) -> float:
    raise ValueError(f"{name} is not JSON")


def reference(payload: bytes) -> Any:
    """What the codec decoded on the standard library's json."""
    return json.loads(payload, parse_int=_integer, parse_float=_finite, parse_constant=_constant)


def typed(value: Any) -> Any:
    """``value`` with each scalar's type beside it (``1 == 1.0`` and ``0.0 == -0.0`` otherwise)."""
    if isinstance(value, dict):
        return [(key, typed(item)) for key, item in value.items()]  # key order too
    if isinstance(value, list):
        return [typed(item) for item in value]
    if isinstance(value, float):
        return (float, math.copysign(1.0, value), value)
    return (type(value), value)


def same_decoding(payload: bytes) -> None:
    """Assert the codec decodes ``payload`` as the reference does, or refuses it as it did."""
    try:
        expected = reference(payload)
    except (ValueError, OverflowError, RecursionError):
        with pytest.raises(InvalidInput, match="request: expected a UTF-8 JSON object, got"):
            decode(payload)
        return
    assert typed(decode(payload)) == typed(expected)


# -- decode: numbers -------------------------------------------------------------------------

LITERALS = [
    "0",
    "-0",
    "1",
    "-1",
    str(EXACT),
    str(-EXACT),
    str(EXACT + 1),
    str(-EXACT - 1),
    "9999999999999999",
    str(2**63 - 1),
    str(2**63),
    str(-(2**63)),
    str(-(2**63) - 1),
    str(2**64 - 1),
    str(2**64),
    "1" + "0" * 20,
    "1" + "0" * 308,
    "1" + "0" * 400,
    "-" + "1" * 400,
    "0.1",
    "-0.0",
    "1.5",
    "1E5",
    "1e+5",
    "1e-5",
    "9007199254740993.0",
    "123456789012345678901234567890.5",
    "1.7976931348623157e308",
    "1.7976931348623159e308",
    "1e308",
    "1e309",
    "1e400",
    "-1e400",
    "4.9e-324",
    "2.4703282292062328e-324",
    "1e-400",
    "2.2250738585072014e-308",
    "0." + "3" * 40,
    "1e-0000000000000000005",
]


@pytest.mark.parametrize("literal", LITERALS)
def test_number_literals_decode_as_before(literal):
    for text in (
        f'{{"x": {literal}}}',
        f'{{"x": [0.5, {literal}, "a"]}}',
        f'{{"y":{{"x":{literal}}}}}',
    ):
        same_decoding(text.encode())


@pytest.mark.parametrize("space", [" ", "\n", "\t", "\r", ""])
def test_integers_past_float64_exactness_become_floats_after_any_separator(space):
    body = decode(f'{{"a":{space}{EXACT + 1},"b":[1,{space}-{2**60}],"c":"{2**60}"}}'.encode())
    assert typed(body) == typed({"a": float(EXACT + 1), "b": [1, -float(2**60)], "c": str(2**60)})


def test_big_integers_are_found_at_any_depth_within_the_limit():
    depth = MAX_JSON_DEPTH - 1
    body = decode(b'{"a":' + b"[" * depth + str(2**60).encode() + b"]" * depth + b"}")
    value = body["a"]
    for _ in range(depth):
        value = value[0]
    assert type(value) is float and value == 2.0**60


@settings(max_examples=300, deadline=None)
@given(
    st.from_regex(r"-?(0|[1-9][0-9]{0,24})(\.[0-9]{1,24})?([eE][+-]?[0-9]{1,3})?", fullmatch=True)
)
def test_any_number_literal_decodes_as_before(literal):
    same_decoding(f'{{"x": [{literal}]}}'.encode())


JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.integers(min_value=EXACT - 3, max_value=2**64 + 3)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=5), inner, max_size=5)
    ),
    max_leaves=30,
)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.text(max_size=5), JSON, max_size=6), st.booleans())
def test_any_json_object_decodes_as_before_and_encodes_to_the_same_values(value, ascii_only):
    payload = json.dumps(value, ensure_ascii=ascii_only).encode()
    same_decoding(payload)
    # Compact, and the same values in the same order (the standard library reads it back).
    assert typed(json.loads(encode(value))) == typed(value)


# -- decode: refusals ------------------------------------------------------------------------

REFUSED = [
    (b"{", "got invalid JSON (unexpected end of data"),
    (b"{}x", "got invalid JSON (unexpected content after document"),
    (b"[1]", "expected a JSON object, got list"),
    (b'"q"', "expected a JSON object, got str"),
    (b"1", "expected a JSON object, got int"),
    (b"null", "expected a JSON object, got NoneType"),
    (b'{"q": NaN}', "got invalid JSON (NaN and Infinity are not JSON numbers, at char 6)"),
    (b'{"q": [Infinity]}', "got invalid JSON (NaN and Infinity are not JSON numbers, at char 7"),
    (b'{"q": [-Infinity]}', "got invalid JSON (NaN and Infinity are not JSON numbers, at char 8"),
    (b'{"q": [1e400]}', "got invalid JSON (a number that overflows a float64, at char 7)"),
    (b'{"q": -1e400}', "got invalid JSON (a number that overflows a float64, at char 6)"),
    (b'{"q": ' + b"9" * 400 + b"}", "got invalid JSON (a number that overflows a float64"),
    (b"\xff", "got invalid JSON (not valid UTF-8)"),
    (b'{"a": "\xc3"}', "got invalid JSON (not valid UTF-8)"),
    # UTF-16 (which json.loads also read) is not the protocol's UTF-8
    ('{"a": 1}'.encode("utf-16"), "got invalid JSON (not valid UTF-8)"),
    (b'{"a": "\\ud800"}', "got invalid JSON (no low surrogate in string"),
    (
        b"[" * 100_000 + b"]" * 100_000,
        f"got JSON nested too deeply (over {MAX_JSON_DEPTH} levels)",
    ),
    (b'{"a":' + b"[" * MAX_JSON_DEPTH + b"]" * MAX_JSON_DEPTH + b"}", "got JSON nested too deeply"),
    (
        b'{"a":' + b'{"b":' * MAX_JSON_DEPTH + b"0" + b"}" * MAX_JSON_DEPTH + b"}",
        "nested too deeply",
    ),
]


@pytest.mark.parametrize("payload, message", REFUSED, ids=[str(i) for i in range(len(REFUSED))])
def test_bad_payloads_are_refused_naming_the_field(payload, message):
    with pytest.raises(InvalidInput) as caught:
        decode(payload, field="reply of fk")
    assert caught.value.field == "reply of fk"
    assert str(caught.value).startswith("reply of fk: expected "), caught.value
    assert message in str(caught.value), caught.value


def test_empty_payload_is_an_empty_object_and_the_cap_comes_before_parsing():
    assert decode(b"") == {} and decode(None) == {}
    with pytest.raises(
        InvalidInput, match=r"^request: expected a payload of at most 8 bytes, got 9"
    ):
        decode(b"[" * 9, max_bytes=8)
    assert decode(b'{"q": 1}', max_bytes=8) == {"q": 1}


def test_nesting_up_to_the_limit_is_read_and_many_shallow_brackets_are_fine():
    depth = MAX_JSON_DEPTH - 1  # within the top-level object
    deep = decode(b'{"a":' + b"[" * depth + b"]" * depth + b"}")
    assert isinstance(deep["a"], list)
    wide = {"a": [[0.5]] * (2 * MAX_JSON_DEPTH), "b": [{"c": [1]}] * MAX_JSON_DEPTH}
    assert decode(json.dumps(wide).encode()) == wide


def test_a_utf8_byte_order_mark_is_ignored_as_json_did():
    assert decode(b'\xef\xbb\xbf{"a": [1, 2.5]}') == {"a": [1, 2.5]}


# -- encode ----------------------------------------------------------------------------------


def test_encode_is_compact_utf8_in_insertion_order():
    body = {"z": 1, "a": [1.0, -0.0, 1e-7, 1e22, None, True, "é"], "m": {"y": (1, 2), "b": {}}}
    text = encode(body)
    assert text == '{"z":1,"a":[1.0,-0.0,1e-7,1e+22,null,true,"é"],"m":{"y":[1,2],"b":{}}}'.encode()
    assert typed(json.loads(text)) == typed({**body, "m": {"y": [1, 2], "b": {}}})


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize(
    "where, build",
    [
        ("['x']", lambda v: {"x": v}),
        ("['x']", lambda v: {"n": None, "x": v}),
        ("['a'][2]", lambda v: {"a": [0.5, 1.5, v, 2.5]}),
        ("['a'][1]", lambda v: {"a": [0.5, v, None]}),
        ("['a'][1]", lambda v: {"a": (0.5, v)}),
        ("['a'][2]", lambda v: {"a": [1e308, 1e308, v]}),  # the sum overflows before the entry
        ("['r'][0]['s']['t'][1][0]", lambda v: {"r": [{"s": {"u": "v", "t": [[1.0], [v]]}}]}),
    ],
)
def test_encode_refuses_nan_and_infinity_anywhere_naming_where(bad, where, build):
    with pytest.raises(ValueError, match=f"^reply{re.escape(where)} is -?(nan|inf),"):
        encode(build(bad))


#: JSON values with NaN, infinities, Nones in every kind of place, and strings holding "null".
WITH_NON_FINITE = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**63)
    | st.floats()
    | st.sampled_from(["null", "a null", "nan"])
    | st.text(max_size=4),
    lambda inner: (
        st.lists(inner, max_size=5)
        | st.lists(st.floats() | st.none(), max_size=5)  # vectors, with a None or a NaN
        | st.tuples(inner, inner)
        | st.dictionaries(st.text(max_size=3), inner, max_size=5)
    ),
    max_leaves=30,
)


def _nones(value: Any) -> int:
    """How many Nones ``value`` holds at any depth: the plain count."""
    if value is None:
        return 1
    if isinstance(value, dict):
        return sum(_nones(item) for item in value.values())
    if isinstance(value, (list, tuple)):
        return sum(_nones(item) for item in value)
    return 0


@settings(max_examples=400, deadline=None)
@given(st.dictionaries(st.text(max_size=3), WITH_NON_FINITE, max_size=6), st.integers(0, 4))
def test_encode_refuses_exactly_the_bodies_json_refuses_and_counts_nones_as_a_walk(value, extra):
    # The search for the Nones that stands in for the walk (codec._holds_nones), against
    # the plain count, for every count around the body's own.
    from qpik.service.codec import _holds_nones

    nones = _nones(value)
    for count in range(max(0, nones - extra), nones + extra + 1):
        assert _holds_nones(value, count) == (nones >= count), (value, count)
    try:
        json.dumps(value, allow_nan=False)
    except ValueError:
        with pytest.raises(ValueError, match=r"^reply\[.*\] is -?(nan|inf), which is not JSON"):
            encode(value)
    else:
        assert typed(json.loads(encode(value))) == typed(
            json.loads(json.dumps(value))  # tuples as lists
        )


def test_encode_writes_finite_floats_whose_sum_overflows():
    body = {"a": [1e308, 1e308, -1e308], "b": None}
    assert encode(body) == b'{"a":[1e+308,1e+308,-1e+308],"b":null}'


def test_encode_writes_what_orjson_cannot_as_json_did():
    nested: list[Any] = []
    for _ in range(300):  # orjson stops at 254 levels
        nested = [nested]
    for body in [
        {"c": np.float64(0.25), "d": [2**70, -(2**64)]},
        {"i": {1: "one", 2.5: None, False: 0}},
        {"s": "a lone \ud800 surrogate"},
        {"deep": nested},
    ]:
        assert encode(body) == json.dumps(body, separators=(",", ":")).encode()
    with pytest.raises(ValueError, match="not JSON compliant"):
        encode({"c": np.float64("nan")})
    with pytest.raises(TypeError, match="float32"):
        encode({"c": np.float32(0.25)})  # json refused it too
    with pytest.raises(TypeError, match="ndarray"):
        encode({"c": np.zeros(3)})


def test_a_request_with_arrays_is_written_as_its_lists_and_refused_with_a_nan_anywhere():
    # The client's requests go through the same encode, with the caller's numpy values.
    body = {"q": np.array([0.5, -1.0]), "dt": np.float64(0.01), "n": np.int64(3), "v": None}
    plain = {"q": [0.5, -1.0], "dt": 0.01, "n": 3, "v": None}
    assert (
        encode(body, arrays=True)
        == encode(plain)
        == json.dumps(plain, separators=(",", ":")).encode()
    )
    for bad in (
        {"q": np.array([0.5, np.nan])},
        {"q": [np.float64("inf")]},
        {"m": np.full((2, 2), -np.inf), "x": None},
    ):
        with pytest.raises(ValueError, match="not JSON compliant"):
            encode(bad, arrays=True)
    with pytest.raises(TypeError, match="not JSON"):
        encode({"when": object()}, arrays=True)
