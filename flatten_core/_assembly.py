"""Compiled assembly of sparse systems (numba): one pass where scipy's COO route makes
several temporary matrices, each a Python object with its checks, or numpy a dozen
temporary arrays (most of the cost of assembling a small patch's system)."""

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


@njit(cache=True)
def corner_pattern(faces, n):  # pragma: no cover - compiled
    """The (n, n) pattern of the corner pairs of triangles ``faces`` ((m, 3) int64): every
    ``(faces[t, k], faces[t, l])``, diagonal included, once, in row-major order, as
    ``(rows, cols)`` ((nnz,) int64 each), and ``inv`` ((9 m,) intp): the place of pair
    ``(faces[t, k], faces[t, l])`` at ``9 t + 3 k + l`` (``np.unique(rows * n + cols,
    return_inverse=True)`` of the pairs in that order). Row by row: its corners' columns
    gathered, made unique, sorted, and each corner's three places read off a column ->
    place table."""
    m = faces.shape[0]
    start = np.zeros(n + 1, dtype=np.int64)
    for t in range(m):
        for k in range(3):
            start[faces[t, k] + 1] += 1
    for r in range(n):
        start[r + 1] += start[r]
    fill = start[:-1].copy()
    corner = np.zeros(3 * m, dtype=np.int64)  # each row's corners, 3 t + k
    for t in range(m):
        for k in range(3):
            r = faces[t, k]
            corner[fill[r]] = 3 * t + k
            fill[r] += 1
    col = np.zeros(9 * m, dtype=np.int64)
    row_start = np.zeros(n + 1, dtype=np.int64)
    seen = np.full(n, -1, dtype=np.int64)  # the last row each column was seen in
    place = np.zeros(n, dtype=np.int64)  # its place in that row
    inv = np.zeros(9 * m, dtype=np.intp)
    u = 0
    for r in range(n):
        lo = u
        row_start[r] = lo
        for s in range(start[r], start[r + 1]):
            t = corner[s] // 3
            for q in range(3):
                c = faces[t, q]
                if seen[c] != r:
                    seen[c] = r
                    col[u] = c
                    u += 1
        if u - lo > _INSERTION_ROW:
            col[lo:u] = np.sort(col[lo:u])
        else:
            for p in range(lo + 1, u):
                c = col[p]
                q = p - 1
                while q >= lo and col[q] > c:
                    col[q + 1] = col[q]
                    q -= 1
                col[q + 1] = c
        for p in range(lo, u):
            place[col[p]] = p
        for s in range(start[r], start[r + 1]):
            tk = corner[s]
            t = tk // 3
            for q in range(3):
                inv[3 * tk + q] = place[faces[t, q]]
    row_start[n] = u
    rows = np.zeros(u, dtype=np.int64)
    cols = col[:u].copy()
    for r in range(n):
        for p in range(row_start[r], row_start[r + 1]):
            rows[p] = r
    return rows, cols, inv


