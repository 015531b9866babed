"""The validated input: a triangle mesh with disk topology.

:meth:`Mesh.from_arrays` is the only door in. It coerces the arrays once, checks every
defect that would make a flattening fail or lie (each a :class:`~flatten_core.errors.MeshError`
subclass with a stable code), optionally repairs what can be repaired safely, and returns a
frozen :class:`Mesh` whose arrays are read-only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from flatten_core import errors
from flatten_core.constants import TOL

from . import topology
from .geometry import double_areas, squared_lengths, triangle_areas

__all__ = ["Mesh", "validate", "repair_arrays"]

_SHOW = 5  # offending indices quoted in a message


def _first(idx: np.ndarray) -> list[int]:
    return [int(i) for i in np.asarray(idx).reshape(-1)[:_SHOW]]


def _coerce(vertices, faces, index_base) -> tuple[np.ndarray, np.ndarray]:
    """Shapes, dtypes, finiteness, index base and range; returns float64 / int64 copies."""
    try:
        v = np.array(vertices, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise errors.InvalidArrayShape(
            "vertices must be a list of [x, y, z] numbers.", reason=str(exc)) from None
    try:
        f_raw = np.array(faces)
    except (TypeError, ValueError) as exc:
        raise errors.InvalidArrayShape(
            "faces must be a list of [i, j, k] vertex indices.", reason=str(exc)) from None
    if v.ndim != 2 or v.shape[1] != 3:
        raise errors.InvalidArrayShape(
            f"vertices must have shape (n, 3); got {tuple(v.shape)}.", shape=list(v.shape))
    if f_raw.ndim != 2 or f_raw.shape[1] != 3:
        raise errors.InvalidArrayShape(
            f"faces must have shape (m, 3) (triangles only); got {tuple(f_raw.shape)}.",
            shape=list(f_raw.shape))
    if len(v) == 0 or len(f_raw) == 0:
        raise errors.EmptyMesh(
            f"The mesh is empty ({len(v)} vertices, {len(f_raw)} faces); "
            "a patch needs at least one triangle.", n_vertices=len(v), n_faces=len(f_raw))
    if f_raw.dtype.kind == "f":
        if not np.all(np.isfinite(f_raw)) or np.any(f_raw != np.round(f_raw)):
            raise errors.InvalidArrayShape("faces must hold whole-number vertex indices.")
    elif f_raw.dtype.kind not in "iu":
        raise errors.InvalidArrayShape("faces must hold whole-number vertex indices.")
    f = f_raw.astype(np.int64, copy=False)  # f_raw is already np.array's own copy
    if not np.isfinite(v).all():  # (the per-row reduction only when something is wrong)
        idx = np.flatnonzero(~np.isfinite(v).all(axis=1))
        raise errors.NonFiniteCoordinates(
            f"{len(idx)} vertices have NaN or infinite coordinates "
            f"(0-based rows {_first(idx)}).", count=len(idx), vertices=_first(idx))
    _check_range(v)
    if index_base not in (0, 1):
        raise errors.InvalidIndexBase(
            f"index_base must be 0 or 1; got {index_base!r}.", index_base=str(index_base))
    if index_base:
        f -= index_base  # f is astype's own copy
    if f.min() < 0 or f.max() >= len(v):  # (the per-face mask only when something is wrong)
        out = (f < 0) | (f >= len(v))
        rows = np.flatnonzero(out.any(axis=1))
        lo, hi = index_base, len(v) - 1 + index_base
        raise errors.IndexOutOfRange(
            f"{len(rows)} faces use vertex indices outside {lo}..{hi} for {len(v)} vertices "
            f"with index_base={index_base} (face rows {_first(rows)}).",
            count=len(rows), faces=_first(rows), index_base=index_base)
    return v, f


def _digits(ratio: float) -> int:
    """Significant decimal digits of a shape ``ratio`` times smaller than its coordinates."""
    return round(-np.log10(np.finfo(np.float64).eps * ratio))


def _check_range(v: np.ndarray) -> None:
    """Refuse finite coordinates that break the arithmetic: too large (their squared cross
    products overflow), a mesh too small (they underflow), or a mesh so far from the origin
    for its size that its coordinates lose its shape's digits (see :data:`TOL`)."""
    cols = np.ascontiguousarray(v.T)  # reductions along rows of (3, n) are the fast ones
    hi, lo = cols.max(axis=1), cols.min(axis=1)
    largest = float(max(np.abs(hi).max(), np.abs(lo).max()))
    if largest > TOL.max_coordinate:
        raise errors.CoordinatesOutOfRange(
            f"A coordinate reaches {largest:.3g}; at most {TOL.max_coordinate:.0e} in "
            "absolute value is accepted (squared lengths and areas would overflow): scale "
            "the mesh to other units.", largest=largest, limit=TOL.max_coordinate)
    diagonal = math.hypot(*(hi - lo).tolist())  # scaled: no underflow of the squares
    if diagonal == 0.0:  # every vertex at one point: the duplicate check says so
        return
    if diagonal < TOL.min_extent:
        raise errors.CoordinatesOutOfRange(
            f"The mesh is {diagonal:.3g} across; at least {TOL.min_extent:.0e} is accepted "
            "(squared lengths and areas would underflow to zero): scale the mesh to other "
            "units.", diagonal=diagonal, limit=TOL.min_extent)
    if largest > TOL.max_offset_ratio * diagonal:
        raise errors.CoordinatesImprecise(
            f"The mesh is {diagonal:.3g} across but lies {largest:.3g} from the origin: its "
            f"coordinates keep fewer than {_digits(TOL.max_offset_ratio)} "
            "significant digits of its shape. Subtract a point of the mesh from every "
            "vertex (move it near the origin) and send it again.", diagonal=diagonal,
            largest=largest, limit=TOL.max_offset_ratio)


