"""Start and stop real ``qpik serve`` workers and ``qpik router`` routers on free loopback ports.

Shared by the service, reliability and security tests. Every process is
stopped by the fixture that started it (``stop_worker``: SIGTERM, then
SIGKILL; ``kill``: SIGKILL at once).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh
from jsonschema import Draft202012Validator
from qpik.service.schemas import COMMON, SCHEMAS
from referencing import Registry, Resource

QPIK = Path(sys.executable).with_name("qpik")
START_TIMEOUT = 60.0


#: The protocol's shared definitions, where the message schemas' references resolve.
REGISTRY = Registry().with_resource("urn:qpik:common", Resource.from_contents(COMMON))


def validate(schema: str, body: dict) -> None:
    """Assert that ``body`` is a valid ``schema`` message (``"step.reply"``, ``"error"``, ...)."""
    validator = Draft202012Validator(SCHEMAS[schema], registry=REGISTRY)
    errors = [e.message for e in validator.iter_errors(body)]
    assert not errors, f"{schema}: {errors}"


def schema_accepts(schema: str, body: dict) -> bool:
    """Whether ``body`` is a valid ``schema`` message."""
    return Draft202012Validator(SCHEMAS[schema], registry=REGISTRY).is_valid(body)


def run_cli(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess:
    """Run ``qpik *args`` (a query command) to its end; its exit code, stdout and stderr."""
    return subprocess.run(
        [str(QPIK), *args],
        input=stdin,
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PYTHONWARNINGS": "ignore"},
    )


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def session_config(connect: list[str]) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("connect/endpoints", json.dumps(connect))
    return config


def client_session_config(connect: str) -> zenoh.Config:
    """A zenoh *client* session connected to a router (listening on nothing)."""
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps([connect]))
    return config


#: The zenoh lease [ms] of the workers that ``peer_config_file`` configures: a hung worker
#: is declared gone after about this long.
LEASE_MS = 1000


def peer_config_file(tmp: Path, name: str, lease_ms: int = LEASE_MS) -> Path:
    """A worker's zenoh config: a peer, no multicast, a short lease (endpoints from flags)."""
    path = tmp / f"{name}.json5"
    path.write_text(
        "{ mode: 'peer', listen: { endpoints: [] }, scouting: { multicast: { enabled: false } },\n"
        f"  transport: {{ link: {{ tx: {{ lease: {lease_ms}, keep_alive: 4 }} }} }} }}\n"
    )
    return path


def raw_get(
    session: zenoh.Session, key: str, payload: bytes | None, timeout: float = 20.0
) -> list[zenoh.Reply]:
    """All replies to one query (BEST_MATCHING, no consolidation), as any client sees them."""
    return list(
        session.get(
            key,
            payload=payload,
            encoding=zenoh.Encoding.APPLICATION_JSON,
            consolidation=zenoh.ConsolidationMode.NONE,
            timeout=timeout,
        )
    )


def only_reply(session: zenoh.Session, key: str, body: dict | bytes | None) -> tuple[bool, dict]:
    """The one reply to a query (asserted), as ``(ok, JSON body)``; JSON both ways, own key."""
    payload = body if isinstance(body, bytes) or body is None else json.dumps(body).encode()
    replies = raw_get(session, key, payload)
    assert len(replies) == 1, f"{key}: {len(replies)} replies to {payload!r:.200}"
    reply = replies[0]
    if reply.ok is not None:
        assert reply.ok.encoding == zenoh.Encoding.APPLICATION_JSON
        assert str(reply.ok.key_expr) == key
        return True, json.loads(reply.ok.payload.to_bytes())
    assert reply.err is not None and reply.err.encoding == zenoh.Encoding.APPLICATION_JSON
    return False, json.loads(reply.err.payload.to_bytes())


@dataclass
class WorkerProcess:
    process: subprocess.Popen
    endpoint: str
    log: Path
    zid: str = ""

    def log_text(self) -> str:
        return self.log.read_text()


