"""Stretch-minimising barycentric map: the barycentric map solved again with each vertex's
weights scaled down by its stretch (Yoshizawa, Belyaev and Seidel, "A fast and simple
stretch-minimizing mesh parameterization", SMI 2004).

A barycentric map of a deep patch crowds its interior into a small part of the disk (each
vertex is the weighted mean of its neighbours, and the fixed circle holds the outline);
there the map's stretch (Sander et al. 2001, of the map from the plane back onto the
surface) is large. Dividing the weights towards each neighbour by that neighbour's stretch
pushes the vertices out of the crowded region, and each new solve keeps positive weights on
the same fixed convex outline, so every iterate is still an embedding (Tutte, Floater): a
flip-free start that is much less compressed, at the cost of one sparse solve per iteration.
The weights stay symmetric (``W_ij c_i c_j`` with ``c = 1 / stretch``, whose row-normalised
weights are ``W_ij c_j / sum_k W_ik c_k``), so the system stays SPD and keeps its pattern:
the factorisation reuses its symbolic analysis.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from flatten_core import errors
from flatten_core.mesh.geometry import signed_areas, triangle_areas, triangle_edge_lengths
from flatten_core.metrics import area_error, shape_error
from flatten_core.solve import Factorization, canonical_csr, sparse_product, split_free

from .weights import laplacian

__all__ = ["stretch_minimising", "ITERATIONS", "vertex_stretch"]

#: Most re-solves (the errors stop falling after 2-5 on the deep study meshes).
ITERATIONS = 8


def vertex_stretch(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray,
                   areas: np.ndarray | None = None,
                   signed: np.ndarray | None = None) -> np.ndarray:
    """(n,) L2 stretch at each vertex: the root mean square, weighted by the faces' 3D
    areas, of Sander's L2 stretch ``sqrt((|S_s|^2 + |S_t|^2) / 2)`` of the map from the
    plane ``uv : (n, 2)`` onto the surface over the faces around it (1 where isometric).
    ``areas``: the faces' 3D areas (:func:`triangle_areas`) when the caller has them;
    ``signed``: the map's signed areas (:func:`signed_areas` of ``uv``) likewise.
    One compiled pass (:func:`flatten_core._assembly.vertex_stretch_arrays`).
    """
    from flatten_core._assembly import vertex_stretch_arrays

    faces = np.ascontiguousarray(faces, dtype=np.int64)
    vertices = np.ascontiguousarray(vertices, dtype=np.float64)
    signed = signed_areas(uv, faces) if signed is None else signed
    twice = 2.0 * np.maximum(signed, np.finfo(float).tiny)
    areas = triangle_areas(vertices, faces) if areas is None else areas
    return vertex_stretch_arrays(vertices, faces, np.ascontiguousarray(uv, dtype=np.float64),
                                 twice, np.ascontiguousarray(areas, dtype=np.float64))


class _Blocks:
    """The free and fixed blocks (:func:`.solve.split_free`) of ``D - W``
    (:func:`.weights.laplacian`) for weights ``W`` on the pattern of ``w0`` ((N, N) CSR),
    each re-solve's values written into the first one's layout: the same matrices as
    ``split_free(laplacian(W), fixed)`` to the bit (the row sums by ``np.add.reduceat``, as
    scipy takes them), without their scipy temporaries, and the free block on one pattern
    (its refactorisation finds its entries at once). ``D - W``'s pattern is ``W``'s with
    each row's diagonal put in its place (no scipy sum or difference), and every call
    writes its values into the same two matrices (no scipy construction per re-solve: a
    caller keeps no earlier pair). A pattern with a stored diagonal, an empty row or a
    weight that is not positive (whose zeros scipy would drop) takes scipy's route."""

    def __init__(self, w0: sp.csr_matrix, fixed: np.ndarray) -> None:
        from flatten_core._assembly import laplacian_layout

        self.w0, self.fixed = w0, fixed
        size, nnz = w0.shape[0], w0.nnz
        # D - W's pattern (its entries all nonzero: positive weights, positive sums): each
        # row's diagonal after its entries of lower columns (one compiled pass, which also
        # finds an empty row or a stored diagonal)
        indptr = np.zeros(size + 1, dtype=np.int64)
        indices = np.zeros(nnz + size, dtype=np.int64)
        self.diag, self.off = np.zeros(size, dtype=np.int64), np.zeros(nnz, dtype=np.int64)
        self.fast = bool(w0.has_canonical_format and np.all(w0.data > 0) and laplacian_layout(
            w0.indptr.astype(np.int64), w0.indices.astype(np.int64), indptr, indices,
            self.diag, self.off))
        if not self.fast:
            return
        self.nnz = nnz + size
        self.starts = w0.indptr[:-1]
        # each block entry's place in D - W's values: the blocks of a matrix of places
        places = canonical_csr(np.arange(self.nnz, dtype=np.float64),
                               indices.astype(w0.indices.dtype),
                               indptr.astype(w0.indptr.dtype), w0.shape)
        self.ii, self.ib = split_free(places, fixed)
        self.take_ii = self.ii.data.astype(np.int64)
        self.take_ib = self.ib.data.astype(np.int64)

    def __call__(self, data: np.ndarray) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """``(L_II, L_IB)`` for the weights ``data`` (w0's entries, in its order); on the
        fast route the same two matrices every call, their values overwritten."""
        if not self.fast:
            w = sp.csr_matrix((data, self.w0.indices, self.w0.indptr), shape=self.w0.shape)
            return split_free(laplacian(w), self.fixed)
        values = np.zeros(self.nnz)
        values[self.diag] = np.add.reduceat(data, self.starts)
        values[self.off] = -data
        np.take(values, self.take_ii, out=self.ii.data)
        np.take(values, self.take_ib, out=self.ib.data)
        return self.ii, self.ib


