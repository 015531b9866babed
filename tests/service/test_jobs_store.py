"""The durable job store: states, leases and recovery, idempotency, expiry, atomic files."""

from __future__ import annotations

import multiprocessing as mp
import os
import re
import shutil
import time

import pytest

from service.jobs import JobStore, write_atomic

#: Long enough that a busy machine never stretches two statements of a test past it.
LEASE_S = 2.0


def _until(condition, limit: float = 60.0) -> None:
    deadline = time.monotonic() + limit
    while not condition():
        assert time.monotonic() < deadline, "condition not reached"
        time.sleep(0.02)


@pytest.fixture
def store(tmp_path):
    s = JobStore(tmp_path / "data", result_ttl_s=60.0, lease_s=LEASE_S)
    yield s
    s.close()


def test_create_claim_succeed(store):
    job, created = store.create(b"input", {"method": "virtual_boundary"})
    assert created and job.status == "queued" and job.attempts == 0
    assert store.read_input(job.id) == b"input"
    claimed = store.claim()
    assert claimed.id == job.id and claimed.status == "running" and claimed.attempts == 1
    assert store.claim() is None
    done = store.succeed(job.id, b"result")
    assert done.status == "succeeded" and done.progress == 1.0
    assert store.read_result(job.id) == b"result"
    assert done.expires_at == pytest.approx(done.finished_at + 60.0)


def test_claim_takes_oldest_first(store):
    ids = [store.create(bytes([i]), {})[0].id for i in range(3)]
    assert [store.claim().id for _ in range(3)] == ids


def test_fail_keeps_problem(store):
    job, _ = store.create(b"x", {})
    store.claim()
    failed = store.fail(job.id, {"code": "mesh_not_disk", "status": 422})
    assert failed.status == "failed" and failed.error["code"] == "mesh_not_disk"
    assert store.succeed(job.id, b"late") is None  # a final state does not change


def test_cancel_queued_and_running(store):
    queued, _ = store.create(b"a", {})
    running, _ = store.create(b"b", {})
    assert store.cancel(queued.id).status == "cancelled"
    assert store.claim().id == running.id
    flagged = store.cancel(running.id)
    assert flagged.status == "running" and flagged.cancel_requested
    assert store.mark_cancelled(running.id).status == "cancelled"


def test_idempotency_key_returns_same_job(store):
    first, created = store.create(b"a", {"n_v": 8}, idempotency_key="k1", request_digest="d")
    again, created_again = store.create(b"a", {"n_v": 8}, idempotency_key="k1")
    assert created and not created_again and again.id == first.id
    assert len(list((store.data_dir / "jobs").iterdir())) == 1


def test_orphaned_running_job_is_requeued_after_lease(store):
    job, _ = store.create(b"a", {})
    claimed = store.claim()
    assert store.requeue_orphans() == 0  # lease still valid
    _until(lambda: store.requeue_orphans() == 1)
    assert time.time() >= claimed.started_at + LEASE_S  # not before the lease ran out
    again = store.claim()
    assert again.id == job.id and again.attempts == 2


def test_renew_keeps_lease(store):
    job, _ = store.create(b"a", {})
    claimed = store.claim()

    def renewed_past_the_first_lease() -> bool:
        store.renew([job.id])
        assert store.requeue_orphans() == 0
        return time.time() > claimed.started_at + 1.5 * LEASE_S

    _until(renewed_past_the_first_lease)


def test_state_survives_reopen(tmp_path):
    s1 = JobStore(tmp_path, lease_s=0.0)
    job, _ = s1.create(b"a", {"x": 1})
    s1.claim()
    s1.close()
    s2 = JobStore(tmp_path, lease_s=0.0)  # a restarted service on the same directory
    assert s2.get(job.id).status == "running"
    assert s2.requeue_orphans() == 1
    assert s2.claim().params == {"x": 1}
    s2.close()


def test_expire_removes_records_and_files(store):
    job, _ = store.create(b"a", {})
    store.claim()
    store.succeed(job.id, b"r")
    assert store.expire(now=time.time()) == 0
    assert store.expire(now=time.time() + 61) == 1
    assert store.get(job.id) is None and not store.job_dir(job.id).exists()


def test_delete_only_finished(store):
    job, _ = store.create(b"a", {})
    assert not store.delete(job.id)
    assert store.read_input(job.id) == b"a"  # refused: its files are kept
    store.cancel(job.id)
    assert store.delete(job.id) and store.get(job.id) is None
    assert not store.job_dir(job.id).exists()


