"""Splices: a patch cut into pieces where its pattern cannot meet a strain limit in one.

A dart releases an angle deficit (a bump's cap, a fingertip): its sides part as the
pattern opens. A saddle's excess angle cannot be released so: the sides of a slit through
it would have to overlap, a one-to-one pattern presses them together, and its edges take
the strain (docs/darts.md). Shops cut such a part into pieces and seam them (a glove's
fourchettes, a sail's panels, a composite ply's splices). :func:`pieces_until` cuts the
patch in two across its most strained vertex, flattens each piece, and cuts the most
strained piece again, until every piece meets the limit or ``max_pieces`` is reached,
then joins pieces again where their union still meets it (:func:`merge_pieces`);
:func:`smooth_pieces` then runs each seam along a smooth curve through the faces instead
of the staircase of edges the cuts followed, and :func:`split_mesh` gives each piece its
own copies of the vertices on its seams, so the pieces become the patches of one mesh,
laid out as several patches are (:mod:`flatten_core.layout.sheet`).
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from flatten_core import errors
from flatten_core.mesh import Mesh
from flatten_core.mesh.topology import face_neighbours

from .seam_curves import (
    CURVE_ROUNDS,
    Refined,
    curve_field,
    side_field,
    smooth_field,
    split_along,
)

__all__ = ["DARTS_FIRST", "DARTS_FIRST_REACH", "SMOOTH_LEVELS", "halve", "split_mesh",
           "seam_edges", "submesh",
           "pieces_until", "merge_pieces", "smooth_pieces", "smooth_until", "warm_start",
           "strain_start"]

#: With darts, the most a patch gets in one piece before it is cut into pieces: a dart
#: or two is a shorter seam than a cut across (nefertiti at 0.10: one dart, or 3 pieces).
DARTS_FIRST = 3
#: ... tried only when the one-piece pattern's worst strain is within this many times the
#: limit: a few darts lower it a few fold at most, and on a large patch they cost several
#: releases of the whole before the first cut (docs/darts.md).
DARTS_FIRST_REACH = 3.0
#: A seam's vertices with more angle defect than this (radians, either sign) stay on it
#: when the seam is smoothed (:func:`smooth_pieces`): a cut through a cone's tip released
#: it, and a pattern with the tip inside again strains past the limit. Tried in turn on
#: a seam whose smoothing took a piece past the limit (:func:`smooth_until`); fewer
#: pins, a smoother seam.
PIN_DEFECTS = (0.3, 0.1, 0.03)
#: How a seam is smoothed, tried in turn on a seam while the smoothing takes one of its
#: pieces past the limit (:func:`smooth_until`): ``(how, defect, rounds)``, its path averaged
#: into a curve ``rounds`` times (:func:`.seam_curves.curve_field`; ``"field"``, the zero
#: set of its pieces' +-1 field averaged, :func:`.seam_curves.smooth_field`, is nearer
#: the cut's path), with its vertices past a :data:`PIN_DEFECTS` angle defect held.
#: Whether a piece near the limit still meets it once its seams are curves turns on
#: small moves of the curve (a piece's worst strain is no smooth function of its
#: outline): a curve of fewer rounds, about as smooth, is tried before more pins, and
#: fewest rounds last. Only levels that were a seam's first to hold on the study meshes
#: are kept: each level a seam tries costs up to three releases of each of its pieces
#: (docs/darts.md).
SMOOTH_LEVELS = (("curve", PIN_DEFECTS[0], CURVE_ROUNDS), ("curve", PIN_DEFECTS[0], 8),
                 ("curve", PIN_DEFECTS[1], CURVE_ROUNDS), ("curve", PIN_DEFECTS[0], 4))
#: The releases :func:`smooth_until` may spend, per piece, on the levels after the first
#: (every seam tries the first): a count, not a clock, so the pattern does not depend on
#: the machine; the seams not yet on a curve when it is spent stay along their edges.
SMOOTH_RELEASES = 2
#: :func:`strain_start`: the power of its sums over the edges' strains and the faces' area
#: changes (a smooth stand-in for their worst), the area change's scale over the limit
#: (a folded face's area ratio is negative, far past it), its L-BFGS iterations at most
#: (a count, not a clock) and the share of the limit its worst edge aims under.
STRAIN_POWER, STRAIN_AREA, STRAIN_ITERATIONS, STRAIN_AIM = 8, 4.0, 3000, 0.9
#: A piece smaller than this (faces) is not cut again, and no cut leaves one smaller: a
#: coarse mesh's fingertip or horn, one vertex of large angle deficit in a few faces,
#: meets a limit only once that vertex lies on a seam (docs/darts.md).
MIN_PIECE_FACES = 4
#: Neighbours a piece is tried joined with, longest shared seam first
#: (:func:`merge_pieces`).
MERGE_TRIES = 2
#: A piece under this share of the patch's area is tried joined with every neighbour that
#: meets the limit, not :data:`MERGE_TRIES` of them: a fragment is kept only where the
#: limit needs it.
SMALL_PIECE = 0.02
#: A smoothed seam's field may leave islands of one side in the other near the band it
#: is taken over (:func:`.seam_curves.curve_field`); islands of under this share of the
#: two pieces' faces join the side about them (:func:`_two_parts`).
STRAY_SHARE = 0.05
#: Rings of vertices about the first arm of a cut over a vertex that its second arm
#: keeps out of (:func:`_through`).
ARM_RINGS = 2
#: Neither side of a cut may hold less than this share of the piece's faces.
MIN_SIDE_SHARE = 0.1
#: Where a cut is tried when the one through the worst vertex fails: these quantiles of
#: the faces' ``d_a - d_b`` (the middle first).
SIDE_QUANTILES = (0.5, 0.35, 0.65, 0.2, 0.8)


def submesh(mesh: Mesh, rows: np.ndarray) -> tuple[Mesh, np.ndarray]:
    """The faces ``rows`` of ``mesh`` as a validated mesh of their own, and its (p,)
    vertex ids in ``mesh``, ascending."""
    ids, local = np.unique(mesh.faces[rows], return_inverse=True)
    return Mesh.from_arrays(mesh.vertices[ids], local.reshape(-1, 3)), ids


def _graph(mesh: Mesh) -> sp.csr_matrix:
    i, j = mesh.edges.T
    w = mesh.edge_lengths
    n = mesh.n_vertices
    return sp.csr_matrix((np.r_[w, w], (np.r_[i, j], np.r_[j, i])), shape=(n, n))


def _shortest_path(graph: sp.csr_matrix, start: int, ends: np.ndarray) -> list[int] | None:
    """The shortest path over ``graph`` from ``start`` to the nearest of ``ends`` (bool
    (N,) mask), as vertex ids from ``start``; None when none is reachable."""
    d, pred = csgraph.dijkstra(graph, indices=start, return_predecessors=True)
    ends = np.flatnonzero(ends & np.isfinite(d))
    if not len(ends):
        return None
    path = [int(ends[np.argmin(d[ends])])]
    while path[-1] != start:
        path.append(int(pred[path[-1]]))
    return path[::-1]


def _components(neighbours: np.ndarray, joined: np.ndarray) -> tuple[int, np.ndarray]:
    """The number and (m,) int64 labels of the parts the faces fall into when each is
    joined only across the edges ``joined`` (m, 3) bool marks (``neighbours`` >= 0 there)."""
    m = len(neighbours)
    rows = np.repeat(np.arange(m), 3)[joined.reshape(-1)]
    cols = neighbours.reshape(-1)[joined.reshape(-1)]
    count, labels = csgraph.connected_components(
        sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(m, m)), directed=False)
    return count, labels.astype(np.int64)


def _cut_along(mesh: Mesh, neighbours: np.ndarray, paths: list[list[int]],
               ) -> tuple[int, np.ndarray]:
    """:func:`_components` of ``mesh``'s faces with the edges of ``paths`` cut."""
    n = mesh.n_vertices
    f = mesh.faces
    a, b = f.reshape(-1), np.roll(f, -1, axis=1).reshape(-1)
    cut = np.concatenate([np.minimum(p[:-1], p[1:]) * n + np.maximum(p[:-1], p[1:])
                          for p in map(np.asarray, paths)])
    crossing = np.isin(np.minimum(a, b) * n + np.maximum(a, b), cut).reshape(-1, 3)
    return _components(neighbours, (neighbours >= 0) & ~crossing)


