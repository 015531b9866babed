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
import scipy.sparse as sp

from flatten_core import errors
from flatten_core.mesh.geometry import triangle_areas
from flatten_core.solve import Factorization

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
    f = faces
    he = np.stack([f, np.roll(f, -1, axis=1)], axis=2).reshape(-1, 2)
    return bool(np.any((he[:, 0] == i) & (he[:, 1] == j)))


def lscm(vertices: np.ndarray, faces: np.ndarray, loop: np.ndarray,
         holes: tuple[np.ndarray, ...] = ()) -> np.ndarray:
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
    k = weights.laplacian(weights.cotangent(vertices, faces))  # u^T K u: Dirichlet energy
    # A(u, v) = u^T B v with B_ij = 1/2 on each boundary half-edge i -> j, -1/2 reversed
    i = np.concatenate(walked)
    j = np.concatenate([np.roll(ring, -1) for ring in walked])
    half = np.full(len(i), 0.5)
    b = sp.csr_matrix((np.concatenate([half, -half]),
                       (np.concatenate([i, j]), np.concatenate([j, i]))), shape=(n, n))
    p0, p1 = farthest_boundary_pair(vertices, loop)
    dist = float(np.linalg.norm(vertices[p0] - vertices[p1]))
    # x^T Q x = 2 E_C with x = [u; v] and Q = [[K, -B], [-B^T, K]]; u and v of p0 and p1
    # are held at (0, 0) and (dist, 0), so Q is built on the other 2 (n - 2) unknowns only
    # (the whole Q and its gathers were the map's peak memory), and its right-hand side is
    # minus the column of u_p1 times dist.
    keep = np.ones(n, dtype=bool)
    keep[[p0, p1]] = False
    idx = np.flatnonzero(keep)
    k_ff, b_ff = k[idx][:, idx], b[idx][:, idx]
    q_ff = sp.bmat([[k_ff, -b_ff], [-b_ff.T, k_ff]], format="csr")
    del k_ff, b_ff
    # the right-hand side's two columns, sparse until the factor is made (no dense 2n
    # vectors alive beside it)
    k_p1, b_p1 = k[idx, p1].tocoo(), b.T[idx, p1].tocoo()
    del k, b
    # (CHOLMOD's AMD: the nested dissection of the vertices, each twice, filled more)
    factor = Factorization(q_ff, symmetric=True)
    rhs = np.zeros(2 * len(idx))
    rhs[k_p1.row] = -dist * k_p1.data
    rhs[len(idx) + b_p1.row] = dist * b_p1.data
    x = np.zeros(2 * n)
    x[p1] = dist
    x[np.concatenate([idx, n + idx])] = factor.solve(rhs)
    del factor
    uv = np.stack([x[:n], x[n:]], axis=1)
    area2 = triangle_areas(uv, faces).sum()
    if not np.isfinite(area2) or area2 <= 0:
        raise errors.SolverFailed("The conformal map collapsed (zero planar area).")
    uv -= uv.mean(axis=0)
    return uv * np.sqrt(triangle_areas(vertices, faces).sum() / area2)
