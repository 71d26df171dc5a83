"""The vocabulary requests are declared in: one declaration read by the parser and the schemas.

A request is a :class:`Fields`, a tuple of :class:`Field`; each field has a
:class:`Kind`, which both checks a JSON value (raising the library's errors,
naming the field as the error replies do) and states the value's JSON Schema,
the two made from the same numbers (a range's bounds, a list's lengths, an
enum's values). :mod:`qpik.service.schemas` reads the same declarations, so a
rule changed here changes the check, the schema and ``docs/protocol.md``
together.

A field absent from a request stands for its ``default``, which goes through
the same check as a given value (``null`` is not absent: it is checked as
given, and the kinds that take it say so).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, TypeVar

import numpy as np
from qpik.robots import Robot
from qpik.robots.errors import InvalidInput
from qpik.robots.validation import as_vector

from ..codec import check_numbers, finite_floats

Schema = dict[str, Any]

#: A check: ``(robot, value, field) -> typed value``, raising an error that names ``field``.
Check = Callable[[Robot, Any, str], Any]

#: Where the shared definitions (a kind's ``name``) live, as ``<COMMON_ID>#/$defs/<name>``.
COMMON_ID = "urn:qpik:common"


def ref(name: str) -> Schema:
    """The schema that refers to the shared definition ``name``."""
    return {"$ref": f"{COMMON_ID}#/$defs/{name}"}


@dataclass(frozen=True)
class Kind:
    """What a field's value may be: its check and its JSON Schema.

    Attributes:
        check: ``(robot, value, field)`` -> the typed value.
        schema: The value's JSON Schema.
        name: The shared definition it is published as (``$defs/<name>``), or empty:
            written out where it is used.
        fields: An object's fields (one), or those of each object it may be (several).
        items: A list's entries' kind, else None.
        robot_default: Whether what an absent value reads as depends on the robot (a
            frame's: the robot's tip frame).
    """

    check: Check
    schema: Schema
    name: str = ""
    fields: tuple[Fields, ...] = ()
    items: Kind | None = None
    robot_default: bool = False

    def schema_ref(self) -> Schema:
        """The schema where the kind is used: a reference to its definition, or itself."""
        return ref(self.name) if self.name else self.schema


#: The ``absent`` of a field checked at each request when absent: its default is read with
#: the robot (a frame's is the tip frame), or it is required (then never absent when read).
_AT_READ = object()


@dataclass(frozen=True)
class Field:
    """One field of a request or of an object inside one.

    Attributes:
        name: The JSON key.
        kind: What its value may be.
        required: Whether a request without it is refused.
        default: The JSON value an absent field stands for (checked like a given one).
        description: One line for the schema.
        absent: What an absent optional field reads as, checked once here (a default
            that fails its own check fails at import); ``_AT_READ`` where that depends on
            the robot, or for a required field.
    """

    name: str
    kind: Kind
    required: bool = False
    default: Any = None
    description: str = ""
    absent: Any = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        absent = _AT_READ
        if not (self.required or self.kind.robot_default):
            absent = self.kind.check(None, self.default, self.name)  # type: ignore[arg-type]
        object.__setattr__(self, "absent", absent)

    def schema(self) -> Schema:
        """The field's property schema: its kind's, with its description and default."""
        schema = self.kind.schema_ref()
        if self.description:
            schema = {"description": self.description, **schema}
        if self.default is not None:
            schema = {**schema, "default": self.default}
        return schema


#: Fields every request may carry at its top level, beside its endpoint's own; read by the
#: dispatcher (:func:`request_id`, :func:`request_timeout_ms`), not by the endpoints' parsers.
COMMON_FIELDS = ("id", "timeout_ms")


@dataclass(frozen=True)
class Fields:
    """The fields of a request, or of an object inside one (in the schema's order).

    Attributes:
        fields: The fields.
        one_of: Names of which exactly one must be given (empty: no such rule); the
            endpoint's parser checks it, in its own words, and the schema states it
            as ``oneOf``.
    """

    fields: tuple[Field, ...]
    one_of: tuple[str, ...] = ()
    names: tuple[str, ...] = field(init=False, repr=False, compare=False)
    required: tuple[str, ...] = field(init=False, repr=False, compare=False)
    _checks: dict[str, Check] = field(init=False, repr=False, compare=False)
    _absent: dict[str, Any] = field(init=False, repr=False, compare=False)
    _at_read: tuple[tuple[str, Check, Any], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "names", tuple(f.name for f in self.fields))
        object.__setattr__(self, "required", tuple(f.name for f in self.fields if f.required))
        # What read() needs, unpacked once: on the step path a walk over every declared
        # field costs as much as the checks of the given ones, so read() copies the absent
        # options' pre-checked values and checks only the fields the request gives.
        object.__setattr__(self, "_checks", {f.name: f.kind.check for f in self.fields})
        absent = {f.name: f.absent for f in self.fields if f.absent is not _AT_READ}
        object.__setattr__(self, "_absent", absent)
        at_read = tuple(
            (f.name, f.kind.check, f.default)
            for f in self.fields
            if f.absent is _AT_READ and not f.required
        )
        object.__setattr__(self, "_at_read", at_read)

    def read(
        self, robot: Robot, body: dict[str, Any], at: str = "", skip: tuple[str, ...] = ()
    ) -> dict[str, Any]:
        """Check ``body`` field by field, in its own order; return each field's typed value.

        Args:
            robot: The robot the request is for.
            body: The request (``at`` empty) or an object inside one.
            at: Where ``body`` is in the request (``"wrench"``); empty for the request.
            skip: Fields the caller reads itself, with what the kind's check cannot
                take (``step``'s tasks and obstacles, with the robot's caches); not in
                the result.

        Raises:
            InvalidInput: A missing required field, an unknown one, or a bad value,
                named by its path (``wrench.force``).
        """
        check_fields(body, self.names, self.required, at)
        values = self._absent.copy()
        checks = self._checks
        for name, value in body.items():  # in the request's order
            check = checks.get(name)
            if check is not None and name not in skip:  # None: a common field, the dispatcher's
                values[name] = check(robot, value, f"{at}.{name}" if at else name)
        for name, check, default in self._at_read:
            if name not in body:
                values[name] = check(robot, default, f"{at}.{name}" if at else name)
        return values

    def __iter__(self) -> Iterator[Field]:
        return iter(self.fields)

    def object_schema(self, *, request: bool) -> Schema:
        """This object's JSON Schema; a request's also admits ``timeout_ms`` and ``id``."""
        properties = {f.name: f.schema() for f in self}
        if request:
            properties.update({"timeout_ms": ref("timeout_ms"), "id": ref("id")})
        schema: Schema = {
            "type": "object",
            "properties": properties,
            "required": list(self.required),
            "additionalProperties": False,
        }
        if self.one_of:
            schema["oneOf"] = [{"required": [name]} for name in self.one_of]
        return schema

    def kinds(self) -> list[Kind]:
        """Every kind used, at any depth (for the shared definitions)."""
        found: list[Kind] = []
        stack = [f.kind for f in self]
        while stack:
            kind = stack.pop(0)
            found.append(kind)
            for fields in kind.fields:
                stack.extend(f.kind for f in fields)
            if kind.items is not None:
                stack.append(kind.items)
        return found


def check_fields(
    body: dict[str, Any], allowed: tuple[str, ...], required: tuple[str, ...], field: str = ""
) -> None:
    """Refuse a missing required field or a field outside ``allowed``.

    Raises:
        InvalidInput: Naming the first missing or unknown field.
    """
    prefix = f"{field}." if field else ""
    for name in required:
        if name not in body:
            raise InvalidInput(f"{prefix}{name}", "this required field", "nothing")
    # A nested object (a task, a wrench, ...) takes only its own fields.
    common = () if field else COMMON_FIELDS
    for name in body:  # the common case, no unknown field, without building sets
        if name not in allowed and name not in common:
            break
    else:
        return
    unknown = sorted(set(body) - set(allowed) - set(common))
    if unknown:
        name = unknown[0]
        # A key that cannot be read as a path step (empty, spaces, dots...) is quoted.
        at = f"{prefix}{name}" if name.isidentifier() else f"{field}[{json.dumps(name)}]"
        raise InvalidInput(at, f"no such field; known fields are {sorted(allowed)}")


_Entry = TypeVar("_Entry")


def of_type(types: Mapping[str, _Entry], value: Any, at: str, noun: str) -> _Entry:
    """Return what ``types`` holds for the ``type`` of the object ``value`` (a task, an obstacle).

    Args:
        types: By the protocol's ``type``, what the caller builds such an object with.
        value: The object.
        at: Where it is in the request (``tasks[2]``).
        noun: What it is in words, with its article (``"a task"``).

    Raises:
        InvalidInput: ``value`` is not an object (named ``<at>``), or its ``type`` is
            not one of ``types`` (``<at>.type``).
    """
    if not isinstance(value, dict):
        raise InvalidInput(at, f'{noun} object {{"type", ...}}', type(value).__name__)
    kind = value.get("type")
    entry = types.get(kind) if isinstance(kind, str) else None
    if entry is None:
        raise InvalidInput(f"{at}.type", f"one of {list(types)}", repr(kind))
    return entry


# -- kinds -----------------------------------------------------------------------------------


def _range_text(
    minimum: float | None, exclusive_minimum: float | None, maximum: float | None, unit: str
) -> str:
    """``a number in (0, 60000] [ms]``, ``a finite number > 0``: the range in words."""
    suffix = f" [{unit}]" if unit else ""
    low = exclusive_minimum if exclusive_minimum is not None else minimum
    if maximum is not None and low is not None:
        bracket = "(" if exclusive_minimum is not None else "["
        return f"a number in {bracket}{low:g}, {maximum:g}]{suffix}"
    if low is not None:
        sign = ">" if exclusive_minimum is not None else ">="
        return f"a finite number {sign} {low:g}{suffix}"
    if maximum is not None:
        return f"a finite number <= {maximum:g}{suffix}"
    return f"a finite number{suffix}"


def number(
    *,
    minimum: float | None = None,
    exclusive_minimum: float | None = None,
    maximum: float | None = None,
    unit: str = "",
    name: str = "",
    description: str = "",
) -> Kind:
    """A JSON number in a range, checked and published with the same bounds; read as a float."""
    expected = _range_text(minimum, exclusive_minimum, maximum, unit)
    schema: Schema = {"description": description} if description else {}
    schema.update(number_schema(minimum, exclusive_minimum, maximum))
    low = -np.inf if minimum is None else minimum
    above = -np.inf if exclusive_minimum is None else exclusive_minimum
    high = np.inf if maximum is None else maximum

    def check(robot: Robot, value: Any, at: str) -> float:
        if type(value) is not float and (type(value) is not int):  # not a bool either
            raise InvalidInput(at, expected, repr(value))
        number = float(value)
        if not (low <= number <= high and number > above):  # also refuses NaN and infinities
            raise InvalidInput(at, expected, repr(value))
        return number

    return Kind(check, schema, name)


def number_schema(
    minimum: float | None = None,
    exclusive_minimum: float | None = None,
    maximum: float | None = None,
    kind: str = "number",
) -> Schema:
    """The JSON Schema of a ``kind`` (``number`` or ``integer``) in a range."""
    schema: Schema = {"type": kind}
    if minimum is not None:
        schema["minimum"] = minimum
    if exclusive_minimum is not None:
        schema["exclusiveMinimum"] = exclusive_minimum
    if maximum is not None:
        schema["maximum"] = maximum
    return schema


def _json_numbers(robot: Robot, value: Any, at: str) -> Any:
    return check_numbers(value, at)


def _as_given(robot: Robot, value: Any, at: str) -> Any:
    return value


def passed_on(schema: Schema, *, numbers: bool = False, name: str = "") -> Kind:
    """A value the library's own constructor checks (a task's gain, a limit's margin, ``dt``).

    The schema states the rule; the parser passes the value on for the library to
    check, so that a network client and a library user get its one error message. With
    ``numbers``, the parser first refuses a boolean or a string where JSON numbers
    belong (:func:`~qpik.service.codec.check_numbers`), which numpy would read as numbers.
    """
    return Kind(_json_numbers if numbers else _as_given, schema, name)


def checks_numbers(kind: Kind) -> bool:
    """Whether ``kind`` is a :func:`passed_on` of JSON numbers."""
    return kind.check is _json_numbers


def choice(values: Sequence[str], name: str = "") -> Kind:
    """One of a few strings."""
    options = tuple(values)
    expected = f"one of {list(options)}"

    def check(robot: Robot, value: Any, at: str) -> str:
        if not isinstance(value, str) or value not in options:
            raise InvalidInput(at, expected, repr(value))
        return value

    return Kind(check, {"enum": list(options)}, name)


def _boolean(robot: Robot, value: Any, at: str) -> bool:
    if not isinstance(value, bool):
        raise InvalidInput(at, "true or false", repr(value))
    return value


#: ``true`` or ``false``.
BOOLEAN = Kind(_boolean, {"type": "boolean"})


def optional(kind: Kind) -> Kind:
    """``kind``, or ``null`` (and absent, with no default), read as None."""
    inner = kind.check
    return replace(
        kind, check=lambda robot, value, at: None if value is None else inner(robot, value, at)
    )


def string(what: str) -> Kind:
    """A string, ``what`` in words (``"a solver name"``)."""
    expected = f"{what} (a string)"

    def check(robot: Robot, value: Any, at: str) -> str:
        if not isinstance(value, str):
            raise InvalidInput(at, expected, type(value).__name__)
        return value

    return Kind(check, {"type": "string"})


def configuration(robot: Robot, value: Any, field: str = "q") -> np.ndarray:
    """Return a configuration of ``robot``: ``dof`` finite JSON numbers [rad or m].

    Raises:
        InvalidInput: Wrong length, a NaN or infinity, or a boolean or string entry.
    """
    values = finite_floats(value, robot.dof)  # the common case, without numpy's checks
    if values is not None:
        return np.array(values)
    return robot.check_configuration(check_numbers(value, field), field)


#: A configuration of the robot, ``dof`` numbers [rad or m].
CONFIGURATION = Kind(configuration, ref("vector"))


def _joint_vector(robot: Robot, value: Any, at: str) -> np.ndarray:
    return as_vector(check_numbers(value, at), robot.dof, at)


#: ``dof`` numbers that are not a configuration (a velocity).
JOINT_VECTOR = Kind(_joint_vector, ref("vector"))


def _vector3(robot: Robot, value: Any, at: str) -> np.ndarray:
    return as_vector(check_numbers(value, at), 3, at)


#: Three numbers (a force, a torque).
VECTOR3 = Kind(_vector3, ref("vector3"))


def frame_name(robot: Robot, value: Any, field: str = "frame") -> str:
    """Return a frame of ``robot`` (None: its tip frame).

    Raises:
        InvalidInput: Not a string.
        UnknownFrame: The robot has no such frame.
    """
    if value is None:
        return robot.tip_frame
    if not isinstance(value, str):
        raise InvalidInput(field, "a frame name (a string)", type(value).__name__)
    robot.frame_id(value, field=field)
    return value


#: A frame of the robot (``null`` or absent: its tip frame).
FRAME = Kind(frame_name, {"type": "string"}, robot_default=True)


def obj(
    fields: Fields,
    expected: str,
    make: Callable[[dict[str, Any]], Any] = dict,
    name: str = "",
) -> Kind:
    """An object with ``fields``, read into ``make(values by name)``.

    Args:
        fields: Its fields.
        expected: What the error of a value that is not an object says it expected.
        make: What the checked values become.
        name: The shared definition it is published as, if any.
    """

    def check(robot: Robot, value: Any, at: str) -> Any:
        if not isinstance(value, dict):
            raise InvalidInput(at, expected, type(value).__name__)
        return make(fields.read(robot, value, at))

    return Kind(check, fields.object_schema(request=False), name, (fields,))


def array(item: Kind, *, min_items: int, max_items: int, noun: str) -> Kind:
    """A list of ``min_items`` to ``max_items`` values of kind ``item``, read as a tuple.

    Args:
        item: The kind of each entry, checked as ``<field>[<i>]``.
        min_items: Fewest entries.
        max_items: Most entries.
        noun: What an entry is in words (``"poses"``).
    """
    expected = f"a list of {min_items} to {max_items} {noun}"

    def check(robot: Robot, value: Any, at: str) -> tuple[Any, ...]:
        if not isinstance(value, list) or not min_items <= len(value) <= max_items:
            got = f"list of length {len(value)}" if isinstance(value, list) else None
            raise InvalidInput(at, expected, got or type(value).__name__)
        inner = item.check
        return tuple(inner(robot, v, f"{at}[{i}]") for i, v in enumerate(value))

    schema = {
        "type": "array",
        "items": item.schema_ref(),
        "minItems": min_items,
        "maxItems": max_items,
    }
    return Kind(check, schema, items=item)


# -- the fields every request may carry ------------------------------------------------------

#: Largest accepted request id (characters).
MAX_ID_LENGTH = 128

#: Deadline of a request that gives no ``timeout_ms`` [ms] (``ik`` has its own default).
DEFAULT_TIMEOUT_MS = 1000.0

#: Largest ``timeout_ms`` a request may ask for [ms].
MAX_TIMEOUT_MS = 60_000.0

#: ``timeout_ms``: the request's deadline, counted from its arrival at the worker.
TIMEOUT_MS = number(
    exclusive_minimum=0,
    maximum=MAX_TIMEOUT_MS,
    unit="ms",
    name="timeout_ms",
    description="Deadline of the request [ms], counted from its arrival at the worker.",
)

#: The shared definition of ``id``.
ID_SCHEMA: Schema = {
    "description": "Optional request id, echoed in the reply and in the worker log.",
    "type": ["string", "integer"],
    "maxLength": MAX_ID_LENGTH,
}


def request_id(body: dict[str, Any]) -> str | None:
    """Return the request's own ``"id"`` (a string or an integer), or None.

    Raises:
        InvalidInput: ``id`` is neither a string of at most 128 characters nor an integer.
    """
    value = body.get("id")
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (str, int)):
        raise InvalidInput("id", "a string or an integer", type(value).__name__)
    text = str(value)
    if len(text) > MAX_ID_LENGTH:
        raise InvalidInput("id", f"at most {MAX_ID_LENGTH} characters", f"{len(text)}")
    return text


def request_timeout_ms(body: dict[str, Any], default: float) -> float:
    """Return the request's ``timeout_ms`` [ms], or ``default`` when it has none.

    Raises:
        InvalidInput: Not a number in (0, :data:`MAX_TIMEOUT_MS`].
    """
    value = body.get("timeout_ms")
    if value is None:
        return default
    return TIMEOUT_MS.check(None, value, "timeout_ms")  # type: ignore[arg-type]
