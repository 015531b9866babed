"""AAMA / ASTM D6673 DXF: the pattern as the apparel and leather CAD systems exchange it.

ASTM D6673-10 ("Sewn Products Pattern Data Interchange", after ANSI/AAMA-292) puts each
pattern piece in a DXF BLOCK, inserted once in the model space, and gives each kind of
line a numbered layer (the table of the standard, as Patro's summary of D6673-10 and
Romans CAD's "AAMA layer convention" list it):

====  ==========================  =============================================
layer  what                        here
====  ==========================  =============================================
1     piece boundary (cut line)   the outline, or the seam allowance's when set;
                                  and the piece and style system text
2     turn points                 POINTs at the boundary's corners
4     notches                     a slit from the cut line into the piece
7     grain line                  a LINE through the piece along its grain
8     internal lines (not cut)    the interior mesh edges (``internal_edges``)
11    internal cut-outs           the holes (their cut lines)
14    sew lines                   outline and holes, with a seam allowance
15    annotation text             the piece's metrics; the pattern's label
====  ==========================  =============================================

Piece system text (TEXT on layer 1 inside the block): ``Piece Name: A``, ``Size: BASE``,
``Quantity: 1``; style system text in the model space: ``Style Name:``, ``Sample Size:
BASE`` and, with ``units`` in metric or imperial units, ``Units: METRIC`` or ``ENGLISH``.

What the standard leaves open and what is chosen here (docs/api.md, "AAMA DXF"):
the DXF version (D6673 names AutoCAD R13, which ezdxf cannot write: R2000, the nearest
it writes, whose header holds ``$INSUNITS`` and ``$MEASUREMENT``); coordinates in input
units (the standard assumes millimetres or inches; ``units`` says which, via the header
and the Units text); boundary vertices not marked on layer 2 are curve points, the
polyline between them straight (no layer 3 points are written); without ``grain`` the
grain line runs along u as the piece is laid out; pieces are named by letter (A, B, ...,
as the notches read: A3 meets B3).
"""

from __future__ import annotations

import io
from typing import Any

import ezdxf
import numpy as np

from flatten_core import __version__
from flatten_core.export.options import INSUNITS, ExportOptions
from flatten_core.export.pattern import interior_trails_of, pattern_of
from flatten_core.result import FlattenResult

__all__ = ["AAMA_LAYERS", "DXF_VERSION", "TURN_DEGREES", "piece_name", "grain_line",
           "turn_points", "notch_lines", "aama_document", "write_dxf_aama"]

#: The layers written, by what they hold (names are the standard's numbers).
AAMA_LAYERS = {"boundary": "1", "turn_points": "2", "notches": "4", "grain": "7",
               "internal": "8", "cutouts": "11", "sew": "14", "annotation": "15"}
#: ezdxf writes no R13 (the standard's version); R2000 is the nearest, with $INSUNITS.
DXF_VERSION = "R2000"
#: A boundary vertex where the outline turns by at least this much is a turn point.
TURN_DEGREES = 30.0
#: Without a seam allowance, a notch is this share of the piece's larger side deep.
_NOTCH_SHARE = 0.01
#: Grain line: this share of the chord through the piece's label point.
_GRAIN_SHARE = 0.8
#: Text height as a share of the piece's shorter side (and at most of the longer).
_TEXT_SHARE = 0.05


def piece_name(number: int | None) -> str:
    """The piece's name: its number as letters (1 -> A, 27 -> AA); ``A`` for a lone one."""
    n, out = 1 if number is None else int(number), ""
    while n > 0:
        n, r = divmod(n - 1, 26)
        out = chr(65 + r) + out
    return out


def turn_points(ring: np.ndarray, degrees: float = TURN_DEGREES) -> np.ndarray:
    """(t, 2) the vertices of the closed polygon ``ring (b, 2)`` where it turns by at
    least ``degrees`` (its corners; the other vertices are curve points)."""
    a = np.roll(ring, 1, axis=0) - ring
    b = np.roll(ring, -1, axis=0) - ring
    back, ahead = -a, b
    cross = back[:, 0] * ahead[:, 1] - back[:, 1] * ahead[:, 0]
    dot = (back * ahead).sum(axis=1)
    turn = np.abs(np.arctan2(cross, dot))
    return ring[turn >= np.deg2rad(degrees)]


