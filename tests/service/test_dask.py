"""The service on a real Dask cluster (a scheduler and two one-thread workers as processes
on 127.0.0.1): same results as the local pool; a data error is not retried; a worker
killed mid-job costs no job."""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator

import orjson
import pytest

from tests.service.meshes import bad_inputs, sheet
from tests.service.procs import DaskCluster, Service, require_distributed, until

distributed = require_distributed()

JSON = {"Content-Type": "application/json"}


def _body(k: int, **options) -> bytes:
    vertices, faces = sheet(k)
    return orjson.dumps({"vertices": vertices, "faces": faces, **options},
                        option=orjson.OPT_SERIALIZE_NUMPY)


def _without_timings(content: bytes) -> dict:
    doc = orjson.loads(content)
    doc.pop("timings_ms")
    return doc


@pytest.fixture(scope="module")
def cluster(dask_cluster) -> DaskCluster:
    """The session's cluster (tests.service.conftest): two one-thread workers."""
    return dask_cluster


@pytest.fixture(scope="module")
def on_dask(cluster, tmp_path_factory) -> Iterator[Service]:
    # a long synchronous limit: the results compared with jobs' must not stop on the
    # release's share of it on a loaded machine
    service = Service(dask_scheduler=cluster.address, compute_timeout_s=300,
                      data_dir=tmp_path_factory.mktemp("dask-data"))
    try:
        yield service
    finally:
        service.stop()


def _final(service: Service, job_id: str, limit: float = 90.0) -> dict:
    state = {}

    def done() -> bool:
        state.update(service.client.get(f"/v1/jobs/{job_id}").json())
        return state["status"] in ("succeeded", "failed", "cancelled")

    until(done, limit, f"job {job_id} finished")
    return state


def test_dask_results_identical_to_local_pool(on_dask, client):
    r = on_dask.client.get("/readyz").json()
    assert r["status"] == "ready" and r["workers"] == 2
    for body in (_body(14, n_v=30, relax_time_limit="none"),
                 _body(9, method="fixed_circle", weights="mean_value", relax_time_limit="none")):
        via_dask = on_dask.client.post("/v1/flatten", content=body, headers=JSON)
        local = client.post("/v1/flatten", content=body, headers=JSON)
        assert via_dask.status_code == local.status_code == 200, via_dask.text
        assert _without_timings(via_dask.content) == _without_timings(local.content)
        for fmt in ("glb", "svg"):
            a = on_dask.client.post("/v1/flatten", content=body, headers=JSON,
                                    params={"format": fmt})
            b = client.post("/v1/flatten", content=body, headers=JSON, params={"format": fmt})
            assert a.content == b.content, fmt
        job = on_dask.client.post("/v1/jobs", content=body, headers=JSON).json()["id"]
        assert _final(on_dask, job)["status"] == "succeeded"
        result = on_dask.client.get(f"/v1/jobs/{job}/result")
        assert _without_timings(result.content) == _without_timings(local.content)


def test_dask_data_error_is_a_problem_not_a_retry(on_dask):
    body = orjson.dumps(bad_inputs()["mesh_not_disk"])
    r = on_dask.client.post("/v1/flatten", content=body, headers=JSON)
    assert r.status_code == 422 and r.json()["code"] == "mesh_not_disk"
    job = on_dask.client.post("/v1/jobs", content=body, headers=JSON).json()["id"]
    state = _final(on_dask, job)
    assert state["status"] == "failed" and state["error"]["code"] == "mesh_not_disk"
    assert state["attempts"] == 1


def test_dask_worker_killed_mid_job_costs_no_job(on_dask, cluster):
    body = _body(230, n_v=48, relax="spring",  # ~100k faces: seconds on one worker
                 relax_time_limit="none")  # (the same result on both runs)
    job = on_dask.client.post("/v1/jobs", content=body, headers=JSON).json()["id"]
    with distributed.Client(cluster.address, timeout=60) as probe:
        busy: list[str] = []

        def running_somewhere() -> bool:
            busy[:] = [w for w, tasks in probe.processing().items() if tasks]
            return bool(busy)

        until(running_somewhere, 60, "the job on a worker")
        pid = probe.run(os.getpid, workers=busy[:1])[busy[0]]
        os.kill(pid, signal.SIGKILL)  # the worker process, mid-task (its nanny restarts it)
        state = _final(on_dask, job, 120)
        assert state["status"] == "succeeded", state
        assert state["attempts"] == 1  # Dask moved the task; the service never saw a loss
        until(lambda: len(probe.scheduler_info()["workers"]) == 2, 60, "worker back")
    got = on_dask.client.get(f"/v1/jobs/{job}/result")
    # (on a loaded machine this outlasts the client's default 60 s)
    want = on_dask.client.post("/v1/flatten", content=body, headers=JSON, timeout=600)
    assert _without_timings(got.content) == _without_timings(want.content)


def test_dask_cancel_running_job_releases_it(on_dask, cluster):
    job = on_dask.client.post("/v1/jobs", content=_body(200, relax="spring"),
                              headers=JSON).json()["id"]
    with distributed.Client(cluster.address, timeout=60) as probe:
        until(lambda: any(probe.processing().values()), 60, "the job on a worker")
    r = on_dask.client.delete(f"/v1/jobs/{job}")
    assert r.status_code == 202 and r.json()["cancel_requested"] is True
    state = _final(on_dask, job, 30)
    assert state["status"] == "cancelled"
    gone = on_dask.client.get(f"/v1/jobs/{job}/result")
    assert gone.status_code == 409 and gone.json()["code"] == "job_cancelled"
    quick = on_dask.client.post("/v1/jobs", content=_body(6), headers=JSON).json()["id"]
    assert _final(on_dask, quick)["status"] == "succeeded"  # the cluster goes on


