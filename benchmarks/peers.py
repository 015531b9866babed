"""libigl's parameterisations as peers of the accuracy and speed studies (PyPI ``libigl``).

Each peer gets the same fair start: a harmonic (cotangent) map with the boundary on a
circle of the surface's area by arc length, i.e. true scale, as our fixed-circle map.
"""

from __future__ import annotations

import time

import igl
import numpy as np

from flatten_core.mesh import triangle_areas

__all__ = ["harmonic_init", "igl_lscm", "igl_arap", "igl_slim"]


def _to_area(v: np.ndarray, f: np.ndarray, uv: np.ndarray) -> np.ndarray:
    uv = uv - uv.mean(axis=0)
    return uv * np.sqrt(triangle_areas(v, f).sum() / triangle_areas(uv, f).sum())


def harmonic_init(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """libigl's tutorial start (harmonic, circle boundary), scaled to the surface's area."""
    bnd = igl.boundary_loop(f)
    circle = igl.map_vertices_to_circle(v, bnd.astype(np.int32))
    uv = igl.harmonic(v, f, bnd, circle, 1)
    return _to_area(v, f, uv)


def igl_lscm(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, float]:
    """``igl.lscm`` pinning two far boundary vertices, scaled to true area; (uv, seconds)."""
    t0 = time.perf_counter()
    bnd = igl.boundary_loop(f)
    b = np.array([bnd[0], bnd[len(bnd) // 2]], dtype=np.int64)
    bc = np.array([[0.0, 0.0], [1.0, 0.0]])
    uv, _ = igl.lscm(v, f, b, bc)
    uv = _to_area(v, f, uv)
    return uv, time.perf_counter() - t0


def igl_arap(v: np.ndarray, f: np.ndarray, iterations: int = 10,
             init: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """``igl.arap_precomputation`` + ``igl.arap_solve`` (2D, one vertex held at its start
    position as ours does: without it Eigen's factorisation of the singular system fails
    on some meshes); (uv, seconds for precomputation and solve, the start excluded)."""
    init = harmonic_init(v, f) if init is None else init
    t0 = time.perf_counter()
    data = igl.ARAPData()
    data.max_iter = iterations
    b = np.zeros(1, dtype=np.int32)
    igl.arap_precomputation(v, f, 2, b, data)
    uv = igl.arap_solve(np.ascontiguousarray(init[:1]), data, np.ascontiguousarray(init))
    return uv, time.perf_counter() - t0


def igl_slim(v: np.ndarray, f: np.ndarray, iterations: int = 5,
             init: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """``igl.slim_precompute`` + ``igl.slim_solve`` (symmetric Dirichlet); (uv, seconds)."""
    init = harmonic_init(v, f) if init is None else init
    t0 = time.perf_counter()
    data = igl.slim_precompute(np.asfortranarray(v), np.asfortranarray(f, dtype=np.int32),
                               np.asfortranarray(init),
                               igl.MappingEnergyType.SYMMETRIC_DIRICHLET,
                               np.zeros(0, dtype=np.int32), np.asfortranarray(np.zeros((0, 2))),
                               0.0)
    uv = igl.slim_solve(data, iterations)
    return np.ascontiguousarray(uv[:, :2]), time.perf_counter() - t0
