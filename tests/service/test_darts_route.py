"""max_strain, darts and grain through the API: the answer's planar mesh, darts and jobs."""

from __future__ import annotations

import numpy as np
import orjson
import pytest

from flatten_core import FlattenOptions, Mesh, document, flatten, shapes
from flatten_core.export.options import ExportOptions
from service import work
from service.schemas import FlattenResponse

CAP = shapes.sphere_cap(n=16, half_angle=1.0)


@pytest.fixture(scope="module")
def darts_body(client):
    vertices, faces = CAP
    r = client.post("/v1/flatten", json={"vertices": vertices.tolist(),
                                          "faces": (faces + 1).tolist(), "index_base": 1,
                                          "max_strain": 0.05, "darts": "auto"})
    assert r.status_code == 200, r.text
    return r.json()


def test_flatten_with_darts_answers_the_cut_pattern(darts_body):
    body = darts_body
    FlattenResponse.model_validate(body)
    vertices, faces = CAP
    assert body["metrics"]["max_strain"] == 0.05 and body["metrics"]["limit_met"] is True
    planar = body["planar_mesh"]
    source = np.array(planar["source_vertex"]) - 1  # counted from index_base
    pv = np.array(planar["vertices"])[:, :2]
    pf = np.array(planar["faces"]) - 1
    assert len(source) == len(pv) > len(vertices)
    np.testing.assert_array_equal(source[pf], faces)  # same faces, split vertices
    # strain measured from the answer alone is within the limit
    e = np.concatenate([pf[:, [0, 1]], pf[:, [1, 2]], pf[:, [2, 0]]])
    l3 = np.linalg.norm(vertices[source[e[:, 0]]] - vertices[source[e[:, 1]]], axis=1)
    l2 = np.linalg.norm(pv[e[:, 0]] - pv[e[:, 1]], axis=1)
    assert (np.abs(l2 - l3) / l3).max() <= 0.05
    # uv: one row per input vertex, its first planar copy
    np.testing.assert_array_equal(np.array(body["uv"]), pv[: len(vertices)])
    darts = body["darts"]
    assert darts["stop"] == "limit_met" and darts["count"] == len(darts["items"]) >= 1
    loop = Mesh.from_arrays(vertices, faces).boundary_loop
    for item in darts["items"]:
        ids = np.array(item["vertices"]) - 1
        assert ids[0] in loop and not np.isin(ids[1:], loop).any()
        sides = np.array(item["sides"])
        assert sides.shape == (2, len(ids), 2)
        np.testing.assert_allclose(sides[0, -1], sides[1, -1])  # one tip


