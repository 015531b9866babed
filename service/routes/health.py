"""Liveness, readiness and Prometheus metrics (no API key: for the orchestrator)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse, Response

from service.deps import ExecutorDep, MetricsDep
from service.metrics import CONTENT_TYPE
from service.schemas import Health, Readiness

router = APIRouter(tags=["health"])


@router.get("/healthz", operation_id="healthz", response_model=Health,
            summary="The process is alive")
async def healthz() -> Health:
    return Health()


@router.get("/readyz", operation_id="readyz", response_model=Readiness,
            summary="The worker pool can take work (503 when it cannot)",
            responses={503: {"model": Readiness, "description": "No live worker, or the "
                             "admission bound is reached."}})
async def readyz(executor: ExecutorDep) -> Response:
    s = executor.stats()
    ready = executor.ready()
    body = Readiness(status="ready" if ready else "not_ready", workers=s.workers,
                     alive=s.alive, running=s.running, queued=s.queued,
                     max_jobs=s.max_jobs)
    return JSONResponse(body.model_dump(), status_code=200 if ready else 503)


@router.get("/metrics", operation_id="metrics", summary="Prometheus metrics",
            response_class=Response,
            responses={200: {"content": {CONTENT_TYPE: {"schema": {"type": "string"}}},
                             "description": "Prometheus text format."}})
async def metrics(service_metrics: MetricsDep) -> Response:
    return Response(service_metrics.render(), media_type=CONTENT_TYPE)
