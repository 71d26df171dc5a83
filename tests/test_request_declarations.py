"""The request declarations: one statement of each field, which the parser and the schema share.

For every declared number with a bound, a value just past it is refused by the
parser (naming the field) and by the generated schema alike, and the bound's
own side is accepted by both; every declared field is a schema property; the
``ik`` reply's schema has the library's ``IKSolution`` fields, and ``ik``'s
defaults are the library's.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from jsonschema import Draft202012Validator
from qpik.robots import load
from qpik.service.codec import pose_to_json
from qpik.service.dispatcher import Dispatcher
from qpik.service.protocol import SERVO_ENDPOINT
from qpik.service.replies import IkReply, ik_to_json
from qpik.service.requests import REQUEST_FIELDS
from qpik.service.requests.ik import DEFAULT_TIMEOUT_MS, DEFAULT_TOLERANCE
from qpik.service.schemas import COMMON, SCHEMAS
from qpik.service.servo import ServoSessions
from qpik.solvers import IKSolution, solve_ik
from referencing import Registry, Resource
from service_helpers import session_config

REGISTRY = Registry().with_resource("urn:qpik:common", Resource.from_contents(COMMON))
PANDA = load("panda")
Q = PANDA.middle().tolist()
POSE = pose_to_json(PANDA.fk(PANDA.middle()))

#: A valid request of each declared endpoint, the seeds of the changes below.
VALID: dict[str, dict[str, Any]] = {
    "robots": {},
    "info": {},
    "fk": {"q": Q},
    "jacobian": {"q": Q},
    "statics": {"q": Q, "wrench": {"force": [0.0, 0.0, 1.0], "torque": [0.0, 0.0, 0.0]}},
    "distances": {"q": Q, "obstacles": [{"type": "sphere", "center": [0.5, 0, 0.5], "radius": 1}]},
    "step": {"q": Q, "dt": 0.01, "tasks": [{"type": "posture", "target": Q}], "compare": False},
    "ik": {"target": POSE, "timeout_ms": 50.0},
    "servo": {"q": Q},
}


@pytest.fixture(scope="module")
def dispatcher() -> Iterator[Dispatcher]:
    # servo opens sessions on a zenoh session of its own (on loopback, listening nowhere).
    with zenoh.open(session_config([])) as session:
        sessions = ServoSessions(session, "qpik")
        yield Dispatcher([load("panda")], extra={SERVO_ENDPOINT: sessions.handle})
        sessions.close()


def answer(dispatcher: Dispatcher, endpoint: str, body: dict[str, Any]) -> tuple[bool, dict]:
    robot = None if endpoint == "robots" else "panda"
    reply = dispatcher.handle(robot, endpoint, json.dumps(body).encode())
    return reply.ok, json.loads(reply.payload)


def schema_accepts(endpoint: str, body: dict[str, Any]) -> bool:
    validator = Draft202012Validator(SCHEMAS[f"{endpoint}.request"], registry=REGISTRY)
    return validator.is_valid(body)


def bounded_numbers() -> list[tuple[str, tuple[str, ...], str, float, bool]]:
    """(endpoint, path, bound keyword, bound, exclusive) of each declared number with a bound."""
    found = []

    def walk(endpoint: str, fields: Any, path: tuple[str, ...]) -> None:
        for field in fields:
            schema = field.kind.schema
            if len(field.kind.fields) == 1:  # an object (not one of several)
                walk(endpoint, field.kind.fields[0], (*path, field.name))
            elif schema.get("type") == "number":
                for keyword in ("minimum", "exclusiveMinimum", "maximum"):
                    if keyword in schema:
                        exclusive = keyword.startswith("exclusive")
                        found.append(
                            (endpoint, (*path, field.name), keyword, schema[keyword], exclusive)
                        )

    for endpoint, fields in REQUEST_FIELDS.items():
        walk(endpoint, fields, ())
    return found


def with_value(body: dict[str, Any], path: tuple[str, ...], value: Any) -> dict[str, Any]:
    copy = json.loads(json.dumps(body))
    node = copy
    for name in path[:-1]:
        node = node.setdefault(name, {})
    node[path[-1]] = value
    return copy


CASES = bounded_numbers()


def test_the_declarations_have_bounded_numbers():
    paths = {(endpoint, ".".join(path)) for endpoint, path, *_ in CASES}
    assert {("ik", "tolerance.position"), ("ik", "tolerance.orientation")} <= paths


@pytest.mark.parametrize(("endpoint", "path", "keyword", "bound", "exclusive"), CASES)
def test_parser_and_schema_draw_a_bound_at_the_same_place(
    dispatcher, endpoint, path, keyword, bound, exclusive
):
    step = max(abs(bound), 1.0) * 1e-9
    outside = bound - step if "inimum" in keyword else bound + step
    inside = bound + step if "inimum" in keyword else bound - step
    at_bound = [bound] if not exclusive else []
    for value in [inside, *at_bound]:
        body = with_value(VALID[endpoint], path, value)
        assert schema_accepts(endpoint, body), body
        ok, reply = answer(dispatcher, endpoint, body)
        assert ok, reply
    body = with_value(VALID[endpoint], path, outside)
    assert not schema_accepts(endpoint, body)
    ok, reply = answer(dispatcher, endpoint, body)
    assert not ok
    assert reply["error"]["field"] == ".".join(path)
    assert reply["error"]["code"] == "invalid_request"


@pytest.mark.parametrize("endpoint", sorted(VALID))
def test_every_declared_field_is_a_schema_property_and_no_other(dispatcher, endpoint):
    schema = SCHEMAS[f"{endpoint}.request"]
    declared = [f.name for f in REQUEST_FIELDS[endpoint]]
    assert list(schema["properties"]) == [*declared, "timeout_ms", "id"]
    assert schema["required"] == [f.name for f in REQUEST_FIELDS[endpoint] if f.required]
    assert schema_accepts(endpoint, VALID[endpoint])
    ok, reply = answer(dispatcher, endpoint, VALID[endpoint])
    assert ok, reply
    unknown = {**VALID[endpoint], "colour": "red"}
    assert not schema_accepts(endpoint, unknown)
    ok, reply = answer(dispatcher, endpoint, unknown)
    assert not ok and reply["error"]["field"] == "colour"


def test_the_ik_result_is_the_librarys_solution():
    names = [f.name for f in dataclasses.fields(IKSolution)]
    result = COMMON["$defs"]["ik_result"]
    assert list(result["properties"]) == names
    assert result["required"] == names
    solution = solve_ik(PANDA, PANDA.fk(PANDA.middle()), timeout_ms=50.0)
    assert sorted(ik_to_json(solution)) == sorted(names)
    # The client reads back the same fields.
    assert sorted(f.name for f in dataclasses.fields(IkReply)) == sorted(names)


def test_ik_defaults_are_the_librarys():
    parameters = inspect.signature(solve_ik).parameters
    assert DEFAULT_TOLERANCE == parameters["tolerance"].default
    assert DEFAULT_TIMEOUT_MS == parameters["timeout_ms"].default
    tolerance = SCHEMAS["ik.request"]["properties"]["tolerance"]["properties"]
    assert tolerance["position"]["default"] == tolerance["orientation"]["default"] == 1e-5
    assert np.isfinite(DEFAULT_TIMEOUT_MS)


# -- step: the bounds the schema states are the solver classes' own ----------------------------

TIP = PANDA.tip_frame
#: The fewest fields of each task type.
TASKS: dict[str, dict[str, Any]] = {
    "frame": {"type": "frame", "target": POSE},
    "posture": {"type": "posture", "target": Q},
    "relative_frame": {
        "type": "relative_frame",
        "frame": TIP,
        "root": "panda_link0",
        "target": POSE,
    },
    "joint_limit": {"type": "joint_limit"},
    "manipulability": {"type": "manipulability", "target": 0.05},
}


def step_bounds() -> list[tuple[str, dict[str, Any], str, str, float, bool]]:
    """(place, object, name, keyword, bound, integer) of each bounded number of tasks, damping."""
    from qpik.service.requests.step import DAMPING_TYPES, TASK_FIELDS

    objects = [("tasks[0]", kind, TASKS[kind], fields) for kind, fields in TASK_FIELDS.items()]
    objects += [
        ("damping", kind, {"type": kind}, fields) for kind, (_, fields) in DAMPING_TYPES.items()
    ]
    found = []
    for place, _, base, fields in objects:
        for field in fields:
            schema = field.kind.schema
            if schema.get("type") not in ("number", "integer"):
                continue
            for keyword in ("minimum", "exclusiveMinimum", "maximum"):
                if keyword in schema:
                    found.append(
                        (
                            place,
                            base,
                            field.name,
                            keyword,
                            schema[keyword],
                            schema["type"] == "integer",
                        )
                    )
    return found


STEP_CASES = step_bounds()


def test_step_declares_the_solvers_bounds():
    names = {(place, name) for place, _, name, *_ in STEP_CASES}
    assert {("tasks[0]", "gain"), ("tasks[0]", "margin"), ("damping", "epsilon")} <= names


@pytest.mark.parametrize(("place", "base", "name", "keyword", "bound", "integer"), STEP_CASES)
def test_the_schema_and_the_solver_draw_a_step_bound_at_the_same_place(
    dispatcher, place, base, name, keyword, bound, integer
):
    delta = 1 if integer else max(abs(bound), 1.0) * 1e-9
    low = "inimum" in keyword
    outside, inside = (bound - delta, bound + delta) if low else (bound + delta, bound - delta)

    def request(value: float) -> dict[str, Any]:
        entry = {**base, name: value}
        if name == "value" or (base.get("type") == "constant"):
            entry = {"type": "constant", "value": value}
        if place == "damping":
            return {**VALID["step"], "damping": entry}
        return {**VALID["step"], "tasks": [entry]}

    for value, accepted in ((inside, True), (outside, False)):
        body = request(value)
        assert schema_accepts("step", body) is accepted, body
        ok, reply = answer(dispatcher, "step", body)
        if accepted:
            assert ok or reply["error"]["field"] != f"{place}.{name}", reply
        else:
            assert not ok and reply["error"]["field"] == f"{place}.{name}", reply


# -- the prose tables of docs/protocol.md name the declared fields -----------------------------

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"


def documented_request_fields(endpoint: str) -> set[str]:
    """The backticked names in the first column of the first table under ``### `endpoint```."""
    section = DOC.read_text().split(f"### `{endpoint}`", 1)[1].split("\n### ", 1)[0]
    table = section.split("| field | meaning | default |", 1)[1].split("\n\n", 1)[0]
    names: set[str] = set()
    for row in table.strip().splitlines()[1:]:
        names.update(re.findall(r"`(\w+)`", row.split("|")[1]))
    return names


