"""The requests of the protocol, one module per endpoint: its typed request, its fields, its parser.

Each endpoint's fields are declared once (:mod:`.fields` is the vocabulary);
its parser reads the declaration to check a request, and
:mod:`qpik.service.schemas` reads it to write the request's JSON Schema.
"""

from .fields import Field, Fields, Kind
from .fk import FK_FIELDS, FkRequest, parse_fk
from .ik import IK_FIELDS, IkRequest, parse_ik
from .info import EMPTY_FIELDS, parse_empty
from .jacobian import JACOBIAN_FIELDS, JacobianRequest, parse_jacobian
from .statics import STATICS_FIELDS, StaticsRequest, parse_statics
from .step import STEP_FIELDS, StepRequest, parse_step

#: The fields of each endpoint's request, in the order of the protocol document.
REQUEST_FIELDS: dict[str, Fields] = {
    "robots": EMPTY_FIELDS,
    "info": EMPTY_FIELDS,
    "fk": FK_FIELDS,
    "jacobian": JACOBIAN_FIELDS,
    "statics": STATICS_FIELDS,
    "step": STEP_FIELDS,
    "ik": IK_FIELDS,
}

__all__ = [
    "Field",
    "Fields",
    "FkRequest",
    "IkRequest",
    "JacobianRequest",
    "Kind",
    "REQUEST_FIELDS",
    "StaticsRequest",
    "StepRequest",
    "parse_empty",
    "parse_fk",
    "parse_ik",
    "parse_jacobian",
    "parse_statics",
    "parse_step",
]
