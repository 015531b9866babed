"""The local process pool: time limits kill, deaths cost one call, admission is bounded."""

from __future__ import annotations

import asyncio
import gc
import itertools
import operator
import os
import signal
import subprocess
import sys
import time

import pytest

from flatten_core import errors as core_errors
from flatten_core.errors import MeshTooLarge
from flatten_core.mesh import Mesh
from service.errors import (
    ComputeTimeout,
    InternalError,
    NoWorkers,
    Overloaded,
    WorkerCrashed,
)
from service.executor import TRIM_ABOVE_BYTES, LocalProcessExecutor, rss_bytes
from tests.conftest import ROOT
from tests.service.procs import (
    grow_memory,
    heap_after_free,
    leak_memory,
    own_rss,
    refault_pages,
    threads_after_factorising,
    touch_pages,
)

#: The time limit of calls that are meant to finish: it only stops a hung one (work that
#: takes a second alone can take a minute on two busy cores).
CALL_S = 300


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(") ", 1)[1][0] != "Z"
    except FileNotFoundError:
        return False


async def _until(condition, limit: float = 60.0) -> None:
    deadline = time.monotonic() + limit
    while not condition():
        assert time.monotonic() < deadline, "condition not reached"
        await asyncio.sleep(0.01)


def _hold_until(path: str, mb: int = 0, exit_code: int | None = None) -> tuple[int, int]:
    """In a worker: hold ``mb`` MB until the file ``path`` exists (the test says when,
    not a clock), then return (pid, MB held), or exit with ``exit_code``."""
    held = grow_memory(10, mb) if mb else 0
    deadline = time.monotonic() + 120.0
    while not os.path.exists(path) and time.monotonic() < deadline:
        time.sleep(0.01)
    if exit_code is not None:
        os._exit(exit_code)
    return os.getpid(), held


async def _pids_of(pool, path: str, n: int) -> set[int]:
    """The pids of ``n`` workers: ``n`` calls held at once (each on a worker of its own)
    until the file ``path`` appears; the file is removed again."""
    calls = [asyncio.ensure_future(pool.run(_hold_until, path, timeout=CALL_S))
             for _ in range(n)]
    await _until(lambda: pool.stats().running == n)
    open(path, "w").close()
    pids = {pid for pid, _ in await asyncio.gather(*calls)}
    os.remove(path)
    return pids


def _run(coro_fn, workers: int = 1, max_jobs: int = 4, memory_mb: int | None = None):
    async def main():
        pool = LocalProcessExecutor(workers, max_jobs,
                                    memory_bytes=None if memory_mb is None else memory_mb << 20)
        await pool.start()
        try:
            return await coro_fn(pool)
        finally:
            await pool.close()

    return asyncio.run(main())


def test_executor_runs_in_other_processes():
    async def body(pool):
        pids = {await pool.run(os.getpid, timeout=CALL_S) for _ in range(6)}
        assert os.getpid() not in pids
        assert await pool.run(operator.add, 2, 3, timeout=CALL_S) == 5
        return pids

    assert 1 <= len(_run(body, workers=2)) <= 2


def test_executor_calls_one_after_another_stay_on_the_worker_that_answered_last(tmp_path):
    async def body(pool):
        both = await _pids_of(pool, str(tmp_path / "go"), 2)
        assert len(both) == 2  # two calls at once use both workers
        pids = [await pool.run(os.getpid, timeout=CALL_S) for _ in range(6)]
        assert len(set(pids)) == 1 and pids[0] in both  # one after another: one warm one

    _run(body, workers=2)


def test_executor_timeout_stops_work_and_replaces_worker():
    async def body(pool):
        old = await pool.run(os.getpid, timeout=CALL_S)
        with pytest.raises(ComputeTimeout) as info:
            await pool.run(time.sleep, 60, timeout=0.3)
        assert info.value.details["limit_s"] == 0.3
        assert not _alive(old)
        new = await pool.run(os.getpid, timeout=CALL_S)
        assert new != old
        assert pool.stats().alive == 1 and pool.stats().running == 0

    _run(body)


def test_executor_worker_exit_costs_one_call():
    async def body(pool):
        with pytest.raises(WorkerCrashed) as info:
            await pool.run(os._exit, 3, timeout=CALL_S)
        assert info.value.details["exitcode"] == 3
        assert await pool.run(operator.mul, 6, 7, timeout=CALL_S) == 42

    _run(body)


def test_executor_killed_worker_mid_call_costs_one_call():
    async def body(pool):
        pid = await pool.run(os.getpid, timeout=CALL_S)
        task = asyncio.ensure_future(pool.run(time.sleep, 60, timeout=CALL_S))
        await _until(lambda: pool.stats().running == 1)
        os.kill(pid, signal.SIGKILL)
        with pytest.raises(WorkerCrashed) as info:
            await task
        assert info.value.details["exitcode"] == -signal.SIGKILL
        assert await pool.run(os.getpid, timeout=CALL_S) != pid

    _run(body)