def _degenerate(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(m,) bool: a repeated index, or ``2 area / longest_edge^2 < TOL.degenerate_sine``."""
    f0, f1, f2 = np.ascontiguousarray(f.T)
    cols = np.ascontiguousarray(v.T)
    repeated = (f0 == f1) | (f1 == f2) | (f0 == f2)
    longest = np.maximum(np.maximum(squared_lengths(cols, f0, f1),
                                    squared_lengths(cols, f1, f2)), squared_lengths(cols, f2, f0))
    return _degenerate_mask(repeated, double_areas(cols, f0, f1, f2), longest)


def _degenerate_mask(repeated: np.ndarray, double_area: np.ndarray,
                     longest: np.ndarray) -> np.ndarray:
    """(m,) bool from a face's repeated-index flag, twice its area and its longest squared
    edge: sine < tol  <=>  double_area < tol * longest (longest == 0 is degenerate too)."""
    return repeated | ~(double_area >= TOL.degenerate_sine * longest) | (longest <= 0)


def _short_edges(v: np.ndarray, edges: np.ndarray, edge_sq: np.ndarray | None = None,
                 cols: np.ndarray | None = None) -> np.ndarray:
    """(k,) bool: edges shorter than ``TOL.duplicate_distance`` x bounding-box diagonal.

    ``edge_sq : (k,)``, when given, are the edges' squared lengths
    (:func:`~.geometry.squared_lengths`);
    ``cols : (3, n)``, when given, is ``v.T`` made contiguous.
    """
    cols = np.ascontiguousarray(v.T) if cols is None else cols
    # along the contiguous rows of (3, n), not the short axis of (n, 3) (much slower)
    diag = float(np.linalg.norm(cols.max(axis=1) - cols.min(axis=1)))
    if edge_sq is None:
        i, j = np.ascontiguousarray(edges.T)
        edge_sq = squared_lengths(cols, i, j)
    distinct = edges[:, 0] != edges[:, 1]  # a repeated index is a degenerate face instead
    limit = TOL.duplicate_distance * max(diag, np.finfo(float).tiny)
    return distinct & (edge_sq <= limit * limit)  # squared: no square root of every edge


def validate(vertices: np.ndarray, faces: np.ndarray) -> None:
    """Raise the first :class:`~flatten_core.errors.MeshError` that makes the mesh no disk.

    The order goes from data defects to topology, so the message names the most basic
    problem: duplicate vertices (a zero-length edge, which also makes its faces
    degenerate), degenerate faces, unreferenced vertices, non-manifold edges then vertices,
    several components, no boundary, several boundary loops, non-orientable, handles
    (Euler characteristic not 1), and last an orientation that is fixable but inconsistent.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64, 0-based, in range
    """
    _validate(vertices, faces)


#: From this many faces, validation's geometric half runs in a thread beside its topology
#: (numpy and csgraph release the GIL; measured in commit d19a7f9).
_THREADED_FACES = 100_000


def _geometry(v: np.ndarray, f: np.ndarray, table_of: Callable[[], topology.EdgeTable],
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Validation's geometric half: ``(k,)`` squared edge lengths, ``(k,)`` short-edge
    mask, ``(m,)`` degenerate-face mask and ``(m,)`` face areas.

    ``table_of()`` gives the edge table; the areas are computed before it is asked for, so
    that in a thread they overlap the table's sort.
    """
    cols = np.ascontiguousarray(v.T)
    f0, f1, f2 = np.ascontiguousarray(f.T)
    double_area = double_areas(cols, f0, f1, f2)
    repeated = (f0 == f1) | (f1 == f2) | (f0 == f2)
    del f0, f1, f2
    table = table_of()
    # Squared lengths once per unique edge: the duplicate check's, and (gathered through
    # the half-edges) every face's for the degeneracy check; |b - a|^2 == |a - b|^2 exactly.
    i, j = np.ascontiguousarray(table.edges.T)
    edge_sq = squared_lengths(cols, i, j)
    del i, j
    short = _short_edges(v, table.edges, edge_sq, cols)
    face_sq = edge_sq[table.edge_of_half].reshape(-1, 3)
    # column by column: faster than a reduction along the short axis
    longest = np.maximum(np.maximum(face_sq[:, 0], face_sq[:, 1]), face_sq[:, 2])
    del face_sq
    return edge_sq, short, _degenerate_mask(repeated, double_area, longest), 0.5 * double_area


def _topology(f: np.ndarray, table: topology.EdgeTable) -> tuple[int, list[np.ndarray], bool]:
    """Validation's topological half: face components, boundary loops, and whether every
    interior edge is already consistently oriented. Meaningful only on a mesh that passed
    the checks before it in :func:`validate` (it is computed early, beside the geometry)."""
    n_comp, _ = topology.face_components(f, table)
    return n_comp, topology.boundary_loops(f, table), bool(table.consistent_pairs.all())


def _validate(v: np.ndarray, f: np.ndarray,
              ) -> tuple[topology.EdgeTable, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`validate`, returning what it built: edge table, boundary loop, face areas and
    the squared lengths of the table's edges."""
    n = len(v)
    early = None
    if len(f) >= _THREADED_FACES:
        with ThreadPoolExecutor(max_workers=1) as pool:
            table_ready: Future[topology.EdgeTable] = Future()
            geometry = pool.submit(_geometry, v, f, table_ready.result)
            try:
                table = topology.edge_table(f)
            except BaseException as exc:  # the thread waits for the table: release it
                table_ready.set_exception(exc)
                raise
            table_ready.set_result(table)
            try:
                early = _topology(f, table)
            except Exception:  # noqa: BLE001 - a defect checked first; recomputed in order
                early = None
            edge_sq, short, deg, areas = geometry.result()
    else:
        table = topology.edge_table(f)
        edge_sq, short, deg, areas = _geometry(v, f, lambda: table)
    if short.any():
        pairs = table.edges[short]
        raise errors.DuplicateVertices(
            f"{len(pairs)} edges join vertices at the same position (first pair "
            f"{_first(pairs[0])}); a zero-length edge has no inverse-distance weight. "
            "Merge them or pass repair=true.", count=len(pairs), pairs=pairs[:_SHOW].tolist())
    if deg.any():
        idx = np.flatnonzero(deg)
        raise errors.DegenerateFaces(
            f"{len(idx)} faces have zero area or a repeated vertex (face rows {_first(idx)}); "
            "remove them or pass repair=true.", count=len(idx), faces=_first(idx))
    used = np.zeros(n, dtype=bool)
    used[f.reshape(-1)] = True
    if not used.all():
        idx = np.flatnonzero(~used)
        raise errors.UnreferencedVertices(
            f"{len(idx)} vertices are used by no face (rows {_first(idx)}); "
            "remove them or pass repair=true.", count=len(idx), vertices=_first(idx))
    over = table.face_count > 2
    if over.any():
        bad = table.edges[over]
        raise errors.NonManifoldEdges(
            f"{len(bad)} edges are shared by more than two faces (first {_first(bad[0])}); "
            "a flat pattern needs a surface, not a junction of sheets.",
            count=len(bad), edges=bad[:_SHOW].tolist())
    # The fan count (a graph labelling of all 3 m corners) is the dearest check, and it
    # is implied by the others: splitting a non-manifold vertex into its k fans gives a
    # connected, edge-manifold, orientable surface with a boundary and chi + k - 1, yet
    # such a surface has chi <= 1. So when one component, one loop, orientable and
    # chi == 1 all hold, no vertex is a bow tie; otherwise it runs first, to keep the
    # order of the errors.
    n_comp, loops, consistent = _topology(f, table) if early is None else early
    if consistent:  # the usual input: orientable as it is
        orientable, inconsistent = True, 0
    else:
        orientable, _, inconsistent = topology.orientation_classes(f, table)
    chi = n - len(table.edges) + len(f)  # V - E + F: every vertex is referenced (above)
    if not (n_comp == 1 and len(loops) == 1 and orientable and chi == 1):
        fans = topology.vertex_fan_counts(f, n, table)
        if (fans > 1).any():
            idx = np.flatnonzero(fans > 1)
            raise errors.NonManifoldVertices(
                f"{len(idx)} vertices join separate fans of faces (a bow tie; rows {_first(idx)}); "
                "split those vertices.", count=len(idx), vertices=_first(idx))
    if n_comp > 1:
        raise errors.SeveralComponents(
            f"The mesh has {n_comp} separate pieces; flatten one patch at a time "
            "(an unwelded triangle soup also looks like this).", count=int(n_comp))
    if not loops:
        raise errors.MeshClosed(
            "The mesh is closed (no boundary); cut it open along a seam into a disk first.")
    if len(loops) > 1:
        raise errors.MeshHasHoles(
            f"The mesh has {len(loops)} boundary loops (an outline and {len(loops) - 1} "
            f"holes, lengths {[len(x) for x in loops[:_SHOW]]}); fill the holes or cut them "
            "to the outline so that one loop remains.",
            count=len(loops), loop_sizes=[len(x) for x in loops])
    if not orientable:
        raise errors.MeshNonOrientable(
            "The surface is non-orientable (like a Moebius strip) and has no flat pattern "
            "without a cut.", inconsistent_edges=inconsistent)
    if chi != 1:
        genus = (1 - chi) // 2
        raise errors.MeshNotDisk(
            f"The mesh has one boundary but Euler characteristic {chi} (a disk has 1): "
            f"it has {genus} handle(s); cut them open first.", euler_characteristic=chi,
            handles=int(genus))
    if inconsistent:
        raise errors.InconsistentOrientation(
            f"{inconsistent} interior edges are traversed the same way by both their faces; "
            "reorient the faces consistently or pass repair=true.", count=inconsistent)
    return table, loops[0], areas, edge_sq


def repair_arrays(vertices: np.ndarray,
                  faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Fix what can be fixed without changing the surface, and say what changed.

    Merges vertices joined by a zero-length edge (not every coincident pair: that would
    zip a cut seam shut), drops faces that became or were degenerate and duplicate faces,
    drops unreferenced vertices, and reorients faces consistently when the surface is
    orientable. Topology defects (holes, handles, several pieces) are left to
    :func:`validate`.

    Returns
    -------
    vertices : (n', 3) float64
    faces : (m', 3) int64
    changes : list of str
        One sentence per kind of change made; empty when nothing changed.
    """
    v, f = vertices, faces
    changes: list[str] = []
    merged = np.zeros(len(v), dtype=bool)
    table = topology.edge_table(f)
    short = _short_edges(v, table.edges)
    if short.any():
        e = table.edges[short]
        g = sp.csr_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(v), len(v)))
        _, label = csgraph.connected_components(g, directed=False)
        first = np.full(label.max() + 1, len(v))
        np.minimum.at(first, label, np.arange(len(v)))
        f = first[label][f]
        merged = first[label] != np.arange(len(v))
        changes.append(f"merged {int(len(v) - len(np.unique(first[label])))} vertices joined "
                       "by zero-length edges into their neighbours")
    deg = _degenerate(v, f)
    if deg.any():
        f = f[~deg]
        changes.append(f"dropped {int(deg.sum())} degenerate faces (zero area or a repeated "
                       "vertex)")
    key = np.sort(f, axis=1)
    _, keep = np.unique(key, axis=0, return_index=True)
    if len(keep) < len(f):
        changes.append(f"dropped {len(f) - len(keep)} duplicate faces")
        f = f[np.sort(keep)]
    if len(f) == 0:
        raise errors.EmptyMesh("Repair removed every face: nothing is left to flatten.")
    used = np.zeros(len(v), dtype=bool)
    used[f.reshape(-1)] = True
    if not used.all():
        remap = np.cumsum(used) - 1
        if (~used & ~merged).any():
            changes.append(f"dropped {int((~used & ~merged).sum())} unreferenced vertices")
        v, f = v[used], remap[f]
    table = topology.edge_table(f)
    if not (table.face_count > 2).any():
        orientable, flip, inconsistent = topology.orientation_classes(f, table)
        if orientable and inconsistent:
            f = f.copy()
            f[flip] = f[flip][:, ::-1]
            changes.append(f"reoriented {int(flip.sum())} faces consistently")
    return v, f, changes


@dataclass(frozen=True, eq=False)
class Mesh:
    """A validated disk-topology triangle mesh; arrays are read-only.

    Attributes
    ----------
    vertices : (n, 3) float64
        Positions in the input's units.
    faces : (m, 3) int64
        0-based vertex indices, consistently oriented.
    repairs : tuple of str
        What :func:`repair_arrays` changed (empty when not asked or nothing to do).
    """

    vertices: np.ndarray
    faces: np.ndarray
    repairs: tuple[str, ...] = field(default=())

    @classmethod
    def from_arrays(cls, vertices, faces, index_base: int = 0, repair: bool = False) -> Mesh:
        """Validate arrays (optionally repair them) and build a :class:`Mesh`.

        Parameters
        ----------
        vertices : (n, 3) array_like of float
        faces : (m, 3) array_like of int
            Vertex indices starting at ``index_base`` (the paper's data is 1-based).
        index_base : {0, 1}
        repair : bool
            Apply :func:`repair_arrays` before validating; what it changed is in ``repairs``.

        Raises
        ------
        MeshError
            The first defect found, with its ``code``.
        """
        v, f = _coerce(vertices, faces, index_base)
        changes: list[str] = []
        if repair:
            v, f, changes = repair_arrays(v, f)
        table, loop, areas, edge_sq = _validate(v, f)
        v.setflags(write=False)
        f.setflags(write=False)
        mesh = cls(v, f, tuple(changes))
        # What validation built is the mesh's own derived data: keep the small parts
        # (cached_property reads the instance dict first, so these pre-fill its caches).
        # The full edge table (about 260 MB at a million vertices) is let go: the map needs
        # only the edges, and ``edge_table`` rebuilds it on demand.
        mesh.__dict__["edges"] = table.edges
        mesh.__dict__["boundary_loop"] = loop
        areas.setflags(write=False)
        mesh.__dict__["face_areas"] = areas
        # 3D edge lengths and faces per edge: what the weights and metrics need of the
        # table (27 MB at a million vertices instead of recomputing their gathers)
        lengths = np.sqrt(edge_sq, out=edge_sq)
        lengths.setflags(write=False)
        mesh.__dict__["edge_lengths"] = lengths
        counts = table.face_count.astype(np.uint8)  # 1 or 2 once validated
        counts.setflags(write=False)
        mesh.__dict__["edge_face_counts"] = counts
        return mesh

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_faces(self) -> int:
        return len(self.faces)

    @cached_property
    def edge_table(self) -> topology.EdgeTable:
        return topology.edge_table(self.faces)

    @cached_property
    def edges(self) -> np.ndarray:
        """(k, 2) int64 unique undirected edges, sorted (as in ``edge_table.edges``)."""
        return self.edge_table.edges

    @cached_property
    def edge_lengths(self) -> np.ndarray:
        """(k,) float64 3D length of each of :attr:`edges`, input units."""
        i, j = np.ascontiguousarray(self.edges.T)
        return np.sqrt(squared_lengths(np.ascontiguousarray(self.vertices.T), i, j))

    @cached_property
    def edge_face_counts(self) -> np.ndarray:
        """(k,) uint8 faces using each of :attr:`edges`: 1 on the boundary, 2 inside."""
        return self.edge_table.face_count.astype(np.uint8)

    @cached_property
    def boundary_loop(self) -> np.ndarray:
        """(b,) int64 the boundary loop, anticlockwise seen from the faces' normal side."""
        return topology.boundary_loops(self.faces, self.edge_table)[0]

    @cached_property
    def face_areas(self) -> np.ndarray:
        """(m,) float64 triangle areas, in squared input units."""
        return triangle_areas(self.vertices, self.faces)

    @cached_property
    def area(self) -> float:
        """Total surface area A = sum of triangle areas (paper Eq. 11)."""
        return float(self.face_areas.sum())
