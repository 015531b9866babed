"""Real processes for the jobs and Dask tests: a uvicorn service and a Dask cluster on
127.0.0.1, each in its own process group so that everything it started is killed with it
(even when a test fails)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

from tests.conftest import ROOT

STARTUP_S = 60.0
VENV_BIN = Path(sys.executable).parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def kill_group(process: subprocess.Popen, sig: int = signal.SIGKILL) -> None:
    """Send ``sig`` to the process group of ``process`` (its children too) and reap it."""
    try:
        os.killpg(process.pid, sig)
    except ProcessLookupError:
        pass
    try:
        process.wait(timeout=15)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait()


def until(condition, limit: float = 30.0, what: str = "condition") -> None:
    """Poll ``condition`` until true; fail after ``limit`` seconds (never hang)."""
    deadline = time.monotonic() + limit
    while not condition():
        assert time.monotonic() < deadline, f"{what} not reached in {limit} s"
        time.sleep(0.05)


class Service:
    """``uvicorn --factory service.app:create_app`` with ``FLATTEN_*`` settings; ready
    (``/readyz`` 200) when made, unless ``wait=False`` (then call :meth:`wait_ready`:
    several services start side by side)."""

    def __init__(self, log_level: str = "warning", wait: bool = True,
                 **settings: object) -> None:
        self.port = free_port()
        env = {**os.environ, **{f"FLATTEN_{k.upper()}": str(v) for k, v in settings.items()}}
        self.process = subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "--factory", "service.app:create_app",
             "--host", "127.0.0.1", "--port", str(self.port), "--log-level", log_level],
            cwd=ROOT, env=env, start_new_session=True,
            # uvicorn's access log goes to stdout: kept (with stderr) only when asked for
            **({"stdout": subprocess.DEVNULL, "stderr": subprocess.PIPE}
               if log_level == "warning" else
               {"stdout": subprocess.PIPE, "stderr": subprocess.STDOUT}))
        #: What the service printed (stderr; with stdout too below log level "warning").
        self.output = self.process.stderr or self.process.stdout
        self.url = f"http://127.0.0.1:{self.port}"
        self.client = httpx.Client(base_url=self.url, timeout=60.0)
        if wait:
            self.wait_ready()

    def wait_ready(self) -> None:
        """Poll ``/readyz`` until 200 (within :data:`STARTUP_S`); kill it if it fails."""
        try:
            deadline = time.monotonic() + STARTUP_S
            while True:
                if self.process.poll() is not None:
                    raise RuntimeError(f"service exited: {self.output.read().decode()}")
                try:
                    if self.client.get("/readyz").status_code == 200:
                        break
                except httpx.TransportError:
                    pass
                if time.monotonic() > deadline:
                    raise RuntimeError("service did not become ready")
                time.sleep(0.05)
        except BaseException:
            self.kill()
            raise

    def kill(self) -> None:
        """SIGKILL the service and everything it started (its pool, its fork server)."""
        self.client.close()
        kill_group(self.process)

    def stop(self) -> None:
        """SIGTERM (a clean shutdown), then make sure the whole group is gone."""
        self.client.close()
        try:
            os.killpg(self.process.pid, signal.SIGTERM)
            self.process.wait(timeout=15)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            pass
        kill_group(self.process)


def require_distributed():
    """The ``distributed`` module; skip without it, except under ``CI=true``, where the
    Dask tests must run (the ``distributed`` extra is installed there) and fail instead."""
    import importlib

    import pytest

    try:
        return importlib.import_module("distributed")
    except ImportError as exc:
        message = f"Dask's distributed is not installed ({exc}; the 'distributed' extra)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(message + "; under CI=true the Dask tests must run")
        pytest.skip(message, allow_module_level=True)


class DaskCluster:
    """``dask scheduler`` and ``workers`` ``dask worker`` processes (one thread each).

    ``port`` 0 lets the scheduler pick one; a fixed port lets :meth:`restart_scheduler`
    bring it back at the same address. ``memory_limit`` is each worker's ``--memory-limit``
    and ``environ`` extra environment of every process (Dask's ``DASK_*`` settings).
    """

    def __init__(self, folder: Path, workers: int = 2, port: int = 0,
                 memory_limit: str = "auto", environ: dict[str, str] | None = None) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.scheduler_file = folder / "scheduler.json"
        self.processes: list[subprocess.Popen] = []
        self.port, self.memory_limit, self.workers = port, memory_limit, workers
        self._common = {"cwd": ROOT, "stdout": subprocess.DEVNULL,
                        "stderr": subprocess.DEVNULL, "start_new_session": True,
                        "env": {**os.environ, **(environ or {})}}
        try:
            self._start_scheduler()
            self.start_workers()
            self.address = self._read_address()
        except BaseException:
            self.stop()
            raise

    def _start_scheduler(self) -> None:
        self.scheduler_file.unlink(missing_ok=True)
        self.scheduler = subprocess.Popen(
            [str(VENV_BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port",
             str(self.port), "--scheduler-file", str(self.scheduler_file), "--no-dashboard"],
            **self._common)
        self.processes.append(self.scheduler)
        until(self._read_address, STARTUP_S, "scheduler file")

    def start_workers(self) -> None:
        for _ in range(self.workers):
            self.processes.append(subprocess.Popen(
                [str(VENV_BIN / "dask"), "worker", "--scheduler-file",
                 str(self.scheduler_file), "--nthreads", "1", "--nworkers", "1",
                 "--no-dashboard", "--host", "127.0.0.1", "--memory-limit",
                 self.memory_limit], **self._common))

    def kill_scheduler(self) -> None:
        kill_group(self.scheduler)

    def restart_scheduler(self) -> None:
        """A new scheduler at the same address (``port`` must be fixed)."""
        assert self.port, "a scheduler on port 0 cannot come back at the same address"
        self._start_scheduler()

    def _read_address(self) -> str | None:
        try:
            return json.loads(self.scheduler_file.read_text())["address"]
        except (OSError, ValueError, KeyError):
            return None

    def stop(self) -> None:
        for process in reversed(self.processes):
            kill_group(process)


def refault_pages(nbytes: int = 64 << 20) -> int:
    """Page faults of allocating and touching ``nbytes`` again right after freeing them:
    about ``nbytes`` / page size when the allocator handed the block back to the system."""
    import resource

    import numpy as np

    block = np.ones(nbytes // 8)
    del block
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    block = np.ones(nbytes // 8)
    del block
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before


def own_rss() -> int:
    """This process's resident memory, bytes."""
    from service.executor import rss_bytes

    return rss_bytes(os.getpid())


def touch_pages(nbytes: int) -> int:
    """Page faults of allocating, touching and freeing ``nbytes`` once (about ``nbytes`` /
    page size when the heap did not hold those pages already)."""
    import resource

    import numpy as np

    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    block = np.ones(nbytes // 8)
    del block
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before


def heap_after_free(nbytes: int = 64 << 20) -> tuple[int, int]:
    """glibc's own account (``mallinfo2``) of a freed ``nbytes`` block: (bytes in mapped
    blocks while it was alive, free bytes the heap keeps after it is freed). glibc only."""
    import ctypes

    import numpy as np

    from service.executor import _libc  # the glibc the workers' settings go through

    class Mallinfo2(ctypes.Structure):
        _fields_ = [(name, ctypes.c_size_t) for name in
                    ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks",
                     "uordblks", "fordblks", "keepcost")]

    libc = _libc()
    libc.mallinfo2.restype = Mallinfo2
    block = np.ones(nbytes // 8)
    mapped = libc.mallinfo2().hblkhd
    del block
    return mapped, libc.mallinfo2().fordblks


def threads_after_factorising(side: int = 150) -> int:
    """Threads of this process after a sparse Cholesky of a ``side`` x ``side`` grid
    Laplacian (scikit-sparse's CHOLMOD when installed: its OpenMP and OpenBLAS threads,
    else whichever backend ``auto`` picks; numpy's OpenBLAS threads either way)."""
    import numpy as np
    import scipy.sparse as sp

    from flatten_core import solve

    path = sp.diags([-np.ones(side - 1), 2.0 * np.ones(side), -np.ones(side - 1)], [-1, 0, 1])
    lap = sp.kronsum(path, path, format="csc") + sp.identity(side * side, format="csc")
    backend = "sksparse" if "sksparse" in solve.available_backends() else "auto"
    solve.Factorization(lap, symmetric=True, backend=backend).solve(np.ones(side * side))
    return len(os.listdir("/proc/self/task"))


def grow_memory(step_mb: int, total_mb: int) -> int:
    """Allocate and touch ``total_mb`` MB in blocks of ``step_mb`` (a call whose memory
    grows as it runs, as a flattening's does); returns the MB it held at the end."""
    import numpy as np

    blocks = [np.ones(step_mb << 17) for _ in range(total_mb // step_mb)]  # 8-byte floats
    return sum(b.nbytes for b in blocks) >> 20


_KEPT: list = []


def leak_memory(mb: int) -> int:
    """Keep ``mb`` MB more, touched, for good (a library that never frees); returns the
    process id."""
    import numpy as np

    _KEPT.append(np.ones(mb << 17))
    return os.getpid()
