"""The retry policy and request building of flatten_client._base, on httpx's
MockTransport (answers scripted per test; the pauses are recorded, not slept)."""

from __future__ import annotations

import asyncio
import email.utils
import json
import time

import httpx
import numpy as np
import pytest

import flatten_client.client as client_module
from flatten_client import (
    APIConnectionError,
    AsyncFlattenClient,
    FlattenClient,
    RateLimited,
    ServiceUnavailable,
    Unprocessable,
)
from flatten_client._base import MAX_BACKOFF_S, BaseClient, Call, Pause, retry_after
from tests.conftest import DATA, SURF1_FACES, SURF1_VERTICES

JOB = {"id": "j1", "status": "queued", "kind": "json", "created_at": "2026-01-01T00:00:00Z",
       "attempts": 0, "cancel_requested": False, "status_url": "/v1/jobs/j1",
       "result_url": "/v1/jobs/j1/result"}


def _problem(status: int, code: str) -> dict:
    return {"type": f"urn:flatten-service:problem:{code}", "title": code, "status": status,
            "detail": f"{code} happened.", "instance": "/v1/x", "code": code}


class Script:
    """A MockTransport handler answering from a list, recording every request."""

    def __init__(self, *answers):
        self.answers, self.requests = list(answers), []

    def __call__(self, request: httpx.Request) -> httpx.Response:
        self.requests.append(request)
        answer = self.answers.pop(0)
        if isinstance(answer, Exception):
            raise answer
        return answer


@pytest.fixture
def pauses(monkeypatch):
    """The client's pauses, recorded instead of slept."""
    slept: list[float] = []
    monkeypatch.setattr(client_module.time, "sleep", slept.append)
    return slept


def _client(script: Script, **kwargs) -> FlattenClient:
    return FlattenClient("http://flatten.test", http_client=httpx.Client(
        transport=httpx.MockTransport(script)), **kwargs)


def _busy(status: int, code: str, after: str | None = None) -> httpx.Response:
    headers = {"Retry-After": after} if after is not None else {}
    return httpx.Response(status, json=_problem(status, code), headers=headers)


def test_retry_after_is_honoured_on_429_and_503(pauses):
    script = Script(_busy(429, "rate_limited", "2"), _busy(503, "overloaded", "1"),
                    httpx.Response(200, json={"status": "ok"}))
    assert _client(script).health().status == "ok"
    assert pauses == [2.0, 1.0] and len(script.requests) == 3


def test_retry_after_is_capped(pauses):
    script = Script(_busy(503, "overloaded", "3600"), httpx.Response(200, json={}))
    _client(script, max_retry_after=5.0).health()
    assert pauses == [5.0]


def test_retry_after_as_an_http_date():
    when = email.utils.formatdate(time.time() + 30, usegmt=True)
    seconds = retry_after(httpx.Response(503, headers={"Retry-After": when}))
    assert 25 <= seconds <= 31
    assert retry_after(httpx.Response(503, headers={"Retry-After": "soon"})) is None
    assert retry_after(httpx.Response(503)) is None


def test_backoff_is_exponential_with_jitter_without_retry_after(pauses):
    script = Script(*[_busy(503, "no_workers")] * 6, httpx.Response(200, json={}))
    _client(script, max_retries=6).health()
    for attempt, pause in enumerate(pauses):
        full = min(0.5 * 2 ** attempt, MAX_BACKOFF_S)
        assert 0.75 * full <= pause <= full, (attempt, pause)
    assert pauses[-1] <= MAX_BACKOFF_S and len(set(pauses)) > 1


def test_retries_stop_after_max_retries_with_the_code(pauses):
    script = Script(*[_busy(429, "rate_limited", "0")] * 3)
    with pytest.raises(RateLimited) as caught:
        _client(script, max_retries=2).health()
    assert caught.value.code == "rate_limited" and caught.value.status == 429
    assert len(script.requests) == 3 and pauses == [0.0, 0.0]


def test_no_retry_on_other_errors(pauses):
    script = Script(httpx.Response(422, json=_problem(422, "mesh_not_disk")))
    with pytest.raises(Unprocessable) as caught:
        _client(script).flatten((SURF1_VERTICES, SURF1_FACES))
    assert caught.value.code == "mesh_not_disk" and caught.value.problem.status == 422
    assert len(script.requests) == 1 and pauses == []


def test_connection_errors_are_retried_then_raised(pauses):
    script = Script(httpx.ConnectError("refused"), httpx.ReadError("reset"),
                    httpx.Response(200, json={}))
    _client(script).health()
    assert len(script.requests) == 3 and len(pauses) == 2
    script = Script(*[httpx.ConnectError("refused")] * 3)
    with pytest.raises(APIConnectionError):
        _client(script).health()


