"""The flip-free energy release of a planar map: :func:`release` owns every recipe.

Energies, each its own class: :class:`.local_global.ArapRelease`,
:class:`.local_global.SpringRelease`, :class:`.symmetric_dirichlet.SymmetricDirichletRelease`
and :class:`.metric.MetricRelease` (the paper's E_S + E_C); the flip guard that keeps every
face positive is :mod:`.flip_guard`, and the scaffold that keeps a whole pattern one-to-one
(``release(injective=True)``, for darted patches) :mod:`.scaffold`.
"""

from .recipes import ENERGIES, Energy, release
from .report import ReleaseReport

__all__ = ["ENERGIES", "Energy", "ReleaseReport", "release"]
