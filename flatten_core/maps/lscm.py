"""Free-boundary initial map: least-squares conformal (LSCM) at true scale.

Lévy, Petitjean, Ray and Maillot, "Least squares conformal maps" (SIGGRAPH 2002), in the
form of Mullen, Tong, Alliez and Desbrun (2008): the conformal energy of a map
``(u, v)`` is its Dirichlet energy minus its signed area,
``E_C = 1/2 (u^T K u + v^T K v) - A(u, v)``, with ``K`` the cotangent stiffness matrix and
``A`` the shoelace area of the boundary polygon. Two boundary vertices, the farthest apart
in 3D, are pinned at their 3D distance (otherwise the minimiser collapses to a point); the
result is then scaled so that its area equals the surface's, which puts it at true scale.
Holes are free boundary like the outline: the signed area sums over the half-edges of every
boundary loop, each walked with its faces (a hole clockwise), which is the map's area.
"""

from __future__ import annotations

import numpy as np

from flatten_core import errors
from flatten_core.mesh.geometry import triangle_areas
from flatten_core.solve import (
    TRIM_MIN_UNKNOWNS,
    Factorization,
    canonical_csr,
    symmetric_csr,
    trim_heap,
)

from . import weights

__all__ = ["farthest_boundary_pair", "lscm"]


def farthest_boundary_pair(vertices: np.ndarray, loop: np.ndarray) -> tuple[int, int]:
    """Two boundary vertices far apart (two sweeps of farthest-point search)."""
    p = vertices[loop]
    a = int(np.argmax(np.linalg.norm(p - p[0], axis=1)))
    b = int(np.argmax(np.linalg.norm(p - p[a], axis=1)))
    return int(loop[a]), int(loop[b])


def _face_orientation(faces: np.ndarray, loop: np.ndarray) -> bool:
    """Whether ``loop[0] -> loop[1]`` is a half-edge of some face (loop runs with faces)."""
    i, j = loop[0], loop[1]
    return any(bool(np.any((faces[:, k] == i) & (faces[:, (k + 1) % 3] == j)))
               for k in range(3))


def lscm(vertices: np.ndarray, faces: np.ndarray, loop: np.ndarray,
         holes: tuple[np.ndarray, ...] = (), area: float | None = None) -> np.ndarray:
    """Least-squares conformal map, free boundary, at true scale.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
        A disk or a disk with holes, consistently oriented.
    loop : (b,) int64
        Its outline in order (the two pinned vertices are on it).
    holes : tuple of (b_i,) int64
        Its other boundary loops, in order (either direction).
    area : float, optional
        The surface's area, ``triangle_areas(vertices, faces).sum()`` (``Mesh.area``),
        when the caller has it.

    Returns
    -------
    (n, 2) float64
        Planar coordinates with the same total area as the surface (input units),
        oriented like the faces. Faces can invert on strongly curved patches (LSCM does not
        guarantee an embedding); the metrics report them.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    loop = np.asarray(loop, dtype=np.int64)
    walked = []
    for ring in (loop, *holes):
        ring = np.asarray(ring, dtype=np.int64)
        walked.append(ring if _face_orientation(faces, ring) else ring[::-1])
    n = len(vertices)
    p0, p1 = farthest_boundary_pair(vertices, loop)
    dist = float(np.linalg.norm(vertices[p0] - vertices[p1]))
    # 2 E_C = z^H H z with z = u + i v and H = K + i B, Hermitian (B is antisymmetric):
    # K the cotangent Laplacian (u^T K u: Dirichlet energy) and u^T B v = A(u, v) with
    # B_ij = 1/2 on each boundary half-edge i -> j, -1/2 reversed. Its real form is the
    # 2n system [[K, -B], [B, K]] on [u; v]; the complex one has half the unknowns and a
    # quarter of the factor's entries (the factor was the 1M-face default's peak memory).
    # z of p0 and p1 is held at 0 and dist, so H is built on the other n - 2 unknowns only,
    # and its right-hand side is minus the column of z_p1 times dist.
    at = np.full(n, -1, dtype=np.int64)  # unknown of each vertex (-1: pinned)
    free = np.ones(n, dtype=bool)
    free[[p0, p1]] = False
    at[free] = np.arange(n - 2)
    ci, cj, w = weights.cotangent_pairs(vertices, faces)  # each interior edge twice
    diag = (np.bincount(ci, weights=w, minlength=n) + np.bincount(cj, weights=w, minlength=n))
    # K's column of z_p1: -(the weights of the pairs with p1) in the other vertex's row
    at_p1 = (ci == p1) | (cj == p1)
    to_p1 = np.bincount(np.where(cj == p1, ci, cj)[at_p1], weights=w[at_p1], minlength=n)
    del at_p1
    ci, cj = at[ci], at[cj]
    keep = np.flatnonzero((ci >= 0) & (cj >= 0))
    k_ff = symmetric_csr(ci[keep].astype(np.int32), cj[keep].astype(np.int32), -w[keep],
                         diag[free])
    del ci, cj, w, keep, diag
    # + i B: on the boundary edges, already in K's pattern (rows sorted, columns sorted
    # within them: the entries' keys row * n + column increase)
    bi = np.concatenate(walked)
    bj = np.concatenate([np.concatenate([ring[1:], ring[:1]]) for ring in walked])
    m = n - 2
    h_data = k_ff.data.astype(np.complex128)
    rows = np.repeat(np.arange(m, dtype=np.int64), np.diff(k_ff.indptr))
    keys = rows * m + k_ff.indices
    del rows
    rhs = dist * to_p1[free].astype(np.complex128)
    for a, b, sign in ((bi, bj, 1.0), (bj, bi, -1.0)):  # B_ab = 1/2 on half-edge a -> b
        ra, rb = at[a], at[b]
        both = (ra >= 0) & (rb >= 0)
        h_data[np.searchsorted(keys, ra[both] * m + rb[both])] += sign * 0.5j
        on_p1 = (ra >= 0) & (b == p1)
        rhs[ra[on_p1]] -= dist * sign * 0.5j
    del keys
    h_ff = canonical_csr(h_data, k_ff.indices, k_ff.indptr, (m, m))
    del k_ff, h_data
    # ordered by a nested dissection of the vertices from ND_MIN_UNKNOWNS (at 1M faces it
    # fills less than CHOLMOD's AMD and factorises sooner)
    factor = Factorization(h_ff, symmetric=True, points=vertices[free])
    del h_ff
    z = np.zeros(n, dtype=np.complex128)
    z[p1] = dist
    z[free] = factor.solve(rhs)
    del factor
    if m >= TRIM_MIN_UNKNOWNS:  # its pages back to the system: what follows (the
        trim_heap()  # release's setup) would otherwise grow the heap past the factor's peak
    uv = z.view(np.float64).reshape(n, 2)  # (each row z's real and imaginary part)
    area2 = triangle_areas(uv, faces).sum()
    if not np.isfinite(area2) or area2 <= 0:
        raise errors.SolverFailed("The conformal map collapsed (zero planar area).")
    uv -= uv.mean(axis=0)
    area = triangle_areas(vertices, faces).sum() if area is None else area
    return uv * np.sqrt(area / area2)
