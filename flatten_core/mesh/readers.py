"""OBJ, OFF and PLY parsed in a few numpy passes, counts checked before arrays are built.

Text is never split into Python lines or tokens: one pass finds the line starts and how
many whitespace-separated tokens each line holds, the lines of interest are cut out as one
block, and ``numpy.fromstring`` converts the block's numbers in C (correctly rounded, and
it refuses a token that is not a number). Polygons are fanned around their first corner.
Binary PLY records are read as a structured ``numpy.frombuffer`` view.

Each reader takes a :class:`SizeLimits` and checks the vertex and face counts as soon as
they are known (a header's declaration, or the number of ``v``/``f`` lines), before any
array of that size exists.
"""

from __future__ import annotations

import re
import struct
import warnings
from dataclasses import dataclass

import numpy as np

from flatten_core import errors

__all__ = ["SizeLimits", "read_obj", "read_off", "read_ply"]

Arrays = tuple[np.ndarray, np.ndarray]


@dataclass(frozen=True)
class SizeLimits:
    """How much one read may take (None: no limit).

    Attributes
    ----------
    max_bytes : int or None
        File size after decompression, bytes.
    max_vertices, max_faces : int or None
        Vertices, and triangles after polygons are fanned.
    """

    max_bytes: int | None = None
    max_vertices: int | None = None
    max_faces: int | None = None

    def check(self, n_vertices: int = 0, n_faces: int = 0, source: str = "The mesh has"
              ) -> None:
        """Raise :class:`~flatten_core.errors.MeshTooLarge` when a count is over its limit.

        ``source`` starts the sentence: "The mesh has", "The file declares" ...
        """
        if self.max_vertices is not None and n_vertices > self.max_vertices:
            raise errors.MeshTooLarge(
                f"{source} {n_vertices} vertices; at most {self.max_vertices} are accepted.",
                n_vertices=int(n_vertices), limit=self.max_vertices)
        if self.max_faces is not None and n_faces > self.max_faces:
            raise errors.MeshTooLarge(
                f"{source} {n_faces} faces; at most {self.max_faces} are accepted.",
                n_faces=int(n_faces), limit=self.max_faces)


NO_LIMITS = SizeLimits()

_SPACE = np.zeros(256, dtype=bool)
_SPACE[[9, 10, 11, 12, 13, 32]] = True


def _unreadable(fmt: str, message: str) -> errors.UnreadableFile:
    return errors.UnreadableFile(f"The {fmt} file {message}.", file_type=fmt.lower())


def _line_bounds(b: np.ndarray) -> np.ndarray:
    """(L + 1,) int64 byte offsets of each line's start, then the end of the text."""
    bounds = np.concatenate(([0], np.flatnonzero(b == 10) + 1))
    return bounds if bounds[-1] == len(b) and len(bounds) > 1 else np.append(bounds, len(b))


