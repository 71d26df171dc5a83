"""``Worker``: the zenoh session, its queryables and its liveliness token.

Keys, for a worker with prefix ``qpik`` serving ``panda``:

* ``qpik/robots`` and ``qpik/panda/<endpoint>`` (one per endpoint), declared
  *complete*: each answers every query on its key;
* ``qpik/*/*``, declared *not complete*, answers what no queryable of this
  worker serves: ``unknown_robot``, or ``invalid_request`` for an unknown
  endpoint of a served robot;
* the liveliness token ``qpik/@workers/<zenoh id>``, while the worker lives.

Why the wildcard steals nothing: with the default query target
``BEST_MATCHING``, zenoh sends a query to one session holding a *complete*
queryable for the key when there is one, and to every matching queryable
only when there is none. So a query for a served robot reaches one worker
serving it; inside that worker, zenoh also hands the query to the local
wildcard, which stays silent for the keys that the worker serves itself. A
query for a robot nobody serves reaches every worker's wildcard, and each
worker answers ``unknown_robot`` once.

Replies go out on the queryable's own key expression, never the query's
(which may hold wildcards); errors go out with ``reply_err`` and a JSON body.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from types import TracebackType
from typing import Any

import zenoh
from qpik.robots import Robot

from . import protocol
from .config import DEFAULT_PREFIX, listen_endpoints
from .dispatcher import Dispatcher, Reply

logger = logging.getLogger(__name__)

#: Encoding of every payload, request and reply.
JSON = zenoh.Encoding.APPLICATION_JSON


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
    """

    def __init__(
        self,
        robots: Sequence[Robot],
        config: zenoh.Config,
        *,
        prefix: str = DEFAULT_PREFIX,
        debug_fault: bool = False,
    ) -> None:
        for part in prefix.split("/"):
            protocol.check_key_chunk(part, "prefix")
        self.prefix = prefix
        self._robots = list(robots)
        self._config = config
        self._debug_fault = debug_fault
        # Checks the robots now, before any network resource exists.
        self._dispatcher = Dispatcher(self._robots, debug_fault=debug_fault)
        self._session: zenoh.Session | None = None
        self._entities: list[Any] = []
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
        """Open the session, declare the queryables and the liveliness token, log them."""
        session = zenoh.open(self._config)
        self._session = session
        try:
            self._declare_all(session)
        except BaseException:
            self.close()
            raise

    def _declare_all(self, session: zenoh.Session) -> None:
        self.zid = str(session.zid())
        self._dispatcher = Dispatcher(self._robots, debug_fault=self._debug_fault, tag=self.zid[:8])
        dispatcher = self._dispatcher
        dispatcher.warm_up()
        robots_key = f"{self.prefix}/{protocol.ROBOTS_ENDPOINT}"
        self._declare(session, robots_key, None, protocol.ROBOTS_ENDPOINT)
        for robot in dispatcher.robot_names:
            for endpoint in dispatcher.endpoints:
                self._declare(session, f"{self.prefix}/{robot}/{endpoint}", robot, endpoint)
        self._entities.append(
            session.declare_queryable(f"{self.prefix}/*/*", self._on_other, complete=False)
        )
        self.token = f"{self.prefix}/@workers/{self.zid}"
        self._entities.append(session.liveliness().declare_token(self.token))
        logger.info(
            "qpik worker %s listening on %s, serving %s under %s/ (endpoints: %s)",
            self.zid,
            ", ".join(listen_endpoints(self._config)) or "no endpoint (connect only)",
            ", ".join(
                f"{name} ({dispatcher.robot(name).dof} dof, tip {dispatcher.robot(name).tip_frame})"
                for name in dispatcher.robot_names
            ),
            self.prefix,
            ", ".join(dispatcher.endpoints),
        )

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent)."""
        if self._session is None:
            return
        for entity in reversed(self._entities):
            try:
                entity.undeclare()
            except Exception as exc:  # the session may already be going down
                logger.debug("undeclare failed: %s", exc)
        self._entities.clear()
        self._session.close()
        self._session = None
        logger.info("qpik worker %s stopped", self.zid)

    # -- queries -----------------------------------------------------------------------------

    def _declare(self, session: zenoh.Session, key: str, robot: str | None, endpoint: str) -> None:
        dispatcher = self._dispatcher

        def on_query(query: zenoh.Query) -> None:
            with query:
                reply = dispatcher.handle(robot, endpoint, _payload(query))
                _send(query, key, reply)

        self._entities.append(session.declare_queryable(key, on_query, complete=True))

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
