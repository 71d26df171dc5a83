"""``Servo``: a client's end of a servo session (see :mod:`qpik.service.servo`).

:meth:`Client.servo <qpik.service.Client.servo>` opens the session and
returns a :class:`Servo`, which holds the session's liveliness token while it
is open, publishes commands and the measured state (latest wins: congestion
control DROP, express, real-time priority) and receives setpoints and
statuses, by callback or by iterator::

    with client.servo("panda", q, command="twist", rate_hz=500) as servo:
        servo.send_twist([0.05, 0, 0])
        for setpoint in servo.setpoints(timeout=1.0):
            robot.command(setpoint.q)

Closing it (the ``with`` block's end) sends a close request, then undeclares
everything; a client that goes away without closing loses its token, and the
worker closes the session then.
"""

from __future__ import annotations

import itertools
import logging
import queue
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from types import TracebackType
from typing import Any

import numpy as np
import zenoh
from qpik.robots.errors import InvalidInput
from qpik.robots.validation import as_vector

from .codec import check_numbers, decode, encode, pose_to_json
from .requests.servo import TWIST_FRAMES
from .session import serve

logger = logging.getLogger(__name__)

#: How often a client streaming one command re-sends it [s]: well within the default
#: command timeout (100 ms), so that the watchdog does not fire while the command stands.
RESEND_PERIOD = 0.02

#: Most setpoints :meth:`Servo.setpoints` keeps unread; older ones go first.
SETPOINT_BUFFER = 4096

JSON = zenoh.Encoding.APPLICATION_JSON


@dataclass(frozen=True)
class Setpoint:
    """One setpoint of a session.

    Attributes:
        tick: Index of its deadline (``t_0 + tick / rate_hz``); a gap is a missed tick.
        command_seq: The ``seq`` of the command it follows (None before the first).
        q: Joint positions [rad or m].
        velocity: Joint velocities [rad/s or m/s].
        status: The session's status at this tick.
        stamp: The worker's wall-clock time [s since 1970].
        future: The next setpoints ``(q, velocity)`` if the command stays (``horizon - 1``).
        received: When it arrived here (``time.perf_counter()`` [s]).
    """

    tick: int
    command_seq: int | None
    q: np.ndarray
    velocity: np.ndarray
    status: str
    stamp: float
    future: tuple[tuple[np.ndarray, np.ndarray], ...]
    received: float

    def to_json(self) -> dict[str, Any]:
        """The setpoint's wire form (``future`` only when it has one)."""
        body: dict[str, Any] = {
            "tick": self.tick,
            "command_seq": self.command_seq,
            "q": self.q.tolist(),
            "velocity": self.velocity.tolist(),
            "status": self.status,
            "stamp": self.stamp,
        }
        if self.future:
            body["future"] = [{"q": q.tolist(), "velocity": v.tolist()} for q, v in self.future]
        return body

    @classmethod
    def from_json(cls, body: dict[str, Any], received: float) -> Setpoint:
        """Read a setpoint message."""
        future = tuple(
            (np.array(entry["q"]), np.array(entry["velocity"])) for entry in body.get("future", ())
        )
        return cls(
            tick=body["tick"],
            command_seq=body["command_seq"],
            q=np.array(body["q"]),
            velocity=np.array(body["velocity"]),
            status=body["status"],
            stamp=body["stamp"],
            future=future,
            received=received,
        )


@dataclass(frozen=True)
class ServoStatus:
    """A status message of a session: a change of status, a refused message, or the end.

    Attributes:
        status: One of :data:`qpik.service.servo.STATUSES`.
        tick: The tick it happened at.
        command_seq: The last good command's ``seq`` (None before the first).
        key: Where a refused message came (``"command"`` or ``"state"``), else None.
        message: Why it was refused, else None.
        field: The field at fault, else None.
        reason: Why the session ended (``closed``), else None.
    """

    status: str
    tick: int
    command_seq: int | None
    key: str | None = None
    message: str | None = None
    field: str | None = None
    reason: str | None = None

    @classmethod
    def from_json(cls, body: dict[str, Any]) -> ServoStatus:
        """Read a status message."""
        return cls(
            status=body["status"],
            tick=body["tick"],
            command_seq=body["command_seq"],
            key=body.get("key"),
            message=body.get("message"),
            field=body.get("field"),
            reason=body.get("reason"),
        )


