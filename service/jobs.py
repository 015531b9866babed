"""Durable job records: the life of a job once (:class:`JobStoreBase`), on SQLite (WAL)
with files beside it (:class:`JobStore`, the default), or on PostgreSQL for replicas on
several hosts (:class:`service.jobs_pg.PostgresJobStore`, ``FLATTEN_JOB_STORE``).

A job is accepted only once its record and its input are stored, so a service killed
at any moment loses nothing it answered ``202`` for. Workers take jobs under a lease that
the running service renews; a job whose lease ran out (its service died) goes back to the
queue, so after a restart every accepted job is finished or re-queued and then finished.
Several service processes may share one SQLite data directory on one host (SQLite
locking), or one PostgreSQL database from anywhere; the lease keeps them from stealing
each other's running jobs. The queries are named SQL in :file:`service/sql/`.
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
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from .errors import InsufficientStorage, StoreBusy

__all__ = ["JobStatus", "Job", "JobStoreBase", "JobStore", "open_job_store", "load_queries",
           "write_atomic", "storage_errors", "FINAL_STATUSES"]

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
#: Made after the columns they index exist (a store from before ``client`` gains it first).
_INDEXES = "CREATE INDEX IF NOT EXISTS jobs_client ON jobs (client, status);"

SQL_DIR = Path(__file__).with_name("sql")


def load_queries(path: Path) -> dict[str, str]:
    """The named queries of an SQL file: each follows a ``-- name: <name>`` line; comment
    lines are dropped (a ``%`` in a comment would read as a parameter)."""
    queries: dict[str, list[str]] = {}
    current: list[str] | None = None
    for line in path.read_text(encoding="utf-8").splitlines():
        stripped = line.strip()
        if stripped.startswith("-- name:"):
            current = queries.setdefault(stripped.split(":", 1)[1].strip(), [])
        elif current is not None and stripped and not stripped.startswith("--"):
            current.append(line)
    return {name: "\n".join(lines).strip().rstrip(";") for name, lines in queries.items()}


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


def _json(value: Any) -> Any:
    """A JSON column: text on SQLite, already decoded (jsonb) on PostgreSQL."""
    return json.loads(value) if isinstance(value, str | bytes) else value


def _job(row: Any) -> Job:
    """The :class:`Job` of a row (``sqlite3.Row`` or a psycopg dict row)."""
    return Job(
        id=row["id"], status=row["status"], params=_json(row["params"]),
        created_at=row["created_at"], started_at=row["started_at"],
        finished_at=row["finished_at"], expires_at=row["expires_at"],
        attempts=row["attempts"], progress=row["progress"],
        error=_json(row["error"]) if row["error"] else None,
        idempotency_key=row["idempotency_key"], cancel_requested=bool(row["cancel_requested"]),
        request_digest=row["request_digest"], stage=row["stage"], client=row["client"],
    )


class JobStoreBase:
    """What every job store does, on named queries (:file:`service/sql/<backend>.sql`).

    A backend gives :meth:`_rows` (run a named query, return its rows as mappings), the
    file primitives :meth:`_insert` (record and input together), :meth:`_put_file`,
    :meth:`_get_file`, :meth:`_drop_files`, and :meth:`close`. Everything else (the
    life of a job: create, claim, renew, progress, finish, cancel, release, orphans,
    expiry, counts, fairness) is here once, so the SQLite and PostgreSQL stores cannot
    drift apart.

    Parameters
    ----------
    data_dir : path
        Local folder for what stays on this host (the progress files a local worker
        writes; with SQLite, everything).
    result_ttl_s : float
        Seconds a finished job (and its files) is kept before :meth:`expire` removes it.
    lease_s : float
        How long a running job stays claimed without a :meth:`renew`; past it the job is
        taken to be orphaned (its service died) and :meth:`requeue_orphans` re-queues it.
    """

    INPUT = "input.bin"
    RESULT = "result.bin"

    def __init__(self, data_dir: str | os.PathLike, result_ttl_s: float,
                 lease_s: float) -> None:
        self.data_dir = Path(data_dir)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.result_ttl_s = result_ttl_s
        self.lease_s = lease_s
        self.owner = uuid.uuid4().hex

    # -- what a backend provides ----------------------------------------------------------
    def _rows(self, query: str, **params: Any) -> list[Any]:
        raise NotImplementedError

    def _insert(self, job_id: str, data: bytes, row: dict[str, Any]) -> Job | None:
        """Store the input and the ``insert_job`` record so that no reader ever sees one
        without the other; None (and nothing left behind) when the key is taken."""
        raise NotImplementedError

    def _put_file(self, job_id: str, name: str, data: bytes) -> None:
        raise NotImplementedError

    def _get_file(self, job_id: str, name: str) -> bytes:
        """A job's file; FileNotFoundError when it is not there."""
        raise NotImplementedError

    def _drop_files(self, job_ids: list[str]) -> None:
        """Remove what the records of ``job_ids`` (just deleted) left outside them."""
        raise NotImplementedError

    def close(self) -> None:
        """Release the store's connections (and stop listening)."""
        raise NotImplementedError

    def listen(self, callback: Callable[[str], None]) -> None:
        """Call ``callback(event)`` (from another thread) when any process queues a job
        (``"queued"``) or asks for a running one to stop (``"cancel <id>"``). Without
        such a channel (SQLite) the runners see both at their next poll or tick."""

    # -- shared logic -----------------------------------------------------------------
    def _one(self, query: str, **params: Any) -> Job | None:
        rows = self._rows(query, **params)
        return _job(rows[0]) if rows else None

    def _by_key(self, key: str) -> Job | None:
        return self._one("find_by_key", key=key)

    def read_input(self, job_id: str) -> bytes:
        """The stored request body or mesh file of a job."""
        return self._get_file(job_id, self.INPUT)

    def read_result(self, job_id: str) -> bytes:
        """The stored compact result of a job (:func:`service.work.pack_result`)."""
        return self._get_file(job_id, self.RESULT)

    def read_artifact(self, job_id: str, name: str) -> bytes | None:
        """A file derived from the result (``result.<format>``, say), or None."""
        try:
            return self._get_file(job_id, name)
        except FileNotFoundError:
            return None

    def keep_artifact(self, job_id: str, name: str, data: bytes) -> None:
        """Keep a file derived from the result, for the next reader on any replica."""
        self._put_file(job_id, name, data)

    def progress_path(self, job_id: str) -> Path:
        """Where the local worker running ``job_id`` writes its progress (see
        :func:`service.work.progress_writer`); the runner copies it into the store."""
        return self.job_dir(job_id) / "progress.json"

    def job_dir(self, job_id: str) -> Path:
        """The local folder of a job (its progress file; with SQLite, all its files)."""
        return self.data_dir / "jobs" / job_id

    def get(self, job_id: str) -> Job | None:
        """The job, or None when unknown (or expired)."""
        return self._one("get_job", id=job_id)

    def create(self, data: bytes, params: dict[str, Any], idempotency_key: str | None = None,
               request_digest: str | None = None,
               client: str | None = None) -> tuple[Job, bool]:
        """Store the input, then the record (``queued``); returns ``(job, created)``.

        With an ``idempotency_key`` already used, nothing is stored and the earlier job is
        returned with ``created=False`` (the caller compares ``request_digest`` to refuse a
        different request under the same key); the key's UNIQUE constraint decides between
        two submissions racing in. ``client`` names who made the job (a digest of its API
        key); the routes show a job to that client only. The id is 128 random bits
        (:func:`secrets.token_hex`): knowing one job's id tells nothing of another's.
        A full disk raises :class:`InsufficientStorage` and leaves nothing behind.
        """
        if idempotency_key is not None:
            existing = self._by_key(idempotency_key)
            if existing is not None:
                return existing, False
        job_id = secrets.token_hex(16)
        job = self._insert(job_id, data, {
            "id": job_id, "key": idempotency_key, "digest": request_digest,
            "params": json.dumps(params), "now": time.time(), "client": client})
        if job is None:  # the same key raced in from another request
            existing = self._by_key(idempotency_key)  # type: ignore[arg-type]
            assert existing is not None
            return existing, False
        return job, True

    def claim(self) -> Job | None:
        """Take the next queued job (``running``, leased to this store), or None: from the
        client (API key) with the fewest running jobs, then the oldest, so one client's
        flood does not hold back another's jobs."""
        return self._one("claim_job", owner=self.owner, lease_s=self.lease_s, now=time.time())

    def renew(self, job_ids: list[str]) -> None:
        """Extend the lease of this store's running jobs (call well within ``lease_s``)."""
        if job_ids:
            self._rows("renew_leases", ids=list(job_ids), owner=self.owner,
                       lease_s=self.lease_s, now=time.time())

    def set_progress(self, job_id: str, progress: float, stage: str | None = None) -> None:
        """Record this store's running job's fraction done (0 to 1) and stage."""
        self._rows("set_progress", id=job_id, progress=progress, stage=stage,
                   owner=self.owner)

    def _finish_params(self, job_id: str, status: str,
                       error: dict[str, Any] | None) -> dict[str, Any]:
        """The parameters of ``finish_job``."""
        return {"id": job_id, "status": status, "now": time.time(), "owner": self.owner,
                "ttl_s": self.result_ttl_s, "error": json.dumps(error) if error else None}

    def _finish(self, job_id: str, status: str, error: dict[str, Any] | None) -> Job | None:
        return self._one("finish_job", **self._finish_params(job_id, status, error))

    def succeed(self, job_id: str, result: bytes) -> Job | None:
        """Store the result and mark the job ``succeeded``, together: a reader never sees
        the one without the other. None, and nothing written, when the job is no longer
        this store's (another took it when this one's lease ran out; or it ended): one
        result per job, whoever else ran it.

        The backends make it one step (a transaction around the file and the record)."""
        raise NotImplementedError

    def fail(self, job_id: str, error: dict[str, Any]) -> Job | None:
        """Mark the job ``failed`` with a problem+json-shaped ``error`` (None when it is no
        longer this store's, as :meth:`succeed`)."""
        return self._finish(job_id, "failed", error)

    def cancel(self, job_id: str) -> Job | None:
        """A queued job is cancelled at once; a running one is flagged for its runner
        (which stops the work and then calls :meth:`mark_cancelled`). Returns the job."""
        return self._one("cancel_job", id=job_id, now=time.time(), ttl_s=self.result_ttl_s)

    def mark_cancelled(self, job_id: str) -> Job | None:
        """Finish a job as cancelled; None when it is gone (or no longer this store's)."""
        return self._finish(job_id, "cancelled", None)

    def delete(self, job_id: str) -> bool:
        """Remove a finished job's record and files; False if unknown or not finished."""
        rows = self._rows("delete_finished", id=job_id)
        if rows:
            self._drop_files([job_id])
        return bool(rows)

    def release(self, job_id: str, count_attempt: bool = True) -> Job | None:
        """Put this store's running job back in the queue (its worker died, the pool was
        full, or the service is stopping). With ``count_attempt=False`` the claim is not
        counted in ``attempts`` (the job never reached a worker)."""
        return self._one("release_job", id=job_id, owner=self.owner,
                         uncount=0 if count_attempt else 1)

    def cancel_requested(self, job_ids: list[str]) -> list[str]:
        """Those of ``job_ids`` (running here) whose cancellation was asked for."""
        if not job_ids:
            return []
        return [row["id"] for row in self._rows("cancel_requested", ids=list(job_ids))]

    def requeue_orphans(self) -> int:
        """Put running jobs whose lease ran out back in the queue; returns how many.

        Only other stores' jobs (of a service that died, or of this one before a restart):
        a lease this store's own runner was late to renew (a busy machine) does not make
        its job run twice; the runner releases what it gives up (:meth:`release`)."""
        return len(self._rows("requeue_orphans", now=time.time(), owner=self.owner))

    def expire(self, now: float | None = None) -> int:
        """Delete finished jobs past ``expires_at`` with their files; returns how many.
        Their Idempotency-Keys are free again."""
        rows = self._rows("expire_jobs", now=time.time() if now is None else now, at=now)
        ids = [row["id"] for row in rows]
        if ids:
            self._drop_files(ids)
        return len(ids)

    def counts(self) -> dict[str, int]:
        """Jobs by status (for /metrics)."""
        return {row["status"]: row["n"] for row in self._rows("count_by_status")}

    def active_count(self, client: str | None) -> int:
        """Queued + running jobs of ``client`` (None: of every client), for admission."""
        return int(self._rows("active_count", client=client)[0]["n"])


