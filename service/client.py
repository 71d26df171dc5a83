"""``Client``: the qpik service from Python, with numpy arrays in and out.

One zenoh session per client. An error reply is raised as the library
exception of its code (:data:`qpik.service.protocol.ERROR_CLASSES`), so code
that catches ``qpik.robots.InvalidInput`` or ``qpik.solvers.NoSolution``
works the same against the library and against the network.

Workers, retries, spreading. The client follows the workers' liveliness
tokens (:class:`~qpik.service.discovery.WorkerDirectory`). A request for a
robot goes to the live worker serving it with the fewest of this client's
requests in flight, on that worker's own key
(``<prefix>/<robot>/<endpoint>/<zid>``), so the client's load spreads over the
workers. An *attempt* fails when the worker's token vanishes or zenoh closes
the query without a reply (the worker died or left), or when no reply comes
within the request's own deadline plus ``attempt_margin`` (the worker hangs or
is overloaded); the client then sends the same request to another worker
(every request is idempotent: it reads nothing a previous request left
behind), until one answers or ``timeout`` runs out, when it raises
:class:`~qpik.solvers.DeadlineExceeded`. The caller sees exactly one reply, or
one exception, per call. A reply from a worker, error or not, is never retried.
Until it knows a worker for the robot (just after opening, or for a robot no
worker serves), the client sends on the shared key ``<prefix>/<robot>/<endpoint>``
with zenoh's ``BEST_MATCHING`` target, once zenoh knows a queryable for it.

Batches. :meth:`Client.ik_many` spreads a batch over the live workers serving
the robot when more than one does (or when the batch is larger than one
request may be), by the rules of :mod:`qpik.service.batches`.

A client is safe to share between threads.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from types import TracebackType
from typing import Any, overload

import numpy as np
import zenoh
from qpik.robots.errors import InvalidInput, QpikError
from qpik.robots.obstacles import OBSTACLE_TYPES
from qpik.robots.validation import as_vector
from qpik.solvers.errors import DeadlineExceeded

from . import protocol
from .batches import DEFAULT_IN_FLIGHT, MAX_IN_FLIGHT, ChunkResults, SpreadBatch
from .codec import check_numbers, decode, encode, none_to_inf, pose_from_json
from .config import DEFAULT_PREFIX, client_config, connect_endpoints
from .discovery import MAX_RETRY_PAUSE, RETRY_PAUSE, WorkerDirectory
from .replies import DistancesReply, IkReply, JacobianReply, StepReply
from .requests import default_deadline_ms
from .requests.fields import MAX_TIMEOUT_MS, request_timeout_ms
from .requests.ik import DEFAULT_TIMEOUT_MS as IK_TIMEOUT_MS_PER_TARGET
from .requests.ik import MAX_TARGETS
from .requests.obstacles import obstacle_to_json
from .servo_client import Servo, ServoStatus, Setpoint
from .session import close_at_exit, closed, open_session

logger = logging.getLogger(__name__)

#: Default time one call may take, all attempts included [s].
DEFAULT_TIMEOUT = 10.0

#: Default time an attempt waits past the request's own deadline before another is tried [s].
DEFAULT_ATTEMPT_MARGIN = 0.5

#: How often a query waits for a worker to become known [s] (only while none is).
MATCHING_POLL = 0.002

#: Most queriers a client keeps for workers' own keys (one per worker and attempt wait).
WORKER_QUERIERS = 64

#: Most threads a client keeps for the replies of spread batches (made as needed).
BATCH_THREADS = 256

JSON = zenoh.Encoding.APPLICATION_JSON


class Client:
    """A connection to the qpik workers on a zenoh network.

    Args:
        connect: Endpoint(s) of a worker or router (default ``tcp/127.0.0.1:7447``).
        config: A ``zenoh.Config`` or a zenoh JSON5 config file instead of the
            default (peer mode, multicast scouting off); ``connect`` still
            overrides its connect endpoints.
        timeout: How long one call may take, retries included [s].
        prefix: The workers' key prefix (default ``"qpik"``).
        attempt_margin: How long an attempt waits past the request's deadline
            (its ``timeout_ms``, else the worker's default) before the client
            tries another worker [s].
        deadline_ms: ``timeout_ms`` put in every request that has none [ms]
            (None: the worker's default, 1000 ms; ``ik`` 5 ms per target).
        discover: Follow the workers' liveliness tokens and address them one by
            one (spreading and retries); False sends every request on the shared
            key, to the worker zenoh picks.

    Close it, or use it in a ``with`` block; one still open when the interpreter
    exits is closed then.

    Raises:
        InvalidInput: A malformed endpoint, config or setting.
        EndpointInUse: ``config`` listens on an endpoint another process holds.
    """

    def __init__(
        self,
        connect: str | Sequence[str] | None = None,
        config: zenoh.Config | str | Path | None = None,
        timeout: float = DEFAULT_TIMEOUT,
        prefix: str = DEFAULT_PREFIX,
        *,
        attempt_margin: float = DEFAULT_ATTEMPT_MARGIN,
        deadline_ms: float | None = None,
        discover: bool = True,
    ) -> None:
        self.timeout = _seconds(timeout, "timeout")
        self.attempt_margin = _seconds(attempt_margin, "attempt_margin")
        if deadline_ms is not None:
            request_timeout_ms({"timeout_ms": deadline_ms}, 0.0)  # checks it
        self.deadline_ms = deadline_ms
        self.prefix = prefix
        zenoh_config = client_config(connect=connect, config=config)
        self._endpoints = connect_endpoints(zenoh_config)  # named when nothing answers
        self._session = open_session(zenoh_config)
        self._queriers: dict[tuple[str, bool], zenoh.Querier] = {}
        # (worker key, attempt wait [s]) -> its querier; at most WORKER_QUERIERS of them.
        self._worker_queriers: dict[tuple[str, float], zenoh.Querier] = {}
        self._lock = threading.Lock()
        self.directory = WorkerDirectory(self._session, prefix) if discover else None
        self._batch_pool: ThreadPoolExecutor | None = None
        close_at_exit(self)

    # -- lifecycle ---------------------------------------------------------------------------

    def __enter__(self) -> Client:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare the queriers and close the session (idempotent)."""
        closed(self)
        with self._lock:
            if self.directory is not None:
                self.directory.close()
            if self._batch_pool is not None:
                self._batch_pool.shutdown(wait=False, cancel_futures=True)
                self._batch_pool = None
            for querier in [*self._queriers.values(), *self._worker_queriers.values()]:
                querier.undeclare()
            self._queriers.clear()
            self._worker_queriers.clear()
            if not self._session.is_closed():
                self._session.close()

    # -- raw requests ------------------------------------------------------------------------

    def _querier(self, key: str, every_worker: bool = False) -> zenoh.Querier:
        with self._lock:
            querier = self._queriers.get((key, every_worker))
            if querier is None:
                target = zenoh.QueryTarget.ALL if every_worker else zenoh.QueryTarget.BEST_MATCHING
                querier = self._session.declare_querier(
                    key,
                    target=target,
                    consolidation=zenoh.ConsolidationMode.NONE,
                    timeout=self.timeout,
                )
                self._queriers[(key, every_worker)] = querier
            return querier

    def request(self, path: str, body: dict[str, Any] | None = None) -> dict[str, Any]:
        """Send one request and return its reply body, as the protocol defines them.

        Retries on another worker as the module docstring says; the reply is the
        first one any worker sends.

        Args:
            path: Key under the prefix: ``"robots"`` or ``"<robot>/<endpoint>"``.
            body: Request body (JSON-ready, numpy arrays allowed); None sends no payload.

        Raises:
            QpikError: The subclass of the reply's error code.
            DeadlineExceeded: No reply within the timeout.
        """
        key = f"{self.prefix}/{path}"
        if self.deadline_ms is not None and (body is None or "timeout_ms" not in body):
            body = {**(body or {}), "timeout_ms": self.deadline_ms}
        payload = _payload(body)
        robot, _, endpoint = path.partition("/")
        wait = self.attempt_margin + _budget_ms(endpoint, body) * 1e-3
        deadline = time.monotonic() + self.timeout
        directory = self.directory if endpoint else None
        failed: list[str] = []
        warned: set[str] = set()
        pause = RETRY_PAUSE
        attempts = 0
        while True:
            zid = None if directory is None else directory.choose(robot, failed)
            if zid is None and failed and directory is not None:
                # Every worker known to serve the robot failed once: pause, then try them
                # again (a worker may be back, or the network), pausing longer each round.
                directory.wait(min(pause, max(deadline - time.monotonic(), 0.0)))
                pause = min(2.0 * pause, MAX_RETRY_PAUSE)
                failed.clear()
                zid = directory.choose(robot)
            left = deadline - time.monotonic()
            if left <= 0.0:
                break
            attempts += 1
            if zid is None or directory is None:
                reply = self._attempt(self._ready(key, deadline=deadline), payload, min(wait, left))
            else:
                with directory.in_flight(zid):
                    worker_key = protocol.worker_key(self.prefix, robot, endpoint, zid)
                    querier = self._worker_querier(worker_key, wait) if wait <= left else None
                    if querier is not None:
                        reply = _first_reply(querier.get(payload=payload, encoding=JSON))
                    else:
                        reply = self._attempt(worker_key, payload, min(wait, left))
            if reply is not None:
                return _body(reply, key)
            if zid is None:
                # The shared key got no reply (its worker went away): pause, try again.
                time.sleep(min(pause, max(deadline - time.monotonic(), 0.0)))
                pause = min(2.0 * pause, MAX_RETRY_PAUSE)
                continue
            failed.append(zid)
            if zid not in warned:  # once per worker and call: a denied key fails every time
                warned.add(zid)
                logger.warning("%s: worker %s gave no reply (attempt %d)", key, zid, attempts)
        raise DeadlineExceeded(
            self._silence(
                key,
                f"no worker replied within {self.timeout:g} s "
                f"({attempts} attempt{'s' * (attempts != 1)})",
            )
        )

    def _attempt(self, key: str, payload: bytes | None, wait: float) -> zenoh.Reply | None:
        """Send once on ``key``; return the first reply, or None if none came within ``wait``.

        None also when zenoh ends the query without a reply: nothing serves the key
        (any more), or the worker's transport closed while it was computing.
        """
        return _first_reply(self._query(key, payload, wait))

    def _worker_querier(self, key: str, wait: float) -> zenoh.Querier | None:
        """The querier on a worker's own key whose queries wait ``wait`` [s] for a reply.

        A declared querier's ``get`` costs less than the session's, and the first
        attempt of every request to a worker waits the same. None once the client
        holds ``WORKER_QUERIERS`` of them (workers come and go, waits vary with the
        requests' deadlines): the caller then queries through the session.
        """
        querier = self._worker_queriers.get((key, wait))
        if querier is not None or len(self._worker_queriers) >= WORKER_QUERIERS:
            return querier
        with self._lock:
            querier = self._worker_queriers.get((key, wait))
            full = len(self._worker_queriers) >= WORKER_QUERIERS
            if querier is None and not full and not self._session.is_closed():
                querier = self._session.declare_querier(
                    key, consolidation=zenoh.ConsolidationMode.NONE, timeout=wait
                )
                self._worker_queriers[(key, wait)] = querier
            return querier

    def _query(self, key: str, payload: bytes | None, wait: float) -> zenoh.Handler[zenoh.Reply]:
        """Send one query on ``key`` now; return the handler its replies arrive on."""
        return self._session.get(
            key,
            payload=payload,
            encoding=JSON,
            consolidation=zenoh.ConsolidationMode.NONE,
            timeout=wait,
        )

    def _ready(self, key: str, every_worker: bool = False, deadline: float | None = None) -> str:
        """Return ``key`` once this session knows a queryable for it.

        A session that has just opened, or a worker that has just started, may
        not have exchanged declarations yet; a query sent then finds no route
        and ends at once without a reply. So wait, until ``deadline`` (default:
        the timeout from now), for zenoh's matching status of a querier on the
        key (one cheap check when a worker is known).

        Raises:
            DeadlineExceeded: Still no queryable at the deadline.
        """
        querier = self._querier(key, every_worker)
        if _matching(querier):
            return key
        if deadline is None:
            deadline = time.monotonic() + self.timeout
        while time.monotonic() < deadline:
            time.sleep(MATCHING_POLL)
            if _matching(querier):
                return key
        raise DeadlineExceeded(
            self._silence(
                key, f"no worker serves it (no matching queryable within {self.timeout:g} s)"
            )
        )

    def _silence(self, key: str, finding: str) -> str:
        """The message of a call on ``key`` that got no reply within the timeout.

        ``finding`` while this session reaches some zenoh node (a worker, a router);
        when it reaches none, the endpoints it connects to, where nothing answered.
        """
        try:
            info = self._session.info
            reached = bool(info.peers_zid() or info.routers_zid())
        except zenoh.ZError:  # the session was closed meanwhile: nothing more to say
            reached = True
        if reached:
            return f"{key}: {finding}"
        where = ", ".join(self._endpoints) or "any endpoint of its config"
        return (
            f"{key}: no worker reached: nothing answered at {where} within {self.timeout:g} s "
            "(is a worker or router running and listening there?)"
        )

    # -- endpoints ---------------------------------------------------------------------------

    def robots(self) -> list[dict[str, Any]]:
        """Return the ``info`` of every robot that some worker on the network serves.

        Asks every worker (query target ``ALL``), waits for all of them (at
        most the timeout), and merges their lists by robot name, sorted.
        """
        key = f"{self.prefix}/{protocol.ROBOTS_ENDPOINT}"
        merged: dict[str, dict[str, Any]] = {}
        self._ready(key, every_worker=True)
        for reply in self._querier(key, every_worker=True).get():
            for info in _body(reply, key).get("robots", []):
                merged.setdefault(info["name"], info)
        return [merged[name] for name in sorted(merged)]

    def info(self, robot: str) -> dict[str, Any]:
        """Return the robot's ``info`` (limits are None where the joint has none)."""
        return self.request(f"{robot}/info")

    @overload
    def fk(self, robot: str, q: Any, frame: str | None = None) -> np.ndarray: ...

    @overload
    def fk(self, robot: str, q: Any, *, frames: Sequence[str]) -> dict[str, np.ndarray]: ...

    def fk(
        self,
        robot: str,
        q: Any,
        frame: str | None = None,
        *,
        frames: Sequence[str] | None = None,
    ) -> np.ndarray | dict[str, np.ndarray]:
        """Return the pose of one frame, or of several, in the base frame [m].

        Args:
            robot: The robot's name.
            q: The configuration [rad or m].
            frame: The one frame (default: the tip); not with ``frames``.
            frames: Several distinct frames, one request for all (the protocol's
                ``frames``); not with ``frame``.

        Returns:
            With ``frame`` (or neither), its 4x4 homogeneous transform. With
            ``frames``, a dict from each frame's name to its 4x4 transform, in the
            order asked (one frame in the list still gives a dict).

        Raises:
            InvalidInput: Both ``frame`` and ``frames``, or ``frames`` not a sequence
                of names (the worker checks that they exist and are distinct).
        """
        if frames is None:
            body: dict[str, Any] = {"q": q} if frame is None else {"q": q, "frames": [frame]}
            poses = self.request(f"{robot}/fk", body)["poses"]
            return pose_from_json(next(iter(poses.values())), "poses")
        if frame is not None:
            raise InvalidInput("frames", "either frame or frames, not both", f"frame={frame!r} too")
        if isinstance(frames, (str, bytes)) or not isinstance(frames, Sequence):
            raise InvalidInput("frames", "a sequence of frame names", type(frames).__name__)
        poses = self.request(f"{robot}/fk", {"q": q, "frames": list(frames)})["poses"]
        return {name: pose_from_json(pose, f"poses.{name}") for name, pose in poses.items()}

    def fk_many(self, robot: str, q: Any, frames: Sequence[str]) -> dict[str, np.ndarray]:
        """Return the 4x4 poses of several frames in the base frame [m]: ``fk(frames=...)``."""
        return self.fk(robot, q, frames=frames)

    def jacobian(
        self, robot: str, q: Any, frame: str | None = None, reference: str = "world_aligned"
    ) -> JacobianReply:
        """Return the 6 x dof Jacobian of ``frame`` and its singularity analysis."""
        body = _without_none({"q": q, "frame": frame, "reference": reference})
        return JacobianReply.from_json(self.request(f"{robot}/jacobian", body))

    def statics(
        self,
        robot: str,
        q: Any,
        force: Any,
        torque: Any,
        frame: str | None = None,
        reference: str = "world_aligned",
    ) -> np.ndarray:
        """Return ``tau = J^T [force; torque]`` [N m or N] for a wrench at ``frame``."""
        body = _without_none(
            {
                "q": q,
                "frame": frame,
                "wrench": {"force": force, "torque": torque},
                "reference": reference,
            }
        )
        return np.array(self.request(f"{robot}/statics", body)["tau"], dtype=float)

    def distances(
        self,
        robot: str,
        q: Any,
        obstacles: Iterable[Any] = (),
        *,
        self_collision: bool | None = None,
        max_distance: float | None = None,
    ) -> DistancesReply:
        """Return the signed distances [m] of :meth:`Robot.distances <qpik.robots.Robot.distances>`.

        Args:
            robot: The robot's name.
            q: The configuration [rad or m].
            obstacles: In the base frame: the library's obstacles (``Sphere``, ``Box``,
                ``Capsule``, ``Cylinder``, ``HalfSpace``) or their wire objects.
            self_collision: Whether to report link-link pairs (default: the worker's,
                true).
            max_distance: Leave out pairs farther apart [m] (default, or ``inf``: none).

        Returns:
            The pairs as the library's :class:`~qpik.robots.PairDistance`, in its
            order, with the least distance and its pair.
        """
        body = _without_none(
            {
                "q": q,
                "obstacles": _obstacles(obstacles),
                "self_collision": self_collision,
                "max_distance": None if max_distance == math.inf else max_distance,
            }
        )
        return DistancesReply.from_json(self.request(f"{robot}/distances", body))

    def step(
        self,
        robot: str,
        q: Any,
        tasks: Sequence[dict[str, Any]],
        dt: float,
        *,
        limits: dict[str, Any] | None = None,
        obstacles: Iterable[Any] = (),
        self_collision: bool | None = None,
        collision: dict[str, Any] | None = None,
        velocity_previous: Any = None,
        damping: float | dict[str, Any] | None = None,
        priorities: str | None = None,
        solver: str | None = None,
        compare: bool | None = None,
    ) -> StepReply:
        """Solve one differential-IK step on the worker (fields as in ``docs/protocol.md``).

        ``tasks`` are the protocol's task objects; numpy arrays may stand for
        vectors, and a 4x4 array for a ``target`` pose. ``obstacles`` are the
        library's obstacles or their wire objects; with any, or ``self_collision``,
        the step adds a collision limit (``collision``: its options) and the reply's
        ``collision`` is the library's :class:`~qpik.solvers.CollisionReport`.
        """
        body = _without_none(
            {
                "q": q,
                "dt": dt,
                "tasks": [_task(task, i) for i, task in enumerate(tasks)],
                "limits": limits,
                "obstacles": _obstacles(obstacles),
                "self_collision": self_collision,
                "collision": collision,
                "velocity_previous": velocity_previous,
                "damping": damping,
                "priorities": priorities,
                "solver": solver,
                "compare": compare,
            }
        )
        return StepReply.from_json(self.request(f"{robot}/step", body))

    def ik(
        self,
        robot: str,
        target: Any,
        *,
        frame: str | None = None,
        seed: Any = None,
        tolerance: float | tuple[float, float] | None = None,
        timeout_ms: float | None = None,
        method: str | None = None,
        solver: str | None = None,
        obstacles: Iterable[Any] = (),
        self_collision: bool | None = None,
        minimum_distance: float | None = None,
    ) -> IkReply:
        """Find ``q`` putting ``frame`` at ``target`` on the worker.

        ``target``: a 4x4 pose, a 3-vector position (position-only IK: ``success`` on
        the position error alone), or a wire target, in the base frame [m].
        ``tolerance``: one number for both errors, or ``(position [m], orientation [rad])``.
        ``obstacles`` (the library's or wire objects) and ``self_collision``: a solution
        keeps every pair ``minimum_distance`` [m] apart (method ``"qp"``).
        """
        body = self._ik_body(frame, seed, tolerance, timeout_ms, method, solver)
        body.update(_collision_body(obstacles, self_collision, minimum_distance))
        body["target"] = _ik_target(target, "target")
        return IkReply.from_json(self.request(f"{robot}/ik", body))

    def ik_many(
        self,
        robot: str,
        targets: Iterable[Any],
        *,
        frame: str | None = None,
        seed: Any = None,
        tolerance: float | tuple[float, float] | None = None,
        timeout_ms: float | None = None,
        method: str | None = None,
        solver: str | None = None,
        spread: bool | None = None,
        chunk_size: int | None = None,
        in_flight: int = DEFAULT_IN_FLIGHT,
        obstacles: Iterable[Any] = (),
        self_collision: bool | None = None,
        minimum_distance: float | None = None,
    ) -> list[IkReply]:
        """Solve a batch of targets, over every worker serving the robot; one reply per target.

        The replies come in target order, each exactly as a one-request batch
        gives it (``success`` false with the best iterate where a target's
        share of the budget ran out).

        **Spreading.** With ``spread`` true the batch is cut into chunks of
        ``chunk_size`` targets, and each live worker serving the robot
        (:attr:`directory`) is kept busy with ``in_flight`` of them; a chunk
        whose worker goes silent is sent again to another worker. ``spread``
        None (the default) spreads when discovery is on and more than one
        worker serves the robot, or when the batch holds more than the 1000
        targets one request may; otherwise the batch goes as one request to
        one worker (:meth:`request`). The rules of chunks, shares of the
        budget and failover are in :mod:`qpik.service.batches`.

        **Budget.** ``timeout_ms`` is the whole batch's budget [ms], as in one
        request, where target ``k`` of ``N`` gets the time left divided by
        ``N - k``; spread, it counts from this call and is shared out among
        the chunks. When the budget runs out before a target could start, the
        call raises :class:`DeadlineExceeded` (``field`` ``"timeout_ms"``), as
        one request does; a failover may make a spread batch overrun by up to
        the chunk's budget plus ``attempt_margin``.

        Args:
            robot: The robot's name.
            targets: Targets of ``frame`` in the base frame [m], each as
                :meth:`ik` takes one: a 4x4 pose, a 3-vector position
                (position-only IK) or a wire target.
            frame: The frame to place (default: the tip).
            seed: First configuration tried (default: the middle of the ranges).
            tolerance: One number for both errors, or ``(position [m], orientation [rad])``.
            timeout_ms: The batch's budget [ms], in (0, 60000] (default: the
                client's ``deadline_ms``, else 5 ms per target).
            method: ``"qp"``, ``"pinv"`` or ``"dls"`` (default ``"qp"``).
            solver: QP backend of ``"qp"``.
            spread: True to spread (discovery must be on), False for one
                request, None to decide as above.
            chunk_size: Targets per chunk, 1 to 1000 (default: about
                ``N / (16 workers)``).
            in_flight: Chunks each worker has outstanding, 1 to 16 (default 2:
                one computing while the next one waits on the worker).
            obstacles: The library's obstacles or their wire objects, which every
                solution keeps ``minimum_distance`` away from (method ``"qp"``).
            self_collision: Whether every solution keeps its links that far apart too.
            minimum_distance: The gap kept [m] (default: the worker's, 0.005).

        Raises:
            InvalidInput: A malformed argument, naming it (``targets[3]``,
                ``chunk_size``, ...), or a request the worker refused.
            DeadlineExceeded: The budget ran out before a target could start, or
                no worker replied within the client's ``timeout``.
            QpikError: The subclass of a worker's error reply.
        """
        body = self._ik_body(frame, seed, tolerance, timeout_ms, method, solver)
        body.update(_collision_body(obstacles, self_collision, minimum_distance))
        poses = _targets(targets)
        if spread is not None and not isinstance(spread, bool):
            raise InvalidInput("spread", "True, False or None", repr(spread))
        size = None if chunk_size is None else _count(chunk_size, "chunk_size", MAX_TARGETS)
        depth = _count(in_flight, "in_flight", MAX_IN_FLIGHT)
        directory = self.directory
        if directory is None and spread:
            raise InvalidInput("spread", "a client that discovers workers (discover=True)", "True")
        if spread is None and directory is not None:
            spread = len(directory.serving(robot)) > 1 or len(poses) > MAX_TARGETS
        if not spread or directory is None:
            body["targets"] = poses
            return [IkReply.from_json(r) for r in self.request(f"{robot}/ik", body)["results"]]
        budget_ms = request_timeout_ms(
            body if "timeout_ms" in body else {"timeout_ms": self.deadline_ms},
            min(IK_TIMEOUT_MS_PER_TARGET * len(poses), MAX_TIMEOUT_MS),
        )
        body.pop("timeout_ms", None)
        spread_batch = SpreadBatch(self, directory, robot, body, poses, budget_ms, size, depth)
        replies = spread_batch.run()
        return [IkReply.from_json(reply) for reply in replies]

    def servo(
        self,
        robot: str,
        q: Any,
        command: str = "twist",
        rate_hz: float | None = None,
        *,
        frame: str | None = None,
        on_setpoint: Callable[[Setpoint], None] | None = None,
        on_status: Callable[[ServoStatus], None] | None = None,
        **options: Any,
    ) -> Servo:
        """Open a servo session on a worker serving ``robot``; use it as a context manager.

        Args:
            robot: The robot's name.
            q: The measured start configuration [rad or m].
            command: ``"twist"``, ``"pose"`` or ``"joint_velocity"``.
            rate_hz: Setpoints per second [Hz] (default 100, at most 1000).
            frame: The frame twists and poses move (default: the tip).
            on_setpoint: Called with each :class:`~qpik.service.servo_client.Setpoint`.
            on_status: Called with each :class:`~qpik.service.servo_client.ServoStatus`.
            **options: The request's other fields as the protocol names them
                (``command_timeout_ms``, ``limits``, ``acceleration_limit``,
                ``obstacles``, ``self_collision``, ``collision``, ``singularity``,
                ``horizon``); the library's obstacles are sent as wire objects.

        Raises:
            InvalidInput: A field the worker refused, named.
            DeadlineExceeded: No worker replied within the timeout.
        """
        if "obstacles" in options:
            options["obstacles"] = _obstacles(options["obstacles"]) or []
        body = _without_none({"q": q, "command": command, "rate_hz": rate_hz, "frame": frame})
        reply = self.request(f"{robot}/servo", {**body, **options})
        return Servo(self._session, reply, command, on_setpoint, on_status)

    def _pool(self) -> ThreadPoolExecutor:
        """The threads that wait for the chunks of spread batches (made on first use)."""
        with self._lock:
            if self._batch_pool is None:
                # Threads are made as chunks need them, one per chunk in flight at most.
                self._batch_pool = ThreadPoolExecutor(
                    max_workers=BATCH_THREADS, thread_name_prefix="qpik-batch"
                )
            return self._batch_pool

    def send_chunk(
        self, robot: str, zid: str | None, request: dict[str, Any], wait: float, deadline: float
    ) -> Future[ChunkResults]:
        """Send one chunk of a spread batch now; see :class:`~qpik.service.batches.ChunkSender`."""
        if zid is None:
            key = self._ready(f"{self.prefix}/{robot}/ik", deadline=deadline)
        else:
            key = protocol.worker_key(self.prefix, robot, "ik", zid)
        replies = self._query(key, _payload(request), wait)
        return self._pool().submit(self._chunk_results, replies, key, zid)

    def _chunk_results(
        self, replies: zenoh.Handler[zenoh.Reply], key: str, zid: str | None
    ) -> ChunkResults:
        """Wait for the reply to a chunk sent to worker ``zid`` (None: the shared key).

        Returns:
            The chunk's results, or None when the worker gave no reply in time.

        Raises:
            QpikError: The subclass of the worker's error reply.
        """
        if zid is None or self.directory is None:
            reply = _first_reply(replies)
        else:
            with self.directory.in_flight(zid):
                reply = _first_reply(replies)
        if reply is None:
            return None
        results = _body(reply, key).get("results")
        if not isinstance(results, list):
            raise QpikError(f"{key}: a batch reply without a list of results")
        return results

    @staticmethod
    def _ik_body(
        frame: str | None,
        seed: Any,
        tolerance: float | tuple[float, float] | None,
        timeout_ms: float | None,
        method: str | None,
        solver: str | None,
    ) -> dict[str, Any]:
        if tolerance is None:
            tolerances = None
        elif isinstance(tolerance, (tuple, list)):
            tolerances = {"position": tolerance[0], "orientation": tolerance[1]}
        else:
            tolerances = {"position": tolerance, "orientation": tolerance}
        return _without_none(
            {
                "frame": frame,
                "seed": seed,
                "tolerance": tolerances,
                "timeout_ms": timeout_ms,
                "method": method,
                "solver": solver,
            }
        )

    @staticmethod
    def joint_limits(info: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(lower, upper, max_velocity)`` of an ``info`` reply, ``inf`` where unlimited."""
        joints = info["joints"]
        return (
            none_to_inf([j["lower"] for j in joints], -1.0),
            none_to_inf([j["upper"] for j in joints], 1.0),
            none_to_inf([j["max_velocity"] for j in joints], 1.0),
        )


def _targets(targets: Any) -> list[Any]:
    """The batch's targets as wire values (:func:`_ik_target`), at least one."""
    if isinstance(targets, (str, bytes, dict)) or not isinstance(targets, Iterable):
        raise InvalidInput("targets", "a sequence of poses", type(targets).__name__)
    poses = [_ik_target(target, f"targets[{i}]") for i, target in enumerate(targets)]
    if not poses:
        raise InvalidInput("targets", "a sequence of at least one pose", "none")
    return poses


def _count(value: Any, field: str, most: int | None = None) -> int:
    """An integer >= 1 (and <= ``most``), or ``InvalidInput`` naming ``field``."""
    expected = "an integer >= 1" if most is None else f"an integer from 1 to {most}"
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InvalidInput(field, expected, repr(value))
    if value < 1 or (most is not None and value > most):
        raise InvalidInput(field, expected, repr(value))
    return int(value)


def _seconds(value: Any, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InvalidInput(field, "a number of seconds > 0", repr(value))
    number = float(value)
    if not (number > 0.0 and math.isfinite(number)):
        raise InvalidInput(field, "a finite number of seconds > 0", repr(value))
    return number


def _budget_ms(endpoint: str, body: dict[str, Any] | None) -> float:
    """The deadline [ms] the worker gives a request: its ``timeout_ms`` or the default."""
    given = None if body is None else body.get("timeout_ms")
    if isinstance(given, (int, float)) and not isinstance(given, bool) and given > 0:
        return min(float(given), MAX_TIMEOUT_MS)
    return default_deadline_ms(endpoint, {} if body is None else body)


def _first_reply(replies: zenoh.Handler[zenoh.Reply]) -> zenoh.Reply | None:
    """The first reply on a query's handler; None if zenoh ended it without one, or timed out."""
    for reply in replies:
        if reply.ok is None and _is_zenoh_error(reply):
            return None  # zenoh's own "Timeout": no worker answered in time
        return reply
    return None


def _is_zenoh_error(reply: zenoh.Reply) -> bool:
    """Whether an error reply is zenoh's own (plain text, e.g. ``Timeout``), not a worker's."""
    error = reply.err
    if error is None:
        return False
    payload = error.payload.to_bytes()
    return not payload.startswith(b"{")


def _matching(querier: zenoh.Querier) -> bool:
    """Whether zenoh knows a queryable for the querier's key and target."""
    # zenoh-python 1.10 returns a MatchingStatus here, though its stub says bool.
    status: Any = querier.matching_status
    return bool(status.matching if isinstance(status, zenoh.MatchingStatus) else status)


def _ik_target(value: Any, field: str) -> Any:
    """An ``ik`` target as its wire value.

    A 4x4 array as ``{"matrix"}`` (exact, no quaternion round trip); a flat vector (an
    array, list or tuple of numbers) as the position ``{"position"}``, checked here so
    that a wrong length or a NaN is named by ``field`` (JSON cannot carry a NaN to the
    worker); anything else as given, for the worker to check.

    Raises:
        InvalidInput: A flat vector that is not 3 finite numbers.
    """
    if isinstance(value, np.ndarray):
        if value.shape == (4, 4):
            return {"matrix": value.tolist()}
        if value.ndim == 1:
            return {"position": as_vector(value, 3, field).tolist()}
    elif isinstance(value, (list, tuple)) and not any(
        isinstance(v, (list, tuple, dict, np.ndarray)) for v in value
    ):
        return {"position": as_vector(check_numbers(list(value), field), 3, field).tolist()}
    return value


def _obstacles(obstacles: Iterable[Any]) -> list[Any] | None:
    """The wire list of ``obstacles`` (None for none): the library's obstacles as wire objects.

    Raises:
        InvalidInput: ``obstacles`` is a single obstacle or not a sequence.
    """
    if isinstance(obstacles, (*OBSTACLE_TYPES, str, bytes, dict)) or not isinstance(
        obstacles, Iterable
    ):
        raise InvalidInput("obstacles", "a sequence of obstacles", type(obstacles).__name__)
    wire = [obstacle_to_json(o) if isinstance(o, OBSTACLE_TYPES) else o for o in obstacles]
    return wire or None


def _collision_body(
    obstacles: Iterable[Any], self_collision: bool | None, minimum_distance: float | None
) -> dict[str, Any]:
    """The ``obstacles``, ``self_collision`` and ``collision`` fields of an ``ik`` request."""
    return _without_none(
        {
            "obstacles": _obstacles(obstacles),
            "self_collision": self_collision,
            "collision": None
            if minimum_distance is None
            else {"minimum_distance": minimum_distance},
        }
    )


def _task(task: Any, index: int) -> dict[str, Any]:
    """Task ``index`` of a ``step`` request, a 4x4 ``target`` as ``{"matrix"}`` (in a copy)."""
    if not isinstance(task, dict):
        raise InvalidInput(
            f"tasks[{index}]", "a task object of the protocol (a dict)", type(task).__name__
        )
    target = task.get("target")
    if isinstance(target, np.ndarray) and target.shape == (4, 4):
        return {**task, "target": {"matrix": target.tolist()}}
    return task


def _without_none(body: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in body.items() if v is not None}


def _payload(body: dict[str, Any] | None) -> bytes | None:
    """A request body as compact JSON, numpy arrays as lists (:func:`~qpik.service.codec.encode`).

    Raises:
        InvalidInput: ``body`` holds a NaN, an infinity, or a value that is not JSON.
    """
    if body is None:
        return None
    try:
        return encode(body, arrays=True)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(
            "request", "JSON-ready values (finite numbers, lists, dicts, strings)", str(exc)
        ) from exc


def _body(reply: zenoh.Reply, key: str) -> dict[str, Any]:
    sample = reply.ok
    if sample is not None:
        return decode(sample.payload.to_bytes(), field=f"reply of {key}")
    error = reply.err
    payload = error.payload.to_bytes() if error is not None else b""
    try:
        body = decode(payload, field=f"error reply of {key}") if payload else None
    except InvalidInput:
        body = None
    if body is None:
        # zenoh itself reports e.g. a timeout as an error reply with a plain-text payload.
        text = payload.decode(errors="replace")
        if "timeout" in text.lower():
            raise DeadlineExceeded(f"{key}: {text}") from None
        raise QpikError(f"{key}: error reply that is not qpik JSON: {text}") from None
    raise protocol.error_from_body(body)
