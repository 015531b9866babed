"""The job runner: takes queued jobs from the :class:`~service.jobs.JobStore` and runs them
through the app's :class:`~service.executor.Executor`.

One runner per service process, started in the app's lifespan. It claims jobs while the
executor has free capacity (so synchronous requests still get workers), renews the
leases of the jobs it runs, re-queues the jobs of services that died (at start and every
tick), stops the jobs cancelled through ``DELETE /v1/jobs/{id}`` (by any replica sharing
the store), and deletes expired results. A job whose worker died is re-queued up to
``job_max_attempts`` tries; an overloaded or workerless pool puts it back in the queue.
A store that cannot be written (a full disk, a lock held too long) never stops the loops:
the claim waits for the next poll; a finished job whose result cannot be stored keeps it
and tries again every tick, still running under its lease (the work is not redone); a job
whose other state cannot be recorded is put back in the queue at a later tick that can
write. Leases re-queue only the jobs of other services (dead, or this one before a
restart): a runner late to renew its own on a busy machine does not get its job run twice.
A service that stalled past its lease (paused, cut off from the store) while another took
its job and ran it again finds, when it comes back, that the store ends a running job only
for the service holding it: its result is dropped (counted ``superseded``), never a second
completion.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from typing import Any

from flatten_core.errors import FlattenError

from . import work
from .callbacks import CallbackSender
from .errors import InsufficientStorage, StoreBusy, problem_body
from .executor import Executor
from .jobs import Job, JobStoreBase
from .metrics import ServiceMetrics
from .settings import Settings

__all__ = ["JobRunner", "job_problem"]

log = logging.getLogger("service.jobs")

#: Codes that say "not now", not "this job is bad": the job goes back to the queue.
_RETRY_LATER = frozenset({"overloaded", "no_workers"})
#: Seconds between two reads of a running job's progress file.
PROGRESS_POLL_S = 0.5


def job_problem(exc: FlattenError, job_id: str, type_base: str) -> dict[str, Any]:
    """The problem+json document of a failed job (its ``instance`` is the job's URL)."""
    details = dict(exc.details)
    errors = details.pop("errors", None)
    return problem_body(exc.code, exc.message, f"/v1/jobs/{job_id}", type_base,
                        details=details or None, errors=errors)


class JobRunner:
    """Claims, runs, renews, cancels and expires jobs (see the module docstring).

    Parameters
    ----------
    store : JobStoreBase
        SQLite or PostgreSQL (:func:`service.jobs.open_job_store`).
    executor : Executor
    settings : Settings
        ``job_timeout_s``, ``job_max_attempts``, the mesh limits and ``problem_type_base``.
    metrics : ServiceMetrics, optional
        Jobs by outcome are counted in its ``jobs`` counter.
    tick_s : float, optional
        Period of lease renewal, orphan re-queueing, cancellation checks and expiry;
        default a third of the lease (at most 5 s).
    callbacks : CallbackSender, optional
        Sends the callback of each job this runner ends (:meth:`ended`).
    """

    def __init__(self, store: JobStoreBase, executor: Executor, settings: Settings,
                 metrics: ServiceMetrics | None = None, tick_s: float | None = None,
                 callbacks: CallbackSender | None = None) -> None:
        self.callbacks = callbacks
        self.store = store
        self.executor = executor
        self.settings = settings
        self.metrics = metrics
        self.tick_s = tick_s if tick_s is not None else min(store.lease_s / 3.0, 5.0)
        self.limits = work.limits_of(settings)
        self._running: dict[str, asyncio.Task] = {}
        self._wake = asyncio.Event()
        self._tasks: list[asyncio.Task] = []
        self._side: set[asyncio.Task] = set()
        #: Jobs whose state could not be recorded: released (re-queued) at the next tick
        #: that can write (the store never takes its own jobs for orphans).
        self._abandoned: set[str] = set()
        self._closing = False

    async def start(self) -> None:
        """Re-queue the orphans of a previous run, then start the loops."""
        n = await asyncio.to_thread(self.store.requeue_orphans)
        if n:
            log.warning("re-queued %d job(s) whose service stopped while running them", n)
        loop = asyncio.get_running_loop()
        # a replica queued or cancelled a job (PostgreSQL's LISTEN): act now, not at the poll
        self.store.listen(lambda event: loop.call_soon_threadsafe(self._on_store_event, event))
        self._tasks = [asyncio.create_task(self._claim_loop(), name="jobs-claim"),
                       asyncio.create_task(self._tick_loop(), name="jobs-tick")]

    async def close(self) -> None:
        """Stop the loops; running jobs are stopped and put back in the queue, uncounted
        (where that cannot be recorded, the lease re-queues them)."""
        self._closing = True
        held = list(self._running)
        for task in [*self._tasks, *self._running.values()]:
            task.cancel()
        for task in [*self._tasks, *self._running.values(), *self._side]:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        for job_id in held:  # a task cancelled before its first step never released its
            with contextlib.suppress(FlattenError):  # job (a no-op where it did)
                await asyncio.to_thread(self.store.release, job_id, False)

    def _on_store_event(self, event: str) -> None:
        if event.startswith("cancel "):
            task = self._running.get(event.split(" ", 1)[1])
            if task is not None and not task.cancelling():  # once: cancel_now may have
                task.cancel()  # come first, and a second cancel would cut its recording
        else:
            self._wake.set()

    def wake(self) -> None:
        """A job was queued: look for work now rather than at the next poll."""
        self._wake.set()

    def ended(self, job: Job | None) -> None:
        """A job reached a final state (recorded as ``job``): send its callback, if it
        has one. None (nothing was recorded) does nothing."""
        if self.callbacks is not None and job is not None:
            self.callbacks.send(job)

    @property
    def running(self) -> int:
        return len(self._running)

    async def _claim_loop(self) -> None:
        poll = min(self.tick_s, 0.5)
        while not self._closing:
            while (len(self._running) < self.executor.capacity()
                   and self.executor.ready()):
                claim = asyncio.ensure_future(asyncio.to_thread(self.store.claim))
                try:
                    job = await asyncio.shield(claim)
                except asyncio.CancelledError:  # close() while the claim's thread runs:
                    await self._put_back(claim)  # the job it takes goes back
                    raise
                except FlattenError as exc:  # full or locked store: try at the next poll
                    log.warning("could not claim a job: %s", exc.message)
                    break
                if job is None:
                    break
                task = asyncio.create_task(self._run_recorded(job.id, job.params, job.attempts),
                                           name=f"job-{job.id}")
                self._running[job.id] = task
                task.add_done_callback(lambda t, i=job.id: self._done(i, t))
            self._wake.clear()
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(self._wake.wait(), poll)

    async def _put_back(self, claim: asyncio.Future) -> None:
        """Release, uncounted, the job a claim cut short by close() takes."""
        with contextlib.suppress(Exception):  # not taken, or not recorded: the lease
            job = await claim
            if job is not None:
                await asyncio.to_thread(self.store.release, job.id, False)

    def _done(self, job_id: str, task: asyncio.Task) -> None:
        self._running.pop(job_id, None)
        self._wake.set()  # a slot is free
        if task.cancelled() and not self._closing:
            # Cancelled before its first step (a DELETE just after the claim), its _run
            # never ran to record it; recorded here (a no-op when _run did it).
            side = asyncio.create_task(self._mark_cancelled(job_id))
            self._side.add(side)
            side.add_done_callback(self._side.discard)

    async def _mark_cancelled(self, job_id: str) -> None:
        try:
            job = await asyncio.to_thread(self.store.mark_cancelled, job_id)
        except FlattenError:  # not recorded: put back in the queue at the next tick
            self._abandoned.add(job_id)
            return
        if job is not None:
            self._count("cancelled")
            self.ended(job)

    async def _run_recorded(self, job_id: str, params: dict[str, Any], attempts: int) -> None:
        try:
            await self._run(job_id, params, attempts)
        except FlattenError as exc:  # the outcome could not be recorded (full or locked)
            log.error("job %s: could not record its state (%s); it goes back in the "
                      "queue once the store can be written", job_id, exc.message)
            self._abandoned.add(job_id)
            await asyncio.sleep(self.tick_s)

    async def _run(self, job_id: str, params: dict[str, Any], attempts: int) -> None:
        store = self.store
        progress_path = store.progress_path(job_id)
        watcher = asyncio.create_task(self._watch_progress(job_id, progress_path))
        try:
            data = await asyncio.to_thread(store.read_input, job_id)
            result = await self.executor.run(work.flatten_job, params["kind"], data, params,
                                             self.limits, str(progress_path),
                                             timeout=self.settings.job_timeout_s)
            job = await self._store_result(job_id, result)
            if job is None:  # not ours any more: the store refused a second result
                log.warning("job %s: another service took it when this one's lease ran "
                            "out; this run's result is dropped", job_id)
                self._count("superseded")
                return
            self.ended(job)
        except asyncio.CancelledError:
            if self._closing:  # the service stops: the job waits for the next start
                await asyncio.to_thread(store.release, job_id, False)
            else:  # cancelled by DELETE (see _tick and cancel_now)
                self.ended(await asyncio.to_thread(store.mark_cancelled, job_id))
                self._count("cancelled")
            raise
        except FlattenError as exc:
            if exc.code in _RETRY_LATER:
                await asyncio.to_thread(store.release, job_id, False)
                await asyncio.sleep(self.tick_s)  # give the pool a moment
                return
            if exc.code == "worker_crashed" and attempts < self.settings.job_max_attempts:
                log.warning("job %s: worker died (try %d of %d); re-queued", job_id,
                            attempts, self.settings.job_max_attempts)
                await asyncio.to_thread(store.release, job_id)
                return
            problem = job_problem(exc, job_id, self.settings.problem_type_base)
            self.ended(await asyncio.to_thread(store.fail, job_id, problem))
            self._count(exc.code)
            return
        except Exception:  # noqa: BLE001 - e.g. the input file vanished; never kill the loop
            log.exception("job %s failed unexpectedly", job_id)
            problem = problem_body("internal_error", "The job failed unexpectedly; the error "
                                   "was logged.", f"/v1/jobs/{job_id}",
                                   self.settings.problem_type_base)
            self.ended(await asyncio.to_thread(store.fail, job_id, problem))
            self._count("internal_error")
            return
        finally:
            watcher.cancel()
            with contextlib.suppress(OSError):
                progress_path.unlink(missing_ok=True)
        self._count("ok")

    async def _watch_progress(self, job_id: str, path: Any) -> None:
        """Copy the progress the worker writes to ``path`` into the store while it runs."""
        seen = None
        while True:
            await asyncio.sleep(PROGRESS_POLL_S)
            report = await asyncio.to_thread(work.read_progress, path)
            if report is not None and report != seen:
                seen = report
                with contextlib.suppress(Exception):  # a busy database: the next poll
                    await asyncio.to_thread(self.store.set_progress, job_id, report[1],
                                            report[0])

    async def _store_result(self, job_id: str, result: bytes) -> Job | None:
        """Write the result and mark the job succeeded (returns it as recorded); while the
        disk is full or the store locked, try again every tick (the job stays running, its
        lease renewed)."""
        while True:
            try:
                return await asyncio.to_thread(self.store.succeed, job_id, result)
            except (InsufficientStorage, StoreBusy) as exc:
                log.warning("job %s: result not stored yet (%s); trying again", job_id,
                            exc.message)
                await asyncio.sleep(self.tick_s)

    def _count(self, outcome: str) -> None:
        if self.metrics is not None:
            self.metrics.async_jobs.labels(outcome).inc()

    async def _tick_loop(self) -> None:
        while not self._closing:
            await asyncio.sleep(self.tick_s)
            try:
                await self._tick()
            except Exception:  # noqa: BLE001 - a locked database now and then: next tick
                log.exception("job runner tick failed")

    async def _tick(self) -> None:
        """Renew leases, stop cancelled jobs, release the jobs given up, re-queue orphans,
        expire old results."""
        ids = list(self._running)
        await asyncio.to_thread(self.store.renew, ids)
        for job_id in [i for i in self._abandoned if i not in self._running]:
            await asyncio.to_thread(self.store.release, job_id)  # raises: the next tick
            self._abandoned.discard(job_id)
            self.wake()
        for job_id in await asyncio.to_thread(self.store.cancel_requested, ids):
            task = self._running.get(job_id)
            if task is not None and not task.cancelling():
                task.cancel()
        if await asyncio.to_thread(self.store.requeue_orphans):
            self.wake()
        await asyncio.to_thread(self.store.expire)

    async def cancel_now(self, job_id: str) -> None:
        """Stop a job this runner is running (the DELETE route calls it for speed; other
        replicas hear of it by the store's NOTIFY on PostgreSQL, else at their next tick)."""
        task = self._running.get(job_id)
        if task is not None and not task.cancelling():  # the store's NOTIFY may be first
            task.cancel()
