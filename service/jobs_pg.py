"""The job store on PostgreSQL: records and files where every replica reads them.

The same life of a job as the SQLite store (:class:`service.jobs.JobStoreBase`, on the
named queries of :file:`service/sql/postgres.sql`): claims lock the row they take with
``FOR UPDATE SKIP LOCKED``, so two replicas never take one job and never wait on each
other; a job's record and its input go in one transaction, so no runner sees a job
without its input; a second job under one Idempotency-Key is refused by the key's UNIQUE
constraint; the files (input, result, encoded formats) are ``bytea`` rows deleted with
their record. Runners are woken by ``LISTEN flatten_jobs`` when any replica queues a job.
The schema is created or moved forward at start by the numbered files of
:file:`service/sql/postgres/` (under an advisory lock: replicas may start together).
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import psycopg
from psycopg import errors as pg_errors
from psycopg.rows import dict_row

from .errors import InsufficientStorage, StoreBusy
from .jobs import SQL_DIR, Job, JobStoreBase, _job, load_queries

__all__ = ["PostgresJobStore", "migrate", "MIGRATIONS_DIR"]

log = logging.getLogger("service.jobs")

MIGRATIONS_DIR = SQL_DIR / "postgres"
#: Key of the advisory lock that lets one replica at a time run the migrations.
_MIGRATION_LOCK = 0x666C6174  # "flat"
#: The channel of wake-ups (``pg_notify`` in ``notify``).
CHANNEL = "flatten_jobs"


@contextlib.contextmanager
def _translated(what: str) -> Iterator[None]:
    """A full disk on the database server becomes :class:`InsufficientStorage` (507); a
    database that cannot be reached, or a lock held past the timeout, :class:`StoreBusy`
    (503, retry). The database's own words go to the log, not to the client (they name
    hosts and files)."""
    try:
        yield
    except (pg_errors.DiskFull, pg_errors.OutOfMemory) as exc:
        log.error("job store: %s: %s", what, exc)
        raise InsufficientStorage(f"The job database is full ({what}); retry later or ask "
                                  "the operator to free space.") from None
    except (pg_errors.LockNotAvailable, pg_errors.QueryCanceled) as exc:
        log.warning("job store: %s: %s", what, exc)
        raise StoreBusy(f"The job store is busy ({what}); retry shortly.") from None
    except psycopg.OperationalError as exc:
        log.warning("job store: %s: %s", what, exc)
        raise StoreBusy(f"The job store cannot be reached ({what}); retry shortly.") from None


def migrations() -> list[tuple[int, str, str]]:
    """``(version, file name, SQL)`` of the numbered migrations, in order."""
    out = []
    for path in sorted(MIGRATIONS_DIR.glob("[0-9][0-9][0-9][0-9]_*.sql")):
        out.append((int(path.name[:4]), path.name, path.read_text(encoding="utf-8")))
    return out


def migrate(conn: psycopg.Connection) -> list[str]:
    """Apply the migrations this database has not had; returns their file names. One
    replica at a time (an advisory lock held to the commit), each file once."""
    applied = []
    with conn.transaction():
        conn.execute("SELECT pg_advisory_xact_lock(%s)", (_MIGRATION_LOCK,))
        conn.execute("CREATE TABLE IF NOT EXISTS flatten_migrations (version integer "
                      "PRIMARY KEY, name text NOT NULL, applied_at timestamptz NOT NULL "
                      "DEFAULT now())")
        done = {row["version"] for row in conn.execute("SELECT version FROM "
                                                         "flatten_migrations")}
        for version, name, sql in migrations():
            if version in done:
                continue
            conn.execute(sql)  # type: ignore[arg-type]  (a file of several statements)
            conn.execute("INSERT INTO flatten_migrations (version, name) VALUES (%s, %s)",
                         (version, name))
            applied.append(name)
    return applied


class _Stale(Exception):
    """A connection kept for reuse was found broken at its first statement."""


class _Pool:
    """Autocommit connections, made on demand and kept for reuse (at most ``keep`` idle);
    a broken one is dropped, so a restarted database is reconnected to at the next call."""

    def __init__(self, url: str, keep: int = 8, connect_timeout_s: float = 10.0,
                 lock_timeout_s: float = 30.0) -> None:
        self.url, self.keep = url, keep
        self._kwargs = {"autocommit": True, "row_factory": dict_row,
                        "connect_timeout": max(1, round(connect_timeout_s)),
                        "options": f"-c lock_timeout={int(lock_timeout_s * 1000)}"}
        self._idle: list[psycopg.Connection] = []
        self._lock = threading.Lock()
        self._closed = False

    def connect(self) -> psycopg.Connection:
        return psycopg.connect(self.url, **self._kwargs)

    @contextlib.contextmanager
    def connection(self, fresh: bool = False) -> Iterator[psycopg.Connection]:
        """A connection for one call (``fresh``: a new one, not one kept from before)."""
        conn = None
        if not fresh:
            with self._lock:
                conn = self._idle.pop() if self._idle else None
        if conn is None:
            conn = self.connect()
        try:
            yield conn
        finally:
            healthy = (not conn.closed and not conn.broken and conn.info.transaction_status
                       == psycopg.pq.TransactionStatus.IDLE)
            with self._lock:
                if healthy and not self._closed and len(self._idle) < self.keep:
                    self._idle.append(conn)
                    conn = None
            if conn is not None:
                conn.close()

    def close(self) -> None:
        with self._lock:
            self._closed = True
            idle, self._idle = self._idle, []
        for conn in idle:
            conn.close()


class PostgresJobStore(JobStoreBase):
    """Job records and files in the PostgreSQL database at ``url``.

    Parameters
    ----------
    url : str
        A libpq connection URL (``postgresql://user:password@host:port/dbname``).
    data_dir : path
        This host's local folder, only for the progress files its local workers write.
    result_ttl_s, lease_s : float
        See :class:`service.jobs.JobStoreBase`. Lease times are the database's clock.
    busy_timeout_s : float
        How long a statement waits for a row lock (``lock_timeout``) before
        :class:`StoreBusy`; also the connection timeout.
    """

    QUERIES = load_queries(SQL_DIR / "postgres.sql")

    def __init__(self, url: str, data_dir: str | os.PathLike, result_ttl_s: float = 86400.0,
                 lease_s: float = 30.0, busy_timeout_s: float = 30.0) -> None:
        super().__init__(data_dir, result_ttl_s, lease_s)
        (self.data_dir / "progress").mkdir(exist_ok=True)
        self._pool = _Pool(url, connect_timeout_s=busy_timeout_s,
                           lock_timeout_s=busy_timeout_s)
        self._listeners: list[Callable[[str], None]] = []
        self._listening: threading.Thread | None = None
        self._stop = threading.Event()
        with _translated("schema"), self._pool.connection() as conn:
            for name in migrate(conn):
                log.info("job store: applied migration %s", name)

    def close(self) -> None:
        """Stop listening and close the connections."""
        self._stop.set()
        if self._listening is not None:
            self._listening.join(timeout=10)
        self._pool.close()

    def _rows(self, query: str, **params: Any) -> list[Any]:
        def run(conn: psycopg.Connection) -> list[Any]:
            cur = conn.execute(self.QUERIES[query], params)
            return cur.fetchall() if cur.description is not None else []

        return self._call(query, run)

    def _call(self, what: str, work: Callable[[psycopg.Connection], Any]) -> Any:
        """``work(connection)``, its errors translated; once more on a new connection when
        a kept one turns out closed by the server meanwhile (it restarted, failed over):
        its first statement failed, so nothing of the work was done."""
        with _translated(what):
            try:
                return self._attempt(work, fresh=False)
            except _Stale:
                return self._attempt(work, fresh=True)

    def _attempt(self, work: Callable[[psycopg.Connection], Any], fresh: bool) -> Any:
        with self._pool.connection(fresh) as conn:
            try:
                return work(conn)
            except psycopg.OperationalError:
                if not fresh and conn.broken:
                    raise _Stale from None
                raise

    def _insert(self, job_id: str, data: bytes, row: dict[str, Any]) -> Job | None:
        def run(conn: psycopg.Connection) -> Any:
            with conn.transaction():
                inserted = conn.execute(self.QUERIES["insert_job"], row).fetchone()
                if inserted is None:  # the key is taken (the UNIQUE index waited for it)
                    return None
                conn.execute(self.QUERIES["put_file"], {"id": job_id, "name": self.INPUT,
                                                        "data": data})
                conn.execute(self.QUERIES["notify"], {"event": "queued"})
            return inserted

        inserted = self._call("new job", run)
        return None if inserted is None else _job(inserted)

    def _put_file(self, job_id: str, name: str, data: bytes) -> None:
        try:
            self._rows("put_file", id=job_id, name=name, data=data)
        except pg_errors.ForeignKeyViolation:  # the job was deleted meanwhile
            log.info("job %s: gone before its %s was stored", job_id, name)

    def succeed(self, job_id: str, result: bytes) -> Job | None:
        """As :meth:`JobStoreBase.succeed`: the record and the result in one transaction
        (the record's row stays locked to the commit; a job no longer this store's is
        left as it is, and no result is written)."""
        def run(conn: psycopg.Connection) -> Any:
            with conn.transaction():
                row = conn.execute(self.QUERIES["finish_job"], self._finish_params(
                    job_id, "succeeded", None)).fetchone()
                if row is not None:
                    conn.execute(self.QUERIES["put_file"], {"id": job_id,
                                                            "name": self.RESULT,
                                                            "data": result})
            return row

        row = self._call("result", run)
        return None if row is None else _job(row)

    def _get_file(self, job_id: str, name: str) -> bytes:
        row = self._call(name, lambda conn: conn.execute(
            self.QUERIES["get_file"], {"id": job_id, "name": name},
            binary=True).fetchone())  # bytes as they are, not as hex text
        if row is None:
            raise FileNotFoundError(f"job {job_id}: no {name}")
        return bytes(row["data"])

    def _drop_files(self, job_ids: list[str]) -> None:
        """Nothing to do: a record's files are deleted with it (ON DELETE CASCADE)."""

    def progress_path(self, job_id: str) -> Path:
        """A local file per running job (the runner removes it when the job ends)."""
        return self.data_dir / "progress" / f"{job_id}.json"

    def release(self, job_id: str, count_attempt: bool = True) -> Job | None:
        """As :meth:`JobStoreBase.release`, and wake the runners of every replica."""
        job = super().release(job_id, count_attempt)
        if job is not None:
            self._notify()
        return job

    def requeue_orphans(self) -> int:
        """As :meth:`JobStoreBase.requeue_orphans`, and wake the runners of every replica."""
        n = super().requeue_orphans()
        if n:
            self._notify()
        return n

    def cancel(self, job_id: str) -> Job | None:
        """As :meth:`JobStoreBase.cancel`; a running job's replica is told at once."""
        job = super().cancel(job_id)
        if job is not None and job.status == "running":
            self._notify(f"cancel {job_id}")
        return job

    def _notify(self, event: str = "queued") -> None:
        with contextlib.suppress(StoreBusy):  # lost: the runners' poll or tick finds it
            self._rows("notify", event=event)

    # -- wake-ups ---------------------------------------------------------------------
    def listen(self, callback: Callable[[str], None]) -> None:
        """Call ``callback(event)`` (from the listening thread) whenever any replica queues
        a job (``"queued"``) or flags a running one for cancellation (``"cancel <id>"``);
        the connection is made again after the database comes back."""
        self._listeners.append(callback)
        if self._listening is None:
            self._listening = threading.Thread(target=self._listen, name="jobs-listen",
                                               daemon=True)
            self._listening.start()

    def _tell(self, event: str) -> None:
        for callback in self._listeners:
            try:
                callback(event)
            except RuntimeError:  # its event loop has closed: the runner stopped
                pass

    def _listen(self) -> None:
        while not self._stop.is_set():
            try:
                with self._pool.connect() as conn:
                    conn.execute(f"LISTEN {CHANNEL}")
                    self._tell("queued")  # what was queued while it was away
                    while not self._stop.is_set():
                        for note in conn.notifies(timeout=0.5):
                            self._tell(note.payload)
            except psycopg.Error as exc:
                log.warning("job store: listening stopped (%s); trying again", exc)
                self._stop.wait(1.0)
