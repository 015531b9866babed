"""The size limits at their edges: exactly at a limit is accepted, one past it refused; the
Content-Length check answers before any of the body is read; the mesh limits hold on the
upload and the job routes too."""

from __future__ import annotations

import asyncio

import orjson
import pytest
import trimesh

from flatten_core.errors import MeshTooLarge
from flatten_core.mesh.io import SizeLimits
from service.errors import BodyTooLarge
from service.limits import BodyLimitMiddleware
from tests.service.conftest import make_client
from tests.service.meshes import sheet
from tests.service.procs import until

JSON = {"Content-Type": "application/json"}


def test_mesh_limits_at_and_past_the_edge():
    limits = SizeLimits(max_vertices=100, max_faces=162)
    limits.check(100, 162)  # exactly at both limits: accepted
    with pytest.raises(MeshTooLarge) as info:
        limits.check(101, 10)
    assert info.value.details == {"n_vertices": 101, "limit": 100}
    assert "101 vertices" in info.value.message and "at most 100" in info.value.message
    with pytest.raises(MeshTooLarge) as info:
        limits.check(10, 163)
    assert info.value.details == {"n_faces": 163, "limit": 162}
    assert "163 faces" in info.value.message and "at most 162" in info.value.message


def _asgi(middleware, headers, chunks):
    """Run ``middleware`` on one request; returns (status, body, app_called, reads)."""
    seen = {"called": False, "reads": 0}
    sent: list[dict] = []

    async def receive():
        seen["reads"] += 1
        body = chunks.pop(0) if chunks else b""
        return {"type": "http.request", "body": body, "more_body": bool(chunks)}

    async def send(message):
        sent.append(message)

    async def main():
        try:
            await middleware(scope, receive, send)
        except BodyTooLarge:
            return 413, b"raised", seen["called"], seen["reads"]
        status = next(m["status"] for m in sent if m["type"] == "http.response.start")
        body = b"".join(m.get("body", b"") for m in sent if m["type"] == "http.response.body")
        return status, body, seen["called"], seen["reads"]

    async def app(scope, receive, send):
        seen["called"] = True
        while True:
            message = await receive()
            if not message.get("more_body"):
                break
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": b"ok"})

    scope = {"type": "http", "path": "/v1/flatten", "headers": headers}
    middleware = middleware(app)
    return asyncio.run(main())


def _limited(app):
    return BodyLimitMiddleware(app, max_bytes=10, type_base="urn:x:")


def test_body_limit_content_length_at_and_past_the_edge():
    status, _, called, _ = _asgi(_limited, [(b"content-length", b"10")], [b"0123456789"])
    assert (status, called) == (200, True)
    status, body, called, reads = _asgi(_limited, [(b"content-length", b"11")],
                                        [b"0123456789a"])
    # refused from the header alone: the app never runs and no byte of the body is read
    assert (status, called, reads) == (413, False, 0)
    problem = orjson.loads(body)
    assert problem["code"] == "body_too_large" and "(11 bytes)" in problem["detail"]


def test_body_limit_while_streaming_at_and_past_the_edge():
    status, _, _, _ = _asgi(_limited, [], [b"01234", b"56789"])
    assert status == 200
    status, body, _, _ = _asgi(_limited, [], [b"01234", b"56789", b"a"])
    assert (status, body) == (413, b"raised")


def _mesh(k: int) -> tuple:
    return sheet(k)  # k * k vertices, 2 (k - 1)^2 faces


@pytest.mark.parametrize("limit", ["max_vertices", "max_faces"])
def test_mesh_limits_on_the_upload_and_job_routes(limit):
    vertices, faces = _mesh(10)  # 100 vertices, 162 faces
    at = {"max_vertices": 100, "max_faces": 162}[limit]
    off = trimesh.Trimesh(vertices, faces, process=False).export(file_type="off")
    body = orjson.dumps({"vertices": vertices, "faces": faces}, option=orjson.OPT_SERIALIZE_NUMPY)
    with make_client(workers=1, **{limit: at}) as c:  # at the limit: served
        assert c.post("/v1/flatten/file", files={"file": ("m.off", off)},
                      data={"relax": "none"}).status_code == 200
    with make_client(workers=1, **{limit: at - 1}) as c:  # one past: refused everywhere
        r = c.post("/v1/flatten/file", files={"file": ("m.off", off)})
        assert (r.status_code, r.json()["code"]) == (413, "mesh_too_large")
        assert r.json()["details"]["limit"] == at - 1
        for submit in (lambda: c.post("/v1/jobs", content=body, headers=JSON),
                       lambda: c.post("/v1/jobs/file", files={"file": ("m.off", off)})):
            job = submit().json()["id"]
            until(lambda j=job: c.get(f"/v1/jobs/{j}").json()["status"] == "failed", 30,
                  "job failed")
            state = c.get(f"/v1/jobs/{job}").json()
            assert state["error"]["code"] == "mesh_too_large" and state["attempts"] == 1
            result = c.get(f"/v1/jobs/{job}/result")
            assert (result.status_code, result.json()["code"]) == (413, "mesh_too_large")
