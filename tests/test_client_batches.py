"""``Client.ik_many`` spreading a batch over real workers: order, spreading, failover, input.

Two real ``qpik serve`` processes on loopback serve panda under one prefix; a
discovering :class:`~qpik.service.Client` cuts a batch into chunks and keeps
both busy. The answers are checked against one request per target and against
Pinocchio's FK; which worker did what is read from the workers' own DEBUG logs
(one ``on panda/ik: ok`` line per request answered).
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from qpik.robots import InvalidInput, Robot, UnknownFrame
from qpik.service import Client
from qpik.solvers import DeadlineExceeded
from service_helpers import WorkerProcess, kill, peer_config_file, start_worker, stop_worker

ARGS = ("--robot", "panda", "--log-level", "DEBUG")
#: A budget per target far above what a reachable panda target needs [ms]: the answers
#: then depend on the target alone (the restarts are seeded), not on the time left.
GENEROUS_MS = 200.0


def answered(worker: WorkerProcess) -> int:
    """``ik`` requests the worker answered, from its DEBUG log."""
    return sum(1 for line in worker.log_text().splitlines() if " on panda/ik: ok" in line)


def wait_for(condition: Callable[[], bool], timeout: float, what: str) -> None:
    start = time.monotonic()
    while not condition():
        assert time.monotonic() - start < timeout, f"{what}: not within {timeout} s"
        time.sleep(0.005)


def reachable(robot: Robot, count: int, seed: int) -> list[np.ndarray]:
    """Tip poses of random configurations within the limits: targets IK can reach."""
    rng = np.random.default_rng(seed)
    return [robot.fk(robot.random(rng)) for _ in range(count)]


def start_pair(tmp_path, *more: str) -> tuple[WorkerProcess, WorkerProcess]:
    first = start_worker(tmp_path, *ARGS, *more)
    try:
        second = start_worker(tmp_path, *ARGS, *more, connect=first.endpoint)
    except BaseException:
        stop_worker(first)
        raise
    return first, second


def discovering(first: WorkerProcess, second: WorkerProcess, **options) -> Client:
    """A client that has seen both workers' tokens."""
    client = Client(connect=[first.endpoint, second.endpoint], timeout=30.0, **options)
    directory = client.directory
    assert directory is not None
    wait_for(lambda: len(directory.serving("panda")) == 2, 10.0, "both workers seen")
    return client


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[WorkerProcess, ...]]:
    first, second = start_pair(tmp_path_factory.mktemp("batches"))
    yield first, second
    stop_worker(first)
    stop_worker(second)


@pytest.fixture(scope="module")
def client(pair: tuple[WorkerProcess, WorkerProcess]) -> Iterator[Client]:
    with discovering(*pair) as opened:
        yield opened


def test_a_spread_batch_equals_one_request_per_target_in_order(pair, client, panda):
    targets = reachable(panda, 40, seed=3)
    before = [answered(worker) for worker in pair]
    spread = client.ik_many("panda", targets, timeout_ms=GENEROUS_MS * len(targets), chunk_size=3)
    chunks = [answered(worker) - b for worker, b in zip(pair, before, strict=True)]
    # 14 chunks of at most 3 targets, each answered once, by both workers.
    assert sum(chunks) == 14 and min(chunks) >= 1, chunks
    one_by_one = [client.ik("panda", target, timeout_ms=GENEROUS_MS) for target in targets]
    unsplit = client.ik_many("panda", targets, timeout_ms=GENEROUS_MS * 40, spread=False)
    assert len(spread) == len(one_by_one) == len(unsplit) == 40
    for index, (got, alone, whole) in enumerate(zip(spread, one_by_one, unsplit, strict=True)):
        for other in (alone, whole):
            np.testing.assert_array_equal(got.q, other.q, err_msg=f"target {index}")
            assert (got.success, got.iterations, got.restarts, got.status) == (
                other.success,
                other.iterations,
                other.restarts,
                other.status,
            ), index
        assert got.success, index
        np.testing.assert_allclose(panda.fk(got.q)[:3, 3], targets[index][:3, 3], atol=1e-4)
        assert got.time_ms > 0.0


