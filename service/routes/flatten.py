"""``POST /v1/flatten`` (JSON arrays) and ``POST /v1/flatten/file`` (a mesh upload).

Both hand the raw bytes to a worker (:mod:`service.work`), which parses, validates,
flattens and encodes; the event loop only checks limits and moves bytes.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, Request
from fastapi.responses import Response
from starlette.datastructures import UploadFile

from flatten_core.errors import FlattenError
from flatten_core.export.formats import EXTENSIONS, FORMATS, MEDIA_TYPES
from flatten_core.mesh.io import normalise_file_type
from service import work
from service.deps import (
    JSON_MEDIA_TYPE,
    ExecutorDep,
    FormatDep,
    MetricsDep,
    SettingsDep,
    admit,
    json_body,
)
from service.errors import (
    ComputeTimeout,
    InvalidForm,
    InvalidRequest,
    UnsupportedMediaType,
    problem_responses,
)
from service.executor import Executor
from service.metrics import ServiceMetrics
from service.schemas import SURF1_EXAMPLE, FileParams, FlattenResponse
from service.settings import Settings

__all__ = ["router", "read_upload"]

router = APIRouter(prefix="/v1", tags=["flatten"],
                   dependencies=[Depends(admit)])

_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {"content": {MEDIA_TYPES[f]: {"schema": {"type": "string", "format": "binary"}}
                      for f in FORMATS if f != "json"},
          "description": "The pattern as JSON; or, with `?format=` or the Accept header, "
          "binary glTF (`glb`: the surface with the UVs as TEXCOORD_0 and area distortion "
          "as COLOR_0, and the planar mesh as a second node), a DXF or SVG cut pattern, or "
          "a PNG distortion picture (these three take the export options)."},
    **problem_responses(400, 401, 406, 413, 415, 422, 429, 500, 503, 504),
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


def _release_seconds(settings: Settings) -> float:
    return RELEASE_SHARE * settings.compute_timeout_s


#: Bytes of a request body or mesh file per face up to which a synchronous request is
#: tried on the small-mesh lane: above every common encoding's size of one face (a JSON
#: face and its share of the vertices, a text or binary mesh file's), so the meshes of
#: FLATTEN_SMALL_LANE_FACES faces pass; the worker counts the faces and hands a bigger
#: one back to the main lane.
LANE_BYTES_PER_FACE = 128


def _lane_faces(settings: Settings, size: int) -> int | None:
    """The small-mesh lane's face bound when a request of ``size`` bytes may try it."""
    if settings.small_lane_workers and size <= settings.small_lane_faces * LANE_BYTES_PER_FACE:
        return settings.small_lane_faces
    return None


def _as_off(example: dict[str, Any]) -> str:
    """A JSON example's mesh as the text of an OFF file (0-based faces)."""
    v, f, base = example["vertices"], example["faces"], example.get("index_base", 0)
    return "".join([f"OFF\n{len(v)} {len(f)} 0\n",
                    *(" ".join(map(str, p)) + "\n" for p in v),
                    *(f"3 {' '.join(str(i - base) for i in t)}\n" for t in f)])


#: The upload routes' body: described by the FileUpload schema, read by read_upload.
_UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "content": {"multipart/form-data": {
            "schema": {"$ref": "#/components/schemas/FileUpload"},
            "encoding": {"file": {"contentType": "application/octet-stream"}},
            "examples": {"surf1": {"summary": "The paper's Surf1 (Eq. 14) as an OFF file, "
                                   "n_v=64",
                                   "value": {"file": _as_off(SURF1_EXAMPLE),
                                             "file_type": "off", "n_v": 64}}},
        }},
    }
}

#: Form fields parsed at most: each field twice, so a field given twice is named as such
#: (422) rather than refused as a form with too many fields (400).
_FORM_FIELDS = 2 * len(FileParams.model_fields)


def _field_error(name: str, msg: str, kind: str) -> InvalidRequest:
    return InvalidRequest(f"{name}: {msg}", errors=[{"loc": ["body", name], "msg": msg,
                                                     "type": kind}])


