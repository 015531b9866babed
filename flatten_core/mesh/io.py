"""Reading meshes from files without changing their connectivity, within size limits.

OBJ, OFF and PLY are read by :mod:`.readers` (numpy passes over the text or the binary
records), by their vertex indices only: trimesh's OBJ reader splits vertices wherever
``vt``/``vn`` indices differ and its default processing welds coincident vertices, both of
which change the topology (a cut seam zips shut). STL and glTF go through trimesh with
``process=False``. STL stores no shared vertices, so its exactly coincident corners are
merged: that is the format's connectivity, not a repair.

Every limit of :class:`SizeLimits` applies before its cost: a gzip stream is inflated
piece by piece and stopped at ``max_bytes``; the counts a file declares (PLY and OFF
headers, STL's triangle count, glTF's accessors) or holds (OBJ lines) are checked before
arrays of that size are built.

Only the bytes given are read: a file that names other files (a glTF buffer or image
``uri`` that is not a ``data:`` URI, an OBJ ``mtllib`` or ``call``) is refused with
``external_reference``, and the path it names is never opened.
"""

from __future__ import annotations

import io as _io
import json
import os
import struct
import zlib
from collections.abc import Callable
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from flatten_core import errors

from . import FORMATS
from .readers import NO_LIMITS, SizeLimits, read_obj, read_off, read_ply

if TYPE_CHECKING:  # pragma: no cover - imported where used: FORMATS costs no scipy (CLI)
    from .base import Mesh

__all__ = ["LOADERS", "FORMATS", "SizeLimits", "read_arrays", "load_mesh", "file_type_of",
           "normalise_file_type", "inflate"]

Arrays = tuple[np.ndarray, np.ndarray]

_GZIP_MAGIC = b"\x1f\x8b"
_PIECE = 16 * 1024 * 1024  # bytes inflated per step


def inflate(data: bytes, max_bytes: int | None = None) -> bytes:
    """The content of a gzip stream (all its members), refused past ``max_bytes``.

    Inflated in pieces of at most 16 MiB, so a stream that inflates past the limit
    costs no more than the limit (and one piece) before it is refused.

    Raises
    ------
    FileTooLarge, UnreadableFile
    """
    out: list[bytes] = []
    size = 0
    rest = data
    try:
        while rest[:2] == _GZIP_MAGIC:
            stream = zlib.decompressobj(16 + zlib.MAX_WBITS)
            pending = rest
            while not stream.eof:
                room = _PIECE if max_bytes is None else min(_PIECE, max_bytes - size + 1)
                piece = stream.decompress(pending, room)
                pending = stream.unconsumed_tail
                size += len(piece)
                out.append(piece)
                if max_bytes is not None and size > max_bytes:
                    raise errors.FileTooLarge(
                        f"The file inflates to more than {max_bytes} bytes, the limit of a "
                        "mesh file; send a smaller mesh.", limit=max_bytes)
                if not piece and not pending:
                    raise errors.UnreadableFile("The gzip stream ends early (truncated).")
            rest = stream.unused_data
    except zlib.error as exc:
        raise errors.UnreadableFile(f"The gzip stream is corrupt ({exc}).") from None
    return b"".join(out)


def _read_trimesh(data: bytes, file_type: str) -> Arrays:
    import trimesh

    loaded = trimesh.load(_io.BytesIO(data), file_type=file_type, process=False,
                          force="mesh")
    verts = np.asarray(loaded.vertices, dtype=np.float64)
    faces = np.asarray(loaded.faces, dtype=np.int64)
    return verts, faces


def _read_stl(data: bytes, limits: SizeLimits) -> Arrays:
    if len(data) >= 84 and len(data) == 84 + 50 * struct.unpack_from("<I", data, 80)[0]:
        n_faces = struct.unpack_from("<I", data, 80)[0]  # binary: its header's count
    else:
        n_faces = data.count(b"endfacet")
    limits.check(n_faces=n_faces, source="The file holds")
    verts, faces = _read_trimesh(data, "stl")
    unique, inverse = np.unique(verts, axis=0, return_inverse=True)
    return unique, inverse.reshape(-1)[faces]


