"""Release that minimises the paper's own errors, E_S + E_C, directly and without flips.

The local/global energies of :mod:`.local_global` are squared (L2) measures; the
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
:class:`.local_global.SpringRelease`) and an Armijo line search capped below the first step
that would invert a face (Smith and Schaefer 2015), so a flip-free map stays flip-free.
"""

from __future__ import annotations

import math

import numpy as np

from flatten_core import errors
from flatten_core.mesh import triangle_areas
from flatten_core.mesh.topology import edge_table
from flatten_core.metrics import _triangle_edge_lengths, area_error, shape_error

from .budget import Budget
from .flip_guard import STEP_SAFETY, safe_step, signed_double_areas
from .local_global import SpringRelease
from .scaffold import SCAFFOLD_WEIGHT, Scaffold

__all__ = ["MetricRelease", "polish", "strain_cap", "worst_strain", "SMOOTHING",
           "BARRIER_RATIO", "LIMIT_BARRIER_RATIO", "STRAIN_CAP_SLACK"]

#: Smoothing of |x| per stage, relative to each element's area or length: the coarse stage
#: moves fast, the fine one finishes (each ends on ``tolerance``, so the coarse one does not
#: linger on a minimum the fine one then leaves).
SMOOTHING: tuple[float, ...] = (1e-2, 1e-3)
#: Area ratio A'/A below which the barrier acts. On a deep patch most L-BFGS steps are
#: capped by a face the direction would invert, long before the line search would stop
#: them; a barrier that already acts on a face shrunk to this share gives the memory that
#: face's curvature, so fewer steps run into the flip bound (docs/methods.md).
BARRIER_RATIO = 0.4
#: The same under a strain limit (``release(max_strain=...)``, darts, matched seams): a
#: barrier from 0.4 holds faces up that the limit needs to shrink, so the tightening
#: stages end above a limit they reach from 0.2 (a deep cap: 0.103 against 0.093 at a
#: limit of 0.10).
LIMIT_BARRIER_RATIO = 0.2
#: L-BFGS memory (pairs of steps and gradient changes kept).
MEMORY = 10
#: Iterations over which the relative decrease is compared with the tolerance.
WINDOW = 10
#: The tolerance of every smoothing stage but the last, as a multiple of the polish's:
#: the coarse stage's last iterations gain less than the fine stage's first (the fine
#: smoothing lowers the exact errors faster), so it hands over sooner
#: (docs/methods.md, "The opening's and the coarse polish's ends").
COARSE_TOLERANCE = 2.0
#: The strain cap, as a multiple of the start's largest edge strain (a cap at the start's
#: own worst edge is a barrier the line search keeps hitting: many infinite evaluations
#: and short steps).
STRAIN_CAP_SLACK = 1.5
#: E_S + E_C below which a map counts as exact (round-off of an exact development is
#: about 1e-14: these errors are sums of absolute values, not squares).
EXACT_ERRORS = 1e-11
#: With a scaffold, the polish rebuilds it (at rest, the L-BFGS memory cleared) after
#: this many iterations, or sooner when its faces are what caps a step.
SCAFFOLD_REBUILD = 5
#: The least positive normal float (a floor of divisors).
_TINY = float(np.finfo(float).tiny)
#: Armijo sufficient-decrease constant.
ARMIJO = 1e-4
#: Trial steps of the line search (each half the last) before the polish gives up.
TRIALS = 40
#: With ``keep="dominant"``, each smoothed error is held below this fraction of the
#: start's by a quadratic penalty of weight ``PENALTY`` (see :class:`MetricRelease`).
BOUND_FRACTION = 0.99
PENALTY = 100.0


