"""Where flattening runs: one small interface, and a pool of local worker processes.

:class:`Executor` is all the routes know: ``await run(fn, *args, timeout=...)`` runs a
picklable module-level function away from the event loop and returns its (picklable)
result, re-raising a :class:`~flatten_core.errors.FlattenError` the function raised. It
raises :class:`~service.errors.Overloaded` at once when running + queued jobs reach the
admission bound (:class:`~service.errors.NoWorkers` when no worker can be started),
:class:`~service.errors.ComputeTimeout` when the call overruns (the work is stopped), and
:class:`~service.errors.WorkerCrashed` when the process running it died.
Cancelling the task that awaits ``run`` stops the work: the local pool kills the worker
running it and starts a fresh one. :class:`DaskExecutor` sends the same calls to a Dask
distributed cluster; :func:`make_executor` picks it when ``FLATTEN_DASK_SCHEDULER`` is set.

:class:`LocalProcessExecutor` keeps its own processes rather than a
``concurrent.futures.ProcessPoolExecutor``, which can neither stop one stuck task nor
survive a killed worker (it breaks the whole pool). Each worker has a pipe; a job is sent
to an idle worker and a thread waits on the pipe and on the process's sentinel, so a
timeout kills that one worker and a death is seen at once; either way a fresh worker takes
its place before the next job. The same thread watches the busy worker's resident memory:
past the pool's ceiling (``FLATTEN_WORKER_MEMORY_MB``) the worker is killed and replaced,
and the call fails with 413 ``mesh_too_large``, as does one whose worker ran out of memory
(a ``MemoryError``). The pool keeps ``small_workers`` processes beyond ``workers`` for
calls marked ``small`` (the small-mesh lane): the others hold at most ``workers``
processes at once, so a small call never waits behind heavy ones.
"""

from __future__ import annotations

import abc
import asyncio
import contextlib
import ctypes
import ctypes.util
import functools
import gc
import logging
import multiprocessing as mp
import os
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any

from flatten_core.errors import FlattenError, MeshTooLarge

from .errors import (
    ComputeTimeout,
    InternalError,
    NoWorkers,
    Overloaded,
    WorkerCrashed,
    error_from_parts,
)
from .settings import Settings

__all__ = ["ExecutorStats", "Executor", "LocalProcessExecutor", "DaskExecutor",
           "make_executor", "memory_exceeded", "rss_bytes", "freeze_heap"]

log = logging.getLogger("service.executor")


@dataclass(frozen=True)
class ExecutorStats:
    """A snapshot of a pool: sizes and the jobs in it."""

    workers: int
    alive: int
    running: int
    queued: int
    max_jobs: int


class Executor(abc.ABC):
    """Runs picklable calls off the event loop, with admission control and a time limit."""

    @abc.abstractmethod
    async def start(self) -> None:
        """Bring the workers up (called once, from the app's lifespan)."""

    @abc.abstractmethod
    async def close(self) -> None:
        """Stop the workers; pending calls fail."""

    @abc.abstractmethod
    async def run(self, fn: Callable[..., Any], *args: Any, timeout: float,
                  small: bool = False) -> Any:
        """``fn(*args)`` in a worker, within ``timeout`` seconds; ``small`` asks for the
        small-mesh lane (a call known to be light: it may use a worker heavy calls leave
        free).

        Raises
        ------
        Overloaded
            Running + queued jobs are at the bound (raised before any waiting).
        NoWorkers
            No worker is alive and none can be started.
        ComputeTimeout
            The call did not finish in time; it was stopped.
        WorkerCrashed
            The worker died while running it.
        FlattenError
            Whatever ``fn`` raised on purpose, rebuilt from its code.
        InternalError
            ``fn`` failed unexpectedly (the worker's traceback is logged).
        """

    @abc.abstractmethod
    def stats(self) -> ExecutorStats:
        """Current sizes, for /readyz and /metrics."""

    def capacity(self) -> int:
        """Calls that can run at once (the job runner claims up to this many jobs)."""
        return max(1, self.stats().workers)

    def ready(self) -> bool:
        """Whether a new job would be admitted and has a live worker to run on."""
        s = self.stats()
        return s.alive > 0 and s.running + s.queued < s.max_jobs


