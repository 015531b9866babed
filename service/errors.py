"""The one code-to-status table, and the handlers that answer RFC 9457 problem+json.

Every error a client sees is ``application/problem+json`` with ``type`` (a URI ending in
the code), ``title``, ``status``, ``detail``, ``instance`` and the stable ``code`` of
:mod:`flatten_core.errors` or of this module; ``details`` carries the core's small facts
and ``errors`` the field errors of a request that failed validation. Tracebacks are
logged, never sent.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from typing import Any

import orjson
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response
from starlette.exceptions import HTTPException as StarletteHTTPException

from flatten_core.errors import ERROR_CLASSES, FlattenError, MeshError
from flatten_core.export.options import ExportOptions
from flatten_core.pipeline import FlattenOptions

__all__ = [
    "PROBLEM_MEDIA_TYPE",
    "ServiceError",
    "InvalidJson",
    "InvalidRequest",
    "InvalidForm",
    "BodyTooLarge",
    "NotAcceptable",
    "UnsupportedMediaType",
    "Unauthorized",
    "Overloaded",
    "NoWorkers",
    "ComputeTimeout",
    "WorkerCrashed",
    "InternalError",
    "JobNotFound",
    "JobNotFinished",
    "JobCancelled",
    "IdempotencyKeyReused",
    "InsufficientStorage",
    "StoreBusy",
    "QuotaJobs",
    "RateLimited",
    "CallbackUrlInvalid",
    "CallbackHostNotAllowed",
    "SERVICE_ERROR_CLASSES",
    "STATUS_BY_CODE",
    "status_of",
    "error_from_parts",
    "code_for_field_errors",
    "problem_body",
    "problem_responses",
    "install_handlers",
]

log = logging.getLogger("service")

PROBLEM_MEDIA_TYPE = "application/problem+json"


class ServiceError(FlattenError):
    """An error of the transport (limits, pool, access), with its own stable code."""

    code = "service_error"
    headers: dict[str, str] = {}


class InvalidJson(ServiceError):
    code = "invalid_json"


class InvalidRequest(ServiceError):
    """The request does not match the schema; ``details["errors"]`` lists the fields."""

    code = "invalid_request"


class InvalidForm(ServiceError):
    """A multipart/form-data body that cannot be read as one (malformed, or more parts
    than an upload has)."""

    code = "invalid_form"


class BodyTooLarge(ServiceError):
    code = "body_too_large"


class NotAcceptable(ServiceError):
    code = "not_acceptable"


class UnsupportedMediaType(ServiceError):
    code = "unsupported_media_type"


class Unauthorized(ServiceError):
    code = "unauthorized"
    headers = {"WWW-Authenticate": 'ApiKey header="X-API-Key"'}


class Overloaded(ServiceError):
    code = "overloaded"


class NoWorkers(ServiceError):
    code = "no_workers"


class ComputeTimeout(ServiceError):
    code = "compute_timeout"


class WorkerCrashed(ServiceError):
    code = "worker_crashed"


class InternalError(ServiceError):
    code = "internal_error"


class JobNotFound(ServiceError):
    """No such job: never submitted, deleted, or expired (FLATTEN_RESULT_TTL_S)."""

    code = "job_not_found"


class JobNotFinished(ServiceError):
    """The job is queued or running: its result is not there yet."""

    code = "job_not_finished"


class JobCancelled(ServiceError):
    """The job was cancelled: it has no result."""

    code = "job_cancelled"


class IdempotencyKeyReused(ServiceError):
    """The Idempotency-Key was used before for a different request."""

    code = "idempotency_key_reused"


class InsufficientStorage(ServiceError):
    """The data directory is full: the job store cannot write (ENOSPC, SQLITE_FULL)."""

    code = "insufficient_storage"


class StoreBusy(ServiceError):
    """The job store stayed locked by another writer past its busy timeout."""

    code = "store_busy"


class QuotaJobs(ServiceError):
    """The caller has as many queued + running jobs as FLATTEN_QUOTA_JOBS allows."""

    code = "quota_jobs"


class RateLimited(ServiceError):
    """The caller sent requests faster than FLATTEN_QUOTA_RPS allows."""

    code = "rate_limited"


class CallbackUrlInvalid(ServiceError):
    """A job's callback_url is not an absolute http(s) URL."""

    code = "callback_url_invalid"