def test_a_synchronous_flattening_that_timed_out_is_not_repeated(pauses):
    """A read timeout of POST /v1/flatten is raised (the work would take as long again);
    one of GET /v1/jobs/{id} is retried."""
    script = Script(httpx.ReadTimeout("slow"), httpx.Response(200, json={}))
    with pytest.raises(APIConnectionError, match="ReadTimeout"):
        _client(script).flatten((SURF1_VERTICES, SURF1_FACES))
    assert len(script.requests) == 1
    script = Script(httpx.ConnectTimeout("slow"), httpx.Response(200, content=b"PNG"))
    assert _client(script).export((SURF1_VERTICES, SURF1_FACES), "png") == b"PNG"
    assert len(script.requests) == 2  # a connect that timed out sent nothing
    script = Script(httpx.ReadTimeout("slow"), httpx.Response(200, json=JOB))
    assert _client(script).get_job("j1").id == "j1" and len(script.requests) == 2


def test_submit_sends_one_idempotency_key_across_its_retries(pauses):
    script = Script(httpx.ReadError("reset"), _busy(503, "store_busy", "0"),
                    httpx.Response(202, json=JOB))
    job = _client(script).submit((SURF1_VERTICES, SURF1_FACES), index_base=1)
    keys = {r.headers["idempotency-key"] for r in script.requests}
    assert job.id == "j1" and len(script.requests) == 3 and len(keys) == 1
    second = Script(httpx.Response(202, json=JOB))
    _client(second).submit((SURF1_VERTICES, SURF1_FACES), idempotency_key="order-17")
    assert second.requests[0].headers["idempotency-key"] == "order-17"
    assert keys != {"order-17"}


def test_a_request_not_safe_to_repeat_is_retried_only_when_it_never_left():
    """``retry=False`` (a submission without a key): a refused connect is retried, a
    503 or a connection broken after sending is not."""
    base = BaseClient("http://flatten.test")

    def drive(*outcomes):
        steps = base._request("POST", "/v1/jobs", retry=False)
        step, calls = next(steps), 0
        for outcome in outcomes:
            assert isinstance(step, Call)
            calls += 1
            step = (steps.throw(outcome) if isinstance(outcome, Exception)
                    else steps.send(outcome))
            if isinstance(step, Pause):
                step = next(steps)
        return calls

    with pytest.raises(ServiceUnavailable):
        drive(_busy(503, "overloaded", "0"))
    with pytest.raises(APIConnectionError):
        drive(httpx.ReadError("reset"))
    with pytest.raises(StopIteration):
        drive(httpx.ConnectError("refused"), httpx.Response(202, json=JOB))


def test_json_body_takes_numpy_and_options_upload_takes_form_text(tmp_path):
    script = Script(httpx.Response(202, json=JOB), httpx.Response(202, json=JOB))
    c = _client(script, api_key="k1")
    c.submit({"vertices": SURF1_VERTICES, "faces": SURF1_FACES}, index_base=1,
             n_v=np.int64(64), max_strain=None)
    c.submit(DATA / "nefertiti.off", repair=True, grain=(1, 0, 0), max_strain=0.05)
    sent = json.loads(script.requests[0].content)
    assert sent["vertices"] == SURF1_VERTICES.tolist() and sent["n_v"] == 64
    assert sent["max_strain"] is None and script.requests[0].url.path == "/v1/jobs"
    upload = script.requests[1]
    assert upload.url.path == "/v1/jobs/file" and upload.headers["x-api-key"] == "k1"
    form = upload.content.decode("latin-1")
    for name, text in (("repair", "true"), ("grain", "1, 0, 0"), ("max_strain", "0.05")):
        assert f'name="{name}"\r\n\r\n{text}\r\n' in form
    assert 'filename="nefertiti.off"' in form


def test_bad_arguments_are_refused_before_sending():
    c = _client(Script())
    with pytest.raises(ValueError, match="file_type"):
        c.flatten(b"OFF\n3 1 0\n")
    with pytest.raises(TypeError, match="mesh"):
        c.flatten(42)
    with pytest.raises(ValueError, match="format"):
        c.export((SURF1_VERTICES, SURF1_FACES), "pdf")


def test_async_client_retries_alike(monkeypatch):
    slept: list[float] = []

    async def record(seconds):
        slept.append(seconds)

    monkeypatch.setattr(client_module.asyncio, "sleep", record)
    script = Script(_busy(429, "rate_limited", "3"), httpx.ReadError("reset"),
                    httpx.Response(200, json={"status": "ok"}))

    async def main():
        async with AsyncFlattenClient("http://flatten.test", http_client=httpx.AsyncClient(
                transport=httpx.MockTransport(script))) as c:
            return await c.health()

    assert asyncio.run(main()).status == "ok"
    assert slept[0] == 3.0 and 0.75 <= slept[1] <= 1.0


def test_the_client_needs_neither_the_core_nor_the_service():
    """``import flatten_client`` loads httpx and the standard library only (the extra
    ``client`` is httpx alone)."""
    import subprocess
    import sys

    probe = ("import sys, flatten_client; print(sorted({m.split('.')[0] for m in sys.modules}"
             " & {'flatten_core', 'service', 'numpy', 'pydantic', 'fastapi', 'orjson'}))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "[]"
