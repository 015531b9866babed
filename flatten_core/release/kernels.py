"""Compiled per-face loops of the releases (numba): for the metric polish the objective's
sums over the unique edges and the faces, a trial step with them, its gradient, the whole
line search (trials, Armijo test and the accepted one's gradient), the flip-free step
bound and the L-BFGS recursion's loops and memory update; for the symmetric Dirichlet
release the Jacobians, the energy, SLIM's proxy and, on small patches, CHOLMOD's
refactorisation and solve of its simplicial factor (to the bit); for the springs their
energy and local step, and their whole stage (:func:`spring_stage`); the boundary's
self-crossing test (:func:`boundary_crossing`).

Each replaces some twenty numpy passes over (m,) temporaries with one loop over the
faces; the formulas are those of :meth:`.metric.MetricRelease.evaluate`,
:func:`.flip_guard.max_flip_free_step` and
:class:`.symmetric_dirichlet.SymmetricDirichletRelease`, which document them. Compiled on
first use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["metric_sums", "metric_sums_gradient", "trial_sums", "metric_gradient_kept",
           "line_search",
           "flip_free_bound",
           "all_positive", "lbfgs_first_loop", "lbfgs_second_loop", "lbfgs_pair",
           "ldl_solve", "polish_stage",
           "jacobians",
           "symmetric_dirichlet_energy", "slim_proxy", "spring_terms", "spring_stage",
           "boundary_crossing", "warm", "ldl_layout", "ldl_refactor", "ldl_solve1",
           "csr_residual"]


#: Below this a rest length or area is not taken as normal: :func:`_far` and :func:`_clear`'s
#: tests multiply by it, and a product in the subnormal range has no relative accuracy.
_NORMAL = 1e-290
#: The relative slack of those tests: far beyond a division's rounding (1 ulp, 1e-16).
_SLACK = 1e-9
#: The floor of an edge's length in its gradient's ``1 / length``.
_TINY = 1e-300


@njit(cache=True, fastmath=False, inline="always")
def _far(max_strain, near_at):  # pragma: no cover
    """A strain below which an edge is surely clear of its barrier: ``|dl| < far l0`` (with
    ``l0`` normal) gives ``max_strain - |dl| / l0 >= near_at`` after rounding, so the
    kernels skip the division that would only say so (every bit as with it)."""
    return (max_strain - near_at) * (1.0 - _SLACK)


@njit(cache=True, fastmath=False, inline="always")
def _clear(barrier_ratio):  # pragma: no cover
    """An area ratio above which a face is surely clear of the barrier: ``a > clear at``
    (with ``at`` normal) gives ``a / at >= barrier_ratio`` after rounding (as
    :func:`_far`)."""
    return barrier_ratio * (1.0 + _SLACK)


# The polish's own passes split each loop in three: a gather over the edges or faces
# into contiguous (k,) or (m,) arrays, the square roots and quotients elementwise over
# them (a loop LLVM vectorises, exactly: IEEE sqrt and division lane by lane), and the
# sums and the gradient's scatter in the order of the elements (the order every bit of a
# sum depends on). :func:`metric_sums` is the three of each composed.


@njit(cache=True, fastmath=False)
def _edge_math(elen, rest, delta, eroot):  # pragma: no cover
    """Elementwise: ``elen`` (squared lengths in, lengths out) and ``eroot = sqrt(dl^2 +
    eps^2)``, ``dl`` the length minus ``rest``, ``eps = delta rest``."""
    for e in range(elen.shape[0]):
        l0 = rest[e]
        length = math.sqrt(elen[e])
        dl = length - l0
        eps = delta * l0
        elen[e] = length
        eroot[e] = math.sqrt(dl * dl + eps * eps)


@njit(cache=True, fastmath=False, inline="always")
def _edge_roots(uv, edges, rest, delta, elen, eroot):  # pragma: no cover
    """Each edge's length ``elen (k,)`` and ``eroot (k,)`` (:func:`_edge_math`) at ``uv``."""
    for e in range(edges.shape[0]):
        ia, ib = edges[e, 0], edges[e, 1]
        ex, ey = uv[ib, 0] - uv[ia, 0], uv[ib, 1] - uv[ia, 1]
        elen[e] = ex * ex + ey * ey
    _edge_math(elen, rest, delta, eroot)


@njit(cache=True, fastmath=False, inline="always")
def _edge_reduce(elen, eroot, rest, mult, delta, max_strain):  # pragma: no cover
    """The edge terms of :func:`metric_sums`, ``(ec, exact_ec, strain_barrier,
    feasible)``, from the edges' kept lengths and roots (``feasible`` 0: an edge past
    the cap, the sums stopped there)."""
    ec = 0.0
    xec = 0.0
    sbar = 0.0
    near_at = 0.1 * max_strain
    far = _far(max_strain, near_at)
    for e in range(elen.shape[0]):
        l0 = rest[e]
        w = mult[e]
        dl = elen[e] - l0
        eps = delta * l0
        ec += w * (eroot[e] - eps)
        xec += w * abs(dl)
        if max_strain > 0 and not (abs(dl) < far * l0 and l0 > _NORMAL):
            margin = max_strain - abs(dl) / l0
            if margin <= 0:  # infeasible: the partial sums are for no use
                return ec, xec, sbar, 0.0
            if margin < near_at:
                lm = math.log(margin / near_at)
                sbar += w * l0 * lm * lm
    return ec, xec, sbar, 1.0


@njit(cache=True, fastmath=False, inline="always")
def _face_areas(uv, faces, guarded, farea, check):  # pragma: no cover
    """Each face's signed area ``farea (m,)`` at ``uv``; with ``check``, False (``farea``
    then partial) as soon as a ``guarded`` face is not positive (:func:`all_positive`)."""
    for f in range(faces.shape[0]):
        i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
        x0, y0 = uv[i0, 0], uv[i0, 1]
        c = (uv[i1, 0] - x0) * (uv[i2, 1] - y0) - (uv[i1, 1] - y0) * (uv[i2, 0] - x0)
        if check and c <= 0 and guarded[f]:
            return False
        farea[f] = 0.5 * c
    return True


@njit(cache=True, fastmath=False)
def _face_math(farea, areas, delta, froot):  # pragma: no cover
    """Elementwise: ``froot = sqrt(da^2 + eps^2)``, ``da = farea - areas``, ``eps = delta
    areas`` (for every face: the sums take the positive ones')."""
    for f in range(farea.shape[0]):
        at = areas[f]
        da = farea[f] - at
        eps = delta * at
        froot[f] = math.sqrt(da * da + eps * eps)


@njit(cache=True, fastmath=False, inline="always")
def _face_reduce(farea, froot, areas, delta, barrier_ratio):  # pragma: no cover
    """The face sums of :func:`metric_sums`, ``(es, barrier, exact_es)``, from the kept
    areas and roots."""
    es = 0.0
    bar = 0.0
    xes = 0.0
    clear = _clear(barrier_ratio)
    for f in range(farea.shape[0]):
        a = farea[f]
        at = areas[f]
        xes += abs(abs(a) - at)
        if a > 0:
            es += froot[f] - delta * at
            if not (a > at * clear and at > _NORMAL):
                r = a / at
                if r < barrier_ratio:
                    lg = math.log(r / barrier_ratio)
                    bar += at * lg * lg
    return es, bar, xes


@njit(cache=True, fastmath=False)
def metric_sums(uv, faces, areas, edges, rest, mult, delta, barrier_ratio,
                max_strain):  # pragma: no cover
    """Sums over the faces and the edges of ``uv (n, 2)``: ``(es, ec, barrier, exact_es,
    exact_ec, strain_barrier, feasible)``, each un-normalised (divide by the total area or
    length). The edge terms run over the unique ``edges (k, 2)``, each with its rest
    length ``rest (k,)`` and weighted by ``mult (k,)``, the faces that have it (E_C counts
    each triangle's three edges: an inner edge twice). ``max_strain <= 0`` means no strain
    cap; ``feasible`` is 0 when an edge is past the cap (the sums then stop there). The
    polish's passes, edges first, so every bit is theirs.
    """
    elen, eroot = np.zeros(edges.shape[0]), np.zeros(edges.shape[0])
    _edge_roots(uv, edges, rest, delta, elen, eroot)
    ec, xec, sbar, feasible = _edge_reduce(elen, eroot, rest, mult, delta, max_strain)
    if feasible == 0.0:
        return 0.0, ec, 0.0, 0.0, xec, sbar, 0.0
    farea, froot = np.zeros(faces.shape[0]), np.zeros(faces.shape[0])
    _face_areas(uv, faces, faces[:0, 0] == 0, farea, False)
    _face_math(farea, areas, delta, froot)
    es, bar, xes = _face_reduce(farea, froot, areas, delta, barrier_ratio)
    return es, ec, bar, xes, xec, sbar, 1.0


@njit(cache=True, fastmath=False)
def trial_sums(uv, d, t, faces, guarded, areas, edges, rest, mult, delta, barrier_ratio,
               max_strain, elen, eroot, farea, froot):  # pragma: no cover
    """The trial step ``new = uv + t d`` (all (n, 2)), whether every guarded face of it is
    positive (as :func:`all_positive`) and, when so, :func:`metric_sums` at it, in one call:
    ``(new, positive, es, ec, barrier, exact_es, exact_ec, strain_barrier, feasible)``.
    The faces come first, with the sign check (each sum is its own accumulator, so the
    order of the two loops leaves every bit as :func:`metric_sums` has it). The edges'
    lengths and roots ``elen, eroot (k,)`` and the faces' signed areas and roots ``farea,
    froot (m,)`` stay for the gradient (:func:`metric_gradient_kept`; complete when
    ``positive`` and ``feasible``)."""
    new = np.zeros_like(uv)
    for i in range(uv.shape[0]):
        new[i, 0] = uv[i, 0] + t * d[i, 0]
        new[i, 1] = uv[i, 1] + t * d[i, 1]
    if not _face_areas(new, faces, guarded, farea, True):
        return new, False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    _face_math(farea, areas, delta, froot)
    es, bar, xes = _face_reduce(farea, froot, areas, delta, barrier_ratio)
    _edge_roots(new, edges, rest, delta, elen, eroot)
    ec, xec, sbar, feasible = _edge_reduce(elen, eroot, rest, mult, delta, max_strain)
    if feasible == 0.0:  # the partial sums as metric_sums leaves them (edges first)
        return new, True, 0.0, ec, 0.0, 0.0, xec, sbar, 0.0
    return new, True, es, ec, bar, xes, xec, sbar, feasible