def test_flatten_without_darts_has_null_source_vertex(client):
    vertices, faces = CAP
    r = client.post("/v1/flatten", json={"vertices": vertices.tolist(),
                                          "faces": faces.tolist(), "max_strain": 5.0,
                                          "darts": 3, "relax": "none"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["darts"] is None and body["planar_mesh"]["source_vertex"] is None
    assert body["metrics"]["limit_met"] is True


@pytest.mark.parametrize("bad, option", [
    ({"darts": "auto"}, "darts"), ({"max_strain": 0}, "max_strain"),
    ({"max_strain": -1}, "max_strain"), ({"darts": 0, "max_strain": 0.1}, "darts"),
    ({"darts": "lots", "max_strain": 0.1}, "darts"), ({"grain": [0, 0, 0]}, "grain"),
    ({"grain": [1.5, 2]}, "grain"), ({"grain": [1, 2, 3, 4]}, "grain"),
])
def test_flatten_bad_limit_options_are_invalid_option(client, bad, option):
    vertices, faces = CAP
    r = client.post("/v1/flatten", json={"vertices": vertices.tolist(),
                                          "faces": faces.tolist(), **bad})
    assert (r.status_code, r.json()["code"]) == (422, "invalid_option"), r.text
    assert option in r.json()["detail"]


def test_flatten_file_takes_max_strain_darts_and_grain_fields(client):
    vertices, faces = CAP
    lines = [f"v {x} {y} {z}" for x, y, z in vertices] + [
        f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    r = client.post("/v1/flatten/file",
                    files={"file": ("cap.obj", "\n".join(lines).encode())},
                    data={"max_strain": "0.3", "darts": "2", "grain": "0, 5",
                          "relax": "none"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["method"]["grain"] == [0, 5] and body["grain_turn"] is not None
    assert body["metrics"]["max_strain"] == 0.3
    core = flatten(Mesh.from_arrays(vertices, faces),
                   FlattenOptions(max_strain=0.3, darts=2, grain=(0, 5), relax="none"))
    np.testing.assert_allclose(np.array(body["uv"]), core.uv, atol=1e-9)


def test_job_result_keeps_the_darts():
    vertices, faces = CAP
    result = flatten(Mesh.from_arrays(vertices, faces),
                     FlattenOptions(max_strain=0.05, darts="auto"))
    assert result.cut is not None
    stored = work.pack_result(result, 1, ExportOptions(), {})
    back, index_base, _, _ = work.unpack_result(stored)
    assert index_base == 1
    want = orjson.loads(document.encode(result, 1))
    got = orjson.loads(document.encode(back, 1))
    want.pop("timings_ms"), got.pop("timings_ms")
    assert got == want


def test_darts_description_names_the_auto_cap():
    from flatten_core.cutting.darts import AUTO_DARTS
    from service.schemas import option_descriptions

    assert f"`auto`: at most {AUTO_DARTS})" in option_descriptions()["darts"]


def test_job_result_keeps_every_patchs_darts():
    """Two deep caps as one mesh: a job's stored result answers what the core did."""
    parts = [shapes.sphere_cap(n=12, half_angle=1.1), shapes.sphere_cap(n=10, half_angle=1.2)]
    vertices = np.vstack([parts[0][0], parts[1][0] + [6.0, 0.0, 0.0]])
    faces = np.vstack([parts[0][1], parts[1][1] + len(parts[0][0])])
    result = flatten(Mesh.from_arrays(vertices, faces),
                     FlattenOptions(max_strain=0.05, darts="auto"))
    assert result.cut is not None and len(result.patches) == 2
    back, _, _, _ = work.unpack_result(work.pack_result(result, 1, ExportOptions(), {}))
    want = orjson.loads(document.encode(result, 1))
    got = orjson.loads(document.encode(back, 1))
    want.pop("timings_ms"), got.pop("timings_ms")
    assert got == want


SADDLE = shapes.saddle(n=12, curvature=0.8)


def test_flatten_in_pieces_answers_the_pieces_and_their_seams(client):
    vertices, faces = SADDLE
    r = client.post("/v1/flatten", json={"vertices": vertices.tolist(),
                                          "faces": (faces + 1).tolist(), "index_base": 1,
                                          "max_strain": 0.05, "max_pieces": 8})
    assert r.status_code == 200, r.text
    body = r.json()
    FlattenResponse.model_validate(body)
    cut = body["darts"]
    assert body["metrics"]["limit_met"] and cut["stop"] == "limit_met"
    assert cut["pieces"] == len(body["patches"]) >= 2 and cut["count"] == 0
    seams = np.array(cut["seams"]) - 1
    planar = body["planar_mesh"]
    assert len(seams) and seams.min() >= 0 and seams.max() < len(planar["vertices"])
    source = np.array(planar["source_vertex"])
    assert len(source) > len(vertices)  # seam vertices have a copy in each other piece
    own = source[source > 0] - 1
    assert np.isin(seams[seams < len(vertices)], own[len(vertices):]).any()
    # every planar vertex lies on an input face (this saddle's one seam runs straight
    # along edges already: no point is added)
    face = np.array(planar["source_face"]) - 1
    weights = np.array(planar["source_barycentric"])
    assert np.allclose(weights.sum(axis=1), 1.0)
    points = np.einsum("kc,kcd->kd", weights, vertices[faces[face]])
    assert np.allclose(points[source > 0], vertices[source[source > 0] - 1])
    # each seam listed with both sides' 2D lengths, matched, and notched on both sides
    assert cut["joins"] and cut["seam_tolerance"] == 0.005
    for join in cut["joins"]:
        assert min(join["vertices"]) >= 1 and len(join["side_lengths"]) == 2
        assert join["within_tolerance"] and join["mismatch"] <= 0.005
    labels = [n["label"] for n in cut["notches"]]
    assert labels and all(labels.count(f"{chr(64 + p)}{n['number']}") == 1
                          for n, p in ((n, n["piece"]) for n in cut["notches"]))


def test_flatten_in_pieces_refuses_max_pieces_without_a_limit(client):
    vertices, faces = SADDLE
    r = client.post("/v1/flatten", json={"vertices": vertices.tolist(),
                                          "faces": faces.tolist(), "max_pieces": 4})
    assert r.status_code == 422
    assert "max_pieces" in r.text


def test_job_result_keeps_the_pieces():
    vertices, faces = SADDLE
    result = flatten(Mesh.from_arrays(vertices, faces),
                     FlattenOptions(max_strain=0.05, max_pieces=8))
    assert result.cut.pieces >= 2
    stored = work.pack_result(result, 0, ExportOptions(), {})
    back, _, _, _ = work.unpack_result(stored)
    assert back.cut.pieces == result.cut.pieces
    assert np.array_equal(back.cut.seams, result.cut.seams)
    want = orjson.loads(document.encode(result, 0))
    got = orjson.loads(document.encode(back, 0))
    want.pop("timings_ms"), got.pop("timings_ms")
    assert got == want


def test_job_result_keeps_the_points_smooth_seams_added():
    """A hemisphere in gores: its seams split faces; the stored result gives the same
    document, the added points and their input faces included."""
    mesh = Mesh.from_arrays(*shapes.sphere_cap(n=24, half_angle=np.pi / 2))
    result = flatten(mesh, FlattenOptions(max_strain=0.10, max_pieces=8))
    assert (result.cut.source_vertex < 0).any()
    stored = work.pack_result(result, 1, ExportOptions(), {})
    back, _, _, _ = work.unpack_result(stored)
    np.testing.assert_array_equal(back.cut.mesh.vertices, result.cut.mesh.vertices)
    want = orjson.loads(document.encode(result, 1))
    got = orjson.loads(document.encode(back, 1))
    want.pop("timings_ms"), got.pop("timings_ms")
    assert got == want
