"""The GLB writer: a valid glTF 2.0 binary whose attributes are the arrays given."""

from __future__ import annotations

import io
import json
import struct

import numpy as np
import pytest
import trimesh

from flatten_core import Mesh, flatten
from flatten_core.export import distortion_colors, flatten_result_glb, write_glb


def _chunks(glb: bytes) -> tuple[dict, bytes]:
    magic, version, length = struct.unpack_from("<III", glb, 0)
    assert (magic, version, length) == (0x46546C67, 2, len(glb))
    json_len, json_type = struct.unpack_from("<II", glb, 12)
    assert json_type == 0x4E4F534A and json_len % 4 == 0
    doc = json.loads(glb[20:20 + json_len])
    bin_len, bin_type = struct.unpack_from("<II", glb, 20 + json_len)
    assert bin_type == 0x004E4942 and bin_len % 4 == 0
    return doc, glb[28 + json_len:28 + json_len + bin_len]


def _accessor(doc: dict, binary: bytes, index: int) -> np.ndarray:
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = {5126: np.float32, 5125: np.uint32}[acc["componentType"]]
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[acc["type"]]
    data = np.frombuffer(binary, dtype=dtype, count=acc["count"] * width,
                         offset=view["byteOffset"])
    return data.reshape(acc["count"], width)


def test_write_glb_stores_positions_uv_and_indices(surf1):
    vertices, faces = surf1
    faces = faces - 1
    uv = vertices[:, :2] * 2.0 - 0.3
    glb = write_glb(vertices, faces, uv)
    doc, binary = _chunks(glb)
    assert doc["asset"]["version"] == "2.0"
    assert [n["name"] for n in doc["nodes"]] == ["surface", "pattern"]
    surface, pattern = (m["primitives"][0] for m in doc["meshes"])
    np.testing.assert_allclose(_accessor(doc, binary, surface["attributes"]["POSITION"]),
                               vertices, atol=1e-7)
    planar = _accessor(doc, binary, pattern["attributes"]["POSITION"])
    np.testing.assert_allclose(planar, np.column_stack([uv, np.zeros(7)]), atol=1e-7)
    tex = _accessor(doc, binary, surface["attributes"]["TEXCOORD_0"])
    np.testing.assert_allclose(tex, np.column_stack([uv[:, 0], 1 - uv[:, 1]]), atol=1e-6)
    np.testing.assert_array_equal(_accessor(doc, binary, surface["indices"]).reshape(-1, 3),
                                  faces)
    pos = doc["accessors"][surface["attributes"]["POSITION"]]
    np.testing.assert_allclose(pos["min"], vertices.min(axis=0), atol=1e-7)
    np.testing.assert_allclose(pos["max"], vertices.max(axis=0), atol=1e-7)
    assert doc["nodes"][1]["translation"][0] > vertices[:, 0].max() - uv[:, 0].min()


def test_write_glb_loads_in_trimesh_with_uvs(surf1):
    vertices, faces = surf1
    uv = np.random.default_rng(1).normal(size=(7, 2))
    scene = trimesh.load(io.BytesIO(write_glb(vertices, faces - 1, uv)), file_type="glb",
                         process=False)
    np.testing.assert_allclose(scene.geometry["surface"].visual.uv, uv, atol=1e-6)
    np.testing.assert_array_equal(scene.geometry["pattern"].faces, faces - 1)


def test_write_glb_rejects_mismatched_arrays(surf1):
    vertices, faces = surf1
    with pytest.raises(ValueError):
        write_glb(vertices, faces - 1, np.zeros((6, 2)))
    with pytest.raises(ValueError):
        write_glb(vertices, faces, np.zeros((7, 2)))  # 1-based: 7 is out of range


def test_distortion_colors_white_exact_red_stretched_blue_shrunk():
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 0, 0], [6, 0, 0], [5, 1, 0.0]])
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    exact = distortion_colors(vertices, faces, np.array([1.0, 1.0]))
    np.testing.assert_allclose(exact, 1.0)
    colors = distortion_colors(vertices, faces, np.array([2.0, 0.5]))
    assert colors.shape == (6, 4) and colors.dtype == np.float32
    red, blue = colors[0], colors[3]
    assert red[0] > 0.8 and red[2] < 0.2
    assert blue[2] > 0.8 and blue[0] < 0.2
    half = distortion_colors(vertices, faces, np.array([np.sqrt(2.0), 0.0]))
    assert 0.2 < half[0, 1] < 0.8  # halfway to red
    np.testing.assert_allclose(half[3], colors[3])  # a collapsed face is fully shrunk


def test_flatten_result_glb_colours_follow_area_ratio(surf1):
    vertices, faces = surf1
    result = flatten(Mesh.from_arrays(vertices, faces, index_base=1))
    doc, binary = _chunks(flatten_result_glb(result))
    prim = doc["meshes"][0]["primitives"][0]
    colors = _accessor(doc, binary, prim["attributes"]["COLOR_0"])
    expected = distortion_colors(result.mesh.vertices, result.mesh.faces,
                                 result.metrics.face_area_ratio)
    np.testing.assert_array_equal(colors, expected)
    assert prim["material"] == 0