@njit(cache=True)
def pinned_block_layout(r, c, n, pin):  # pragma: no cover - compiled
    """The layout of :func:`flatten_core.release.symmetric_dirichlet._free_layout`, in one
    pass: ``(indices, indptr, take, fp_rows, fp_take)`` of the ``[[uu, uv], [uv, vv]]``
    system on the unknowns other than ``pin`` from the (nnz,) row-major pattern ``(r, c)``
    of the n x n blocks."""
    nnz = r.shape[0]
    nf = n - 1
    length = np.zeros(nf, dtype=np.int64)
    n_fp = 0
    for e in range(nnz):
        if r[e] != pin and c[e] != pin:
            length[r[e] - (r[e] > pin)] += 1
        elif c[e] == pin and r[e] != pin:
            n_fp += 1
    start = np.zeros(nf, dtype=np.int64)
    for q in range(1, nf):
        start[q] = start[q - 1] + 2 * length[q - 1]
    kept = 0
    for q in range(nf):
        kept += length[q]
    half = 2 * kept
    indices = np.zeros(2 * half, dtype=np.int32)
    take = np.zeros(2 * half, dtype=np.intp)
    indptr = np.zeros(2 * nf + 1, dtype=np.int32)
    for q in range(2 * nf):
        indptr[q + 1] = indptr[q] + 2 * length[q % nf]
    fp_rows = np.zeros(2 * n_fp, dtype=np.int64)
    fp_take = np.zeros((2 * n_fp, 2), dtype=np.int64)
    at = np.zeros(nf, dtype=np.int64)  # entries placed in each free row so far
    f = 0
    for e in range(nnz):
        if r[e] != pin and c[e] != pin:
            rk, ck = r[e] - (r[e] > pin), c[e] - (c[e] > pin)
            first = start[rk] + at[rk]
            second = first + length[rk]
            at[rk] += 1
            indices[first], take[first] = ck, e
            indices[second], take[second] = nf + ck, nnz + e
            indices[half + first], take[half + first] = ck, nnz + e
            indices[half + second], take[half + second] = nf + ck, 2 * nnz + e
        elif c[e] == pin and r[e] != pin:
            rp = r[e] - (r[e] > pin)
            fp_rows[f], fp_rows[n_fp + f] = rp, nf + rp
            fp_take[f, 0], fp_take[f, 1] = e, nnz + e
            fp_take[n_fp + f, 0], fp_take[n_fp + f, 1] = nnz + e, 2 * nnz + e
            f += 1
    return indices, indptr, take, fp_rows, fp_take


@njit(cache=True, error_model="numpy")  # (a flat face: inf or nan, as numpy gives)
def cotangent_pair_arrays(vertices, faces):  # pragma: no cover - compiled
    """``(i, j, w)`` of :func:`flatten_core.maps.weights.cotangent_pairs` in one pass: for
    corner c of face t (slot ``3 t + c``) the edge of the next and the previous corner
    and half the cotangent of its angle, ``(e_next . e_prev) / |e_next x e_prev| / 2``,
    with the numpy form's arithmetic (its einsum adds the products as ``(x + z) + y``
    from a zero, its norm as ``(x + y) + z``), so the weights are the same to the bit."""
    m = faces.shape[0]
    i = np.zeros(3 * m, dtype=np.int64)
    j = np.zeros(3 * m, dtype=np.int64)
    w = np.zeros(3 * m, dtype=np.float64)
    for t in range(m):
        for c in range(3):
            p, a, b = faces[t, c], faces[t, (c + 1) % 3], faces[t, (c + 2) % 3]
            nx, ny, nz = (vertices[a, 0] - vertices[p, 0], vertices[a, 1] - vertices[p, 1],
                          vertices[a, 2] - vertices[p, 2])
            px, py, pz = (vertices[b, 0] - vertices[p, 0], vertices[b, 1] - vertices[p, 1],
                          vertices[b, 2] - vertices[p, 2])
            cos = ((0.0 + nx * px) + nz * pz) + ny * py
            cx = ny * pz - nz * py
            cy = nz * px - nx * pz
            cz = nx * py - ny * px
            sin = np.sqrt((cx * cx + cy * cy) + cz * cz)
            w[3 * t + c] = 0.5 * cos / sin
            i[3 * t + c] = a
            j[3 * t + c] = b
    return i, j, w


