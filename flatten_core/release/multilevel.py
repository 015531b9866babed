"""Coarse-to-fine ``metric`` release (a cascade): the release on a coarser level of the
mesh, prolonged to the fine one, then a short fine polish, where that is as good.

The hierarchy is half-edge collapses (each interior vertex merged into an interior
neighbour, so the coarse vertices are a subset of the fine ones and keep their positions;
the boundary loops stay whole). A collapse is taken only when it keeps the surface
manifold (the link condition), does not fold it (every new face's normal within a bound
of the one it replaces) and keeps the start map positive (every new face positive in
``uv``), so the coarse start is the fine start restricted and flip-free. The collapses
are taken in passes, the shortest edges first, each pass a set whose stars do not touch
(deterministic: sorted by length, ties by index).

Prolongation undoes the collapses in reverse: a vertex comes back at its barycentric
coordinates in the face of its kept neighbour's fan that holds it in the tangent plane;
where that would squash a face of its star, at a point of its ring's kernel (the
Chebyshev centre, moved toward that place as far as the star stays well shaped): a
flip-free coarse map prolongs to a flip-free fine map.

The gate (:func:`cascade`): the L1 objective's optimum on a deep patch concentrates its
misfit in a few fine faces, which a coarse face cannot represent; there the prolonged map
spreads each coarse face's misfit over its fine faces, and the fine polish needs as many
iterations as from the ordinary start (and may end short of its quality). So the cascade
runs only on patches whose start is already close to isometric (E_S + E_C of the start at
most :data:`CASCADE_START_ERRORS`: smooth, nearly isometric patches, but not an exact
start, :data:`CASCADE_START_FLOOR`), decided before any
work on the coarse level; everything here is decided by the mesh and the maps, never by a
clock. (The prolonged map's E_S + E_C over the coarse release's does not tell the two
kinds apart: docs/methods.md.)
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["Hierarchy", "coarsen", "prolong", "cascade", "CASCADE_MIN_FACES",
           "CASCADE_RATIO", "CASCADE_START_ERRORS", "CASCADE_START_FLOOR",
           "CASCADE_SMOOTHING"]

#: A prolonged vertex keeps its barycentric place when every face of its star has at least
#: this fraction of the mean area of the faces it replaces.
FIT_FLOOR = 1e-3
#: Patches with fewer faces are released on their own level only (no hierarchy).
CASCADE_MIN_FACES = 4000
#: The coarse level has about ``n / CASCADE_RATIO`` vertices.
CASCADE_RATIO = 8.0
#: Most E_S + E_C of the start for the cascade to run (a smooth, nearly developable patch);
#: beyond it, the ordinary release runs on the fine level alone.
CASCADE_START_ERRORS = 0.05
#: Least E_S + E_C of the start for the cascade to run: a start this close to exact (a
#: developable patch's LSCM) is released on its own level in a few iterations, while a
#: prolonged map is not exact and the fine polish grinds at round-off.
CASCADE_START_FLOOR = 1e-4
#: The fine polish's smoothing stages (relative smoothing of ``|x|``): the prolonged map is
#: near the optimum already, so the coarse stages of :data:`.metric.SMOOTHING` are skipped.
CASCADE_SMOOTHING = (1e-3,)


@njit(cache=True)
def _incidence(faces, alive, n):  # pragma: no cover
    """CSR of the alive faces around each vertex: (ptr (n + 1,), face ids)."""
    count = np.zeros(n + 1, dtype=np.int64)
    m = faces.shape[0]
    for t in range(m):
        if alive[t]:
            for k in range(3):
                count[faces[t, k] + 1] += 1
    for i in range(n):
        count[i + 1] += count[i]
    out = np.zeros(count[n], dtype=np.int64)
    fill = count[:-1].copy()
    for t in range(m):
        if alive[t]:
            for k in range(3):
                v = faces[t, k]
                out[fill[v]] = t
                fill[v] += 1
    return count, out


@njit(cache=True)
def _normal(p, a, b, c):  # pragma: no cover
    ux, uy, uz = p[b, 0] - p[a, 0], p[b, 1] - p[a, 1], p[b, 2] - p[a, 2]
    vx, vy, vz = p[c, 0] - p[a, 0], p[c, 1] - p[a, 1], p[c, 2] - p[a, 2]
    return uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx


@njit(cache=True)
def _quality(p, a, b, c):  # pragma: no cover
    """4 sqrt(3) area / sum of squared edges: 1 for an equilateral triangle."""
    nx, ny, nz = _normal(p, a, b, c)
    area2 = math.sqrt(nx * nx + ny * ny + nz * nz)
    s = 0.0
    for i, j in ((a, b), (b, c), (c, a)):
        dx, dy, dz = p[i, 0] - p[j, 0], p[i, 1] - p[j, 1], p[i, 2] - p[j, 2]
        s += dx * dx + dy * dy + dz * dz
    return 2.0 * math.sqrt(3.0) * area2 / s if s > 0 else 0.0


@njit(cache=True)
def _uv_area(uv, a, b, c):  # pragma: no cover
    return ((uv[b, 0] - uv[a, 0]) * (uv[c, 1] - uv[a, 1])
            - (uv[b, 1] - uv[a, 1]) * (uv[c, 0] - uv[a, 0]))


@njit(cache=True)
def _valid(v, u, faces, ptr, inc, p, uv, cos_limit, min_quality, max_valence,
           mark, stamp):  # pragma: no cover
    """Whether merging vertex ``v`` into its neighbour ``u`` keeps the mesh manifold, the
    surface unfolded and ``uv`` positive (``mark``/``stamp``: scratch marks)."""
    # u's neighbours marked
    nu = 0
    for j in range(ptr[u], ptr[u + 1]):
        t = inc[j]
        for k in range(3):
            x = faces[t, k]
            if x != u and mark[x] != stamp:
                mark[x] = stamp
                nu += 1
    shared = 0
    for j in range(ptr[v], ptr[v + 1]):
        t = inc[j]
        a, b, c = faces[t, 0], faces[t, 1], faces[t, 2]
        has_u = a == u or b == u or c == u
        if has_u:
            continue
        # the face with v replaced by u
        a2 = u if a == v else a
        b2 = u if b == v else b
        c2 = u if c == v else c
        n0x, n0y, n0z = _normal(p, a, b, c)
        n1x, n1y, n1z = _normal(p, a2, b2, c2)
        l0 = math.sqrt(n0x * n0x + n0y * n0y + n0z * n0z)
        l1 = math.sqrt(n1x * n1x + n1y * n1y + n1z * n1z)
        if l1 <= 0.0 or n0x * n1x + n0y * n1y + n0z * n1z <= cos_limit * l0 * l1:
            return False
        if _quality(p, a2, b2, c2) < min_quality:
            return False
        if _uv_area(uv, a2, b2, c2) <= 0.0:
            return False
    # link condition: v and u share exactly the two neighbours opposite their edge
    for j in range(ptr[v], ptr[v + 1]):
        t = inc[j]
        for k in range(3):
            x = faces[t, k]
            if x != v and x != u and mark[x] == stamp:
                mark[x] = stamp + 1  # counted once
                shared += 1
    nv = ptr[v + 1] - ptr[v]  # v's valence: its number of faces (interior)
    if shared != 2 or nu + nv - 3 > max_valence:
        return False
    return True


@njit(cache=True)
def _coarsen(p, faces_in, uv, removable, target, cos_limit, min_quality,
             max_valence):  # pragma: no cover
    """Half-edge collapses down to ``target`` vertices (or none left to take): the
    collapses in order (removed vertex, kept neighbour), each one's star (the faces around
    the removed vertex just before, CSR), and the faces left alive."""
    n = p.shape[0]
    m = faces_in.shape[0]
    faces = faces_in.copy()
    alive = np.ones(m, dtype=np.bool_)
    present = np.ones(n, dtype=np.bool_)
    removed_v = np.zeros(n, dtype=np.int64)
    removed_u = np.zeros(n, dtype=np.int64)
    star_ptr = np.zeros(n + 1, dtype=np.int64)
    star = np.zeros((6 * n + 64, 3), dtype=np.int64)
    n_star = 0
    k = 0
    left = n
    mark = np.zeros(n, dtype=np.int64)
    stamp = 0
    best_u = np.zeros(n, dtype=np.int64)
    cost = np.zeros(n, dtype=np.float64)
    locked = np.zeros(n, dtype=np.int64)
    cand_u = np.zeros(32, dtype=np.int64)
    cand_c = np.zeros(32)
    pass_no = 0
    while left > target:
        pass_no += 1
        ptr, inc = _incidence(faces, alive, n)
        for v in range(n):
            cost[v] = np.inf
            best_u[v] = -1
            if not (removable[v] and present[v]):
                continue
            # the candidates (squared length, neighbour), tried shortest first (ties by
            # index) until one is valid: the shortest valid collapse
            nc = 0
            for j in range(ptr[v], ptr[v + 1]):
                t = inc[j]
                for kk in range(3):
                    u = faces[t, kk]
                    if u == v or not removable[u]:  # (a boundary vertex's fan may
                        continue  # wind past 2 pi in a map: no place left for v)
                    if nc == cand_u.shape[0]:
                        grown_u = np.zeros(2 * nc, dtype=np.int64)
                        grown_c = np.zeros(2 * nc)
                        grown_u[:nc] = cand_u
                        grown_c[:nc] = cand_c
                        cand_u, cand_c = grown_u, grown_c
                    dx = p[u, 0] - p[v, 0]
                    dy = p[u, 1] - p[v, 1]
                    dz = p[u, 2] - p[v, 2]
                    cand_u[nc] = u
                    cand_c[nc] = dx * dx + dy * dy + dz * dz
                    nc += 1
            while True:
                i_best = -1
                for i in range(nc):
                    if cand_c[i] < np.inf and (
                            i_best < 0 or cand_c[i] < cand_c[i_best]
                            or (cand_c[i] == cand_c[i_best] and cand_u[i] < cand_u[i_best])):
                        i_best = i
                if i_best < 0:
                    break
                u = cand_u[i_best]
                stamp += 2
                if _valid(v, u, faces, ptr, inc, p, uv, cos_limit, min_quality,
                          max_valence, mark, stamp):
                    cost[v] = cand_c[i_best]
                    best_u[v] = u
                    break
                for i in range(nc):  # (each neighbour appears in two faces)
                    if cand_u[i] == u:
                        cand_c[i] = np.inf
        order = np.argsort(cost, kind="mergesort")
        taken = 0
        for i in range(n):
            if left <= target:
                break
            v = order[i]
            if not np.isfinite(cost[v]):
                break
            u = best_u[v]
            if locked[v] == pass_no or locked[u] == pass_no:
                continue
            removed_v[k] = v
            removed_u[k] = u
            for j in range(ptr[v], ptr[v + 1]):
                t = inc[j]
                if n_star >= star.shape[0]:
                    grown = np.zeros((2 * star.shape[0], 3), dtype=np.int64)
                    grown[:n_star] = star[:n_star]
                    star = grown
                star[n_star, 0] = faces[t, 0]
                star[n_star, 1] = faces[t, 1]
                star[n_star, 2] = faces[t, 2]
                n_star += 1
                for kk in range(3):
                    locked[faces[t, kk]] = pass_no
                if faces[t, 0] == u or faces[t, 1] == u or faces[t, 2] == u:
                    alive[t] = False
                else:
                    for kk in range(3):
                        if faces[t, kk] == v:
                            faces[t, kk] = u
            k += 1
            star_ptr[k] = n_star
            present[v] = False
            left -= 1
            taken += 1
        if taken == 0:
            break
    return (removed_v[:k].copy(), removed_u[:k].copy(), star_ptr[:k + 1].copy(),
            star[:n_star].copy(), faces[alive].copy())


@njit(cache=True)
def _place(v, u, p, uv, sf):  # pragma: no cover
    """Where vertex ``v`` comes back (its star ``sf`` (s, 3) around it): its barycentric
    coordinates in the face of ``u``'s fan that holds it in the tangent plane (the
    similarity fit of its ring where no face of the fan is proper), else a point of its
    ring's kernel; returns (x, y, fallback)."""
    s = sf.shape[0]
    # tangent frame at v: area-weighted normal of the star
    nx = ny = nz = 0.0
    for i in range(s):
        ax, ay, az = _normal(p, sf[i, 0], sf[i, 1], sf[i, 2])
        nx += ax
        ny += ay
        nz += az
    ln = math.sqrt(nx * nx + ny * ny + nz * nz)
    if not ln > 0.0:
        ln = 1.0
    nx /= ln
    ny /= ln
    nz /= ln
    # e1: any unit vector orthogonal to n; e2 = n x e1 (so the frame keeps orientation)
    if abs(nx) < 0.9:
        ex, ey, ez = 0.0 - nx * nx + 1.0, -nx * ny, -nx * nz
    else:
        ex, ey, ez = -ny * nx, 1.0 - ny * ny, -ny * nz
    le = math.sqrt(ex * ex + ey * ey + ez * ez)
    ex /= le
    ey /= le
    ez /= le
    fx, fy, fz = ny * ez - nz * ey, nz * ex - nx * ez, nx * ey - ny * ex
    # ring: the corners after v in each face (each ring vertex once, as the face's next)
    px = np.zeros(s)
    py = np.zeros(s)
    ux = np.zeros(s)
    uy = np.zeros(s)
    nxt = np.zeros(s, dtype=np.int64)
    ids = np.zeros(s, dtype=np.int64)
    for i in range(s):
        for kk in range(3):
            if sf[i, kk] == v:
                a = sf[i, (kk + 1) % 3]
                b = sf[i, (kk + 2) % 3]
        ids[i] = a
        nxt[i] = b
        dx, dy, dz = p[a, 0] - p[v, 0], p[a, 1] - p[v, 1], p[a, 2] - p[v, 2]
        px[i] = dx * ex + dy * ey + dz * ez
        py[i] = dx * fx + dy * fy + dz * fz
        ux[i] = uv[a, 0]
        uy[i] = uv[a, 1]
    mpx, mpy, mux, muy = px.mean(), py.mean(), ux.mean(), uy.mean()
    num_r = num_i = den = 0.0
    for i in range(s):
        ax, ay = px[i] - mpx, py[i] - mpy
        bx, by = ux[i] - mux, uy[i] - muy
        # conj(a) * b
        num_r += ax * bx + ay * by
        num_i += ax * by - ay * bx
        den += ax * ax + ay * ay
    if den <= 0.0 or not ln > 0.0:
        cr = ci = 0.0
    else:
        cr, ci = num_r / den, num_i / den
    # image of the origin (v): mu - c * mp
    x = mux - (cr * mpx - ci * mpy)
    y = muy - (cr * mpy + ci * mpx)
    iu = 0
    for i in range(s):
        if ids[i] == u:
            iu = i
    best = -np.inf
    for i in range(s):
        if ids[i] == u or nxt[i] == u:
            continue
        j = 0
        for jj in range(s):
            if ids[jj] == nxt[i]:
                j = jj
        # origin in the triangle (P_u, P_i, P_j)
        ax, ay = px[iu], py[iu]
        bx, by = px[i], py[i]
        qx, qy = px[j], py[j]
        det = (bx - ax) * (qy - ay) - (by - ay) * (qx - ax)
        if det == 0.0:
            continue
        l1 = ((0.0 - ax) * (qy - ay) - (0.0 - ay) * (qx - ax)) / det
        l2 = ((bx - ax) * (0.0 - ay) - (by - ay) * (0.0 - ax)) / det
        l0 = 1.0 - l1 - l2
        worst = min(l0, min(l1, l2))
        if worst > best:
            best = worst
            c0, c1, c2 = max(l0, 0.0), max(l1, 0.0), max(l2, 0.0)
            tot = c0 + c1 + c2
            x = (c0 * uv[u, 0] + c1 * ux[i] + c2 * ux[j]) / tot
            y = (c0 * uv[u, 1] + c1 * uy[i] + c2 * uy[j]) / tot
    # the fit stands where no face of the star is near collapse (against the mean of
    # u's fan over the ring, which the star replaces)
    fan = 0.0
    for i in range(s):
        if ids[i] != u and nxt[i] != u:
            fan += _corner_area(v, uv[u, 0], uv[u, 1], uv, sf, i)
    floor = FIT_FLOOR * fan / max(s - 2, 1)
    worst = np.inf
    for i in range(s):
        worst = min(worst, _corner_area(v, x, y, uv, sf, i))
    if worst > floor:
        return x, y, False
    # the wedge at u: the ring from u's successor round to u, its angles at u
    start = -1
    for i in range(s):
        if ids[i] == u:
            start = nxt[i]
    theta = 0.0
    r = start
    dmin = np.inf
    for _ in range(s):
        j = -1
        for i in range(s):
            if ids[i] == r:
                j = i
        q = nxt[j]
        if q == u:
            break
        ax, ay = uv[r, 0] - uv[u, 0], uv[r, 1] - uv[u, 1]
        bx, by = uv[q, 0] - uv[u, 0], uv[q, 1] - uv[u, 1]
        theta += math.atan2(ax * by - ay * bx, ax * bx + ay * by)
        dmin = min(dmin, math.sqrt(ax * ax + ay * ay))
        r = q
    ax, ay = uv[start, 0] - uv[u, 0], uv[start, 1] - uv[u, 1]
    la = math.sqrt(ax * ax + ay * ay)
    dmin = min(dmin, la)
    if not la > 0.0:
        return uv[u, 0], uv[u, 1], True
    c, sn = math.cos(0.5 * theta), math.sin(0.5 * theta)
    dx, dy = (c * ax - sn * ay) / la, (sn * ax + c * ay) / la
    t = 0.5 * dmin
    bx, by, margin = _chebyshev(v, uv, sf)
    for _ in range(60 if margin <= 0.0 else 0):
        bx = uv[u, 0] + t * dx
        by = uv[u, 1] + t * dy
        if _star_positive(v, bx, by, uv, sf):
            break
        t *= 0.5
    # from there towards the fit, as far as the star's least doubled area (concave along
    # the segment: each face's is affine in the point) keeps half its best on it
    g0 = np.zeros(s)
    g1 = np.zeros(s)
    for i in range(s):
        g0[i] = _corner_area(v, bx, by, uv, sf, i)
        g1[i] = _corner_area(v, x, y, uv, sf, i)
    top = max(_least(g0, g1, 0.0), _least(g0, g1, 1.0))
    for i in range(s):
        for j in range(i + 1, s):
            den = (g1[i] - g0[i]) - (g1[j] - g0[j])
            if den != 0.0:
                r = (g0[j] - g0[i]) / den
                if 0.0 < r < 1.0:
                    top = max(top, _least(g0, g1, r))
    reach = 1.0
    for i in range(s):
        if g1[i] < g0[i] and g1[i] < 0.5 * top:
            reach = min(reach, (g0[i] - 0.5 * top) / (g0[i] - g1[i]))
    reach = max(reach, 0.0)
    return bx + reach * (x - bx), by + reach * (y - by), True


