"""What a new user meets first: start-up on a shared host, scripts that end, the CLI's help.

Real ``qpik serve`` / ``qpik router`` processes and real zenoh sessions on loopback with
free ports, as in ``test_service_e2e.py``.
"""

from __future__ import annotations

import errno
import json
import os
import re
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from qpik.robots import InvalidInput, QpikError, UnknownFrame, load
from qpik.service import Client, Worker
from qpik.service.cli import main
from qpik.service.config import build_config
from qpik.service.protocol import worker_key
from qpik.service.session import EndpointInUse
from qpik.solvers import DeadlineExceeded
from service_helpers import (
    QPIK,
    WorkerProcess,
    client_fixture,
    client_session_config,
    free_port,
    only_reply,
    start_router,
    start_worker,
    stop_worker,
    worker_fixture,
)

#: The worker's and router's default listen endpoint (``qpik.service.config``).
DEFAULT_PORT = 7447

#: A script or command that should end promptly gets this long on a loaded two-core host [s].
PROMPT = 15.0


def run(*command: str, stdin: str | None = None, timeout: float = 60.0) -> tuple[int, str, str]:
    """Run a command; return its exit code, stdout and stderr."""
    result = subprocess.run(
        command,
        input=stdin,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "PYTHONWARNINGS": "ignore"},
    )
    return result.returncode, result.stdout, result.stderr


