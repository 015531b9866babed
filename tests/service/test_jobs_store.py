"""The durable job store on both backends (SQLite, PostgreSQL): states, leases and
recovery, idempotency (also racing), fair claims across clients, expiry, atomic files."""

from __future__ import annotations

import multiprocessing as mp
import os
import re
import shutil
import threading
import time
import uuid

import pytest

from service.errors import StoreBusy
from service.jobs import JobStore, write_atomic
from tests.service.procs import free_port, until

BACKENDS = ["sqlite", "postgres"]


def open_store(backend: str, where: str, local: str, **kw):
    """A store on ``backend``: SQLite in the folder ``where``, PostgreSQL at the URL
    ``where`` (with a folder of its own under ``local``, as a replica on another host)."""
    if backend == "sqlite":
        return JobStore(where, **kw)
    from service.jobs_pg import PostgresJobStore

    return PostgresJobStore(where, os.path.join(local, uuid.uuid4().hex), **kw)


@pytest.fixture(params=BACKENDS)
def backend(request, tmp_path):
    """``(name, where, local)``: where every store of this test keeps its jobs, and the
    folder of the stores' local folders."""
    if request.param == "sqlite":
        return "sqlite", str(tmp_path / "data"), str(tmp_path)
    return "postgres", request.getfixturevalue("postgres_url"), str(tmp_path)

#: Long enough that a busy machine never stretches two statements of a test past it.
LEASE_S = 2.0


def _until(condition, limit: float = 60.0) -> None:
    deadline = time.monotonic() + limit
    while not condition():
        assert time.monotonic() < deadline, "condition not reached"
        time.sleep(0.02)


@pytest.fixture
def make_store(backend):
    """Stores on the test's backend, as many replicas as asked for; closed after."""
    made = []

    def make(**kw):
        made.append(open_store(*backend, **kw))
        return made[-1]

    yield make
    for s in made:
        s.close()


@pytest.fixture
def store(make_store):
    return make_store(result_ttl_s=60.0, lease_s=0.2)


def _gone(store, job_id) -> bool:
    """No record and no files of the job are left."""
    try:
        store.read_input(job_id)
    except FileNotFoundError:
        return store.get(job_id) is None and not store.job_dir(job_id).exists()
    return False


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
    assert store.counts() == {"queued": 1} and again.request_digest == "d"


def test_orphaned_running_job_is_requeued_after_lease(make_store):
    """Another store (a replica, or this service after a restart) takes back a job whose
    lease ran out; the store running it never does (it releases what it gives up)."""
    store, other = make_store(lease_s=1.0), make_store(lease_s=1.0)
    job, _ = store.create(b"a", {})
    store.claim()
    assert other.requeue_orphans() == 0  # lease still valid

    def taken_back() -> bool:
        assert store.requeue_orphans() == 0  # never its own
        return other.requeue_orphans() == 1

    until(taken_back, 30, "lease ran out")
    again = store.claim()
    assert again.id == job.id and again.attempts == 2


def test_a_store_whose_job_was_taken_over_cannot_end_it(make_store):
    """A store that stalled past its lease (its job re-queued and claimed by another)
    comes back: its result, failure or cancellation is refused and writes nothing; its
    progress no longer shows. The store holding the job ends it, once."""
    stalled, other = make_store(lease_s=0.5), make_store(lease_s=0.5)
    job, _ = stalled.create(b"input", {})
    stalled.claim()
    until(lambda: other.requeue_orphans() == 1, 30, "lease ran out")
    assert other.claim().attempts == 2
    other.set_progress(job.id, 0.25, "spring")
    assert stalled.succeed(job.id, b"the stalled one's") is None
    assert stalled.fail(job.id, {"code": "internal_error", "status": 500}) is None
    assert stalled.mark_cancelled(job.id) is None
    stalled.set_progress(job.id, 0.75, "polish")
    state = other.get(job.id)
    assert (state.status, state.progress, state.stage) == ("running", 0.25, "spring")
    with pytest.raises(FileNotFoundError):
        other.read_result(job.id)
    done = other.succeed(job.id, b"the result")
    assert (done.status, done.attempts) == ("succeeded", 2)
    assert other.read_result(job.id) == stalled.read_result(job.id) == b"the result"
    assert stalled.succeed(job.id, b"late") is None and other.read_result(job.id) == b"the result"


