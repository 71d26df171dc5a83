"""The step request's and reply's hot-path code, held equal to the plain computation it replaces.

``pose_from_json`` (keys compared as views, the array made flat), the
``StepRequest`` made without its ``__init__``, the numeric fields of a task
checked only when they are not plain numbers, tasks and ``tasks`` lists from
the cache not checked again, and ``step_to_json`` unpacking
the library's reports (named tuples) in their fields' order.
"""

from __future__ import annotations

import dataclasses
import json
import math
from types import SimpleNamespace

import numpy as np
import pinocchio as pin
import pytest
from qpik.robots import InvalidInput, load
from qpik.robots.validation import as_transform, as_vector
from qpik.service.codec import check_numbers, finite_floats, pose_from_json, pose_to_json
from qpik.service.replies import step_to_json
from qpik.service.requests.step import TASK_FIELDS, StepRequest, TaskCache, parse_step
from qpik.service.served_robot import ServedRobot
from qpik.solvers import StepResult
from qpik.solvers.comparison import LimitViolation
from qpik.solvers.problem import ActiveLimit, RelaxedLimit
from qpik.solvers.step_result import ActiveRows, SingularityReport, TaskReport

# -- pose_from_json --------------------------------------------------------------------------


def plain_pose_from_json(value, field):
    """``pose_from_json`` with sets for the keys and the array from nested lists."""
    expected = 'a pose {"position": [x, y, z], "orientation": {"w", "x", "y", "z"}} or {"matrix"}'
    if not isinstance(value, dict):
        raise InvalidInput(field, expected, type(value).__name__)
    if "matrix" in value:
        if set(value) != {"matrix"}:
            raise InvalidInput(field, '{"matrix"} alone', f"keys {sorted(value)}")
        return as_transform(check_numbers(value["matrix"], f"{field}.matrix"), f"{field}.matrix")
    if set(value) != {"position", "orientation"}:
        raise InvalidInput(field, expected, f"keys {sorted(value)}")
    position = as_vector(
        check_numbers(value["position"], f"{field}.position"), 3, f"{field}.position"
    ).tolist()
    orientation = value["orientation"]
    keys = ("w", "x", "y", "z")
    if not isinstance(orientation, dict) or set(orientation) != set(keys):
        raise InvalidInput(
            f"{field}.orientation",
            'a unit quaternion {"w", "x", "y", "z"}',
            f"keys {sorted(orientation)}" if isinstance(orientation, dict) else None,
        )
    w, x, y, z = as_vector(
        [check_numbers(orientation[k], f"{field}.orientation.{k}") for k in keys],
        4,
        f"{field}.orientation",
    ).tolist()
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if abs(norm - 1.0) > 1e-4:
        raise InvalidInput(
            f"{field}.orientation",
            f"a unit quaternion (norm within {1e-4:g} of 1)",
            f"norm {norm:.6g}",
        )
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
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


def _outcome(function, value):
    try:
        return function(value, "target")
    except InvalidInput as exc:
        return (type(exc), str(exc))


def test_pose_from_json_equals_the_plain_computation():
    poses = [pose_to_json(pin.SE3.Random().homogeneous) for _ in range(200)]
    poses += [
        {"position": [0, 1, 2], "orientation": {"w": 1, "x": 0, "y": 0, "z": 0}},
        {"position": [0.5, -1e-300, 2], "orientation": {"z": 0.5, "y": 0.5, "x": 0.5, "w": 0.5}},
        {"orientation": {"w": 1.00005, "x": 0.0, "y": 0.0, "z": 0.0}, "position": [0, 0, 0]},
    ]
    for value in poses:
        got = pose_from_json(value, "target")
        want = plain_pose_from_json(value, "target")
        np.testing.assert_array_equal(got, want)
        assert got.dtype == np.float64 and got.shape == (4, 4) and got.flags.c_contiguous
        assert got.flags.owndata and got.flags.writeable


