"""Compiled assembly of sparse matrices (numba): one pass where scipy's COO route makes
several temporary matrices, each a Python object with its checks (most of the cost of
assembling a small patch's system)."""

from __future__ import annotations

import numpy as np
from numba import njit

#: Rows with more upper entries than this are sorted by a merge sort, shorter ones by
#: insertion (both stable).
_INSERTION_ROW = 32


@njit(cache=True)
def symmetric_csr_arrays(i, j, w, diag):  # pragma: no cover - compiled
    """``(data, indices, indptr)`` of :func:`flatten_core.solve.symmetric_csr`: each row
    its lower entries, its diagonal, its upper entries, columns ascending; the entries of
    one pair ``(min, max)`` of ``(i, j)`` summed in input order, the lower triangle their
    mirror. Indices and row pointers int32."""
    n = diag.shape[0]
    k = i.shape[0]
    # the upper entries bucketed by row in input order (a counting sort: stable)
    start = np.zeros(n + 1, dtype=np.int64)
    for e in range(k):
        a, b = min(i[e], j[e]), max(i[e], j[e])
        if a < 0 or b >= n or a == b:
            raise ValueError("symmetric_csr: an index out of range or on the diagonal")
        start[a + 1] += 1
    for r in range(n):
        start[r + 1] += start[r]
    fill = start[:-1].copy()
    col = np.zeros(k, dtype=np.int64)
    val = np.zeros(k, dtype=np.float64)
    for e in range(k):
        a, b = min(i[e], j[e]), max(i[e], j[e])
        p = fill[a]
        col[p] = b
        val[p] = w[e]
        fill[a] = p + 1
    # each row's columns sorted (stably), its duplicates summed in order, compacted
    n_up = np.zeros(n, dtype=np.int64)
    n_low = np.zeros(n, dtype=np.int64)
    u = 0
    for r in range(n):
        lo, hi = start[r], start[r + 1]
        if hi - lo > _INSERTION_ROW:
            order = np.argsort(col[lo:hi], kind="mergesort")
            col[lo:hi] = col[lo:hi][order]
            val[lo:hi] = val[lo:hi][order]
        else:
            for p in range(lo + 1, hi):
                c, x = col[p], val[p]
                q = p - 1
                while q >= lo and col[q] > c:
                    col[q + 1] = col[q]
                    val[q + 1] = val[q]
                    q -= 1
                col[q + 1] = c
                val[q + 1] = x
        first = u
        for p in range(lo, hi):
            if u > first and col[u - 1] == col[p]:
                val[u - 1] += val[p]
            else:
                col[u] = col[p]
                val[u] = val[p]
                n_low[col[p]] += 1
                u += 1
        n_up[r] = u - first
        start[r] = first  # (the compacted row's start; row r + 1's is read next)
    start[n] = u
    indptr = np.zeros(n + 1, dtype=np.int32)
    for r in range(n):
        indptr[r + 1] = indptr[r] + n_low[r] + 1 + n_up[r]
    size = indptr[n]
    indices = np.zeros(size, dtype=np.int32)
    data = np.zeros(size, dtype=np.float64)
    at_low = np.zeros(n, dtype=np.int64)
    for r in range(n):
        d = indptr[r] + n_low[r]
        indices[d] = r
        data[d] = diag[r]
        at_low[r] = indptr[r]
        for t in range(n_up[r]):
            indices[d + 1 + t] = col[start[r] + t]
            data[d + 1 + t] = val[start[r] + t]
    # rows in ascending order: each lower row gets its columns ascending
    for r in range(n):
        for t in range(start[r], start[r] + n_up[r]):
            c = col[t]
            q = at_low[c]
            indices[q] = r
            data[q] = val[t]
            at_low[c] = q + 1
    return data, indices, indptr
