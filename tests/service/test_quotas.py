"""Quotas per caller: requests per second (429 rate_limited) and queued + running jobs
(429 quota_jobs), per API key, or for the service as a whole without keys."""

from __future__ import annotations

import asyncio

import orjson
import pytest

from service.quotas import TokenBuckets
from tests.service.conftest import make_client
from tests.service.meshes import sheet
from tests.service.procs import until

JSON = {"Content-Type": "application/json"}
ALPHA, BETA = "alpha-key-5b0e2c", "beta-key-c41d9f"
PROBLEM = "application/problem+json"


def _body(k: int = 4) -> bytes:
    vertices, faces = sheet(k)
    return orjson.dumps({"vertices": vertices, "faces": faces},
                        option=orjson.OPT_SERIALIZE_NUMPY)


class _Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_token_buckets_pace_each_caller_after_its_burst():
    clock = _Clock()
    buckets = TokenBuckets(rate=2.0, burst=3, clock=clock)
    assert [buckets.take("a") for _ in range(3)] == [0.0, 0.0, 0.0]
    assert buckets.take("a") == pytest.approx(0.5)  # one token per 0.5 s
    assert buckets.take("b") == 0.0  # another caller has its own bucket
    clock.now += 0.25
    assert buckets.take("a") == pytest.approx(0.25)  # half a token so far
    clock.now += 0.25
    assert buckets.take("a") == 0.0
    clock.now += 60.0  # refills up to the burst only
    assert [buckets.take("a") for _ in range(4)][-1] == pytest.approx(0.5)


def _rate_limited(r) -> None:
    assert (r.status_code, r.headers["content-type"]) == (429, PROBLEM)
    assert r.json()["code"] == "rate_limited"
    assert int(r.headers["Retry-After"]) >= 1


def test_rate_limit_is_per_api_key():
    # one token per 1000 s: nothing refills while the test runs, however slow the machine
    with make_client(api_keys=f"{ALPHA},{BETA}", quota_rps=0.001, quota_burst=2) as c:
        a, b = {"X-API-Key": ALPHA}, {"X-API-Key": BETA}
        assert c.post("/v1/flatten", content=_body(), headers={**JSON, **a}).status_code == 200
        assert c.get("/v1/jobs/" + "0" * 32, headers=a).status_code == 404
        _rate_limited(c.post("/v1/flatten", content=_body(), headers={**JSON, **a}))
        _rate_limited(c.get("/v1/jobs/" + "0" * 32, headers=a))
        assert int(c.get("/v1/jobs/x", headers=a).headers["Retry-After"]) > 900
        # another key has its own bucket; a refused key spends none; health is not limited
        assert c.post("/v1/flatten", content=_body(), headers={**JSON, **b}).status_code == 200
        assert c.get("/v1/jobs/x", headers={"X-API-Key": "wrong"}).status_code == 401
        assert c.get("/v1/jobs/" + "0" * 32, headers=b).status_code == 404
        assert c.get("/readyz").status_code == 200
        assert c.get("/v1/methods", headers=a).status_code == 200


def test_rate_limit_without_api_keys_is_the_service_s():
    with make_client(quota_rps=0.001, quota_burst=1) as c:
        assert c.get("/v1/jobs/" + "0" * 32, headers={"X-API-Key": "one"}).status_code == 404
        _rate_limited(c.get("/v1/jobs/" + "0" * 32, headers={"X-API-Key": "another"}))
        _rate_limited(c.get("/v1/jobs/" + "0" * 32))


class _Holding:
    """A stand-in executor for the job runner: each job runs until it is cancelled, so
    the jobs it took stay running and the rest queued."""

    def capacity(self) -> int:
        return 1

    def ready(self) -> bool:
        return True

    async def run(self, fn, *args, timeout, small=False):
        await asyncio.Event().wait()


def _quota_jobs(r) -> None:
    assert (r.status_code, r.headers["content-type"]) == (429, PROBLEM)
    assert r.json()["code"] == "quota_jobs"
    assert r.json()["details"] == {"active": 2, "limit": 2}
    assert int(r.headers["Retry-After"]) >= 1


def test_job_quota_counts_queued_and_running_jobs_per_api_key():
    with make_client(api_keys=f"{ALPHA},{BETA}", quota_jobs=2) as c:
        c.app.state.job_runner.executor = _Holding()
        a, b = {"X-API-Key": ALPHA}, {"X-API-Key": BETA}
        first = c.post("/v1/jobs", content=_body(), headers={**JSON, **a}).json()["id"]
        until(lambda: c.get(f"/v1/jobs/{first}", headers=a).json()["status"] == "running",
              30, "first job running")
        second = c.post("/v1/jobs/file", files={"file": ("m.off", b"OFF\n3 1 0\n0 0 0\n"
                                                          b"1 0 0\n0 1 0\n3 0 1 2\n")},
                        headers=a)
        assert second.status_code == 202 and second.json()["status"] == "queued"
        _quota_jobs(c.post("/v1/jobs", content=_body(), headers={**JSON, **a}))
        _quota_jobs(c.post("/v1/jobs/file", files={"file": ("m.off", b"OFF")}, headers=a))
        assert c.post("/v1/jobs", content=_body(), headers={**JSON, **b}).status_code == 202
        # a cancelled job no longer counts
        assert c.delete(f"/v1/jobs/{second.json()['id']}", headers=a).status_code == 200
        assert c.post("/v1/jobs", content=_body(), headers={**JSON, **a}).status_code == 202
        _quota_jobs(c.post("/v1/jobs", content=_body(), headers={**JSON, **a}))


def test_job_quota_without_api_keys_is_the_service_s():
    with make_client(quota_jobs=2) as c:
        c.app.state.job_runner.executor = _Holding()
        for key in ("one", "two"):
            r = c.post("/v1/jobs", content=_body(), headers={**JSON, "X-API-Key": key})
            assert r.status_code == 202
        _quota_jobs(c.post("/v1/jobs", content=_body(), headers=JSON))


def test_quotas_are_off_by_default(client):
    assert client.app.state.rate_buckets is None
    assert client.app.state.job_quota.limit is None
