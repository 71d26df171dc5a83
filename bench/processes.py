"""Worker processes for the suites that go through the network: start, await, stop.

Each worker is a real ``qpik serve`` process listening on a free loopback TCP
port; a suite waits for its liveliness token (``<prefix>/@workers/*``) before
sending anything, and stops it with SIGTERM (the CLI's clean shutdown), then
SIGKILL if it does not exit.
"""

from __future__ import annotations

import contextlib
import json
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import zenoh

#: The ``qpik`` console script of the interpreter running the suite.
QPIK = Path(sys.executable).with_name("qpik")

#: How long a worker may take to come up (imports, robot models, zenoh) [s].
START_TIMEOUT = 60.0


def free_port() -> int:
    """Return a TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def peer_config(listen: Sequence[str] = (), connect: Sequence[str] = ()) -> zenoh.Config:
    """Return a zenoh peer config on explicit endpoints only (no multicast scouting)."""
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return config


def start_worker(
    robots: Sequence[str], endpoint: str, prefix: str = "qpik"
) -> subprocess.Popen[bytes]:
    """Start ``qpik serve`` for ``robots`` listening on ``endpoint`` under ``prefix``."""
    command = [str(QPIK), "serve", "--listen", endpoint, "--prefix", prefix]
    for robot in robots:
        command += ["--robot", robot]
    command += ["--log-level", "WARNING"]
    return subprocess.Popen(command, stdin=subprocess.DEVNULL)


def wait_for_token(
    session: zenoh.Session,
    key: str,
    process: subprocess.Popen[bytes],
    timeout: float = START_TIMEOUT,
) -> None:
    """Return once a liveliness token matches ``key``; raise if ``process`` dies or times out."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"{process.args!r} exited with {process.returncode}")
        if any(reply.ok is not None for reply in session.liveliness().get(key, timeout=1.0)):
            return
        time.sleep(0.1)
    raise RuntimeError(f"no liveliness token {key} within {timeout:g} s")


def stop(processes: Sequence[subprocess.Popen[bytes]], timeout: float = 20.0) -> None:
    """SIGTERM every process, then SIGKILL those still running after ``timeout`` [s]."""
    for process in processes:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
    for process in processes:
        try:
            process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


@contextlib.contextmanager
def workers(robots: Sequence[str], prefixes: Sequence[str]) -> Iterator[list[str]]:
    """Run one ``qpik serve`` per prefix; yield their endpoints once all are live."""
    endpoints = [f"tcp/127.0.0.1:{free_port()}" for _ in prefixes]
    started = [
        start_worker(robots, endpoint, prefix)
        for endpoint, prefix in zip(endpoints, prefixes, strict=True)
    ]
    try:
        with zenoh.open(peer_config(connect=endpoints)) as session:
            for process, prefix in zip(started, prefixes, strict=True):
                wait_for_token(session, f"{prefix}/@workers/*", process)
        yield endpoints
    finally:
        stop(started)
