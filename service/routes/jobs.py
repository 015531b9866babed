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
import logging
from typing import Annotated, Any

import orjson
from fastapi import APIRouter, Depends, Header, Query, Request
from fastapi.responses import Response

from service import work
from service.callbacks import MAX_URL_LENGTH, check_callback_url
from service.deps import (
    JSON_MEDIA_TYPE,
    ClientDep,
    ExecutorDep,
    FormatDep,
    JobQuotaDep,
    JobRunnerDep,
    JobStoreDep,
    SettingsDep,
    admit,
    json_body,
)
from service.errors import (
    PROBLEM_MEDIA_TYPE,
    IdempotencyKeyReused,
    InsufficientStorage,
    JobCancelled,
    JobNotFinished,
    JobNotFound,
    StoreBusy,
    problem_responses,
)
from service.jobs import Job, JobStoreBase
from service.routes.flatten import _JSON_BODY, _RESPONSES, _UPLOAD_BODY, _answer, read_upload
from service.schemas import FlattenResponse, JobInfo, Problem

__all__ = ["router", "job_info"]

log = logging.getLogger("service.jobs")

router = APIRouter(prefix="/v1/jobs", tags=["jobs"],
                   dependencies=[Depends(admit)])

_CallbackUrl = Annotated[str | None, Query(
    max_length=MAX_URL_LENGTH,
    description="Where to POST the job's status document (this route's answer, as "
    "`GET /v1/jobs/{id}` gives it) once it has succeeded, failed or been cancelled, "
    "signed with `X-Flatten-Signature` (docs/api.md). Its host must be one of the "
    "service's FLATTEN_CALLBACK_HOSTS (422 `callback_host_not_allowed` otherwise).")]

_IdempotencyKey = Annotated[str | None, Header(
    alias="Idempotency-Key", max_length=255,
    description="Makes a retried submission safe: the same key with the same request "
    "answers the job it created; with a different request, 422 `idempotency_key_reused`. "
    "A key is remembered as long as its job (FLATTEN_RESULT_TTL_S), per API key.")]

#: OpenAPI links from a submission's answer to what can be done with its job.
_JOB_LINKS = {name: {"operationId": name, "parameters": {"job_id": "$response.body#/id"},
                     "description": text}
              for name, text in (("get_job", "The job's status."),
                                 ("get_job_result", "The job's result, once succeeded."),
                                 ("delete_job", "Cancel or remove the job."))}

_SUBMIT_RESPONSES: dict[int | str, dict[str, Any]] = {
    202: {"description": "Accepted: the job is queued. `Location` is its status URL; a "
          "replayed `Idempotency-Key` answers the earlier job (`Idempotent-Replayed: true`).",
          "links": _JOB_LINKS},
    **problem_responses(401, 413, 415, 422, 429, 500, 503, 507),
}
#: An upload's form is read at submission: one that cannot be read is 400 `invalid_form`.
_FILE_SUBMIT_RESPONSES = {**_SUBMIT_RESPONSES, **problem_responses(400)}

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


def _scoped_key(client: str | None, key: str | None) -> str | None:
    """The key as stored: prefixed by the caller's client id, so two clients' keys never
    collide."""
    if key is None:
        return None
    return (client or "")[:16] + ":" + key


async def _submit(store: JobStoreBase, runner: Any, quota: Any, data: bytes,
                  params: dict[str, Any], key: str | None, client: str | None,
                  callback_url: str | None, callback_hosts: list[str]) -> Response:
    if callback_url is not None:  # stored with the job: any replica's runner sends it
        params = {**params, "callback_url": check_callback_url(callback_url,
                                                               callback_hosts)}
    digest = hashlib.sha256(orjson.dumps(params, option=orjson.OPT_SORT_KEYS) + b"\0"
                            + data).hexdigest()
    async with quota.admit(store, client):
        job, created = await asyncio.to_thread(store.create, data, params,
                                               _scoped_key(client, key), digest, client)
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
                     quota: JobQuotaDep, settings: SettingsDep, client: ClientDep,
                     callback_url: _CallbackUrl = None,
                     idempotency_key: _IdempotencyKey = None) -> Response:
    """The body of `POST /v1/flatten`; answers `202` with the job at once.

    Poll `status_url` until the job is `succeeded` (or `failed`), then fetch `result_url`
    in any format. The body is validated when the job runs: a bad mesh or option makes a
    `failed` job whose `error` is the problem `/v1/flatten` would have answered.
    """
    body = await json_body(request, "POST /v1/jobs/file")
    return await _submit(store, runner, quota, body, {"kind": "json"}, idempotency_key,
                         client, callback_url, settings.callback_hosts)


