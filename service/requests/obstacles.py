"""Obstacles on the wire: a list of typed primitives, read into :mod:`qpik.robots.obstacles`.

Each entry is an object with a ``type`` and the fields of its library class,
in the base frame [m]; ``pose`` is the protocol's pose (``{"position",
"orientation"}`` or ``{"matrix"}``), ``name`` optional everywhere (an unnamed
obstacle is ``obstacles[i]`` in the replies):

* ``{"type": "sphere", "center": [3], "radius"}``;
* ``{"type": "box", "pose", "size": [3]}``, ``size`` the full edge lengths;
* ``{"type": "capsule" | "cylinder", "pose", "radius", "length"}``, axis along
  the pose's z, ``length`` that of the cylindrical part (0 allowed for a capsule);
* ``{"type": "halfspace", "normal": [3], "offset"}``, the solid side
  ``normal . x <= offset``.

The fields are declared once (:data:`OBSTACLE_TYPES`, read by the parser and by
the schema); the values go to the library's constructors, whose errors are
renamed ``obstacles[i].<field>`` so that a network client and a library user
get the one message. An :class:`ObstacleCache` keeps the obstacle sets it read
by their JSON text, so a client that sends the same scene at every tick pays
for reading it once.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Any

import orjson
from qpik.robots import Box, Capsule, Cylinder, HalfSpace, Obstacle, Robot, Sphere
from qpik.robots.errors import InvalidInput

from ..codec import pose_from_json
from .fields import (
    Field,
    Fields,
    Kind,
    Schema,
    number_schema,
    of_type,
    optional,
    passed_on,
    ref,
    string,
)

#: Most obstacles one request may hold.
MAX_OBSTACLES = 256

#: Most obstacle sets an :class:`ObstacleCache` keeps.
OBSTACLE_CACHE_SIZE = 64


def _numbers(schema: Schema) -> Kind:
    """JSON numbers that the obstacle's constructor checks (the schema states its rule)."""
    return passed_on(schema, numbers=True)


#: A pose, read by :func:`~qpik.service.codec.pose_from_json` into a 4x4 transform.
_POSE = Kind(lambda robot, value, at: pose_from_json(value, at), ref("pose"))

_POSITIVE_LENGTH = _numbers({**number_schema(exclusive_minimum=0), "description": "[m]."})


def _obstacle_fields(kind: str, *own: Field) -> Fields:
    """An obstacle type's fields: ``type``, ``name``, then its own."""
    return Fields(
        (
            Field("type", passed_on({"const": kind}), required=True),
            Field(
                "name",
                optional(string("an obstacle name")),
                description="Its name in the replies (absent: obstacles[i]).",
            ),
            *own,
        )
    )


def _axial(kind: str, length: Schema) -> Fields:
    return _obstacle_fields(
        kind,
        Field("pose", _POSE, required=True, description="Axis along its z [m]."),
        Field("radius", _POSITIVE_LENGTH, required=True),
        Field(
            "length",
            _numbers({**length, "description": "Of the cylindrical part [m]."}),
            required=True,
        ),
    )


#: Per wire ``type``: the library class and the fields its constructor takes.
OBSTACLE_TYPES: dict[str, tuple[type[Obstacle], Fields]] = {
    "sphere": (
        Sphere,
        _obstacle_fields(
            "sphere",
            Field("center", _numbers(ref("vector3")), required=True, description="[m]."),
            Field("radius", _POSITIVE_LENGTH, required=True),
        ),
    ),
    "box": (
        Box,
        _obstacle_fields(
            "box",
            Field("pose", _POSE, required=True, description="Its centre and axes [m]."),
            Field(
                "size",
                _numbers(
                    {
                        "description": "Full edge lengths along the pose's axes [m].",
                        "type": "array",
                        "items": number_schema(exclusive_minimum=0),
                        "minItems": 3,
                        "maxItems": 3,
                    }
                ),
                required=True,
            ),
        ),
    ),
    "capsule": (Capsule, _axial("capsule", number_schema(minimum=0))),
    "cylinder": (Cylinder, _axial("cylinder", number_schema(exclusive_minimum=0))),
    "halfspace": (
        HalfSpace,
        _obstacle_fields(
            "halfspace",
            Field(
                "normal",
                _numbers(ref("vector3")),
                required=True,
                description="Unit outward normal, to 1e-9 (not normalised for you).",
            ),
            Field(
                "offset",
                _numbers(number_schema()),
                required=True,
                description="The solid side is normal . x <= offset [m].",
            ),
        ),
    ),
}


def parse_obstacle(robot: Robot, value: Any, at: str) -> Obstacle:
    """Return the library obstacle of one wire entry at ``at`` (``obstacles[2]``).

    Raises:
        InvalidInput: Not an obstacle object, an unknown ``type``, a missing or
            unknown field, or a value its class refuses, named ``<at>.<field>``.
    """
    cls, fields = of_type(OBSTACLE_TYPES, value, at, "an obstacle")
    values = fields.read(robot, value, at)
    del values["type"]
    try:
        return cls(**values)
    except InvalidInput as exc:
        raise InvalidInput(f"{at}.{exc.field}", exc.expected, exc.got) from exc