class JobStore(JobStoreBase):
    """Job records in ``<data_dir>/jobs.sqlite3``, files in ``<data_dir>/jobs/<id>/``.

    Parameters
    ----------
    data_dir : path
        Created if missing.
    result_ttl_s, lease_s : float
        See :class:`JobStoreBase`.
    busy_timeout_s : float
        How long a write waits for another writer's lock before :class:`StoreBusy`.

    Several service processes may share one data directory on one host (SQLite locking).
    A full disk raises :class:`InsufficientStorage` from any method that writes.
    """

    QUERIES = load_queries(SQL_DIR / "sqlite.sql")

    def __init__(self, data_dir: str | os.PathLike, result_ttl_s: float = 86400.0,
                 lease_s: float = 30.0, busy_timeout_s: float = 30.0) -> None:
        super().__init__(data_dir, result_ttl_s, lease_s)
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
        self._db.executescript(_INDEXES)

    def close(self) -> None:
        """Close the database connection."""
        with self._lock:
            self._db.close()

    def _rows(self, query: str, **params: Any) -> list[Any]:
        args = {k: json.dumps(v) if isinstance(v, list) else v for k, v in params.items()}
        with self._lock:
            return self._db.execute(self.QUERIES[query], args).fetchall()

    # -- files ------------------------------------------------------------------------
    def _insert(self, job_id: str, data: bytes, row: dict[str, Any]) -> Job | None:
        try:
            write_atomic(self.job_dir(job_id) / self.INPUT, data)
            return self._one("insert_job", **row)
        except (InsufficientStorage, StoreBusy):  # refused: no input without a record
            shutil.rmtree(self.job_dir(job_id), ignore_errors=True)
            raise
        except sqlite3.IntegrityError:  # the key is taken
            shutil.rmtree(self.job_dir(job_id), ignore_errors=True)
            return None

    def _put_file(self, job_id: str, name: str, data: bytes) -> None:
        write_atomic(self.job_dir(job_id) / name, data)

    def succeed(self, job_id: str, result: bytes) -> Job | None:
        """As :meth:`JobStoreBase.succeed`: the record is changed and the file written
        within one write transaction (``BEGIN IMMEDIATE``: no other process sharing the
        file claims or ends anything meanwhile), committed after the file is on disk."""
        with self._lock:
            db = self._db
            db.execute("BEGIN IMMEDIATE")
            try:
                rows = db.execute(self.QUERIES["finish_job"],
                                  self._finish_params(job_id, "succeeded", None)).fetchall()
                if rows:
                    write_atomic(self.job_dir(job_id) / self.RESULT, result)
            except BaseException:
                db.execute("ROLLBACK")
                raise
            db.execute("COMMIT" if rows else "ROLLBACK")
        return _job(rows[0]) if rows else None

    def _get_file(self, job_id: str, name: str) -> bytes:
        return (self.job_dir(job_id) / name).read_bytes()

    def _drop_files(self, job_ids: list[str]) -> None:
        for job_id in job_ids:
            shutil.rmtree(self.job_dir(job_id), ignore_errors=True)

    def artifact_path(self, job_id: str, name: str) -> Path:
        """Where a file derived from the result lives (``result.<format>``, say)."""
        return self.job_dir(job_id) / name


def open_job_store(settings: Any) -> JobStoreBase:
    """The store the settings name: PostgreSQL at ``job_store`` (a ``postgresql://`` URL),
    else SQLite in ``data_dir``."""
    if settings.job_store:
        from .jobs_pg import PostgresJobStore  # psycopg only where it is asked for

        return PostgresJobStore(settings.job_store, settings.data_dir,
                                result_ttl_s=settings.result_ttl_s, lease_s=settings.lease_s)
    return JobStore(settings.data_dir, result_ttl_s=settings.result_ttl_s,
                    lease_s=settings.lease_s)
