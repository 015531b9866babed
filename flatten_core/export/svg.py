"""SVG cut pattern: the DXF's layers in a millimetre viewBox, so that it prints at 1:1.

The document's ``width``/``height`` are in ``mm`` and its viewBox spans the same number
of user units, so one user unit is one millimetre on paper, a plotter or a laser cutter.
Coordinates are ``result.planar_uv`` times :data:`~flatten_core.export.options.MM_PER_UNIT`,
with v flipped (SVG's y runs down) so the pattern is not mirrored. Each layer is a
``<g>`` with the layer's name as ``id`` and as an Inkscape layer label: ``OUTLINE`` (one
polygon per patch), ``HOLES``, ``SEAM_ALLOWANCE``, ``INTERNAL_EDGES``, ``LABEL`` (the
metrics below the pattern; with several patches each one's number inside it) and, when
darts were cut, ``DARTS`` (one open path per side); with seams or darts, ``NOTCHES``
(each match mark a short line into its piece, its label ``A3`` beside it).
"""

from __future__ import annotations

from xml.sax.saxutils import escape

import numpy as np

from flatten_core.export.options import MM_PER_UNIT, ExportOptions
from flatten_core.export.pattern import (
    CHAR_WIDTH,
    DARTS_LAYER,
    EDGES_LAYER,
    HOLES_LAYER,
    LABEL_LAYER,
    NOTCHES_LAYER,
    OUTLINE_LAYER,
    SEAM_LAYER,
    Pattern,
    label_height,
    pattern_of,
)
from flatten_core.result import FlattenResult

__all__ = ["SVG_NS", "INKSCAPE_NS", "LAYER_STROKES", "pattern_svg", "write_svg"]

SVG_NS = "http://www.w3.org/2000/svg"
INKSCAPE_NS = "http://www.inkscape.org/namespaces/inkscape"

#: Stroke colour of each layer, matching the DXF's colour indices.
LAYER_STROKES = {OUTLINE_LAYER: "#000000", HOLES_LAYER: "#ff00ff", SEAM_LAYER: "#ff0000",
                 EDGES_LAYER: "#0000ff", LABEL_LAYER: "#008000", DARTS_LAYER: "#ff7f00",
                 NOTCHES_LAYER: "#00a0a0"}

#: Hairline width in mm (laser cutters read thin strokes as cut lines).
STROKE_MM = 0.1
#: Margin around the drawing, mm.
MARGIN_MM = 5.0
#: Smallest label font size, mm: below it a printed or engraved label is unreadable.
_LABEL_MIN_MM = 1.0
_FMT = "%.9g"


def _points(xy: np.ndarray) -> str:
    """``"x,y x,y ..."`` for a polygon's ``points`` attribute, in one format call."""
    return " ".join([f"{_FMT},{_FMT}"] * len(xy)) % tuple(xy.ravel())


def _layer(name: str, body: str, fill: str = "none") -> str:
    return (f'<g id="{name}" inkscape:groupmode="layer" inkscape:label="{name}" '
            f'fill="{fill}" stroke="{LAYER_STROKES[name]}" stroke-width="{STROKE_MM}" '
            f'stroke-linejoin="round">\n{body}\n</g>')


