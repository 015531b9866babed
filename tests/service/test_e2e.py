"""End to end against real uvicorn processes on 127.0.0.1 (free ports, stopped after).

Two servers, one worker each: ``strict`` has a short compute limit and a small admission
bound (timeouts, 503s, 413s); ``patient`` has a long limit so a job can be killed while it
runs.
"""

from __future__ import annotations

import os
import shutil
import signal
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import orjson
import pytest

from flatten_core import FlattenOptions, Mesh, flatten
from service.schemas import SURF1_EXAMPLE
from tests.conftest import DATA
from tests.service.meshes import sheet
from tests.service.procs import Service, until


class Server(Service):
    """A :class:`~tests.service.procs.Service` with a job store of its own, torn down after."""

    def __init__(self, **settings: object) -> None:
        self.data_dir = tempfile.mkdtemp(prefix="flatten-e2e-data-")
        settings.setdefault("data_dir", self.data_dir)
        super().__init__(**settings)

    def stop(self) -> None:
        super().stop()
        shutil.rmtree(self.data_dir, ignore_errors=True)

    def workers(self) -> list[int]:
        """Pids of the worker processes (children of the server's fork server)."""
        children = _children()
        servers = [p for p in children.get(self.process.pid, [])
                   if b"forkserver" in Path(f"/proc/{p}/cmdline").read_bytes()]
        return [w for s in servers for w in children.get(s, [])]

    def running(self) -> int:
        r = self.client.get("/readyz").json()
        return r["running"] + r["queued"]


def _children() -> dict[int, list[int]]:
    out: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(") ", 1)[1].split()[1])
        out.setdefault(ppid, []).append(int(entry.name))
    return out


@pytest.fixture(scope="module")
def strict() -> Iterator[Server]:
    server = Server(workers=1, max_jobs=2, compute_timeout_s=2.0, max_body_bytes=32_000_000,
                    small_lane_workers=0)  # one process, to watch it replaced
    yield server
    server.stop()


@pytest.fixture(scope="module")
def patient() -> Iterator[Server]:
    server = Server(workers=1, compute_timeout_s=60, small_lane_workers=0)
    yield server
    server.stop()


@pytest.fixture(scope="module")
def big_body() -> bytes:
    """About 450k faces (a ~23 MB body): parsing alone takes about 1 s and
    flattening ten more; the strict 2 s limit stops it, so it costs about 2 s."""
    vertices, faces = sheet(475)
    return orjson.dumps({"vertices": vertices, "faces": faces},
                        option=orjson.OPT_SERIALIZE_NUMPY)


def _post_json(server: Server, body: bytes, **kw) -> httpx.Response:
    return server.client.post("/v1/flatten", content=body,
                              headers={"Content-Type": "application/json"}, **kw)


def test_e2e_surf1_json_matches_core(strict, surf1):
    # the full release (no time limit), so both runs give the same map
    r = strict.client.post("/v1/flatten", json={**SURF1_EXAMPLE, "relax_time_limit": "none"})
    assert r.status_code == 200, r.text
    vertices, faces = surf1
    core = flatten(Mesh.from_arrays(vertices, faces, index_base=1),
                   FlattenOptions(n_v=64, relax_time_limit="none"))
    for name, value in core.metrics.summary().items():
        if value is None:  # max_strain and limit_met without a strain limit
            assert r.json()["metrics"][name] is None
            continue
        assert r.json()["metrics"][name] == pytest.approx(value, rel=1e-12, abs=1e-15)
    assert r.json()["planar_mesh"]["faces"] == SURF1_EXAMPLE["faces"]


def test_e2e_obj_upload(strict):
    with open(DATA / "hand_lowres.obj", "rb") as fh:
        r = strict.client.post("/v1/flatten/file", files={"file": ("hand.obj", fh)},
                               data={"method": "fixed_circle", "relax": "arap"})
    assert r.status_code == 200, r.text  # arap: well inside the 2 s limit, unlike metric
    assert len(r.json()["uv"]) == 810
    assert r.json()["method"]["method"] == "fixed_circle"
    assert r.json()["relax"]["energy"] == "arap"


def test_e2e_body_over_limit_is_413(strict):
    r = _post_json(strict, b" " * 32_000_001)
    assert r.status_code == 413
    assert r.json()["code"] == "body_too_large"
    assert strict.client.get("/healthz").status_code == 200


def test_e2e_timeout_is_504_and_next_request_succeeds(strict, big_body):
    before = strict.workers()
    r = _post_json(strict, big_body)
    assert r.status_code == 504, r.text[:300]
    assert r.headers["content-type"] == "application/problem+json"
    assert r.json()["code"] == "compute_timeout"
    assert "2 s limit" in r.json()["detail"]
    assert "POST /v1/jobs" in r.json()["detail"]  # it says what to do instead
    after = strict.workers()
    assert len(after) == 1 and after != before  # the overrunning worker was replaced
    assert strict.client.post("/v1/flatten", json=SURF1_EXAMPLE).status_code == 200


def test_e2e_full_pool_answers_503_with_retry_after(strict, big_body):
    results: list[int] = []

    def occupy() -> None:
        results.append(_post_json(strict, big_body).status_code)

    threads = [threading.Thread(target=occupy) for _ in range(2)]
    for t in threads:
        t.start()
    until(lambda: strict.running() == 2)
    assert strict.client.get("/readyz").status_code == 503
    r = strict.client.post("/v1/flatten", json=SURF1_EXAMPLE)
    assert r.status_code == 503
    assert r.json()["code"] == "overloaded"
    assert r.headers["retry-after"] == "1"
    for t in threads:
        t.join()
    assert sorted(results) == [504, 504]
    until(lambda: strict.running() == 0)
    assert strict.client.post("/v1/flatten", json=SURF1_EXAMPLE).status_code == 200


def test_e2e_killed_worker_costs_one_request(patient, big_body):
    out: dict[str, httpx.Response] = {}
    thread = threading.Thread(target=lambda: out.setdefault("r", _post_json(patient,
                                                                            big_body)))
    thread.start()
    until(lambda: patient.running() == 1)
    (pid,) = patient.workers()
    os.kill(pid, signal.SIGKILL)
    thread.join()
    r = out["r"]
    assert r.status_code == 500
    assert r.json()["code"] == "worker_crashed"
    assert r.json()["details"]["exitcode"] == -signal.SIGKILL
    ok = patient.client.post("/v1/flatten", json=SURF1_EXAMPLE)
    assert ok.status_code == 200
    assert np.isfinite(ok.json()["metrics"]["area_error"])
    assert patient.workers() and patient.workers() != [pid]
