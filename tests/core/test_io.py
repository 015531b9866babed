"""Loading files without changing their connectivity, and the real meshes of ../shared."""

from __future__ import annotations

import base64
import gzip
import io
import json
import struct

import numpy as np
import pytest
import trimesh

from flatten_core import FlattenOptions, errors, flatten
from flatten_core.mesh.io import file_type_of, load_mesh, read_arrays
from tests.conftest import DATA, shared_mesh
from tests.meshgen import grid_patch

OBJ_WITH_UV_SEAM = b"""# a 2x1 strip whose middle vertices carry two texture coordinates
v 0 0 0
v 1 0 0
v 2 0 0
v 0 1 0
v 1 1 0
v 2 1 0
vt 0 0
vt 0.5 0
vt 0.6 0
vt 1 0
vt 0 1
vt 0.5 1
vt 0.6 1
vt 1 1
vn 0 0 1
f 1/1/1 2/2/1 5/6/1
f 1/1/1 5/6/1 4/5/1
f 2/3/1 3/4/1 6/8/1
f 2/3/1 6/8/1 5/7/1
"""


def test_obj_reads_vertex_indices_only():
    """trimesh splits the seam vertices (8); the file's own connectivity has 6."""
    v, f = read_arrays(OBJ_WITH_UV_SEAM, "obj")
    assert v.shape == (6, 3) and f.shape == (4, 3)
    split = trimesh.load(io.BytesIO(OBJ_WITH_UV_SEAM), file_type="obj", process=False)
    assert len(split.vertices) > 6
    assert load_mesh(io.BytesIO(OBJ_WITH_UV_SEAM), "obj").n_vertices == 6


def test_obj_quads_and_negative_indices():
    text = b"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf -4 -3 -2 -1\n"
    v, f = read_arrays(text, "obj")
    np.testing.assert_array_equal(f, [[0, 1, 2], [0, 2, 3]])


def test_off_header_on_one_line_with_comments():
    text = b"OFF 4 2 0\n# comment\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2\n3 0 2 3\n"
    v, f = read_arrays(text, "off")
    assert v.shape == (4, 3) and f.tolist() == [[0, 1, 2], [0, 2, 3]]


def test_off_matches_trimesh_without_processing():
    v, f = read_arrays(DATA / "nefertiti.off")
    t = trimesh.load(DATA / "nefertiti.off", process=False)
    np.testing.assert_allclose(v, t.vertices)
    np.testing.assert_array_equal(f, t.faces)


@pytest.mark.parametrize("file_type", ["ply", "glb", "stl"])
def test_binary_formats_round_trip(file_type):
    v, f = grid_patch(4, 3, height=lambda x, y: 0.2 * x * y)
    data = trimesh.Trimesh(v, f, process=False).export(file_type=file_type)
    mesh = load_mesh(io.BytesIO(data), file_type)
    assert mesh.n_vertices == len(v) and mesh.n_faces == len(f)
    assert mesh.area == pytest.approx(trimesh.Trimesh(v, f).area)


def _gltf_files() -> dict[str, bytes]:
    """A triangle as trimesh writes a glTF: the JSON and its two outside .bin buffers."""
    v = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    return trimesh.Trimesh(v, [[0, 1, 2]], process=False).export(file_type="gltf")


