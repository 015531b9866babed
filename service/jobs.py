"""Durable job records: SQLite (WAL) for state, files beside it for inputs and results.

A job is accepted only once its record and its input file are on disk, so a service killed
at any moment loses nothing it answered ``202`` for. Workers take jobs under a lease that
the running service renews; a job whose lease ran out (its service died) goes back to the
queue, so after a restart every accepted job is finished or re-queued and then finished.
Several service processes may share one data directory on one host (SQLite locking);
the lease keeps them from stealing each other's running jobs.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import secrets
import shutil
import sqlite3
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from .errors import InsufficientStorage, StoreBusy

__all__ = ["JobStatus", "Job", "JobStore", "write_atomic", "storage_errors", "FINAL_STATUSES"]

JobStatus = Literal["queued", "running", "succeeded", "failed", "cancelled"]
FINAL_STATUSES: frozenset[str] = frozenset({"succeeded", "failed", "cancelled"})

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    status TEXT NOT NULL,
    idempotency_key TEXT UNIQUE,
    request_digest TEXT,
    params TEXT NOT NULL,
    created_at REAL NOT NULL,
    started_at REAL,
    finished_at REAL,
    expires_at REAL,
    lease_until REAL,
    owner TEXT,
    attempts INTEGER NOT NULL DEFAULT 0,
    progress REAL,
    stage TEXT,
    error TEXT,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    client TEXT
);
CREATE INDEX IF NOT EXISTS jobs_queue ON jobs (status, created_at);
"""

#: errno values of a full file system (no space, or the user's quota used up).
_FULL = frozenset({errno.ENOSPC, errno.EDQUOT})


@contextlib.contextmanager
def storage_errors(what: str) -> Iterator[None]:
    """Translate a full disk (``ENOSPC``, ``EDQUOT``, ``SQLITE_FULL``) into
    :class:`InsufficientStorage` (507) and a store locked past its busy timeout
    (``SQLITE_BUSY``, ``SQLITE_LOCKED``) into :class:`StoreBusy` (503)."""
    try:
        yield
    except OSError as exc:
        if exc.errno not in _FULL:
            raise
        raise InsufficientStorage(
            f"The service's data directory is full ({what}: {exc.strerror}); retry later "
            "or ask the operator to free space.") from None
    except sqlite3.OperationalError as exc:
        code = getattr(exc, "sqlite_errorcode", None)
        if code == sqlite3.SQLITE_FULL:
            raise InsufficientStorage(
                f"The service's data directory is full ({what}: {exc}); retry later or ask "
                "the operator to free space.") from None
        if code in (sqlite3.SQLITE_BUSY, sqlite3.SQLITE_LOCKED) or "locked" in str(exc):
            raise StoreBusy(f"The job store is busy ({what}); retry shortly.") from None
        raise


