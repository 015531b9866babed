"""Generated disk meshes for tests: polar grids with star-shaped outlines, bent strips
(a C-shaped, non-star outline) and Delaunay point sets, all consistently oriented (CCW)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import Delaunay


def _grid_faces(nx: int, ny: int, rng: np.random.Generator | None) -> np.ndarray:
    """Triangles of an (nx+1) x (ny+1) vertex grid, diagonals random when ``rng`` is given."""
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    a = (i * (ny + 1) + j).reshape(-1)
    b, c, d = a + (ny + 1), a + (ny + 1) + 1, a + 1
    flip = rng.random(len(a)) < 0.5 if rng is not None else np.zeros(len(a), dtype=bool)
    t1 = np.where(flip[:, None], np.stack([a, b, d], 1), np.stack([a, b, c], 1))
    t2 = np.where(flip[:, None], np.stack([b, c, d], 1), np.stack([a, c, d], 1))
    return np.concatenate([t1, t2])


def grid_patch(nx: int = 10, ny: int = 10, height=None, rng=None, jitter: float = 0.0):
    """Unit-square grid, optional random diagonals and jitter, lifted by ``height(x, y)``."""
    x, y = np.meshgrid(np.linspace(0, 1, nx + 1), np.linspace(0, 1, ny + 1), indexing="ij")
    x, y = x.reshape(-1), y.reshape(-1)
    if jitter and rng is not None:
        inner = (x > 0) & (x < 1) & (y > 0) & (y < 1)
        x = x + inner * rng.uniform(-jitter, jitter, len(x)) / nx
        y = y + inner * rng.uniform(-jitter, jitter, len(y)) / ny
    z = np.zeros_like(x) if height is None else height(x, y)
    return np.stack([x, y, z], 1), _grid_faces(nx, ny, rng)


def polar_disk(n_rings: int, n_sectors: int, amp: float = 0.0, k: int = 5,
               rng: np.random.Generator | None = None, jitter: float = 0.0, height=None):
    """Centre + rings on the outline r = 1 + amp sin(k theta) (non-convex for amp > 0)."""
    theta = 2 * np.pi * np.arange(n_sectors) / n_sectors
    pts = [np.zeros((1, 2))]
    for ring in range(1, n_rings + 1):
        t = theta.copy()
        s = ring / n_rings * np.ones(n_sectors)
        if rng is not None and jitter and ring < n_rings:
            t = t + rng.uniform(-jitter, jitter, n_sectors) * np.pi / n_sectors
            s = s + rng.uniform(-jitter, jitter, n_sectors) * 0.4 / n_rings
        r = s * (1 + amp * np.sin(k * t))
        pts.append(np.stack([r * np.cos(t), r * np.sin(t)], 1))
    xy = np.concatenate(pts)
    faces = []
    ring1 = 1 + np.arange(n_sectors)
    faces.append(np.stack([np.zeros(n_sectors, int), ring1, np.roll(ring1, -1)], 1))
    for ring in range(1, n_rings):
        a = 1 + (ring - 1) * n_sectors + np.arange(n_sectors)
        b = a + n_sectors
        a2, b2 = np.roll(a, -1), np.roll(b, -1)
        flip = rng.random(n_sectors) < 0.5 if rng is not None else np.zeros(n_sectors, bool)
        faces.append(np.where(flip[:, None], np.stack([a, b, b2], 1), np.stack([a, b, a2], 1)))
        faces.append(np.where(flip[:, None], np.stack([a, b2, a2], 1), np.stack([a2, b, b2], 1)))
    z = np.zeros(len(xy)) if height is None else height(xy[:, 0], xy[:, 1])
    return np.column_stack([xy, z]), np.concatenate(faces)


def bent_strip(nx: int, ny: int, sweep_deg: float = 300.0, rng=None, height=None):
    """A grid bent into a C (an annulus sector of ``sweep_deg``): its outline is not
    star-shaped about its centroid."""
    v, f = grid_patch(nx, ny, rng=rng)
    ang = np.deg2rad(sweep_deg) * v[:, 0]
    r = 1.6 - 0.6 * v[:, 1]  # y inwards keeps the faces anticlockwise
    x, y = r * np.cos(ang), r * np.sin(ang)
    z = np.zeros_like(x) if height is None else height(x, y)
    return np.stack([x, y, z], 1), f


def delaunay_disk(n_interior: int, n_boundary: int, rng: np.random.Generator, height=None):
    """Random points in the unit disk with ``n_boundary`` on its rim, Delaunay-triangulated."""
    t = np.sort(rng.uniform(0, 2 * np.pi, n_boundary))
    t = np.unique(np.round(t, 6))
    rim = np.stack([np.cos(t), np.sin(t)], 1)
    rr = np.sqrt(rng.uniform(0, 0.85 ** 2, n_interior))
    tt = rng.uniform(0, 2 * np.pi, n_interior)
    inner = np.stack([rr * np.cos(tt), rr * np.sin(tt)], 1)
    xy = np.concatenate([rim, inner])
    faces = Delaunay(xy).simplices.astype(np.int64)
    a, b, c = xy[faces[:, 0]], xy[faces[:, 1]], xy[faces[:, 2]]
    cw = ((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]) < 0
    faces[cw] = faces[cw][:, ::-1]
    z = np.zeros(len(xy)) if height is None else height(xy[:, 0], xy[:, 1])
    return np.column_stack([xy, z]), faces


def cylinder_strip(n_around: int = 24, n_along: int = 8, sweep_deg: float = 180.0,
                   radius: float = 1.0, length: float = 2.0):
    """Part of a cylinder (developable): grid over (angle, height)."""
    v, f = grid_patch(n_around, n_along)
    ang = np.deg2rad(sweep_deg) * v[:, 0]
    return np.stack([radius * np.cos(ang), radius * np.sin(ang), length * v[:, 1]], 1), f


def sphere_cap(n_rings: int = 8, n_sectors: int = 32, cap_deg: float = 60.0):
    """Spherical cap of unit radius spanning ``cap_deg`` from the pole."""
    v, f = polar_disk(n_rings, n_sectors)
    r = np.linalg.norm(v[:, :2], axis=1)
    polar = np.deg2rad(cap_deg) * r
    az = np.arctan2(v[:, 1], v[:, 0])
    return np.stack([np.sin(polar) * np.cos(az), np.sin(polar) * np.sin(az),
                     np.cos(polar)], 1), f


def plate_with_holes(nx: int = 20, ny: int = 12, holes=((0.3, 0.5, 0.12), (0.7, 0.5, 0.15)),
                     height=None, rng=None, jitter: float = 0.0, size=(1.0, 1.0)):
    """A grid plate of ``size`` (random diagonals and jitter with ``rng``) with round holes
    ``(cx, cy, r)`` in unit coordinates: the faces whose centroid falls inside a hole are
    removed, then the vertices no face uses. Lifted by ``height(x, y)`` (unit
    coordinates). A hole that touches the rim or another hole can leave a bow tie: the
    caller validates."""
    v, f = grid_patch(nx, ny, rng=rng, jitter=jitter)
    centre = v[f].mean(axis=1)
    keep = np.ones(len(f), dtype=bool)
    for cx, cy, r in holes:
        keep &= np.hypot(centre[:, 0] - cx, centre[:, 1] - cy) > r
    f = f[keep]
    used = np.unique(f)
    v, f = v[used], np.searchsorted(used, f)
    z = np.zeros(len(v)) if height is None else height(v[:, 0], v[:, 1])
    return np.column_stack([v[:, 0] * size[0], v[:, 1] * size[1], z]), f