def grain_line(outline: np.ndarray, holes: tuple[np.ndarray, ...], through: np.ndarray,
               direction: np.ndarray) -> np.ndarray:
    """(2, 2) the grain line: :data:`_GRAIN_SHARE` of the chord of the piece along the
    unit ``direction (2,)`` through the point ``through (2,)``, centred on the chord."""
    from shapely.geometry import LineString, Point, Polygon

    poly = Polygon(outline, [h for h in holes if len(h) >= 3]).buffer(0)
    span = float(np.ptp(outline, axis=0).max())
    ray = LineString([through - 2 * span * direction, through + 2 * span * direction])
    chord = poly.intersection(ray)
    parts = list(getattr(chord, "geoms", [chord]))
    lines = [g for g in parts if g.geom_type == "LineString" and g.length > 0]
    if not lines:
        ends = np.array([through - 0.1 * span * direction, through + 0.1 * span * direction])
        return ends
    near = min(lines, key=lambda g: g.distance(Point(through)))
    ends = np.asarray(near.coords, dtype=np.float64)[[0, -1]]
    centre = ends.mean(axis=0)
    return centre + _GRAIN_SHARE * (ends - centre)


def notch_lines(notches, allowance: float, span: float) -> list[tuple[Any, np.ndarray]]:
    """``(piece, (2, 2) slit)`` of each notch (``point`` on the outline, ``direction``
    the unit normal into the piece, ``piece`` its number): from the cut line (the
    outline moved out by ``allowance``) into the piece, half the allowance deep (or
    :data:`_NOTCH_SHARE` of ``span`` without one)."""
    depth = 0.5 * allowance if allowance > 0 else _NOTCH_SHARE * span
    out = []
    for n in notches:
        p, d = np.asarray(n.point, dtype=np.float64), np.asarray(n.direction, np.float64)
        start = p - allowance * d
        out.append((getattr(n, "piece", None), np.array([start, start + depth * d])))
    return out


def _directions(result: FlattenResult, count: int) -> list[np.ndarray]:
    """Each piece's grain direction in the plane: +u turned by its placement (with
    ``grain`` each pattern was turned so that +u is its grain), +u for a lone one."""
    if result.patches:
        return [np.array([np.cos(p.placement.angle), np.sin(p.placement.angle)])
                if result.options.get("grain") is not None else np.array([1.0, 0.0])
                for p in result.patches]
    return [np.array([1.0, 0.0])] * count


def _polyline(space, points: np.ndarray, layer: str, closed: bool = True) -> None:
    space.add_polyline2d([(float(x), float(y)) for x, y in points], close=closed,
                         dxfattribs={"layer": layer})


def _text(space, text: str, at: np.ndarray, height: float, layer: str) -> None:
    space.add_text(text, dxfattribs={"layer": layer, "height": height,
                                     "insert": (float(at[0]), float(at[1]))})