@njit(cache=True)
def _chebyshev(v, uv, sf):  # pragma: no cover
    """The point of the kernel of ``v``'s ring (where every face of its star ``sf`` is
    positive) farthest from the ring's edge lines, and that distance (<= 0: no kernel);
    by the vertices of the small linear programme."""
    s = sf.shape[0]
    c0 = np.zeros(s)
    cx = np.zeros(s)
    cy = np.zeros(s)
    for i in range(s):
        for kk in range(3):
            if sf[i, kk] == v:
                a = sf[i, (kk + 1) % 3]
                b = sf[i, (kk + 2) % 3]
        ax, ay, bx, by = uv[a, 0], uv[a, 1], uv[b, 0], uv[b, 1]
        lx, ly = ay - by, bx - ax
        ln = math.sqrt(lx * lx + ly * ly)
        if not ln > 0.0:
            ln = 1.0
        c0[i], cx[i], cy[i] = (ax * by - ay * bx) / ln, lx / ln, ly / ln
    best_x = best_y = 0.0
    best = -np.inf
    for i in range(s):
        for j in range(i + 1, s):
            for k in range(j + 1, s):
                # d_i = d_j = d_k: two linear equations in (x, y)
                a11, a12, r1 = cx[i] - cx[j], cy[i] - cy[j], c0[j] - c0[i]
                a21, a22, r2 = cx[i] - cx[k], cy[i] - cy[k], c0[k] - c0[i]
                det = a11 * a22 - a12 * a21
                if det == 0.0:
                    continue
                x = (r1 * a22 - a12 * r2) / det
                y = (a11 * r2 - r1 * a21) / det
                z = c0[i] + cx[i] * x + cy[i] * y
                if z <= best:
                    continue
                for q in range(s):
                    if c0[q] + cx[q] * x + cy[q] * y < z * (1.0 - 1e-9):
                        z = -np.inf
                        break
                if z > best:
                    best, best_x, best_y = z, x, y
    return best_x, best_y, best


