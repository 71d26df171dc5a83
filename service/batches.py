"""Spread batches: one ``Client.ik_many`` call cut into chunks over the live workers.

:meth:`qpik.service.Client.ik_many` hands a batch here when it spreads it: when
discovery is on and more than one worker serves the robot, when the batch holds
more than the 1000 targets one request may, or when the caller asks.

**Chunks.** The batch is cut into chunks of ``chunk_size`` targets (default:
about ``CHUNKS_PER_WORKER`` chunks per worker, at most one request's), and
each live worker serving the robot is kept busy with ``in_flight`` of them
(default 2: one computing, one waiting on the worker). A worker that answers
takes the next chunk, so a faster or less loaded worker takes more, and the
last chunks end close together. The results come back in target order, each
exactly as a one-request batch gives it. A worker that appears during the
batch gets chunks too; until the client knows a worker for the robot, chunks
go on the shared key.

**Budget.** The batch keeps its one ``timeout_ms``, counted from the call: as
a worker shares a request's budget among its targets (target ``k`` of ``N``
gets the time left divided by ``N - k``), the budget left is shared out among
the targets not yet sent. Each chunk is sent with the deadline of its share: a
worker's free time until the batch's deadline, summed over the workers,
divided by the targets not yet sent, times the chunk's targets, after what that
worker already holds. So when every target spends its whole share, the batch
ends at its budget and no target gets more than another. The shares are
planned on the client's clock, while a worker counts a chunk's deadline from
its arrival: a chunk that reaches its worker late (a loaded machine) ends
later, and the next chunk on that worker gets less, as a target that overruns
leaves less to the next in one request.

**Failures.** When the budget runs out before a target could start, the batch
raises :class:`~qpik.solvers.DeadlineExceeded` (``field`` ``"timeout_ms"``),
as one request does. A chunk a worker refuses with ``timeout`` (it waited past
its share, its targets overran it, or the worker's queue was full) is sent
again, whole, with a new share while the budget lasts, at most
``MAX_CHUNK_REFUSALS`` times. A chunk whose worker goes silent (killed, hung)
is sent to another worker (IK is idempotent) with the budget of its first
attempt again, as a request sent again is, so a failover may make the batch
overrun by up to that budget plus the client's ``attempt_margin``. A worker's
error about a chunk's target ``targets[i]`` is raised as the batch's
``targets[first + i]``. No reply within the client's ``timeout`` raises
``DeadlineExceeded`` too.

The batch runs in the caller's thread; the client's batch threads only wait
for the replies. It sends through :class:`ChunkSender`, which the client
implements, so this module does not import the client.
"""

from __future__ import annotations

import logging
import math
import re
import time
from collections import deque
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass
from typing import Any, Protocol

from qpik.robots.errors import QpikError
from qpik.solvers.errors import DeadlineExceeded

from . import protocol
from .discovery import MAX_RETRY_PAUSE, RETRY_PAUSE, WorkerDirectory
from .requests.fields import MAX_TIMEOUT_MS
from .requests.ik import MAX_TARGETS

logger = logging.getLogger(__name__)

#: Chunks of a spread batch that each worker has outstanding: one computing, one waiting.
DEFAULT_IN_FLIGHT = 2

#: A spread batch is cut into about this many chunks per worker: enough that a faster
#: worker takes more of them and the last ones end close together, few enough that the
#: cost of a request (encoding, the round trip) stays small beside the IK.
CHUNKS_PER_WORKER = 16

#: Most chunks of one batch a worker may have outstanding (``in_flight``).
MAX_IN_FLIGHT = 16

#: A chunk is not sent with less of the budget than this [s]: it would be refused unstarted.
MIN_CHUNK_BUDGET = 1e-4

#: A field naming one target of a batch, as workers name them (``targets[3].matrix``).
_TARGET_FIELD = re.compile(r"targets\[(\d+)\]")

#: Times a chunk refused with ``timeout`` (it waited past its share of the budget) is sent again.
MAX_CHUNK_REFUSALS = 3

#: How often a spread batch looks for workers that appeared while it waits for replies [s].
BATCH_POLL = 0.05

#: A chunk's outcome: its results, or None when its worker gave no reply in time.
ChunkResults = list[dict[str, Any]] | None


