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

Run: ``.venv/bin/python benchmarks/bench_replicas.py [--jobs 500] [--dask]`` (client,
database, services and workers share the machine's cores: the rates are a lower bound).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.service.postgres import PostgresServer, find_bindir  # noqa: E402
from tests.service.procs import DaskCluster, Service  # noqa: E402
from tests.service.replicas import spread_jobs  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--jobs", type=int, default=500)
    parser.add_argument("--dask", action="store_true",
                        help="run the work on one Dask cluster (2 workers) for both")
    parser.add_argument("--lease-s", type=float, default=5.0)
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
        spread = spread_jobs(services, args.jobs)
    finally:
        for service in services:
            service.kill()
        if cluster is not None:
            cluster.stop()
        server.stop()
    where = "one Dask cluster (2 workers)" if args.dask else "a local pool of 1 worker each"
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
