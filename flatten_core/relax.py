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
  its weights depend on the map, so its matrix is refactorised every iteration (isotropic
  weights, see ``SymmetricDirichletRelaxer.global_step``), and a backtracking line search
  keeps the energy decreasing.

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
from .solve import Factorization
from .topology import edge_table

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
]

Energy = Literal["arap", "spring", "symmetric_dirichlet"]
ENERGIES: tuple[str, ...] = ("arap", "spring", "symmetric_dirichlet")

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


def _first_roots(c0: np.ndarray, c1: np.ndarray, c2: np.ndarray) -> np.ndarray:
    """Smallest positive root of ``c0 + c1 t + c2 t^2`` per face (``inf`` when none)."""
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
    return t


def _face_edges(uv: np.ndarray, corners: list[np.ndarray]) -> tuple[np.ndarray, ...]:
    """``(e1x, e1y, e2x, e2y, s)`` of a map ``uv : (n, 2)``: per face ``u_1 - u_0``,
    ``u_2 - u_0`` and twice the signed area, with ``corners`` the faces' (m,) columns."""
    f0, f1, f2 = corners
    out = []
    for col in (np.ascontiguousarray(uv[:, 0]), np.ascontiguousarray(uv[:, 1])):
        base = col[f0]
        out.append((col[f1] - base, col[f2] - base))
    (e1x, e2x), (e1y, e2y) = out
    return e1x, e1y, e2x, e2y, e1x * e2y - e1y * e2x


def _flip_free_bound(a1x, a1y, a2x, a2y, b1x, b1y, b2x, b2y,
                     guarded: np.ndarray | None = None, limit: float = np.inf,
                     c0: np.ndarray | None = None) -> float:
    """:func:`max_flip_free_step` from the edge vectors of the map (a) and the step (b).

    With a finite ``limit`` only faces that can reach zero area for some ``t`` in ``[0,
    2 limit]`` get their roots solved (the others are bounded below there by ``c0 +
    min(c1, 0) 2 limit + min(c2, 0) (2 limit)^2 > 0``); the result is the same whenever
    it is at most ``limit``, and some value above ``limit`` otherwise. ``c0``, when
    given, is ``a1x * a2y - a1y * a2x`` already computed.
    """
    c0 = a1x * a2y - a1y * a2x if c0 is None else c0
    c1 = a1x * b2y - a1y * b2x + b1x * a2y - b1y * a2x
    c2 = b1x * b2y - b1y * b2x
    if np.isfinite(limit):
        reach = 2.0 * limit
        keep = ~(c0 + np.minimum(c1, 0.0) * reach + np.minimum(c2, 0.0) * (reach * reach)
                 > 0)
        if guarded is not None:
            keep &= guarded
        c0, c1, c2 = c0[keep], c1[keep], c2[keep]
    elif guarded is not None:
        c0, c1, c2 = c0[guarded], c1[guarded], c2[guarded]
    t = _first_roots(c0, c1, c2)
    return float(t.min()) if len(t) else float("inf")


def max_flip_free_step(uv: np.ndarray, direction: np.ndarray, faces: np.ndarray,
                       guarded: np.ndarray | None = None, limit: float = np.inf) -> float:
    """Largest ``t`` such that ``uv + s * direction`` inverts no face for all ``s < t``.

    Twice the signed area of a face is a quadratic ``c0 + c1 t + c2 t^2`` in the step; the
    bound is its smallest positive root over the faces (``inf`` when none has one).

    Parameters
    ----------
    uv, direction : (n, 2) float64
    faces : (m, 3) int64
    guarded : (m,) bool, optional
        Faces to keep positive (default: all). Faces already inverted cannot be guarded.
    limit : float, optional
        Only bounds up to this matter to the caller: a bound above it may be reported as
        any value above it (``inf``), which spares solving the quadratics of faces that
        stay far from inversion. Bounds at most ``limit`` are exact.
    """
    f = faces if guarded is None else faces[guarded]
    f0, f1, f2 = f[:, 0], f[:, 1], f[:, 2]
    ux, uy, dx, dy = uv[:, 0], uv[:, 1], direction[:, 0], direction[:, 1]
    return _flip_free_bound(ux[f1] - ux[f0], uy[f1] - uy[f0], ux[f2] - ux[f0],
                            uy[f2] - uy[f0], dx[f1] - dx[f0], dy[f1] - dy[f0],
                            dx[f2] - dx[f0], dy[f2] - dy[f0], limit=limit)


