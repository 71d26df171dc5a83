"""The requests of the protocol, one module per endpoint: its typed request, its fields, its parser.

Each endpoint's fields are declared once (:mod:`.fields` is the vocabulary);
its parser reads the declaration to check a request, and
:mod:`qpik.service.schemas` reads it to write the request's JSON Schema.
"""

from typing import Any

from .distances import DISTANCES_FIELDS, DistancesRequest, parse_distances
from .fields import DEFAULT_TIMEOUT_MS, Field, Fields, Kind, request_timeout_ms
from .fk import FK_FIELDS, FkRequest, parse_fk
from .ik import IK_FIELDS, IkRequest, default_timeout_ms, parse_ik
from .info import EMPTY_FIELDS, parse_empty
from .jacobian import JACOBIAN_FIELDS, JacobianRequest, parse_jacobian
from .servo import SERVO_FIELDS, ServoRequest, parse_servo
from .statics import STATICS_FIELDS, StaticsRequest, parse_statics
from .step import STEP_FIELDS, StepRequest, parse_step

#: The fields of each endpoint's request, in the order of the protocol document.
REQUEST_FIELDS: dict[str, Fields] = {
    "robots": EMPTY_FIELDS,
    "info": EMPTY_FIELDS,
    "fk": FK_FIELDS,
    "jacobian": JACOBIAN_FIELDS,
    "statics": STATICS_FIELDS,
    "distances": DISTANCES_FIELDS,
    "step": STEP_FIELDS,
    "ik": IK_FIELDS,
    "servo": SERVO_FIELDS,
}


def default_deadline_ms(endpoint: str, body: dict[str, Any]) -> float:
    """The deadline [ms] of a request without ``timeout_ms``: ``ik``'s per target, else 1 s."""
    return default_timeout_ms(body) if endpoint == "ik" else DEFAULT_TIMEOUT_MS


def deadline_ms(endpoint: str, body: dict[str, Any]) -> float:
    """The request's deadline [ms] after its arrival: its ``timeout_ms``, or the default.

    Raises:
        InvalidInput: ``timeout_ms`` is not a number in (0, 60000].
    """
    return request_timeout_ms(body, default_deadline_ms(endpoint, body))


__all__ = [
    "DistancesRequest",
    "Field",
    "Fields",
    "FkRequest",
    "IkRequest",
    "JacobianRequest",
    "Kind",
    "REQUEST_FIELDS",
    "ServoRequest",
    "StaticsRequest",
    "StepRequest",
    "deadline_ms",
    "default_deadline_ms",
    "parse_distances",
    "parse_empty",
    "parse_fk",
    "parse_ik",
    "parse_jacobian",
    "parse_servo",
    "parse_statics",
    "parse_step",
]
