"""Prometheus metrics: request counts and latencies, queue depth, jobs by outcome.

Each app has its own registry (no global state), served at ``GET /metrics``. Routes are
labelled by their path template, so ``/v1/flatten`` is one series whatever the query, and
unmatched paths share the label ``unmatched``.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from prometheus_client import (
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    disable_created_metrics,
    generate_latest,
)
from prometheus_client.core import GaugeMetricFamily
from starlette.types import ASGIApp, Message, Receive, Scope, Send

__all__ = ["ServiceMetrics", "MetricsMiddleware", "CONTENT_TYPE"]

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"

_LATENCY_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0,
                    60.0, 120.0)


class ServiceMetrics:
    """The service's collectors, in a registry of their own."""

    def __init__(self) -> None:
        disable_created_metrics()  # no *_created series: they double every counter
        self.registry = CollectorRegistry(auto_describe=True)
        self.requests = Counter(
            "flatten_http_requests", "HTTP requests answered, by route and status.",
            ["method", "route", "status"], registry=self.registry)
        self.latency = Histogram(
            "flatten_http_request_duration_seconds", "Time to answer a request, seconds.",
            ["method", "route"], buckets=_LATENCY_BUCKETS, registry=self.registry)
        self.jobs = Counter(
            "flatten_jobs", "Flattening jobs by outcome (ok, or the error code).",
            ["outcome"], registry=self.registry)
        self.queue_depth = Gauge(
            "flatten_queue_depth", "Jobs waiting for a worker.", registry=self.registry)
        self.running = Gauge(
            "flatten_jobs_running", "Jobs running in workers.", registry=self.registry)
        self.workers_alive = Gauge(
            "flatten_workers_alive", "Worker processes alive.", registry=self.registry)
        self.async_jobs = Counter(
            "flatten_async_jobs_finished", "Asynchronous jobs this process finished, by "
            "outcome (ok, cancelled, superseded: run again by another service after this "
            "one's lease ran out, its result dropped; or the error code).", ["outcome"],
            registry=self.registry)
        self._job_counts: Callable[[], dict[str, int]] | None = None
        self.registry.register(_JobRecords(self))

    def watch_jobs(self, counts: Callable[[], dict[str, int]]) -> None:
        """Report ``counts()`` (job records by status, of the store) at each scrape."""
        self._job_counts = counts

    def watch(self, queued: Callable[[], float], running: Callable[[], float],
              alive: Callable[[], float]) -> None:
        """Read the pool's gauges live from these callables at each scrape."""
        self.queue_depth.set_function(queued)
        self.running.set_function(running)
        self.workers_alive.set_function(alive)

    def render(self) -> bytes:
        """The registry in the Prometheus text format."""
        return generate_latest(self.registry)


class _JobRecords:
    """``flatten_job_records{status}``: the store's jobs by status, read at each scrape."""

    STATUSES = ("queued", "running", "succeeded", "failed", "cancelled")

    def __init__(self, metrics: ServiceMetrics) -> None:
        self.metrics = metrics

    def describe(self):
        return [GaugeMetricFamily("flatten_job_records", "Job records by status (all "
                                  "replicas sharing the data directory).", labels=["status"])]

    def collect(self):
        family = GaugeMetricFamily("flatten_job_records", "Job records by status (all "
                                   "replicas sharing the data directory).",
                                   labels=["status"])
        reader = self.metrics._job_counts
        if reader is not None:
            counts = reader()
            for status in self.STATUSES:
                family.add_metric([status], counts.get(status, 0))
        yield family


class MetricsMiddleware:
    """Counts and times every HTTP request (pure ASGI: no body buffering)."""

    def __init__(self, app: ASGIApp, metrics: ServiceMetrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = [500]

        async def send_wrapper(message: Message) -> None:
            if message["type"] == "http.response.start":
                status[0] = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            route = scope.get("route")
            label = getattr(route, "path", None) or "unmatched"
            method = scope.get("method", "")
            self.metrics.requests.labels(method, label, str(status[0])).inc()
            self.metrics.latency.labels(method, label).observe(time.perf_counter() - start)
