"""Release that minimises the paper's own errors, E_S + E_C, directly and without flips.

The local/global energies of :mod:`flatten_core.relax` are squared (L2) measures; the
paper's accuracies are sums of absolute errors (L1): E_S = sum_t |A'_t - A_t| / sum_t A_t
(Eq. 10) and E_C = sum over each triangle's edges |L' - L| / sum L (Eqs. 12-13). An L1
error prefers to leave most triangles exact and put the misfit a surface's curvature
forces into few elements (as a dart or a gusset does), so its minimiser differs from the
L2 ones and scores much lower on E_S and E_C; the price is a larger maximum strain, which
:mod:`flatten_core.metrics` reports beside them.

The objective is ``E_S + E_C`` with ``|x|`` smoothed to ``sqrt(x^2 + d^2) - d`` (``d`` a
fraction ``delta`` of each triangle's area or edge's length, first ``1e-2`` then
``1e-3``), plus a barrier ``(ln(r / r0))^2`` on the faces whose area ratio ``r = A'/A``
falls below ``r0`` (it keeps them from collapsing, which the L1 terms alone would allow).
It is minimised by L-BFGS preconditioned with the spring Laplacian (factorised once, as in
:class:`flatten_core.relax.Relaxer`) and an Armijo line search capped below the first step
that would invert a face (Smith and Schaefer 2015), so a flip-free map stays flip-free.
"""

from __future__ import annotations

import numpy as np

from . import errors
from .mesh import triangle_areas
from .metrics import _triangle_edge_lengths, area_error, shape_error
from .relax import (
    STEP_SAFETY,
    Relaxer,
    RelaxReport,
    _signed2,
    boundary_self_overlaps,
    max_flip_free_step,
    overlap_guard,
)

__all__ = ["MetricRelaxer", "release_metric", "relax_metric", "SMOOTHING", "BARRIER_RATIO"]

#: Smoothing of |x| per stage, relative to each element's area or length.
SMOOTHING: tuple[float, ...] = (1e-2, 1e-3)
#: Area ratio A'/A below which the barrier acts.
BARRIER_RATIO = 0.2
#: L-BFGS memory (pairs of steps and gradient changes kept).
MEMORY = 10
#: Iterations over which the relative decrease is compared with the tolerance.
WINDOW = 10
#: The strain cap, as a multiple of the start's largest edge strain.
STRAIN_CAP_SLACK = 1.001
#: E_S + E_C below which a map counts as exact (round-off of an exact development is
#: about 1e-14: these errors are sums of absolute values, not squares).
EXACT_ERRORS = 1e-11
#: Armijo sufficient-decrease constant.
ARMIJO = 1e-4
#: With ``keep="dominant"``, each smoothed error is held below this fraction of the
#: start's by a quadratic penalty of weight ``PENALTY`` (see :class:`MetricRelaxer`).
BOUND_FRACTION = 0.99
PENALTY = 100.0