def _gltf_json(data: bytes, file_type: str) -> tuple[dict[str, Any], bytes]:
    """The JSON document of a glTF or GLB file, and the GLB's binary chunk."""
    if file_type == "gltf":
        return json.loads(data), b""
    if data[:4] != b"glTF" or len(data) < 20:
        raise errors.UnreadableFile("The GLB file does not start with a glTF header.",
                                    file_type="glb")
    length, kind = struct.unpack_from("<I4s", data, 12)
    if kind != b"JSON" or 20 + length > len(data):
        raise errors.UnreadableFile("The GLB file has no JSON chunk.", file_type="glb")
    return json.loads(data[20:20 + length]), data[20 + length:]


def _check_gltf_uris(doc: dict[str, Any], file_type: str) -> None:
    """Refuse buffers and images that name outside files: only the file sent is read.

    A GLB's first buffer may have no ``uri`` (it is the file's binary chunk); every other
    buffer carries its bytes as a base64 ``data:`` URI, and an image in a ``data:`` URI or
    a buffer view. A path or URL (``"buffer.bin"``, ``"/etc/passwd"``) is refused before
    trimesh sees the document, so no such path is ever opened.

    Raises
    ------
    ExternalReference, UnreadableFile
    """
    for kind in ("buffer", "image"):
        for index, item in enumerate(doc.get(kind + "s") or []):
            uri = item.get("uri") if isinstance(item, dict) else None
            if uri is None:
                if kind == "buffer" and not (file_type == "glb" and index == 0):
                    raise errors.UnreadableFile(
                        f"glTF buffer {index} has no uri (only a GLB's first buffer, its "
                        "binary chunk, may leave it out).", file_type=file_type)
                continue
            if not isinstance(uri, str):
                raise errors.UnreadableFile(f"glTF {kind} {index} has a uri that is not a "
                                            "string.", file_type=file_type)
            if uri[:5].lower() != "data:":
                what = ("embed buffers (GLB or data: URIs)" if kind == "buffer" else
                        "embed images (GLB buffer views or data: URIs) or leave them out; "
                        "only the geometry is read")
                raise errors.ExternalReference(
                    f"glTF {kind} {index} refers to an outside file {uri[:200]!r}: {what}.",
                    file_type=file_type, reference=kind, index=index, file=uri[:200])
            header = uri[:uri.find(",")] if "," in uri else uri
            if kind == "buffer" and not header.lower().endswith(";base64"):
                raise errors.UnreadableFile(
                    f"glTF buffer {index} has a data: URI that is not base64-encoded; "
                    "encode it as data:application/octet-stream;base64,...",
                    file_type=file_type)


def _read_gltf(data: bytes, limits: SizeLimits, file_type: str) -> Arrays:
    """glTF and GLB through trimesh, once the accessors' counts (times the nodes that
    instance each mesh) are within the limits and every buffer and image is in the file
    itself; images, textures and materials are dropped first (only the geometry is read,
    so no picture is ever decoded)."""
    doc, rest = _gltf_json(data, file_type)
    _check_gltf_uris(doc, file_type)
    accessors = doc.get("accessors", [])

    def count(index: Any) -> int:
        return int(accessors[index].get("count", 0)) if isinstance(index, int) else 0

    uses = [0] * len(doc.get("meshes", []))
    for node in doc.get("nodes", []):
        if isinstance(node.get("mesh"), int) and node["mesh"] < len(uses):
            uses[node["mesh"]] += 1
    n_vertices = n_faces = 0
    for mesh, times in zip(doc.get("meshes", []), uses, strict=True):
        for prim in mesh.get("primitives", []):
            n = count(prim.get("attributes", {}).get("POSITION"))
            n_vertices += max(times, 1) * n
            n_faces += max(times, 1) * (count(prim.get("indices")) or n) // 3
    limits.check(n_vertices, n_faces, "The file declares")
    for key in ("images", "textures", "samplers", "materials"):
        doc.pop(key, None)
    for mesh in doc.get("meshes", []):
        for prim in mesh.get("primitives", []):
            prim.pop("material", None)
    text = json.dumps(doc).encode()
    if file_type == "gltf":
        return _read_trimesh(text, "gltf")
    text += b" " * (-len(text) % 4)
    head = struct.pack("<4sII", b"glTF", 2, 12 + 8 + len(text) + len(rest))
    return _read_trimesh(head + struct.pack("<I4s", len(text), b"JSON") + text + rest, "glb")


