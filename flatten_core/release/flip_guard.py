"""The flip guard: how far a planar map may move along a direction before a face inverts,
and whether a pattern's boundary crosses itself.

Twice the signed area of a face of ``uv + t d`` is a quadratic in ``t``; the largest
flip-free step is the smallest positive root over the faces (Smith and Schaefer, "Bijective
parameterization with free boundaries", TOG 2015). Every release steps at most
``STEP_SAFETY`` of it, so a map that starts without flipped faces never gets one.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "STEP_SAFETY",
    "signed_double_areas",
    "edge_vectors",
    "area_coefficients",
    "first_root",
    "safe_step",
    "max_flip_free_step",
    "boundary_self_overlaps",
]

#: Fraction of the largest flip-free step taken when it is below 1 (stays off the bound).
STEP_SAFETY = 0.8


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
