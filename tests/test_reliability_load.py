"""Load: many clients at once get correct answers; a short soak keeps the worker's memory flat.

One real ``qpik serve`` worker. Clients in several threads of this process
(each with its own zenoh session, and one session shared by threads) and in
separate processes send ``fk``, ``jacobian`` and ``step`` requests at the same
time; every answer is checked against the library. The short soak sends a few
thousand requests and reads the worker's resident memory (``/proc``) before
and after; the 100,000-request soak is ``python -m bench soak``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading

import numpy as np
from qpik.robots import load
from qpik.service import Client
from qpik.service.codec import pose_to_json
from qpik.solvers import DiffIK, FrameTask
from service_helpers import (
    rss_bytes,
    worker_fixture,
)

#: A client process: checks every answer itself, prints what it saw as JSON.
CLIENT_SCRIPT = r"""
import json, sys
import numpy as np
from qpik.robots import load
from qpik.service import Client
endpoint, seed, count = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
robot = load("ur5")
rng = np.random.default_rng(seed)
wrong = 0
with Client(connect=endpoint, timeout=30.0) as client:
    for _ in range(count):
        q = robot.random(rng)
        if not np.allclose(client.fk("ur5", q), robot.fk(q), rtol=0, atol=1e-12):
            wrong += 1
        J = client.jacobian("ur5", q).jacobian
        if not np.allclose(J, robot.jacobian(q), rtol=0, atol=1e-12):
            wrong += 1
print(json.dumps({"answered": 2 * count, "wrong": wrong}))
"""


worker = worker_fixture("--robot", "panda", "--robot", "ur5")


def checked_requests(client: Client, seed: int, count: int) -> tuple[int, list[str]]:
    """Send ``count`` rounds of fk, jacobian and step for panda; return (answered, mistakes)."""
    robot = load("panda")
    ik = DiffIK(robot)
    rng = np.random.default_rng(seed)
    answered, mistakes = 0, []
    for i in range(count):
        q = robot.random(rng)
        if not np.allclose(client.fk("panda", q), robot.fk(q), rtol=0, atol=1e-12):
            mistakes.append(f"fk {i}")
        reply = client.jacobian("panda", q, reference="local")
        if not np.allclose(reply.jacobian, robot.jacobian(q, None, "local"), rtol=0, atol=1e-12):
            mistakes.append(f"jacobian {i}")
        target = robot.fk(q)
        target[:3, 3] += rng.uniform(-0.05, 0.05, 3)
        task = {"type": "frame", "target": pose_to_json(target)}
        step = client.step("panda", q, [task], 0.01, compare=False)
        expected = ik.step(q, [FrameTask(robot.tip_frame, target)], 0.01, compare=False)
        if not np.allclose(step.velocity, expected.velocity, rtol=0, atol=1e-8):
            mistakes.append(f"step {i}")
        answered += 3
    return answered, mistakes


def test_many_clients_at_once_get_correct_answers(worker):
    results: dict[str, tuple[int, list[str]]] = {}
    errors: list[str] = []

    def run(name: str, client: Client, seed: int) -> None:
        try:
            results[name] = checked_requests(client, seed, 40)
        except Exception as exc:  # recorded and asserted on below
            errors.append(f"{name}: {type(exc).__name__}: {exc}")

    processes = [
        subprocess.Popen(
            [sys.executable, "-c", CLIENT_SCRIPT, worker.endpoint, str(seed), "60"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for seed in (101, 102)
    ]
    try:
        own = [Client(connect=worker.endpoint, timeout=30.0) for _ in range(3)]
        shared = Client(connect=worker.endpoint, timeout=30.0)
        threads = [
            threading.Thread(target=run, args=(f"own-{i}", client, i))
            for i, client in enumerate(own)
        ] + [threading.Thread(target=run, args=(f"shared-{i}", shared, 10 + i)) for i in range(3)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(120.0)
        for client in [*own, shared]:
            client.close()
        outputs = [process.communicate(timeout=120.0) for process in processes]
    finally:
        for process in processes:
            if process.poll() is None:
                process.kill()
                process.wait()
    assert errors == []
    assert sorted(results) == ["own-0", "own-1", "own-2", "shared-0", "shared-1", "shared-2"]
    for name, (answered, mistakes) in results.items():
        assert answered == 120 and mistakes == [], name
    for process, (stdout, stderr) in zip(processes, outputs, strict=True):
        assert process.returncode == 0, stderr
        assert json.loads(stdout) == {"answered": 120, "wrong": 0}
    assert worker.process.poll() is None


def test_short_soak_keeps_the_workers_memory_flat(worker):
    robot = load("ur5")
    rng = np.random.default_rng(5)
    configurations = [robot.random(rng) for _ in range(50)]
    with Client(connect=worker.endpoint, timeout=30.0) as client:
        for q in configurations * 20:  # warm: allocator pools, zenoh buffers, caches
            client.fk("ur5", q)
        start = rss_bytes(worker.process.pid)
        for i in range(4000):
            q = configurations[i % 50]
            if i % 2:
                client.fk("ur5", q)
            else:
                client.jacobian("ur5", q)
        end = rss_bytes(worker.process.pid)
    growth = (end - start) / start
    print(
        f"\nshort soak, 4000 requests: RSS {start / 2**20:.1f} -> {end / 2**20:.1f} MiB "
        f"({growth:+.2%})"
    )
    assert growth < 0.05
