"""FlattenClient and AsyncFlattenClient against the service: in-process through the
app's TestClient, and over a real socket to uvicorn; JSON and uploads, jobs with their
progress, every download format, the errors' codes, and retries that are safe."""

from __future__ import annotations

import asyncio
import dataclasses
import http.server
import io
import json
import threading

import numpy as np
import orjson
import pytest
from fastapi.testclient import TestClient

from flatten_client import (
    FORMATS,
    AsyncFlattenClient,
    Conflict,
    FlattenClient,
    FlattenResponse,
    JobInfo,
    NotFound,
    PayloadTooLarge,
    Unauthorized,
    Unprocessable,
    WaitTimeout,
)
from flatten_client.errors import ERROR_CLASSES
from flatten_core.mesh.io import load_mesh
from service.app import create_app
from service.errors import status_of
from service.settings import Settings
from tests.conftest import DATA
from tests.service.conftest import _data_dir, make_client
from tests.service.meshes import bad_inputs, sheet
from tests.service.procs import until

SURF1 = json.loads((DATA.parent.parent / "examples" / "surf1.json").read_text())
NEFERTITI = DATA / "nefertiti.off"
#: Options whose result does not depend on the clock (the default release stops on time).
FIXED = {"relax": "none"}
#: The first bytes of each binary format.
MAGIC = {"glb": b"glTF", "png": b"\x89PNG\r\n\x1a\n", "svg": b"<?xml", "dxf": b"  0\nSECTION",
         "dxf-aama": b"  0\nSECTION"}


def _in_process(test_client: TestClient, **kwargs) -> FlattenClient:
    return FlattenClient("http://testserver", http_client=test_client, **kwargs)


def _without_timings(document: dict) -> dict:
    return {k: v for k, v in document.items() if k != "timings_ms"}


def _check_download(fmt: str, content: bytes, document: FlattenResponse) -> None:
    """``content`` is the pattern of ``document`` in ``fmt``."""
    if fmt == "json":
        assert _without_timings(orjson.loads(content)) == \
            _without_timings(dataclasses.asdict(document))
    elif fmt == "svg":
        assert content.startswith(MAGIC[fmt]) and b"<svg" in content
    else:
        assert content.startswith(MAGIC[fmt]), (fmt, content[:16])


def test_flatten_json_is_the_services_document(app_client):
    c = _in_process(app_client)
    result = c.flatten(SURF1, relax_time_limit="none")
    raw = app_client.post("/v1/flatten", json={**SURF1, "relax_time_limit": "none"}).json()
    assert isinstance(result, FlattenResponse)
    assert _without_timings(dataclasses.asdict(result)) == _without_timings(raw)
    assert result.method.n_v == 64 and result.planar_mesh.index_base == 1
    assert len(result.uv) == len(SURF1["vertices"]) and result.metrics.flipped_faces == 0


def test_flatten_takes_a_path_a_file_bytes_arrays_and_a_mesh_alike(app_client):
    c = _in_process(app_client)
    by_path = c.flatten(NEFERTITI, n_v=32, **FIXED)
    with open(NEFERTITI, "rb") as f:
        by_file = c.flatten(f, n_v=32, **FIXED)
    by_bytes = c.flatten(NEFERTITI.read_bytes(), file_type="off", n_v=32, **FIXED)
    by_stream = c.flatten(io.BytesIO(NEFERTITI.read_bytes()), file_type="off", n_v=32, **FIXED)
    mesh = load_mesh(NEFERTITI)
    by_mesh = c.flatten(mesh, n_v=32, **FIXED)
    by_pair = c.flatten((np.asarray(mesh.vertices), np.asarray(mesh.faces)), n_v=32, **FIXED)
    assert by_path.method.n_v == 32 and len(by_path.uv) == len(mesh.vertices)
    for other in (by_file, by_bytes, by_stream):
        assert other.uv == by_path.uv
    assert by_pair.uv == by_mesh.uv
    np.testing.assert_allclose(np.array(by_mesh.uv), np.array(by_path.uv), atol=1e-9)


def test_export_in_every_format(app_client):
    c = _in_process(app_client)
    document = c.flatten(NEFERTITI, units="mm", **FIXED)
    for fmt in FORMATS:
        _check_download(fmt, c.export(NEFERTITI, fmt, units="mm", **FIXED), document)


@pytest.mark.parametrize("code", sorted(bad_inputs()))
def test_bad_mesh_raises_its_code(app_client, code):
    c = _in_process(app_client)
    with pytest.raises(ERROR_CLASSES[status_of(code)]) as caught:
        c.flatten(bad_inputs()[code])
    assert caught.value.code == code and caught.value.status == status_of(code)
    assert caught.value.problem.code == code and caught.value.detail