LOADERS: dict[str, Callable[[bytes, SizeLimits], Arrays]] = {
    "obj": read_obj,
    "off": read_off,
    "ply": read_ply,
    "stl": _read_stl,
    "glb": lambda d, lim: _read_gltf(d, lim, "glb"),
    "gltf": lambda d, lim: _read_gltf(d, lim, "gltf"),
}


def file_type_of(name: str) -> str:
    """Lower-case extension of ``name`` without ``.gz`` (``"mesh.PLY.gz"`` -> ``"ply"``)."""
    base = name[:-3] if name.lower().endswith(".gz") else name
    return os.path.splitext(base)[1].lstrip(".").lower()


def normalise_file_type(file_type: str | None, name: str | None = None) -> str:
    """The one spelling of a mesh file type, checked: ``"PLY"``, ``".ply"``, ``"ply.gz"``,
    or else the extension of the file ``name`` (``"mesh.PLY.gz"``), all give ``"ply"``.

    Raises
    ------
    UnsupportedFormat
        Neither names a type of :data:`FORMATS`.
    """
    kind = (file_type or "").strip().lower().lstrip(".")
    kind = kind[:-3] if kind.endswith(".gz") else kind
    if not kind and name:
        kind = file_type_of(name)
    if not kind:
        raise errors.UnsupportedFormat(
            "The file type is unknown: name the file with its extension "
            f"({', '.join(FORMATS)}) or pass file_type.", supported=list(FORMATS))
    if kind not in LOADERS:
        raise errors.UnsupportedFormat(
            f"Mesh files of type {kind[:32]!r} are not supported; use one of "
            f"{', '.join(FORMATS)}.", file_type=kind[:32], supported=list(FORMATS))
    return kind


def read_arrays(file: str | os.PathLike | IO[bytes] | bytes, file_type: str | None = None,
                limits: SizeLimits = NO_LIMITS) -> Arrays:
    """Vertices ``(n, 3) float64`` and 0-based faces ``(m, 3) int64`` as stored in a file.

    Parameters
    ----------
    file : path, binary stream or bytes
        Gzip-compressed content is recognised by its magic bytes.
    file_type : str, optional
        ``obj``, ``off``, ``ply``, ``stl``, ``glb`` or ``gltf`` (any case, ``.gz``
        allowed); required for streams and bytes, taken from the extension for paths.
    limits : SizeLimits, optional
        Largest file after decompression, and most vertices and faces (triangles).

    Raises
    ------
    UnsupportedFormat, UnreadableFile, ExternalReference, FileTooLarge, MeshTooLarge
    """
    name = os.fspath(file) if isinstance(file, (str, os.PathLike)) else None
    file_type = normalise_file_type(file_type, name)
    if name is not None:
        try:
            with open(name, "rb") as fh:
                data = fh.read()
        except OSError as exc:
            raise errors.UnreadableFile(f"Cannot open {name!r}: {exc.strerror}.") from None
    elif isinstance(file, (bytes, bytearray, memoryview)):
        data = bytes(file)
    else:
        data = file.read()
    if data[:2] == _GZIP_MAGIC:
        data = inflate(data, limits.max_bytes)
    elif limits.max_bytes is not None and len(data) > limits.max_bytes:
        raise errors.FileTooLarge(
            f"The file has {len(data)} bytes, more than the {limits.max_bytes}-byte limit "
            "of a mesh file; send a smaller mesh.", limit=limits.max_bytes)
    try:
        verts, faces = LOADERS[file_type](data, limits)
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
    limits.check(len(verts), len(faces))
    return verts, faces


def load_mesh(file: str | os.PathLike | IO[bytes] | bytes, file_type: str | None = None,
              repair: bool = False, limits: SizeLimits = NO_LIMITS) -> Mesh:
    """Read a mesh file and validate it as a disk (see :meth:`Mesh.from_arrays`)."""
    from .base import Mesh

    verts, faces = read_arrays(file, file_type, limits)
    return Mesh.from_arrays(verts, faces, index_base=0, repair=repair)
