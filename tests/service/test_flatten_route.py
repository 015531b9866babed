"""POST /v1/flatten and /v1/flatten/file against the app: results equal the core's."""

from __future__ import annotations

import io
from dataclasses import asdict

import numpy as np
import pytest
import trimesh

from flatten_core import FlattenOptions, Mesh, flatten, flatten_arrays
from flatten_core.mesh.io import load_mesh
from service.errors import STATUS_BY_CODE
from service.schemas import SURF1_EXAMPLE, FlattenResponse
from tests.conftest import DATA
from tests.service.conftest import make_client
from tests.service.meshes import bad_inputs, sheet
from tests.service.procs import until

PROBLEM = "application/problem+json"


#: No deadline (the default, said outright): the same result on every run.
FULL = {"relax_time_limit": "none"}

def _core_surf1(surf1, **options):
    vertices, faces = surf1
    return flatten(Mesh.from_arrays(vertices, faces, index_base=1), FlattenOptions(**options))


def test_flatten_surf1_json_matches_core(client, surf1):
    r = client.post("/v1/flatten", json={**SURF1_EXAMPLE, "n_v": 32, **FULL})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/json"
    body = r.json()
    core = _core_surf1(surf1, n_v=32, **FULL)
    for name, value in core.metrics.summary().items():
        if value is None:  # max_strain and limit_met without a strain limit
            assert body["metrics"][name] is None, name
            continue
        assert body["metrics"][name] == pytest.approx(value, rel=1e-12, abs=1e-15), name
    np.testing.assert_allclose(body["uv"], core.uv, rtol=0, atol=1e-12)
    assert body["method"] == {**core.options, "radius": pytest.approx(core.options["radius"])}
    assert body["method"]["n_v"] == 32
    parsed = FlattenResponse.model_validate(body)  # the documented model is the answer
    assert set(body) == set(FlattenResponse.model_fields)
    assert set(body["method"]) == set(type(parsed.method).model_fields)


def test_flatten_planar_mesh_uses_request_index_base(client, surf1):
    vertices, faces = surf1
    for base, sent in ((1, faces), (0, faces - 1)):
        r = client.post("/v1/flatten", json={"vertices": vertices.tolist(),
                                              "faces": sent.tolist(), "index_base": base})
        assert r.status_code == 200, r.text
        planar = r.json()["planar_mesh"]
        assert planar["index_base"] == base
        assert planar["faces"] == sent.tolist()
        pv = np.array(planar["vertices"])
        np.testing.assert_array_equal(pv[:, :2], np.array(r.json()["uv"]))
        assert np.all(pv[:, 2] == 0)


def test_flatten_defaults_are_the_core_defaults(client, surf1):
    r = client.post("/v1/flatten", json={k: SURF1_EXAMPLE[k]
                                         for k in ("vertices", "faces", "index_base")})
    assert r.status_code == 200
    used = r.json()["method"]
    core = _core_surf1(surf1)
    resolved = ("n_v", "radius")  # "auto" answered with its value
    assert {k: used[k] for k in used if k not in resolved} == {
        k: v for k, v in asdict(FlattenOptions()).items() if k not in resolved}
    assert used["relax_time_limit"] == core.options["relax_time_limit"] == "none"
    assert r.json()["reproducible"] is True


def test_flatten_file_obj_upload_matches_core(client):
    path = DATA / "hand_lowres.obj"
    with open(path, "rb") as fh:
        r = client.post("/v1/flatten/file", files={"file": ("hand.obj", fh)},
                        data={"weights": "uniform", "n_v": "48", **FULL})
    assert r.status_code == 200, r.text
    core = flatten(load_mesh(path), FlattenOptions(weights="uniform", n_v=48, **FULL))
    body = r.json()
    assert body["metrics"]["shape_error"] == pytest.approx(core.metrics.shape_error)
    np.testing.assert_allclose(body["uv"], core.uv, atol=1e-12)
    assert body["planar_mesh"]["faces"] == core.faces.tolist()  # index_base 0 by default


def test_flatten_file_type_field_overrides_name(client):
    data = (DATA / "nefertiti.off").read_bytes()
    r = client.post("/v1/flatten/file", files={"file": ("upload.bin", data)},
                    data={"file_type": "off", "index_base": "1"})
    assert r.status_code == 200, r.text
    assert min(min(f) for f in r.json()["planar_mesh"]["faces"]) == 1