#: glibc malloc settings of a worker process (bytes): blocks up to this size come from the
#: heap rather than fresh mappings, and up to this much freed memory stays in it. A
#: flattening frees and reallocates many 16-48 MB temporaries; fresh pages cost page
#: faults that take about as long as the arithmetic (docs/performance.md, its row
#: "default malloc").
MALLOC_KEEP_BYTES = 1 << 30
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD, _M_ARENA_MAX = -1, -3, -8  # mallopt (malloc.h)


@functools.cache
def _libc() -> Any:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.mallopt, libc.malloc_trim  # noqa: B018 - glibc only (not musl, not macOS)
    except (OSError, AttributeError):
        return None
    return libc


def tune_allocator() -> bool:
    """Keep freed memory for reuse inside one call (:data:`MALLOC_KEEP_BYTES`), in one
    arena (validation's helper thread would otherwise get a fresh arena of its own, whose
    pages fault in every call); glibc only.

    Returns whether the settings took (False elsewhere: the defaults stay).
    """
    libc = _libc()
    settings = {_M_MMAP_THRESHOLD: MALLOC_KEEP_BYTES, _M_TRIM_THRESHOLD: MALLOC_KEEP_BYTES,
                _M_ARENA_MAX: 1}
    return libc is not None and all(libc.mallopt(p, value) == 1
                                    for p, value in settings.items())


def release_memory() -> None:
    """Give the heap's free pages back to the system (glibc malloc_trim)."""
    libc = _libc()
    if libc is not None:
        libc.malloc_trim(0)


#: After a call a worker gives its free heap back only when its resident memory is this
#: much above its idle baseline (the first call's, trimmed): an idle worker does not keep
#: a large mesh's peak, while the pages of a small one stay for the next call, which
#: would otherwise fault every one of them in again (docs/release_speed.md).
TRIM_ABOVE_BYTES = 64 << 20


def settle_memory(baseline: int | None, above: int = TRIM_ABOVE_BYTES) -> int | None:
    """Between two calls: :func:`release_memory` unless the resident memory is within
    ``above`` bytes of ``baseline`` (bytes; None: always). Returns the resident memory
    then (None where /proc is not available)."""
    rss = rss_bytes(os.getpid())
    if baseline is None or rss is None or rss - baseline > above:
        release_memory()
        rss = rss_bytes(os.getpid())
    return rss


#: Seconds between two looks at a busy worker's resident memory (``/proc/<pid>/statm``,
#: some microseconds each). Pages are touched at a few GB/s at most, so a worker passes its
#: ceiling by tens of MB at most before it is stopped.
MEMORY_POLL_S = 0.02
_PAGE_BYTES = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def rss_bytes(pid: int) -> int | None:
    """Resident memory of process ``pid``, bytes (None where /proc is not available)."""
    try:
        with open(f"/proc/{pid}/statm", "rb") as fh:
            return int(fh.read().split()[1]) * _PAGE_BYTES
    except (OSError, ValueError, IndexError):
        return None


def memory_exceeded(limit_bytes: int | None, setting: str) -> MeshTooLarge:
    """The 413 of a request that needed more memory than a worker may use."""
    limit = "the memory" if limit_bytes is None else f"the {limit_bytes >> 20} MB"
    return MeshTooLarge(
        f"The request needed more than {limit} a worker may use ({setting}); it was "
        "stopped and its worker replaced. Send a smaller mesh (about 1.4 GB per million "
        "faces) or ask the operator for more memory per worker.",
        memory_limit_mb=None if limit_bytes is None else limit_bytes >> 20)


def worker_environ(threads: int) -> dict[str, str]:
    """Environment a worker process starts with: ``threads`` threads for each numeric
    library (OpenMP, OpenBLAS, MKL), read when the library loads.

    ``OMP_THREAD_LIMIT`` is the one that matters most: CHOLMOD's supernodal loops ask
    OpenMP for 4 threads whatever ``OMP_NUM_THREADS`` says (a ``num_threads`` clause
    compiled into SuiteSparse), so on 2 cores 4 OpenMP and 2 OpenBLAS threads fought
    over every supernode (docs/deployment.md, "Threads"; measured in commit f15f765).
    """
    n = str(threads)
    return {"OMP_THREAD_LIMIT": n, "OMP_NUM_THREADS": n, "OPENBLAS_NUM_THREADS": n,
            "MKL_NUM_THREADS": n}