def _opened(monkeypatch) -> list[str]:
    """Every path passed to open() from here on."""
    import builtins

    seen, real = [], builtins.open

    def spy(file, *args, **kwargs):
        seen.append(str(file))
        return real(file, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", spy)
    return seen


def test_gltf_buffers_in_outside_files_are_refused_and_never_opened(tmp_path, monkeypatch):
    """Read by path, with the very .bin files it names beside it (trimesh would find them
    there): refused naming the first, and nothing but the .gltf itself is opened."""
    for name, data in _gltf_files().items():
        (tmp_path / name).write_bytes(data)
    opened = _opened(monkeypatch)
    with pytest.raises(errors.ExternalReference) as info:
        read_arrays(tmp_path / "model.gltf")
    assert info.value.code == "external_reference"
    assert info.value.message == ("glTF buffer 0 refers to an outside file "
                                  "'gltf_buffer_0.bin': embed buffers (GLB or data: URIs).")
    assert info.value.details == {"file_type": "gltf", "reference": "buffer", "index": 0,
                                  "file": "gltf_buffer_0.bin"}
    assert opened == [str(tmp_path / "model.gltf")]


@pytest.mark.parametrize("uri", ["/etc/passwd", "../../etc/passwd", "file:///etc/passwd",
                                 "https://example.com/b.bin", "DATA-not-really.bin"])
def test_gltf_buffer_paths_and_urls_are_refused(monkeypatch, uri):
    files = _gltf_files()
    doc = json.loads(files["model.gltf"])
    doc["buffers"][1]["uri"] = uri
    doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(
        files["gltf_buffer_0.bin"]).decode()
    opened = _opened(monkeypatch)
    with pytest.raises(errors.ExternalReference, match=r"glTF buffer 1 refers to an "
                       r"outside file '.*': embed buffers \(GLB or data: URIs\)"):
        read_arrays(json.dumps(doc).encode(), "gltf")
    assert opened == []


def _embedded(files: dict[str, bytes]) -> dict:
    doc = json.loads(files["model.gltf"])
    for buffer in doc["buffers"]:
        buffer["uri"] = "data:application/octet-stream;base64," + base64.b64encode(
            files[buffer["uri"]]).decode()
    return doc


def test_gltf_with_data_uris_is_read():
    doc = _embedded(_gltf_files())
    v, f = read_arrays(json.dumps(doc).encode(), "gltf")
    np.testing.assert_array_equal(v, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_array_equal(f, [[0, 1, 2]])


def test_gltf_outside_image_is_refused_an_embedded_one_dropped():
    doc = _embedded(_gltf_files())
    doc["images"] = [{"uri": "data:image/png;base64,iVBORw0KGgo="}, {"uri": "texture.png"}]
    with pytest.raises(errors.ExternalReference, match="glTF image 1 refers to an outside "
                       "file 'texture.png': embed images") as info:
        read_arrays(json.dumps(doc).encode(), "gltf")
    assert info.value.details["reference"] == "image"
    doc["images"].pop()
    assert read_arrays(json.dumps(doc).encode(), "gltf")[1].tolist() == [[0, 1, 2]]


def test_gltf_buffer_uris_that_are_not_files_are_unreadable():
    doc = _embedded(_gltf_files())
    doc["buffers"][0]["uri"] = "data:application/octet-stream,%00%01"
    with pytest.raises(errors.UnreadableFile, match="not base64-encoded"):
        read_arrays(json.dumps(doc).encode(), "gltf")
    doc["buffers"][0]["uri"] = 7
    with pytest.raises(errors.UnreadableFile, match="not a string"):
        read_arrays(json.dumps(doc).encode(), "gltf")
    del doc["buffers"][0]["uri"]
    with pytest.raises(errors.UnreadableFile, match="buffer 0 has no uri"):
        read_arrays(json.dumps(doc).encode(), "gltf")


def test_glb_buffer_beside_its_binary_chunk_is_refused():
    """A GLB's first buffer is its BIN chunk (no uri); a second one naming a file is not."""
    v, f = grid_patch(2, 2)
    glb = trimesh.Trimesh(v, f, process=False).export(file_type="glb")
    (length,) = struct.unpack_from("<I", glb, 12)
    doc = json.loads(glb[20:20 + length])
    doc["buffers"].append({"uri": "/etc/passwd", "byteLength": 4})
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    rest = glb[20 + length:]
    out = struct.pack("<4sII", b"glTF", 2, 20 + len(text) + len(rest))
    out += struct.pack("<I4s", len(text), b"JSON") + text + rest
    with pytest.raises(errors.ExternalReference, match="glTF buffer 1 .* '/etc/passwd'"):
        read_arrays(out, "glb")
    assert read_arrays(glb, "glb")[1].shape == (len(f), 3)


def test_gzip_by_magic_bytes(tmp_path):
    path = tmp_path / "patch.off.gz"
    path.write_bytes(gzip.compress((DATA / "nefertiti.off").read_bytes()))
    assert file_type_of(str(path)) == "off"
    assert load_mesh(path).n_faces == 562


def test_unsupported_format():
    with pytest.raises(errors.UnsupportedFormat) as info:
        read_arrays(b"solid", "step")
    assert "obj" in info.value.message and info.value.code == "unsupported_format"


def test_stream_without_file_type():
    with pytest.raises(errors.UnsupportedFormat, match="file type is unknown"):
        read_arrays(io.BytesIO(b"v 0 0 0"))


def test_unreadable_off():
    with pytest.raises(errors.UnreadableFile):
        read_arrays(b"OFF\n3 1 0\n0 0 0\n1 0\n", "off")


def test_unreadable_no_triangles():
    with pytest.raises(errors.UnreadableFile, match="no triangles"):
        read_arrays(b"v 0 0 0\nv 1 0 0\n", "obj")


def test_missing_file(tmp_path):
    with pytest.raises(errors.UnreadableFile, match="Cannot open"):
        read_arrays(tmp_path / "nope.obj")


#: Every mesh of ../shared/data/meshes: None flattens (a disk), else the code it is refused
#: with, and why (see that folder's README).
SHARED = {
    "nefertiti.off": None,
    "hand_lowres.obj": None,
    "three_peaks.off": None,
    "camelhead.off": None,
    "mannequin-devil.off": None,  # needles of 0.026 degrees: kept
    "bull_1.obj": None,  # seam duplicates are not welded
    "mountain.obj": None,
    "face.obj": None,
    "bimba_i.obj": None,
    "igea_neckcut_DERIVED.ply": None,
    "igea_neckcut_loop1_SYNTHETIC.ply.gz": None,
    "decimated-knight.off": "mesh_closed",
    "holes.off": None,  # an outline and six holes
    "lionstatue.obj": "mesh_not_disk",  # genus 3 (also 4 inconsistent edges)
    "toy.obj": "mesh_non_manifold_edge",
    "boeing.off": None,  # unwelded soup: 122 planar patches, several with holes
    "moebius_big.ply": "mesh_non_orientable",
    "48.obj": "duplicate_vertices",  # a zero-length edge (and zero-area faces)
}


#: Options of a mesh that the default initial map does not take flip-free: boeing's long
#: thin planar pieces fold the virtual boundary's annulus; LSCM lays them flat exactly.
OPTIONS = {"boeing.off": FlattenOptions(method="lscm", relax="none")}


@pytest.mark.parametrize("name", sorted(SHARED))
def test_shared_mesh_flattens_or_is_refused(name):
    path = shared_mesh(name)
    expected = SHARED[name]
    if expected is None:
        result = flatten(load_mesh(path), OPTIONS.get(name, FlattenOptions(relax="none")))
        assert result.metrics.flipped_faces == 0
        assert np.isfinite(result.uv).all()
    else:
        with pytest.raises(errors.MeshError) as info:
            load_mesh(path)
        assert info.value.code == expected, info.value.message


def test_local_copies_match_their_classification():
    """The copies in tests/data stand in for ../shared when it is absent."""
    for name in ["nefertiti.off", "hand_lowres.obj", "three_peaks.off"]:
        assert flatten(load_mesh(DATA / name)).metrics.flipped_faces == 0
    holes = load_mesh(DATA / "holes.off")
    assert [len(x) for x in holes.loops] == [136, 36, 28, 28, 28, 32, 16]  # by 3D length
    assert flatten(holes, FlattenOptions(relax="none")).metrics.flipped_faces == 0
    boeing = load_mesh(DATA / "boeing.off")
    assert boeing.n_patches == 122
    assert flatten(boeing, OPTIONS["boeing.off"]).metrics.area_error < 1e-9


def test_repair_on_48_obj():
    """48.obj after repair: its zero-length edge merged, the two faces on it dropped, and
    then it is a disk that flattens."""
    mesh = load_mesh(shared_mesh("48.obj"), repair=True)
    assert mesh.repairs == (
        "merged 1 vertices joined by zero-length edges into their neighbours",
        "dropped 2 degenerate faces (zero area or a repeated vertex)",
    )
    assert (mesh.n_vertices, mesh.n_faces) == (24509, 48853)
    assert flatten(mesh).metrics.flipped_faces == 0
