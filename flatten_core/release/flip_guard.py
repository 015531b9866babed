"""The flip guard: how far a planar map may move along a direction before a face inverts,
and whether a pattern's boundary crosses itself (with holes, the overlap guard that keeps
a hole from crossing the outline or another hole).

Twice the signed area of a face of ``uv + t d`` is a quadratic in ``t``; the largest
flip-free step is the smallest positive root over the faces (Smith and Schaefer, "Bijective
parameterization with free boundaries", TOG 2015). Every release steps at most
``STEP_SAFETY`` of it, so a map that starts without flipped faces never gets one.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

import numpy as np

from flatten_core.mesh.geometry import edge_lengths

__all__ = [
    "STEP_SAFETY",
    "signed_double_areas",
    "edge_vectors",
    "area_coefficients",
    "first_root",
    "safe_step",
    "max_flip_free_step",
    "boundary_self_overlaps",
    "overlap_guard",
]

#: Fraction of the largest flip-free step taken when it is below 1 (stays off the bound).
STEP_SAFETY = 0.8
#: How far, in median boundary segments, the overlap guard measures the clearance between
#: boundary segments (beyond it a pair counts as that far apart).
GUARD_REACH = 4.0


def signed_double_areas(uv: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Twice the signed area of each face: ``uv (n, 2)``, ``faces (k, 3)`` -> ``(k,)``."""
    ux, uy = uv[:, 0], uv[:, 1]
    f0, f1, f2 = faces[:, 0], faces[:, 1], faces[:, 2]
    return ((ux[f1] - ux[f0]) * (uy[f2] - uy[f0])
            - (uy[f1] - uy[f0]) * (ux[f2] - ux[f0]))