@njit(cache=True)
def _least(g0, g1, r):  # pragma: no cover
    """The least of the affine functions ``g0 + r (g1 - g0)`` at ``r``."""
    out = np.inf
    for i in range(g0.shape[0]):
        out = min(out, g0[i] + r * (g1[i] - g0[i]))
    return out


@njit(cache=True)
def _corner_area(v, x, y, uv, sf, i):  # pragma: no cover
    """Doubled signed area of face ``i`` of the star ``sf`` with ``v`` at ``(x, y)``."""
    for kk in range(3):
        if sf[i, kk] == v:
            a = sf[i, (kk + 1) % 3]
            b = sf[i, (kk + 2) % 3]
    return (uv[a, 0] - x) * (uv[b, 1] - y) - (uv[a, 1] - y) * (uv[b, 0] - x)


@njit(cache=True)
def _star_positive(v, x, y, uv, sf):  # pragma: no cover
    for i in range(sf.shape[0]):
        if _corner_area(v, x, y, uv, sf, i) <= 0.0:
            return False
    return True


@njit(cache=True)
def _prolong(p, uv, removed_v, removed_u, star_ptr, star):  # pragma: no cover
    """Undo the collapses in reverse on ``uv`` (n, 2), in place; returns the number of
    vertices placed by the fallback."""
    fallbacks = 0
    for k in range(len(removed_v) - 1, -1, -1):
        v = removed_v[k]
        x, y, fb = _place(v, removed_u[k], p, uv, star[star_ptr[k]:star_ptr[k + 1]])
        uv[v, 0] = x
        uv[v, 1] = y
        fallbacks += fb
    return fallbacks