class MetricRelaxer:
    """The smoothed ``E_S + E_C`` of one mesh, its gradient, and the preconditioner.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    pin : int
        Vertex the preconditioner holds (the objective is invariant under translation).
    max_strain : float, optional
        Bound on every edge's ``|L' - L| / L``: a barrier ``(ln(m / (0.1 s)))^2`` acts on
        the edges whose margin ``m = s - |strain|`` is under a tenth of the bound ``s``,
        and the line search never crosses it. :func:`release_metric` sets it to the
        start's largest strain, so the polish never stretches an edge beyond the worst of
        the map it started from.
    area_weight : float
        Weight of the E_S term (1: E_S + E_C; 0: E_C alone, for the E_C floor of
        ``benchmarks/bench_accuracy.py``). The barrier keeps its weight.
    spring : Relaxer, optional
        The spring relaxer of this mesh, whose factorised Laplacian preconditions
        (built here, holding ``pin``, when absent; ``pin`` is then ignored).

    Attributes
    ----------
    bounds : (float, float) or None
        Bounds ``(b_S, b_C)`` on the smoothed E_S and E_C: each adds
        ``PENALTY * b * (max(0, E - b) / b)^2``, so the sum cannot buy one error's fall
        with the other's rise (a deep patch trades E_C for E_S; measured on a paraboloid
        sheet: E_S 0.020 -> 0.003 for E_C 0.0100 -> 0.0117 without them).
    smoothed, exact : (float, float)
        The smoothed (penalties excluded) and the exact E_S and E_C at the last
        :meth:`evaluate` (the exact ones as :meth:`errors_of`, at no extra pass).
    """

    energy = "metric"

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, pin: int = 0,
                 max_strain: float | None = None, area_weight: float = 1.0,
                 spring: Relaxer | None = None) -> None:
        self.max_strain = None if max_strain is None else float(max_strain)
        self.area_weight = float(area_weight)
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        self.n = len(self.vertices)
        self.areas = triangle_areas(self.vertices, self.faces)
        self.total_area = float(self.areas.sum())
        self.lengths = _triangle_edge_lengths(self.vertices, self.faces)  # (m, 3)
        self.total_length = float(self.lengths.sum())
        self._spring = spring if spring is not None else Relaxer(self.vertices, self.faces,
                                                                  "spring", pin)
        self._corners = self.faces.reshape(-1)
        self.bounds: tuple[float, float] | None = None
        self.smoothed = self.exact = (np.nan, np.nan)

    def errors_of(self, uv: np.ndarray) -> tuple[float, float]:
        """The exact (unsmoothed) E_S and E_C of ``uv : (n, 2)``."""
        return self.exact_errors(self.vertices, self.faces, uv)

    @staticmethod
    def exact_errors(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray,
                     ) -> tuple[float, float]:
        """E_S (Eq. 10) and E_C (Eqs. 12-13) of ``uv : (n, 2)``, as in :mod:`.metrics`."""
        return area_error(vertices, faces, uv), shape_error(vertices, faces, uv)

    def evaluate(self, uv: np.ndarray, delta: float, gradient: bool = True,
                 ) -> tuple[float, np.ndarray | None]:
        """Smoothed objective at ``uv : (n, 2)`` and its ``(n, 2)`` gradient.

        Faces with signed area <= 0 (inverted by the start, never guarded) get neither
        area term nor barrier; the line search keeps all others positive.
        """
        p = uv[self.faces]  # (m, 3, 2)
        e = np.roll(p, -1, axis=1) - p  # edge k runs from corner k to corner k + 1
        a = 0.5 * (e[:, 0, 0] * -e[:, 2, 1] + e[:, 0, 1] * e[:, 2, 0])  # signed area
        live = a > 0
        da = np.where(live, a - self.areas, 0.0)
        eps_a = delta * self.areas
        ha = np.sqrt(da * da + eps_a * eps_a)
        length = np.linalg.norm(e, axis=2)
        dl = length - self.lengths
        eps_l = delta * self.lengths
        hl = np.sqrt(dl * dl + eps_l * eps_l)
        ratio = np.where(live, a, self.areas) / self.areas
        low = ratio < BARRIER_RATIO
        lg = np.log(ratio[low] / BARRIER_RATIO)
        es = float((ha - eps_a).sum()) / self.total_area
        ec = float((hl - eps_l).sum()) / self.total_length
        value = (self.area_weight * es + float((self.areas[low] * lg * lg).sum())
                 / self.total_area + ec)
        self.smoothed = (es, ec)
        self.exact = (float(np.abs(np.abs(a) - self.areas).sum()) / self.total_area,
                      float(np.abs(dl).sum()) / self.total_length)
        ws, wc = self.area_weight, 1.0  # d value / d es, d value / d ec
        if self.bounds is not None:
            for k, (x, b) in enumerate(zip((es, ec), self.bounds, strict=True)):
                over = max(0.0, x - b) / b
                value += PENALTY * b * over * over
                if k:
                    wc += 2.0 * PENALTY * over
                else:
                    ws += 2.0 * PENALTY * over
        if self.max_strain is not None:
            strain = dl / self.lengths
            margin = self.max_strain - np.abs(strain)
            if np.any(margin <= 0):
                return np.inf, None
            near = margin < 0.1 * self.max_strain
            lm = np.log(margin[near] / (0.1 * self.max_strain))
            value += float((self.lengths[near] * lm * lm).sum()) / self.total_length
        if not gradient:
            return value, None
        ga = ws * np.where(live, da / ha, 0.0) / self.total_area  # d / d area
        ga[low] += 2.0 * lg / ratio[low] / self.total_area
        g = np.empty_like(p)
        for i in range(3):  # d area / d corner i = 0.5 * perp(p[i+2] - p[i+1])
            q = p[:, (i + 2) % 3] - p[:, (i + 1) % 3]
            g[:, i, 0] = -0.5 * ga * q[:, 1]
            g[:, i, 1] = 0.5 * ga * q[:, 0]
        dvalue_dl = wc * dl / hl
        if self.max_strain is not None:  # d/dl of l0 (ln(margin / c))^2, margin = s - |dl| / l0
            dvalue_dl[near] -= 2.0 * lm / margin[near] * np.sign(dl[near])
        gl = dvalue_dl / np.maximum(length, np.finfo(float).tiny) / self.total_length
        ge = gl[:, :, None] * e  # d length_k / d corner k+1 (and minus it for corner k)
        g += np.roll(ge, 1, axis=1) - ge
        flat = g.reshape(-1, 2)
        grad = np.stack([np.bincount(self._corners, weights=flat[:, 0], minlength=self.n),
                         np.bincount(self._corners, weights=flat[:, 1], minlength=self.n)],
                        axis=1)
        return value, grad

    def stiffness_norm(self, s: np.ndarray) -> float:
        """``s . K s`` for ``s : (n, 2)``, K the spring Laplacian with the pin held."""
        k = self._spring
        x = s[k.free]
        return _dot(x, k.factor.matrix @ x)

    def precondition(self, g: np.ndarray) -> np.ndarray:
        """``K^-1 g`` for ``g : (n, 2)``, K the spring Laplacian with the pin held."""
        out = np.zeros_like(g)
        s = self._spring
        out[s.free] = s.factor.solve(np.ascontiguousarray(g[s.free]))
        return out


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """Sum of ``a * b`` over ``(n, 2)`` arrays, without BLAS: OpenBLAS threads its dot
    product, which cost 60x more CPU than this on the shared 2-core machine (0.7 ms
    against 0.02 ms for 25k x 2)."""
    return float(np.einsum("ij,ij->", a, b))