def halve(mesh: Mesh, worst: np.ndarray, max_strain: float) -> np.ndarray | None:
    """Face labels (m,) int64, 0 ... k - 1, of a cut of ``mesh`` into pieces, or None.

    The cut runs through the vertex with the largest ``worst`` (N,) (each vertex's largest
    edge strain) between the two ends of the patch's longest extent through it (``a``
    the vertex farthest from it in 3D along the edges, ``b`` the farthest from ``a``):
    the faces nearer ``a`` than that vertex is, relative to ``b`` (``d_a - d_b`` below
    its value there), go to one side, the rest to the other, so the seam crosses the
    patch where it is most strained. When that leaves a side under
    :data:`MIN_SIDE_SHARE` of the faces, or a piece that is not a mesh of its own, the
    seam is moved to :data:`SIDE_QUANTILES` of ``d_a - d_b`` in turn. No piece may have
    more loops than the patch: a ring cut (around a finger) would give the rest a hole,
    and a disk's one-to-one pattern is what the release keeps. A face with two neighbours
    across the seam changes side, and a part smaller than :data:`MIN_PIECE_FACES` joins
    the other side. Each side's edge-connected parts are pieces. When no such cut gives
    valid pieces (on a hand every cut across a finger is a ring), the cut runs along the
    surface instead, over its most curved strained vertex (:func:`_through`); when that
    fails too (a closed surface with a small hole), a ring cut is taken and the piece it
    leaves with a hole is cut in two between its loops (:func:`_split_ring`). A piece of
    under ``2 *`` :data:`MIN_PIECE_FACES` faces is cut only along, through a strained
    interior vertex (a fan about a horn's tip or a saddle, which meets a limit only with
    that vertex on its outline). None when nothing works.
    """
    graph = _graph(mesh)
    neighbours = face_neighbours(mesh.faces)
    if mesh.n_faces < 2 * MIN_PIECE_FACES:  # only through a strained vertex (a fan)
        return _through(mesh, graph, neighbours, worst, max_strain)
    w = int(np.argmax(worst))
    a = int(np.argmax(np.where(np.isfinite(d := csgraph.dijkstra(graph, indices=w)), d, -1)))
    da = csgraph.dijkstra(graph, indices=a)
    b = int(np.argmax(np.where(np.isfinite(da), da, -1)))
    db = csgraph.dijkstra(graph, indices=b)
    level = (da - db)[mesh.faces].mean(axis=1)
    tries = [float(da[w] - db[w])] + [float(np.quantile(level, q)) for q in SIDE_QUANTILES]
    for threshold in tries:
        labels = _level_cut(level, threshold, neighbours)
        if labels is not None and _all_valid(mesh, labels, len(mesh.loops)):
            return labels
    labels = _through(mesh, graph, neighbours, worst, max_strain)
    if labels is not None:
        return labels
    for threshold in tries:  # ring cuts, each ringed piece then opened into two
        labels = _level_cut(level, threshold, neighbours)
        if labels is not None:
            labels = _open_rings(mesh, labels)
        if labels is not None and _all_valid(mesh, labels, len(mesh.loops)):
            return labels
    return None


def _level_cut(level: np.ndarray, threshold: float, neighbours: np.ndarray,
               ) -> np.ndarray | None:
    """Labels of the parts of the faces below and above ``threshold`` of ``level`` (m,),
    or None when a side holds under :data:`MIN_SIDE_SHARE` of them (:func:`_parts`)."""
    side = (level < threshold).astype(np.int64)
    share = side.mean()
    if min(share, 1.0 - share) < MIN_SIDE_SHARE:
        return None
    across = np.where(neighbours >= 0, side[np.maximum(neighbours, 0)], side[:, None])
    side = np.where((across != side[:, None]).sum(axis=1) >= 2, 1 - side, side)
    return _parts(neighbours, side)


def _open_rings(mesh: Mesh, labels: np.ndarray) -> np.ndarray | None:
    """``labels`` with each piece that has more loops than ``mesh`` (a ring cut gave it a
    hole) cut in two by :func:`_split_ring`; None when one cannot be."""
    labels = labels.copy()
    for k in range(int(labels.max()) + 1):
        rows = np.flatnonzero(labels == k)
        piece, _ = submesh(mesh, rows)
        if len(piece.loops) <= len(mesh.loops):
            continue
        halves = _split_ring(piece)
        if halves is None:
            return None
        labels[rows[halves == 1]] = labels.max() + 1
    return labels