class Hierarchy:
    """Two levels of one mesh: the fine ``(n, 3)`` / ``(m, 3)`` and a coarse one whose
    vertices ``kept`` (indices into the fine ones) keep their positions.

    Attributes
    ----------
    kept : (n_c,) int64
        Fine indices of the coarse vertices, increasing.
    faces : (m_c, 3) int64
        Coarse faces, in coarse indices.
    """

    def __init__(self, vertices, faces, removed_v, removed_u, star_ptr, star, coarse_faces):
        self.vertices = vertices
        self.fine_faces = faces
        self.removed_v, self.removed_u = removed_v, removed_u
        self.star_ptr, self.star = star_ptr, star
        present = np.ones(len(vertices), dtype=bool)
        present[removed_v] = False
        self.kept = np.flatnonzero(present)
        index = np.full(len(vertices), -1, dtype=np.int64)
        index[self.kept] = np.arange(len(self.kept))
        self.index = index
        self.faces = index[coarse_faces]

    @property
    def coarse_vertices(self) -> np.ndarray:
        return self.vertices[self.kept]

    def restrict(self, uv: np.ndarray) -> np.ndarray:
        """The coarse vertices' rows of a fine ``(n, 2)`` map."""
        return uv[self.kept]

    def to_coarse(self, loop: np.ndarray) -> np.ndarray:
        """A fine vertex loop (of kept vertices) in coarse indices."""
        return self.index[loop]