def test_executor_replaces_worker_that_died_idle():
    async def body(pool):
        pid = await pool.run(os.getpid, timeout=CALL_S)
        os.kill(pid, signal.SIGKILL)
        await _until(lambda: pool.stats().alive == 0)
        assert await pool.run(operator.add, 1, 1, timeout=CALL_S) == 2

    _run(body)


def test_executor_overloaded_at_admission_bound(tmp_path):
    go = tmp_path / "go"

    async def body(pool):
        tasks = [asyncio.ensure_future(pool.run(_hold_until, str(go), timeout=300))
                 for _ in range(2)]
        await _until(lambda: pool.stats().running + pool.stats().queued == 2)
        assert not pool.ready()
        with pytest.raises(Overloaded):
            await pool.run(os.getpid, timeout=CALL_S)
        go.touch()
        await asyncio.gather(*tasks)
        assert pool.ready()

    _run(body, workers=1, max_jobs=2)


def test_executor_reraises_flatten_errors_with_details():
    async def body(pool):
        with pytest.raises(core_errors.IndexOutOfRange) as info:
            await pool.run(Mesh.from_arrays, [[0, 0, 0], [1, 0, 0], [0, 1, 0]],
                           [[0, 1, 3]], timeout=CALL_S)
        assert info.value.details["count"] == 1

    _run(body)


def test_executor_unexpected_exception_is_internal_error():
    async def body(pool):
        with pytest.raises(InternalError):
            await pool.run(operator.truediv, 1, 0, timeout=CALL_S)
        assert await pool.run(operator.add, 1, 2, timeout=CALL_S) == 3

    _run(body)


def test_executor_without_startable_workers_fails_fast_then_recovers(monkeypatch):
    import service.executor as executor_module

    real = executor_module._Worker

    class Broken:
        def __init__(self, *args, **kwargs):
            raise OSError("no process for you")

    async def body(pool):
        pid = await pool.run(os.getpid, timeout=CALL_S)
        monkeypatch.setattr(executor_module, "_Worker", Broken)
        with pytest.raises(WorkerCrashed):  # its replacement cannot start
            await pool.run(os._exit, 1, timeout=CALL_S)
        assert pool.stats().alive == 0
        with pytest.raises(NoWorkers):  # an error at once, not a wait without end
            await pool.run(os.getpid, timeout=CALL_S)
        monkeypatch.setattr(executor_module, "_Worker", real)
        assert await pool.run(os.getpid, timeout=CALL_S) != pid
        assert pool.stats().alive == 1

    _run(body)


def test_executor_waiting_job_fails_fast_when_last_worker_is_lost(monkeypatch, tmp_path):
    import service.executor as executor_module

    class Broken:
        def __init__(self, *args, **kwargs):
            raise OSError("no process for you")

    async def body(pool):
        await pool.run(os.getpid, timeout=CALL_S)
        monkeypatch.setattr(executor_module, "_Worker", Broken)
        go = tmp_path / "go"
        dying = asyncio.ensure_future(pool.run(_hold_until, str(go), 0, 1, timeout=300))
        await _until(lambda: pool.stats().running == 1)
        waiting = asyncio.ensure_future(pool.run(os.getpid, timeout=CALL_S))
        await _until(lambda: pool.stats().queued == 1)
        go.touch()  # the worker exits only now, with a call waiting behind it
        with pytest.raises(WorkerCrashed):
            await dying
        with pytest.raises(NoWorkers):  # woken, not left waiting for a worker that never comes
            await asyncio.wait_for(waiting, 60)

    _run(body)


GLIBC = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc malloc settings")


@GLIBC
def test_executor_workers_keep_freed_memory():
    # A 64 MB block is beyond glibc's largest dynamic mmap threshold (32 MB): by default it
    # is a mapping of its own, handed back to the system when freed. The workers take it
    # from the heap and keep it there when freed (tune_allocator).
    nbytes = 64 << 20

    async def body(pool):
        return await pool.run(heap_after_free, nbytes, timeout=CALL_S)

    mapped, kept = _run(body)
    assert mapped < nbytes and kept >= nbytes


