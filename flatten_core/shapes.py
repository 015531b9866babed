"""Analytic disk patches with known developments, for tests and the accuracy study.

Every function returns ``(vertices (n, 3) float64, faces (m, 3) int64)``, a disk triangulated
on a regular parameter grid, faces oriented so that their normals point to +z (or outward).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "grid_faces",
    "height_field",
    "sphere_cap",
    "saddle",
    "cylinder_strip",
    "cone_sector",
]


def grid_faces(nu: int, nv: int) -> np.ndarray:
    """(2 (nu-1) (nv-1), 3) faces of an ``nu x nv`` vertex grid (row-major, index i*nv + j)."""
    i, j = np.meshgrid(np.arange(nu - 1), np.arange(nv - 1), indexing="ij")
    a = (i * nv + j).reshape(-1)
    b, c, d = a + nv, a + nv + 1, a + 1
    return np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int64)


def _grid(nu: int, nv: int, u0: float, u1: float, v0: float, v1: float):
    u, v = np.meshgrid(np.linspace(u0, u1, nu), np.linspace(v0, v1, nv), indexing="ij")
    return u.reshape(-1), v.reshape(-1), grid_faces(nu, nv)


def height_field(n: int = 40, extent: float = np.pi, amplitude: float = 0.3):
    """``z = amplitude sin(x) cos(y)`` on ``[-extent, extent]^2``, ``n x n`` vertices."""
    x, y, f = _grid(n, n, -extent, extent, -extent, extent)
    return np.stack([x, y, amplitude * np.sin(x) * np.cos(y)], 1), f


def sphere_cap(n: int = 20, radius: float = 1.0, half_angle: float = 0.8):
    """Cap of a sphere: the disk of radius ``sin(half_angle)`` lifted onto the sphere."""
    x, y, f = _grid(n, n, -1.0, 1.0, -1.0, 1.0)
    # square -> disk (Shirley-Chiu-like radial squeeze keeps the grid well shaped)
    r = np.maximum(np.abs(x), np.abs(y))
    norm = np.hypot(x, y)
    s = np.where(norm > 0, r / np.where(norm > 0, norm, 1.0), 0.0)
    px, py = x * s, y * s
    theta = half_angle * np.hypot(px, py)
    phi = np.arctan2(py, px)
    v = radius * np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                           np.cos(theta)], 1)
    return v, f


def saddle(n: int = 20, extent: float = 1.0, curvature: float = 0.5):
    """``z = curvature (x^2 - y^2)`` on ``[-extent, extent]^2``."""
    x, y, f = _grid(n, n, -extent, extent, -extent, extent)
    return np.stack([x, y, curvature * (x * x - y * y)], 1), f


def cylinder_strip(n_around: int = 30, n_along: int = 10, radius: float = 1.0,
                   angle: float = 2.5, length: float = 2.0):
    """Part of a cylinder (developable: its development is an ``angle*radius x length``
    rectangle); the grid follows the rulings, so the triangles develop exactly."""
    t, z, f = _grid(n_around, n_along, -angle / 2, angle / 2, 0.0, length)
    v = np.stack([radius * np.sin(t), z, radius * np.cos(t)], 1)
    return v, f


def cone_sector(n_around: int = 30, n_along: int = 10, half_angle: float = 0.5,
                sweep: float = 2.0, r0: float = 0.5, r1: float = 2.0):
    """Part of a cone (developable) between slant distances ``r0`` and ``r1`` from the apex,
    ``sweep`` radians around its axis; the grid follows the rulings."""
    t, s, f = _grid(n_around, n_along, -sweep / 2, sweep / 2, r0, r1)
    rho = s * np.sin(half_angle)
    v = np.stack([rho * np.sin(t), rho * np.cos(t), -s * np.cos(half_angle)], 1)
    return v, f