def test_upload_errors_raise_their_codes(app_client, tmp_path):
    c = _in_process(app_client)
    odd = tmp_path / "mesh.abc"
    odd.write_bytes(b"not a mesh")
    with pytest.raises(ERROR_CLASSES[415]) as caught:
        c.flatten(odd)
    assert caught.value.code == "unsupported_format"
    with pytest.raises(ERROR_CLASSES[400]) as caught:
        c.flatten(b"this is no OFF file", file_type="off")
    assert caught.value.code == "unreadable_file"
    with pytest.raises(Unprocessable) as caught:
        c.flatten(NEFERTITI, method="no_such_method")
    assert caught.value.code == "invalid_option"


def test_api_key_is_sent_and_a_wrong_one_refused_and_limits_are_413():
    with make_client(api_keys=["k1"], max_faces=100) as app:
        c = _in_process(app, api_key="k1")
        assert c.methods().methods
        with pytest.raises(Unauthorized) as caught:
            _in_process(app, api_key="wrong").methods()
        assert caught.value.code == "unauthorized"
        with pytest.raises(PayloadTooLarge) as caught:
            c.flatten(NEFERTITI)  # 299 vertices, more than 100 faces
        assert caught.value.code == "mesh_too_large" and caught.value.status == 413


def test_job_submit_wait_and_download_every_format(app_client):
    c = _in_process(app_client)
    job = c.submit(NEFERTITI, n_v=32, **FIXED)
    assert isinstance(job, JobInfo) and job.kind == "file"
    seen: list[JobInfo] = []
    done = c.wait(job, progress=seen.append, poll=0.05, timeout=120)
    assert done.status == "succeeded" and done.progress == 1.0
    assert seen and seen[-1] == done and seen[0].id == job.id
    fractions = [s.progress for s in seen if s.progress is not None]
    assert fractions == sorted(fractions)
    document = c.result(job)
    assert document.method.n_v == 32
    for fmt in FORMATS:
        _check_download(fmt, c.download(job.id, fmt), document)
    assert c.cancel(job) is None  # a finished job is removed
    with pytest.raises(NotFound) as caught:
        c.get_job(job)
    assert caught.value.code == "job_not_found"


def test_failed_job_raises_the_synchronous_code(app_client):
    c = _in_process(app_client)
    job = c.submit(bad_inputs()["mesh_not_disk"])
    with pytest.raises(Unprocessable) as caught:
        c.wait(job, poll=0.05, timeout=120)
    assert caught.value.code == "mesh_not_disk" and caught.value.job.status == "failed"
    with pytest.raises(Unprocessable) as caught:
        c.result(job)
    assert caught.value.code == "mesh_not_disk"


def test_cancelled_job_and_wait_timeout():
    with make_client(workers=1, lease_s=3.0) as app:
        c = _in_process(app)
        vertices, faces = sheet(260)  # ~130k faces: seconds of work
        slow = c.submit((vertices, faces))
        until(lambda: c.get_job(slow).status == "running", 60, "slow job running")
        with pytest.raises(WaitTimeout) as caught:
            c.wait(slow, timeout=0.0)
        assert caught.value.job.status == "running"
        with pytest.raises(Conflict) as caught:
            c.download(slow, "dxf")
        assert caught.value.code == "job_not_finished"
        stopping = c.cancel(slow)
        assert stopping.cancel_requested
        with pytest.raises(Conflict) as caught:
            c.wait(slow, poll=0.05, timeout=60)
        assert caught.value.code == "job_cancelled"
        assert caught.value.job.status == "cancelled"


class DropFirstJobAnswer:
    """ASGI wrapper: the first ``POST /v1/jobs`` reaches the app, but its answer is lost
    and replaced by a 503 (a proxy's, say), so the client retries a submission that was
    in fact accepted."""

    def __init__(self, app) -> None:
        self.app, self.first, self.keys = app, None, []

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["path"] != "/v1/jobs":
            return await self.app(scope, receive, send)
        self.keys.append(dict(scope["headers"]).get(b"idempotency-key"))
        if self.first is not None:
            return await self.app(scope, receive, send)
        chunks = []

        async def keep(message):
            if message["type"] == "http.response.body":
                chunks.append(message.get("body", b""))

        await self.app(scope, receive, keep)
        self.first = orjson.loads(b"".join(chunks))
        await send({"type": "http.response.start", "status": 503,
                    "headers": [(b"content-type", b"text/plain"), (b"retry-after", b"0")]})
        await send({"type": "http.response.body", "body": b"upstream reset"})


def test_a_retried_submission_makes_one_job():
    app = create_app(Settings(_env_file=None, workers=1, data_dir=_data_dir()))
    wrapper = DropFirstJobAnswer(app)
    with TestClient(wrapper, raise_server_exceptions=False) as test_client:
        c = _in_process(test_client)
        job = c.submit(SURF1)
        assert job.id == wrapper.first["id"]  # the job the lost answer named
        assert len(wrapper.keys) == 2 and wrapper.keys[0] == wrapper.keys[1] is not None
        assert sum(app.state.job_store.counts().values()) == 1
        assert c.wait(job, poll=0.05, timeout=120).status == "succeeded"


