"""Hostile input through the routes: every limit answers its own 413 or 422 problem before
the cost, absurd options are 422 (not 500), uploads are read one way on both routes."""

from __future__ import annotations

import subprocess
import sys

import orjson
import pytest
import trimesh

from service.schemas import SURF1_EXAMPLE
from tests.conftest import DATA, ROOT
from tests.core.test_limits import MiB, gzip_bomb
from tests.service.conftest import make_client
from tests.service.meshes import sheet
from tests.service.procs import until

PLY_DECLARING = (b"ply\nformat binary_little_endian 1.0\nelement vertex 2000000000\n"
                 b"property float x\nproperty float y\nproperty float z\nelement face 1\n"
                 b"property list uchar int vertex_indices\nend_header\n")


@pytest.fixture(scope="module")
def small():
    """An app with small limits: 1 MiB files, 150 vertices, 300 faces."""
    with make_client(workers=1, max_file_bytes=MiB, max_vertices=150, max_faces=300) as c:
        yield c


def _problem(r, status: int, code: str) -> dict:
    assert (r.status_code, r.headers["content-type"]) == (status, "application/problem+json"), \
        r.text
    assert r.json()["code"] == code, r.text
    return r.json()


def test_upload_gzip_bomb_is_file_too_large(small):
    bomb = gzip_bomb(256 * MiB)  # 0.25 MB sent, 256 MiB if inflated
    r = small.post("/v1/flatten/file", files={"file": ("m.off.gz", bomb)})
    assert _problem(r, 413, "file_too_large")["details"]["limit"] == MiB


@pytest.mark.parametrize("route", ["/v1/flatten/file", "/v1/jobs/file"])
def test_upload_mesh_limits_on_both_upload_routes(small, route):
    vertices, faces = sheet(13)  # 169 vertices, 288 faces: over the vertex limit only
    ply = trimesh.Trimesh(vertices, faces, process=False).export(file_type="ply")
    for data, key in ((ply, "n_vertices"), (PLY_DECLARING, "n_vertices")):
        r = small.post(route, files={"file": ("m.ply", data)})
        if route == "/v1/jobs/file":
            assert r.status_code == 202, r.text
            job = r.json()["id"]
            until(lambda j=job: small.get(f"/v1/jobs/{j}").json()["status"] == "failed", 60,
                  "job failed")
            assert small.get(f"/v1/jobs/{job}").json()["error"]["code"] == "mesh_too_large"
            r = small.get(f"/v1/jobs/{job}/result")
        assert key in _problem(r, 413, "mesh_too_large")["details"]


def test_json_mesh_limits(small):
    vertices, faces = sheet(11)  # 121 vertices, 200 faces: within
    body = {"vertices": vertices.tolist(), "faces": faces.tolist(), "relax": "none"}
    assert small.post("/v1/flatten", json=body).status_code == 200
    vertices, faces = sheet(13)
    body = {"vertices": vertices.tolist(), "faces": faces.tolist()}
    assert _problem(small.post("/v1/flatten", json=body), 413, "mesh_too_large")["details"] \
        == {"n_vertices": 169, "limit": 150}


def test_json_rows_are_sized_before_conversion(client):
    body = {"vertices": [[0.0] * 100_000] * 3, "faces": [[0, 1, 2]]}
    problem = _problem(client.post("/v1/flatten", json=body), 422, "invalid_array_shape")
    assert "first row holds 100000 values" in problem["detail"]


@pytest.mark.parametrize("options", [
    {"n_v": 10 ** 12}, {"n_v": 2 ** 63}, {"n_v": 2}, {"radius": 1e308}, {"radius": 0},
    {"relax_iterations": 10 ** 9}, {"relax_tolerance": 1.0}, {"seam_allowance": 1e308},
    {"image_width": 8192, "image_height": 8192}, {"image_width": 100000},
])
def test_absurd_options_are_invalid_option(client, options):
    """Each was 500 internal_error or a minutes-long request, or is just outside a bound."""
    r = client.post("/v1/flatten?format=dxf", json={**SURF1_EXAMPLE, **options})
    problem = _problem(r, 422, "invalid_option")
    assert problem["errors"][0]["loc"][1] in options