def test_renew_keeps_lease(make_store):
    """Renewed again and again for three leases, the job is never taken for an orphan."""
    store, other = make_store(lease_s=0.5), make_store(lease_s=0.5)
    job, _ = store.create(b"a", {})
    store.claim()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.5:
        store.renew([job.id])
        assert other.requeue_orphans() == 0
        time.sleep(0.02)
    assert store.get(job.id).status == "running" and store.get(job.id).attempts == 1


def test_state_survives_reopen(backend):
    s1 = open_store(*backend, lease_s=0.0)
    job, _ = s1.create(b"a", {"x": 1})
    s1.claim()
    s1.close()
    s2 = open_store(*backend, lease_s=0.0)  # a restarted service on the same store
    try:
        assert s2.get(job.id).status == "running"
        until(lambda: s2.requeue_orphans() == 1, 30, 'orphan')  # (the lease ends after its start)
        assert s2.claim().params == {"x": 1}
    finally:
        s2.close()


def test_expire_removes_records_and_files(store):
    job, _ = store.create(b"a", {})
    store.claim()
    store.succeed(job.id, b"r")
    assert store.expire(now=time.time()) == 0
    assert store.expire(now=time.time() + 61) == 1
    assert _gone(store, job.id)


def test_delete_only_finished(store):
    job, _ = store.create(b"a", {})
    assert not store.delete(job.id)
    assert store.read_input(job.id) == b"a"  # refused: its files are kept
    store.cancel(job.id)
    assert store.delete(job.id) and _gone(store, job.id)


def test_a_job_whose_folder_is_gone_is_deleted_and_expired_all_the_same(tmp_path):
    """Another replica (or an operator) removed the folder first: the record still goes."""
    store = JobStore(tmp_path, result_ttl_s=60.0)
    a, _ = store.create(b"a", {})
    b, _ = store.create(b"b", {})
    for job in (a, b):
        store.cancel(job.id)
        shutil.rmtree(store.job_dir(job.id))
    assert store.delete(a.id) and store.get(a.id) is None
    assert store.expire(now=time.time() + 61) == 1 and store.get(b.id) is None
    store.close()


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


def _claim_all(backend, where, local, out):
    s = open_store(backend, where, local)
    got = []
    while (job := s.claim()) is not None:
        got.append(job.id)
    s.close()
    out.put(got)


def test_two_processes_never_claim_the_same_job(backend, make_store):
    s = make_store()
    ids = {s.create(b"x", {})[0].id for _ in range(40)}
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    procs = [ctx.Process(target=_claim_all, args=(*backend, out)) for _ in range(2)]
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


def test_idempotency_replay_writes_nothing(tmp_path, monkeypatch):
    import service.jobs as jobs_module

    store = JobStore(tmp_path)
    first, _ = store.create(b"a", {}, idempotency_key="k")
    writes = []
    monkeypatch.setattr(jobs_module, "write_atomic", lambda *a: writes.append(a))
    again, created = store.create(b"a", {}, idempotency_key="k")
    assert (again.id, created, writes) == (first.id, False, [])
    store.close()


def test_same_key_racing_in_from_another_store(make_store, monkeypatch):
    """The key check found nothing, then another replica's job under the key landed
    before this insert: the constraint refuses it, the other's job is answered, nothing of
    this one is kept."""
    mine, other = make_store(), make_store()
    theirs, _ = other.create(b"theirs", {}, idempotency_key="k", request_digest="t")
    lookups = []
    real = mine._by_key

    def missed_once(key):
        lookups.append(key)
        return None if len(lookups) == 1 else real(key)

    monkeypatch.setattr(mine, "_by_key", missed_once)
    job, created = mine.create(b"mine", {}, idempotency_key="k", request_digest="m")
    assert (job.id, created, job.request_digest, lookups) == (theirs.id, False, "t", ["k", "k"])
    assert mine.read_input(job.id) == b"theirs" and mine.counts() == {"queued": 1}


