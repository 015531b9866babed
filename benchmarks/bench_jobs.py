"""Jobs benchmark on loopback: the local pool against a Dask cluster of two workers.

Starts, on 127.0.0.1, a service with the local pool (two worker processes), a Dask
scheduler with two one-thread workers and a service pointed at it, then for each path

1. throughput: 200 small jobs (a 242-face sheet) submitted at once through ``POST
   /v1/jobs``, jobs/s from the first acceptance to the last finish (the records'
   ``created_at`` / ``finished_at``), bounded by a time budget;
2. added latency: one job at a time (submit, poll every 5 ms, fetch the JSON result), the
   median end-to-end time, against a direct ``POST /v1/flatten`` of the same body on the
   same service and the bare core call (``service.work.flatten_json`` in this process);
3. with ``--memory``: peak resident memory of one process doing a worker's job
   (``service.work.flatten_job``: parse the JSON body, flatten, pack) for sheets of
   0.25 M and 1 M faces, less that of the same process before the body exists.

Run: ``.venv/bin/python benchmarks/bench_jobs.py [--memory]`` (about a minute on 2 cores,
two more with ``--memory``; client, services and workers share the cores, so absolute
rates are a lower bound and the ratios are what to read).
"""

from __future__ import annotations

import argparse
import datetime as dt
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import distributed
import httpx
import orjson

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from service import work  # noqa: E402
from tests.service.meshes import sheet  # noqa: E402
from tests.service.procs import DaskCluster, Service  # noqa: E402

JSON = {"Content-Type": "application/json"}
BUDGET_S = 120.0


def body_of(k: int) -> bytes:
    v, f = sheet(k)
    return orjson.dumps({"vertices": v, "faces": f, "n_v": 32},
                        option=orjson.OPT_SERIALIZE_NUMPY)


def _ts(text: str) -> float:
    return dt.datetime.fromisoformat(text.replace("Z", "+00:00")).timestamp()


def throughput(client: httpx.Client, body: bytes, count: int) -> tuple[float, int]:
    """Jobs/s of ``count`` jobs submitted at once, and how many succeeded."""
    ids = []
    for _ in range(count):
        r = client.post("/v1/jobs", content=body, headers=JSON)
        r.raise_for_status()
        ids.append(r.json()["id"])
    deadline = time.monotonic() + BUDGET_S
    states: dict[str, dict] = {}
    pending = list(ids)
    while pending and time.monotonic() < deadline:
        time.sleep(0.2)
        still = []
        for job_id in pending:
            state = client.get(f"/v1/jobs/{job_id}").json()
            if state["status"] in ("queued", "running"):
                still.append(job_id)
            else:
                states[job_id] = state
        pending = still
    done = [s for s in states.values() if s["status"] == "succeeded"]
    if not done:
        return 0.0, 0
    first = min(_ts(s["created_at"]) for s in done)
    last = max(_ts(s["finished_at"]) for s in done)
    return len(done) / (last - first), len(done)


def job_latency_ms(client: httpx.Client, body: bytes) -> tuple[float, float]:
    """End-to-end ms (submit, poll, fetch), and the record's accepted-to-finished ms."""
    t0 = time.perf_counter()
    job_id = client.post("/v1/jobs", content=body, headers=JSON).json()["id"]
    deadline = time.monotonic() + 30.0
    while (state := client.get(f"/v1/jobs/{job_id}").json())["status"] != "succeeded":
        if time.monotonic() > deadline:
            raise RuntimeError(f"job {job_id} did not finish")
        time.sleep(0.005)
    client.get(f"/v1/jobs/{job_id}/result").raise_for_status()
    server = 1000.0 * (_ts(state["finished_at"]) - _ts(state["created_at"]))
    return 1000.0 * (time.perf_counter() - t0), server


def direct_ms(client: httpx.Client, body: bytes) -> float:
    t0 = time.perf_counter()
    client.post("/v1/flatten", content=body, headers=JSON).raise_for_status()
    return 1000.0 * (time.perf_counter() - t0)


def core_ms(body: bytes, repeat: int) -> float:
    limits = work.Limits(10**7, 10**7)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        work.flatten_json(body, "json", limits)
        times.append(1000.0 * (time.perf_counter() - t0))
    return statistics.median(times)


