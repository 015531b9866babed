"""A Python client of the flatten service, sync (:class:`FlattenClient`) and async
(:class:`AsyncFlattenClient`), on httpx: typed results, retries on 429/503 and broken
connections, and the service's error ``code`` on every exception (docs/client.md)."""

from __future__ import annotations

from importlib import metadata

from flatten_client.client import AsyncFlattenClient, FlattenClient
from flatten_client.errors import (
    APIConnectionError,
    BadRequest,
    Conflict,
    FlattenAPIError,
    FlattenClientError,
    GatewayTimeout,
    InsufficientStorage,
    InternalServerError,
    NotAcceptable,
    NotFound,
    PayloadTooLarge,
    RateLimited,
    ServiceUnavailable,
    Unauthorized,
    Unprocessable,
    UnsupportedMediaType,
    WaitTimeout,
)
from flatten_client.models import FORMATS, FlattenResponse, JobInfo, MetricsSummary, Problem

try:
    __version__ = metadata.version("flatten-service")
except metadata.PackageNotFoundError:  # pragma: no cover - run from a source tree
    __version__ = "0"

__all__ = [
    "FlattenClient",
    "AsyncFlattenClient",
    "FORMATS",
    "FlattenResponse",
    "JobInfo",
    "MetricsSummary",
    "Problem",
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
    "__version__",
]
