r"""Servo sessions: the worker runs the clock, the client streams commands and reads setpoints.

A ``servo`` request opens a :class:`ServoSession` on the worker that answers
it; the session owns a thread, a copy of the robot, its own
:class:`~qpik.solvers.DiffIK`, two subscribers (commands, measured state), a
liveliness subscriber on its client's token and two publishers (setpoints,
status), all under ``<prefix>/<robot>/servo/<session>/``:

* ``command``: the client's commands, the latest of which wins (a twist, a pose
  target or joint velocities, by the session's kind), or ``{"close": true}``;
* ``state``: the client's measured configuration, from which the next tick
  starts instead of the session's own last setpoint;
* ``setpoint``: one message per tick, ``{"tick", "command_seq", "q", "velocity",
  "status", "stamp", "future"?}``;
* ``status``: each change of status, each refused message (``error``, naming
  the field) and the last word (``closed``, with the reason);
* ``client``: the liveliness token the client holds while it uses the session.

Each tick is one QP step over ``dt = 1 / rate_hz`` at the deadline
``t_0 + k dt`` (``time.perf_counter``, so the clock does not drift); a tick
that starts more than one period late skips the deadlines it missed, and the
setpoints' ``tick`` shows the gap. The step's limits are the robot's position
limits, kept by a :class:`~qpik.solvers.BrakingLimit` as well so that a joint
arriving at speed can still stop, its velocity limits, the acceleration limit
against the previous setpoint's velocity, and a
:class:`~qpik.solvers.CollisionLimit` when the session has obstacles or
self-collision. The command becomes one task:

* a twist ``[v; \omega]`` moves the target from the frame's pose at ``q``:
  ``p + v\,dt`` and ``\exp(\omega\,dt) R`` in base axes, ``p + R v\,dt`` and
  ``R \exp(\omega\,dt)`` in tool axes, a :class:`~qpik.solvers.FrameTask` of gain 1;
* a pose target is a twist towards it, :data:`POSE_RATE` times the pose error;
* joint velocities ``v`` are a :class:`~qpik.solvers.PostureTask` towards ``q + v\,dt``,
  whose answer is ``v dt`` clipped by the limits;
* no command, or one older than ``command_timeout_ms``: a posture task towards
  ``q``, so that the velocity ramps to zero at the acceleration limit.

Singularities. A twist (or pose) step that raises the condition number ``\kappa``
of the frame's Jacobian above ``slow_down_condition`` is solved again with the
twist scaled by ``(halt - \kappa) / (halt - slow)``, ``\kappa`` at the step's end
(at most 1, and 0, a halt, below :data:`HALT_SCALE`); a step that lowers
``\kappa`` goes at full speed, so the arm can always back out.
"""

from __future__ import annotations

import logging
import math
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin
import zenoh
from qpik.robots import Robot
from qpik.robots.errors import QpikError
from qpik.solvers import (
    DiffIK,
    FrameTask,
    Limit,
    NoSolution,
    PostureTask,
    StepResult,
)
from qpik.solvers.linalg import singular_values

from .codec import encode
from .requests.collision import build_collision_limit
from .requests.servo import (
    IDLE_CLOSE_S,
    Command,
    ServoRequest,
    parse_command,
    parse_servo,
    parse_state,
)
from .served_robot import ServedRobot

logger = logging.getLogger(__name__)

#: Rate at which a pose command closes the pose error [1/s]: the twist is this times it.
POSE_RATE = 5.0

#: A collision status is ``halt_for_collision`` when the closest pair ends a step within
#: this of the minimum distance [m], else ``decelerate_for_collision``.
COLLISION_HALT_GAP = 1e-3

#: Below this fraction of the commanded speed, a slow-down for a singularity is a halt.
HALT_SCALE = 0.05

#: Python's thread switch interval for a process that runs servo sessions [s]
#: (``sys.setswitchinterval``; ``qpik serve`` sets it). A session's thread that wakes at
#: its deadline while another thread holds the GIL waits up to this long for it, and the
#: default, 5 ms, is longer than a period at 500 Hz: with 0.5 ms, four sessions at 500 Hz
#: on one worker missed a third as many ticks on two loaded cores.
SWITCH_INTERVAL = 5e-4