class ChunkSender(Protocol):
    """What a spread batch needs of the client: its settings and a way to send a chunk."""

    @property
    def prefix(self) -> str:
        """The workers' key prefix."""

    @property
    def timeout(self) -> float:
        """How long the whole call may take [s]."""

    @property
    def attempt_margin(self) -> float:
        """How long an attempt waits past its deadline [s]."""

    def send_chunk(
        self, robot: str, zid: str | None, request: dict[str, Any], wait: float, deadline: float
    ) -> Future[ChunkResults]:
        """Send ``request`` to ``robot``'s ``ik`` on worker ``zid`` (None: the shared key) now.

        Args:
            robot: The robot's name.
            zid: The worker, or None for the shared key (once a queryable is known).
            request: The chunk's ``ik`` request body.
            wait: How long to wait for its reply [s].
            deadline: The call's deadline (``time.monotonic()``), for the shared key's wait.

        Returns:
            A future of the chunk's results (None: no reply in time); it raises the
            subclass of the worker's error reply.
        """


@dataclass
class Chunk:
    """Targets ``first`` to ``first + count - 1`` of a spread batch, and how it fared."""

    first: int
    count: int
    allotment: float | None = None  # its budget [s], fixed by its first attempt
    refusals: int = 0


#: What waits for a chunk's reply: the chunk, its worker (None: the shared key), its deadline.
_Sent = tuple[Chunk, str | None, float]


