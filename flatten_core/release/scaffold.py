"""Scaffold release: symmetric Dirichlet iterations that keep a pattern one-to-one.

A patch's own flip guard keeps every face positive, but not two parts of its outline
apart: a dart's two sides, laid almost on each other by the map, cross as soon as the
pattern opens. The scaffold (Jiang, Schaefer, Zorin and Panozzo, "Simplicial complex
augmentation framework for bijective maps", TOG 2017; libigl's ``triangle/scaf``) fills
the space between the outline and a fixed frame around it, and every hole, with
triangles; their symmetric Dirichlet energy, a hundredth of the patch's, joins the proxy
and the line search, and the flip guard holds them too. A map whose faces and scaffold
faces are all positive inside a fixed frame is one-to-one, so a start that is stays so:
the sides of a slit are pushed apart by the scaffold between them instead of a step being
refused when they would cross. The scaffold is rebuilt at rest (a constrained Delaunay
triangulation of the gap, :func:`scaffold_faces`) before every symmetric Dirichlet
iteration here, and every few iterations of the metric polish (:mod:`.metric`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from flatten_core import errors

from .flip_guard import max_flip_free_step, safe_step, signed_double_areas
from .symmetric_dirichlet import SymmetricDirichletRelease, slim_terms

__all__ = ["Scaffold", "ScaffoldRelease", "scaffold_faces", "frame_points",
           "SCAFFOLD_WEIGHT", "FRAME_SCALE", "FRAME_POINTS"]

#: The scaffold's share of the patch's energy (Jiang et al.: 1/100).
SCAFFOLD_WEIGHT = 0.01
#: The frame's size, times the pattern's bounding box about its middle (Jiang et al.: 3).
FRAME_SCALE = 3.0
#: Frame vertices per side of the frame.
FRAME_POINTS = 5


def frame_points(uv: np.ndarray) -> np.ndarray:
    """(4 FRAME_POINTS, 2) float64 the fixed frame about ``uv``'s bounding box,
    counter-clockwise, :data:`FRAME_SCALE` times its size."""
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    mid = 0.5 * (lo + hi)
    half = 0.5 * FRAME_SCALE * np.maximum(hi - lo, 1e-12 * max(float(np.ptp(uv)), 1.0))
    (x0, y0), (x1, y1) = mid - half, mid + half
    t = np.arange(FRAME_POINTS) / FRAME_POINTS
    return np.concatenate([np.c_[x0 + t * (x1 - x0), np.full_like(t, y0)],
                           np.c_[np.full_like(t, x1), y0 + t * (y1 - y0)],
                           np.c_[x1 - t * (x1 - x0), np.full_like(t, y1)],
                           np.c_[np.full_like(t, x0), y1 - t * (y1 - y0)]])


def scaffold_faces(uv: np.ndarray, loops: tuple[np.ndarray, ...],
                   frame: np.ndarray) -> np.ndarray:
    """(s, 3) int64 counter-clockwise triangles filling the gap between a one-to-one
    pattern and its frame, and each hole (a constrained Delaunay triangulation through the
    loops' vertices only, GEOS's, through shapely).

    Parameters
    ----------
    uv : (n, 2) float64
        The pattern; its loops must be simple and apart.
    loops : tuple of (b,) int64
        Its outline, then its holes.
    frame : (k, 2) float64
        The frame (:func:`frame_points`); its vertices are ids ``n .. n + k - 1``.

    Raises
    ------
    SolverFailed
        When the loops cross or touch, so that the gap has no triangulation.
    """
    import shapely

    n = len(uv)
    ids = np.concatenate(list(loops) + [np.arange(n, n + len(frame))])
    both = np.concatenate([uv, frame])
    points = both[ids]
    polygons = [shapely.Polygon(frame, [uv[loops[0]]])] + [
        shapely.Polygon(uv[hole]) for hole in loops[1:]]
    try:
        tris = shapely.get_parts(shapely.constrained_delaunay_triangles(
            shapely.MultiPolygon(polygons) if len(polygons) > 1 else polygons[0]))
    except shapely.errors.GEOSException:  # its ear clipping fails on a near-touching loop
        tris = []
    if len(tris) == 0:
        raise errors.SolverFailed("The pattern's outline crosses itself: no scaffold.")
    corners = shapely.get_coordinates(tris).reshape(len(tris), 4, 2)[:, :3]
    # each corner is one of ``points`` (GEOS copies coordinates exactly): find it by sort
    # (complex numbers order by real, then imaginary part)
    keys = np.ascontiguousarray(points).view(np.complex128).reshape(-1)
    order = np.argsort(keys, kind="stable")
    flat = np.ascontiguousarray(corners.reshape(-1, 2)).view(np.complex128).reshape(-1)
    at = np.minimum(np.searchsorted(keys[order], flat), len(keys) - 1)
    if not np.array_equal(keys[order][at], flat) or np.any(
            keys[order][1:] == keys[order][:-1]):
        raise errors.SolverFailed("The pattern's outline touches itself: no scaffold.")
    faces = ids[order[at]].reshape(-1, 3)
    area = signed_double_areas(both, faces)
    faces[area < 0] = faces[area < 0][:, ::-1]
    # a triangle through three (all but) collinear loop vertices has no orientation to keep
    return faces[np.abs(area) > 1e-12 * float(np.ptp(frame, axis=0).prod())]


def _gradients_2d(points: np.ndarray, faces: np.ndarray, min_double_area: float,
                  ) -> np.ndarray:
    """(s, 3, 2) hat-function gradients of counter-clockwise planar triangles,
    ``grad phi_i = J90 (p_{i+2} - p_{i+1}) / (2 A)`` with ``J90 (x, y) = (-y, x)``; a face
    thinner than ``min_double_area`` gets an equilateral triangle's of that area instead
    (libigl's ``adjusted_grad``), so that its energy pushes it open rather than being
    singular."""

    def grads(p: np.ndarray, double_area: np.ndarray) -> np.ndarray:
        opp = np.roll(p, 1, axis=-2) - np.roll(p, -1, axis=-2)  # edge opposite each corner
        return np.stack([-opp[..., 1], opp[..., 0]], axis=-1) / double_area[..., None, None]

    area2 = signed_double_areas(points, faces)
    thin = area2 < min_double_area
    g = grads(points[faces], np.where(thin, 1.0, area2))
    if thin.any():
        side = np.sqrt(2.0 * min_double_area / np.sqrt(3.0))
        eq = np.array([[0.0, 0.0], [side, 0.0], [0.5 * side, 0.5 * np.sqrt(3.0) * side]])
        g[thin] = grads(eq, np.asarray(min_double_area))
    return g


class Scaffold:
    """The scaffold of a pattern: its frame, triangles and their symmetric Dirichlet energy
    at rest in the map they were built on (see the module docstring).

    Parameters
    ----------
    loops : tuple of (b,) int64
        The patch's boundary loops: its outline, then its holes.
    n : int
        The patch's vertex count (frame vertices are ``n ..``).

    Attributes
    ----------
    frame : (k, 2) float64
    faces : (s, 3) int64
        Over the patch's vertices and the frame's.
    grads : (s, 3, 2) float64
        Hat-function gradients of each scaffold face at rest.
    weight : float
        Each scaffold face's weight.
    """

    def __init__(self, loops: tuple[np.ndarray, ...], n: int) -> None:
        self.loops = tuple(np.asarray(x, dtype=np.int64) for x in loops)
        self.n = int(n)
        self._rim = np.concatenate(self.loops)
        self._next = np.concatenate([np.roll(x, -1) for x in self.loops])
        self.frame = np.zeros((0, 2))
        self.faces = np.zeros((0, 3), dtype=np.int64)
        self.grads = np.zeros((0, 3, 2))
        self.weight = 0.0

    def rebuild(self, uv: np.ndarray, total_weight: float) -> None:
        """Triangulate the gap of one-to-one ``uv : (n, 2)`` afresh, at rest, its faces
        weighing ``total_weight`` together."""
        self.frame = frame_points(uv)
        self.faces = scaffold_faces(uv, self.loops, self.frame)
        both = self.augment(uv)
        seg = both[self._next] - both[self._rim]
        # thinner than a quarter of the shortest boundary segment squared: libigl's bound
        self.grads = _gradients_2d(both, self.faces,
                                   0.25 * float((seg * seg).sum(axis=1).min()))
        self.weight = float(total_weight) / len(self.faces)

    def augment(self, uv: np.ndarray) -> np.ndarray:
        """(n + k, 2) the pattern's vertices, then the frame's (fixed)."""
        return np.concatenate([uv, self.frame])

    def energy(self, uv: np.ndarray) -> float:
        """``weight * sum_t (|J_t|^2 + |J_t^-1|^2 - 4)`` over the scaffold faces (``inf`` at
        an inverted one); for a 2 x 2 Jacobian ``|J^-1|^2 = |J|^2 / det(J)^2``."""
        j00, j01, j10, j11 = self.jacobians(uv)
        det = j00 * j11 - j01 * j10
        if np.any(det <= 0):
            return float("inf")
        frob = j00 * j00 + j01 * j01 + j10 * j10 + j11 * j11
        return self.weight * float((frob * (1.0 + 1.0 / (det * det)) - 4.0).sum())

    def jacobians(self, uv: np.ndarray) -> tuple[np.ndarray, ...]:
        """Each scaffold face's Jacobian from its rest shape to ``uv``: its four entries
        ``J_00, J_01, J_10, J_11``, (s,) each (``J_rd = sum_k u_k,r g_k,d``)."""
        p = self.augment(uv)[self.faces]  # (s, 3, 2)
        g = self.grads
        return tuple((p[:, :, r] * g[:, :, d]).sum(axis=1) for r in (0, 1) for d in (0, 1))

    def gradient(self, uv: np.ndarray) -> np.ndarray:
        """(n, 2) gradient of :meth:`energy` in the pattern's vertices:
        ``dE/dJ = w (2 J (1 + det^-2) - 2 |J|^2 det^-3 cof(J))``, ``dE/du_k = dE/dJ g_k``."""
        j00, j01, j10, j11 = self.jacobians(uv)
        det = j00 * j11 - j01 * j10
        frob = j00 * j00 + j01 * j01 + j10 * j10 + j11 * j11
        a = 2.0 * self.weight * (1.0 + 1.0 / (det * det))
        c = -2.0 * self.weight * frob / (det * det * det)
        d00, d01 = a * j00 + c * j11, a * j01 - c * j10  # cof(J) = [[j11, -j10], [-j01, j00]]
        d10, d11 = a * j10 - c * j01, a * j11 + c * j00
        g = self.grads
        per = np.stack([d00[:, None] * g[:, :, 0] + d01[:, None] * g[:, :, 1],
                        d10[:, None] * g[:, :, 0] + d11[:, None] * g[:, :, 1]], axis=2)
        k = len(self.frame)
        out = np.stack([np.bincount(self.faces.reshape(-1), per[:, :, r].reshape(-1),
                                    self.n + k) for r in (0, 1)], axis=1)
        return out[: self.n]

    def flip_free_bound(self, uv: np.ndarray, d: np.ndarray) -> float:
        """Largest step along ``d : (n, 2)`` before a scaffold face inverts."""
        return max_flip_free_step(self.augment(uv),
                                  np.concatenate([d, np.zeros_like(self.frame)]), self.faces)


class ScaffoldRelease(SymmetricDirichletRelease):
    """Symmetric Dirichlet iterations with a scaffold (see the module docstring).

    ``energy_of`` is the patch's own energy (what the iterations report and converge on);
    each :meth:`step` decreases the patch's and the scaffold's together.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    loops : tuple of (b,) int64
        The patch's boundary loops: its outline, then its holes.
    """

    energy = "symmetric_dirichlet"

    def __init__(self, vertices: np.ndarray, faces: np.ndarray,
                 loops: tuple[np.ndarray, ...]) -> None:
        super().__init__(vertices, faces)
        self.scaffold = Scaffold(loops, self.n)
        self._slot = np.full(self.n, -1, dtype=np.int64)  # vertex -> free unknown (u)
        self._slot[self.free] = np.arange(len(self.free))

    def _scaffold_proxy(self, uv: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
        """The scaffold's part of :meth:`proxy` (same unknowns): frame vertices and the
        pin are held where they are."""
        sc = self.scaffold
        both = sc.augment(uv)
        n, nf = self.n, len(self.free)
        weights = np.full(len(sc.faces), sc.weight)
        a00, a01, a11, wx, wy = slim_terms(both, sc.faces, sc.grads, weights)
        slot = np.concatenate([self._slot, np.full(len(both) - n, -1)])[sc.faces]  # (s, 3)
        gg = np.einsum("mid,mjd->mij", sc.grads, sc.grads)  # (s, 3, 3)
        corner_uv = both[sc.faces]  # (s, 3, 2)
        rows, cols, vals = [], [], []
        b = np.zeros(2 * nf)
        for k in range(3):
            rk = slot[:, k]
            live = rk >= 0
            bu, bv = wx[:, k].copy(), wy[:, k].copy()
            for c in range(3):
                cl, g = slot[:, c], gg[:, k, c]
                fixed = cl < 0  # a held corner's pull goes to the right-hand side
                uc, vc = corner_uv[:, c, 0], corner_uv[:, c, 1]
                bu -= np.where(fixed, g * (a00 * uc + a01 * vc), 0.0)
                bv -= np.where(fixed, g * (a01 * uc + a11 * vc), 0.0)
                pair = live & ~fixed
                r, q = rk[pair], cl[pair]
                rows += [r, r, r + nf, r + nf]
                cols += [q, q + nf, q, q + nf]
                vals += [(a00 * g)[pair], (a01 * g)[pair], (a01 * g)[pair], (a11 * g)[pair]]
            np.add.at(b, rk[live], bu[live])
            np.add.at(b, rk[live] + nf, bv[live])
        matrix = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows),
                                                       np.concatenate(cols))),
                               shape=(2 * nf, 2 * nf))
        return matrix, b

    def step(self, uv: np.ndarray, guarded: np.ndarray,
             admissible=None) -> tuple[np.ndarray, float]:
        """One scaffolded SLIM iteration: the scaffold rebuilt at rest (a hundredth of the
        patch's energy, Jiang et al.), the joint proxy solved, the step capped so that no
        face of either inverts, then halved until the joint energy decreases (and
        ``admissible`` holds)."""
        sc = self.scaffold
        e_patch = self.energy_of(uv) if np.all(guarded) else np.inf
        try:
            sc.rebuild(uv, SCAFFOLD_WEIGHT * self.total * (
                (e_patch if np.isfinite(e_patch) else 0.0) + 4.0))
        except errors.SolverFailed:  # round-off let two loops touch: no admissible step
            return uv, 0.0
        k_ff, b = self.proxy(uv)
        k_s, b_s = self._scaffold_proxy(uv)
        target = self.solve_proxy(k_ff + k_s, b + b_s, uv, reuse=False)
        d = target - uv
        t = safe_step(min(max_flip_free_step(uv, d, self.faces, guarded),
                          sc.flip_free_bound(uv, d)))
        e0 = e_patch + sc.energy(uv) / self.total
        for _ in range(40):
            new = uv + t * d
            if np.all(signed_double_areas(new, self.faces[guarded]) > 0):
                e = self.energy_of(new) + sc.energy(new) / self.total
                if (not np.isfinite(e0) or e <= e0) and (
                        admissible is None or admissible(new)):
                    return new, t
            t *= 0.5
        return uv, 0.0