def _token_counts(b: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """(L,) int64 whitespace-separated tokens on each line of ``b`` (uint8 text)."""
    word = ~_SPACE[b]
    starts = word.copy()
    starts[1:] &= ~word[:-1]
    return np.diff(np.searchsorted(np.flatnonzero(starts), bounds))


def _numbers(block: bytes, expected: int, integral: bool, fmt: str, what: str) -> np.ndarray:
    """The ``expected`` numbers of a text block: float64, or int64 when ``integral`` and
    every token is an integer (else float64: see :func:`_whole`). Raises
    ``unreadable_file`` on a token that is not a number."""
    values = None
    with warnings.catch_warnings():  # numpy < 2.3 warns and stops where 2.3 raises
        warnings.simplefilter("ignore", DeprecationWarning)
        if integral:
            try:
                values = np.fromstring(block, dtype=np.int64, sep=" ")
            except ValueError:
                values = None
            if values is not None and len(values) != expected:
                values = None
        if values is None:
            try:
                values = np.fromstring(block, dtype=np.float64, sep=" ")
            except ValueError:
                values = np.zeros(0)
    if len(values) != expected:
        raise _unreadable(fmt, f"has {what} that are not numbers")
    return values


def _whole(values: np.ndarray, fmt: str) -> np.ndarray:
    """int64 indices or counts; floats only when whole (a colour may sit beside them)."""
    if values.dtype.kind == "f":
        if not np.isfinite(values).all() or (values != np.round(values)).any() \
                or (np.abs(values) > 2.0 ** 62).any():
            raise _unreadable(fmt, "has face indices that are not whole numbers")
        return values.astype(np.int64)
    return values


@dataclass(frozen=True)
class _Block:
    """Numbers of some lines of a text: ``values`` (flat), and for each of the lines its
    token count and the offset of its first value."""

    values: np.ndarray
    counts: np.ndarray
    starts: np.ndarray


def _block(text: bytes, b: np.ndarray, bounds: np.ndarray, counts: np.ndarray,
           lines: np.ndarray, integral: bool, fmt: str, what: str) -> _Block:
    """The numbers of ``lines`` (ascending line indices, any lines between them empty)."""
    if len(lines) == 0:
        empty = np.zeros(0, dtype=np.int64)
        return _Block(empty.astype(np.float64) if not integral else empty, empty, empty)
    first, last = int(lines[0]), int(lines[-1]) + 1
    span = counts[first:last]
    values = _numbers(text[bounds[first]:bounds[last]], int(span.sum()), integral, fmt, what)
    offsets = np.cumsum(span) - span
    return _Block(values, counts[lines], offsets[lines - first])


def _xyz(block: _Block, fmt: str, columns: tuple[int, int, int] = (0, 1, 2),
         width: int | None = None) -> np.ndarray:
    """(n, 3) float64 coordinates: the values at ``columns`` of each vertex line."""
    need = max(columns) + 1
    if width is not None and (block.counts != width).any():
        raise _unreadable(fmt, f"has vertex lines without {width} values")
    if (block.counts < need).any():
        raise _unreadable(fmt, f"has vertex lines with fewer than {need} coordinates")
    idx = block.starts[:, None] + np.asarray(columns)
    return block.values[idx].astype(np.float64, copy=False)


def _fans(values: np.ndarray, starts: np.ndarray, corners: np.ndarray, stride: int,
          limits: SizeLimits, fmt: str) -> np.ndarray:
    """(t, 3) int64 triangles fanned around each polygon's first corner.

    Polygon ``i`` has ``corners[i]`` corners; corner ``j`` is ``values[starts[i] + stride
    * j]``. The triangle count is checked against ``limits`` before the array is built.
    """
    if (corners < 3).any():
        raise _unreadable(fmt, "has faces with fewer than 3 corners")
    per = corners - 2
    limits.check(n_faces=int(per.sum()), source="The file holds")
    if (per == 1).all():
        return _whole(values[starts[:, None] + stride * np.arange(3)], fmt)
    poly = np.repeat(np.arange(len(per)), per)
    j = np.arange(len(poly)) - np.repeat(np.cumsum(per) - per, per) + 1
    s = starts[poly]
    return _whole(np.column_stack([values[s], values[s + stride * j],
                                   values[s + stride * (j + 1)]]), fmt)


# -- OBJ ----------------------------------------------------------------------------------

_KEY_TO_SPACE = {k: bytes.maketrans(k, b" ") for k in (b"v", b"f")}


def _keyword_lines(b: np.ndarray, bounds: np.ndarray, key: int) -> np.ndarray:
    """(L,) bool: lines that start with the one-letter keyword ``key`` and a blank."""
    starts = bounds[:-1]
    second = b[np.minimum(starts + 1, len(b) - 1)]
    return (b[starts] == key) & _SPACE[second] & (second != 10) & (starts + 1 < len(b))


def _cut(b: np.ndarray, bounds: np.ndarray, lines: np.ndarray, key: bytes) -> bytes:
    """The bytes of the selected lines (bool mask), their keyword letter made a blank."""
    return b[np.repeat(lines, np.diff(bounds))].tobytes().translate(_KEY_TO_SPACE[key])


def _first_fields(text: bytes) -> bytes:
    """Each ``i/t/n`` corner cut to ``i``: from a token's first ``/`` to its end, blanks."""
    b = np.frombuffer(text, dtype=np.uint8).copy()
    slash = np.flatnonzero(b == ord("/"))
    if not len(slash):
        return text
    word = ~_SPACE[b]
    token = np.flatnonzero(word & np.concatenate(([True], ~word[:-1])))
    end = np.flatnonzero(~word & np.concatenate(([False], word[:-1])))
    end = np.append(end, len(b)) if len(end) < len(token) else end
    tid = np.searchsorted(token, slash, side="right") - 1
    first = np.concatenate(([True], tid[1:] != tid[:-1]))
    mark = np.zeros(len(b) + 1, dtype=np.int8)
    mark[slash[first]] = 1
    mark[end[tid[first]]] -= 1
    b[np.cumsum(mark[:-1], dtype=np.int8) > 0] = ord(" ")
    return b.tobytes()


#: OBJ statements that name another file: a material library, and a file read in place.
_OBJ_OUTSIDE = {b"mtllib": "materials are not read; remove the mtllib line (the geometry "
                           "needs none)",
                b"call": "put that file's geometry in this one"}


def _obj_outside_file(data: bytes) -> tuple[str, str] | None:
    """The first ``mtllib`` or ``call`` statement with a file name: (keyword, name)."""
    for key in _OBJ_OUTSIDE:
        at = data.find(key)
        while at >= 0:
            start = data.rfind(b"\n", 0, at) + 1
            end = at + len(key)
            if not data[start:at].strip(b" \t") and data[end:end + 1] in (b" ", b"\t"):
                stop = data.find(b"\n", end)
                name = data[end:len(data) if stop < 0 else stop].strip()
                if name:
                    return key.decode(), name[:200].decode("utf-8", "replace")
            at = data.find(key, end)
    return None


def read_obj(data: bytes, limits: SizeLimits = NO_LIMITS) -> Arrays:
    """``v`` and ``f`` lines; a corner ``i/t/n`` keeps ``i`` (1-based, negatives relative
    to the vertices defined before the line). Other lines (``vt``, ``vn``, groups,
    ``usemtl``, points, lines) are ignored; a file naming another file (``mtllib``,
    ``call``) is refused, that file never opened (only the bytes given are read)."""
    outside = _obj_outside_file(data)
    if outside is not None:
        key, name = outside
        raise errors.ExternalReference(
            f"The OBJ file refers to an outside file {name!r} ({key}): "
            f"{_OBJ_OUTSIDE[key.encode()]}.", file_type="obj", reference=key, file=name)
    # at memchr speed first: a lower bound of the v and f lines, before any array
    limits.check(data.count(b"\nv "), data.count(b"\nf "), "The file holds at least")
    b = np.frombuffer(data, dtype=np.uint8)
    if not len(b):
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    bounds = _line_bounds(b)
    is_v = _keyword_lines(b, bounds, ord("v"))
    is_f = _keyword_lines(b, bounds, ord("f"))
    limits.check(int(is_v.sum()), int(is_f.sum()), "The file holds")
    vtext = _cut(b, bounds, is_v, b"v")
    vb = np.frombuffer(vtext, dtype=np.uint8)
    vbounds = _line_bounds(vb) if len(vb) else np.zeros(1, dtype=np.int64)
    vcounts = _token_counts(vb, vbounds)
    lines = np.arange(len(vcounts))
    vertices = _xyz(_block(vtext, vb, vbounds, vcounts, lines, False, "OBJ",
                           "vertex coordinates"), "OBJ")
    ftext = _cut(b, bounds, is_f, b"f")
    fb = np.frombuffer(ftext, dtype=np.uint8)
    fbounds = _line_bounds(fb) if len(fb) else np.zeros(1, dtype=np.int64)
    corners = _token_counts(fb, fbounds)
    ftext = _first_fields(ftext)
    fb = np.frombuffer(ftext, dtype=np.uint8)
    if len(fb) and (_token_counts(fb, fbounds) != corners).any():
        raise _unreadable("OBJ", "has face corners without a vertex index")
    block = _block(ftext, fb, fbounds, corners, np.arange(len(corners)), True, "OBJ",
                   "face indices")
    idx = _whole(block.values, "OBJ")
    if len(idx) and idx.min() < 0:  # relative: -1 is the last vertex defined so far
        before = np.cumsum(is_v)[np.flatnonzero(is_f)]
        line_of = np.repeat(np.arange(len(corners)), corners)
        idx = np.where(idx < 0, before[line_of] + idx, idx - 1)
    else:
        idx = idx - 1
    return vertices, _fans(idx, block.starts, corners, 1, limits, "OBJ")


# -- OFF ----------------------------------------------------------------------------------

_COMMENT = re.compile(rb"#[^\n]*")


def _header_tokens(data: bytes, fmt: str, need: int) -> tuple[list[bytes], int]:
    """The first ``need`` tokens of a text header (``#`` comments skipped), and the byte
    offset just after the line holding the last of them."""
    tokens: list[bytes] = []
    pos = 0
    while len(tokens) < need:
        if pos >= len(data):
            raise _unreadable(fmt, "ends inside its header")
        end = data.find(b"\n", pos)
        end = len(data) if end < 0 else end + 1
        tokens += data[pos:end].split(b"#", 1)[0].split()
        pos = end
    return tokens, pos


def read_off(data: bytes, limits: SizeLimits = NO_LIMITS) -> Arrays:
    """OFF (and COFF/NOFF/STOFF headers): a counts line, vertex lines, then face lines
    ``k i0 .. ik-1`` (colours after them are ignored). ``OFF BINARY`` is not read."""
    head, _ = _header_tokens(data, "OFF", 1)
    if not head[0].upper().endswith(b"OFF"):
        raise errors.UnreadableFile("The file does not start with an OFF header.",
                                    file_type="off")
    if head[1:2] and head[1].upper() == b"BINARY":
        raise _unreadable("OFF", "is binary OFF, which is not read; write it as text")
    tokens, pos = _header_tokens(data, "OFF", 3)
    try:
        n_v, n_f = int(tokens[1]), int(tokens[2])
    except ValueError:
        raise _unreadable("OFF", "has no vertex and face counts after its header") from None
    if n_v < 0 or n_f < 0:
        raise _unreadable("OFF", "declares negative counts")
    limits.check(n_v, n_f, "The file declares")
    body = data[pos:]
    if b"#" in body:
        body = _COMMENT.sub(b"", body)
    b = np.frombuffer(body, dtype=np.uint8)
    bounds = _line_bounds(b) if len(b) else np.zeros(1, dtype=np.int64)
    counts = _token_counts(b, bounds)
    filled = np.flatnonzero(counts)
    if len(filled) < n_v + n_f:
        raise errors.UnreadableFile(
            f"The OFF file declares {n_v} vertices and {n_f} faces but holds fewer.",
            file_type="off")
    vertices = _xyz(_block(body, b, bounds, counts, filled[:n_v], False, "OFF",
                           "vertex coordinates"), "OFF")
    block = _block(body, b, bounds, counts, filled[n_v:n_v + n_f], True, "OFF",
                   "face indices")
    k = _whole(block.values[block.starts], "OFF") if n_f else np.zeros(0, dtype=np.int64)
    if (block.counts < k + 1).any():
        raise _unreadable("OFF", "has faces with fewer indices than they declare")
    return vertices, _fans(block.values, block.starts + 1, k, 1, limits, "OFF")


# -- PLY ----------------------------------------------------------------------------------

_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
              "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
              "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
              "float64": "f8"}