def test_same_key_submitted_at_once_by_many_stores(make_store):
    """Eight replicas submit under one key at the same moment: one job, the same for all."""
    stores = [make_store() for _ in range(8)]
    start = threading.Barrier(len(stores))
    answers = [None] * len(stores)

    def submit(i):
        start.wait(timeout=60)
        answers[i] = stores[i].create(f"body {i}".encode(), {}, idempotency_key="k")

    threads = [threading.Thread(target=submit, args=(i,)) for i in range(len(stores))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert len({job.id for job, _ in answers}) == 1
    assert sum(created for _, created in answers) == 1
    assert stores[0].counts() == {"queued": 1}
    winner = next(i for i, (_, created) in enumerate(answers) if created)
    assert stores[0].read_input(answers[0][0].id) == f"body {winner}".encode()


def test_idempotency_key_is_free_again_once_its_job_expired(store):
    first, _ = store.create(b"a", {}, idempotency_key="k")
    store.cancel(first.id)
    assert store.expire(now=time.time() + 61) == 1
    again, created = store.create(b"b", {}, idempotency_key="k")
    assert created and again.id != first.id and store.read_input(again.id) == b"b"


def test_claim_is_fair_across_clients(store):
    """Client a queues five jobs before b queues two: the claims alternate while both
    wait (the client with the fewest running jobs first, then the oldest job)."""
    a = [store.create(b"a", {}, client="a")[0].id for _ in range(5)]
    b = [store.create(b"b", {}, client="b")[0].id for _ in range(2)]
    order = [store.claim().id for _ in range(7)]
    assert order == [a[0], b[0], a[1], b[1], a[2], a[3], a[4]]
    assert store.claim() is None


def test_claim_counts_running_jobs_only(store):
    """A client's finished jobs do not hold its next one back."""
    a1, _ = store.create(b"a", {}, client="a")
    store.claim()
    store.succeed(a1.id, b"r")
    a2, _ = store.create(b"a", {}, client="a")
    b1, _ = store.create(b"b", {}, client="b")
    assert store.claim().id == a2.id  # none of either is running: the oldest
    assert store.claim().id == b1.id


def test_active_count_is_queued_plus_running(store):
    ids = {c: [store.create(b"x", {}, client=c)[0].id for _ in range(n)]
           for c, n in (("a", 3), ("b", 2))}
    assert (store.active_count("a"), store.active_count("b"), store.active_count(None),
            store.active_count("nobody")) == (3, 2, 5, 0)
    claimed = store.claim()  # a's oldest: queued -> running, still active
    assert claimed.client == "a" and store.active_count("a") == 3
    store.succeed(claimed.id, b"r")
    store.cancel(ids["a"][1])
    assert (store.active_count("a"), store.active_count(None)) == (1, 3)


def test_postgres_claims_skip_a_locked_row(postgres_url, tmp_path):
    """A row another transaction holds (another replica claiming it) is skipped, not
    waited for: the claim takes the next job at once."""
    import psycopg

    from service.jobs_pg import PostgresJobStore

    store = PostgresJobStore(postgres_url, tmp_path, busy_timeout_s=5.0)
    try:
        first, _ = store.create(b"1", {})
        second, _ = store.create(b"2", {})
        with psycopg.connect(postgres_url) as other:  # a transaction, held open
            other.execute("SELECT id FROM flatten_jobs WHERE id = %s FOR UPDATE", (first.id,))
            t0 = time.monotonic()
            claimed = store.claim()
            waited = time.monotonic() - t0
        assert claimed.id == second.id and waited < 5.0  # lock_timeout not reached
        assert store.claim().id == first.id  # free again once the other let go
    finally:
        store.close()


def test_postgres_schema_is_migrated_once(postgres_url, tmp_path):
    import psycopg

    from service.jobs_pg import PostgresJobStore, migrations

    stores = [PostgresJobStore(postgres_url, tmp_path / f"m{i}") for i in range(2)]
    for s in stores:
        s.close()
    with psycopg.connect(postgres_url) as conn:
        rows = conn.execute("SELECT version, name FROM flatten_migrations ORDER BY 1").fetchall()
    assert rows == [(v, name) for v, name, _ in migrations()] and rows[0][0] == 1


def test_postgres_tells_listeners_what_another_store_queued_or_cancelled(postgres_url,
                                                                         tmp_path):
    import queue

    from service.jobs_pg import PostgresJobStore

    listening = PostgresJobStore(postgres_url, tmp_path / "l1")
    other = PostgresJobStore(postgres_url, tmp_path / "l2")
    events: queue.Queue = queue.Queue()
    try:
        listening.listen(events.put)
        assert events.get(timeout=30) == "queued"  # on (re)connecting: what came meanwhile
        job, _ = other.create(b"x", {})
        assert events.get(timeout=30) == "queued"
        listening.claim()
        other.cancel(job.id)  # another replica's DELETE of a job running here
        assert events.get(timeout=30) == f"cancel {job.id}"
    finally:
        listening.close()
        other.close()


def test_postgres_unreachable_is_store_busy(tmp_path):
    from service.jobs_pg import PostgresJobStore

    with pytest.raises(StoreBusy) as info:
        PostgresJobStore(f"postgresql://flatten@127.0.0.1:{free_port()}/none", tmp_path,
                         busy_timeout_s=2.0)
    assert info.value.code == "store_busy" and "cannot be reached" in info.value.message


def test_settings_choose_the_store(tmp_path, postgres_url):
    from pydantic import ValidationError

    from service.jobs import open_job_store
    from service.jobs_pg import PostgresJobStore
    from service.settings import Settings

    with pytest.raises(ValidationError, match="postgresql://"):
        Settings(_env_file=None, job_store="mysql://db/jobs")
    sqlite = open_job_store(Settings(_env_file=None, data_dir=tmp_path / "a"))
    pg = open_job_store(Settings(_env_file=None, data_dir=tmp_path / "b", job_store=postgres_url,
                                 lease_s=7.0))
    try:
        assert type(sqlite) is JobStore and (tmp_path / "a" / "jobs.sqlite3").exists()
        assert type(pg) is PostgresJobStore and pg.lease_s == 7.0
    finally:
        sqlite.close()
        pg.close()


def test_postgres_connections_closed_by_the_server_are_made_again(postgres_url, tmp_path):
    """The database drops every connection (a restart, a failover): the next calls
    succeed on new connections, and the listener comes back and hears new jobs again."""
    import queue

    import psycopg

    from service.jobs_pg import PostgresJobStore

    store = PostgresJobStore(postgres_url, tmp_path / "s")
    other = PostgresJobStore(postgres_url, tmp_path / "o")
    events: queue.Queue = queue.Queue()
    try:
        store.listen(events.put)
        assert events.get(timeout=30) == "queued"
        job, _ = store.create(b"x", {})
        assert events.get(timeout=30) == "queued"
        with psycopg.connect(postgres_url, autocommit=True) as admin:
            dropped = admin.execute(
                "SELECT count(pg_terminate_backend(pid)) FROM pg_stat_activity WHERE "
                "datname = current_database() AND pid <> pg_backend_pid()").fetchone()[0]
        assert dropped >= 2  # the store's kept connection and its listener's
        assert store.get(job.id).status == "queued"  # not StoreBusy: made again
        assert events.get(timeout=30) == "queued"  # the listener is back
        other.create(b"y", {})
        assert events.get(timeout=30) == "queued"
    finally:
        store.close()
        other.close()


def test_postgres_lock_held_past_the_timeout_is_store_busy(postgres_url, tmp_path):
    """A job row another transaction keeps locked: a write to it waits busy_timeout_s
    (PostgreSQL's lock_timeout), then 503 store_busy; reads go on meanwhile."""
    import psycopg

    from service.jobs_pg import PostgresJobStore

    store = PostgresJobStore(postgres_url, tmp_path, busy_timeout_s=1.0)
    try:
        job, _ = store.create(b"x", {})
        with psycopg.connect(postgres_url) as other:  # a transaction, held open
            other.execute("SELECT id FROM flatten_jobs WHERE id = %s FOR UPDATE", (job.id,))
            with pytest.raises(StoreBusy) as info:
                store.cancel(job.id)
            assert info.value.code == "store_busy" and "busy" in info.value.message
            assert store.get(job.id).status == "queued"
        assert store.cancel(job.id).status == "cancelled"  # free again
    finally:
        store.close()
