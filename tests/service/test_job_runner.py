"""The job runner on its own, with a scripted executor: outcomes and their records, retry
bounds, lease renewal and take-over, cancellation, expiry, shutdown."""

from __future__ import annotations

import asyncio
import logging
import threading
import time

import pytest

from flatten_core.errors import MeshNotDisk
from service.errors import InsufficientStorage, NoWorkers, Overloaded, StoreBusy, WorkerCrashed
from service.executor import ExecutorStats
from service.job_runner import JobRunner
from service.jobs import JobStore
from service.settings import Settings


class Scripted:
    """An executor whose calls take their outcomes, in order, from ``outcomes`` (bytes to
    return, an exception to raise, or an asyncio.Event to wait for, then b"late");
    ``asked`` counts the claim loop's passes (each asks the capacity first)."""

    def __init__(self, *outcomes, slots: int = 1, ready: bool = True) -> None:
        self.outcomes = list(outcomes)
        self.calls = self.asked = 0
        self.slots, self.is_ready = slots, ready

    async def run(self, fn, *args, timeout, small=False):
        self.calls += 1
        outcome = self.outcomes.pop(0)
        if isinstance(outcome, asyncio.Event):
            await outcome.wait()
            return b"late"
        if isinstance(outcome, BaseException):
            raise outcome
        return outcome

    def capacity(self) -> int:
        self.asked += 1  # once a pass of the claim loop
        return self.slots

    def ready(self) -> bool:
        return self.is_ready

    def stats(self) -> ExecutorStats:
        return ExecutorStats(1, 1, 0, 0, 4)


def _settings(**kw) -> Settings:
    return Settings(_env_file=None, job_max_attempts=3, **kw)


async def _until(condition, limit: float = 60.0) -> None:
    deadline = time.monotonic() + limit
    while not condition():
        assert time.monotonic() < deadline, "condition not reached"
        await asyncio.sleep(0.01)


def _run(tmp_path, executor, body, lease_s: float = 0.6, tick_s: float | None = None,
         **settings):
    async def main():
        store = JobStore(tmp_path, lease_s=lease_s, result_ttl_s=60.0)
        runner = JobRunner(store, executor, _settings(**settings),
                           tick_s=tick_s or lease_s / 3)
        await runner.start()
        try:
            return await body(store, runner)
        finally:
            await runner.close()
            store.close()

    return asyncio.run(main())


def _final(store, job_id):
    return lambda: store.get(job_id).status in ("succeeded", "failed", "cancelled")


def test_runner_stores_the_result(tmp_path):
    async def body(store, runner):
        job, _ = store.create(b"in", {"kind": "json"})
        runner.wake()
        await _until(_final(store, job.id))
        done = store.get(job.id)
        assert (done.status, done.attempts, done.error) == ("succeeded", 1, None)
        assert store.read_result(job.id) == b"packed"

    _run(tmp_path, Scripted(b"packed"), body)


def test_runner_requeues_not_now_without_counting(tmp_path):
    async def body(store, runner):
        job, _ = store.create(b"in", {"kind": "json"})
        await _until(_final(store, job.id))
        assert store.get(job.id).status == "succeeded" and store.get(job.id).attempts == 1
        assert executor.calls == 3

    executor = Scripted(Overloaded("full"), NoWorkers("none"), b"ok")
    _run(tmp_path, executor, body)


def test_runner_retries_a_crashed_worker_up_to_the_bound(tmp_path):
    async def body(store, runner):
        again, _ = store.create(b"a", {"kind": "json"})
        await _until(_final(store, again.id))
        assert store.get(again.id).status == "succeeded"
        assert store.get(again.id).attempts == 2
        never, _ = store.create(b"b", {"kind": "json"})
        await _until(_final(store, never.id))
        failed = store.get(never.id)
        assert (failed.status, failed.attempts) == ("failed", 3)
        assert failed.error["code"] == "worker_crashed" and failed.error["status"] == 500
        assert failed.error["instance"] == f"/v1/jobs/{never.id}"

    crash = WorkerCrashed("died", exitcode=-9)
    _run(tmp_path, Scripted(crash, b"ok", crash, crash, crash), body)