def _gradient_columns(vertices: np.ndarray,
                      corners: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
    """:func:`local_frames`' gradients as contiguous columns ``[(g_kx, g_ky)]``, k = 0..2.

    The same arithmetic on (m,) columns instead of (m, 3) rows (no strided temporaries).
    """
    cols = np.ascontiguousarray(vertices.T)
    f0, f1, f2 = corners
    e1 = [c[f1] - c[f0] for c in cols]
    e2 = [c[f2] - c[f0] for c in cols]
    l1 = np.sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2])
    x2 = (e1[0] * e2[0] + e1[1] * e2[1] + e1[2] * e2[2]) / l1
    cx = e1[1] * e2[2] - e1[2] * e2[1]
    cy = e1[2] * e2[0] - e1[0] * e2[2]
    cz = e1[0] * e2[1] - e1[1] * e2[0]
    y2 = np.sqrt(cx * cx + cy * cy + cz * cz) / l1
    # inverse of X = [[l1, x2], [0, y2]]: its rows are g_1 and g_2; g_0 = -(g_1 + g_2)
    g1 = (1.0 / l1, -x2 / (l1 * y2))
    g2 = (np.zeros_like(l1), 1.0 / y2)
    g0 = (-g1[0], -(g1[1] + g2[1]))
    return [g0, g1, g2]