def test_methods_and_readiness(app_client):
    c = _in_process(app_client)
    methods = c.methods()
    assert "virtual_boundary" in {m.name for m in methods.methods}
    assert {"n_v", "max_strain"} <= set(methods.parameters)
    assert "units" in methods.export_parameters
    ready = c.ready()
    # two workers and the small-mesh lane's one (FLATTEN_SMALL_LANE_WORKERS)
    assert ready.status == "ready" and ready.workers == 3 and c.health().status == "ok"


# Over a real socket.

def test_sync_client_over_a_socket(service):
    with FlattenClient(service.url) as c:
        assert c.ready().status == "ready"
        assert c.flatten(SURF1).method.n_v == 64
        document = c.flatten(NEFERTITI, n_v=32, **FIXED)
        job = c.submit(NEFERTITI, n_v=32, **FIXED)
        seen: list[JobInfo] = []
        assert c.wait(job, progress=seen.append, poll=0.05, timeout=120).status == "succeeded"
        assert seen[-1].status == "succeeded"
        assert c.result(job).uv == document.uv
        with pytest.raises(Unprocessable) as caught:
            c.flatten(bad_inputs()["mesh_not_disk"])
        assert caught.value.code == "mesh_not_disk"


def test_async_client_over_a_socket(service, tmp_path):
    """Uploads and JSON at once; a job long enough to watch, its progress reported to a
    coroutine while it runs; the downloads of every format together."""
    vertices, faces = sheet(60)  # the full release at 7k faces: many progress writes
    watched = {"vertices": vertices, "faces": faces, "relax": "metric",
               "relax_iterations": 3000, "relax_tolerance": 1e-12, "relax_time_limit": "none"}

    async def main():
        seen: list[JobInfo] = []

        async def progress(job: JobInfo) -> None:
            await asyncio.sleep(0)
            seen.append(job)

        async with AsyncFlattenClient(service.url) as c:
            by_json, by_upload = await asyncio.gather(c.flatten(SURF1),
                                                      c.flatten(NEFERTITI, n_v=32, **FIXED))
            job = await c.submit(watched)
            done = await c.wait(job, progress=progress, poll=0.05, timeout=240)
            document = await c.result(job)
            downloads = await asyncio.gather(*(c.download(job, fmt, tmp_path / f"p.{fmt}")
                                               for fmt in FORMATS))
            with pytest.raises(Unprocessable) as caught:
                await c.flatten(bad_inputs()["mesh_not_disk"])
            with pytest.raises(NotFound) as missing:
                await c.get_job("no-such-job")
        return by_json, by_upload, done, seen, document, downloads, caught.value, missing.value

    by_json, by_upload, done, seen, document, downloads, bad, missing = asyncio.run(main())
    assert by_json.method.n_v == 64 and by_upload.method.n_v == 32
    assert done.status == "succeeded" and seen[-1].status == "succeeded"
    running = [s.progress for s in seen if s.status == "running" and s.progress is not None]
    assert any(0 < p < 1 for p in running), [(s.status, s.progress) for s in seen]
    assert running == sorted(running)
    for fmt, content in zip(FORMATS, downloads, strict=True):
        _check_download(fmt, content, document)
        assert (tmp_path / f"p.{fmt}").read_bytes() == content
    assert bad.code == "mesh_not_disk" and missing.code == "job_not_found"


class _Busy(http.server.BaseHTTPRequestHandler):
    """Answers 429, then 503, then the stored document (class attributes per test)."""

    answers: list[tuple[int, dict[str, str], bytes]] = []
    seen: list[str] = []

    def do_POST(self):  # noqa: N802 - http.server's name
        self.rfile.read(int(self.headers.get("Content-Length", 0)))
        self.seen.append(self.path)
        status, headers, body = self.answers.pop(0)
        self.send_response(status)
        for name, value in {**headers, "Content-Length": str(len(body))}.items():
            self.send_header(name, value)
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args):
        pass


def test_429_and_503_are_retried_over_a_socket(app_client):
    """A tiny server on the loopback answers 429 and 503 with Retry-After before the real
    document (one the app made): the client pauses as told and returns the document."""
    document = app_client.post("/v1/flatten", json={**SURF1, **FIXED}).content
    problem = {"type": "urn:x:overloaded", "title": "busy", "status": 503, "detail": "Busy.",
               "instance": "/v1/flatten", "code": "overloaded"}
    _Busy.answers = [
        (429, {"Retry-After": "0", "Content-Type": "application/problem+json"},
         orjson.dumps({**problem, "status": 429, "code": "rate_limited"})),
        (503, {"Retry-After": "0", "Content-Type": "application/problem+json"},
         orjson.dumps(problem)),
        (200, {"Content-Type": "application/json"}, document)]
    _Busy.seen = []
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Busy)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}"
        with FlattenClient(url, max_retries=2) as c:
            result = c.flatten(SURF1)
    finally:
        server.shutdown()
        server.server_close()
    assert _Busy.seen == ["/v1/flatten?format=json"] * 3
    assert _without_timings(dataclasses.asdict(result)) == \
        _without_timings(orjson.loads(document))