@pytest.mark.parametrize(
    "value",
    [
        [1, 2, 3],
        {"position": [0, 0, 0]},
        {"position": [0, 0, 0], "orientation": {"w": 1, "x": 0, "y": 0, "z": 0}, "extra": 1},
        {"position": [0, 0, 0], "matrix": np.eye(4).tolist()},
        {"matrix": np.eye(4).tolist()},
        {"position": [0, 0], "orientation": {"w": 1, "x": 0, "y": 0, "z": 0}},
        {"position": [0, True, 0], "orientation": {"w": 1, "x": 0, "y": 0, "z": 0}},
        {"position": [0, "0", 0], "orientation": {"w": 1, "x": 0, "y": 0, "z": 0}},
        {"position": [0, math.nan, 0], "orientation": {"w": 1, "x": 0, "y": 0, "z": 0}},
        {"position": [0, 0, 0], "orientation": [1, 0, 0, 0]},
        {"position": [0, 0, 0], "orientation": {"w": 1, "x": 0, "y": 0}},
        {"position": [0, 0, 0], "orientation": {"w": 1, "x": 0, "y": 0, "q": 0}},
        {"position": [0, 0, 0], "orientation": {"w": 1, "x": 0, "y": 0, "z": 0, "v": 0}},
        {"position": [0, 0, 0], "orientation": {"w": False, "x": 0, "y": 0, "z": 1}},
        {"position": [0, 0, 0], "orientation": {"w": 1.01, "x": 0, "y": 0, "z": 0}},
        {"position": [0, 0, 0], "orientation": {"w": math.inf, "x": 0, "y": 0, "z": 0}},
    ],
)
def test_pose_from_json_accepts_and_refuses_as_the_plain_computation(value):
    got, want = _outcome(pose_from_json, value), _outcome(plain_pose_from_json, value)
    if isinstance(want, np.ndarray):
        np.testing.assert_array_equal(got, want)
    else:
        assert got == want


def test_finite_floats_is_what_the_full_check_accepts():
    for value in (
        [0, 1.5, -2],
        [0.5, 1.5, -2.0],
        [-0.0, 5e-324, 1.7976931348623157e308],
        [1e308, 1e308, 1e308],
        [1.0, math.inf, -math.inf],
        [0.0, math.nan, 0.0],
        [True, 0, 0],
        [True, 0.0, 0.0],
        [0, "1", 0],
        [0, None, 0],
        [0.0, 1.0],
        [0.0, 1.0, 2.0, 3.0],
    ):
        fast = finite_floats(value, 3)
        try:
            full = as_vector(check_numbers(value, "v"), 3, "v").tolist()
        except InvalidInput:
            full = None
        assert fast == full
        if fast is not None:
            assert fast is not value and all(type(v) is float for v in fast)
            assert [math.copysign(1.0, v) for v in fast] == [math.copysign(1.0, v) for v in full]


# -- parse_step ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def robot():
    return load("panda")


def _body(robot, **more):
    q = robot.middle()
    return json.loads(
        json.dumps(
            {
                "q": q.tolist(),
                "dt": 0.01,
                "tasks": [
                    {"type": "frame", "target": pose_to_json(robot.fk(q))},
                    {"type": "posture", "target": q.tolist(), "cost": 0.01, "priority": 1},
                ],
                **more,
            }
        )
    )


def test_step_request_is_the_dataclass_made_plainly(robot):
    cache = TaskCache()
    for more in ({}, {"compare": False, "priorities": "strict", "damping": 1e-4}):
        for _ in range(2):  # built, then from the cache
            request = parse_step(robot, _body(robot, **more), cache)
            names = [f.name for f in dataclasses.fields(StepRequest)]
            assert list(vars(request)) == names
            assert request == StepRequest(**{name: getattr(request, name) for name in names})
            with pytest.raises(dataclasses.FrozenInstanceError):
                request.dt = 1.0  # type: ignore[misc]


