"""Nesting: patterns packed close on a roll or on sheets, by their outlines, not rectangles.

``layout="nest"`` hands each pattern's outline to sparrow (Gardeyn and Wauters'
strip-packing heuristic, through its Python binding spyrrow), which packs irregular
polygons on a strip of fixed width and shortens the strip. Each outline is simplified
within :data:`SIMPLIFY_SHARE` of the gap and grown by half the gap plus that tolerance,
so grown outlines that do not overlap keep the patterns at least ``layout_gap`` apart
(holes are filled: sparrow places nothing inside another item). Rotations are free, or
0 and 180 degrees where a ``grain`` fixes the pattern's axis.

Deterministic: a fixed seed, one worker thread and a budget of evaluations
(:data:`NEST_EVALUATIONS`), which does the same work on any machine; the solver's own
time limit is set far beyond what the budget takes (:data:`NEST_TIME_CEILING`), and a
result that reached it anyway says so in a warning.

Sheets (``sheet_length``): the patterns left are nested on the strip, those that lie
wholly within the first ``sheet_length`` of it make one sheet, and the rest go round
again; sheet k is drawn ``k (sheet_length + gap)`` along v.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from flatten_core import errors

from .placement import convex_hull, rotation

__all__ = ["NEST_EVALUATIONS", "NEST_SEED", "NEST_TIME_CEILING", "SIMPLIFY_SHARE",
           "Nested", "outline_shape", "nest"]

#: Candidate placements sparrow evaluates per nesting (split between its exploration and
#: compression phases); the work, hence the pattern, is the same on every machine.
NEST_EVALUATIONS = 200_000
#: The solver's seed: the same outlines and options give the same placements.
NEST_SEED = 0
#: Seconds the solver may run before its own clock stops it: far beyond the budget's
#: work, so only a machine stalled for minutes reaches it (then the result warns).
NEST_TIME_CEILING = 3600
#: Outlines are simplified within this share of the gap before they are grown.
SIMPLIFY_SHARE = 0.1


@dataclass(frozen=True)
class Nested:
    """Where each pattern went: ``uv_sheet = uv @ R(angles[k]).T + offsets[k]``.

    Attributes
    ----------
    angles : (p,) float64
        Anticlockwise turns, radians.
    offsets : (p, 2) float64
        Translations after the turn, input units.
    sheets : (p,) int64
        The sheet of each pattern (all 0 on a roll).
    warnings : tuple of str
    """

    angles: np.ndarray
    offsets: np.ndarray
    sheets: np.ndarray
    warnings: tuple[str, ...] = ()


def outline_shape(outline: np.ndarray, gap: float):
    """The shape nested for one pattern: the polygon of ``outline (b, 2)`` (holes filled)
    simplified within ``SIMPLIFY_SHARE * gap`` and grown by ``gap / 2`` plus that
    tolerance (mitred corners, which lie outside the round offset), so that it holds
    every point within ``gap / 2`` of the pattern. A shapely Polygon, input units."""
    import shapely
    from shapely.geometry import Polygon

    poly = Polygon(outline)
    if not poly.is_valid:  # a ring that crosses or runs back on itself
        poly = shapely.make_valid(poly)
        if poly.geom_type != "Polygon":
            poly = shapely.unary_union([g for g in getattr(poly, "geoms", [poly])
                                        if g.geom_type in ("Polygon", "MultiPolygon")])
        if poly.is_empty or poly.area <= 0.0:  # no area left: its hull holds it
            poly = shapely.MultiPoint(outline).convex_hull
    tol = SIMPLIFY_SHARE * gap
    grown = poly.simplify(tol).buffer(0.5 * gap + tol, join_style="mitre", mitre_limit=2.0)
    if grown.geom_type != "Polygon":  # pieces of a pinched outline: their hull holds all
        grown = grown.convex_hull
    return Polygon(grown.exterior)


def _widths(points: np.ndarray) -> tuple[float, float]:
    """(least width over all turns, the matching length) of ``points (p, 2)``: the
    extents across and along the hull edge whose normal gives the smallest width."""
    hull = convex_hull(points)
    if len(hull) < 3:
        span = np.ptp(points, axis=0)
        return float(span.min()), float(span.max())
    edge = np.roll(hull, -1, axis=0) - hull
    t = -np.arctan2(edge[:, 1], edge[:, 0])
    c, s = np.cos(t), np.sin(t)
    u = np.outer(c, hull[:, 0]) - np.outer(s, hull[:, 1])
    v = np.outer(s, hull[:, 0]) + np.outer(c, hull[:, 1])
    across, along = np.ptp(v, axis=1), np.ptp(u, axis=1)
    k = int(np.argmin(across))
    return float(across[k]), float(along[k])


def nest(outlines: list[np.ndarray], gap: float, sheet_width: float | None = None,
         sheet_length: float | None = None, keep_axis: bool = False,
         numbers: list[int] | None = None) -> Nested:
    """Nest patterns, by their outlines, on a roll of ``sheet_width`` or on sheets.

    Parameters
    ----------
    outlines : list of (b_k, 2) float
        Each pattern's outline in its own planar coordinates, input units.
    gap : float > 0
        Least distance between two patterns, input units.
    sheet_width : float, optional
        Width of the roll or sheets (along u; the length runs along v). None: the square
        root of the grown outlines' area, or the widest pattern's least width if more.
    sheet_length : float, optional
        Length of each sheet; None: one roll, as short as the solver makes it.
    keep_axis : bool
        Turn each pattern only by 0 or 180 degrees (``grain``: its +u axis stays the
        grain's line); else any turn.
    numbers : list of int, optional
        The patterns' numbers, for messages.

    Raises
    ------
    InvalidOption
        A pattern that fits no sheet in the turns allowed.
    """
    import spyrrow

    numbers = list(range(1, len(outlines) + 1)) if numbers is None else numbers
    outlines = [np.asarray(o, dtype=np.float64) for o in outlines]
    shapes = [outline_shape(o, gap) for o in outlines]
    pad = 0.5 * gap + SIMPLIFY_SHARE * gap
    fits = []  # per pattern: (width it needs across the roll, its length then)
    for o in outlines:
        if keep_axis:
            span = np.ptp(o, axis=0)
            fits.append((float(span[0]), float(span[1])))
        else:
            fits.append(_widths(o))
    if sheet_width is None:
        sheet_width = max(max(w for w, _ in fits),
                          float(np.sqrt(sum(s.area for s in shapes))))
    for (w, length), number in zip(fits, numbers, strict=True):
        turned = " along its grain" if keep_axis else " at its narrowest"
        if w > sheet_width * (1 + 1e-12):
            raise errors.InvalidOption(
                f"Patch {number} is {w:.6g} wide{turned}; it fits no sheet_width of "
                f"{sheet_width:.6g} (input units).", option="sheet_width", patch=number,
                width=w)
        if sheet_length is not None and length > sheet_length * (1 + 1e-12) and (
                keep_axis or w > sheet_length or length > sheet_width):
            raise errors.InvalidOption(
                f"Patch {number} is {w:.6g} x {length:.6g}{turned}; it fits no sheet of "
                f"{sheet_width:.6g} x {sheet_length:.6g} (input units).",
                option="sheet_length", patch=number, width=w, length=length)
    # sparrow's strip: x along the roll, y across it, y in [0, height]; the sheet's
    # (u, v) = (height - pad - y, x - pad) is a quarter turn, so turns add 90 degrees
    height = sheet_width + 2 * pad
    orientations = [90.0, 270.0] if keep_axis else None
    items = [spyrrow.Item(str(k), [(float(x), float(y)) for x, y in s.exterior.coords[:-1]],
                          demand=1, allowed_orientations=orientations)
             for k, s in enumerate(shapes)]
    angles = np.zeros(len(outlines))
    offsets = np.zeros((len(outlines), 2))
    sheets = np.zeros(len(outlines), dtype=np.int64)
    warnings: list[str] = []
    left = list(range(len(outlines)))
    sheet = 0
    shift = np.array([height - pad, -pad])
    while left:
        config = spyrrow.StripPackingConfig(
            total_computation_time=NEST_TIME_CEILING, seed=NEST_SEED,
            max_evaluations=NEST_EVALUATIONS, num_workers=1)
        started = time.perf_counter()
        try:
            solution = spyrrow.StripPackingInstance(
                "flatten", height, [items[k] for k in left]).solve(config)
        except (ValueError, RuntimeError) as exc:  # an outline the solver cannot take
            raise errors.InvalidOption(
                f"The nesting could not lay these patterns out ({exc}); try "
                "layout='rows'.", option="layout") from None
        if time.perf_counter() - started >= 0.95 * NEST_TIME_CEILING:
            warnings.append(f"the nesting reached its time ceiling ({NEST_TIME_CEILING} s) "
                            "before its budget of evaluations: this layout depends on the "
                            "machine's speed")
        placed = {}
        for item in solution.placed_items:
            k = int(item.id)
            turn = np.deg2rad(item.rotation) + np.pi / 2  # the solver's, then the quarter
            offset = rotation(np.pi / 2) @ np.asarray(item.translation) + shift
            points = outlines[k] @ rotation(turn).T + offset
            placed[k] = (turn, offset, float(points[:, 1].max()))
        if sheet_length is None:
            chosen = left
        else:
            chosen = [k for k in left if placed[k][2] <= sheet_length * (1 + 1e-12)]
            if not chosen:  # none lies within the first sheet: the nearest one alone
                chosen = [_alone(outlines, left, placed, fits, sheet_width, sheet_length,
                                 keep_axis)]
        for k in chosen:
            turn, offset, _ = placed[k]
            angles[k] = float(np.angle(np.exp(1j * turn)))
            offsets[k] = offset
            if sheet_length is not None:
                offsets[k, 1] += sheet * (sheet_length + gap)
            sheets[k] = sheet
        left = [k for k in left if k not in set(chosen)]
        sheet += 1
    return Nested(angles, offsets, sheets, tuple(warnings))


def _alone(outlines, left, placed, fits, sheet_width, sheet_length, keep_axis) -> int:
    """The pattern of ``left`` nearest the strip's start, turned and moved to lie alone on
    a sheet (``placed`` updated): its first turn that fits the sheet."""
    k = min(left, key=lambda j: placed[j][2])
    o = outlines[k]
    tries = [0.0, np.pi] if keep_axis else list(np.linspace(0, np.pi, 181))
    for turn in tries:
        p = o @ rotation(turn).T
        lo, hi = p.min(axis=0), p.max(axis=0)
        if hi[0] - lo[0] <= sheet_width and hi[1] - lo[1] <= sheet_length:
            placed[k] = (turn, -lo, float(hi[1] - lo[1]))
            return k
    w, length = fits[k]  # its narrowest turn, standing along v
    raise errors.InvalidOption(
        f"A pattern {w:.6g} x {length:.6g} fits no sheet of {sheet_width:.6g} x "
        f"{sheet_length:.6g} in the turns tried (input units).", option="sheet_length")