async def read_upload(request: Request, json_route: str,
                      ) -> tuple[bytes, str, work.RequestParams]:
    """``(file bytes, file type, options)`` of an upload: the one reading of both upload
    routes. The form is parsed with at most one file and as many fields as
    :class:`FileParams` has; the options go through :func:`service.work.parse_params` (as
    a JSON body's do), the file type through ``normalise_file_type`` (415 when unknown).
    """
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if ctype != "multipart/form-data":
        raise UnsupportedMediaType(
            f"Send the mesh file as multipart/form-data (got {ctype or 'no content type'!r}) "
            f"with the file in the field 'file'; arrays go to {json_route}.")
    try:
        form = await request.form(max_files=1, max_fields=_FORM_FIELDS)
    except Exception as exc:  # noqa: BLE001 - starlette wraps a multipart error in a 400
        if isinstance(exc, FlattenError):  # the body limit, as the body streams in
            raise
        detail = (getattr(exc, "detail", None) or str(exc)).rstrip(".")
        raise InvalidForm(f"The multipart body cannot be read: {detail}.") from None
    try:
        fields: dict[str, str] = {}
        upload: UploadFile | None = None
        for name, value in form.multi_items():
            if name in fields or (name == "file" and upload is not None):
                raise _field_error(name, "given more than once", "duplicate")
            if name == "file":
                if not isinstance(value, UploadFile):
                    raise _field_error(name, "must be a file part", "file_type")
                upload = value
            elif isinstance(value, UploadFile):
                raise _field_error(name, "must be a text field, not a file", "string_type")
            else:
                fields[name] = value
        if upload is None:
            raise _field_error("file", "Field required", "missing")
        params = work.parse_params(fields, upload=True)
        asked = None if params.file_type == "auto" else params.file_type
        file_type = normalise_file_type(asked, upload.filename)
        return await upload.read(), file_type, params
    finally:
        await form.close()


def _answer(content: bytes, fmt: work.OutputFormat) -> Response:
    if fmt == "json":
        return Response(content, media_type=JSON_MEDIA_TYPE)
    disposition = f'attachment; filename="pattern{EXTENSIONS[fmt]}"'
    return Response(content, media_type=MEDIA_TYPES[fmt],
                    headers={"Content-Disposition": disposition})


def _timeout_advice(settings: Settings) -> str:
    """What a client can do about a 504: the job routes, or a bounded release."""
    return (f"Send the same request to POST /v1/jobs (or /v1/jobs/file), which answers at "
            f"once and allows {settings.job_timeout_s:g} s (FLATTEN_JOB_TIMEOUT_S), or set "
            f"relax_time_limit below {settings.compute_timeout_s:g} s so the "
            "release stops in time with its best map.")


async def _run(executor: Executor, metrics: ServiceMetrics, settings: Settings, fn: Any,
               *args: Any, lane_faces: int | None = None) -> bytes:
    """``fn(*args)`` on the pool; with ``lane_faces`` first on the small-mesh lane (``fn``
    takes the bound as its last argument and answers None when the mesh is over it)."""
    try:
        content = None
        if lane_faces is not None:
            content = await executor.run(fn, *args, lane_faces,
                                         timeout=settings.compute_timeout_s, small=True)
        if content is None:
            content = await executor.run(fn, *args, timeout=settings.compute_timeout_s)
    except FlattenError as exc:
        metrics.jobs.labels(exc.code).inc()
        if exc.code == "overloaded":
            exc.headers = {"Retry-After": str(settings.retry_after_s)}
        if exc.code == "compute_timeout":
            raise ComputeTimeout(
                f"The flattening took longer than this route's {settings.compute_timeout_s:g}"
                f" s limit (FLATTEN_COMPUTE_TIMEOUT_S) and was stopped. "
                f"{_timeout_advice(settings)}", **exc.details) from None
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
                         work.limits_of(settings), _release_seconds(settings),
                         lane_faces=_lane_faces(settings, len(body)))
    return _answer(content, fmt)


@router.post("/flatten/file", operation_id="flatten_file", response_model=FlattenResponse,
             summary="Flatten an uploaded mesh file (OBJ, STL, PLY, OFF, GLB)",
             responses=_RESPONSES, openapi_extra=_UPLOAD_BODY)
async def flatten_file(request: Request, settings: SettingsDep, executor: ExecutorDep,
                       metrics: MetricsDep, fmt: FormatDep) -> Response:
    """Flatten an uploaded mesh; the options are form fields with the JSON route's names.

    An unsupported file type is 415 (`unsupported_format`), an unreadable file 400
    (`unreadable_file`), a file or mesh over the size limits 413 (`file_too_large`,
    `mesh_too_large`).
    """
    data, file_type, params = await read_upload(request, "POST /v1/flatten")
    content = await _run(executor, metrics, settings, work.flatten_file, data, file_type,
                         params, fmt, work.limits_of(settings), _release_seconds(settings),
                         lane_faces=_lane_faces(settings, len(data)))
    return _answer(content, fmt)