def test_the_default_spreads_over_both_workers_and_one_request_does_not(pair, client, panda):
    targets = reachable(panda, 64, seed=5)
    before = [answered(worker) for worker in pair]
    replies = client.ik_many("panda", targets, timeout_ms=GENEROUS_MS * 64)
    chunks = [answered(worker) - b for worker, b in zip(pair, before, strict=True)]
    assert [r.success for r in replies] == [True] * 64
    # The default chunk size (2 targets for 64 over 2 workers): each worker is given two
    # at once, then one more each time it answers.
    assert sum(chunks) == 32 and min(chunks) >= 2, chunks
    before = [answered(worker) for worker in pair]
    client.ik_many("panda", targets[:8], timeout_ms=GENEROUS_MS * 8, spread=False)
    assert sum(answered(worker) - b for worker, b in zip(pair, before, strict=True)) == 1


def test_a_batch_larger_than_one_request_is_cut_into_requests(pair, client, panda):
    targets = [panda.fk(panda.middle())] * 1001  # easy: the seed is next to the answer
    replies = client.ik_many("panda", targets, timeout_ms=30_000.0)
    assert len(replies) == 1001 and all(reply.success for reply in replies)
    with pytest.raises(InvalidInput) as info:
        client.ik_many("panda", targets, spread=False)
    assert info.value.field == "targets"


def test_the_budget_is_shared_among_the_targets_over_the_workers(client):
    unreachable = np.eye(4)
    unreachable[:3, 3] = [5.0, 0.0, 0.0]  # every target spends its whole share
    start = time.monotonic()
    replies = client.ik_many("panda", [unreachable] * 20, timeout_ms=2000.0)
    elapsed = time.monotonic() - start
    assert [(r.success, r.status) for r in replies] == [(False, "timeout")] * 20
    # Two workers, 2000 ms each, 20 targets: a share of 200 ms each, the batch about 2 s.
    # A chunk that reaches its worker late (a loaded machine) runs later, and the next one
    # on that worker gets less: so the median, and the total the workers spent.
    times = np.array([r.time_ms for r in replies])
    assert 150.0 < np.median(times) < 250.0, times
    assert times.sum() < 1.25 * 2 * 2000.0, times
    assert 1.9 <= elapsed < 5.0, elapsed


def test_a_budget_that_runs_out_raises_deadline_exceeded(client, panda):
    targets = reachable(panda, 200, seed=9)
    with pytest.raises(DeadlineExceeded) as info:
        client.ik_many("panda", targets, timeout_ms=1.0, spread=True)
    assert info.value.field == "timeout_ms"
    assert "the budget of 1 ms ran out after" in str(info.value)


def test_killing_a_worker_mid_batch_still_returns_every_result(tmp_path, panda, caplog):
    first, second = start_pair(tmp_path)
    try:
        with discovering(first, second) as client:
            targets = reachable(panda, 400, seed=11)
            killed: list[int] = []

            def kill_first_once_busy() -> None:
                wait_for(lambda: answered(first) >= 3, 30.0, "the first worker answered")
                kill(first.process)
                killed.append(answered(first))

            killer = threading.Thread(target=kill_first_once_busy)
            killer.start()
            replies = client.ik_many("panda", targets, timeout_ms=60_000.0, chunk_size=5)
            killer.join(30.0)
            directory = client.directory
            assert directory is not None
            wait_for(lambda: directory.serving("panda") == (second.zid,), 5.0, "token gone")
        assert killed and first.process.poll() is not None
        assert len(replies) == 400
        for index, reply in enumerate(replies):
            assert reply.success, index
            np.testing.assert_allclose(panda.fk(reply.q)[:3, 3], targets[index][:3, 3], atol=1e-4)
        # The killed worker answered a few of the 80 chunks; the other all the rest, the
        # chunks in flight on the killed worker included (the client said so, once).
        assert 3 <= killed[0] < 80, killed
        assert answered(second) >= 80 - killed[0]
        silent = [r for r in caplog.records if "gave no reply to a chunk" in r.getMessage()]
        assert len(silent) == 1 and first.zid in silent[0].getMessage()
    finally:
        kill(first.process)
        stop_worker(second)


