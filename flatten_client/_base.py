"""Everything the sync and async clients share: request building, retries, parsing, the
job wait loop. Written once, as generators that yield what is to be done (an HTTP
exchange, a pause, a progress call) and receive its outcome; the two clients in
:mod:`flatten_client.client` only carry these out, one with ``httpx.Client`` and
``time.sleep``, the other with ``httpx.AsyncClient`` and ``asyncio.sleep``.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import email.utils
import io
import json
import os
import random
import time
import uuid
from collections.abc import Callable, Generator, Mapping
from pathlib import Path
from typing import Any

import httpx

from flatten_client import errors
from flatten_client.models import (
    FORMATS,
    FlattenResponse,
    Health,
    JobInfo,
    MethodsResponse,
    Readiness,
    from_dict,
)

__all__ = ["Call", "Pause", "Notify", "BaseClient", "retry_after", "DEFAULT_TIMEOUT",
           "RETRY_STATUSES"]

#: Per request: 10 s to connect, 120 s for the rest (a synchronous flattening may take the
#: service's FLATTEN_COMPUTE_TIMEOUT_S, 60 s by default, before it answers).
DEFAULT_TIMEOUT = httpx.Timeout(120.0, connect=10.0)
#: Statuses retried: the quota's 429 and the service's 503 (``overloaded``, ``no_workers``,
#: ``store_busy``): the request was not done and may succeed later.
RETRY_STATUSES = frozenset({429, 503})
#: Backoff without ``Retry-After``: 0.5 s doubling to at most 8 s, minus up to 25 % jitter.
INITIAL_BACKOFF_S, MAX_BACKOFF_S = 0.5, 8.0


@dataclasses.dataclass
class Call:
    """One HTTP exchange: answered with the ``httpx.Response`` (body read), or thrown
    back an ``httpx.TransportError``."""

    method: str
    url: str
    kwargs: dict[str, Any]


@dataclasses.dataclass
class Pause:
    """Wait ``seconds`` before going on."""

    seconds: float


@dataclasses.dataclass
class Notify:
    """Call ``callback(job)`` (awaited when it returns an awaitable, in the async client)."""

    callback: Callable[[JobInfo], Any]
    job: JobInfo


Steps = Generator[Call | Pause | Notify, Any, Any]


def _job_id(job: JobInfo | str) -> str:
    return job if isinstance(job, str) else job.id


def _json_default(value: Any) -> Any:
    """numpy arrays and scalars (anything with ``tolist``) as JSON lists and numbers."""
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _form_value(value: Any) -> str:
    """An option as an upload's text form field (the service's own spelling)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "null"
    if hasattr(value, "tolist"):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return ", ".join(str(v) for v in value)
    return str(value)


def _body(mesh: Any, options: Mapping[str, Any]) -> tuple[str, dict[str, Any]]:
    """``("json" | "file", httpx keyword arguments)`` of a mesh and its options.

    A path (``str``, ``os.PathLike``), an open binary file or ``bytes`` is uploaded (the
    file type from the name's extension, or the ``file_type`` option); a mapping with
    ``vertices``/``faces``, a ``(vertices, faces)`` pair or an object with ``vertices``
    and ``faces`` attributes (numpy arrays welcome) is sent as JSON.
    """
    if isinstance(mesh, (str, os.PathLike)):
        path = Path(mesh)
        return "file", _upload(path.read_bytes(), path.name, options)
    if isinstance(mesh, (bytes, bytearray, memoryview)):
        return "file", _upload(bytes(mesh), None, options)
    if isinstance(mesh, io.IOBase) or hasattr(mesh, "read"):
        name = getattr(mesh, "name", None)
        return "file", _upload(mesh.read(), Path(name).name if isinstance(name, str)
                               else None, options)
    if isinstance(mesh, Mapping):
        document = dict(mesh)
    elif isinstance(mesh, (tuple, list)) and len(mesh) == 2:
        document = {"vertices": mesh[0], "faces": mesh[1]}
    elif hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        document = {"vertices": mesh.vertices, "faces": mesh.faces}
    else:
        raise TypeError("mesh: give a path or file to upload, or vertices and faces (a "
                        f"mapping, a pair or a mesh object), not {type(mesh).__name__}")
    content = json.dumps({**document, **options}, default=_json_default).encode()
    return "json", {"content": content, "headers": {"Content-Type": "application/json"}}


