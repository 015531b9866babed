"""Callbacks: when a job ends, a signed POST of its status document to the job's
``callback_url``.

The URL is given at submission (``?callback_url=``), checked against
``FLATTEN_CALLBACK_HOSTS`` there (422 otherwise) and stored in the job's parameters, so
whichever replica's runner finishes the job sends it. The body is the JSON of
``GET /v1/jobs/{id}``; ``X-Flatten-Timestamp`` is the Unix time of the try and
``X-Flatten-Signature`` is ``sha256=`` and the hex HMAC-SHA256, keyed by
``FLATTEN_CALLBACK_SECRET``, of the timestamp, a ``.`` and the body. A try that does not
answer 2xx in time is repeated after ``FLATTEN_CALLBACK_BACKOFF_S``, doubled each time,
up to ``FLATTEN_CALLBACK_ATTEMPTS`` tries; redirects are not followed (they could lead
off the allowed hosts). Deliveries live in the process that sends them: one stopped
meanwhile loses the rest of its tries, so a receiver should also poll what it misses,
and may see a delivery twice (dedupe on the job's ``id`` and ``status``).
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import hmac
import logging
import time
import urllib.parse
from collections.abc import Callable, Sequence

import httpx

from flatten_core import __version__

from .errors import CallbackHostNotAllowed, CallbackUrlInvalid
from .jobs import Job
from .settings import Settings

__all__ = ["CallbackSender", "check_callback_url", "signature", "SIGNATURE_HEADER",
           "TIMESTAMP_HEADER", "MAX_URL_LENGTH"]

log = logging.getLogger("service.callbacks")

SIGNATURE_HEADER = "X-Flatten-Signature"
TIMESTAMP_HEADER = "X-Flatten-Timestamp"
MAX_URL_LENGTH = 2048
_DEFAULT_PORTS = {"http": 80, "https": 443}


def signature(secret: bytes, timestamp: str, body: bytes) -> str:
    """``sha256=<hex>``: HMAC-SHA256 keyed by ``secret`` of ``timestamp + "." + body``."""
    mac = hmac.new(secret, timestamp.encode() + b"." + body, hashlib.sha256)
    return "sha256=" + mac.hexdigest()


def _host_port(netloc: str, scheme: str) -> tuple[str, int | None]:
    parts = urllib.parse.urlsplit(f"//{netloc}")
    port = parts.port
    if port is None and scheme:
        port = _DEFAULT_PORTS[scheme]
    return (parts.hostname or "").lower(), port


def check_callback_url(url: str, hosts: Sequence[str]) -> str:
    """``url`` when it is an absolute http(s) URL on one of ``hosts`` (``host`` allows
    any port, ``host:port`` that port only).

    Raises
    ------
    CallbackUrlInvalid
        Not an absolute http or https URL with a host.
    CallbackHostNotAllowed
        Its host is not one of ``hosts`` (or ``hosts`` is empty: no callbacks).
    """
    try:
        parts = urllib.parse.urlsplit(url)
        port = parts.port
    except ValueError:
        parts, port = None, None
    if parts is None or parts.scheme not in _DEFAULT_PORTS or not parts.hostname:
        raise CallbackUrlInvalid(
            f"callback_url must be an absolute http or https URL with a host (got "
            f"{url[:200]!r}).", errors=[{"loc": ["query", "callback_url"],
                                         "msg": "not an absolute http(s) URL",
                                         "type": "url_parsing"}])
    if not hosts:
        raise CallbackHostNotAllowed(
            "This service sends no callbacks (FLATTEN_CALLBACK_HOSTS is empty); leave "
            "callback_url out and poll the job's status_url.", host=parts.hostname)
    host = parts.hostname.lower()
    port = port if port is not None else _DEFAULT_PORTS[parts.scheme]
    for entry in hosts:
        allowed_host, allowed_port = _host_port(entry.strip(), "")
        if allowed_host == host and allowed_port in (None, port):
            return url
    raise CallbackHostNotAllowed(
        f"callback_url's host {parts.hostname!r} (port {port}) is not one this service "
        "sends callbacks to (FLATTEN_CALLBACK_HOSTS); ask the operator to allow it.",
        host=parts.hostname, port=port)


class CallbackSender:
    """Sends the callbacks of ended jobs in the background (see the module docstring).

    Parameters
    ----------
    settings : Settings
        ``callback_secret``, ``callback_attempts``, ``callback_backoff_s`` and
        ``callback_timeout_s``.
    render : callable
        A job's status document as bytes (the JSON of ``GET /v1/jobs/{id}``).
    """

    def __init__(self, settings: Settings, render: Callable[[Job], bytes]) -> None:
        secret = settings.callback_secret
        self._secret = b"" if secret is None else secret.get_secret_value().encode()
        self.attempts = settings.callback_attempts
        self.backoff_s = settings.callback_backoff_s
        self.render = render
        self._client = httpx.AsyncClient(timeout=settings.callback_timeout_s,
                                         follow_redirects=False,
                                         headers={"User-Agent":
                                                  f"flatten-service/{__version__}"})
        self._tasks: set[asyncio.Task] = set()

    def send(self, job: Job | None) -> None:
        """Start delivering ``job``'s document if it has a ``callback_url`` (no-op else)."""
        url = None if job is None else job.params.get("callback_url")
        if job is None or not url:
            return
        task = asyncio.create_task(self.deliver(url, self.render(job), job.id),
                                   name=f"callback-{job.id}")
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def deliver(self, url: str, body: bytes, job_id: str = "") -> bool:
        """POST ``body`` to ``url``, signed, until a 2xx or the last try; returns whether
        it was delivered."""
        for attempt in range(self.attempts):
            if attempt:
                await asyncio.sleep(self.backoff_s * 2 ** (attempt - 1))
            stamp = str(int(time.time()))
            headers = {"Content-Type": "application/json", TIMESTAMP_HEADER: stamp,
                       SIGNATURE_HEADER: signature(self._secret, stamp, body)}
            try:
                response = await self._client.post(url, content=body, headers=headers)
            except httpx.HTTPError as exc:
                outcome = f"{type(exc).__name__}: {exc}"
            else:
                if 200 <= response.status_code < 300:
                    return True
                outcome = f"HTTP {response.status_code}"
            log.warning("job %s: callback try %d of %d to %s failed (%s)", job_id,
                        attempt + 1, self.attempts, url, outcome)
        log.error("job %s: callback to %s given up after %d tries", job_id, url,
                  self.attempts)
        return False

    async def drain(self) -> None:
        """Wait for the deliveries under way (tests; a graceful stop)."""
        while self._tasks:
            await asyncio.gather(*list(self._tasks), return_exceptions=True)

    async def close(self) -> None:
        """Stop the deliveries under way and close the HTTP client."""
        for task in list(self._tasks):
            task.cancel()
        for task in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        await self._client.aclose()
