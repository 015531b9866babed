"""Two API processes (uvicorn, two ports) on one PostgreSQL job store: a job is one job
whichever replica is asked, a replica killed with SIGKILL loses nothing, and many jobs
spread over both are each run to completion once. The work runs on each replica's local
pool (a Dask cluster would add its own start-up to every test and change nothing the
store does), except in the two tests on one Dask cluster, where the first replica's task
is still on a worker when the other runs the job again: it was SIGKILLed (its task must
stop), or paused past its lease (its late result must be refused)."""

from __future__ import annotations

import functools
import os
import signal

import numpy as np
import pytest

from flatten_core import FlattenOptions, flatten_arrays
from service import work
from tests.service.meshes import sheet
from tests.service.procs import Service, require_distributed, until
from tests.service.replicas import (
    FINAL,
    JSON,
    body,
    completions,
    spread_jobs,
    submit_held_by,
)


def _status(service: Service, job_id: str) -> dict:
    return service.client.get(f"/v1/jobs/{job_id}").json()


#: A job of a few seconds on one worker (far more under load), ended by its iteration cap
#: (the same on every replica as in the library): the job a replica is killed or paused in.
JOB = {"n_v": 40, "relax": "metric", "relax_start": "method", "relax_tolerance": 1e-9,
       "relax_iterations": 100}
JOB_SHEET = 120


@functools.cache
def _library_job_uv() -> np.ndarray:
    """The library's ``uv`` of :data:`JOB` (computed once: three tests compare with it)."""
    vertices, faces = sheet(JOB_SHEET)
    return flatten_arrays(vertices, faces, 0, FlattenOptions(**JOB)).uv


def _library_uv(got: dict) -> None:
    np.testing.assert_allclose(np.array(got["uv"]), _library_job_uv(), rtol=0, atol=1e-8)


def _final(service: Service, job_id: str, limit: float = 90.0) -> dict:
    state: dict = {}

    def done() -> bool:
        state.update(_status(service, job_id))
        return state["status"] in FINAL

    until(done, limit, f"job {job_id} final")
    return state


@pytest.fixture
def replica(postgres_url, tmp_path):
    """Start replicas on the test's database (each with its own local folder), side by
    side: ``replica("a")`` is one, ``replica("a", "b")`` a tuple; all killed at the end."""
    started: list[Service] = []

    def start(*names: str, **settings) -> Service | tuple[Service, ...]:
        base = {"job_store": postgres_url, "workers": 1, "lease_s": 1.5}
        fresh = []
        for name in names:
            fresh.append(Service(wait=False, **{**base, "data_dir": tmp_path / name,
                                                **settings}))
            started.append(fresh[-1])
        for service in fresh:
            service.wait_ready()
        return fresh[0] if len(fresh) == 1 else tuple(fresh)

    yield start
    for service in started:
        service.kill()


def test_a_job_submitted_to_one_replica_is_read_cancelled_and_downloaded_on_the_other(
        replica):
    a, b = replica("a", "b")
    quick = a.client.post("/v1/jobs", content=body(8, relax_time_limit="none"),
                          headers=JSON).json()["id"]
    assert _final(b, quick)["status"] == "succeeded"
    for fmt in ("json", "glb"):  # encoded on B, then kept where A reads it too
        on_b = b.client.get(f"/v1/jobs/{quick}/result", params={"format": fmt})
        on_a = a.client.get(f"/v1/jobs/{quick}/result", params={"format": fmt})
        assert on_b.status_code == on_a.status_code == 200 and on_b.content == on_a.content
    assert len(on_b.content) > 0 and on_b.headers["content-type"] == "model/gltf-binary"

    # one worker per replica: two slow jobs (seconds each) hold both, a third waits
    slow = [a.client.post("/v1/jobs", content=body(260), headers=JSON).json()["id"]
            for _ in range(2)]
    waiting = a.client.post("/v1/jobs", content=body(6), headers=JSON).json()["id"]
    until(lambda: all(_status(b, s)["status"] == "running" for s in slow), 60,
          "both slow jobs running")
    assert _status(b, waiting)["status"] == "queued"
    r = b.client.delete(f"/v1/jobs/{waiting}")
    assert r.status_code == 200 and r.json()["status"] == "cancelled"
    for job_id in slow:  # wherever each runs, B's DELETE stops it
        r = b.client.delete(f"/v1/jobs/{job_id}")
        assert r.status_code == 202 and r.json()["cancel_requested"] is True
    for job_id in slow:
        state = _final(a, job_id, 60)
        assert state["status"] == "cancelled" and state["attempts"] == 1
    gone = a.client.get(f"/v1/jobs/{slow[0]}/result")
    assert gone.status_code == 409 and gone.json()["code"] == "job_cancelled"
    assert b.client.delete(f"/v1/jobs/{quick}").status_code == 204  # removed everywhere
    assert a.client.get(f"/v1/jobs/{quick}").status_code == 404


