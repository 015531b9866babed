"""Accuracy of a planar development: the paper's E_S and E_C (Section 5) and local distortion.

All functions compare the 3D triangles ``vertices[faces]`` with the planar ones
``uv[faces]``; lower is better for both errors (the paper calls them "accuracies").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .mesh.geometry import (
    double_areas,
    edge_lengths,
    signed_areas,
    squared_lengths,
    triangle_areas,
    triangle_edge_lengths,
)
from .mesh.topology import edge_table

__all__ = [
    "Metrics",
    "area_error",
    "shape_error",
    "shape_error_unique_edges",
    "signed_areas",
    "flipped_faces",
    "face_area_ratio",
    "edge_strain",
    "accuracy",
    "measure",
    "percentile",
]


def area_error(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray,
               areas: np.ndarray | None = None,
               planar_areas: np.ndarray | None = None) -> float:
    """E_S = sum_t |A_t - A'_t| / sum_t A_t over the triangles (Eq. 10, A by Eq. 11);
    ``areas`` (m,): the surface's A_t when the caller has them; ``planar_areas`` (m,):
    the pattern's A'_t (:func:`triangle_areas` of ``uv``) when the caller has them."""
    a3 = triangle_areas(vertices, faces) if areas is None else areas
    a2 = triangle_areas(uv, faces) if planar_areas is None else planar_areas
    return float(np.abs(a3 - a2).sum() / a3.sum())


#: The name flatten_core.release.metric imports
#: :func:`~flatten_core.mesh.geometry.triangle_edge_lengths` by (until it imports it from
#: the geometry module).
_triangle_edge_lengths = triangle_edge_lengths


def shape_error(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray,
                lengths: np.ndarray | None = None) -> float:
    """E_C = sum |L - L'| / sum L over each triangle's three edges (Eqs. 12-13);
    ``lengths`` (m, 3): the surface's L (:func:`triangle_edge_lengths`) when the caller
    has them.

    Eq. 13 sums edge lengths triangle by triangle, so an interior edge counts twice; this
    reading reproduces Table 1 (see :func:`shape_error_unique_edges` for the other).
    """
    l3 = triangle_edge_lengths(vertices, faces) if lengths is None else lengths
    l2 = triangle_edge_lengths(uv, faces)
    return float(np.abs(l3 - l2).sum() / l3.sum())


def _edge_lengths(vertices, uv, edges) -> tuple[np.ndarray, np.ndarray]:
    return edge_lengths(vertices, edges), edge_lengths(uv, edges)


def shape_error_unique_edges(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray,
                             edges: np.ndarray | None = None) -> float:
    """E_C with every mesh edge counted once (the reading that does not reproduce Table 1)."""
    edges = edge_table(faces).edges if edges is None else edges
    l3, l2 = _edge_lengths(vertices, uv, edges)
    return float(np.abs(l3 - l2).sum() / l3.sum())


def flipped_faces(uv: np.ndarray, faces: np.ndarray) -> int:
    """Number of faces whose planar image is inverted or collapsed (signed area <= 0)."""
    return int(np.count_nonzero(signed_areas(uv, faces) <= 0))


def face_area_ratio(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(m,) A'_t / A_t: 1 is exact, above 1 the pattern is stretched there, below shrunk."""
    return triangle_areas(uv, faces) / triangle_areas(vertices, faces)


