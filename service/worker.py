"""``Worker``: the zenoh session, its queryables, its liveliness tokens, a thread per robot.

Keys, for a worker with prefix ``qpik`` and zenoh id ``<zid>`` serving ``panda``:

* ``qpik/robots`` and ``qpik/panda/<endpoint>`` (one per endpoint), declared
  *complete*: each answers every query on its key;
* ``qpik/panda/<endpoint>/<zid>``, the same endpoints under this worker's own
  keys, also complete: a client that knows the workers picks one with them (to
  spread its load, or to retry on another worker when one fails);
* ``qpik/*/*``, declared *not complete*, answers what no queryable of this
  worker serves: ``unknown_robot``, or ``invalid_request`` for an unknown
  endpoint of a served robot;
* the liveliness tokens ``qpik/@workers/<zid>`` while the worker lives, and
  ``qpik/@workers/<zid>/panda`` for each robot it serves;
* ``qpik/panda/servo/<session>/...``, the keys of each servo session a ``servo``
  request opened (:mod:`qpik.service.servo`), which the worker runs until it
  ends, and closes when the worker closes.

Why the wildcard steals nothing: with the default query target
``BEST_MATCHING``, zenoh sends a query to one session holding a *complete*
queryable for the key when there is one, and to every matching queryable
only when there is none. So a query for a served robot reaches one worker
serving it; inside that worker, zenoh also hands the query to the local
wildcard, which stays silent for the keys that the worker serves itself. A
query for a robot nobody serves reaches every worker's wildcard, and each
worker answers ``unknown_robot`` once.

Each queryable's queries reach its callback one after the other, on a daemon
thread of its own (:func:`~qpik.service.session.serve`). The callback stamps a
query with its arrival time; an ``ik`` (which may run as long
as its deadline), or any query whose robot is busy (a query waiting or running,
or its lock held), is queued for the robot's thread
(:class:`~qpik.service.executor.Executor`), so a long IK delays only the queries
for its own robot and every deadline counts from arrival. A short query
(``fk``, ``step``, ...) that finds its robot idle is answered on the callback
thread at once, which saves the thread switch; a query arriving meanwhile on
another key of that robot finds it busy and is queued. The price: a query that
arrives on the same key meanwhile waits in zenoh's channel for that
answer (tens of microseconds to a few milliseconds) before it is stamped. A
payload over the byte cap, or a query finding its robot's queue full, is
refused at once.

Closing (SIGTERM) first undeclares the tokens and queryables, so that clients
turn to other workers, then answers the queries already queued (for at most
:data:`~qpik.service.executor.DRAIN_TIMEOUT`), then closes the session. A worker
still open when the interpreter exits is closed then
(:func:`~qpik.service.session.close_at_exit`).

Replies go out on the queryable's own key expression, never the query's
(which may hold wildcards); errors go out with ``reply_err`` and a JSON body.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import Any

import zenoh
from qpik.robots import Robot
from qpik.robots.errors import InvalidInput, QpikError
from qpik.solvers import kernel
from qpik.solvers.errors import DeadlineExceeded

from . import protocol
from .config import DEFAULT_PREFIX, listen_endpoints
from .dispatcher import Dispatcher, Reply
from .executor import DRAIN_TIMEOUT, MAX_QUEUED, Executor, Job
from .servo import ServoSessions
from .session import close_at_exit, closed, open_session, serve

logger = logging.getLogger(__name__)

#: Encoding of every payload, request and reply.
JSON = zenoh.Encoding.APPLICATION_JSON

#: Endpoints always answered on the robot's thread: they may run as long as their deadline.
#: The others (microseconds to milliseconds) are answered on their queryable's thread when
#: their robot is idle, which saves the thread switch.
QUEUED_ENDPOINTS = frozenset({"ik"})


class Worker:
    """Serves robots over one zenoh session until closed.

    Use as a context manager::

        with Worker(robots, config) as worker:
            stop.wait()

    Args:
        robots: The robots to serve.
        config: The zenoh configuration (see :mod:`qpik.service.config`).
        prefix: First chunk(s) of every key (default ``"qpik"``).
        debug_fault: Also serve ``<prefix>/<robot>/fault``, which raises on
            purpose (for testing the ``internal`` error path; off by default).
        max_payload: Largest request payload read [bytes] (default 1 MiB).
        max_queued: Most queries waiting for one robot; more are refused with ``timeout``.
    """

    def __init__(
        self,
        robots: Sequence[Robot],
        config: zenoh.Config,
        *,
        prefix: str = DEFAULT_PREFIX,
        debug_fault: bool = False,
        max_payload: int = protocol.MAX_PAYLOAD_BYTES,
        max_queued: int = MAX_QUEUED,
    ) -> None:
        for part in prefix.split("/"):
            protocol.check_key_chunk(part, "prefix")
        for name, value in (("max_payload", max_payload), ("max_queued", max_queued)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InvalidInput(name, "an integer >= 1", repr(value))
        self.prefix = prefix
        self._robots = list(robots)
        self._config = config
        self._debug_fault = debug_fault
        self._max_payload = max_payload
        self._max_queued = max_queued
        # Checks the robots now, before any network resource exists.
        self._dispatcher = Dispatcher(self._robots, debug_fault=debug_fault)
        self._session: zenoh.Session | None = None
        self._tokens: list[Any] = []
        self._entities: list[Any] = []
        self._executors: dict[str, Executor] = {}
        self._servo: ServoSessions | None = None
        self.zid = ""

    # -- lifecycle ---------------------------------------------------------------------------

    def __enter__(self) -> Worker:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def open(self) -> None:
        """Open the session, declare the queryables and the liveliness token, log them.

        Raises:
            EndpointInUse: Another process listens on a listen endpoint of the config.
            zenoh.ZError: zenoh could not open the session otherwise.
        """
        session = open_session(self._config)
        self._session = session
        close_at_exit(self)
        # A running worker's first line, so that one without its compiled kernel says so
        # before anything else (a session that does not open says only why).
        logger.info("qpik worker: step kernel %s", kernel.status())
        try:
            self._declare_all(session)
        except BaseException:
            self.close()
            raise

    def _declare_all(self, session: zenoh.Session) -> None:
        self.zid = str(session.zid())
        self._servo = ServoSessions(session, self.prefix)
        self._dispatcher = Dispatcher(
            self._robots,
            debug_fault=self._debug_fault,
            tag=self.zid[:8],
            max_payload=self._max_payload,
            extra={protocol.SERVO_ENDPOINT: self._servo.handle},
        )
        dispatcher = self._dispatcher
        dispatcher.warm_up()
        robots_key = f"{self.prefix}/{protocol.ROBOTS_ENDPOINT}"
        self._entities.append(
            serve(session.declare_queryable(robots_key, complete=True), self._on_robots, robots_key)
        )
        for robot in dispatcher.robot_names:
            executor = Executor(robot, self._answerer(robot), self._max_queued)
            self._executors[robot] = executor
            for endpoint in dispatcher.endpoints:
                for key in (
                    f"{self.prefix}/{robot}/{endpoint}",
                    protocol.worker_key(self.prefix, robot, endpoint, self.zid),
                ):
                    self._declare(session, key, robot, endpoint, executor)
        other_key = f"{self.prefix}/*/*"
        self._entities.append(
            serve(session.declare_queryable(other_key, complete=False), self._on_other, other_key)
        )
        # Tokens last: a client that sees one finds the worker's queryables already declared.
        liveliness = session.liveliness()
        for robot in dispatcher.robot_names:
            token = protocol.robot_token(self.prefix, self.zid, robot)
            self._tokens.append(liveliness.declare_token(token))
        self.token = protocol.worker_token(self.prefix, self.zid)
        self._tokens.append(liveliness.declare_token(self.token))
        logger.info(
            "qpik worker %s listening on %s, serving %s under %s/ (endpoints: %s)",
            self.zid,
            ", ".join(listen_endpoints(self._config)) or "no endpoint (it only connects)",
            ", ".join(
                f"{name} ({dispatcher.robot(name).dof} dof, tip {dispatcher.robot(name).tip_frame})"
                for name in dispatcher.robot_names
            ),
            self.prefix,
            ", ".join(dispatcher.endpoints),
        )

    def close(self) -> None:
        """Leave the network, answer the queries already queued, close the session.

        Idempotent. Tokens go first (clients stop choosing this worker), then the
        queryables (no new query arrives), then each robot's queue is drained
        (for at most :data:`~qpik.service.executor.DRAIN_TIMEOUT`).
        """
        if self._session is None:
            return
        for entity in [*reversed(self._tokens), *reversed(self._entities)]:
            try:
                entity.undeclare()
            except Exception as exc:  # the session may already be going down
                logger.debug("undeclare failed: %s", exc)
        self._tokens.clear()
        self._entities.clear()
        if self._servo is not None:  # no open request arrives any more: end the sessions
            self._servo.close()
            self._servo = None
        deadline = time.monotonic() + DRAIN_TIMEOUT
        for name, executor in self._executors.items():
            if not executor.close(max(0.0, deadline - time.monotonic())):
                logger.warning("queries for %s still running at shutdown", name)
        self._executors.clear()
        self._session.close()
        self._session = None
        closed(self)
        logger.info("qpik worker %s stopped", self.zid)

    # -- queries -----------------------------------------------------------------------------

    def _declare(
        self,
        session: zenoh.Session,
        key: str,
        robot: str,
        endpoint: str,
        executor: Executor,
    ) -> None:
        dispatcher = self._dispatcher
        relative = f"{robot}/{endpoint}"
        cap = self._max_payload
        lock = dispatcher.robot_lock(robot)
        inline = endpoint not in QUEUED_ENDPOINTS

        def on_query(query: zenoh.Query) -> None:
            # zenoh's thread: stamp, then answer here if the request is short and its robot
            # idle, else queue it for the robot's thread and return.
            received = time.perf_counter()
            payload = query.payload
            size = 0 if payload is None else len(payload)
            if size > cap:
                error: QpikError = InvalidInput(
                    "request", f"a payload of at most {cap} bytes", f"{size} bytes"
                )
            else:
                body = None if payload is None else payload.to_bytes()
                if inline and executor.idle() and lock.acquire(blocking=False):
                    with query:
                        try:
                            reply = dispatcher.handle(robot, endpoint, body, received)
                        finally:
                            lock.release()  # before the reply leaves: the next query may follow
                        _send(query, key, reply)
                    return
                if executor.submit(Job(query, key, endpoint, body, received)):
                    return
                error = DeadlineExceeded(
                    f"timeout_ms: the worker's queue for {robot} is full "
                    f"({executor.capacity} requests waiting)",
                    field="timeout_ms",
                )
            with query:
                _send(query, key, dispatcher.reject(relative, error))

        self._entities.append(serve(session.declare_queryable(key, complete=True), on_query, key))

    def _answerer(self, robot: str) -> Callable[[Job], None]:
        dispatcher = self._dispatcher

        def answer(job: Job) -> None:
            with job.query:
                reply = dispatcher.handle(robot, job.endpoint, job.payload, job.received)
                _send(job.query, job.key, reply)

        return answer

    def _on_robots(self, query: zenoh.Query) -> None:
        with query:
            reply = self._dispatcher.handle(None, protocol.ROBOTS_ENDPOINT, _payload(query))
            _send(query, f"{self.prefix}/{protocol.ROBOTS_ENDPOINT}", reply)

    def _on_other(self, query: zenoh.Query) -> None:
        with query:
            key = str(query.key_expr)
            relative = key[len(self.prefix) + 1 :]
            robot, _, endpoint = relative.partition("/")
            if self._dispatcher.serves(robot, endpoint):
                return  # this worker's complete queryable on that key answers it
            _send(query, key, self._dispatcher.handle_other(relative, _payload(query)))


def _payload(query: zenoh.Query) -> bytes | None:
    payload = query.payload
    return None if payload is None else payload.to_bytes()


def _send(query: zenoh.Query, key: str, reply: Reply) -> None:
    try:
        if reply.ok:
            query.reply(key, reply.payload, encoding=JSON)
        else:
            query.reply_err(reply.payload, encoding=JSON)
    except Exception as exc:  # e.g. the querier went away; nothing left to answer
        logger.error("could not send the reply on %s: %s: %s", key, type(exc).__name__, exc)
