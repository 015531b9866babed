"""``FlattenClient`` (httpx.Client) and ``AsyncFlattenClient`` (httpx.AsyncClient): the
same methods, each carrying out the shared steps of :class:`flatten_client._base.BaseClient`
with its own transport and sleep."""

from __future__ import annotations

import asyncio
import inspect
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx

from flatten_client._base import DEFAULT_TIMEOUT, BaseClient, Call, Notify, Pause, Steps
from flatten_client.models import (
    FlattenResponse,
    Health,
    JobInfo,
    MethodsResponse,
    OutputFormat,
    Readiness,
)

__all__ = ["FlattenClient", "AsyncFlattenClient"]

_DOC_PARAMS = """
    Parameters
    ----------
    base_url : str
        The service, e.g. ``http://127.0.0.1:8000``.
    api_key : str or None
        Sent as ``X-API-Key`` (the service's FLATTEN_API_KEYS).
    timeout : float or httpx.Timeout
        Per request, seconds (default 10 s to connect, 120 s in all); an ``http_client``
        given keeps its own.
    max_retries : int
        Retries after a connection error, a 429 or a 503, honouring ``Retry-After``
        (at most ``max_retry_after`` s), else backing off 0.5 s doubling to 8 s.
    max_retry_after : float
        Longest pause taken for a ``Retry-After``, seconds.
    http_client : httpx client or None
        One of your own (proxies, TLS, a test transport); not closed by ``close``.
"""


class FlattenClient(BaseClient):
    __doc__ = "A blocking client of the flatten service (httpx.Client).\n" + _DOC_PARAMS

    def __init__(self, base_url: str, api_key: str | None = None,
                 timeout: float | httpx.Timeout = DEFAULT_TIMEOUT, max_retries: int = 2,
                 max_retry_after: float = 60.0, http_client: httpx.Client | None = None,
                 ) -> None:
        super().__init__(base_url, api_key, timeout, max_retries, max_retry_after)
        self._own = http_client is None
        self._http = http_client if http_client is not None else httpx.Client(timeout=self.timeout)

    def _run(self, steps: Steps) -> Any:
        outcome: Any = None
        error: BaseException | None = None
        while True:
            try:
                step = steps.throw(error) if error is not None else steps.send(outcome)
            except StopIteration as stop:
                return stop.value
            outcome, error = None, None
            if isinstance(step, Call):
                try:
                    outcome = self._http.request(step.method, step.url, **step.kwargs)
                except httpx.TransportError as exc:
                    error = exc
            elif isinstance(step, Pause):
                time.sleep(step.seconds)
            elif isinstance(step, Notify):
                step.callback(step.job)

    def close(self) -> None:
        """Close the connection pool (not that of an ``http_client`` given)."""
        if self._own:
            self._http.close()

    def __enter__(self) -> FlattenClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def flatten(self, mesh: Any, **options: Any) -> FlattenResponse:
        """Flatten a mesh now (``POST /v1/flatten`` or ``/v1/flatten/file``).

        ``mesh``: a path, open binary file or bytes (uploaded; bytes need ``file_type``),
        or vertices (n, 3) and faces (m, 3) as a mapping, a pair or a mesh object (JSON).
        ``options``: the service's option names (``n_v``, ``max_strain``, ...).
        """
        return self._run(self._flatten_document(mesh, options))

    def export(self, mesh: Any, format: OutputFormat, **options: Any) -> bytes:
        """Flatten a mesh now and return the pattern in ``format`` (json, glb, dxf, svg,
        png); the export options (``units``, ``seam_allowance``, ...) go with the rest."""
        return self._run(self._flatten(mesh, format, options)).content

    def submit(self, mesh: Any, idempotency_key: str | None = None,
               **options: Any) -> JobInfo:
        """Queue a flattening (``POST /v1/jobs`` or ``/v1/jobs/file``); the mesh and
        options as :meth:`flatten`. An ``Idempotency-Key`` (a new UUID unless given) makes
        the retries safe: the service answers the job already made."""
        return self._run(self._submit(mesh, idempotency_key, options))

    def get_job(self, job: JobInfo | str) -> JobInfo:
        """The job's status now."""
        return self._run(self._get_job(job))

    def wait(self, job: JobInfo | str, progress: Callable[[JobInfo], Any] | None = None,
             poll: float = 0.5, timeout: float | None = None) -> JobInfo:
        """Poll every ``poll`` s until the job succeeds and return its status; calls
        ``progress(job)`` when status, progress or stage change. Raises the job's error
        when it failed (e.g. :class:`Unprocessable` ``mesh_not_disk``), :class:`Conflict`
        ``job_cancelled`` when cancelled, :class:`WaitTimeout` past ``timeout`` s."""
        return self._run(self._wait(job, progress, poll, timeout))

    def result(self, job: JobInfo | str) -> FlattenResponse:
        """The succeeded job's result document."""
        return self._run(self._result(job))

    def download(self, job: JobInfo | str, format: OutputFormat,
                 path: str | Path | None = None) -> bytes:
        """The succeeded job's result in ``format`` (json, glb, dxf, svg, png); also
        written to ``path`` when given."""
        content = self._run(self._download(job, format))
        if path is not None:
            Path(path).write_bytes(content)
        return content

    def cancel(self, job: JobInfo | str) -> JobInfo | None:
        """Cancel a queued or running job (its status back); a finished one is removed
        with its result (None)."""
        return self._run(self._cancel(job))

    def methods(self) -> MethodsResponse:
        """The methods and each option's type, choices, default and range."""
        return self._run(self._methods())

    def health(self) -> Health:
        """``GET /healthz``: the process is alive."""
        return self._run(self._health())

    def ready(self) -> Readiness:
        """``GET /readyz``: whether the pool can take work (``status`` ``not_ready`` on
        its 503)."""
        return self._run(self._ready())