def test_overflowing_numbers_name_what_holds_them(client):
    text = (b'{"vertices": [[0,0,0],[1,0,0],[0,1,0]], "faces": [[0,1,2]], '
            b'"radius": 1e999}')
    r = client.post("/v1/flatten", content=text, headers={"Content-Type": "application/json"})
    assert _problem(r, 422, "invalid_option")["errors"][0]["loc"][:2] == ["body", "radius"]
    text = b'{"vertices": [[0,0,0],[1,0,0],[0,1,NaN]], "faces": [[0,1,2]]}'
    r = client.post("/v1/flatten", content=text, headers={"Content-Type": "application/json"})
    _problem(r, 400, "invalid_json")


@pytest.mark.parametrize("scale, code", [(1e200, "coordinates_out_of_range"),
                                         (1e-200, "coordinates_out_of_range")])
def test_coordinates_that_break_arithmetic(client, scale, code):
    vertices, faces = sheet(5)
    body = orjson.dumps({"vertices": vertices * scale, "faces": faces},
                        option=orjson.OPT_SERIALIZE_NUMPY)
    r = client.post("/v1/flatten", content=body, headers={"Content-Type": "application/json"})
    _problem(r, 422, code)
    obj = "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in (vertices * scale).tolist())
    obj += "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces.tolist())
    _problem(client.post("/v1/flatten/file", files={"file": ("m.obj", obj.encode())}), 422,
             code)


def test_far_from_origin_is_coordinates_imprecise(client):
    vertices, faces = sheet(5)
    body = orjson.dumps({"vertices": vertices + 1e15, "faces": faces},
                        option=orjson.OPT_SERIALIZE_NUMPY)
    r = client.post("/v1/flatten", content=body, headers={"Content-Type": "application/json"})
    _problem(r, 422, "coordinates_imprecise")


@pytest.mark.parametrize("route", ["/v1/flatten/file", "/v1/jobs/file"])
def test_upload_form_is_read_one_way(client, route):
    off = (DATA / "nefertiti.off").read_bytes()
    _problem(client.post(route, data={"n_v": "32"}, files={"other": ("x", b"")}), 422,
             "invalid_request")  # no file part
    r = client.post(route, files=[("file", ("a.off", off)), ("file", ("b.off", off))])
    _problem(r, 400, "invalid_form")  # one file at most
    r = client.post(route, files=[("file", ("a.off", off)), ("n_v", (None, "32")),
                                  ("n_v", (None, "40"))])
    _problem(r, 422, "invalid_request")  # a field twice
    r = client.post(route, files={"file": ("a.off", off), "n_v": ("n.txt", b"32")})
    _problem(r, 400, "invalid_form")  # an option sent as a file: a second file
    r = client.post(route, files={"n_v": ("n.txt", b"32")})
    _problem(r, 422, "invalid_request")  # the one file part is not the file
    _problem(client.post(route, files={"file": ("a.off", off)}, data={"nv": "3"}), 422,
             "invalid_request")  # misspelt option
    _problem(client.post(route, files={"file": ("a.off", off)}, data={"n_v": "2"}), 422,
             "invalid_option")
    _problem(client.post(route, files={"file": ("a.step", off)}), 415, "unsupported_format")
    _problem(client.post(route, content=off, headers={"Content-Type": "model/off"}), 415,
             "unsupported_media_type")
    r = client.post(route, files={"file": ("upload.bin", off)},
                    data={"file_type": ".OFF.GZ", "n_v": "32", "repair": "true"})
    assert r.status_code in (200, 202), r.text


_WORKER_SCRIPT = """
import resource, sys
sys.path.insert(0, {root!r})
from tests.core.test_limits import gzip_bomb
from flatten_core import errors
from service import work
from service.settings import Settings
bomb = gzip_bomb({inflated})
limits = work.limits_of(Settings(_env_file=None, max_file_bytes={limit}))
params = work.parse_params({{}}, upload=True)
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
try:
    work.flatten_file(bomb, "ply", params, "json", limits)
except errors.FileTooLarge:
    print((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) * 1024)
"""


def test_worker_rss_stays_small_on_a_gzip_bomb():
    """What a worker runs for an upload, in a fresh process: 1 GiB of zeros in a 1 MB
    gzip against the default-sized 512 MiB limit would take gigabytes inflated and joined;
    against a 32 MiB limit the worker grows by about twice the limit."""
    script = _WORKER_SCRIPT.format(root=str(ROOT), inflated=1024 * MiB, limit=32 * MiB)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    assert int(out) < 100 * MiB, out