def test_a_job_whose_folder_is_gone_is_deleted_and_expired_all_the_same(store):
    """Another replica (or an operator) removed the folder first: the record still goes."""
    a, _ = store.create(b"a", {})
    b, _ = store.create(b"b", {})
    for job in (a, b):
        store.cancel(job.id)
        shutil.rmtree(store.job_dir(job.id))
    assert store.delete(a.id) and store.get(a.id) is None
    assert store.expire(now=time.time() + 61) == 1 and store.get(b.id) is None


def test_cancelled_job_expires_after_the_ttl(store):
    job, _ = store.create(b"a", {})
    cancelled = store.cancel(job.id)
    assert cancelled.expires_at == pytest.approx(cancelled.finished_at + 60.0, abs=1.0)
    assert store.expire(now=time.time()) == 0 and store.get(job.id) is not None


def test_job_ids_are_128_random_bits(store):
    ids = {store.create(b"a", {})[0].id for _ in range(20)}
    assert len(ids) == 20 and all(re.fullmatch(r"[0-9a-f]{32}", i) for i in ids)


def test_same_key_racing_in_from_another_replica(tmp_path, monkeypatch):
    """Two replicas on one directory take the same Idempotency-Key at once: the second's
    check finds nothing, the first's record lands before the second's insert; the second
    answers the first's job and leaves no folder of its own."""
    import service.jobs as jobs_module

    mine, other = JobStore(tmp_path), JobStore(tmp_path)
    real_write = jobs_module.write_atomic
    raced: list = []

    def write_then_lose_the_race(path, data):
        real_write(path, data)
        if not raced:  # the other replica's request, between this one's check and insert
            monkeypatch.setattr(jobs_module, "write_atomic", real_write)
            raced.append(other.create(b"theirs", {}, idempotency_key="k")[0])

    monkeypatch.setattr(jobs_module, "write_atomic", write_then_lose_the_race)
    try:
        job, created = mine.create(b"mine", {}, idempotency_key="k")
        assert (job.id, created) == (raced[0].id, False)
        assert [p.name for p in (tmp_path / "jobs").iterdir()] == [job.id]
        assert mine.read_input(job.id) == b"theirs"
    finally:
        mine.close()
        other.close()


def _claim_all(path, out):
    s = JobStore(path)
    got = []
    while (job := s.claim()) is not None:
        got.append(job.id)
    out.put(got)


def test_two_processes_never_claim_the_same_job(tmp_path):
    s = JobStore(tmp_path)
    ids = {s.create(b"x", {})[0].id for _ in range(40)}
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    procs = [ctx.Process(target=_claim_all, args=(tmp_path, out)) for _ in range(2)]
    for p in procs:
        p.start()
    got = [out.get(timeout=60) for _ in procs]
    for p in procs:
        p.join(timeout=60)
    assert sorted(got[0] + got[1]) == sorted(ids)
    assert not set(got[0]) & set(got[1])


def test_write_atomic_replaces_whole_file(tmp_path):
    path = tmp_path / "a" / "f.bin"
    write_atomic(path, b"one")
    write_atomic(path, b"two")
    assert path.read_bytes() == b"two"
    assert os.listdir(path.parent) == ["f.bin"]


def test_release_requeues_own_running_job(store):
    job, _ = store.create(b"x", {})
    store.claim()
    back = store.release(job.id)
    assert back.status == "queued" and back.attempts == 1
    store.claim()
    assert store.release(job.id, count_attempt=False).attempts == 1  # this claim uncounted
    assert store.release(job.id) is None  # not running any more
    assert store.claim().attempts == 2


def test_cancel_requested_lists_flagged_running_jobs(store):
    a, _ = store.create(b"a", {})
    b, _ = store.create(b"b", {})
    store.claim(), store.claim()
    store.cancel(b.id)
    assert store.cancel_requested([a.id, b.id]) == [b.id]
    assert store.cancel_requested([]) == []


def test_idempotency_replay_writes_nothing(store, monkeypatch):
    import service.jobs as jobs_module

    first, _ = store.create(b"a", {}, idempotency_key="k")
    writes = []
    monkeypatch.setattr(jobs_module, "write_atomic", lambda *a: writes.append(a))
    again, created = store.create(b"a", {}, idempotency_key="k")
    assert (again.id, created, writes) == (first.id, False, [])