def stretch_minimising(vertices: np.ndarray, faces: np.ndarray, weights: sp.spmatrix,
                       fixed: np.ndarray, fixed_uv: np.ndarray, uv: np.ndarray,
                       points: np.ndarray | None = None, iterations: int = ITERATIONS,
                       time_limit: float | None = None,
                       analysed: Factorization | None = None) -> tuple[np.ndarray, int]:
    """Re-solve a barycentric map with stretch-scaled weights while E_S + E_C falls.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
        The patch; its vertices are the system's first ``n`` nodes (a virtual boundary's
        nodes and annulus come after them).
    weights : (N, N) sparse, symmetric
        The map's edge weights (:func:`.weights.edge_weight_matrix`), N >= n.
    fixed : (b,) int
        Nodes held in place (the circle).
    fixed_uv : (b, 2) float64
        Their planar positions.
    uv : (N, 2) float64
        The map solved with ``weights`` (iteration 0).
    points : (N, 3) float, optional
        Node positions, for the factorisation's ordering.
    iterations : int
        Most re-solves.
    time_limit : float, optional
        Seconds: no re-solve starts after them.
    analysed : Factorization, optional
        A factor of the free block's pattern (the barycentric map's own, once its solve is
        done): the first re-solve refactorises it, skipping a symbolic analysis, when its
        pattern is the re-solve's (:meth:`.solve.Factorization.same_pattern`; it is
        overwritten), and makes its own otherwise.

    Returns
    -------
    uv : (N, 2) float64
        The iterate with the least E_S + E_C over the patch's faces (``uv`` itself when no
        re-solve lowers it).
    solves : int
        Re-solves done.
    """
    t0 = time.perf_counter()
    n = len(vertices)
    w0 = weights if sp.issparse(weights) and weights.format == "csr" else sp.csr_matrix(weights)
    rows = np.repeat(np.arange(w0.shape[0]), np.diff(w0.indptr))
    is_free = np.ones(w0.shape[0], dtype=bool)
    is_free[fixed] = False
    free = np.flatnonzero(is_free)
    fixed = np.asarray(fixed, dtype=np.int64)
    fixed_uv = np.asarray(fixed_uv, dtype=np.float64)

    # the surface's side of E_S and E_C and of the stretch, once
    a3 = triangle_areas(vertices, faces)
    l3 = triangle_edge_lengths(vertices, faces)

    def score(x: np.ndarray) -> tuple[float, np.ndarray]:
        """E_S + E_C of ``x`` (inf where it flips a face) and its signed areas (the
        next re-solve's stretch reads them too)."""
        signed = signed_areas(x[:n], faces)
        if np.any(signed <= 0):
            return np.inf, signed
        return (area_error(vertices, faces, x[:n], a3, planar_areas=np.abs(signed))
                + shape_error(vertices, faces, x[:n], l3)), signed

    blocks = _Blocks(w0, fixed)
    best_score, signed = score(uv)
    best = uv
    scale = np.ones(w0.shape[0])
    factor = None
    solves = 0
    current = uv
    for _ in range(iterations):
        if time_limit is not None and time.perf_counter() - t0 >= time_limit:
            break
        scale[:n] /= vertex_stretch(vertices, faces, current[:n], a3, signed)
        scale /= scale[:n].max()  # only ratios matter; keeps the weights' magnitude
        l_ii, l_ib = blocks(w0.data * scale[rows] * scale[w0.indices])
        rhs = -sparse_product(l_ib, fixed_uv)
        del l_ib
        try:
            if factor is None and analysed is not None and analysed.same_pattern(l_ii):
                factor, analysed = analysed, None
                factor.refactorise(l_ii)
            elif factor is None:
                factor = Factorization(l_ii, symmetric=True,
                                       points=None if points is None else points[free])
            else:
                factor.refactorise(l_ii)
            x = np.array(current, copy=True)
            x[free] = factor.solve(rhs)
        except errors.SolverFailed:
            break
        solves += 1
        s, signed_x = score(x)
        if not s < best_score:
            break
        best, best_score, current, signed = x, s, x, signed_x
    return best, solves
