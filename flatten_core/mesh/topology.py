"""Combinatorial structure of a triangle mesh: edges, boundary loops, components, fans.

Every function takes ``faces : (m, 3) int64`` (0-based) and works in one vectorised pass
(numpy sorting plus ``scipy.sparse.csgraph``); none loops over vertices or faces in Python.
Half-edge ``h`` of face ``f`` is ``faces[f, h % 3] -> faces[f, (h + 1) % 3]`` with
``h = 3 f + corner``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from flatten_core import _csgraph as csgraph

__all__ = [
    "EdgeTable",
    "edge_table",
    "half_edges",
    "boundary_loops",
    "face_components",
    "face_neighbours",
    "vertex_fan_counts",
    "orientation_classes",
    "euler_characteristic",
]


def half_edges(faces: np.ndarray) -> np.ndarray:
    """Directed half-edges in face order.

    Parameters
    ----------
    faces : (m, 3) int
        Triangle vertex indices.

    Returns
    -------
    (3 m, 2) int64
        Row ``3 f + c`` is ``faces[f, c] -> faces[f, (c + 1) % 3]``.
    """
    faces = np.asarray(faces, dtype=np.int64)
    return np.stack([faces, np.roll(faces, -1, axis=1)], axis=2).reshape(-1, 2)


@dataclass(frozen=True)
class EdgeTable:
    """Unique undirected edges and how the half-edges map onto them.

    Attributes
    ----------
    faces : (m, 3) int64
        The triangles the table was built from (half-edge ``h`` runs from
        ``faces.flat[h]`` to the next corner of its face).
    edges : (k, 2) int64
        Unique undirected edges, each row sorted ascending, rows sorted lexicographically.
    edge_of_half : (3 m,) int64
        Index into ``edges`` of every half-edge.
    face_count : (k,) int64
        Number of faces using each edge: 1 on the boundary, 2 inside, more is non-manifold.
    half_edges_by_edge : (3 m,) int64
        Half-edge ids grouped by edge (in face order within an edge), with ``edge_start``
        as offsets: the permutation of the one sort that built the table.
    edge_start : (k,) int64
        Offset of each edge's first half-edge in ``half_edges_by_edge``.
    """

    faces: np.ndarray
    edges: np.ndarray
    edge_of_half: np.ndarray
    face_count: np.ndarray
    half_edges_by_edge: np.ndarray
    edge_start: np.ndarray

    @cached_property
    def half_edges(self) -> np.ndarray:
        """(3 m, 2) int64 directed half-edges in face order (see :func:`half_edges`)."""
        return half_edges(self.faces)

    def heads(self, h: np.ndarray) -> np.ndarray:
        """(k,) the vertex each half-edge ``h : (k,)`` points to (its face's next corner)."""
        return self.faces.reshape(-1)[h - h % 3 + (h % 3 + 1) % 3]

    @cached_property
    def interior_pairs(self) -> np.ndarray:
        """(k_i, 2) the two half-edge ids of every edge shared by exactly two faces."""
        interior = np.flatnonzero(self.face_count == 2)
        start = self.edge_start[interior]
        order = self.half_edges_by_edge
        return np.stack([order[start], order[start + 1]], axis=1)

    @cached_property
    def boundary_half_edges(self) -> np.ndarray:
        """(b,) ids of the half-edges whose edge has a single face, ascending."""
        single = np.flatnonzero(self.face_count == 1)  # (k,) pass, not a (3 m,) gather
        return np.sort(self.half_edges_by_edge[self.edge_start[single]])

    @cached_property
    def consistent_pairs(self) -> np.ndarray:
        """(k_i,) bool: the two faces of each interior edge traverse it in opposite ways.

        Both half-edges join the same two vertices, so they run opposite ways exactly when
        they start at different ones (an edge of two distinct vertices; validation
        rejects a face with a repeated vertex before it asks).
        """
        tail = self.faces.reshape(-1)
        return tail[self.interior_pairs[:, 0]] != tail[self.interior_pairs[:, 1]]

    @cached_property
    def orientation_cover(self) -> np.ndarray:
        """(2 m,) component labels of the orientation double cover (see
        :func:`orientation_classes`): node ``f`` is face f as is, ``f + m`` flipped.

        Computed once per table: it also gives the face components (each component of
        faces is one or two components of the cover), so validation labels one graph.
        """
        m = len(self.faces)
        h1, h2 = self.interior_pairs[:, 0], self.interior_pairs[:, 1]
        consistent = self.consistent_pairs
        f1, f2 = h1 // 3, h2 // 3
        if consistent.all():
            # Consistently oriented (the usual input): the cover is two copies of the face
            # graph, so label the m faces once and number the flipped copies after them.
            graph = sp.coo_matrix((np.ones(len(f1), dtype=np.int8), (f1, f2)),
                                  shape=(m, m)).tocsr()
            count, label = csgraph.connected_components(graph, directed=False)
            return np.concatenate([label, label + count])
        rows = np.concatenate([f1, f1 + m])
        cols = np.concatenate([np.where(consistent, f2, f2 + m),
                               np.where(consistent, f2 + m, f2)])
        graph = sp.coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)),
                              shape=(2 * m, 2 * m)).tocsr()
        _, label = csgraph.connected_components(graph, directed=False)
        return label