def test_runner_fails_a_bad_mesh_at_once(tmp_path):
    async def body(store, runner):
        job, _ = store.create(b"a", {"kind": "json"})
        await _until(_final(store, job.id))
        failed = store.get(job.id)
        assert (failed.status, failed.attempts) == ("failed", 1)
        assert failed.error["code"] == "mesh_not_disk" and failed.error["status"] == 422
        assert failed.error["details"] == {"handles": 1}

    _run(tmp_path, Scripted(MeshNotDisk("a handle", handles=1)), body)


def test_runner_unexpected_error_fails_the_job_and_the_loop_goes_on(tmp_path):
    async def body(store, runner):
        bad, _ = store.create(b"a", {"kind": "json"})
        await _until(_final(store, bad.id))
        assert store.get(bad.id).error["code"] == "internal_error"
        good, _ = store.create(b"b", {"kind": "json"})
        await _until(_final(store, good.id))
        assert store.get(good.id).status == "succeeded"

    _run(tmp_path, Scripted(RuntimeError("bug"), b"ok"), body)


def test_runner_renews_the_lease_of_a_long_job(tmp_path):
    """Another store (another replica) sees the job as taken for as long as the runner
    renews it, past the end of its first lease; once the renewals stop, the lease runs
    out and the job is taken again. The lease is ten ticks: a loop slowed by a busy
    machine still renews in time."""
    release = asyncio.Event()
    lease_s = 2.0

    async def body(store, runner):
        job, _ = store.create(b"a", {"kind": "json"})
        await _until(lambda: store.get(job.id).status == "running")
        first_lease = store.get(job.id).started_at + lease_s  # its end, unless renewed
        other = JobStore(tmp_path, lease_s=lease_s)
        try:
            def looked() -> bool:  # past the first lease, the job still not an orphan
                assert other.requeue_orphans() == 0
                assert store.get(job.id).attempts == 1
                return time.time() > first_lease + runner.tick_s

            await _until(looked, 60.0)
            store.renew = lambda ids: None  # the runner's renewals stop reaching the store
            taken = []

            def take() -> bool:
                other.requeue_orphans()
                taken.append(other.claim())
                return taken[-1] is not None

            await _until(take, 60.0)
            assert (taken[-1].id, taken[-1].attempts) == (job.id, 2)  # the other has it
        finally:
            other.close()
            release.set()

    _run(tmp_path, Scripted(release, b"ok"), body, lease_s=lease_s, tick_s=lease_s / 10)


def test_runner_cancels_a_flagged_job_at_its_tick(tmp_path):
    forever = asyncio.Event()

    async def body(store, runner):
        job, _ = store.create(b"a", {"kind": "json"})
        await _until(lambda: store.get(job.id).status == "running")
        store.cancel(job.id)  # as a DELETE on another replica does
        await _until(_final(store, job.id))
        assert store.get(job.id).status == "cancelled"
        await _until(lambda: runner.running == 0)

    _run(tmp_path, Scripted(forever), body)


def test_runner_expires_finished_jobs_at_its_tick(tmp_path):
    async def body(store, runner):
        job, _ = store.create(b"a", {"kind": "json"})
        await _until(_final(store, job.id))
        store._db.execute("UPDATE jobs SET expires_at = 0 WHERE id = ?", (job.id,))
        await _until(lambda: store.get(job.id) is None and not store.job_dir(job.id).exists())

    _run(tmp_path, Scripted(b"ok"), body)


