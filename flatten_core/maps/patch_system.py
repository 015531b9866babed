"""One patch's Laplacian, shared by all its barycentric maps (the virtual boundary's
candidates and the fixed circle): assembled once, each candidate adds only its rim."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from flatten_core.mesh import Mesh
from flatten_core.mesh.geometry import edge_lengths
from flatten_core.solve import (
    SMALL_SYSTEM,
    Factorization,
    canonical_csr,
    dirichlet_system,
    symmetric_csr,
)

from . import boundary

__all__ = ["EDGE_WEIGHTS", "PatchSystem"]


#: Weightings whose weight of an edge depends on that edge alone (its 3D length), so that
#: the barycentric maps of one patch share their systems' free block
#: (:class:`PatchSystem`); mean value weights read the angles of the faces beside it.
EDGE_WEIGHTS = ("inverse_distance", "uniform")


def _edge_weights(kind: str, lengths: np.ndarray) -> np.ndarray:
    """(k,) weights of edges of these 3D lengths (:data:`EDGE_WEIGHTS`, as
    :mod:`.maps.weights` gives them)."""
    return 1.0 / lengths if kind == "inverse_distance" else np.ones(len(lengths))


class _Rim:
    """The rim of one annulus strip (:func:`boundary.virtual_boundary` of ``n_v`` nodes):
    its edges and where their weights go in the rim rows' sums. The strip's walk depends
    on the nodes' and the boundary's angles, not on the radius, so every radius of one
    ``n_v`` shares it.

    After each step of the strip's walk one rim edge joins the boundary vertex and the
    virtual node it stands at: (bn, vk) after a boundary step (bn, bi, vk), (bi, vn) after a
    virtual one (vk, vn, bi).
    """

    def __init__(self, strip: np.ndarray, n: int, n_v: int, indptr: np.ndarray,
                 weights: np.ndarray, starts: np.ndarray) -> None:
        from flatten_core._assembly import rim_arrays

        self.strip = strip
        # each rim row's own weights (in column order), then its rim weights: ``seq`` in
        # segments ``seg``, summed by np.add.reduceat as the patch's rows are (one
        # compiled pass: a dozen numpy calls on a few hundred entries cost more)
        self.rim_b, self.rim_v, self.rows, self.seg, self.seq, self.at_rim = rim_arrays(
            np.ascontiguousarray(strip, dtype=np.int64), n, n_v, indptr, weights, starts)
        self.edges = np.stack([self.rim_b, n + self.rim_v], axis=1)


class PatchSystem:
    """The Laplacian of one patch's edges and its holes' fans (:func:`boundary.hole_fans`),
    assembled once for every barycentric map of it with an edge weighting
    (:data:`EDGE_WEIGHTS`).

    Its unknowns are the patch's vertices, then the holes' virtual vertices. The fixed
    circle's system is its rows and columns off the outline. The virtual boundary's
    system is all of it plus the annulus's rim edges (a patch vertex to a virtual node),
    which only add to the diagonal and the right-hand side: every ``n_v`` and radius has
    the same pattern, so one factor's analysis serves them all (:meth:`virtual_map`).

    Attributes
    ----------
    lap : (n + h, n + h) csr_matrix
        ``D - W`` over the patch's edges and the fans' (sorted indices, every diagonal
        entry stored).
    points : (n + h, 3) float64
        The unknowns' 3D positions (for the factorisation's ordering).
    """

    def __init__(self, mesh: Mesh, kind: str, loops: tuple[np.ndarray, ...]) -> None:
        n = mesh.n_vertices
        self.kind, self.n, self.n_faces = kind, n, mesh.n_faces
        centres, fans = boundary.hole_fans(mesh.vertices, loops[1:], n)
        self.points = np.concatenate([mesh.vertices, centres])
        edges, lengths = mesh.edges, mesh.edge_lengths
        if len(fans):
            edges = boundary.extended_edges(np.concatenate([mesh.faces, fans]), n, edges)
            lengths = np.concatenate([lengths, edge_lengths(self.points,
                                                            edges[len(mesh.edges):])])
        w = _edge_weights(kind, lengths)
        size = len(self.points)
        self.lap = symmetric_csr(edges[:, 0].astype(np.int32), edges[:, 1].astype(np.int32),
                                 -w, np.zeros(size))
        rows = np.repeat(np.arange(size), np.diff(self.lap.indptr))
        self._diagonal = np.flatnonzero(self.lap.indices == rows)  # positions in data
        # each row's weights in column order, the diagonal left out: the row sums are
        # np.add.reduceat's over them, as scipy's W.sum(axis=1) takes them, so the
        # Laplacian is D - W of the weight matrix (:mod:`.maps.weights`) to the last bit
        off = np.ones(len(rows), dtype=bool)
        off[self._diagonal] = False
        self._weights = -self.lap.data[off]
        per_row = np.diff(self.lap.indptr) - 1  # (a patch's every row has neighbours)
        self._starts = np.cumsum(per_row) - per_row
        self.lap.data[self._diagonal] = np.add.reduceat(self._weights, self._starts)
        self._factor: Factorization | None = None
        #: The last candidate's factor, kept by :meth:`release_factor` below
        #: :data:`.solve.SMALL_SYSTEM` unknowns: its symbolic analysis serves a re-solve
        #: on the same pattern (the stretch re-solves of the virtual boundary's map,
        #: :func:`.maps.stretch.stretch_minimising`); None above, or before.
        self.kept: Factorization | None = None
        #: The fixed circle's factor (:meth:`circle_map`), kept likewise below
        #: :data:`.solve.SMALL_SYSTEM` unknowns: the stretch re-solves of the circle's map
        #: refactorise it on their own pattern, the circle's; None above, or before.
        self.circle_kept: Factorization | None = None
        self._rims: dict[int, _Rim] = {}  # the annulus's rim of each n_v tried
        self._candidate: sp.csr_matrix | None = None  # the candidates' matrix (virtual_map)

    def virtual_map(self, augmented: boundary.AugmentedMesh) -> np.ndarray:
        """The paper's map on ``augmented`` (this patch's :func:`boundary.virtual_boundary`):
        its (N, 2) uv, virtual nodes included. The factor is kept and refactorised in place
        for the next candidate (:meth:`release_factor` lets it go)."""
        n, n_v = self.n, len(augmented.virtual_uv)
        strip = augmented.faces[self.n_faces:]
        if len(self.points) > n:  # the annulus, not the holes' fans
            strip = strip[strip.max(axis=1) < n + n_v]
        rim = self._rims.get(n_v)
        if rim is None or not np.array_equal(rim.strip, strip):
            rim = self._rims[n_v] = _Rim(strip, n, n_v, self.lap.indptr, self._weights,
                                         self._starts)
        rim_b, rim_v = rim.rim_b, rim.rim_v
        w = _edge_weights(self.kind, edge_lengths(augmented.vertices, rim.edges))
        size = len(self.points)
        # every candidate's values in one matrix on the patch's pattern, written in place
        # (the factor refactorises it without a new CSC view or a search for its entries)
        lap = self._candidate
        if lap is None:
            lap = self._candidate = canonical_csr(self.lap.data.copy(), self.lap.indices,
                                                  self.lap.indptr, self.lap.shape)
        else:
            lap.data[:] = self.lap.data
        # the rim rows' sums again, their rim weights after the patch's (their columns
        # come after its), by the same reduction (see __init__)
        rim.seq[rim.at_rim] = w
        lap.data[self._diagonal[rim.rows]] = np.add.reduceat(rim.seq, rim.seg)
        rhs = np.stack([np.bincount(rim_b, weights=w * augmented.virtual_uv[rim_v, c],
                                    minlength=size) for c in range(2)], axis=1)
        if self._factor is None:
            self._factor = Factorization(lap, symmetric=True, points=self.points)
        else:
            self._factor.refactorise(lap)
        x = self._factor.solve(rhs)
        return np.concatenate([x[:n], augmented.virtual_uv, x[n:]])

    def release_factor(self) -> None:
        """Drop the candidates' factor (before the release allocates: peak memory), or
        on a small patch keep it as :attr:`kept` (its memory is nothing beside the
        analysis it saves the stretch re-solves)."""
        if self._factor is not None and len(self.points) < SMALL_SYSTEM:
            self.kept = self._factor
        self._factor = None
        self._candidate = None  # (the kept factor's matrix: a later candidate gets its own)

    def circle_map(self, outline: np.ndarray, fixed_uv: np.ndarray) -> np.ndarray:
        """(n + h, 2) the map with ``outline`` held at ``fixed_uv`` (its factor kept as
        :attr:`circle_kept` on a small patch)."""
        uv, factor = dirichlet_system(self.lap, outline, fixed_uv).solve(
            True, points=self.points)
        if factor is not None and len(self.points) < SMALL_SYSTEM:
            self.circle_kept = factor
        return uv