@njit(cache=True, fastmath=False, inline="always")
def _area_gradient(g, part, ga, i0, i1, i2, x0, y0, x1, y1, x2, y2):  # pragma: no cover
    """``g[part] += ga * d area / d uv`` (d area / d corner i = 0.5 perp(p[i+2] -
    p[i+1]))."""
    g[part, i0, 0] += -0.5 * ga * (y2 - y1)
    g[part, i0, 1] += 0.5 * ga * (x2 - x1)
    g[part, i1, 0] += -0.5 * ga * (y0 - y2)
    g[part, i1, 1] += 0.5 * ga * (x0 - x2)
    g[part, i2, 0] += -0.5 * ga * (y1 - y0)
    g[part, i2, 1] += 0.5 * ga * (x1 - x0)


@njit(cache=True, fastmath=False, inline="always")
def _edge_gradient(g, part, c, ia, ib, ex, ey):  # pragma: no cover
    """``g[part] += c * (e at ib, -e at ia)``: ``c`` times the gradient of the length of
    the edge ``e = uv[ib] - uv[ia]``, times its length."""
    g[part, ib, 0] += c * ex
    g[part, ib, 1] += c * ey
    g[part, ia, 0] -= c * ex
    g[part, ia, 1] -= c * ey


#: The slots of the gradient kernels' ``params``: delta, barrier_ratio, max_strain, the
#: parts' weights wa, wl, wb, ws, the combination's weights on the E_S and E_C parts,
#: whether the penalties act (1.0 or 0.0), their bounds b_S, b_C, the totals of area and
#: length and the penalty's weight; for :func:`line_search` also the E_S weight of the
#: objective and the Armijo constant.
(P_DELTA, P_BARRIER, P_CAP, P_WA, P_WL, P_WB, P_WS, P_A, P_C, P_BOUNDED, P_BS, P_BC,
 P_AREA, P_LENGTH, P_PENALTY, P_AREA_WEIGHT, P_ARMIJO) = range(17)


@njit(cache=True, fastmath=False, error_model="numpy")
def _coefficients(elen, eroot, rest, mult, wl, ecoef, farea, froot, areas, wa,
                  fcoef):  # pragma: no cover
    """Elementwise: each edge's ``wl dl / root * (w / length)`` and each face's ``wa da /
    root``, the factors of their E_C and E_S gradients (a face's only used when positive;
    the numpy error model lets a zero root give inf for no use instead of raising, so the
    loop has no branch and vectorises)."""
    for e in range(elen.shape[0]):
        length = elen[e]
        inv = mult[e] / max(length, _TINY)
        ecoef[e] = wl * (length - rest[e]) / eroot[e] * inv
    for f in range(farea.shape[0]):
        fcoef[f] = wa * (farea[f] - areas[f]) / froot[f]


@njit(cache=True, fastmath=False, inline="always")
def _gradient(uv, faces, areas, edges, rest, mult, params, g, elen, farea, ecoef, fcoef,
              ka, kc):  # pragma: no cover
    """The (n, 2) gradient from the kept lengths, areas and factors: the three parts
    summed apart in ``g`` ((3, n, 2) scratch, zeroed here) in the elements' order, then
    ``ka`` part 0 + ``kc`` part 1 + part 2."""
    barrier_ratio, max_strain = params[P_BARRIER], params[P_CAP]
    wb, ws = params[P_WB], params[P_WS]
    n = uv.shape[0]
    for i in range(n):
        for p in range(3):
            g[p, i, 0] = 0.0
            g[p, i, 1] = 0.0
    near_at = 0.1 * max_strain
    far = _far(max_strain, near_at)
    for e in range(edges.shape[0]):
        ia, ib = edges[e, 0], edges[e, 1]
        ex, ey = uv[ib, 0] - uv[ia, 0], uv[ib, 1] - uv[ia, 1]
        _edge_gradient(g, 1, ecoef[e], ia, ib, ex, ey)
        if max_strain > 0:
            l0 = rest[e]
            dl = elen[e] - l0
            if not (abs(dl) < far * l0 and l0 > _NORMAL):
                margin = max_strain - abs(dl) / l0
                if margin < near_at:
                    lm = math.log(margin / near_at)
                    sgn = 1.0 if dl > 0 else (-1.0 if dl < 0 else 0.0)
                    inv = mult[e] / max(elen[e], _TINY)
                    _edge_gradient(g, 2, -ws * 2.0 * lm / margin * sgn * inv, ia, ib,
                                   ex, ey)
    clear = _clear(barrier_ratio)
    for t in range(faces.shape[0]):
        a = farea[t]
        if a > 0:
            i0, i1, i2 = faces[t, 0], faces[t, 1], faces[t, 2]
            x0, y0 = uv[i0, 0], uv[i0, 1]
            x1, y1 = uv[i1, 0], uv[i1, 1]
            x2, y2 = uv[i2, 0], uv[i2, 1]
            _area_gradient(g, 0, fcoef[t], i0, i1, i2, x0, y0, x1, y1, x2, y2)
            at = areas[t]
            if not (a > at * clear and at > _NORMAL):
                r = a / at
                if r < barrier_ratio:
                    lg = math.log(r / barrier_ratio)
                    _area_gradient(g, 2, wb * 2.0 * at * lg / a, i0, i1, i2,
                                   x0, y0, x1, y1, x2, y2)
    out = np.zeros((n, 2))
    for i in range(n):
        out[i, 0] = ka * g[0, i, 0] + kc * g[1, i, 0] + g[2, i, 0]
        out[i, 1] = ka * g[0, i, 1] + kc * g[1, i, 1] + g[2, i, 1]
    return out


@njit(cache=True, fastmath=False)
def metric_sums_gradient(uv, faces, areas, edges, rest, mult, params, sums, parts, elen,
                         eroot, farea, froot, ecoef, fcoef):  # pragma: no cover
    """The sums of :func:`metric_sums` (when ``sums``; bit-identical to its) and the (n, 2)
    gradient at ``uv``: ``a`` times that of ``wa * es_sum``, plus ``c`` times that of
    ``wl * ec_sum``, plus that of ``wb * barrier_sum + ws * strain_barrier_sum``. The three
    parts are summed apart in ``parts`` ((3, n, 2) scratch) and combined at the end, since
    the penalties' weights on the first two are known only once the sums are: ``a, c``
    are ``params``' (see ``P_*``), plus, when ``sums`` and the penalties act, ``2 penalty
    max(0, E / total - b) / b`` of each (as :meth:`.metric.MetricRelease._finish` takes
    them). Past the cap (``feasible`` 0) the sums are partial and the gradient 0, for no
    use. ``elen, eroot, farea, froot, ecoef, fcoef``: scratch, as :func:`trial_sums`
    keeps them."""
    delta, barrier_ratio, max_strain = params[P_DELTA], params[P_BARRIER], params[P_CAP]
    _face_areas(uv, faces, faces[:0, 0] == 0, farea, False)
    _face_math(farea, areas, delta, froot)
    _edge_roots(uv, edges, rest, delta, elen, eroot)
    es = ec = bar = xes = xec = sbar = 0.0
    ka, kc = params[P_A], params[P_C]
    if sums:
        es, bar, xes = _face_reduce(farea, froot, areas, delta, barrier_ratio)
        ec, xec, sbar, feasible = _edge_reduce(elen, eroot, rest, mult, delta, max_strain)
        if feasible == 0.0:  # the partial sums as metric_sums leaves them (edges first)
            return 0.0, ec, 0.0, 0.0, xec, sbar, 0.0, np.zeros_like(uv)
        ka, kc = _penalty_weights(es, ec, params)
    _coefficients(elen, eroot, rest, mult, params[P_WL], ecoef, farea, froot, areas,
                  params[P_WA], fcoef)
    out = _gradient(uv, faces, areas, edges, rest, mult, params, parts, elen, farea, ecoef,
                    fcoef, ka, kc)
    return es, ec, bar, xes, xec, sbar, 1.0, out


@njit(cache=True, fastmath=False)
def metric_gradient_kept(uv, faces, areas, edges, rest, mult, params, parts, elen, eroot,
                         farea, froot, ecoef, fcoef):  # pragma: no cover
    """:func:`metric_sums_gradient` without its sums at the ``uv`` of the last complete
    :func:`trial_sums`, whose lengths, areas and roots ``elen, eroot, farea, froot`` it
    takes instead of computing them again (the same values: the gradient is that
    kernel's to the bit)."""
    _coefficients(elen, eroot, rest, mult, params[P_WL], ecoef, farea, froot, areas,
                  params[P_WA], fcoef)
    return _gradient(uv, faces, areas, edges, rest, mult, params, parts, elen, farea, ecoef,
                     fcoef, params[P_A], params[P_C])


@njit(cache=True, fastmath=False, inline="always")
def _objective(es, ec, bar, sbar, params):  # pragma: no cover
    """The smoothed objective from feasible sums, as :meth:`.metric.MetricRelease._finish`
    forms it (the same operations in the same order: the same bits) when there is no
    scaffold and no further term."""
    area, length = params[P_AREA], params[P_LENGTH]
    es /= area
    ec /= length
    value = params[P_AREA_WEIGHT] * es + bar / area + ec
    if params[P_BOUNDED] != 0.0:
        penalty, bs, bc = params[P_PENALTY], params[P_BS], params[P_BC]
        over = es - bs
        over = (over if over > 0.0 else 0.0) / bs
        value += penalty * bs * over * over
        over = ec - bc
        over = (over if over > 0.0 else 0.0) / bc
        value += penalty * bc * over * over
    value += sbar / length
    return value