def _segments_cross(p: np.ndarray, q: np.ndarray, r: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Whether segments pq and rs properly cross (arrays of shape (k, 2))."""
    d1 = _cross(q - p, r - p)
    d2 = _cross(q - p, s - p)
    d3 = _cross(s - r, p - r)
    d4 = _cross(s - r, q - r)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


def boundary_self_overlaps(uv: np.ndarray, loop: np.ndarray, chunk: int = 2_000_000) -> bool:
    """Whether the planar boundary polygon crosses itself (all non-adjacent segment pairs).

    With every face positively oriented, a disk's map is one-to-one exactly when its
    boundary is a simple polygon, so this decides whether the pattern overlaps itself.

    Parameters
    ----------
    uv : (n, 2) float64
    loop : (b,) int64
        Boundary vertices in order.
    chunk : int
        Segment pairs tested per vectorised batch (bounds memory).
    """
    pts = uv[loop]
    b = len(loop)
    if b < 4:
        return False
    a, c = pts, np.roll(pts, -1, axis=0)
    lo = np.minimum(a, c)
    hi = np.maximum(a, c)
    rows = max(1, chunk // b)
    for start in range(0, b, rows):
        i = np.arange(start, min(b, start + rows))
        ii, jj = np.meshgrid(i, np.arange(b), indexing="ij")
        keep = (jj > ii + 1) & ~((ii == 0) & (jj == b - 1))
        ii, jj = ii[keep], jj[keep]
        box = np.all((lo[ii] <= hi[jj]) & (lo[jj] <= hi[ii]), axis=1)
        ii, jj = ii[box], jj[box]
        if np.any(_segments_cross(a[ii], c[ii], a[jj], c[jj])):
            return True
    return False


class Relaxer:
    """The release of one mesh with one energy: the global matrix built and factorised once.

    Built for a million faces: the matrix is assembled without the pinned vertex's row
    and column (ids shifted past it, so the free system keeps the free vertices' order),
    the ARAP right-hand side is one sparse product with a matrix built here, and a map's
    per-face edge vectors are gathered once and shared by the local step, the flip bound,
    the orientation check and the energy (cached for the map :func:`relax` steps from).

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
        n, m = len(self.vertices), len(self.faces)
        self.pin = int(pin)
        free = np.ones(n, dtype=bool)
        free[self.pin] = False
        self.free = np.flatnonzero(free)
        # ids with the pin moved last: the free system is the leading (n - 1) block
        index = np.int32 if max(n, 2 * m) < 2 ** 31 - 1 else np.int64
        ids = np.arange(n, dtype=index)
        last = ids - (ids > self.pin).astype(index)
        last[self.pin] = n - 1
        self._fc = [np.ascontiguousarray(self.faces[:, k]) for k in range(3)]
        if energy == "arap":
            self.areas = triangle_areas(self.vertices, self.faces)
            self.total = float(self.areas.sum())
            g = _gradient_columns(self.vertices, self._fc)  # [(g_kx, g_ky)], g_2x = 0
            # J_t = [e_1 e_2] X^-1 and X^-1 = [[g_1x, g_1y], [0, g_2y]] (local_frames)
            self._inv = (g[1][0], g[1][1], g[2][1])
            ag = [(self.areas * gx, self.areas * gy) for gx, gy in g]
            fl = [last[f] for f in self._fc]
            # K = sum_t A_t G_t^T G_t: entry (k, l) of face t is A_t g_k . g_l (ARAP's
            # cotangent Laplacian); each off-diagonal value serves both triangles
            off = [ag[k][0] * g[q][0] + ag[k][1] * g[q][1] for k, q in ((0, 1), (1, 2), (2, 0))]
            diag = np.bincount(np.concatenate(fl), minlength=n, weights=np.concatenate(
                [ag[k][0] * g[k][0] + ag[k][1] * g[k][1] for k in range(3)]))
            rows = [fl[0], fl[1], fl[1], fl[2], fl[2], fl[0]]
            cols = [fl[1], fl[0], fl[2], fl[1], fl[0], fl[2]]
            vals = [off[0], off[0], off[1], off[1], off[2], off[2]]
            # rhs = sum_t A_t R_t g_k at corner k = B [c; s] (x) and B [-s; c] (y) with
            # B = [A g_kx | A g_ky]: column t holds face t's corners (g_2x = 0 left out),
            # laid out as CSC directly (no sort)
            self._rhs_matrix = sp.csc_matrix(
                (np.concatenate([np.stack([ag[0][0], ag[1][0]], axis=1).reshape(-1),
                                 np.stack([ag[0][1], ag[1][1], ag[2][1]], axis=1).reshape(-1)]),
                 np.concatenate([np.stack(fl[:2], axis=1).reshape(-1),
                                 np.stack(fl, axis=1).reshape(-1)]),
                 np.concatenate([np.arange(0, 2 * m, 2, dtype=index),
                                 np.arange(2 * m, 5 * m + 1, 3, dtype=index)])),
                shape=(n, 2 * m))
        else:
            self.edges = edge_table(self.faces).edges
            d = self.vertices[self.edges[:, 0]] - self.vertices[self.edges[:, 1]]
            self.lengths = np.linalg.norm(d, axis=1)
            self.total = float(self.lengths.sum())
            self.w = 1.0 / self.lengths
            i, j = last[self.edges[:, 0]], last[self.edges[:, 1]]
            self._ends = (i, j)
            w = self.w
            diag = np.bincount(i, weights=w, minlength=n) + np.bincount(j, weights=w,
                                                                       minlength=n)
            rows, cols, vals = [i, j], [j, i], [-w, -w]
        k = sp.csr_matrix((np.concatenate([*vals, diag]),
                           (np.concatenate([*rows, ids]), np.concatenate([*cols, ids]))),
                          shape=(n, n))
        self._k_fp = k[: n - 1, n - 1:]
        self._cache: tuple | None = None
        self._edge_cache: tuple | None = None
        self.factor = Factorization(k[: n - 1, : n - 1], symmetric=True)

    # ---- per-face edge vectors -------------------------------------------------------
    def _edge_vectors(self, uv: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(e1x, e1y, e2x, e2y, s)``: the edge vectors ``u_1 - u_0``, ``u_2 - u_0`` of
        every face and twice its signed area (:func:`_signed2`, bit for bit).

        The last map's are cached (by identity): :func:`relax` steps from the map whose
        energy it just evaluated, and :meth:`step` leaves the new map's here.
        """
        if self._edge_cache is not None and self._edge_cache[0] is uv:
            return self._edge_cache[1]
        out = _face_edges(uv, self._fc)
        self._edge_cache = (uv, out)
        return out

    # ---- local step and energy -------------------------------------------------------
    def _rotations(self, uv: np.ndarray) -> tuple[np.ndarray, ...]:
        """Per face: cos and sin of the closest rotation to the Jacobian, and the energy
        density ``|J - R|_F^2 = |J|_F^2 - 2 h + 2`` (h = |(j00 + j11, j10 - j01)|).

        Computed column by column (no (m, 2, 2) temporaries); the last map's result is
        cached, since :func:`relax` evaluates the energy of the map it steps from next.
        """
        if self._cache is not None and self._cache[0] is uv:
            return self._cache[1]
        e1x, e1y, e2x, e2y, _ = self._edge_vectors(uv)
        i00, i01, i11 = self._inv
        j00 = e1x * i00
        j01 = e1x * i01 + e2x * i11
        j10 = e1y * i00
        j11 = e1y * i01 + e2y * i11
        p, q = j00 + j11, j10 - j01
        h = np.sqrt(p * p + q * q)
        positive = h > 0
        c = np.divide(p, h, out=np.ones_like(h), where=positive)
        sn = np.divide(q, h, out=np.zeros_like(h), where=positive)
        density = j00 * j00 + j01 * j01 + j10 * j10 + j11 * j11 - 2.0 * h + 2.0
        out = (c, sn, density)
        self._cache = (uv, out)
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
            _, _, density = self._rotations(uv)
            return float(np.dot(self.areas, density) / self.total)
        d = uv[self.edges[:, 0]] - uv[self.edges[:, 1]]
        stretch = np.linalg.norm(d, axis=1) - self.lengths
        return float((self.w * stretch * stretch).sum() / self.total)

    # ---- global step -----------------------------------------------------------------
    def global_step(self, uv: np.ndarray) -> np.ndarray:
        """The map minimising the energy with the local rigid motions of ``uv`` fixed."""
        n = len(uv)
        if self.energy == "arap":
            c, sn, _ = self._rotations(uv)
            m = len(c)
            # rhs_k += A_t R_t g_k: x gets c gx - s gy, y gets s gx + c gy
            rot = np.zeros((2 * m, 2))
            rot[:m, 0] = c
            rot[:m, 1] = sn
            rot[m:, 0] = -sn
            rot[m:, 1] = c
            rhs = (self._rhs_matrix @ rot)[: n - 1]
        else:
            wd = self.w[:, None] * self._directions(uv)
            i, j = self._ends
            rhs = np.zeros((n, 2))
            for c in range(2):
                rhs[:, c] = (np.bincount(i, weights=wd[:, c], minlength=n)
                             - np.bincount(j, weights=wd[:, c], minlength=n))
            rhs = rhs[: n - 1]
        # row n - 1 is the pinned vertex's (see __init__)
        x = self.factor.solve(rhs - self._k_fp @ uv[self.pin: self.pin + 1])
        out = np.zeros((n, 2))
        out[: self.pin] = x[: self.pin]
        out[self.pin] = uv[self.pin]
        out[self.pin + 1:] = x[self.pin:]
        return out

    def step(self, uv: np.ndarray, guarded: np.ndarray) -> tuple[np.ndarray, float]:
        """One local/global iteration with the flip guard; returns the new map and ``t``."""
        target = self.global_step(uv)
        d = target - uv
        every = bool(guarded.all())
        e1x, e1y, e2x, e2y, s = self._edge_vectors(uv)
        d1x, d1y, d2x, d2y, _ = _face_edges(d, self._fc)
        t_max = _flip_free_bound(e1x, e1y, e2x, e2y, d1x, d1y, d2x, d2y,
                                 None if every else guarded, limit=1.0 / STEP_SAFETY, c0=s)
        del d1x, d1y, d2x, d2y
        t = 1.0 if t_max > 1.0 / STEP_SAFETY else min(1.0, STEP_SAFETY * t_max)
        # guard against round-off at the bound: halve until every guarded face is positive
        for _ in range(30):
            new = uv + t * d
            edges = _face_edges(new, self._fc)
            s = edges[4]
            if np.all(s > 0) if every else np.all(s[guarded] > 0):
                break
            t *= 0.5
        else:  # pragma: no cover - the bound above makes this unreachable
            return uv, 0.0
        self._edge_cache = (new, edges)
        return new, t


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

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    pin : int
        Vertex held in place.
    """

    energy = "symmetric_dirichlet"

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, pin: int = 0) -> None:
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        self.areas = triangle_areas(self.vertices, self.faces)
        self.total = float(self.areas.sum())
        _, self.grads = local_frames(self.vertices, self.faces)
        n = len(self.vertices)
        self.n = n
        self.pin = int(pin)
        free = np.ones(n, dtype=bool)
        free[self.pin] = False
        self.free = np.flatnonzero(free)
        self._gg = np.einsum("mid,mjd->mij", self.grads, self.grads).reshape(len(faces), 9)
        self._rows = np.repeat(self.faces, 3, axis=1).reshape(-1)
        self._cols = np.tile(self.faces, (1, 3)).reshape(-1)
        self._fcat = self.faces.T.reshape(-1)  # corner-major, matching the rhs below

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
        """The minimiser of SLIM's reweighted proxy, with isotropic per-face weights.

        SLIM weighs ``|W_t (J_t - R_t)|^2`` with ``W_t = U diag(w) U^T``, ``w_i^2 =
        (s_i + 1)(s_i^2 + 1) / s_i^3`` for the symmetric Dirichlet energy; we use the
        isotropic ``wbar_t^2 = (w_1^2 + w_2^2) / 2``, which keeps the two coordinates
        uncoupled: an n x n weighted Laplacian with two right-hand sides, factorised every
        iteration (by SuperLU, see below; the coupled 2n x 2n proxy was several times
        slower with it). The line search on the true energy makes any such proxy a descent
        method.
        """
        n = self.n
        phi, theta, sig = _svd2(self.jacobians(uv))
        s = np.maximum(sig, 1e-8)
        w2 = np.minimum((s + 1.0) * (s * s + 1.0) / s ** 3, MAX_SLIM_WEIGHT)
        weight = self.areas * w2.mean(axis=1)
        k = sp.csr_matrix(((weight[:, None] * self._gg).reshape(-1),
                           (self._rows, self._cols)), shape=(n, n))
        ang = phi + theta  # the closest rotation R = U V^T
        c, sn = np.cos(ang), np.sin(ang)
        agx = weight[:, None] * self.grads[:, :, 0]  # (m, 3)
        agy = weight[:, None] * self.grads[:, :, 1]
        wx = (c[:, None] * agx - sn[:, None] * agy).T.reshape(-1)
        wy = (sn[:, None] * agx + c[:, None] * agy).T.reshape(-1)
        rhs = np.stack([np.bincount(self._fcat, weights=wx, minlength=n),
                        np.bincount(self._fcat, weights=wy, minlength=n)], axis=1)
        k_ff = k[self.free][:, self.free]
        b = rhs[self.free] - k[self.free][:, [self.pin]] @ uv[[self.pin]]
        out = np.array(uv, dtype=np.float64, copy=True)
        ridge = 0.0
        eye = sp.identity(len(self.free), format="csr")
        scale = float(k_ff.diagonal().max())
        for _ in range(4):
            try:
                # SuperLU with COLAMD (symmetric=False picks it; MMD was 40x slower here):
                # sksparse-minimal's CHOLMOD, refactorising this changing matrix every
                # iteration, corrupted the heap (reproduced on the paper's Surf1:
                # ``realloc(): invalid next size`` at the second factorisation); the same
                # matrices factorised once each in isolation do not, and SuperLU never did
                out[self.free] = Factorization(k_ff + ridge * eye, symmetric=False,
                                               backend="superlu").solve(b)
                return out
            except (errors.SolverFailed, ValueError):
                # round-off made the proxy indefinite: a relative ridge restores it (it
                # only shortens the step; the line search still guarantees a decrease)
                ridge = RIDGE * scale if ridge == 0.0 else 1e3 * ridge
        raise errors.SolverFailed("The symmetric Dirichlet proxy could not be factorised; "
                                  "the initial map is nearly collapsed.")

    def step(self, uv: np.ndarray, guarded: np.ndarray) -> tuple[np.ndarray, float]:
        """One SLIM iteration: flip-capped, then halved until the energy decreases."""
        target = self.global_step(uv)
        d = target - uv
        t_max = max_flip_free_step(uv, d, self.faces, guarded)
        t = 1.0 if t_max > 1.0 / STEP_SAFETY else min(1.0, STEP_SAFETY * t_max)
        e0 = self.energy_of(uv) if np.all(guarded) else np.inf
        for _ in range(40):
            new = uv + t * d
            if np.all(_signed2(new, self.faces[guarded]) > 0) and (
                    not np.isfinite(e0) or self.energy_of(new) <= e0):
                return new, t
            t *= 0.5
        return uv, 0.0


def make_relaxer(vertices: np.ndarray, faces: np.ndarray, energy: str):
    """The relaxer of the named energy (one of ``ENERGIES``) for this mesh."""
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
    energy : {"arap", "spring"}
    max_iterations : int
        Cap on local/global iterations.
    tolerance : float
        Stop when ``(E_prev - E) / E_prev`` falls below this.
    loop : (b,) int64, optional
        Boundary loop, for the self-overlap report (skipped when absent).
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
                          max(tolerance, WARM_START_TOLERANCE))
        warm = first.iterations
        max_iterations = max(0, max_iterations - warm)
    guarded = _signed2(uv, faces) > 0
    energies = [relaxer.energy_of(uv)]
    stop = "exact" if energies[0] <= ENERGY_FLOOR else ""
    min_step = 1.0
    it = 0
    while not stop:
        if it >= max_iterations:
            stop = "iterations"
            break
        new, t = relaxer.step(uv, guarded)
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
