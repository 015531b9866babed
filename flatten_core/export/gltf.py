"""Binary glTF 2.0 (GLB): the surface with its pattern as UVs, and the pattern as a sheet.

The scene has two nodes sharing one set of vertex attributes:

- ``surface``: the 3D mesh, with the planar coordinates as ``TEXCOORD_0`` and the local
  area distortion as ``COLOR_0``;
- ``pattern``: the planar mesh ``(u, v, 0)``, the same faces, UVs and colours, translated
  along +x beside the surface so that a viewer shows both.

``TEXCOORD_0`` holds the planar coordinates in model units (true scale, not normalised to
[0, 1]) written in glTF's convention, whose v axis points down: the file stores
``(u, 1 - v)``, which readers that follow the convention (trimesh, Blender) turn back into
``(u, v)``. Positions, UVs and colours are float32 (the only float type glTF allows for
them); indices are uint32.
"""

from __future__ import annotations

import json
import struct

import numpy as np

from flatten_core.mesh.geometry import triangle_areas

__all__ = ["distortion_colors", "write_glb", "flatten_result_glb"]

_GLB_MAGIC = 0x46546C67  # "glTF"
_CHUNK_JSON = 0x4E4F534A  # "JSON"
_CHUNK_BIN = 0x004E4942  # "BIN\0"
_FLOAT, _UINT32 = 5126, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_TRIANGLES = 4

#: Colours of log2(A'/A) = -1 (half the area), 0 (exact) and +1 (double), linear RGB.
_SHRUNK = np.array([0.10, 0.25, 0.90])
_EXACT = np.array([1.0, 1.0, 1.0])
_STRETCHED = np.array([0.90, 0.10, 0.10])


