"""Faults of the job store: the data directory full at every write point (injected), SQLite
full (for real, by its page limit) and busy. A submission is refused (507
insufficient_storage, 503 store_busy with Retry-After); nothing accepted is lost or
corrupted, nothing refused is left behind."""

from __future__ import annotations

import errno
import os
import sqlite3
import tempfile
import time
import types
from pathlib import Path

import orjson
import pytest

import service.jobs as jobs_module
from service.errors import InsufficientStorage, StoreBusy
from service.jobs import JobStore, write_atomic
from tests.service.conftest import make_client
from tests.service.meshes import sheet
from tests.service.procs import until

JSON = {"Content-Type": "application/json"}
WRITE_POINTS = ("mkdir", "create", "write", "fsync", "rename", "sync_folder")


def _enospc(*_args, **_kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


class _FullFile:
    """A file object whose writes fail as on a full disk."""

    def __init__(self, fh):
        self._fh = fh

    def write(self, _data):
        _enospc()

    def __getattr__(self, name):
        return getattr(self._fh, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._fh.close()


def fill_disk(monkeypatch, point: str) -> None:
    """Make one write point of the job store's files fail with ENOSPC (only the store's
    own os/tempfile calls are replaced: the rest of the process writes as usual)."""
    real_fsync = os.fsync
    calls = {"fsync": 0}

    def fsync(fd):  # the first fsync is the file's, the second its folder's
        calls["fsync"] += 1
        if point == "fsync" or (point == "sync_folder" and calls["fsync"] % 2 == 0):
            _enospc()
        return real_fsync(fd)

    fake_os = types.SimpleNamespace(**{n: getattr(os, n) for n in dir(os)
                                       if not n.startswith("__")})
    fake_os.fsync = fsync
    fake_tempfile = types.SimpleNamespace(mkstemp=tempfile.mkstemp)
    if point == "write":
        fake_os.fdopen = lambda fd, mode: _FullFile(os.fdopen(fd, mode))
    elif point == "rename":
        fake_os.replace = _enospc
    elif point == "create":
        fake_tempfile.mkstemp = _enospc
    elif point == "mkdir":
        monkeypatch.setattr(Path, "mkdir", lambda self, *a, **k: _enospc())
    monkeypatch.setattr(jobs_module, "os", fake_os)
    monkeypatch.setattr(jobs_module, "tempfile", fake_tempfile)


def _stray(store: JobStore) -> list[str]:
    """Files in the data directory that belong to no job record."""
    ids = {row["id"] for row in store._db.execute("SELECT id FROM jobs")}
    folder = store.data_dir / "jobs"
    out = [p.name for p in folder.iterdir() if p.name not in ids] if folder.exists() else []
    out += [str(p) for p in store.data_dir.rglob("*.tmp")]
    return out


@pytest.mark.parametrize("point", WRITE_POINTS)
def test_full_disk_refuses_a_new_job_and_keeps_the_accepted_ones(tmp_path, monkeypatch,
                                                                point):
    store = JobStore(tmp_path)
    accepted, _ = store.create(b"accepted input", {"n": 1})
    running, _ = store.create(b"running input", {"n": 2})
    assert store.claim().id == accepted.id and store.claim().id == running.id
    with monkeypatch.context() as m:
        fill_disk(m, point)
        with pytest.raises(InsufficientStorage) as info:
            store.create(b"refused", {"n": 3})
        assert info.value.code == "insufficient_storage"
        with pytest.raises(InsufficientStorage):
            store.succeed(running.id, b"result that does not fit")
    assert _stray(store) == []
    assert {j["id"] for j in store._db.execute("SELECT id FROM jobs")} == {accepted.id,
                                                                           running.id}
    assert store.get(running.id).status == "running"  # still its runner's, not lost
    assert store.read_input(accepted.id) == b"accepted input"
    assert store.read_input(running.id) == b"running input"
    assert store.succeed(running.id, b"the result").status == "succeeded"  # space again
    assert store.read_result(running.id) == b"the result"
    store.close()


@pytest.mark.parametrize("point", ["write", "rename", "fsync"])
def test_write_atomic_leaves_the_old_file_or_none(tmp_path, monkeypatch, point):
    path = tmp_path / "a" / "result.bin"
    write_atomic(path, b"old")
    with monkeypatch.context() as m:
        fill_disk(m, point)
        with pytest.raises(InsufficientStorage):
            write_atomic(path, b"new, never seen half written")
        with pytest.raises(InsufficientStorage):
            write_atomic(tmp_path / "a" / "fresh.bin", b"never there")
    assert os.listdir(path.parent) == ["result.bin"] and path.read_bytes() == b"old"


def test_crash_between_write_and_rename_leaves_the_old_file(tmp_path, monkeypatch):
    """A process killed after the temporary file is written and synced but before the
    rename: the path holds the old bytes, whole; the temporary file is never the file."""
    path = tmp_path / "job" / "result.bin"
    write_atomic(path, b"old result")

    class Killed(BaseException):
        pass

    def dies(*_args):
        raise Killed

    seen = {}
    real_fsync = os.fsync

    def fsync(fd):
        real_fsync(fd)
        seen["synced"] = True

    fake_os = types.SimpleNamespace(**{n: getattr(os, n) for n in dir(os)
                                       if not n.startswith("__")})
    fake_os.fsync, fake_os.replace = fsync, dies
    monkeypatch.setattr(jobs_module, "os", fake_os)
    with pytest.raises(Killed):
        write_atomic(path, b"new result")
    assert seen["synced"]  # the new bytes were on disk before the rename was tried
    assert path.read_bytes() == b"old result"
    assert os.listdir(path.parent) == ["result.bin"]


def test_sqlite_full_refuses_the_job_and_leaves_no_input(tmp_path):
    """SQLite's own 'database or disk is full' (its page limit reached), not a mock."""
    store = JobStore(tmp_path)
    kept, _ = store.create(b"kept", {})
    pages = store._db.execute("PRAGMA page_count").fetchone()[0]
    store._db.execute(f"PRAGMA max_page_count = {pages}")
    refused = 0
    for i in range(50):  # each record carries 2 kB of parameters: the pages fill at once
        try:
            store.create(b"x", {"pad": "p" * 2048, "i": i})
        except InsufficientStorage as exc:
            assert "full" in exc.message
            refused += 1
    assert refused > 40
    assert _stray(store) == []
    assert store.claim().id == kept.id and store.read_input(kept.id) == b"kept"
    store.close()


def _body(k: int) -> bytes:
    vertices, faces = sheet(k)
    return orjson.dumps({"vertices": vertices, "faces": faces, "n_v": 24,
                         "relax_time_limit": "none"},  # the same result on every run
                        option=orjson.OPT_SERIALIZE_NUMPY)


def _state(c, job_id):
    return c.get(f"/v1/jobs/{job_id}").json()


def test_full_disk_through_the_app(tmp_path, monkeypatch):
    """Submissions are refused with 507 while the disk is full; a job that finished
    meanwhile keeps its result and stores it once there is room (run once: attempts 1),
    and its answer equals the synchronous one."""
    lease_s = 2.4  # a third of it between renewals: a busy machine cannot outrun it
    with make_client(data_dir=str(tmp_path), workers=1, lease_s=lease_s) as c:
        store = c.app.state.job_store
        body = _body(9)
        with monkeypatch.context() as m:
            fill_disk(m, "write")
            refused = c.post("/v1/jobs", content=body, headers=JSON)
            assert refused.status_code == 507, refused.text
            assert refused.json()["code"] == "insufficient_storage"
            assert refused.headers["content-type"] == "application/problem+json"
            upload = c.post("/v1/jobs/file", files={"file": ("m.off", b"OFF\n")})
            assert (upload.status_code, upload.json()["code"]) == (507,
                                                                  "insufficient_storage")
        job = c.post("/v1/jobs", content=body, headers=JSON).json()["id"]
        with monkeypatch.context() as m:
            fill_disk(m, "write")
            until(lambda: _state(c, job)["status"] == "running", 30, "job running")
            # the work takes milliseconds, but its result cannot be written: it waits,
            # running, its lease renewed (past its first lease it is not taken for an
            # orphan)
            started = store.get(job).started_at

            def running_past_its_first_lease() -> bool:
                state = _state(c, job)
                assert (state["status"], state["attempts"]) == ("running", 1)
                assert job in c.app.state.job_runner._running
                return time.time() > started + 1.5 * lease_s

            until(running_past_its_first_lease, 60, "a lease and a half")
        until(lambda: _state(c, job)["status"] == "succeeded", 30, "job stored")
        assert _state(c, job)["attempts"] == 1
        got = c.get(f"/v1/jobs/{job}/result").json()
        want = c.post("/v1/flatten", content=body, headers=JSON).json()
        got.pop("timings_ms"), want.pop("timings_ms")
        assert got == want
        assert _stray(store) == []


class _FullDatabase:
    """A SQLite connection whose writes fail with SQLITE_FULL."""

    def __init__(self, db):
        self._db = db

    def execute(self, sql, args=()):
        if sql.lstrip().split()[0].upper() in ("INSERT", "UPDATE", "DELETE"):
            exc = sqlite3.OperationalError("database or disk is full")
            exc.sqlite_errorcode = sqlite3.SQLITE_FULL
            raise exc
        return self._db.execute(sql, args)

    def __getattr__(self, name):
        return getattr(self._db, name)


def test_full_database_through_the_app(tmp_path):
    with make_client(data_dir=str(tmp_path), workers=1) as c:
        store = c.app.state.job_store
        done = c.post("/v1/jobs", content=_body(6), headers=JSON).json()["id"]
        until(lambda: _state(c, done)["status"] == "succeeded", 30, "job done")
        real = store._db.db
        store._db.db = _FullDatabase(real)
        try:
            r = c.post("/v1/jobs", content=_body(7), headers=JSON)
            assert (r.status_code, r.json()["code"]) == (507, "insufficient_storage")
            assert _state(c, done)["status"] == "succeeded"  # reading still works
            assert c.get(f"/v1/jobs/{done}/result").status_code == 200
        finally:
            store._db.db = real
        assert _stray(store) == []
        again = c.post("/v1/jobs", content=_body(7), headers=JSON).json()["id"]
        until(lambda: _state(c, again)["status"] == "succeeded", 30, "job after")


def test_busy_store_answers_503_with_retry_after(tmp_path):
    with make_client(data_dir=str(tmp_path), workers=1, retry_after_s=2) as c:
        store = c.app.state.job_store
        store._db.execute("PRAGMA busy_timeout = 200")
        done = c.post("/v1/jobs", content=_body(6), headers=JSON).json()["id"]
        until(lambda: _state(c, done)["status"] == "succeeded", 30, "job done")
        other = sqlite3.connect(tmp_path / "jobs.sqlite3", isolation_level=None)
        other.execute("BEGIN IMMEDIATE")  # another writer holds the lock
        try:
            r = c.post("/v1/jobs", content=_body(7), headers=JSON)
            assert (r.status_code, r.json()["code"]) == (503, "store_busy"), r.text
            assert r.headers["retry-after"] == "2"
            assert _state(c, done)["status"] == "succeeded"  # WAL: readers go on
        finally:
            other.execute("ROLLBACK")
            other.close()
        job = c.post("/v1/jobs", content=_body(7), headers=JSON).json()["id"]
        until(lambda: _state(c, job)["status"] == "succeeded", 30, "job after the lock")


def test_store_busy_is_translated(tmp_path):
    store = JobStore(tmp_path, busy_timeout_s=0.1)
    other = sqlite3.connect(tmp_path / "jobs.sqlite3", isolation_level=None)
    other.execute("BEGIN IMMEDIATE")
    try:
        with pytest.raises(StoreBusy):
            store.create(b"x", {})
        assert _stray(store) == []
    finally:
        other.execute("ROLLBACK")
        other.close()
        store.close()


@pytest.mark.parametrize("message, code, translated", [
    ("database is locked", None, StoreBusy),  # no error code (raised by hand): its words
    ("database is busy", sqlite3.SQLITE_BUSY, StoreBusy),
    ("database table is locked", sqlite3.SQLITE_LOCKED, StoreBusy),
    ("database or disk is full", sqlite3.SQLITE_FULL, InsufficientStorage),
    ("no such table: jobs", sqlite3.SQLITE_ERROR, None),  # anything else: unchanged
    ("no such column: x", None, None),
])
def test_storage_errors_by_code_or_words(message, code, translated):
    exc = sqlite3.OperationalError(message)
    if code is not None:
        exc.sqlite_errorcode = code
    with pytest.raises(translated or sqlite3.OperationalError) as info:
        with jobs_module.storage_errors("job record"):
            raise exc
    assert (info.value is exc) == (translated is None)
