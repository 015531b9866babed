"""The numerical tolerances of validation and solving, in one place (the model is trimesh's
``tol``). The energy release's own step and stopping constants live with the release
(:mod:`flatten_core.relax`, :mod:`flatten_core.metric_release`), which owns them; the
user-facing ``relax_tolerance`` is an option (:class:`~flatten_core.options.FlattenOptions`).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Tolerances", "TOL"]


@dataclass(frozen=True)
class Tolerances:
    """Relative tolerances used by validation, solving and metrics.

    Attributes
    ----------
    degenerate_sine : float
        A face is degenerate when ``2 * area / longest_edge**2`` (about the sine of its
        smallest angle) is below this. 1e-12 rejects collinear corners but keeps needles of
        0.01 degrees, which real scans have.
    duplicate_distance : float
        Two vertices joined by an edge are duplicates when the edge is shorter than this
        times the bounding-box diagonal (its inverse distance weight would blow up).
    residual : float
        Largest accepted relative residual ``|A x - b| / |b|`` of a linear solve.
    max_coordinate : float
        Largest accepted absolute coordinate. Validation squares cross products of edge
        vectors (the fourth power of the coordinates); past 1e77 that overflows a double,
        and the release squares more: 1e30 leaves every stage a wide margin.
    min_extent : float
        Smallest accepted bounding-box diagonal: below about 1e-77 the same fourth powers
        underflow to zero and every face looks degenerate.
    max_offset_ratio : float
        Largest accepted ratio of the largest absolute coordinate to the bounding-box
        diagonal. Coordinates are rounded to about 1.1e-16 of their magnitude, so past
        1e9 the shape keeps fewer than 7 significant digits of its own size (a small part
        placed far from the origin); translating it near the origin restores them.
    amg_residual : float
        Relative residual at which pyamg's CG stops (the ``amg`` backend): well inside
        ``residual``, so the accepted solution passes the check above.
    """

    degenerate_sine: float = 1e-12
    duplicate_distance: float = 1e-12
    residual: float = 1e-10
    max_coordinate: float = 1e30
    min_extent: float = 1e-30
    max_offset_ratio: float = 1e9
    amg_residual: float = 1e-12


TOL = Tolerances()