def edge_strain(vertices: np.ndarray, uv: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(k,) engineering strain (L' - L) / L of each unique edge (dimensionless)."""
    l3, l2 = _edge_lengths(vertices, uv, edges)
    return (l2 - l3) / l3


@dataclass(frozen=True)
class Metrics:
    """Summary of a flattening's accuracy, plus the per-element fields behind it.

    Attributes
    ----------
    area_error : float
        E_S (Eq. 10): the faces' area changes sum |A - A'| over their area sum A; 0 when
        every face keeps its area.
    shape_error : float
        E_C (Eqs. 12-13, per-triangle edges): the edges' length changes sum |L - L'| over
        their length sum L; 0 when every edge keeps its length.
    shape_error_unique_edges : float
        E_C with each edge counted once.
    flipped_faces : int
        Faces turned over or collapsed in the pattern (signed planar area <= 0).
    area_ratio_min, area_ratio_max : float
        Extremes of A'/A, a face's pattern area over its surface area (1 is exact).
    strain_max, strain_p95 : float
        Maximum and 95th percentile of |edge strain| |L' - L| / L (0 is exact).
    face_area_ratio : (m,) float64
        A'/A per face.
    edges : (k, 2) int64
        Unique edges, for ``edge_strain``.
    edge_strain : (k,) float64
        (L' - L) / L per unique edge.
    max_strain : float or None
        The strain limit asked for (the ``max_strain`` option), or None.
    limit_met : bool or None
        Whether every edge's |strain| is within ``max_strain`` (None without a limit).
    """

    area_error: float
    shape_error: float
    shape_error_unique_edges: float
    flipped_faces: int
    area_ratio_min: float
    area_ratio_max: float
    strain_max: float
    strain_p95: float
    face_area_ratio: np.ndarray
    edges: np.ndarray
    edge_strain: np.ndarray
    max_strain: float | None = None
    limit_met: bool | None = None

    def summary(self) -> dict[str, float | int]:
        """The scalar figures, for JSON."""
        return {
            "area_error": self.area_error,
            "shape_error": self.shape_error,
            "shape_error_unique_edges": self.shape_error_unique_edges,
            "flipped_faces": self.flipped_faces,
            "area_ratio_min": self.area_ratio_min,
            "area_ratio_max": self.area_ratio_max,
            "strain_max": self.strain_max,
            "strain_p95": self.strain_p95,
            "max_strain": self.max_strain,
            "limit_met": self.limit_met,
        }


def _compare(vertices, faces, uv, edges, face_areas, edge_lengths, edge_face_counts):
    """The per-face and per-edge figures :func:`measure` and :func:`accuracy` read off
    (parameters as :func:`measure`'s): 3D and planar face areas, signed planar areas,
    unique edges, their 3D lengths, length changes, their absolute values, face counts."""
    vertices = np.asarray(vertices, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    faces = np.asarray(faces)
    if edge_face_counts is None:
        table = edge_table(faces)
        if edges is not None and not np.array_equal(edges, table.edges):
            raise ValueError("edges must be edge_table(faces).edges when "
                             "edge_face_counts is not given")
        edges, edge_face_counts = table.edges, table.face_count
    cols3 = vertices.T  # made contiguous only if something is computed from it
    if face_areas is None or edge_lengths is None:
        cols3 = np.ascontiguousarray(cols3)
    cols2 = np.ascontiguousarray(uv.T)
    if face_areas is None:
        a3 = 0.5 * double_areas(cols3, *np.ascontiguousarray(faces.T))
    else:
        a3 = np.asarray(face_areas, dtype=np.float64)
    signed = signed_areas(uv, faces)
    a2 = np.abs(signed)
    i, j = np.ascontiguousarray(edges.T)
    if edge_lengths is None:
        l3e = np.sqrt(squared_lengths(cols3, i, j))
    else:
        l3e = np.asarray(edge_lengths, dtype=np.float64)
    l2e = np.sqrt(squared_lengths(cols2, i, j))
    dl = l2e - l3e
    abs_dl = np.abs(dl)
    count = np.asarray(edge_face_counts, dtype=np.float64)
    return a3, a2, signed, edges, l3e, dl, abs_dl, count


def accuracy(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray,
           edges: np.ndarray | None = None, face_areas: np.ndarray | None = None,
           edge_lengths: np.ndarray | None = None,
           edge_face_counts: np.ndarray | None = None) -> tuple[float, float, int]:
    """E_S, E_C and the flipped faces of ``uv``, as :func:`measure` has them (the same
    figures to the last bit, parameters as its), without the rest: for scoring
    candidate maps."""
    a3, a2, signed, _, l3e, _, abs_dl, count = _compare(
        vertices, faces, uv, edges, face_areas, edge_lengths, edge_face_counts)
    return (float(np.abs(a3 - a2).sum() / a3.sum()),
            float(np.dot(count, abs_dl)) / float(np.dot(count, l3e)),
            int(np.count_nonzero(signed <= 0)))


def percentile(values: np.ndarray, q: float) -> float:
    """``float(np.percentile(values, q))`` of a non-empty (k,) float64 array, numpy's
    ``linear`` method to the bit (its virtual index ``(k - 1) q / 100``, the two order
    statistics around it, its interpolation from the nearer one), without its dispatch
    (which costs more than the metrics of a small patch)."""
    n = len(values)
    if np.isnan(values).any():
        return float("nan")
    at = (n - 1) * (q / 100)
    if at >= n - 1:  # numpy then takes the last order statistic, its weight from -1
        lo = hi = n - 1
        gamma = at + 1
    else:
        lo = math.floor(at)
        hi = lo + 1
        gamma = at - lo
    part = np.partition(values, (lo, hi) if hi != lo else lo)
    a, b = float(part[lo]), float(part[hi])
    diff = b - a
    return b - diff * (1 - gamma) if gamma >= 0.5 else a + diff * gamma


def measure(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray,
            edges: np.ndarray | None = None,
            face_areas: np.ndarray | None = None,
            edge_lengths: np.ndarray | None = None,
            edge_face_counts: np.ndarray | None = None,
            max_strain: float | None = None) -> Metrics:
    """All metrics of a planar map ``uv : (n, 2)`` of the mesh ``(vertices, faces)``.

    One pass over the faces' edges, coordinate by coordinate on contiguous arrays, reads
    off every figure (E_S, both E_C, flips, area ratios, strain).

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    uv : (n, 2) float
    edges : (k, 2) int, optional
        Unique edges (``Mesh.edges``, the order of ``edge_table(faces).edges``);
        computed when absent.
    face_areas : (m,) float, optional
        3D triangle areas (``Mesh.face_areas``); computed when absent.
    edge_lengths : (k,) float, optional
        3D lengths of ``edges`` (``Mesh.edge_lengths``); computed when absent.
    edge_face_counts : (k,) int, optional
        Faces using each of ``edges`` (``Mesh.edge_face_counts``); computed when absent.
        E_C's sums over the faces' edges (Eq. 13) are read off the unique edges, each
        weighted by its count, so the figures are the same to the last bit whether or
        not the cached edge data is passed (the service re-measures without it).
    max_strain : float, optional
        The strain limit: fills ``max_strain`` and ``limit_met``.
    """
    a3, a2, signed, edges, l3e, dl, abs_dl, count = _compare(
        vertices, faces, uv, edges, face_areas, edge_lengths, edge_face_counts)
    len_sum = float(np.dot(count, l3e))
    abs_dl_sum = float(np.dot(count, abs_dl))
    ratio = a2 / a3
    strain = dl / l3e
    abs_strain = abs_dl / l3e  # == |strain| exactly: l3e > 0
    return Metrics(
        area_error=float(np.abs(a3 - a2).sum() / a3.sum()),
        shape_error=abs_dl_sum / len_sum,
        shape_error_unique_edges=float(abs_dl.sum() / l3e.sum()),
        flipped_faces=int(np.count_nonzero(signed <= 0)),
        area_ratio_min=float(ratio.min()),
        area_ratio_max=float(ratio.max()),
        strain_max=float(abs_strain.max()),
        strain_p95=percentile(abs_strain, 95),
        face_area_ratio=ratio,
        edges=edges,
        edge_strain=strain,
        max_strain=None if max_strain is None else float(max_strain),
        limit_met=None if max_strain is None else bool(abs_strain.max() <= max_strain),
    )