class _Connection:
    """A SQLite connection whose errors of a full disk or a held lock become the
    service's :class:`InsufficientStorage` / :class:`StoreBusy`."""

    def __init__(self, db: sqlite3.Connection) -> None:
        self.db = db

    def execute(self, sql: str, args: tuple = ()) -> sqlite3.Cursor:
        with storage_errors("job record"):
            return self.db.execute(sql, args)

    def executescript(self, sql: str) -> None:
        with storage_errors("job records"):
            self.db.executescript(sql)

    def close(self) -> None:
        self.db.close()


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that a reader sees the old file or the whole new one.

    The bytes go to a temporary file in the same folder, are flushed to disk (fsync),
    then renamed over ``path``; the folder is synced so the rename survives a crash. A full
    disk raises :class:`InsufficientStorage` and leaves no temporary file.
    """
    with storage_errors(path.name):
        _write_atomic(path, data)


def _write_atomic(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


@dataclass(frozen=True)
class Job:
    """One job's record (timestamps are Unix seconds).

    Attributes
    ----------
    id : str
    status : {"queued", "running", "succeeded", "failed", "cancelled"}
    params : dict
        The request's options and input description (format, index_base, ...).
    created_at, started_at, finished_at, expires_at : float or None
    attempts : int
        How many times a worker took it (more than 1 after a recovery).
    progress : float or None
        Fraction done, 0 to 1, reported by the running work.
    stage : str or None
        The stage the work reported last (``map``, ``symmetric_dirichlet``, ``spring``,
        ``polish``, ``metrics``...).
    error : dict or None
        ``{"code", "title", "status", "detail", ...}`` of a failed job (problem+json shape).
    idempotency_key : str or None
    cancel_requested : bool
    """

    id: str
    status: JobStatus
    params: dict[str, Any]
    created_at: float
    started_at: float | None
    finished_at: float | None
    expires_at: float | None
    attempts: int
    progress: float | None
    error: dict[str, Any] | None
    idempotency_key: str | None
    cancel_requested: bool
    request_digest: str | None = None
    stage: str | None = None
    client: str | None = None


def _job(row: sqlite3.Row) -> Job:
    return Job(
        id=row["id"], status=row["status"], params=json.loads(row["params"]),
        created_at=row["created_at"], started_at=row["started_at"],
        finished_at=row["finished_at"], expires_at=row["expires_at"],
        attempts=row["attempts"], progress=row["progress"],
        error=json.loads(row["error"]) if row["error"] else None,
        idempotency_key=row["idempotency_key"], cancel_requested=bool(row["cancel_requested"]),
        request_digest=row["request_digest"], stage=row["stage"], client=row["client"],
    )


class JobStore:
    """Job records in ``<data_dir>/jobs.sqlite3``, files in ``<data_dir>/jobs/<id>/``.

    Parameters
    ----------
    data_dir : path
        Created if missing.
    result_ttl_s : float
        Seconds a finished job (and its files) is kept before :meth:`expire` removes it.
    lease_s : float
        How long a running job stays claimed without a :meth:`renew`; past it the job is
        taken to be orphaned (its service died) and :meth:`requeue_orphans` re-queues it.
    busy_timeout_s : float
        How long a write waits for another writer's lock before :class:`StoreBusy`.

    A full disk raises :class:`InsufficientStorage` from any method that writes.
    """

    INPUT = "input.bin"
    RESULT = "result.bin"

    def __init__(self, data_dir: str | os.PathLike, result_ttl_s: float = 86400.0,
                 lease_s: float = 30.0, busy_timeout_s: float = 30.0) -> None:
        self.data_dir = Path(data_dir)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.result_ttl_s = result_ttl_s
        self.lease_s = lease_s
        self.owner = uuid.uuid4().hex
        self._lock = threading.Lock()
        db = sqlite3.connect(self.data_dir / "jobs.sqlite3", timeout=busy_timeout_s,
                             isolation_level=None, check_same_thread=False)
        db.row_factory = sqlite3.Row
        self._db = _Connection(db)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.executescript(_SCHEMA)
        columns = {row["name"] for row in self._db.execute("PRAGMA table_info(jobs)")}
        if "stage" not in columns:  # a data directory from before the stage column
            self._db.execute("ALTER TABLE jobs ADD COLUMN stage TEXT")
        if "client" not in columns:  # a store made before jobs had owners
            self._db.execute("ALTER TABLE jobs ADD COLUMN client TEXT")

    def close(self) -> None:
        """Close the database connection."""
        with self._lock:
            self._db.close()

    # -- files ------------------------------------------------------------------------
    def job_dir(self, job_id: str) -> Path:
        """The folder of a job's files (input, result, encoded formats)."""
        return self.data_dir / "jobs" / job_id

    def read_input(self, job_id: str) -> bytes:
        """The stored request body or mesh file of a job."""
        return (self.job_dir(job_id) / self.INPUT).read_bytes()

    def read_result(self, job_id: str) -> bytes:
        """The stored compact result of a job (:func:`service.work.pack_result`)."""
        return (self.job_dir(job_id) / self.RESULT).read_bytes()

    # -- state ------------------------------------------------------------------------
    def _one(self, sql: str, args: tuple = ()) -> Job | None:
        with self._lock:
            row = self._db.execute(sql, args).fetchone()
        return _job(row) if row else None

    def get(self, job_id: str) -> Job | None:
        """The job, or None when unknown (or expired)."""
        return self._one("SELECT * FROM jobs WHERE id = ?", (job_id,))

    def create(self, data: bytes, params: dict[str, Any], idempotency_key: str | None = None,
               request_digest: str | None = None,
               client: str | None = None) -> tuple[Job, bool]:
        """Store the input, then the record (``queued``); returns ``(job, created)``.

        With an ``idempotency_key`` already used, nothing is stored and the earlier job is
        returned with ``created=False`` (the caller compares ``request_digest`` to refuse a
        different request under the same key). ``client`` names who made the job (a digest
        of its API key); the routes show a job to that client only. The id is 128 random
        bits (:func:`secrets.token_hex`): knowing one job's id tells nothing of another's.
        A full disk raises :class:`InsufficientStorage` and leaves nothing behind.
        """
        if idempotency_key is not None:
            existing = self._one("SELECT * FROM jobs WHERE idempotency_key = ?",
                                 (idempotency_key,))
            if existing is not None:
                return existing, False
        job_id = secrets.token_hex(16)
        now = time.time()
        try:
            write_atomic(self.job_dir(job_id) / self.INPUT, data)
            with self._lock:
                self._db.execute(
                    "INSERT INTO jobs (id, status, idempotency_key, request_digest, params, "
                    "created_at, client) VALUES (?, 'queued', ?, ?, ?, ?, ?)",
                    (job_id, idempotency_key, request_digest, json.dumps(params), now,
                     client))
        except (InsufficientStorage, StoreBusy):  # refused: no input without a record
            shutil.rmtree(self.job_dir(job_id), ignore_errors=True)
            raise
        except sqlite3.IntegrityError:  # the same key raced in from another request
            shutil.rmtree(self.job_dir(job_id), ignore_errors=True)
            existing = self._one("SELECT * FROM jobs WHERE idempotency_key = ?",
                                 (idempotency_key,))
            assert existing is not None
            return existing, False
        job = self.get(job_id)
        assert job is not None
        return job, True

    def claim(self) -> Job | None:
        """Take the oldest queued job (``running``, leased to this store), or None."""
        now = time.time()
        with self._lock:
            row = self._db.execute(
                "UPDATE jobs SET status = 'running', started_at = ?, owner = ?, "
                "lease_until = ?, attempts = attempts + 1 WHERE id = (SELECT id FROM jobs "
                "WHERE status = 'queued' ORDER BY created_at LIMIT 1) AND status = 'queued' "
                "RETURNING *", (now, self.owner, now + self.lease_s)).fetchone()
        return _job(row) if row else None

    def renew(self, job_ids: list[str]) -> None:
        """Extend the lease of this store's running jobs (call well within ``lease_s``)."""
        if not job_ids:
            return
        until = time.time() + self.lease_s
        marks = ",".join("?" * len(job_ids))
        with self._lock:
            self._db.execute(
                f"UPDATE jobs SET lease_until = ? WHERE owner = ? AND status = 'running' "
                f"AND id IN ({marks})", (until, self.owner, *job_ids))

    def progress_path(self, job_id: str) -> Path:
        """Where the worker running ``job_id`` writes its progress (see
        :func:`service.work.progress_writer`)."""
        return self.job_dir(job_id) / "progress.json"

    def set_progress(self, job_id: str, progress: float, stage: str | None = None) -> None:
        """Record a running job's fraction done (0 to 1) and stage."""
        with self._lock:
            self._db.execute("UPDATE jobs SET progress = ?, stage = ? WHERE id = ? AND "
                             "status = 'running'", (progress, stage, job_id))

    def _finish(self, job_id: str, status: str, error: dict[str, Any] | None) -> Job | None:
        now = time.time()
        with self._lock:
            row = self._db.execute(
                "UPDATE jobs SET status = ?, finished_at = ?, expires_at = ?, error = ?, "
                "lease_until = NULL, progress = CASE WHEN ? = 'succeeded' THEN 1.0 ELSE "
                "progress END WHERE id = ? AND status IN ('queued', 'running') RETURNING *",
                (status, now, now + self.result_ttl_s, json.dumps(error) if error else None,
                 status, job_id)).fetchone()
        return _job(row) if row else None

    def succeed(self, job_id: str, result: bytes) -> Job | None:
        """Write the result file, then mark the job ``succeeded``."""
        write_atomic(self.job_dir(job_id) / self.RESULT, result)
        return self._finish(job_id, "succeeded", None)

    def fail(self, job_id: str, error: dict[str, Any]) -> Job | None:
        """Mark the job ``failed`` with a problem+json-shaped ``error``."""
        return self._finish(job_id, "failed", error)

    def cancel(self, job_id: str) -> Job | None:
        """A queued job is cancelled at once; a running one is flagged for its runner
        (which stops the work and then calls :meth:`mark_cancelled`). Returns the job."""
        with self._lock:
            self._db.execute(
                "UPDATE jobs SET status = 'cancelled', finished_at = ?, expires_at = ? "
                "WHERE id = ? AND status = 'queued'",
                (time.time(), time.time() + self.result_ttl_s, job_id))
            self._db.execute("UPDATE jobs SET cancel_requested = 1 WHERE id = ? AND "
                             "status = 'running'", (job_id,))
        return self.get(job_id)

    def mark_cancelled(self, job_id: str) -> Job | None:
        """Finish a job as cancelled; None when it is gone."""
        return self._finish(job_id, "cancelled", None)

    def delete(self, job_id: str) -> bool:
        """Remove a finished job's record and files; False if unknown or not finished."""
        with self._lock:
            cur = self._db.execute(
                "DELETE FROM jobs WHERE id = ? AND status IN ('succeeded', 'failed', "
                "'cancelled')", (job_id,))
        if cur.rowcount:
            shutil.rmtree(self.job_dir(job_id), ignore_errors=True)
        return bool(cur.rowcount)

    def release(self, job_id: str, count_attempt: bool = True) -> Job | None:
        """Put this store's running job back in the queue (its worker died, the pool was
        full, or the service is stopping). With ``count_attempt=False`` the claim is not
        counted in ``attempts`` (the job never reached a worker)."""
        with self._lock:
            row = self._db.execute(
                "UPDATE jobs SET status = 'queued', owner = NULL, lease_until = NULL, "
                "progress = NULL, attempts = attempts - ? WHERE id = ? AND status = "
                "'running' AND owner = ? RETURNING *",
                (0 if count_attempt else 1, job_id, self.owner)).fetchone()
        return _job(row) if row else None

    def cancel_requested(self, job_ids: list[str]) -> list[str]:
        """Those of ``job_ids`` (running here) whose cancellation was asked for."""
        if not job_ids:
            return []
        marks = ",".join("?" * len(job_ids))
        with self._lock:
            rows = self._db.execute(
                f"SELECT id FROM jobs WHERE cancel_requested = 1 AND status = 'running' "
                f"AND id IN ({marks})", tuple(job_ids)).fetchall()
        return [row["id"] for row in rows]

    def artifact_path(self, job_id: str, name: str) -> Path:
        """Where a file derived from the result lives (``result.<format>``, say)."""
        return self.job_dir(job_id) / name

    def requeue_orphans(self) -> int:
        """Put running jobs whose lease ran out back in the queue; returns how many."""
        with self._lock:
            cur = self._db.execute(
                "UPDATE jobs SET status = 'queued', owner = NULL, lease_until = NULL, "
                "progress = NULL WHERE status = 'running' AND lease_until < ?",
                (time.time(),))
        return cur.rowcount

    def expire(self, now: float | None = None) -> int:
        """Delete finished jobs past ``expires_at`` with their files; returns how many."""
        now = time.time() if now is None else now
        with self._lock:
            rows = self._db.execute(
                "DELETE FROM jobs WHERE expires_at IS NOT NULL AND expires_at < ? "
                "RETURNING id", (now,)).fetchall()
        for row in rows:
            shutil.rmtree(self.job_dir(row["id"]), ignore_errors=True)
        return len(rows)

    def active_count(self, client: str | None) -> int:
        """Queued + running jobs of ``client`` (None: of everybody), for the job quota."""
        where, args = ("", ()) if client is None else (" AND client = ?", (client,))
        with self._lock:
            row = self._db.execute(
                "SELECT COUNT(*) AS n FROM jobs WHERE status IN ('queued', 'running')"
                + where, args).fetchone()
        return int(row["n"])

    def counts(self) -> dict[str, int]:
        """Jobs by status (for /metrics)."""
        with self._lock:
            rows = self._db.execute(
                "SELECT status, COUNT(*) AS n FROM jobs GROUP BY status").fetchall()
        return {row["status"]: row["n"] for row in rows}