@pytest.mark.parametrize(("name", "file_type", "status"), [
    ("nefertiti.off", "auto", 200), ("upload.bin", ".OFF", 200), ("upload.bin", "off.gz", 200),
    ("upload.bin", "", 415), ("nefertiti.off", "xyz", 422)])
def test_flatten_file_type_auto_or_a_format(client, name, file_type, status):
    """``auto`` (Swagger's pre-filled value) reads the name's extension; a format's name
    may be spelt as an extension; anything else is refused naming the choices."""
    data = (DATA / "nefertiti.off").read_bytes()
    r = client.post("/v1/flatten/file", files={"file": (name, data)},
                    data={"file_type": file_type, "relax": "none"})
    assert r.status_code == status, r.text
    if status == 422:
        assert r.json()["errors"][0]["loc"][-1] == "file_type"
        assert "'obj'" in r.json()["detail"]


@pytest.mark.parametrize("how", ["accept", "query"])
def test_flatten_glb_uvs_match_json(client, how):
    vertices, faces = sheet(12)
    body = {"vertices": vertices.tolist(), "faces": faces.tolist(), "n_v": 40, **FULL}
    as_json = client.post("/v1/flatten", json=body).json()
    if how == "accept":
        r = client.post("/v1/flatten", json=body, headers={"Accept": "model/gltf-binary"})
    else:
        r = client.post("/v1/flatten?format=glb", json=body)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "model/gltf-binary"
    scene = trimesh.load(io.BytesIO(r.content), file_type="glb", process=False)
    surface, pattern = scene.geometry["surface"], scene.geometry["pattern"]
    uv = np.array(as_json["uv"])
    np.testing.assert_allclose(surface.visual.uv, uv, atol=1e-6)
    np.testing.assert_allclose(pattern.visual.uv, uv, atol=1e-6)
    np.testing.assert_allclose(surface.vertices, vertices, atol=1e-6)
    np.testing.assert_allclose(pattern.vertices[:, :2], uv, atol=1e-6)
    np.testing.assert_array_equal(surface.faces, faces)


def test_flatten_file_glb_roundtrip_input(client):
    """A GLB the service wrote can be sent back as an upload (its surface node)."""
    vertices, faces = sheet(8)
    glb = client.post("/v1/flatten?format=glb",
                      json={"vertices": vertices.tolist(), "faces": faces.tolist()}).content
    surface = trimesh.load(io.BytesIO(glb), file_type="glb", process=False).geometry["surface"]
    out = io.BytesIO()
    trimesh.Trimesh(surface.vertices, surface.faces, process=False).export(out, "glb")
    r = client.post("/v1/flatten/file", files={"file": ("s.glb", out.getvalue())},
                    data=FULL)
    assert r.status_code == 200, r.text
    # GLB positions are float32: compare with the core on the same rounded coordinates
    # (the fitted frame of this symmetric sheet is sensitive to them).
    core = flatten_arrays(vertices.astype(np.float32).astype(np.float64), faces, 0,
                          FlattenOptions(**FULL))
    assert r.json()["metrics"]["area_error"] == pytest.approx(core.metrics.area_error,
                                                              rel=1e-9)


@pytest.mark.parametrize("code", sorted(bad_inputs()))
def test_flatten_bad_input_returns_code_and_status(client, code):
    r = client.post("/v1/flatten", json=bad_inputs()[code])
    assert r.status_code == 422, r.text
    assert r.headers["content-type"] == PROBLEM
    problem = r.json()
    assert problem["code"] == code
    assert problem["status"] == 422 == STATUS_BY_CODE[code]
    assert problem["type"].endswith(code)
    assert problem["instance"] == "/v1/flatten"
    assert problem["detail"] and "Traceback" not in r.text


def test_flatten_overflowing_number_is_non_finite(client):
    text = '{"vertices": [[0,0,0],[1,0,0],[0,1e999,0]], "faces": [[0,1,2]]}'
    r = client.post("/v1/flatten", content=text,
                    headers={"Content-Type": "application/json"})
    assert (r.status_code, r.json()["code"]) == (422, "non_finite_coordinates")


def test_flatten_file_nan_coordinate_is_non_finite(client):
    obj = b"v 0 0 0\nv 1 0 0\nv 0 nan 0\nf 1 2 3\n"
    r = client.post("/v1/flatten/file", files={"file": ("t.obj", obj)})
    assert (r.status_code, r.json()["code"]) == (422, "non_finite_coordinates")