@njit(cache=True, fastmath=False, inline="always")
def _penalty_weights(es, ec, params):  # pragma: no cover
    """The gradient's weights on the E_S and E_C parts at the (un-normalised) sums ``es,
    ec``: ``params``' ``a, c`` plus, when the penalties act, ``2 penalty max(0, E / total
    - b) / b`` (as :meth:`.metric.MetricRelease._finish` takes them)."""
    ka, kc = params[P_A], params[P_C]
    if params[P_BOUNDED] != 0.0:
        penalty = params[P_PENALTY]
        bs, bc = params[P_BS], params[P_BC]
        over = es / params[P_AREA] - bs
        over = (over if over > 0.0 else 0.0) / bs
        ka += 2.0 * penalty * over
        over = ec / params[P_LENGTH] - bc
        over = (over if over > 0.0 else 0.0) / bc
        kc += 2.0 * penalty * over
    return ka, kc


@njit(cache=True, fastmath=False)
def line_search(uv, d, t, slope, value, faces, guarded, areas, edges, rest, mult, params,
                trials, parts, elen, eroot, farea, froot, ecoef, fcoef):  # pragma: no cover
    """The polish's backtracking line search from ``uv`` along ``d`` (both (n, 2)), first
    step ``t``, halved until :func:`trial_sums` finds every guarded face positive, the
    map within the strain cap and the objective (:func:`_objective`) at most ``value +
    armijo t slope``, at most ``trials`` times; then the accepted trial's gradient (as
    :func:`metric_gradient_kept`, ``params``' ``a, c`` the objective's weights on E_S and
    E_C). Returns ``(new, t, found, gradient, es, ec, barrier, exact_es, exact_ec,
    strain_barrier, feasible)`` (``found`` False: none was taken; the sums are the
    accepted trial's, whose arrays ``elen ... froot`` keep)."""
    delta, barrier_ratio, max_strain = params[P_DELTA], params[P_BARRIER], params[P_CAP]
    armijo = params[P_ARMIJO]
    for _ in range(trials):
        new, positive, es, ec, bar, xes, xec, sbar, feasible = trial_sums(
            uv, d, t, faces, guarded, areas, edges, rest, mult, delta, barrier_ratio,
            max_strain, elen, eroot, farea, froot)
        if positive and feasible != 0.0:
            if _objective(es, ec, bar, sbar, params) <= value + armijo * t * slope:
                ka, kc = _penalty_weights(es, ec, params)
                _coefficients(elen, eroot, rest, mult, params[P_WL], ecoef, farea, froot,
                              areas, params[P_WA], fcoef)
                grad = _gradient(new, faces, areas, edges, rest, mult, params, parts, elen,
                                 farea, ecoef, fcoef, ka, kc)
                return new, t, True, grad, es, ec, bar, xes, xec, sbar, feasible
        t *= 0.5
    return uv, t, False, uv, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0


@njit(cache=True, fastmath=False, inline="always")
def _first_root(c0, c1, c2, best, any_linear):  # pragma: no cover
    """The smaller of ``best`` and the least positive root of ``c0 + c1 t + c2 t^2`` (a
    face's doubled signed area along a step); a near-linear one's root is taken as it is
    when ``any_linear`` (as :func:`.flip_guard.first_root`), else only when positive."""
    scale = abs(c0) + abs(c1) + abs(c2)
    if abs(c2) <= 1e-12 * max(scale, 2.2250738585072014e-308):
        if c1 < 0:
            r = -c0 / c1
            if r < best and (any_linear or r > 0):
                best = r
        return best
    disc = c1 * c1 - 4.0 * c2 * c0
    if disc < 0:
        return best
    sq = math.sqrt(disc)
    q = -0.5 * (c1 + sq if c1 >= 0 else c1 - sq)
    r1 = q / c2
    if 0 < r1 < best:
        best = r1
    if q != 0:
        r2 = c0 / q
        if 0 < r2 < best:
            best = r2
    return best


@njit(cache=True, fastmath=False)
def flip_free_bound(uv, d, faces, guarded, below):  # pragma: no cover
    """Smallest positive root over the guarded faces of twice the signed area of ``uv + t
    d`` (``c0 + c1 t + c2 t^2``), or ``inf``; faces that provably stay positive on ``[0,
    below]`` are skipped, so a result above ``below`` only says the bound exceeds it."""
    best = math.inf
    for t in range(faces.shape[0]):
        if not guarded[t]:
            continue
        i0, i1, i2 = faces[t, 0], faces[t, 1], faces[t, 2]
        a1x, a1y = uv[i1, 0] - uv[i0, 0], uv[i1, 1] - uv[i0, 1]
        a2x, a2y = uv[i2, 0] - uv[i0, 0], uv[i2, 1] - uv[i0, 1]
        b1x, b1y = d[i1, 0] - d[i0, 0], d[i1, 1] - d[i0, 1]
        b2x, b2y = d[i2, 0] - d[i0, 0], d[i2, 1] - d[i0, 1]
        c0 = a1x * a2y - a1y * a2x
        c1 = a1x * b2y - a1y * b2x + b1x * a2y - b1y * a2x
        c2 = b1x * b2y - b1y * b2x
        if c0 + below * min(c1, 0.0) + below * below * min(c2, 0.0) > 0:
            continue
        best = _first_root(c0, c1, c2, best, False)
    return best


@njit(cache=True, fastmath=False)
def all_positive(uv, faces, guarded):  # pragma: no cover
    """Whether every guarded face of ``uv`` has a positive signed area."""
    for t in range(faces.shape[0]):
        if not guarded[t]:
            continue
        i0, i1, i2 = faces[t, 0], faces[t, 1], faces[t, 2]
        if ((uv[i1, 0] - uv[i0, 0]) * (uv[i2, 1] - uv[i0, 1])
                - (uv[i1, 1] - uv[i0, 1]) * (uv[i2, 0] - uv[i0, 0])) <= 0:
            return False
    return True


@njit(cache=True, fastmath=False)
def lbfgs_first_loop(g, s, y, rho, order, free, rhs):  # pragma: no cover
    """The first loop of L-BFGS's two-loop recursion on ``q = g (n, 2)``: for the pairs
    ``s[k], y[k] ((slots, n, 2))`` in ``order`` (newest first), ``a_k = rho_k s_k.q``,
    ``q -= a_k y_k``; writes the free rows of ``q`` to ``rhs (f, 2)`` (``rhs[k] =
    q[free[k]]``, the preconditioner's right-hand side, any strides) and returns the
    ``a_k`` (by slot)."""
    alphas = np.zeros(s.shape[0])
    n = g.shape[0]
    q = g.copy()
    m = order.shape[0]
    if m:
        a = 0.0
        k = order[0]
        for i in range(n):
            a += s[k, i, 0] * q[i, 0] + s[k, i, 1] * q[i, 1]
    for j in range(m):  # each pass updates q and takes the next pair's product with it
        k = order[j]
        a *= rho[k]
        alphas[k] = a
        nxt = order[j + 1] if j + 1 < m else -1
        b = 0.0
        for i in range(n):
            q0 = q[i, 0] - a * y[k, i, 0]
            q1 = q[i, 1] - a * y[k, i, 1]
            q[i, 0], q[i, 1] = q0, q1
            if nxt >= 0:
                b += s[nxt, i, 0] * q0 + s[nxt, i, 1] * q1
        a = b
    for k in range(free.shape[0]):
        rhs[k, 0] = q[free[k], 0]
        rhs[k, 1] = q[free[k], 1]
    return alphas


@njit(cache=True, fastmath=False)
def lbfgs_second_loop(x, free, gamma, s, y, rho, alphas, order, g):  # pragma: no cover
    """The second loop from ``r = gamma K^-1 q`` (``x (f, 2)``: the preconditioner's
    solution on the ``free`` rows, any strides; the other rows 0): for the pairs in
    ``order`` (oldest first), ``b = rho_k y_k.r``, ``r += (a_k - b) s_k``. Returns the
    direction ``d = -r (n, 2)`` and the slope ``g.d``."""
    n = g.shape[0]
    r = np.zeros((n, 2))
    for k in range(free.shape[0]):
        r[free[k], 0] = gamma * x[k, 0]
        r[free[k], 1] = gamma * x[k, 1]
    m = order.shape[0]
    dot = 0.0
    if m:
        k = order[0]
        for i in range(n):
            dot += y[k, i, 0] * r[i, 0] + y[k, i, 1] * r[i, 1]
    slope = 0.0
    for j in range(m):  # each pass updates r and takes the next pair's product with it
        k = order[j]
        b = alphas[k] - rho[k] * dot
        nxt = order[j + 1] if j + 1 < m else -1
        dot = 0.0
        for i in range(n):
            r0 = r[i, 0] + b * s[k, i, 0]
            r1 = r[i, 1] + b * s[k, i, 1]
            if nxt >= 0:
                r[i, 0], r[i, 1] = r0, r1
                dot += y[nxt, i, 0] * r0 + y[nxt, i, 1] * r1
            else:  # the last pass negates and takes the slope
                r[i, 0], r[i, 1] = -r0, -r1
                slope += g[i, 0] * -r0 + g[i, 1] * -r1
    if not m:
        for i in range(n):
            r[i, 0] = -r[i, 0]
            r[i, 1] = -r[i, 1]
            slope += g[i, 0] * r[i, 0] + g[i, 1] * r[i, 1]
    return r, slope


@njit(cache=True, fastmath=False)
def lbfgs_pair(new, uv, new_g, g, s, y, slot, indptr, indices, data):  # pragma: no cover
    """Writes the step ``s[slot] = new - uv`` and the gradient change ``y[slot] = new_g -
    g`` (all (n, 2)); returns ``s.y``, ``y.y`` and ``s.K s`` (``K``: an (n, n) CSR
    matrix ``indptr, indices, data``)."""
    n = uv.shape[0]
    sy = 0.0
    yy = 0.0
    for i in range(n):
        s0 = new[i, 0] - uv[i, 0]
        s1 = new[i, 1] - uv[i, 1]
        y0 = new_g[i, 0] - g[i, 0]
        y1 = new_g[i, 1] - g[i, 1]
        s[slot, i, 0], s[slot, i, 1] = s0, s1
        y[slot, i, 0], y[slot, i, 1] = y0, y1
        sy += s0 * y0 + s1 * y1
        yy += y0 * y0 + y1 * y1
    sks = 0.0
    for i in range(n):
        k0 = 0.0
        k1 = 0.0
        for p in range(indptr[i], indptr[i + 1]):
            j = indices[p]
            k0 += data[p] * s[slot, j, 0]
            k1 += data[p] * s[slot, j, 1]
        sks += s[slot, i, 0] * k0 + s[slot, i, 1] * k1
    return sy, yy, sks


