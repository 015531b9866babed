"""Service benchmark on loopback: throughput and latency, and HTTP overhead vs the core.

Starts ``uvicorn --factory service.app:create_app`` on 127.0.0.1 (a free port), then

1. a 1k-face sheet at 1, 8 and 32 concurrent clients: requests/s, p50 and p99 latency
   (each level bounded by a request count and a time budget), CPU per request of the
   server process, of its workers and of this client, against the core's own time for
   the same mesh in this process (issue 26's bar: one client's p99 at most 1.5x it +
   5 ms, 100 requests/s at 32 clients), and the library's own time for the call in the
   workers (the answers' ``timings_ms.total``, median); for one client also its p99, and
   the median and p99 of each answer's latency less its own library time (the service's
   share of that request), so a tail can be told apart: the library's or the service's;
2. a 100k-face sheet uploaded end to end (JSON body, and an OBJ file) against the core's
   time for the same mesh (validate + flatten; for OBJ also reading the file): the HTTP
   overhead as a ratio;
3. the parse/serialise step for that mesh: orjson + numpy (what the service does) against
   pydantic validation of the same body, and json.dumps of ``flatten_core.document``'s dict.

Run: ``.venv/bin/python benchmarks/bench_service.py`` (about a minute on 2 cores; the
client shares the cores with the server, so absolute rates are a lower bound);
``--relax none`` sends the 1k-face requests without a release: the map alone, the ceiling
of any request that releases.
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import importlib.util
import io
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import orjson

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flatten_core import FlattenOptions, flatten_arrays  # noqa: E402
from flatten_core.document import document  # noqa: E402
from flatten_core.document import encode as document_encode  # noqa: E402
from flatten_core.mesh.io import read_arrays  # noqa: E402
from service.schemas import FlattenRequest  # noqa: E402


def sheet(k: int) -> tuple[np.ndarray, np.ndarray]:
    """A k x k grid on a paraboloid cap: a disk with 2 (k - 1)^2 faces."""
    x, y = np.meshgrid(np.linspace(-1.0, 1.0, k), np.linspace(-1.0, 1.0, k))
    v = np.column_stack([x.ravel(), y.ravel(), 0.3 * (x.ravel() ** 2 + y.ravel() ** 2)])
    i = np.arange(k * k).reshape(k, k)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    return v, np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])


def obj_bytes(v: np.ndarray, f: np.ndarray) -> bytes:
    out = io.BytesIO()
    np.savetxt(out, v, fmt="v %.17g %.17g %.17g")
    np.savetxt(out, f + 1, fmt="f %d %d %d")
    return out.getvalue()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    def __init__(self, **settings: object) -> None:
        self.port = free_port()
        env = {**os.environ, **{f"FLATTEN_{k.upper()}": str(v) for k, v in settings.items()}}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "--factory", "service.app:create_app",
             "--host", "127.0.0.1", "--port", str(self.port), "--log-level", "warning",
             "--no-access-log"], cwd=ROOT, env=env)
        self.url = f"http://127.0.0.1:{self.port}"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if httpx.get(self.url + "/readyz", timeout=2).status_code == 200:
                    return
            except httpx.TransportError:
                time.sleep(0.05)
        self.stop()
        raise RuntimeError("server did not start")

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of one process (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(") ", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def server_cpu(pid: int) -> tuple[float, float]:
    """CPU seconds of the server process, and of all its descendants (the workers)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(") ", 1)[1].split()[1])
            except OSError:
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    todo, rest = list(children.get(pid, [])), 0.0
    while todo:
        p = todo.pop()
        todo += children.get(p, [])
        try:
            rest += _cpu_s(p)
        except OSError:
            pass
    return _cpu_s(pid), rest


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def _flatten_small(options: dict) -> int:
    v, f = sheet(24)
    return len(flatten_arrays(v, f, 0, FlattenOptions(**options)).uv)


def bare_pool_rps(processes: int, count: int, options: dict) -> float:
    """Meshes/s of ``processes`` bare processes flattening the 1k mesh (no HTTP, no JSON)."""
    import multiprocessing as mp

    with mp.get_context("forkserver").Pool(processes) as pool:
        pool.map(_flatten_small, [options] * (2 * processes))  # warm-up
        t = time.perf_counter()
        pool.map(_flatten_small, [options] * count, chunksize=1)
        return count / (time.perf_counter() - t)


