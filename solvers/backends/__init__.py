"""QP backends: DAQP, ProxQP and OSQP called directly; any other solver through qpsolvers."""

from .backend import Backend, BackendResult
from .daqp_backend import DaqpBackend
from .osqp_backend import OsqpBackend
from .proxqp_backend import ProxqpBackend
from .qpsolvers_backend import QpsolversBackend
from .registry import DEFAULT_SOLVER, available_solvers, make_backend, solver_name

__all__ = [
    "Backend",
    "BackendResult",
    "DEFAULT_SOLVER",
    "DaqpBackend",
    "OsqpBackend",
    "ProxqpBackend",
    "QpsolversBackend",
    "available_solvers",
    "make_backend",
    "solver_name",
]
