"""Darts: slits cut from a patch's boundary inward so its pattern can meet a strain limit.

No planar map of a curved patch is free of strain; a cut lets the pattern open where the
surface's curvature would otherwise stretch it (a dart, as a tailor sews one shut). The
strain a pattern cannot avoid comes from the surface's Gaussian curvature, the angle
defect ``2 pi - sum of corner angles`` at each interior vertex; a vertex on a cut is on
the boundary, where the angles are free, so a dart through curved vertices releases their
curvature. A dart here is a path along mesh edges from a vertex of the original boundary
(the outline or a hole's rim: both are edges of the material, and the nearer gives the
shorter dart) to an interior tip: the shortest path in 3D (Dijkstra over the edges) to
the vertex with the most angle deficit about it (:func:`curvature_score`: a saddle's
excess angle would press a dart's sides together) among those where
the current pattern breaks the limit, from an unused vertex of the original boundary or
on from an earlier dart's tip (that dart then runs deeper, rather than a new one beside
it). When a batch of cuts leaves the worst strain where it was, the next aims first at a
vertex whose corners cannot open to 2 pi within the limit (:func:`closing_gap`: no
pattern meets the limit while it stays interior), branching off a dart's side when
earlier darts fence it off from every start. Its vertices are split so the patch keeps
its loops (each vertex before the tip duplicated, the tip kept single: the loop the dart
starts on runs along both its sides), and the cut patch is flattened again, one-to-one,
twice: from the last pattern with the new slits opened a little (:func:`slit_start`) and
afresh from the usual starts, the less strained kept; :func:`cut_until` repeats that
until the limit holds or the cap is reached.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from flatten_core.mesh import Mesh
from flatten_core.mesh.geometry import corner_angles

__all__ = ["AUTO_DARTS", "Dart", "CutPattern", "angle_defects", "closing_gap",
           "curvature_score",
           "vertex_strain", "dart_path", "cut_along", "cut_until", "DartsStop"]

#: A batch that lowers the worst strain by less than this share has stalled: the next
#: one aims first at the vertices that cannot close flat within the limit.
STALL = 0.01
#: The most darts ``darts="auto"`` cuts.
AUTO_DARTS = 12
#: Cuts (and re-flattenings) per dart allowed at most: a cut either starts a new dart at
#: the original boundary or runs an existing one on from its tip, deeper.
ROUNDS_PER_DART = 8
#: Each batch of cuts (one flattening) is this many times the last (the first: 1 cut).
BATCH_GROWTH = 2
#: Rings of neighbours whose curvature a vertex's score sums (a scan's curvature is noisy
#: vertex by vertex; the dart should aim at where it concentrates).
CURVATURE_RINGS = 2

#: Why the cutting ended: the limit holds, the cap on darts, no vertex left to cut to, or
#: the time the caller allowed ran out.
DartsStop = str  # "limit_met" | "cap" | "no_candidate" | "time_limit"


@dataclass(frozen=True)
class Dart:
    """One dart of a cut pattern.

    Attributes
    ----------
    vertices : (k + 1,) int64
        Input vertex ids along the dart, from its boundary vertex to its tip.
    planar : (2, k + 1) int64
        The planar (cut-mesh) vertex ids of its two sides, each from the boundary to the
        shared tip.
    length : float
        Its 3D length, input units.
    """

    vertices: np.ndarray
    planar: np.ndarray
    length: float


@dataclass(frozen=True)
class CutPattern:
    """A patch cut by darts, and its planar pattern.

    Attributes
    ----------
    mesh : Mesh
        The cut patch, as many loops as the input: ``vertices`` (N, 3) the points
        :attr:`source_face` and :attr:`source_barycentric` name (``input.vertices[
        source_vertex]`` where that is >= 0), ``faces`` (M, 3) on the planar vertex ids:
        the input's faces row for row (with several patches, all of them), then, where
        smooth seams split faces, the parts after the first of each.
    uv : (N, 2) float64
        Planar coordinates of the cut patch's vertices, input units.
    source_vertex : (N,) int64
        For each planar vertex, the input vertex it came from, -1 for a point a smooth
        seam added on an input face (:mod:`flatten_core.cutting.seam_curves`); the first n are
        the input's own, in order (so ``uv[:n]`` holds each input vertex's first copy).
    source_face, source_barycentric : (N,) int64 and (N, 3) float64, or None
        For each planar vertex, an input face it lies on and its weights on that face's
        corners (its 3D point is ``sum_c w_c input.vertices[input.faces[f, c]]``); None
        when every planar vertex is a copy of an input vertex (:meth:`sources` gives
        them then).
    darts : tuple of Dart
    stop : str
        ``limit_met``, ``cap``, ``no_candidate`` or ``time_limit``.
    boundary_length : float
        3D length of the input's boundary loops (outline and holes, every patch's), input
        units: darts are measured against it.
    pieces : int
        Pieces the patch was cut into (:mod:`.pieces`; 1: none).
    seams : (s, 2) int64
        The input's edges between two pieces, input vertex ids (each lies on both
        pieces' outlines).
    joins : tuple of Seam
        The seams as chains, each with its two pieces and its two sides' planar edges
        (:class:`.seams.Seam`).
    notches : tuple of Notch
        The match marks on every seam and dart (:class:`.seams.Notch`:
        ``(piece, seam, number, point (2,), direction (2,))``; ``seam`` indexes
        ``joins``, then ``darts`` from ``len(joins)`` on), in ``uv``'s coordinates.
    seam_tolerance : float or None
        The tolerance the sides were matched to (None: not matched).
    match : dict or None
        What the matching did (:func:`flatten_core.release.chains.match_chains`:
        ``before`` / ``after`` mismatches, ``rounds``, ``weight``, ``iterations``).
    """

    mesh: Mesh
    uv: np.ndarray
    source_vertex: np.ndarray
    darts: tuple[Dart, ...]
    stop: str
    boundary_length: float
    pieces: int = 1
    seams: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))
    joins: tuple = ()
    notches: tuple = ()
    seam_tolerance: float | None = None
    match: dict | None = None
    source_face: np.ndarray | None = None
    source_barycentric: np.ndarray | None = None

    def sources(self, input_mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
        """``(source_face (N,), source_barycentric (N, 3))``: the fields, or where they
        are None, a face of ``input_mesh`` (the input) at each planar vertex's input
        vertex and a weight of one on that corner."""
        if self.source_face is not None:
            return self.source_face, self.source_barycentric
        from .seam_curves import Refined

        own = Refined.of(input_mesh)
        return own.source_face[self.source_vertex], own.barycentric[self.source_vertex]

    @property
    def total_length(self) -> float:
        """Sum of the darts' 3D lengths, input units."""
        return float(sum(d.length for d in self.darts))

    @property
    def seam_length(self) -> float:
        """Sum of the seams' 3D lengths, input units."""
        v = self.mesh.vertices  # an input vertex's first copy keeps its id
        return float(np.linalg.norm(v[self.seams[:, 0]] - v[self.seams[:, 1]], axis=1).sum())

    def sides_uv(self, dart: Dart) -> np.ndarray:
        """(2, k + 1, 2) float64 planar polylines of a dart's two sides."""
        return self.uv[dart.planar]

    def side_lengths(self, edges: np.ndarray) -> tuple[float, float]:
        """The planar lengths of a seam's two sides, ``edges`` (2, k, 2) planar ids
        (:attr:`Seam.edges`, :func:`.seams.dart_edges`), input units."""
        from flatten_core.release.chains import side_length

        return side_length(self.uv, edges[0]), side_length(self.uv, edges[1])

    def sewn(self, dart_pieces: list[int] | None = None,
             ) -> list[tuple[tuple[int, int], np.ndarray, float]]:
        """``((piece_a, piece_b), edges (2, k, 2), 3D length)`` of every seam, then every
        dart (its piece twice, from ``dart_pieces``, default 1): the order a notch's
        ``seam`` indexes."""
        from .seams import dart_edges

        pieces = [1] * len(self.darts) if dart_pieces is None else dart_pieces
        return ([(tuple(j.pieces), j.edges, j.length) for j in self.joins]
                + [((p, p), dart_edges(d.planar), d.length)
                   for d, p in zip(self.darts, pieces, strict=True)])

    def seams_summary(self) -> list[dict[str, Any]]:
        """JSON-ready, per seam: its pieces (numbers and letters), 3D length, both
        sides' 2D lengths, the relative mismatch and whether it is within the
        tolerance."""
        from flatten_core.release.chains import mismatch

        from .seams import piece_letter

        out = []
        for j in self.joins:
            a, b = self.side_lengths(j.edges)
            mis = mismatch(a, b)
            out.append({"pieces": [int(p) for p in j.pieces],
                        "labels": [piece_letter(p) for p in j.pieces],
                        "vertices": j.vertices.tolist(), "length": j.length,
                        "side_lengths": [a, b], "mismatch": mis,
                        "within_tolerance": (None if self.seam_tolerance is None
                                             else bool(mis <= self.seam_tolerance))})
        return out

    def notches_summary(self) -> list[dict[str, Any]]:
        """JSON-ready, per notch: piece, seam, number, label, point and direction."""
        return [{"piece": n.piece, "seam": n.seam, "number": n.number, "label": n.label,
                 "point": [float(x) for x in n.point],
                 "direction": [float(x) for x in n.direction]} for n in self.notches]

    def summary(self) -> dict[str, Any]:
        """JSON-ready: ``stop``, ``count``, lengths, each dart's ids and sides, and the
        pieces and their seams."""
        from flatten_core.release.chains import mismatch

        from .seams import dart_edges

        items = []
        for d in self.darts:
            a, b = self.side_lengths(dart_edges(d.planar))
            items.append({"vertices": d.vertices.tolist(), "sides": self.sides_uv(d).tolist(),
                          "length": d.length, "side_lengths": [a, b],
                          "mismatch": mismatch(a, b)})
        joins = self.seams_summary()
        worst = max([x["mismatch"] for x in joins + items], default=0.0)
        return {
            "stop": self.stop,
            "count": len(self.darts),
            "total_length": self.total_length,
            "boundary_length": self.boundary_length,
            "length_ratio": self.total_length / self.boundary_length,
            "items": items,
            "pieces": self.pieces,
            "seam_length": self.seam_length,
            "seams": self.seams.tolist(),
            "joins": joins,
            "seam_tolerance": self.seam_tolerance,
            "mismatch_max": worst,
            "match": self.match,
            "notches": self.notches_summary(),
        }