def test_idempotency_key_holds_across_replicas(replica):
    a, b = replica("a", "b")
    payload, key = body(6), {"Idempotency-Key": "order-17"}
    first = a.client.post("/v1/jobs", content=payload, headers={**JSON, **key})
    again = b.client.post("/v1/jobs", content=payload, headers={**JSON, **key})
    assert first.status_code == again.status_code == 202
    assert again.json()["id"] == first.json()["id"]
    assert again.headers["idempotent-replayed"] == "true"
    other = b.client.post("/v1/jobs", content=body(7), headers={**JSON, **key})
    assert other.status_code == 422 and other.json()["code"] == "idempotency_key_reused"
    assert _final(a, first.json()["id"])["status"] == "succeeded"


def test_a_replica_killed_while_running_a_job_leaves_it_to_the_other(replica):
    """A takes a job of seconds (B paused meanwhile, so the job is surely A's); A is
    SIGKILLed. B's runner re-queues the job once A's lease has run out, runs it, and its
    result is the library's."""
    a, b = replica("a", "b")
    job = submit_held_by(a, b, body(JOB_SHEET, **JOB),
                         lambda job_id: _status(a, job_id)["status"] == "running")
    state = _status(b, job)
    assert (state["status"], state["attempts"]) == ("running", 1)  # still A's
    a.kill()
    state = _final(b, job, 180)
    assert (state["status"], state["attempts"]) == ("succeeded", 2)
    got = b.client.get(f"/v1/jobs/{job}/result")
    assert got.status_code == 200, got.text
    _library_uv(got.json())




@pytest.fixture(scope="module")
def cluster_and_probe(dask_cluster):
    """The session's Dask cluster (a scheduler, two one-thread workers) and a client of it
    that looks at the workers: ``(cluster, probe)``."""
    distributed = require_distributed()
    with distributed.Client(dask_cluster.address, timeout=60) as probe:
        yield dask_cluster, probe


def _submit_held_by(a: Service, b: Service, probe) -> tuple[str, str]:
    """Submit the Dask job to ``a`` (``b`` paused meanwhile: the job is surely ``a``'s);
    returns ``(job id, its task's key)`` once the task is on a worker."""
    keys: list[str] = []

    def on_a_worker(_: str) -> bool:
        keys[:] = [key for tasks in probe.processing().values() for key in tasks]
        return bool(keys)

    job = submit_held_by(a, b, body(JOB_SHEET, **JOB), on_a_worker)
    assert len(keys) == 1, keys
    state = _status(b, job)
    assert (state["status"], state["attempts"]) == ("running", 1)  # A's
    return job, keys[0]


def _off_the_workers(probe, key: str) -> bool:
    held = probe.run(lambda dask_worker: list(map(str, dask_worker.state.tasks)))
    return not any(key in tasks for tasks in held.values())