def test_flatten_file_with_holes_keeps_them(client):
    with open(DATA / "holes.off", "rb") as fh:
        r = client.post("/v1/flatten/file", files={"file": ("holes.off", fh)},
                        data={"relax": "none", "index_base": "1"})
    assert r.status_code == 200, r.text
    body = r.json()
    core = flatten(load_mesh(DATA / "holes.off"), FlattenOptions(relax="none"))
    assert [len(x) for x in body["loops"]] == [136, 36, 28, 28, 28, 32, 16]
    assert body["loops"][0] == (core.loops[0] + 1).tolist()  # the request's index base
    assert body["patches"] is None and body["skipped"] == []
    assert body["metrics"]["flipped_faces"] == 0
    FlattenResponse.model_validate(body)


def _two_patches_and_a_closed_one() -> dict:
    v, f = sheet(4)
    tetra = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float) + 9
    vertices = np.vstack([v, v + [4, 0, 0], tetra])
    faces = np.vstack([f, f + len(v), np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3],
                                                 [0, 3, 2]]) + 2 * len(v)])
    return {"vertices": vertices.tolist(), "faces": faces.tolist(), "relax": "none"}


def test_flatten_several_patches_laid_out_or_bad_one_named(client):
    body = _two_patches_and_a_closed_one()
    r = client.post("/v1/flatten", json=body)
    assert (r.status_code, r.json()["code"]) == (422, "mesh_closed")
    assert r.json()["details"]["patch"] == 3 and "Patch 3 of 3" in r.json()["detail"]
    r = client.post("/v1/flatten", json={**body, "skip_bad_patches": True,
                                          "layout_gap": 0.5})
    assert r.status_code == 200, r.text
    doc = r.json()
    FlattenResponse.model_validate(doc)
    assert [p["patch"] for p in doc["patches"]] == [1, 2]
    assert doc["patches"][1]["faces"] == list(range(18, 36))
    assert doc["skipped"][0]["patch"] == 3 and doc["skipped"][0]["code"] == "mesh_closed"
    assert doc["uv"][-1] == [None, None] and len(doc["uv"]) == 36
    assert len(doc["planar_mesh"]["faces"]) == 36 and doc["method"]["layout_gap"] == 0.5
    one, two = (np.array(p["placement"]["bounds"]) for p in doc["patches"])
    assert one[2] + 0.5 <= two[0] + 1e-9 or two[2] + 0.5 <= one[0] + 1e-9 \
        or one[3] + 0.5 <= two[1] + 1e-9 or two[3] + 0.5 <= one[1] + 1e-9


def test_flatten_nest_reports_the_sheet_or_refuses_sheets_without_nest(client):
    body = {**_two_patches_and_a_closed_one(), "skip_bad_patches": True, "layout_gap": 0.5}
    r = client.post("/v1/flatten", json={**body, "layout": "nest", "sheet_width": 5.0})
    assert r.status_code == 200, r.text
    doc = r.json()
    FlattenResponse.model_validate(doc)
    stock = doc["sheet"]
    assert stock["layout"] == "nest" and stock["width"] == 5.0 and stock["sheets"] == 1
    p = np.array(doc["planar_mesh"]["vertices"])[np.array(doc["planar_mesh"]["faces"])]
    e1, e2 = p[:, 1, :2] - p[:, 0, :2], p[:, 2, :2] - p[:, 0, :2]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    assert stock["pieces_area"] == pytest.approx(area, rel=1e-9)
    assert stock["utilisation"] == pytest.approx(area / (5.0 * stock["length"]))
    assert all(p["placement"]["row"] is None for p in doc["patches"])
    r = client.post("/v1/flatten", json={**body, "sheet_length": 4.0})
    assert (r.status_code, r.json()["code"]) == (422, "invalid_option")
    assert r.json()["details"]["option"] == "sheet_length"


def test_flatten_file_unsupported_format_is_415(client):
    r = client.post("/v1/flatten/file", files={"file": ("mesh.xyz", b"1 2 3\n")})
    assert (r.status_code, r.json()["code"]) == (415, "unsupported_format")