class Servo:
    """An open servo session, seen from the client (made by :meth:`Client.servo`).

    Args:
        session: The client's zenoh session.
        reply: The ``servo`` reply (its ``session``, ``keys``, ``rate_hz``, ``frame``).
        command: The session's kind of command.
        on_setpoint: Called with each :class:`Setpoint` on a thread of its own (besides
            the iterator's buffer).
        on_status: Called with each :class:`ServoStatus`, likewise.

    Attributes:
        name: The session's id.
        keys: Its keys, by name (``command``, ``state``, ``setpoint``, ``status``, ``client``).
        rate_hz: Its rate [Hz].
        frame: The frame its twists and poses move.
        statuses: Every status message received so far, in order.
    """

    def __init__(
        self,
        session: zenoh.Session,
        reply: dict[str, Any],
        command: str,
        on_setpoint: Callable[[Setpoint], None] | None = None,
        on_status: Callable[[ServoStatus], None] | None = None,
    ) -> None:
        self.name: str = reply["session"]
        self.keys: dict[str, str] = dict(reply["keys"])
        self.rate_hz: float = reply["rate_hz"]
        self.frame: str = reply["frame"]
        self.command = command
        self.statuses: list[ServoStatus] = []
        self._session = session
        self._on_setpoint = on_setpoint
        self._on_status = on_status
        self._buffer: queue.Queue[Setpoint | None] = queue.Queue(SETPOINT_BUFFER)
        self._latest: Setpoint | None = None
        self._seq = itertools.count(1)
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self._ended = threading.Event()
        self._entities: list[Any] = []
        try:
            self._declare()
        except BaseException:
            self.close()
            raise

    def _declare(self) -> None:
        session, keys = self._session, self.keys
        self._entities.append(session.liveliness().declare_token(keys["client"]))
        self._entities.append(
            serve(
                session.declare_subscriber(keys["setpoint"]),
                self._received_setpoint,
                f"qpik-servo-{self.name}-setpoints",
            )
        )
        self._entities.append(
            serve(
                session.declare_subscriber(keys["status"]),
                self._received_status,
                f"qpik-servo-{self.name}-status",
            )
        )
        # Only the latest command and state matter: dropped rather than queued, sent at once.
        options: dict[str, Any] = {
            "encoding": JSON,
            "congestion_control": zenoh.CongestionControl.DROP,
            "priority": zenoh.Priority.REAL_TIME,
            "express": True,
        }
        self._commands = session.declare_publisher(keys["command"], **options)
        self._entities.append(self._commands)
        self._states = session.declare_publisher(keys["state"], **options)
        self._entities.append(self._states)

    # -- lifecycle ---------------------------------------------------------------------------

    def __enter__(self) -> Servo:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Send a close request, then undeclare the token, publishers and subscribers."""
        with self._lock:
            if self._closed.is_set():
                return
            self._closed.set()
            if not self._session.is_closed() and getattr(self, "_commands", None) is not None:
                try:
                    self._commands.put(encode({"close": True}))
                except zenoh.ZError as exc:
                    logger.debug("servo %s: close request not sent: %s", self.name, exc)
            for entity in reversed(self._entities):
                try:
                    entity.undeclare()
                except zenoh.ZError as exc:
                    logger.debug("servo %s: undeclare failed: %s", self.name, exc)
            self._entities.clear()
        self._push(None)

    @property
    def closed(self) -> bool:
        """Whether this end is closed, or the worker said the session closed."""
        return self._closed.is_set() or self._ended.is_set()

    # -- commands ----------------------------------------------------------------------------

    def send_twist(self, linear: Any, angular: Any = (0.0, 0.0, 0.0), frame: str = "base") -> int:
        """Command a twist of the session's frame; return its ``seq``.

        Args:
            linear: Velocity of the frame's origin (3,) [m/s].
            angular: Angular velocity (3,) [rad/s].
            frame: ``"base"`` (the robot base's axes) or ``"tool"`` (the frame's own).

        Raises:
            InvalidInput: A session of another kind, or a malformed argument (named).
        """
        self._check_kind("twist")
        if frame not in TWIST_FRAMES:
            raise InvalidInput("frame", f"one of {list(TWIST_FRAMES)}", repr(frame))
        return self._send(
            {
                "linear": _vector(linear, 3, "linear"),
                "angular": _vector(angular, 3, "angular"),
                "frame": frame,
            }
        )

    def send_pose(self, target: Any) -> int:
        """Command a target pose (4x4, or the protocol's pose) of the frame [m]; its ``seq``."""
        self._check_kind("pose")
        if isinstance(target, np.ndarray) and target.shape == (4, 4):
            target = pose_to_json(target)
        return self._send({"target": target})

    def send_joint_velocity(self, velocity: Any) -> int:
        """Command joint velocities [rad/s or m/s]; return the command's ``seq``."""
        self._check_kind("joint_velocity")
        return self._send({"velocity": _vector(velocity, None, "velocity")})

    def send_state(self, q: Any) -> None:
        """Publish the measured configuration [rad or m]: the next tick starts from it."""
        self._states.put(encode({"q": _vector(q, None, "q")}))

    def _check_kind(self, kind: str) -> None:
        if self.command != kind:
            raise InvalidInput("command", f"a {self.command} command (the session's kind)", kind)

    def _send(self, body: dict[str, Any]) -> int:
        seq = next(self._seq)
        self._commands.put(encode({"seq": seq, **body}))
        return seq

    # -- setpoints ---------------------------------------------------------------------------

    @property
    def latest(self) -> Setpoint | None:
        """The last setpoint received (None before the first)."""
        return self._latest

    def setpoints(self, timeout: float | None = None) -> Iterator[Setpoint]:
        """Yield the setpoints as they arrive, until the session closes.

        Args:
            timeout: Stop when no setpoint comes for this long [s] (None: wait on).
        """
        while True:
            try:
                setpoint = self._buffer.get(timeout=timeout)
            except queue.Empty:
                return
            if setpoint is None:
                return
            yield setpoint

    def wait_closed(self, timeout: float) -> bool:
        """Wait until the worker says the session closed; whether it did within ``timeout`` [s]."""
        return self._ended.wait(timeout)

    def _received_setpoint(self, sample: zenoh.Sample) -> None:
        received = time.perf_counter()
        setpoint = Setpoint.from_json(decode(sample.payload.to_bytes(), "setpoint"), received)
        self._latest = setpoint
        self._push(setpoint)
        if self._on_setpoint is not None:
            self._on_setpoint(setpoint)

    def _received_status(self, sample: zenoh.Sample) -> None:
        status = ServoStatus.from_json(decode(sample.payload.to_bytes(), "status"))
        self.statuses.append(status)
        if self._on_status is not None:
            self._on_status(status)
        if status.status == "closed":
            self._ended.set()
            self._push(None)

    def _push(self, item: Setpoint | None) -> None:
        """Buffer ``item`` for :meth:`setpoints`, dropping the oldest when full."""
        while True:
            try:
                self._buffer.put_nowait(item)
                return
            except queue.Full:
                try:
                    self._buffer.get_nowait()
                except queue.Empty:
                    pass


def _vector(value: Any, size: int | None, field: str) -> list[float]:
    """``value`` as a list of finite floats (of ``size``), or InvalidInput naming ``field``."""
    if isinstance(value, (list, tuple)):
        check_numbers(list(value), field)
    return as_vector(value, size, field).tolist()