def _direction(g: np.ndarray, pairs: list[tuple[np.ndarray, np.ndarray]],
               relaxer: MetricRelaxer) -> np.ndarray:
    """L-BFGS two-loop recursion with the spring Laplacian as the initial inverse Hessian."""
    q = g.copy()
    alphas = []
    for s, y in reversed(pairs):
        rho = 1.0 / _dot(y, s)
        a = rho * _dot(s, q)
        q -= a * y
        alphas.append((rho, a))
    r = relaxer.precondition(q)
    if pairs:  # H0 = gamma K^-1, gamma = s.Ks / s.y (exact if the Hessian is c K): no solve
        s, y = pairs[-1]
        r *= relaxer.stiffness_norm(s) / _dot(s, y)
    for (s, y), (rho, a) in zip(pairs, reversed(alphas), strict=True):
        b = rho * _dot(y, r)
        r += (a - b) * s
    return -r


def release_metric(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray,
                   max_iterations: int = 2000, tolerance: float = 1e-6,
                   loop: np.ndarray | None = None, relaxer: MetricRelaxer | None = None,
                   start: str = "given", cap_strain: bool = True,
                   keep: str = "dominant", spring: Relaxer | None = None,
                   ) -> tuple[np.ndarray, RelaxReport]:
    """Minimise E_S + E_C from ``uv`` (see the module docstring); returns (uv, report).

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    uv : (n, 2) float64
        Start, input units; faces it inverts stay unguarded, all others stay positive.
    max_iterations : int
        Cap on L-BFGS iterations, all smoothing stages together.
    tolerance : float
        A stage ends when the smoothed objective falls by less than ``WINDOW *
        tolerance`` (relative) over ``WINDOW`` iterations.
    loop : (b,) int64 or a sequence of them, optional
        Boundary loop(s), for the self-overlap report (see
        :func:`~flatten_core.relax.boundary_self_overlaps`); with holes, the line search
        also keeps every hole from crossing the outline or another hole
        (:func:`~flatten_core.relax.overlap_guard`).
    relaxer : MetricRelaxer, optional
    start : str
        Name of the start, for the report.
    cap_strain : bool
        Keep every edge's strain within ``STRAIN_CAP_SLACK`` times the start's largest
        (see :class:`MetricRelaxer`, ``max_strain``); without it the L1 objective may
        stretch a few edges many times over.
    keep : {"dominant", "last"}
        Which iterate to return: see Returns (``last``: the final one, whatever its
        errors; for studies of the objective itself).
    spring : Relaxer, optional
        For a new ``relaxer``: a spring relaxer of this mesh already factorised.

    Returns
    -------
    uv : (n, 2) float64
        Of all the iterates with E_S and E_C both no worse than the start's, the one
        with the least E_S + E_C (the start itself if none is): the smoothed objective
        trades one error for the other, and a user comparing patterns by either should
        never see it get worse.
    report : RelaxReport
        Energies are the exact ``E_S + E_C`` of every iterate, ``final_energy`` the
        returned one's; ``stop`` is ``tolerance`` (every stage
        converged), ``iterations`` (the cap) or ``flip_guard`` (no admissible step).
    """
    if keep not in ("dominant", "last"):
        raise errors.InvalidOption(f"keep must be 'dominant' or 'last'; got {keep!r}.")
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    uv = np.array(uv, dtype=np.float64, copy=True)
    if relaxer is None:
        relaxer = MetricRelaxer(vertices, faces, spring=spring)
        if cap_strain:  # the start's worst edge strain, from the rest lengths just built
            strain = _triangle_edge_lengths(uv, faces) / relaxer.lengths - 1.0
            relaxer.max_strain = STRAIN_CAP_SLACK * float(np.abs(strain).max()) + 1e-9
    guarded = _signed2(uv, faces) > 0
    admissible = overlap_guard(loop, uv)  # holes: none may cross the outline or another
    every = bool(guarded.all())
    kept = faces if every else faces[guarded]
    scale = np.sqrt(relaxer.total_area)
    start_errors = relaxer.errors_of(uv)
    energies = [sum(start_errors)]
    best_uv, best_sum = uv, energies[0]
    it = 0
    min_step = 1.0
    stop = "exact" if energies[0] <= EXACT_ERRORS else "tolerance"
    start_uv = uv
    for delta in SMOOTHING if stop != "exact" else ():
        if keep == "dominant":  # hold both smoothed errors under the start's
            relaxer.bounds = None
            relaxer.evaluate(start_uv, delta, gradient=False)
            relaxer.bounds = tuple(BOUND_FRACTION * max(x, np.finfo(float).tiny)
                                   for x in relaxer.smoothed)
        pairs: list[tuple[np.ndarray, np.ndarray]] = []
        value, g = relaxer.evaluate(uv, delta)
        history = [value]
        while True:
            if it >= max_iterations:
                stop = "iterations"
                break
            d = _direction(g, pairs, relaxer)
            slope = _dot(g, d)
            if not pairs or slope >= 0:  # first step, or memory lost descent: scaled K^-1 g
                pairs.clear()
                d = -relaxer.precondition(g)
                d *= 1e-2 * scale / max(float(np.abs(d).max()), np.finfo(float).tiny)
                slope = _dot(g, d)
            if slope >= 0:  # zero gradient
                break
            t_max = max_flip_free_step(uv, d, faces, None if every else guarded)
            t = 1.0 if t_max > 1.0 / STEP_SAFETY else STEP_SAFETY * t_max
            for _ in range(40):
                new = uv + t * d
                if np.all(_signed2(new, kept) > 0) and (admissible is None
                                                         or admissible(new)):
                    new_value, new_g = relaxer.evaluate(new, delta)
                    if new_g is not None and new_value <= value + ARMIJO * t * slope:
                        break
                t *= 0.5
            else:
                stop = "flip_guard"
                break
            it += 1
            min_step = min(min_step, t)
            s, y = new - uv, new_g - g
            if _dot(s, y) > 1e-12 * _dot(y, y):
                pairs.append((s, y))
                del pairs[:-MEMORY]
            uv, value, g = new, new_value, new_g
            history.append(value)
            es, ec = relaxer.exact  # of ``new``, the line search's last evaluation
            energies.append(es + ec)
            if keep == "last" or (es + ec < best_sum and es <= start_errors[0]
                                  and ec <= start_errors[1]):
                best_uv, best_sum = uv, es + ec
            if len(history) > WINDOW:
                old = history[-1 - WINDOW]
                if (old - value) / max(old, np.finfo(float).tiny) < WINDOW * tolerance:
                    break
        if stop != "tolerance":
            break
    uv = best_uv
    if not np.all(np.isfinite(uv)):
        raise errors.SolverFailed("The energy release produced non-finite coordinates.")
    overlaps = bool(boundary_self_overlaps(uv, loop)) if loop is not None else False
    report = RelaxReport(energy="metric", start=start, iterations=it,
                         initial_energy=energies[0], final_energy=best_sum,
                         converged=stop in ("tolerance", "exact"), stop=stop,
                         boundary_overlaps=overlaps, min_step=float(min_step),
                         energies=tuple(energies))
    return uv, report