def coarsen(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, keep: np.ndarray,
            target: int, cos_limit: float = 0.5, min_quality: float = 0.15,
            max_valence: int = 14) -> Hierarchy:
    """Collapse interior vertices (not in ``keep``) of ``(vertices, faces)`` until
    ``target`` vertices are left or no valid collapse remains (see the module docstring).

    ``uv`` (n, 2): a flip-free map the coarse faces must stay positive in; ``cos_limit``:
    least cosine between a new face's normal and the one it replaces; ``min_quality``:
    least shape quality of a new face (1 equilateral); ``max_valence``: of the merged
    vertex.
    """
    # (writable copies where the mesh's are read-only: one compiled type)
    p = np.require(vertices, np.float64, ["C", "W"])
    f = np.require(faces, np.int64, ["C", "W"])
    removable = np.ones(len(p), dtype=np.bool_)
    removable[np.asarray(keep, dtype=np.int64)] = False
    out = _coarsen(p, f, np.require(uv, np.float64, ["C", "W"]), removable,
                   int(target), float(cos_limit), float(min_quality), int(max_valence))
    return Hierarchy(p, f, *out)


def prolong(h: Hierarchy, coarse_uv: np.ndarray) -> tuple[np.ndarray, int]:
    """The fine ``(n, 2)`` map from a coarse ``(n_c, 2)`` one (see the module docstring);
    returns (uv, vertices placed in their ring's kernel)."""
    uv = np.zeros((len(h.vertices), 2))
    uv[h.kept] = coarse_uv
    fallbacks = _prolong(h.vertices, uv, h.removed_v, h.removed_u, h.star_ptr, h.star)
    return uv, int(fallbacks)


