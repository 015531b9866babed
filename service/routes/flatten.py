"""``POST /v1/flatten`` (JSON arrays) and ``POST /v1/flatten/file`` (a mesh upload).

Both hand the raw bytes to a worker (:mod:`service.work`), which parses, validates,
flattens and encodes; the event loop only checks limits and moves bytes.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, File, Form, Request, UploadFile
from fastapi.responses import Response

from flatten_core.errors import FlattenError
from flatten_core.export.formats import EXTENSIONS, FORMATS, MEDIA_TYPES
from flatten_core.mesh.io import FORMATS as FILE_FORMATS
from flatten_core.mesh.io import file_type_of
from service import work
from service.deps import (
    JSON_MEDIA_TYPE,
    ExecutorDep,
    FormatDep,
    MetricsDep,
    SettingsDep,
    json_body,
    require_api_key,
)
from service.errors import problem_responses
from service.executor import Executor
from service.metrics import ServiceMetrics
from service.schemas import SURF1_EXAMPLE, FileParams, FlattenResponse
from service.settings import Settings

router = APIRouter(prefix="/v1", tags=["flatten"], dependencies=[Depends(require_api_key)])

_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {"content": {MEDIA_TYPES[f]: {"schema": {"type": "string", "format": "binary"}}
                      for f in FORMATS if f != "json"},
          "description": "The pattern as JSON; or, with `?format=` or the Accept header, "
          "binary glTF (`glb`: the surface with the UVs as TEXCOORD_0 and area distortion "
          "as COLOR_0, and the planar mesh as a second node), a DXF or SVG cut pattern, or "
          "a PNG distortion picture (these three take the export options)."},
    **problem_responses(400, 401, 406, 413, 415, 422, 500, 503, 504),
}

_JSON_BODY = {
    "requestBody": {
        "required": True,
        "content": {JSON_MEDIA_TYPE: {
            "schema": {"$ref": "#/components/schemas/FlattenRequest"},
            "examples": {"surf1": {"summary": "The paper's Surf1 (Eq. 14), 1-based, n_v=64",
                                   "value": SURF1_EXAMPLE}},
        }},
    }
}


#: Share of ``FLATTEN_COMPUTE_TIMEOUT_S`` a synchronous request's release may take (the
#: rest is for the map, the metrics and the encoding): it then answers its best pattern
#: in time rather than 504.
RELEASE_SHARE = 0.6


def _limits(settings: Settings) -> work.Limits:
    return work.Limits(settings.max_vertices, settings.max_faces,
                       release_seconds=RELEASE_SHARE * settings.compute_timeout_s)


def _answer(content: bytes, fmt: work.OutputFormat) -> Response:
    if fmt == "json":
        return Response(content, media_type=JSON_MEDIA_TYPE)
    disposition = f'attachment; filename="pattern{EXTENSIONS[fmt]}"'
    return Response(content, media_type=MEDIA_TYPES[fmt],
                    headers={"Content-Disposition": disposition})


async def _run(executor: Executor, metrics: ServiceMetrics, settings: Settings, fn: Any,
               *args: Any) -> bytes:
    try:
        content = await executor.run(fn, *args, timeout=settings.compute_timeout_s)
    except FlattenError as exc:
        metrics.jobs.labels(exc.code).inc()
        if exc.code == "overloaded":
            exc.headers = {"Retry-After": str(settings.retry_after_s)}
        raise
    metrics.jobs.labels("ok").inc()
    return content


@router.post("/flatten", operation_id="flatten", response_model=FlattenResponse,
             summary="Flatten a mesh given as JSON arrays",
             responses=_RESPONSES, openapi_extra=_JSON_BODY)
async def flatten(request: Request, settings: SettingsDep, executor: ExecutorDep,
                  metrics: MetricsDep, fmt: FormatDep) -> Response:
    """Flatten `vertices`/`faces` (index base `index_base`) with the given options.

    Every option defaults as in the core (see `GET /v1/methods`). Errors are
    problem+json with a stable `code`: a mesh that cannot be flattened is 422
    (`mesh_not_disk`, `non_finite_coordinates`, ...).
    """
    body = await json_body(request, "POST /v1/flatten/file")
    content = await _run(executor, metrics, settings, work.flatten_json, body, fmt,
                         _limits(settings))
    return _answer(content, fmt)


@router.post("/flatten/file", operation_id="flatten_file", response_model=FlattenResponse,
             summary="Flatten an uploaded mesh file (OBJ, STL, PLY, OFF, GLB)",
             responses=_RESPONSES)
async def flatten_file(settings: SettingsDep, executor: ExecutorDep, metrics: MetricsDep,
                       fmt: FormatDep,
                       file: Annotated[UploadFile, File(description="The mesh file: "
                                                        f"{', '.join(FILE_FORMATS)} (.gz ok).")],
                       params: Annotated[FileParams, Form()]) -> Response:
    """Flatten an uploaded mesh; the options are form fields with the JSON route's names.

    An unsupported file type is 415 (`unsupported_format`), an unreadable file 400
    (`unreadable_file`).
    """
    file_type = params.file_type or file_type_of(file.filename or "")
    options, export = work.options_of(params), work.export_options_of(params)
    data = await file.read()
    content = await _run(executor, metrics, settings, work.flatten_file, data, file_type,
                         options, export, params.index_base, fmt, _limits(settings))
    return _answer(content, fmt)
