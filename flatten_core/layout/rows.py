"""Rows (``layout="rows"``, the default): each pattern turned to its least-area rectangle
and the rectangles packed in rows.

First fit in order of decreasing height, ``layout_gap`` apart, no row wider than
``sheet_width``; without one, the narrowest of a few widths whose sheet needs the
smallest square. Disjoint rectangles keep the patterns from overlapping.
"""

from __future__ import annotations

import numpy as np

from flatten_core import errors

from .placement import Placement, min_area_rectangle, rotation

__all__ = ["pack_rows"]

#: Sheet widths tried without ``sheet_width`` (from the square root of the rectangles'
#: area to one row of all of them, geometrically spaced).
_WIDTH_TRIES = 12


def pack_rows(patterns: list[np.ndarray], gap: float, sheet_width: float | None = None,
              numbers: list[int] | None = None,
              rims: list[np.ndarray] | None = None, turn: bool = True) -> list[Placement]:
    """Turn each pattern to its least-area rectangle and pack the rectangles in rows.

    First fit by decreasing height: each rectangle goes into the first row with room
    left, else opens a new row ``gap`` above the last; rectangles in a row are ``gap``
    apart, so no two patterns overlap (their rectangles are disjoint).

    Parameters
    ----------
    patterns : list of (p_i, 2) float
        Planar coordinates of each patch, input units.
    gap : float > 0
        Space between rectangles, input units.
    sheet_width : float, optional
        No row wider than this; a rectangle longer than it is turned upright, and one that
        fits neither way raises ``invalid_option``. None: of a few widths from
        ``max(widest, sqrt(sum (w + gap)(h + gap)))`` to one row, the packing that fits
        the smallest square.
    numbers : list of int, optional
        The patches' numbers, for messages (default 1, 2, ...).
    rims : list of (b_i,) int, optional
        Each pattern's outline (vertex rows): the turn is found on its hull, which is the
        pattern's (default: every point); the rectangle always spans every point.
    turn : bool
        Turn each pattern to its least-area rectangle; False keeps every pattern as it is
        (``grain``: each was turned so the grain runs along +u), and a pattern wider than
        ``sheet_width`` then fails rather than stand upright.
    """
    numbers = list(range(1, len(patterns) + 1)) if numbers is None else numbers
    rims = [None] * len(patterns) if rims is None else rims
    turns, sizes = [], []
    for uv, number, rim in zip(patterns, numbers, rims, strict=True):
        uv = np.asarray(uv, dtype=np.float64)
        angle = min_area_rectangle(uv if rim is None else uv[rim])[0] if turn else 0.0
        w, h = np.ptp(uv @ rotation(angle).T, axis=0)
        if sheet_width is not None and w > sheet_width:
            if not turn:
                raise errors.InvalidOption(
                    f"Patch {number} is {w:.6g} wide along its grain; it fits no "
                    f"sheet_width of {sheet_width:.6g} (input units) without turning it "
                    "off the grain.", option="sheet_width", patch=number, width=float(w))
            if h > sheet_width:
                raise errors.InvalidOption(
                    f"Patch {number} is {h:.6g} x {w:.6g} at its smallest; it fits no "
                    f"sheet_width of {sheet_width:.6g} (input units).",
                    option="sheet_width", patch=number, width=float(h), height=float(w))
            angle, w, h = angle + np.pi / 2, h, w
        turns.append(angle)
        sizes.append((w, h))
    if sheet_width is not None:
        spot = _pack(sizes, gap, sheet_width)
    else:  # the narrowest of a few widths whose sheet needs the smallest square
        widest = max(w for w, _ in sizes)
        low = max(widest, float(np.sqrt(sum((w + gap) * (h + gap) for w, h in sizes))))
        high = max(low, sum(w + gap for w, _ in sizes))
        tries = [_pack(sizes, gap, x) for x in np.geomspace(low, high, _WIDTH_TRIES)]
        spot = min(tries, key=lambda t: _extent(t, sizes))
    out = []
    for i, uv in enumerate(patterns):
        r, u, v = spot[i]
        turned = np.asarray(uv) @ rotation(turns[i]).T
        lo = turned.min(axis=0)
        w, h = sizes[i]
        out.append(Placement(angle=float(turns[i]), offset=np.array([u, v]) - lo,
                             bounds=np.array([u, v, u + w, v + h]), row=r))
    return out


def _pack(sizes: list[tuple[float, float]], gap: float, width: float,
          ) -> dict[int, tuple[int, float, float]]:
    """First fit by decreasing height of rectangles ``(w, h)`` into rows of ``width``:
    ``{i: (row, u, v)}`` of each rectangle's lower-left corner."""
    order = sorted(range(len(sizes)), key=lambda i: -sizes[i][1])
    rows: list[list[float]] = []  # [bottom, height, next free u]
    spot: dict[int, tuple[int, float, float]] = {}
    for i in order:
        w, h = sizes[i]
        for r, (bottom, _, free) in enumerate(rows):
            if free + w <= width * (1 + 1e-12):
                spot[i] = (r, free, bottom)
                rows[r][2] = free + w + gap
                break
        else:
            bottom = rows[-1][0] + rows[-1][1] + gap if rows else 0.0
            rows.append([bottom, h, w + gap])
            spot[i] = (len(rows) - 1, 0.0, bottom)
    return spot


def _extent(spot: dict[int, tuple[int, float, float]],
            sizes: list[tuple[float, float]]) -> tuple[float, float]:
    """(larger side, area) of the sheet a packing covers: the square it needs first."""
    u = max(spot[i][1] + sizes[i][0] for i in spot)
    v = max(spot[i][2] + sizes[i][1] for i in spot)
    return max(u, v), u * v
