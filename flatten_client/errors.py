"""The client's exceptions: one class per HTTP status, each carrying the problem
document's stable ``code`` to branch on (``mesh_not_disk``, ``overloaded``, ...)."""

from __future__ import annotations

import json
from typing import Any

import httpx

from flatten_client.models import JobInfo, Problem, from_dict

__all__ = [
    "FlattenClientError",
    "APIConnectionError",
    "WaitTimeout",
    "FlattenAPIError",
    "BadRequest",
    "Unauthorized",
    "NotFound",
    "NotAcceptable",
    "Conflict",
    "PayloadTooLarge",
    "UnsupportedMediaType",
    "Unprocessable",
    "RateLimited",
    "InternalServerError",
    "ServiceUnavailable",
    "GatewayTimeout",
    "InsufficientStorage",
    "ERROR_CLASSES",
    "error_from_problem",
    "error_from_response",
]


class FlattenClientError(Exception):
    """Anything this client raises on purpose."""


class APIConnectionError(FlattenClientError):
    """The service could not be reached, or the connection broke (after the retries)."""


class WaitTimeout(FlattenClientError, TimeoutError):
    """``wait`` gave up before the job finished; ``job`` is its last status."""

    def __init__(self, message: str, job: JobInfo) -> None:
        super().__init__(message)
        self.job = job


class FlattenAPIError(FlattenClientError):
    """An error answer: ``status`` (HTTP), ``code`` (the problem's stable code; None when
    the answer was not problem+json, e.g. a proxy's page), ``detail`` (a sentence for a
    person), ``problem`` (the whole document) and ``job`` (the job it came from, if any).
    """

    status: int = 0

    def __init__(self, status: int, code: str | None, detail: str,
                 problem: Problem | None = None, response: httpx.Response | None = None,
                 job: JobInfo | None = None) -> None:
        super().__init__(f"{status} {code or 'error'}: {detail}")
        self.status, self.code, self.detail = status, code, detail
        self.problem, self.response, self.job = problem, response, job


class BadRequest(FlattenAPIError):
    status = 400


class Unauthorized(FlattenAPIError):
    status = 401


class NotFound(FlattenAPIError):
    status = 404


class NotAcceptable(FlattenAPIError):
    status = 406


class Conflict(FlattenAPIError):
    """409: a job's result asked for while it runs (``job_not_finished``), or of a
    cancelled job (``job_cancelled``)."""

    status = 409


class PayloadTooLarge(FlattenAPIError):
    status = 413


class UnsupportedMediaType(FlattenAPIError):
    status = 415


class Unprocessable(FlattenAPIError):
    """422: a mesh that cannot be flattened, a bad option, a reused Idempotency-Key."""

    status = 422


class RateLimited(FlattenAPIError):
    status = 429


class InternalServerError(FlattenAPIError):
    status = 500


class ServiceUnavailable(FlattenAPIError):
    status = 503


class GatewayTimeout(FlattenAPIError):
    status = 504


class InsufficientStorage(FlattenAPIError):
    status = 507


#: The exception class of each status; any other is a plain :class:`FlattenAPIError`.
ERROR_CLASSES: dict[int, type[FlattenAPIError]] = {cls.status: cls for cls in (
    BadRequest, Unauthorized, NotFound, NotAcceptable, Conflict, PayloadTooLarge,
    UnsupportedMediaType, Unprocessable, RateLimited, InternalServerError,
    ServiceUnavailable, GatewayTimeout, InsufficientStorage)}


def _problem(document: Any) -> Problem | None:
    if not isinstance(document, dict) or not isinstance(document.get("code"), str):
        return None
    try:
        return from_dict(Problem, document)
    except TypeError:  # a code, but not a whole problem document
        return None


def error_from_problem(document: dict[str, Any], response: httpx.Response | None = None,
                       job: JobInfo | None = None) -> FlattenAPIError:
    """The exception of a problem document (an answer's body, or a failed job's ``error``)."""
    problem = _problem(document)
    status = int(document.get("status") or (response.status_code if response else 500))
    cls = ERROR_CLASSES.get(status, FlattenAPIError)
    return cls(status, document.get("code"), str(document.get("detail", "")), problem,
               response, job)


def error_from_response(response: httpx.Response) -> FlattenAPIError:
    """The exception of an error answer; a body that is no problem document gives
    ``code`` None and the start of its text as ``detail``."""
    try:
        document = response.json()
    except (json.JSONDecodeError, UnicodeDecodeError):
        document = None
    if isinstance(document, dict) and "code" in document:
        return error_from_problem({**document, "status": response.status_code}, response)
    cls = ERROR_CLASSES.get(response.status_code, FlattenAPIError)
    return cls(response.status_code, None, response.text[:300] or response.reason_phrase,
               None, response)