_MEMORY_PROBE = """
import resource, sys, orjson
from service import work
from tests.service.meshes import sheet
def rss_mb():
    return int(open('/proc/self/statm').read().split()[1]) * 4096 / 2**20
before = rss_mb()
v, f = sheet(int(sys.argv[1]))
body = orjson.dumps({"vertices": v, "faces": f}, option=orjson.OPT_SERIALIZE_NUMPY)
del v, f
with_body = rss_mb()
work.flatten_job("json", body, {}, work.Limits(10**8, 10**8))
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(before, with_body, peak, len(body))
"""


def memory(k: int) -> tuple[int, float, float, float]:
    """``(faces, body MB, peak MB, peak - baseline MB)`` of one job in a fresh process."""
    out = subprocess.run([sys.executable, "-c", _MEMORY_PROBE, str(k)], cwd=ROOT,
                         capture_output=True, text=True, check=True, timeout=600)
    before, _, peak, size = (float(x) for x in out.stdout.split())
    return 2 * (k - 1) ** 2, size / 2**20, peak, peak - before


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=200)
    parser.add_argument("--latency-runs", type=int, default=20)
    parser.add_argument("--memory", action="store_true")
    args = parser.parse_args()

    body = body_of(12)  # 242 faces
    bare = core_ms(body, 50)
    print(f"small job: 242 faces; bare core call (flatten_json in process): {bare:.2f} ms")
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        cluster = DaskCluster(tmp_path, workers=2)
        services = {}
        try:
            services["local pool (2 processes)"] = Service(workers=2,
                                                           data_dir=tmp_path / "local")
            with distributed.Client(cluster.address, timeout=60) as probe:
                deadline = time.monotonic() + 60
                while len(probe.scheduler_info()["workers"]) < 2:
                    if time.monotonic() > deadline:
                        raise RuntimeError("dask workers did not start")
                    time.sleep(0.1)
            services["dask (2 workers x 1 thread)"] = Service(
                dask_scheduler=cluster.address, data_dir=tmp_path / "dask")
            time.sleep(2.5)  # the client's copy of the cluster size refreshes every 2 s
            rows = []
            for name, service in services.items():
                c = service.client
                for _ in range(5):  # warm both paths
                    direct_ms(c, body)
                    job_latency_ms(c, body)
                rate, ok = throughput(c, body, args.jobs)
                direct = statistics.median(direct_ms(c, body) for _ in range(args.latency_runs))
                runs = [job_latency_ms(c, body) for _ in range(args.latency_runs)]
                job = statistics.median(r[0] for r in runs)
                server = statistics.median(r[1] for r in runs)
                rows.append((name, rate, ok, direct, job, server))
        finally:
            for service in services.values():
                service.stop()
            cluster.stop()
    print(f"\n{'path':30s} {'jobs/s':>8s} {'done':>9s} {'direct ms':>10s} "
          f"{'job ms':>8s} {'in store':>9s} {'job-direct':>11s} {'job-core':>9s}")
    for name, rate, ok, direct, job, server in rows:
        print(f"{name:30s} {rate:8.1f} {ok:4d}/{args.jobs:<4d} {direct:10.1f} {job:8.1f} "
              f"{server:9.1f} {job - direct:11.1f} {job - bare:9.1f}")
    (_, local_rate, *_), (_, dask_rate, *_) = rows
    print(f"\nthroughput dask / local: {dask_rate / local_rate:.2f}")
    print("job ms = submit + poll (5 ms) + fetch JSON, median of "
          f"{args.latency_runs}; in store = the record's accepted-to-finished time; "
          "direct ms = POST /v1/flatten on the same service")

    if args.memory:
        print(f"\n{'faces':>9s} {'body MB':>8s} {'peak RSS MB':>12s} {'job MB':>8s} "
              f"{'MB per M faces':>15s}")
        for k in (355, 708):
            faces, size, peak, added = memory(k)
            print(f"{faces:9d} {size:8.0f} {peak:12.0f} {added:8.0f} "
                  f"{added / (faces / 1e6):15.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