@pytest.mark.parametrize("kind", sorted(TASK_FIELDS))
@pytest.mark.parametrize("bad", [True, "1", [0, False], None])
def test_a_task_number_is_checked_as_check_numbers_does(robot, kind, bad):
    """Every numeric field of every task type: refused as check_numbers refuses it, or not."""
    base = {
        "frame": {"type": "frame", "target": pose_to_json(np.eye(4))},
        "posture": {"type": "posture", "target": robot.middle().tolist()},
        "relative_frame": {
            "type": "relative_frame",
            "frame": robot.tip_frame,
            "root": robot.base_frame,
            "target": pose_to_json(np.eye(4)),
        },
        "joint_limit": {"type": "joint_limit"},
        "manipulability": {"type": "manipulability", "target": 0.1},
    }[kind]
    numeric = [f.name for f in TASK_FIELDS[kind] if f.kind.check.__name__ == "_json_numbers"]
    assert numeric
    for name in numeric:
        body = _body(robot)
        body["tasks"] = [{**base, name: bad}]
        try:
            check_numbers(bad, f"tasks[0].{name}")
        except InvalidInput as exc:
            with pytest.raises(InvalidInput) as caught:
                parse_step(robot, body, TaskCache())
            assert str(caught.value) == str(exc)
        else:  # the constructor's own check decides, and names the field
            try:
                parse_step(robot, body, TaskCache())
            except InvalidInput as exc:
                assert exc.field.startswith(f"tasks[0].{name}") or exc.field == "tasks[0]"


def _state(value):
    """A task's attributes (at any depth), arrays as lists: what makes two tasks one task."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, dict):
        return {key: _state(item) for key, item in value.items()}
    if hasattr(value, "__dict__"):
        return (type(value).__name__, _state(vars(value)))
    return value


def _parsed(robot, tasks, cache):
    """What ``parse_step`` makes of a request with ``tasks``: the tasks' states, or the error."""
    body = json.loads(json.dumps({"q": robot.middle().tolist(), "dt": 0.01, "tasks": tasks}))
    try:
        request = parse_step(robot, body, cache)
    except InvalidInput as exc:
        return (type(exc).__name__, exc.field, str(exc))
    return [_state(task) for task in request.tasks]


def test_tasks_and_lists_from_the_cache_parse_as_without_it(robot):
    """A cached task or ``tasks`` list skips the checks it passed: each request parses as anew."""
    q = robot.middle()
    moved = robot.fk(q)
    moved[:3, 3] += [0.01, 0.0, -0.02]
    frame = {"type": "frame", "target": pose_to_json(robot.fk(q))}
    posture = {"type": "posture", "target": q.tolist(), "cost": 0.01, "priority": 1}
    short = {"position": [0.0, 0.0], "orientation": frame["target"]["orientation"]}
    lists = [
        [frame, posture],
        [{**frame, "target": pose_to_json(moved)}, posture],
        [posture, frame],
        [frame],
        [posture, {**frame, "target": short}],
        [frame, {"type": "frame"}],
        [frame, posture, posture],
        [frame, {**posture, "target": [1] * robot.dof}],
        [frame, {**posture, "target": [True] * robot.dof}],
        [frame, {**posture, "priority": 1.0}],
        [{**frame, "name": "a"}, {**posture, "name": "a"}],
        [frame, "posture"],
        [frame, {**posture, "cost": {"all": 1.0}}],  # fields that do not hash: built anew
        [frame, {**posture, "target": [[0.0]] * robot.dof}],
        [{**frame, "target": pose_to_json(moved)}, {**posture, "target": [0] * robot.dof}],
    ]
    cache = TaskCache()
    for tasks in lists:  # each list, or its tasks, seen once
        _parsed(robot, tasks, cache)
    outcomes = [_parsed(robot, tasks, cache) for tasks in [*lists, *reversed(lists)]]
    assert outcomes == [_parsed(robot, tasks, None) for tasks in [*lists, *reversed(lists)]]
    assert sum(isinstance(outcome, tuple) for outcome in outcomes) == 2 * 9  # the refusals


# -- step_to_json ----------------------------------------------------------------------------


