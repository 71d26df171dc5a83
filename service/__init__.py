"""The zenoh service: protocol, worker, client and command line."""

from .client import Client
from .discovery import WorkerDirectory
from .dispatcher import Dispatcher, Reply
from .replies import IkReply, JacobianReply, PinvReply, StepReply
from .servo_client import Servo, ServoStatus, Setpoint
from .worker import Worker

__all__ = [
    "Client",
    "Dispatcher",
    "IkReply",
    "JacobianReply",
    "PinvReply",
    "Reply",
    "Servo",
    "ServoStatus",
    "Setpoint",
    "StepReply",
    "Worker",
    "WorkerDirectory",
]
