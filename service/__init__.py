"""The zenoh service: protocol, worker, client and command line."""

from .client import Client, JacobianReply
from .dispatcher import Dispatcher, Reply
from .worker import Worker

__all__ = [
    "Client",
    "Dispatcher",
    "JacobianReply",
    "Reply",
    "Worker",
]
