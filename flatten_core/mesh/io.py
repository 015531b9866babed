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
import re
from collections.abc import Callable
from typing import IO, TYPE_CHECKING

import numpy as np

from flatten_core import errors

if TYPE_CHECKING:  # pragma: no cover - imported where used: FORMATS costs no scipy (CLI)
    from .base import Mesh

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


_SLASH_TAIL = re.compile(r"/\S*")


def _uniform_rows(lines: list[str], skip: int, dtype) -> np.ndarray | None:
    """Parse lines of equally many numbers (after ``skip`` characters) in one numpy call.

    Returns None when the lines do not all have the same number of fields, so the caller
    can fall back to its line-by-line reading.
    """
    if not lines:
        return None
    width = len(lines[0].split()) - (1 if skip else 0)
    tokens = " ".join(ln[skip:] for ln in lines).split()
    if width <= 0 or len(tokens) != width * len(lines):
        return None
    return np.array(tokens, dtype=dtype).reshape(len(lines), width)


def _read_obj(data: bytes) -> Arrays:
    """``v`` and ``f`` lines; a corner ``i/t/n`` keeps ``i`` (1-based, negatives relative).

    The common file (every face a triangle, positive indices, every ``v`` line of one
    width) is parsed in a few numpy calls; anything else line by line.
    """
    lines = _text(data).splitlines()
    v_lines = [ln for ln in lines if ln.startswith("v ")]
    f_lines = [ln for ln in lines if ln.startswith("f ")]
    verts = _uniform_rows(v_lines, 2, np.float64)
    if verts is not None and verts.shape[1] >= 3 and f_lines:
        corners = _SLASH_TAIL.sub("", " ".join(ln[2:] for ln in f_lines)).split()
        # Equal totals could still hide a quad beside a 2-gon: check each line's width.
        if len(corners) == 3 * len(f_lines) and all(len(ln.split()) == 4 for ln in f_lines):
            faces = np.array(corners, dtype=np.int64).reshape(-1, 3)
            if faces.min() > 0:
                return np.ascontiguousarray(verts[:, :3]), faces - 1
    return _read_obj_lines(lines)


def _read_obj_lines(lines: list[str]) -> Arrays:
    verts: list[list[float]] = []
    polys: list[list[int]] = []
    for line in lines:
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
    if len(rest) < n_v + n_f:
        raise errors.UnreadableFile(
            f"The OFF file declares {n_v} vertices and {n_f} faces but holds fewer.")
    vert = _uniform_rows(rest[:n_v], 0, np.float64)
    if vert is None or vert.shape[1] < 3:
        vert = np.array([ln.split()[:3] for ln in rest[:n_v]],
                        dtype=np.float64).reshape(-1, 3)
    vert = np.ascontiguousarray(vert[:, :3])
    rows = _uniform_rows(rest[n_v:n_v + n_f], 0, np.int64) if n_f else None
    if rows is not None and rows.shape[1] == 4 and np.all(rows[:, 0] == 3):
        faces = np.ascontiguousarray(rows[:, 1:4])
    else:
        split = [ln.split() for ln in rest[n_v:n_v + n_f]]
        if split and all(r[0] == "3" for r in split):
            faces = np.array([r[1:4] for r in split], dtype=np.int64).reshape(-1, 3)
        else:
            faces = _fan([[int(x) for x in r[1:1 + int(r[0])]] for r in split])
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
    from .base import Mesh

    verts, faces = read_arrays(file, file_type)
    return Mesh.from_arrays(verts, faces, index_base=0, repair=repair)
