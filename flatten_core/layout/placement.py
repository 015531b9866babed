"""Where a pattern goes on the stock: a turn and a shift, and the hull and the least-area
rectangle that choose the turn.

:func:`place` turns a pattern about the origin and moves it, ``uv @ R(angle).T + offset``
(a :class:`Placement`); turning and moving a pattern changes none of its metrics. The rows
turn each pattern to its bounding rectangle of least area (rotating calipers: that
rectangle has a side on an edge of the convex hull, Freeman and Shapira 1975); nesting
measures a pattern's least width on the same hull.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Placement", "rotation", "place", "convex_hull", "min_area_rectangle"]

#: Hull edges whose rectangles are measured per vectorised batch (bounds memory).
_CHUNK = 1024


@dataclass(frozen=True)
class Placement:
    """Where a pattern goes on the sheet: ``uv_sheet = uv @ R(angle).T + offset``.

    Attributes
    ----------
    angle : float
        Anticlockwise turn, radians (turns the pattern's least-area bounding rectangle
        onto the axes, its long side along u unless the sheet is too narrow for that).
    offset : (2,) float64
        Translation after the turn, input units.
    bounds : (4,) float64
        ``(umin, vmin, umax, vmax)`` of the turned rectangle on the sheet.
    row : int or None
        Row of the layout, 0 at the bottom (v = 0); None when nested
        (``layout="nest"``).
    sheet : int
        Which sheet it is on, 0 first (``sheet_length``); 0 on a roll.
    """

    angle: float
    offset: np.ndarray
    bounds: np.ndarray
    row: int | None
    sheet: int = 0

    def summary(self) -> dict[str, object]:
        """For JSON: the turn in degrees, offset, bounds, row and sheet."""
        return {"rotation_deg": float(np.rad2deg(self.angle)),
                "offset": [float(x) for x in self.offset],
                "bounds": [float(x) for x in self.bounds], "row": self.row,
                "sheet": self.sheet}


def convex_hull(points: np.ndarray) -> np.ndarray:
    """(h, 2) float64 the convex hull of ``points (p, 2)``, anticlockwise, collinear
    points dropped (Andrew's monotone chain; one pass in Python over the sorted points,
    so callers pass a pattern's outline, whose hull is the pattern's)."""
    p = np.unique(np.asarray(points, dtype=np.float64), axis=0)  # sorted by u, then v
    if len(p) < 3:
        return p
    pts = p.tolist()

    def chain(seq: list[list[float]]) -> list[list[float]]:
        out: list[list[float]] = []
        for q in seq:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (q[1] - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (q[0] - out[-2][0])) <= 0:
                out.pop()
            out.append(q)
        return out

    lower, upper = chain(pts), chain(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


def rotation(angle: float) -> np.ndarray:
    """(2, 2) float64 the anticlockwise turn by ``angle`` radians (rows: ``uv @ R.T``)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def min_area_rectangle(points: np.ndarray) -> tuple[float, np.ndarray]:
    """The turn that puts the least-area bounding rectangle of ``points`` on the axes.

    Rotating calipers in vectorised form: one candidate per hull edge (turned onto +u),
    each measured over all hull points.

    Parameters
    ----------
    points : (p, 2) float
        Three or more, not all on one line (fewer hull points: no turn).

    Returns
    -------
    angle : float
        Anticlockwise turn, radians in (-pi, pi]; the rectangle's long side along u.
    bounds : (4,) float64
        ``(umin, vmin, umax, vmax)`` of the turned points.
    """
    hull = convex_hull(points)
    if len(hull) < 3:
        lo, hi = np.asarray(points).min(axis=0), np.asarray(points).max(axis=0)
        return 0.0, np.concatenate([lo, hi])
    edge = np.roll(hull, -1, axis=0) - hull
    phi = np.arctan2(edge[:, 1], edge[:, 0])
    best_area, best = np.inf, 0.0
    for start in range(0, len(phi), _CHUNK):
        t = -phi[start:start + _CHUNK]  # turns that lay these edges along +u
        c, s = np.cos(t), np.sin(t)
        u = np.outer(c, hull[:, 0]) - np.outer(s, hull[:, 1])
        v = np.outer(s, hull[:, 0]) + np.outer(c, hull[:, 1])
        area = np.ptp(u, axis=1) * np.ptp(v, axis=1)
        k = int(np.argmin(area))
        if area[k] < best_area:
            best_area, best = float(area[k]), float(t[k])
    turned = hull @ rotation(best).T
    w, h = np.ptp(turned, axis=0)
    # of the four turns that keep the rectangle on the axes, the smallest with u long
    candidates = [best + q * np.pi / 2 for q in ((0, 2) if w >= h else (1, 3))]
    angle = min((float(np.angle(np.exp(1j * a))) for a in candidates), key=abs)
    turned = hull @ rotation(angle).T
    return angle, np.concatenate([turned.min(axis=0), turned.max(axis=0)])


def place(uv: np.ndarray, placement: Placement) -> np.ndarray:
    """(p, 2) ``uv`` turned and moved to its place on the sheet."""
    return np.asarray(uv) @ rotation(placement.angle).T + placement.offset
