"""Quotas per caller: requests per second (a token bucket per API key, in this process)
and queued + running jobs (counted in the job store, so across replicas).

The caller is the digest of its API key (:func:`service.deps.client_of`); on a service
without API keys it is None for everyone, so the limits apply to the service as a whole.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

from .errors import QuotaJobs, RateLimited

__all__ = ["TokenBuckets", "JobQuota", "retry_after"]


def retry_after(seconds: float) -> dict[str, str]:
    """A ``Retry-After`` header of at least one whole second."""
    return {"Retry-After": str(max(1, math.ceil(seconds)))}


class TokenBuckets:
    """One token bucket per caller: ``rate`` tokens a second, at most ``burst`` kept.

    A request takes one token; without one it is refused with the seconds until the next.
    Buckets start full. ``clock`` is seconds (monotonic), swappable in tests.
    """

    def __init__(self, rate: float, burst: int,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.rate = rate
        self.burst = burst
        self.clock = clock
        self._buckets: dict[str | None, tuple[float, float]] = {}  # tokens, when

    def take(self, client: str | None) -> float:
        """Take a token of ``client``'s bucket: 0.0 when taken, else the seconds until
        one is there (nothing is taken)."""
        now = self.clock()
        tokens, then = self._buckets.get(client, (float(self.burst), now))
        tokens = min(float(self.burst), tokens + (now - then) * self.rate)
        if tokens >= 1.0:
            self._buckets[client] = (tokens - 1.0, now)
            return 0.0
        self._buckets[client] = (tokens, now)
        return (1.0 - tokens) / self.rate

    def check(self, client: str | None) -> None:
        """:meth:`take`, raising :class:`RateLimited` (429 with ``Retry-After``)."""
        wait = self.take(client)
        if wait > 0.0:
            exc = RateLimited(
                f"More than {self.rate:g} requests per second (burst {self.burst}) for "
                "this caller (FLATTEN_QUOTA_RPS); retry after the Retry-After seconds.",
                rate=self.rate, burst=self.burst)
            exc.headers = retry_after(wait)
            raise exc


class JobQuota:
    """At most ``limit`` queued + running jobs per caller (None: no quota).

    :meth:`admit` counts the caller's jobs in the store and holds a lock of that caller
    until the submission is stored, so concurrent submissions of one caller in this
    process cannot all pass on the same count. Replicas count the same store; two
    replicas admitting one caller's submissions at the same instant may pass the quota by
    one job each.
    """

    def __init__(self, limit: int | None, retry_after_s: int) -> None:
        self.limit = limit
        self.retry_after_s = retry_after_s
        self._locks: dict[str | None, asyncio.Lock] = {}

    @asynccontextmanager
    async def admit(self, store: Any, client: str | None) -> AsyncIterator[None]:
        """Within: the caller is below its quota; raises :class:`QuotaJobs` otherwise."""
        if self.limit is None:
            yield
            return
        lock = self._locks.setdefault(client, asyncio.Lock())
        async with lock:
            active = await asyncio.to_thread(store.active_count, client)
            if active >= self.limit:
                exc = QuotaJobs(
                    f"This caller has {active} queued or running jobs, the most "
                    f"FLATTEN_QUOTA_JOBS allows ({self.limit}); submit again once one has "
                    "finished.", active=active, limit=self.limit)
                exc.headers = retry_after(self.retry_after_s)
                raise exc
            yield