_ENVIRON_LOCK = threading.Lock()


@contextlib.contextmanager
def _environ(updates: dict[str, str]) -> Iterator[None]:
    """``os.environ`` with ``updates`` for the duration (a child started meanwhile, or
    the fork server it is the first to need, inherits them); restored after."""
    with _ENVIRON_LOCK:
        saved = {key: os.environ.get(key) for key in updates}
        os.environ.update(updates)
        try:
            yield
        finally:
            for key, value in saved.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value


def freeze_heap(collect: bool = True) -> None:
    """Move every object alive now (the imports: numpy, scipy, numba's compiled kernels,
    FastAPI) out of the cyclic garbage collector's reach (``gc.freeze``), after one
    collection (``collect``) so that no garbage is kept for good.

    A full collection walks every tracked object: with these libraries loaded it took longer
    than a small mesh's whole call, and it fell on an unlucky request every hundred or so
    (the single client's p99, docs/deployment.md). Frozen, a full collection walks only what
    the requests since left behind; the frozen objects live as long as the process anyway.
    """
    if collect:
        gc.collect()
    gc.freeze()


#: What a worker sends once its warm-up is done.
_READY = ("ready", None)
#: Seconds a new worker may take to warm up (imports, compiled kernels) before it counts
#: as dead.
WARM_UP_LIMIT_S = 300.0
#: A worker retires (exits between calls; the pool starts a fresh one) once its idle RSS
#: is this much above what it was after its first call: native memory some libraries never
#: give back (the CHOLMOD wheel loses about 8 bytes per unknown per factorisation,
#: docs/reliability.md) does not pile up in a long-lived worker.
RETIRE_GROWTH_BYTES = 128 << 20