def safe_step(t_max: float) -> float:
    """The step taken when the flip-free bound is ``t_max``: ``STEP_SAFETY * t_max``, at
    most 1 (a full step when the bound is beyond ``1 / STEP_SAFETY``, or infinite)."""
    return min(1.0, STEP_SAFETY * t_max)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def edge_vectors(uv: np.ndarray, corners: tuple[np.ndarray, ...]
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Per face, the planar edges from corner 0 to corners 1 and 2 as complex numbers
    ``x + iy``: two (m,) complex128 arrays. ``uv`` is (n, 2); ``corners`` are the faces'
    three (m,) vertex columns."""
    w = np.ascontiguousarray(uv, dtype=np.float64).view(np.complex128).reshape(-1)
    f0, f1, f2 = corners
    w0 = w[f0]
    return w[f1] - w0, w[f2] - w0


def area_coefficients(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Twice the signed area of each face of ``uv + t d``, ``Im(conj(e1) e2)``, as
    ``c0 + c1 t + c2 t^2``, from the edges ``a`` of ``uv`` and ``b`` of ``d``
    (:func:`edge_vectors`)."""
    (a1, a2), (b1, b2) = a, b
    c0 = a1.real * a2.imag - a1.imag * a2.real
    c1 = (a1.real * b2.imag - a1.imag * b2.real + b1.real * a2.imag - b1.imag * a2.real)
    c2 = b1.real * b2.imag - b1.imag * b2.real
    return c0, c1, c2


def first_root(c0: np.ndarray, c1: np.ndarray, c2: np.ndarray,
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
    uv : (n, 2) float64
        The map.
    direction : (n, 2) float64
        The step's direction, same units.
    faces : (m, 3) int64
    guarded : (m,) bool, optional
        Faces to keep positive (default: all). Faces already inverted cannot be guarded.
    """
    f = faces if guarded is None else faces[guarded]
    corners = (f[:, 0], f[:, 1], f[:, 2])
    return first_root(*area_coefficients(edge_vectors(uv, corners),
                                           edge_vectors(direction, corners)))


def _segments_cross(p: np.ndarray, q: np.ndarray, r: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Whether segments pq and rs properly cross (arrays of shape (k, 2))."""
    d1 = _cross(q - p, r - p)
    d2 = _cross(q - p, s - p)
    d3 = _cross(s - r, p - r)
    d4 = _cross(s - r, q - r)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


class _Segments:
    """The segments of a patch's boundary loops: the vertex each starts and ends at."""

    def __init__(self, loops) -> None:
        loops = [loops] if isinstance(loops, np.ndarray) else [np.asarray(x) for x in loops]
        self.start = np.concatenate(loops).astype(np.int64)
        # each segment's end and its position in ``start`` (its successor on the loop):
        # the next entry, the loop's first for its last
        self.next = np.arange(1, len(self.start) + 1)
        last = np.cumsum([len(x) for x in loops]) - 1
        self.next[last] = last - np.array([len(x) for x in loops]) + 1
        self.end = self.start[self.next]

    def _pairs(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Segment pairs sharing no vertex whose boxes ``lo``, ``hi : (s, 2)`` meet (sweep
        and prune: sorted by where the boxes start along the wider axis, each is paired
        with those starting before it ends there, then kept if they meet across)."""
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
        return i[apart], j[apart]

    def cross(self, uv: np.ndarray) -> bool:
        """Whether two segments that share no vertex cross (properly) in ``uv : (n, 2)``;
        only pairs whose boxes meet get the exact test (:meth:`_pairs`)."""
        a, c = uv[self.start], uv[self.end]
        if len(a) < 4:
            return False
        i, j = self._pairs(np.minimum(a, c), np.maximum(a, c))
        return bool(np.any(_segments_cross(a[i], c[i], a[j], c[j])))

    def clearance(self, uv: np.ndarray, reach: float,
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The pairs of segments sharing no vertex that come within ``reach`` of each
        other in ``uv`` (boxes closer than it), ``(i, j, distance)``; None if two cross or
        touch. Every other pair is more than ``reach`` apart."""
        a, c = uv[self.start], uv[self.end]
        half = 0.5 * reach
        i, j = self._pairs(np.minimum(a, c) - half, np.maximum(a, c) + half)
        if np.any(_segments_cross(a[i], c[i], a[j], c[j])):
            return None
        near = np.minimum(np.minimum(_point_segment(a[i], a[j], c[j]),
                                     _point_segment(c[i], a[j], c[j])),
                          np.minimum(_point_segment(a[j], a[i], c[i]),
                                     _point_segment(c[j], a[i], c[i])))
        return None if np.any(near <= 0) else (i, j, near)


def _point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(k,) distance of points ``p`` to segments ``ab`` (each (k, 2))."""
    ab = b - a
    t = np.clip(((p - a) * ab).sum(axis=1) / np.maximum((ab * ab).sum(axis=1),
                                                         np.finfo(float).tiny), 0.0, 1.0)
    return np.linalg.norm(p - a - t[:, None] * ab, axis=1)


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
    segments = _Segments(loop)
    uv = np.asarray(uv, dtype=np.float64)
    kernels = sys.modules.get("flatten_core.release.kernels")  # (loaded by any release)
    if kernels is None:
        return segments.cross(uv)
    return bool(kernels.boundary_crossing(np.ascontiguousarray(uv), segments.start,
                                          segments.end))


def overlap_guard(loops, uv: np.ndarray, disks: bool = False,
                  ) -> Callable[[np.ndarray], bool] | None:
    """The release's second guard, for a patch with holes: ``admissible(uv) -> bool``,
    false for a map in which a boundary segment crosses another (a hole crossing the
    outline or another hole, or a loop itself); None (no guard) without holes (unless
    ``disks``), or for a start whose loops already cross or touch.

    A disk's lone outline is not held by the release: where the guard acts on a disk it
    stalls the release far above the errors of the unguarded one (bull_1: E_S 0.26 against
    0.008 with 3 % of the area folded over, docs/parts.md "On disks"); such a pattern gets
    the self-overlap warning instead. ``disks=True`` holds it too (that study).

    A map whose faces are all positive and whose loops cross nowhere is one-to-one, so
    a release whose steps are held to both never makes the pattern overlap itself. The
    search for close pairs runs again only when some pair of the last clear map may have
    closed up (the sum of its two segments' moves reaches their distance).

    Parameters
    ----------
    loops : (b,) int64, or a sequence of them, or None
        The patch's boundary loops in order: its outline, then its holes.
    uv : (n, 2) float64
        The start of the release.
    disks : bool
        Hold a lone outline too.
    """
    if loops is None or (not disks and (isinstance(loops, np.ndarray) or len(loops) < 2)):
        return None
    segments = _Segments(loops)
    if len(segments.start) < 4 or segments.cross(uv):
        return None
    lengths = edge_lengths(uv, np.stack([segments.start, segments.end], axis=1))
    reach = GUARD_REACH * float(np.median(lengths))
    # The last map known to cross nowhere, its close pairs and their distances: a map in
    # which no pair came closer by the sum of its segments' moves (and nothing moved half
    # of ``reach``) crosses nowhere either, with no new search.
    rim = segments.start
    near = segments.clearance(uv, reach)
    if near is None:  # two segments touch at the start: nothing to hold it to
        return None
    anchor = {"rim": uv[rim], "near": near}

    def admissible(new: np.ndarray) -> bool:
        at = new[rim]
        moved = np.sqrt(((at - anchor["rim"]) ** 2).sum(axis=1))  # each segment's start
        seg = np.maximum(moved, moved[segments.next])  # ... and end
        i, j, near = anchor["near"]
        if 2.0 * seg.max() < reach and np.all(seg[i] + seg[j] < near):
            return True
        close = segments.clearance(new, reach)
        if close is None:
            return False
        anchor["rim"], anchor["near"] = at, close
        return True

    return admissible
