"""Replicas benchmark: two API processes on one PostgreSQL job store, many jobs spread
over both; counts what was lost and what ran twice, and how long it took.

Starts on 127.0.0.1 a throwaway PostgreSQL (``initdb`` + ``pg_ctl`` in a temporary folder,
as the tests do), two services (``uvicorn``, two ports, ``FLATTEN_JOB_STORE`` the same
database, one worker process each, or with ``--dask`` a Dask scheduler and two one-thread
workers that both replicas use), then submits ``--jobs`` small jobs (a 4 x 4 sheet each,
18 faces) round-robin from 8 client threads and waits until every one is final, reading
each on the other replica than the one that accepted it. It prints, per replica, the jobs
submitted and run to success (the replica's ``flatten_async_jobs_finished_total``), the
jobs lost (accepted, not succeeded), the completions beyond one per job, the jobs claimed
more than once, and the time to submit and to finish them all.

With ``--kill``, instead: one job of seconds (a 120 x 120 sheet, 100 metric iterations)
is submitted to A while B is paused (SIGSTOP, so that A takes it), A is SIGKILLed once the
job runs (on ``--dask``: once its task is on a worker), and B finishes it after the
lease. It prints the seconds from the kill to B's claim and to B's completion, B's run,
the attempts and completions, and on Dask how long A's orphaned task stayed on its
worker after the kill.

Run: ``.venv/bin/python benchmarks/bench_replicas.py [--jobs 500] [--dask] [--kill]``
(client, database, services and workers share the machine's cores: the rates are a lower
bound).
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.service.postgres import PostgresServer, find_bindir  # noqa: E402
from tests.service.procs import DaskCluster, Service, until  # noqa: E402
from tests.service.replicas import (  # noqa: E402
    FINAL,
    body,
    completions,
    spread_jobs,
    submit_held_by,
)

#: The job A holds when it is killed (``--kill``): seconds of work, ended by its cap.
KILL_SHEET = 120
KILL_JOB = {"n_v": 40, "relax": "metric", "relax_start": "method", "relax_tolerance": 1e-9,
            "relax_iterations": 100}


def _seconds(stamp: str) -> float:
    """Unix seconds of an ISO time of a status document."""
    return dt.datetime.fromisoformat(stamp.replace("Z", "+00:00")).timestamp()


def kill_while_held(a: Service, b: Service, cluster: DaskCluster | None) -> dict:
    """A holds one job (its task on a Dask worker with ``cluster``) and is SIGKILLed; B
    finishes it. What happened, with seconds since the kill."""
    probe = None
    if cluster is not None:
        import distributed

        probe = distributed.Client(cluster.address, timeout=60)
    keys: list[str] = []

    def held(job_id: str) -> bool:
        if probe is None:
            return a.client.get(f"/v1/jobs/{job_id}").json()["status"] == "running"
        keys[:] = [key for tasks in probe.processing().values() for key in tasks]
        return bool(keys)

    try:
        job = submit_held_by(a, b, body(KILL_SHEET, **KILL_JOB), held)
        killed = time.time()
        a.kill()
        out: dict = {}
        if probe is not None:  # (timestamps of the store tell B's times, whatever this took)
            def gone() -> bool:
                held = probe.run(lambda dask_worker: list(map(str, dask_worker.state.tasks)))
                return not any(keys[0] in tasks for tasks in held.values())

            until(gone, 600, "A's task off the workers")
            out["orphan_s"] = time.time() - killed
        state: dict = {}

        def final() -> bool:
            state.update(b.client.get(f"/v1/jobs/{job}").json())
            return state["status"] in FINAL

        until(final, 600, "B finishing the job")
        out.update(status=state["status"], attempts=state["attempts"],
                   b_completions=completions(b),
                   to_claim_s=_seconds(state["started_at"]) - killed,
                   to_done_s=_seconds(state["finished_at"]) - killed,
                   b_run_s=_seconds(state["finished_at"]) - _seconds(state["started_at"]))
        return out
    finally:
        if probe is not None:
            probe.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--jobs", type=int, default=500)
    parser.add_argument("--dask", action="store_true",
                        help="run the work on one Dask cluster (2 workers) for both")
    parser.add_argument("--lease-s", type=float, default=5.0)
    parser.add_argument("--kill", action="store_true",
                        help="instead: SIGKILL A while it holds one job; B finishes it")
    args = parser.parse_args()
    bindir = find_bindir()
    if bindir is None:
        sys.exit("PostgreSQL's initdb/pg_ctl not found (apt-get install postgresql)")
    folder = Path(tempfile.mkdtemp(prefix="bench-replicas-"))
    server = PostgresServer(bindir)
    cluster = None
    services: list[Service] = []
    try:
        url = server.database()
        settings = {"job_store": url, "lease_s": args.lease_s, "workers": 1}
        if args.dask:
            cluster = DaskCluster(folder / "dask", workers=2,
                                  environ={"OMP_THREAD_LIMIT": "1"})
            settings["dask_scheduler"] = cluster.address
        for name in ("a", "b"):
            services.append(Service(data_dir=folder / name, **settings))
        if args.kill:
            killed = kill_while_held(*services, cluster)
        else:
            spread = spread_jobs(services, args.jobs)
    finally:
        for service in services:
            service.kill()
        if cluster is not None:
            cluster.stop()
        server.stop()
    where = "one Dask cluster (2 workers)" if args.dask else "a local pool of 1 worker each"
    if args.kill:
        print(f"A SIGKILLed while it held a job ({KILL_SHEET} x {KILL_SHEET} sheet, "
              f"{KILL_JOB['relax_iterations']} metric iterations), work on {where}, lease "
              f"{args.lease_s:g} s, {os.cpu_count()} cores")
        print(f"B: {killed['status']}, attempts {killed['attempts']}, its completions "
              f"{killed['b_completions']}")
        print(f"after the kill: B claimed it at {killed['to_claim_s']:.1f} s, finished at "
              f"{killed['to_done_s']:.1f} s (its run {killed['b_run_s']:.1f} s)")
        if "orphan_s" in killed:
            print(f"A's task off the workers by {killed['orphan_s']:.1f} s after the kill")
        return
    print(f"{args.jobs} jobs over 2 replicas on one PostgreSQL, work on {where}, "
          f"{os.cpu_count()} cores")
    print("| replica | submitted | run to success |")
    print("|---|---|---|")
    for name, sent, done in zip("AB", spread.submitted_to, spread.completed_by, strict=True):
        print(f"| {name} | {sent} | {done} |")
    print(f"lost {spread.lost}, run to completion twice {spread.run_twice}, claimed more "
          f"than once {spread.claimed_twice}")
    print(f"submitted in {spread.submit_s:.1f} s, all final in {spread.total_s:.1f} s: "
          f"{args.jobs / spread.total_s:.1f} jobs/s")


if __name__ == "__main__":
    main()
