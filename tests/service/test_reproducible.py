"""A pattern is a record: the default options give the bit-identical ``uv`` from the
library, the CLI, both synchronous routes, a job and a Dask job, one of them while the
machine's cores are kept busy (the default release stops on work done, never on a clock).
"""

from __future__ import annotations

import hashlib
import multiprocessing
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import orjson
import pytest

from flatten_core import FlattenOptions, flatten
from flatten_core.mesh.io import load_mesh
from tests.service.procs import Service, until

ROOT = Path(__file__).resolve().parents[2]
MESH = ROOT / "tests" / "data" / "nefertiti.off"


def _digest(uv) -> str:
    """SHA-256 of ``uv`` as (n, 2) float64 bytes (JSON floats round-trip exactly)."""
    return hashlib.sha256(np.ascontiguousarray(uv, dtype=np.float64).tobytes()).hexdigest()


def _spin(stop) -> None:  # pragma: no cover - runs in a child process
    x = 0
    while not stop.is_set():
        x += 1


@contextmanager
def busy_cores() -> Iterator[None]:
    """Every core kept busy by a spinning process while the block runs."""
    ctx = multiprocessing.get_context("spawn")
    stop = ctx.Event()
    spinners = [ctx.Process(target=_spin, args=(stop,), daemon=True)
                for _ in range(max(2, multiprocessing.cpu_count()))]
    for p in spinners:
        p.start()
    try:
        yield
    finally:
        stop.set()
        for p in spinners:
            p.join(10)
            if p.is_alive():
                p.kill()


def _job_uv(service: Service, job_id: str) -> np.ndarray:
    def done() -> bool:
        return service.client.get(f"/v1/jobs/{job_id}").json()["status"] in (
            "succeeded", "failed", "cancelled")

    until(done, 120, f"job {job_id} ends")
    status = service.client.get(f"/v1/jobs/{job_id}").json()
    assert status["status"] == "succeeded", status
    r = service.client.get(f"/v1/jobs/{job_id}/result")
    assert r.status_code == 200, r.text
    doc = r.json()
    assert doc["reproducible"] is True
    return np.array(doc["uv"], dtype=np.float64)


def _upload(service: Service, route: str) -> dict:
    with MESH.open("rb") as fh:
        r = service.client.post(route, files={"file": ("nefertiti.off", fh)})
    assert r.status_code in (200, 202), r.text
    return r.json()


@pytest.fixture(scope="module")
def local(tmp_path_factory) -> Iterator[Service]:
    service = Service(data_dir=tmp_path_factory.mktemp("repro-local"))
    try:
        yield service
    finally:
        service.stop()


def test_default_pattern_is_the_same_from_every_front(local, dask_cluster, tmp_path,
                                                       tmp_path_factory):
    mesh = load_mesh(MESH)
    result = flatten(mesh, FlattenOptions())
    assert result.reproducible and result.relax.stop != "time_limit"
    want = _digest(result.uv)
    got: dict[str, str] = {"library": want}

    # the command line, with every core busy
    out = tmp_path / "pattern.json"
    with busy_cores():
        subprocess.run([sys.executable, "-m", "flatten_core.cli", str(MESH), "--format",
                        "json", "-o", str(out)], check=True, cwd=ROOT, timeout=300)
    cli = orjson.loads(out.read_bytes())
    assert cli["reproducible"] is True
    got["cli"] = _digest(cli["uv"])

    body = orjson.dumps({"vertices": mesh.vertices, "faces": mesh.faces},
                        option=orjson.OPT_SERIALIZE_NUMPY)
    r = local.client.post("/v1/flatten", content=body,
                          headers={"Content-Type": "application/json"})
    assert r.status_code == 200, r.text
    got["POST /v1/flatten"] = _digest(r.json()["uv"])
    got["POST /v1/flatten/file"] = _digest(_upload(local, "/v1/flatten/file")["uv"])
    got["job"] = _digest(_job_uv(local, _upload(local, "/v1/jobs/file")["id"]))

    on_dask = Service(dask_scheduler=dask_cluster.address,  # the session's cluster
                      data_dir=tmp_path_factory.mktemp("repro-dask-data"))
    try:
        got["Dask job"] = _digest(_job_uv(on_dask, _upload(on_dask, "/v1/jobs/file")["id"]))
    finally:
        on_dask.stop()
    assert {k: v for k, v in got.items() if v != want} == {}, got


def test_a_deadline_that_cuts_the_release_says_so():
    result = flatten(load_mesh(MESH), FlattenOptions(relax_time_limit=1e-9))
    assert result.relax.stop == "time_limit"
    assert result.reproducible is False
    assert any("depends on the machine's speed" in w for w in result.warnings)