def _worker_main(conn: Connection, initializer: Callable[[], None] | None,
                 retire_growth: int | None = RETIRE_GROWTH_BYTES) -> None:
    """A worker's loop: receive ``(fn, args)``, send back ``(status, payload)``; retire
    past ``retire_growth`` bytes of idle RSS growth (None: never)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when workers stop
    tune_allocator()
    if initializer is not None:
        try:
            initializer()
        except Exception:  # noqa: BLE001 - a failed warm-up only costs the first job time
            log.exception("worker initializer failed")
    freeze_heap()
    try:
        conn.send(_READY)  # the parent starts a job's clock only now
    except (BrokenPipeError, OSError):
        return
    baseline: int | None = None  # idle RSS after the first call
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        fn, args = msg
        try:
            out: tuple[str, Any] = ("ok", fn(*args))
        except FlattenError as exc:
            out = ("error", (exc.code, exc.message, dict(exc.details)))
        except MemoryError:  # the parent answers 413 and replaces this worker
            out = ("memory", None)
        except Exception:  # noqa: BLE001 - reported to the parent, which logs it
            out = ("exception", traceback.format_exc())
        try:
            conn.send(out)
        except (BrokenPipeError, OSError):
            return
        except Exception:  # noqa: BLE001 - e.g. an unpicklable result
            conn.send(("exception", traceback.format_exc()))
        del msg, fn, args, out
        # (below the retirement's growth, so that a kept heap alone never retires it)
        rss = settle_memory(baseline, TRIM_ABOVE_BYTES if retire_growth is None
                            else min(TRIM_ABOVE_BYTES, retire_growth // 2))
        baseline = rss if baseline is None else baseline
        if rss is not None and retire_growth is not None:
            if rss - baseline > retire_growth:  # the pool replaces it (see _call)
                with contextlib.suppress(BrokenPipeError, OSError):
                    conn.send(("retire", None))
                return


class _Worker:
    def __init__(self, ctx: Any, initializer: Callable[[], None] | None,
                 environ: dict[str, str], retire_growth: int | None = RETIRE_GROWTH_BYTES
                 ) -> None:
        self.conn, child = ctx.Pipe(duplex=True)
        self.ready = False  # its warm-up is done (it sent _READY)
        self.process = ctx.Process(target=_worker_main,
                                   args=(child, initializer, retire_growth), daemon=True,
                                   name="flatten-worker")
        with _environ(environ):
            self.process.start()
        child.close()

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()
        self.process.join(timeout=5)
        self.conn.close()

    def stop(self) -> None:
        """End the worker: asked to exit when idle; killed at once while it still warms
        up (it holds no job, and would read the request only once warm)."""
        try:
            warming = not self.ready and not self.conn.poll(0)
        except (EOFError, OSError):
            warming = False
        if warming:
            self.kill()
            return
        try:
            self.conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        self.process.join(timeout=2)
        self.kill()


class LocalProcessExecutor(Executor):
    """A fixed number of local worker processes, each replaced when it dies or overruns.

    The idle workers are a stack: a call goes to the worker that finished last, whose
    caches still hold the library's code and data, so calls one after another (one client)
    stay on one warm worker rather than going round the pool, each to a worker whose
    caches the others' calls have since taken. Busy, every worker is used alike.

    Parameters
    ----------
    workers : int
        Processes to keep alive.
    max_jobs : int
        Admission bound on running + queued jobs.
    start_method : {"forkserver", "spawn"}
        ``forkserver`` forks workers from a server that has imported ``preload`` once, so a
        replacement starts in milliseconds.
    preload : sequence of str
        Modules the fork server imports.
    initializer : callable, optional
        Picklable function each new worker runs once before taking jobs (a warm-up).
    threads : int
        Threads of each worker's numeric libraries (:func:`worker_environ`). With
        ``forkserver`` they are read once, when the first worker starts the fork server
        (one per process, shared by every pool in it).
    memory_bytes : int, optional
        Ceiling of each worker's resident memory while it runs a call; None = none.
    retire_growth_bytes : int, optional
        A worker whose idle RSS grew this much since its first call retires and is
        replaced (:data:`RETIRE_GROWTH_BYTES`); None = never.
    small_workers : int
        Processes kept beyond ``workers`` for the small-mesh lane. Every process takes
        any call, but calls not marked ``small`` hold at most ``workers`` of them at
        once (a semaphore), so ``small_workers`` processes are always free of them: a
        small call waits only for other small calls, never behind heavy ones.
    """

    def __init__(self, workers: int, max_jobs: int, start_method: str = "forkserver",
                 preload: Sequence[str] = ("service.work",),
                 initializer: Callable[[], None] | None = None, threads: int = 1,
                 memory_bytes: int | None = None,
                 retire_growth_bytes: int | None = RETIRE_GROWTH_BYTES,
                 small_workers: int = 0) -> None:
        self.memory_bytes = memory_bytes
        self.small_workers = small_workers
        self.size = workers + small_workers  # processes kept alive
        self._retire = retire_growth_bytes
        self._initializer = initializer
        self._environ = worker_environ(threads)
        self.workers = workers
        self.max_jobs = max_jobs
        self._ctx = mp.get_context(start_method)
        if start_method == "forkserver":
            self._ctx.set_forkserver_preload(list(preload))
        self._idle: asyncio.Queue[_Worker | None] | None = None
        self._main: asyncio.Semaphore | None = None  # calls not marked small
        self._tasks: set[asyncio.Task] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._threads: ThreadPoolExecutor | None = None
        self._all: set[_Worker] = set()
        self._lock = threading.Lock()
        self._topping = asyncio.Lock()
        self._queued = 0
        self._running = 0
        self._closed = False

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        # a stack: a call takes the worker that answered last (see the class docstring)
        self._idle = asyncio.LifoQueue()
        self._main = asyncio.Semaphore(self.workers)
        self._threads = ThreadPoolExecutor(max_workers=self.size + 1,
                                           thread_name_prefix="flatten-pool")
        fresh = await self._loop.run_in_executor(
            self._threads, lambda: [self._new_worker() for _ in range(self.size)])
        for worker in fresh:
            self._idle.put_nowait(worker)

    async def close(self) -> None:
        self._closed = True
        with self._lock:
            workers = list(self._all)
            self._all.clear()
        if self._loop is not None and self._threads is not None:
            await self._loop.run_in_executor(
                self._threads, lambda: [w.stop() for w in workers])
            self._threads.shutdown(wait=False, cancel_futures=True)

    def _new_worker(self) -> _Worker:
        worker = _Worker(self._ctx, self._initializer, self._environ, self._retire)
        with self._lock:
            self._all.add(worker)
        return worker

    def _replace(self, worker: _Worker) -> _Worker | None:
        """Kill ``worker`` and start its successor (None if that fails, or when closed)."""
        worker.kill()
        fresh = None
        if not self._closed:
            try:
                fresh = _Worker(self._ctx, self._initializer, self._environ, self._retire)
            except Exception:  # noqa: BLE001 - the pool shrinks; run() tops it up again
                log.exception("could not start a replacement worker")
        with self._lock:  # swap in one step, so the pool never looks short meanwhile
            self._all.discard(worker)
            if fresh is not None:
                self._all.add(fresh)
        return fresh

    async def _top_up(self) -> None:
        """Start the workers the pool lacks (after failed replacements)."""
        assert self._loop is not None and self._idle is not None
        async with self._topping:
            while len(self._all) < self.size and not self._closed:
                try:
                    worker = await self._loop.run_in_executor(self._threads, self._new_worker)
                except Exception:  # noqa: BLE001 - reported as no_workers if none is left
                    log.exception("could not start a worker")
                    return
                self._idle.put_nowait(worker)

    def stats(self) -> ExecutorStats:
        with self._lock:
            alive = sum(1 for w in self._all if w.process.is_alive())
        return ExecutorStats(workers=self.size, alive=alive, running=self._running,
                             queued=self._queued, max_jobs=self.max_jobs)

    def capacity(self) -> int:
        """Calls not marked small that can run at once (the small lane is not the job
        runner's)."""
        return self.workers

    def _give_back(self, worker: _Worker | None) -> None:
        self._running -= 1
        if self._idle is None or self._closed:
            return
        if worker is not None:
            self._idle.put_nowait(worker)
        else:  # lost, and not replaced: recover now, not at the next admission
            task = asyncio.ensure_future(self._recover())
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)

    async def _recover(self) -> None:
        """Top the pool up; if no worker at all can start, fail the waiting jobs now."""
        assert self._idle is not None
        await self._top_up()
        if not self._all:
            for _ in range(self._queued):
                self._idle.put_nowait(None)  # each waiter raises NoWorkers

    def _call(self, slot: list[_Worker], fn: Callable[..., Any], args: tuple,
              timeout: float) -> tuple[str, Any]:
        """In a pool thread: run one job on ``slot[0]``; always hands a worker back.

        ``slot[0]`` is the worker running the job (a replacement, if the one handed in had
        died while idle), so that :meth:`run` can kill it when the job is cancelled.
        """
        worker = slot[0]
        keep: _Worker | None = worker
        try:
            while True:  # once more only after a worker retired before taking the job
                if not worker.process.is_alive():  # died (or retired) while idle
                    keep = worker = self._replace(worker) or worker
                    slot[0] = worker
                if not worker.ready:  # a job's time starts when the worker can take it
                    up = wait([worker.conn, worker.process.sentinel], WARM_UP_LIMIT_S)
                    if worker.conn in up:
                        try:
                            worker.ready = worker.conn.recv() == _READY
                        except (EOFError, OSError):
                            pass
                    if not worker.ready:
                        worker.process.join(timeout=5)
                        code = worker.process.exitcode
                        keep = self._replace(worker)
                        return "crashed", code
                deadline = time.monotonic() + timeout
                try:
                    worker.conn.send((fn, args))
                except (BrokenPipeError, OSError):  # ended as the job came: a "retire"?
                    ready = [worker.conn]
                else:
                    ready = self._wait(worker, deadline)
                if ready is None:  # past the memory ceiling
                    keep = self._replace(worker)
                    return "memory", None
                if worker.conn in ready:
                    try:
                        out = worker.conn.recv()
                    except (EOFError, OSError):  # the pipe closed: the process is ending
                        pass
                    else:
                        if out[0] == "retire":  # it left before taking this job
                            keep = fresh = self._replace(worker)
                            if fresh is None:
                                return "crashed", None
                            worker = slot[0] = fresh
                            continue
                        if out[0] == "memory":  # its heap is at the limit: start afresh
                            keep = self._replace(worker)
                        return out
                if ready:  # the process ended (its sentinel, or its pipe closed)
                    worker.process.join(timeout=5)
                    code = worker.process.exitcode
                    keep = self._replace(worker)
                    return "crashed", code
                keep = self._replace(worker)
                return "timeout", None
        finally:
            assert self._loop is not None
            self._loop.call_soon_threadsafe(self._give_back, keep)

    def _wait(self, worker: _Worker, deadline: float) -> list[Any] | None:
        """Wait for ``worker``'s answer or death until ``deadline``, looking at its
        resident memory every :data:`MEMORY_POLL_S`; None when it passed the ceiling."""
        watched = [worker.conn, worker.process.sentinel]
        if self.memory_bytes is None:
            return wait(watched, max(0.0, deadline - time.monotonic()))
        while True:
            left = deadline - time.monotonic()
            ready = wait(watched, max(0.0, min(MEMORY_POLL_S, left)))
            if ready or left <= MEMORY_POLL_S:
                return ready
            rss = rss_bytes(worker.process.pid)
            if rss is not None and rss > self.memory_bytes:
                log.warning("worker %s passed its %d MB memory ceiling (%d MB); stopped",
                            worker.process.pid, self.memory_bytes >> 20, rss >> 20)
                return None

    async def run(self, fn: Callable[..., Any], *args: Any, timeout: float,
                  small: bool = False) -> Any:
        if (self._idle is None or self._loop is None or self._threads is None
                or self._main is None):
            raise InternalError("The worker pool is not started.")
        if self._running + self._queued >= self.max_jobs:
            raise Overloaded(
                f"All {self.max_jobs} job slots are taken (running and queued); "
                "retry shortly.", max_jobs=self.max_jobs)
        no_workers = NoWorkers("No worker process could be started (the error is logged); "
                               "retry later.")
        if len(self._all) < self.size:
            await self._top_up()
            if not self._all:
                raise no_workers
        main = None if small else self._main
        self._queued += 1
        try:
            if main is not None:
                await main.acquire()
            try:
                worker = await self._idle.get()
            except BaseException:
                if main is not None:
                    main.release()
                raise
        finally:
            self._queued -= 1
        try:
            if worker is None:
                raise no_workers
            return await self._run_on(worker, fn, args, timeout)
        finally:
            if main is not None:
                main.release()

    async def _run_on(self, worker: _Worker, fn: Callable[..., Any], args: tuple,
                      timeout: float) -> Any:
        """The call on ``worker`` (taken from the idle queue), its outcome as
        :meth:`run` documents it."""
        assert self._loop is not None
        self._running += 1
        slot = [worker]
        future = self._loop.run_in_executor(self._threads, self._call, slot, fn, args,
                                            timeout)
        try:
            status, payload = await asyncio.shield(future)
        except asyncio.CancelledError:  # the caller gave up: stop the work, free the slot
            slot[0].process.kill()
            await asyncio.wait([future])  # the thread sees the death and replaces it
            raise
        if status == "ok":
            return payload
        if status == "error":
            raise error_from_parts(*payload)
        if status == "memory":
            raise memory_exceeded(self.memory_bytes, "FLATTEN_WORKER_MEMORY_MB")
        if status == "timeout":
            raise ComputeTimeout(
                f"The work took longer than the {timeout:g} s limit and was stopped "
                "(FLATTEN_COMPUTE_TIMEOUT_S); send a smaller mesh or ask the operator "
                "for a longer limit.", limit_s=timeout)
        if status == "crashed":
            raise WorkerCrashed(
                "The worker process running this request died (killed, or out of "
                "memory); it was replaced and the service goes on. Retrying may work; "
                "a mesh that kills workers repeatedly is too large for them.",
                exitcode=payload)
        log.error("worker raised unexpectedly:\n%s", payload)
        raise InternalError("The flattening failed unexpectedly; the error was logged.")