@njit(cache=True, fastmath=False)
def ldl_solve(lp, li, lx, perm, b, x):  # pragma: no cover
    """Overwrites ``b (f, 2)`` (any strides) with ``A^-1 b`` from CHOLMOD's simplicial LDL'
    factor of ``P A P'`` (``lp, li, lx``: packed CSC columns of ``L``, each led by its
    diagonal, which holds ``D``; ``perm (f,)``: ``P``, row ``k`` of ``P b`` being
    ``b[perm[k]]``; the index arrays unsigned (uint32 as
    :meth:`~flatten_core.solve.Factorization.simplicial_factor` gives them), so that no
    index takes numba's test for a negative one; ``x (f, 2)``: scratch). The operations
    are CHOLMOD's own (``cholmod_solve`` with two right-hand sides: ``ldl_lsolve_2`` then
    ``ldl_dltsolve_2``, columns taken one, two or three at a time where they chain as a
    supernode), in its order, so the result is the library's to the bit."""
    one, two, three = np.uint64(1), np.uint64(2), np.uint64(3)
    n = lp.shape[0] - 1
    for k in range(n):
        x[k, 0] = b[perm[k], 0]
        x[k, 1] = b[perm[k], 1]
    j = np.uint64(0)
    end = np.uint64(n)
    while j < end:  # L y = P b, L unit lower triangular
        p = lp[j]
        lnz = lp[j + one] - p
        pend = p + lnz
        if (lnz < three + one or lnz != lp[j + two] - lp[j + one] + one
                or li[p + one] != j + one):
            y0, y1 = x[j, 0], x[j, 1]
            for q in range(p + one, pend):
                i = li[q]
                x[i, 0] -= lx[q] * y0
                x[i, 1] -= lx[q] * y1
            j += one
        elif lnz != lp[j + three] - lp[j + two] + two or li[p + two] != j + two:
            q = lp[j + one]
            y00, y01 = x[j, 0], x[j, 1]
            y10 = x[j + one, 0] - lx[p + one] * y00
            y11 = x[j + one, 1] - lx[p + one] * y01
            x[j + one, 0], x[j + one, 1] = y10, y11
            q += one
            for k in range(p + two, pend):
                i = li[k]
                x[i, 0] -= lx[k] * y00 + lx[q] * y10
                x[i, 1] -= lx[k] * y01 + lx[q] * y11
                q += one
            j += two
        else:
            q, r = lp[j + one], lp[j + two]
            y00, y01 = x[j, 0], x[j, 1]
            y10 = x[j + one, 0] - lx[p + one] * y00
            y11 = x[j + one, 1] - lx[p + one] * y01
            y20 = x[j + two, 0] - lx[p + two] * y00 - lx[q + one] * y10
            y21 = x[j + two, 1] - lx[p + two] * y01 - lx[q + one] * y11
            x[j + one, 0], x[j + one, 1] = y10, y11
            x[j + two, 0], x[j + two, 1] = y20, y21
            q += two
            r += one
            for k in range(p + three, pend):
                i = li[k]
                x[i, 0] -= lx[k] * y00 + lx[q] * y10 + lx[r] * y20
                x[i, 1] -= lx[k] * y01 + lx[q] * y11 + lx[r] * y21
                q += one
                r += one
            j += three
    j = end
    while j > 0:  # D L' z = y, from the last column (``j`` one past it)
        c = j - one
        p = lp[c]
        lnz = lp[j] - p
        pend = p + lnz
        if c < three + one or lnz != lp[c] - lp[c - one] - one or li[lp[c - one] + one] != c:
            d = lx[p]
            y0, y1 = x[c, 0] / d, x[c, 1] / d
            for q in range(p + one, pend):
                i = li[q]
                y0 -= lx[q] * x[i, 0]
                y1 -= lx[q] * x[i, 1]
            x[c, 0], x[c, 1] = y0, y1
            j -= one
        elif lnz + two != lp[c - one] - lp[c - two] or li[lp[c - two] + two] != c:
            q = lp[c - one]
            d0, d1 = lx[p], lx[q]
            t = lx[q + one]
            y00, y01 = x[c, 0] / d0, x[c, 1] / d0
            y10, y11 = x[c - one, 0] / d1, x[c - one, 1] / d1
            q += two
            for k in range(p + one, pend):
                i = li[k]
                y00 -= lx[k] * x[i, 0]
                y01 -= lx[k] * x[i, 1]
                y10 -= lx[q] * x[i, 0]
                y11 -= lx[q] * x[i, 1]
                q += one
            y10 -= t * y00
            y11 -= t * y01
            x[c, 0], x[c, 1] = y00, y01
            x[c - one, 0], x[c - one, 1] = y10, y11
            j -= two
        else:
            q, r = lp[c - one], lp[c - two]
            d0, d1, d2 = lx[p], lx[q], lx[r]
            t0, t1, t2 = lx[q + one], lx[r + one], lx[r + two]
            y00, y01 = x[c, 0] / d0, x[c, 1] / d0
            y10, y11 = x[c - one, 0] / d1, x[c - one, 1] / d1
            y20, y21 = x[c - two, 0] / d2, x[c - two, 1] / d2
            q += two
            r += three
            for k in range(p + one, pend):
                i = li[k]
                y00 -= lx[k] * x[i, 0]
                y01 -= lx[k] * x[i, 1]
                y10 -= lx[q] * x[i, 0]
                y11 -= lx[q] * x[i, 1]
                y20 -= lx[r] * x[i, 0]
                y21 -= lx[r] * x[i, 1]
                q += one
                r += one
            y10 -= t0 * y00
            y11 -= t0 * y01
            y20 -= t2 * y00 + t1 * y10
            y21 -= t2 * y01 + t1 * y11
            x[c, 0], x[c, 1] = y00, y01
            x[c - one, 0], x[c - one, 1] = y10, y11
            x[c - two, 0], x[c - two, 1] = y20, y21
            j -= three
    for k in range(n):
        b[perm[k], 0] = x[k, 0]
        b[perm[k], 1] = x[k, 1]


#: The slots of :func:`polish_stage`'s ``state`` (floats): the objective's value at the
#: current map, the least step taken, the best iterate's E_S + E_C, the start's E_S and
#: E_C, the first step's scale, the flip bound's horizon and the step's share of it,
#: the stop rule's threshold (``WINDOW * tolerance``), the polish's ``keep == "last"``
#: (1.0 or 0.0), the memory's curvature threshold and the Armijo trials; and of its
#: ``counts`` (ints): the stage's values so far (the last ``window + 1`` in ``history``),
#: the pairs in use (``ring``'s first ones, oldest first) and the ring's spare slot.
(S_VALUE, S_MIN_STEP, S_BEST, S_START_ES, S_START_EC, S_SCALE, S_BELOW, S_SAFETY,
 S_WINDOW_TOLERANCE, S_KEEP_LAST, S_CURVATURE, S_TRIALS) = range(12)
C_HISTORY, C_PAIRS, C_SPARE = range(3)
#: :func:`polish_stage`'s outcomes: its iterations all run, the stop rule met (or a zero
#: gradient: the stage is over either way), no step found (``flip_guard``).
RAN, CONVERGED, NO_STEP = range(3)


