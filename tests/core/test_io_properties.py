"""Property: a corrupted mesh file of any format reads to arrays or raises a FlattenError
with a code (unreadable_file, mesh_too_large, ...): never another exception."""

from __future__ import annotations

import gzip
import io

import numpy as np
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flatten_core import errors
from flatten_core.mesh import Mesh
from flatten_core.mesh.io import SizeLimits, read_arrays
from tests.meshgen import grid_patch


def _files() -> dict[str, tuple[str, bytes]]:
    """One valid file per format (and a gzip), keyed by a label."""
    v, f = grid_patch(3, 2, height=lambda x, y: 0.1 * x)
    mesh = trimesh.Trimesh(v, f, process=False)
    out = {}
    for label, file_type, kwargs in [("obj", "obj", {}), ("off", "off", {}),
                                     ("ply", "ply", {}), ("ply_ascii", "ply",
                                                          {"encoding": "ascii"}),
                                     ("stl", "stl", {}), ("stl_ascii", "stl_ascii", {}),
                                     ("glb", "glb", {}), ("gltf", "gltf", {})]:
        data = mesh.export(file_type=file_type, **kwargs)
        if isinstance(data, dict):  # gltf: the JSON with its buffer as a data URI
            data = trimesh.exchange.gltf.export_gltf(mesh, embed_buffers=True)["model.gltf"]
        data = data.encode() if isinstance(data, str) else data
        out[label] = (file_type.split("_")[0], data)
    out["off_gz"] = ("off", gzip.compress(out["off"][1]))
    return out


FILES = _files()


@st.composite
def corrupted(draw):
    """A valid file with one to three edits: truncation, byte changes, insertions, a
    repeated or deleted slice, or digits replaced."""
    label = draw(st.sampled_from(sorted(FILES)))
    file_type, data = FILES[label]
    data = bytearray(data)
    for _ in range(draw(st.integers(1, 3))):
        n = len(data)
        at = draw(st.integers(0, max(n - 1, 0)))
        edit = draw(st.sampled_from(["truncate", "flip", "insert", "repeat", "delete",
                                     "digits"]))
        if edit == "truncate":
            del data[at:]
        elif edit == "flip" and n:
            data[at] = draw(st.integers(0, 255))
        elif edit == "insert":
            data[at:at] = draw(st.binary(min_size=1, max_size=16))
        elif edit == "repeat":
            data[at:at] = data[at:at + draw(st.integers(1, 64))] * draw(st.integers(1, 4))
        elif edit == "delete":
            del data[at:at + draw(st.integers(1, 32))]
        elif edit == "digits":
            text = draw(st.sampled_from([b"-1", b"99999999999999999999", b"1e999", b"nan",
                                         b"0", b"4294967295", b"-2147483648", b"1.5"]))
            data[at:at + 1] = text
    return file_type, bytes(data)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(corrupted())
def test_corrupted_files_read_or_raise_a_flatten_error(case):
    file_type, data = case
    limits = SizeLimits(max_bytes=1 << 20, max_vertices=10_000, max_faces=20_000)
    try:
        vertices, faces = read_arrays(io.BytesIO(data), file_type, limits)
    except errors.FlattenError as exc:
        assert exc.code in errors.ERROR_CLASSES and exc.message
        return
    assert vertices.dtype == np.float64 and vertices.ndim == 2 and vertices.shape[1] == 3
    assert faces.dtype == np.int64 and faces.ndim == 2 and faces.shape[1] == 3
    assert len(vertices) <= 10_000 and len(faces) <= 20_000
    try:
        Mesh.from_arrays(vertices, faces)
    except errors.MeshError as exc:  # whatever the file now holds, it is named
        assert exc.code in errors.ERROR_CLASSES
