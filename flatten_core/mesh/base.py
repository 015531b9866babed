"""The validated input: a triangle mesh of patches, each a disk or a disk with holes.

:meth:`Mesh.from_arrays` is the only door in. It coerces the arrays once, checks every
defect that would make a flattening fail or lie (each a :class:`~flatten_core.errors.MeshError`
subclass with a stable code), optionally repairs what can be repaired safely, and returns a
frozen :class:`Mesh` whose arrays are read-only.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from flatten_core import _csgraph as csgraph
from flatten_core import errors
from flatten_core.constants import TOL

from . import topology
from .geometry import double_areas, edge_lengths, squared_lengths, triangle_areas

__all__ = ["Mesh", "Patch", "MAX_PATCHES", "validate", "repair_arrays"]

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
    """Raise the first :class:`~flatten_core.errors.MeshError` that makes the mesh no set of
    flattenable patches.

    The order goes from data defects to topology, so the message names the most basic
    problem: duplicate vertices (a zero-length edge, which also makes its faces
    degenerate), degenerate faces, unreferenced vertices; then, for one patch (the faces
    joined through edges) or for each patch in turn, non-manifold edges then vertices, no
    boundary, non-orientable, handles (Euler characteristic not 2 - loops), and last an
    orientation that is fixable but inconsistent. Several patches are refused only when
    they share a vertex or number more than :data:`MAX_PATCHES`.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64, 0-based, in range
    """
    checked = _validate(vertices, faces)
    if checked.n_patches > 1:
        for patch in _split_patches(vertices, faces, checked):
            if patch.defect is not None:
                raise patch.defect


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


def _topology(f: np.ndarray, table: topology.EdgeTable,
              ) -> tuple[int, np.ndarray, list[np.ndarray], bool]:
    """Validation's topological half: face components (count and (m,) labels), boundary
    loops, and whether every interior edge is already consistently oriented. Meaningful
    only on a mesh that passed the checks before it in :func:`validate` (it is computed
    early, beside the geometry). The usual input (edge-manifold, consistently oriented,
    its boundary vertices each on one boundary loop once) takes the compiled pass
    (:func:`._topology_kernels.manifold_topology`, the same results) once numba is loaded
    (the release loads it: a process that only validates does not import it for this);
    any other input the graph route."""
    if "numba" in sys.modules and not (table.face_count > 2).any() and len(table.faces):
        from ._topology_kernels import manifold_topology

        faces = table.faces
        ok, n_comp, labels, consistent, flat, starts = manifold_topology(
            faces, table.face_count, table.half_edges_by_edge, table.edge_start,
            int(faces.max()) + 1)
        if ok and consistent:
            loops = [flat[starts[k]:starts[k + 1]].copy() for k in range(len(starts) - 1)]
            loops.sort(key=len, reverse=True)
            return int(n_comp), labels, loops, True
    n_comp, labels = topology.face_components(f, table)
    return (n_comp, labels, topology.boundary_loops(f, table),
            bool(table.consistent_pairs.all()))


def _edge_components(table: topology.EdgeTable) -> tuple[int, np.ndarray]:
    """Faces joined through any shared edge, non-manifold ones included: ``(count, (m,)
    int32 labels)`` numbered in order of first face (as :func:`topology.face_components`,
    which joins faces through two-face edges only)."""
    m = len(table.faces)
    first_face = table.half_edges_by_edge[table.edge_start] // 3
    graph = sp.coo_matrix((np.ones(3 * m, dtype=np.int8),
                           (np.arange(3 * m) // 3, first_face[table.edge_of_half])),
                          shape=(m, m)).tocsr()
    count, labels = csgraph.connected_components(graph, directed=False)
    return int(count), labels.astype(np.int32)


@dataclass(frozen=True)
class _Checked:
    """What :func:`_validate` built: the edge table, face areas, the squared lengths of the
    table's edges, and either the one patch's boundary loops or the patch labels."""

    table: topology.EdgeTable
    areas: np.ndarray
    edge_sq: np.ndarray
    n_patches: int
    loops: list[np.ndarray] | None  # one patch
    labels: np.ndarray | None  # several: (m,) int32 patch of each face


def _validate(v: np.ndarray, f: np.ndarray) -> _Checked:
    """:func:`validate` up to the split into patches (the checks of each patch of several
    are :func:`_split_patches`'), returning what it built."""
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
    if (table.face_count > 2).any():  # components through every edge, these included
        n_comp, labels = _edge_components(table)
        early = None
    else:
        early = _topology(f, table) if early is None else early
        n_comp, labels = early[0], early[1]
    if n_comp > 1:
        return _Checked(table, areas, edge_sq, n_comp, None, labels)
    return _Checked(table, areas, edge_sq, 1, _check_patch(f, table, n, early), None)


def _check_patch(f: np.ndarray, table: topology.EdgeTable, n: int,
                 early: tuple[int, np.ndarray, list[np.ndarray], bool] | None = None,
                 ) -> list[np.ndarray]:
    """The topology checks of one edge-connected patch of ``n`` vertices (``f`` may use
    any vertex ids), in :func:`validate`'s order; returns its boundary loops
    (:func:`topology.boundary_loops`' order). ``early``: :func:`_topology` of ``f``."""
    over = table.face_count > 2
    if over.any():
        bad = table.edges[over]
        raise errors.NonManifoldEdges(
            f"{len(bad)} edges are shared by more than two faces (first {_first(bad[0])}); "
            "a flat pattern needs a surface, not a junction of sheets.",
            count=len(bad), edges=bad[:_SHOW].tolist())
    # The fan count (a graph labelling of all 3 m corners) is the dearest check, and it
    # is implied by the others: splitting a non-manifold vertex into its k fans gives a
    # connected, edge-manifold, orientable surface with at least as many boundary loops
    # L and chi + k - 1, yet such a surface has chi <= 2 - L. So when one component, an
    # orientable surface and chi == 2 - L all hold, no vertex is a bow tie; otherwise it
    # runs first, to keep the order of the errors.
    n_comp, _, loops, consistent = _topology(f, table) if early is None else early
    if consistent:  # the usual input: orientable as it is
        orientable, inconsistent = True, 0
    else:
        orientable, _, inconsistent = topology.orientation_classes(f, table)
    chi = n - len(table.edges) + len(f)  # V - E + F: every vertex is referenced (above)
    n_loops = len(loops)
    if not (n_comp == 1 and n_loops and orientable and chi == 2 - n_loops):
        fans = topology.vertex_fan_counts(f, n, table)
        if (fans > 1).any():
            idx = np.flatnonzero(fans > 1)
            raise errors.NonManifoldVertices(
                f"{len(idx)} vertices join separate fans of faces (a bow tie; rows {_first(idx)}); "
                "split those vertices.", count=len(idx), vertices=_first(idx))
    if not loops:
        raise errors.MeshClosed(
            "The mesh is closed (no boundary); cut it open along a seam into a disk first.")
    if not orientable:
        raise errors.MeshNonOrientable(
            "The surface is non-orientable (like a Moebius strip) and has no flat pattern "
            "without a cut.", inconsistent_edges=inconsistent)
    if chi != 2 - n_loops:
        genus = (2 - n_loops - chi) // 2
        raise errors.MeshNotDisk(
            f"The mesh has {n_loops} boundary loop{'s' if n_loops > 1 else ''} (an outline "
            f"and {n_loops - 1} holes) but Euler characteristic {chi} (such a patch without "
            f"handles has {2 - n_loops}): it has {genus} handle(s); cut them open first.",
            euler_characteristic=chi, handles=int(genus), loops=n_loops)
    if inconsistent:
        raise errors.InconsistentOrientation(
            f"{inconsistent} interior edges are traversed the same way by both their faces; "
            "reorient the faces consistently or pass repair=true.", count=inconsistent)
    return loops


#: Most patches one mesh may hold: more pieces than this is taken for an unwelded
#: triangle soup (each triangle its own patch), refused as ``mesh_several_components``.
MAX_PATCHES = 1000


@dataclass(frozen=True, eq=False)
class Patch:
    """One edge-connected piece of a :class:`Mesh`.

    Attributes
    ----------
    number : int
        1, 2, ... in the order of each patch's first face (messages and labels use it).
    faces : (k,) int64
        Its rows of the mesh's ``faces``, ascending.
    vertices : (p,) int64
        Its rows of the mesh's ``vertices``, ascending: vertex i of ``mesh`` is
        ``vertices[i]`` of the whole.
    mesh : Mesh or None
        The patch as a validated mesh of its own (None when it has a defect).
    defect : MeshError or None
        Why it cannot be flattened: the error :func:`validate` names it by.
    """

    number: int
    faces: np.ndarray
    vertices: np.ndarray
    mesh: Mesh | None
    defect: errors.MeshError | None


def _in_patch(exc: errors.MeshError, number: int, count: int,
              faces: np.ndarray) -> errors.MeshError:
    """``exc`` of one patch of several, its sentence and details naming the patch."""
    return type(exc)(f"Patch {number} of {count} ({len(faces)} faces from face row "
                     f"{int(faces[0])}) cannot be flattened: {exc.message}",
                     **exc.details, patch=number, patch_faces=len(faces))


def _split_patches(v: np.ndarray, f: np.ndarray, checked: _Checked) -> tuple[Patch, ...]:
    """Each patch of a several-patch mesh, checked on its own (:func:`_check_patch`).

    Raises ``mesh_several_components`` above :data:`MAX_PATCHES` patches and
    ``mesh_non_manifold_vertex`` when two patches share a vertex (then no vertex can
    have one planar position).
    """
    count, labels = checked.n_patches, checked.labels
    if count > MAX_PATCHES:
        raise errors.SeveralComponents(
            f"The mesh has {count} separate pieces, more than the {MAX_PATCHES} patches one "
            "request lays out; an unwelded triangle soup looks like this: weld coincident "
            "vertices first.", count=int(count), limit=MAX_PATCHES)
    corner_patch = np.repeat(labels, 3)
    corner_vertex = f.reshape(-1)
    lo = np.full(len(v), count, dtype=np.int32)
    hi = np.full(len(v), -1, dtype=np.int32)
    np.minimum.at(lo, corner_vertex, corner_patch)
    np.maximum.at(hi, corner_vertex, corner_patch)
    shared = np.flatnonzero(lo != hi)
    if len(shared):
        k = shared[0]
        raise errors.NonManifoldVertices(
            f"{len(shared)} vertices are shared by patches that meet at no edge (a bow tie; "
            f"rows {_first(shared)}; vertex {int(k)} joins patches {int(lo[k]) + 1} and "
            f"{int(hi[k]) + 1}); split those vertices so that each patch has its own.",
            count=len(shared), vertices=_first(shared))
    by_patch = np.argsort(labels, kind="stable")
    starts = np.searchsorted(labels[by_patch], np.arange(count + 1))
    patches = []
    for k in range(count):
        rows = by_patch[starts[k]:starts[k + 1]]
        fk = f[rows]
        ids = np.unique(fk)
        table = topology.edge_table(fk)
        try:
            loops = _check_patch(fk, table, len(ids))
        except errors.MeshError as exc:
            patches.append(Patch(k + 1, rows, ids, None, _in_patch(exc, k + 1, count, rows)))
            continue
        local = np.searchsorted(ids, fk)
        sub_v = v[ids]
        sub_v.setflags(write=False)
        local.setflags(write=False)
        mesh = Mesh(sub_v, local)
        mesh.__dict__["patch_labels"] = np.zeros(len(rows), dtype=np.int32)
        # a monotone renumbering keeps the table's edge order: its edges are the sub-mesh's
        _prefill(mesh, np.searchsorted(ids, table.edges), table.face_count,
                 [np.searchsorted(ids, loop) for loop in loops], checked.areas[rows], None)
        patches.append(Patch(k + 1, rows, ids, mesh, None))
    return tuple(patches)


def _loop_length(vertices: np.ndarray, loop: np.ndarray) -> float:
    """3D length of a closed loop ``(b,)`` of vertex ids, input units."""
    return float(edge_lengths(vertices, np.stack([loop, np.roll(loop, -1)], axis=1)).sum())


def _prefill(mesh: Mesh, edges: np.ndarray, face_count: np.ndarray,
             loops: list[np.ndarray] | None, areas: np.ndarray,
             edge_sq: np.ndarray | None) -> None:
    """Keep what validation built as the mesh's derived data (``cached_property`` reads the
    instance dict first, so these pre-fill its caches). ``edge_sq`` (squared lengths of
    ``edges``) is turned into the lengths in place; None recomputes them."""
    mesh.__dict__["edges"] = edges
    if loops is not None and len(loops) > 1:
        lengths = [_loop_length(mesh.vertices, loop) for loop in loops]
        order = sorted(range(len(loops)), key=lambda i: -lengths[i])  # stable: ties keep
        mesh.__dict__["loops"] = tuple(loops[i] for i in order)
    elif loops is not None:  # (one loop or none: no order to find)
        mesh.__dict__["loops"] = tuple(loops)
    areas.setflags(write=False)
    mesh.__dict__["face_areas"] = areas
    # 3D edge lengths and faces per edge: what the weights and metrics need of the
    # table (27 MB at a million vertices instead of recomputing their gathers)
    if edge_sq is None:
        i, j = np.ascontiguousarray(edges.T)
        edge_sq = squared_lengths(np.ascontiguousarray(mesh.vertices.T), i, j)
    lengths = np.sqrt(edge_sq, out=edge_sq)
    lengths.setflags(write=False)
    mesh.__dict__["edge_lengths"] = lengths
    counts = face_count.astype(np.uint8)  # 1 or 2 once validated
    counts.setflags(write=False)
    mesh.__dict__["edge_face_counts"] = counts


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
    """A validated triangle mesh of one or more patches; arrays are read-only.

    A patch is a piece of faces joined through edges: a connected, oriented surface with
    one or more boundary loops and no handle (an outline and its holes). The patches of a
    several-patch mesh share no vertex; each is checked on its own (:attr:`patches`).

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
            The first defect found, with its ``code``. A defect of one patch of several
            is not raised here but kept in that patch's ``defect`` (the flattening raises
            it, or skips the patch when asked).
        """
        v, f = _coerce(vertices, faces, index_base)
        changes: list[str] = []
        if repair:
            v, f, changes = repair_arrays(v, f)
        checked = _validate(v, f)
        v.setflags(write=False)
        f.setflags(write=False)
        mesh = cls(v, f, tuple(changes))
        # What validation built is the mesh's own derived data: keep the small parts.
        # The full edge table (about 260 MB at a million vertices) is let go: the map needs
        # only the edges, and ``edge_table`` rebuilds it on demand.
        _prefill(mesh, checked.table.edges, checked.table.face_count, checked.loops,
                 checked.areas, checked.edge_sq)
        if checked.n_patches == 1:
            labels = np.zeros(len(f), dtype=np.int32)
        else:
            labels = checked.labels
            mesh.__dict__["patches"] = _split_patches(v, f, checked)
        labels.setflags(write=False)
        mesh.__dict__["patch_labels"] = labels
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
    def loops(self) -> tuple[np.ndarray, ...]:
        """Boundary loops, (b_i,) int64 each, longest in 3D first: for one patch its
        outline, then its holes. Each runs with its faces (the surface on its left), so
        the outline is anticlockwise seen from the faces' normal side, a hole clockwise."""
        loops = topology.boundary_loops(self.faces, self.edge_table)
        return tuple(sorted(loops, key=lambda loop: -_loop_length(self.vertices, loop)))

    @property
    def boundary_loop(self) -> np.ndarray:
        """(b,) int64 the longest boundary loop (:attr:`loops`' first): a patch's outline."""
        return self.loops[0]

    @cached_property
    def patch_labels(self) -> np.ndarray:
        """(m,) int32 the patch of each face, 0, 1, ... in order of first face."""
        return _edge_components(self.edge_table)[1]

    @property
    def n_patches(self) -> int:
        return int(self.patch_labels.max()) + 1 if len(self.faces) else 0

    @cached_property
    def patches(self) -> tuple[Patch, ...]:
        """Each patch with its faces, vertices, and its own :class:`Mesh` or its defect;
        a one-patch mesh is its own only patch."""
        if self.n_patches == 1:
            return (Patch(1, np.arange(self.n_faces), np.arange(self.n_vertices), self, None),)
        checked = _Checked(self.edge_table, self.face_areas, np.zeros(0), self.n_patches,
                           None, self.patch_labels)
        return _split_patches(self.vertices, self.faces, checked)

    @cached_property
    def boundary_length(self) -> float:
        """3D length of all the boundary loops (outlines and holes), input units."""
        return float(sum(_loop_length(self.vertices, loop) for loop in self.loops))

    @cached_property
    def face_areas(self) -> np.ndarray:
        """(m,) float64 triangle areas, in squared input units."""
        return triangle_areas(self.vertices, self.faces)

    @cached_property
    def area(self) -> float:
        """Total surface area A = sum of triangle areas (paper Eq. 11)."""
        return float(self.face_areas.sum())