def cascade(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray,
            loops: tuple[np.ndarray, ...], budget, tolerance: float,
            ratio: float = CASCADE_RATIO, gate: float = CASCADE_START_ERRORS,
            ) -> tuple[np.ndarray | None, dict]:
    """The ``metric`` release of ``(vertices, faces)`` from ``uv`` run on a coarse level of
    about ``n / ratio`` vertices (itself a cascade where it is large enough), prolonged,
    then polished on the fine level, when the gate lets it (see the module docstring).

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    uv : (n, 2) float64
        Start; flip-free, E_S + E_C above :data:`CASCADE_START_FLOOR` and at most
        ``gate`` (else no cascade).
    loops : tuple of (b,) int64
        The boundary loops (kept whole on the coarse level; with holes, the fine polish
        keeps them apart, :func:`.flip_guard.overlap_guard`).
    budget : Budget
        The release's; the coarse iterations are spent from it as the fine iterations of
        the same work (times the coarse level's share of the faces, rounded up). When the cascade is
        dropped, its iterations are given back (the ordinary release then runs with the
        whole budget, as without a cascade).
    tolerance : float
        Of both levels' releases.
    ratio : float
        Fine vertices per coarse vertex (about).
    gate : float
        Most E_S + E_C of the start for the cascade to run.

    Returns
    -------
    uv : (n, 2) float64 or None
        None where there is no cascade (the gate, a flipped start, too few collapses, a
        flipped prolonged map); the caller runs the ordinary release.
    info : dict
        ``start`` (the start's E_S + E_C), ``coarse_faces``, ``coarse_iterations``,
        ``coarse`` (its E_S + E_C), ``prolonged`` (the prolonged map's on the fine mesh),
        ``ratio`` (the two's), ``fallbacks``
        (vertices placed in their ring's kernel); when taken, the fine polish's ``stop``,
        ``iterations``, ``min_step``, ``energies``, ``final``.
    """
    from .flip_guard import overlap_guard, signed_double_areas
    from .local_global import SpringRelease
    from .metric import MetricRelease, polish, strain_cap
    from .recipes import release

    info: dict = {"start": sum(MetricRelease.exact_errors(vertices, faces, uv))}
    if (not CASCADE_START_FLOOR < info["start"] <= gate
            or np.any(signed_double_areas(uv, faces) <= 0)):
        return None, info
    keep = np.unique(np.concatenate([np.asarray(x, dtype=np.int64) for x in loops]))
    h = coarsen(vertices, faces, uv, keep, int(len(vertices) / ratio))
    info["coarse_faces"] = len(h.faces)
    if len(h.faces) > len(faces) / (0.5 * ratio):  # coarsening stalled: little to win
        return None, info
    coarse_loops = tuple(h.to_coarse(x) for x in loops)
    left = None if budget.time_limit is None else max(budget.time_limit - budget.seconds,
                                                       1e-6)
    cuv, crep = release(h.coarse_vertices, h.faces, h.restrict(uv), "metric",
                        iterations=budget.left(), tolerance=tolerance, time_limit=left,
                        loop=coarse_loops if len(coarse_loops) > 1 else coarse_loops[0])
    charged = -(-crep.iterations * len(h.faces) // len(faces))  # fine-iteration work
    budget.used += charged
    fine, fallbacks = prolong(h, cuv)
    del h, cuv  # (the fine polish's peak memory holds none of the coarse level)
    prolonged = sum(MetricRelease.exact_errors(vertices, faces, fine))
    info.update(coarse_iterations=crep.iterations, coarse=crep.final_energy,
                prolonged=prolonged, ratio=prolonged / max(crep.final_energy, 1e-300),
                fallbacks=fallbacks)
    if np.any(signed_double_areas(fine, faces) <= 0) or not np.isfinite(prolonged):
        budget.used -= charged
        return None, info
    objective = MetricRelease(vertices, faces, spring=SpringRelease(vertices, faces))
    objective.max_strain = strain_cap(objective, fine)
    guard = overlap_guard(loops if len(loops) > 1 else loops[0], fine)
    out, pinfo = polish(objective, fine, budget, tolerance, smoothing=CASCADE_SMOOTHING,
                        admissible=guard)
    info.update(pinfo)
    return out, info


def warm() -> None:
    """Compile (or load from the disk cache) the hierarchy's kernels on a 4 x 4 grid, so
    that a timed release does not pay for it."""
    x, y = np.meshgrid(np.arange(4.0), np.arange(4.0))
    vertices = np.column_stack([x.ravel(), y.ravel(), np.zeros(16)])
    quads = [(4 * j + i, 4 * j + i + 1, 4 * j + i + 5, 4 * j + i + 4)
             for j in range(3) for i in range(3)]
    faces = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))],
                     dtype=np.int64)
    uv = vertices[:, :2].copy()
    boundary = np.array([i for i in range(16) if i % 4 in (0, 3) or i // 4 in (0, 3)])
    h = coarsen(vertices, faces, uv, boundary, 15)
    prolong(h, h.restrict(uv))
