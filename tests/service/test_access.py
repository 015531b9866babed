"""Access with API keys: a job is visible only to the key that made it, keys never appear
in logs or problems, and job ids are unguessable."""

from __future__ import annotations

import itertools
import logging
import re

import orjson

from service.jobs import JobStore
from tests.service.conftest import make_client
from tests.service.meshes import sheet
from tests.service.procs import Service, until

JSON = {"Content-Type": "application/json"}
ALPHA, BETA = "alpha-key-3f9c1e", "beta-key-77d2a0"


def _body(k: int) -> bytes:
    vertices, faces = sheet(k)
    return orjson.dumps({"vertices": vertices, "faces": faces}, option=orjson.OPT_SERIALIZE_NUMPY)


def test_job_is_visible_only_to_the_key_that_made_it():
    with make_client(api_keys=f"{ALPHA},{BETA}") as c:
        a, b = ({"X-API-Key": ALPHA}, {"X-API-Key": BETA})
        job = c.post("/v1/jobs", content=_body(6), headers={**JSON, **a}).json()["id"]
        filed = c.post("/v1/jobs/file", files={"file": ("m.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n"
                                                         b"0 1 0\n3 0 1 2\n")},
                       headers=b).json()["id"]
        until(lambda: c.get(f"/v1/jobs/{job}", headers=a).json()["status"] == "succeeded",
              60, "job done")
        unknown = c.get("/v1/jobs/" + "0" * 32, headers=b)
        for path in (f"/v1/jobs/{job}", f"/v1/jobs/{job}/result"):
            other = c.get(path, headers=b)
            # the same answer as for a job that does not exist: nothing given away
            assert (other.status_code, other.json()["code"]) == (404, "job_not_found")
            assert other.json()["title"] == unknown.json()["title"]
        assert c.delete(f"/v1/jobs/{job}", headers=b).status_code == 404
        assert c.get(f"/v1/jobs/{job}/result", headers=a).status_code == 200
        assert c.get(f"/v1/jobs/{filed}", headers=a).status_code == 404
        assert c.get(f"/v1/jobs/{filed}", headers=b).status_code == 200
        assert c.delete(f"/v1/jobs/{job}", headers=a).status_code == 204


def test_jobs_of_an_open_service_are_everybodys(client):
    job = client.post("/v1/jobs", content=_body(6), headers=JSON).json()["id"]
    assert client.get(f"/v1/jobs/{job}", headers={"X-API-Key": "anything"}).status_code == 200


def test_api_keys_never_appear_in_logs_or_problems(caplog):
    caplog.set_level(logging.DEBUG)
    seen: list[str] = []
    with make_client(api_keys=ALPHA) as c:
        from service.deps import get_executor

        wrong = {"X-API-Key": BETA}
        good = {"X-API-Key": ALPHA}
        for r in (c.post("/v1/flatten", content=_body(5), headers={**JSON, **wrong}),
                  c.get("/v1/jobs/nope", headers=good),
                  c.post("/v1/flatten", content=b"{bad", headers={**JSON, **good}),
                  c.post("/v1/jobs", content=b"[1]", headers={**JSON, **good,
                                                             "Idempotency-Key": "k1"})):
            seen += [r.text, *(f"{k}: {v}" for k, v in r.headers.items())]

        class Exploding:
            async def run(self, fn, *args, timeout, small=False):
                raise RuntimeError(f"boom with {ALPHA}")  # even if a bug put it in an error

        c.app.dependency_overrides[get_executor] = lambda: Exploding()
        r = c.post("/v1/flatten", content=_body(5), headers={**JSON, **good})
        assert r.status_code == 500
        seen += [r.text]
        store: JobStore = c.app.state.job_store
        rows = store._db.execute("SELECT * FROM jobs").fetchall()
        seen += [repr(tuple(row)) for row in rows]
    problems = "\n".join(seen)
    assert ALPHA not in problems and BETA not in problems
    logged = "\n".join(record.getMessage() for record in caplog.records)
    assert "unauthorized" in problems.lower() and "POST /v1/flatten" in logged
    assert ALPHA not in logged and BETA not in logged


def test_uvicorn_access_log_has_no_keys(tmp_path):
    service = Service(data_dir=tmp_path, workers=1, api_keys=ALPHA, log_level="info")
    try:
        for key in (ALPHA, BETA):
            service.client.get("/v1/methods", headers={"X-API-Key": key})
            service.client.get("/v1/jobs/nope", headers={"X-API-Key": key})
    finally:
        service.stop()
    log = service.output.read().decode()
    assert "GET /v1/methods" in log  # the access log was on
    assert ALPHA not in log and BETA not in log


def test_job_ids_are_128_random_bits(tmp_path):
    store = JobStore(tmp_path)
    try:
        ids = [store.create(b"x", {})[0].id for _ in range(300)]
    finally:
        store.close()
    assert all(re.fullmatch(r"[0-9a-f]{32}", i) for i in ids) and len(set(ids)) == 300
    # no shared prefix or counter: consecutive ids differ in about half their bits
    diffs = [bin(int(a, 16) ^ int(b, 16)).count("1") for a, b in itertools.pairwise(ids)]
    assert 60 < sum(diffs) / len(diffs) < 68  # 64 +- 0.33 for random bits