def test_a_worker_hung_mid_batch_is_left_and_every_result_returned(tmp_path, panda):
    # A short lease (1 s): the hung worker's link, its token and its queries end after it.
    first, second = start_pair(tmp_path, "--config", str(peer_config_file(tmp_path, "lease")))
    try:
        with discovering(first, second, attempt_margin=0.2) as client:
            targets = reachable(panda, 400, seed=13)

            def stop_first_once_busy() -> None:
                wait_for(lambda: answered(first) >= 3, 30.0, "the first worker answered")
                first.process.send_signal(signal.SIGSTOP)

            stopper = threading.Thread(target=stop_first_once_busy)
            stopper.start()
            replies = client.ik_many("panda", targets, timeout_ms=20.0 * 400, chunk_size=5)
            stopper.join(30.0)
            # Before the client closes: see test_reliability_failover (a stopped process's
            # kernel accepts zenoh's reconnections, and closing would wait for them).
            kill(first.process)
        assert len(replies) == 400
        for index, reply in enumerate(replies):
            assert reply.success, index
            np.testing.assert_allclose(panda.fk(reply.q)[:3, 3], targets[index][:3, 3], atol=1e-4)
    finally:
        kill(first.process)
        stop_worker(second)


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"chunk_size": 0}, "chunk_size"),
        ({"chunk_size": 1001}, "chunk_size"),
        ({"chunk_size": 2.5}, "chunk_size"),
        ({"chunk_size": True}, "chunk_size"),
        ({"in_flight": 0}, "in_flight"),
        ({"in_flight": "2"}, "in_flight"),
        ({"spread": "yes"}, "spread"),
        ({"spread": True, "timeout_ms": -1.0}, "timeout_ms"),
        ({"spread": True, "timeout_ms": 60_001.0}, "timeout_ms"),
        ({"spread": True, "tolerance": -1.0}, "tolerance.position"),
    ],
)
def test_bad_options_are_refused_naming_the_field(client, panda, options, field):
    with pytest.raises(InvalidInput) as info:
        # A generous budget unless the case is about it: refused for its field, not for time.
        client.ik_many(
            "panda", [panda.fk(panda.middle())] * 4, **{"timeout_ms": GENEROUS_MS * 4, **options}
        )
    assert info.value.field == field
    assert str(info.value).startswith(f"{field}: expected")


#: Stands for a reachable target in the parameters below (the robot loads in a fixture).
EASY = "easy"


@pytest.mark.parametrize(
    ("targets", "field"),
    [
        ([], "targets"),
        ("not poses", "targets"),
        (42, "targets"),
        ([EASY, {"position": [0.0, 0.0]}, EASY], "targets[1].position"),
        ([EASY] * 5 + [{"matrix": (2.0 * np.eye(4)).tolist()}], "targets[5].matrix"),
        (
            [EASY] * 40 + [{"position": [0, 0, 0], "orientation": {"w": 2}}],
            "targets[40].orientation",
        ),
    ],
)
def test_bad_targets_are_refused_naming_the_target(client, panda, targets, field):
    if isinstance(targets, list):
        targets = [panda.fk(panda.middle()) if t == EASY else t for t in targets]
    with pytest.raises(InvalidInput) as info:
        client.ik_many("panda", targets, spread=True, chunk_size=2, timeout_ms=GENEROUS_MS * 41)
    # The worker that refused a chunk named the target in it; the client, in the batch.
    assert info.value.field == field
    assert str(info.value).startswith(f"{field}: expected")


def test_an_unknown_frame_is_the_workers_typed_error(client, panda):
    with pytest.raises(UnknownFrame) as info:
        client.ik_many(
            "panda",
            [panda.fk(panda.middle())] * 6,
            frame="nope",
            chunk_size=2,
            timeout_ms=GENEROUS_MS * 6,
        )
    assert info.value.field == "frame"


def test_spreading_needs_discovery(pair, panda):
    first, _ = pair
    with Client(connect=first.endpoint, discover=False) as plain:
        with pytest.raises(InvalidInput) as info:
            plain.ik_many("panda", [panda.fk(panda.middle())], spread=True)
        assert info.value.field == "spread"
        # Without spreading, the same client solves the batch in one request.
        assert plain.ik_many("panda", [panda.fk(panda.middle())], timeout_ms=GENEROUS_MS)[0].success
