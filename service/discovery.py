"""``WorkerDirectory``: which workers are alive and which robots each serves, as a client sees it.

Every worker holds the liveliness token ``<prefix>/@workers/<zid>`` and one
token ``<prefix>/@workers/<zid>/<robot>`` per robot it serves (see
:mod:`qpik.service.worker`). A liveliness subscriber on
``<prefix>/@workers/**`` with ``history=True`` reports the tokens that exist
when it is declared, then each one that appears or vanishes: a worker that
stops cleanly undeclares its tokens; one that is killed loses them when zenoh
closes its transport (at once for a closed socket, after the worker's lease,
``transport.link.tx.lease``, for a worker that hangs or a network that fails).

The directory also counts the requests this client has in flight on each
worker, so that :meth:`WorkerDirectory.choose` sends the next one to the
least busy worker serving the robot (ties in turn): the client spreads its own
load over the workers instead of leaving it all to the one zenoh finds first.
"""

from __future__ import annotations

import itertools
import logging
import threading
from collections.abc import Collection

import zenoh

from . import protocol
from .session import serve

logger = logging.getLogger(__name__)

#: Pause before a client tries again the workers that all failed once already [s]; it
#: doubles each round, up to ``MAX_RETRY_PAUSE`` (:meth:`WorkerDirectory.wait` ends it early
#: when a worker appears or vanishes).
RETRY_PAUSE = 0.05
MAX_RETRY_PAUSE = 0.5


class WorkerDirectory:
    """The live workers under ``prefix`` and their robots, kept current by liveliness.

    Thread-safe. Close it (or the session) to stop the subscriber.

    Args:
        session: An open zenoh session.
        prefix: The workers' key prefix.
    """

    def __init__(self, session: zenoh.Session, prefix: str) -> None:
        self.prefix = prefix
        self._changed = threading.Condition()
        self._robots: dict[str, set[str]] = {}  # zid -> robots it serves
        # robot -> the zids serving it (in the order of _robots), rebuilt on every change and
        # replaced whole, so that the hot path reads it without a lock.
        self._serving: dict[str, tuple[str, ...]] = {}
        self._in_flight: dict[str, int] = {}  # read without the lock: one dict lookup
        self._counting = threading.Lock()
        self._turn = itertools.count()
        self._base = f"{prefix}/{protocol.WORKERS_CHUNK}/"
        key = f"{self._base}**"
        self._subscriber = serve(
            session.liveliness().declare_subscriber(key, history=True), self._on_sample, key
        )

    def close(self) -> None:
        """Stop following the tokens (idempotent)."""
        try:
            self._subscriber.undeclare()
        except Exception as exc:  # the session may already be closed
            logger.debug("undeclare of the liveliness subscriber failed: %s", exc)

    # -- queries -----------------------------------------------------------------------------

    def workers(self) -> dict[str, tuple[str, ...]]:
        """Return each live worker's zid and the robots it serves (sorted)."""
        with self._changed:
            return {zid: tuple(sorted(robots)) for zid, robots in self._robots.items()}

    def serving(self, robot: str) -> tuple[str, ...]:
        """Return the zids of the live workers that serve ``robot``."""
        return self._serving.get(robot, ())

    def choose(self, robot: str, exclude: Collection[str] = ()) -> str | None:
        """Return the live worker serving ``robot`` with the fewest requests in flight.

        Workers in ``exclude`` are passed over; ties go to each worker in turn.
        None when no other live worker serves the robot.
        """
        serving = self._serving.get(robot, ())
        candidates = [zid for zid in serving if zid not in exclude] if exclude else serving
        if not candidates:
            return None
        start = next(self._turn) % len(candidates)
        if len(candidates) == 1:
            return candidates[0]
        rotated = [*candidates[start:], *candidates[:start]]
        return min(rotated, key=lambda zid: self._in_flight.get(zid, 0))

    def wait(self, timeout: float) -> None:
        """Block until the set of workers changes or ``timeout`` [s] passes."""
        with self._changed:
            self._changed.wait(timeout)

    def in_flight(self, zid: str) -> _InFlight:
        """Count one request on ``zid`` while the ``with`` block runs."""
        return _InFlight(self, zid)

    def _count(self, zid: str, change: int) -> None:
        # A plain lock of its own: taken twice per request, on the client's hot path.
        with self._counting:
            count = self._in_flight.get(zid, 0) + change
            if count > 0:
                self._in_flight[zid] = count
            else:
                self._in_flight.pop(zid, None)

    # -- liveliness --------------------------------------------------------------------------

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if not key.startswith(self._base):
            return
        zid, _, robot = key[len(self._base) :].partition("/")
        if not zid or "/" in robot:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._changed:
            if alive:
                robots = self._robots.setdefault(zid, set())
                if robot:
                    robots.add(robot)
            elif robot:
                self._robots.get(zid, set()).discard(robot)
            else:
                self._robots.pop(zid, None)
            serving: dict[str, list[str]] = {}
            for worker, robots in self._robots.items():
                for name in robots:
                    serving.setdefault(name, []).append(worker)
            self._serving = {name: tuple(zids) for name, zids in serving.items()}
            self._changed.notify_all()
        logger.debug("worker %s %s%s", zid, "up" if alive else "gone", f" ({robot})" * bool(robot))


class _InFlight:
    """The context manager of :meth:`WorkerDirectory.in_flight` (cheaper than a generator's)."""

    __slots__ = ("_directory", "_zid")

    def __init__(self, directory: WorkerDirectory, zid: str) -> None:
        self._directory = directory
        self._zid = zid

    def __enter__(self) -> None:
        self._directory._count(self._zid, 1)

    def __exit__(self, *exc_info: object) -> None:
        self._directory._count(self._zid, -1)
