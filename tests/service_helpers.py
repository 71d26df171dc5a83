"""Start and stop real ``qpik serve`` workers on free loopback ports, for the service tests."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

QPIK = Path(sys.executable).with_name("qpik")
START_TIMEOUT = 60.0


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


@dataclass
class WorkerProcess:
    process: subprocess.Popen
    endpoint: str
    log: Path
    zid: str = ""

    def log_text(self) -> str:
        return self.log.read_text()


def start_worker(
    tmp: Path, *args: str, connect: str | None = None, prefix: str = "qpik"
) -> WorkerProcess:
    """Start ``qpik serve`` and return once its liveliness token is visible."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = tmp / f"worker-{endpoint.rsplit(':', 1)[1]}.log"
    command = [str(QPIK), "serve", "--listen", endpoint, "--prefix", prefix, *args]
    if connect is not None:
        command += ["--connect", connect]
    with open(log, "w") as sink:
        process = subprocess.Popen(command, stdout=sink, stderr=subprocess.STDOUT)
    worker = WorkerProcess(process, endpoint, log)
    deadline = time.monotonic() + START_TIMEOUT
    try:
        with zenoh.open(session_config([endpoint])) as session:
            while time.monotonic() < deadline:
                if process.poll() is not None:
                    raise RuntimeError(
                        f"qpik serve exited {process.returncode}: {worker.log_text()}"
                    )
                tokens = [
                    str(reply.ok.key_expr)
                    for reply in session.liveliness().get(f"{prefix}/@workers/*", timeout=1.0)
                    if reply.ok is not None
                ]
                if tokens:
                    worker.zid = tokens[0].rsplit("/", 1)[1]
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
