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
    amg_residual : float
        Relative residual at which pyamg's CG stops (the ``amg`` backend): well inside
        ``residual``, so the accepted solution passes the check above.
    """

    degenerate_sine: float = 1e-12
    duplicate_distance: float = 1e-12
    residual: float = 1e-10
    amg_residual: float = 1e-12


TOL = Tolerances()