def edge_table(faces: np.ndarray) -> EdgeTable:
    """Build the :class:`EdgeTable` of a triangle list in one (stable) sort.

    The sort of the ``3 m`` edge keys gives the unique edges, the inverse map, the face
    counts and the grouping of half-edges by edge at once. A stable sort is used because
    it is also the fastest on the nearly ordered keys of real meshes (scans and grids list
    neighbouring faces together).

    Parameters
    ----------
    faces : (m, 3) int
        Triangle vertex indices, 0-based.
    """
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    tail = faces.reshape(-1)  # half-edge h runs tail[h] -> head[h]
    head = np.zeros_like(faces)
    head[:, :2], head[:, 2] = faces[:, 1:], faces[:, 0]
    head = head.reshape(-1)
    n = int(max(tail.max(), 0)) + 1 if tail.size else 1
    # Every (3 m,) temporary is 48 MB at a million vertices and fresh memory costs page
    # faults (on this VM as much as the arithmetic), so buffers are reused in place.
    key = np.minimum(tail, head)
    key *= n
    key += np.maximum(tail, head)
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    new = np.ones(len(key), dtype=bool)
    np.not_equal(sorted_key[1:], sorted_key[:-1], out=new[1:])
    starts = np.flatnonzero(new)
    ids = np.cumsum(new, out=sorted_key)  # the edge of each sorted half-edge, plus one
    ids -= 1
    edge_of_half = key  # (no longer needed as a key)
    edge_of_half[order] = ids
    del ids, sorted_key
    count = np.diff(np.append(starts, len(key)))
    first = order[starts]  # one half-edge of each edge: gathers, not a 64-bit division
    a, b = tail[first], head[first]
    edges = np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1)
    return EdgeTable(faces, edges, edge_of_half, count.astype(np.int64), order, starts)


def boundary_loops(faces: np.ndarray, table: EdgeTable | None = None) -> list[np.ndarray]:
    """Boundary loops as ordered vertex lists, each walked in the faces' direction.

    Walking a loop in the direction of its half-edges keeps the surface on the left, so on
    a consistently oriented disk the loop runs anticlockwise seen from the faces' normal
    side. Requires edge- and vertex-manifold input (each boundary vertex has one outgoing
    boundary half-edge).

    Parameters
    ----------
    faces : (m, 3) int
        Triangle vertex indices, 0-based.
    table : EdgeTable, optional
        Reused when the caller has one.

    Returns
    -------
    list of (b_i,) int64
        One array per loop, longest first.
    """
    table = edge_table(faces) if table is None else table
    h = table.boundary_half_edges
    if len(h) == 0:
        return []
    bhe = np.stack([table.faces.reshape(-1)[h], table.heads(h)], axis=1)
    n = int(max(bhe.max(), np.asarray(faces).max())) + 1
    graph = sp.csr_matrix((np.ones(len(bhe)), (bhe[:, 0], bhe[:, 1])), shape=(n, n))
    _, label = csgraph.connected_components(graph, directed=True, connection="weak")
    on_boundary = np.zeros(n, dtype=bool)
    on_boundary[bhe[:, 0]] = True
    loops = []
    # One DFS per loop (a handful of loops at most): each follows its cycle in C.
    starts = np.unique(label[on_boundary], return_index=True)[1]
    candidates = np.flatnonzero(on_boundary)[starts]
    for start in candidates:
        order = csgraph.depth_first_order(graph, int(start), directed=True,
                                          return_predecessors=False)
        loops.append(order.astype(np.int64))
    loops.sort(key=len, reverse=True)
    return loops


def face_components(faces: np.ndarray, table: EdgeTable | None = None) -> tuple[int, np.ndarray]:
    """Connected components of faces joined through shared (manifold) edges.

    Read off the orientation double cover (``EdgeTable.orientation_cover``): a component
    of faces is the pair of cover components {as is, flipped} of any of its faces.

    Returns
    -------
    count : int
    label : (m,) int32
        Component of each face, numbered from 0 in order of first appearance.
    """
    table = edge_table(faces) if table is None else table
    m = len(table.faces)
    cover = table.orientation_cover
    key = np.minimum(cover[:m], cover[m:])
    present = np.zeros(2 * m, dtype=bool)
    present[key] = True
    rank = np.cumsum(present) - 1
    return int(present.sum()), rank[key].astype(np.int32)