def test_flatten_file_unreadable_is_400(client):
    r = client.post("/v1/flatten/file", files={"file": ("mesh.off", b"OFF\n3 1 0\n0 0\n")})
    assert (r.status_code, r.json()["code"]) == (400, "unreadable_file")


@pytest.mark.parametrize("name, data, detail", [
    ("m.gltf", b'{"asset": {"version": "2.0"}, "buffers": [{"uri": "/etc/passwd", '
     b'"byteLength": 36}]}', "glTF buffer 0 refers to an outside file '/etc/passwd': "
     "embed buffers (GLB or data: URIs)."),
    ("m.obj", b"mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
     "The OBJ file refers to an outside file 'm.mtl' (mtllib): materials are not read; "
     "remove the mtllib line (the geometry needs none)."),
])
@pytest.mark.parametrize("route", ["/v1/flatten/file", "/v1/jobs/file"])
def test_flatten_file_naming_outside_files_is_400_external_reference(client, name, data,
                                                                     detail, route):
    """Answered with what is unsupported (it was "'NoneType' object is not subscriptable");
    a job fails with the same problem."""
    r = client.post(route, files={"file": (name, data)})
    if route == "/v1/jobs/file":
        assert r.status_code == 202, r.text
        job = r.json()["status_url"]
        until(lambda: client.get(job).json()["status"] == "failed", 60, "job failed")
        r = client.get(f"{job}/result")
    assert (r.status_code, r.headers["content-type"]) == (400, PROBLEM)
    problem = r.json()
    assert (problem["code"], problem["detail"], problem["title"]) == (
        "external_reference", detail, "Mesh file refers to outside files")


def test_flatten_file_bad_option_is_invalid_option(client):
    r = client.post("/v1/flatten/file", files={"file": ("m.off", b"OFF\n")},
                    data={"n_v": "many"})
    assert (r.status_code, r.json()["code"]) == (422, "invalid_option")
    assert r.json()["errors"][0]["loc"][:2] == ["body", "n_v"]


def test_flatten_invalid_json_is_400(client):
    r = client.post("/v1/flatten", content=b"{not json",
                    headers={"Content-Type": "application/json"})
    assert (r.status_code, r.json()["code"]) == (400, "invalid_json")


def test_flatten_unknown_field_is_rejected(client):
    r = client.post("/v1/flatten", json={**SURF1_EXAMPLE, "nv": 64})
    assert (r.status_code, r.json()["code"]) == (422, "invalid_request")
    assert r.json()["errors"][0]["loc"] == ["body", "nv"]


def test_flatten_missing_faces_is_invalid_array_shape(client):
    r = client.post("/v1/flatten", json={"vertices": SURF1_EXAMPLE["vertices"]})
    assert (r.status_code, r.json()["code"]) == (422, "invalid_array_shape")


def test_flatten_wrong_content_type_is_415(client):
    r = client.post("/v1/flatten", content=b"v 0 0 0", headers={"Content-Type": "text/plain"})
    assert (r.status_code, r.json()["code"]) == (415, "unsupported_media_type")


def test_flatten_unacceptable_accept_is_406(client):
    r = client.post("/v1/flatten", json=SURF1_EXAMPLE, headers={"Accept": "text/csv"})
    assert (r.status_code, r.json()["code"]) == (406, "not_acceptable")


def test_flatten_limits_body_and_mesh_size():
    vertices, faces = sheet(10)  # 100 vertices, 162 faces
    body = {"vertices": vertices.tolist(), "faces": faces.tolist()}
    with make_client(workers=1, max_body_bytes=2000, max_vertices=99, max_faces=161) as c:
        r = c.post("/v1/flatten", json=body)
        assert (r.status_code, r.json()["code"]) == (413, "body_too_large")
        r = c.post("/v1/flatten", json=SURF1_EXAMPLE)  # small enough
        assert r.status_code == 200
        chunks = (b" " * 500 for _ in range(5))  # no Content-Length: counted as it streams
        r = c.post("/v1/flatten", content=chunks, headers={"Content-Type": "application/json"})
        assert (r.status_code, r.json()["code"]) == (413, "body_too_large")
    with make_client(workers=1, max_vertices=99) as c:
        r = c.post("/v1/flatten", json=body)
        assert (r.status_code, r.json()["code"]) == (413, "mesh_too_large")
        assert r.json()["details"] == {"n_vertices": 100, "limit": 99}
    with make_client(workers=1, max_faces=161) as c:
        r = c.post("/v1/flatten", json=body)
        assert (r.status_code, r.json()["code"]) == (413, "mesh_too_large")


