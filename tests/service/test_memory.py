"""The workers' memory ceiling through the app: a mesh whose flattening needs more than
FLATTEN_WORKER_MEMORY_MB fails with 413 mesh_too_large on the synchronous and the job
routes (a job is not retried), its worker is replaced, and the next request is served."""

from __future__ import annotations

import orjson

from service.executor import rss_bytes
from service.settings import MEMORY_SHARE, Settings, machine_memory_bytes
from tests.service.conftest import make_client
from tests.service.meshes import sheet
from tests.service.procs import until

JSON = {"Content-Type": "application/json"}


def _body(k: int, **options) -> bytes:
    vertices, faces = sheet(k)
    return orjson.dumps({"vertices": vertices, "faces": faces, **options},
                        option=orjson.OPT_SERIALIZE_NUMPY)


def _idle_worker_mb() -> int:
    """RSS of a warmed-up, idle worker of the app, MB."""
    with make_client(workers=1, small_lane_workers=0) as c:
        c.get("/readyz")
        worker = next(iter(c.app.state.executor._all))
        until(lambda: c.post("/v1/flatten", content=_body(4), headers=JSON).status_code
              == 200, 120, "a first answer")
        return rss_bytes(worker.process.pid) >> 20


def test_memory_ceiling_refuses_the_mesh_and_the_service_goes_on():
    # The 124k-face sheet needs about 130 MB more than an idle worker (78 -> 211 MB when
    # measured); a small one a few MB. The ceiling sits between, above the idle worker.
    big, small = _body(250, relax="none"), _body(8)
    ceiling = _idle_worker_mb() + 60
    with make_client(workers=1, worker_memory_mb=ceiling, small_lane_workers=0) as c:
        pool = c.app.state.executor
        pids = {w.process.pid for w in pool._all}
        r = c.post("/v1/flatten", content=big, headers=JSON)
        assert (r.status_code, r.json()["code"]) == (413, "mesh_too_large"), r.text
        assert r.json()["details"] == {"memory_limit_mb": ceiling}
        assert f"{ceiling} MB" in r.json()["detail"]
        until(lambda: pool.stats().alive == 1, 30, "replacement worker")
        assert not pids & {w.process.pid for w in pool._all}
        assert c.post("/v1/flatten", content=small, headers=JSON).status_code == 200

        job = c.post("/v1/jobs", content=big, headers=JSON).json()["id"]
        state: dict = {}

        def finished() -> bool:
            state.update(c.get(f"/v1/jobs/{job}").json())
            return state["status"] in ("succeeded", "failed", "cancelled")

        until(finished, 60, "the big job finished")
        assert state["status"] == "failed" and state["attempts"] == 1  # not retried
        assert state["error"]["code"] == "mesh_too_large" and state["error"]["status"] == 413
        got = c.get(f"/v1/jobs/{job}/result")
        assert (got.status_code, got.json()["code"]) == (413, "mesh_too_large")
        assert c.post("/v1/flatten", content=small, headers=JSON).status_code == 200


def test_worker_memory_default_shares_the_machine_among_workers():
    s = Settings(_env_file=None, workers=4)
    assert s.resolved_worker_memory_mb == int(MEMORY_SHARE * machine_memory_bytes() / 4) >> 20
    assert Settings(_env_file=None, worker_memory_mb=900).resolved_worker_memory_mb == 900
    assert 0 < machine_memory_bytes() <= 1 << 50