@pytest.mark.parametrize("endpoint", ["step", "ik"])
def test_the_documents_field_table_names_the_declared_fields(endpoint):
    declared = {f.name for f in REQUEST_FIELDS[endpoint]}
    assert documented_request_fields(endpoint) - {"timeout_ms"} == declared


def test_an_absent_field_reads_as_its_default_checked_now():
    # read() copies the absent options' values checked once at import: the same values.
    from qpik.service.requests.step import DAMPING_TYPES, LIMITS_FIELDS, STEP_FIELDS, TASK_FIELDS
    from qpik.solvers.diff_ik import DEFAULT_DAMPING

    every = [*REQUEST_FIELDS.values(), STEP_FIELDS, LIMITS_FIELDS, *TASK_FIELDS.values()]
    every += [fields for _, fields in DAMPING_TYPES.values()]
    checked = 0
    for fields in every:
        for field in fields:
            if field.required or field.kind.robot_default:
                continue
            now = field.kind.check(PANDA, field.default, field.name)
            assert type(now) is type(field.absent)
            assert repr(now) == repr(field.absent), field.name
            checked += 1
    assert checked > 10
    values = REQUEST_FIELDS["step"].read(PANDA, {"q": Q, "dt": 0.01, "tasks": []}, skip=("tasks",))
    assert values["priorities"] == "weighted" and values["compare"] is True
    assert values["damping"].value == DEFAULT_DAMPING and values["limits"] is None