def test_flatten_api_keys_required_when_set():
    with make_client(workers=1, api_keys=["k1", "k2"]) as c:
        r = c.post("/v1/flatten", json=SURF1_EXAMPLE)
        assert (r.status_code, r.json()["code"]) == (401, "unauthorized")
        assert "WWW-Authenticate" in r.headers
        assert c.get("/v1/methods", headers={"X-API-Key": "nope"}).status_code == 401
        assert c.post("/v1/flatten", json=SURF1_EXAMPLE,
                      headers={"X-API-Key": "k2"}).status_code == 200
        assert c.get("/healthz").status_code == 200  # not a /v1 route


def test_flatten_open_without_keys(client):
    assert client.get("/v1/methods").status_code == 200


def test_cors_origins_configurable():
    with make_client(workers=1, cors_origins=["https://cad.example"]) as c:
        r = c.options("/v1/flatten", headers={"Origin": "https://cad.example",
                                              "Access-Control-Request-Method": "POST"})
        assert r.headers["access-control-allow-origin"] == "https://cad.example"
        r = c.options("/v1/flatten", headers={"Origin": "https://other.example",
                                              "Access-Control-Request-Method": "POST"})
        assert "access-control-allow-origin" not in r.headers


def test_unknown_route_is_problem_json(client):
    r = client.get("/v2/nothing")
    assert (r.status_code, r.headers["content-type"]) == (404, PROBLEM)
    assert r.json()["code"] == "not_found"


def test_unexpected_error_is_500_problem_without_traceback():
    from service.deps import get_executor

    class Exploding:
        async def run(self, fn, *args, timeout, small=False):
            raise RuntimeError("secret internals")

    with make_client(workers=1) as c:
        c.app.dependency_overrides[get_executor] = lambda: Exploding()
        r = c.post("/v1/flatten", json=SURF1_EXAMPLE)
    assert (r.status_code, r.headers["content-type"]) == (500, PROBLEM)
    assert r.json()["code"] == "internal_error"
    assert "secret" not in r.text and "Traceback" not in r.text


def test_wrong_method_is_405_problem(client):
    r = client.get("/v1/flatten")
    assert (r.status_code, r.json()["code"]) == (405, "method_not_allowed")


def test_flatten_file_unknown_form_field_is_rejected(client):
    data = (DATA / "nefertiti.off").read_bytes()
    r = client.post("/v1/flatten/file", files={"file": ("n.off", data)}, data={"nv": "64"})
    assert (r.status_code, r.json()["code"]) == (422, "invalid_request")
    assert "nv" in r.json()["detail"]


@pytest.mark.parametrize("file_type", ["stl", "ply"])
def test_flatten_file_stl_and_ply_uploads_match_core(client, file_type):
    from flatten_core.mesh.io import read_arrays

    vertices, faces = sheet(9)
    data = trimesh.Trimesh(vertices, faces, process=False).export(file_type=file_type)
    r = client.post("/v1/flatten/file", files={"file": (f"sheet.{file_type}", data)},
                    data=FULL)
    assert r.status_code == 200, r.text
    core = flatten_arrays(*read_arrays(data, file_type), 0, FlattenOptions(**FULL))
    assert len(r.json()["uv"]) == len(vertices)
    assert r.json()["metrics"]["area_error"] == pytest.approx(core.metrics.area_error,
                                                              rel=1e-12)