@njit(cache=True, fastmath=False)
def polish_stage(uv, g, best, state, counts, s, y, rho, sks, ring, history, energies,
                 window, faces, guarded, areas, edges, rest, mult, params, parts, elen,
                 eroot, farea, froot, ecoef, fcoef, free, rhs, scratch, lp, li, lx, perm,
                 kp, ki, kx, iterations):  # pragma: no cover
    """Up to ``iterations`` iterations of one stage of :func:`.metric.polish` from ``uv``
    and its gradient ``g`` (both (n, 2)), when every energy is the kernels' (no scaffold,
    no further term, no ``admissible``): the L-BFGS direction with the spring Laplacian
    (:func:`ldl_solve` on its factor ``lp, li, lx, perm``, the free rows ``free``; ``kp,
    ki, kx``: the whole Laplacian, CSR; these, ``faces`` and ``edges`` with uint32
    indices, as :func:`ldl_solve` takes them) as initial inverse Hessian, the flip-free
    bound, :func:`line_search`, the pair update, the best iterate and the stop rule over the last
    ``window`` values, each as the Python loop does it and in its order (but for the
    slope of a first step, summed here in order where the loop's einsum sums in blocks:
    it enters only the Armijo test, whose outcome its last bit has not changed on any
    mesh tried). The stage's state
    lives in the arguments (``state``, ``counts``: see ``S_*``, ``C_*``; ``s, y (slots, n,
    2)``, ``rho, sks (slots,)``, ``ring (slots,)``; ``history (window + 1,)``: the
    stage's last values, a ring, the start's first), so a stage run in several calls ends
    as in one. Writes each iterate's
    exact E_S + E_C to ``energies``; returns ``(uv, g, best, done, outcome)`` (the current
    map, its gradient, the best iterate, the iterations run, one of ``RAN, CONVERGED,
    NO_STEP``)."""
    slots = s.shape[0]
    area, length = params[P_AREA], params[P_LENGTH]
    done = 0
    while done < iterations:
        m = counts[C_PAIRS]
        oldest = ring[:m].copy()
        newest = oldest[::-1].copy()
        alphas = lbfgs_first_loop(g, s, y, rho, newest, free, rhs)
        ldl_solve(lp, li, lx, perm, rhs, scratch)
        gamma = 1.0
        if m:  # H0 = gamma K^-1, gamma = s.Ks / s.y of the newest pair
            gamma = sks[ring[m - 1]] * rho[ring[m - 1]]
        d, slope = lbfgs_second_loop(rhs, free, gamma, s, y, rho, alphas, oldest, g)
        if m == 0 or slope >= 0:  # first step, or memory lost descent: scaled K^-1 g
            if m:
                counts[C_PAIRS] = 0
                counts[C_SPARE] = 0
                oldest = ring[:0].copy()
                alphas = lbfgs_first_loop(g, s, y, rho, oldest, free, rhs)
                ldl_solve(lp, li, lx, perm, rhs, scratch)
                d, slope = lbfgs_second_loop(rhs, free, 1.0, s, y, rho, alphas, oldest, g)
            top = 0.0
            for i in range(d.shape[0]):
                top = max(top, abs(d[i, 0]), abs(d[i, 1]))
            if 2.2250738585072014e-308 > top:
                top = 2.2250738585072014e-308
            f = state[S_SCALE] / top
            slope = 0.0
            for i in range(d.shape[0]):
                d[i, 0] *= f
                d[i, 1] *= f
                slope += g[i, 0] * d[i, 0] + g[i, 1] * d[i, 1]
        if slope >= 0:  # zero gradient
            return uv, g, best, done, CONVERGED
        bound = flip_free_bound(uv, d, faces, guarded, state[S_BELOW])
        t = state[S_SAFETY] * bound
        if not t < 1.0:
            t = 1.0
        new, t, found, new_g, es, ec, bar, xes, xec, sbar, _ = line_search(
            uv, d, t, slope, state[S_VALUE], faces, guarded, areas, edges, rest, mult,
            params, int(state[S_TRIALS]), parts, elen, eroot, farea, froot, ecoef, fcoef)
        if not found:
            return uv, g, best, done, NO_STEP
        value = _objective(es, ec, bar, sbar, params)
        done += 1
        if t < state[S_MIN_STEP]:
            state[S_MIN_STEP] = t
        slot = counts[C_SPARE]  # the pair, kept when its curvature is positive enough
        sy, yy, ks = lbfgs_pair(new, uv, new_g, g, s, y, slot, kp, ki, kx)
        if sy > state[S_CURVATURE] * yy:
            rho[slot], sks[slot] = 1.0 / sy, ks
            m = counts[C_PAIRS]
            ring[m] = slot
            m += 1
            if m > slots - 1:  # full: the oldest slot becomes the spare
                counts[C_SPARE] = ring[0]
                for k in range(m - 1):
                    ring[k] = ring[k + 1]
                m -= 1
            else:
                counts[C_SPARE] = m
            counts[C_PAIRS] = m
        uv, g = new, new_g
        state[S_VALUE] = value
        h = counts[C_HISTORY]  # (the ring holds the last window + 1 values)
        history[h % (window + 1)] = value
        counts[C_HISTORY] = h + 1
        xs, xc = xes / area, xec / length
        energies[done - 1] = xs + xc
        if state[S_KEEP_LAST] != 0.0 or (xs + xc < state[S_BEST] and xs <= state[S_START_ES]
                                         and xc <= state[S_START_EC]):
            best = uv
            state[S_BEST] = xs + xc
        if h + 1 > window:
            old = history[(h - window) % (window + 1)]
            floor = 2.2250738585072014e-308
            if (old - value) / (floor if floor > old else old) < state[S_WINDOW_TOLERANCE]:
                return uv, g, best, done, CONVERGED
    return uv, g, best, done, RAN


@njit(cache=True, fastmath=False, inline="always")
def _jacobian(uv, faces, grads, t):  # pragma: no cover
    """Face ``t``'s Jacobian ``J_t = sum_k uv[faces[t, k]] g_tk^T`` as ``(J00, J01, J10,
    J11)`` (``grads (m, 3, 2)``: the hat-function gradients)."""
    j00 = 0.0
    j01 = 0.0
    j10 = 0.0
    j11 = 0.0
    for k in range(3):
        v = faces[t, k]
        gx, gy = grads[t, k, 0], grads[t, k, 1]
        j00 += uv[v, 0] * gx
        j01 += uv[v, 0] * gy
        j10 += uv[v, 1] * gx
        j11 += uv[v, 1] * gy
    return j00, j01, j10, j11


@njit(cache=True, fastmath=False)
def jacobians(uv, faces, grads):  # pragma: no cover
    """(m, 2, 2) Jacobians of the map ``uv (n, 2)`` on each face (:func:`_jacobian`)."""
    m = faces.shape[0]
    out = np.zeros((m, 2, 2))
    for t in range(m):
        out[t, 0, 0], out[t, 0, 1], out[t, 1, 0], out[t, 1, 1] = _jacobian(uv, faces, grads, t)
    return out


@njit(cache=True, fastmath=False)
def symmetric_dirichlet_energy(uv, faces, grads, areas):  # pragma: no cover
    """``sum_t A_t (s1^2 + s2^2 + s1^-2 + s2^-2 - 4)`` over the singular values of the
    faces' Jacobians (signed closed form, as the release's ``_svd2``); ``inf`` as soon as a
    face is inverted or collapsed (``s2 <= 0``). Un-normalised (divide by the area)."""
    m = faces.shape[0]
    total = 0.0
    for t in range(m):
        j00, j01, j10, j11 = _jacobian(uv, faces, grads, t)
        q = math.hypot(0.5 * (j00 + j11), 0.5 * (j10 - j01))
        r = math.hypot(0.5 * (j00 - j11), 0.5 * (j10 + j01))
        s1, s2 = q + r, q - r
        if s2 <= 0:
            return np.inf
        total += areas[t] * ((s1 * s1 + s1 ** -2.0) + (s2 * s2 + s2 ** -2.0) - 4.0)
    return total


@njit(cache=True, fastmath=False)
def corner_products(grads):  # pragma: no cover
    """``(m, 9)``: each face's ``g_k . g_l`` at ``3 k + l`` (``grads (m, 3, 2)``: the
    hat-function gradients), as ``np.einsum("mid,mjd->mij")`` sums them (``x_0 y_0``,
    then ``+ x_1 y_1``)."""
    m = grads.shape[0]
    out = np.zeros((m, 9))
    for t in range(m):
        for k in range(3):
            for q in range(3):
                out[t, 3 * k + q] = (grads[t, k, 0] * grads[t, q, 0]
                                     + grads[t, k, 1] * grads[t, q, 1])
    return out


@njit(cache=True, fastmath=False)
def slim_proxy(uv, faces, grads, areas, gg, inv, nnz, max_weight):  # pragma: no cover
    """SLIM's proxy at ``uv`` assembled in one pass over the faces (the formulas of
    :func:`.symmetric_dirichlet.slim_terms`): ``vals (3 nnz,)``, the uu, uv and vv blocks'
    values on the n x n pattern (``inv (9 m,)``: each face's corner pair's entry in it,
    ``gg (m, 9)`` its ``g_k . g_l``), and ``rhs (n, 2)``, every vertex's right-hand side."""
    m = faces.shape[0]
    vals = np.zeros(3 * nnz)
    rhs = np.zeros((uv.shape[0], 2))
    for t in range(m):
        j00, j01, j10, j11 = _jacobian(uv, faces, grads, t)
        e, f = 0.5 * (j00 + j11), 0.5 * (j00 - j11)
        g, h = 0.5 * (j10 + j01), 0.5 * (j10 - j01)
        q, r = math.hypot(e, h), math.hypot(f, g)
        s1, s2 = max(q + r, 1e-8), max(q - r, 1e-8)
        w1 = min((s1 + 1.0) * (s1 * s1 + 1.0) / (s1 * s1 * s1), max_weight)
        w2 = min((s2 + 1.0) * (s2 * s2 + 1.0) / (s2 * s2 * s2), max_weight)
        # U = Rot(phi), 2 phi = atan2(g, f) + atan2(h, e); R = Rot(atan2(h, e)): their
        # cosines and sines from the four parts, without the angles
        c2, sn2 = 1.0, 0.0
        if q > 0.0 and r > 0.0:
            c2, sn2 = (f * e - g * h) / (r * q), (g * e + f * h) / (r * q)
        rc, rs = 1.0, 0.0
        if q > 0.0:
            rc, rs = e / q, h / q
        a = areas[t]
        mean, half = 0.5 * (w1 + w2), 0.5 * (w1 - w2)
        a00 = a * (mean + half * c2)
        a01 = a * (half * sn2)
        a11 = a * (mean - half * c2)
        m00, m01 = a00 * rc + a01 * rs, -a00 * rs + a01 * rc
        m10, m11 = a01 * rc + a11 * rs, -a01 * rs + a11 * rc
        for k in range(3):
            v = faces[t, k]
            gx, gy = grads[t, k, 0], grads[t, k, 1]
            rhs[v, 0] += m00 * gx + m01 * gy
            rhs[v, 1] += m10 * gx + m11 * gy
        for kl in range(9):
            i = inv[9 * t + kl]
            x = gg[t, kl]
            vals[i] += a00 * x
            vals[nnz + i] += a01 * x
            vals[2 * nnz + i] += a11 * x
    return vals, rhs


@njit(cache=True, fastmath=False)
def spring_terms(uv, edges, lengths, w):  # pragma: no cover
    """One pass over the edges of :class:`.local_global.SpringRelease`: the energy's sum
    ``sum_e w_e (|d_e| - l_e)^2`` (un-normalised) and the global step's right-hand side
    ``(n, 2)``: each edge's ``w_e l_e d_e / |d_e|`` added at its first vertex and taken at
    its second (a collapsed edge keeps the direction +x)."""
    rhs = np.zeros((uv.shape[0], 2))
    total = 0.0
    for e in range(edges.shape[0]):
        a, b = edges[e, 0], edges[e, 1]
        dx, dy = uv[a, 0] - uv[b, 0], uv[a, 1] - uv[b, 1]
        n = math.sqrt(dx * dx + dy * dy)
        s = n - lengths[e]
        total += w[e] * s * s
        ux, uy = 1.0, 0.0
        if n > 0.0:
            ux, uy = dx / n, dy / n
        c = w[e] * lengths[e]
        rhs[a, 0] += c * ux
        rhs[a, 1] += c * uy
        rhs[b, 0] -= c * ux
        rhs[b, 1] -= c * uy
    return total, rhs