#: How long closing a session waits for its thread [s].
CLOSE_TIMEOUT = 2.0

#: Most messages a session's command and state subscribers keep between two ticks; older
#: ones go first (the latest command wins).
MESSAGES_PER_TICK = 16

#: Statuses, most important first: the setpoint of a tick carries the first that applies.
STATUSES = (
    "error",
    "stale_command",
    "halt_for_collision",
    "halt_for_singularity",
    "decelerate_for_collision",
    "decelerate_for_singularity",
    "joint_limit",
    "ok",
    "closed",
)


@dataclass(frozen=True)
class ServoKeys:
    """The keys of one session, under ``<prefix>/<robot>/servo/<session>/``."""

    command: str
    state: str
    setpoint: str
    status: str
    client: str

    @classmethod
    def under(cls, root: str) -> ServoKeys:
        """The keys of the session whose key is ``root``."""
        return cls(
            *(f"{root}/{name}" for name in ("command", "state", "setpoint", "status", "client"))
        )

    def to_json(self) -> dict[str, str]:
        """The ``keys`` of the open reply."""
        return {
            "command": self.command,
            "state": self.state,
            "setpoint": self.setpoint,
            "status": self.status,
            "client": self.client,
        }


class ServoSession:
    """One servo session: its clock thread and its zenoh entities (see the module docstring).

    Args:
        session: The worker's zenoh session.
        name: The session's id (a key chunk).
        keys: Its keys.
        robot: A robot of its own (not shared with any other thread).
        request: The checked open request.
        on_closed: Called with the session once it has closed and freed everything.

    Raises:
        InvalidInput: A collision option the limit refuses.
        ModelError: Obstacles for a robot without collision geometry.
    """

    def __init__(
        self,
        session: zenoh.Session,
        name: str,
        keys: ServoKeys,
        robot: Robot,
        request: ServoRequest,
        on_closed: Callable[[ServoSession], None],
    ) -> None:
        self.name = name
        self.keys = keys
        self.robot = robot
        self.request = request
        self.dt = 1.0 / request.rate_hz
        self._session = session
        self._on_closed = on_closed
        limits = request.limits
        self.acceleration = limits.acceleration
        self.velocity = limits.velocity
        self.collision = (
            None if request.collision is None else build_collision_limit(robot, request.collision)
        )
        box: list[Limit] = [limits.position, limits.velocity, limits.braking]
        rows: list[Limit] = [] if self.collision is None else [self.collision]
        self._limits = (*box, self.acceleration, *rows)
        # Where a collision row contradicts the acceleration limit (an obstacle entered at
        # speed) the obstacle wins: the step is solved again without the acceleration limit.
        self._limits_no_acceleration = (*box, *rows)
        self._ik = DiffIK(robot, limits=self._limits, compare=False)
        self._frame_id = robot.frame_id(request.frame)
        self.q = request.q.copy()
        self.v = np.zeros(robot.dof)
        self._frame_task = FrameTask(request.frame, robot.fk(self.q, request.frame))
        self._posture_task = PostureTask(self.q)
        self._last_condition: tuple[np.ndarray | None, float] = (None, math.inf)
        self._command: Command | None = None
        self._command_time = -math.inf
        self._opened = time.perf_counter()
        self._last_message = self._opened
        self._status = ""
        self._stop = threading.Event()
        self._close_reason = ""
        self.ticks = 0
        self.missed = 0
        self.acceleration_yielded = 0
        self._entities: list[Any] = []
        self._thread = threading.Thread(target=self._run, name=f"qpik-servo-{name}", daemon=True)

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self) -> None:
        """Declare the subscribers and publishers, then start the clock."""
        session = self._session
        try:
            self._commands = session.declare_subscriber(
                self.keys.command, zenoh.handlers.RingChannel(MESSAGES_PER_TICK)
            )
            self._entities.append(self._commands)
            self._states = session.declare_subscriber(
                self.keys.state, zenoh.handlers.RingChannel(MESSAGES_PER_TICK)
            )
            self._entities.append(self._states)
            self._client = session.liveliness().declare_subscriber(
                self.keys.client, zenoh.handlers.RingChannel(MESSAGES_PER_TICK), history=True
            )
            self._entities.append(self._client)
            # Setpoints are only worth their latest value: dropped rather than queued under
            # congestion, sent at once (no batching), ahead of other traffic.
            self._setpoints = session.declare_publisher(
                self.keys.setpoint,
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.DROP,
                priority=zenoh.Priority.REAL_TIME,
                express=True,
            )
            self._entities.append(self._setpoints)
            self._statuses = session.declare_publisher(
                self.keys.status,
                encoding=zenoh.Encoding.APPLICATION_JSON,
                priority=zenoh.Priority.INTERACTIVE_HIGH,
                express=True,
            )
            self._entities.append(self._statuses)
        except BaseException:
            self._undeclare()
            raise
        self._thread.start()

    def close(self, reason: str) -> None:
        """Stop the clock and free the session's resources (idempotent), for ``reason``."""
        if not self._close_reason:
            self._close_reason = reason
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(CLOSE_TIMEOUT)
            if self._thread.is_alive():
                logger.warning("servo session %s: its thread did not stop", self.name)

    @property
    def closed(self) -> bool:
        """Whether the session has stopped."""
        return self._stop.is_set()

    def _undeclare(self) -> None:
        for entity in reversed(self._entities):
            try:
                entity.undeclare()
            except Exception as exc:  # the session may already be going down
                logger.debug("servo %s: undeclare failed: %s", self.name, exc)
        self._entities.clear()

    # -- the clock ---------------------------------------------------------------------------

    def _run(self) -> None:
        period = self.dt
        start = time.perf_counter()
        k = 0
        try:
            while not self._stop.is_set():
                wait = start + k * period - time.perf_counter()
                if wait > 0.0 and self._stop.wait(wait):
                    break
                late = time.perf_counter() - (start + k * period)
                if late >= period:
                    skipped = int(late / period)
                    self.missed += skipped
                    k += skipped
                self._tick(k)
                k += 1
        except Exception:
            logger.exception("servo session %s failed", self.name)
            self._close_reason = self._close_reason or "internal error (see the worker log)"
        finally:
            self._stop.set()
            try:
                self._publish_status("closed", k, {"reason": self._close_reason or "closed"})
            finally:
                self._undeclare()
                logger.info(
                    "servo session %s closed (%s) after %d ticks, %d missed",
                    self.name,
                    self._close_reason,
                    self.ticks,
                    self.missed,
                )
                self._on_closed(self)

    def _tick(self, tick: int) -> None:
        now = time.perf_counter()
        error = self._read_messages(tick, now)
        if self._stop.is_set():
            return
        if now - self._last_message > IDLE_CLOSE_S:
            self.close(f"no command for {IDLE_CLOSE_S:g} s")
            return
        command = self._command
        stale = command is None or now - self._command_time > self.request.command_timeout_ms * 1e-3
        result, status = self._step(None if stale else command)
        if stale:
            status = "stale_command"
        if error:
            status = "error"
        self.q = result.q_next
        self.v = result.velocity
        body: dict[str, Any] = {
            "tick": tick,
            "command_seq": None if command is None else command.seq,
            "q": self.q.tolist(),
            "velocity": self.v.tolist(),
            "status": status,
            "stamp": time.time(),
        }
        if self.request.horizon > 1:
            body["future"] = self._future(None if stale else command)
        self._setpoints.put(encode(body))
        self.ticks += 1
        if status != self._status and status != "error":
            self._publish_status(status, tick)
        self._status = status

    def _read_messages(self, tick: int, now: float) -> bool:
        """Take the measured state and the commands that came since the last tick.

        Returns whether one of them was refused (each refusal is published).
        """
        refused = False
        for sample in _drain(self._states):
            try:
                self.q = parse_state(self.robot, sample.payload.to_bytes())
            except QpikError as exc:
                refused = True
                self._refuse(exc, tick, "state")
        for sample in _drain(self._commands):
            self._last_message = now
            try:
                command = parse_command(self.robot, self.request.command, sample.payload.to_bytes())
            except QpikError as exc:
                refused = True
                self._refuse(exc, tick, "command")
                continue
            if command is None:
                self.close("close request")
                return refused
            self._command = command
            self._command_time = now
        # Last: a client that closes sends its close request before it drops its token.
        for sample in _drain(self._client):
            if sample.kind == zenoh.SampleKind.DELETE:
                self.close("the client's liveliness token is gone")
        return refused

    # -- the step ----------------------------------------------------------------------------

    def _step(self, command: Command | None) -> tuple[StepResult, str]:
        """One step from ``(self.q, self.v)`` under ``command`` (None: stop); its status."""
        q, v = self.q, self.v
        velocity = None if command is None else command.velocity
        if command is None or velocity is not None:
            target = q if velocity is None else q + velocity * self.dt
            result = self._solve(q, v, self._posture(target))
            return result, self._limit_status(result, "ok")
        twist = self._twist(command, q)
        kappa = self._condition(q)
        result = self._solve(q, v, self._frame(twist, q))
        after = self._condition(result.q_next)
        status = "ok"
        request = self.request
        slow, halt = request.slow_down_condition, request.halt_condition
        if after > kappa and after > slow:
            scale = (halt - after) / (halt - slow) if halt > slow else 0.0
            # The scale falls towards zero only as fast as the arm nears the halt threshold;
            # a last few percent of the speed is not worth the approach.
            scale = 0.0 if scale < HALT_SCALE else min(scale, 1.0)
            result = self._solve(q, v, self._frame(twist * scale, q))
            status = "halt_for_singularity" if scale == 0.0 else "decelerate_for_singularity"
        return result, self._limit_status(result, status)

    def _solve(self, q: np.ndarray, v: np.ndarray, task: FrameTask | PostureTask) -> StepResult:
        try:
            return self._ik.step(q, (task,), self.dt, velocity_previous=v)
        except NoSolution:
            self.acceleration_yielded += 1
            logger.info("servo %s: the acceleration limit gives way to a collision row", self.name)
            return self._ik.step(
                q, (task,), self.dt, velocity_previous=v, limits=self._limits_no_acceleration
            )

    def _limit_status(self, result: StepResult, status: str) -> str:
        """``status``, or a collision or joint-limit status that outranks it."""
        report = result.collision if self.collision is not None else None
        if report is not None and report.binding:
            gap = report.min_distance - self.collision.minimum_distance  # type: ignore[union-attr]
            found = "halt_for_collision" if gap < COLLISION_HALT_GAP else "decelerate_for_collision"
            if STATUSES.index(found) < STATUSES.index(status):
                status = found
        if status == "ok" and any(
            active.limit in ("configuration", "braking") for active in result.active_limits
        ):
            status = "joint_limit"
        return status

    def _posture(self, target: np.ndarray) -> PostureTask:
        self._posture_task.set_target(target)
        return self._posture_task

    def _frame(self, twist: np.ndarray, q: np.ndarray) -> FrameTask:
        """The frame task whose target is the frame's pose at ``q`` moved by ``twist dt``."""
        pose = self.robot.unchecked_pose(q, self._frame_id)
        dt = self.dt
        target = np.eye(4)
        target[:3, 3] = pose[:3, 3] + twist[:3] * dt
        target[:3, :3] = pin.exp3(twist[3:] * dt) @ pose[:3, :3]
        self._frame_task.set_target(target)
        return self._frame_task

    def _twist(self, command: Command, q: np.ndarray) -> np.ndarray:
        """The command as a twist in base axes ``[v; omega]`` [m/s, rad/s]."""
        if command.kind == "pose":
            assert command.target is not None  # a pose command has one
            pose = self.robot.unchecked_pose(q, self._frame_id)
            error = np.concatenate(
                [
                    command.target[:3, 3] - pose[:3, 3],
                    pin.log3(command.target[:3, :3] @ pose[:3, :3].T),
                ]
            )
            return POSE_RATE * error
        assert command.twist is not None  # a twist command has one
        if not command.tool_axes:
            return command.twist
        rotation = self.robot.unchecked_pose(q, self._frame_id)[:3, :3]
        return np.concatenate([rotation @ command.twist[:3], rotation @ command.twist[3:]])

    def _condition(self, q: np.ndarray) -> float:
        """Condition number of the commanded frame's Jacobian at ``q`` (``inf`` if singular)."""
        # A tick starts where the last one ended (unless a state came): its condition number
        # is the one computed at the last tick's end, which saves a Jacobian and an SVD.
        last_q, last = self._last_condition
        if last_q is not None and np.array_equal(q, last_q):
            return last
        _, J = self.robot.unchecked_jacobian_and_pose(
            q, self._frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        s = singular_values(J)
        kappa = math.inf if s[-1] <= s[0] * 1e-12 else float(s[0] / s[-1])
        self._last_condition = (q, kappa)
        return kappa

    def _future(self, command: Command | None) -> list[dict[str, Any]]:
        """The next ``horizon - 1`` setpoints if the command stays (from the tick's setpoint)."""
        saved = self.q, self.v
        future = []
        try:
            for _ in range(self.request.horizon - 1):
                result, _ = self._step(command)
                self.q, self.v = result.q_next, result.velocity
                future.append({"q": self.q.tolist(), "velocity": self.v.tolist()})
        finally:
            self.q, self.v = saved
        return future

    # -- status ------------------------------------------------------------------------------

    def _refuse(self, exc: QpikError, tick: int, key: str) -> None:
        logger.info("servo %s: %s refused: %s", self.name, key, exc)
        extra: dict[str, Any] = {"key": key, "message": str(exc)}
        if exc.field is not None:
            extra["field"] = exc.field
        self._publish_status("error", tick, extra)

    def _publish_status(self, status: str, tick: int, extra: dict[str, Any] | None = None) -> None:
        command = self._command
        body = {
            "status": status,
            "tick": tick,
            "command_seq": None if command is None else command.seq,
            **(extra or {}),
        }
        try:
            self._statuses.put(encode(body))
        except Exception as exc:  # the session is going down: nobody to tell
            logger.debug("servo %s: status not sent: %s", self.name, exc)


def _drain(subscriber: Any) -> list[zenoh.Sample]:
    """The samples a subscriber's channel holds now, oldest first, without waiting."""
    samples = []
    while (sample := subscriber.try_recv()) is not None:
        samples.append(sample)
    return samples


class ServoSessions:
    """The servo sessions of one worker: opens them on request, closes them all at the end.

    Args:
        session: The worker's zenoh session.
        prefix: The worker's key prefix.
    """

    def __init__(self, session: zenoh.Session, prefix: str) -> None:
        self._session = session
        self._prefix = prefix
        self._sessions: dict[str, ServoSession] = {}
        self._lock = threading.Lock()
        self._closing = False

    def __len__(self) -> int:
        with self._lock:
            return len(self._sessions)

    def handle(self, served: ServedRobot, body: dict[str, Any], deadline: float) -> dict[str, Any]:
        """The ``servo`` endpoint's handler (the dispatcher's signature): :meth:`open`."""
        return self.open(served.robot, body)

    def open(self, robot: Robot, body: dict[str, Any]) -> dict[str, Any]:
        """Open a session for ``body`` (a ``servo`` request) on a copy of ``robot``.

        Returns:
            The reply ``{"session", "keys", "rate_hz", "frame"}``.

        Raises:
            InvalidInput: A bad field of the request, named.
            UnknownFrame: ``frame`` is not one of the robot's.
            QpikError: The worker is closing.
        """
        own = robot.copy()  # the session's thread must not share the worker's workspace
        request = parse_servo(own, body)
        name = secrets.token_hex(8)
        keys = ServoKeys.under(f"{self._prefix}/{robot.name}/servo/{name}")
        session = ServoSession(self._session, name, keys, own, request, self._forget)
        with self._lock:
            if self._closing:
                raise QpikError("servo: the worker is closing")
            self._sessions[name] = session
        try:
            session.start()
        except BaseException:
            self._forget(session)
            raise
        logger.info(
            "servo session %s opened on %s: %s commands at %g Hz, frame %s",
            name,
            robot.name,
            request.command,
            request.rate_hz,
            request.frame,
        )
        return {
            "session": name,
            "keys": keys.to_json(),
            "rate_hz": request.rate_hz,
            "frame": request.frame,
        }

    def _forget(self, session: ServoSession) -> None:
        with self._lock:
            self._sessions.pop(session.name, None)

    def close(self) -> None:
        """Close every session (each publishes ``closed``) and open no more."""
        with self._lock:
            self._closing = True
            sessions = list(self._sessions.values())
        for session in sessions:
            session.close("the worker is closing")
