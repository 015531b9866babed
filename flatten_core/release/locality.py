"""The release's own vertex and face order, for memory locality: :func:`renumbering`.

The release's passes gather each face's and edge's vertices and scatter gradients back
to them; on a mesh whose faces come in no spatial order (a scan's, a remesher's) the
neighbours of one element lie anywhere in the vertex arrays and every pass misses the
cache. :func:`renumbering` orders the vertices along a Z-order (Morton) curve of the
start map, the faces by their lowest vertex in that order and the edges as
:func:`.mesh.topology.edge_table` sorts them, only where the mesh's own order is far from
local; the release runs on that copy and hands the map back in the caller's order.
The order is a function of the mesh and the start alone, so the same input gives the
same bits; it changes the round-off of every sum (docs/release_speed.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Renumbering", "renumbering", "morton_order", "scattered",
           "LOCALITY_MIN_FACES", "LOCALITY_SPAN"]

#: Faces from which the release may renumber: below, the release's arrays sit in the
#: core's cache whatever their order, and the sort would cost more than it saves.
LOCALITY_MIN_FACES = 8192
#: A mesh counts as scattered when the median of its faces' spans (the largest minus the
#: smallest vertex number of each face) exceeds this many times ``sqrt(n)``: a grid or a
#: mesh listed in sweeps spans about ``sqrt(n)``, the study meshes' scans 8-114 times it.
LOCALITY_SPAN = 4.0
#: Bits of each axis of the Morton curve (a 65536 x 65536 grid over the start map).
MORTON_BITS = 16


def morton_order(points: np.ndarray) -> np.ndarray:
    """The order ``(n,) int64`` of ``points (n, 2)`` along a Z-order curve over their
    bounding square (:data:`MORTON_BITS` bits an axis); points in one cell keep their
    order (a stable sort)."""
    p = np.asarray(points, dtype=np.float64)
    low = p.min(axis=0)
    side = float(np.max(p.max(axis=0) - low))
    top = (1 << MORTON_BITS) - 1
    scale = top / side if side > 0 else 0.0
    q = np.minimum(((p - low) * scale).astype(np.int64), top)
    code = _spread(q[:, 0]) | (_spread(q[:, 1]) << 1)
    return np.argsort(code, kind="stable")


def _spread(x: np.ndarray) -> np.ndarray:
    """The bits of ``x`` (int64, below ``2**16``) moved to the even positions."""
    x = x & 0xFFFF
    x = (x | (x << 8)) & 0x00FF00FF
    x = (x | (x << 4)) & 0x0F0F0F0F
    x = (x | (x << 2)) & 0x33333333
    return (x | (x << 1)) & 0x55555555


def scattered(faces: np.ndarray, n: int) -> bool:
    """Whether the faces ``(m, 3)`` of an ``n``-vertex mesh span, at the median, more
    than :data:`LOCALITY_SPAN` ``sqrt(n)`` vertex numbers (see there)."""
    if not len(faces):
        return False
    span = float(np.median(faces.max(axis=1) - faces.min(axis=1)))
    return span > LOCALITY_SPAN * np.sqrt(n)


@dataclass(frozen=True)
class Renumbering:
    """One renumbering of a mesh: ``order (n,)``: the caller's vertex of each new one;
    ``rank (n,)``: the new number of each caller's vertex; ``face_order (m,)``: the
    caller's face of each new one."""

    order: np.ndarray
    rank: np.ndarray
    face_order: np.ndarray

    def vertices(self, x: np.ndarray) -> np.ndarray:
        """Per-vertex rows ``x (n, ...)`` in the new order."""
        return x[self.order]

    def faces(self, faces: np.ndarray) -> np.ndarray:
        """The faces ``(m, 3)`` renumbered and reordered (each keeps its orientation and
        its first vertex)."""
        return self.rank[faces[self.face_order]]

    def loops(self, loop):
        """A boundary loop ``(b,)`` or a sequence of them, renumbered (None stays None)."""
        if loop is None:
            return None
        if isinstance(loop, np.ndarray):
            return self.rank[loop]
        return type(loop)(self.rank[x] for x in loop) if isinstance(loop, tuple) else [
            self.rank[x] for x in loop]

    def edges(self, edges: np.ndarray) -> np.ndarray:
        """Unique edges ``(k, 2)`` (lower vertex first) renumbered and sorted as
        :func:`.mesh.topology.edge_table` sorts a mesh's."""
        e = np.sort(self.rank[edges], axis=1)
        n = len(self.rank)
        return e[np.argsort(e[:, 0] * n + e[:, 1], kind="stable")]

    def to_caller(self, x: np.ndarray) -> np.ndarray:
        """Per-vertex rows ``x (n, ...)`` in the new order back in the caller's."""
        return x[self.rank]


def renumbering(faces: np.ndarray, uv: np.ndarray) -> Renumbering | None:
    """The release's order of a mesh (see the module docstring) from its faces ``(m, 3)
    int64`` and start map ``uv (n, 2) float64``; None where the mesh has fewer than
    :data:`LOCALITY_MIN_FACES` faces, is not :func:`scattered`, or the start is not
    finite (then the release runs in the caller's order)."""
    n = len(uv)
    if (len(faces) < LOCALITY_MIN_FACES or not scattered(faces, n)
            or not np.all(np.isfinite(uv))):
        return None
    order = morton_order(uv)
    rank = np.zeros(n, dtype=np.int64)
    rank[order] = np.arange(n)
    face_order = np.argsort(rank[faces].min(axis=1), kind="stable")
    return Renumbering(order, rank, face_order)
