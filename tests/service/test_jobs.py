"""The jobs API through the app (TestClient, a real pool): submit, poll, fetch in every
format, failures, cancellation of queued and running jobs, idempotency, expiry."""

from __future__ import annotations

import re

import orjson
import pytest

from tests.conftest import DATA
from tests.service.conftest import make_client
from tests.service.meshes import bad_inputs, sheet
from tests.service.procs import until

JSON = {"Content-Type": "application/json"}
FORMATS = ("json", "glb", "dxf", "svg", "png")


def _body(k: int, **options) -> bytes:
    vertices, faces = sheet(k)
    return orjson.dumps({"vertices": vertices, "faces": faces, **options},
                        option=orjson.OPT_SERIALIZE_NUMPY)


def _submit(client, body: bytes, **headers):
    r = client.post("/v1/jobs", content=body, headers={**JSON, **headers})
    assert r.status_code == 202, r.text
    return r


def _final(client, job_id: str, limit: float = 60.0) -> dict:
    state = {}

    def done() -> bool:
        state.update(client.get(f"/v1/jobs/{job_id}").json())
        return state["status"] in ("succeeded", "failed", "cancelled")

    until(done, limit, f"job {job_id} finished")
    return state


def _comparable(fmt: str, content: bytes):
    """The bytes of a format without what differs from run to run (JSON timings; the
    GUIDs, version stamps and $TD* header dates ezdxf writes in every DXF)."""
    if fmt == "json":
        doc = orjson.loads(content)
        doc.pop("timings_ms")
        return doc
    if fmt == "dxf":
        text = content.decode()
        text = re.sub(r"\{[0-9A-F-]{36}\}", "{GUID}", text)
        text = re.sub(r"(\$TD\w+\n *\d+\n)[^\n]*", r"\1DATE", text)
        return re.sub(r"\d+\.\d+\.\d+ @ \S+", "VERSION @ TIME", text)
    return content


def test_job_json_result_matches_flatten_in_every_format(client):
    body = _body(12, n_v=24, index_base=0, units="mm", seam_allowance=0.05,
                 relax_time_limit="none")  # the full release: the same result on each run
    r = _submit(client, body)
    job = r.json()
    assert r.headers["location"] == job["status_url"] == f"/v1/jobs/{job['id']}"
    assert job["status"] in ("queued", "running") and job["kind"] == "json"
    state = _final(client, job["id"])
    assert state["status"] == "succeeded" and state["progress"] == 1.0
    assert state["error"] is None and state["attempts"] == 1
    assert state["created_at"] <= state["started_at"] <= state["finished_at"]
    for fmt in FORMATS:
        got = client.get(f"/v1/jobs/{job['id']}/result", params={"format": fmt})
        want = client.post("/v1/flatten", content=body, headers=JSON,
                           params={"format": fmt})
        assert got.status_code == want.status_code == 200, (fmt, got.text)
        assert got.headers["content-type"] == want.headers["content-type"]
        assert _comparable(fmt, got.content) == _comparable(fmt, want.content), fmt
        again = client.get(f"/v1/jobs/{job['id']}/result", params={"format": fmt})
        assert again.content == got.content  # encoded once, then served from disk
    by_accept = client.get(f"/v1/jobs/{job['id']}/result",
                           headers={"Accept": "model/gltf-binary"})
    assert by_accept.headers["content-type"] == "model/gltf-binary"


def test_job_file_upload_matches_flatten_file(client):
    data = (DATA / "nefertiti.off").read_bytes()
    form = {"n_v": "64", "index_base": "1", "relax_time_limit": "none"}
    r = client.post("/v1/jobs/file", files={"file": ("nefertiti.off", data)}, data=form)
    assert r.status_code == 202, r.text
    assert r.json()["kind"] == "file"
    assert _final(client, r.json()["id"])["status"] == "succeeded"
    got = client.get(f"/v1/jobs/{r.json()['id']}/result")
    want = client.post("/v1/flatten/file", files={"file": ("nefertiti.off", data)},
                       data=form)
    assert _comparable("json", got.content) == _comparable("json", want.content)
    assert got.json()["planar_mesh"]["index_base"] == 1


def test_job_file_unknown_type_refused_at_submit(client):
    r = client.post("/v1/jobs/file", files={"file": ("mesh.xyz", b"1 2 3")})
    assert r.status_code == 415 and r.json()["code"] == "unsupported_format"
    r = client.post("/v1/jobs", content=b"{}", headers={"Content-Type": "text/plain"})
    assert r.status_code == 415 and r.json()["code"] == "unsupported_media_type"