def _guarded(fn: Callable[..., Any], *args: Any) -> tuple[str, Any]:
    """Run ``fn`` on a Dask worker; a deliberate FlattenError, or a MemoryError, comes back
    as a value, so Dask never retries a request whose data is at fault (only lost workers
    are retried). Once the scheduler releases the task (its client gave up on it, or
    died: a replica killed mid-job), the flattening stops at its next progress report
    (:func:`service.work.stop_when`) with ``("released", None)``, the answer nobody reads,
    and its worker's thread takes the next task instead of finishing work for no one."""
    from distributed import get_worker
    from distributed.worker import thread_state

    from .work import WorkReleased, stop_when

    worker, key = get_worker(), thread_state.key

    def released() -> bool:
        # the worker's own record of this task: "cancelled" once the scheduler told it to
        # forget the key (a plain dict look-up, from this thread, every release iteration)
        task = worker.state.tasks.get(key)
        return task is None or task.state == "cancelled"

    try:
        with stop_when(released):
            return "ok", fn(*args)
    except WorkReleased:
        return "released", None
    except FlattenError as exc:
        return "error", (exc.code, exc.message, dict(exc.details))
    except MemoryError:
        return "memory", worker.memory_manager.memory_limit


class DaskExecutor(Executor):
    """Work sent to an existing Dask distributed cluster (``FLATTEN_DASK_SCHEDULER``).

    Several service replicas may share one cluster: each is a client of the scheduler.
    The scheduler re-runs the task of a worker that dies mid-job on another worker (up to
    its ``distributed.scheduler.allowed-failures``, 3 by default), so a lost worker costs
    no request; past that the request fails with ``worker_crashed``, or with 413
    ``mesh_too_large`` when the last worker was restarted by its nanny for passing its
    memory limit (``--memory-limit``: the nanny's ``worker-restart-memory`` event), as when
    the task itself runs out of memory. A task that overruns the time limit, or whose
    caller is cancelled or gone (a replica that died with its client), is released by the
    scheduler; Dask cannot stop a running Python call, so the task stops itself at its
    next release iteration (:func:`_guarded`) and the worker drops it. While the scheduler is
    unreachable, calls fail at once with 503 ``no_workers`` (those in flight too); the
    client reconnects in the background, every second, until it is back.

    Parameters
    ----------
    address : str
        Scheduler address, ``tcp://host:port``.
    max_jobs : int
        Admission bound on this service's calls in the cluster (running + queued).
    connect_timeout_s : float
        How long :meth:`start` waits for the scheduler, and how long a lost connection
        is retried before the client is replaced by a fresh one.
    """

    #: Seconds between two looks at the connection to the scheduler.
    WATCH_S = 1.0

    def __init__(self, address: str, max_jobs: int, connect_timeout_s: float = 30.0) -> None:
        self.address = address
        self.max_jobs = max_jobs
        self.connect_timeout_s = connect_timeout_s
        self._client: Any = None
        self._in_flight = 0
        self._watch: asyncio.Task | None = None

    async def start(self) -> None:
        self._client = await self._connect(self.connect_timeout_s)
        self._watch = asyncio.create_task(self._keep_connected(), name="dask-watch")

    async def _connect(self, timeout: float) -> Any:
        from distributed import Client

        return await Client(self.address, asynchronous=True, name="flatten-service",
                            timeout=timeout)

    async def _keep_connected(self) -> None:
        """Replace a client that gave up reconnecting (the scheduler was away longer than
        its timeout) by a fresh one as soon as the scheduler answers again."""
        while True:
            await asyncio.sleep(self.WATCH_S)
            if self._client is not None and self._client.status in ("running", "connecting"):
                continue
            try:
                fresh = await self._connect(min(self.connect_timeout_s, 5.0))
            except (OSError, asyncio.TimeoutError):
                continue
            old, self._client = self._client, fresh
            if old is not None:
                with contextlib.suppress(Exception):
                    await old.close()
            log.warning("reconnected to the Dask scheduler at %s", self.address)

    async def close(self) -> None:
        if self._watch is not None:
            self._watch.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._watch
        if self._client is not None:
            await self._client.close()
            self._client = None

    def _connected(self) -> bool:
        return self._client is not None and self._client.status == "running"

    def _totals(self) -> tuple[int, int]:
        """``(workers, threads)`` of the cluster, from the client's copy of the scheduler's
        identity (refreshed every few seconds; an asynchronous client keeps only totals)."""
        if not self._connected():
            return 0, 0
        info = self._client.scheduler_info()
        workers = info.get("workers") or {}
        n = int(info.get("n_workers", len(workers)))
        threads = int(info.get("total_threads", sum(int(w.get("nthreads", 1))
                                                    for w in workers.values())))
        return n, threads

    def stats(self) -> ExecutorStats:
        workers, _ = self._totals()
        return ExecutorStats(workers=workers, alive=workers, running=self._in_flight,
                             queued=0, max_jobs=self.max_jobs)

    def capacity(self) -> int:
        """Threads of the cluster's workers (all replicas share them)."""
        return max(1, self._totals()[1])

    def _unreachable(self) -> NoWorkers:
        return NoWorkers(f"The Dask scheduler at {self.address} is unreachable; retry "
                         "later.")

    async def _restarted_for_memory(self, address: str, since: float) -> bool:
        """Whether the nanny of the worker at ``address`` restarted it for passing its
        memory limit after ``since`` (Unix seconds)."""
        try:
            events = await self._client.get_events("worker-restart-memory")
        except Exception:  # noqa: BLE001 - no answer: the death stays unexplained
            return False
        return any(t >= since and msg.get("worker") == address for t, msg in events)

    async def run(self, fn: Callable[..., Any], *args: Any, timeout: float,
                  small: bool = False) -> Any:
        from distributed import KilledWorker
        from distributed.client import FutureCancelledError

        if self._client is None:
            raise InternalError("The Dask client is not started.")
        if self._in_flight >= self.max_jobs:
            raise Overloaded(f"All {self.max_jobs} job slots are taken; retry shortly.",
                             max_jobs=self.max_jobs)
        if not self._connected():
            raise self._unreachable()
        if not self._totals()[0]:
            raise NoWorkers(f"The Dask cluster at {self.address} has no workers; retry "
                            "later.")
        self._in_flight += 1
        submitted = time.time()
        # a small call goes before queued heavy ones (Dask runs higher priorities first;
        # it does not stop a running task, so the cluster has no reserved lane)
        future = self._client.submit(_guarded, fn, *args, pure=False,
                                     priority=1 if small else 0)
        try:
            status, payload = await asyncio.wait_for(future, timeout)
        except asyncio.TimeoutError:
            await future.cancel()
            raise ComputeTimeout(
                f"The work took longer than the {timeout:g} s limit and was released "
                "(FLATTEN_COMPUTE_TIMEOUT_S).", limit_s=timeout) from None
        except asyncio.CancelledError:
            await future.cancel()
            raise
        except FutureCancelledError:  # the scheduler went away with the task
            raise self._unreachable() from None
        except KilledWorker as exc:
            last = exc.last_worker
            if await self._restarted_for_memory(last.address, submitted):
                raise memory_exceeded(last.memory_limit or None,
                                      "the Dask workers' --memory-limit") from None
            raise WorkerCrashed(
                "Every Dask worker that tried this request died (killed, or out of "
                "memory); the cluster goes on. A mesh that kills workers repeatedly is too "
                f"large for them ({exc}).") from None
        except Exception:  # noqa: BLE001 - anything else is a bug on the worker side
            if not self._connected():
                raise self._unreachable() from None
            log.exception("the Dask task failed unexpectedly")
            raise InternalError("The flattening failed unexpectedly; the error was "
                                "logged.") from None
        finally:
            self._in_flight -= 1
        if status == "error":
            raise error_from_parts(*payload)
        if status == "memory":
            raise memory_exceeded(payload or None, "the Dask workers' --memory-limit")
        if status == "released":  # released, then asked for again (its key resumed)
            raise WorkerCrashed("The Dask cluster released this request's task before it "
                                "ended; retrying may work.")
        return payload


def make_executor(settings: Settings) -> Executor:
    """The Dask executor when ``settings.dask_scheduler`` is set, else the local pool."""
    if settings.dask_scheduler:
        return DaskExecutor(settings.dask_scheduler, settings.resolved_max_jobs)
    if settings.executor == "local":
        from . import work

        return LocalProcessExecutor(settings.resolved_workers, settings.resolved_max_jobs,
                                    settings.start_method, initializer=work.warm_up,
                                    threads=settings.worker_threads,
                                    memory_bytes=settings.resolved_worker_memory_mb << 20,
                                    small_workers=settings.small_lane_workers)
    raise ValueError(f"unknown executor {settings.executor!r}")  # pragma: no cover