class MetricRelease:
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
        and the line search never crosses it. :func:`polish` sets it to the
        start's largest strain, so the polish never stretches an edge beyond the worst of
        the map it started from.
    area_weight : float
        Weight of the E_S term (1: E_S + E_C; 0: E_C alone, for the E_C floor of
        ``benchmarks/bench_accuracy.py``). The barrier keeps its weight.
    spring : SpringRelease, optional
        The spring release of this mesh, whose factorised Laplacian preconditions
        (built here, holding ``pin``, when absent; ``pin`` is then ignored).
    barrier_ratio : float
        The area ratio ``r0`` below which the barrier acts (:data:`BARRIER_RATIO`;
        :data:`LIMIT_BARRIER_RATIO` under a strain limit).
    edge_data : ((k, 2) int64, (k,) float64, (k,) int), optional
        The unique edges in :func:`.mesh.topology.edge_table`'s order, their 3D lengths
        and faces (``Mesh.edges``, ``edge_lengths``, ``edge_face_counts``), when the
        caller has them (found anew otherwise: a length is the same sum of squares either
        way, so the same bits).
    face_areas : (m,) float64, optional
        The faces' 3D areas (``Mesh.face_areas``, computed as here), when the caller has
        them.

    Attributes
    ----------
    edges : (k, 2) int64
        The unique edges; ``edge_rest`` (k,) their 3D lengths and ``edge_faces`` (k,)
        float the faces that have each (E_C's terms are each face's edges: the kernels
        take an inner edge's once, weighted 2).
    bounds : (float, float) or None
        Bounds ``(b_S, b_C)`` on the smoothed E_S and E_C: each adds
        ``PENALTY * b * (max(0, E - b) / b)^2``, so the sum cannot buy one error's fall
        with the other's rise (a deep patch trades E_C for E_S; measured on a paraboloid
        sheet: E_S 0.020 -> 0.003 for E_C 0.0100 -> 0.0117 without them).
    smoothed, exact : (float, float)
        The smoothed (penalties excluded) and the exact E_S and E_C at the last
        :meth:`evaluate` (the exact ones as :meth:`errors_of`, at no extra pass).
    scaffold : Scaffold or None
        With one (an injective release), its energy joins the objective and its faces
        the flip guard; :func:`polish` rebuilds it.
    terms : tuple
        Further energies added to the objective, each with ``energy(uv) -> float`` and
        ``gradient(uv) -> (n, 2)`` (:class:`.chains.ChainLengths`: seam sides pulled to
        one length).
    """

    energy = "metric"

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, pin: int = 0,
                 max_strain: float | None = None, area_weight: float = 1.0,
                 spring: SpringRelease | None = None,
                 barrier_ratio: float = BARRIER_RATIO, edge_data: tuple | None = None,
                 face_areas: np.ndarray | None = None) -> None:
        self.max_strain = None if max_strain is None else float(max_strain)
        self.barrier_ratio = float(barrier_ratio)
        self.area_weight = float(area_weight)
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.array(faces, dtype=np.int64, order="C")  # writable: one numba type
        self.n = len(self.vertices)
        self.areas = (triangle_areas(self.vertices, self.faces) if face_areas is None
                      else np.array(face_areas, dtype=np.float64))  # (writable: one type)
        self.total_area = float(self.areas.sum())
        self.lengths = np.ascontiguousarray(  # (m, 3), edge k from corner k to k + 1
            _triangle_edge_lengths(self.vertices, self.faces))
        self.total_length = float(self.lengths.sum())
        # the unique edges, each with its rest length and the number of faces that have
        # it: E_C's terms are each face's edges, the same for the faces that share one
        if edge_data is not None:  # the caller's: the same numbers (see the docstring)
            edges, rest, counts = edge_data
            self.edges = np.array(edges, dtype=np.int64, order="C")
            self.edge_rest = np.array(rest, dtype=np.float64)
            self.edge_faces = np.asarray(counts).astype(np.float64)
        else:
            table = edge_table(self.faces)
            self.edges = np.ascontiguousarray(table.edges, dtype=np.int64)
            self.edge_rest = np.ascontiguousarray(
                self.lengths.reshape(-1)[table.half_edges_by_edge[table.edge_start]])
            self.edge_faces = table.face_count.astype(np.float64)
        self._spring = spring if spring is not None else SpringRelease(self.vertices,
                                                                        self.faces, pin)
        self.bounds: tuple[float, float] | None = None
        self.smoothed = self.exact = (np.nan, np.nan)
        self.scaffold: Scaffold | None = None
        self.terms: tuple = ()
        self._weights: tuple[float, float] | None = None
        self._solver = None  # :meth:`_preconditioner`'s, made on first use
        self._parts: np.ndarray | None = None  # the gradient kernel's (3, n, 2) scratch
        self._kept: tuple | None = None  # :meth:`_work`'s arrays
        # the trial they are of and its smoothing delta (the roots depend on both)
        self._kept_at: tuple[np.ndarray, float] | None = None
        self._params_for: dict = {}  # :meth:`_params`' last few, by their key
        self._compiled: tuple | bool | None = None  # :meth:`_compiled_solve`'s, or False
        self._kernels = _kernels()

    def errors_of(self, uv: np.ndarray) -> tuple[float, float]:
        """The exact (unsmoothed) E_S and E_C of ``uv : (n, 2)``, as :meth:`exact_errors`
        to round-off, from the compiled pass's exact sums (:func:`.kernels.metric_sums`
        without the strain cap): the same sums :attr:`exact` holds after an evaluation."""
        sums = self._kernels.metric_sums(
            np.ascontiguousarray(uv, dtype=np.float64), self.faces, self.areas, self.edges,
            self.edge_rest, self.edge_faces, SMOOTHING[-1], self.barrier_ratio, -1.0)
        return sums[3] / self.total_area, sums[4] / self.total_length

    @staticmethod
    def exact_errors(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray,
                     ) -> tuple[float, float]:
        """E_S (Eq. 10) and E_C (Eqs. 12-13) of ``uv : (n, 2)``, as in :mod:`.metrics`."""
        return area_error(vertices, faces, uv), shape_error(vertices, faces, uv)

    def evaluate(self, uv: np.ndarray, delta: float, gradient: bool = True,
                 ) -> tuple[float, np.ndarray | None]:
        """Smoothed objective at ``uv : (n, 2)`` and its ``(n, 2)`` gradient (``inf`` and
        None past the strain cap).

        Faces with signed area <= 0 (inverted by the start, never guarded) get neither
        area term nor barrier; the line search keeps all others positive. One compiled
        pass over the edges and faces for the value, one for the gradient
        (:mod:`.kernels`).
        """
        uv = np.ascontiguousarray(uv, dtype=np.float64)
        cap = -1.0 if self.max_strain is None else self.max_strain
        value = self._finish(uv, self._kernels.metric_sums(
            uv, self.faces, self.areas, self.edges, self.edge_rest, self.edge_faces, delta,
            self.barrier_ratio, cap))
        if not gradient or not math.isfinite(value):
            return value, None
        return value, self.gradient(uv, delta)

    def evaluate_fused(self, uv: np.ndarray, delta: float,
                       ) -> tuple[float, np.ndarray | None]:
        """:meth:`evaluate` with the gradient, in one compiled pass
        (:func:`.kernels.metric_sums_gradient`); the gradient's parts come apart and take
        the penalty weights once the sums are known, so the result is :meth:`evaluate`'s
        to the bit and no second pass is needed."""
        uv = np.ascontiguousarray(uv, dtype=np.float64)
        *sums, grad = self._pass(uv, delta, True, self.area_weight, 1.0)
        value = self._finish(uv, sums)
        if not math.isfinite(value):
            return value, None
        return value, self._further(uv, grad)

    def trial(self, uv: np.ndarray, d: np.ndarray, t: float, guarded: np.ndarray,
              delta: float) -> tuple[np.ndarray, bool, float]:
        """The line search's trial ``new = uv + t d`` (all (n, 2)): ``(new, positive,
        value)``, ``value`` :meth:`evaluate`'s at ``new`` (without the gradient) when every
        ``guarded`` face of it is positive, else None; one compiled call
        (:func:`.kernels.trial_sums`)."""
        self._kept_at = None
        new, positive, *sums = self._kernels.trial_sums(
            uv, d, t, self.faces, guarded, self.areas, self.edges, self.edge_rest,
            self.edge_faces, delta, self.barrier_ratio,
            -1.0 if self.max_strain is None else self.max_strain, *self._work()[:4])
        if not positive:
            return new, False, None
        if sums[-1]:  # feasible: the square roots kept are all ``new``'s
            self._kept_at = (new, delta)
        return new, True, self._finish(new, sums)

    def line_search(self, uv: np.ndarray, d: np.ndarray, t: float, slope: float,
                    value: float, guarded: np.ndarray, delta: float, trials: int,
                    ) -> tuple[np.ndarray, float, float, np.ndarray] | None:
        """:func:`polish`'s backtracking line search in one compiled call
        (:func:`.kernels.line_search`; only without a scaffold or further terms, whose
        energies are Python's): ``(new, t, value, gradient)`` of the first of ``t, t / 2,
        ...`` (``trials`` at most) with ``guarded`` faces positive and ``value`` at most
        the Armijo bound from ``value`` and ``slope``, or None. Its state (:attr:`exact`,
        the penalty weights) is the accepted trial's, as after :meth:`evaluate_fused`."""
        self._kept_at = None
        new, t, found, grad, *sums = self._kernels.line_search(
            uv, d, t, slope, value, self.faces, guarded, self.areas, self.edges,
            self.edge_rest, self.edge_faces, self._params(delta, True, self.area_weight, 1.0),
            trials, self._scratch(), *self._work())
        if not found:
            return None
        self._kept_at = (new, delta)
        return new, t, self._finish(new, sums), grad

    def _finish(self, uv: np.ndarray, sums) -> float:
        """The objective from the kernels' sums at ``uv`` (``inf`` past the strain cap or
        the scaffold's barrier); sets :attr:`smoothed`, :attr:`exact` and the penalty
        weights the gradient takes."""
        es, ec, bar, xes, xec, sbar, feasible = sums
        es /= self.total_area
        ec /= self.total_length
        value = self.area_weight * es + bar / self.total_area + ec
        self.smoothed = (es, ec)
        self._weights = None
        self.exact = (xes / self.total_area, xec / self.total_length)
        ws, wc = self.area_weight, 1.0  # d value / d es, d value / d ec
        if self.bounds is not None:
            bs, bc = self.bounds
            over = max(0.0, es - bs) / bs
            value += PENALTY * bs * over * over
            ws += 2.0 * PENALTY * over
            over = max(0.0, ec - bc) / bc
            value += PENALTY * bc * over * over
            wc += 2.0 * PENALTY * over
        if not feasible:
            return np.inf
        value += sbar / self.total_length
        if self.scaffold is not None:
            value += self.scaffold.energy(uv)
            if not math.isfinite(value):
                return np.inf
        for term in self.terms:
            value += term.energy(uv)
        self._weights = (ws, wc)
        return value

    def gradient(self, uv: np.ndarray, delta: float) -> np.ndarray:
        """The ``(n, 2)`` gradient at ``uv``, which the last :meth:`evaluate` (feasible)
        was of: its penalty weights are reused (a line search evaluates its trials' values
        and only the accepted one's gradient)."""
        kept = self._kept_at
        if kept is not None and uv is kept[0] and delta == kept[1]:  # the last trial's roots
            return self._further(uv, self._kernels.metric_gradient_kept(
                uv, self.faces, self.areas, self.edges, self.edge_rest, self.edge_faces,
                self._params(delta, False, *self._weights), self._scratch(), *self._work()))
        uv = np.ascontiguousarray(uv, dtype=np.float64)
        return self._further(uv, self._pass(uv, delta, False, *self._weights)[-1])

    def _pass(self, uv: np.ndarray, delta: float, sums: bool, a: float, c: float) -> tuple:
        """:func:`.kernels.metric_sums_gradient` at ``uv`` (its sums when ``sums``; the
        gradient's E_S and E_C parts weighted ``a`` and ``c``, plus the penalties' when
        ``sums`` and :attr:`bounds` are set)."""
        self._kept_at = None  # (the kernel writes over the kept arrays)
        out = self._kernels.metric_sums_gradient(
            uv, self.faces, self.areas, self.edges, self.edge_rest, self.edge_faces,
            self._params(delta, sums, a, c), sums, self._scratch(), *self._work())
        if sums and out[6]:  # feasible: the kept arrays are all ``uv``'s
            self._kept_at = (uv, delta)
        return out

    def _scratch(self) -> np.ndarray:
        """The gradient kernels' (3, n, 2) scratch, made on first use."""
        if self._parts is None:
            self._parts = np.zeros((3, self.n, 2))
        return self._parts

    def _work(self) -> tuple:
        """The kernels' per-element arrays (:func:`.kernels.trial_sums`'s kept lengths,
        roots and areas, then the gradient factors): ``(elen, eroot (k,), farea, froot
        (m,), ecoef (k,), fcoef (m,))``, made on first use."""
        if self._kept is None:
            k, m = len(self.edges), len(self.faces)
            self._kept = tuple(np.zeros(x) for x in (k, k, m, m, k, m))
        return self._kept

    def _params(self, delta: float, sums: bool, a: float, c: float) -> np.ndarray:
        """The kernels' ``params`` (:data:`.kernels.P_DELTA` and on): the last few are kept
        and returned again while nothing in them changes."""
        bounds = self.bounds if sums else None
        key = (delta, self.barrier_ratio, self.max_strain, a, c, bounds,
               self.total_area, self.total_length, self.area_weight)
        params = self._params_for.get(key)
        if params is not None:
            return params
        k = self._kernels
        params = np.zeros(k.P_ARMIJO + 1)
        params[k.P_DELTA] = delta
        params[k.P_BARRIER] = self.barrier_ratio
        params[k.P_CAP] = -1.0 if self.max_strain is None else self.max_strain
        params[k.P_WA] = params[k.P_WB] = 1.0 / self.total_area
        params[k.P_WL] = params[k.P_WS] = 1.0 / self.total_length
        params[k.P_A], params[k.P_C] = a, c
        params[k.P_BOUNDED] = 0.0 if bounds is None else 1.0
        params[k.P_BS], params[k.P_BC] = (1.0, 1.0) if bounds is None else bounds
        params[k.P_AREA], params[k.P_LENGTH] = self.total_area, self.total_length
        params[k.P_PENALTY] = PENALTY
        params[k.P_AREA_WEIGHT] = self.area_weight
        params[k.P_ARMIJO] = ARMIJO
        if len(self._params_for) >= 4:  # (the line search's and the gradient's, mostly)
            self._params_for.clear()
        self._params_for[key] = params
        return params

    def _further(self, uv: np.ndarray, grad: np.ndarray) -> np.ndarray:
        """``grad`` (the kernels' (n, 2) gradient) plus the scaffold's and the further
        terms'."""
        if self.scaffold is not None:
            grad += self.scaffold.gradient(uv)
        for term in self.terms:
            grad += term.gradient(uv)
        return grad

    def _preconditioner(self):
        """``(rhs, solve, free)``: the spring factor's right-hand side on the free vertices
        ``free`` ((f,) int64), solved in place by ``solve()``
        (:meth:`~flatten_core.solve.Factorization.in_place`), made on first use."""
        if self._solver is None:
            s = self._spring
            self._solver = (*s.factor.in_place(2), np.ascontiguousarray(s.free, dtype=np.int64))
        return self._solver

    def _compiled_solve(self) -> tuple | None:
        """What :func:`.kernels.polish_stage` takes beside the kernels' arrays: ``(lp, li,
        lx, perm, free, kp, ki, kx, faces, edges)``, the spring factor as arrays
        (:meth:`~flatten_core.solve.Factorization.simplicial_factor`), the free vertices,
        the spring Laplacian (CSR) and the faces and edges, every index array but
        ``free`` uint32 (numba tests a signed index for a negative one at each use, and
        the kernels stream them: a simplicial factor's mesh has under 50 000 vertices,
        so every index fits); None
        where the factor is not simplicial (from
        :data:`~flatten_core.solve.SIMPLICIAL_MAX_UNKNOWNS` unknowns, or another backend)
        or does not solve as CHOLMOD does
        (:meth:`.local_global.SpringRelease.factor_arrays`)."""
        if self._compiled is None:
            self._compiled = False
            arrays = self._spring.factor_arrays()  # (the springs' compiled stage's too)
            if arrays is not None:
                faces, edges = (x.astype(np.uint32) for x in (self.faces, self.edges))
                self._compiled = (*arrays, np.ascontiguousarray(self._spring.free,
                                                                dtype=np.int64),
                                  *self._spring.laplacian_arrays(), faces, edges)
        return self._compiled or None


def _kernels():
    """:mod:`.kernels`, imported on first use (numba comes with it); callers in the loop
    keep the module rather than import it on every call."""
    from . import kernels

    return kernels


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """Sum of ``a * b`` over ``(n, 2)`` arrays, without BLAS (OpenBLAS threads its dot
    product, which costs more than it saves on shared cores)."""
    return float(np.einsum("ij,ij->", a, b))


class _Memory:
    """The last ``MEMORY`` L-BFGS pairs ``(s, y)`` of an ``(n, 2)`` problem, in a ring of
    ``MEMORY + 1`` slots: the one not in use (:attr:`spare`) takes the next pair before
    it is known to be kept (:meth:`offer`)."""

    def __init__(self, n: int) -> None:
        self.s = np.zeros((MEMORY + 1, n, 2))
        self.y = np.zeros((MEMORY + 1, n, 2))
        self.rho = np.zeros(MEMORY + 1)
        self.sks = np.zeros(MEMORY + 1)  # s.Ks of each pair, K the spring Laplacian
        self.order: list[int] = []  # slots, oldest first
        self.spare = 0
        self._made: dict = {}  # the order arrays by their slots (they are never written)
        self._orders()
        self._kernels = _kernels()

    def __bool__(self) -> bool:
        return bool(self.order)

    def clear(self) -> None:
        self.order.clear()
        self.spare = 0
        self._orders()

    def _orders(self) -> None:
        """The slots in use as int64 arrays, newest first and oldest first (the loops'
        orders)."""
        key = tuple(self.order)
        orders = self._made.get(key)
        if orders is None:  # (a full ring cycles through MEMORY + 1 orders)
            oldest = np.array(self.order, dtype=np.int64)
            orders = self._made[key] = (oldest, oldest[::-1].copy())
        self.oldest_first, self.newest_first = orders

    def offer(self, new: np.ndarray, uv: np.ndarray, new_g: np.ndarray, g: np.ndarray,
              matrix) -> None:
        """Keep the step ``new - uv`` and gradient change ``new_g - g`` (all (n, 2)) when
        their curvature ``s.y`` is positive enough (``matrix``: K, (n, n) CSR)."""
        slot = self.spare
        sy, yy, sks = self._kernels.lbfgs_pair(new, uv, new_g, g, self.s, self.y, slot,
                                               matrix.indptr, matrix.indices, matrix.data)
        if not sy > 1e-12 * yy:
            return
        self.rho[slot], self.sks[slot] = 1.0 / sy, sks
        self.order.append(slot)
        self.spare = self.order.pop(0) if len(self.order) > MEMORY else len(self.order)
        self._orders()


def _direction(g: np.ndarray, pairs: _Memory, objective: MetricRelease,
               ) -> tuple[np.ndarray, float]:
    """L-BFGS two-loop recursion with the spring Laplacian as the initial inverse Hessian
    (the loops compiled: :func:`.kernels.lbfgs_first_loop`); returns the direction
    ``(n, 2)`` and its slope ``g.d``."""
    rhs, solve, free = objective._preconditioner()
    kernels = objective._kernels
    alphas = kernels.lbfgs_first_loop(g, pairs.s, pairs.y, pairs.rho, pairs.newest_first,
                                      free, rhs)
    solve()
    gamma = 1.0
    if pairs:  # H0 = gamma K^-1, gamma = s.Ks / s.y (exact if the Hessian is c K): no solve
        k = pairs.order[-1]
        gamma = pairs.sks[k] * pairs.rho[k]
    return kernels.lbfgs_second_loop(rhs, free, gamma, pairs.s, pairs.y, pairs.rho, alphas,
                                     pairs.oldest_first, g)


def _line_search(objective: MetricRelease, uv: np.ndarray, d: np.ndarray, t: float,
                 slope: float, value: float, guarded: np.ndarray, delta: float,
                 admissible) -> tuple[np.ndarray, float, float] | None:
    """:meth:`MetricRelease.line_search` with ``admissible(new) -> bool`` held as well and
    any scaffold or further terms in the objective: the same trials, one compiled call
    each (:meth:`MetricRelease.trial`)."""
    for _ in range(TRIALS):
        new, positive, new_value = objective.trial(uv, d, t, guarded, delta)
        if positive and admissible is not None and not admissible(new):
            positive = False
        if positive and new_value <= value + ARMIJO * t * slope:  # (inf fails)
            return new, t, new_value
        t *= 0.5
    return None


def worst_strain(objective: MetricRelease, uv: np.ndarray) -> float:
    """The largest edge strain ``|L' - L| / L`` of ``uv : (n, 2)`` (dimensionless)."""
    strain = _triangle_edge_lengths(uv, objective.faces) / objective.lengths - 1.0
    return float(np.abs(strain).max())


def strain_cap(objective: MetricRelease, uv: np.ndarray, slack: float = STRAIN_CAP_SLACK,
               ) -> float:
    """``slack`` times the largest edge strain ``|L' - L| / L`` of ``uv : (n, 2)`` (plus a
    hair, so the start itself is strictly inside)."""
    return slack * worst_strain(objective, uv) + 1e-9


def _compiled_stage(objective: MetricRelease, solver: tuple, uv: np.ndarray,
                    g: np.ndarray, value: float, guarded: np.ndarray, delta: float,
                    budget: Budget, tolerance: float, last: bool,
                    start_errors: tuple[float, float], best_uv: np.ndarray, best_sum: float,
                    min_step: float, energies: list) -> tuple:
    """One stage of :func:`polish` in compiled calls (:func:`.kernels.polish_stage`), from
    ``uv`` with its ``value`` and gradient ``g``: calls of :data:`CALL_ITERATIONS`
    iterations, or of :func:`chunk` iterations with the clock (or the progress) looked at
    between them when the budget has one (the same iterates either way). Appends the
    iterates' E_S + E_C to ``energies``; returns ``(uv, best_uv, best_sum, min_step,
    iterations, stop)``, ``stop`` ``tolerance`` when the stage ended on its own."""
    k = objective._kernels
    lp, li, lx, perm, free, kp, ki, kx, faces, edges = solver
    n, slots = len(uv), MEMORY + 1
    s, y = np.zeros((slots, n, 2)), np.zeros((slots, n, 2))
    rho, sks = np.zeros(slots), np.zeros(slots)
    ring = np.zeros(slots, dtype=np.int64)
    counts = np.zeros(3, dtype=np.int64)
    counts[k.C_HISTORY] = 1
    history = np.zeros(WINDOW + 1)
    history[0] = value
    state = np.zeros(k.S_TRIALS + 1)
    state[k.S_VALUE], state[k.S_MIN_STEP], state[k.S_BEST] = value, min_step, best_sum
    state[k.S_START_ES], state[k.S_START_EC] = start_errors
    state[k.S_SCALE] = 1e-2 * np.sqrt(objective.total_area)
    state[k.S_BELOW], state[k.S_SAFETY] = 1.0 / STEP_SAFETY, STEP_SAFETY
    state[k.S_WINDOW_TOLERANCE] = WINDOW * tolerance
    state[k.S_KEEP_LAST] = 1.0 if last else 0.0
    state[k.S_CURVATURE], state[k.S_TRIALS] = 1e-12, TRIALS
    params = objective._params(delta, True, objective.area_weight, 1.0)
    rhs = np.zeros((len(free), 2))
    scratch = np.zeros_like(rhs)
    clocked = budget.time_limit is not None or budget.progress is not None
    it = 0
    stop = "tolerance"
    while True:
        out = budget.exhausted()
        if out:
            stop = out
            break
        room = min(chunk(n) if clocked else CALL_ITERATIONS, budget.left())
        found = np.zeros(room)
        uv, g, best_uv, done, outcome = k.polish_stage(
            uv, g, best_uv, state, counts, s, y, rho, sks, ring, history, found, WINDOW,
            faces, guarded, objective.areas, edges, objective.edge_rest,
            objective.edge_faces, params, objective._scratch(), *objective._work(), free,
            rhs, scratch, lp, li, lx, perm, kp, ki, kx, room)
        if done:
            budget.spend("polish", done)
        energies.extend(found[:done].tolist())
        it += done
        if outcome == k.CONVERGED:
            break
        if outcome == k.NO_STEP:
            stop = "flip_guard"
            break
    objective._kept_at = None  # (the kernels wrote over the kept arrays)
    return uv, best_uv, float(state[k.S_BEST]), float(state[k.S_MIN_STEP]), it, stop


#: Iterations of one compiled polish call without a clock (each writes an energy into
#: a buffer of this length: a cap whatever the budget).
CALL_ITERATIONS = 1024
#: With a clock (or progress to report), the compiled polish looks at it between calls
#: of about this many vertex-iterations (:func:`chunk`).
CHUNK_WORK = 16_384
#: ... and at most this many iterations a call.
CHUNK_ITERATIONS = 32


def chunk(n: int) -> int:
    """The iterations of one compiled polish call on ``n`` vertices when the budget has a
    clock: :data:`CHUNK_WORK` over ``n``, from 1 to :data:`CHUNK_ITERATIONS` (a count,
    fixed by the mesh, so the iterates are those of one call)."""
    return max(1, min(CHUNK_ITERATIONS, CHUNK_WORK // max(n, 1)))


def polish(objective: MetricRelease, uv: np.ndarray, budget: Budget,
           tolerance: float = 1e-6, keep: str = "dominant",
           smoothing: tuple[float, ...] = SMOOTHING,
           admissible=None) -> tuple[np.ndarray, dict]:
    """Minimise the smoothed E_S + E_C from ``uv`` (see the module docstring).

    Without a scaffold, further terms or ``admissible``, and with a simplicial spring
    factor, each stage runs as compiled calls (:func:`_compiled_stage`); otherwise as the
    loop here, which takes the same steps.

    Parameters
    ----------
    objective : MetricRelease
        With its ``max_strain`` set (or None for no cap).
    uv : (n, 2) float64
        Start, input units; faces it inverts stay unguarded, all others stay positive.
    budget : Budget
        Iterations and time left.
    tolerance : float
        A stage ends when the smoothed objective falls by less than ``WINDOW *
        tolerance`` (relative) over ``WINDOW`` iterations.
    keep : {"dominant", "last"}
        ``dominant``: of all the iterates with E_S and E_C both no worse than the start's,
        the one with the least E_S + E_C (the start itself if none is; the smoothed
        objective trades one error for the other, and a user comparing patterns by either
        should never see it get worse), and each smoothed error is held under the start's
        by a penalty (:class:`MetricRelease` ``bounds``). ``last``: the final iterate,
        no bounds (for studies of the objective itself).
    smoothing : tuple of float
        The stages' ``delta`` (relative smoothing of ``|x|``), in order.
    admissible : callable, optional
        ``admissible(uv) -> bool`` the line search holds besides positivity (with holes,
        :func:`.flip_guard.overlap_guard`: no hole crosses the outline or another).

    Returns
    -------
    uv : (n, 2) float64
    info : dict
        ``stop`` (``tolerance``, ``exact``, ``iterations``, ``time_limit`` or
        ``flip_guard``), ``iterations``, ``min_step``, ``energies`` (exact E_S + E_C of
        every iterate, the start's first), ``final`` (the returned one's).
    """
    if keep not in ("dominant", "last"):
        raise ValueError(f"keep must be 'dominant' or 'last'; got {keep!r}.")
    from . import kernels

    faces = objective.faces
    uv = np.array(uv, dtype=np.float64, copy=True)
    guarded = signed_double_areas(uv, faces) > 0
    scale = np.sqrt(objective.total_area)
    start_errors = objective.errors_of(uv)
    energies = [sum(start_errors)]
    best_uv, best_sum = uv, energies[0]
    it = 0
    min_step = 1.0
    stop = "exact" if energies[0] <= EXACT_ERRORS else "tolerance"
    start_uv = uv
    stiffness = objective._spring.matrix  # K, for the L-BFGS scaling (pin rows: s is 0)
    for stage, delta in enumerate(smoothing if stop != "exact" else ()):
        # the coarse stages end sooner: the fine one's first iterations gain more
        end = tolerance * (COARSE_TOLERANCE if stage < len(smoothing) - 1 else 1.0)
        objective.bounds = None
        if keep == "dominant":  # hold both smoothed errors under the start's
            objective.evaluate(start_uv, delta, gradient=False)
            objective.bounds = tuple(BOUND_FRACTION * max(x, _TINY)
                                     for x in objective.smoothed)
        scaffold = objective.scaffold
        # the line search compiled whole when every energy is the kernels', and the whole
        # stage when the preconditioner's factor is simplicial too
        compiled = scaffold is None and not objective.terms and admissible is None
        solver = objective._compiled_solve() if compiled else None
        # with a scaffold, the first iteration rebuilds it and evaluates again
        value, g = (objective.evaluate_fused(uv, delta) if scaffold is None else
                    objective.evaluate(uv, delta, gradient=False))
        if solver is not None:
            uv, best_uv, best_sum, min_step, done, stop = _compiled_stage(
                objective, solver, uv, g, value, guarded, delta, budget, end,
                keep == "last", start_errors, best_uv, best_sum, min_step, energies)
            it += done
            if stop != "tolerance":
                break
            continue
        pairs = _Memory(len(uv))
        since = SCAFFOLD_REBUILD  # iterations since the scaffold was rebuilt
        history = [value]
        while True:
            out = budget.exhausted()
            if out:
                stop = out
                break
            if scaffold is not None and since >= SCAFFOLD_REBUILD:
                # at rest in ``uv``, the scaffold adds nothing: the history stays comparable
                try:
                    scaffold.rebuild(uv, SCAFFOLD_WEIGHT * max(
                        value - scaffold.energy(uv), 1e-12))
                except errors.SolverFailed:  # round-off let two loops touch
                    stop = "flip_guard"
                    break
                pairs.clear()
                value, g = objective.evaluate(uv, delta)
                since = 0
                if g is None:  # the scaffold cannot hold this map (round-off)
                    stop = "flip_guard"
                    break
            d, slope = _direction(g, pairs, objective)
            if not pairs or slope >= 0:  # first step, or memory lost descent: scaled K^-1 g
                if pairs:
                    pairs.clear()
                    d, slope = _direction(g, pairs, objective)
                d *= 1e-2 * scale / max(float(np.abs(d).max()), _TINY)
                slope = _dot(g, d)
            if slope >= 0:  # zero gradient
                break
            bound = kernels.flip_free_bound(uv, d, faces, guarded, 1.0 / STEP_SAFETY)
            if scaffold is not None:
                outer = scaffold.flip_free_bound(uv, d)
                if outer < min(bound, 1.0 / STEP_SAFETY):  # the scaffold caps the step
                    since = SCAFFOLD_REBUILD
                bound = min(bound, outer)
            t = safe_step(bound)
            if compiled:  # the trials and the accepted one's gradient in one call
                found = objective.line_search(uv, d, t, slope, value, guarded, delta,
                                              TRIALS)
            else:  # the gradient of the accepted trial from the square roots it kept
                found = _line_search(objective, uv, d, t, slope, value, guarded, delta,
                                     admissible)
                if found is not None:
                    found = (*found, objective.gradient(found[0], delta))
            if found is None:
                stop = "flip_guard"
                break
            new, t, new_value, new_g = found
            it += 1
            since += 1
            budget.spend("polish")
            min_step = min(min_step, t)
            pairs.offer(new, uv, new_g, g, stiffness)
            uv, value, g = new, new_value, new_g
            history.append(value)
            es, ec = objective.exact  # of ``new``, the line search's last evaluation
            energies.append(es + ec)
            if keep == "last" or (es + ec < best_sum and es <= start_errors[0]
                                  and ec <= start_errors[1]):
                best_uv, best_sum = uv, es + ec
            if len(history) > WINDOW:
                old = history[-1 - WINDOW]
                if (old - value) / max(old, _TINY) < WINDOW * end:
                    break
        if stop != "tolerance":
            break
    return best_uv, {"stop": stop, "iterations": it, "min_step": float(min_step),
                     "energies": tuple(energies), "final": best_sum}
