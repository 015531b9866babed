"""The OBJ, OFF and PLY readers: what every variant of each format means, against trimesh
and hand-written expectations, and refusals of files that do not mean a mesh."""

from __future__ import annotations

import io
import struct

import numpy as np
import pytest
import trimesh

from flatten_core import errors
from flatten_core.mesh.io import read_arrays
from tests.meshgen import grid_patch

QUAD = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)


def _mesh(seed: int = 0):
    v, f = grid_patch(7, 5, height=lambda x, y: 0.3 * x * y)
    v = v + np.random.default_rng(seed).normal(0, 1e-3, v.shape)  # all 17 digits used
    return v, f


@pytest.mark.parametrize("file_type, encoding", [("ply", "binary"), ("ply", "ascii"),
                                                 ("obj", None), ("off", None)])
def test_readers_match_trimesh_exports(file_type, encoding):
    v, f = _mesh()
    kwargs = {"encoding": encoding} if encoding else {}
    data = trimesh.Trimesh(v, f, process=False).export(file_type=file_type, **kwargs)
    data = data.encode() if isinstance(data, str) else data
    got_v, got_f = read_arrays(data, file_type)
    back = trimesh.load(io.BytesIO(data), file_type=file_type, process=False)
    np.testing.assert_array_equal(got_f, f)
    np.testing.assert_array_equal(got_f, back.faces)
    # trimesh writes PLY coordinates as float32 and the others with 8-10 decimals
    np.testing.assert_allclose(got_v, v, rtol=0, atol=1e-7)
    np.testing.assert_allclose(got_v, back.vertices, rtol=0, atol=1e-7)


def test_text_numbers_are_read_exactly():
    """Every double written with repr comes back bit for bit (correctly rounded)."""
    v = np.random.default_rng(3).standard_normal((50, 3)) * 10.0 ** np.arange(-7, 8, 0.3)[:50, None]
    text = "".join(f"v {a!r} {b!r} {c!r}\n" for a, b, c in v.tolist()) + "f 1 2 3\n"
    got, _ = read_arrays(text.encode(), "obj")
    np.testing.assert_array_equal(got, v)


def test_obj_corner_forms_negative_indices_and_other_lines():
    text = (b"# header\r\nusemtl skin\r\nv 0 0 0 1 0 0\r\nv 1 0 0 1 0 0\r\nvt 0 0\r\n"
            b"v 1 1 0\r\nvn 0 0 1\r\nf 1/1/1 2/1/1 3/1/1\r\nv 0 1 0\r\ng side\r\n"
            b"f 1//1 3//1 4//1\r\nf -4/1 -2/1 -1/1\r\nf 1 3 4\r\nl 1 2\r\np 1\r\n"
            b"f 1 2 3 4")  # no newline at the end
    v, f = read_arrays(text, "obj")
    np.testing.assert_array_equal(v, QUAD)
    np.testing.assert_array_equal(f, [[0, 1, 2], [0, 2, 3], [0, 2, 3], [0, 2, 3],
                                      [0, 1, 2], [0, 2, 3]])


@pytest.mark.parametrize("line, key", [(b"mtllib quad.mtl", "mtllib"),
                                       (b"  mtllib\tquad.mtl  \r", "mtllib"),
                                       (b"call quad.mtl", "call")])
def test_obj_naming_an_outside_file_is_refused_and_it_is_never_opened(tmp_path, monkeypatch,
                                                                       line, key):
    """The file it names exists beside it; refused all the same, naming it, unopened."""
    import builtins

    (tmp_path / "quad.mtl").write_bytes(b"newmtl skin\nKd 1 0 0\n")
    (tmp_path / "quad.obj").write_bytes(b"# quad\n" + line + b"\nv 0 0 0\nv 1 0 0\n"
                                        b"v 1 1 0\nv 0 1 0\nusemtl skin\nf 1 2 3 4\n")
    opened, real = [], builtins.open
    monkeypatch.setattr(builtins, "open", lambda f, *a, **k: opened.append(str(f))
                        or real(f, *a, **k))
    with pytest.raises(errors.ExternalReference) as info:
        read_arrays(tmp_path / "quad.obj")
    assert info.value.code == "external_reference"
    assert info.value.message.startswith(
        f"The OBJ file refers to an outside file 'quad.mtl' ({key}): ")
    assert info.value.details == {"file_type": "obj", "reference": key, "file": "quad.mtl"}
    assert opened == [str(tmp_path / "quad.obj")]


@pytest.mark.parametrize("line", [b"# mtllib quad.mtl", b"usemtl mtllib", b"mtllib",
                                  b"g call", b"vmtllib x"])
def test_obj_words_that_only_look_like_a_reference_are_ignored(line):
    text = line + b"\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n"
    assert read_arrays(text, "obj")[1].tolist() == [[0, 1, 2], [0, 2, 3]]