@router.post("/file", operation_id="submit_job_file", status_code=202,
             response_model=JobInfo, responses=_FILE_SUBMIT_RESPONSES,
             openapi_extra=_UPLOAD_BODY,
             summary="Queue a flattening of an uploaded mesh file (OBJ, STL, PLY, OFF, GLB)")
async def submit_job_file(request: Request, store: JobStoreDep, runner: JobRunnerDep,
                          quota: JobQuotaDep, settings: SettingsDep, client: ClientDep,
                          callback_url: _CallbackUrl = None,
                          idempotency_key: _IdempotencyKey = None) -> Response:
    """The upload and form fields of `POST /v1/flatten/file`; answers `202` at once.

    An unknown file type (415 `unsupported_format`) or option (422) is refused now; the
    file is read when the job runs (an unreadable one makes a `failed` job with
    `unreadable_file`, a too large one `file_too_large` or `mesh_too_large`).
    """
    data, file_type, params = await read_upload(request, "POST /v1/jobs")
    job_params = {"kind": "file", "file_type": file_type, **params.stored()}
    return await _submit(store, runner, quota, data, job_params, idempotency_key, client,
                         callback_url, settings.callback_hosts)


async def _job(store: JobStoreBase, job_id: str, client: str | None) -> Job:
    """The job, if it is the caller's: another client's job is as unknown as a missing one
    (the same 404, so its existence is not given away)."""
    job = await asyncio.to_thread(store.get, job_id)
    if job is None or job.client != client:
        raise JobNotFound(f"There is no job {job_id!r} (never submitted, deleted, or "
                          "expired).", job_id=job_id)
    return job


@router.get("/{job_id}", operation_id="get_job", response_model=JobInfo,
            summary="A job's status, timestamps and error",
            responses=problem_responses(401, 404, 422, 429))
async def get_job(job_id: str, store: JobStoreDep, client: ClientDep) -> Response:
    """Status (`queued`, `running`, `succeeded`, `failed`, `cancelled`), progress where
    known, timestamps, and the problem+json `error` of a failed job."""
    return _json_response(await _job(store, job_id, client), 200)


@router.get("/{job_id}/result", operation_id="get_job_result",
            response_model=FlattenResponse, summary="A finished job's result, in any format",
            responses={200: _RESPONSES[200],
                       **problem_responses(401, 404, 406, 409, 429, *_FAILED_STATUSES)})
async def get_job_result(job_id: str, store: JobStoreDep, executor: ExecutorDep,
                         settings: SettingsDep, fmt: FormatDep, client: ClientDep) -> Response:
    """What `POST /v1/flatten` would have answered, in the format asked for (`?format=`
    or Accept, as there). 409 `job_not_finished` while it is queued or running (with
    `Retry-After`), 409 `job_cancelled`; a failed job answers its own problem (status and
    `code` as the synchronous route)."""
    job = await _job(store, job_id, client)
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
    name = f"result.{fmt}"
    content = await asyncio.to_thread(store.read_artifact, job_id, name)
    if content is None:
        try:
            compact = await asyncio.to_thread(store.read_result, job_id)
        except FileNotFoundError:  # expired or deleted since the status was read
            raise JobNotFound(f"The job {job_id!r} has just expired or been deleted.",
                              job_id=job_id) from None
        content = await executor.run(work.encode_stored, compact, fmt,
                                     timeout=settings.compute_timeout_s)
        try:
            await asyncio.to_thread(store.keep_artifact, job_id, name, content)
        except (InsufficientStorage, StoreBusy) as exc:  # answered all the same, encoded
            log.warning("job %s: %s not kept: %s", job_id, name, exc.message)  # next time
    return _answer(content, fmt)


@router.delete("/{job_id}", operation_id="delete_job", response_model=JobInfo,
               summary="Cancel a queued or running job, or remove a finished one",
               responses={202: {"model": JobInfo, "description": "The job is running; it "
                                "is being stopped (`cancel_requested`)."},
                          204: {"description": "The finished job and its files are "
                                "removed."},
                          **problem_responses(401, 404, 422, 429)})
async def delete_job(job_id: str, store: JobStoreDep, runner: JobRunnerDep,
                     client: ClientDep) -> Response:
    """A queued job is cancelled at once (200, `cancelled`); a running one is stopped, its
    worker replaced (202, then `cancelled` within a moment); a finished job is removed
    with its result (204)."""
    job = await _job(store, job_id, client)
    if job.status in ("succeeded", "failed", "cancelled"):
        await asyncio.to_thread(store.delete, job_id)
        return Response(status_code=204)
    job = await asyncio.to_thread(store.cancel, job_id)
    if job is None:
        raise JobNotFound(f"There is no job {job_id!r}.", job_id=job_id)
    if job.status == "running":
        await runner.cancel_now(job_id)
        return _json_response(job, 202)
    runner.ended(job)  # cancelled while queued: no runner had it
    return _json_response(job, 200)