def _upload(data: bytes, name: str | None, options: Mapping[str, Any]) -> dict[str, Any]:
    if name is None and options.get("file_type") in (None, "auto"):
        raise ValueError("an upload without a file name needs the file_type option "
                         "(obj, stl, ply, off, glb, ...)")
    fields = {k: _form_value(v) for k, v in options.items()}
    return {"files": {"file": (name or f"mesh.{options['file_type']}", data,
                               "application/octet-stream")}, "data": fields}


def _check_format(format: str) -> str:
    if format not in FORMATS:
        raise ValueError(f"format must be one of {', '.join(FORMATS)}, not {format!r}")
    return format


def retry_after(response: httpx.Response) -> float | None:
    """The answer's ``Retry-After`` in seconds (a number or an HTTP date), or None."""
    value = response.headers.get("retry-after")
    if value is None:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    return max(0.0, (when - dt.datetime.now(dt.timezone.utc)).total_seconds())


class BaseClient:
    """Transport-free core of both clients: base URL, API key, timeout and retry policy.

    Parameters
    ----------
    base_url : str
        The service, e.g. ``http://127.0.0.1:8000``.
    api_key : str or None
        Sent as ``X-API-Key`` (the service's FLATTEN_API_KEYS).
    timeout : float or httpx.Timeout
        Per request, seconds.
    max_retries : int
        Retries after a connection error, a 429 or a 503 (0: none).
    max_retry_after : float
        Longest pause taken for a ``Retry-After``, seconds (a longer one is cut to this).
    """

    def __init__(self, base_url: str, api_key: str | None = None,
                 timeout: float | httpx.Timeout = DEFAULT_TIMEOUT, max_retries: int = 2,
                 max_retry_after: float = 60.0) -> None:
        if max_retries < 0:
            raise ValueError("max_retries must be >= 0")
        self.base_url = base_url.rstrip("/")
        self.api_key = api_key
        self.timeout = timeout if isinstance(timeout, httpx.Timeout) else httpx.Timeout(timeout)
        self.max_retries = max_retries
        self.max_retry_after = max_retry_after

    def _headers(self) -> dict[str, str]:
        from flatten_client import __version__

        headers = {"User-Agent": f"flatten-client/{__version__}"}
        if self.api_key is not None:
            headers["X-API-Key"] = self.api_key
        return headers

    def _delay(self, attempt: int, response: httpx.Response | None) -> float:
        """Pause before retry ``attempt`` (0 first): the answer's ``Retry-After``, capped
        at ``max_retry_after``; else exponential backoff with jitter."""
        if response is not None:
            wait = retry_after(response)
            if wait is not None:
                return min(wait, self.max_retry_after)
        backoff = min(INITIAL_BACKOFF_S * 2.0 ** attempt, MAX_BACKOFF_S)
        return backoff * (1.0 - 0.25 * random.random())

    def _request(self, method: str, path: str, *, retry: bool = True,
                 retry_read_timeout: bool = True, headers: Mapping[str, str] | None = None,
                 **kwargs: Any) -> Steps:
        """One request with the retries; returns the successful ``httpx.Response``.

        ``retry`` False (a submission without an Idempotency-Key) retries only a failed
        connect, when nothing reached the service. ``retry_read_timeout`` False (the
        synchronous flattening) does not repeat a request the service was still working
        on when the answer timed out: it would only take as long again.
        """
        kwargs = {**kwargs, "headers": {**self._headers(), **(headers or {})}}
        call = Call(method, self.base_url + path, kwargs)
        attempt = 0
        while True:
            try:
                response = yield call
            except httpx.TransportError as exc:
                never_sent = isinstance(exc, (httpx.ConnectError, httpx.ConnectTimeout))
                safe = never_sent or (retry and (retry_read_timeout or not isinstance(
                    exc, httpx.ReadTimeout)))
                if not safe or attempt >= self.max_retries:
                    raise errors.APIConnectionError(
                        f"{method} {path}: {type(exc).__name__}: {exc}") from exc
                response = None
            else:
                if response.status_code < 400:
                    return response
                if (not retry or response.status_code not in RETRY_STATUSES
                        or attempt >= self.max_retries):
                    raise errors.error_from_response(response)
            yield Pause(self._delay(attempt, response))
            attempt += 1

    # The operations, one generator each (see the module docstring).

    def _flatten(self, mesh: Any, format: str, options: Mapping[str, Any]) -> Steps:
        kind, body = _body(mesh, options)
        path = "/v1/flatten" if kind == "json" else "/v1/flatten/file"
        response = yield from self._request("POST", path, retry_read_timeout=False,
                                            params={"format": _check_format(format)}, **body)
        return response

    def _flatten_document(self, mesh: Any, options: Mapping[str, Any]) -> Steps:
        response = yield from self._flatten(mesh, "json", options)
        return from_dict(FlattenResponse, response.json())

    def _submit(self, mesh: Any, idempotency_key: str | None,
                options: Mapping[str, Any]) -> Steps:
        kind, body = _body(mesh, options)
        key = idempotency_key or str(uuid.uuid4())
        body["headers"] = {**body.get("headers", {}), "Idempotency-Key": key}
        path = "/v1/jobs" if kind == "json" else "/v1/jobs/file"
        response = yield from self._request("POST", path, **body)
        return from_dict(JobInfo, response.json())

    def _get_job(self, job: JobInfo | str) -> Steps:
        response = yield from self._request("GET", f"/v1/jobs/{_job_id(job)}")
        return from_dict(JobInfo, response.json())

    def _cancel(self, job: JobInfo | str) -> Steps:
        response = yield from self._request("DELETE", f"/v1/jobs/{_job_id(job)}")
        return None if response.status_code == 204 else from_dict(JobInfo, response.json())

    def _download(self, job: JobInfo | str, format: str) -> Steps:
        response = yield from self._request("GET", f"/v1/jobs/{_job_id(job)}/result",
                                            params={"format": _check_format(format)})
        return response.content

    def _result(self, job: JobInfo | str) -> Steps:
        content = yield from self._download(job, "json")
        return from_dict(FlattenResponse, json.loads(content))

    def _wait(self, job: JobInfo | str, progress: Callable[[JobInfo], Any] | None,
              poll: float, timeout: float | None) -> Steps:
        """Poll until the job is final; ``progress(job)`` on each change of status,
        progress or stage. A failed job raises its error, a cancelled one the service's
        409 ``job_cancelled`` (each with ``.job``); past ``timeout``, :class:`WaitTimeout`."""
        deadline = None if timeout is None else time.monotonic() + timeout
        seen = None
        while True:
            info = yield from self._get_job(job)
            state = (info.status, info.progress, info.stage)
            if progress is not None and state != seen:
                yield Notify(progress, info)
            seen = state
            if info.status == "succeeded":
                return info
            if info.status == "failed":
                raise errors.error_from_problem(dataclasses.asdict(info.error) if info.error
                                                else {"status": 500}, job=info)
            if info.status == "cancelled":
                try:
                    yield from self._download(info, "json")
                except errors.FlattenAPIError as exc:
                    exc.job = info
                    raise
                # the service answers a cancelled job's result with 409 (raised above);
                # should it ever answer otherwise, the wait still ends here
                raise errors.Conflict(409, "job_cancelled", "The job was cancelled.",
                                      job=info)
            if deadline is not None and time.monotonic() >= deadline:
                raise errors.WaitTimeout(f"job {info.id} still {info.status} after "
                                         f"{timeout:g} s", info)
            pause = poll if deadline is None else min(poll, max(0.0, deadline -
                                                                time.monotonic()))
            yield Pause(pause)

    def _methods(self) -> Steps:
        response = yield from self._request("GET", "/v1/methods")
        return from_dict(MethodsResponse, response.json())

    def _health(self) -> Steps:
        response = yield from self._request("GET", "/healthz")
        return from_dict(Health, response.json())

    def _ready(self) -> Steps:
        """``GET /readyz`` without retries: a 503 here is an answer (not ready), not an
        error."""
        try:
            response = yield from self._request("GET", "/readyz", retry=False)
        except errors.ServiceUnavailable as exc:
            return from_dict(Readiness, exc.response.json())
        return from_dict(Readiness, response.json())
