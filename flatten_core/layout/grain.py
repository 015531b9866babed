"""Grain: turn a pattern rigidly so that a 3D direction on the surface runs along +x.

A fabric's warp, a ply's fibre or a sheet's rolling direction must follow one axis of the
cut pattern. The 3D direction ``d`` is projected onto each face's plane and mapped into the
pattern by that face's Jacobian ``J_t`` (the linear map from the face's 3D tangent plane to
its planar image); the area-weighted mean ``sum_t A_t J_t d`` is the direction's image in
the pattern, and the pattern is turned about its centroid so that it points along +x.
"""

from __future__ import annotations

import numpy as np

from flatten_core import errors

__all__ = ["grain_direction", "grain_image", "grain_angle", "apply_grain"]


def grain_direction(vertices: np.ndarray, grain) -> np.ndarray:
    """(3,) float64 unit 3D direction of a ``grain`` option: a direction ``[x, y, z]`` or
    two vertex ids ``[i, j]`` (0-based; from vertex i towards vertex j).

    Raises
    ------
    InvalidOption
        A zero direction, ids out of range, or the same id twice.
    """
    values = tuple(grain)
    if len(values) == 2:
        i, j = (int(x) for x in values)
        n = len(vertices)
        if not (0 <= i < n and 0 <= j < n):
            raise errors.InvalidOption(
                f"grain names vertices {i} and {j}, but the mesh has {n} vertices "
                f"(0-based ids 0 to {n - 1}).", option="grain")
        d = np.asarray(vertices[j], dtype=np.float64) - vertices[i]
    else:
        d = np.asarray(values, dtype=np.float64)
    norm = float(np.linalg.norm(d))
    if not np.isfinite(norm) or norm == 0.0:
        raise errors.InvalidOption(
            f"grain must be a non-zero direction (or two distinct vertices); got {grain!r}.",
            option="grain")
    return d / norm


def grain_image(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray,
                direction: np.ndarray) -> np.ndarray:
    """(2,) float64 area-weighted image ``sum_t A_t J_t d`` of the 3D ``direction (3,)``
    in the map ``uv (n, 2)`` of ``(vertices (n, 3), faces (m, 3))``.

    ``J_t = U_t E_t^+`` with ``E_t = [e1 e2]`` the face's 3D edge vectors (3, 2) and
    ``U_t`` their planar images (2, 2); the pseudo-inverse ``E_t^+`` drops the
    component along the face normal, i.e. ``d`` is projected onto the face's plane first.
    ``A_t`` is the 3D area.
    """
    p = vertices[faces]
    q = uv[faces]
    e = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]], axis=2)      # (m, 3, 2)
    u = np.stack([q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]], axis=2)      # (m, 2, 2)
    gram = np.einsum("mki,mkj->mij", e, e)                            # (m, 2, 2)
    det = gram[:, 0, 0] * gram[:, 1, 1] - gram[:, 0, 1] ** 2          # (2 A)^2
    ed = np.einsum("mki,k->mi", e, direction)                         # E^T d, (m, 2)
    # (E^T E)^-1 E^T d by the 2x2 adjugate
    coef = np.stack([gram[:, 1, 1] * ed[:, 0] - gram[:, 0, 1] * ed[:, 1],
                     gram[:, 0, 0] * ed[:, 1] - gram[:, 0, 1] * ed[:, 0]], axis=1)
    coef /= det[:, None]
    image = np.einsum("mij,mj->mi", u, coef)                          # J d, (m, 2)
    area = 0.5 * np.sqrt(det)
    return (area[:, None] * image).sum(axis=0)


def grain_angle(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray,
                direction: np.ndarray) -> float:
    """Angle (radians, anticlockwise from +x) of the direction's image in ``uv``.

    Raises
    ------
    InvalidOption
        When the image vanishes (the direction is normal to the surface everywhere).
    """
    image = grain_image(vertices, faces, uv, direction)
    scale = float(np.abs(uv).max()) if len(uv) else 1.0
    if float(np.linalg.norm(image)) <= 1e-12 * max(scale, 1.0):
        raise errors.InvalidOption(
            "grain is normal to the surface: it has no direction in the pattern; give a "
            "direction along the surface.", option="grain")
    return float(np.arctan2(image[1], image[0]))


def apply_grain(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray,
                direction: np.ndarray) -> tuple[np.ndarray, float]:
    """``uv (n, 2)`` turned about its centroid so the grain's image points along +x.

    Returns the turned ``(n, 2)`` copy and the angle turned (radians, anticlockwise).
    """
    turn = -grain_angle(vertices, faces, uv, direction)
    c, s = np.cos(turn), np.sin(turn)
    centre = uv.mean(axis=0)
    rotated = (uv - centre) @ np.array([[c, s], [-s, c]]) + centre
    return rotated, turn
