"""A strain limit inside the ``metric`` release: its polish starts within ``max_strain``.

The polish (:func:`.metric.polish`) caps every edge's strain at a bound its start must
satisfy. With a limit ``max_strain`` (a material's stretch), :func:`start_within` picks
the best start already within it; when none is, :func:`tighten` pulls the worst edges in
stage by stage (each stage caps the strain just above the map's own worst, so the barrier
pushes the edges at the cap inward) until the limit holds or a stage no longer gains.
The default release (no limit) never comes here.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from .budget import Budget
from .metric import SMOOTHING, MetricRelease, polish, strain_cap, worst_strain

__all__ = ["start_within", "tighten", "TIGHTEN_STAGES", "TIGHTEN_SHARE", "TIGHTEN_CAP",
           "TIGHTEN_TOLERANCE"]

#: Most tightening stages (they stop earlier once the limit holds or a stage gains under
#: 1 %), the share of the release's budget they may use at the latest (the polish within
#: the limit gets the rest), and the factor over the current worst strain at which each
#: stage caps.
TIGHTEN_STAGES, TIGHTEN_SHARE, TIGHTEN_CAP = 100, 0.95, 1.0 + 1e-3
#: A stage's tolerance as a multiple of the release's: a stage only has to move the worst
#: edges in, the polish within the limit then converges (with the release's own, a cut
#: patch's first stage alone outlasted the default 500 iterations: docs/darts.md).
TIGHTEN_TOLERANCE = 100.0
#: The smoothing of the stages (the polish's finest).
SMOOTHING_FINE = SMOOTHING[-1]


def tighten(objective: MetricRelease, uv: np.ndarray, max_strain: float, budget: Budget,
            tolerance: float, admissible: Callable[[np.ndarray], bool] | None = None,
            ) -> tuple[np.ndarray, int]:
    """Pull a map's worst edge strain towards ``max_strain`` (the start is outside it).

    Each stage caps the strain just above the map's own worst (``TIGHTEN_CAP`` times it),
    so the barrier pushes the worst edges in while E_S + E_C ends where they balance
    (``keep="last"``, ``TIGHTEN_TOLERANCE`` times ``tolerance``); it stops once the limit
    holds, a stage gains under 1 %, after ``TIGHTEN_STAGES`` stages or at
    ``TIGHTEN_SHARE`` of the budget. ``admissible``: the release's overlap guard, which
    every stage holds (:func:`.metric.polish`).

    Returns
    -------
    uv : (n, 2) float64
        The map with the lowest worst strain.
    iterations : int
        Polish iterations spent.
    """
    best, worst = uv, worst_strain(objective, uv)
    spent = 0
    for _ in range(TIGHTEN_STAGES):
        if worst < max_strain or budget.exhausted() or budget.fraction() >= TIGHTEN_SHARE:
            break
        objective.max_strain = TIGHTEN_CAP * worst + 1e-9
        out, info = polish(objective, best, budget, TIGHTEN_TOLERANCE * tolerance,
                           keep="last", smoothing=(SMOOTHING_FINE,), admissible=admissible)
        spent += info["iterations"]
        now = worst_strain(objective, out)
        gained = now < 0.99 * worst
        if now < worst:
            best, worst = out, now
        if not gained:
            break
    return best, spent


def start_within(objective: MetricRelease, candidates: Sequence[np.ndarray],
                 score: dict[int, float], best: np.ndarray, max_strain: float,
                 budget: Budget, tolerance: float,
                 admissible: Callable[[np.ndarray], bool] | None = None,
                 ) -> tuple[np.ndarray, float, int]:
    """The polish's start and strain cap under a limit.

    Parameters
    ----------
    objective : MetricRelease
    candidates : sequence of (n, 2) float64
        The maps the release has (springs, opening, initial map).
    score : dict
        E_S + E_C of each candidate by ``id``; the tightened map's is added.
    best : (n, 2) float64
        The release's own choice (tightened when no candidate is within the limit).
    max_strain : float
    budget : Budget
    tolerance : float
        The release's.
    admissible : callable, optional
        The release's overlap guard (see :func:`tighten`).

    Returns
    -------
    start : (n, 2) float64
        The candidate within the limit with the least E_S + E_C, else ``best`` tightened.
    cap : float
        The polish's strain cap: the limit, or just above the start's worst strain when
        tightening did not reach it (never above the polish's own cap).
    iterations : int
        Polish iterations the tightening spent.
    """
    spent = 0
    inside = [x for x in candidates if worst_strain(objective, x) < max_strain]
    if inside:
        best = min(inside, key=lambda x: score[id(x)])
    else:
        best, spent = tighten(objective, best, max_strain, budget, tolerance, admissible)
        score[id(best)] = sum(objective.errors_of(best))
    cap = min(strain_cap(objective, best),
              max(max_strain, TIGHTEN_CAP * worst_strain(objective, best) + 1e-9))
    return best, cap, spent
