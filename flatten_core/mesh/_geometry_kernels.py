"""Compiled edge lengths (numba): :func:`.geometry.squared_lengths` and
:func:`.geometry.triangle_edge_lengths` in one pass each, the same arithmetic in the same
order (each coordinate's squared difference added in turn to 0), so the same bits; a few
numpy calls per coordinate cost more than the lengths of a small patch."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _index(i, n):  # pragma: no cover - compiled
    """``i`` as numpy reads an index into ``n`` items (negative from the end), or raise."""
    if i < 0:
        i += n
    if i < 0 or i >= n:
        raise IndexError("index out of bounds")
    return i


@njit(cache=True, nogil=True)
def squared_lengths_kernel(cols, a, b):  # pragma: no cover - compiled
    """(k,) ``sum_c (cols[c, b] - cols[c, a])^2``, coordinate by coordinate."""
    n = cols.shape[1]
    k = a.shape[0]
    out = np.zeros(k)
    for e in range(k):
        i, j = _index(a[e], n), _index(b[e], n)
        s = 0.0
        for c in range(cols.shape[0]):
            d = cols[c, j] - cols[c, i]
            s += d * d
        out[e] = s
    return out


@njit(cache=True, nogil=True)
def triangle_edge_lengths_kernel(cols, faces):  # pragma: no cover - compiled
    """(m, 3) the length of each face's edge from corner c to corner c + 1."""
    n = cols.shape[1]
    m = faces.shape[0]
    out = np.zeros((m, 3))
    for t in range(m):
        for c in range(3):
            i, j = _index(faces[t, c], n), _index(faces[t, (c + 1) % 3], n)
            s = 0.0
            for x in range(cols.shape[0]):
                d = cols[x, j] - cols[x, i]
                s += d * d
            out[t, c] = np.sqrt(s)
    return out


@njit(cache=True, nogil=True)
def double_areas_kernel(cols, f0, f1, f2):  # pragma: no cover - compiled
    """(m,) ``|(p1 - p0) x (p2 - p0)|`` of 3D triangles, :func:`.geometry.double_areas`'
    products and sums in its order."""
    n = cols.shape[1]
    m = f0.shape[0]
    out = np.zeros(m)
    for t in range(m):
        a, b, c = _index(f0[t], n), _index(f1[t], n), _index(f2[t], n)
        u0, u1, u2 = cols[0, b] - cols[0, a], cols[1, b] - cols[1, a], cols[2, b] - cols[2, a]
        w0, w1, w2 = cols[0, c] - cols[0, a], cols[1, c] - cols[1, a], cols[2, c] - cols[2, a]
        cx = u1 * w2 - u2 * w1
        cy = u2 * w0 - u0 * w2
        cz = u0 * w1 - u1 * w0
        out[t] = np.sqrt(cx * cx + cy * cy + cz * cz)
    return out


@njit(cache=True, nogil=True)
def signed_areas_kernel(uv, faces):  # pragma: no cover - compiled
    """(m,) signed planar areas of ``faces`` in ``uv`` (n, 2), :func:`.geometry.signed_areas`'
    products and differences in its order."""
    n = uv.shape[0]
    m = faces.shape[0]
    out = np.zeros(m)
    for t in range(m):
        a, b, c = _index(faces[t, 0], n), _index(faces[t, 1], n), _index(faces[t, 2], n)
        ax, ay = uv[a, 0], uv[a, 1]
        out[t] = 0.5 * ((uv[b, 0] - ax) * (uv[c, 1] - ay) - (uv[b, 1] - ay) * (uv[c, 0] - ax))
    return out