def start_worker(
    tmp: Path,
    *args: str,
    connect: str | None = None,
    prefix: str = "qpik",
    listen: bool = True,
    probe: zenoh.Config | None = None,
    endpoint: str | None = None,
) -> WorkerProcess:
    """Start ``qpik serve`` and return once its liveliness token is visible.

    Args:
        tmp: Folder of the log file.
        *args: More ``qpik serve`` arguments.
        connect: Endpoint to connect to.
        prefix: Key prefix.
        listen: Listen on a free port of its own (False for ``--mode client``).
        probe: Session config that sees the worker's token (default: a peer
            connected to the worker's own endpoint, or to ``connect``).
        endpoint: Where to listen (default: ``tcp/127.0.0.1:<free port>``).
    """
    if not listen:
        endpoint = ""
    elif endpoint is None:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = tmp / f"worker-{endpoint.rsplit(':', 1)[1] if listen else free_port()}.log"
    command = [str(QPIK), "serve", "--prefix", prefix, *args]
    if listen:
        command += ["--listen", endpoint]
    if connect is not None:
        command += ["--connect", connect]
    with open(log, "w") as sink:
        process = subprocess.Popen(command, stdout=sink, stderr=subprocess.STDOUT)
    worker = WorkerProcess(process, endpoint, log)
    deadline = time.monotonic() + START_TIMEOUT
    if probe is None:
        probe = session_config([endpoint if listen else str(connect)])
    try:
        with zenoh.open(probe) as session:
            while time.monotonic() < deadline:
                if process.poll() is not None:
                    raise RuntimeError(
                        f"qpik serve exited {process.returncode}: {worker.log_text()}"
                    )
                started = worker.log_text()
                tokens = [
                    str(reply.ok.key_expr).rsplit("/", 1)[1]
                    for reply in session.liveliness().get(f"{prefix}/@workers/*", timeout=1.0)
                    if reply.ok is not None
                ]
                # Other workers may share the network: this one's zid is in its start-up line.
                mine = [zid for zid in tokens if f"qpik worker {zid} listening" in started]
                if mine:
                    worker.zid = mine[0]
                    return worker
                time.sleep(0.1)
        raise RuntimeError(f"qpik serve not ready after {START_TIMEOUT} s: {worker.log_text()}")
    except BaseException:
        stop_worker(worker)
        raise


def stop_worker(worker: WorkerProcess) -> int:
    if worker.process.poll() is None:
        worker.process.send_signal(signal.SIGTERM)
        try:
            worker.process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            worker.process.kill()
            worker.process.wait()
    return worker.process.returncode


def kill(process: subprocess.Popen) -> None:
    """SIGKILL ``process`` (if it still runs) and reap it."""
    if process.poll() is None:
        process.kill()
    process.wait()


@dataclass
class RouterProcess:
    process: subprocess.Popen
    endpoint: str
    log: Path

    def log_text(self) -> str:
        return self.log.read_text()


def start_router(tmp: Path, *args: str, endpoint: str | None = None) -> RouterProcess:
    """Start ``qpik router`` on ``endpoint`` (default: a free port); return once it listens."""
    endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
    log = tmp / f"router-{endpoint.rsplit(':', 1)[1]}-{time.monotonic_ns()}.log"
    with open(log, "w") as sink:
        process = subprocess.Popen(
            [str(QPIK), "router", "--listen", endpoint, *args],
            stdout=sink,
            stderr=subprocess.STDOUT,
        )
    router = RouterProcess(process, endpoint, log)
    deadline = time.monotonic() + START_TIMEOUT
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"qpik router exited {process.returncode}: {router.log_text()}")
        if "zenoh router" in router.log_text():
            return router
        time.sleep(0.05)
    kill(process)
    raise RuntimeError(f"qpik router not ready after {START_TIMEOUT} s: {router.log_text()}")


def rss_bytes(pid: int) -> int:
    """Resident set size of a process [bytes], from ``/proc/<pid>/status`` (Linux)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError(f"no VmRSS for process {pid}")


# -- module-scoped fixtures: one worker process per test module, and its client and session


def worker_fixture(*args: str) -> Any:
    """A module-scoped fixture ``worker``: ``qpik serve *args`` for the module's tests."""

    @pytest.fixture(scope="module")
    def worker(tmp_path_factory: pytest.TempPathFactory) -> Iterator[WorkerProcess]:
        process = start_worker(tmp_path_factory.mktemp("worker"), *args)
        yield process
        stop_worker(process)

    return worker


def client_fixture(timeout: float = 10.0) -> Any:
    """A module-scoped fixture ``client``: a :class:`Client` of the module's ``worker``."""
    from qpik.service import Client

    @pytest.fixture(scope="module")
    def client(worker: WorkerProcess) -> Iterator[Client]:
        with Client(connect=worker.endpoint, timeout=timeout) as client:
            yield client

    return client


def session_fixture() -> Any:
    """A module-scoped fixture ``session``: a zenoh session connected to the module's ``worker``."""

    @pytest.fixture(scope="module")
    def session(worker: WorkerProcess) -> Iterator[zenoh.Session]:
        with zenoh.open(session_config([worker.endpoint])) as session:
            yield session

    return session