def _split_ring(mesh: Mesh) -> np.ndarray | None:
    """Face labels 0 / 1 of ``mesh`` (two loops or more) cut along two paths from its
    longest loop to its next: the shortest, and the shortest from the longest loop's
    vertex half way round from the first's start that keeps off the first and its
    neighbours, so the band between the loops falls into two disks; None when there is
    no such second path or a half is under :data:`MIN_SIDE_SHARE` of the faces."""
    n = mesh.n_vertices
    outer, inner = mesh.loops[0], mesh.loops[1]
    i, j = mesh.edges.T
    on = np.full(n, -1)
    for k, loop in enumerate(mesh.loops):
        on[loop] = k
    keep = ~((on[i] >= 0) & (on[i] == on[j]))  # not along a loop
    w = mesh.edge_lengths[keep]
    graph = sp.csr_matrix((np.r_[w, w], (np.r_[i[keep], j[keep]], np.r_[j[keep], i[keep]])),
                          shape=(n, n))

    on_inner = np.zeros(n, dtype=bool)
    on_inner[inner] = True
    d = csgraph.dijkstra(graph, indices=inner, min_only=True)
    first = _shortest_path(graph, int(outer[np.argmin(d[outer])]), on_inner)
    if first is None:
        return None
    at = int(np.flatnonzero(outer == first[0])[0])
    start = int(outer[(at + len(outer) // 2) % len(outer)])
    blocked = np.zeros(n, dtype=bool)
    blocked[first] = True
    blocked |= (abs(graph) @ blocked.astype(np.float64)) > 0
    blocked[start] = False
    free = sp.diags((~blocked).astype(np.float64))
    second = _shortest_path(free @ graph @ free, start, on_inner & ~blocked)
    if second is None:
        return None
    count, labels = _cut_along(mesh, face_neighbours(mesh.faces), [first, second])
    if count != 2 or np.bincount(labels).min() < max(MIN_PIECE_FACES,
                                                       MIN_SIDE_SHARE * mesh.n_faces):
        return None
    return labels


def _through(mesh: Mesh, graph: sp.csr_matrix, neighbours: np.ndarray,
             worst: np.ndarray, max_strain: float) -> np.ndarray | None:
    """Face labels of a cut along a path from the boundary over the most curved strained
    vertex ``w`` and back to the boundary, or None.

    ``w``: of the interior vertices with an edge past ``max_strain`` (all interior ones
    when none is), the one with the most angle deficit about it
    (:func:`.darts.curvature_score`: a cone's tip, a fingertip). One arm is
    the shortest path in 3D from ``w`` to the boundary, the other the shortest that keeps
    :data:`ARM_RINGS` rings away from the first outside ``w``'s own rings and ends
    there too, so the two leave ``w`` on opposite sides: a finger is cut front from back,
    as a glove's pattern is, where every cut across it would be a ring. None when no
    second arm exists, or the pieces are invalid or one holds under
    :data:`MIN_SIDE_SHARE` of the faces.
    """
    from .darts import curvature_score

    n = mesh.n_vertices
    m = mesh.n_faces
    inner = np.ones(n, dtype=bool)
    inner[np.concatenate(mesh.loops)] = False
    strained = inner & (worst > max_strain)
    if not strained.any() and m < 2 * MIN_PIECE_FACES:
        return None
    pool = np.flatnonzero(strained if strained.any() else inner)
    if not len(pool):
        return None
    w = int(pool[np.argmax(curvature_score(mesh)[pool])])
    hops = graph.copy()
    hops.data[:] = 1.0

    def rings(seeds: list[int]) -> np.ndarray:
        near = np.zeros(n, dtype=bool)
        near[seeds] = True
        for _ in range(ARM_RINGS):
            near |= (hops @ near.astype(np.float64)) > 0
        return near

    first = _shortest_path(graph, w, ~inner)
    if first is None:
        return None
    near = rings(first)
    allowed = ~(near & ~rings([w]))
    allowed[first[1:]] = False
    allowed[w] = True
    keep = sp.diags(allowed.astype(np.float64))
    second = _shortest_path(keep @ graph @ keep, w, ~near & ~inner)
    if second is None:  # a piece too small for rings between the arms
        second = _opposite_arm(graph, w, first, inner)
    if second is None:
        return None
    count, labels = _cut_along(mesh, neighbours, [first, second])
    if count < 2 or np.bincount(labels).min() < max(min(MIN_PIECE_FACES, m // 2),
                                                      MIN_SIDE_SHARE * m):
        return None
    return labels if _all_valid(mesh, labels, len(mesh.loops)) else None


def _opposite_arm(graph: sp.csr_matrix, w: int, first: list[int], inner: np.ndarray,
                  ) -> list[int] | None:
    """A second arm from ``w`` to the boundary, off the ``first``: through the neighbour
    of ``w`` the most edges round from the first's (over the graph without ``w``), then
    the shortest path to the boundary; None when there is none."""
    n = graph.shape[0]
    off = np.ones(n)
    off[w] = 0.0
    around = csgraph.dijkstra(sp.diags(off) @ graph @ sp.diags(off), indices=first[1],
                              unweighted=True)  # hops: as many faces on each side
    ring = np.setdiff1d(graph[w].indices, first)
    ring = ring[np.isfinite(around[ring])]
    if not len(ring):
        return None
    u = int(ring[np.argmax(around[ring])])
    if not inner[u]:
        return [w, u]
    off[first] = 0.0
    rest = _shortest_path(sp.diags(off) @ graph @ sp.diags(off), u, ~inner & (off > 0))
    return None if rest is None else [w, *rest]


def _parts(neighbours: np.ndarray, side: np.ndarray) -> np.ndarray | None:
    """Labels of the edge-connected parts of each side (a part smaller than
    :data:`MIN_PIECE_FACES` joins the other side first), or None when one part is left."""
    for _ in range(2):
        joined = (neighbours >= 0) & (side[np.maximum(neighbours, 0)] == side[:, None])
        count, labels = _components(neighbours, joined)
        small = np.bincount(labels)[labels] < MIN_PIECE_FACES
        if not small.any():
            break
        side = np.where(small, 1 - side, side)
    if count < 2 or small.any():
        return None
    return labels


def _two_parts(neighbours: np.ndarray, side: np.ndarray) -> np.ndarray | None:
    """:func:`_parts` of ``side`` with each side's parts but its largest joined to the
    other side first (islands a curve's field leaves off it), when together they hold
    under :data:`STRAY_SHARE` of the faces; else as :func:`_parts` gives them."""
    side = np.asarray(side, dtype=np.int64).copy()
    for _ in range(3):
        joined = (neighbours >= 0) & (side[np.maximum(neighbours, 0)] == side[:, None])
        count, labels = _components(neighbours, joined)
        if count <= 2:
            break
        size = np.bincount(labels)
        part_side = np.zeros(count, dtype=np.int64)
        part_side[labels] = side
        largest = np.zeros(count, dtype=bool)
        for s_ in (0, 1):
            ids = np.flatnonzero(part_side == s_)
            if len(ids):
                largest[ids[np.argmax(size[ids])]] = True
        stray = ~largest[labels]
        if stray.sum() >= STRAY_SHARE * len(side):
            break
        side = np.where(stray, 1 - side, side)
    return _parts(neighbours, side)


def _all_valid(mesh: Mesh, labels: np.ndarray, most_loops: int) -> bool:
    """Whether each labelled piece is :func:`_valid_piece`."""
    return all(_valid_piece(mesh, np.flatnonzero(labels == k), most_loops) is not None
               for k in range(int(labels.max()) + 1))


def _valid_piece(mesh: Mesh, rows: np.ndarray, most_loops: int) -> Mesh | None:
    """The faces ``rows`` as a mesh of their own (:func:`submesh`) when they are one (no
    vertex joining two of its fans, no handle), in one part, with at most ``most_loops``
    boundary loops; else None."""
    try:
        piece, _ = submesh(mesh, rows)
    except errors.MeshError:
        return None
    return piece if piece.n_patches == 1 and len(piece.loops) <= most_loops else None


def split_mesh(mesh: Mesh, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``mesh``'s faces with each piece on vertices of its own.

    A vertex on the seams of several pieces keeps its id in the lowest-numbered of them
    and gets a copy in each other, ids ``n`` onwards.

    Returns
    -------
    faces : (m, 3) int64
        The faces row for row, on the split vertex ids.
    source : (N,) int64
        For each split vertex, the input vertex it came from (``source[:n]`` is
        ``arange(n)``).
    """
    n = mesh.n_vertices
    corner = mesh.faces.reshape(-1)
    piece = np.repeat(labels, 3)
    pairs, at = np.unique(corner * (int(labels.max()) + 1) + piece, return_inverse=True)
    vertex = pairs // (int(labels.max()) + 1)
    first = np.r_[True, vertex[1:] != vertex[:-1]]  # the lowest piece of each vertex
    ids = np.where(first, vertex, n + np.cumsum(~first) - 1)
    source = np.concatenate([np.arange(n), vertex[~first]]).astype(np.int64)
    return ids[at].reshape(-1, 3).astype(np.int64), source


def seam_edges(mesh: Mesh, labels: np.ndarray) -> np.ndarray:
    """(s, 2) int64 the edges of ``mesh`` whose two faces lie in different pieces."""
    neighbours = face_neighbours(mesh.faces)
    f = np.repeat(np.arange(mesh.n_faces), 3).reshape(-1, 3)
    cross = (neighbours >= 0) & (labels[np.maximum(neighbours, 0)] != labels[:, None])
    cross &= f < neighbours  # each edge once
    a = mesh.faces[cross]
    b = np.roll(mesh.faces, -1, axis=1)[cross]
    return np.sort(np.stack([a, b], axis=1), axis=1)


def pieces_until(mesh: Mesh, first: Any, flatten_piece: Callable[[Mesh], Any],
                 max_strain: float, max_pieces: int,
                 deadline: float | None = None,
                 clock: Callable[[], float] | None = None,
                 progress: Callable[[float], None] | None = None,
                 ) -> tuple[np.ndarray, list[Any], str]:
    """Cut ``mesh`` into pieces until each one's pattern meets ``max_strain``.

    The most strained piece is cut by :func:`halve` and its pieces flattened by
    ``flatten_piece``, as long as some piece fails the limit and fewer than
    ``max_pieces`` exist; then :func:`merge_pieces`.

    Parameters
    ----------
    mesh : Mesh
        The patch.
    first : FlattenResult
        Its pattern in one piece.
    flatten_piece : callable
        ``flatten_piece(piece_mesh) -> FlattenResult``.
    max_strain, max_pieces
        The limit, and the most pieces.
    deadline, clock
        ``clock()`` time after which no piece is cut.
    progress : callable, optional
        ``progress(share)`` after each cut: the share of the faces in pieces that meet
        the limit (it never decreases: a cut piece had failed it).

    Returns
    -------
    labels : (m,) int64
        Each face's piece, 0 ... k - 1.
    results : list of FlattenResult
        Each piece's pattern, of :func:`submesh` of its faces.
    stop : str
        ``limit_met``, ``cap`` (``max_pieces`` reached, or no piece left that can be cut),
        or ``time_limit``.
    """
    from .darts import vertex_strain

    rows = [np.arange(mesh.n_faces)]
    results = [first]
    failed = set()  # the face rows of each piece cut: their pattern failed the limit
    # the failing pieces, most strained first: (-worst strain, index)
    heap = [(-first.metrics.strain_max, 0)] if not first.metrics.limit_met else []
    stop = "limit_met"
    while heap:
        if len(rows) >= max_pieces:
            stop = "cap"
            break
        if deadline is not None and clock() >= deadline:
            stop = "time_limit"
            break
        _, k = heapq.heappop(heap)
        piece = results[k].mesh  # the piece its pattern is of (:func:`submesh`)
        labels = halve(piece, vertex_strain(piece, results[k].metrics.edge_strain),
                       max_strain)
        if labels is None or len(rows) - 1 + int(labels.max()) + 1 > max_pieces:
            stop = "cap"  # this piece stays as it is; the next may still be cut
            continue
        whole = rows[k]
        failed.add(whole.tobytes())
        for part in range(int(labels.max()) + 1):
            own = whole[labels == part]
            r = flatten_piece(submesh(mesh, own)[0])
            index = k if part == 0 else len(rows)
            if part == 0:
                rows[k], results[k] = own, r
            else:
                rows.append(own)
                results.append(r)
            if not r.metrics.limit_met:
                heapq.heappush(heap, (-r.metrics.strain_max, index))
        if progress is not None:
            progress(sum(len(own) for own, r in zip(rows, results, strict=True)
                         if r.metrics.limit_met) / mesh.n_faces)
    rows, results = merge_pieces(mesh, rows, results, flatten_piece, deadline, clock,
                                 failed)
    if stop == "limit_met" and not all(r.metrics.limit_met for r in results):
        stop = "cap"
    elif all(r.metrics.limit_met for r in results):
        stop = "limit_met"
    return _labels(mesh.n_faces, rows), results, stop


def _labels(m: int, rows: list[np.ndarray]) -> np.ndarray:
    """(m,) int64 each face's piece, ``rows`` the pieces' face rows."""
    labels = np.zeros(m, dtype=np.int64)
    for k, own in enumerate(rows):
        labels[own] = k
    return labels


def merge_pieces(mesh: Mesh, rows: list[np.ndarray], results: list[Any],
                 flatten_piece: Callable[[Mesh], Any], deadline: float | None = None,
                 clock: Callable[[], float] | None = None,
                 failed: set[bytes] | None = None,
                 ) -> tuple[list[np.ndarray], list[Any]]:
    """``rows`` (each piece's ascending face rows of ``mesh``) and ``results`` (their
    patterns) with pieces that meet the limit joined again where their union, flattened
    by ``flatten_piece``, still does: the cuts of :func:`pieces_until` halve the most
    strained piece and often leave a small one beside a seam that needed no cut there.
    Smallest piece first, each tried with its neighbours that meet the limit, longest
    shared seam first, until :data:`MERGE_TRIES` unions were flattened (all of them for a
    piece under :data:`SMALL_PIECE` of the area); a union must be
    a piece of its own (:func:`_valid_piece`) and not one of ``failed``
    (``rows.tobytes()`` of face sets whose pattern is known to fail: the pieces
    :func:`pieces_until` cut, so two halves are not flattened again as the whole they
    were cut from). Nothing is joined after ``clock()`` passes ``deadline``."""
    if len(rows) < 2:
        return rows, results
    failed = set() if failed is None else failed
    neighbours = face_neighbours(mesh.faces)
    f = mesh.faces
    length = np.linalg.norm(mesh.vertices[f] - mesh.vertices[np.roll(f, -1, axis=1)],
                            axis=2)
    labels = _labels(mesh.n_faces, rows)
    area = mesh.face_areas
    total = float(area.sum())
    for k in sorted(range(len(rows)), key=lambda k: len(rows[k])):
        if deadline is not None and clock() >= deadline:
            break
        if not len(rows[k]) or not results[k].metrics.limit_met:  # joined, or failing
            continue
        across = neighbours[rows[k]]
        seam = (across >= 0) & (labels[np.maximum(across, 0)] != k)
        shared = np.bincount(labels[across[seam]], weights=length[rows[k]][seam],
                             minlength=len(rows))
        tries = [j for j in np.argsort(-shared)
                 if shared[j] > 0 and results[j].metrics.limit_met]
        flattened = 0
        for j in tries:
            union = np.sort(np.concatenate([rows[j], rows[k]]))
            piece = None if union.tobytes() in failed else _valid_piece(mesh, union,
                                                                        len(mesh.loops))
            if piece is None:
                continue
            if flattened == MERGE_TRIES and area[rows[k]].sum() >= SMALL_PIECE * total:
                break
            flattened += 1
            r = flatten_piece(piece)
            if r.metrics.limit_met:
                labels[rows[k]] = j
                rows[j], results[j], rows[k] = union, r, rows[k][:0]
                break
            failed.add(union.tobytes())
    keep = [k for k in range(len(rows)) if len(rows[k])]
    return [rows[k] for k in keep], [results[k] for k in keep]


def smooth_pieces(mesh: Mesh, labels: np.ndarray, pins: dict | None = None,
                  ) -> tuple[Refined, np.ndarray]:
    """The pieces ``labels`` (m,) of ``mesh`` with each seam along a smooth curve through
    the faces rather than the staircase of edges its cut followed.

    Seam by seam (each pair of pieces ``a < b`` that share one, in order), over the faces
    of both: the seam's chains of edges smoothed into curves and the signed distance
    across the surface from them (:func:`.seam_curves.curve_field`, positive in ``a``,
    averaged the level's rounds;
    ``pins[(a, b)]`` a level of :data:`SMOOTH_LEVELS` (default its first) says this, or
    the +-1 field of the two pieces averaged, :func:`.seam_curves.smooth_field`), the
    seam's ends held at 0 (where it meets the boundary or a third piece's seam; a
    closed chain has none), and its vertices of more angle defect than the level's
    (the cone tips a cut ran through, which a pattern meets a limit only with on its
    outline), gives the curve as its zero set; the
    faces it crosses are split (:func:`.seam_curves.split_along`; no edge of the two
    pieces' outline where another piece lies across is split), and each part goes to the
    piece its side says (islands of a side in the other join it: :func:`_two_parts`);
    where every crossing of the curve moved onto a corner (on coarse faces it may run
    through vertices only) the faces still go to the sides it leaves them on.
    Where two pieces meet along several chains and their curves together fail what
    follows, each chain is tried alone, the others held on their edges (the first that
    passes moves). A seam stays as it was where that leaves other than the two
    pieces, each a valid piece (:func:`_valid_piece`), where it would make a piece of
    :data:`SMALL_PIECE` of the area or more smaller than that, and where ``pins`` gives
    it None.
    So the pieces, their number and which meets which are kept;
    only their seams move, within the faces about them.

    Returns
    -------
    refined : Refined
        The patch with the crossed faces split (``mesh`` itself where none was).
    labels : (M,) int64
        Each face's piece, of ``refined.mesh``.
    """
    from .seams import seam_chains

    refined = Refined.of(mesh)
    labels = np.asarray(labels, dtype=np.int64).copy()
    total = float(mesh.face_areas.sum())
    chains = seam_chains(mesh, labels)
    pins = {} if pins is None else pins
    pairs = sorted((a, b) for a, b in {(a, b) for a, b, _ in chains}
                   if pins.get((a, b), SMOOTH_LEVELS[0]) is not None)
    from .darts import angle_defects

    defect = np.abs(angle_defects(mesh))
    tips: dict = {}  # each seam's vertices past its pins' defect
    for a, b, path in chains:
        level = pins.get((a, b), SMOOTH_LEVELS[0])
        if level is not None:
            tips.setdefault((a, b), []).extend(path[defect[path] > level[1]].tolist())
    for a, b in pairs:
        whole = refined.mesh
        paths = [path for p, q, path in seam_chains(whole, labels) if (p, q) == (a, b)]
        rows = np.flatnonzero((labels == a) | (labels == b))
        try:
            union, ids = submesh(whole, rows)
        except errors.MeshError:  # a and b also touch at a lone vertex
            continue
        side = (labels[rows] == a).astype(np.int64)
        level = pins.get((a, b), SMOOTH_LEVELS[0])
        # all the seam's chains at once; where two pieces meet along several chains and
        # their curves together leave other than two valid pieces (a strip of one piece
        # between two chains cut through), each chain alone, the others held on their
        # edges
        choices = [list(range(len(paths)))] + (
            [[k] for k in range(len(paths))] if len(paths) > 1 else [])
        for chosen in choices:
            moved = _seam_moved(whole, mesh, union, ids, side, paths, chosen, tips[a, b],
                                level, total)
            if moved is not None:
                break
        if moved is None:
            continue
        split, own, in_a = moved
        m = whole.n_faces
        refined = refined.with_piece_split(rows, ids, split, mesh.faces)
        new = np.concatenate([labels, np.zeros(refined.mesh.n_faces - m, dtype=np.int64)])
        every = np.concatenate([rows, np.arange(m, refined.mesh.n_faces)])
        new[every] = np.where(in_a[own], a, b)
        labels = new
    return refined, labels


def _seam_moved(whole: Mesh, mesh: Mesh, union: Mesh, ids: np.ndarray, side: np.ndarray,
                paths: list[np.ndarray], chosen: list[int], tips: list[int], level: tuple,
                total: float) -> tuple[Any, np.ndarray, np.ndarray] | None:
    """The faces of ``union`` (pieces a and b of ``whole``, its vertices ``ids``; ``side``
    1 on a's faces) split along the curves of the seam's chains ``paths`` (ids of
    ``whole``) numbered ``chosen``, the others held on their edges: ``(split, own,
    in_a)``, the split, each part's number (0, 1) and whether each part goes to a; None
    where that leaves other than two valid pieces, takes a held vertex off the seam,
    moves nothing or makes a piece of :data:`SMALL_PIECE` of the ``total`` area or more
    smaller than that. ``level`` as :data:`SMOOTH_LEVELS`' entries; ``tips`` the
    seam's vertices (ids of ``whole``) past its defect."""
    mine = [paths[k] for k in chosen]
    ends = [int(x) for path in mine if path[0] != path[-1] for x in (path[0], path[-1])]
    # the tips still on the seam (an earlier seam's move may have taken one off it:
    # held at 0 off the curve, it would be a lone zero inside a piece)
    on = np.concatenate(mine)
    still = [int(x) for k, path in enumerate(paths) if k not in chosen for x in path]
    held = np.array(ends + [t for t in tips if t in on] + still, dtype=np.int64)
    pinned = np.searchsorted(ids, np.unique(held))
    how, _, rounds = level
    if how == "curve":
        phi = curve_field(union, [np.searchsorted(ids, path) for path in mine], side,
                          pinned, rounds=rounds)
    else:
        phi = smooth_field(union, side_field(union, side), pinned=pinned, rounds=rounds)
    split = split_along(union.vertices, union.faces, phi, _held_edges(whole, union, ids))
    if still:  # a face with its corners all on a held chain keeps its side
        flat = (split.field[union.faces] == 0).all(axis=1)
        split = replace(split, side=np.concatenate([
            np.where(flat, side, split.side[:union.n_faces]), split.side[union.n_faces:]]))
    if not len(split.t) and (split.side[:union.n_faces] == side).all():  # nothing moves
        return None
    parts = Mesh(split.vertices(union.vertices), split.faces, mesh.repairs)
    own = _two_parts(face_neighbours(parts.faces), split.side)
    if own is None or own.max() != 1 or not _all_valid(parts, own, len(mesh.loops)):
        return None
    # each part to the piece of its side (its faces' majority)
    in_a = np.bincount(own, split.side, 2) > 0.5 * np.bincount(own, minlength=2)
    if in_a[0] == in_a[1]:
        return None
    # each held vertex stays on the seam: faces of both parts about it
    fan = np.zeros((union.n_vertices, 2), dtype=bool)
    corners = split.faces.reshape(-1)
    keep = corners < union.n_vertices
    fan[corners[keep], np.repeat(own, 3)[keep]] = True
    if not fan[pinned].all():
        return None
    # no piece of SMALL_PIECE or more of the area made smaller than that
    before = np.bincount(side, union.face_areas, 2)[::-1]  # (a, b)
    after = np.bincount(own, parts.face_areas, 2)[[int(not in_a[0]), int(in_a[0])]]
    small = SMALL_PIECE * total
    if ((before >= small) & (after < small)).any():
        return None
    return split, own, in_a


def smooth_until(mesh: Mesh, labels: np.ndarray, results: list[Any],
                 flatten_piece: Callable[[Mesh], Any],
                 deadline: float | None = None,
                 clock: Callable[[], float] | None = None,
                 ) -> tuple[Refined, np.ndarray, list[Any]]:
    """The pieces ``labels`` (m,) of ``mesh`` with as many seams along smooth curves
    (:func:`smooth_pieces`) as keep every piece that met the limit meeting it.

    First every seam on the first of :data:`SMOOTH_LEVELS` at once, each piece flattened
    again by ``flatten_piece`` once: when none of them that met the limit
    (``results[k].metrics.limit_met``) fails it, that is all; else the seams of the
    pieces that failed go back to their edges (their neighbours flattened again) and
    are tried one at a time, level by level (each level on every seam still along its
    edges, in :func:`smooth_pieces`' order, before the next), the seams before as
    chosen: a level is kept when neither of the seam's two pieces that met the limit
    fails it. One seam at a time, so a piece that fails says which seam to move, and a
    seam a piece could not take smooth leaves the others smooth. A piece that fails
    from its own start is released again from that pattern with its edges' strains
    pulled in (:func:`strain_start`, in the first round too: a staircase of edges is
    an accordion whose zigzags take up length, a curve is not, so the release starts
    with the curve's edges far past the limit and its tightening stalls there), from its
    pattern before the move (:func:`warm_start`) and from the least strained pattern so
    far: whether a release meets a limit its piece only just meets turns on where it
    starts. The
    levels after the first are tried while the releases spent on them are under
    :data:`SMOOTH_RELEASES` a piece; a seam left then stays along its edges.

    Parameters
    ----------
    mesh, labels
        The patch and its pieces, cut along edges.
    results : list of FlattenResult
        Each piece's pattern, as cut (``results[k]`` of ``labels == k``).
    flatten_piece : callable
        ``flatten_piece(piece_mesh, start_uv=None) -> FlattenResult``, ``start_uv`` (n, 2)
        a one-to-one start for the release instead of its own.
    deadline, clock
        ``clock()`` time after which no further seam is tried.

    Returns
    -------
    refined : Refined
        The patch with the faces the kept curves cross split (``mesh`` itself when none).
    labels : (M,) int64
        Each face's piece, of ``refined.mesh``.
    results : list of FlattenResult
        Each piece's pattern as its faces now are.
    """
    from .seams import seam_chains

    pairs = sorted({(a, b) for a, b, _ in seam_chains(mesh, labels)})
    refined, smooth, out = Refined.of(mesh), np.asarray(labels, dtype=np.int64), list(results)
    spent = [0]

    def release(piece: Mesh, start_uv: np.ndarray | None = None) -> Any:
        spent[0] += 1
        return flatten_piece(piece) if start_uv is None else flatten_piece(piece, start_uv)

    def keys(whole: Mesh, pieces: np.ndarray) -> list[bytes]:
        subs = [submesh(whole, np.flatnonzero(pieces == k))[0] for k in range(len(results))]
        return [x.vertices.tobytes() + x.faces.tobytes() for x in subs]

    now = keys(refined.mesh, smooth)
    made: dict[bytes, Any] = {}  # patterns by their piece's vertices and faces
    retried: set[bytes] = set()  # ... of those, released again from other starts

    def tried(trial: dict, retry: bool = True) -> tuple[Any, np.ndarray, list, list,
                                                         list[int]]:
        """The seams as ``trial`` says, each piece whose faces changed released again
        (from its pattern before the move too when ``retry``), and the pieces that met
        the limit and no longer do (the first only, when ``retry``)."""
        moved, labels_now = smooth_pieces(mesh, labels, trial)
        after = keys(moved.mesh, labels_now)
        again, failing = list(out), []
        for k in range(len(results)):
            if after[k] == now[k]:
                continue
            if after[k] not in made or (retry and after[k] not in retried
                                        and not made[after[k]].metrics.limit_met):
                piece, ids = submesh(moved.mesh, np.flatnonzero(labels_now == k))
                before = submesh(refined.mesh, np.flatnonzero(smooth == k))[1]
                # the first round tries the strain start only; a piece it made is
                # not strain-started again
                starts = ("warm", "best") if after[k] in made else (
                    ("strain", "warm", "best") if retry else ("strain",))
                made[after[k]] = _released(
                    piece, release, results[k].metrics.limit_met,
                    warm_start(piece, ids, out[k].uv, before) if retry else None,
                    results[k].metrics.max_strain, starts)
                if retry:
                    retried.add(after[k])
            again[k] = made[after[k]]
            if results[k].metrics.limit_met and not again[k].metrics.limit_met:
                failing.append(k)
                if retry:
                    break
        return moved, labels_now, again, after, failing

    # every seam on the first level at once, one release a piece: the seams whose two
    # pieces both still meet the limit stay there, the others are tried one at a time
    moved, labels_now, again, after, failing = tried(dict.fromkeys(pairs, SMOOTH_LEVELS[0]),
                                                     retry=False)
    if not failing:
        return moved, labels_now, again
    pins: dict = {p: None if set(p) & set(failing) else SMOOTH_LEVELS[0] for p in pairs}
    if any(level is not None for level in pins.values()):
        moved, labels_now, again, after, failing = tried(pins)
        if failing:
            pins = dict.fromkeys(pairs)
        else:
            refined, smooth, out, now = moved, labels_now, again, after
    budget = None  # the first level is tried on every seam; the later ones as it lasts
    for level in SMOOTH_LEVELS:
        for pair in pairs:
            if pins[pair] is not None:
                continue
            if deadline is not None and clock is not None and clock() >= deadline:
                return refined, smooth, out
            if budget is not None and spent[0] >= budget:
                return refined, smooth, out
            trial = {**pins, pair: level}
            moved, labels_now, again, after, failing = tried(trial)
            if not failing:
                pins, refined, smooth, out, now = trial, moved, labels_now, again, after
        if budget is None:
            budget = spent[0] + SMOOTH_RELEASES * len(results)
    return refined, smooth, out


def _released(piece: Mesh, flatten_piece: Callable[..., Any], needed: bool,
              warm: np.ndarray | None, max_strain: float | None,
              starts: tuple[str, ...]) -> Any:
    """``piece``'s pattern by ``flatten_piece`` from its own start; when ``needed`` (it
    must meet the limit ``max_strain``) and it does not, again from each of ``starts`` in
    turn: ``"strain"`` the own pattern with its edges' strains pulled in
    (:func:`strain_start`), ``"warm"`` the pattern before the seam moved
    (:func:`warm_start`; None: none), ``"best"`` the least strained so far (a one-to-one
    pattern itself): the first that meets the limit, else the least strained."""
    best = flatten_piece(piece)
    if not needed or best.metrics.limit_met:
        return best
    for again_from in starts:
        if again_from == "strain":
            uv = None if max_strain is None else strain_start(piece, best.uv, max_strain)
        else:
            uv = warm if again_from == "warm" else best.uv
        if uv is None:
            continue
        again = flatten_piece(piece, start_uv=uv)
        if again.metrics.strain_max < best.metrics.strain_max:
            best = again
        if best.metrics.limit_met:
            break
    return best


def strain_start(piece: Mesh, uv: np.ndarray, max_strain: float) -> np.ndarray | None:
    """(n, 2) float64 a one-to-one start for ``piece``'s release near ``uv`` (n, 2) (a
    pattern of it past ``max_strain``) with its worst edges pulled in: L-BFGS on
    ``sum ((l'/l - 1) / max_strain)^p`` over the edges plus
    ``sum ((A'/A - 1) / (STRAIN_AREA max_strain))^p`` over the faces (p
    :data:`STRAIN_POWER`; the second keeps faces from folding, which the edges alone
    allow a sliver), stopped once the worst edge is under :data:`STRAIN_AIM` of the
    limit. The release's own tightening caps each stage just above the worst edge, and
    from a start whose new outline edges are far past it (a seam moved onto a curve)
    stalls there (docs/darts.md). None when its worst edge is still past the limit (the
    release would not bring it in), a face flips or an outline crosses itself.
    """
    from scipy.optimize import minimize

    from flatten_core.mesh.geometry import signed_areas
    from flatten_core.release.flip_guard import boundary_self_overlaps

    n, p = piece.n_vertices, STRAIN_POWER
    i, j = piece.edges[:, 0], piece.edges[:, 1]
    length, f = piece.edge_lengths, piece.faces
    area = np.maximum(piece.face_areas, np.finfo(float).tiny)
    area_scale = STRAIN_AREA * max_strain
    aim = STRAIN_AIM * max_strain

    def worst(x: np.ndarray) -> float:
        d = x[0::2][i] - x[0::2][j], x[1::2][i] - x[1::2][j]
        return float(np.abs(np.hypot(*d) / length - 1.0).max())

    def energy(x: np.ndarray) -> tuple[float, np.ndarray]:
        u = x.reshape(n, 2)
        d = u[i] - u[j]
        now = np.maximum(np.hypot(d[:, 0], d[:, 1]), np.finfo(float).tiny)
        s = (now / length - 1.0) / max_strain
        along = (p * s ** (p - 1) / (length * max_strain * now))[:, None] * d
        grad = np.stack([np.bincount(i, along[:, c], n) - np.bincount(j, along[:, c], n)
                         for c in (0, 1)], axis=1)
        a, b, c = u[f[:, 0]], u[f[:, 1]], u[f[:, 2]]
        q = (signed_areas(u, f) / area - 1.0) / area_scale
        g = 0.5 * p * q ** (p - 1) / (area_scale * area)
        for corner, (v1, v2) in enumerate(((b, c), (c, a), (a, b))):  # d twice / d corner
            grad[:, 0] += np.bincount(f[:, corner], g * (v1[:, 1] - v2[:, 1]), n)
            grad[:, 1] += np.bincount(f[:, corner], g * (v2[:, 0] - v1[:, 0]), n)
        return float((s ** p).sum() + (q ** p).sum()), grad.reshape(-1)

    def enough(intermediate_result) -> None:
        if worst(intermediate_result.x) < aim:
            raise StopIteration

    x0 = np.asarray(uv, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(x0)):
        return None
    found = minimize(energy, x0, jac=True, method="L-BFGS-B", callback=enough,
                     options={"maxiter": STRAIN_ITERATIONS, "maxcor": 30})
    out = found.x.reshape(n, 2)
    if (not np.all(np.isfinite(out)) or worst(found.x) > max_strain
            or (signed_areas(out, f) <= 0).any()
            or boundary_self_overlaps(out, list(piece.loops))):
        return None
    return out


def warm_start(piece: Mesh, ids: np.ndarray, uv: np.ndarray,
               before: np.ndarray) -> np.ndarray | None:
    """(n, 2) float64 a one-to-one start for ``piece`` (its vertices ``ids`` of the
    patch) from the pattern ``uv`` (k, 2) of the piece it was before a seam moved (its
    vertices ``before``, ids of the patch as it was: a seam's move keeps them and adds
    its own after them): the vertices it kept where that pattern had them, the others
    (those the seam brought over, and the points it added) where the least-squares
    conformal energy of the piece's faces with the kept ones held puts them (a linear
    solve); None when that flips a face or its outline crosses itself."""
    from flatten_core.mesh.geometry import signed_areas
    from flatten_core.release.flip_guard import boundary_self_overlaps

    at = np.clip(np.searchsorted(before, ids), 0, len(before) - 1)
    known = before[at] == ids
    if known.sum() < 3 or known.all() and len(ids) == len(before):
        return None
    out = np.zeros((len(ids), 2))
    out[known] = np.asarray(uv, dtype=np.float64)[at[known]]
    out = _conformal_fill(piece.vertices, piece.faces, out, known)
    if (not np.all(np.isfinite(out)) or (signed_areas(out, piece.faces) <= 0).any()
            or boundary_self_overlaps(out, list(piece.loops))):
        return None
    return out


def _conformal_fill(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray,
                    known: np.ndarray) -> np.ndarray:
    """``uv (n, 2)`` with the rows not ``known (n,)`` set where the faces' least-squares
    conformal energy (``|grad u - J grad v|^2`` by area, in each face's own plane) is
    least, the known rows held."""
    from scipy.sparse.linalg import spsolve

    f = faces
    m, n = len(f), len(vertices)
    e1 = vertices[f[:, 1]] - vertices[f[:, 0]]
    e2 = vertices[f[:, 2]] - vertices[f[:, 0]]
    normal = np.cross(e1, e2)
    twice = np.maximum(np.linalg.norm(normal, axis=1), np.finfo(float).tiny)
    x = e1 / np.maximum(np.linalg.norm(e1, axis=1), np.finfo(float).tiny)[:, None]
    y = np.cross(normal / twice[:, None], x)
    corner = np.stack([np.zeros((m, 2)), np.c_[(e1 * x).sum(1), (e1 * y).sum(1)],
                       np.c_[(e2 * x).sum(1), (e2 * y).sum(1)]], axis=1)  # (m, 3, 2)
    weight = np.sqrt(0.5 * twice)
    rows, cols, vals = [], [], []
    face = np.arange(m)
    for j in range(3):  # the gradient of corner j's hat: its opposite edge turned, / 2A
        edge = corner[:, (j + 2) % 3] - corner[:, (j + 1) % 3]
        gx, gy = -edge[:, 1] / twice * weight, edge[:, 0] / twice * weight
        # residuals u_x - v_y (rows face) and u_y + v_x (rows m + face); unknowns [u; v]
        rows += [face, face, m + face, m + face]
        cols += [f[:, j], n + f[:, j], f[:, j], n + f[:, j]]
        vals += [gx, -gy, gy, gx]
    a = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(2 * m, 2 * n))
    held = np.r_[known, known]
    z = np.where(held, np.r_[uv[:, 0], uv[:, 1]], 0.0)
    free = a[:, ~held]
    z[~held] = spsolve((free.T @ free).tocsc(), free.T @ -(a[:, held] @ z[held]))
    return np.stack([z[:n], z[n:]], axis=1)


def _held_edges(whole: Mesh, piece: Mesh, ids: np.ndarray) -> np.ndarray:
    """(f, 2) int64 the outline edges of ``piece`` (its vertices ``ids`` of ``whole``,
    local ids) that are not on ``whole``'s outline: other pieces' faces lie across them."""
    n = whole.n_vertices
    local = np.concatenate([np.c_[loop, np.roll(loop, -1)] for loop in piece.loops])
    i, j = ids[local[:, 0]], ids[local[:, 1]]
    own = whole.edges[whole.edge_face_counts == 1]
    outline = np.minimum(own[:, 0], own[:, 1]) * n + np.maximum(own[:, 0], own[:, 1])
    held = ~np.isin(np.minimum(i, j) * n + np.maximum(i, j), outline)
    return local[held].astype(np.int64)