def distortion_colors(vertices: np.ndarray, faces: np.ndarray,
                      face_area_ratio: np.ndarray, saturate: float = 1.0) -> np.ndarray:
    """Per-vertex RGBA colours of the area distortion, for a viewer.

    Each vertex takes the 3D-area-weighted mean of ``log2(A'_t / A_t)`` over its faces
    (see :func:`flatten_core.metrics.face_area_ratio`); white is exact, red stretched and
    blue shrunk, saturated at ``+-saturate`` (1: double or half the area).

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64, 0-based
    face_area_ratio : (m,) float64
        A'/A per face; non-positive or non-finite ratios (collapsed faces) count as the
        most shrunk.
    saturate : float
        |log2 ratio| at which the colour is full.

    Returns
    -------
    (n, 4) float32
        Linear RGB in [0, 1] and alpha 1.
    """
    faces = np.asarray(faces, dtype=np.int64)
    ratio = np.asarray(face_area_ratio, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        log_ratio = np.log2(ratio)
    log_ratio = np.where(np.isfinite(log_ratio), log_ratio, -saturate)
    area = triangle_areas(vertices, faces)
    n = len(vertices)
    weight = np.bincount(faces.reshape(-1), weights=np.repeat(area, 3), minlength=n)
    total = np.bincount(faces.reshape(-1), weights=np.repeat(area * log_ratio, 3),
                        minlength=n)
    with np.errstate(divide="ignore", invalid="ignore"):
        mean = np.where(weight > 0, total / weight, 0.0)
    t = np.clip(mean / saturate, -1.0, 1.0)[:, None]
    rgb = np.where(t >= 0, _EXACT + t * (_STRETCHED - _EXACT), _EXACT - t * (_SHRUNK - _EXACT))
    return np.column_stack([rgb, np.ones(n)]).astype(np.float32)


class _Buffer:
    """The binary chunk and its accessors, each view 4-byte aligned."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.size = 0
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def add(self, data: np.ndarray, kind: str, component: int, target: int,
            bounds: bool = False) -> int:
        raw = np.ascontiguousarray(data).tobytes()
        self.views.append({"buffer": 0, "byteOffset": self.size, "byteLength": len(raw),
                           "target": target})
        pad = (-len(raw)) % 4
        self.parts.append(raw + b"\x00" * pad)
        self.size += len(raw) + pad
        acc = {"bufferView": len(self.views) - 1, "componentType": component,
               "count": int(data.shape[0]) if kind != "SCALAR" else int(data.size),
               "type": kind}
        if bounds:
            acc["min"] = [float(x) for x in data.min(axis=0)]
            acc["max"] = [float(x) for x in data.max(axis=0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1


def write_glb(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray,
              colors: np.ndarray | None = None, gap: float = 0.1) -> bytes:
    """A GLB holding the surface (UVs as ``TEXCOORD_0``) and its planar pattern.

    Parameters
    ----------
    vertices : (n, 3) float64
        The 3D surface, model units.
    faces : (m, 3) int64, 0-based
    uv : (n, 2) float64
        Planar coordinates of each vertex, model units.
    colors : (n, 3) or (n, 4) float, optional
        Linear RGB(A) per vertex in [0, 1] (``COLOR_0``), e.g. :func:`distortion_colors`.
    gap : float
        Space left between the surface and the pattern node, as a fraction of the larger
        of their x extents.

    Returns
    -------
    bytes
        A glTF 2.0 binary file.
    """
    v = np.asarray(vertices, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or uv.shape != (len(v), 2):
        raise ValueError(f"vertices (n, 3) and uv (n, 2) expected; got {v.shape}, {uv.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or (f.size and (f.min() < 0 or f.max() >= len(v))):
        raise ValueError("faces must be (m, 3) 0-based indices into vertices")
    planar = np.column_stack([uv, np.zeros(len(uv))])
    buf = _Buffer()
    pos3 = buf.add(v.astype(np.float32), "VEC3", _FLOAT, _ARRAY_BUFFER, bounds=True)
    pos2 = buf.add(planar.astype(np.float32), "VEC3", _FLOAT, _ARRAY_BUFFER, bounds=True)
    tex = np.column_stack([uv[:, 0], 1.0 - uv[:, 1]]).astype(np.float32)
    attributes = {"TEXCOORD_0": buf.add(tex, "VEC2", _FLOAT, _ARRAY_BUFFER)}
    if colors is not None:
        c = np.asarray(colors, dtype=np.float32)
        if c.shape not in ((len(v), 3), (len(v), 4)):
            raise ValueError(f"colors must be (n, 3) or (n, 4); got {c.shape}")
        attributes["COLOR_0"] = buf.add(np.clip(c, 0, 1), f"VEC{c.shape[1]}", _FLOAT,
                                        _ARRAY_BUFFER)
    idx = buf.add(f.astype(np.uint32).reshape(-1), "SCALAR", _UINT32, _ELEMENT_ARRAY_BUFFER)

    span3 = float(np.ptp(v[:, 0])) if len(v) else 0.0
    span2 = float(np.ptp(planar[:, 0])) if len(v) else 0.0
    span = max(span3, span2, np.finfo(float).tiny)
    shift = float(v[:, 0].max() - planar[:, 0].min()) + gap * span

    def primitive(position: int) -> dict:
        return {"attributes": {"POSITION": position, **attributes}, "indices": idx,
                "mode": _TRIANGLES, "material": 0}

    doc = {
        "asset": {"version": "2.0", "generator": "flatten_core.export.gltf"},
        "scene": 0,
        "scenes": [{"nodes": [0, 1]}],
        "nodes": [{"mesh": 0, "name": "surface"},
                  {"mesh": 1, "name": "pattern", "translation": [shift, 0.0, 0.0]}],
        "meshes": [{"name": "surface", "primitives": [primitive(pos3)]},
                   {"name": "pattern", "primitives": [primitive(pos2)]}],
        "materials": [{"name": "distortion", "doubleSided": True,
                       "pbrMetallicRoughness": {"baseColorFactor": [1.0, 1.0, 1.0, 1.0],
                                                "metallicFactor": 0.0,
                                                "roughnessFactor": 1.0}}],
        "buffers": [{"byteLength": buf.size}],
        "bufferViews": buf.views,
        "accessors": buf.accessors,
    }
    text = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    text += b" " * ((-len(text)) % 4)
    binary = b"".join(buf.parts)
    total = 12 + 8 + len(text) + 8 + len(binary)
    return b"".join([struct.pack("<III", _GLB_MAGIC, 2, total),
                     struct.pack("<II", len(text), _CHUNK_JSON), text,
                     struct.pack("<II", len(binary), _CHUNK_BIN), binary])


def flatten_result_glb(result, options=None) -> bytes:
    """GLB of a :class:`~flatten_core.result.FlattenResult`, coloured by area distortion
    (``options``, the format table's export options, has nothing for a GLB).

    The surface is the planar mesh's (with darts the cut one, its split vertices apart);
    several patches stay one mesh, each with its place on the sheet as UVs; the vertices
    of skipped patches (no planar position, in no face) are left out.
    """
    mesh = result.planar_mesh
    vertices, faces, uv = mesh.vertices, mesh.faces, np.asarray(result.planar_uv)
    if not np.isfinite(uv).all():
        ids = np.unique(faces)
        vertices, faces, uv = vertices[ids], np.searchsorted(ids, faces), uv[ids]
    colors = distortion_colors(vertices, faces, result.metrics.face_area_ratio)
    return write_glb(vertices, faces, uv, colors)
