"""Load and soak: mixed traffic from many clients against a service this script starts.

    .venv/bin/python benchmarks/bench_load.py                      # 10 minutes, 32 clients
    .venv/bin/python benchmarks/bench_load.py --duration 60        # a trial

The service (``uvicorn --factory service.app:create_app``, default settings but a fresh
data directory and a short result lifetime, so expiry runs too) listens on 127.0.0.1 only
and is stopped at the end; every client loop ends at the deadline and every request has a
timeout. The traffic: small and medium meshes as JSON and as files of every input format,
every output format, bad files and bad bodies, jobs (submit, poll, fetch in every format,
delete or leave to expire), and the cheap routes. Checked and printed:

- answers: each request's status and code against what it must be; the only failure
  allowed is 503 with ``Retry-After`` (load shed); anything else is listed as an error;
- memory: the RSS of every process of the service (its own, the fork server's, each
  worker's) every second; growth after the warm-up (median of the last fifth of the run
  against the first fifth after warm-up) must stay under 10%;
- files: once the traffic stops and the last jobs are done, every folder in the data
  directory belongs to a job record and no temporary file is left;
- latency: p50 and p99 per route.

``--json`` writes the figures, ``--png`` the RSS curves (docs/reliability.md shows both).
"""

from __future__ import annotations

import argparse
import asyncio
import gzip
import json
import os
import random
import signal
import socket
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np
import orjson
import psutil
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.service.meshes import bad_inputs, sheet  # noqa: E402