class SpreadBatch:
    """One ``ik_many`` call spread over the workers: the chunks, who holds what, the budget.

    Runs in the caller's thread, by the rules of the module docstring.

    Args:
        client: Sends the chunks.
        directory: The live workers.
        robot: The robot's name.
        body: The ``ik`` request's fields but ``targets`` and ``timeout_ms``.
        poses: The targets as wire values.
        budget_ms: The batch's budget [ms].
        chunk_size: Targets per chunk (None: about ``CHUNKS_PER_WORKER`` per worker).
        depth: Chunks each worker has outstanding.
    """

    def __init__(
        self,
        client: ChunkSender,
        directory: WorkerDirectory,
        robot: str,
        body: dict[str, Any],
        poses: list[Any],
        budget_ms: float,
        chunk_size: int | None,
        depth: int,
    ) -> None:
        self.client = client
        self.directory = directory
        self.robot = robot
        self.key = f"{client.prefix}/{robot}/ik"
        self.body = body
        self.poses = poses
        self.budget_ms = budget_ms
        self.depth = depth
        start = time.monotonic()
        self.call_deadline = start + client.timeout
        self.batch_deadline = start + budget_ms * 1e-3
        count = len(poses)
        size = chunk_size or chunk_size_for(count, len(directory.serving(robot)))
        self.pending = deque(
            Chunk(first, min(size, count - first)) for first in range(0, count, size)
        )
        self.running: dict[Future[ChunkResults], _Sent] = {}
        self.results: list[dict[str, Any]] = [{} for _ in range(count)]
        self.solved = 0
        self.unsent = count  # targets of the chunks not sent yet (first attempts)
        self.failed: set[str | None] = set()  # silent during this call (cleared each round)
        self.warned: set[str | None] = set()
        self.pause = RETRY_PAUSE

    def run(self) -> list[dict[str, Any]]:
        """Send every chunk, retrying as needed; return the results in target order."""
        while self.pending or self.running:
            now = time.monotonic()
            if now >= self.call_deadline:
                raise DeadlineExceeded(
                    f"{self.key}: no worker replied within {self.client.timeout:g} s "
                    f"({self.solved} of {len(self.poses)} targets solved)"
                )
            if self.pending and self.pending[0].allotment is None and now >= self.batch_deadline:
                raise self._ran_out()
            serving = self.directory.serving(self.robot)
            live: list[str | None] = [zid for zid in serving if zid not in self.failed]
            if not serving and None not in self.failed:
                live = [None]  # no worker known yet: the shared key, as request() does
            if not live and not self.running:
                # Every worker tried went silent once: pause, then try them all again.
                self.directory.wait(min(self.pause, self.call_deadline - now))
                self.pause = min(2.0 * self.pause, MAX_RETRY_PAUSE)
                self.failed.clear()
                continue
            self._assign(live, now)
            if not self.running:  # every worker's share of the budget is taken
                self.directory.wait(min(BATCH_POLL, self.call_deadline - now))
                continue
            # Wake up at the latest every BATCH_POLL, to give chunks to workers that appeared.
            finished, _ = wait(
                self.running,
                timeout=max(min(BATCH_POLL, self.call_deadline - time.monotonic()), 0.0),
                return_when=FIRST_COMPLETED,
            )
            for future in finished:
                self._settle(future)
        return self.results

    def _assign(self, live: Sequence[str | None], now: float) -> None:
        """Send chunks to the workers in ``live`` until each has ``depth`` outstanding.

        A first attempt's deadline is its fair share of the budget: with
        ``free`` the workers' time from the end of what each holds to the
        batch's deadline, summed, a chunk of ``c`` of the ``P`` targets not yet
        sent gets ``c free / P``, after what its worker holds, never past the
        batch's deadline. A chunk sent again after a silent worker gets its
        first budget again.
        """
        held: dict[str | None, list[float]] = {zid: [] for zid in live}
        for _, zid, deadline in self.running.values():
            if zid in held:
                held[zid].append(deadline)
        full: set[str | None] = set()
        while self.pending:
            free_workers = [z for z in live if z not in full and len(held[z]) < self.depth]
            if not free_workers:
                return
            zid = min(free_workers, key=lambda z: len(held[z]))
            chunk = self.pending[0]
            start = max([now, *held[zid]])
            if chunk.allotment is None:
                free = sum(max(self.batch_deadline - max([now, *held[z]]), 0.0) for z in live)
                deadline = min(self.batch_deadline, start + chunk.count * free / self.unsent)
                if deadline - now < MIN_CHUNK_BUDGET:  # this worker's share is taken
                    full.add(zid)
                    continue
                chunk.allotment = deadline - start
                self.unsent -= chunk.count
            else:
                deadline = start + chunk.allotment
            self.pending.popleft()
            held[zid].append(deadline)
            request = {
                **self.body,
                "targets": self.poses[chunk.first : chunk.first + chunk.count],
                "timeout_ms": min((deadline - now) * 1e3, MAX_TIMEOUT_MS),
            }
            wait_s = min(deadline - now + self.client.attempt_margin, self.call_deadline - now)
            # Sent here, in order: a worker answers its chunks in the order their deadlines
            # were shared out (sent from threads, a later chunk could overtake an earlier one).
            future = self.client.send_chunk(self.robot, zid, request, wait_s, self.call_deadline)
            self.running[future] = (chunk, zid, deadline)

    def _settle(self, future: Future[ChunkResults]) -> None:
        """Take a chunk's outcome: its results, or back to the queue, or the batch's error."""
        chunk, zid, _ = self.running.pop(future)
        try:
            replies = future.result()
        except DeadlineExceeded as exc:
            if exc.field != "timeout_ms":
                raise  # not a worker's refusal: no queryable within the timeout
            # The chunk's share ran out before one of its targets started: it waited past
            # it (the chunk ahead overran), its own targets overran it, or the worker's
            # queue was full. A worker returns nothing of such a request, so the whole chunk
            # again, with a new share, while the batch has budget; else the batch has run
            # out, as one request would.
            chunk.refusals += 1
            if chunk.refusals > MAX_CHUNK_REFUSALS or time.monotonic() >= self.batch_deadline:
                raise self._ran_out(exc) from exc
            chunk.allotment = None
            self.unsent += chunk.count
            self.pending.appendleft(chunk)
            return
        except QpikError as exc:
            raise renumbered(exc, chunk.first) from None
        if replies is None:  # silence: another worker takes the chunk
            self.failed.add(zid)
            self.pending.appendleft(chunk)
            if zid not in self.warned:  # once per worker and call
                self.warned.add(zid)
                logger.warning(
                    "%s: worker %s gave no reply to a chunk of %d targets",
                    self.key,
                    zid or "(shared key)",
                    chunk.count,
                )
            return
        if len(replies) != chunk.count:
            raise QpikError(f"{self.key}: {len(replies)} results for a chunk of {chunk.count}")
        self.results[chunk.first : chunk.first + chunk.count] = replies
        self.solved += chunk.count
        self.pause = RETRY_PAUSE

    def _ran_out(self, cause: DeadlineExceeded | None = None) -> DeadlineExceeded:
        because = "" if cause is None else f" ({cause})"
        return DeadlineExceeded(
            f"timeout_ms: the budget of {self.budget_ms:g} ms ran out after "
            f"{self.solved} of {len(self.poses)} targets{because}",
            field="timeout_ms",
        )


def renumbered(exc: QpikError, first: int) -> QpikError:
    """A chunk's error about its target ``targets[i]`` as the batch's ``targets[first + i]``.

    The worker numbers the targets of the chunk it was sent; the caller knows the batch.
    """
    given = exc.field or ""
    match = _TARGET_FIELD.match(given)
    if match is None or first == 0:
        return exc
    target = f"targets[{int(match.group(1)) + first}]"
    message = exc.message
    if message.startswith(match.group(0)):
        message = target + message[match.end() :]
    field = target + given[match.end() :]
    return protocol.error_from_body(
        {"error": {"code": exc.code, "message": message, "field": field}}
    )


def chunk_size_for(count: int, workers: int) -> int:
    """Targets per chunk: about ``CHUNKS_PER_WORKER`` chunks per worker, at most one request's."""
    return max(1, min(MAX_TARGETS, math.ceil(count / (CHUNKS_PER_WORKER * max(workers, 1)))))