def listening_ports(pid: int) -> set[int]:
    """The TCP ports process ``pid`` listens on, from ``/proc`` (Linux), not from its logs."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:  # closed meanwhile
            continue
        if target.startswith("socket:["):
            inodes.add(target[len("socket:[") : -1])
    ports = set()
    for table in ("tcp", "tcp6"):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and fields[9] in inodes:  # 0A: LISTEN
                ports.add(int(fields[1].rsplit(":", 1)[1], 16))
    return ports


def held_port(port: int = 0) -> socket.socket | None:
    """A socket listening on ``127.0.0.1:port``; None when another process holds it already."""
    sock = socket.socket()
    try:
        sock.bind(("127.0.0.1", port))
    except OSError as exc:
        sock.close()
        if exc.errno != errno.EADDRINUSE:
            raise
        return None
    sock.listen()
    return sock


worker = worker_fixture("--robot", "panda")


# -- 1. start-up on a host that already runs qpik --------------------------------------------


def test_two_client_mode_workers_on_one_host_both_serve(tmp_path):
    router = start_router(tmp_path)
    probe = client_session_config(router.endpoint)
    workers: list[WorkerProcess] = []
    try:
        for _ in range(2):
            workers.append(
                start_worker(
                    tmp_path,
                    "--robot",
                    "ur5",
                    "--mode",
                    "client",
                    connect=router.endpoint,
                    listen=False,
                    probe=probe,
                )
            )
        robot = load("ur5")
        q = [0.1, -0.5, 0.4, -1.0, 0.3, 0.2]
        with zenoh.open(probe) as session:
            for process in workers:
                assert process.process.poll() is None
                assert listening_ports(process.process.pid) == set()
                assert f"qpik worker {process.zid} listening on no endpoint" in process.log_text()
                ok, body = only_reply(
                    session, worker_key("qpik", "ur5", "fk", process.zid), {"q": q}
                )
                assert ok, body
                pose = np.array(body["poses"]["tool0"]["position"])
                np.testing.assert_allclose(pose, robot.fk(q)[:3, 3], rtol=0, atol=1e-12)
        with Client(config=client_session_config(router.endpoint), timeout=30.0) as client:
            deadline = time.monotonic() + 30.0
            while len(client.directory.serving("ur5")) < 2 and time.monotonic() < deadline:
                client.directory.wait(0.5)
            assert sorted(client.directory.serving("ur5")) == sorted(w.zid for w in workers)
            for _ in range(4):  # spread over both
                np.testing.assert_allclose(client.fk("ur5", q), robot.fk(q), atol=1e-12)
    finally:
        for process in workers:
            stop_worker(process)
        router.process.terminate()
        router.process.wait(timeout=20)


def in_use_line(command: str, port: int) -> str:
    return (
        f"qpik {command}: listen: tcp/127.0.0.1:{port} is already in use by another process; "
        f"choose a free port with --listen tcp/127.0.0.1:<port>, or --listen tcp/127.0.0.1:0 "
        "for one the system picks (reachable then only through --connect)"
    )


@pytest.mark.parametrize(
    "command",
    [
        ("serve", "--robot", "ur5"),
        ("serve", "--robot", "ur5", "--mode", "router"),
        ("router",),
    ],
    ids=["serve-peer", "serve-router", "router"],
)
@pytest.mark.parametrize("default", [False, True], ids=["listen-taken", "default-taken"])
def test_a_taken_listen_port_is_one_clear_line(command, default):
    sock = held_port(DEFAULT_PORT if default else 0)
    port = DEFAULT_PORT if sock is None else sock.getsockname()[1]  # None: held elsewhere
    listen = () if default else ("--listen", f"tcp/127.0.0.1:{port}")
    try:
        code, out, err = run(str(QPIK), *command, *listen, timeout=60.0)
    finally:
        if sock is not None:
            sock.close()
    assert (code, out) == (1, "")
    assert err.splitlines() == [in_use_line(command[0], port)]


@pytest.mark.parametrize("side", ["worker", "client"])
def test_a_taken_listen_port_is_endpoint_in_use_in_the_library(side):
    sock = held_port()
    assert sock is not None
    endpoint = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
    config = build_config(listen=[endpoint])
    try:
        with pytest.raises(EndpointInUse) as info:
            if side == "worker":
                Worker([load("ur5")], config).open()
            else:
                Client(config=config, timeout=1.0)
    finally:
        sock.close()
    error = info.value
    assert isinstance(error, QpikError) and isinstance(error, OSError)
    assert (error.endpoint, error.field) == (endpoint, "listen")
    assert str(error).startswith(f"listen: {endpoint} is already in use by another process; ")


# -- 2. scripts that end without close() ----------------------------------------------------


def script_lines(connect: str) -> dict[str, str]:
    """Scripts that print a result and end without closing what they opened."""
    client = f"from qpik.service import Client\nclient = Client(connect={connect!r})\n"
    return {
        "client": client + "print(client.fk('panda', [0.0] * 7)[2, 3])\n",
        "client-batch": client
        + textwrap.dedent(
            """\
            targets = [client.fk('panda', [0.1 * k] * 7) for k in range(3)]
            # a budget that a loaded machine cannot spend: the test is about exiting
            replies = client.ik_many('panda', targets, spread=True, chunk_size=1, timeout_ms=1000.0)
            print(all(reply.success for reply in replies))
            """
        ),
        "client-in-a-thread": client
        + textwrap.dedent(
            """\
            import threading, time

            def later():
                time.sleep(0.5)  # the main thread has returned by now
                print(client.fk('panda', [0.0] * 7)[2, 3], flush=True)

            threading.Thread(target=later).start()
            """
        ),
        "worker-and-client": textwrap.dedent(
            """\
            import socket
            from qpik.robots import load
            from qpik.service import Client, Worker
            from qpik.service.config import build_config

            with socket.socket() as sock:
                sock.bind(("127.0.0.1", 0))
                endpoint = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
            worker = Worker([load("panda")], build_config(listen=[endpoint]))
            worker.open()
            client = Client(connect=endpoint)
            print(client.fk('panda', [0.0] * 7)[2, 3])
            """
        ),
    }


@pytest.mark.parametrize(
    "name", ["client", "client-batch", "client-in-a-thread", "worker-and-client"]
)
def test_a_script_that_never_closes_exits_normally(worker, name):
    script = script_lines(worker.endpoint)[name]
    start = time.monotonic()
    try:
        code, out, err = run(sys.executable, "-c", script, timeout=60.0)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"{name}: still running after 60 s; printed {exc.stdout!r}")
    elapsed = time.monotonic() - start
    assert code == 0, err
    printed = out.split()
    assert len(printed) == 1, (out, err)
    if name == "client-batch":
        assert printed == ["True"]
    else:
        assert float(printed[0]) == pytest.approx(load("panda").fk(np.zeros(7))[2, 3], abs=1e-12)
    assert elapsed < PROMPT


# -- 3. nothing to answer --------------------------------------------------------------------


@pytest.mark.parametrize(
    "command",
    [("robots",), ("info", "ur5"), ("fk", "ur5", "--q", *["0"] * 6)],
    ids=["robots", "info", "fk"],
)
def test_the_cli_names_the_endpoint_where_nothing_answered(command):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    start = time.monotonic()
    code, out, err = run(str(QPIK), *command, "--connect", endpoint, "--timeout", "1")
    elapsed = time.monotonic() - start
    assert (code, out) == (1, "")
    key = "qpik/robots" if command[0] == "robots" else f"qpik/ur5/{command[0]}"
    assert err.splitlines() == [
        f"qpik {command[0]}: timeout: {key}: no worker reached: nothing answered at {endpoint} "
        "within 1 s (is a worker or router running and listening there?)"
    ]
    assert 1.0 <= elapsed < 1.0 + PROMPT / 2


def test_a_client_that_reaches_nothing_names_its_endpoints():
    endpoints = [f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"]
    with Client(connect=endpoints, timeout=0.5) as client:
        with pytest.raises(DeadlineExceeded) as info:
            client.info("ur5")
    assert str(info.value) == (
        f"qpik/ur5/info: no worker reached: nothing answered at {', '.join(endpoints)} "
        "within 0.5 s (is a worker or router running and listening there?)"
    )


QUERY_COMMANDS = (
    "robots",
    "info",
    "fk",
    "jacobian",
    "statics",
    "distances",
    "ik",
    "step",
    "servo",
)


def help_text(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    with pytest.raises(SystemExit) as info:
        main([*argv, "--help"])
    assert info.value.code == 0
    return capsys.readouterr().out


def test_every_query_command_takes_a_timeout_in_seconds(capsys):
    # A long name stands alone on its line, its help wrapped onto the next.
    listed = re.findall(r"^    (\w+)(?: |$)", help_text(capsys), re.MULTILINE)
    assert sorted(listed) == sorted(("serve", "router", *QUERY_COMMANDS))
    for command in QUERY_COMMANDS:
        text = " ".join(help_text(capsys, command).split())  # argparse wraps its lines
        assert (
            "--timeout SECONDS how long to wait for the reply, retries included (default: 10)"
            in text
        ), command


# -- 4. qpik step --help ---------------------------------------------------------------------


def test_step_help_shows_a_request_body_that_a_worker_accepts(worker, capsys):
    text = help_text(capsys, "step")
    assert 'docs/protocol.md, section "step"' in text
    found = re.search(r'^  (\{"q".*?\}\]\})$', text, re.MULTILINE | re.DOTALL)
    assert found is not None, text
    body = json.loads(found.group(1))
    assert set(body) == {"q", "dt", "tasks"} and body["tasks"][0]["type"] == "frame"
    code, out, err = run(
        str(QPIK), "step", "panda", "--request", "-", "--connect", worker.endpoint, stdin=found[1]
    )
    assert code == 0, err
    reply = json.loads(out)
    assert reply["status"] == "ok" and len(reply["velocity"]) == 7


# -- 5. fk of several frames -----------------------------------------------------------------


client = client_fixture(timeout=20.0)


def test_fk_of_several_frames_is_a_dict_of_each_frames_pose(client, panda, rng):
    q = panda.random(rng)
    frames = [str(f) for f in rng.choice(panda.frames, size=4, replace=False)]
    poses = client.fk("panda", q, frames=frames)
    assert list(poses) == frames
    for frame in frames:
        np.testing.assert_allclose(poses[frame], panda.fk(q, frame), rtol=0, atol=1e-12)
    one = client.fk("panda", q, frames=frames[:1])
    assert list(one) == frames[:1]
    np.testing.assert_allclose(one[frames[0]], panda.fk(q, frames[0]), rtol=0, atol=1e-12)
    # The one-frame call is unchanged: an array.
    np.testing.assert_allclose(client.fk("panda", q), panda.fk(q), rtol=0, atol=1e-12)
    tip = client.fk("panda", q, frames[1])
    assert isinstance(tip, np.ndarray)
    np.testing.assert_allclose(tip, panda.fk(q, frames[1]), rtol=0, atol=1e-12)


def test_fk_frames_errors_name_the_field(client):
    q = np.zeros(7)
    with pytest.raises(InvalidInput, match="^frames: expected either frame or frames, not both"):
        client.fk("panda", q, "panda_link7", frames=["panda_link7"])
    with pytest.raises(InvalidInput, match="^frames: expected a sequence of frame names, got str"):
        client.fk("panda", q, frames="panda_link7")
    with pytest.raises(UnknownFrame) as info:
        client.fk("panda", q, frames=["panda_link7", "nowhere"])
    assert info.value.field == "frames[1]"
    with pytest.raises(InvalidInput) as invalid:
        client.fk("panda", q, frames=["panda_link7", "panda_link7"])
    assert invalid.value.field == "frames[1]"


@pytest.mark.parametrize("suffix", ["", ":"])
def test_a_model_file_without_its_tip_asks_for_it(suffix):
    """``--robot arm.urdf`` and ``--robot arm.urdf:`` both get the PATH:TIP advice."""
    from qpik.robots import MissingTipFrame
    from qpik.robots.catalog import CATALOG, robots_folder
    from qpik.service.cli import load_robot

    path = robots_folder() / CATALOG["ur5"].urdf
    with pytest.raises(MissingTipFrame, match=re.escape(f"give it as '{path}:TIP'")) as info:
        load_robot(f"{path}{suffix}")
    assert info.value.candidates == ("ee_link", "tool0")
