"""The cut pattern of a flattening as plain arrays: what the DXF and SVG writers draw.

Both writers take a :class:`Pattern`, so the outline, the interior edges, the seam
allowance and the label are computed once, the same way, in input units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flatten_core import __version__, errors
from flatten_core.export.options import ExportOptions
from flatten_core.pipeline import FlattenResult

__all__ = ["OUTLINE_LAYER", "SEAM_LAYER", "EDGES_LAYER", "LABEL_LAYER", "Pattern",
           "pattern_of", "outline_of", "interior_edges_of", "seam_outline", "label_lines",
           "polygon_area", "polygon_perimeter"]

#: Layer names, the same in DXF (layers) and SVG (``<g>`` ids / Inkscape layers).
OUTLINE_LAYER = "OUTLINE"
SEAM_LAYER = "SEAM_ALLOWANCE"
EDGES_LAYER = "INTERNAL_EDGES"
LABEL_LAYER = "LABEL"


@dataclass(frozen=True)
class Pattern:
    """Layers of a cut pattern, all in input units, planar (u, v) coordinates.

    Attributes
    ----------
    outline : (b, 2) float64
        The boundary loop in ``result.uv``, anticlockwise when the map keeps orientation;
        closed implicitly (the last point joins the first).
    interior_edges : (k_i, 2, 2) float64 or None
        Start and end point of every interior mesh edge, when asked for.
    seam : (s, 2) float64 or None
        The outline offset outward by ``seam_allowance``, closed implicitly.
    label : tuple of str
        Lines of the metrics label (empty when ``label`` is off).
    units : str
        The ``units`` option.
    """

    outline: np.ndarray
    interior_edges: np.ndarray | None
    seam: np.ndarray | None
    label: tuple[str, ...]
    units: str

    def bounds(self) -> tuple[float, float, float, float]:
        """``(umin, vmin, umax, vmax)`` of the outline and the seam, input units."""
        pts = self.outline if self.seam is None else np.vstack([self.outline, self.seam])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def polygon_area(points: np.ndarray) -> float:
    """Signed area of a closed polygon ``points (b, 2)`` (shoelace); > 0 anticlockwise."""
    x, y = points[:, 0], points[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def polygon_perimeter(points: np.ndarray) -> float:
    """Length of a closed polygon ``points (b, 2)``, last point joined to the first."""
    return float(np.linalg.norm(np.roll(points, -1, axis=0) - points, axis=1).sum())


def outline_of(result: FlattenResult) -> np.ndarray:
    """(b, 2) float64 planar outline: ``result.uv`` along ``result.mesh.boundary_loop``."""
    return np.array(result.uv[result.mesh.boundary_loop], dtype=np.float64)


def interior_edges_of(result: FlattenResult) -> np.ndarray:
    """(k_i, 2, 2) float64 planar end points of the edges shared by two faces."""
    table = result.mesh.edge_table
    inner = table.edges[table.face_count == 2]
    return np.asarray(result.uv, dtype=np.float64)[inner]


def seam_outline(outline: np.ndarray, allowance: float) -> np.ndarray:
    """The outline offset outward by ``allowance`` (shapely buffer, mitred corners).

    Mitres keep straight-sided patterns straight-sided (a square grows into a square);
    the mitre limit of 2 bevels spikes at sharp corners, as a tailor would.

    Parameters
    ----------
    outline : (b, 2) float64
        Closed polygon, either orientation; a self-touching one is repaired first.
    allowance : float > 0
        Offset distance, the outline's units.

    Returns
    -------
    (s, 2) float64
        The offset polygon's exterior, anticlockwise, without the repeated closing point.
    """
    import shapely
    from shapely.geometry import Polygon
    from shapely.geometry.polygon import orient

    poly = Polygon(outline)
    if not poly.is_valid:
        poly = shapely.make_valid(poly)
    grown = poly.buffer(allowance, join_style="mitre", mitre_limit=2.0)
    if grown.geom_type == "MultiPolygon":  # a folded outline that make_valid split apart
        grown = max(grown.geoms, key=lambda g: g.area)
    if grown.is_empty or grown.geom_type != "Polygon":
        raise errors.InvalidOption(
            "The seam allowance could not be offset from this outline.",
            option="seam_allowance")
    ring = orient(grown, sign=1.0).exterior
    return np.asarray(ring.coords, dtype=np.float64)[:-1]


def label_lines(result: FlattenResult, options: ExportOptions) -> tuple[str, ...]:
    """The label's lines: what was flattened, how, and how well (the metrics)."""
    m = result.metrics
    o = result.options
    unit = "" if options.units == "unitless" else f" {options.units}"
    square = "" if options.units == "unitless" else f" {options.units}\u00b2"
    outline = outline_of(result)
    lines = [
        f"flatten-service {__version__}: {result.mesh.n_faces} faces, "
        f"method {o['method']} ({o['weights']} weights)",
        f"area 3D {result.mesh.area:.6g}{square}, pattern {abs(polygon_area(outline)):.6g}"
        f"{square}, outline length {polygon_perimeter(outline):.6g}{unit}",
        f"E_S {m.area_error:.4f}  E_C {m.shape_error:.4f}  flipped faces {m.flipped_faces}",
        f"A'/A {m.area_ratio_min:.3f}..{m.area_ratio_max:.3f}  "
        f"edge strain max {m.strain_max:.4f} p95 {m.strain_p95:.4f}",
    ]
    if options.seam_allowance > 0:
        lines.append(f"seam allowance {options.seam_allowance:g}{unit}")
    return tuple(lines)


def pattern_of(result: FlattenResult, options: ExportOptions | None = None) -> Pattern:
    """The :class:`Pattern` of a flattening under ``options`` (defaults: outline + label)."""
    options = ExportOptions() if options is None else options
    outline = outline_of(result)
    return Pattern(
        outline=outline,
        interior_edges=interior_edges_of(result) if options.internal_edges else None,
        seam=seam_outline(outline, options.seam_allowance)
        if options.seam_allowance > 0 else None,
        label=label_lines(result, options) if options.label else (),
        units=options.units,
    )
