"""``Executor``: one thread and one bounded queue of pending queries per served robot.

zenoh-python runs the callback of each queryable on a thread of its own, one
query after the other. If the callback computed the answer itself, a 5 s IK
batch would hold up every later query on that key, and the worker could not
tell how long a query had waited before its turn. So the callback only stamps
the query with the time it arrived and puts it here; the robot's thread answers
the queries in order, and the dispatcher refuses those whose deadline passed
while they waited. A queue that is full refuses at once instead of growing
without bound (a flood of requests costs the worker its queue, not its memory).

The hand-over costs a thread switch (about 110 us of a 1 ms ``fk`` round trip on
a loaded two-core machine), so the worker skips it for a short request that finds
its robot :meth:`~Executor.idle` and its lock free: it answers on the callback
thread itself (see :mod:`qpik.service.worker`).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

logger = logging.getLogger(__name__)

#: Most queries waiting for one robot; more are refused with ``timeout`` at once.
MAX_QUEUED = 256

#: How long closing a worker waits for the queries already accepted [s].
DRAIN_TIMEOUT = 5.0


@dataclass(frozen=True)
class Job:
    """One query waiting for its robot.

    Attributes:
        query: The zenoh query (answered, then finalized, by the executor's thread).
        key: The queryable's own key expression, to reply on.
        endpoint: The endpoint asked for.
        payload: The request body, or None.
        received: When the callback received it (``time.perf_counter()`` [s]).
    """

    query: Any
    key: str
    endpoint: str
    payload: bytes | None
    received: float


class Executor:
    """Runs ``run(job)`` for each submitted job, in order, on one thread.

    Args:
        name: Thread name suffix (the robot's name).
        run: Answers one job; must not raise (the worker's ``run`` catches everything).
        capacity: Most jobs waiting at once.
    """

    def __init__(self, name: str, run: Callable[[Job], None], capacity: int = MAX_QUEUED) -> None:
        self._run = run
        self._queue: queue.Queue[Job | None] = queue.Queue(maxsize=capacity)
        self._thread = threading.Thread(target=self._loop, name=f"qpik-{name}", daemon=True)
        self._thread.start()

    def idle(self) -> bool:
        """Whether no job is waiting or running (a job counts from ``submit`` until answered)."""
        return self._queue.unfinished_tasks == 0

    @property
    def capacity(self) -> int:
        """Most jobs waiting at once."""
        return self._queue.maxsize

    def submit(self, job: Job) -> bool:
        """Queue ``job``; return False (and queue nothing) when the queue is full."""
        try:
            self._queue.put_nowait(job)
        except queue.Full:
            return False
        return True

    def close(self, timeout: float = DRAIN_TIMEOUT) -> bool:
        """Answer what is queued, then stop the thread; return whether it stopped in time."""
        deadline = time.monotonic() + timeout
        try:
            self._queue.put(None, timeout=timeout)
        except queue.Full:
            return False
        self._thread.join(max(0.0, deadline - time.monotonic()))
        return not self._thread.is_alive()

    def _loop(self) -> None:
        while True:
            job = self._queue.get()
            if job is None:
                self._queue.task_done()
                return
            try:
                self._run(job)
            except Exception:  # run() catches everything; this keeps the thread alive regardless
                logger.exception("unexpected error answering a query on %s", job.key)
            finally:
                self._queue.task_done()