@njit(cache=True, fastmath=False)
def step_bound(uv, new, faces, guarded, below):  # pragma: no cover
    """:func:`flip_free_bound` of the step from ``uv`` to ``new`` (both (n, 2)) with the
    step's edges taken as ``new``'s minus ``uv``'s (not the difference's): the local/
    global releases' bound (:meth:`.local_global.LocalGlobalRelease.step`), to the bit
    its numpy form (:func:`.flip_guard.first_root` of :func:`.flip_guard.area_coefficients`)."""
    best = math.inf
    finite = math.isfinite(below)
    for t in range(faces.shape[0]):
        if not guarded[t]:
            continue
        i0, i1, i2 = faces[t, 0], faces[t, 1], faces[t, 2]
        a1x, a1y = uv[i1, 0] - uv[i0, 0], uv[i1, 1] - uv[i0, 1]
        a2x, a2y = uv[i2, 0] - uv[i0, 0], uv[i2, 1] - uv[i0, 1]
        b1x = (new[i1, 0] - new[i0, 0]) - a1x
        b1y = (new[i1, 1] - new[i0, 1]) - a1y
        b2x = (new[i2, 0] - new[i0, 0]) - a2x
        b2y = (new[i2, 1] - new[i0, 1]) - a2y
        c0 = a1x * a2y - a1y * a2x
        c1 = a1x * b2y - a1y * b2x + b1x * a2y - b1y * a2x
        c2 = b1x * b2y - b1y * b2x
        if finite and not c0 + below * min(c1, 0.0) + below * below * min(c2, 0.0) <= 0:
            continue
        best = _first_root(c0, c1, c2, best, True)
    return best


_WARM = False


def warm() -> None:
    """Compile (or load from the disk cache) every kernel on a one-face map, so that a
    timed release does not pay for it; once per process (later calls return at once)."""
    global _WARM
    if _WARM:
        return
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    faces = np.array([[0, 1, 2]], dtype=np.int64)
    areas = np.array([0.5])
    lengths = np.ones((1, 3))
    guarded = np.ones(1, dtype=np.bool_)
    edges = np.array([[0, 1], [1, 2], [0, 2]], dtype=np.int64)
    metric_sums(uv, faces, areas, edges, lengths[0], lengths[0], 1e-3, 0.2, 1.0)
    work = (np.ones(3), np.ones(3), np.ones(1), np.ones(1), np.ones(3), np.ones(1))
    trial_sums(uv, uv, 0.5, faces, guarded, areas, edges, lengths[0], lengths[0], 1e-3, 0.2,
               1.0, *work[:4])
    for sums in (True, False):
        metric_sums_gradient(uv, faces, areas, edges, lengths[0], lengths[0],
                             np.ones(P_ARMIJO + 1), sums, np.zeros((3, 3, 2)), *work)
    metric_gradient_kept(uv, faces, areas, edges, lengths[0], lengths[0],
                         np.ones(P_ARMIJO + 1), np.zeros((3, 3, 2)), *work)
    line_search(uv, uv, 1.0, -1.0, 1.0, faces, guarded, areas, edges, lengths[0], lengths[0],
                np.ones(P_ARMIJO + 1), 2, np.zeros((3, 3, 2)), *work)
    flip_free_bound(uv, uv, faces, guarded, 1.25)
    step_bound(uv, uv, faces, guarded, 1.25)
    all_positive(uv, faces, guarded)
    pairs = np.zeros((2, 3, 2))
    order = np.array([1, 0], dtype=np.int64)
    free = np.arange(1, 3)
    x = np.zeros((3, 2), order="F")[1:]
    alphas = lbfgs_first_loop(uv, pairs, pairs, np.ones(2), order, free, x)
    lbfgs_second_loop(x, free, 1.0, pairs, pairs, np.ones(2), alphas, order, uv)
    lbfgs_second_loop(np.zeros((2, 2)), free, 1.0, pairs, pairs, np.ones(2), alphas, order, uv)
    lbfgs_first_loop(uv, pairs, pairs, np.ones(2), order, free, np.zeros((2, 2)))
    # (the Python polish's, taken with holes or a scaffold: its right-hand side a whole
    # Fortran-ordered buffer when nothing is pinned, the Laplacian's indices scipy's int32)
    whole = np.zeros((2, 2), order="F")
    alphas = lbfgs_first_loop(uv, pairs, pairs, np.ones(2), order, free, whole)
    lbfgs_second_loop(whole, free, 1.0, pairs, pairs, np.ones(2), alphas, order, uv)
    lbfgs_pair(uv, uv, uv, uv, pairs, pairs, 0, np.arange(4, dtype=np.int32),
               np.arange(3, dtype=np.int32), np.ones(3))
    # (the spring factor of a path 0 - 1 - 2 with vertex 0 held and its Laplacian, the
    # indices unsigned as :meth:`.metric.MetricRelease._compiled_solve` gives them)
    lp, li = np.array([0, 2, 3], dtype=np.uint32), np.array([0, 1, 1], dtype=np.uint32)
    lx, perm = np.array([2.0, -0.5, 0.5]), np.arange(2, dtype=np.uint32)
    ldl_solve(lp, li, lx, perm, np.ones((2, 2)), np.zeros((2, 2)))
    kp = np.array([0, 2, 5, 7], dtype=np.uint32)
    ki = np.array([0, 1, 0, 1, 2, 1, 2], dtype=np.uint32)
    kx = np.array([1.0, -1.0, -1.0, 2.0, -1.0, -1.0, 1.0])
    state = np.zeros(S_TRIALS + 1)
    state[S_MIN_STEP] = state[S_BEST] = state[S_START_ES] = state[S_START_EC] = 1.0
    state[S_TRIALS] = 2.0
    polish_stage(uv, uv.copy(), uv, state, np.array([1, 0, 0]), np.zeros((3, 3, 2)),
                 np.zeros((3, 3, 2)), np.zeros(3), np.zeros(3), np.zeros(3, dtype=np.int64),
                 np.zeros(11), np.zeros(1), 10, faces.astype(np.uint32), guarded, areas,
                 edges.astype(np.uint32), lengths[0],
                 lengths[0], np.ones(P_ARMIJO + 1), np.zeros((3, 3, 2)), *work, free,
                 np.zeros((2, 2)), np.zeros((2, 2)), lp, li, lx, perm, kp, ki, kx, 1)
    grads = np.zeros((1, 3, 2))
    jacobians(uv, faces, grads)
    symmetric_dirichlet_energy(uv, faces, grads, areas)
    spring_terms(uv, np.array([[0, 1]], dtype=np.int64), np.ones(1), np.ones(1))
    _spring_warm(uv, faces, guarded, edges, lp, li, lx, perm, kp, ki, kx)
    boundary_crossing(uv, np.arange(3), np.array([1, 2, 0]))
    slim_proxy(uv, faces, grads + 1.0, areas, np.ones((1, 9)), np.zeros(9, dtype=np.intp), 1,
               1e16)
    corner_products(grads + 1.0)
    from flatten_core._assembly import (
        annulus_strip,
        corner_pattern,
        cotangent_pair_arrays,
        frames_and_gradients,
        laplacian_layout,
        pinned_block_layout,
        rim_arrays,
        split_free_arrays,
        symmetric_csr_arrays,
        vertex_stretch_arrays,
        virtual_edge_pairs,
    )

    # (the mesh's arrays writable, or read-only as a Mesh's)
    shown = np.eye(3)
    shown.setflags(write=False)
    held = faces.copy()
    held.setflags(write=False)
    for points in (np.eye(3), shown):
        for f in (faces, held):
            cotangent_pair_arrays(points, f)
            frames_and_gradients(points, f)
            vertex_stretch_arrays(points, f, uv, np.ones(1), areas)

    symmetric_csr_arrays(np.array([0], dtype=np.int32), np.array([1], dtype=np.int32),
                         np.ones(1), np.ones(2))
    for f in (faces, held):
        virtual_edge_pairs(f, 2)
    ptr, cols = np.array([0, 1, 2], dtype=np.int64), np.array([1, 0], dtype=np.int64)
    laplacian_layout(ptr, cols, np.zeros(3, dtype=np.int64), np.zeros(4, dtype=np.int64),
                     np.zeros(2, dtype=np.int64), np.zeros(2, dtype=np.int64))
    rows, cols, _ = corner_pattern(faces, 3)
    pinned_block_layout(rows, cols, 3, 0)
    # (the types of :class:`.maps.patch_system.PatchSystem`'s arrays)
    strip = annulus_strip(np.arange(3, dtype=np.int64), np.array([0.0, 2.0, 4.0]),
                          np.array([0.0, 2.1, 4.2]), 3)
    rim_arrays(strip, 3, 3, np.arange(0, 12, 3, dtype=np.int32), np.ones(6),
               np.arange(0, 6, 2, dtype=np.int64))
    # (a CSR matrix of symmetric_csr's: int32 indices)
    split_free_arrays(np.arange(4, dtype=np.int32), np.arange(3, dtype=np.int32), np.ones(3),
                      np.array([True, True, False]), np.arange(3), np.array([-1, -1, 0]))
    from flatten_core.mesh._geometry_kernels import (
        double_areas_kernel,
        signed_areas_kernel,
        squared_lengths_kernel,
        triangle_edge_lengths_kernel,
    )
    from flatten_core.mesh._topology_kernels import manifold_topology

    # (planar and 3D coordinate rows; the faces writable, or read-only as a Mesh's)
    for points in (uv, np.eye(3)):
        cols = np.ascontiguousarray(points.T)
        squared_lengths_kernel(cols, edges[:, 0].copy(), edges[:, 1].copy())
        for f in (faces, held):
            triangle_edge_lengths_kernel(cols, f)
    corners = [faces[:, c].copy() for c in range(3)]
    double_areas_kernel(np.eye(3), *corners)
    kept = uv.copy()
    kept.setflags(write=False)
    for points in (uv, kept):
        for f in (faces, held):
            signed_areas_kernel(points, f)

    one = np.zeros(3, dtype=np.int64)
    manifold_topology(faces, one + 1, np.arange(3), np.arange(3), 3)
    from . import multilevel  # (the cascade's hierarchy)

    multilevel.warm()
    # (the symmetric Dirichlet opening's factorisation, on K = [[2, -1], [-1, 2]] in its
    # arrays' types: scipy's int32 pattern, int64 layout)
    indptr, indices = np.array([0, 2, 4], dtype=np.int32), np.array([0, 1, 0, 1], np.int32)
    take, two = np.arange(4, dtype=np.int64), np.arange(2, dtype=np.int64)
    lp, li, vals = np.array([0, 2, 3], dtype=np.int64), np.array([0, 1, 1]), np.ones(4)
    vals[1:3] = -0.5
    layout = ldl_layout(indptr, indices, take, two, lp, li)
    # (the layout unsigned, the factor's arrays as simplicial_arrays hands them: uint32)
    unsigned = [a.astype(np.uint64) for a in layout]
    lp, li, two = (a.astype(np.uint32) for a in (lp, li, two))
    lx, b = np.zeros(3), np.ones(2)
    ldl_refactor(vals, *unsigned, lp, li, lx, np.zeros(2))
    ldl_solve1(lp, li, lx, two, b, np.zeros(2), np.zeros(2))
    csr_residual(indptr, indices, vals, take, b, b, np.zeros(2))
    _WARM = True