def _closed_with_a_job(tmp_path, started, close=None) -> object:
    """The job a runner held when it closed, once ``started(store, runner, job)`` (a
    coroutine) has brought it to the state to close in; ``close(runner)`` closes it
    (default ``runner.close()``). The lease is long: the runner's own tick never takes
    its job for an orphan, however slowly the loop runs."""
    forever = asyncio.Event()

    async def main():
        store = JobStore(tmp_path, lease_s=60.0)
        runner = JobRunner(store, Scripted(forever), _settings(), tick_s=0.2)
        await runner.start()
        job, _ = store.create(b"a", {"kind": "json"})
        runner.wake()
        await started(store, runner, job)
        await (close(runner) if close else runner.close())
        back = store.get(job.id)
        store.close()
        return back

    return asyncio.run(main())


def test_runner_close_puts_running_jobs_back_uncounted(tmp_path):
    async def running(store, runner, job):
        await _until(lambda: store.get(job.id).status == "running" and runner.running == 1)
        await _until(lambda: runner.executor.calls == 1)  # its work is under way

    back = _closed_with_a_job(tmp_path, running)
    assert (back.status, back.attempts) == ("queued", 0)


def test_runner_close_puts_back_a_job_whose_task_had_not_started(tmp_path):
    """Closed right after the claim, before the job's task took its first step (its _run
    never ran: the job stayed `running` until its lease ran out, then counted a try;
    what made the test above fail now and then under load)."""
    async def claimed(store, runner, job):
        while runner.running == 0:  # no await in between: its task cannot have started
            await asyncio.sleep(0)

    back = _closed_with_a_job(tmp_path, claimed)
    assert (back.status, back.attempts) == ("queued", 0)


def test_runner_close_during_a_claim_puts_its_job_back_uncounted(tmp_path, monkeypatch):
    """close() while the claim's thread is still in the store: the job it takes goes
    back too (it was left `running`, owned by a runner that had gone)."""
    entered, go, returned = threading.Event(), threading.Event(), threading.Event()

    async def in_claim(store, runner, job):
        real = store.claim

        def claim():
            entered.set()
            go.wait(60)
            try:
                return real()
            finally:
                returned.set()

        monkeypatch.setattr(store, "claim", claim)
        runner.wake()
        await _until(entered.is_set)

    async def close_then_return(runner):
        closing = asyncio.ensure_future(runner.close())
        await _until(lambda: runner._closing)  # the claim loop is cancelled ...
        go.set()  # ... before the claim returns
        await closing
        await _until(returned.is_set)

    back = _closed_with_a_job(tmp_path, in_claim, close_then_return)
    assert (back.status, back.attempts) == ("queued", 0)


def test_runner_requeues_orphans_at_start(tmp_path, caplog):
    store = JobStore(tmp_path, lease_s=0.05)
    job, _ = store.create(b"a", {"kind": "json"})
    store.claim()  # a service that died with it
    store.close()
    time.sleep(0.1)

    async def body(store, runner):
        await _until(_final(store, job.id))
        assert store.get(job.id).attempts == 2

    with caplog.at_level(logging.WARNING, logger="service.jobs"):
        _run(tmp_path, Scripted(b"ok"), body)
    assert [r.getMessage() for r in caplog.records if "re-queued" in r.getMessage()] == [
        "re-queued 1 job(s) whose service stopped while running them"]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="service.jobs"):  # nothing to re-queue
        _run(tmp_path, Scripted(), lambda store, runner: asyncio.sleep(0))
    assert not [r for r in caplog.records if "re-queued" in r.getMessage()]


def test_runner_claims_no_more_than_the_executor_takes(tmp_path):
    first_done = asyncio.Event()

    async def body(store, runner):
        a, _ = store.create(b"a", {"kind": "json"})
        b, _ = store.create(b"b", {"kind": "json"})
        await _until(lambda: store.get(a.id).status == "running")
        polls = executor.asked
        await _until(lambda: executor.asked >= polls + 4)  # several polls, the slot taken
        assert (store.get(b.id).status, executor.calls) == ("queued", 1)
        first_done.set()
        await _until(_final(store, b.id))

    executor = Scripted(first_done, b"ok", slots=1)
    _run(tmp_path, executor, body)