@njit(cache=True, error_model="numpy")  # (a flat face: inf or nan, as numpy gives)
def frames_and_gradients(vertices, faces):  # pragma: no cover - compiled
    """:func:`flatten_core.release.local_global.local_frames` in one pass: each face's
    corners in its own plane ((m, 3, 2): 0 at the origin, 1 on the +x axis) and its
    hat-function gradients ((m, 3, 2)), with the numpy form's arithmetic (its einsum adds
    the dot product's terms as ``(x + z) + y`` from a zero, its norms as ``(x + y) + z``),
    so both are the same to the bit."""
    m = faces.shape[0]
    frames = np.zeros((m, 3, 2))
    grads = np.zeros((m, 3, 2))
    for t in range(m):
        a, b, c = faces[t, 0], faces[t, 1], faces[t, 2]
        e1x, e1y, e1z = (vertices[b, 0] - vertices[a, 0], vertices[b, 1] - vertices[a, 1],
                         vertices[b, 2] - vertices[a, 2])
        e2x, e2y, e2z = (vertices[c, 0] - vertices[a, 0], vertices[c, 1] - vertices[a, 1],
                         vertices[c, 2] - vertices[a, 2])
        l1 = np.sqrt((e1x * e1x + e1y * e1y) + e1z * e1z)
        x2 = (((0.0 + e1x * e2x) + e1z * e2z) + e1y * e2y) / l1
        cx = e1y * e2z - e1z * e2y
        cy = e1z * e2x - e1x * e2z
        cz = e1x * e2y - e1y * e2x
        y2 = np.sqrt((cx * cx + cy * cy) + cz * cz) / l1
        frames[t, 1, 0] = l1
        frames[t, 2, 0] = x2
        frames[t, 2, 1] = y2
        # inverse of X = [[l1, x2], [0, y2]] (columns are the edge vectors): its rows are
        # the gradients of corners 1 and 2, and corner 0's is minus their sum
        i00, i01, i11 = 1.0 / l1, -x2 / (l1 * y2), 1.0 / y2
        grads[t, 1, 0], grads[t, 1, 1] = i00, i01
        grads[t, 2, 1] = i11
        grads[t, 0, 0], grads[t, 0, 1] = -(i00 + 0.0), -(i01 + i11)
    return frames, grads


@njit(cache=True, error_model="numpy")  # (a vertex without area: nan, as numpy gives)
def vertex_stretch_arrays(vertices, faces, uv, twice, areas):  # pragma: no cover
    """:func:`flatten_core.maps.stretch.vertex_stretch` in one pass, from ``twice`` (m,)
    the planar faces' doubled signed areas (floored at the smallest normal float) and
    ``areas`` (m,) their 3D areas: each face's Sander L2 stretch squared, its vertices'
    area-weighted sums in corner order (as ``np.bincount``), the squares added as numpy's
    einsum adds them here (``(x + z) + y`` from a zero): the same stretch to the bit."""
    m, n = faces.shape[0], vertices.shape[0]
    num = np.zeros(n)
    den = np.zeros(n)
    for f in range(m):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        ta, tb, tc = uv[b, 1] - uv[c, 1], uv[c, 1] - uv[a, 1], uv[a, 1] - uv[b, 1]
        sa, sb, sc = uv[c, 0] - uv[b, 0], uv[a, 0] - uv[c, 0], uv[b, 0] - uv[a, 0]
        w = twice[f]
        dsx = ((vertices[a, 0] * ta + vertices[b, 0] * tb) + vertices[c, 0] * tc) / w
        dsy = ((vertices[a, 1] * ta + vertices[b, 1] * tb) + vertices[c, 1] * tc) / w
        dsz = ((vertices[a, 2] * ta + vertices[b, 2] * tb) + vertices[c, 2] * tc) / w
        dtx = ((vertices[a, 0] * sa + vertices[b, 0] * sb) + vertices[c, 0] * sc) / w
        dty = ((vertices[a, 1] * sa + vertices[b, 1] * sb) + vertices[c, 1] * sc) / w
        dtz = ((vertices[a, 2] * sa + vertices[b, 2] * sb) + vertices[c, 2] * sc) / w
        squares = ((((0.0 + dsx * dsx) + dsz * dsz) + dsy * dsy)
                   + (((0.0 + dtx * dtx) + dtz * dtz) + dty * dty))
        x = areas[f] * (0.5 * squares)
        for k in range(3):
            num[faces[f, k]] += x
            den[faces[f, k]] += areas[f]
    out = np.zeros(n)
    for i in range(n):
        out[i] = np.sqrt(num[i] / max(den[i], 2.2250738585072014e-308))
    return out


