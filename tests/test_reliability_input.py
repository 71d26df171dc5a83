"""Bad input against a live worker: one structured error each, in time, and the worker goes on.

Two parts, over a real ``qpik serve`` on loopback and raw zenoh queries (so
that the number of replies is what any client would see):

* a table of hand-written bad requests, one for each kind a client can send
  (malformed JSON, wrong types, missing fields, wrong lengths, NaN and
  infinity, quaternions far from unit norm, non-rotations, ``dt <= 0``,
  negative costs, unknown names, duplicated tasks, empty task lists, caps on
  batches, tasks and bytes, deadlines), each answered by exactly one error
  reply that matches the protocol's schema, names the field, says what was
  expected, and comes within the request's deadline;
* a property-based test (hypothesis, bounded in examples) that mutates valid
  requests at random (values replaced by arbitrary JSON, fields dropped or
  added, numbers blown up, bytes cut or corrupted) and asserts exactly one
  reply per request, either a result matching the endpoint's reply schema or
  an error with a known code other than ``internal``, and that a valid query
  afterwards still gets the library's answer.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from jsonschema import Draft202012Validator
from qpik.robots import load
from qpik.service.codec import pose_from_json, pose_to_json
from qpik.service.protocol import ERROR_CLASSES, MAX_PAYLOAD_BYTES
from qpik.service.schemas import COMMON, SCHEMAS
from referencing import Registry, Resource
from service_helpers import (
    only_reply,
    session_fixture,
    worker_fixture,
)

REGISTRY = Registry().with_resource("urn:qpik:common", Resource.from_contents(COMMON))
VALIDATORS = {
    name: Draft202012Validator(schema, registry=REGISTRY) for name, schema in SCHEMAS.items()
}

PANDA = load("panda")
Q = PANDA.middle()
TARGET = PANDA.fk(Q)
TARGET[:3, 3] += [0.02, -0.01, 0.01]
POSE = pose_to_json(TARGET)
MATRIX = {"matrix": TARGET.tolist()}
FRAME = {"type": "frame", "target": POSE}
POSTURE = {"type": "posture", "target": Q.tolist()}

#: Valid requests of each endpoint of panda, the seeds of the mutations.
VALID: dict[str, dict[str, Any]] = {
    "fk": {"q": Q.tolist(), "frames": ["panda_link4", "panda_hand_tcp"]},
    "jacobian": {"q": Q.tolist(), "frame": "panda_link7", "reference": "local"},
    "statics": {"q": Q.tolist(), "wrench": {"force": [0.0, 0.0, -9.81], "torque": [0.0, 0.1, 0.0]}},
    "step": {
        "q": Q.tolist(),
        "dt": 0.01,
        "tasks": [
            {**FRAME, "position_cost": 1.0, "orientation_cost": [1.0, 1.0, 0.5]},
            {**POSTURE, "cost": 0.01, "priority": 1},
            {"type": "manipulability", "target": 0.05, "cost": 0.01},
        ],
        "limits": {"velocity": {"max_velocity": 1.0}, "acceleration": {"max_acceleration": 50.0}},
        "velocity_previous": [0.0] * 7,
        "damping": {"type": "singular_value", "epsilon": 0.05},
        "priorities": "weighted",
        "compare": True,
        "id": "seed",
    },
    "ik": {
        "targets": [POSE, MATRIX],
        "seed": Q.tolist(),
        "tolerance": {"position": 1e-4, "orientation": 1e-3},
        "timeout_ms": 20.0,
        "method": "qp",
    },
}


worker = worker_fixture("--robot", "panda")
session = session_fixture()


def schema_errors(schema: str, body: dict) -> list[str]:
    return [e.message for e in VALIDATORS[schema].iter_errors(body)]


def check_still_serving(session: zenoh.Session) -> None:
    q = PANDA.random(np.random.default_rng(3))
    ok, body = only_reply(session, "qpik/panda/fk", json.dumps({"q": q.tolist()}).encode())
    assert ok
    np.testing.assert_allclose(
        pose_from_json(body["poses"]["panda_hand_tcp"], "pose"), PANDA.fk(q), atol=1e-12
    )


# -- the table ---------------------------------------------------------------------------------


def body(endpoint: str, **change: Any) -> bytes:
    """A valid request of ``endpoint`` with fields replaced (a value of ``...`` deletes it)."""
    request = {k: v for k, v in {**VALID[endpoint], **change}.items() if v is not ...}
    return json.dumps(request).encode()


def with_task(task: dict[str, Any], *more: dict[str, Any]) -> bytes:
    return body("step", tasks=[task, *more])


def rotation_scaled(scale: float) -> dict[str, Any]:
    matrix = TARGET.copy()
    matrix[:3, :3] *= scale
    return {"matrix": matrix.tolist()}


def reflected() -> dict[str, Any]:
    matrix = TARGET.copy()
    matrix[:3, 2] *= -1.0  # orthonormal, determinant -1
    return {"matrix": matrix.tolist()}


def quaternion(w: Any, x: Any = 0.0, y: Any = 0.0, z: Any = 0.0) -> dict[str, Any]:
    return {"position": [0.4, 0.0, 0.4], "orientation": {"w": w, "x": x, "y": y, "z": z}}


BIG_INTEGER = "1" + "0" * 400
OVERSIZED = b'{"q": [0, 0, 0, 0, 0, 0, 0], "pad": "' + b"x" * MAX_PAYLOAD_BYTES + b'"}'
Q_TEXT = json.dumps(Q.tolist())[1:-1]

#: (endpoint, payload, code, field, start of the message).
BAD: list[tuple[str, bytes | None, str, str | None, str]] = [
    # malformed payloads
    ("fk", b"{", "invalid_request", "request", "request: expected a UTF-8 JSON object"),
    ("fk", b"\xff\xfe{}", "invalid_request", "request", "request: expected a UTF-8 JSON object"),
    ("fk", b"[1, 2]", "invalid_request", "request", "request: expected a JSON object, got list"),
    ("fk", b'"q"', "invalid_request", "request", "request: expected a JSON object, got str"),
    ("fk", b'{"q": NaN}', "invalid_request", "request", "request: expected a UTF-8 JSON object"),
    ("fk", b'{"q": [Infinity]}', "invalid_request", "request", "request: expected a UTF-8 JSON"),
    ("fk", b'{"q": [-Infinity]}', "invalid_request", "request", "request: expected a UTF-8 JSON"),
    (
        "fk",
        b'{"q": [1e400, 0, 0, 0, 0, 0, 0]}',
        "invalid_request",
        "request",
        "request: expected a UTF-8 JSON object, got invalid JSON (a number that overflows a float",
    ),
    (
        "fk",
        f'{{"q": [{BIG_INTEGER}, 0, 0, 0, 0, 0, 0]}}'.encode(),
        "invalid_request",
        "request",
        "request: expected a UTF-8 JSON object, got invalid JSON (a number that overflows a float",
    ),
    (
        "fk",
        b"[" * 100_000 + b"]" * 100_000,
        "invalid_request",
        "request",
        "request: expected a UTF-8 JSON object, got JSON nested too deeply",
    ),
    # deeper than the codec's limit but within the parser's: refused before any field's check
    (
        "fk",
        b'{"q": ' + b"[" * 1000 + b"]" * 1000 + b"}",
        "invalid_request",
        "request",
        "request: expected a UTF-8 JSON object, got JSON nested too deeply (over 512 levels)",
    ),
    (
        "fk",
        OVERSIZED,
        "invalid_request",
        "request",
        f"request: expected a payload of at most {MAX_PAYLOAD_BYTES} bytes, "
        f"got {len(OVERSIZED)} bytes",
    ),
    ("fk", None, "invalid_request", "q", "q: expected this required field, got nothing"),
    ("fk", b"{}", "invalid_request", "q", "q: expected this required field, got nothing"),
    # fields and types
    ("fk", body("fk", colour="red"), "invalid_request", "colour", "colour: expected no such field"),
    ("fk", body("fk", id=[1]), "invalid_request", "id", "id: expected a string or an integer"),
    ("fk", body("fk", id="x" * 129), "invalid_request", "id", "id: expected at most 128 char"),
    ("fk", body("fk", q="zero"), "invalid_request", "q", "q: expected a number or a list of"),
    ("fk", body("fk", q=None), "invalid_request", "q", "q: expected 7 finite floats"),
    ("fk", body("fk", q=[True] * 7), "invalid_request", "q[0]", "q[0]: expected a number"),
    ("fk", body("fk", q=["0.1"] * 7), "invalid_request", "q[0]", "q[0]: expected a number"),
    ("fk", body("fk", q=[0.0] * 6), "invalid_request", "q", "q: expected 7 finite floats, got"),
    ("fk", body("fk", q=[[0.0] * 7]), "invalid_request", "q", "q: expected 7 finite floats"),
    ("fk", body("fk", q=[0.0] * 6 + [None]), "invalid_request", "q", "q: expected 7 finite"),
    ("fk", body("fk", frames="panda_link4"), "invalid_request", "frames", "frames: expected a"),
    ("fk", body("fk", frames=[]), "invalid_request", "frames", "frames: expected a non-empty"),
    ("fk", body("fk", frames=[7]), "invalid_request", "frames[0]", "frames[0]: expected a frame"),
    (
        "fk",
        body("fk", frames=["panda_link4", "panda_link4"]),
        "invalid_request",
        "frames[1]",
        "frames[1]: expected distinct frame names, got 'panda_link4' again",
    ),
    ("fk", body("fk", frames=["hand"]), "unknown_frame", "frames[0]", "frames[0]: robot 'panda'"),
    (
        "jacobian",
        body("jacobian", reference="global"),
        "invalid_request",
        "reference",
        "reference: expected one of ['local', 'world', 'world_aligned'], got 'global'",
    ),
    ("jacobian", body("jacobian", frame="tcp"), "unknown_frame", "frame", "frame: robot 'panda'"),
    (
        "statics",
        body("statics", wrench={"force": [0, 0, 1]}),
        "invalid_request",
        "wrench.torque",
        "wrench.torque: expected this required field",
    ),
    (
        "statics",
        body("statics", wrench={"force": [0, 1], "torque": [0, 0, 0]}),
        "invalid_request",
        "wrench.force",
        "wrench.force: expected 3 finite floats",
    ),
    ("statics", body("statics", wrench=[0] * 6), "invalid_request", "wrench", "wrench: expected"),
    # step: numbers, tasks, limits, damping
    ("step", body("step", dt=0), "invalid_request", "dt", "dt: expected a finite float > 0"),
    ("step", body("step", dt=-0.01), "invalid_request", "dt", "dt: expected a finite float > 0"),
    ("step", body("step", dt="0.01"), "invalid_request", "dt", "dt: expected a number"),
    ("step", body("step", dt=True), "invalid_request", "dt", "dt: expected a number"),
    ("step", body("step", dt=...), "invalid_request", "dt", "dt: expected this required field"),
    ("step", body("step", tasks=[]), "invalid_request", "tasks", "tasks: expected a list of 1 to"),
    ("step", body("step", tasks={}), "invalid_request", "tasks", "tasks: expected a list of 1"),
    (
        "step",
        body("step", tasks=[{**POSTURE, "name": f"p{i}", "priority": i} for i in range(65)]),
        "invalid_request",
        "tasks",
        "tasks: expected a list of 1 to 64 task objects, got list of length 65",
    ),
    ("step", with_task({"type": "orbit"}), "invalid_request", "tasks[0].type", "tasks[0].type:"),
    ("step", body("step", tasks=[3]), "invalid_request", "tasks[0]", "tasks[0]: expected a task"),
    ("step", with_task({"type": "frame"}), "invalid_request", "tasks[0].target", "tasks[0].targ"),
    (
        "step",
        with_task({"type": "frame", "target": quaternion(1.01)}),
        "invalid_request",
        "tasks[0].target.orientation",
        "tasks[0].target.orientation: expected a unit quaternion (norm within 0.0001 of 1), "
        "got norm 1.01",
    ),
    (
        "step",
        with_task({"type": "frame", "target": quaternion(0.0)}),
        "invalid_request",
        "tasks[0].target.orientation",
        "tasks[0].target.orientation: expected a unit quaternion",
    ),
    (
        "step",
        with_task({"type": "frame", "target": quaternion("1")}),
        "invalid_request",
        "tasks[0].target.orientation.w",
        "tasks[0].target.orientation.w: expected a number",
    ),
    (
        "step",
        with_task({"type": "frame", "target": rotation_scaled(1.01)}),
        "invalid_request",
        "tasks[0].target.matrix",
        "tasks[0].target.matrix: expected a rotation matrix",
    ),
    (
        "step",
        with_task({"type": "frame", "target": reflected()}),
        "invalid_request",
        "tasks[0].target.matrix",
        "tasks[0].target.matrix: expected a rotation matrix",
    ),
    (
        "step",
        with_task({"type": "frame", "target": {"matrix": np.eye(3).tolist()}}),
        "invalid_request",
        "tasks[0].target.matrix",
        "tasks[0].target.matrix: expected a finite 4x4 matrix",
    ),
    (
        "step",
        with_task({**FRAME, "position_cost": -1.0}),
        "invalid_request",
        "tasks[0].position_cost",
        "tasks[0].position_cost: expected",
    ),
    (
        "step",
        with_task({**POSTURE, "cost": [1.0] * 3}),
        "invalid_request",
        "tasks[0].cost",
        "tasks[0].cost: expected",
    ),
    (
        "step",
        with_task({**POSTURE, "cost": True}),
        "invalid_request",
        "tasks[0].cost",
        "tasks[0].cost: expected a number",
    ),
    ("step", with_task({**FRAME, "gain": 1.5}), "invalid_request", "tasks[0].gain", "tasks[0].g"),
    (
        "step",
        with_task({**FRAME, "priority": -1}),
        "invalid_request",
        "tasks[0].priority",
        "tasks[0].priority: expected an integer >= 0",
    ),
    (
        "step",
        with_task({**FRAME, "priority": 0.5}),
        "invalid_request",
        "tasks[0].priority",
        "tasks[0].priority: expected an integer >= 0",
    ),
    (
        "step",
        with_task(FRAME, {**FRAME, "position_cost": 2.0}),
        "invalid_request",
        "tasks[1]",
        "tasks[1]: expected no second frame task on the same frame at the same priority "
        "(merge it into tasks[0]), got a duplicate",
    ),
    (
        "step",
        with_task(POSTURE, POSTURE),
        "invalid_request",
        "tasks[1]",
        "tasks[1]: expected no second posture task",
    ),
    (
        "step",
        with_task({**FRAME, "name": "reach"}, {**POSTURE, "name": "reach"}),
        "invalid_request",
        "tasks[1].name",
        "tasks[1].name: expected a name that tasks[0] does not have, got 'reach'",
    ),
    (
        "step",
        with_task({**FRAME, "frame": "tcp"}),
        "unknown_frame",
        "tasks[0].frame",
        "tasks[0].frame: robot 'panda' has no frame 'tcp'",
    ),
    (
        "step",
        with_task({**POSTURE, "target": [0.0] * 3}),
        "invalid_request",
        "tasks[0].target",
        "tasks[0].target: expected 7 finite floats",
    ),
    (
        "step",
        with_task({"type": "manipulability", "target": -0.1}),
        "invalid_request",
        "tasks[0].target",
        "tasks[0].target: expected",
    ),
    (
        "step",
        with_task({"type": "joint_limit", "margin": 0.9}),
        "invalid_request",
        "tasks[0].margin",
        "tasks[0].margin: expected",
    ),
    (
        "step",
        body("step", solver="gurobi"),
        "unknown_solver",
        "solver",
        "solver: unknown or unavailable solver 'gurobi'",
    ),
    ("step", body("step", solver=3), "invalid_request", "solver", "solver: expected a solver"),
    ("step", body("step", damping=-1), "invalid_request", "damping", "damping: expected"),
    ("step", body("step", damping="lm"), "invalid_request", "damping", "damping: expected"),
    (
        "step",
        body("step", damping={"type": "magic"}),
        "invalid_request",
        "damping.type",
        "damping.type: expected one of",
    ),
    (
        "step",
        body("step", limits={"torque": True}),
        "invalid_request",
        "limits.torque",
        "limits.torque: expected no such field",
    ),
    (
        "step",
        body("step", limits={"velocity": {"max_velocity": 0.0}}),
        "invalid_request",
        "limits.velocity.max_velocity",
        "limits.velocity.max_velocity: expected",
    ),
    (
        "step",
        body("step", velocity_previous=[0.0]),
        "invalid_request",
        "velocity_previous",
        "velocity_previous: expected 7 finite floats",
    ),
    ("step", body("step", priorities="fuzzy"), "invalid_request", "priorities", "priorities:"),
    ("step", body("step", compare="yes"), "invalid_request", "compare", "compare: expected"),
    (
        "step",
        with_task({**FRAME, "position_cost": 1e200}),
        "infeasible",
        None,
        "daqp found no solution to the weighted QP",
    ),
    (
        "step",
        with_task({**FRAME, "position_cost": 1e200})[:-1] + b', "solver": "qpsolvers:quadprog"}',
        "infeasible",
        None,
        "qpsolvers:quadprog found no solution to the weighted QP",
    ),
    # ik: targets, batch cap, options, deadlines
    ("ik", body("ik", targets=...), "invalid_request", "target", "target: expected exactly one"),
    ("ik", body("ik", target=POSE), "invalid_request", "target", "target: expected exactly one"),
    ("ik", body("ik", targets=[]), "invalid_request", "targets", "targets: expected a list of 1"),
    (
        "ik",
        body("ik", targets=[MATRIX] * 1001),
        "invalid_request",
        "targets",
        "targets: expected a list of 1 to 1000 poses",
    ),
    (
        "ik",
        body("ik", targets=[POSE, {"position": [0, 0]}]),
        "invalid_request",
        "targets[1].position",
        "targets[1].position: expected 3 finite floats",
    ),
    (
        "ik",
        body("ik", tolerance={"position": -1}),
        "invalid_request",
        "tolerance.position",
        "tolerance.position: expected",
    ),
    (
        "ik",
        body("ik", tolerance={"angle": 1}),
        "invalid_request",
        "tolerance.angle",
        "tolerance.angle: expected no such field",
    ),
    ("ik", body("ik", method="newton"), "invalid_request", "method", "method: expected one of"),
    (
        "ik",
        body("ik", method="pinv", solver="daqp"),
        "invalid_request",
        "solver",
        "solver: expected no solver with method 'pinv'",
    ),
    ("ik", body("ik", seed=[0.0] * 8), "invalid_request", "seed", "seed: expected 7 finite"),
    ("ik", body("ik", frame="tcp"), "unknown_frame", "frame", "frame: robot 'panda' has no"),
    (
        "ik",
        body("ik", timeout_ms=0),
        "invalid_request",
        "timeout_ms",
        "timeout_ms: expected a number in (0, 60000] [ms], got 0",
    ),
    (
        "ik",
        body("ik", timeout_ms=60001),
        "invalid_request",
        "timeout_ms",
        "timeout_ms: expected a number in (0, 60000] [ms], got 60001",
    ),
    (
        "fk",
        body("fk", timeout_ms="1s"),
        "invalid_request",
        "timeout_ms",
        "timeout_ms: expected a number in (0, 60000] [ms], got '1s'",
    ),
    (
        "step",
        body("step", timeout_ms=1e-6),
        "timeout",
        "timeout_ms",
        "timeout_ms: the deadline of 1e-06 ms passed before the request started",
    ),
    # keys
    ("walk", b"{}", "invalid_request", "key", "key: expected an endpoint in ['info', 'fk'"),
]


def test_the_table_covers_every_kind_of_bad_input():
    codes = {code for _, _, code, _, _ in BAD}
    assert codes == set(ERROR_CLASSES) - {"internal", "unknown_robot"}  # unknown_robot: below
    print(f"\n{len(BAD) + 1} hand-written bad inputs")


@pytest.mark.parametrize(
    ("endpoint", "payload", "code", "field", "message"),
    BAD,
    ids=[f"{i}-{case[0]}-{case[3]}" for i, case in enumerate(BAD)],
)
def test_each_bad_input_gets_one_structured_error_in_time(
    session, endpoint, payload, code, field, message
):
    start = time.monotonic()
    ok, reply = only_reply(session, f"qpik/panda/{endpoint}", payload)
    elapsed = time.monotonic() - start
    assert not ok, reply
    assert schema_errors("error", reply) == []
    assert reply["error"]["code"] == code
    assert reply["error"].get("field") == field
    assert reply["error"]["message"].startswith(message), reply["error"]["message"]
    assert reply["id"]
    assert elapsed < 1.0  # the default deadline


def test_unknown_robot_and_the_worker_goes_on(session, worker):
    ok, reply = only_reply(session, "qpik/kuka/fk", body("fk"))
    assert not ok and reply["error"]["code"] == "unknown_robot"
    assert reply["error"]["message"] == "robot: unknown robot 'kuka'; expected one of ['panda']"
    check_still_serving(session)
    assert worker.process.poll() is None
    assert "Traceback" not in worker.log_text()


# -- property-based ----------------------------------------------------------------------------

LEAVES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=False, allow_infinity=False),
    st.sampled_from([0.0, -0.0, 1e-300, -1e300, 1e300, 5e-324, 1.0 + 1e-5, 1.0 + 1e-3]),
    st.text(max_size=6),
    st.sampled_from(["panda_hand_tcp", "panda_link0", "world", "frame", "posture", "daqp"]),
)
JSON_VALUES = st.recursive(
    LEAVES,
    lambda inner: (
        st.lists(inner, max_size=8) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=12,
)


def paths(value: Any, prefix: tuple = ()) -> Iterator[tuple]:
    """Every path into a JSON value (keys and indices), the root included."""
    yield prefix
    if isinstance(value, dict):
        for key, item in value.items():
            yield from paths(item, (*prefix, key))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            yield from paths(item, (*prefix, index))


def mutate(value: Any, path: tuple, operation: str, new: Any) -> Any:
    """A copy of ``value`` with the node at ``path`` replaced, deleted, scaled or padded."""
    if not path:
        if operation == "replace":
            return new
        if operation == "scale" and isinstance(value, (int, float)) and not isinstance(value, bool):
            return value * 1e300 if value else 1e-300
        if operation == "pad" and isinstance(value, list):
            return [*value, new]
        if operation == "pad" and isinstance(value, dict):
            return {**value, "extra": new}
        return new
    head, rest = path[0], path[1:]
    if isinstance(value, dict):
        copy = dict(value)
        if not rest and operation == "delete":
            copy.pop(head, None)
        else:
            copy[head] = mutate(value[head], rest, operation, new)
        return copy
    copy_list = list(value)
    if not rest and operation == "delete":
        del copy_list[head]
    else:
        copy_list[head] = mutate(value[head], rest, operation, new)
    return copy_list


@st.composite
def requests(draw: st.DrawFn) -> tuple[str, bytes | None]:
    endpoint = draw(st.sampled_from(sorted(VALID)))
    request: Any = VALID[endpoint]
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(list(paths(request))))
        operation = draw(st.sampled_from(["replace", "replace", "delete", "scale", "pad"]))
        request = mutate(request, path, operation, draw(JSON_VALUES))
    if endpoint == "ik" and isinstance(request, dict):
        request = {**request, "timeout_ms": 20.0}  # bound the run time, not the checks
    payload = json.dumps(request).encode()
    damage = draw(st.sampled_from(["none"] * 6 + ["cut", "nan", "bytes"]))
    if damage == "cut":
        payload = payload[: draw(st.integers(0, max(len(payload) - 1, 0)))]
    elif damage == "nan":
        payload = payload.replace(b"0.01", b"NaN", 1).replace(b"20.0", b"-Infinity", 1)
    elif damage == "bytes":
        at = draw(st.integers(0, len(payload)))
        payload = payload[:at] + draw(st.binary(min_size=1, max_size=8)) + payload[at:]
    return endpoint, payload


#: Requests the property-based test has sent (for the report).
SENT = {"valid results": 0, "errors": 0}


@settings(
    max_examples=300,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(case=requests())
def test_generated_bad_requests_get_exactly_one_valid_reply(session, case):
    endpoint, payload = case
    ok, reply = only_reply(session, f"qpik/panda/{endpoint}", payload)
    if ok:
        SENT["valid results"] += 1
        assert schema_errors(f"{endpoint}.reply", reply) == [], (payload, reply)
    else:
        SENT["errors"] += 1
        assert schema_errors("error", reply) == [], (payload, reply)
        code = reply["error"]["code"]
        assert code in ERROR_CLASSES and code != "internal", (payload, reply)
        if code == "invalid_request":
            assert reply["error"]["field"], (payload, reply)


def test_after_the_generated_requests_the_worker_answers_right(session, worker):
    check_still_serving(session)
    assert worker.process.poll() is None
    print(f"\ngenerated requests: {SENT}")
    assert "internal error" not in worker.log_text()