# --- the symmetric Dirichlet opening's own factorisation (small systems) -------------------
# CHOLMOD factorises SLIM's proxy simplicially below a few thousand unknowns (its own choice:
# few flops per entry). The kernels below redo that numeric factorisation on the analysis of
# the first one, CHOLMOD's operations in its order (``cholmod_rowfac`` on ``triu(P K P')``),
# and solve with it as ``cholmod_solve`` does with one right-hand side: the same bits,
# without the matrix's conversions, CHOLMOD's transposes and a Python call per part.


@njit(cache=True, fastmath=False)
def ldl_layout(indptr, indices, take, perm, lp, li):  # pragma: no cover
    """The analysis a compiled refactorisation of the symmetric ``K`` (``indptr, indices``:
    its CSR pattern, sorted; ``take``: ``K.data = vals[take]``) needs, from CHOLMOD's
    simplicial factor (``perm (N,)``: ``P``, ``lp, li``: the packed pattern of ``L``).

    Returns ``triu(P K P')`` column by column (``sp (N + 1,)``, ``si``) with the entry of
    ``vals`` each holds (``src``), built from K's lower triangle (the copy CHOLMOD keeps)
    as ``cholmod_ptranspose`` builds it, so in its order (within a column not sorted);
    and each row's pattern of ``L`` in the order ``cholmod_rowfac`` visits it (``rp (N +
    1,)``, ``ri``: the columns ``i`` of row ``k``'s entries, found as it finds them, up
    the elimination tree from each entry of that column in turn; ``rpos``: the place of
    each entry in ``lx``): the same in every refactorisation, so found once, here."""
    n = indptr.shape[0] - 1
    iperm = np.zeros(n, dtype=np.int64)
    for k in range(n):
        iperm[perm[k]] = k
    sp = np.zeros(n + 1, dtype=np.int64)
    for r in range(n):  # (CSC column r of the lower triangle: CSR row r from its diagonal)
        for p in range(indptr[r], indptr[r + 1]):
            if indices[p] >= r:
                sp[max(iperm[r], iperm[indices[p]]) + 1] += 1
    for k in range(n):
        sp[k + 1] += sp[k]
    si, src = np.zeros(sp[n], np.int64), np.zeros(sp[n], np.int64)
    fill = sp[:n].copy()
    for j in range(n):
        old = perm[j]
        for p in range(indptr[old], indptr[old + 1]):
            if indices[p] >= old:
                i = iperm[indices[p]]
                col, row = (i, j) if i > j else (j, i)
                si[fill[col]], src[fill[col]] = row, take[p]
                fill[col] += 1
    parent = np.full(n, -1, dtype=np.int64)  # (the first entry below each diagonal)
    for j in range(n):
        if lp[j + 1] - lp[j] > 1:
            parent[j] = li[lp[j] + 1]
    # each row's subtree (cholmod_rowfac's SUBTREE: the path up the tree from each entry of
    # the column, pushed below the ones found before)
    rp = np.zeros(n + 1, dtype=np.int64)
    ri, rpos = np.zeros(lp[n] - n, np.int64), np.zeros(lp[n] - n, np.int64)
    flag = np.full(n, -1, dtype=np.int64)
    stack = np.zeros(n, dtype=np.int64)
    count = np.ones(n, dtype=np.int64)
    for k in range(n):
        top = n
        flag[k] = k
        for p in range(sp[k], sp[k + 1]):
            i = si[p]
            length = 0
            while i < k and i != -1 and flag[i] < k:
                stack[length] = i
                length += 1
                flag[i] = k
                i = parent[i]
            while length > 0:
                top -= 1
                length -= 1
                stack[top] = stack[length]
        q = rp[k]
        for s in range(top, n):
            i = stack[s]
            ri[q], rpos[q] = i, lp[i] + count[i]
            count[i] += 1
            q += 1
        rp[k + 1] = q
    return sp, si, src, rp, ri, rpos


@njit(cache=True, fastmath=False, error_model="numpy")
def ldl_refactor(vals, sp, si, src, rp, ri, rpos, lp, li, lx, w):  # pragma: no cover
    """CHOLMOD's simplicial LDL' numeric factorisation (``cholmod_rowfac``, row by row:
    the row's sparse triangular solve, then its entry of D) of ``triu(P K P')``
    (:func:`ldl_layout`'s, its values ``vals[src]``) into ``lx`` on the pattern ``lp,
    li``, each row's pattern the layout's (``rp, ri, rpos``); the layout's index arrays
    uint64, ``lp, li`` uint32 (:func:`ldl_solve`'s), ``w (N,)`` zero. False where
    CHOLMOD's factorisation or its positive-definiteness check
    (:meth:`~flatten_core.solve._CvxoptCholesky._numeric`: ``1 / D`` positive and finite)
    would fail."""
    one = np.uint64(1)
    n = np.uint64(sp.shape[0] - 1)
    k = np.uint64(0)
    while k < n:
        for p in range(sp[k], sp[k + one]):
            w[si[p]] = vals[src[p]]
        dk = w[k] + 0.0
        w[k] = 0.0
        for s in range(rp[k], rp[k + one]):
            i = ri[s]
            pend = rpos[s]
            y = w[i]
            w[i] = 0.0
            p = lp[i]
            di = lx[p]
            for q in range(p + one, pend):
                w[li[q]] -= lx[q] * y
            lki = y / di
            dk -= lki * y
            lx[pend] = lki
        lx[lp[k]] = dk
        inv = 1.0 / dk
        if not (inv > 0.0 and inv < math.inf):
            for j in range(n):
                w[j] = 0.0
            return False
        k += one
    return True


@njit(cache=True, fastmath=False, error_model="numpy")
def ldl_solve1(lp, li, lx, perm, b, x, y):  # pragma: no cover
    """``x (N,) = A^-1 b`` from CHOLMOD's simplicial LDL' factor (as :func:`ldl_solve`,
    whose operations these are with one right-hand side: ``ldl_lsolve_1`` then
    ``ldl_dltsolve_1``; its index arrays uint32 too); ``y (N,)`` scratch."""
    one, two, three, four = np.uint64(1), np.uint64(2), np.uint64(3), np.uint64(4)
    n = np.uint64(lp.shape[0] - 1)
    for k in range(n):
        y[k] = b[perm[k]]
    j = np.uint64(0)
    while j < n:  # L y = P b
        p = lp[j]
        lnz = lp[j + one] - p
        pend = p + lnz
        if lnz < four or lnz != lp[j + two] - lp[j + one] + one or li[p + one] != j + one:
            y0 = y[j]
            for q in range(p + one, pend):
                y[li[q]] -= lx[q] * y0
            j += one
        elif lnz != lp[j + three] - lp[j + two] + two or li[p + two] != j + two:
            q = lp[j + one]
            y0 = y[j]
            y1 = y[j + one] - lx[p + one] * y0
            y[j + one] = y1
            q += one
            for k in range(p + two, pend):
                y[li[k]] -= lx[k] * y0 + lx[q] * y1
                q += one
            j += two
        else:
            q, r = lp[j + one], lp[j + two]
            y0 = y[j]
            y1 = y[j + one] - lx[p + one] * y0
            y2 = y[j + two] - lx[p + two] * y0 - lx[q + one] * y1
            y[j + one] = y1
            y[j + two] = y2
            q += two
            r += one
            for k in range(p + three, pend):
                y[li[k]] -= lx[k] * y0 + lx[q] * y1 + lx[r] * y2
                q += one
                r += one
            j += three
    j = n
    while j > 0:  # D L' z = y, from the last column (``j`` one past it)
        c = j - one
        p = lp[c]
        lnz = lp[j] - p
        pend = p + lnz
        if c < four or lnz != lp[c] - lp[c - one] - one or li[lp[c - one] + one] != c:
            d = lx[p]
            y0 = y[c] / d
            for q in range(p + one, pend):
                y0 -= lx[q] * y[li[q]]
            y[c] = y0
            j -= one
        elif lnz + two != lp[c - one] - lp[c - two] or li[lp[c - two] + two] != c:
            q = lp[c - one]
            d0, d1 = lx[p], lx[q]
            t = lx[q + one]
            y0 = y[c] / d0
            y1 = y[c - one] / d1
            q += two
            for k in range(p + one, pend):
                i = li[k]
                y0 -= lx[k] * y[i]
                y1 -= lx[q] * y[i]
                q += one
            y1 -= t * y0
            y[c] = y0
            y[c - one] = y1
            j -= two
        else:
            q, r = lp[c - one], lp[c - two]
            d0, d1, d2 = lx[p], lx[q], lx[r]
            t0, t1, t2 = lx[q + one], lx[r + one], lx[r + two]
            y0 = y[c] / d0
            y1 = y[c - one] / d1
            y2 = y[c - two] / d2
            q += two
            r += three
            for k in range(p + one, pend):
                i = li[k]
                y0 -= lx[k] * y[i]
                y1 -= lx[q] * y[i]
                y2 -= lx[r] * y[i]
                q += one
                r += one
            y1 -= t0 * y0
            y2 -= t2 * y0 + t1 * y1
            y[c] = y0
            y[c - one] = y1
            y[c - two] = y2
            j -= three
    for k in range(n):
        x[perm[k]] = y[k]