class CallbackHostNotAllowed(ServiceError):
    """A job's callback_url names a host outside FLATTEN_CALLBACK_HOSTS."""

    code = "callback_host_not_allowed"


SERVICE_ERROR_CLASSES: dict[str, type[ServiceError]] = {
    cls.code: cls for cls in [InvalidJson, InvalidRequest, InvalidForm, BodyTooLarge,
                              NotAcceptable, UnsupportedMediaType, Unauthorized, Overloaded,
                              NoWorkers, ComputeTimeout, WorkerCrashed, InternalError,
                              JobNotFound, JobNotFinished, JobCancelled, IdempotencyKeyReused,
                              InsufficientStorage, StoreBusy, QuotaJobs, RateLimited,
                              CallbackUrlInvalid, CallbackHostNotAllowed]
}

#: HTTP status of every code. Mesh defects are 422 (the request is well-formed but the mesh
#: cannot be flattened), coordinates that break the arithmetic among them
#: (``coordinates_out_of_range``, ``coordinates_imprecise``); an unreadable file is 400 (one
#: that refers to outside files too: ``external_reference``), an unsupported one 415; a
#: body, file or mesh over its size limit 413.
STATUS_BY_CODE: dict[str, int] = {
    **{code: 422 for code, cls in ERROR_CLASSES.items() if issubclass(cls, MeshError)},
    "flatten_error": 500,
    "unsupported_format": 415,
    "unreadable_file": 400,
    "external_reference": 400,
    "file_too_large": 413,
    "mesh_too_large": 413,
    "invalid_option": 422,
    "solver_failed": 422,
    "invalid_json": 400,
    "invalid_form": 400,
    "invalid_request": 422,
    "body_too_large": 413,
    "not_acceptable": 406,
    "unsupported_media_type": 415,
    "unauthorized": 401,
    "overloaded": 503,
    "no_workers": 503,
    "compute_timeout": 504,
    "worker_crashed": 500,
    "internal_error": 500,
    "job_not_found": 404,
    "job_not_finished": 409,
    "job_cancelled": 409,
    "idempotency_key_reused": 422,
    "insufficient_storage": 507,
    "store_busy": 503,
    "quota_jobs": 429,
    "rate_limited": 429,
    "callback_url_invalid": 422,
    "callback_host_not_allowed": 422,
    "not_found": 404,
    "method_not_allowed": 405,
}

_HTTP_CODES = {404: "not_found", 405: "method_not_allowed", 401: "unauthorized",
               406: "not_acceptable", 413: "body_too_large", 415: "unsupported_media_type"}

_TITLES = {
    "mesh_non_manifold_edge": "Mesh has non-manifold edges",
    "mesh_non_manifold_vertex": "Mesh has non-manifold vertices",
    "mesh_several_components": "Mesh has several components",
    "mesh_not_disk": "Mesh is not a disk",
    "mesh_closed": "Mesh is closed",
    "mesh_non_orientable": "Mesh is not orientable",
    "mesh_inconsistent_orientation": "Mesh orientation is inconsistent",
    "invalid_json": "Body is not valid JSON",
    "coordinates_out_of_range": "Coordinates are out of range",
    "coordinates_imprecise": "Coordinates are too imprecise",
    "file_too_large": "Mesh file is too large",
    "external_reference": "Mesh file refers to outside files",
    "mesh_too_large": "Mesh is too large",
    "overloaded": "Service is at capacity",
    "compute_timeout": "Compute time limit exceeded",
    "insufficient_storage": "The service's storage is full",
    "quota_jobs": "Too many jobs of this caller",
    "rate_limited": "Too many requests",
}


def status_of(code: str) -> int:
    """HTTP status of an error code (500 for a code the table does not know)."""
    return STATUS_BY_CODE.get(code, 500)


def _title(code: str) -> str:
    return _TITLES.get(code, code.replace("_", " ").capitalize())


def error_from_parts(code: str, message: str, details: dict[str, Any]) -> FlattenError:
    """Rebuild an error sent across a process boundary as ``(code, message, details)``."""
    cls = SERVICE_ERROR_CLASSES.get(code) or ERROR_CLASSES.get(code)
    if cls is None:
        exc = FlattenError(message, **details)
        exc.code = code
        return exc
    return cls(message, **details)


