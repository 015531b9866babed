"""The FastAPI application: ``create_app(settings)`` wires routers, middleware, the pool.

Run it with ``uvicorn --factory service.app:create_app`` (``make serve``); settings come
from ``FLATTEN_*`` environment variables unless passed in.
"""

from __future__ import annotations

import gc
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.utils import get_openapi
from fastapi_offline import FastAPIOffline

from flatten_core import __version__

from .callbacks import CallbackSender
from .errors import PROBLEM_MEDIA_TYPE, install_handlers
from .executor import freeze_heap, make_executor
from .job_runner import JobRunner
from .jobs import open_job_store
from .limits import BodyLimitMiddleware
from .metrics import MetricsMiddleware, ServiceMetrics
from .quotas import JobQuota, TokenBuckets
from .routes import flatten, health, jobs, methods, page
from .schemas import FileUpload, FlattenRequest
from .security import SecurityHeadersMiddleware
from .settings import Settings

__all__ = ["create_app", "build_openapi"]

DESCRIPTION = """\
Flattens 3D disk-topology triangle meshes into 2D blank patterns: planar coordinates
that keep areas and edge lengths as close to the surface as possible (the virtual-boundary
barycentric map of the paper, and the classic fixed-circle maps).

Send arrays to `POST /v1/flatten` or a mesh file to `POST /v1/flatten/file`; ask for
`model/gltf-binary` to get a GLB. Options and their defaults: `GET /v1/methods`.
Big meshes and batches go to `POST /v1/jobs` / `POST /v1/jobs/file` (same bodies): `202`
at once, then poll `GET /v1/jobs/{id}` and fetch `GET /v1/jobs/{id}/result`. Jobs are on
disk and survive a restart of the service.
Errors are RFC 9457 problem+json with a stable `code`. To try a mesh by hand, open the
page at `/`.
"""


def build_openapi(app: FastAPI) -> dict[str, Any]:
    """The OpenAPI document: FastAPI's, plus the JSON and upload request schemas (the
    routes read their bodies themselves) and problem+json as the media type of every error
    response."""
    if app.openapi_schema:
        return app.openapi_schema
    doc = get_openapi(title=app.title, version=app.version, description=app.description,
                      routes=app.routes, tags=app.openapi_tags)
    schemas = doc.setdefault("components", {}).setdefault("schemas", {})
    for model in (FlattenRequest, FileUpload):  # the bodies the routes read themselves
        request_schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
        schemas.update(request_schema.pop("$defs", {}))
        schemas[model.__name__] = request_schema
    for path in doc.get("paths", {}).values():
        for operation in path.values():
            for status, response in operation.get("responses", {}).items():
                content = response.get("content", {})
                if status[:1] in "45" and "application/json" in content:
                    content[PROBLEM_MEDIA_TYPE] = content.pop("application/json")
    app.openapi_schema = doc
    return doc


def create_app(settings: Settings | None = None) -> FastAPI:
    """The service app; ``settings`` default to the ``FLATTEN_*`` environment."""
    settings = Settings() if settings is None else settings
    service_metrics = ServiceMetrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        executor = make_executor(settings)
        await executor.start()
        app.state.executor = executor
        service_metrics.watch(lambda: executor.stats().queued,
                              lambda: executor.stats().running,
                              lambda: executor.stats().alive)
        store = open_job_store(settings)
        callbacks = (CallbackSender(settings, lambda job: jobs.job_info(job)
                                    .model_dump_json().encode())
                     if settings.callback_hosts else None)
        runner = JobRunner(store, executor, settings, service_metrics, callbacks=callbacks)
        app.state.job_store, app.state.job_runner = store, runner
        service_metrics.watch_jobs(store.counts)
        await runner.start()
        # the imports and the app out of the collector's full passes, as in each worker
        # (no collection first: cheap for the many apps a test run starts; unfrozen below)
        freeze_heap(collect=False)
        try:
            yield
        finally:
            gc.unfreeze()
            await runner.close()
            if callbacks is not None:
                await callbacks.close()
            await executor.close()
            store.close()

    # FastAPIOffline: Swagger UI and ReDoc served from the package, not a CDN, so /docs
    # works on a plant network without internet.
    app = FastAPIOffline(
        title="flatten-service", version=__version__, description=DESCRIPTION,
        lifespan=lifespan,
        openapi_tags=[{"name": "flatten", "description": "Meshes in, patterns out."},
                      {"name": "jobs", "description": "Asynchronous flattening: submit, "
                       "poll, fetch; durable across restarts."},
                      {"name": "methods", "description": "What can be asked for."},
                      {"name": "health", "description": "For the orchestrator."}])
    app.state.settings = settings
    app.state.metrics = service_metrics
    app.state.rate_buckets = (None if settings.quota_rps is None else
                              TokenBuckets(settings.quota_rps, settings.resolved_quota_burst))
    app.state.job_quota = JobQuota(settings.quota_jobs, settings.retry_after_s)
    install_handlers(app)
    app.include_router(flatten.router)
    app.include_router(jobs.router)
    app.include_router(methods.router)
    app.include_router(health.router)
    app.include_router(page.router)
    app.mount("/static", page.static_files(), name="static")
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes,
                       type_base=settings.problem_type_base)
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins,
                           allow_methods=["GET", "POST", "DELETE"], allow_headers=["*"],
                           expose_headers=["Retry-After", "Location"])
    app.add_middleware(MetricsMiddleware, metrics=service_metrics)
    app.add_middleware(SecurityHeadersMiddleware)  # outermost: every answer has them
    app.openapi = lambda: build_openapi(app)  # type: ignore[method-assign]
    return app