def test_runner_claims_nothing_while_the_executor_is_not_ready(tmp_path):
    async def body(store, runner):
        job, _ = store.create(b"a", {"kind": "json"})
        polls = executor.asked
        runner.wake()
        await _until(lambda: executor.asked >= polls + 4)  # several polls, not ready
        assert (store.get(job.id).status, executor.calls) == ("queued", 0)

    executor = Scripted(b"ok", slots=2, ready=False)
    _run(tmp_path, executor, body)


@pytest.mark.parametrize("claim_fails", [False, True])
def test_runner_asks_the_store_once_a_poll(tmp_path, monkeypatch, claim_fails):
    """An empty queue, or a store that cannot be claimed from (full disk, held lock), is
    looked at again at the next poll, not at once in a loop."""
    calls = []

    async def body(store, runner):
        def claim():
            calls.append(time.monotonic())
            if claim_fails:
                raise StoreBusy("locked")
            return None

        monkeypatch.setattr(store, "claim", claim)
        t0 = time.monotonic()
        await _until(lambda: len(calls) >= 3)  # a loop without its wait is there at once
        polls = (time.monotonic() - t0) / min(runner.tick_s, 0.5)
        assert len(calls) <= polls + 2, (len(calls), polls)

    _run(tmp_path, Scripted(), body)


def test_runner_outcome_not_recorded_is_logged_and_put_back_in_the_queue(tmp_path, caplog,
                                                                         monkeypatch):
    """The failure of a job cannot be stored (a full disk): logged, and the job goes back
    in the queue once the store can be written again; run again, its failure is kept."""
    async def body(store, runner):
        real_fail, refused = store.fail, []

        def full_once(*args):
            if not refused:
                refused.append(args[0])
                raise InsufficientStorage("the disk is full")
            return real_fail(*args)

        monkeypatch.setattr(store, "fail", full_once)
        job, _ = store.create(b"a", {"kind": "json"})
        runner.wake()
        await _until(_final(store, job.id))
        assert any("could not record" in r.getMessage() for r in caplog.records)
        failed = store.get(job.id)
        assert (failed.status, failed.attempts, refused) == ("failed", 2, [job.id])
        assert failed.error["code"] == "mesh_not_disk"

    bad = MeshNotDisk("a handle", handles=1)
    with caplog.at_level(logging.ERROR, logger="service.jobs"):
        _run(tmp_path, Scripted(bad, bad), body)


def test_runner_never_takes_its_own_late_lease_for_an_orphan(tmp_path):
    """Its renewals stop (a stalled event loop) past the lease: its own tick does not
    re-queue the job it is still running (it would run twice); another store would."""
    release = asyncio.Event()

    async def body(store, runner):
        job, _ = store.create(b"a", {"kind": "json"})
        await _until(lambda: executor.calls == 1)
        store.renew = lambda ids: None  # the renewals are late, every one

        def lease_over() -> bool:
            row = store._db.execute("SELECT lease_until FROM jobs WHERE id = ?",
                                    (job.id,)).fetchone()
            return row[0] < time.time()

        await _until(lease_over, 30)
        ticks, real_expire = [], store.expire
        store.expire = lambda: ticks.append(1) or real_expire()  # the last step of a tick
        await _until(lambda: len(ticks) >= 3, 30)  # three whole ticks with the lease over
        assert (store.get(job.id).status, store.get(job.id).attempts) == ("running", 1)
        other = JobStore(tmp_path, lease_s=0.6)
        try:
            assert other.requeue_orphans() == 1  # a service that died: taken back
        finally:
            other.close()
            release.set()

    executor = Scripted(release, b"ok", slots=1)
    _run(tmp_path, executor, body)


@pytest.mark.parametrize("lease_s", [30.0, 3.0])
def test_runner_ticks_well_within_the_lease(tmp_path, lease_s):
    store = JobStore(tmp_path, lease_s=lease_s)
    try:
        runner = JobRunner(store, Scripted(), _settings())
        assert runner.tick_s == min(lease_s / 3, 5.0)
    finally:
        store.close()


