"""Heavy work against light work: a small request's latency while heavy uploads hold
both workers, with and without the small-mesh lane (FLATTEN_SMALL_LANE_WORKERS).

Starts ``uvicorn --factory service.app:create_app`` on 127.0.0.1 with 2 workers, sends
``--heavy`` synchronous uploads of a 26k-face head (``mannequin-devil.off`` from
../shared/data/meshes, ``max_strain=0.01``, ``max_pieces=256``) at once, waits until two
are running, then sends ``--small`` requests of a 968-face sheet one after another and
prints each one's latency, and whether the heavy uploads were still running after them
(they are then dropped with the server). Run once with the lane (the default, 1 process)
and once without (``small_lane_workers=0``), where the small request waits for a heavy
one to finish (at most ``--wait-limit`` seconds).

Run: ``.venv/bin/python benchmarks/bench_lanes.py`` (a few minutes on 2 cores);
``--no-baseline`` skips the run without the lane.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import sys
import time
from pathlib import Path

import httpx
import orjson

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.bench_service import Server, sheet  # noqa: E402

MESHES = ROOT.parent / "shared" / "data" / "meshes"
HEAVY_OPTIONS = {"max_strain": "0.01", "max_pieces": "256"}


async def _heavy(client: httpx.AsyncClient, data: bytes, name: str) -> float:
    t0 = time.perf_counter()
    r = await client.post("/v1/flatten/file", files={"file": (name, data)},
                          data=HEAVY_OPTIONS, timeout=900)
    if r.status_code != 200:
        print(f"  heavy upload answered {r.status_code}: {r.text[:200]}")
    return time.perf_counter() - t0


def _worker_rss_mb(pid: int) -> list[float]:
    """Resident MB of the server's worker processes: the children of its fork server
    (the grandchildren of the server process)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(") ", 1)[1].split()[1])
            except OSError:
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    out = []
    for child in children.get(pid, []):
        for worker in children.get(child, []):
            try:
                pages = int(Path(f"/proc/{worker}/statm").read_text().split()[1])
            except OSError:
                continue
            out.append(pages * os.sysconf("SC_PAGE_SIZE") / 2**20)
    return out


async def run(lane: int, heavy: int, small: int, mesh: Path, wait_limit: float) -> None:
    server = Server(workers=2, small_lane_workers=lane, compute_timeout_s=900,
                    max_body_bytes=1 << 30)
    try:
        v, f = sheet(23)
        body = orjson.dumps({"vertices": v, "faces": f}, option=orjson.OPT_SERIALIZE_NUMPY)
        data = mesh.read_bytes()
        async with httpx.AsyncClient(base_url=server.url) as client:
            alone = []
            for _ in range(3):
                t0 = time.perf_counter()
                assert (await client.post("/v1/flatten", content=body, headers={
                    "Content-Type": "application/json"})).status_code == 200
                alone.append(time.perf_counter() - t0)
            rss = sorted(_worker_rss_mb(server.proc.pid))
            t_heavy = time.perf_counter()
            heavies = [asyncio.create_task(_heavy(client, data, mesh.name))
                       for _ in range(heavy)]
            while (await client.get("/readyz")).json()["running"] < 2:
                await asyncio.sleep(0.05)
            latencies = []
            for _ in range(small):
                t0 = time.perf_counter()
                try:
                    r = await client.post("/v1/flatten", content=body, timeout=wait_limit,
                                          headers={"Content-Type": "application/json"})
                    assert r.status_code == 200, r.text
                    latencies.append(time.perf_counter() - t0)
                except httpx.TimeoutException:
                    latencies.append(float("inf"))
            busy = (await client.get("/readyz")).json()["running"]
            ended = sum(h.done() for h in heavies)
            for h in heavies:
                h.cancel()
        shown = ", ".join(f"> {wait_limit:.0f} s (gave up)" if t == float("inf")
                          else f"{1000 * t:.0f} ms" for t in latencies)
        print(f"small_lane_workers={lane}: {len(f)}-face request alone "
              f"{1000 * statistics.median(alone):.0f} ms (median of 3); while {heavy} "
              f"uploads of {mesh.name} ({len(data) >> 10} kB, {HEAVY_OPTIONS}) ran: "
              f"{shown} (median {1000 * statistics.median(latencies):.0f} ms, max "
              f"{1000 * max(latencies):.0f} ms); after {time.perf_counter() - t_heavy:.0f} s "
              f"{busy} calls were running and {ended} heavy uploads had ended; idle worker "
              "RSS " + ", ".join(f"{x:.0f}" for x in rss) + " MB")
    finally:
        server.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--heavy", type=int, default=2, help="heavy uploads sent at once")
    parser.add_argument("--small", type=int, default=10, help="small requests sent")
    parser.add_argument("--mesh", type=Path, default=MESHES / "mannequin-devil.off")
    parser.add_argument("--wait-limit", type=float, default=300.0,
                        help="seconds a small request may wait (without the lane)")
    parser.add_argument("--no-baseline", action="store_true",
                        help="skip the run without the lane")
    parser.add_argument("--baseline-only", action="store_true",
                        help="only the run without the lane")
    args = parser.parse_args()
    if not args.baseline_only:
        asyncio.run(run(1, args.heavy, args.small, args.mesh, args.wait_limit))
    if not args.no_baseline:
        asyncio.run(run(0, args.heavy, 1, args.mesh, args.wait_limit))


if __name__ == "__main__":
    main()