def face_neighbours(faces: np.ndarray) -> np.ndarray:
    """(m, 3) int64 the face across each edge of each face, -1 on the boundary: entry
    ``[f, c]`` is across half-edge ``3 f + c``. Edge-manifold input (an edge in at most
    two faces); the cuts into pieces and their seams walk faces by it."""
    f = np.asarray(faces, dtype=np.int64)
    m = len(f)
    a = f.reshape(-1)
    b = np.roll(f, -1, axis=1).reshape(-1)
    n = int(a.max()) + 1 if a.size else 1
    key = np.minimum(a, b) * n + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    k = key[order]
    out = np.full(3 * m, -1, dtype=np.int64)
    same = np.flatnonzero(k[1:] == k[:-1])
    out[order[same]] = order[same + 1] // 3
    out[order[same + 1]] = order[same] // 3
    return out.reshape(m, 3)


def vertex_fan_counts(faces: np.ndarray, n_vertices: int,
                      table: EdgeTable | None = None) -> np.ndarray:
    """Number of edge-connected fans of faces around each vertex.

    A manifold vertex has exactly one fan; a vertex where two cones touch (a "bow tie")
    has more. Corners ``(face, vertex)`` are joined across every two-face edge incident to
    the vertex, and the components are counted per vertex.

    Returns
    -------
    (n_vertices,) int64
        0 for unreferenced vertices.
    """
    table = edge_table(faces) if table is None else table
    faces = np.asarray(faces, dtype=np.int64)
    pairs = table.interior_pairs  # (k, 2) half-edge ids; half-edge h starts at corner h
    h1, h2 = pairs[:, 0], pairs[:, 1]
    consistent = table.consistent_pairs

    def next_corner(h: np.ndarray) -> np.ndarray:
        return h - h % 3 + (h % 3 + 1) % 3

    # h1 runs a -> b: its face's corners at a and b are h1 and next(h1). h2 runs b -> a
    # when the pair is consistent (corners next(h2) at a, h2 at b), else a -> b.
    n1, n2 = next_corner(h1), next_corner(h2)
    rows = np.concatenate([h1, n1])
    cols = np.concatenate([np.where(consistent, n2, h2), np.where(consistent, h2, n2)])
    nc = 3 * len(faces)
    graph = sp.coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)),
                          shape=(nc, nc)).tocsr()
    n_fans, label = csgraph.connected_components(graph, directed=False)
    # Corners are only ever joined to corners of the same vertex, so each fan (component)
    # belongs to one vertex: count fans per vertex without sorting pairs.
    vertex_of_fan = np.zeros(n_fans, dtype=np.int64)
    vertex_of_fan[label] = faces.reshape(-1)
    return np.bincount(vertex_of_fan, minlength=n_vertices).astype(np.int64)


def orientation_classes(faces: np.ndarray,
                        table: EdgeTable | None = None) -> tuple[bool, np.ndarray, int]:
    """Whether the faces can be oriented consistently, and which ones to flip.

    Each face gets two nodes (as is, flipped); an interior edge joins "as is" to "as is"
    when the two faces already traverse it in opposite directions, and "as is" to "flipped"
    otherwise. The surface is orientable iff no face's two nodes meet in one component.

    Returns
    -------
    orientable : bool
    flip : (m,) bool
        Faces to flip for a consistent orientation (meaningful when orientable); the
        larger class of each component is kept as is.
    inconsistent_edges : int
        Interior edges whose two faces traverse them in the same direction.
    """
    table = edge_table(faces) if table is None else table
    m = len(faces)
    consistent = table.consistent_pairs
    label = table.orientation_cover
    same, flipped = label[:m], label[m:]
    orientable = bool(np.all(same != flipped))
    keep_class = np.minimum(same, flipped)
    flip = same != keep_class
    # Per component keep the orientation most faces already have.
    comp = keep_class
    flips_per_comp = np.bincount(comp, weights=flip, minlength=2 * m)
    faces_per_comp = np.bincount(comp, minlength=2 * m)
    invert = flips_per_comp[comp] * 2 > faces_per_comp[comp]
    flip = flip ^ invert
    return orientable, flip, int(np.count_nonzero(~consistent))


def euler_characteristic(faces: np.ndarray, table: EdgeTable | None = None) -> int:
    """chi = V - E + F over the referenced vertices (1 for a disk)."""
    table = edge_table(faces) if table is None else table
    faces = np.asarray(faces)
    used = np.zeros(int(faces.max()) + 1, dtype=bool)
    used[faces.reshape(-1)] = True
    n_vertices = int(np.count_nonzero(used))
    return int(n_vertices - len(table.edges) + len(faces))