_OPTION_FIELDS = frozenset(FlattenOptions.field_names()) | frozenset(ExportOptions.field_names())
_ARRAY_FIELDS = frozenset({"vertices", "faces"})


def code_for_field_errors(errors: Sequence[dict[str, Any]]) -> str:
    """The core's code for a schema failure, from the first failing field's name.

    An option -> ``invalid_option``; ``index_base`` -> ``invalid_index_base``; ``vertices``
    or ``faces`` -> ``invalid_array_shape``; anything else ``invalid_request``.
    """
    for err in errors:
        names = [p for p in err.get("loc", ()) if isinstance(p, str) and p != "body"]
        if not names:
            continue
        if names[0] in _OPTION_FIELDS:
            return "invalid_option"
        if names[0] == "index_base":
            return "invalid_index_base"
        if names[0] in _ARRAY_FIELDS:
            return "invalid_array_shape"
    return "invalid_request"


def problem_body(code: str, detail: str, instance: str, type_base: str,
                 status: int | None = None, **extensions: Any) -> dict[str, Any]:
    """The problem+json document (RFC 9457) of an error code."""
    body = {"type": f"{type_base}{code}", "title": _title(code),
            "status": status or status_of(code), "detail": detail, "instance": instance,
            "code": code}
    body.update({k: v for k, v in extensions.items() if v is not None})
    return body


def _respond(request: Request, code: str, detail: str, status: int | None = None,
             headers: dict[str, str] | None = None, **extensions: Any) -> Response:
    base = getattr(request.app.state, "settings", None)
    type_base = base.problem_type_base if base is not None else "urn:flatten-service:problem:"
    body = problem_body(code, detail, request.url.path, type_base, status, **extensions)
    if body["status"] == 503:  # every 503 says when to come back (FLATTEN_RETRY_AFTER_S)
        headers = {"Retry-After": str(base.retry_after_s if base is not None else 1),
                   **(headers or {})}
    if body["status"] >= 500 and body["status"] != 503:  # 503 is load, not a fault
        log.error("%s %s -> %s %s: %s", request.method, request.url.path, body["status"],
                  code, detail)
    return Response(orjson.dumps(body, option=orjson.OPT_SERIALIZE_NUMPY),
                    status_code=body["status"], media_type=PROBLEM_MEDIA_TYPE,
                    headers=headers)


def _clean_errors(errors: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Field errors without inputs (they may be megabytes) or unserialisable context."""
    return [{"loc": list(e.get("loc", ())), "msg": str(e.get("msg", "")),
             "type": str(e.get("type", ""))} for e in errors]


async def _flatten_error(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, FlattenError)
    details = dict(exc.details)
    field_errors = details.pop("errors", None)
    headers = dict(getattr(exc, "headers", {}) or {})
    return _respond(request, exc.code, exc.message, headers=headers or None,
                    details=details or None, errors=field_errors)


async def _validation_error(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, RequestValidationError)
    errors = _clean_errors(exc.errors())
    code = code_for_field_errors(errors)
    first = errors[0] if errors else {"loc": [], "msg": "invalid request"}
    where = ".".join(str(p) for p in first["loc"] if p != "body") or "request"
    return _respond(request, code, f"{where}: {first['msg']}", status=422, errors=errors)


async def _http_error(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, StarletteHTTPException)
    code = _HTTP_CODES.get(exc.status_code, "http_error")
    detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
    return _respond(request, code, detail, status=exc.status_code,
                    headers=dict(exc.headers or {}) or None)


async def _unexpected(request: Request, exc: Exception) -> Response:
    log.exception("unhandled error on %s %s", request.method, request.url.path,
                  exc_info=exc)
    return _respond(request, "internal_error",
                    "The service failed unexpectedly; the error was logged.")


def install_handlers(app: FastAPI) -> None:
    """Register the problem+json handlers on ``app``."""
    app.add_exception_handler(FlattenError, _flatten_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(Exception, _unexpected)


def problem_responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` entries for routes: each status with the codes that produce it."""
    from .schemas import Problem

    out: dict[int | str, dict[str, Any]] = {}
    for status in statuses:
        codes = sorted(c for c, s in STATUS_BY_CODE.items() if s == status
                       and c not in ("flatten_error", "service_error"))
        out[status] = {"model": Problem,
                       "description": "Problem (RFC 9457); code one of: " + ", ".join(codes)}
    return out