def parse_obstacles(robot: Robot, value: Any, at: str = "obstacles") -> tuple[Obstacle, ...]:
    """Return the obstacles of a request's list (at most :data:`MAX_OBSTACLES`).

    Raises:
        InvalidInput: Not a list, too long, a malformed entry (named
            ``obstacles[i].<field>``), or a ``name`` that a second obstacle or a
            frame of the robot has: the replies name pairs by it.
    """
    if not isinstance(value, list) or len(value) > MAX_OBSTACLES:
        raise InvalidInput(
            at,
            f"a list of at most {MAX_OBSTACLES} obstacle objects",
            f"list of length {len(value)}" if isinstance(value, list) else type(value).__name__,
        )
    obstacles = tuple(parse_obstacle(robot, entry, f"{at}[{i}]") for i, entry in enumerate(value))
    names: dict[str, int] = {}
    for index, obstacle in enumerate(obstacles):
        if obstacle.name is None:
            continue
        if obstacle.name in robot.frames:  # CollisionLimit's rule, for every endpoint alike
            raise InvalidInput(
                f"{at}[{index}].name", "a name that no frame of the robot has", obstacle.name
            )
        if obstacle.name in names:
            raise InvalidInput(
                f"{at}[{index}].name",
                f"a name that {at}[{names[obstacle.name]}] does not have",
                repr(obstacle.name),
            )
        names[obstacle.name] = index
    return obstacles


class ObstacleCache:
    """The obstacle sets read for earlier requests, by the JSON text of their list.

    A client that avoids obstacles sends its scene with every request; reading it
    (the poses' quaternions, every constructor's checks) costs tens of
    microseconds an obstacle. The key is the list's JSON with sorted keys, so two
    lists are one entry exactly when they hold the same values with the same JSON
    types (``1`` and ``1.0`` are two entries, read alike). Only lists read without
    an error are kept, so a hit stands for a list that passed every check; an
    obstacle is frozen, so sharing one between requests changes no answer.
    Requests stay self-contained: a miss reads the list as if the cache did not exist.

    Not thread-safe: a robot's cache is used under its lock.

    Args:
        capacity: Most sets kept; the least recently used goes when a new one comes.
    """

    def __init__(self, capacity: int = OBSTACLE_CACHE_SIZE) -> None:
        self.capacity = capacity
        self._sets: OrderedDict[bytes, tuple[Obstacle, ...]] = OrderedDict()

    def __len__(self) -> int:
        return len(self._sets)

    def parse(self, robot: Robot, value: Any, at: str = "obstacles") -> tuple[Obstacle, ...]:
        """Return :func:`parse_obstacles` of ``value``, from the cache when it has it."""
        if type(value) is not list or not value:
            return parse_obstacles(robot, value, at)
        try:
            key = orjson.dumps(value, option=orjson.OPT_SORT_KEYS)
        except orjson.JSONEncodeError:  # not JSON (a caller's numpy array): read, not kept
            return parse_obstacles(robot, value, at)
        found = self._sets.get(key)
        if found is not None:
            self._sets.move_to_end(key)
            return found
        obstacles = parse_obstacles(robot, value, at)
        self._sets[key] = obstacles
        if len(self._sets) > self.capacity:
            self._sets.popitem(last=False)
        return obstacles


def request_obstacles(
    robot: Robot, body: dict[str, Any], cache: ObstacleCache | None
) -> tuple[Obstacle, ...]:
    """Return a request's ``obstacles`` (none when absent), through ``cache`` unless None."""
    value = body.get("obstacles")
    if value is None and "obstacles" not in body:
        return ()
    return parse_obstacles(robot, value) if cache is None else cache.parse(robot, value)


#: One obstacle, of any type.
OBSTACLE = Kind(
    parse_obstacle,
    {"oneOf": [fields.object_schema(request=False) for _, fields in OBSTACLE_TYPES.values()]},
    name="obstacle",
    fields=tuple(fields for _, fields in OBSTACLE_TYPES.values()),
)

#: A list of obstacles (the request field ``obstacles``), read into a tuple.
OBSTACLES = Kind(
    parse_obstacles,
    {"type": "array", "items": ref("obstacle"), "maxItems": MAX_OBSTACLES},
    items=OBSTACLE,
)


def obstacle_to_json(obstacle: Obstacle) -> dict[str, Any]:
    """Return the wire form of a library obstacle (a pose as its exact ``{"matrix"}``).

    Raises:
        InvalidInput: Not one of the obstacle types.
    """
    body: dict[str, Any]
    if isinstance(obstacle, Sphere):
        body = {"type": "sphere", "center": list(obstacle.center), "radius": obstacle.radius}
    elif isinstance(obstacle, Box):
        body = {"type": "box", "pose": _matrix(obstacle.pose), "size": list(obstacle.size)}
    elif isinstance(obstacle, (Capsule, Cylinder)):
        body = {
            "type": "capsule" if isinstance(obstacle, Capsule) else "cylinder",
            "pose": _matrix(obstacle.pose),
            "radius": obstacle.radius,
            "length": obstacle.length,
        }
    elif isinstance(obstacle, HalfSpace):
        body = {"type": "halfspace", "normal": list(obstacle.normal), "offset": obstacle.offset}
    else:
        raise InvalidInput(
            "obstacles", "a Sphere, Box, Capsule, Cylinder or HalfSpace", type(obstacle).__name__
        )
    if obstacle.name is not None:
        body["name"] = obstacle.name
    return body


def _matrix(pose: tuple[tuple[float, ...], ...]) -> dict[str, Any]:
    return {"matrix": [list(row) for row in pose]}
