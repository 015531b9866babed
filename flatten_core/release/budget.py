"""The iterations and wall time a release may spend, shared by its stages, and the progress
it reports: :class:`Budget`."""

from __future__ import annotations

import time
from collections.abc import Callable

__all__ = ["Budget", "Progress"]

#: ``progress(stage, fraction)``: the stage's name and the release's fraction done, in
#: [0, 1], never decreasing.
Progress = Callable[[str, float], None]


class Budget:
    """Iterations (``iterations``) and seconds (``time_limit``, None: no limit) left to a
    release; every stage spends from the same budget, and each iteration reports progress.

    Parameters
    ----------
    iterations : int
        Cap on iterations, all stages together.
    time_limit : float or None
        Seconds from now after which no new iteration starts.
    progress : Progress, optional
    """

    def __init__(self, iterations: int, time_limit: float | None = None,
                 progress: Progress | None = None) -> None:
        self.cap = int(iterations)
        self.used = 0
        self.time_limit = None if time_limit is None else float(time_limit)
        self.started = time.perf_counter()
        self.progress = progress
        self._reported = 0.0
        self._last = 0.0  # seconds between the last two spends: an iteration's length
        self._spent_at = self.started
        self._stage = ""  # the last spend's

    @property
    def seconds(self) -> float:
        """Wall seconds since the budget was made."""
        return time.perf_counter() - self.started

    def left(self) -> int:
        """Iterations left."""
        return max(0, self.cap - self.used)

    def expired(self, ahead: float = 0.0) -> bool:
        """Whether the time limit has passed, or will have in ``ahead`` seconds (an
        iteration's expected length)."""
        return self.time_limit is not None and self.seconds + ahead >= self.time_limit

    def exhausted(self) -> str:
        """``"time_limit"`` or ``"iterations"`` when no iteration may start, else ``""``:
        one that would end past the limit (as long as the last one) does not."""
        if self.expired(self._last):
            return "time_limit"
        return "iterations" if self.used >= self.cap else ""

    def fraction(self) -> float:
        """Fraction of the budget spent: iterations or time, whichever is further."""
        f = self.used / self.cap if self.cap else 1.0
        if self.time_limit:
            f = max(f, self.seconds / self.time_limit)
        return min(1.0, f)

    def room(self, cap: int, share: float = 1.0) -> int:
        """Of the next ``cap`` iterations, how many may run one after another, each
        spending one, before :meth:`exhausted` or ``fraction() >= share`` stops them, on a
        budget without a clock (a stage's compiled run of them)."""
        room = 0
        while (room < cap and self.used + room < self.cap
               and min(1.0, (self.used + room) / self.cap) < share):
            room += 1
        return room

    def spend(self, stage: str, count: int = 1) -> None:
        """Count ``count`` iterations of ``stage`` (each one's length: the time since the
        stage's last spend over ``count``) and report progress."""
        now = time.perf_counter()
        # (a stage's first spend spans its setup too: no estimate from it)
        self._last = (now - self._spent_at) / count if stage == self._stage else 0.0
        self._spent_at, self._stage = now, stage
        self.used += count
        self.report(stage)

    def report(self, stage: str) -> None:
        """Report the fraction spent (never less than the last reported)."""
        if self.progress is not None:
            self._reported = max(self._reported, self.fraction())
            self.progress(stage, self._reported)
