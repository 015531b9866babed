"""Nothing accepted is lost: a real service killed with SIGKILL mid-job, restarted on the
same data directory, finishes every job it had answered ``202`` for."""

from __future__ import annotations

import numpy as np
import orjson

from flatten_core import FlattenOptions, flatten_arrays
from tests.service.meshes import sheet
from tests.service.procs import Service, until

JSON = {"Content-Type": "application/json"}


def _status(service: Service, job_id: str) -> dict:
    return service.client.get(f"/v1/jobs/{job_id}").json()


def test_jobs_survive_sigkill_and_restart(tmp_path):
    settings = {"data_dir": tmp_path, "workers": 1, "lease_s": 1.5}
    sizes = [220, 9, 10, 11]  # the first (~100k faces) runs for seconds; the rest wait
    # seconds, not the metric polish's minutes; no time limit: the same result on each run
    options = {"n_v": 40, "relax": "spring", "relax_time_limit": "none"}
    bodies = {k: orjson.dumps({"vertices": sheet(k)[0], "faces": sheet(k)[1], **options},
                              option=orjson.OPT_SERIALIZE_NUMPY) for k in sizes}
    first = Service(**settings)
    try:
        ids = {}
        for k in sizes:
            r = first.client.post("/v1/jobs", content=bodies[k], headers=JSON)
            assert r.status_code == 202, r.text
            ids[k] = r.json()["id"]
        until(lambda: _status(first, ids[220])["status"] == "running", 30, "big job running")
        assert _status(first, ids[9])["status"] == "queued"
    finally:
        first.kill()  # SIGKILL: no shutdown, the lease stays as it was

    second = Service(**settings)
    try:
        def all_final() -> bool:
            return all(_status(second, i)["status"] in ("succeeded", "failed", "cancelled")
                       for i in ids.values())

        until(all_final, 90, "every accepted job finished")
        states = {k: _status(second, i) for k, i in ids.items()}
        assert {s["status"] for s in states.values()} == {"succeeded"}
        assert states[220]["attempts"] == 2  # taken by the killed service, then again
        for k in sizes:
            got = second.client.get(f"/v1/jobs/{ids[k]}/result").json()
            vertices, faces = sheet(k)
            core = flatten_arrays(vertices, faces, 0, FlattenOptions(**options))
            # The worker runs CHOLMOD and BLAS on one thread, this process on the libraries'
            # defaults: the same solution up to summation order (measured 2e-10).
            np.testing.assert_allclose(np.array(got["uv"]), core.uv, rtol=0, atol=1e-8)
        counts = second.client.get("/metrics").text
        assert 'flatten_job_records{status="running"} 0.0' in counts
        assert 'flatten_job_records{status="queued"} 0.0' in counts
    finally:
        second.kill()
