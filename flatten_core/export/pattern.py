"""The cut pattern of a flattening as plain arrays: what the DXF and SVG writers draw.

Both writers take a :class:`Pattern`, so the outlines, holes, interior edges, seam
allowances, labels and patch numbers are computed once, the same way, in input units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flatten_core import __version__, errors
from flatten_core.export.options import ExportOptions
from flatten_core.result import FlattenResult

__all__ = ["OUTLINE_LAYER", "HOLES_LAYER", "SEAM_LAYER", "EDGES_LAYER", "LABEL_LAYER",
           "DARTS_LAYER", "NOTCHES_LAYER", "NotchMark", "Piece", "Pattern", "notches_of",
           "pattern_of", "pieces_of", "darts_of",
           "outline_of", "edge_trails", "interior_trails_of", "seam_outline", "seam_rings",
           "label_lines", "made_by", "label_height", "CHAR_WIDTH",
           "polygon_area", "polygon_perimeter"]

#: Layer names, the same in DXF (layers) and SVG (``<g>`` ids / Inkscape layers).
OUTLINE_LAYER = "OUTLINE"
HOLES_LAYER = "HOLES"
SEAM_LAYER = "SEAM_ALLOWANCE"
EDGES_LAYER = "INTERNAL_EDGES"
LABEL_LAYER = "LABEL"
DARTS_LAYER = "DARTS"
NOTCHES_LAYER = "NOTCHES"

#: A notch mark's length, as a share of the pattern's larger side.
NOTCH_SHARE = 0.012

#: A piece's tag (number and metrics) height, as a share of its rectangle's shorter side.
_TAG_SHARE = 0.08


@dataclass(frozen=True)
class Piece:
    """One patch of a cut pattern, input units, planar (u, v) coordinates.

    Attributes
    ----------
    outline : (b, 2) float64
        Its outline in ``result.planar_uv``, anticlockwise when the map keeps orientation;
        closed implicitly (the last point joins the first).
    holes : tuple of (b_i, 2) float64
        Its holes, each closed implicitly (clockwise, as walked with the faces).
    seam : (s, 2) float64 or None
        The outline offset outward by ``seam_allowance``, closed implicitly.
    hole_seams : tuple of (s_i, 2) float64
        The holes offset inward (each hole shrunk) by ``seam_allowance``; a hole narrower
        than twice the allowance has none.
    number : int or None
        Its patch number when the pattern has several pieces.
    tag : tuple of str
        With several pieces: the lines written inside it (its number and metrics).
    tag_at : (2,) float64 or None
        Where the tag is centred: the point of the piece farthest from its edges.
    tag_height : float
        Text height of the tag, input units.
    """

    outline: np.ndarray
    holes: tuple[np.ndarray, ...] = ()
    seam: np.ndarray | None = None
    hole_seams: tuple[np.ndarray, ...] = ()
    number: int | None = None
    tag: tuple[str, ...] = ()
    tag_at: np.ndarray | None = None
    tag_height: float = 0.0


@dataclass(frozen=True)
class NotchMark:
    """A notch as drawn: a short cut from ``start`` (on the outline) to ``end`` (into the
    piece, along the notch's direction), and its ``label`` (``A3``) beyond ``end`` at
    ``label_at``, ``height`` high; input units."""

    start: np.ndarray
    end: np.ndarray
    label: str
    label_at: np.ndarray
    height: float


@dataclass(frozen=True)
class Pattern:
    """Layers of a cut pattern, all in input units, planar (u, v) coordinates.

    Attributes
    ----------
    pieces : tuple of Piece
        One per patch: outline, holes, their seams, and (several pieces) a tag.
    interior_trails : tuple of (p_i, 2) float64, or None
        Open polylines that together draw every interior mesh edge exactly once (see
        :func:`edge_trails`), when asked for.
    label : tuple of str
        Lines of the metrics label (empty when ``label`` is off).
    units : str
        The ``units`` option.
    darts : tuple of (2, p_i, 2) float64
        Each dart's two sides, boundary to tip (empty without darts); the outline runs
        along them too, so a cutter cuts them and a maker sees where to sew.
    notches : tuple of NotchMark
        The match marks on the seams and darts (``result.cut.notches``), labelled so
        that A3 meets B3.
    """

    pieces: tuple[Piece, ...]
    interior_trails: tuple[np.ndarray, ...] | None
    label: tuple[str, ...]
    units: str
    darts: tuple[np.ndarray, ...] = ()
    notches: tuple[NotchMark, ...] = ()

    def bounds(self) -> tuple[float, float, float, float]:
        """``(umin, vmin, umax, vmax)`` of the outlines and the seams, input units."""
        pts = np.vstack([x for p in self.pieces
                         for x in (p.outline, p.seam) if x is not None])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def polygon_area(points: np.ndarray) -> float:
    """Signed area of a closed polygon ``points (b, 2)`` (shoelace); > 0 anticlockwise."""
    x, y = points[:, 0], points[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def polygon_perimeter(points: np.ndarray) -> float:
    """Length of a closed polygon ``points (b, 2)``, last point joined to the first."""
    return float(np.linalg.norm(np.roll(points, -1, axis=0) - points, axis=1).sum())


def notches_of(result: FlattenResult) -> tuple[NotchMark, ...]:
    """The notches of ``result.cut`` as marks: :data:`NOTCH_SHARE` of the pattern's larger
    side long, into the piece, the label as high again beyond the mark's end."""
    cut = result.cut
    if cut is None or not cut.notches:
        return ()
    uv = np.asarray(result.planar_uv, dtype=np.float64)
    ok = np.isfinite(uv).all(axis=1)
    length = NOTCH_SHARE * float(np.ptp(uv[ok], axis=0).max())
    return tuple(NotchMark(start=np.asarray(n.point), end=n.point + length * n.direction,
                           label=n.label, label_at=n.point + 2.2 * length * n.direction,
                           height=length) for n in cut.notches)


def pieces_of(result: FlattenResult) -> list[tuple[int | None, np.ndarray,
                                                   tuple[np.ndarray, ...], object]]:
    """``(number, outline ids, hole ids, metrics)`` of each patch of a result: its loops as
    vertex ids of ``result.planar_mesh`` (the input's own without darts); number and
    metrics None for a lone patch."""
    if result.patches:
        return [(p.number, p.loops[0], p.loops[1:], p.metrics) for p in result.patches]
    loops = result.loops or (result.planar_mesh.boundary_loop,)
    return [(None, loops[0], tuple(loops[1:]), None)]


def outline_of(result: FlattenResult) -> np.ndarray:
    """(b, 2) float64 planar outline of a lone patch: ``result.planar_uv`` along its
    outline (with darts, the cut patch's: the darts' sides included)."""
    return np.array(result.planar_uv[pieces_of(result)[0][1]], dtype=np.float64)


def darts_of(result: FlattenResult) -> tuple[np.ndarray, ...]:
    """Each dart's two sides as (2, p_i, 2) float64 planar polylines (empty without)."""
    cut = result.cut
    if cut is None:
        return ()
    return tuple(np.asarray(cut.sides_uv(d), dtype=np.float64) for d in cut.darts)


def _pointer_steps(n: int) -> int:
    """Doubling steps after which a pointer chain of n nodes has reached its end."""
    return max(1, int(np.ceil(np.log2(max(n, 2))))) + 1


def edge_trails(edges: np.ndarray) -> list[np.ndarray]:
    """Cover undirected edges by trails (walks that use each edge once), as vertex lists.

    A cutter or plotter draws a trail without lifting the tool, and a CAD file holds
    one polyline per trail instead of one line per edge (ezdxf's cost is per
    entity). At every vertex the edge ends are paired up in sorted order; a trail
    enters a vertex by one end of a pair and leaves by the other, so trails stop only
    at vertices of odd degree, and closed walks are opened at their smallest end.
    Ordering uses pointer doubling (list ranking), O(k log k), no loop over edges.

    Parameters
    ----------
    edges : (k, 2) int
        Vertex indices of each edge; each edge appears once.

    Returns
    -------
    list of (p_i + 1,) int64
        The vertices along each trail; trail i draws p_i edges, and the p_i add up to k.
    """
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    k = len(edges)
    if k == 0:
        return []
    n_end = 2 * k
    ends = np.arange(n_end)
    vertex = edges.ravel()  # end 2 e + s sits at edges[e, s]; end ^ 1 is the other end
    order = np.argsort(vertex, kind="stable")
    first = np.r_[0, np.flatnonzero(np.diff(vertex[order])) + 1]
    count = np.diff(np.r_[first, n_end])
    rank = ends - np.repeat(first, count)  # place of order[i] among its vertex's ends
    paired = (rank % 2 == 0) & (rank + 1 < np.repeat(count, count))
    partner = np.full(n_end, -1, dtype=np.int64)
    a, b = order[paired], order[np.flatnonzero(paired) + 1]
    partner[a], partner[b] = b, a
    # An "entry" x walks its edge from vertex[x] to vertex[x ^ 1]; the walk goes on
    # through the end paired with x ^ 1 there, or stops if that end has no partner.
    succ = partner[ends ^ 1]
    steps = _pointer_steps(n_end)

    jump = succ.copy()  # after the doubling, only entries on closed walks still point on
    for _ in range(steps):
        live = jump >= 0
        jump[live] = jump[jump[live]]
    closed = jump >= 0
    if closed.any():  # open each closed walk just before its smallest entry
        smallest = np.where(closed, ends, n_end)
        hop = np.where(closed, succ, ends)
        for _ in range(steps):
            smallest = np.minimum(smallest, smallest[hop])
            hop = hop[hop]
        on = np.flatnonzero(closed)
        succ[on[succ[on] == smallest[succ[on]]]] = -1

    to_end = (succ >= 0).astype(np.int64)  # list ranking: steps to the walk's last entry
    last = np.where(succ >= 0, succ, ends)
    nxt = succ.copy()
    for _ in range(steps):
        live = nxt >= 0
        if not live.any():
            break
        to_end[live] += to_end[nxt[live]]
        last[live] = last[nxt[live]]
        nxt[live] = nxt[nxt[live]]
    has_pred = np.zeros(n_end, dtype=bool)
    has_pred[succ[succ >= 0]] = True
    heads = np.flatnonzero(~has_pred)
    head_of_last = np.full(n_end, -1, dtype=np.int64)
    head_of_last[last[heads]] = heads
    head = head_of_last[last]
    # Every walk was found twice, once per direction: keep the one with the smaller head.
    kept = np.where(head[0::2] < head[1::2], ends[0::2], ends[1::2])
    kept = kept[np.lexsort((-to_end[kept], head[kept]))]
    cuts = np.flatnonzero(np.diff(head[kept])) + 1
    return [np.r_[vertex[run[0]], vertex[run ^ 1]] for run in np.split(kept, cuts)]


def interior_trails_of(result: FlattenResult) -> tuple[np.ndarray, ...]:
    """Planar polylines (p_i, 2) float64 drawing each edge shared by two faces once."""
    table = result.planar_mesh.edge_table
    uv = np.asarray(result.planar_uv, dtype=np.float64)
    return tuple(uv[t] for t in edge_trails(table.edges[table.face_count == 2]))


def seam_outline(outline: np.ndarray, allowance: float) -> np.ndarray:
    """The outline offset outward by ``allowance`` (:func:`seam_rings` without holes)."""
    return seam_rings(outline, (), allowance)[0]


def seam_rings(outline: np.ndarray, holes: tuple[np.ndarray, ...],
               allowance: float) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """The seam (or cutting) lines of a piece: its outline offset outward by
    ``allowance``, and each hole offset inward (shapely buffer, mitred corners).

    The piece is buffered as one polygon with holes, so the allowance grows the outline
    and shrinks every hole: the material kept for the seam goes round both. Mitres keep
    straight-sided patterns straight-sided (a square grows into a square); the mitre
    limit of 2 bevels spikes at sharp corners, as a tailor would.

    Parameters
    ----------
    outline : (b, 2) float64
        Closed polygon, either orientation; a self-touching one is repaired first.
    holes : tuple of (b_i, 2) float64
        Closed polygons inside it.
    allowance : float > 0
        Offset distance, the outline's units.

    Returns
    -------
    exterior : (s, 2) float64
        The offset outline, anticlockwise, without the repeated closing point.
    interiors : tuple of (s_i, 2) float64
        The shrunk holes, clockwise; a hole narrower than twice the allowance closes up
        and has none.
    """
    import shapely
    from shapely.geometry import Polygon
    from shapely.geometry.polygon import orient

    poly = Polygon(outline, [h for h in holes if len(h) >= 3])
    if not poly.is_valid:
        poly = shapely.make_valid(poly)
    grown = poly.buffer(allowance, join_style="mitre", mitre_limit=2.0)
    if grown.geom_type == "MultiPolygon":  # a folded outline that make_valid split apart
        grown = max(grown.geoms, key=lambda g: g.area)
    if grown.is_empty or grown.geom_type != "Polygon":
        raise errors.InvalidOption(
            "The seam allowance could not be offset from this outline.",
            option="seam_allowance")
    grown = orient(grown, sign=1.0)
    return (np.asarray(grown.exterior.coords, dtype=np.float64)[:-1],
            tuple(np.asarray(ring.coords, dtype=np.float64)[:-1]
                  for ring in grown.interiors))


#: Advance of one label character as a share of the text height (a sans-serif average).
CHAR_WIDTH = 0.6
#: Largest label text height as a share of the pattern's larger side.
_LABEL_MAX_SHARE = 0.05


def made_by(result: FlattenResult) -> tuple[str, str]:
    """What made the pattern, in two short lines: the release, and the initial map it
    started from (with its weights and ``n_v`` when they were the method's).

    Parameters
    ----------
    result : FlattenResult
    """
    o = result.options
    start = o["method"] if result.relax is None else result.relax.start
    details = [f"{o['weights']} weights" if o.get("weights") else "",
               f"n_v={o['n_v']}" if o.get("n_v") else ""] if start == o["method"] else []
    initial = f"initial map {start}" + "".join(f", {d}" for d in details if d)
    if result.relax is None:  # several patches (or pieces) each have their own
        each = result.patches and o.get("relax", "none") != "none"
        return (f"release {o['relax']} per patch" if each else "release none"), initial
    r = result.relax
    return f"release {r.energy}, {r.iterations} iterations, stop {r.stop}", initial


def label_height(pattern: Pattern) -> float:
    """Text height of the label, input units: its longest line as wide as the part, at
    most 5 % of the part's larger side (so a label never dwarfs a small part, nor
    shrinks to a speck beside a wide one).

    Parameters
    ----------
    pattern : Pattern
        Its ``label`` must not be empty.
    """
    umin, vmin, umax, vmax = pattern.bounds()
    width = umax - umin
    longest = max(map(len, pattern.label))
    return min(_LABEL_MAX_SHARE * max(width, vmax - vmin), width / (CHAR_WIDTH * longest))


def label_lines(result: FlattenResult, options: ExportOptions) -> tuple[str, ...]:
    """The label's lines: what was flattened, how, and how well (the metrics)."""
    m = result.metrics
    unit = "" if options.units == "unitless" else f" {options.units}"
    square = "" if options.units == "unitless" else f" {options.units}\u00b2"
    pieces = pieces_of(result)
    uv = np.asarray(result.planar_uv, dtype=np.float64)
    area = sum(abs(polygon_area(uv[outline])) - sum(abs(polygon_area(uv[h])) for h in holes)
               for _, outline, holes, _ in pieces)
    length = sum(polygon_perimeter(uv[outline]) for _, outline, _, _ in pieces)
    holes = sum(len(h) for _, _, h, _ in pieces)
    what = f"{result.mesh.n_faces} faces"
    if len(pieces) > 1:
        what = f"{len(pieces)} patches, {what}"
    if holes:
        what += f", {holes} hole{'s' if holes > 1 else ''}"
    lines = [
        f"flatten-service {__version__}: {what}",
        *made_by(result),
        f"area 3D {result.mesh.area:.6g}{square}, pattern {area:.6g}"
        f"{square}, outline length {length:.6g}{unit}",
        f"E_S {m.area_error:.4f}  E_C {m.shape_error:.4f}  flipped faces {m.flipped_faces}",
        f"A'/A {m.area_ratio_min:.3f}..{m.area_ratio_max:.3f}  "
        f"edge strain max {m.strain_max:.4f} p95 {m.strain_p95:.4f}",
    ]
    if m.max_strain is not None:
        lines.append(f"strain limit {m.max_strain:g}: {'met' if m.limit_met else 'NOT met'}")
    if result.cut is not None:
        c = result.cut
        lines.append(f"darts {len(c.darts)}, length {c.total_length:.6g}{unit} "
                     f"({c.total_length / c.boundary_length:.3f} of the boundary)")
    if result.skipped:
        lines.append("skipped patches " + ", ".join(str(s["patch"]) for s in result.skipped))
    if options.seam_allowance > 0:
        lines.append(f"seam allowance {options.seam_allowance:g}{unit}")
    return tuple(lines)


def _tag(outline: np.ndarray, holes: tuple[np.ndarray, ...]) -> tuple[np.ndarray, float]:
    """Where a piece's tag goes (the pole of inaccessibility of the piece, shapely's
    polylabel) and its text height (:data:`_TAG_SHARE` of the rectangle's shorter side)."""
    import shapely
    from shapely.geometry import Polygon
    from shapely.ops import polylabel

    poly = Polygon(outline, [h for h in holes if len(h) >= 3])
    if not poly.is_valid:
        poly = shapely.make_valid(poly)
        if poly.geom_type != "Polygon":
            poly = max(getattr(poly, "geoms", [poly]), key=lambda g: g.area)
    span = np.ptp(outline, axis=0)
    try:
        at = polylabel(poly, tolerance=0.01 * float(span.max()))
        point = np.array([at.x, at.y])
    except Exception:  # noqa: BLE001 - a degenerate ring: its centre will do
        point = outline.mean(axis=0)
    return point, _TAG_SHARE * float(span.min())


def pattern_of(result: FlattenResult, options: ExportOptions | None = None) -> Pattern:
    """The :class:`Pattern` of a flattening under ``options`` (defaults: outline + label)."""
    options = ExportOptions() if options is None else options
    uv = np.asarray(result.planar_uv, dtype=np.float64)
    from flatten_core.cutting.seams import piece_letter

    pieces = []
    listed = pieces_of(result)
    cut = result.cut
    lettered = cut is not None and (cut.pieces > 1 or bool(cut.notches))
    for number, outline_ids, hole_ids, metrics in listed:
        outline = np.array(uv[outline_ids])
        holes = tuple(np.array(uv[h]) for h in hole_ids)
        seam, hole_seams = (seam_rings(outline, holes, options.seam_allowance)
                            if options.seam_allowance > 0 else (None, ()))
        tag, at, height = (), None, 0.0
        if lettered:  # a piece of a cut pattern: its letter, as its notches read
            tag = (piece_letter(number or 1),)
            at, height = _tag(outline, holes)
            height *= 2.0
        elif len(listed) > 1:
            tag = (f"patch {number}",)
            if options.label:
                tag += (f"E_S {metrics.area_error:.4f} E_C {metrics.shape_error:.4f}",)
            at, height = _tag(outline, holes)
        pieces.append(Piece(outline, holes, seam, hole_seams, number, tag, at, height))
    return Pattern(
        pieces=tuple(pieces),
        interior_trails=interior_trails_of(result) if options.internal_edges else None,
        label=label_lines(result, options) if options.label else (),
        units=options.units,
        darts=darts_of(result),
        notches=notches_of(result),
    )