FORMATS = ("json", "glb", "dxf", "svg", "png")
FILE_TYPES = ("obj", "off", "stl", "ply", "glb")
#: The meshes release with the spring energy (or not at all): the default release is the
#: slow one (its figures are in docs/reliability.md), and would make the run measure one
#: option's speed only.
FAST = {"relax": "spring"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- the traffic --------------------------------------------------------------------------

@dataclass
class Corpus:
    """Request bodies built once: the clients only send bytes."""

    small: list[bytes]
    medium: list[bytes]
    files: list[tuple[str, bytes]]
    bad_files: list[tuple[str, bytes, int, str]]
    bad_bodies: list[tuple[bytes, int, str]]


def _json(k: int, **options) -> bytes:
    vertices, faces = sheet(k)
    return orjson.dumps({"vertices": vertices, "faces": faces, **options},
                        option=orjson.OPT_SERIALIZE_NUMPY)


def build_corpus() -> Corpus:
    small = [_json(k, **opt) for k in (6, 9, 12)
             for opt in (FAST, {"relax": "none"}, {**FAST, "n_v": 24, "units": "mm"})]
    medium = [_json(k, **FAST) for k in (30, 45)]
    files = []
    for k, file_type in zip((8, 10, 12, 14, 16), FILE_TYPES, strict=True):
        vertices, faces = sheet(k)
        data = trimesh.Trimesh(vertices, faces, process=False).export(file_type=file_type)
        data = data.encode() if isinstance(data, str) else data
        files.append((f"sheet{k}.{file_type}", data))
    files.append(("sheet8.obj.gz", gzip.compress(files[0][1])))
    bad_files = [
        ("broken.off", b"OFF\n3 1 0\n0 0\n", 400, "unreadable_file"),
        ("mesh.xyz", b"1 2 3\n", 415, "unsupported_format"),
        ("noise.stl", os.urandom(3000), 400, "unreadable_file"),
        ("noise.glb", b"glTF" + os.urandom(500), 400, "unreadable_file"),
        ("noise.ply", b"ply\nformat ascii 1.0\nelement vertex 99\n", 400, "unreadable_file"),
        ("holes.off", (ROOT / "tests" / "data" / "holes.off").read_bytes(), 422,
         "mesh_has_holes"),
        ("nan.obj", b"v 0 0 0\nv 1 0 0\nv 0 nan 0\nf 1 2 3\n", 422, "non_finite_coordinates"),
    ]
    bad_bodies = [(orjson.dumps(body), 422, code) for code, body in bad_inputs().items()]
    bad_bodies += [(b"{not json", 400, "invalid_json"),
                   (b'{"vertices": [[0,0,0],[1,0,0],[0,1e999,0]], "faces": [[0,1,2]]}', 422,
                    "non_finite_coordinates")]
    return Corpus(small, medium, files, bad_files, bad_bodies)


@dataclass
class Tally:
    """What the clients saw."""

    latencies: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    answers: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    shed: int = 0
    errors: list[str] = field(default_factory=list)
    error_count: int = 0
    jobs_made: int = 0
    jobs_deleted: int = 0

    def record(self, route: str, r: httpx.Response | None, t0: float, want: set[tuple],
               note: str = "") -> bool:
        """Count one answer; True when it is one of ``want`` ((status, code) pairs; code
        None = any body)."""
        self.latencies[route].append(time.perf_counter() - t0)
        if r is None:
            self._error(f"{route}: no answer ({note})")
            return False
        code = None
        if r.headers.get("content-type", "").startswith("application/problem+json"):
            code = r.json().get("code")
        self.answers[f"{r.status_code} {code or ''}".strip()] += 1
        if r.status_code == 503 and r.headers.get("retry-after"):
            self.shed += 1
            return False
        if (r.status_code, code) in want or (r.status_code, None) in want:
            return True
        self._error(f"{route}: {r.status_code} {code} {r.text[:160]!r} {note}")
        return False

    def _error(self, text: str) -> None:
        self.error_count += 1
        if len(self.errors) < 30:
            self.errors.append(text)


JSON_HEADERS = {"Content-Type": "application/json"}


async def _send(client: httpx.AsyncClient, method: str, url: str, **kw):
    try:
        return await client.request(method, url, **kw)
    except httpx.HTTPError as exc:
        return exc


async def one_request(client: httpx.AsyncClient, corpus: Corpus, tally: Tally,
                      rng: random.Random, deadline: float) -> None:
    """One scenario, drawn by weight."""
    kind = rng.choices(["small", "medium", "file", "bad_file", "bad_body", "job", "cheap"],
                       weights=[30, 8, 15, 8, 8, 20, 11])[0]
    fmt = rng.choice(FORMATS)
    t0 = time.perf_counter()
    if kind in ("small", "medium"):
        body = rng.choice(corpus.small if kind == "small" else corpus.medium)
        r = await _send(client, "POST", "/v1/flatten", params={"format": fmt}, content=body,
                        headers=JSON_HEADERS)
        _check(tally, f"POST /v1/flatten ({kind})", r, t0, {(200, None)})
    elif kind == "file":
        name, data = rng.choice(corpus.files)
        r = await _send(client, "POST", "/v1/flatten/file", params={"format": fmt},
                        files={"file": (name, data)}, data=FAST)
        _check(tally, "POST /v1/flatten/file", r, t0, {(200, None)})
    elif kind == "bad_file":
        name, data, status, code = rng.choice(corpus.bad_files)
        r = await _send(client, "POST", "/v1/flatten/file", files={"file": (name, data)})
        _check(tally, "POST /v1/flatten/file (bad)", r, t0, {(status, code)}, name)
    elif kind == "bad_body":
        body, status, code = rng.choice(corpus.bad_bodies)
        r = await _send(client, "POST", "/v1/flatten", content=body, headers=JSON_HEADERS)
        _check(tally, "POST /v1/flatten (bad)", r, t0, {(status, code)}, code)
    elif kind == "job":
        await one_job(client, corpus, tally, rng, deadline)
    else:
        path = rng.choice(["/healthz", "/v1/methods", "/metrics"])
        r = await _send(client, "GET", path)
        _check(tally, f"GET {path}", r, t0, {(200, None)})


def _check(tally: Tally, route: str, r, t0: float, want: set[tuple], note: str = "") -> bool:
    return tally.record(route, r if isinstance(r, httpx.Response) else None, t0, want,
                        note if isinstance(r, httpx.Response) else f"{r!r} {note}")


async def one_job(client: httpx.AsyncClient, corpus: Corpus, tally: Tally,
                  rng: random.Random, deadline: float) -> None:
    """Submit (JSON or a file), poll until final, fetch in one or two formats, then delete
    it or leave it to expire."""
    t0 = time.perf_counter()
    if rng.random() < 0.5:
        body = rng.choice(corpus.small + corpus.medium[:1])
        r = await _send(client, "POST", "/v1/jobs", content=body, headers=JSON_HEADERS)
        route = "POST /v1/jobs"
    else:
        name, data = rng.choice(corpus.files)
        r = await _send(client, "POST", "/v1/jobs/file", files={"file": (name, data)},
                        data=FAST)
        route = "POST /v1/jobs/file"
    if not _check(tally, route, r, t0, {(202, None)}):
        return
    tally.jobs_made += 1
    job = r.json()["id"]
    status = "queued"
    while status in ("queued", "running") and time.monotonic() < deadline + 120:
        await asyncio.sleep(1.0)
        t0 = time.perf_counter()
        r = await _send(client, "GET", f"/v1/jobs/{job}")
        if not _check(tally, "GET /v1/jobs/{id}", r, t0, {(200, None)}):
            return
        status = r.json()["status"]
    if status != "succeeded":
        tally._error(f"job {job} ended {status}: {r.text[:200]!r}")
        return
    for fmt in rng.sample(FORMATS, rng.choice([1, 2])):
        t0 = time.perf_counter()
        r = await _send(client, "GET", f"/v1/jobs/{job}/result", params={"format": fmt})
        _check(tally, "GET /v1/jobs/{id}/result", r, t0, {(200, None)}, fmt)
    if rng.random() < 0.6:
        t0 = time.perf_counter()
        r = await _send(client, "DELETE", f"/v1/jobs/{job}")
        if _check(tally, "DELETE /v1/jobs/{id}", r, t0, {(204, None)}):
            tally.jobs_deleted += 1


async def client_loop(url: str, corpus: Corpus, tally: Tally, seed: int,
                      deadline: float) -> None:
    rng = random.Random(seed)
    async with httpx.AsyncClient(base_url=url, timeout=180.0) as client:
        while time.monotonic() < deadline:
            await one_request(client, corpus, tally, rng, deadline)
            if tally.shed and rng.random() < 0.5:
                await asyncio.sleep(rng.uniform(0.05, 0.5))  # as a client told to retry


# -- the service and its processes ---------------------------------------------------------

def start_service(port: int, data_dir: Path, env_extra: dict[str, str]) -> subprocess.Popen:
    env = {**os.environ, "FLATTEN_DATA_DIR": str(data_dir), "FLATTEN_RESULT_TTL_S": "90",
           **env_extra}
    process = subprocess.Popen(
        [sys.executable, "-m", "uvicorn", "--factory", "service.app:create_app", "--host",
         "127.0.0.1", "--port", str(port), "--log-level", "warning"], cwd=ROOT, env=env,
        stdout=subprocess.DEVNULL, stderr=open(data_dir.parent / "service.log", "wb"),
        start_new_session=True)
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError("the service exited at start")
        try:
            if httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=2).status_code == 200:
                return process
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    stop_service(process)
    raise RuntimeError("the service did not become ready")