def angle_defects(mesh: Mesh) -> np.ndarray:
    """(N,) float64 angle defect ``2 pi - sum of corner angles`` of each vertex, radians:
    the discrete Gaussian curvature a flat pattern must absorb there; 0 on the boundary
    (a boundary vertex's angles are free)."""
    angles = corner_angles(mesh.vertices, mesh.faces)
    total = np.bincount(mesh.faces.reshape(-1), angles.reshape(-1), mesh.n_vertices)
    defect = 2.0 * np.pi - total
    defect[np.concatenate(mesh.loops)] = 0.0
    return defect


def closing_gap(mesh: Mesh, max_strain: float) -> np.ndarray:
    """(N,) float64 how far each interior vertex's fan is from closing flat within the
    limit, radians: > 0 where its corners cannot open to 2 pi (a cone point: a dart
    through it frees them), < 0 where they cannot fold to 2 pi (a saddle: its excess has
    to go into a dart's opening further on, or a split), 0 where it can close (and on the
    boundary).

    A flat pattern's interior vertex has corner angles summing to 2 pi. With every edge
    length within ``(1 +- max_strain)`` of its own, each corner's angle can reach only a
    range: its least with the opposite edge shortest and the adjacent ones at one of their
    4 extremes; its largest with the opposite edge longest, at one of the 4 extremes or
    where an adjacent edge makes the triangle right-angled at its other end (law of
    cosines). When 2 pi lies outside the sum of those ranges, no map within the limit
    keeps the vertex interior: the local obstruction of a large angle defect (a
    fingertip, a horn, a scan's spike).
    """
    p = mesh.vertices[mesh.faces]  # (m, 3, 3)
    # corner c: adjacent edges to c + 1 and c - 1, opposite edge between those two
    a = np.linalg.norm(np.roll(p, -1, axis=1) - p, axis=2)
    b = np.linalg.norm(np.roll(p, 1, axis=1) - p, axis=2)
    c = np.roll(a, -1, axis=1)
    lower, upper = 1.0 - max_strain, 1.0 + max_strain

    def angle(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Corner angle between sides x and y opposite z (law of cosines)."""
        return np.arccos(np.clip((x * x + y * y - z * z) / (2 * x * y), -1.0, 1.0))

    ends = [(a * sa, b * sb) for sa in (lower, upper) for sb in (lower, upper)]
    lo = np.minimum.reduce([angle(x, y, c * lower) for x, y in ends])
    far = c * upper
    tries = [angle(x, y, far) for x, y in ends]
    for x in (a * lower, a * upper):  # one side at an end, the other where it is widest
        y = np.clip(np.sqrt(np.maximum(x * x - far * far, 0.0)), b * lower, b * upper)
        tries.append(angle(x, y, far))
    for y in (b * lower, b * upper):
        x = np.clip(np.sqrt(np.maximum(y * y - far * far, 0.0)), a * lower, a * upper)
        tries.append(angle(x, y, far))
    hi = np.maximum.reduce(tries)
    n = mesh.n_vertices
    corners = mesh.faces.reshape(-1)
    low = np.bincount(corners, lo.reshape(-1), n)
    high = np.bincount(corners, hi.reshape(-1), n)
    gap = np.where(high < 2.0 * np.pi, 2.0 * np.pi - high,
                   np.where(low > 2.0 * np.pi, 2.0 * np.pi - low, 0.0))
    gap[np.concatenate(mesh.loops)] = 0.0
    return gap


def curvature_score(mesh: Mesh, rings: int = CURVATURE_RINGS) -> np.ndarray:
    """(N,) float64 angle deficit about each vertex: the positive part of its angle
    defect summed over its ``rings`` rings of neighbours, nearer ones counted more
    (``(A + I)^rings`` applied, A the vertex adjacency).

    Only a deficit counts: where the surface lacks angle (a cone, a fingertip) a dart's
    sides part and release it; where it has too much (a saddle, between two fingers) the
    sides would have to overlap, the one-to-one release presses them together and the
    dart's edges take the strain instead (docs/darts.md)."""
    n = mesh.n_vertices
    i, j = mesh.edges.T
    step = sp.csr_matrix((np.ones(2 * len(i) + n), (np.r_[i, j, np.arange(n)],
                                                    np.r_[j, i, np.arange(n)])), shape=(n, n))
    score = np.maximum(angle_defects(mesh), 0.0)
    for _ in range(rings):
        score = step @ score
    return score


def vertex_strain(mesh: Mesh, edge_strain: np.ndarray) -> np.ndarray:
    """(N,) float64 the largest ``|strain|`` of each vertex's edges.

    Parameters
    ----------
    mesh : Mesh
    edge_strain : (k,) float64
        Strain of each of ``mesh.edges``.
    """
    i, j = mesh.edges.T
    strain = np.abs(edge_strain)
    worst = np.zeros(mesh.n_vertices)
    np.maximum.at(worst, i, strain)
    np.maximum.at(worst, j, strain)
    return worst


def dart_path(mesh: Mesh, worst: np.ndarray, starts: np.ndarray,
              max_strain: float, forced_first: bool = False, branch: bool = True,
              ) -> np.ndarray | None:
    """The next dart of a cut patch: (k + 1,) vertex ids from one of ``starts`` to a tip.

    Parameters
    ----------
    mesh : Mesh
        The (cut) patch.
    worst : (N,) float64
        Each vertex's largest edge strain in the current pattern (:func:`vertex_strain`).
    starts : (s,) int64
        Boundary vertices a dart may start from.
    max_strain : float
        The limit: the tip is chosen among the vertices with an edge past it.
    forced_first : bool
        Aim first at the vertices past the limit whose fan cannot close flat within it
        (:func:`closing_gap`), the widest gap first; when earlier darts fence them off from
        every start and ``branch``, the dart may start on any boundary vertex (a branch off
        a dart's side).
    branch : bool
        Whether a new dart may still be cut (fewer darts than the cap).

    Returns
    -------
    (k + 1,) int64 or None
        The shortest 3D path (over edges whose ends are interior, leaving a start once)
        to the interior vertex with the largest :func:`curvature_score` among those with an
        edge past the limit (ties: the most strained; all reachable interior vertices when
        none of those is); None when no interior vertex is reachable.
    """
    interior = np.ones(mesh.n_vertices, dtype=bool)
    interior[np.concatenate(mesh.loops)] = False
    if not interior.any():
        return None
    dist, pred, start = _shortest_from(mesh, interior, starts)
    if forced_first:
        gap = closing_gap(mesh, max_strain)
        forced = np.flatnonzero((gap > 0) & (worst > max_strain))
        tree = (dist, pred, start)
        if len(forced) and branch and not np.isfinite(dist[forced]).any():
            tree = _shortest_from(mesh, interior, np.flatnonzero(~interior))  # a branch
        near = forced[np.isfinite(tree[0][forced])]
        if len(near):
            tip = int(near[np.lexsort((-worst[near], -gap[near]))[0]])
            return _path_to(tip, tree[1], tree[2])
    if len(starts) == 0:
        return None
    reachable = interior & np.isfinite(dist)
    candidates = np.flatnonzero(reachable & (worst > max_strain))
    if not len(candidates):
        candidates = np.flatnonzero(reachable)
    if not len(candidates):
        return None
    score = curvature_score(mesh)
    tip = int(candidates[np.lexsort((-worst[candidates], -score[candidates]))[0]])
    return _path_to(tip, pred, start)


def _shortest_from(mesh: Mesh, interior: np.ndarray, starts: np.ndarray,
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """3D distances (N,), Dijkstra predecessors (N,) and the (N,) bool start mask of the
    shortest paths from ``starts`` over edges whose ends are interior (a path leaves a
    start once)."""
    n = mesh.n_vertices
    i, j = mesh.edges.T
    w = mesh.edge_lengths
    start = np.zeros(n, dtype=bool)
    start[starts] = True
    both = interior[i] & interior[j]
    out, back = start[i] & interior[j], start[j] & interior[i]
    graph = sp.csr_matrix((np.concatenate([w[both], w[both], w[out], w[back]]),
                           (np.concatenate([i[both], j[both], i[out], j[back]]),
                            np.concatenate([j[both], i[both], j[out], i[back]]))),
                          shape=(n, n))
    dist, pred, _ = csgraph.dijkstra(graph, directed=True, indices=np.flatnonzero(start),
                                     min_only=True, return_predecessors=True)
    return dist, pred, start


def _path_to(tip: int, pred: np.ndarray, start: np.ndarray) -> np.ndarray:
    """(k + 1,) int64 the Dijkstra path (predecessors ``pred``) from a start to ``tip``."""
    path = [tip]
    while not start[path[-1]]:
        path.append(int(pred[path[-1]]))
    return np.array(path[::-1], dtype=np.int64)


def cut_along(faces: np.ndarray, n_vertices: int, path: np.ndarray,
              ) -> tuple[np.ndarray, np.ndarray]:
    """Split a disk along ``path`` (a boundary vertex, interior vertices, a tip).

    Each path vertex but the tip gets a new copy on the path's left side (the side of the
    faces holding the half-edges ``path[i] -> path[i + 1]``); the faces there use it.

    Returns
    -------
    faces : (m, 3) int64
        New faces, same rows.
    copies : (k,) int64
        The new vertex ids, ``n_vertices`` onwards, one per path vertex but the tip.
    """
    faces = np.asarray(faces, dtype=np.int64)
    out = faces.copy()
    k = len(path) - 1
    copies = np.arange(n_vertices, n_vertices + k, dtype=np.int64)
    for idx in range(k):
        v, nxt = int(path[idx]), int(path[idx + 1])
        cut = {nxt} if idx == 0 else {nxt, int(path[idx - 1])}
        fan = np.flatnonzero((faces == v).any(axis=1))
        corner = np.argmax(faces[fan] == v, axis=1)
        succ = faces[fan, (corner + 1) % 3]
        pre = faces[fan, (corner + 2) % 3]
        left = fan[np.flatnonzero(succ == nxt)[0]]
        # faces of the fan joined across an uncut edge (v, w): a walk from ``left``
        by_w: dict[int, list[int]] = {}
        for f, a, b in zip(fan, succ, pre, strict=True):
            for w in (int(a), int(b)):
                if w not in cut:
                    by_w.setdefault(w, []).append(int(f))
        side, todo = {int(left)}, [int(left)]
        while todo:
            f = todo.pop()
            row = faces[f]
            for w in row:
                w = int(w)
                if w != v and w not in cut:
                    for g in by_w.get(w, ()):
                        if g not in side:
                            side.add(g)
                            todo.append(g)
        if len(side) == len(fan):
            raise ValueError(f"the path does not separate the faces around vertex {v}")
        rows = np.fromiter(side, dtype=np.int64)
        out[rows] = np.where(faces[rows] == v, copies[idx], out[rows])
    return out, copies


@dataclass(frozen=True)
class _CutState:
    """A patch after some cuts: the cut patch, its ``source_vertex``, the darts, which
    input vertices lie on a dart, the cuts made, and each planar vertex's ``parent``
    (N,) int64: the planar vertex it was split from (itself when never split; always a
    lower id), so that a pattern of an earlier state extends to this one."""

    mesh: Mesh
    source: np.ndarray
    darts: tuple[Dart, ...]
    used: np.ndarray
    cuts: int
    parent: np.ndarray


#: How far :func:`slit_start` moves each vertex of a new slit into the patch, as a
#: share of its shortest edge (the first try), and how many halvings it tries.
SLIT_OPENING, SLIT_TRIES = 0.05, 12


def slit_start(uv: np.ndarray, mesh: Mesh, parent: np.ndarray) -> np.ndarray | None:
    """A one-to-one start for a cut patch from a one-to-one pattern of it before some cuts.

    The vertices split since (ids ``len(uv)`` onwards) start where the vertex they were
    split from lies, so each new slit is closed; every vertex of a slit (both sides; the
    tip, whose loop neighbours coincide, stays) is then moved a little into the patch,
    along the bisector of its inner angle between its loop edges, so that the slit opens
    into a thin gap a scaffold can fill; the move, a share of the vertex's shortest edge,
    is halved until no face flips and no loop crosses itself or another.
    Started so, the release begins from the strain the last pattern had and only has to
    let the slits open, where a circle's start (a cut patch's one-to-one default, LSCM's
    laying the slit's sides across each other) starts the whole patch afresh.

    Parameters
    ----------
    uv : (n0, 2) float64
        A one-to-one pattern of the patch before the cuts (its planar vertex ids).
    mesh : Mesh
        The cut patch, N >= n0 vertices.
    parent : (N,) int64
        Each planar vertex's parent (:class:`_CutState`).

    Returns
    -------
    (N, 2) float64 or None
        The start, or None when no share keeps it one-to-one.
    """
    from flatten_core.mesh.geometry import signed_areas
    from flatten_core.release.flip_guard import boundary_self_overlaps

    n0, n = len(uv), mesh.n_vertices
    start = np.zeros((n, 2))
    start[:n0] = uv
    for v in range(n0, n):
        start[v] = start[parent[v]]
    if n == n0:
        return start
    moved = np.zeros(n, dtype=bool)
    moved[n0:] = True
    moved[parent[n0:]] = True
    moved = np.flatnonzero(moved)
    # each vertex's way into the patch: the bisector of its inner angle between its two
    # loop edges (``Mesh.loops`` run with their faces, the patch on their left), so it
    # moves to the inner side of both; the two sides of a closed slit move straight apart
    way = np.zeros((n, 2))
    for loop in mesh.loops:
        ahead = start[np.roll(loop, -1)] - start[loop]
        back = start[np.roll(loop, 1)] - start[loop]
        inner = np.mod(np.arctan2(ahead[:, 0] * back[:, 1] - ahead[:, 1] * back[:, 0],
                                  (ahead * back).sum(axis=1)), 2.0 * np.pi)
        turn = np.arctan2(ahead[:, 1], ahead[:, 0]) + 0.5 * inner
        way[loop] = np.c_[np.cos(turn), np.sin(turn)]
    # as far as its shortest edge
    i, j = mesh.edges.T
    length = np.linalg.norm(start[i] - start[j], axis=1)
    reach = np.full(n, np.inf)
    np.minimum.at(reach, i, length)
    np.minimum.at(reach, j, length)
    step = way * reach[:, None]
    share = SLIT_OPENING
    for _ in range(SLIT_TRIES):
        out = start.copy()
        out[moved] += share * step[moved]
        if (np.all(signed_areas(out, mesh.faces) > 0)
                and not boundary_self_overlaps(out, mesh.loops)):
            return out
        share *= 0.5
    return None


def _next_cut(mesh: Mesh, state: _CutState, worst: np.ndarray, on_loop: np.ndarray,
              cap: int, max_strain: float, forced_first: bool = False,
              ) -> tuple[_CutState, np.ndarray] | None:
    """The state after the next dart (:func:`dart_path` from an unused vertex of the
    original boundary, while fewer than ``cap`` darts exist, or from a dart's tip) and
    its path; None when there is none."""
    current, source, darts = state.mesh, state.source, state.darts
    boundary = np.concatenate(current.loops)
    tips = np.array([d.planar[0, -1] for d in darts], dtype=np.int64)
    fresh = boundary[on_loop[source[boundary]] & ~state.used[source[boundary]]]
    starts = np.concatenate([fresh if len(darts) < cap else fresh[:0], tips])
    path = dart_path(current, worst, starts, max_strain, forced_first,
                     branch=len(darts) < cap)
    if path is None:
        return None
    faces, copies = cut_along(current.faces, current.n_vertices, path)
    source = np.concatenate([source, source[path[:-1]]])
    vertices = mesh.vertices[source]
    vertices.setflags(write=False)
    faces.setflags(write=False)
    ids = source[path]
    used = state.used.copy()
    used[ids] = True
    length = float(np.linalg.norm(np.diff(mesh.vertices[ids], axis=0), axis=1).sum())
    left_side = np.append(copies, path[-1])
    right_side = np.array(path, dtype=np.int64)
    at = np.flatnonzero(tips == path[0])
    if len(at):  # from a dart's tip: that dart runs on, deeper
        k = int(at[0])
        old = darts[k]
        # the side whose last vertex before the tip now shares a face with the copy
        near = old.planar[0, -2]
        copy_on_a = bool(((faces == near).any(axis=1)
                          & (faces == copies[0]).any(axis=1)).any())
        a_ext, b_ext = (left_side, right_side) if copy_on_a else (right_side, left_side)
        longer = Dart(vertices=np.concatenate([old.vertices, ids[1:]]),
                      planar=np.stack([np.concatenate([old.planar[0, :-1], a_ext]),
                                       np.concatenate([old.planar[1, :-1], b_ext])]),
                      length=old.length + length)
        darts = darts[:k] + (longer,) + darts[k + 1:]
    else:  # a new dart; from a dart's side (a branch), that side runs on past its mouth
        darts = tuple(_past_branch(d, path[0], copies[0], faces) for d in darts) + (
            Dart(vertices=ids, planar=np.stack([left_side, right_side]), length=length),)
    parent = np.concatenate([state.parent, path[:-1]])
    return _CutState(Mesh(vertices, faces, mesh.repairs), source, darts, used,
                     state.cuts + 1, parent), path


def _past_branch(dart: Dart, start: int, copy: int, faces: np.ndarray) -> Dart:
    """``dart`` after a branch cut from ``start`` (a vertex on one of its sides): the
    side's edge towards the tip now borders the faces of ``start``'s new ``copy``, so the
    side takes the copy there (the side's edge from the boundary side then spans the
    branch's mouth). Unchanged when ``start`` is not on its sides."""
    planar = dart.planar.copy()
    for side in planar:
        for k in np.flatnonzero(side[:-1] == start):
            if ((faces == copy).any(axis=1) & (faces == side[k + 1]).any(axis=1)).any():
                side[k] = copy
    if np.array_equal(planar, dart.planar):
        return dart
    return Dart(vertices=dart.vertices, planar=planar, length=dart.length)


def cut_until(mesh: Mesh, first: Any, max_strain: float, cap: int,
              reflatten: Callable[[Mesh, float | None], Any],
              deadline: float | None = None,
              clock: Callable[[], float] | None = None,
              progress: Callable[[int], None] | None = None,
              growth: int | None = None) -> tuple[Any, CutPattern]:
    """Cut darts into ``mesh`` until its pattern meets ``max_strain`` or ``cap`` is reached.

    The cuts come in batches, each re-flattened once (the less strained of two
    releases, see ``reflatten``): 1 cut, then ``growth`` times as
    many as the batch before (the tips are chosen by curvature among the vertices the
    last pattern strains past the limit, so a batch needs no pattern between its cuts); a
    batch after one that lowered the worst strain by under :data:`STALL` aims first at
    the cone points past the limit (``forced_first`` of :func:`dart_path`).
    When a batch of several cuts meets the limit, its shortest prefix that does is found
    by bisection (a flattening each), so no more darts are cut than the limit needs.

    Parameters
    ----------
    mesh : Mesh
        The input patch.
    first : FlattenResult
        Its pattern without darts (whose strain picks the first dart).
    max_strain : float
        The limit on ``|L' - L| / L``.
    cap : int
        The most darts.
    reflatten : callable
        ``reflatten(cut_mesh, seconds_left, start)`` -> FlattenResult of a cut patch;
        ``start``: its one-to-one start opened from the last pattern (:func:`slit_start`),
        or None (the usual starts). Each cut patch is released with the start, when
        there is one, and with None.
    deadline : float, optional
        ``clock()`` time after which no further flattening starts (``stop="time_limit"``).
    clock : callable, optional
        Seconds now (``time.perf_counter``); needed with ``deadline``.
    progress : callable, optional
        ``progress(k)`` after each re-flattening (k: cuts so far, at most ``cap``).
    growth : int, optional
        Factor by which each batch outgrows the last (default :data:`BATCH_GROWTH`; 1:
        a flattening after every cut).

    Returns
    -------
    result, cut
        The FlattenResult of the cut patch (its ``mesh`` the cut patch) and the cut: the
        fewest cuts found to meet the limit, else the pattern with the least worst strain
        of those tried (it may have fewer darts than were tried, none at all when none
        helped).
    """
    growth = BATCH_GROWTH if growth is None else growth
    n = mesh.n_vertices
    on_loop = np.zeros(n, dtype=bool)  # on the outline or a hole's rim: a dart may start
    on_loop[np.concatenate(mesh.loops)] = True
    boundary_length = mesh.boundary_length
    most_cuts = ROUNDS_PER_DART * cap
    # the cut state: patch, source_vertex, darts, input vertices on a dart, cuts so far
    state = _CutState(mesh, np.arange(n, dtype=np.int64), (), np.zeros(n, dtype=bool), 0,
                      np.arange(n, dtype=np.int64))
    result = first
    best = (result.metrics.strain_max, result, state)
    took = first.timings_ms.get("total", 0.0) / 1000.0  # seconds of the last flattening
    stop = "limit_met"
    batch = 1
    stalled = False  # the last batch left the worst strain where it was

    def flatten_state(s: _CutState) -> Any | None:
        """The less strained of a cut state's two patterns, released from the last
        pattern's slits (:func:`slit_start`) and afresh; None when no time is left."""
        nonlocal took, best
        left = None if deadline is None else deadline - clock()
        if left is not None and left <= took:  # no time for one more flattening
            return None
        started = None if clock is None else clock()
        start = slit_start(base.uv, s.mesh, s.parent)
        r = reflatten(s.mesh, left, start)
        if start is not None:
            # and afresh from the usual starts: which is the less strained varies (a poor
            # last pattern traps the start opened from it; a circle's start lies far away)
            left = None if deadline is None else deadline - clock()
            if left is None or left > took:
                fresh = reflatten(s.mesh, left, None)
                if fresh.metrics.strain_max < r.metrics.strain_max:
                    r = fresh
        if started is not None:
            took = clock() - started
        if progress is not None:
            progress(min(s.cuts, cap))
        if r.metrics.strain_max < best[0]:
            best = (r.metrics.strain_max, r, s)
        return r

    while not result.metrics.limit_met:
        if state.cuts >= most_cuts:
            stop = "cap"
            break
        if deadline is not None and deadline - clock() <= took:
            stop = "time_limit"
            break
        worst = vertex_strain(state.mesh, result.metrics.edge_strain)
        base = result  # the pattern the batch's starts are opened from
        trail = []  # the state after each cut of this batch
        for _ in range(min(batch, most_cuts - state.cuts)):
            nxt = _next_cut(mesh, state, worst, on_loop, cap, max_strain, stalled)
            if nxt is None:
                break
            state, path = nxt
            worst = np.concatenate([worst, worst[path[:-1]]])  # copies: their vertex's
            trail.append(state)
        if not trail:
            stop = "no_candidate" if len(state.darts) < cap else "cap"
            break
        r = flatten_state(state)
        if r is None:
            stop = "time_limit"
            break
        stalled = r.metrics.strain_max > (1.0 - STALL) * result.metrics.strain_max
        result = r
        if result.metrics.limit_met and len(trail) > 1:  # the batch's shortest prefix
            lo, hi = -1, len(trail) - 1  # trail[lo] fails (-1: before the batch)
            while hi - lo > 1:
                mid = (lo + hi) // 2
                r = flatten_state(trail[mid])
                if r is None:
                    break
                if r.metrics.limit_met:
                    hi, result = mid, r
                else:
                    lo = mid
            state = trail[hi]
        batch *= growth
    if stop != "limit_met" and best[1] is not result:  # a later dart made it worse
        _, result, state = best
    cut = CutPattern(mesh=state.mesh, uv=result.uv, source_vertex=state.source,
                     darts=state.darts, stop=stop, boundary_length=boundary_length)
    return result, cut
