"""Edge weights of the barycentric (convex combination) map, as sparse matrices.

Each function returns ``W : (N, N) csr`` with ``W[i, j] > 0`` the weight of neighbour j in
vertex i's combination (paper Eq. 2, before normalisation). Row-normalising gives the
paper's ``lambda_ij = W_ij / sum_k W_ik``; :func:`laplacian` gives ``L = D - W`` whose
interior rows are the paper's system (Eqs. 3, 5-7) multiplied by each row's weight sum.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from flatten_core.mesh.geometry import corner_angles, edge_lengths
from flatten_core.mesh.topology import edge_table, half_edges
from flatten_core.solve import canonical_csr

__all__ = [
    "WEIGHTS",
    "uniform",
    "inverse_distance",
    "mean_value",
    "cotangent",
    "cotangent_pairs",
    "edge_weight_matrix",
    "laplacian",
    "barycentric_matrix",
    "is_symmetric_kind",
]

#: Weightings offered to users (every one positive, so the map cannot fold).
WEIGHTS = ("inverse_distance", "uniform", "mean_value")


def _symmetric(n: int, edges: np.ndarray, w: np.ndarray) -> sp.csr_matrix:
    """``W`` with ``W_ij = W_ji = w_e`` for each undirected edge ``e = (i, j)``, ``i != j``.

    Distinct edges of nonzero weight (the meshes' unique edges) are assembled in one
    compiled pass (:func:`flatten_core._assembly.symmetric_csr_arrays`, its diagonal
    left out): the very matrix scipy's ``U + U.T`` makes, without its temporaries.
    Repeated edges, loops and zero weights (which scipy sums or drops) take scipy's route.
    """
    from flatten_core._assembly import symmetric_csr_arrays

    i, j = np.ascontiguousarray(edges.T)
    w = np.ascontiguousarray(w, dtype=np.float64)
    k = len(w)
    if 0 < k and n + 2 * k < np.iinfo(np.int32).max and not np.any(i == j) \
            and np.all(w != 0) and i.min() >= 0 and max(i.max(), j.max()) < n:
        # (int32 ids: the kernel's one compiled signature, as the patch system has it)
        data, indices, indptr = symmetric_csr_arrays(i.astype(np.int32),
                                                     j.astype(np.int32), w, np.zeros(n))
        if len(data) == n + 2 * k:  # (no pair repeated: none summed)
            rows = np.repeat(np.arange(n, dtype=np.int32), np.diff(indptr))
            off = indices != rows
            return canonical_csr(data[off], indices[off],
                                 indptr - np.arange(n + 1, dtype=np.int32), (n, n))
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    upper = sp.csr_matrix((w, (lo, hi)), shape=(n, n))
    return (upper + upper.T).tocsr()


def uniform(vertices: np.ndarray, faces: np.ndarray,
            edges: np.ndarray | None = None) -> sp.csr_matrix:
    """Tutte's weights ``W_ij = 1``: ``lambda_ij = 1 / d_i`` (the paper's basic method).

    ``edges : (k, 2) int``, when given, are the unique edges of ``faces`` (saves a sort).
    """
    edges = edge_table(faces).edges if edges is None else edges
    return _symmetric(len(vertices), edges, np.ones(len(edges)))


def inverse_distance(vertices: np.ndarray, faces: np.ndarray,
                     edges: np.ndarray | None = None,
                     lengths: np.ndarray | None = None) -> sp.csr_matrix:
    """``W_ij = 1 / |x_i - x_j|`` in 3D (Algorithm 1, steps 10-11: the paper's proposed method).

    ``edges : (k, 2) int``, when given, are the unique edges of ``faces`` (saves a sort);
    ``lengths : (k,) float``, when given, their 3D lengths (``Mesh.edge_lengths``).
    """
    edges = edge_table(faces).edges if edges is None else edges
    if lengths is None:
        lengths = edge_lengths(vertices, edges)
    return _symmetric(len(vertices), edges, 1.0 / np.asarray(lengths, dtype=np.float64))


def mean_value(vertices: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """Floater's mean value weights (2003): ``W_ij = (tan(a/2) + tan(b/2)) / |x_i - x_j|``.

    ``a`` and ``b`` are the angles at vertex i of the two faces beside edge ij. Positive
    for any mesh, but not symmetric (``W_ij != W_ji``).
    """
    angles = corner_angles(vertices, faces)
    he = half_edges(faces)  # row 3f+c: corner c -> c+1
    prev = np.stack([faces, np.roll(faces, 1, axis=1)], axis=2).reshape(-1, 2)  # c -> c-1
    t = np.tan(angles.reshape(-1) / 2.0)
    rows = np.concatenate([he[:, 0], prev[:, 0]])
    cols = np.concatenate([he[:, 1], prev[:, 1]])
    length = edge_lengths(vertices, np.stack([rows, cols], axis=1))
    w = np.concatenate([t, t]) / length
    return sp.csr_matrix((w, (rows, cols)), shape=(len(vertices), len(vertices)))


def cotangent_pairs(vertices: np.ndarray, faces: np.ndarray,
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each face's three cotangent weights ``(cot a) / 2`` with the edge each belongs to
    (the one opposite angle a): ``(i, j, w)``, (3m,) each, edge ``(i[k], j[k])``;
    an interior edge appears twice (once per face), summing to ``(cot a + cot b) / 2``.
    One compiled pass (:func:`flatten_core._assembly.cotangent_pair_arrays`)."""
    from flatten_core._assembly import cotangent_pair_arrays

    f = np.asarray(faces)
    i, j, w = cotangent_pair_arrays(np.ascontiguousarray(vertices, dtype=np.float64),
                                    np.ascontiguousarray(f, dtype=np.int64))
    return i.astype(f.dtype, copy=False), j.astype(f.dtype, copy=False), w


def cotangent(vertices: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """Cotangent (harmonic) weights ``W_ij = (cot a + cot b) / 2``, may be negative.

    Used by the energy release (ARAP) and as libigl's ``harmonic`` peer; not offered as a
    map weighting because negative weights can fold the map.
    """
    i, j, w = cotangent_pairs(vertices, faces)
    return sp.csr_matrix((np.concatenate([w, w]), (np.concatenate([i, j]),
                                                   np.concatenate([j, i]))),
                         shape=(len(vertices), len(vertices)))


_KINDS = {
    "uniform": uniform,
    "inverse_distance": inverse_distance,
    "mean_value": mean_value,
    "cotangent": cotangent,
}


def is_symmetric_kind(kind: str) -> bool:
    """Whether ``kind`` gives ``W_ij == W_ji`` (then the system is SPD: Cholesky applies)."""
    return kind != "mean_value"


def edge_weight_matrix(vertices: np.ndarray, faces: np.ndarray, kind: str,
                       edges: np.ndarray | None = None,
                       lengths: np.ndarray | None = None) -> sp.csr_matrix:
    """``W`` of the named weighting (one of ``uniform``, ``inverse_distance``,
    ``mean_value``, ``cotangent``).

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    kind : str
    edges : (k, 2) int, optional
        The unique edges of ``faces`` when the caller has them (``Mesh.edges``,
        ``AugmentedMesh.edges``); the edge-based weightings then skip their edge sort.
    lengths : (k,) float, optional
        3D lengths of ``edges``, reused by ``inverse_distance`` (ignored by the others).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if kind == "inverse_distance":
        return inverse_distance(vertices, faces, edges, lengths)
    if kind == "uniform":
        return uniform(vertices, faces, edges)
    return _KINDS[kind](vertices, faces)


def laplacian(weights: sp.spmatrix) -> sp.csr_matrix:
    """``L = diag(W 1) - W``: row i reads ``sum_j W_ij (u_i - u_j)``."""
    w = sp.csr_matrix(weights)
    d = np.asarray(w.sum(axis=1)).reshape(-1)
    return (sp.diags(d, format="csr") - w).tocsr()


def barycentric_matrix(weights: sp.spmatrix) -> sp.csr_matrix:
    """Row-normalised weights ``Lambda``: ``lambda_ij = W_ij / sum_k W_ik`` (Eq. 2, step 11)."""
    d = np.asarray(weights.sum(axis=1)).reshape(-1)
    return (sp.diags(1.0 / d) @ weights).tocsr()
