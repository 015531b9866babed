"""Triangle areas, edge vectors and edge lengths: the one place they are computed.

Two forms of the same arithmetic. The plain functions take ``points (n, d)`` and index
arrays. :func:`squared_lengths` and :func:`double_areas` take the coordinates as rows,
``cols : (d, n)`` contiguous (``np.ascontiguousarray(points.T)``), and the index columns
separately: one coordinate at a time on contiguous 1D arrays, with a third of the
temporaries of gathering ``(k, 3)`` rows (docs/performance.md). Validation and the
metrics use that form.
"""

from __future__ import annotations

import sys

import numpy as np

__all__ = [
    "edge_vectors",
    "edge_lengths",
    "squared_lengths",
    "triangle_edge_lengths",
    "cross2",
    "signed_areas",
    "triangle_areas",
    "double_areas",
    "corner_angles",
]


def edge_vectors(points: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """``points[j] - points[i]`` for every edge ``(i, j)``.

    Parameters
    ----------
    points : (n, d) float
        Coordinates (any unit).
    edges : (k, 2) int
        Vertex index pairs.

    Returns
    -------
    (k, d) float64
    """
    p = np.asarray(points, dtype=np.float64)
    i, j = np.ascontiguousarray(np.asarray(edges).T)
    return np.take(p, j, axis=0) - np.take(p, i, axis=0)


def edge_lengths(points: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Euclidean length of every edge ``(i, j)``.

    Parameters
    ----------
    points : (n, d) float
    edges : (k, 2) int

    Returns
    -------
    (k,) float64
        In the unit of ``points``.
    """
    d = edge_vectors(points, edges)
    return np.sqrt(np.einsum("ij,ij->i", d, d))


def squared_lengths(cols: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared lengths ``|p[b] - p[a]|^2`` from coordinate rows (see the module docstring).

    Parameters
    ----------
    cols : (d, n) float64
        Coordinates as rows, each contiguous.
    a, b : (k,) int
        Start and end vertex of each segment.

    Returns
    -------
    (k,) float64
    """
    if _compiled(cols):
        from ._geometry_kernels import squared_lengths_kernel

        return squared_lengths_kernel(cols, np.ascontiguousarray(a, dtype=np.int64),
                                      np.ascontiguousarray(b, dtype=np.int64))
    out = np.zeros(len(a))
    for c in cols:
        d = c[b] - c[a]
        out += d * d
    return out


def _compiled(cols: np.ndarray) -> bool:
    """Whether the lengths (areas) of these coordinate rows are the compiled kernels'
    (:mod:`._geometry_kernels`: the same bits): once numba is loaded (a process that only
    validates meshes does not load it for them), on C-contiguous float64 rows."""
    return ("numba" in sys.modules and cols.dtype == np.float64 and cols.ndim == 2
            and cols.flags.c_contiguous)


def triangle_edge_lengths(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Length of each face's three edges, corner c to corner c + 1.

    Parameters
    ----------
    points : (n, d) float
    faces : (m, 3) int

    Returns
    -------
    (m, 3) float64
        Column c is the edge from ``faces[:, c]`` to ``faces[:, (c + 1) % 3]``.
    """
    cols = np.ascontiguousarray(np.asarray(points, dtype=np.float64).T)
    if _compiled(cols):
        from ._geometry_kernels import triangle_edge_lengths_kernel

        return triangle_edge_lengths_kernel(cols, np.ascontiguousarray(faces, dtype=np.int64))
    f = np.ascontiguousarray(np.asarray(faces).T)
    return np.stack([np.sqrt(squared_lengths(cols, f[c], f[(c + 1) % 3]))
                     for c in range(3)], axis=1)


def cross2(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """z component of the cross product of 2D vectors ``u, v : (k, 2)``; ``(k,)``."""
    return u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]


def signed_areas(uv: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Signed planar triangle areas; positive for anticlockwise faces.

    Parameters
    ----------
    uv : (n, 2) float
        Planar coordinates.
    faces : (m, 3) int

    Returns
    -------
    (m,) float64
        In the squared unit of ``uv``; <= 0 for a face flipped or collapsed.
    """
    p = np.asarray(uv, dtype=np.float64)
    if "numba" in sys.modules and p.ndim == 2 and p.shape[1] == 2:  # (see _compiled)
        from ._geometry_kernels import signed_areas_kernel

        return signed_areas_kernel(np.ascontiguousarray(p),
                                   np.ascontiguousarray(faces, dtype=np.int64))
    # coordinate by coordinate on contiguous columns (gathers of rows through a strided
    # index column cost several times more); the products and differences of
    # ``cross2(b - a, c - a)``, in its order
    x, y = np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1])
    f0, f1, f2 = np.ascontiguousarray(np.asarray(faces).T)
    ax, ay = x[f0], y[f0]
    return 0.5 * ((x[f1] - ax) * (y[f2] - ay) - (y[f1] - ay) * (x[f2] - ax))


def triangle_areas(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unsigned triangle areas.

    Parameters
    ----------
    points : (n, 2) or (n, 3) float
        Coordinates (any unit).
    faces : (m, 3) int

    Returns
    -------
    (m,) float64
        Area of each face, in the squared unit of ``points``.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.shape[1] == 2:
        return np.abs(signed_areas(p, faces))
    f0, f1, f2 = np.ascontiguousarray(np.asarray(faces).T)
    return 0.5 * double_areas(np.ascontiguousarray(p.T), f0, f1, f2)


def double_areas(cols: np.ndarray, f0: np.ndarray, f1: np.ndarray,
                            f2: np.ndarray) -> np.ndarray:
    """Twice the unsigned areas of 3D triangles, from coordinate rows.

    Parameters
    ----------
    cols : (3, n) float64
        Coordinates as rows, each contiguous.
    f0, f1, f2 : (m,) int
        The faces' corners.

    Returns
    -------
    (m,) float64
        ``|(p1 - p0) x (p2 - p0)|``.
    """
    if _compiled(cols) and cols.shape[0] == 3:
        from ._geometry_kernels import double_areas_kernel

        return double_areas_kernel(cols, *(np.ascontiguousarray(f, dtype=np.int64)
                                           for f in (f0, f1, f2)))
    base = [c[f0] for c in cols]  # gathered once per coordinate
    u = [c[f1] - b for c, b in zip(cols, base, strict=True)]
    w = [c[f2] - b for c, b in zip(cols, base, strict=True)]
    cx = u[1] * w[2] - u[2] * w[1]
    cy = u[2] * w[0] - u[0] * w[2]
    cz = u[0] * w[1] - u[1] * w[0]
    return np.sqrt(cx * cx + cy * cy + cz * cz)


def corner_angles(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Interior angle at each corner of each face.

    Parameters
    ----------
    points : (n, 3) float
    faces : (m, 3) int

    Returns
    -------
    (m, 3) float64
        Radians; column c is the angle at ``faces[:, c]``.
    """
    p = np.asarray(points, dtype=np.float64)[faces]  # (m, 3, 3)
    e_next = np.roll(p, -1, axis=1) - p  # corner c -> c+1
    e_prev = np.roll(p, 1, axis=1) - p  # corner c -> c-1
    cos = np.einsum("mcd,mcd->mc", e_next, e_prev)
    sin = np.linalg.norm(np.cross(e_next, e_prev), axis=2)
    return np.arctan2(sin, cos)