class AsyncFlattenClient(BaseClient):
    __doc__ = ("An asyncio client of the flatten service (httpx.AsyncClient); the methods "
               "of :class:`FlattenClient`, awaited.\n" + _DOC_PARAMS)

    def __init__(self, base_url: str, api_key: str | None = None,
                 timeout: float | httpx.Timeout = DEFAULT_TIMEOUT, max_retries: int = 2,
                 max_retry_after: float = 60.0,
                 http_client: httpx.AsyncClient | None = None) -> None:
        super().__init__(base_url, api_key, timeout, max_retries, max_retry_after)
        self._own = http_client is None
        self._http = (http_client if http_client is not None
                      else httpx.AsyncClient(timeout=self.timeout))

    async def _run(self, steps: Steps) -> Any:
        outcome: Any = None
        error: BaseException | None = None
        while True:
            try:
                step = steps.throw(error) if error is not None else steps.send(outcome)
            except StopIteration as stop:
                return stop.value
            outcome, error = None, None
            if isinstance(step, Call):
                try:
                    outcome = await self._http.request(step.method, step.url, **step.kwargs)
                except httpx.TransportError as exc:
                    error = exc
            elif isinstance(step, Pause):
                await asyncio.sleep(step.seconds)
            elif isinstance(step, Notify):
                called = step.callback(step.job)
                if inspect.isawaitable(called):
                    await called

    async def aclose(self) -> None:
        """Close the connection pool (not that of an ``http_client`` given)."""
        if self._own:
            await self._http.aclose()

    async def __aenter__(self) -> AsyncFlattenClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def flatten(self, mesh: Any, **options: Any) -> FlattenResponse:
        """As :meth:`FlattenClient.flatten`."""
        return await self._run(self._flatten_document(mesh, options))

    async def export(self, mesh: Any, format: OutputFormat, **options: Any) -> bytes:
        """As :meth:`FlattenClient.export`."""
        return (await self._run(self._flatten(mesh, format, options))).content

    async def submit(self, mesh: Any, idempotency_key: str | None = None,
                     **options: Any) -> JobInfo:
        """As :meth:`FlattenClient.submit`."""
        return await self._run(self._submit(mesh, idempotency_key, options))

    async def get_job(self, job: JobInfo | str) -> JobInfo:
        """As :meth:`FlattenClient.get_job`."""
        return await self._run(self._get_job(job))

    async def wait(self, job: JobInfo | str,
                   progress: Callable[[JobInfo], Any] | None = None, poll: float = 0.5,
                   timeout: float | None = None) -> JobInfo:
        """As :meth:`FlattenClient.wait`; ``progress`` may be a coroutine function."""
        return await self._run(self._wait(job, progress, poll, timeout))

    async def result(self, job: JobInfo | str) -> FlattenResponse:
        """As :meth:`FlattenClient.result`."""
        return await self._run(self._result(job))

    async def download(self, job: JobInfo | str, format: OutputFormat,
                       path: str | Path | None = None) -> bytes:
        """As :meth:`FlattenClient.download`."""
        content = await self._run(self._download(job, format))
        if path is not None:
            Path(path).write_bytes(content)
        return content

    async def cancel(self, job: JobInfo | str) -> JobInfo | None:
        """As :meth:`FlattenClient.cancel`."""
        return await self._run(self._cancel(job))

    async def methods(self) -> MethodsResponse:
        """As :meth:`FlattenClient.methods`."""
        return await self._run(self._methods())

    async def health(self) -> Health:
        """As :meth:`FlattenClient.health`."""
        return await self._run(self._health())

    async def ready(self) -> Readiness:
        """As :meth:`FlattenClient.ready`."""
        return await self._run(self._ready())