@GLIBC
def test_executor_workers_reuse_freed_memory():
    # What the kept block is for: allocating it again faults no page in, which is what makes
    # validation steady at 1M. The control runs in a fresh process with glibc's defaults:
    # in this one, after the suite's large meshes, a freed 64 MB hole in the heap can
    # serve the block with its pages still in (0 faults: seen after tests/core/test_io.py).
    here = int(subprocess.run(
        [sys.executable, "-c", "from tests.service.procs import refault_pages; "
         "print(refault_pages())"], cwd=ROOT, capture_output=True, text=True, check=True,
        timeout=CALL_S).stdout)
    if here == 0:
        pytest.skip("this system reports no page faults for a fresh 64 MB block")

    async def body(pool):
        return await pool.run(refault_pages, timeout=CALL_S)

    assert _run(body) < max(1, here // 4)


@GLIBC
def test_executor_workers_keep_a_small_calls_pages_and_trim_a_large_ones():
    # Between calls a worker trims its heap only past TRIM_ABOVE_BYTES over its idle
    # baseline: a small mesh's freed pages stay resident for the next call (no faults),
    # a large one's go back to the system.
    small, large = 32 << 20, 512 << 20

    async def body(pool):
        await pool.run(touch_pages, 1 << 20, timeout=CALL_S)  # the idle baseline
        idle = await pool.run(own_rss, timeout=CALL_S)
        await pool.run(touch_pages, small, timeout=CALL_S)
        kept = await pool.run(own_rss, timeout=CALL_S)
        await pool.run(touch_pages, large, timeout=CALL_S)
        return idle, kept, await pool.run(own_rss, timeout=CALL_S)

    idle, kept, trimmed = _run(body)
    assert kept - idle > small // 2, (idle, kept)
    assert trimmed - idle < TRIM_ABOVE_BYTES, (idle, trimmed)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc/self/task")
def _collector_counts() -> tuple[int, int]:
    """In a worker: (objects frozen out of the cyclic collector, objects it tracks)."""
    return gc.get_freeze_count(), len(gc.get_objects())


def test_executor_workers_freeze_their_imports_out_of_the_collector():
    # Unfrozen, a full collection walks every object of numpy, scipy and numba, inside
    # whichever call it falls on; frozen after the warm-up, only what calls left behind.
    async def body(pool):
        await pool.run(os.getpid, timeout=CALL_S)
        return await pool.run(_collector_counts, timeout=CALL_S)

    frozen, tracked = _run(body)  # tracked: mostly this test module, imported by the call
    assert frozen > 2 * tracked


def test_executor_workers_use_one_numeric_thread():
    # Unlimited, a factorisation leaves OpenBLAS's threads (numpy's and the system's, one
    # per extra core) and CHOLMOD's OpenMP team of 4 behind; a worker keeps to its own.
    async def body(pool):
        return await pool.run(threads_after_factorising, timeout=CALL_S)

    assert _run(body) == 1


@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="/proc")
def test_executor_memory_ceiling_stops_the_call_and_replaces_its_worker(tmp_path):
    go = tmp_path / "go"

    async def body(pool):
        pids = await _pids_of(pool, str(tmp_path / "both"), 2)
        assert len(pids) == 2
        # The other worker holds 100 MB meanwhile, under the ceiling: it is left alone.
        sleeper = asyncio.ensure_future(pool.run(_hold_until, str(go), 100, timeout=300))
        await _until(lambda: pool.stats().running == 1)
        with pytest.raises(MeshTooLarge) as info:
            await pool.run(grow_memory, 20, 4000, timeout=CALL_S)  # 4 GB, 20 MB at a time
        assert info.value.details == {"memory_limit_mb": 250}
        assert "250 MB" in info.value.message and "FLATTEN_WORKER_MEMORY_MB" in info.value.message
        assert not sleeper.done()  # it held its 100 MB all along
        go.touch()
        pid_mb = await sleeper
        assert pid_mb[1] == 100 and pid_mb[0] in pids  # the other call finished normally
        after = await _pids_of(pool, str(tmp_path / "both"), 2)
        assert len(after) == 2 and len(after & pids) == 1  # the one that grew was replaced
        assert await pool.run(grow_memory, 20, 100, timeout=CALL_S) == 100  # under it: fine
        assert pool.stats().alive == 2

    _run(body, workers=2, memory_mb=250)


def test_executor_memory_error_is_mesh_too_large_and_replaces_the_worker():
    import numpy as np

    async def body(pool):
        pid = await pool.run(os.getpid, timeout=CALL_S)
        with pytest.raises(MeshTooLarge) as info:  # 8 PB: refused by the kernel at once
            await pool.run(np.ones, 1 << 50, timeout=CALL_S)
        assert info.value.details == {"memory_limit_mb": None}
        assert await pool.run(os.getpid, timeout=CALL_S) != pid

    _run(body)


@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="/proc")
def test_rss_bytes_reads_resident_memory():
    def status_rss() -> int:
        with open("/proc/self/status") as fh:
            line = next(x for x in fh if x.startswith("VmRSS:"))
        return int(line.split()[1]) << 10

    assert abs(rss_bytes(os.getpid()) - status_rss()) < 8 << 20
    assert rss_bytes(2**22 + 12345) is None  # no such process


@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="/proc")
def test_executor_worker_that_keeps_memory_retires_between_calls():
    async def main():
        pool = LocalProcessExecutor(1, 4, retire_growth_bytes=100 << 20)
        await pool.start()
        try:
            pids = [await pool.run(leak_memory, 30, timeout=CALL_S) for _ in range(12)]
            assert pool.stats().alive == 1
            return pids
        finally:
            await pool.close()

    pids = asyncio.run(main())
    # 30 MB kept per call: past 100 MB above its first call's RSS a worker retires (after
    # its 5th call) and a fresh one takes the next; no call failed meanwhile.
    runs = [len(list(group)) for _, group in itertools.groupby(pids)]
    assert len(runs) >= 2 and runs[0] == 5, runs
