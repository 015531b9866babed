"""Seams along smooth curves: a patch's faces split where a seam's curve crosses them.

A cut along mesh edges zigzags from triangle to triangle, and so does each piece's outline
(a cutter follows it; a sewer cannot). Here a seam is the zero set of a scalar field on
the vertices, linear on each face, so it runs straight through each face and bends only
where it crosses an edge: :func:`split_along` puts a vertex where the field changes sign
on an edge and splits each crossed triangle into the parts on either side (three, or two
where the curve passes a corner). A crossing within :data:`SNAP` of an edge's end moves
to that corner, so no part is a sliver. :func:`smooth_field` turns the two sides of a
cut along edges into such a field and smooths it; :func:`curve_field` smooths the path
itself (:func:`smooth_polyline`) and takes the signed distance across the surface from
that curve, so a path's staircase becomes a curve.

Splitting adds vertices that are no input vertex: :class:`Refined` keeps the patch as cut,
each of its vertices as a point of an input face (``source_face``, ``barycentric``) and
each face as a part of an input face (``face_source``), the input's own vertices first, in
order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from flatten_core.mesh import Mesh

__all__ = ["SNAP", "SMOOTH_ROUNDS", "CURVE_ROUNDS", "BAND_RINGS", "Refined", "Split",
           "split_along", "smooth_field", "side_field", "smooth_polyline", "curve_field",
           "points_on_faces"]

#: A crossing this close to an edge's end (a share of the edge) is moved onto that end:
#: the parts of a split face are then never thinner than this share of its edges.
SNAP = 0.1
#: Rounds of neighbour averaging :func:`smooth_field` gives a field: enough to turn a
#: staircase of edges into a curve, few enough that it stays near the path it came from.
SMOOTH_ROUNDS = 6
#: Rounds of (1/4, 1/2, 1/4) averaging :func:`smooth_polyline` gives a seam's staircase
#: of edges: each halves a wiggle four edges long and wipes out one two edges long, so a
#: staircase turns into a curve within about two edges of it.
CURVE_ROUNDS = 12
#: Rings of vertices about a seam's path whose field :func:`curve_field` takes from the
#: smoothed curve (farther ones keep their piece's side): the curve stays well inside.
BAND_RINGS = 4
#: ... and whose normal is within about 60 degrees of the curve's there (the cosine).
FACING = 0.5


def points_on_faces(vertices: np.ndarray, faces: np.ndarray, face: np.ndarray,
                    barycentric: np.ndarray) -> np.ndarray:
    """(k, 3) float64 the points ``barycentric (k, 3)`` of the faces rows ``face (k,)`` of
    the mesh ``vertices (n, 3)`` / ``faces (m, 3)``."""
    return np.einsum("kc,kcd->kd", barycentric, vertices[faces[face]])


@dataclass(frozen=True)
class Refined:
    """A patch with its faces split along seams, and where each part lies on the input.

    Attributes
    ----------
    mesh : Mesh
        The split patch: the input's n vertices first, in order, then the points the
        seams added; the input's faces row for row (a crossed face's first part in its
        row), then the other parts.
    source_face : (N,) int64
        An input face each vertex lies on.
    barycentric : (N, 3) float64
        Its weights on that face's corners (a row of zeros and a one for an input vertex).
    face_source : (M,) int64
        The input face each face is part of.
    """

    mesh: Mesh
    source_face: np.ndarray
    barycentric: np.ndarray
    face_source: np.ndarray

    @classmethod
    def of(cls, mesh: Mesh) -> Refined:
        """``mesh`` itself, nothing split: each vertex at a corner of one of its faces."""
        n, m = mesh.n_vertices, mesh.n_faces
        face = np.zeros(n, dtype=np.int64)
        corner = np.zeros(n, dtype=np.int64)
        face[mesh.faces.reshape(-1)] = np.repeat(np.arange(m), 3)
        corner[mesh.faces.reshape(-1)] = np.tile(np.arange(3), m)
        bary = np.zeros((n, 3))
        bary[np.arange(n), corner] = 1.0
        return cls(mesh, face, bary, np.arange(m, dtype=np.int64))

    @property
    def n_added(self) -> int:
        """Vertices the seams added."""
        return int(np.count_nonzero(self.barycentric.max(axis=1) < 1.0))

    def weights_on(self, vertex: np.ndarray, face: np.ndarray,
                   input_faces: np.ndarray) -> np.ndarray:
        """(k, 3) the weights of vertices ``vertex (k,)`` on the corners of the input
        faces ``face (k,)`` (each must lie on its face: its own face's corners with a
        weight are corners of ``face``)."""
        own = input_faces[self.source_face[vertex]]  # (k, 3) corners
        target = input_faces[face]  # (k, 3)
        same = own[:, :, None] == target[:, None, :]  # (k, own corner, target corner)
        return np.einsum("kc,kcd->kd", self.barycentric[vertex], same.astype(np.float64))

    def with_piece_split(self, rows: np.ndarray, ids: np.ndarray, split: Split,
                         input_faces: np.ndarray) -> Refined:
        """This patch with the piece of faces ``rows`` (ascending; ``ids`` its vertices'
        ids here, ascending, as :func:`flatten_core.cutting.pieces.submesh` numbers them) split as
        ``split`` says: its first ``len(rows)`` faces take the rows, the rest are added
        after the last face, its new vertices after the last vertex."""
        n = self.mesh.n_vertices
        k = len(split.t)
        local = np.concatenate([ids, np.arange(n, n + k)])
        faces = np.concatenate([self.mesh.faces, local[split.faces[len(rows):]]])
        faces[rows] = local[split.faces[:len(rows)]]
        face_source = np.concatenate([self.face_source,
                                      self.face_source[rows[split.parent[len(rows):]]]])
        home = self.face_source[rows[split.edge_face]]  # (k,) the input face of each edge
        a, b = ids[split.ends[:, 0]], ids[split.ends[:, 1]]
        t = split.t[:, None]
        bary = ((1.0 - t) * self.weights_on(a, home, input_faces)
                + t * self.weights_on(b, home, input_faces))
        v = self.mesh.vertices
        points = (1.0 - t) * v[a] + t * v[b]
        vertices = np.concatenate([v, points])
        vertices.setflags(write=False)
        faces.setflags(write=False)
        return Refined(Mesh(vertices, faces, self.mesh.repairs),
                       np.concatenate([self.source_face, home]),
                       np.concatenate([self.barycentric, bary]), face_source)


@dataclass(frozen=True)
class Split:
    """A mesh's faces split along the zero set of a field (:func:`split_along`).

    Attributes
    ----------
    faces : (m', 3) int64
        The parts, on the mesh's vertex ids then ``n + i`` for the ``i``-th new vertex;
        the first m rows lie in the mesh's faces row for row (a crossed face's first
        part), the others after them.
    parent : (m',) int64
        The face of the mesh each part lies in.
    side : (m',) int64
        1 where the field is positive on the part, else 0.
    ends : (k, 2) int64
        The edge each new vertex lies on, its two end vertices.
    t : (k,) float64
        Where along it: ``(1 - t) ends[:, 0] + t ends[:, 1]``.
    edge_face : (k,) int64
        A face of the mesh that holds that edge.
    field : (n,) float64
        The field as split: ``phi`` with the vertices a crossing moved onto set to 0.
    """

    faces: np.ndarray
    parent: np.ndarray
    side: np.ndarray
    ends: np.ndarray
    t: np.ndarray
    edge_face: np.ndarray
    field: np.ndarray

    def vertices(self, vertices: np.ndarray) -> np.ndarray:
        """(n + k, 3) the mesh's ``vertices (n, 3)`` and the new ones after them."""
        t = self.t[:, None]
        return np.concatenate([vertices, (1.0 - t) * vertices[self.ends[:, 0]]
                               + t * vertices[self.ends[:, 1]]])


def split_along(vertices: np.ndarray, faces: np.ndarray, phi: np.ndarray,
                fixed: np.ndarray | None = None, snap: float = SNAP) -> Split:
    """The faces split along the zero set of ``phi``, linear on each face.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    phi : (n,) float64
        The field; its sign says each vertex's side.
    fixed : (f, 2) int64, optional
        Edges no new vertex may lie on (a piece's outline where another piece's faces
        lie across): a crossing there moves to the end where ``|phi|`` is the smaller.
    snap : float
        A crossing within this share of an edge from an end moves onto that end.

    Returns
    -------
    Split
        Orientation kept: every part turns as the face it lies in.
    """
    n, m = len(vertices), len(faces)
    phi = np.array(phi, dtype=np.float64, copy=True)
    a, b = faces.reshape(-1), np.roll(faces, -1, axis=1).reshape(-1)
    key = np.minimum(a, b) * n + np.maximum(a, b)
    keys, first = np.unique(key, return_index=True)
    e0, e1 = keys // n, keys % n
    edge_face = first // 3

    def crossing() -> tuple[np.ndarray, np.ndarray]:
        p, q = phi[e0], phi[e1]
        cross = p * q < 0
        t = np.where(cross, p / np.where(cross, p - q, 1.0), 0.0)
        return cross, t

    cross, t = crossing()
    if fixed is not None and len(fixed):
        fk = np.minimum(fixed[:, 0], fixed[:, 1]) * n + np.maximum(fixed[:, 0], fixed[:, 1])
        hold = cross & np.isin(keys, fk)
        near_0 = np.abs(phi[e0]) <= np.abs(phi[e1])
        phi[e0[hold & near_0]] = 0.0
        phi[e1[hold & ~near_0]] = 0.0
        cross, t = crossing()
    phi[e0[cross & (t < snap)]] = 0.0
    phi[e1[cross & (t > 1.0 - snap)]] = 0.0
    cross, t = crossing()
    new_id = np.full(len(keys), -1, dtype=np.int64)
    new_id[cross] = n + np.arange(int(cross.sum()))

    def mid(u: np.ndarray, w: np.ndarray) -> np.ndarray:
        at = np.searchsorted(keys, np.minimum(u, w) * n + np.maximum(u, w))
        return new_id[at]

    s = np.sign(phi)[faces]  # (m, 3)
    pos, neg = (s > 0).any(axis=1), (s < 0).any(axis=1)
    crossed = pos & neg
    side = np.where(pos, 1, np.where(neg, 0, (phi[faces].sum(axis=1) >= 0).astype(int)))
    side = side.astype(np.int64)
    out = np.array(faces, dtype=np.int64, copy=True)
    extra, extra_parent, extra_side = [], [], []
    points = vertices  # for the quads' diagonals
    t_all = t

    def new_point(u: np.ndarray, w: np.ndarray) -> np.ndarray:
        at = np.searchsorted(keys, np.minimum(u, w) * n + np.maximum(u, w))
        tt = np.where(e0[at] == u, t_all[at], 1.0 - t_all[at])
        return (1.0 - tt)[:, None] * points[u] + tt[:, None] * points[w]

    # through a corner: the zero corner z, then u and w of opposite signs
    one = np.flatnonzero(crossed & (s == 0).any(axis=1))
    if len(one):
        r = np.argmax(s[one] == 0, axis=1)
        z = faces[one, r]
        u = faces[one, (r + 1) % 3]
        w = faces[one, (r + 2) % 3]
        x = mid(u, w)
        out[one] = np.stack([z, u, x], axis=1)
        side[one] = (np.sign(phi[u]) > 0).astype(np.int64)
        extra.append(np.stack([z, x, w], axis=1))
        extra_parent.append(one)
        extra_side.append((np.sign(phi[w]) > 0).astype(np.int64))
    # across two edges: the lone corner l, its crossings x1 (towards u), x2 (towards w)
    two = np.flatnonzero(crossed & ~(s == 0).any(axis=1))
    if len(two):
        lone = -s[two].sum(axis=1)
        r = np.argmax(s[two] == lone[:, None], axis=1)
        lv = faces[two, r]
        u = faces[two, (r + 1) % 3]
        w = faces[two, (r + 2) % 3]
        x1, x2 = mid(lv, u), mid(lv, w)
        out[two] = np.stack([lv, x1, x2], axis=1)
        side[two] = (lone > 0).astype(np.int64)
        # the quad x1, u, w, x2 over its shorter diagonal
        p1, p2 = new_point(lv, u), new_point(lv, w)
        short = (np.linalg.norm(p1 - points[w], axis=1)
                 <= np.linalg.norm(points[u] - p2, axis=1))
        q1 = np.where(short[:, None], np.stack([x1, u, w], axis=1), np.stack([x1, u, x2], axis=1))
        q2 = np.where(short[:, None], np.stack([x1, w, x2], axis=1), np.stack([u, w, x2], axis=1))
        far = (lone < 0).astype(np.int64)
        extra += [q1, q2]
        extra_parent += [two, two]
        extra_side += [far, far]
    if extra:
        out = np.concatenate([out, *extra])
        parent = np.concatenate([np.arange(m), *extra_parent])
        side = np.concatenate([side, *extra_side])
    else:
        parent = np.arange(m)
    ends = np.stack([e0[cross], e1[cross]], axis=1).astype(np.int64)
    return Split(out.astype(np.int64), parent.astype(np.int64), side, ends, t[cross],
                 edge_face[cross].astype(np.int64), phi)


def _adjacency(mesh: Mesh) -> sp.csr_matrix:
    i, j = mesh.edges.T
    n = mesh.n_vertices
    return sp.csr_matrix((np.ones(2 * len(i)), (np.r_[i, j], np.r_[j, i])), shape=(n, n))


def rings(mesh: Mesh, seeds: np.ndarray, count: int) -> np.ndarray:
    """(n,) bool: the vertices within ``count`` edges of the vertex ids ``seeds``."""
    adjacency = _adjacency(mesh)
    near = np.zeros(mesh.n_vertices, dtype=bool)
    near[seeds] = True
    for _ in range(count):
        near = near | (adjacency @ near.astype(np.float64) > 0)
    return near


def side_field(mesh: Mesh, side: np.ndarray) -> np.ndarray:
    """(n,) float64 the mean over each vertex's faces of +1 (``side`` 1) or -1 (0),
    weighted by area: +-1 inside a side, between them on its outline."""
    area = mesh.face_areas
    sign = np.where(np.asarray(side) > 0, 1.0, -1.0)
    corners = mesh.faces.reshape(-1)
    n = mesh.n_vertices
    total = np.bincount(corners, np.repeat(area, 3), n)
    return np.bincount(corners, np.repeat(area * sign, 3), n) / np.maximum(
        total, np.finfo(float).tiny)


def smooth_field(mesh: Mesh, phi: np.ndarray, pinned: np.ndarray | None = None,
                 rounds: int = SMOOTH_ROUNDS) -> np.ndarray:
    """``phi (n,)`` averaged with its neighbours ``rounds`` times (each vertex takes the
    mean of itself and its neighbours), the ``pinned`` vertex ids held at 0 (a seam kept
    through them)."""
    adjacency = _adjacency(mesh)
    degree = np.asarray(adjacency.sum(axis=1)).ravel() + 1.0
    out = np.array(phi, dtype=np.float64, copy=True)
    pinned = np.zeros(0, dtype=np.int64) if pinned is None else np.asarray(pinned)
    out[pinned] = 0.0
    for _ in range(rounds):
        out = (out + adjacency @ out) / degree
        out[pinned] = 0.0
    return out


def smooth_polyline(points: np.ndarray, held: np.ndarray, closed: bool = False,
                    rounds: int = CURVE_ROUNDS) -> np.ndarray:
    """(k, 3) ``points`` (k, 3), a path's vertices in order, averaged ``rounds`` times
    with their neighbours on the path (weights 1/4, 1/2, 1/4), the points ``held``
    (k,) bool kept where they are (a path's ends, unless ``closed``: a loop)."""
    out = np.array(points, dtype=np.float64, copy=True)
    keep = np.array(held, dtype=bool, copy=True)
    if closed:
        out, keep = out[:-1], keep[:-1]  # the loop's last point is its first
    elif len(out):
        keep[[0, -1]] = True
    for _ in range(rounds):
        if closed:
            before, after = np.roll(out, 1, axis=0), np.roll(out, -1, axis=0)
        else:
            before = np.concatenate([out[:1], out[:-1]])
            after = np.concatenate([out[1:], out[-1:]])
        out = np.where(keep[:, None], out, 0.25 * before + 0.5 * out + 0.25 * after)
    return np.concatenate([out, out[:1]]) if closed else out


def _vertex_normals(mesh: Mesh) -> np.ndarray:
    """(n, 3) unit normals: each vertex's faces' area-weighted normals summed."""
    v, f = mesh.vertices, mesh.faces
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    out = np.zeros_like(v)
    for c in range(3):
        np.add.at(out, f[:, c], cross)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), np.finfo(float).tiny)