def pattern_svg(pattern: Pattern) -> str:
    """The SVG text of ``pattern``: layers in millimetres, one user unit per mm."""
    scale = MM_PER_UNIT[pattern.units]
    flip = np.array([scale, -scale])

    def mm(points: np.ndarray) -> np.ndarray:
        return points * flip

    umin, vmin, umax, vmax = pattern.bounds()
    x0, x1 = umin * scale, umax * scale
    y0, y1 = -vmax * scale, -vmin * scale  # flipped: top of the pattern is vmax
    parts = []
    if pattern.interior_trails is not None:
        d = "".join(f"M{_points(mm(trail))}" for trail in pattern.interior_trails)
        parts.append(_layer(EDGES_LAYER, f'<path d="{d}"/>'))
    pieces = pattern.pieces

    def polygons(rings) -> str:
        return "\n".join(f'<polygon points="{_points(mm(ring))}"/>' for ring in rings)

    parts.append(_layer(OUTLINE_LAYER, polygons(p.outline for p in pieces)))
    holes = [h for p in pieces for h in p.holes]
    if holes:
        parts.append(_layer(HOLES_LAYER, polygons(holes)))
    seams = [r for p in pieces for r in ((p.seam,) if p.seam is not None else ())
             + p.hole_seams]
    if seams:
        parts.append(_layer(SEAM_LAYER, polygons(seams)))
    if pattern.darts:
        paths = "\n".join(f'<polyline points="{_points(mm(side))}"/>'
                          for sides in pattern.darts for side in sides)
        parts.append(_layer(DARTS_LAYER, paths))
    if pattern.notches:
        marks = []
        for n in pattern.notches:
            (ax, ay), (bx, by), (tx, ty) = mm(n.start), mm(n.end), mm(n.label_at)
            marks.append(f'<line x1="{ax:.6g}" y1="{ay:.6g}" x2="{bx:.6g}" y2="{by:.6g}"/>'
                         f'<text x="{tx:.6g}" y="{ty:.6g}" font-family="sans-serif" '
                         f'font-size="{n.height * scale:.6g}" text-anchor="middle" '
                         f'dominant-baseline="middle" stroke="none" '
                         f'fill="{LAYER_STROKES[NOTCHES_LAYER]}">{escape(n.label)}</text>')
        parts.append(_layer(NOTCHES_LAYER, "\n".join(marks)))
    width_right = x1
    bottom = y1
    texts = []
    for piece in pieces:
        if not piece.tag:
            continue
        size = piece.tag_height * scale
        cx, cy = mm(piece.tag_at)
        top = cy - 0.5 * 1.25 * size * (len(piece.tag) - 1)
        lines = "".join(f'<tspan x="{cx:.6g}" y="{top + 1.25 * size * k:.6g}">'
                        f'{escape(line)}</tspan>' for k, line in enumerate(piece.tag))
        texts.append(f'<text font-family="sans-serif" font-size="{size:.6g}" '
                     f'text-anchor="middle" dominant-baseline="middle" stroke="none">'
                     f'{lines}</text>')
    if pattern.label:
        size = max(_LABEL_MIN_MM, label_height(pattern) * scale)
        lines = "".join(f'<tspan x="{x0:.6g}" dy="{1.25 * size:.6g}">{escape(line)}</tspan>'
                        for line in pattern.label)
        texts.append(f'<text x="{x0:.6g}" y="{y1 + 0.5 * size:.6g}" '
                     f'font-family="sans-serif" font-size="{size:.6g}" stroke="none">'
                     f'{lines}</text>')
        bottom = y1 + (0.5 + 1.25 * len(pattern.label) + 0.5) * size
        width_right = max(x1, x0 + CHAR_WIDTH * size * max(map(len, pattern.label)))
    if texts:
        parts.append(_layer(LABEL_LAYER, "\n".join(texts), fill=LAYER_STROKES[LABEL_LAYER]))
    vx, vy = x0 - MARGIN_MM, y0 - MARGIN_MM
    vw, vh = width_right - x0 + 2 * MARGIN_MM, bottom - y0 + 2 * MARGIN_MM
    unit_note = ("input units unknown (units=unitless): drawn at one unit per millimetre"
                 if pattern.units == "unitless"
                 else f"input units {pattern.units}: drawn at 1:1, one user unit per mm")
    head = (f'<?xml version="1.0" encoding="UTF-8"?>\n'
            f'<svg xmlns="{SVG_NS}" xmlns:inkscape="{INKSCAPE_NS}" version="1.1" '
            f'width="{vw:.6f}mm" height="{vh:.6f}mm" '
            f'viewBox="{vx:.6f} {vy:.6f} {vw:.6f} {vh:.6f}">\n'
            f'<desc>{escape(unit_note)}</desc>\n')
    title = f"<title>{escape(pattern.label[0])}</title>\n" if pattern.label else ""
    return head + title + "\n".join(parts) + "\n</svg>\n"


def write_svg(result: FlattenResult, options: ExportOptions | None = None) -> bytes:
    """The SVG cut pattern of a flattening, as UTF-8 bytes.

    Parameters
    ----------
    result : FlattenResult
        Its ``uv`` (n, 2) float64 along each of ``loops`` draws an outline or a hole.
    options : ExportOptions, optional
        Reads ``units`` (the scale to mm), ``seam_allowance``, ``internal_edges``,
        ``label``.

    Returns
    -------
    bytes
        An SVG 1.1 document whose user unit is one millimetre.
    """
    return pattern_svg(pattern_of(result, options)).encode("utf-8")

