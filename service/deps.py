"""Shared dependencies: settings, the executor, the API key check, response negotiation."""

from __future__ import annotations

import hashlib
import hmac
from typing import Annotated

from fastapi import Depends, Query, Request, Security
from fastapi.security import APIKeyHeader

from flatten_core.export.formats import FORMATS, MEDIA_TYPES, OutputFormat

from .errors import NotAcceptable, Unauthorized, UnsupportedMediaType
from .executor import Executor
from .job_runner import JobRunner
from .jobs import JobStoreBase
from .metrics import ServiceMetrics
from .quotas import JobQuota
from .settings import Settings

__all__ = ["SettingsDep", "ExecutorDep", "MetricsDep", "FormatDep", "JobStoreDep",
           "JobRunnerDep", "ClientDep", "client_of", "require_api_key", "GLB_MEDIA_TYPE",
           "JSON_MEDIA_TYPE", "json_body", "admit", "JobQuotaDep"]

GLB_MEDIA_TYPE = MEDIA_TYPES["glb"]
JSON_MEDIA_TYPE = MEDIA_TYPES["json"]


# The getters are coroutines: FastAPI runs a plain ``def`` dependency on its thread pool,
# two thread switches per dependency and request for an attribute read.
async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_executor(request: Request) -> Executor:
    return request.app.state.executor


async def get_metrics(request: Request) -> ServiceMetrics:
    return request.app.state.metrics


async def get_job_store(request: Request) -> JobStoreBase:
    return request.app.state.job_store


async def get_job_runner(request: Request) -> JobRunner:
    return request.app.state.job_runner


async def get_job_quota(request: Request) -> JobQuota:
    return request.app.state.job_quota


SettingsDep = Annotated[Settings, Depends(get_settings)]
JobStoreDep = Annotated[JobStoreBase, Depends(get_job_store)]
JobRunnerDep = Annotated[JobRunner, Depends(get_job_runner)]
ExecutorDep = Annotated[Executor, Depends(get_executor)]
MetricsDep = Annotated[ServiceMetrics, Depends(get_metrics)]
JobQuotaDep = Annotated[JobQuota, Depends(get_job_quota)]

_api_key = APIKeyHeader(name="X-API-Key", auto_error=False,
                        description="Needed when the service sets FLATTEN_API_KEYS.")


async def require_api_key(settings: SettingsDep,
                          key: Annotated[str | None, Security(_api_key)] = None) -> None:
    """401 unless ``X-API-Key`` is one of ``FLATTEN_API_KEYS`` (no keys: open)."""
    if not settings.api_keys:
        return
    if key is not None and any(hmac.compare_digest(key.encode(), k.encode())
                               for k in settings.api_keys):
        return
    raise Unauthorized("A valid X-API-Key header is required." if key is None
                       else "The X-API-Key is not valid.")


def client_of(settings: Settings, key: str | None) -> str | None:
    """Who a caller is, for owning jobs: a digest of its API key (the key itself is never
    stored); None on an open service, where every job is everybody's."""
    if not settings.api_keys or key is None:
        return None
    return hashlib.sha256(key.encode()).hexdigest()


async def get_client(settings: SettingsDep,
                     key: Annotated[str | None, Security(_api_key)] = None) -> str | None:
    return client_of(settings, key)


ClientDep = Annotated[str | None, Depends(get_client)]


async def admit(request: Request, settings: SettingsDep,
                key: Annotated[str | None, Security(_api_key)] = None) -> None:
    """The door of the /v1 flatten and job routes: :func:`require_api_key`, then 429
    ``rate_limited`` past ``FLATTEN_QUOTA_RPS`` for this caller (no limit: no-op), so a
    refused key spends no token. One dependency rather than two with their own
    sub-dependencies: FastAPI's solving of each is most of the app's time per request."""
    await require_api_key(settings, key)
    buckets = request.app.state.rate_buckets
    if buckets is not None:
        buckets.check(client_of(settings, key))


def _accepted(accept: str) -> dict[str, float]:
    """``{media_range: q}`` of an Accept header."""
    out: dict[str, float] = {}
    for item in accept.split(","):
        parts = [p.strip() for p in item.split(";")]
        if not parts[0]:
            continue
        q = 1.0
        for p in parts[1:]:
            if p.startswith("q="):
                try:
                    q = float(p[2:])
                except ValueError:
                    q = 0.0
        out[parts[0].lower()] = max(q, out.get(parts[0].lower(), 0.0))
    return out


def negotiate(fmt: OutputFormat | None, accept: str | None) -> OutputFormat:
    """``?format=`` wins; else the Accept header's preference; JSON by default.

    An exact media type outranks ``type/*``, which outranks ``*/*``; ties go to the
    earlier format of :data:`~flatten_core.export.formats.FORMATS` (JSON first).
    """
    if fmt is not None:
        return fmt
    if not accept:
        return "json"
    ranges = _accepted(accept)

    def rank(name: str) -> tuple[float, int]:
        media = MEDIA_TYPES[name]
        major = media.split("/")[0]
        for specificity, key in ((2, media), (1, f"{major}/*"), (0, "*/*")):
            if key in ranges:
                return ranges[key], specificity
        return 0.0, 0

    best = max(FORMATS, key=lambda name: (rank(name), -FORMATS.index(name)))
    if rank(best)[0] <= 0:
        if "application/problem+json" in ranges:
            return "json"
        raise NotAcceptable(
            f"This route answers {', '.join(MEDIA_TYPES[f] for f in FORMATS)}; the Accept "
            f"header {accept!r} allows none of them.")
    return best


async def get_format(request: Request, format: Annotated[OutputFormat | None, Query(
        description="Response format; overrides the Accept header: json, glb "
        "(model/gltf-binary), dxf and svg (cut patterns), png (distortion picture).")]
        = None) -> OutputFormat:
    return negotiate(format, request.headers.get("accept"))


FormatDep = Annotated[OutputFormat, Depends(get_format)]


async def json_body(request: Request, file_route: str) -> bytes:
    """The raw body of a JSON route; 415 naming ``file_route`` for anything else.

    The arrays are parsed in the worker, so the event loop only checks the media type.
    """
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if ctype != JSON_MEDIA_TYPE and not ctype.endswith("+json"):
        raise UnsupportedMediaType(
            f"Send the mesh as application/json (got {ctype or 'no content type'!r}); "
            f"mesh files go to {file_route}.")
    return await request.body()
