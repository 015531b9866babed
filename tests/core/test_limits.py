"""Size limits apply before their cost: gzip inflation stops at the byte limit, declared
and held vertex/face counts are refused before arrays exist; coordinates that break the
arithmetic are refused with their own codes."""

from __future__ import annotations

import gzip
import json
import struct
import subprocess
import sys
import zlib

import numpy as np
import pytest
import trimesh

from flatten_core import errors
from flatten_core.constants import TOL
from flatten_core.mesh import Mesh
from flatten_core.mesh.io import SizeLimits, inflate, read_arrays
from tests.conftest import ROOT
from tests.meshgen import grid_patch

MiB = 1 << 20


def gzip_bomb(inflated: int, piece: int = MiB) -> bytes:
    """A valid gzip stream of ``inflated`` zero bytes (a multiple of ``piece``), about a
    thousandth of that size, made without compressing them all: after a full flush the
    deflate block of ``piece`` zeros is the same every time."""
    comp = zlib.compressobj(9, zlib.DEFLATED, -15)
    block = comp.compress(bytes(piece)) + comp.flush(zlib.Z_FULL_FLUSH)
    crc, zero = 0, bytes(piece)
    for _ in range(inflated // piece):
        crc = zlib.crc32(zero, crc)
    head = b"\x1f\x8b\x08\x00\x00\x00\x00\x00\x02\xff"
    tail = b"\x03\x00" + struct.pack("<II", crc, inflated & 0xFFFFFFFF)
    return head + block * (inflated // piece) + tail


def test_gzip_bomb_helper_is_a_valid_stream():
    assert gzip.decompress(gzip_bomb(4 * MiB)) == bytes(4 * MiB)


def test_inflate_stops_at_the_limit():
    data = gzip_bomb(64 * MiB)
    assert len(data) < 100_000
    assert inflate(data, 64 * MiB) == bytes(64 * MiB)
    with pytest.raises(errors.FileTooLarge) as info:
        inflate(data, 64 * MiB - 1)
    assert info.value.code == "file_too_large" and info.value.details["limit"] == 64 * MiB - 1


def test_inflate_reads_every_member_and_refuses_truncation():
    text = b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"
    two = gzip.compress(text[:20]) + gzip.compress(text[20:])
    assert read_arrays(two, "off")[1].tolist() == [[0, 1, 2]]
    with pytest.raises(errors.UnreadableFile, match="ends early"):
        inflate(gzip.compress(text)[:-12])
    with pytest.raises(errors.UnreadableFile, match="corrupt"):
        inflate(b"\x1f\x8b\x08\x00" + b"\xff" * 40)


def test_plain_file_over_the_byte_limit():
    with pytest.raises(errors.FileTooLarge):
        read_arrays(b"v 0 0 0\n" * 100, "obj", SizeLimits(max_bytes=799))
    read_arrays(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "obj", SizeLimits(max_bytes=32))


_RSS_SCRIPT = """
import resource, sys
sys.path.insert(0, {root!r})
from tests.core.test_limits import gzip_bomb
from flatten_core import errors
from flatten_core.mesh.io import SizeLimits, read_arrays
bomb = gzip_bomb({inflated})
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
try:
    read_arrays(bomb, "off", SizeLimits(max_bytes={limit}))
except errors.FileTooLarge:
    grown = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
    print(len(bomb), grown * 1024)
"""


def test_gzip_bomb_is_refused_with_bounded_memory():
    """512 MiB of zeros in 0.5 MB of gzip, a 16 MiB limit: the reader grows by about
    the limit (inflated pieces and their join), not by the bomb."""
    script = _RSS_SCRIPT.format(root=str(ROOT), inflated=512 * MiB, limit=16 * MiB)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=120, check=True).stdout.split()
    size, grown = int(out[0]), int(out[1])
    assert size < 600_000
    assert grown < 80 * MiB, grown


def _ply_header(n_v: int, n_f: int, fmt: str = "binary_little_endian") -> bytes:
    return (f"ply\nformat {fmt} 1.0\nelement vertex {n_v}\nproperty float x\n"
            f"property float y\nproperty float z\nelement face {n_f}\n"
            "property list uchar int vertex_indices\nend_header\n").encode()


@pytest.mark.parametrize("data, file_type, key", [
    (_ply_header(10 ** 12, 1), "ply", "n_vertices"),
    (_ply_header(3, 10 ** 12, "ascii"), "ply", "n_faces"),
    (b"OFF\n1000000000000 1 0\n", "off", "n_vertices"),
    (b"OFF\n3 999999999999 0\n0 0 0\n", "off", "n_faces"),
])
def test_declared_counts_are_refused_before_reading(data, file_type, key):
    """The header alone is enough: the bodies here are empty or far too short."""
    with pytest.raises(errors.MeshTooLarge, match="declares") as info:
        read_arrays(data, file_type, SizeLimits(max_vertices=1000, max_faces=2000))
    assert info.value.code == "mesh_too_large"
    assert key in info.value.details and info.value.details["limit"] in (1000, 2000)


def test_obj_counts_held_are_refused_before_arrays():
    lines = b"v 0 0 0\n" * 1001 + b"f 1 2 3\n"
    with pytest.raises(errors.MeshTooLarge, match="holds 1001 vertices"):
        read_arrays(lines, "obj", SizeLimits(max_vertices=1000))
    big_polygon = b"v 0 0 0\n" * 600 + b"f " + " ".join(map(str, range(1, 601))).encode()
    with pytest.raises(errors.MeshTooLarge, match="holds 598 faces"):
        read_arrays(big_polygon, "obj", SizeLimits(max_faces=597))
    assert read_arrays(big_polygon, "obj", SizeLimits(max_faces=598))[1].shape == (598, 3)


def test_binary_ply_and_stl_counts():
    v, f = grid_patch(4, 4)
    mesh = trimesh.Trimesh(v, f, process=False)
    limits = SizeLimits(max_vertices=len(v), max_faces=len(f) - 1)
    for file_type in ("ply", "stl"):
        data = mesh.export(file_type=file_type)
        with pytest.raises(errors.MeshTooLarge):
            read_arrays(data, file_type, limits)
        read_arrays(data, file_type, SizeLimits(max_vertices=len(v), max_faces=len(f)))
    text = mesh.export(file_type="stl_ascii").encode()
    with pytest.raises(errors.MeshTooLarge):
        read_arrays(text, "stl", limits)


def test_gltf_counts_include_instances():
    """A GLB whose nodes instance one mesh k times holds k copies once loaded."""
    v, f = grid_patch(3, 3)
    glb = trimesh.Trimesh(v, f, process=False).export(file_type="glb")
    length = struct.unpack_from("<I", glb, 12)[0]
    doc = json.loads(glb[20:20 + length])
    doc["nodes"] = [{"mesh": 0}] * 50
    doc["scenes"] = [{"nodes": list(range(50))}]
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    rest = glb[20 + length:]
    bomb = (struct.pack("<4sII", b"glTF", 2, 20 + len(text) + len(rest))
            + struct.pack("<I4s", len(text), b"JSON") + text + rest)
    with pytest.raises(errors.MeshTooLarge, match="declares 800 vertices"):
        read_arrays(bomb, "glb", SizeLimits(max_vertices=799))
    assert read_arrays(glb, "glb", SizeLimits(max_vertices=16, max_faces=18))[1].shape == (18, 3)


# -- numbers that break the arithmetic -------------------------------------------------

def _sheet():
    return grid_patch(4, 4, height=lambda x, y: 0.2 * x * y)


@pytest.mark.parametrize("scale, code", [
    (1e31, "coordinates_out_of_range"),   # squares of cross products overflow
    (1e200, "coordinates_out_of_range"),  # was duplicate_vertices (inf edge limit)
    (1e-31, "coordinates_out_of_range"),  # areas underflow
    (1e-100, "coordinates_out_of_range"),  # was degenerate_faces
    (1e-200, "coordinates_out_of_range"),  # squared extents underflow too
])
def test_coordinates_out_of_range(scale, code):
    v, f = _sheet()
    with pytest.raises(errors.MeshError) as info:
        Mesh.from_arrays(v * scale, f)
    assert info.value.code == code, info.value.message


def test_coordinates_within_range_are_kept():
    v, f = _sheet()
    for scale in (TOL.max_coordinate / 2, 1e-29):
        assert Mesh.from_arrays(v * scale, f).n_faces == len(f)


def test_far_from_origin_is_imprecise_not_duplicate():
    v, f = _sheet()  # 1.5 across
    Mesh.from_arrays(v + 1e8, f)  # 9 digits of its size left: kept
    with pytest.raises(errors.CoordinatesImprecise) as info:
        Mesh.from_arrays(v + 1e15, f)  # its corners rounded to eighths
    assert info.value.code == "coordinates_imprecise"
    assert "near the origin" in info.value.message


def test_non_finite_anywhere_is_non_finite():
    v, f = _sheet()
    for bad in (np.nan, np.inf, -np.inf):
        w = v.copy()
        w[3, 2] = bad
        with pytest.raises(errors.NonFiniteCoordinates):
            Mesh.from_arrays(w, f)
    with pytest.raises(errors.InvalidArrayShape):
        Mesh.from_arrays(v, np.where(f == 0, np.nan, f))
