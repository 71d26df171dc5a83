"""Backend names: the three called directly, and every other solver through qpsolvers."""

from __future__ import annotations

from typing import Any

import qpsolvers

from ..errors import UnknownSolver
from .backend import Backend
from .daqp_backend import DaqpBackend
from .osqp_backend import OsqpBackend
from .proxqp_backend import ProxqpBackend
from .qpsolvers_backend import QpsolversBackend

#: Backends that qpik calls directly (persistent workspaces, warm starts).
DIRECT: dict[str, type[Backend]] = {
    "daqp": DaqpBackend,
    "osqp": OsqpBackend,
    "proxqp": ProxqpBackend,
}

#: Other spellings of the direct backends.
ALIASES = {"proxsuite": "proxqp"}

#: The default: the fastest backend in ``python -m bench step`` that passes every
#: backend test (see docs/formulation.md).
DEFAULT_SOLVER = "daqp"

_PREFIX = "qpsolvers:"


def available_solvers() -> tuple[str, ...]:
    """Return every name :func:`make_backend` accepts, sorted.

    The direct backends, their aliases, ``qpsolvers:<name>`` for each solver
    qpsolvers finds installed, and the bare ``<name>`` of those that are not
    also direct backends.
    """
    installed = list(qpsolvers.available_solvers)
    names = set(DIRECT) | set(ALIASES) | {_PREFIX + s for s in installed}
    names |= {s for s in installed if s not in DIRECT and s not in ALIASES}
    return tuple(sorted(names))


def solver_name(name: Any) -> str:
    """Return the name of the backend :func:`make_backend` makes for ``name``, without making it.

    Raises:
        UnknownSolver: The name is unknown or the solver is not installed.
    """
    if not isinstance(name, str):
        raise UnknownSolver(repr(name), available_solvers())
    key = ALIASES.get(name, name)
    if key in DIRECT:
        return key
    solver = key[len(_PREFIX) :] if key.startswith(_PREFIX) else key
    if solver in qpsolvers.available_solvers:
        return _PREFIX + solver  # QpsolversBackend's name
    raise UnknownSolver(name, available_solvers())


def make_backend(name: Any, **options: Any) -> Backend:
    """Return a new backend for solver ``name`` (see :func:`available_solvers`).

    Args:
        name: ``"daqp"``, ``"proxqp"`` (or ``"proxsuite"``), ``"osqp"``, another
            qpsolvers solver by name, or ``"qpsolvers:<name>"`` to force the
            qpsolvers path.
        **options: Solver settings (see each backend).

    Raises:
        UnknownSolver: The name is unknown or the solver is not installed.
    """
    resolved = solver_name(name)
    if resolved in DIRECT:
        return DIRECT[resolved](**options)
    return QpsolversBackend(resolved[len(_PREFIX) :], **options)
