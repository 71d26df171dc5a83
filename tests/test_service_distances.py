"""Obstacles on the wire and the ``distances`` endpoint, in process and over a real zenoh session.

The reply is held to :meth:`Robot.distances` called directly on the same
robot; every malformed obstacle is refused naming its field, by the parser
and by the published schema at the same bound; a worker answers the next
request after a refused one; the obstacle cache gives the answers and the
errors that reading the list anew gives.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from qpik.robots import Box, Capsule, Cylinder, HalfSpace, InvalidInput, PairDistance, Sphere, load
from qpik.service.codec import pose_to_json
from qpik.service.dispatcher import Dispatcher
from qpik.service.replies import DistancesReply, distances_to_json
from qpik.service.requests.obstacles import (
    MAX_OBSTACLES,
    OBSTACLE_TYPES,
    ObstacleCache,
    obstacle_to_json,
    parse_obstacle,
    parse_obstacles,
)
from service_helpers import (
    client_fixture,
    only_reply,
    run_cli,
    schema_accepts,
    session_fixture,
    validate,
    worker_fixture,
)

PANDA = load("panda")


def turned(x: float, y: float, z: float, angle: float) -> np.ndarray:
    """A pose at ``(x, y, z)`` turned by ``angle`` [rad] about ``(1, 1, 0)``."""
    pose = np.eye(4)
    pose[:3, :3] = pin.exp3(angle * np.array([1.0, 1.0, 0.0]) / np.sqrt(2.0))
    pose[:3, 3] = (x, y, z)
    return pose


#: One obstacle of each type near a panda or ur5 at its middle configuration, some named.
SCENE = (
    Sphere((0.45, 0.1, 0.45), 0.08, name="ball"),
    Box(turned(0.3, -0.35, 0.3, 0.4), (0.1, 0.2, 0.3), name="crate"),
    Capsule(turned(-0.3, 0.3, 0.5, -0.7), 0.05, 0.3),
    Cylinder(turned(0.0, 0.5, 0.2, 1.1), 0.06, 0.25, name="post"),
    HalfSpace((0.0, 0.0, 1.0), -0.02, name="floor"),
)

#: A pose on the wire, quaternion form.
POSE = pose_to_json(turned(0.1, 0.2, 0.3, 0.5))
SPHERE = {"type": "sphere", "center": [0.5, 0.0, 0.5], "radius": 0.1}


def assert_same_pairs(
    got: list[PairDistance] | tuple[PairDistance, ...], expected: list, *, exact: bool = False
) -> None:
    """The same pairs, in order; ``exact`` for robots with the same history of calls.

    coal's distance queries start from the previous call's guess, so on the Pinocchio
    backend two robots with different histories agree to 5e-7 m on a distance and
    2.5e-5 on a normal (measured over 50 random configurations of panda and ur5), while
    their witness points may differ by centimetres where two faces are parallel (the
    closest points are not unique there): those are held to ``point_b - point_a =
    distance * normal`` instead.
    """
    assert [(p.a, p.b) for p in got] == [(p.a, p.b) for p in expected]
    for mine, theirs in zip(got, expected, strict=True):
        if exact:
            assert mine.distance == theirs.distance
            for name in ("point_a", "point_b", "normal"):
                np.testing.assert_array_equal(getattr(mine, name), getattr(theirs, name))
            continue
        assert mine.distance == pytest.approx(theirs.distance, abs=2e-6)
        np.testing.assert_allclose(mine.normal, theirs.normal, atol=1e-4)
        np.testing.assert_allclose(
            mine.point_b - mine.point_a, mine.distance * mine.normal, atol=1e-6
        )


# -- reading obstacles -----------------------------------------------------------------------


@pytest.mark.parametrize("obstacle", SCENE, ids=lambda o: type(o).__name__)
def test_each_obstacle_reads_back_as_the_librarys(obstacle):
    wire = obstacle_to_json(obstacle)
    assert json.loads(json.dumps(wire)) == wire  # plain JSON
    assert parse_obstacle(PANDA, wire, "obstacles[0]") == obstacle
    validate("distances.request", {"q": [0.0] * 7, "obstacles": [wire]})


def test_a_quaternion_pose_reads_as_its_matrix():
    wire = {"type": "capsule", "pose": POSE, "radius": 0.1, "length": 0.0, "name": "c"}
    capsule = parse_obstacle(PANDA, wire, "o")
    np.testing.assert_allclose(np.array(capsule.pose), turned(0.1, 0.2, 0.3, 0.5), atol=1e-15)
    assert capsule == Capsule(capsule.pose, 0.1, 0.0, name="c")


@pytest.mark.parametrize(
    ("entry", "field", "message"),
    [
        (
            [1, 2],
            "obstacles[1]",
            'obstacles[1]: expected an obstacle object {"type", ...}, got list',
        ),
        (
            {"type": "cone"},
            "obstacles[1].type",
            "obstacles[1].type: expected one of ['sphere', 'box', 'capsule', 'cylinder', "
            "'halfspace'], got 'cone'",
        ),
        (
            {"center": [0, 0, 0], "radius": 1},
            "obstacles[1].type",
            "obstacles[1].type: expected one of",
        ),
        (
            {"type": "sphere", "center": [0, 0]},
            "obstacles[1].radius",
            "obstacles[1].radius: expected this required field, got nothing",
        ),
        (
            {**SPHERE, "center": [0, 0]},
            "obstacles[1].center",
            "obstacles[1].center: expected 3 finite floats, got list of length 2",
        ),
        (
            {**SPHERE, "center": [0, 0, True]},
            "obstacles[1].center[2]",
            "obstacles[1].center[2]: expected a number or a list of numbers, got a boolean",
        ),
        (
            {**SPHERE, "radius": -0.1},
            "obstacles[1].radius",
            "obstacles[1].radius: expected a finite length > 0 [m], got -0.1",
        ),
        (
            {**SPHERE, "radius": "big"},
            "obstacles[1].radius",
            "obstacles[1].radius: expected a number or a list of numbers, got a string",
        ),
        (
            {**SPHERE, "colour": "red"},
            "obstacles[1].colour",
            "obstacles[1].colour: expected no such field; known fields are "
            "['center', 'name', 'radius', 'type']",
        ),
        (
            {**SPHERE, "name": 3},
            "obstacles[1].name",
            "obstacles[1].name: expected an obstacle name (a string), got int",
        ),
        (
            {"type": "box", "pose": POSE, "size": [0.1, 0.0, 0.1]},
            "obstacles[1].size",
            "obstacles[1].size: expected a finite length > 0 [m], got 0.0",
        ),
        (
            {"type": "box", "pose": {"position": [0, 0, 0]}, "size": [0.1, 0.1, 0.1]},
            "obstacles[1].pose",
            "obstacles[1].pose: expected a pose",
        ),
        (
            {
                "type": "box",
                "pose": {**POSE, "orientation": {"w": 2, "x": 0, "y": 0, "z": 0}},
                "size": [0.1, 0.1, 0.1],
            },
            "obstacles[1].pose.orientation",
            "obstacles[1].pose.orientation: expected a unit quaternion",
        ),
        (
            {"type": "capsule", "pose": POSE, "radius": 0.1},
            "obstacles[1].length",
            "obstacles[1].length: expected this required field",
        ),
        (
            {"type": "cylinder", "pose": POSE, "radius": 0.1, "length": 0.0},
            "obstacles[1].length",
            "obstacles[1].length: expected a finite length > 0 [m], got 0.0",
        ),
        (
            {"type": "halfspace", "normal": [0, 0, 2], "offset": 0.0},
            "obstacles[1].normal",
            "obstacles[1].normal: expected a unit vector, got norm 2.0",
        ),
        (
            {"type": "halfspace", "normal": [0, 0, 1]},
            "obstacles[1].offset",
            "obstacles[1].offset: expected this required field",
        ),
        (
            {**SPHERE, "name": "ball"},
            "obstacles[1].name",
            "obstacles[1].name: expected a name that obstacles[0] does not have, got 'ball'",
        ),
        (
            {**SPHERE, "name": "panda_link3"},
            "obstacles[1].name",
            "obstacles[1].name: expected a name that no frame of the robot has, got panda_link3",
        ),
    ],
)
def test_a_bad_obstacle_is_refused_naming_its_field(entry, field, message):
    value = [{**SPHERE, "name": "ball"}, entry]
    for parse in (parse_obstacles, ObstacleCache().parse):
        with pytest.raises(InvalidInput) as info:
            parse(PANDA, value)
        assert info.value.field == field
        assert str(info.value).startswith(message), str(info.value)


def test_the_list_itself_is_checked():
    with pytest.raises(InvalidInput, match=r"^obstacles: expected a list of at most 256 obstacle"):
        parse_obstacles(PANDA, {"type": "sphere"})
    with pytest.raises(InvalidInput, match=r"^obstacles: .*got list of length 257"):
        parse_obstacles(PANDA, [SPHERE] * (MAX_OBSTACLES + 1))
    assert parse_obstacles(PANDA, []) == ()


def obstacle_bounds() -> list[tuple[str, str, str, float]]:
    """(type, field, keyword, bound) of each bounded number of the obstacle declarations."""
    found = []
    for kind, (_, fields) in OBSTACLE_TYPES.items():
        for field in fields:
            schema = field.kind.schema
            schema = schema.get("items", schema) if schema.get("type") == "array" else schema
            for keyword in ("minimum", "exclusiveMinimum", "maximum"):
                if keyword in schema:
                    found.append((kind, field.name, keyword, schema[keyword]))
    return found


#: The fewest fields of each obstacle type.
MINIMAL: dict[str, dict[str, Any]] = {
    "sphere": SPHERE,
    "box": {"type": "box", "pose": POSE, "size": [0.1, 0.2, 0.3]},
    "capsule": {"type": "capsule", "pose": POSE, "radius": 0.1, "length": 0.2},
    "cylinder": {"type": "cylinder", "pose": POSE, "radius": 0.1, "length": 0.2},
    "halfspace": {"type": "halfspace", "normal": [0.0, 0.0, 1.0], "offset": 0.0},
}

BOUNDS = obstacle_bounds()


def test_the_obstacle_declarations_have_their_bounds():
    assert {(k, f) for k, f, *_ in BOUNDS} == {
        ("sphere", "radius"),
        ("box", "size"),
        ("capsule", "radius"),
        ("capsule", "length"),
        ("cylinder", "radius"),
        ("cylinder", "length"),
    }


@pytest.mark.parametrize(("kind", "name", "keyword", "bound"), BOUNDS)
def test_the_schema_and_the_obstacle_draw_a_bound_at_the_same_place(kind, name, keyword, bound):
    delta = 1e-9
    exclusive = keyword.startswith("exclusive")
    values = [(bound + delta, True), (bound - delta, False)]
    if not exclusive:
        values.append((bound, True))
    for value, accepted in values:
        entry = {**MINIMAL[kind], name: [0.1, value, 0.1] if name == "size" else value}
        body = {"q": [0.0] * 7, "obstacles": [entry]}
        assert schema_accepts("distances.request", body) is accepted, body
        if accepted:
            parse_obstacles(PANDA, [entry])
        else:
            with pytest.raises(InvalidInput) as info:
                parse_obstacles(PANDA, [entry])
            assert info.value.field == f"obstacles[0].{name}"


# -- the cache -------------------------------------------------------------------------------


def test_the_cache_reads_a_repeated_scene_once_and_keys_on_values_and_types():
    cache = ObstacleCache(capacity=2)
    scene = [obstacle_to_json(o) for o in SCENE]
    first = cache.parse(PANDA, scene)
    assert first == SCENE
    # The same values in another key order, decoded anew: one entry, the same tuple.
    again = json.loads(json.dumps([dict(reversed(list(o.items()))) for o in scene]))
    assert cache.parse(PANDA, again) is first
    assert len(cache) == 1
    # 1 and 1.0 are two keys that read alike.
    ints = [{"type": "halfspace", "normal": [0, 0, 1], "offset": 0}]
    floats = [{"type": "halfspace", "normal": [0.0, 0.0, 1.0], "offset": 0.0}]
    assert cache.parse(PANDA, ints) == cache.parse(PANDA, floats)
    assert len(cache) == 2
    # The least recently used goes: the scene, not the floats just read.
    assert cache.parse(PANDA, [SPHERE]) == (Sphere((0.5, 0.0, 0.5), 0.1),)
    assert len(cache) == 2
    assert cache.parse(PANDA, scene) is not first
    # A list that is no JSON (a caller's numpy array) is read, and not kept.
    center = np.array([0.5, 0.0, 0.5])
    assert cache.parse(PANDA, [{**SPHERE, "center": center}]) == (Sphere(center, 0.1),)
    assert len(cache) == 2
    # A refused list is not kept: refused again, with the same error.
    bad = [{**SPHERE, "radius": 0}]
    for _ in range(2):
        with pytest.raises(InvalidInput, match=r"^obstacles\[0\]\.radius"):
            cache.parse(PANDA, bad)
    assert len(cache) == 2


# -- the endpoint in process -----------------------------------------------------------------


@pytest.fixture(scope="module")
def dispatcher() -> Dispatcher:
    return Dispatcher([load("panda"), load("ur5", backend="mujoco")], tag="test")


def call(dispatcher: Dispatcher, robot: str, body: Any) -> tuple[bool, dict]:
    reply = dispatcher.handle(robot, "distances", json.dumps(body).encode())
    return reply.ok, json.loads(reply.payload)


@pytest.mark.parametrize(
    ("name", "backend"), [("panda", "pinocchio"), ("ur5", "pinocchio"), ("ur5", "mujoco")]
)
def test_distances_equal_the_library_on_both_backends(name, backend, rng):
    # A fresh robot on each side, asked the same in the same order: the same history.
    dispatcher = Dispatcher([load(name, backend=backend)])
    reference = load(name, backend=backend)
    scene = [obstacle_to_json(o) for o in SCENE]
    for _ in range(3):
        q = reference.random(rng)
        for options in ({}, {"self_collision": False}, {"max_distance": 0.3}):
            body = {"q": q.tolist(), "obstacles": scene, **options}
            validate("distances.request", body)
            ok, reply = call(dispatcher, name, body)
            assert ok, reply
            validate("distances.reply", reply)
            expected = reference.distances(q, SCENE, **options)
            assert reply == json.loads(json.dumps(distances_to_json(expected)))
            read = DistancesReply.from_json(reply)
            assert_same_pairs(read.pairs, expected, exact=True)
            least = min(expected, key=lambda p: p.distance)
            assert read.min_distance == least.distance
            assert read.closest_pair is not None and read.closest_pair.b == least.b
            if "self_collision" in options:
                assert {p.b for p in read.pairs} <= {
                    "ball",
                    "crate",
                    "obstacles[2]",
                    "post",
                    "floor",
                }
            if "max_distance" in options:
                assert all(p.distance <= 0.3 for p in read.pairs)


def test_no_pair_is_a_null_minimum(dispatcher, panda):
    ok, reply = call(dispatcher, "panda", {"q": panda.middle().tolist(), "self_collision": False})
    assert ok
    validate("distances.reply", reply)
    assert reply == {"min_distance": None, "closest_pair": None, "pairs": []}
    read = DistancesReply.from_json(reply)
    assert read.min_distance == np.inf and read.closest_pair is None and read.pairs == ()


def test_a_repeated_scene_is_read_once_and_answers_alike(panda, rng):
    dispatcher = Dispatcher([load("panda")])
    cache = dispatcher._served["panda"].obstacles
    scene = [obstacle_to_json(o) for o in SCENE]
    q = panda.random(rng)
    replies = [call(dispatcher, "panda", {"q": q.tolist(), "obstacles": scene}) for _ in range(3)]
    assert len(cache) == 1
    reference = load("panda")
    for ok, reply in replies:  # as a robot given the scene's obstacles three times
        assert ok
        expected = distances_to_json(reference.distances(q, SCENE))
        assert reply == json.loads(json.dumps(expected))


@pytest.mark.parametrize(
    ("change", "field", "message"),
    [
        ({"q": [0.0] * 3}, "q", "q: expected 7 finite floats, got list of length 3"),
        ({"self_collision": 1}, "self_collision", "self_collision: expected true or false"),
        ({"max_distance": "far"}, "max_distance", "max_distance: expected a finite number [m]"),
        ({"obstacles": [{**SPHERE, "radius": 0}]}, "obstacles[0].radius", "obstacles[0].radius"),
        ({"obstacle": []}, "obstacle", "obstacle: expected no such field"),
    ],
)
def test_bad_distances_requests_name_the_field(dispatcher, panda, change, field, message):
    ok, reply = call(dispatcher, "panda", {"q": panda.middle().tolist(), **change})
    assert not ok
    validate("error", reply)
    assert reply["error"]["code"] == "invalid_request"
    assert reply["error"]["field"] == field
    assert reply["error"]["message"].startswith(message), reply["error"]["message"]


# -- over zenoh ------------------------------------------------------------------------------

worker = worker_fixture("--robot", "panda", "--robot", "ur5")
client = client_fixture()
session = session_fixture()


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_the_client_gets_the_librarys_pairs(client, session, name, rng):
    robot = load(name)
    for _ in range(3):
        q = robot.random(rng)
        reply = client.distances(name, q, SCENE)
        expected = robot.distances(q, SCENE)
        assert_same_pairs(reply.pairs, expected)
        assert reply.min_distance == pytest.approx(min(p.distance for p in expected), abs=2e-6)
        ok, body = only_reply(session, f"qpik/{name}/distances", {"q": q.tolist()})
        assert ok
        validate("distances.reply", body)
        assert_same_pairs(DistancesReply.from_json(body).pairs, robot.distances(q))
    reply = client.distances(name, q, SCENE, self_collision=False, max_distance=np.inf)
    assert_same_pairs(reply.pairs, robot.distances(q, SCENE, self_collision=False))
    reply = client.distances(name, q, [obstacle_to_json(SCENE[0])], max_distance=0.2)
    assert_same_pairs(reply.pairs, robot.distances(q, SCENE[:1], max_distance=0.2))


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_info_lists_the_collision_model(client, name):
    robot = load(name)
    info = client.info(name)
    validate("info.reply", info)
    shapes = robot.collision_shapes()
    assert info["collision"]["shapes"] == [
        {"link": s.link, "kind": s.kind, "size": list(s.size)} for s in shapes
    ]
    counts = robot.collision_pair_counts()
    assert info["collision"]["pairs"] == counts._asdict()
    # The checked pairs are those distances reports, which the shapes' links make up.
    pairs = robot.distances(robot.middle())
    assert counts.checked == len(pairs) > 0
    assert {p.a for p in pairs} | {p.b for p in pairs} <= {s.link for s in shapes}
    links = len({s.link for s in shapes})
    assert counts.checked + counts.adjacent + counts.disabled == links * (links - 1) // 2
    assert [r["collision"] for r in client.robots() if r["name"] == name] == [info["collision"]]


def test_bad_inputs_get_one_typed_error_and_the_worker_goes_on(client, session, worker, panda):
    q = panda.middle().tolist()
    bad = {"q": q, "obstacles": [SPHERE, {"type": "box", "pose": POSE, "size": [1, 1]}]}
    ok, reply = only_reply(session, "qpik/panda/distances", {**bad, "id": "bad-box"})
    assert not ok
    validate("error", reply)
    assert reply == {
        "error": {
            "code": "invalid_request",
            "message": "obstacles[1].size: expected 3 finite floats, got list of length 2",
            "field": "obstacles[1].size",
        },
        "id": "bad-box",
    }
    with pytest.raises(InvalidInput, match=r"^obstacles\[0\]\.radius: expected a finite length"):
        client.distances("panda", q, [{**SPHERE, "radius": -1}])
    with pytest.raises(InvalidInput, match=r"^obstacles: expected a sequence of obstacles"):
        client.distances("panda", q, SCENE[0])
    assert worker.process.poll() is None
    assert_same_pairs(client.distances("panda", q, SCENE).pairs, panda.distances(q, SCENE))


def test_cli_distances(worker, tmp_path, ur5):
    connect = ["--connect", worker.endpoint]
    q = ur5.middle()
    scene = json.dumps([obstacle_to_json(o) for o in SCENE])
    expected = ur5.distances(q, SCENE, self_collision=False)
    path = tmp_path / "scene.json"
    path.write_text(scene)
    for source, stdin in ((scene, None), (str(path), None), ("-", scene)):
        result = run_cli(
            "distances", "ur5", "--q", *map(str, q), "--obstacles", source,
            "--no-self-collision", *connect, stdin=stdin,
        )  # fmt: skip
        assert result.returncode == 0, result.stderr
        assert_same_pairs(DistancesReply.from_json(json.loads(result.stdout)).pairs, expected)
    result = run_cli("distances", "ur5", "--q", *map(str, q), "--max-distance", "0.1", *connect)
    assert result.returncode == 0, result.stderr
    assert_same_pairs(
        DistancesReply.from_json(json.loads(result.stdout)).pairs,
        ur5.distances(q, max_distance=0.1),
    )
    result = run_cli(
        "distances", "ur5", "--q", *map(str, q), "--obstacles", '[{"type": "sphere"}]', *connect
    )
    assert result.returncode == 1
    assert result.stderr.strip() == (
        "qpik distances: invalid_request: obstacles[0].center: expected this required field, "
        "got nothing"
    )
