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
from scipy.sparse import csgraph

__all__ = [
    "EdgeTable",
    "edge_table",
    "half_edges",
    "boundary_loops",
    "face_components",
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
    half_edges : (3 m, 2) int64
        Directed half-edges in face order (see :func:`half_edges`).
    edges : (k, 2) int64
        Unique undirected edges, each row sorted ascending.
    edge_of_half : (3 m,) int64
        Index into ``edges`` of every half-edge.
    face_count : (k,) int64
        Number of faces using each edge: 1 on the boundary, 2 inside, more is non-manifold.
    """

    half_edges: np.ndarray
    edges: np.ndarray
    edge_of_half: np.ndarray
    face_count: np.ndarray

    @cached_property
    def half_edges_by_edge(self) -> np.ndarray:
        """(3 m,) half-edge ids grouped by edge (stable), with ``edge_start`` as offsets."""
        return np.argsort(self.edge_of_half, kind="stable")

    @cached_property
    def edge_start(self) -> np.ndarray:
        """(k,) offset of each edge's first half-edge in ``half_edges_by_edge``."""
        return np.cumsum(self.face_count) - self.face_count

    @cached_property
    def interior_pairs(self) -> np.ndarray:
        """(k_i, 2) the two half-edge ids of every edge shared by exactly two faces."""
        interior = np.flatnonzero(self.face_count == 2)
        start = self.edge_start[interior]
        order = self.half_edges_by_edge
        return np.stack([order[start], order[start + 1]], axis=1)

    @cached_property
    def boundary_half_edges(self) -> np.ndarray:
        """(b,) ids of the half-edges whose edge has a single face."""
        return np.flatnonzero(self.face_count[self.edge_of_half] == 1)


def edge_table(faces: np.ndarray) -> EdgeTable:
    """Build the :class:`EdgeTable` of a triangle list in one sort.

    Parameters
    ----------
    faces : (m, 3) int
        Triangle vertex indices, 0-based.
    """
    he = half_edges(faces)
    lo = he.min(axis=1)
    hi = he.max(axis=1)
    n = int(hi.max()) + 1 if he.size else 1
    key = lo * n + hi
    unique_key, edge_of_half, count = np.unique(key, return_inverse=True, return_counts=True)
    edges = np.stack([unique_key // n, unique_key % n], axis=1)
    return EdgeTable(he, edges, edge_of_half.reshape(-1), count.astype(np.int64))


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
    bhe = table.half_edges[table.boundary_half_edges]
    if len(bhe) == 0:
        return []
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

    Returns
    -------
    count : int
    label : (m,) int32
        Component of each face.
    """
    table = edge_table(faces) if table is None else table
    m = len(faces)
    pairs = table.interior_pairs // 3
    graph = sp.csr_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
    return csgraph.connected_components(graph, directed=False)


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
    f1, f2 = h1 // 3, h2 // 3
    he = table.half_edges
    # The corner of face f at vertex v is 3 f + (position of v in f).
    def corner(f: np.ndarray, v: np.ndarray) -> np.ndarray:
        pos = np.argmax(faces[f] == v[:, None], axis=1)
        return 3 * f + pos

    a, b = he[h1, 0], he[h1, 1]
    rows = np.concatenate([corner(f1, a), corner(f1, b)])
    cols = np.concatenate([corner(f2, a), corner(f2, b)])
    nc = 3 * len(faces)
    graph = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(nc, nc))
    _, label = csgraph.connected_components(graph, directed=False)
    vertex_of_corner = faces.reshape(-1)
    fans = np.unique(np.stack([vertex_of_corner, label], axis=1), axis=0)
    return np.bincount(fans[:, 0], minlength=n_vertices).astype(np.int64)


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
    h1, h2 = table.interior_pairs[:, 0], table.interior_pairs[:, 1]
    he = table.half_edges
    consistent = he[h1, 0] == he[h2, 1]
    f1, f2 = h1 // 3, h2 // 3
    other = np.where(consistent, f2, f2 + m)
    rows = np.concatenate([f1, f1 + m])
    cols = np.concatenate([other, np.where(consistent, f2 + m, f2)])
    graph = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(2 * m, 2 * m))
    _, label = csgraph.connected_components(graph, directed=False)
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
    n_vertices = len(np.unique(np.asarray(faces)))
    return int(n_vertices - len(table.edges) + len(faces))
