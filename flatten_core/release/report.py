"""What a release did: :class:`ReleaseReport`."""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["ReleaseReport", "STOPS"]

#: Why a release stops (``ReleaseReport.stop``).
STOPS = ("tolerance", "exact", "iterations", "flip_guard", "time_limit")


@dataclass(frozen=True)
class ReleaseReport:
    """What an energy release did.

    Attributes
    ----------
    energy : {"arap", "spring", "symmetric_dirichlet", "metric"}
    start : str
        The initial map the release started from (``virtual_boundary``, ``lscm``, ...).
    iterations : int
        Iterations run, every stage together.
    initial_energy, final_energy : float
        Dimensionless energy of the initial map and of the result, both in this report's
        energy (``metric``: the exact E_S + E_C).
    converged : bool
        Stopped on the relative energy change after a full step (or on an exact map).
    stop : {"tolerance", "exact", "iterations", "flip_guard", "time_limit"}
        Why it stopped: the relative energy change fell below the tolerance with a full
        step, the energy reached zero, the iteration cap, the flip guard shrank the steps
        until the energy stopped changing (a face is pressed against inversion), or the
        time limit (the best map so far is returned, never worse than the start).
    boundary_overlaps : bool
        The boundary polygon of the result crosses itself (then the pattern overlaps
        itself even though no face is flipped).
    min_step : float
        Smallest step fraction taken (1 when the flip guard never limited a step).
    warm_start_iterations : int
        Iterations of the stages before the last (symmetric Dirichlet, springs; with the
        cascade, :mod:`.multilevel`, the coarse level's); included in ``iterations``.
    stretch_solves : int
        Re-solves of the barycentric start with stretch-scaled weights before the release
        (:mod:`flatten_core.maps.stretch`; 0 for other starts and recipes).
    seconds : float
        Wall time of the release, every stage together (not in :meth:`summary`: results
        are compared whole, and the pipeline's ``timings_ms`` has it).
    energies : tuple of float
        Energy after every iteration of the last stage, first entry its value at the start
        of that stage.
    """

    energy: str
    start: str
    iterations: int
    initial_energy: float
    final_energy: float
    converged: bool
    stop: str
    boundary_overlaps: bool
    min_step: float
    warm_start_iterations: int = 0
    stretch_solves: int = 0
    seconds: float = 0.0
    energies: tuple[float, ...] = field(repr=False, default=())

    def summary(self) -> dict[str, object]:
        """The scalar figures, for JSON."""
        return {
            "energy": self.energy,
            "start": self.start,
            "iterations": self.iterations,
            "initial_energy": self.initial_energy,
            "final_energy": self.final_energy,
            "converged": self.converged,
            "stop": self.stop,
            "boundary_overlaps": self.boundary_overlaps,
            "min_step": self.min_step,
            "warm_start_iterations": self.warm_start_iterations,
            "stretch_solves": self.stretch_solves,
        }