def aama_document(result: FlattenResult, options: ExportOptions | None = None):
    """The AAMA / ASTM D6673 drawing of ``result``: one block per piece (named by
    :func:`piece_name`), inserted where the layout put it; ezdxf Drawing, input units."""
    options = ExportOptions() if options is None else options
    pattern = pattern_of(result, options)
    doc = ezdxf.new(DXF_VERSION)
    doc.units = INSUNITS[options.units]
    doc.header["$MEASUREMENT"] = 0 if options.units in ("in", "ft") else 1
    for layer in AAMA_LAYERS.values():
        doc.layers.add(layer)
    msp = doc.modelspace()
    pieces = pattern.pieces
    directions = _directions(result, len(pieces))
    allowance = float(options.seam_allowance)
    trails = interior_trails_of(result) if options.internal_edges else ()
    owner = _owners(pieces, trails)
    umin, vmin, umax, vmax = pattern.bounds()
    span_all = max(umax - umin, vmax - vmin)
    notches = notch_lines(getattr(result.cut, "notches", None) or (), allowance, span_all)
    for k, piece in enumerate(pieces):
        name = piece_name(piece.number)
        cut = piece.seam if piece.seam is not None else piece.outline
        base = cut.min(axis=0)
        block = doc.blocks.new(name=name, base_point=(0.0, 0.0))
        _polyline(block, cut - base, AAMA_LAYERS["boundary"])
        for point in turn_points(cut) - base:
            block.add_point((float(point[0]), float(point[1])),
                            dxfattribs={"layer": AAMA_LAYERS["turn_points"]})
        cut_holes = piece.hole_seams if piece.seam is not None else piece.holes
        for hole in cut_holes:
            _polyline(block, hole - base, AAMA_LAYERS["cutouts"])
        if piece.seam is not None:  # the sew lines: the outline and the holes as solved
            for ring in (piece.outline, *piece.holes):
                _polyline(block, ring - base, AAMA_LAYERS["sew"])
        span = np.ptp(piece.outline, axis=0)
        at = piece.tag_at if piece.tag_at is not None else _inside(piece)
        grain = grain_line(piece.outline, piece.holes, at, directions[k])
        block.add_line(*(tuple(map(float, p - base)) for p in grain),
                       dxfattribs={"layer": AAMA_LAYERS["grain"]})
        for trail in (t for t, o in zip(trails, owner, strict=True) if o == k):
            _polyline(block, trail - base, AAMA_LAYERS["internal"], closed=False)
        for piece_number, slit in notches:
            if piece_number == piece.number or len(pieces) == 1:
                block.add_line(*(tuple(map(float, p - base)) for p in slit),
                               dxfattribs={"layer": AAMA_LAYERS["notches"]})
        height = _TEXT_SHARE * float(min(span.min(), span.max() / 4))
        lines = [f"Piece Name: {name}", "Size: BASE", "Quantity: 1"]
        start = at - base + [0.0, 1.5 * height]
        for i, line in enumerate(lines):
            _text(block, line, start - [0.0, 1.5 * height * i], height,
                  AAMA_LAYERS["boundary"])
        for i, line in enumerate(piece.tag[1:]):  # the metrics: annotation, not system text
            _text(block, line, start - [0.0, 1.5 * height * (len(lines) + i)], height,
                  AAMA_LAYERS["annotation"])
        msp.add_blockref(name, (float(base[0]), float(base[1])))
    height = 0.02 * span_all
    style = ["Style Name: flatten-service", f"Author: flatten-service {__version__}",
             "Sample Size: BASE"]
    if options.units in ("mm", "cm", "m"):
        style.append("Units: METRIC")
    elif options.units in ("in", "ft"):
        style.append("Units: ENGLISH")
    for i, line in enumerate(style):
        _text(msp, line, np.array([umin, vmin - 1.5 * height * (i + 1)]), height,
              AAMA_LAYERS["boundary"])
    for i, line in enumerate(pattern.label):
        _text(msp, line, np.array([umin, vmin - 1.5 * height * (len(style) + i + 1)]),
              height, AAMA_LAYERS["annotation"])
    return doc


def _inside(piece) -> np.ndarray:
    """(2,) a point well inside a piece: its pole of inaccessibility (shapely's
    polylabel), as the tags of several pieces are placed."""
    from shapely.geometry import Polygon
    from shapely.ops import polylabel

    poly = Polygon(piece.outline, list(piece.holes)).buffer(0)
    if poly.geom_type != "Polygon":
        poly = max(poly.geoms, key=lambda g: g.area)
    at = polylabel(poly, tolerance=0.01 * float(np.ptp(piece.outline, axis=0).max()))
    return np.array([at.x, at.y])


def _owners(pieces, trails) -> list[int]:
    """The piece each trail (open polyline) lies in, by the midpoint of its first edge."""
    if not trails:
        return []
    import shapely
    from shapely.geometry import Polygon

    mids = np.array([0.5 * (t[0] + t[1]) for t in trails])
    owner = np.full(len(trails), -1)
    for k, piece in enumerate(pieces):
        inside = shapely.contains_xy(Polygon(piece.outline, list(piece.holes)).buffer(0),
                                     mids[:, 0], mids[:, 1])
        owner[(owner < 0) & inside] = k
    return owner.tolist()


def write_dxf_aama(result: FlattenResult, options: ExportOptions | None = None) -> bytes:
    """The ``dxf-aama`` entry of the format table: :func:`aama_document` as UTF-8 bytes.

    Parameters
    ----------
    result : FlattenResult
    options : ExportOptions, optional
        Reads ``units``, ``seam_allowance``, ``internal_edges`` and ``label``.
    """
    stream = io.StringIO()
    aama_document(result, options).write(stream)
    return stream.getvalue().encode("utf-8")

