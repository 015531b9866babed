"""DXF cut pattern (ezdxf): the planar outline at true scale, for any CAD or cutting tool.

Layers (see :mod:`flatten_core.export.pattern`): ``OUTLINE`` one closed LWPOLYLINE per
patch; ``HOLES`` one closed LWPOLYLINE per hole; ``SEAM_ALLOWANCE`` the outlines offset
outward and the holes inward by ``seam_allowance`` (optional); ``INTERNAL_EDGES`` open
LWPOLYLINEs that draw every interior mesh edge once (optional); ``LABEL`` one MTEXT with
the metrics below the pattern and, with several patches, one inside each with its number
(and its metrics); ``DARTS`` two open LWPOLYLINEs per dart (its sides, boundary to tip),
when darts were cut. Coordinates are the pattern's planar ones unchanged, in input units;
``$INSUNITS`` says what a unit is (from the explicit ``units`` option, never guessed).
"""

from __future__ import annotations

import io

import ezdxf
import numpy as np
from ezdxf.enums import MTextEntityAlignment, TextEntityAlignment

from flatten_core.export.options import INSUNITS, ExportOptions
from flatten_core.export.pattern import (
    DARTS_LAYER,
    EDGES_LAYER,
    HOLES_LAYER,
    LABEL_LAYER,
    NOTCHES_LAYER,
    OUTLINE_LAYER,
    SEAM_LAYER,
    Pattern,
    pattern_of,
)
from flatten_core.result import FlattenResult

__all__ = ["DXF_VERSION", "LAYER_COLOURS", "pattern_document", "write_dxf"]

#: AutoCAD 2010 format: UTF-8 text, LWPOLYLINE and MTEXT, read by every current CAD tool.
DXF_VERSION = "R2010"

#: AutoCAD colour index of each layer: white/black outline, magenta holes, red seam (the
#: cut line when present), blue interior edges, green label, orange darts.
LAYER_COLOURS = {OUTLINE_LAYER: 7, HOLES_LAYER: 6, SEAM_LAYER: 1, EDGES_LAYER: 5,
                 LABEL_LAYER: 3, DARTS_LAYER: 30, NOTCHES_LAYER: 4}

#: Label text height as a share of the pattern's larger side.
_LABEL_HEIGHT = 0.025


def pattern_document(pattern: Pattern) -> ezdxf.document.Drawing:
    """An ezdxf drawing of ``pattern``, one layer per part, in the pattern's units.

    Parameters
    ----------
    pattern : Pattern
        Pieces (outlines, holes, optional seams, tags), optional interior edges, label
        lines; input units.

    Returns
    -------
    ezdxf.document.Drawing
        Only the layers that have entities are created. The label's text height is
        2.5 % of the pattern's larger side, its top-left corner one height below it.
    """
    doc = ezdxf.new(DXF_VERSION)
    doc.units = INSUNITS[pattern.units]  # sets $INSUNITS
    # $MEASUREMENT picks metric (1) or imperial (0) hatch/linetype defaults.
    doc.header["$MEASUREMENT"] = 0 if pattern.units in ("in", "ft") else 1
    msp = doc.modelspace()
    pieces = pattern.pieces
    used = [OUTLINE_LAYER]
    if any(p.holes for p in pieces):
        used.append(HOLES_LAYER)
    if any(p.seam is not None for p in pieces):
        used.append(SEAM_LAYER)
    if pattern.interior_trails is not None:
        used.append(EDGES_LAYER)
    if pattern.label or any(p.tag for p in pieces):
        used.append(LABEL_LAYER)
    if pattern.darts:
        used.append(DARTS_LAYER)
    if pattern.notches:
        used.append(NOTCHES_LAYER)
    for name in used:
        doc.layers.add(name, color=LAYER_COLOURS[name])

    for piece in pieces:
        _add_polyline(msp, piece.outline, True, OUTLINE_LAYER)
        for hole in piece.holes:
            _add_polyline(msp, hole, True, HOLES_LAYER)
        for ring in ((piece.seam,) if piece.seam is not None else ()) + piece.hole_seams:
            _add_polyline(msp, ring, True, SEAM_LAYER)
        if piece.tag:
            tag = msp.add_mtext("\\P".join(_mtext_escape(line) for line in piece.tag),
                                dxfattribs={"layer": LABEL_LAYER,
                                            "char_height": piece.tag_height})
            tag.set_location(tuple(piece.tag_at),
                             attachment_point=MTextEntityAlignment.MIDDLE_CENTER)
    if pattern.interior_trails is not None:
        # One open polyline per trail rather than one LINE per edge: ezdxf builds a
        # Python object per entity (a 50k-face mesh has 75k interior edges).
        for trail in pattern.interior_trails:
            _add_polyline(msp, trail, False, EDGES_LAYER)
    for sides in pattern.darts:
        for side in sides:
            _add_polyline(msp, side, False, DARTS_LAYER)
    for n in pattern.notches:  # each a LINE into its piece and its label (TEXT)
        msp.add_line(tuple(n.start), tuple(n.end), dxfattribs={"layer": NOTCHES_LAYER})
        msp.add_text(n.label, height=n.height, dxfattribs={"layer": NOTCHES_LAYER}
                     ).set_placement(tuple(n.label_at), align=TextEntityAlignment.MIDDLE_CENTER)
    if pattern.label:
        umin, vmin, umax, vmax = pattern.bounds()
        height = _LABEL_HEIGHT * max(umax - umin, vmax - vmin)
        text = msp.add_mtext("\\P".join(_mtext_escape(line) for line in pattern.label),
                             dxfattribs={"layer": LABEL_LAYER, "char_height": height})
        text.set_location((umin, vmin - height), attachment_point=MTextEntityAlignment.TOP_LEFT)
    return doc


def _add_polyline(msp, points: np.ndarray, closed: bool, layer: str) -> None:
    """Add an LWPOLYLINE through ``points (p, 2)`` in one array assignment.

    ``add_lwpolyline(points)`` appends point by point, concatenating the whole array
    each time (quadratic in the points); ``lwpoints.set`` takes the
    packed (x, y, start width, end width, bulge) rows at once.
    """
    line = msp.add_lwpolyline([], close=closed, dxfattribs={"layer": layer})
    packed = np.zeros((len(points), 5), dtype=np.float64)
    packed[:, :2] = points
    line.lwpoints.set(packed)


def _mtext_escape(line: str) -> str:
    """Escape MTEXT's control characters (backslash, braces) so a line prints as written."""
    return line.replace("\\", "\\\\").replace("{", "\\{").replace("}", "\\}")


def write_dxf(result: FlattenResult, options: ExportOptions | None = None) -> bytes:
    """The DXF cut pattern of a flattening, as UTF-8 bytes.

    Parameters
    ----------
    result : FlattenResult
        Its ``uv`` (n, 2) float64 along each of ``loops`` draws an outline or a hole.
    options : ExportOptions, optional
        Reads ``units``, ``seam_allowance``, ``internal_edges`` and ``label``.

    Returns
    -------
    bytes
        A DXF R2010 document; ``ezdxf.read`` or any CAD tool reads it back.
    """
    pattern = pattern_of(result, options)
    stream = io.StringIO()
    pattern_document(pattern).write(stream)
    return stream.getvalue().encode("utf-8")