def test_flatten_svg_and_png_formats(client):
    r = client.post("/v1/flatten?format=svg", json={**SURF1_EXAMPLE, "units": "mm",
                                                     "seam_allowance": 0.05})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("image/svg+xml")
    assert b"<svg" in r.content
    assert 'filename="pattern.svg"' in r.headers["content-disposition"]
    r = client.post("/v1/flatten", json={**SURF1_EXAMPLE, "image_width": 400,
                                         "image_height": 300}, headers={"Accept": "image/png"})
    assert (r.status_code, r.headers["content-type"]) == (200, "image/png")
    assert r.content[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = int.from_bytes(r.content[16:20], "big"), int.from_bytes(r.content[20:24],
                                                                             "big")
    assert (width, height) == (400, 300)


def test_flatten_file_dxf_has_units_and_outline(client):
    ezdxf = pytest.importorskip("ezdxf")
    with open(DATA / "nefertiti.off", "rb") as fh:
        r = client.post("/v1/flatten/file?format=dxf", files={"file": ("n.off", fh)},
                        data={"units": "mm"})
    assert (r.status_code, r.headers["content-type"]) == (200, "image/vnd.dxf"), r.text
    doc = ezdxf.read(io.StringIO(r.content.decode("utf-8")))
    assert doc.header["$INSUNITS"] == 4  # millimetres
    assert len(doc.modelspace()) > 0


def test_flatten_dxf_aama_has_one_block_per_patch(client):
    ezdxf = pytest.importorskip("ezdxf")
    body = {**_two_patches_and_a_closed_one(), "skip_bad_patches": True, "units": "cm"}
    r = client.post("/v1/flatten?format=dxf-aama", json=body)
    assert (r.status_code, r.headers["content-type"]) == (200, "image/vnd.dxf"), r.text
    assert 'filename="pattern.dxf"' in r.headers["content-disposition"]
    doc = ezdxf.read(io.StringIO(r.content.decode("utf-8")))
    assert doc.header["$INSUNITS"] == 5  # centimetres
    names = sorted(ref.dxf.name for ref in doc.modelspace().query("INSERT"))
    assert names == ["A", "B"]
    for name in names:
        assert {e.dxf.layer for e in doc.blocks[name]} >= {"1", "7"}


def test_flatten_export_option_out_of_range_is_invalid_option(client):
    r = client.post("/v1/flatten?format=png", json={**SURF1_EXAMPLE, "image_width": 10})
    assert (r.status_code, r.json()["code"]) == (422, "invalid_option")
    r = client.post("/v1/flatten", json={**SURF1_EXAMPLE, "units": "furlong"})
    assert (r.status_code, r.json()["code"]) == (422, "invalid_option")


def test_flatten_accept_prefers_exact_media_type(client):
    r = client.post("/v1/flatten", json=SURF1_EXAMPLE,
                    headers={"Accept": "application/json;q=0.5, model/gltf-binary"})
    assert r.headers["content-type"] == "model/gltf-binary"
    r = client.post("/v1/flatten", json=SURF1_EXAMPLE, headers={"Accept": "*/*"})
    assert r.headers["content-type"] == "application/json"


def test_flatten_reports_the_release_like_the_core(client):
    """The default pipeline releases strain: the response carries the core's report."""
    vertices, faces = sheet(8)
    body = {"vertices": vertices.tolist(), "faces": faces.tolist(), **FULL}
    got = client.post("/v1/flatten", json=body).json()
    ref = flatten_arrays(vertices, faces, 0, FlattenOptions(**FULL))
    assert ref.relax is not None
    assert got["relax"] == pytest.approx(ref.relax.summary())
    assert got["auto_tried"] == pytest.approx(ref.auto_tried)
    none = client.post("/v1/flatten", json={**body, "relax": "none"}).json()
    assert none["relax"] is None


def test_flatten_release_stops_in_time_rather_than_504():
    """A release that would outlast the synchronous limit answers 200 with its best pattern
    in time (relax.stop = time_limit, a warning), not 504; a shorter limit of the
    request's own is kept."""
    import orjson

    from tests.service.conftest import make_client
    from tests.service.meshes import sheet

    vertices, faces = sheet(90)
    doc = {"vertices": vertices, "faces": faces, "relax_iterations": 100000,
           "relax_tolerance": 1e-12, **FULL}
    with make_client(compute_timeout_s=2.0) as c:  # the release gets 1.2 s
        r = c.post("/v1/flatten", content=orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY),
                   headers={"Content-Type": "application/json"})
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["relax"]["stop"] == "time_limit"
        assert body["timings_ms"]["relax"] <= 1000 * (0.6 * 2.0 + 2.0)  # the last may end late
        assert any("deadline" in w for w in body["warnings"])
        assert body["reproducible"] is False  # the machine's speed decided where it stopped
        assert body["metrics"]["flipped_faces"] == 0
        doc["relax_time_limit"] = 0.3
        r = c.post("/v1/flatten", content=orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY),
                   headers={"Content-Type": "application/json"})
        assert r.status_code == 200 and r.json()["method"]["relax_time_limit"] == 0.3
        assert r.json()["timings_ms"]["relax"] < 2500