@njit(cache=True)
def rim_arrays(strip, n, n_v, indptr, weights, starts):  # pragma: no cover - compiled
    """The layout of :class:`flatten_core.maps.patch_system._Rim` in one pass: of the
    annulus ``strip`` ((s, 3) int64, patch vertices below ``n``, its ``n_v`` virtual
    nodes from ``n``), the rim edges (boundary vertex, virtual node - n) sorted by that
    pair, unique; the rim rows (their boundary vertices, ascending), each row's segment
    start in ``seq``, ``seq`` itself (each rim row's own weights, ``weights`` from
    ``starts[row]`` for its ``indptr`` entries less one, then zeros for its rim weights)
    and where the rim weights go in it."""
    s = strip.shape[0]
    key = np.zeros(s, dtype=np.int64)
    for t in range(s):
        if strip[t, 0] < n:
            key[t] = strip[t, 0] * n_v + (strip[t, 2] - n)
        else:
            key[t] = strip[t, 2] * n_v + (strip[t, 1] - n)
    key = np.unique(key)
    k = key.shape[0]
    rim_b = key // n_v
    rim_v = key % n_v
    runs = 0
    for t in range(k):
        if t == 0 or rim_b[t] != rim_b[t - 1]:
            runs += 1
    rows = np.zeros(runs, dtype=np.int64)
    rims = np.zeros(runs, dtype=np.int64)
    r = -1
    for t in range(k):
        if t == 0 or rim_b[t] != rim_b[t - 1]:
            r += 1
            rows[r] = rim_b[t]
        rims[r] += 1
    own = np.zeros(runs, dtype=np.int64)
    seg = np.zeros(runs, dtype=np.int64)
    total = 0
    for r in range(runs):
        own[r] = indptr[rows[r] + 1] - indptr[rows[r]] - 1
        seg[r] = total
        total += own[r] + rims[r]
    seq = np.zeros(total)
    at_rim = np.zeros(k, dtype=np.int64)
    a = 0
    for r in range(runs):
        first = starts[rows[r]]
        for q in range(own[r]):
            seq[seg[r] + q] = weights[first + q]
        for q in range(rims[r]):
            at_rim[a] = seg[r] + own[r] + q
            a += 1
    return rim_b, rim_v, rows, seg, seq, at_rim


@njit(cache=True)
def annulus_strip(loop, psi, tau, n):  # pragma: no cover - compiled
    """The walk of :func:`flatten_core.maps.boundary.virtual_boundary` in one pass: the
    ``(b + n_v, 3)`` int64 strip between the boundary ``loop`` ((b,) int64, its polar
    angles from its first vertex ``psi``, non-decreasing from 0) and the ``n_v`` virtual
    nodes (numbered from ``n``; their angles from that vertex ``tau`` in [0, 2 pi)), each
    step onto the next node by angle (ties: the boundary first, as a stable sort of the
    boundary's keys before the nodes' gives them)."""
    b, n_v = loop.shape[0], tau.shape[0]
    two_pi = 2.0 * np.pi
    k0 = np.argmin(tau)  # first virtual node at or after the first boundary vertex
    order_v = np.zeros(n_v, dtype=np.int64)
    for j in range(n_v):
        order_v[j] = (k0 + j) % n_v
    keys = np.zeros(b + n_v)
    for j in range(b - 1):
        keys[j] = psi[j + 1]
    keys[b - 1] = two_pi
    for j in range(n_v - 1):
        keys[b + j] = tau[order_v[j + 1]]
    keys[b + n_v - 1] = tau[order_v[0]] + two_pi
    order = np.argsort(keys, kind="mergesort")
    strip = np.zeros((b + n_v, 3), dtype=np.int64)
    i = 0  # boundary position before each step
    k = 0  # virtual position before each step
    for t in range(b + n_v):
        vk = n + order_v[k % n_v]
        if order[t] < b:
            strip[t, 0] = loop[(i + 1) % b]
            strip[t, 1] = loop[i % b]
            strip[t, 2] = vk
            i += 1
        else:
            strip[t, 0] = vk
            strip[t, 1] = n + order_v[(k + 1) % n_v]
            strip[t, 2] = loop[i % b]
            k += 1
    return strip