@njit(cache=True, fastmath=False)
def csr_residual(indptr, indices, vals, take, b, x, r):  # pragma: no cover
    """``r = b - K x`` for the symmetric ``K`` of CSR pattern ``indptr, indices`` and values
    ``vals[take]``, summed as scipy's product of its CSC reading (``csc_matvec``: column
    by column), so that the residual check sees the bits it saw."""
    n = indptr.shape[0] - 1
    for i in range(n):
        r[i] = 0.0
    for j in range(n):
        xj = x[j]
        for p in range(indptr[j], indptr[j + 1]):
            r[indices[p]] += vals[take[p]] * xj
    for i in range(n):
        r[i] = b[i] - r[i]


#: :func:`spring_stage`'s outcomes beside ``RAN``: the stage ended on ``exact``,
#: ``tolerance`` or ``flip_guard``, or a solve's residual asks for the Python loop's
#: refinement (``REFINE``: the iteration not taken).
SPRING_EXACT, SPRING_TOLERANCE, SPRING_FLIP_GUARD, SPRING_REFINE = range(1, 5)


@njit(cache=True, fastmath=False)
def _spring_residual(b, x, free, pin, kp, ki, kx):  # pragma: no cover
    """``|b - K_ff x| / max(|b|, tiny)`` for ``b, x (f, 2)`` on the ``free`` rows of the
    (n, n) CSR Laplacian ``kp, ki, kx`` with vertex ``pin`` held (the only one)."""
    rr = 0.0
    bb = 0.0
    for k in range(free.shape[0]):
        v = free[k]
        r0, r1 = b[k, 0], b[k, 1]
        for p in range(kp[v], kp[v + 1]):
            j = ki[p]
            if j == pin:
                continue
            c = j - 1 if j > pin else j
            r0 -= kx[p] * x[c, 0]
            r1 -= kx[p] * x[c, 1]
        rr += r0 * r0 + r1 * r1
        bb += b[k, 0] * b[k, 0] + b[k, 1] * b[k, 1]
    scale = math.sqrt(bb)
    if 2.2250738585072014e-308 > scale:
        scale = 2.2250738585072014e-308
    return math.sqrt(rr) / scale


@njit(cache=True, fastmath=False)
def spring_stage(uv, rhs, last, min_step, iterations, tolerance, floor, faces, guarded,
                 edges, lengths, w, total, free, pin, k_fp, lp, li, lx, perm, kp, ki, kx,
                 residual_limit, below, safety, energies):  # pragma: no cover
    """Up to ``iterations`` flip-guarded spring iterations of :func:`.recipes.iterate`
    from ``uv (n, 2)`` (``rhs (n, 2)`` and ``last``: its global step's right-hand side
    and energy, :func:`spring_terms`'s), without an ``admissible`` or ``done`` test: the
    global step solved with the spring factor (:func:`ldl_solve` on ``lp, li, lx,
    perm``; ``free (f,)``, ``pin``, ``k_fp (f,)``: the free vertices, the held one and its
    column), :func:`step_bound`, the halvings to :func:`all_positive`, the energy and
    the stop rule, each as :meth:`.local_global.LocalGlobalRelease.step` and ``iterate``
    do it and in their order. A solve whose relative residual (``b - K_ff x`` on the CSR
    Laplacian ``kp, ki, kx``) is not below ``residual_limit`` ends the call before its
    iteration (``SPRING_REFINE``: the Python loop then refines it or raises). Writes the
    accepted iterates' energies to ``energies``; returns ``(uv, rhs, last, min_step,
    done, kept, outcome)``: the map, its right-hand side and energy, the least step, the
    iterations run (a rejected last one counted), the energies written and one of
    ``RAN`` or ``SPRING_*``."""
    n = uv.shape[0]
    f = free.shape[0]
    b = np.zeros((f, 2))
    given = np.zeros((f, 2))
    scratch = np.zeros((f, 2))
    done = 0
    kept = 0
    while done < iterations:
        p0, p1 = uv[pin, 0], uv[pin, 1]
        for k in range(f):
            v = free[k]
            b[k, 0] = rhs[v, 0] - k_fp[k] * p0
            b[k, 1] = rhs[v, 1] - k_fp[k] * p1
            given[k, 0], given[k, 1] = b[k, 0], b[k, 1]
        ldl_solve(lp, li, lx, perm, b, scratch)
        if not _spring_residual(given, b, free, pin, kp, ki, kx) < residual_limit:
            return uv, rhs, last, min_step, done, kept, SPRING_REFINE
        d = np.zeros((n, 2))
        new = np.zeros((n, 2))
        for i in range(n):  # d = u_global - u (the held vertex: u - u), new = u + d
            d[i, 0] = uv[i, 0] - uv[i, 0]
            d[i, 1] = uv[i, 1] - uv[i, 1]
        for k in range(f):
            v = free[k]
            d[v, 0] = b[k, 0] - uv[v, 0]
            d[v, 1] = b[k, 1] - uv[v, 1]
        for i in range(n):
            new[i, 0] = uv[i, 0] + d[i, 0]
            new[i, 1] = uv[i, 1] + d[i, 1]
        t = safety * step_bound(uv, new, faces, guarded, below)
        if not t < 1.0:
            t = 1.0
        found = False
        for _ in range(30):
            if t < 1.0:
                for i in range(n):
                    new[i, 0] = uv[i, 0] + t * d[i, 0]
                    new[i, 1] = uv[i, 1] + t * d[i, 1]
            if all_positive(new, faces, guarded):
                found = True
                break
            t *= 0.5
        done += 1
        if not found:  # (the map's own energy: no progress)
            return uv, rhs, last, min_step, done, kept, SPRING_FLIP_GUARD
        s, new_rhs = spring_terms(new, edges, lengths, w)
        e = s / total
        if t == 0.0 or e > last:  # no progress (round-off only)
            return (uv, rhs, last, min_step, done, kept,
                    SPRING_FLIP_GUARD if t < 1.0 else SPRING_TOLERANCE)
        if t < min_step:
            min_step = t
        floor_ = 2.2250738585072014e-308
        change = (last - e) / (floor_ if floor_ > last else last)
        uv, rhs, last = new, new_rhs, e
        energies[kept] = e
        kept += 1
        if e <= floor:
            return uv, rhs, last, min_step, done, kept, SPRING_EXACT
        if change < tolerance:
            return (uv, rhs, last, min_step, done, kept,
                    SPRING_TOLERANCE if t == 1.0 else SPRING_FLIP_GUARD)
    return uv, rhs, last, min_step, done, kept, RAN



def _spring_warm(uv, faces, guarded, edges, lp, li, lx, perm, kp, ki, kx) -> None:
    """Compile :func:`spring_stage` for :meth:`.local_global.SpringRelease.stage`'s
    argument types on :func:`warm`'s one-face map and path factor."""
    lengths = np.ones(len(edges))
    spring_stage(uv, np.zeros_like(uv), 1.0, 1.0, 1, 1e-6, 1e-15, faces, guarded, edges,
                 lengths, lengths, 3.0, np.arange(1, 3), 0, np.zeros(2), lp, li, lx, perm,
                 kp, ki, kx, 1e-10, 1.25, 0.8, np.zeros(1))


@njit(cache=True, fastmath=False)
def boundary_crossing(uv, start, end):  # pragma: no cover
    """Whether two of the segments ``start[k] -> end[k]`` ((s,) vertex ids) that share no
    vertex properly cross in ``uv (n, 2)``: the pairs whose boxes meet (closed, swept
    along the wider axis) get :func:`.flip_guard._segments_cross`'s test, the same
    products in the same order (:meth:`.flip_guard._Segments.cross` compiled, the same
    answer)."""
    s = start.shape[0]
    if s < 4:
        return False
    lo = np.zeros((s, 2))
    hi = np.zeros((s, 2))
    for k in range(s):
        for c in range(2):
            a, b = uv[start[k], c], uv[end[k], c]
            lo[k, c] = min(a, b)
            hi[k, c] = max(a, b)
    spread = np.zeros(2)
    for c in range(2):
        spread[c] = lo[:, c].max() - lo[:, c].min()
    axis = 0 if spread[0] >= spread[1] else 1
    other = 1 - axis
    order = np.argsort(lo[:, axis])
    for ii in range(s):
        i = order[ii]
        for jj in range(ii + 1, s):
            j = order[jj]
            if lo[j, axis] > hi[i, axis]:
                break
            if not (lo[j, other] <= hi[i, other] and lo[i, other] <= hi[j, other]):
                continue
            if (start[i] == start[j] or start[i] == end[j] or end[i] == start[j]
                    or end[i] == end[j]):
                continue
            px, py = uv[start[i], 0], uv[start[i], 1]
            qx, qy = uv[end[i], 0], uv[end[i], 1]
            rx, ry = uv[start[j], 0], uv[start[j], 1]
            sx, sy = uv[end[j], 0], uv[end[j], 1]
            d1 = (qx - px) * (ry - py) - (qy - py) * (rx - px)
            d2 = (qx - px) * (sy - py) - (qy - py) * (sx - px)
            d3 = (sx - rx) * (py - ry) - (sy - ry) * (px - rx)
            d4 = (sx - rx) * (qy - ry) - (sy - ry) * (qx - rx)
            if d1 * d2 < 0 and d3 * d4 < 0:
                return True
    return False