def curve_field(mesh: Mesh, paths: list[np.ndarray], side: np.ndarray | None,
                pinned: np.ndarray, rounds: int = CURVE_ROUNDS,
                band_rings: int = BAND_RINGS) -> np.ndarray:
    """(n,) float64 a field whose zero set runs along the seam ``paths`` (each (k + 1,)
    vertex ids of ``mesh``, one end to the other; a loop ends where it starts) smoothed
    into curves (:func:`smooth_polyline`, the ``pinned`` vertex ids held).

    Within ``band_rings`` rings of a path the field is the signed distance from the
    curve across the surface: ``(x - c) . (t x n)`` with ``c`` the nearest point of the
    curve, ``t`` its tangent there and ``n`` the surface's normal; its zero set is the
    curve pressed onto the surface along the normals, and a piecewise-linear field of it
    bends at each edge only as much as the curve does. Farther vertices (and those with a
    normal past :data:`FACING` of the curve's: across a thin part), and those whose
    nearest point is a path's end, take ``side
    (m,)``'s sign (1: positive, as in :func:`side_field`; None: the curve's sides
    throughout, a dart's corridor within the band) at the band's distance; the
    pinned vertices are 0. The zero set of the field :func:`smooth_field` gives, a
    smoothed indicator, still steps where the mesh does (docs/darts.md).
    """
    from scipy.spatial import cKDTree

    v = mesh.vertices
    n = mesh.n_vertices
    sign = np.ones(n) if side is None else np.sign(side_field(mesh, side))
    held = np.zeros(n, dtype=bool)
    held[np.asarray(pinned, dtype=np.int64)] = True
    normals = _vertex_normals(mesh)
    samples, tangents, normal_on, at_end, of_path = [], [], [], [], []
    step = float(np.median(mesh.edge_lengths)) / 8.0  # the curve's samples' spacing
    for path in paths:
        path = np.asarray(path, dtype=np.int64)
        closed = len(path) > 2 and path[0] == path[-1]
        curve = smooth_polyline(v[path], held[path], closed, rounds)
        a, b = curve[:-1], curve[1:]
        seg = b - a
        length = np.linalg.norm(seg, axis=1)
        cuts = np.maximum(np.ceil(length / step).astype(np.int64), 1)
        which = np.repeat(np.arange(len(seg)), cuts)
        t = (np.arange(cuts.sum()) - np.repeat(np.cumsum(cuts) - cuts, cuts) + 0.5) / cuts[which]
        samples.append(a[which] + t[:, None] * seg[which])
        tangents.append(seg[which] / np.maximum(length[which], np.finfo(float).tiny)[:, None])
        normal_on.append(normals[path[:-1]][which] * (1.0 - t)[:, None]
                         + normals[path[1:]][which] * t[:, None])
        end = np.zeros(len(which), dtype=bool)
        if not closed:  # a sample on a path's first or last segment, at its end's side
            end[(which == 0) & (t < 0.5)] = True
            end[(which == len(seg) - 1) & (t > 0.5)] = True
        at_end.append(end)
        of_path.append(np.full(len(which), len(of_path), dtype=np.int64))
    samples = np.concatenate(samples)
    of_path = np.concatenate(of_path)
    tangents = np.concatenate(tangents)
    normal_at = np.concatenate(normal_on)
    normal_at /= np.maximum(np.linalg.norm(normal_at, axis=1, keepdims=True),
                            np.finfo(float).tiny)
    across = np.cross(tangents, normal_at)
    across /= np.maximum(np.linalg.norm(across, axis=1, keepdims=True), np.finfo(float).tiny)
    at_end = np.concatenate(at_end)
    # the band: vertices within band_rings rings of a path
    band = rings(mesh, np.concatenate([np.asarray(p, dtype=np.int64) for p in paths]),
                 band_rings)
    ids = np.flatnonzero(band)
    _, nearest = cKDTree(samples).query(v[ids])
    dot = ((v[ids] - samples[nearest]) * across[nearest]).sum(axis=1)
    reach = float(np.abs(dot).max()) if len(dot) else 1.0
    phi = sign * max(reach, np.finfo(float).tiny)
    # each curve's sides to the pieces' (the side most of its band's vertices agree with:
    # a path runs either way)
    path = of_path[nearest]
    agree = np.sign(np.bincount(path, dot * sign[ids], len(paths)))
    agree = np.where(agree == 0, 1.0, agree)[path]
    # a vertex across a thin part (a finger's far side) is near the curve in space, not
    # on the surface: its normal turns away from the curve's
    facing = (normals[ids] * normal_at[nearest]).sum(axis=1) > FACING
    own = ~at_end[nearest] & facing
    if side is None:  # no pieces to side with (a dart): the curve's sides throughout
        agree, own = np.ones(len(ids)), np.ones(len(ids), dtype=bool)
    phi[ids[own]] = (agree * dot)[own]
    phi[held] = 0.0
    return phi