def test_dask_cancelled_job_frees_its_worker(on_dask, cluster):
    """Dask cannot stop a running call, so the task of a job cancelled mid-run stops
    itself at its next release iteration: it leaves its worker long before its minutes of
    work (20,000 iterations) would end."""
    job = on_dask.client.post("/v1/jobs", headers=JSON, content=_body(
        160, n_v=40, relax="metric", relax_start="method", relax_tolerance=1e-12,
        relax_iterations=20_000)).json()["id"]
    with distributed.Client(cluster.address, timeout=60) as probe:
        keys: list[str] = []

        def on_a_worker() -> bool:
            keys[:] = [key for tasks in probe.processing().values() for key in tasks]
            return bool(keys)

        until(on_a_worker, 60, "the job on a worker")
        until(lambda: on_dask.client.get(f"/v1/jobs/{job}").json()["stage"] not in
              (None, "map"), 120, "the job in its release")
        assert on_dask.client.delete(f"/v1/jobs/{job}").status_code == 202
        assert _final(on_dask, job, 60)["status"] == "cancelled"

        def forgotten() -> bool:
            held = probe.run(lambda dask_worker: list(map(str, dask_worker.state.tasks)))
            return not any(keys[0] in tasks for tasks in held.values())

        until(forgotten, 60, "the cancelled task gone from its worker")


def _flatten_in_thread(service: Service, body: bytes) -> dict:
    """POST /v1/flatten from a thread: ``out["response"]`` once answered."""
    import threading

    out: dict = {}

    def send() -> None:
        out["response"] = service.client.post("/v1/flatten", content=body, headers=JSON)

    out["thread"] = threading.Thread(target=send, daemon=True)
    out["thread"].start()
    return out


def test_dask_scheduler_gone_mid_request_is_503_and_recovers(tmp_path):
    from tests.service.procs import free_port

    cluster = DaskCluster(tmp_path / "dask", workers=1, port=free_port())
    service = None
    try:
        service = Service(dask_scheduler=cluster.address, data_dir=tmp_path / "data",
                          retry_after_s=3)
        until(lambda: service.client.get("/readyz").status_code == 200, 60, "ready")
        pending = _flatten_in_thread(service, _body(200, relax="spring"))  # seconds
        with distributed.Client(cluster.address, timeout=60) as probe:
            until(lambda: any(probe.processing().values()), 60, "the request on a worker")
        cluster.kill_scheduler()
        pending["thread"].join(60)
        r = pending["response"]
        assert (r.status_code, r.json()["code"]) == (503, "no_workers"), r.text
        assert r.headers["retry-after"] == "3"
        again = service.client.post("/v1/flatten", content=_body(6), headers=JSON)
        assert (again.status_code, again.json()["code"]) == (503, "no_workers")
        assert service.client.get("/readyz").status_code == 503
        job = service.client.post("/v1/jobs", content=_body(7), headers=JSON)
        assert job.status_code == 202  # accepted: the store does not need the cluster

        cluster.restart_scheduler()
        cluster.start_workers()  # (the old worker may have given up on its scheduler)
        until(lambda: service.client.get("/readyz").status_code == 200, 90, "ready again")
        ok = service.client.post("/v1/flatten", content=_body(6), headers=JSON)
        assert ok.status_code == 200, ok.text
        assert _final(service, job.json()["id"])["status"] == "succeeded"
    finally:
        if service is not None:
            service.stop()
        cluster.stop()


def test_dask_worker_past_its_memory_limit_is_413_not_a_crash(tmp_path):
    """One try (allowed-failures 0): the nanny restarts the worker for its memory, and the
    request is answered mesh_too_large, as a job is (failed, not retried). The limit sits
    well above a worker that has flattened a small mesh (250-350 MiB with its imports and
    compiled kernels, depending on the install: at 300 MiB a fresh clone's worker began at
    81 %, past Dask's 80 % pause, and never took the task) and well below the big mesh's
    peak (about 570 MiB)."""
    cluster = DaskCluster(tmp_path / "dask", workers=1, memory_limit="480MiB",
                          environ={"DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"})
    service = None
    try:
        service = Service(dask_scheduler=cluster.address, data_dir=tmp_path / "data")
        until(lambda: service.client.get("/readyz").status_code == 200, 60, "ready")
        big = _body(450, relax="none")  # 404k faces: well over the 480 MiB limit
        r = service.client.post("/v1/flatten", content=big, headers=JSON)
        assert (r.status_code, r.json()["code"]) == (413, "mesh_too_large"), r.text
        assert "--memory-limit" in r.json()["detail"]
        until(lambda: service.client.get("/readyz").status_code == 200, 60, "worker back")
        job = service.client.post("/v1/jobs", content=big, headers=JSON).json()["id"]
        state = _final(service, job, 120)
        assert state["status"] == "failed" and state["attempts"] == 1, state
        assert state["error"]["code"] == "mesh_too_large"
        until(lambda: service.client.get("/readyz").status_code == 200, 60, "worker back")
        assert service.client.post("/v1/flatten", content=_body(6),
                                   headers=JSON).status_code == 200
    finally:
        if service is not None:
            service.stop()
        cluster.stop()