@pytest.mark.parametrize("code", ["mesh_not_disk", "invalid_option", "index_out_of_range"])
def test_job_failed_has_the_synchronous_problem(client, code):
    body = orjson.dumps(bad_inputs()[code])
    job_id = _submit(client, body).json()["id"]
    state = _final(client, job_id)
    want = client.post("/v1/flatten", content=body, headers=JSON)
    assert state["status"] == "failed"
    assert state["error"]["code"] == want.json()["code"] == code
    assert state["error"]["status"] == want.status_code
    assert state["error"]["instance"] == f"/v1/jobs/{job_id}"
    got = client.get(f"/v1/jobs/{job_id}/result")
    assert got.status_code == want.status_code
    assert got.headers["content-type"] == "application/problem+json"
    assert got.json()["code"] == code and got.json()["detail"] == want.json()["detail"]


def test_job_unknown_is_404(client):
    for r in (client.get("/v1/jobs/nope"), client.get("/v1/jobs/nope/result"),
              client.delete("/v1/jobs/nope")):
        assert r.status_code == 404 and r.json()["code"] == "job_not_found"


def test_job_delete_finished_removes_it(client):
    job_id = _submit(client, _body(6)).json()["id"]
    assert _final(client, job_id)["status"] == "succeeded"
    assert client.delete(f"/v1/jobs/{job_id}").status_code == 204
    assert client.get(f"/v1/jobs/{job_id}").status_code == 404


def test_job_cancel_queued_and_running():
    """One worker: a slow job runs, a second waits. DELETE cancels the waiting one at once
    and stops the running one by killing its worker, which is replaced."""
    with make_client(workers=1, lease_s=3.0, small_lane_workers=0) as c:
        pool = c.app.state.executor
        slow = _submit(c, _body(260)).json()["id"]  # ~130k faces: seconds of work
        waiting = _submit(c, _body(6)).json()["id"]
        until(lambda: c.get(f"/v1/jobs/{slow}").json()["status"] == "running", 30,
              "slow job running")
        assert c.get(f"/v1/jobs/{waiting}").json()["status"] == "queued"
        not_yet = c.get(f"/v1/jobs/{slow}/result")
        assert not_yet.status_code == 409 and not_yet.json()["code"] == "job_not_finished"
        assert not_yet.headers["retry-after"] == "1"

        r = c.delete(f"/v1/jobs/{waiting}")
        assert r.status_code == 200 and r.json()["status"] == "cancelled"
        gone = c.get(f"/v1/jobs/{waiting}/result")
        assert gone.status_code == 409 and gone.json()["code"] == "job_cancelled"

        pids = {w.process.pid for w in pool._all}
        r = c.delete(f"/v1/jobs/{slow}")
        assert r.status_code == 202 and r.json()["cancel_requested"] is True
        state = _final(c, slow, 30)
        assert state["status"] == "cancelled" and state["attempts"] == 1
        until(lambda: pool.stats().alive == 1, 30, "replacement worker")
        assert not pids & {w.process.pid for w in pool._all}  # the busy worker was killed
        after = _submit(c, _body(6)).json()["id"]
        assert _final(c, after)["status"] == "succeeded"  # and the pool goes on


def test_job_idempotency_key(client):
    body = _body(7)
    first = _submit(client, body, **{"Idempotency-Key": "order-17"})
    again = _submit(client, body, **{"Idempotency-Key": "order-17"})
    assert again.json()["id"] == first.json()["id"]
    assert again.headers["idempotent-replayed"] == "true"
    assert "idempotent-replayed" not in first.headers
    other = client.post("/v1/jobs", content=_body(8),
                        headers={**JSON, "Idempotency-Key": "order-17"})
    assert other.status_code == 422 and other.json()["code"] == "idempotency_key_reused"
    fresh = _submit(client, body, **{"Idempotency-Key": "order-18"})
    assert fresh.json()["id"] != first.json()["id"]
    assert _final(client, first.json()["id"])["status"] == "succeeded"


def test_job_idempotency_key_is_per_api_key():
    with make_client(api_keys="alpha,beta") as c:
        body = _body(6)
        a = _submit(c, body, **{"Idempotency-Key": "k", "X-API-Key": "alpha"}).json()["id"]
        b = _submit(c, body, **{"Idempotency-Key": "k", "X-API-Key": "beta"}).json()["id"]
        assert a != b
        assert c.get(f"/v1/jobs/{a}").status_code == 401
        assert c.get(f"/v1/jobs/{a}", headers={"X-API-Key": "alpha"}).status_code == 200
        assert c.get(f"/v1/jobs/{a}", headers={"X-API-Key": "beta"}).status_code == 404