def test_a_replica_killed_while_its_dask_task_runs_leaves_the_job_to_the_other(
        replica, cluster_and_probe, tmp_path):
    """Two replicas on one Dask cluster: A's task is on a worker when A is SIGKILLed. B
    re-queues the job after A's lease and runs it; it succeeds once (B's one completion,
    attempts 2) with the library's result, and A's orphaned task, released by the
    scheduler with A's client, stops itself rather than running to its end."""
    cluster, probe = cluster_and_probe
    a, b = replica("a", "b", dask_scheduler=cluster.address)
    job, key = _submit_held_by(a, b, probe)
    a.kill()
    state = _final(b, job, 180)
    assert (state["status"], state["attempts"]) == ("succeeded", 2)
    assert completions(b) == 1
    until(lambda: _off_the_workers(probe, key), 120, "A's task gone from the workers")
    # it never reached its end: what it last wrote of its progress (into A's data folder,
    # which nothing reads now) is short of 1
    left = work.read_progress(tmp_path / "a" / "progress" / f"{job}.json")
    assert left is None or left[1] < 1.0, left
    got = b.client.get(f"/v1/jobs/{job}/result")  # (encoded on the cluster)
    assert got.status_code == 200, got.text
    _library_uv(got.json())


def test_a_replica_paused_past_its_lease_does_not_complete_the_job_again(
        replica, cluster_and_probe):
    """A is paused (SIGSTOP) while its Dask task runs; its client stays connected, so the
    task runs to its end and its result waits for A. B re-queues the job after A's lease
    and runs it again. A, continued, gets its result: the store refuses it (the job is
    B's), so the job succeeds once, with B's result, and A counts its run superseded."""
    cluster, probe = cluster_and_probe
    a, b = replica("a", "b", dask_scheduler=cluster.address)
    job, key = _submit_held_by(a, b, probe)
    os.kill(a.process.pid, signal.SIGSTOP)
    try:
        until(lambda: _status(b, job)["attempts"] == 2, 120, "B took the job over")
    finally:
        os.kill(a.process.pid, signal.SIGCONT)
    until(lambda: completions(a) + completions(a, "superseded") == 1, 180,
          "A's run ended")
    state = _final(b, job, 180)
    assert (state["status"], state["attempts"]) == ("succeeded", 2)
    assert (completions(a), completions(a, "superseded"), completions(b)) == (0, 1, 1)
    got = a.client.get(f"/v1/jobs/{job}/result")
    assert got.status_code == 200, got.text
    _library_uv(got.json())


def test_jobs_spread_over_two_replicas_are_each_run_once(replica):
    a, b = replica("a", "b")
    spread = spread_jobs([a, b], 60)
    assert spread.submitted_to == [30, 30]
    assert (spread.lost, spread.run_twice, spread.claimed_twice) == (0, 0, 0)
    assert min(spread.completed_by) > 0, spread.completed_by  # both replicas ran jobs


def test_postgres_results_and_keys_expire_with_their_job(postgres_url, tmp_path):
    """Through the app on PostgreSQL: the record, its input, result and encoded formats
    are gone once the job expires, and its Idempotency-Key makes a new job again."""
    import psycopg

    from tests.service.conftest import make_client

    key = {"Idempotency-Key": "k"}
    with make_client(job_store=postgres_url, data_dir=str(tmp_path), result_ttl_s=3.0,
                     lease_s=0.6) as c:
        job_id = c.post("/v1/jobs", content=body(6), headers={**JSON, **key}).json()["id"]
        until(lambda: c.get(f"/v1/jobs/{job_id}").json()["status"] == "succeeded", 60, "done")
        assert c.get(f"/v1/jobs/{job_id}/result").status_code == 200
        with psycopg.connect(postgres_url) as conn:
            names = {r[0] for r in conn.execute(
                "SELECT name FROM flatten_job_files WHERE job_id = %s", (job_id,))}
        assert names == {"input.bin", "result.bin", "result.json"}
        until(lambda: c.get(f"/v1/jobs/{job_id}").status_code == 404, 30, "expiry")
        with psycopg.connect(postgres_url) as conn:
            left = conn.execute("SELECT count(*) FROM flatten_job_files").fetchone()[0]
        assert left == 0
        again = c.post("/v1/jobs", content=body(7), headers={**JSON, **key})
        assert again.status_code == 202 and again.json()["id"] != job_id
        assert "idempotent-replayed" not in again.headers