def test_obj_polygons_fan_around_the_first_corner():
    text = b"v 0 0 0\nv 1 0 0\nv 2 1 0\nv 1 2 0\nv 0 1 0\nf 1 2 3 4 5\nf 5 4 2\n"
    _, f = read_arrays(text, "obj")
    np.testing.assert_array_equal(f, [[0, 1, 2], [0, 2, 3], [0, 3, 4], [4, 3, 1]])


@pytest.mark.parametrize("text, match", [
    (b"v 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "fewer than 3"),
    (b"v 0 0 0\nv 1 0 x\nv 0 1 0\nf 1 2 3\n", "not numbers"),
    (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\n", "fewer than 3 corners"),
    (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2.5 3\n", "whole numbers"),
    (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 /2 3\n", "without a vertex index"),
])
def test_obj_refusals(text, match):
    with pytest.raises(errors.UnreadableFile, match=match):
        read_arrays(text, "obj")


def test_off_colours_comments_blank_lines_and_polygons():
    text = (b"COFF\n# made by hand\n\n4 2 5\n0 0 0 255 0 0\n1 0 0 255 0 0 # a comment\n"
            b"\n1 1 0 0 0 255\n0 1 0 0 0 255\n4 0 1 2 3 0.5 0.5 0.5\n3 0 2 3\n")
    v, f = read_arrays(text, "off")
    np.testing.assert_array_equal(v, QUAD)
    np.testing.assert_array_equal(f, [[0, 1, 2], [0, 2, 3], [0, 2, 3]])


@pytest.mark.parametrize("text, match", [
    (b"OFF\n4 2\n0 0 0\n1 0 0\n", "holds fewer"),
    (b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n4 0 1 2\n", "fewer indices"),
    (b"OFF BINARY\n", "binary OFF"),
    (b"OFF\nthree one zero\n", "counts"),
    (b"PLY\n", "OFF header"),
    (b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 two\n", "not numbers"),
])
def test_off_refusals(text, match):
    with pytest.raises(errors.UnreadableFile, match=match):
        read_arrays(text, "off")


def _ply(fmt: str, vertex_props: str, face_props: str, body: bytes, n_v=4, n_f=2) -> bytes:
    head = (f"ply\nformat {fmt} 1.0\ncomment hand made\nelement vertex {n_v}\n{vertex_props}"
            f"element face {n_f}\n{face_props}element edge 1\nproperty int a\nend_header\n")
    return head.encode() + body


def test_ply_ascii_with_other_properties_and_a_quad():
    body = (b"0 0 1 0 0 0\n0 0 1 1 0 0\n0 0 1 1 1 0\n0 0 1 0 1 0\n"
            b"7 4 0 1 2 3\n7 3 0 2 3\n5\n")
    data = _ply("ascii", "property float nx\nproperty float ny\nproperty float nz\n"
                "property double x\nproperty double y\nproperty double z\n",
                "property uchar flags\nproperty list uchar int vertex_indices\n", body)
    v, f = read_arrays(data, "ply")
    np.testing.assert_array_equal(v, QUAD)
    np.testing.assert_array_equal(f, [[0, 1, 2], [0, 2, 3], [0, 2, 3]])


@pytest.mark.parametrize("order", ["<", ">"])
@pytest.mark.parametrize("corners", [[3, 3], [4, 4], [4, 3]])
def test_ply_binary_uniform_and_mixed_polygons(order, corners):
    fmt = "binary_little_endian" if order == "<" else "binary_big_endian"
    body = b"".join(struct.pack(order + "fffB", *p, 9) for p in QUAD)
    polys = {3: [[0, 1, 2], [0, 2, 3]], 4: [[0, 1, 2, 3], [3, 2, 1, 0]]}
    faces = [polys[k][i] for i, k in enumerate(corners)]
    body += b"".join(struct.pack(f"{order}B{len(p)}iH", len(p), *p, 7) for p in faces)
    body += struct.pack(order + "i", 1)  # the edge element, never read
    data = _ply(fmt, "property float x\nproperty float y\nproperty float z\n"
                "property uchar quality\n",
                "property list uchar int vertex_indices\nproperty ushort tag\n", body)
    v, f = read_arrays(data, "ply")
    np.testing.assert_array_equal(v, QUAD)
    fans = [[p[0], p[j], p[j + 1]] for p in faces for j in range(1, len(p) - 1)]
    np.testing.assert_array_equal(f, fans)


@pytest.mark.parametrize("data, match", [
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\n"
     b"property float y\nproperty float z\nelement face 1\n"
     b"property list uchar int vertex_indices\nend_header\n" + b"\0" * 20, "fewer vertex"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nelement face 0\n"
     b"property list uchar int vertex_indices\nend_header\n0\n", "x, y and z"),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
     b"property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
     b"end_header\n0 0 0\n1 0 0\n0 1 0\n4 0 1 2\n", "does not match"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n", "header"),
    (b"ply\nformat xml 1.0\nend_header\n", "unknown format"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\n", "end_header"),
])
def test_ply_refusals(data, match):
    with pytest.raises(errors.UnreadableFile, match=match):
        read_arrays(data, "ply")