def test_job_results_expire_and_files_are_removed(tmp_path):
    # (a TTL long enough for a loaded machine to read the result before it expires)
    with make_client(data_dir=str(tmp_path), result_ttl_s=3.0, lease_s=0.6) as c:
        job_id = _submit(c, _body(6)).json()["id"]
        state = _final(c, job_id)
        assert state["status"] == "succeeded"
        folder = tmp_path / "jobs" / job_id
        assert c.get(f"/v1/jobs/{job_id}/result").status_code == 200
        assert (folder / "result.bin").exists() and (folder / "result.json").exists()
        until(lambda: c.get(f"/v1/jobs/{job_id}").status_code == 404, 20, "expiry")
        # (the sweeper deletes the record, then the folder: a read can fall between the two)
        until(lambda: not folder.exists(), 5, "the expired job's folder removed")
        metrics = c.get("/metrics").text
        assert 'flatten_job_records{status="succeeded"} 0.0' in metrics
        assert 'flatten_async_jobs_finished_total{outcome="ok"} 1.0' in metrics


def test_job_metrics_count_records_by_status(tmp_path):
    with make_client(data_dir=str(tmp_path)) as c:
        ok = _submit(c, _body(6)).json()["id"]
        bad = _submit(c, orjson.dumps(bad_inputs()["mesh_closed"])).json()["id"]
        _final(c, ok), _final(c, bad)
        text = c.get("/metrics").text
        assert 'flatten_job_records{status="succeeded"} 1.0' in text
        assert 'flatten_job_records{status="failed"} 1.0' in text
        assert 'flatten_async_jobs_finished_total{outcome="mesh_closed"} 1.0' in text



def test_job_replicas_share_one_store(tmp_path):
    """Two apps on one data directory: a job accepted by one is seen by the other, and a
    DELETE on the other stops it where it runs (the runner sees the flag at its tick)."""
    # A short lease makes the runners tick every 0.3 s; ~320k faces run for seconds, so
    # the other replica's DELETE reaches the job long before it could finish.
    shared = {"data_dir": str(tmp_path), "workers": 1, "lease_s": 0.9,
              "small_lane_workers": 0}
    with make_client(**shared) as a, make_client(**shared) as b:
        slow = _submit(a, _body(400)).json()["id"]
        until(lambda: b.get(f"/v1/jobs/{slow}").json()["status"] == "running", 30,
              "slow job running")
        runner = next(c for c in (a, b) if slow in c.app.state.job_runner._running)
        other = b if runner is a else a
        pids = {w.process.pid for w in runner.app.state.executor._all}
        r = other.delete(f"/v1/jobs/{slow}")
        assert r.status_code == 202 and r.json()["cancel_requested"] is True
        assert _final(other, slow, 30)["status"] == "cancelled"
        until(lambda: runner.app.state.executor.stats().alive == 1, 30, "replacement")
        assert not pids & {w.process.pid for w in runner.app.state.executor._all}
        quick = _submit(other, _body(6)).json()["id"]
        assert _final(runner, quick)["status"] == "succeeded"


def test_job_reports_growing_progress_and_its_stage(client, monkeypatch):
    """A job long enough to be watched: while it runs its status shows a stage and a
    fraction strictly between 0 and 1, the fractions never go down, and it ends at 1.
    The runner reads the worker's progress every 50 ms here (the job takes under a second
    on an idle machine: at the service's 0.5 s it could end between two reads)."""
    import time

    from service import job_runner

    monkeypatch.setattr(job_runner, "PROGRESS_POLL_S", 0.05)
    body = _body(60, relax="metric", relax_iterations=3000, relax_tolerance=1e-12,
                 relax_time_limit="none")  # the full release at 7k faces: long enough to watch
    job_id = _submit(client, body).json()["id"]
    seen = []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        state = client.get(f"/v1/jobs/{job_id}").json()
        if state["status"] == "running" and state["progress"] is not None:
            seen.append((state["progress"], state["stage"]))
        if state["status"] in ("succeeded", "failed", "cancelled"):
            break
        time.sleep(0.05)
    assert state["status"] == "succeeded", state
    assert state["progress"] == 1.0
    running = [(p, s) for p, s in seen if 0 < p < 1]
    assert running, seen
    assert all(s in ("map", "symmetric_dirichlet", "spring", "polish", "metrics")
               for _, s in running)
    fractions = [p for p, _ in seen]
    assert fractions == sorted(fractions)


def test_progress_file_round_trip(tmp_path):
    from service import work

    path = str(tmp_path / "progress.json")
    assert work.read_progress(path) is None
    write = work.progress_writer(path)
    write("map", 0.0)
    assert work.read_progress(path) == ("map", 0.0)
    write("polish", 0.5)  # within the interval: skipped
    assert work.read_progress(path) == ("map", 0.0)
    write("metrics", 1.0)  # the end is always written
    assert work.read_progress(path) == ("metrics", 1.0)
    assert work.progress_writer(None) is None
    work.progress_writer(str(tmp_path / "missing" / "p.json"))("map", 1.0)  # no raise
