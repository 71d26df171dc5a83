"""``Dispatcher``: request bytes in, exactly one reply out, whatever happens in between.

The dispatcher holds the robots a worker serves and routes each request to its
handler (:mod:`qpik.service.handlers`). It owns the guarantees of the protocol
that do not depend on zenoh:

* every request gets exactly one :class:`Reply`, ok or error;
* a library error (:class:`~qpik.robots.errors.QpikError`) becomes an error
  reply with the error's own ``code``, ``message`` and ``field``;
* any other exception, in a handler or in encoding its reply, becomes an
  ``internal`` error reply and one ERROR log line with the request id (the
  traceback goes to the DEBUG log); it never propagates to the transport;
* every error reply is logged once, with the request id, never the payload
  (and, at DEBUG level, every other reply too);
* every request has a deadline, ``timeout_ms`` after it was received (default
  :data:`~qpik.service.requests.fields.DEFAULT_TIMEOUT_MS`; ``ik``: 5 ms per target):
  a request still waiting for its robot when the deadline passes is answered
  ``timeout`` without being computed, and ``ik`` spends only what is left of it;
* a payload over the byte cap is refused before it is parsed.

The worker (:mod:`qpik.service.worker`) only moves bytes between zenoh and
:meth:`Dispatcher.handle`, so the tests can drive the same code in process.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from qpik.robots import Robot
from qpik.robots.errors import InvalidInput, QpikError, UnknownRobot
from qpik.solvers.errors import DeadlineExceeded

from . import handlers, protocol
from .codec import decode, encode
from .requests import deadline_ms
from .requests.fields import request_id
from .served_robot import ServedRobot

logger = logging.getLogger(__name__)

#: A handler: the robot, the request body, and its deadline (``time.perf_counter()`` [s]).
Handler = Callable[[ServedRobot, dict[str, Any], float], dict[str, Any]]

#: Handlers of the endpoints under ``<prefix>/<robot>/``.
HANDLERS: dict[str, Handler] = {
    "info": handlers.info,
    "fk": handlers.fk,
    "jacobian": handlers.jacobian,
    "statics": handlers.statics,
    "distances": handlers.distances,
    "step": handlers.step,
    "ik": handlers.ik,
}


@dataclass(frozen=True)
class Reply:
    """One reply: ``ok`` (a ``reply``) or not (a ``reply_err``), and its JSON payload."""

    ok: bool
    payload: bytes


class Dispatcher:
    """Routes requests for the robots of one worker to their handlers.

    Args:
        robots: The robots to serve (names must be distinct key chunks).
        debug_fault: Also serve the ``fault`` endpoint, whose handler raises
            (off by default; for testing the ``internal`` error path).
        tag: Prefix of the request ids this dispatcher makes up (the worker
            passes its zenoh id), for requests that bring no ``"id"``.
        max_payload: Largest request payload read [bytes].
        extra: Handlers of endpoints beyond :data:`HANDLERS`, by endpoint (a worker's
            ``servo``, which needs its zenoh session).

    Raises:
        InvalidInput: Two robots with one name, or a name that cannot be a key chunk.
    """

    def __init__(
        self,
        robots: Sequence[Robot],
        *,
        debug_fault: bool = False,
        tag: str = "",
        max_payload: int = protocol.MAX_PAYLOAD_BYTES,
        extra: dict[str, Handler] | None = None,
    ) -> None:
        self._served: dict[str, ServedRobot] = {}
        for robot in robots:
            protocol.check_key_chunk(robot.name, "robot")
            if robot.name in self._served:
                raise InvalidInput("robot", "distinct robot names", f"{robot.name!r} twice")
            self._served[robot.name] = ServedRobot(robot)
        self._handlers = {**HANDLERS, **(extra or {})}
        if debug_fault:
            self._handlers[protocol.FAULT_ENDPOINT] = handlers.fault
        self._tag = tag
        self._counter = itertools.count(1)
        self.max_payload = max_payload

    @property
    def robot_names(self) -> tuple[str, ...]:
        """Names of the served robots, sorted."""
        return tuple(sorted(self._served))

    @property
    def endpoints(self) -> tuple[str, ...]:
        """Endpoints served under each ``<prefix>/<robot>/``."""
        return tuple(self._handlers)

    def robot(self, name: str) -> Robot:
        """Return a served robot (for logging and tests; do not use it concurrently)."""
        return self._served[name].robot

    def robot_lock(self, name: str) -> threading.RLock:
        """The lock a request for robot ``name`` holds while it runs.

        Re-entrant: a caller may hold it around :meth:`handle`, which takes it again.
        """
        return self._served[name].lock

    def serves(self, robot: str, endpoint: str) -> bool:
        """Whether ``<prefix>/<robot>/<endpoint>`` is one of this dispatcher's keys."""
        return robot in self._served and endpoint in self._handlers

    def warm_up(self) -> None:
        """Answer one real request per endpoint and robot, in process, and drop the replies.

        The first step or IK of a process pays for lazy imports and the QP
        workspaces' set-up (milliseconds: the first 5 ms IK of a cold worker
        ran out of budget after two iterations), the first ``distances`` for
        building the collision geometry (tens of milliseconds). A worker calls
        this before it declares anything, so its first client gets warm answers.
        A robot without collision geometry is served all the same; its
        ``distances`` requests get the reason, which is logged here once.
        """
        for name in self.robot_names:
            robot = self._served[name].robot
            q = robot.middle()
            pose = {"matrix": robot.fk(q).tolist()}
            frame = {"type": "frame", "frame": robot.tip_frame, "target": pose}
            requests = {
                "fk": {"q": q.tolist()},
                "jacobian": {"q": q.tolist()},
                "distances": {"q": q.tolist()},
                "step": {"q": q.tolist(), "dt": 0.01, "tasks": [frame]},
                "ik": {"target": pose, "timeout_ms": 100.0},
            }
            for endpoint, body in requests.items():
                try:
                    reply = self._route(name, endpoint, body, time.perf_counter() + 1.0)
                except Exception as exc:
                    if endpoint != "distances":
                        raise
                    # Collision geometry is optional: without it (or with a broken one) the
                    # robot is served all the same, and its distances requests get the error.
                    level = logging.INFO if isinstance(exc, QpikError) else logging.WARNING
                    logger.log(level, "%s: no distances: %s: %s", name, type(exc).__name__, exc)
                    continue
                logger.debug("warm-up %s/%s: %d fields", name, endpoint, len(reply))

    def handle(
        self,
        robot: str | None,
        endpoint: str,
        payload: bytes | None,
        received: float | None = None,
    ) -> Reply:
        """Answer one request: ``robot`` None for ``<prefix>/robots``.

        Args:
            robot: The robot of the key, or None for ``<prefix>/robots``.
            endpoint: The endpoint of the key.
            payload: The request body (JSON), or None.
            received: When the worker received it (``time.perf_counter()`` [s]; default:
                now): the request's deadline is ``timeout_ms`` after it.
        """
        arrived = time.perf_counter() if received is None else received
        key = endpoint if robot is None else f"{robot}/{endpoint}"
        request = self._new_id()
        try:
            body = decode(payload, max_bytes=self.max_payload)
            given = request_id(body)
            if given is not None:
                request = given
            budget = deadline_ms(endpoint, body)
            deadline = arrived + budget * 1e-3
            now = time.perf_counter()
            if now >= deadline:
                raise DeadlineExceeded(
                    f"timeout_ms: the deadline of {budget:g} ms passed before the request "
                    f"started ({(now - arrived) * 1e3:.3g} ms after it was received)",
                    field="timeout_ms",
                )
            reply = self._route(robot, endpoint, body, deadline)
            if given is not None:
                reply["id"] = given
            encoded = Reply(True, encode(reply))  # may raise: a NaN in a reply is internal
        except Exception as exc:
            return self._failure(key, request, exc)
        if logger.isEnabledFor(logging.DEBUG):
            logger.debug("request %s on %s: ok", request, key)
        return encoded

    def handle_other(self, key: str, payload: bytes | None) -> Reply:
        """Answer a request on a key under the prefix that has no handler here.

        ``key`` is relative to the prefix (``"<robot>/<endpoint>"``). The reply is
        ``unknown_robot`` for a robot this worker does not serve, else
        ``invalid_request`` naming the known endpoints.
        """
        request = self._new_id()
        error: Exception
        try:
            # The payload is read for its id (and refused if it is no JSON object) first.
            request = request_id(decode(payload, max_bytes=self.max_payload)) or request
            error = self._refusal(key)
        except Exception as exc:
            error = exc
        return self._failure(key, request, error)

    def reject(self, key: str, error: QpikError) -> Reply:
        """Answer a request with ``error`` without reading it (e.g. the worker is overloaded).

        The reply carries an id this dispatcher makes up; the error is logged once.
        """
        request = self._new_id()
        logger.warning("request %s on %s: %s: %s", request, key, error.code, error.message)
        return Reply(False, encode(protocol.error_body(error, request)))

    # -- internals ---------------------------------------------------------------------------

    def _new_id(self) -> str:
        return f"{self._tag}-{next(self._counter)}" if self._tag else str(next(self._counter))

    def _route(
        self, robot: str | None, endpoint: str, body: dict[str, Any], deadline: float
    ) -> dict[str, Any]:
        if robot is None:
            return handlers.robots(list(self._served.values()), body)
        served = self._served.get(robot)
        if served is None:
            raise UnknownRobot(robot, self.robot_names)
        handler = self._handlers.get(endpoint)
        if handler is None:
            raise InvalidInput("key", f"an endpoint in {list(self._handlers)}", repr(endpoint))
        with served.lock:
            return handler(served, body, deadline)

    def _refusal(self, key: str) -> QpikError:
        """Why a key without a handler here has none."""
        if any(c in key for c in "*$?#"):
            return InvalidInput("key", "a key without wildcards, like 'qpik/panda/fk'", repr(key))
        robot, _, endpoint = key.partition("/")
        if robot not in self._served:
            return UnknownRobot(robot, self.robot_names)
        return InvalidInput("key", f"an endpoint in {list(self._handlers)}", repr(endpoint))

    def _failure(self, key: str, request: str, exc: Exception) -> Reply:
        """The error reply for ``exc``: its own code if a library error, else ``internal``."""
        if isinstance(exc, QpikError):
            logger.warning("request %s on %s: %s: %s", request, key, exc.code, exc.message)
            return Reply(False, encode(protocol.error_body(exc, request)))
        # The last line of defence: never let a query go unanswered.
        logger.error(
            "request %s on %s: internal error: %s: %s", request, key, type(exc).__name__, exc
        )
        logger.debug("request %s traceback", request, exc_info=(type(exc), exc, exc.__traceback__))
        error = QpikError(
            f"internal error ({type(exc).__name__}) on {key}; "
            f"the worker log has it under request id {request}"
        )
        return Reply(False, encode(protocol.error_body(error, request)))
