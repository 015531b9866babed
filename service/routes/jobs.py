"""Asynchronous jobs: ``POST /v1/jobs`` (JSON) and ``POST /v1/jobs/file`` (an upload)
mirror ``/v1/flatten`` and ``/v1/flatten/file``; then ``GET /v1/jobs/{id}`` (status),
``GET /v1/jobs/{id}/result`` (every format of ``/v1/flatten``) and ``DELETE``.

Two submission routes, not one dispatching on Content-Type, so each has its own request
schema in OpenAPI, exactly as the synchronous pair. A submission is stored (input file,
then record, both on disk) before the ``202``; the job runner (:mod:`service.job_runner`)
does the work. The body is parsed and validated by the worker, as on ``/v1/flatten``: a
bad mesh or option is a ``failed`` job whose ``error`` is the problem the synchronous
route would have answered. The result is kept compact (:func:`service.work.pack_result`)
and each format is encoded the first time it is asked for, then kept beside it.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import hashlib
from typing import Annotated, Any

import orjson
from fastapi import APIRouter, Depends, File, Form, Header, Request, UploadFile
from fastapi.responses import Response

from flatten_core.errors import UnsupportedFormat
from flatten_core.mesh.io import FORMATS as FILE_FORMATS
from flatten_core.mesh.io import file_type_of
from service import work
from service.deps import (
    JSON_MEDIA_TYPE,
    ExecutorDep,
    FormatDep,
    JobRunnerDep,
    JobStoreDep,
    SettingsDep,
    json_body,
    require_api_key,
)
from service.errors import (
    PROBLEM_MEDIA_TYPE,
    IdempotencyKeyReused,
    JobCancelled,
    JobNotFinished,
    JobNotFound,
    problem_responses,
)
from service.jobs import Job, JobStore, write_atomic
from service.routes.flatten import _JSON_BODY, _RESPONSES, _answer
from service.schemas import FileParams, FlattenResponse, JobInfo, Problem

__all__ = ["router", "job_info"]

router = APIRouter(prefix="/v1/jobs", tags=["jobs"], dependencies=[Depends(require_api_key)])

_IdempotencyKey = Annotated[str | None, Header(
    alias="Idempotency-Key", max_length=255,
    description="Makes a retried submission safe: the same key with the same request "
    "answers the job it created; with a different request, 422 `idempotency_key_reused`. "
    "A key is remembered as long as its job (FLATTEN_RESULT_TTL_S), per API key.")]

_SUBMIT_RESPONSES: dict[int | str, dict[str, Any]] = {
    202: {"description": "Accepted: the job is queued. `Location` is its status URL; a "
          "replayed `Idempotency-Key` answers the earlier job (`Idempotent-Replayed: true`)."},
    **problem_responses(401, 413, 415, 422, 500),
}

_FAILED_STATUSES = (400, 413, 415, 422, 500, 503, 504)


def _when(t: float | None) -> dt.datetime | None:
    return None if t is None else dt.datetime.fromtimestamp(t, tz=dt.timezone.utc)


def job_info(job: Job) -> JobInfo:
    """The ``JobInfo`` document of a stored job."""
    url = f"/v1/jobs/{job.id}"
    return JobInfo(id=job.id, status=job.status, kind=job.params.get("kind", "json"),
                   progress=job.progress, stage=job.stage,
                   created_at=_when(job.created_at),
                   started_at=_when(job.started_at), finished_at=_when(job.finished_at),
                   expires_at=_when(job.expires_at), attempts=job.attempts,
                   cancel_requested=job.cancel_requested,
                   error=Problem(**job.error) if job.error else None,
                   status_url=url, result_url=f"{url}/result")


def _json_response(job: Job, status: int, headers: dict[str, str] | None = None) -> Response:
    return Response(job_info(job).model_dump_json(), status_code=status,
                    media_type=JSON_MEDIA_TYPE, headers=headers)


def _scoped_key(request: Request, key: str | None) -> str | None:
    """The key as stored: prefixed by a digest of the caller's API key, so two clients'
    keys never collide."""
    if key is None:
        return None
    api_key = request.headers.get("x-api-key", "")
    return hashlib.sha256(api_key.encode()).hexdigest()[:16] + ":" + key


async def _submit(request: Request, store: JobStore, runner: Any, data: bytes,
                  params: dict[str, Any], key: str | None) -> Response:
    digest = hashlib.sha256(orjson.dumps(params, option=orjson.OPT_SORT_KEYS) + b"\0"
                            + data).hexdigest()
    job, created = await asyncio.to_thread(store.create, data, params,
                                           _scoped_key(request, key), digest)
    if not created and job.request_digest != digest:
        raise IdempotencyKeyReused(
            "This Idempotency-Key was used for a different request; use a new key for a "
            "new request.", job_id=job.id)
    if created:
        runner.wake()
    headers = {"Location": f"/v1/jobs/{job.id}"}
    if not created:
        headers["Idempotent-Replayed"] = "true"
    return _json_response(job, 202, headers)


@router.post("", operation_id="submit_job", status_code=202, response_model=JobInfo,
             summary="Queue a flattening of a mesh given as JSON arrays",
             responses=_SUBMIT_RESPONSES, openapi_extra=_JSON_BODY)
async def submit_job(request: Request, store: JobStoreDep, runner: JobRunnerDep,
                     idempotency_key: _IdempotencyKey = None) -> Response:
    """The body of `POST /v1/flatten`; answers `202` with the job at once.

    Poll `status_url` until the job is `succeeded` (or `failed`), then fetch `result_url`
    in any format. The body is validated when the job runs: a bad mesh or option makes a
    `failed` job whose `error` is the problem `/v1/flatten` would have answered.
    """
    body = await json_body(request, "POST /v1/jobs/file")
    return await _submit(request, store, runner, body, {"kind": "json"}, idempotency_key)


@router.post("/file", operation_id="submit_job_file", status_code=202,
             response_model=JobInfo, responses=_SUBMIT_RESPONSES,
             summary="Queue a flattening of an uploaded mesh file (OBJ, STL, PLY, OFF, GLB)")
async def submit_job_file(request: Request, store: JobStoreDep, runner: JobRunnerDep,
                          file: Annotated[UploadFile, File(description="The mesh file: "
                                          f"{', '.join(FILE_FORMATS)} (.gz ok).")],
                          params: Annotated[FileParams, Form()],
                          idempotency_key: _IdempotencyKey = None) -> Response:
    """The upload and form fields of `POST /v1/flatten/file`; answers `202` at once.

    An unknown file type is refused now (415 `unsupported_format`); the file is read when
    the job runs (an unreadable one makes a `failed` job with `unreadable_file`).
    """
    file_type = (params.file_type or file_type_of(file.filename or "")).lower().lstrip(".")
    file_type = file_type[:-3] if file_type.endswith(".gz") else file_type
    if file_type not in FILE_FORMATS:
        raise UnsupportedFormat(
            f"Mesh files of type {file_type or 'unknown'!r} are not supported; use one of "
            f"{', '.join(FILE_FORMATS)} (name the file with its extension or pass "
            "file_type).", file_type=file_type, supported=list(FILE_FORMATS))
    options, export = work.options_of(params), work.export_options_of(params)
    job_params = {"kind": "file", "file_type": file_type, "index_base": params.index_base,
                  "options": {k: getattr(options, k) for k in options.field_names()},
                  "export": {k: getattr(export, k) for k in export.field_names()}}
    data = await file.read()
    return await _submit(request, store, runner, data, job_params, idempotency_key)


async def _job(store: JobStore, job_id: str) -> Job:
    job = await asyncio.to_thread(store.get, job_id)
    if job is None:
        raise JobNotFound(f"There is no job {job_id!r} (never submitted, deleted, or "
                          "expired).", job_id=job_id)
    return job


@router.get("/{job_id}", operation_id="get_job", response_model=JobInfo,
            summary="A job's status, timestamps and error",
            responses=problem_responses(401, 404, 422))
async def get_job(job_id: str, store: JobStoreDep) -> Response:
    """Status (`queued`, `running`, `succeeded`, `failed`, `cancelled`), progress where
    known, timestamps, and the problem+json `error` of a failed job."""
    return _json_response(await _job(store, job_id), 200)


@router.get("/{job_id}/result", operation_id="get_job_result",
            response_model=FlattenResponse, summary="A finished job's result, in any format",
            responses={200: _RESPONSES[200],
                       **problem_responses(401, 404, 406, 409, *_FAILED_STATUSES)})
async def get_job_result(job_id: str, store: JobStoreDep, executor: ExecutorDep,
                         settings: SettingsDep, fmt: FormatDep) -> Response:
    """What `POST /v1/flatten` would have answered, in the format asked for (`?format=`
    or Accept, as there). 409 `job_not_finished` while it is queued or running (with
    `Retry-After`), 409 `job_cancelled`; a failed job answers its own problem (status and
    `code` as the synchronous route)."""
    job = await _job(store, job_id)
    if job.status in ("queued", "running"):
        exc = JobNotFinished(f"The job is {job.status}; poll /v1/jobs/{job_id} until it "
                             "has succeeded.", job_id=job_id, status=job.status)
        exc.headers = {"Retry-After": "1"}
        raise exc
    if job.status == "cancelled":
        raise JobCancelled("The job was cancelled; it has no result.", job_id=job_id)
    if job.status == "failed":
        problem = job.error or {"status": 500}
        return Response(orjson.dumps(problem), status_code=int(problem.get("status", 500)),
                        media_type=PROBLEM_MEDIA_TYPE)
    cached = store.artifact_path(job_id, f"result.{fmt}")
    try:
        content = await asyncio.to_thread(cached.read_bytes)
    except FileNotFoundError:
        try:
            compact = await asyncio.to_thread(store.read_result, job_id)
        except FileNotFoundError:  # expired or deleted since the status was read
            raise JobNotFound(f"The job {job_id!r} has just expired or been deleted.",
                              job_id=job_id) from None
        content = await executor.run(work.encode_stored, compact, fmt,
                                     timeout=settings.compute_timeout_s)
        await asyncio.to_thread(write_atomic, cached, content)
    return _answer(content, fmt)


@router.delete("/{job_id}", operation_id="delete_job", response_model=JobInfo,
               summary="Cancel a queued or running job, or remove a finished one",
               responses={202: {"model": JobInfo, "description": "The job is running; it "
                                "is being stopped (`cancel_requested`)."},
                          204: {"description": "The finished job and its files are "
                                "removed."},
                          **problem_responses(401, 404, 422)})
async def delete_job(job_id: str, store: JobStoreDep, runner: JobRunnerDep) -> Response:
    """A queued job is cancelled at once (200, `cancelled`); a running one is stopped, its
    worker replaced (202, then `cancelled` within a moment); a finished job is removed
    with its result (204)."""
    job = await _job(store, job_id)
    if job.status in ("succeeded", "failed", "cancelled"):
        await asyncio.to_thread(store.delete, job_id)
        return Response(status_code=204)
    job = await asyncio.to_thread(store.cancel, job_id)
    if job is None:
        raise JobNotFound(f"There is no job {job_id!r}.", job_id=job_id)
    if job.status == "running":
        await runner.cancel_now(job_id)
        return _json_response(job, 202)
    return _json_response(job, 200)