_FACE_LISTS = ("vertex_indices", "vertex_index")


@dataclass
class _Element:
    name: str
    count: int
    #: (name, dtype code) of scalars; (name, count code, item code) of lists
    props: list[tuple[str, ...]]

    @property
    def scalar(self) -> bool:
        return all(len(p) == 2 for p in self.props)


def _ply_header(data: bytes) -> tuple[str, list[_Element], int]:
    """``(format, elements, body offset)`` of a PLY header."""
    if not data.startswith(b"ply"):
        raise errors.UnreadableFile("The file does not start with a PLY header.",
                                    file_type="ply")
    end = data.find(b"end_header")
    if end < 0:
        raise _unreadable("PLY", "has no end_header line")
    body = data.find(b"\n", end)
    body = len(data) if body < 0 else body + 1
    fmt = ""
    elements: list[_Element] = []
    for line in data[:end].decode("latin-1").splitlines()[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        try:
            if words[0] == "format":
                fmt = words[1]
            elif words[0] == "element":
                elements.append(_Element(words[1], int(words[2]), []))
            elif words[0] == "property" and words[1] == "list":
                elements[-1].props.append((words[4], _PLY_TYPES[words[2]],
                                           _PLY_TYPES[words[3]]))
            elif words[0] == "property":
                elements[-1].props.append((words[2], _PLY_TYPES[words[1]]))
            else:
                raise ValueError(line)
        except (IndexError, KeyError, ValueError):
            raise _unreadable("PLY", f"has a header line it cannot read ({line[:60]!r})"
                              ) from None
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise _unreadable("PLY", f"has an unknown format {fmt!r}")
    if any(e.count < 0 for e in elements):
        raise _unreadable("PLY", "declares a negative count")
    return fmt, elements, body


def _ply_parts(elements: list[_Element]) -> tuple[_Element, _Element, tuple[int, int, int]]:
    """The vertex and face elements, and the columns of x, y, z among the vertex's."""
    named = {e.name: e for e in elements}
    vertex, face = named.get("vertex"), named.get("face")
    if vertex is None or face is None:
        raise _unreadable("PLY", "has no vertex or no face element")
    names = [p[0] for p in vertex.props]
    if not vertex.scalar or not {"x", "y", "z"} <= set(names):
        raise _unreadable("PLY", "has vertices without scalar x, y and z")
    lists = [p for p in face.props if len(p) == 3]
    if len(lists) != 1 or lists[0][0] not in _FACE_LISTS:
        raise _unreadable("PLY", "has faces without one vertex_indices list")
    return vertex, face, (names.index("x"), names.index("y"), names.index("z"))


def read_ply(data: bytes, limits: SizeLimits = NO_LIMITS) -> Arrays:
    """PLY, ASCII or binary: the ``vertex`` element's x, y, z and the ``face`` element's
    ``vertex_indices`` (or ``vertex_index``) list; other properties and elements ignored."""
    fmt, elements, offset = _ply_header(data)
    vertex, face, xyz = _ply_parts(elements)
    limits.check(vertex.count, face.count, "The file declares")
    if fmt == "ascii":
        return _ply_ascii(data[offset:], elements, vertex, face, xyz, limits)
    return _ply_binary(data, offset, "<" if fmt.endswith("little_endian") else ">",
                       elements, vertex, face, xyz, limits)


def _ply_ascii(body: bytes, elements: list[_Element], vertex: _Element, face: _Element,
               xyz: tuple[int, int, int], limits: SizeLimits) -> Arrays:
    b = np.frombuffer(body, dtype=np.uint8)
    bounds = _line_bounds(b) if len(b) else np.zeros(1, dtype=np.int64)
    counts = _token_counts(b, bounds)
    filled = np.flatnonzero(counts)
    taken: dict[str, np.ndarray] = {}
    at = 0
    for element in elements:
        if at + element.count > len(filled):
            raise _unreadable("PLY", f"holds fewer {element.name} lines than it declares")
        taken[element.name] = filled[at:at + element.count]
        at += element.count
        if "vertex" in taken and "face" in taken:
            break
    vertices = _xyz(_block(body, b, bounds, counts, taken["vertex"], False, "PLY",
                           "vertex values"), "PLY", xyz, width=len(vertex.props))
    block = _block(body, b, bounds, counts, taken["face"], True, "PLY", "face values")
    before = next(i for i, p in enumerate(face.props) if len(p) == 3)
    after = len(face.props) - before - 1
    k = (_whole(block.values[block.starts + before], "PLY") if face.count
         else np.zeros(0, dtype=np.int64))
    if (block.counts != before + 1 + k + after).any():
        raise _unreadable("PLY", "has face lines whose length does not match their lists")
    return vertices, _fans(block.values, block.starts + before + 1, k, 1, limits, "PLY")


def _ply_binary(data: bytes, offset: int, order: str, elements: list[_Element],
                vertex: _Element, face: _Element, xyz: tuple[int, int, int],
                limits: SizeLimits) -> Arrays:
    vertices = faces = None
    for element in elements:
        if element.scalar:
            dtype = np.dtype([(p[0], order + p[1]) for p in element.props])
            size = element.count * dtype.itemsize
            if offset + size > len(data):
                raise _unreadable("PLY", f"holds fewer {element.name} records than it "
                                  "declares")
            if element is vertex:
                rec = np.frombuffer(data, dtype, element.count, offset)
                names = [p[0] for p in element.props]
                vertices = np.zeros((element.count, 3))
                for column, i in enumerate(xyz):
                    vertices[:, column] = rec[names[i]]
            offset += size
        elif element is face:
            faces, offset = _ply_binary_faces(data, offset, order, element, limits)
        else:  # records of different sizes: they would have to be walked one by one
            raise _unreadable("PLY", f"has a list element {element.name!r} before its "
                              "vertices and faces")
        if vertices is not None and faces is not None:
            return vertices, faces
    raise _unreadable("PLY", "has its face element before a complete vertex element")


def _ply_binary_faces(data: bytes, offset: int, order: str, face: _Element,
                      limits: SizeLimits) -> tuple[np.ndarray, int]:
    """Triangles of a binary face element: one structured view when every face has the
    first face's corner count, else record by record."""
    n = face.count
    if n == 0:
        return np.zeros((0, 3), dtype=np.int64), offset
    before = next(i for i, p in enumerate(face.props) if len(p) == 3)
    lead = sum(np.dtype(p[1]).itemsize for p in face.props[:before])
    _, count_code, item_code = face.props[before]
    count_type = np.dtype(order + count_code)
    if offset + lead + count_type.itemsize > len(data):
        raise _unreadable("PLY", "holds fewer face records than it declares")
    k = int(np.frombuffer(data, count_type, 1, offset + lead)[0])
    fields = [(f"s{i}", order + p[1]) for i, p in enumerate(face.props[:before])]
    fields += [("k", count_type), ("idx", order + item_code, (max(k, 0),))]
    fields += [(f"t{i}", order + p[1]) for i, p in enumerate(face.props[before + 1:])]
    dtype = np.dtype(fields)
    if k >= 3 and offset + n * dtype.itemsize <= len(data):
        rec = np.frombuffer(data, dtype, n, offset)
        if (rec["k"] == k).all():
            end = offset + n * dtype.itemsize
            if k == 3:
                return rec["idx"].astype(np.int64), end
            idx = rec["idx"].astype(np.int64).reshape(-1)
            starts = np.arange(n, dtype=np.int64) * k
            return _fans(idx, starts, np.full(n, k), 1, limits, "PLY"), end
    # polygons of different sizes: walk the records (rare; counts checked as it goes)
    polys: list[tuple[int, ...]] = []
    item = np.dtype(order + item_code)
    trail = sum(np.dtype(p[1]).itemsize for p in face.props[before + 1:])
    triangles = 0
    for _ in range(n):
        if offset + lead + count_type.itemsize > len(data):
            raise _unreadable("PLY", "holds fewer face records than it declares")
        k = int(np.frombuffer(data, count_type, 1, offset + lead)[0])
        start = offset + lead + count_type.itemsize
        if k < 0 or start + k * item.itemsize + trail > len(data):
            raise _unreadable("PLY", "holds fewer face records than it declares")
        polys.append(struct.unpack_from(f"{order}{k}{item.char}", data, start))
        triangles += max(k - 2, 1)
        limits.check(n_faces=triangles, source="The file holds")
        offset = start + k * item.itemsize + trail
    corners = np.array([len(p) for p in polys], dtype=np.int64)
    flat = np.fromiter((i for p in polys for i in p), dtype=np.int64, count=int(corners.sum()))
    return _fans(flat, np.cumsum(corners) - corners, corners, 1, limits, "PLY"), offset