def stop_service(process: subprocess.Popen) -> None:
    try:
        os.killpg(process.pid, signal.SIGTERM)
        process.wait(timeout=30)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        pass
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    process.wait()


def _role(proc: psutil.Process, service_pid: int) -> str:
    if proc.pid == service_pid:
        return "service"
    cmd = " ".join(proc.cmdline())
    if "resource_tracker" in cmd:
        return "resource tracker"
    if "forkserver" in cmd and proc.ppid() == service_pid:
        return "fork server"
    return "worker"


def sample_rss(service_pid: int, stop: threading.Event, t_start: float,
               samples: dict[int, list[tuple[float, float]]], roles: dict[int, str]) -> None:
    """Every second: RSS (MB) of the service and every process under it."""
    root = psutil.Process(service_pid)
    while not stop.is_set():
        try:
            procs = [root, *root.children(recursive=True)]
        except psutil.NoSuchProcess:
            return
        for proc in procs:
            try:
                roles.setdefault(proc.pid, _role(proc, service_pid))
                samples.setdefault(proc.pid, []).append(
                    (time.monotonic() - t_start, proc.memory_info().rss / 2**20))
            except psutil.NoSuchProcess:
                continue
        stop.wait(1.0)


def rss_growth(samples: dict[int, list[tuple[float, float]]], roles: dict[int, str],
               warmup: float, end: float) -> list[dict]:
    """Per process alive through the run: median RSS of the first and last fifth after
    the warm-up, and the growth between them."""
    span = end - warmup
    out = []
    for pid, series in samples.items():
        t = np.array([s[0] for s in series])
        mb = np.array([s[1] for s in series])
        first = mb[(t >= warmup) & (t < warmup + span / 5)]
        last = mb[t >= end - span / 5]
        if len(first) < 3 or len(last) < 3:
            continue  # started or ended inside the run (a replaced worker)
        a, b = float(np.median(first)), float(np.median(last))
        out.append({"pid": pid, "role": roles.get(pid, "?"), "first_mb": round(a, 1),
                    "last_mb": round(b, 1), "max_mb": round(float(mb.max()), 1),
                    "growth": round(b / a - 1.0, 4)})
    return sorted(out, key=lambda d: (d["role"], d["pid"]))


def leftover_files(data_dir: Path) -> dict:
    """Folders without a job record and temporary files, once the traffic has stopped."""
    db = sqlite3.connect(f"file:{data_dir / 'jobs.sqlite3'}?mode=ro", uri=True)
    rows = dict(db.execute("SELECT id, status FROM jobs").fetchall())
    db.close()
    folder = data_dir / "jobs"
    dirs = {p.name for p in folder.iterdir()} if folder.exists() else set()
    known = {"input.bin", "result.bin", *(f"result.{f}" for f in FORMATS)}
    odd = [str(p.relative_to(data_dir)) for d in dirs for p in (folder / d).iterdir()
           if p.name not in known]
    return {"records": len(rows), "by_status": {s: list(rows.values()).count(s)
                                                 for s in set(rows.values())},
            "folders": len(dirs), "folders_without_record": sorted(dirs - set(rows)),
            "records_without_folder": sorted(set(rows) - dirs),
            "temporary_or_unknown_files": odd + [str(p) for p in data_dir.rglob("*.tmp")]}