def relax_metric(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray,
                 max_iterations: int = 500, tolerance: float = 1e-6,
                 loop: np.ndarray | None = None, start: str = "given",
                 ) -> tuple[np.ndarray, RelaxReport]:
    """``relax="metric"``: the balanced releases first, then the E_S + E_C polish.

    Up to ``WARM_START_ITERATIONS`` symmetric Dirichlet (SLIM) iterations open the start
    up without flips, springs (the L2 form of E_C) follow; the polish
    (:func:`release_metric`, strain capped at the worst of its start) starts from
    whichever of those two maps has the lower E_S + E_C. All stages share
    ``max_iterations``; the report is the polish's, earlier stages counted in
    ``warm_start_iterations``, with ``initial_energy`` the E_S + E_C of ``uv``.
    """
    from .relax import WARM_START_ITERATIONS, WARM_START_TOLERANCE, relax

    first, r1 = relax(vertices, faces, uv, "symmetric_dirichlet",
                      min(max_iterations, WARM_START_ITERATIONS),
                      max(tolerance, WARM_START_TOLERANCE), loop=loop)
    spring = Relaxer(vertices, faces, "spring")  # factorised once: springs and polish
    second, r2 = relax(vertices, faces, first, "spring",
                       max(0, max_iterations - r1.iterations), tolerance, relaxer=spring,
                       loop=loop)
    used = r1.iterations + r2.iterations
    score = MetricRelaxer.exact_errors
    best = min((first, second), key=lambda x: sum(score(vertices, faces, x)))
    out, report = release_metric(vertices, faces, best, max(0, max_iterations - used),
                                 tolerance, loop=loop, start=start, spring=spring)
    report = RelaxReport(**{**report.__dict__, "iterations": report.iterations + used,
                            "warm_start_iterations": used,
                            "initial_energy": sum(score(vertices, faces, uv))})
    return out, report