@njit(cache=True)
def split_free_arrays(indptr, indices, data, is_free, slot, place):  # pragma: no cover
    """The blocks of :func:`flatten_core.solve.split_free` of a CSR matrix with sorted
    indices: ``(ii_data, ii_indices, ii_indptr, ib_data, ib_indices, ib_indptr)``, the
    free rows' entries in their order, those in free columns renumbered by ``slot`` and
    those in fixed ones by ``place`` (indices int64)."""
    n = indptr.shape[0] - 1
    n_ii = 0
    n_ib = 0
    f = 0
    for r in range(n):
        if is_free[r]:
            f += 1
            for p in range(indptr[r], indptr[r + 1]):
                if is_free[indices[p]]:
                    n_ii += 1
                else:
                    n_ib += 1
    ii_data = np.zeros(n_ii, dtype=data.dtype)
    ii_indices = np.zeros(n_ii, dtype=np.int64)
    ii_indptr = np.zeros(f + 1, dtype=np.int64)
    ib_data = np.zeros(n_ib, dtype=data.dtype)
    ib_indices = np.zeros(n_ib, dtype=np.int64)
    ib_indptr = np.zeros(f + 1, dtype=np.int64)
    a = 0
    b = 0
    row = 0
    for r in range(n):
        if not is_free[r]:
            continue
        for p in range(indptr[r], indptr[r + 1]):
            c = indices[p]
            if is_free[c]:
                ii_data[a] = data[p]
                ii_indices[a] = slot[c]
                a += 1
            else:
                ib_data[b] = data[p]
                ib_indices[b] = place[c]
                b += 1
        row += 1
        ii_indptr[row] = a
        ib_indptr[row] = b
    return ii_data, ii_indices, ii_indptr, ib_data, ib_indices, ib_indptr


@njit(cache=True)
def virtual_edge_pairs(faces, n):  # pragma: no cover - compiled
    """(k_v, 2) int64 the distinct edges of ``faces`` (m, 3) int64 with a vertex at or above
    ``n``, each ascending, in ascending order (as np.unique of their rows):
    :func:`flatten_core.maps.boundary.extended_edges`'s new edges."""
    m = faces.shape[0]
    k = 0
    size = 1
    for t in range(m):  # (counted first: a mesh's faces have few such sides)
        for c in range(3):
            b = max(faces[t, c], faces[t, (c + 1) % 3])
            if b >= n:
                k += 1
                size = max(size, b + 1)
    keys = np.zeros(k, dtype=np.int64)
    k = 0
    for t in range(m):
        for c in range(3):
            a, b = faces[t, c], faces[t, (c + 1) % 3]
            if a > b:
                a, b = b, a
            if b >= n:
                keys[k] = a * size + b
                k += 1
    keys = np.sort(keys)
    out = np.zeros((k, 2), dtype=np.int64)
    u = 0
    for p in range(k):
        if p == 0 or keys[p] != keys[p - 1]:
            out[u, 0] = keys[p] // size
            out[u, 1] = keys[p] % size
            u += 1
    return out[:u]


@njit(cache=True)
def laplacian_layout(indptr, indices, out_indptr, out_indices, diag, off):  # pragma: no cover
    """The pattern of ``D - W`` for a weight matrix ``W`` with sorted rows (int64 arrays):
    each row's entries with its diagonal put in its place; fills ``out_indptr`` (size + 1),
    ``out_indices`` (nnz + size), ``diag`` (size,: each diagonal's place) and ``off`` (nnz,:
    the places of W's entries, in order). Returns False (the outputs unfinished) when a
    row is empty or holds its own diagonal."""
    size = indptr.shape[0] - 1
    q = 0
    for r in range(size):
        lo, hi = indptr[r], indptr[r + 1]
        if hi == lo:
            return False
        out_indptr[r] = lo + r
        placed = False
        for p in range(lo, hi):
            c = indices[p]
            if c == r:
                return False
            if c > r and not placed:
                diag[r] = lo + r + (p - lo)
                out_indices[diag[r]] = r
                placed = True
            at = p + r + (1 if placed else 0)
            out_indices[at] = c
            off[q] = at
            q += 1
        if not placed:
            diag[r] = hi + r
            out_indices[hi + r] = r
    out_indptr[size] = indptr[size] + size
    return True