def plot(samples, roles, warmup: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4.5), dpi=110)
    colours = {"service": "tab:blue", "fork server": "tab:gray", "worker": "tab:orange",
               "resource tracker": "tab:green"}
    done = set()
    for pid, series in sorted(samples.items()):
        role = roles.get(pid, "?")
        t = [s[0] / 60 for s in series]
        ax.plot(t, [s[1] for s in series], color=colours.get(role, "k"), lw=0.8,
                label=None if role in done else role)
        done.add(role)
    ax.axvline(warmup / 60, color="k", ls=":", lw=0.8)
    ax.text(warmup / 60, ax.get_ylim()[1] * 0.97, " warm-up ends", va="top", fontsize=8)
    ax.set_xlabel("minutes")
    ax.set_ylabel("RSS, MB")
    ax.set_title("RSS of every process of the service under mixed load")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.array(values), q)) * 1000.0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=600.0, help="seconds of traffic")
    parser.add_argument("--clients", type=int, default=32)
    parser.add_argument("--warmup", type=float, default=None,
                        help="seconds left out of the RSS growth (default a sixth)")
    parser.add_argument("--seed", type=int, default=14)
    parser.add_argument("--json", type=Path, help="write the figures here")
    parser.add_argument("--png", type=Path, help="write the RSS curves here")
    parser.add_argument("--env", action="append", default=[],
                        help="FLATTEN_NAME=value for the service (repeatable)")
    args = parser.parse_args()
    warmup = args.duration / 6 if args.warmup is None else args.warmup
    env_extra = dict(item.split("=", 1) for item in args.env)
    corpus = build_corpus()
    load_before = os.getloadavg()
    work = Path(tempfile.mkdtemp(prefix="bench-load-"))
    data_dir = work / "data"
    port = free_port()
    process = start_service(port, data_dir, env_extra)
    samples: dict[int, list[tuple[float, float]]] = {}
    roles: dict[int, str] = {}
    stop = threading.Event()
    t_start = time.monotonic()
    sampler = threading.Thread(target=sample_rss, args=(process.pid, stop, t_start, samples,
                                                        roles), daemon=True)
    sampler.start()
    tally = Tally()
    deadline = t_start + args.duration

    async def run_clients() -> None:
        await asyncio.gather(*(client_loop(f"http://127.0.0.1:{port}", corpus, tally,
                                           args.seed * 1000 + i, deadline)
                               for i in range(args.clients)))

    try:
        asyncio.run(run_clients())
        traffic_end = time.monotonic() - t_start
        time.sleep(3)  # the last job answers are stored and the runners tick
        stop.set()
        sampler.join(timeout=10)
        files = leftover_files(data_dir)
    finally:
        stop.set()
        stop_service(process)
    load_after = os.getloadavg()
    growth = rss_growth(samples, roles, warmup, traffic_end)
    routes = {route: {"n": len(v), "p50_ms": round(percentile(v, 50), 1),
                      "p99_ms": round(percentile(v, 99), 1)}
              for route, v in sorted(tally.latencies.items())}
    total = sum(r["n"] for r in routes.values())
    result = {
        "duration_s": args.duration, "clients": args.clients, "warmup_s": warmup,
        "requests": total, "answers": dict(sorted(tally.answers.items())),
        "shed_503_with_retry_after": tally.shed, "errors": tally.error_count,
        "error_examples": tally.errors, "jobs_made": tally.jobs_made,
        "jobs_deleted": tally.jobs_deleted, "routes": routes, "rss": growth,
        "rss_growth_max": max((g["growth"] for g in growth), default=None),
        "processes_seen": {role: list(roles.values()).count(role) for role in set(roles.values())},
        "files": files, "loadavg_before": load_before, "loadavg_after": load_after,
        "cpus": os.cpu_count(), "env": env_extra,
    }
    print(json.dumps(result, indent=1))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    if args.png:
        plot(samples, roles, warmup, args.png)
    ok = (tally.error_count == 0 and all(g["growth"] < 0.10 for g in growth)
          and not files["folders_without_record"] and not files["temporary_or_unknown_files"])
    print("PASS" if ok else "FAIL", file=sys.stderr)
    if ok:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
    else:
        print(f"kept {work} (service.log, data/)", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
