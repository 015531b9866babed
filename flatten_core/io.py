"""Reading meshes from files without changing their connectivity.

OBJ and OFF are read here by their vertex indices only: trimesh's OBJ reader splits
vertices wherever ``vt``/``vn`` indices differ and its default processing welds coincident
vertices, both of which change the topology (a cut seam zips shut). PLY, STL and glTF go
through trimesh with ``process=False``. STL stores no shared vertices, so its exactly
coincident corners are merged: that is the format's connectivity, not a repair.
"""

from __future__ import annotations

import gzip
import io as _io
import os
from collections.abc import Callable
from typing import IO

import numpy as np

from . import errors
from .mesh import Mesh

__all__ = ["LOADERS", "FORMATS", "read_arrays", "load_mesh", "file_type_of"]

Arrays = tuple[np.ndarray, np.ndarray]


def _text(data: bytes) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("latin-1")


def _fan(polygons: list[list[int]]) -> np.ndarray:
    """Triangulate polygons as fans around their first corner."""
    tris = [(p[0], p[k], p[k + 1]) for p in polygons for k in range(1, len(p) - 1)]
    return np.array(tris, dtype=np.int64).reshape(-1, 3)


def _read_obj(data: bytes) -> Arrays:
    """``v`` and ``f`` lines; a corner ``i/t/n`` keeps ``i`` (1-based, negatives relative)."""
    verts: list[list[float]] = []
    polys: list[list[int]] = []
    for line in _text(data).splitlines():
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            idx = [int(c.split("/", 1)[0]) for c in line.split()[1:]]
            n = len(verts)
            polys.append([i - 1 if i > 0 else n + i for i in idx])
    if polys and all(len(p) == 3 for p in polys):
        faces = np.array(polys, dtype=np.int64)
    else:
        faces = _fan(polys)
    return np.array(verts, dtype=np.float64).reshape(-1, 3), faces


def _read_off(data: bytes) -> Arrays:
    """OFF (and COFF/NOFF headers): counts line, vertex lines, ``k i0 .. ik-1`` face lines."""
    lines = [ln.split("#", 1)[0].strip() for ln in _text(data).splitlines()]
    lines = [ln for ln in lines if ln]
    first = lines[0].split() if lines else [""]
    if not first[0].upper().endswith("OFF"):
        raise errors.UnreadableFile("The file does not start with an OFF header.")
    if len(first) > 1:  # "OFF n_v n_f n_e" on one line
        counts, rest = first[1:], lines[1:]
    else:
        counts, rest = lines[1].split(), lines[2:]
    n_v, n_f = int(counts[0]), int(counts[1])
    vert = np.array([ln.split()[:3] for ln in rest[:n_v]], dtype=np.float64).reshape(-1, 3)
    rows = [ln.split() for ln in rest[n_v:n_v + n_f]]
    if rows and all(r[0] == "3" for r in rows):
        faces = np.array([r[1:4] for r in rows], dtype=np.int64).reshape(-1, 3)
    else:
        faces = _fan([[int(x) for x in r[1:1 + int(r[0])]] for r in rows])
    if len(vert) != n_v or len(rows) != n_f:
        raise errors.UnreadableFile(
            f"The OFF file declares {n_v} vertices and {n_f} faces but holds fewer.")
    return vert, faces


def _read_trimesh(data: bytes, file_type: str) -> Arrays:
    import trimesh

    loaded = trimesh.load(_io.BytesIO(data), file_type=file_type, process=False,
                          force="mesh")
    verts = np.asarray(loaded.vertices, dtype=np.float64)
    faces = np.asarray(loaded.faces, dtype=np.int64)
    return verts, faces


def _read_stl(data: bytes) -> Arrays:
    verts, faces = _read_trimesh(data, "stl")
    unique, inverse = np.unique(verts, axis=0, return_inverse=True)
    return unique, inverse.reshape(-1)[faces]


LOADERS: dict[str, Callable[[bytes], Arrays]] = {
    "obj": _read_obj,
    "off": _read_off,
    "ply": lambda d: _read_trimesh(d, "ply"),
    "stl": _read_stl,
    "glb": lambda d: _read_trimesh(d, "glb"),
    "gltf": lambda d: _read_trimesh(d, "gltf"),
}

#: File types accepted, by extension (a trailing ``.gz`` is also accepted).
FORMATS: tuple[str, ...] = tuple(LOADERS)


def file_type_of(name: str) -> str:
    """Lower-case extension of ``name`` without ``.gz`` (``"mesh.PLY.gz"`` -> ``"ply"``)."""
    base = name[:-3] if name.lower().endswith(".gz") else name
    return os.path.splitext(base)[1].lstrip(".").lower()


def read_arrays(file: str | os.PathLike | IO[bytes] | bytes,
                file_type: str | None = None) -> Arrays:
    """Vertices ``(n, 3) float64`` and 0-based faces ``(m, 3) int64`` as stored in a file.

    Parameters
    ----------
    file : path, binary stream or bytes
        Gzip-compressed content is recognised by its magic bytes.
    file_type : str, optional
        ``obj``, ``off``, ``ply``, ``stl``, ``glb`` or ``gltf``; required for streams and
        bytes, taken from the extension for paths.

    Raises
    ------
    UnsupportedFormat, UnreadableFile
    """
    if isinstance(file, (str, os.PathLike)):
        file_type = file_type or file_type_of(os.fspath(file))
        try:
            with open(file, "rb") as fh:
                data = fh.read()
        except OSError as exc:
            raise errors.UnreadableFile(f"Cannot open {os.fspath(file)!r}: {exc.strerror}.")\
                from None
    elif isinstance(file, (bytes, bytearray)):
        data = bytes(file)
    else:
        data = file.read()
    if not file_type:
        raise errors.UnsupportedFormat(
            "The file type is unknown: name the file with its extension "
            f"({', '.join(FORMATS)}) or pass file_type.")
    file_type = file_type.lower().lstrip(".")
    if file_type.endswith(".gz"):
        file_type = file_type[:-3]
    if file_type not in LOADERS:
        raise errors.UnsupportedFormat(
            f"Mesh files of type {file_type!r} are not supported; use one of "
            f"{', '.join(FORMATS)}.", file_type=file_type, supported=list(FORMATS))
    if data[:2] == b"\x1f\x8b":
        try:
            data = gzip.decompress(data)
        except (OSError, EOFError) as exc:
            raise errors.UnreadableFile(f"The gzip stream is corrupt ({exc}).") from None
    try:
        verts, faces = LOADERS[file_type](data)
    except errors.FlattenError:
        raise
    except Exception as exc:  # noqa: BLE001 - any parser failure is the file's fault
        raise errors.UnreadableFile(
            f"The {file_type.upper()} file could not be read: {exc}.",
            file_type=file_type) from None
    if len(faces) == 0:
        raise errors.UnreadableFile(
            f"The {file_type.upper()} file holds no triangles (point clouds, lines and "
            "triangle strips are not read).", file_type=file_type)
    return verts, faces


def load_mesh(file: str | os.PathLike | IO[bytes] | bytes, file_type: str | None = None,
              repair: bool = False) -> Mesh:
    """Read a mesh file and validate it as a disk (see :meth:`Mesh.from_arrays`)."""
    verts, faces = read_arrays(file, file_type)
    return Mesh.from_arrays(verts, faces, index_base=0, repair=repair)