def core_samples(v, f, repeat: int, options: dict | None = None) -> list[float]:
    """Wall times of ``repeat`` calls of the core on the mesh in this process, ms."""
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        flatten_arrays(v, f, 0, FlattenOptions(**(options or {})))
        times.append(1000 * (time.perf_counter() - t))
    return times


def core_ms(v, f, repeat: int, options: dict | None = None) -> float:
    return statistics.median(core_samples(v, f, repeat, options))


def request_bytes(port: int, path: str, body: bytes) -> bytes:
    """One keep-alive HTTP/1.1 POST of a JSON ``body``, as bytes on the wire."""
    return (f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
            "Content-Type: application/json\r\nAccept: application/json\r\n"
            f"Content-Length: {len(body)}\r\n\r\n").encode() + body


async def post(reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
               request: bytes) -> tuple[int, bytes]:
    """Send ``request`` on an open connection; ``(status, body)`` of the answer (the
    service's answers carry Content-Length; anything else fails loudly)."""
    writer.write(request)
    await writer.drain()
    head = await reader.readuntil(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    length = next(int(line.split(":", 1)[1]) for line in lines
                  if line.lower().startswith("content-length:"))
    return int(lines[0].split(" ", 2)[1]), await reader.readexactly(length)


async def load(url: str, body: bytes, clients: int, max_requests: int,
               budget_s: float) -> dict:
    """``clients`` closed-loop clients, each on its own keep-alive connection, until
    ``max_requests`` are sent or ``budget_s`` seconds pass. ``library_ms`` and
    ``library_p99_ms`` are the median and p99 of the answers' own ``timings_ms.total``
    (the library's call as the workers timed it; read after the clock stops), ``rest_*``
    those of each answer's latency less its own library time (HTTP both ways, the hand-off
    to the worker and back, parsing and encoding, and any wait for a core in them).

    The load generator is a bare HTTP/1.1 exchange on asyncio streams, not httpx: it runs
    on the same cores as the server and its workers, and httpx's AsyncClient spent about
    as much CPU per request as the server itself, which a closed loop pays in throughput.
    """
    host, port = url.rsplit("//", 1)[1].rsplit(":", 1)
    request = request_bytes(int(port), "/v1/flatten", body)
    latencies: list[float] = []
    statuses: dict[int, int] = {}
    answers: list[tuple[float, bytes]] = []
    sent = 0
    connections = [await asyncio.open_connection(host, int(port)) for _ in range(clients)]
    for reader, writer in connections:  # warm-up: every connection once, not timed
        await post(reader, writer, request)

    async def one_client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        nonlocal sent
        while sent < max_requests and time.monotonic() < stop_at:
            sent += 1
            t = time.perf_counter()
            status, answer = await post(reader, writer, request)
            latency = time.perf_counter() - t
            latencies.append(latency)
            statuses[status] = statuses.get(status, 0) + 1
            if status == 200:
                answers.append((latency, answer))

    cpu0 = time.process_time()
    stop_at = time.monotonic() + budget_s
    t0 = time.perf_counter()
    await asyncio.gather(*(one_client(r, w) for r, w in connections))
    wall = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    for _, writer in connections:
        writer.close()
    ok = statuses.get(200, 0)
    library = [orjson.loads(a)["timings_ms"]["total"] for _, a in answers]
    rest = [1000 * latency - own for (latency, _), own in zip(answers, library, strict=True)]
    return {"clients": clients, "requests": len(latencies), "ok": ok, "wall_s": wall,
            "library_ms": statistics.median(library) if library else float("nan"),
            "library_p99_ms": pct(library, 99), "rest_p50_ms": pct(rest, 50),
            "rest_p99_ms": pct(rest, 99),
            "rps": ok / wall, "p50_ms": 1000 * pct(latencies, 50),
            "p99_ms": 1000 * pct(latencies, 99), "statuses": statuses,
            "client_cpu_ms": 1000 * cpu / max(len(latencies), 1)}


async def warm_up(url: str, body: bytes, processes: int) -> None:
    """Two requests per worker process at once, so that every process has flattened the
    mesh before the clock starts (a fresh worker's first call of a size is slower)."""
    await load(url, body, processes + 1, 2 * processes, 60.0)


def upload_ms(base_url: str, repeat: int, **kw) -> tuple[float, float, httpx.Response]:
    """Median and last end-to-end time of ``repeat`` POSTs, ms, and the last response."""
    times, r = [], None
    with httpx.Client(base_url=base_url, timeout=300) as client:
        for _ in range(repeat):
            t = time.perf_counter()
            r = client.post(**kw)
            r.read()
            times.append(1000 * (time.perf_counter() - t))
            assert r.status_code == 200, r.text[:300]
    return statistics.median(times), times[-1], r


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--requests", type=int, default=600, help="per concurrency level")
    p.add_argument("--budget", type=float, default=12.0, help="seconds per level")
    p.add_argument("--repeat", type=int, default=3, help="100k-face repetitions")
    p.add_argument("--relax", help="the 1k-face requests' relax (default: the default "
                   "options); 'none', the map alone, is the ceiling of any release")
    p.add_argument("--small-only", action="store_true",
                   help="only the 1k-face levels (skip the 100k-face parse, serialise and "
                   "upload sections)")
    args = p.parse_args()
    small_options = {} if args.relax is None else {"relax": args.relax}

    small_v, small_f = sheet(24)  # 1058 faces
    big_v, big_f = sheet(224)  # 99458 faces
    small_body = orjson.dumps({"vertices": small_v, "faces": small_f, **small_options},
                              option=orjson.OPT_SERIALIZE_NUMPY)
    big_body = orjson.dumps({"vertices": big_v, "faces": big_f},
                            option=orjson.OPT_SERIALIZE_NUMPY)
    big_obj = obj_bytes(big_v, big_f)
    print(f"cores {len(os.sched_getaffinity(0))}; 1k mesh {len(small_f)} faces "
          f"({len(small_body)} B JSON); 100k mesh {len(big_f)} faces "
          f"({len(big_body) / 1e6:.1f} MB JSON, {len(big_obj) / 1e6:.1f} MB OBJ)")

    if not args.small_only:
        # 3. parse / serialise paths, in this process
        t = time.perf_counter()
        d = orjson.loads(big_body)
        np.asarray(d["vertices"], dtype=np.float64)
        np.asarray(d["faces"], dtype=np.int64)
        fast_parse = 1000 * (time.perf_counter() - t)
        t = time.perf_counter()
        m = FlattenRequest.model_validate_json(big_body)
        np.asarray(m.vertices, dtype=np.float64)
        np.asarray(m.faces, dtype=np.int64)
        pyd_parse = 1000 * (time.perf_counter() - t)
        t = time.perf_counter()
        m = FlattenRequest.model_validate(json.loads(big_body))
        fastapi_parse = 1000 * (time.perf_counter() - t)
        result = flatten_arrays(big_v, big_f)
        t = time.perf_counter()
        document_encode(result)
        fast_dump = 1000 * (time.perf_counter() - t)
        t = time.perf_counter()
        json.dumps(document(result), default=np.ndarray.tolist)
        std_dump = 1000 * (time.perf_counter() - t)
        print("\n100k-face JSON, parse to numpy (ms): "
              f"orjson+numpy {fast_parse:.0f} | pydantic model_validate_json {pyd_parse:.0f} "
              f"| json.loads+pydantic (FastAPI's body path) {fastapi_parse:.0f}")
        print(f"100k-face JSON, serialise the response (ms): orjson from numpy {fast_dump:.0f} "
              f"| json.dumps(document()) {std_dump:.0f}")
        # The parsed documents hold ~10^6 Python objects: drop them, or every later allocation-
        # heavy step here (the OBJ reader) pays for the garbage collector walking them.
        del d, m, result
        gc.collect()

    small_core = core_ms(small_v, small_f, 50, small_options)

    workers = len(os.sched_getaffinity(0))
    # what uvicorn picks in the server (same interpreter and packages): UVICORN_LOOP and
    # UVICORN_HTTP if set (e.g. asyncio and h11, to compare), else the C ones if installed
    loop_name = os.environ.get("UVICORN_LOOP") or (
        "uvloop" if importlib.util.find_spec("uvloop") else "asyncio")
    http_name = os.environ.get("UVICORN_HTTP") or (
        "httptools" if importlib.util.find_spec("httptools") else "h11")
    bare_before = bare_pool_rps(workers, 300, small_options)
    server = Server(max_jobs=256, workers=workers)
    try:
        print(f"\nuvicorn's loop {loop_name}, HTTP parser {http_name}")
        print(f"1k-face mesh, POST /v1/flatten with {workers} workers, options "
              f"{small_options or 'default'}. Peers: core alone "
              f"{small_core:.1f} ms/mesh ({1000 / small_core:.0f}/s on one core); "
              f"{workers} bare processes (no HTTP) {bare_before:.0f} meshes/s")
        bare = bare_before
        asyncio.run(warm_up(server.url, small_body, workers + 1))  # + the small-mesh lane
        print(f"{'clients':>7} {'requests':>8} {'ok':>5} {'req/s':>7} {'p50 ms':>7} "
              f"{'p99 ms':>7} {'cpu ms/req: server':>19} {'workers':>8} {'client':>7}"
              f" {'library ms':>10}  req/s / bare")
        for clients in (1, 8, 32):
            if clients == 1:  # the bar's core time, next to the level it judges
                core_times = core_samples(small_v, small_f, 25, small_options)
            main0, work0 = server_cpu(server.proc.pid)
            s = asyncio.run(load(server.url, small_body, clients, args.requests, args.budget))
            main1, work1 = server_cpu(server.proc.pid)
            if clients == 1:
                core_times += core_samples(small_v, small_f, 25, small_options)
            n = max(s["requests"] + clients, 1)  # the warm-up's requests count in the CPU
            print(f"{s['clients']:>7} {s['requests']:>8} {s['ok']:>5} {s['rps']:>7.1f} "
                  f"{s['p50_ms']:>7.1f} {s['p99_ms']:>7.1f} {1000 * (main1 - main0) / n:>19.2f} "
                  f"{1000 * (work1 - work0) / n:>8.2f} {s['client_cpu_ms']:>7.2f}"
                  f" {s['library_ms']:>10.1f}  {s['rps'] / bare:.2f}"
                  + ("" if set(s["statuses"]) == {200} else f"  {s['statuses']}"))
            if clients == 1:
                one = s
        bar_core = statistics.median(core_times)
        print(f"  one client's p99 {one['p99_ms']:.1f} ms against 1.5 x core + 5 ms = "
              f"{1.5 * bar_core + 5:.1f} ms (core {bar_core:.1f} ms in this process, timed "
              f"just before and after that level; the workers' own time for the call in "
              f"it: {one['library_ms']:.1f} ms)")
        print(f"  one client, per answer: the library's own time median "
              f"{one['library_ms']:.1f}, p99 {one['library_p99_ms']:.1f} ms; the rest of the "
              f"request (its latency less its library time) median {one['rest_p50_ms']:.1f}, "
              f"p99 {one['rest_p99_ms']:.1f} ms")

        bare_after = bare_pool_rps(workers, 300, small_options)
        print(f"  (bare processes again after the runs: {bare_after:.0f} meshes/s; the "
              "machine's other load moves both)")
        if args.small_only:
            return 0
        # Interleaved (core, upload, core, upload, ...) so that both sides of each ratio
        # see the same load from whatever else runs on the machine.
        rows: dict[str, list[float]] = {k: [] for k in
                                        ("core", "json", "core_obj", "obj", "worker", "rest")}
        for _ in range(args.repeat):
            rows["core"].append(core_ms(big_v, big_f, 1))
            json_ms, _, r = upload_ms(server.url, 1, url="/v1/flatten", content=big_body,
                                      headers={"Content-Type": "application/json"})
            inner = r.json()["timings_ms"]
            rows["json"].append(json_ms)
            rows["worker"].append(inner["parse"] + inner["total"])
            rows["rest"].append(json_ms - inner["parse"] - inner["total"])
            t = time.perf_counter()
            flatten_arrays(*read_arrays(big_obj, "obj"))
            rows["core_obj"].append(1000 * (time.perf_counter() - t))
            obj_ms, _, _ = upload_ms(server.url, 1, url="/v1/flatten/file",
                                     files={"file": ("sheet.obj", big_obj)})
            rows["obj"].append(obj_ms)
        med = {k: statistics.median(v) for k, v in rows.items()}
        print(f"\n100k-face upload, end to end (medians of {args.repeat}, interleaved):")
        print(f"  JSON body : {med['json']:7.0f} ms vs core {med['core']:7.0f} ms -> ratio "
              f"{med['json'] / med['core']:.2f}; in the worker: parse + core "
              f"{med['worker']:.0f} ms, so HTTP both ways + IPC + encoding "
              f"{med['rest']:.0f} ms")
        print(f"  OBJ upload: {med['obj']:7.0f} ms vs core read+flatten {med['core_obj']:7.0f} "
              f"ms -> ratio {med['obj'] / med['core_obj']:.2f}")
    finally:
        server.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
