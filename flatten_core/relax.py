"""Energy release of a planar map: ARAP, spring or symmetric Dirichlet local/global
iterations that never invert a face.

The first two energies are minimised by alternating a local step (the best rigid motion of every
element for the current map) and a global step (one sparse linear solve whose matrix
depends only on the 3D mesh, so it is factorised once and reused every iteration):

* ``arap``: Liu, Zhang, Xu, Gotsman and Gortler, "A local/global approach to mesh
  parameterization" (SGP 2008), ``E = sum_t A_t |J_t - R_t|_F^2 / sum_t A_t`` with ``J_t``
  the 2x2 Jacobian of triangle t from its isometric 2D frame and ``R_t`` its closest
  rotation.
* ``spring``: the edge-length energy behind the paper's E_C (Wang, Smith and Yuen,
  "Surface flattening based on energy model", CAD 34, 2002), ``E = sum_e (l'_e - l_e)^2 /
  l_e / sum_e l_e``, in the local/global form of Liu et al., "Fast simulation of
  mass-spring systems" (2013): the local step fixes each edge's direction.
* ``symmetric_dirichlet``: ``E = sum_t A_t (|J_t|_F^2 + |J_t^-1|_F^2 - 4) / sum_t A_t``,
  infinite at an inverted face, minimised by SLIM's reweighted local/global step (Rabinovich,
  Poranne, Panozzo and Sorkine-Hornung, "Scalable locally injective mappings", TOG 2017):
  its anisotropic weights depend on the map, so its ``2n x 2n`` matrix (the two
  coordinates coupled) is refactorised every iteration on a fixed pattern, and a
  backtracking line search keeps the energy decreasing.

Every step moves along ``d = u_global - u`` by ``t <= 1``, capped below the first ``t`` at
which a face's signed area reaches zero (Smith and Schaefer 2015's injectivity bound), so a
map that starts without flipped faces never gets one. For fixed local rotations the global
energy is a convex quadratic in ``t`` minimised at ``t = 1``, so any ``t`` in ``(0, 1]``
lowers it, and the next local step lowers it again: the energy decreases monotonically
(for ``symmetric_dirichlet`` the line search enforces it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import scipy.sparse as sp

from . import errors
from .mesh import triangle_areas
from .mesh.topology import edge_table
from .solve import Factorization

__all__ = [
    "Energy",
    "ENERGIES",
    "RelaxReport",
    "Relaxer",
    "SymmetricDirichletRelaxer",
    "make_relaxer",
    "relax",
    "local_frames",
    "max_flip_free_step",
    "boundary_self_overlaps",
    "overlap_guard",
]

Energy = Literal["arap", "spring", "symmetric_dirichlet", "metric"]
ENERGIES: tuple[str, ...] = ("arap", "spring", "symmetric_dirichlet", "metric")

#: Fraction of the largest flip-free step taken when it is below 1 (stays off the bound).
STEP_SAFETY = 0.8
#: Cap on SLIM's squared per-face weights (singular values below about 1e-5 saturate).
MAX_SLIM_WEIGHT = 1e16
#: Relative ridge added to SLIM's proxy when round-off makes it indefinite.
RIDGE = 1e-12
#: Symmetric Dirichlet iterations of the warm start of ``spring`` (at most).
WARM_START_ITERATIONS = 100
#: Relative energy change that ends the warm start.
WARM_START_TOLERANCE = 1e-5
#: Energy below which a map counts as exact (relative to the energy's unit scale).
ENERGY_FLOOR = 1e-15


@dataclass(frozen=True)
class RelaxReport:
    """What an energy release did.

    Attributes
    ----------
    energy : {"arap", "spring", "symmetric_dirichlet"}
    start : str
        The initial map the release started from (``virtual_boundary``, ``lscm``, ...).
    iterations : int
        Local/global iterations run.
    initial_energy, final_energy : float
        Dimensionless energy of the initial map and of the result (see the module
        docstring), both in this report's energy.
    converged : bool
        Stopped on the relative energy change after a full step (or on an exact map).
    stop : {"tolerance", "exact", "iterations", "flip_guard"}
        Why it stopped: the relative energy change fell below the tolerance with a full
        step, the energy reached zero, the iteration cap, or the flip guard shrank the
        steps until the energy stopped changing (a face is pressed against inversion; the
        energy has no barrier there).
    boundary_overlaps : bool
        The boundary polygon of the result crosses itself (then the pattern overlaps
        itself even though no face is flipped).
    min_step : float
        Smallest step fraction taken (1 when the flip guard never limited a step).
    warm_start_iterations : int
        Symmetric Dirichlet iterations run before this energy's (``relax(...,
        warm_start=True)``); they are included in ``iterations``.
    energies : tuple of float
        Energy after every iteration of this energy, first entry its value at the start
        of those iterations (after any warm start).
    """

    energy: str
    start: str
    iterations: int
    initial_energy: float
    final_energy: float
    converged: bool
    stop: str
    boundary_overlaps: bool
    min_step: float
    warm_start_iterations: int = 0
    energies: tuple[float, ...] = field(repr=False, default=())

    def summary(self) -> dict[str, object]:
        """The scalar figures, for JSON."""
        return {
            "energy": self.energy,
            "start": self.start,
            "iterations": self.iterations,
            "initial_energy": self.initial_energy,
            "final_energy": self.final_energy,
            "converged": self.converged,
            "stop": self.stop,
            "boundary_overlaps": self.boundary_overlaps,
            "min_step": self.min_step,
            "warm_start_iterations": self.warm_start_iterations,
        }


def local_frames(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each triangle laid isometrically in its own plane, and its hat-function gradients.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64

    Returns
    -------
    frames : (m, 3, 2) float64
        Corner positions: corner 0 at the origin, corner 1 on the +x axis.
    gradients : (m, 3, 2) float64
        ``g_k`` with ``J_t = sum_k u_k g_k^T`` the Jacobian of any planar map ``u``.
    """
    p = vertices[faces]
    e1 = p[:, 1] - p[:, 0]
    e2 = p[:, 2] - p[:, 0]
    l1 = np.linalg.norm(e1, axis=1)
    x2 = np.einsum("ij,ij->i", e1, e2) / l1
    y2 = np.linalg.norm(np.cross(e1, e2), axis=1) / l1
    frames = np.zeros((len(faces), 3, 2))
    frames[:, 1, 0] = l1
    frames[:, 2, 0] = x2
    frames[:, 2, 1] = y2
    # inverse of X = [[l1, x2], [0, y2]] (columns are the edge vectors)
    inv = np.zeros((len(faces), 2, 2))
    inv[:, 0, 0] = 1.0 / l1
    inv[:, 0, 1] = -x2 / (l1 * y2)
    inv[:, 1, 1] = 1.0 / y2
    g = np.zeros((len(faces), 3, 2))
    g[:, 1] = inv[:, 0, :]
    g[:, 2] = inv[:, 1, :]
    g[:, 0] = -(g[:, 1] + g[:, 2])
    return frames, g


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _edge_vectors(uv: np.ndarray, corners: tuple[np.ndarray, ...]
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Per face, the planar edges from corner 0 to corners 1 and 2 as complex numbers
    ``x + iy``: two (m,) complex128 arrays. ``uv`` is (n, 2); ``corners`` are the faces'
    three (m,) vertex columns."""
    w = np.ascontiguousarray(uv, dtype=np.float64).view(np.complex128).reshape(-1)
    f0, f1, f2 = corners
    w0 = w[f0]
    return w[f1] - w0, w[f2] - w0


def _area_coefficients(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Twice the signed area of each face of ``uv + t d``, ``Im(conj(e1) e2)``, as
    ``c0 + c1 t + c2 t^2``, from the edges ``a`` of ``uv`` and ``b`` of ``d``
    (:func:`_edge_vectors`)."""
    (a1, a2), (b1, b2) = a, b
    c0 = a1.real * a2.imag - a1.imag * a2.real
    c1 = (a1.real * b2.imag - a1.imag * b2.real + b1.real * a2.imag - b1.imag * a2.real)
    c2 = b1.real * b2.imag - b1.imag * b2.real
    return c0, c1, c2


def _first_root(c0: np.ndarray, c1: np.ndarray, c2: np.ndarray,
                below: float = np.inf) -> float:
    """Smallest positive root of ``c0 + c1 t + c2 t^2`` over all faces (each (k,) float64).

    A finite ``below`` skips the faces that provably stay positive on ``[0, below]``
    (``c0 + below min(c1, 0) + below^2 min(c2, 0) > 0``): the result is then exact when it
    is at most ``below``, and otherwise only known to exceed it (most faces are skipped).
    """
    if np.isfinite(below):
        low = c0 + below * np.minimum(c1, 0.0) + (below * below) * np.minimum(c2, 0.0)
        maybe = np.flatnonzero(low <= 0)
        c0, c1, c2 = c0[maybe], c1[maybe], c2[maybe]
    scale = np.abs(c0) + np.abs(c1) + np.abs(c2)
    small = np.abs(c2) <= 1e-12 * np.maximum(scale, np.finfo(float).tiny)
    t = np.full(len(c0), np.inf)
    # linear case: c0 + c1 t = 0
    lin = small & (c1 < 0)
    t[lin] = -c0[lin] / c1[lin]
    quad = ~small
    disc = c1 * c1 - 4.0 * c2 * c0
    real = quad & (disc >= 0)
    sq = np.sqrt(np.where(real, disc, 0.0))
    # numerically stable roots: q = -(c1 + sign(c1) sq) / 2, roots q / c2 and c0 / q
    q = -0.5 * (c1 + np.where(c1 >= 0, sq, -sq))
    with np.errstate(divide="ignore", invalid="ignore"):
        r1 = np.where(real, q / c2, np.inf)
        r2 = np.where(real & (q != 0), c0 / q, np.inf)
    r1 = np.where(r1 > 0, r1, np.inf)
    r2 = np.where(r2 > 0, r2, np.inf)
    t[quad] = np.minimum(r1, r2)[quad]
    return float(t.min()) if len(t) else float("inf")


def max_flip_free_step(uv: np.ndarray, direction: np.ndarray, faces: np.ndarray,
                       guarded: np.ndarray | None = None) -> float:
    """Largest ``t`` such that ``uv + s * direction`` inverts no face for all ``s < t``.

    Twice the signed area of a face is a quadratic ``c0 + c1 t + c2 t^2`` in the step; the
    bound is its smallest positive root over the faces (``inf`` when none has one).

    Parameters
    ----------
    uv, direction : (n, 2) float64
    faces : (m, 3) int64
    guarded : (m,) bool, optional
        Faces to keep positive (default: all). Faces already inverted cannot be guarded.
    """
    f = faces if guarded is None else faces[guarded]
    corners = (f[:, 0], f[:, 1], f[:, 2])
    return _first_root(*_area_coefficients(_edge_vectors(uv, corners),
                                           _edge_vectors(direction, corners)))


def _segments_cross(p: np.ndarray, q: np.ndarray, r: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Whether segments pq and rs properly cross (arrays of shape (k, 2))."""
    d1 = _cross(q - p, r - p)
    d2 = _cross(q - p, s - p)
    d3 = _cross(s - r, p - r)
    d4 = _cross(s - r, q - r)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


class _Segments:
    """The segments of a patch's boundary loops: which vertex each starts and ends at,
    and the pairs that share a vertex (never a crossing)."""

    def __init__(self, loops) -> None:
        loops = [loops] if isinstance(loops, np.ndarray) else [np.asarray(x) for x in loops]
        self.count = len(loops)
        self.start = np.concatenate(loops).astype(np.int64)
        self.end = np.concatenate([np.roll(x, -1) for x in loops]).astype(np.int64)

    def cross(self, uv: np.ndarray) -> bool:
        """Whether two segments cross (properly) in the map ``uv : (n, 2)``.

        Sweep and prune: the segments sorted by where their boxes start along the wider
        axis, each is paired with those starting before its box ends there, and only the
        pairs whose boxes also meet across get the exact test (no all-pairs pass).
        """
        a, c = uv[self.start], uv[self.end]
        if len(a) < 4:
            return False
        lo, hi = np.minimum(a, c), np.maximum(a, c)
        axis = int(np.ptp(lo, axis=0).argmax())
        order = np.argsort(lo[:, axis], kind="stable")
        lo_s, hi_s = lo[order], hi[order]
        stop = np.searchsorted(lo_s[:, axis], hi_s[:, axis], side="right")
        count = stop - np.arange(len(order)) - 1
        i = np.repeat(np.arange(len(order)), count)
        j = i + 1 + np.arange(len(i)) - np.repeat(np.cumsum(count) - count, count)
        other = 1 - axis
        meet = (lo_s[j, other] <= hi_s[i, other]) & (lo_s[i, other] <= hi_s[j, other])
        i, j = order[i[meet]], order[j[meet]]
        apart = ((self.start[i] != self.start[j]) & (self.start[i] != self.end[j])
                 & (self.end[i] != self.start[j]) & (self.end[i] != self.end[j]))
        i, j = i[apart], j[apart]
        return bool(np.any(_segments_cross(a[i], c[i], a[j], c[j])))


def boundary_self_overlaps(uv: np.ndarray, loop) -> bool:
    """Whether the planar boundary crosses itself (all non-adjacent segment pairs).

    With every face positively oriented, a patch's map is one-to-one exactly when its
    boundary loops are simple polygons that cross none of the others (a hole crossing the
    outline or another hole), so this decides whether the pattern overlaps itself.

    Parameters
    ----------
    uv : (n, 2) float64
    loop : (b,) int64, or a sequence of them
        Boundary vertices in order; or every boundary loop of a patch (its outline and its
        holes), whose segments are then tested against each other's too.
    """
    return _Segments(loop).cross(np.asarray(uv, dtype=np.float64))


def overlap_guard(loops, uv: np.ndarray):
    """The release's guard for a patch with holes: ``admissible(uv) -> bool``, false for a
    map in which a boundary segment crosses another (a hole crossing the outline or
    another hole), or None (no guard) for one loop or a start that already crosses.

    A map whose faces are all positive and whose loops cross nowhere is one-to-one, so
    a release whose steps are held to both never makes the pattern overlap itself.
    """
    if loops is None or isinstance(loops, np.ndarray) or len(loops) < 2:
        return None
    segments = _Segments(loops)
    if segments.cross(uv):
        return None
    return lambda new: not segments.cross(new)


def _symmetric_csr(i: np.ndarray, j: np.ndarray, w: np.ndarray,
                   diag: np.ndarray) -> sp.csr_matrix:
    """The (n, n) CSR matrix ``sum_k w_k (E_ij + E_ji) + diag(diag)`` (``i != j``, (k,) int32;
    n = len(diag)), duplicates summed, sorted, exact zeros kept.

    Built as the strict upper triangle (half the entries to sort) merged row by row with its
    transpose and the diagonal; scipy's ``U + U.T`` would drop exact zeros, and a different
    pattern can change CHOLMOD's ordering (AMD, or METIS at 5 s more on the 1M height field).
    """
    n = len(diag)
    up = sp.csr_matrix((w, (np.minimum(i, j), np.maximum(i, j))), shape=(n, n))
    low = up.T.tocsr()
    n_low, n_up = np.diff(low.indptr), np.diff(up.indptr)
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(n_low + n_up + 1, out=indptr[1:])
    at_diag = indptr[:-1] + n_low  # row r: its lower part, the diagonal, its upper part
    at_low = np.repeat(indptr[:-1] - low.indptr[:-1], n_low) + np.arange(low.nnz)
    at_up = np.repeat(at_diag + 1 - up.indptr[:-1], n_up) + np.arange(up.nnz)
    indices = np.zeros(indptr[-1], dtype=np.int32)
    data = np.zeros(indptr[-1])
    indices[at_low], data[at_low] = low.indices, low.data
    indices[at_diag], data[at_diag] = np.arange(n), diag
    indices[at_up], data[at_up] = up.indices, up.data
    return sp.csr_matrix((data, indices, indptr.astype(np.int32)), shape=(n, n))


class Relaxer:
    """The release of one mesh with one energy: the global matrix built and factorised once.

    Parameters
    ----------
    vertices : (n, 3) float64
        The 3D surface (its triangles are the rest shape).
    faces : (m, 3) int64
    energy : {"arap", "spring"}
    pin : int
        Vertex held in place (both energies are invariant under translation).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, energy: str = "arap",
                 pin: int = 0) -> None:
        if energy not in ("arap", "spring"):
            raise errors.InvalidOption(
                f"relax energy must be one of {', '.join(ENERGIES)}; got {energy!r} "
                "(symmetric_dirichlet is SymmetricDirichletRelaxer).")
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        self.energy = energy
        n = len(self.vertices)
        self.pin = int(pin)
        self._corners = tuple(np.ascontiguousarray(self.faces[:, k]) for k in range(3))
        if energy == "arap":
            k = self._arap_setup()
        else:
            self.edges = edge_table(self.faces).edges
            d = self.vertices[self.edges[:, 0]] - self.vertices[self.edges[:, 1]]
            self.lengths = np.linalg.norm(d, axis=1)
            self.total = float(self.lengths.sum())
            self.w = 1.0 / self.lengths
            i, j = self.edges[:, 0], self.edges[:, 1]
            w = self.w
            k = sp.csr_matrix((np.concatenate([w, w, -w, -w]),
                               (np.concatenate([i, j, i, j]), np.concatenate([i, j, j, i]))),
                              shape=(n, n))
        self.matrix = k
        # (map, its edges, ARAP's (rotations, energy) or None): the last map seen
        self._cache: tuple | None = None
        free = np.ones(n, dtype=bool)
        free[self.pin] = False
        self.free = np.flatnonzero(free)
        rows = k[self.free]
        self._k_fp = rows[:, [self.pin]]
        # ordered by a nested dissection of the 3D positions, as the initial maps are:
        # 1M height field, setup + 10 ARAP iterations 14.1-15.0 -> 12.5-12.6 s CPU
        self.factor = Factorization(rows[:, self.free], symmetric=True,
                                    points=self.vertices[self.free])

    def _arap_setup(self) -> sp.csr_matrix:
        """Per-face constants of the local step, the rhs operator and the (n, n) cotangent
        matrix.

        Each triangle in its isometric frame has corners 0, ``l1`` and ``x2 + i y2``
        (complex); its area-weighted hat gradients ``A G_k`` (complex ``gx + i gy``) are
        ``(-y2 + i (x2 - l1)) / 2``, ``(y2 - i x2) / 2`` and ``i l1 / 2``. A planar map
        acts on the frame as ``v -> a v + b conj(v)`` with ``a = sum_k u_k conj(G_k) / 2``
        (its closest rotation is ``a / |a|``) and ``b = sum_k u_k G_k / 2``.
        """
        f0, f1, f2 = self._corners
        n, m = len(self.vertices), len(self.faces)
        v = [np.ascontiguousarray(self.vertices[:, c]) for c in range(3)]
        e1 = [c[f1] - c[f0] for c in v]
        e2 = [c[f2] - c[f0] for c in v]
        l1 = np.sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2])
        dot = e1[0] * e2[0] + e1[1] * e2[1] + e1[2] * e2[2]
        cross = np.sqrt((e1[1] * e2[2] - e1[2] * e2[1]) ** 2
                        + (e1[2] * e2[0] - e1[0] * e2[2]) ** 2
                        + (e1[0] * e2[1] - e1[1] * e2[0]) ** 2)
        x2, y2 = dot / l1, cross / l1
        self.areas = 0.5 * cross
        self.total = float(self.areas.sum())
        self._weight = 2.0 * self.areas / self.total  # energy = sum w ((|a| - 1)^2 + |b|^2)
        # a, b from the planar edges: (e1 (y2 +- i x2) -+ i l1 e2) / 4A
        quarter = 0.5 / cross
        self._ky, self._kx, self._kl = y2 * quarter, x2 * quarter, l1 * quarter
        # complex rhs operator (n, m): column t holds A_t G_k at its corners' rows
        g0y, g1y, g2y = 0.5 * (x2 - l1), -0.5 * x2, 0.5 * l1  # imaginary parts of A G_k
        h = 0.5 * y2  # real parts: -h, h, 0
        ag = np.zeros((m, 3), dtype=np.complex128)
        ag.real[:, 0], ag.real[:, 1] = -h, h
        ag.imag[:, 0], ag.imag[:, 1], ag.imag[:, 2] = g0y, g1y, g2y
        self._rhs_operator = sp.csc_matrix(
            (ag.reshape(-1), self.faces.astype(np.int32).reshape(-1),
             np.arange(0, 3 * m + 1, 3, dtype=np.int32)), shape=(n, m))
        # K_ij = sum_t (A g_i . A g_j) / A over the faces' corner pairs; rows sum to 0
        inv = 1.0 / self.areas
        w = np.concatenate([(g0y * g1y - h * h) * inv, g1y * g2y * inv, g2y * g0y * inv])
        i = np.concatenate([f0, f1, f2]).astype(np.int32)
        j = np.concatenate([f1, f2, f0]).astype(np.int32)
        diag = -(np.bincount(i, weights=w, minlength=n) + np.bincount(j, weights=w, minlength=n))
        return _symmetric_csr(i, j, w, diag)

    # ---- local step and energy -------------------------------------------------------
    def _edges(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Edges of the map ``uv`` (:func:`_edge_vectors`), cached for the last map."""
        if self._cache is None or self._cache[0] is not uv:
            self._cache = (uv, _edge_vectors(uv, self._corners), None)
        return self._cache[1]

    def _rotations(self, uv: np.ndarray) -> tuple[np.ndarray, float]:
        """Per face the closest rotation ``a / |a|`` as a unit complex number ((m,)
        complex128), and the energy ``sum_t A_t |J_t - R_t|_F^2 / sum_t A_t`` with
        ``|J - R|_F^2 = 2 (|a| - 1)^2 + 2 |b|^2`` (see :meth:`_arap_setup`).

        Cached with the map's edges, since :func:`relax` evaluates the energy of the map
        it steps from next.
        """
        e1, e2 = self._edges(uv)
        if self._cache[2] is not None:
            return self._cache[2]
        p1, q1, p2, q2 = e1.real, e1.imag, e2.real, e2.imag
        br, bi = p1 * self._ky, q1 * self._ky
        u = q2 * self._kl
        u -= q1 * self._kx
        v = p1 * self._kx
        v -= p2 * self._kl
        a = np.zeros(len(p1), dtype=np.complex128)
        ar, ai = a.real, a.imag
        np.add(br, u, out=ar)
        np.add(bi, v, out=ai)
        br -= u
        bi -= v
        h = np.abs(a)
        br *= br
        bi *= bi
        br += bi
        # einsum, not np.dot: OpenBLAS's threaded ddot costs more than it saves on a shared
        # machine (this call: 65 instead of 79 ms CPU at 2M faces)
        energy = float(np.einsum("i,i->", self._weight, (h - 1.0) ** 2)
                       + np.einsum("i,i->", self._weight, br))
        if not h.all():  # a = 0 (a degenerate or inverted face): any rotation is closest
            ar[h == 0], h[h == 0] = 1.0, 1.0
        ar /= h
        ai /= h
        out = (a, energy)
        self._cache = (uv, self._cache[1], out)
        return out

    def _directions(self, uv: np.ndarray) -> np.ndarray:
        """Rest-length edge vectors along the current edges (spring local step)."""
        d = uv[self.edges[:, 0]] - uv[self.edges[:, 1]]
        n = np.linalg.norm(d, axis=1)
        # a collapsed edge keeps an arbitrary direction (it cannot occur without a flip)
        unit = np.where(n[:, None] > 0, d / np.where(n > 0, n, 1.0)[:, None],
                        np.array([1.0, 0.0]))
        return unit * self.lengths[:, None]

    def energy_of(self, uv: np.ndarray) -> float:
        """The dimensionless energy of a map ``uv : (n, 2)`` (local step already optimal)."""
        uv = np.asarray(uv, dtype=np.float64)
        if self.energy == "arap":
            return self._rotations(uv)[1]
        d = uv[self.edges[:, 0]] - uv[self.edges[:, 1]]
        stretch = np.linalg.norm(d, axis=1) - self.lengths
        return float((self.w * stretch * stretch).sum() / self.total)

    # ---- global step -----------------------------------------------------------------
    def global_step(self, uv: np.ndarray) -> np.ndarray:
        """The map minimising the energy with the local rigid motions of ``uv`` fixed."""
        n = len(uv)
        if self.energy == "arap":
            # rhs_k += A_t R_t g_k, in complex numbers A_t G_k z_t with z_t the rotation
            rhs = (self._rhs_operator @ self._rotations(uv)[0]).view(np.float64).reshape(n, 2)
        else:
            wd = self.w[:, None] * self._directions(uv)
            rhs = np.zeros((n, 2))
            for c in range(2):
                rhs[:, c] = (np.bincount(self.edges[:, 0], weights=wd[:, c], minlength=n)
                             - np.bincount(self.edges[:, 1], weights=wd[:, c], minlength=n))
        out = np.array(uv, dtype=np.float64, copy=True)
        b = rhs[self.free] - self._k_fp @ uv[[self.pin]]
        out[self.free] = self.factor.solve(b)
        return out

    def step(self, uv: np.ndarray, guarded: np.ndarray,
             admissible=None) -> tuple[np.ndarray, float]:
        """One local/global iteration with the flip guard; returns the new map and ``t``.

        The full step's edges give the direction's (``e(uv + d) - e(uv)``, exact up to
        round-off, which only moves the bound by as much) and, when the bound allows the
        full step, the new map's edges for its positivity check and next local step.
        ``admissible`` (:func:`overlap_guard`) halves the step too until it holds.
        """
        e = self._edges(uv)
        d = self.global_step(uv) - uv
        new = uv + d
        e_new = _edge_vectors(new, self._corners)
        coeffs = _area_coefficients(e, (e_new[0] - e[0], e_new[1] - e[1]))
        every = bool(guarded.all())
        if not every:
            coeffs = tuple(c[guarded] for c in coeffs)
        t_max = _first_root(*coeffs, below=1.0 / STEP_SAFETY)
        t = 1.0 if t_max > 1.0 / STEP_SAFETY else min(1.0, STEP_SAFETY * t_max)
        # guard against round-off at the bound: halve until every guarded face is positive
        for _ in range(30):
            if t < 1.0:
                new = uv + t * d
                e_new = _edge_vectors(new, self._corners)
            signed2 = e_new[0].real * e_new[1].imag - e_new[0].imag * e_new[1].real
            if (np.all(signed2 > 0) if every else np.all(signed2[guarded] > 0)) and (
                    admissible is None or admissible(new)):
                self._cache = (new, e_new, None)  # relax() asks for its energy next
                return new, t
            t *= 0.5
        return uv, 0.0  # pragma: no cover - the bound above makes this unreachable


def _svd2(j: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-form signed SVD of (m, 2, 2) Jacobians: angles phi, theta and (m, 2) sigma
    with ``J = Rot(phi) diag(sigma) Rot(theta)``, sigma_2 < 0 for an inverted face."""
    e = 0.5 * (j[:, 0, 0] + j[:, 1, 1])
    f = 0.5 * (j[:, 0, 0] - j[:, 1, 1])
    g = 0.5 * (j[:, 1, 0] + j[:, 0, 1])
    h = 0.5 * (j[:, 1, 0] - j[:, 0, 1])
    q, r = np.hypot(e, h), np.hypot(f, g)
    a1, a2 = np.arctan2(g, f), np.arctan2(h, e)
    return 0.5 * (a2 + a1), 0.5 * (a2 - a1), np.stack([q + r, q - r], axis=1)


def _rot(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([np.stack([c, -s], axis=1), np.stack([s, c], axis=1)], axis=1)


class SymmetricDirichletRelaxer:
    """SLIM iterations on the symmetric Dirichlet energy (see the module docstring).

    The proxy of every iteration is a ``2(n-1) x 2(n-1)`` system coupling the two planar
    coordinates (SLIM's anisotropic weights); its sparsity pattern is fixed, so the
    pattern and the map from per-face entries to it are built here once, and the
    factorisation reuses its symbolic analysis where the backend allows
    (:meth:`~flatten_core.solve.Factorization.refactorise`).

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    pin : int
        Vertex held in place (the energy is invariant under translation).
    """

    energy = "symmetric_dirichlet"

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, pin: int = 0) -> None:
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        self.areas = triangle_areas(self.vertices, self.faces)
        self.total = float(self.areas.sum())
        _, self.grads = local_frames(self.vertices, self.faces)
        n, m = len(self.vertices), len(self.faces)
        self.n = n
        self.pin = int(pin)
        free = np.ones(n, dtype=bool)
        free[self.pin] = False
        self.free = np.flatnonzero(free)
        # per face, G_kl = g_k . g_l: the Hessian block of corner pair (k, l) and coordinate
        # pair (s, s') is A_t (W_t^2)_ss' G_kl
        self._gg = np.einsum("mid,mjd->mij", self.grads, self.grads).reshape(m, 9)
        rows = np.repeat(self.faces, 3, axis=1).reshape(-1)
        cols = np.tile(self.faces, (1, 3)).reshape(-1)
        # the n x n pattern shared by the three blocks (uu, uv = vu, vv) ...
        key, self._inv = np.unique(rows * n + cols, return_inverse=True)
        self._inv = self._inv.astype(np.intp).reshape(-1)
        nnz = len(key)
        self._nnz = nnz
        block = sp.csr_matrix((np.arange(1, nnz + 1, dtype=np.float64),
                               (key // n, key % n)), shape=(n, n))
        # ... laid out as [[uu, uv], [uv, vv]] with the pinned vertex's two rows and
        # columns removed; ``_take`` maps the free system's entries to the blocks' values
        full = sp.bmat([[block, block + nnz * _pattern(block)],
                        [block + nnz * _pattern(block), block + 2 * nnz * _pattern(block)]],
                       format="csr")
        dofs = np.concatenate([self.free, n + self.free])
        pinned = np.array([self.pin, n + self.pin])
        rows_f = full[dofs]
        k_ff = rows_f[:, dofs]
        k_fp = rows_f[:, pinned]
        self._k_ff = k_ff
        self._take = np.rint(k_ff.data).astype(np.intp) - 1
        self._k_fp = k_fp
        self._take_fp = np.rint(k_fp.data).astype(np.intp) - 1
        self._fcat = self.faces.T.reshape(-1)  # corner-major, matching the rhs below
        self._factor: Factorization | None = None

    def jacobians(self, uv: np.ndarray) -> np.ndarray:
        """(m, 2, 2) Jacobians of the map on each face."""
        return np.einsum("mkr,mkd->mrd", uv[self.faces], self.grads)

    def energy_of(self, uv: np.ndarray) -> float:
        """Dimensionless symmetric Dirichlet energy (``inf`` if a face is inverted)."""
        _, _, sig = _svd2(self.jacobians(np.asarray(uv, dtype=np.float64)))
        if np.any(sig[:, 1] <= 0):
            return float("inf")
        per = (sig ** 2 + sig ** -2.0).sum(axis=1) - 4.0
        return float((self.areas * per).sum() / self.total)

    def global_step(self, uv: np.ndarray) -> np.ndarray:
        """The minimiser of SLIM's reweighted proxy ``sum_t A_t |W_t (J_t - R_t)|_F^2``.

        With ``J_t = U diag(s) V^T``, ``R_t = U V^T`` and ``W_t = U diag(w) U^T``,
        ``w_i^2 = (s_i + 1)(s_i^2 + 1) / s_i^3`` for the symmetric Dirichlet energy
        (Rabinovich et al. 2017, Sec. 4-5): its Hessian couples the coordinates through
        ``W_t^2``, so the system is the ``2n`` one built in ``__init__``, refactorised
        every iteration. The line search in :meth:`step` on the true energy makes it a
        descent method.
        """
        n = self.n
        phi, theta, sig = _svd2(self.jacobians(uv))
        s = np.maximum(sig, 1e-8)
        w2 = np.minimum((s + 1.0) * (s * s + 1.0) / s ** 3, MAX_SLIM_WEIGHT)
        c, sn = np.cos(phi), np.sin(phi)
        # A_t W_t^2 = A_t U diag(w^2) U^T, U = Rot(phi)
        a00 = self.areas * (c * c * w2[:, 0] + sn * sn * w2[:, 1])
        a01 = self.areas * (c * sn * (w2[:, 0] - w2[:, 1]))
        a11 = self.areas * (sn * sn * w2[:, 0] + c * c * w2[:, 1])
        vals = np.concatenate([np.bincount(self._inv, weights=(a[:, None] * self._gg).reshape(-1),
                                           minlength=self._nnz) for a in (a00, a01, a11)])
        k_ff = sp.csr_matrix((vals[self._take], self._k_ff.indices, self._k_ff.indptr),
                             shape=self._k_ff.shape)
        k_fp = sp.csr_matrix((vals[self._take_fp], self._k_fp.indices, self._k_fp.indptr),
                             shape=self._k_fp.shape)
        # rhs of corner k, coordinate r: (A_t W_t^2 R_t g_k)_r, R_t = Rot(phi + theta)
        ang = phi + theta
        rc, rs = np.cos(ang), np.sin(ang)
        m00, m01 = a00 * rc + a01 * rs, -a00 * rs + a01 * rc  # (A W^2 R), row 0
        m10, m11 = a01 * rc + a11 * rs, -a01 * rs + a11 * rc  # row 1
        gx, gy = self.grads[:, :, 0], self.grads[:, :, 1]  # (m, 3)
        wx = (m00[:, None] * gx + m01[:, None] * gy).T.reshape(-1)
        wy = (m10[:, None] * gx + m11[:, None] * gy).T.reshape(-1)
        rhs = np.concatenate([np.bincount(self._fcat, weights=wx, minlength=n)[self.free],
                              np.bincount(self._fcat, weights=wy, minlength=n)[self.free]])
        b = rhs - k_fp @ uv[self.pin]
        out = np.array(uv, dtype=np.float64, copy=True)
        ridge = 0.0
        eye = sp.identity(k_ff.shape[0], format="csr")
        scale = float(k_ff.diagonal().max())
        nf = len(self.free)
        for _ in range(4):
            try:
                matrix = k_ff if ridge == 0.0 else k_ff + ridge * eye
                if ridge == 0.0 and self._factor is not None:
                    self._factor.refactorise(matrix)
                else:
                    self._factor = Factorization(matrix, symmetric=True)
                x = self._factor.solve(b)
                out[self.free, 0] = x[:nf]
                out[self.free, 1] = x[nf:]
                return out
            except (errors.SolverFailed, ValueError):
                # round-off made the proxy indefinite: a relative ridge restores it (it
                # only shortens the step; the line search still guarantees a decrease)
                self._factor = None
                ridge = RIDGE * scale if ridge == 0.0 else 1e3 * ridge
        raise errors.SolverFailed("The symmetric Dirichlet proxy could not be factorised; "
                                  "the initial map is nearly collapsed.")

    def step(self, uv: np.ndarray, guarded: np.ndarray,
             admissible=None) -> tuple[np.ndarray, float]:
        """One SLIM iteration: flip-capped, then halved until the energy decreases (and
        ``admissible``, :func:`overlap_guard`, holds)."""
        target = self.global_step(uv)
        d = target - uv
        t_max = max_flip_free_step(uv, d, self.faces, guarded)
        t = 1.0 if t_max > 1.0 / STEP_SAFETY else min(1.0, STEP_SAFETY * t_max)
        e0 = self.energy_of(uv) if np.all(guarded) else np.inf
        for _ in range(40):
            new = uv + t * d
            if np.all(_signed2(new, self.faces[guarded]) > 0) and (
                    not np.isfinite(e0) or self.energy_of(new) <= e0) and (
                    admissible is None or admissible(new)):
                return new, t
            t *= 0.5
        return uv, 0.0


def _pattern(matrix: sp.csr_matrix) -> sp.csr_matrix:
    """The same sparsity pattern with every stored value 1."""
    return sp.csr_matrix((np.ones_like(matrix.data), matrix.indices, matrix.indptr),
                         shape=matrix.shape)


def make_relaxer(vertices: np.ndarray, faces: np.ndarray, energy: str):
    """The local/global relaxer of ``arap``, ``spring`` or ``symmetric_dirichlet`` for this
    mesh (``metric`` is :class:`flatten_core.metric_release.MetricRelaxer`)."""
    if energy == "symmetric_dirichlet":
        return SymmetricDirichletRelaxer(vertices, faces)
    return Relaxer(vertices, faces, energy)


def _signed2(uv: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Twice the signed area of each face."""
    ux, uy = uv[:, 0], uv[:, 1]
    f0, f1, f2 = faces[:, 0], faces[:, 1], faces[:, 2]
    return ((ux[f1] - ux[f0]) * (uy[f2] - uy[f0])
            - (uy[f1] - uy[f0]) * (ux[f2] - ux[f0]))


def relax(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, energy: str = "arap",
          max_iterations: int = 100, tolerance: float = 1e-6,
          loop: np.ndarray | None = None, relaxer: Relaxer | None = None,
          warm_start: bool = False, start: str = "given",
          ) -> tuple[np.ndarray, RelaxReport]:
    """Release the strain of a planar map ``uv`` of ``(vertices, faces)`` without flips.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    uv : (n, 2) float64
        Initial map, input units (any map: virtual boundary, LSCM, ...). Faces it already
        inverts are not guarded (and reported by the metrics); all others stay positive.
    energy : {"arap", "spring", "symmetric_dirichlet", "metric"}
        ``metric``: see :func:`flatten_core.metric_release.relax_metric` (``relaxer``
        and ``warm_start`` do not apply).
    max_iterations : int
        Cap on iterations.
    tolerance : float
        Stop when ``(E_prev - E) / E_prev`` falls below this.
    loop : (b,) int64 or a sequence of them, optional
        Boundary loop(s), for the self-overlap report (skipped when absent); a patch with
        holes passes all its loops, and then no step lets a hole cross the outline or
        another hole (:func:`overlap_guard`).
    relaxer : Relaxer, optional
        A prebuilt one for this mesh and energy (reuses its factorisation).
    start : str
        Name of the initial map, for the report.
    warm_start : bool
        For ``spring``: run up to ``WARM_START_ITERATIONS`` symmetric Dirichlet (SLIM)
        iterations first (tolerance ``max(tolerance, WARM_START_TOLERANCE)``) and start
        from their result. The springs alone, like ARAP, stall against the flip guard on
        a strongly compressed start (a deep patch); the symmetric Dirichlet energy, infinite
        at inversion, opens it up first (measured in docs/accuracy.md). The warm start's
        iterations count against ``max_iterations``.

    Returns
    -------
    uv : (n, 2) float64
        The released map, true scale (input units).
    report : RelaxReport
    """
    if energy == "metric":  # L-BFGS on E_S + E_C after the balanced releases
        from .metric_release import relax_metric

        return relax_metric(vertices, faces, uv, max_iterations, tolerance, loop, start)
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    uv = np.array(uv, dtype=np.float64, copy=True)
    if relaxer is None:
        relaxer = make_relaxer(vertices, faces, energy)
    initial_energy = relaxer.energy_of(uv)
    warm = 0
    if warm_start and relaxer.energy == "spring":
        uv, first = relax(vertices, faces, uv, "symmetric_dirichlet",
                          min(max_iterations, WARM_START_ITERATIONS),
                          max(tolerance, WARM_START_TOLERANCE), loop=loop)
        warm = first.iterations
        max_iterations = max(0, max_iterations - warm)
    guarded = _signed2(uv, faces) > 0
    admissible = overlap_guard(loop, uv)  # holes: none may cross the outline or another
    energies = [relaxer.energy_of(uv)]
    stop = "exact" if energies[0] <= ENERGY_FLOOR else ""
    min_step = 1.0
    it = 0
    while not stop:
        if it >= max_iterations:
            stop = "iterations"
            break
        new, t = relaxer.step(uv, guarded, admissible)
        e = relaxer.energy_of(new)
        it += 1
        if t == 0.0 or e > energies[-1]:  # no admissible progress (round-off only)
            stop = "flip_guard" if t < 1.0 else "tolerance"
            break
        min_step = min(min_step, t)
        uv = new
        change = (energies[-1] - e) / max(energies[-1], np.finfo(float).tiny)
        energies.append(e)
        if e <= ENERGY_FLOOR:
            stop = "exact"
        elif change < tolerance:
            stop = "tolerance" if t == 1.0 else "flip_guard"
    if not np.all(np.isfinite(uv)):
        raise errors.SolverFailed("The energy release produced non-finite coordinates.")
    overlaps = bool(boundary_self_overlaps(uv, loop)) if loop is not None else False
    report = RelaxReport(energy=relaxer.energy, start=start, iterations=it + warm,
                         initial_energy=initial_energy, final_energy=energies[-1],
                         converged=stop in ("tolerance", "exact"), stop=stop,
                         boundary_overlaps=overlaps,
                         min_step=float(min_step), warm_start_iterations=warm,
                         energies=tuple(energies))
    return uv, report