@pytest.mark.parametrize("error", [StoreBusy("locked"), InsufficientStorage("full")])
def test_runner_stores_a_result_once_the_store_takes_it(tmp_path, monkeypatch, error):
    """A result that cannot be stored yet (held lock, full disk) is tried again at the next
    tick, the job still running under its lease; the work is not redone."""
    async def body(store, runner):
        real_succeed, refused = store.succeed, []

        def succeed(job_id, result):
            if not refused:
                refused.append(job_id)
                raise error
            return real_succeed(job_id, result)

        monkeypatch.setattr(store, "succeed", succeed)
        job, _ = store.create(b"a", {"kind": "json"})
        runner.wake()
        await _until(_final(store, job.id))
        done = store.get(job.id)
        assert (done.status, done.attempts, refused, executor.calls) == (
            "succeeded", 1, [job.id], 1)

    executor = Scripted(b"ok")
    _run(tmp_path, executor, body)


def test_runner_cancel_now_stops_a_running_job_itself(tmp_path, monkeypatch):
    """Not left to the tick (which here sees no cancellation flag at all); also when it
    comes right after the claim, before the job's task has taken its first step (that job
    stayed `running` until its lease ran out, and then ran again)."""
    forever = asyncio.Event()

    async def body(store, runner):
        monkeypatch.setattr(store, "cancel_requested", lambda ids: [])
        job, _ = store.create(b"a", {"kind": "json"})
        runner.wake()
        await _until(lambda: runner.running == 1)
        await runner.cancel_now("not-a-job")  # nothing of it here: nothing happens
        assert runner.running == 1
        store.cancel(job.id)  # what DELETE does first
        await runner.cancel_now(job.id)
        await _until(_final(store, job.id), limit=60.0)
        assert store.get(job.id).status == "cancelled"
        await _until(lambda: runner.running == 0)  # its task gone too, not only its record
        early, _ = store.create(b"b", {"kind": "json"})
        runner.wake()
        while runner.running == 0:  # no await in between: its task cannot have started
            await asyncio.sleep(0)
        store.cancel(early.id)
        await runner.cancel_now(early.id)
        await _until(_final(store, early.id), limit=60.0)
        assert (store.get(early.id).status, store.get(early.id).attempts) == ("cancelled", 1)

    _run(tmp_path, Scripted(forever, forever), body)


def test_runner_stops_a_job_another_replica_cancelled_when_told(postgres_url, tmp_path,
                                                                monkeypatch):
    """On PostgreSQL a DELETE on another replica reaches the runner by NOTIFY, not only at
    its tick (an hour away, and blind to the flag here); the runner goes on with the next
    job another replica queues."""
    from service.jobs_pg import PostgresJobStore

    forever = asyncio.Event()

    async def main():
        store = PostgresJobStore(postgres_url, tmp_path / "here", lease_s=3.0)
        other = PostgresJobStore(postgres_url, tmp_path / "there", lease_s=3.0)
        executor = Scripted(forever, b"ok")
        runner = JobRunner(store, executor, _settings(), tick_s=3600.0)
        monkeypatch.setattr(store, "cancel_requested", lambda ids: [])
        await runner.start()
        try:
            job, _ = other.create(b"a", {"kind": "json"})
            await _until(lambda: executor.calls == 1, 30)  # in its (endless) work
            assert other.cancel(job.id).cancel_requested
            await _until(_final(other, job.id), 30)
            assert (other.get(job.id).status, other.get(job.id).attempts) == ("cancelled", 1)
            second, _ = other.create(b"b", {"kind": "json"})
            await _until(_final(other, second.id), 30)
            assert other.get(second.id).status == "succeeded"
        finally:
            await runner.close()
            store.close()
            other.close()

    asyncio.run(main())