def plain_step_lists(result) -> dict:
    """The reply's lists of reports, each report read by attribute."""
    violations = result.comparison.pinv.limit_violations if result.comparison else ()
    return {
        "active_limits": [
            {"joint": a.joint, "limit": a.limit, "side": a.side, "bound": a.bound}
            for a in result.active_limits
        ],
        "relaxed_limits": [
            {
                "joint": r.joint,
                "limit": r.limit,
                "side": r.side,
                "requested": r.requested,
                "applied": r.applied,
                "amount": r.amount,
            }
            for r in result.relaxed_limits
        ],
        "active_rows": [{"limit": a.limit, "rows": list(a.rows)} for a in result.active_rows],
        "tasks": [
            {
                "name": t.name,
                "kind": t.kind,
                "priority": t.priority,
                "error_before": t.error_before,
                "error_after": t.error_after,
            }
            for t in result.tasks
        ],
        "limit_violations": [
            {
                "joint": v.joint,
                "limit": v.limit,
                "side": v.side,
                "value": v.value,
                "bound": v.bound,
                "amount": v.amount,
            }
            for v in violations
        ],
    }


def _lists(reply: dict) -> dict:
    comparison = reply["comparison"]
    keys = ("active_limits", "relaxed_limits", "active_rows", "tasks")
    return {
        **{key: reply[key] for key in keys},
        "limit_violations": comparison["pinv"]["limit_violations"] if comparison else [],
    }


def test_the_reports_fields_are_the_replys_keys_in_order():
    assert ActiveLimit._fields == ("joint", "limit", "side", "bound")
    assert RelaxedLimit._fields == ("joint", "limit", "side", "requested", "applied", "amount")
    assert ActiveRows._fields == ("limit", "rows")
    assert TaskReport._fields == ("name", "kind", "priority", "error_before", "error_after")
    assert LimitViolation._fields == ("joint", "limit", "side", "value", "bound", "amount")


def test_step_to_json_reads_every_report_as_by_attribute():
    pinv = SimpleNamespace(
        velocity=np.array([1.0, -2.0]),
        q_next=np.array([0.5, 0.25]),
        limit_violations=(
            LimitViolation("j1", "position", "lower", -3.0, -2.0, 1.0),
            LimitViolation("j2", "velocity", "upper", 4.0, 2.0, 2.0),
        ),
        task_errors=(0.5, 0.25),
        collision=None,
    )
    result = SimpleNamespace(
        velocity=np.array([0.1, -0.2]),
        q_next=np.array([0.3, 0.4]),
        status="recovered",
        solver="daqp",
        solve_time_us=12.5,
        active_limits=(
            ActiveLimit("j1", "configuration", "lower", -0.5),
            ActiveLimit("j2", "velocity", "upper", 0.25),
        ),
        relaxed_limits=(RelaxedLimit("j1", "configuration", "lower", 0.1, 0.0, 0.1),),
        outside_limits=("j1",),
        active_rows=(ActiveRows("frame_velocity", (0, 2)),),
        tasks=(
            TaskReport("frame", "frame", 0, 0.02, 0.001),
            TaskReport("posture", "posture", 1, 2.5, 2.25),
        ),
        singularity=SingularityReport(0.1, math.inf, 0.01, 1e-6),
        collision=None,
        comparison=SimpleNamespace(pinv=pinv, velocity_difference=3.5),
    )
    reply = step_to_json(result)  # type: ignore[arg-type]
    assert _lists(reply) == plain_step_lists(result)
    assert reply["singularity"]["condition_number"] is None
    assert reply["comparison"]["pinv"]["task_errors"] == [0.5, 0.25]


def test_step_to_json_of_real_steps_reads_every_report_as_by_attribute(robot):
    served = ServedRobot(robot)
    rng = np.random.default_rng(3)
    seen = set()
    for compare in (True, False):
        for _ in range(10):
            q = robot.random(rng)
            target = robot.fk(robot.random(rng))  # far: limits become active
            body = _body(robot, compare=compare)
            body["q"] = q.tolist()
            body["tasks"][0]["target"] = pose_to_json(target)
            request = parse_step(robot, body, served.tasks, served.obstacles)
            ik = served.diff_ik(request.solver)
            result: StepResult = ik.step(
                request.q, request.tasks, request.dt, compare=request.compare
            )
            reply = step_to_json(result)
            assert _lists(reply) == plain_step_lists(result)
            seen.update(key for key, items in _lists(reply).items() if items)
    assert seen == {"active_limits", "tasks", "limit_violations"}
