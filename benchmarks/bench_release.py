"""Speed of the release: the default pipeline against its own map, and the ARAP release
against libigl's ARAP.

1. The default pipeline (best start + ``relax=metric`` under ``relax_time_limit="auto"``)
   against ``relax="none"`` (the map) on height fields of about 1k, 10k, 100k and 1M faces,
   each case in its own process set up as a service worker (its thread limits and
   allocator), so its peak RSS is its own: wall seconds (median of ``--repeats``), peak RSS,
   E_S and E_C, and the ratios default / map (issue 12's targets: 1k faces in 15 ms, 100k
   in 2 s, 1M in 30 s, within 1.5x the map's peak memory).
2. ARAP: the 1M-vertex height field ``z = 0.3 sin(x) cos(y)`` (1000 x 1000 grid, 2M faces); both
start from the same fixed-circle map and run the same number of local/global iterations.
Times include each side's precomputation (matrix build and factorisation) and exclude the
start. The machine is shared, so the two sides alternate ``--rounds`` times (the best time
of each counts) and CPU seconds (user + system, this process) are reported beside them.
numpy's transparent-huge-page advice is off for the whole run (both sides) unless
``NUMPY_MADVISE_HUGEPAGE`` is set: on this VM a huge-page fault costs about twice the
4 KiB faults it replaces, seconds of the release's setup. Heavy (a few GiB, minutes)::

    .venv/bin/python benchmarks/bench_release.py --write    # n = 1000, 10 iterations
    .venv/bin/python benchmarks/bench_release.py --n 300    # a quick look
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")  # read when numpy is imported

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
import peers  # noqa: E402

from flatten_core import FlattenOptions, Mesh, flatten, shapes  # noqa: E402
from flatten_core.metrics import measure  # noqa: E402
from flatten_core.release.budget import Budget  # noqa: E402
from flatten_core.release.local_global import ArapRelease  # noqa: E402
from flatten_core.release.recipes import iterate  # noqa: E402

DOC = Path(__file__).resolve().parents[1] / "docs" / "release_speed.md"


#: Height-field sides of part 1: about 1k, 10k, 100k and 1M faces.
SIDES = (23, 71, 224, 708)
#: Issue 12's seconds for the default at these face counts (``None``: no target).
TARGET_S = {23: 0.015, 71: None, 224: 2.0, 708: 30.0}
#: Issue 12's bound on the default's peak memory, as a multiple of the map's.
TARGET_MEMORY = 1.5


def _case(side: int, relax: str, repeats: int) -> dict:
    """One case, in this (child) process: the default or the map of a height field."""
    from flatten_core import flatten_arrays
    from flatten_core.release import kernels
    from service.executor import settle_memory, tune_allocator

    tune_allocator()
    kernels.warm()
    v, f = shapes.height_field(n=side)
    options = FlattenOptions() if relax == "default" else FlattenOptions(relax="none")
    flatten_arrays(*shapes.height_field(n=8), 0, options)  # imports and first calls
    baseline = settle_memory(None)
    times = []
    for _ in range(repeats):
        r = None  # a worker holds no earlier answer while it computes the next
        settle_memory(baseline)  # as a worker does between calls
        t0 = time.perf_counter()
        r = flatten_arrays(v, f, 0, options)
        times.append(time.perf_counter() - t0)
    return {"side": side, "relax": relax, "faces": len(f), "seconds": float(np.median(times)),
            "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "es": r.metrics.area_error, "ec": r.metrics.shape_error,
            "flips": r.metrics.flipped_faces,
            "iterations": r.relax.iterations if r.relax else 0,
            "stop": r.relax.stop if r.relax else ""}


def _spawn(side: int, relax: str, repeats: int) -> dict:
    from service.executor import worker_environ

    cmd = [sys.executable, str(Path(__file__).resolve()), "--case",
           json.dumps([side, relax, repeats])]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True,
                         env={**os.environ, **worker_environ(1)})
    return json.loads(out.stdout.strip().splitlines()[-1])


def default_table(sides: tuple[int, ...], repeats: int) -> list[str]:
    """Part 1, printed as it goes; returns its markdown lines."""
    lines = ["## The default against its map", "",
             "Height field z = 0.3 sin(x) cos(y) on a side x side grid; each case in its own "
             "process set up as a service worker (one thread, its allocator); seconds are "
             f"the median of {repeats} calls of `flatten_arrays` (validation to metrics), "
             "peak RSS the process's. The default stops its release at about 5x the "
             "initial map's time from the start (`relax_time_limit=\"auto\"`), so its "
             "result depends on "
             "the machine's speed and load.", "",
             "| faces | map s | default s | x map | target s | map RSS MB | default RSS MB "
             "| x map | map E_S / E_C | default E_S / E_C | release |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---|---|---|"]
    for side in sides:
        m = _spawn(side, "none", repeats)
        d = _spawn(side, "default", repeats)
        target = TARGET_S.get(side)
        row = (f"| {d['faces']} | {m['seconds']:.4f} | {d['seconds']:.4f} | "
               f"{d['seconds'] / m['seconds']:.1f} | {'' if target is None else target} | "
               f"{m['rss_mb']:.0f} | {d['rss_mb']:.0f} | {d['rss_mb'] / m['rss_mb']:.2f} | "
               f"{m['es']:.4g} / {m['ec']:.4g} | {d['es']:.4g} / {d['ec']:.4g} | "
               f"{d['iterations']} it, {d['stop']} |")
        print(row, flush=True)
        lines.append(row)
    return lines + [""]


def _ours(mesh: Mesh, start, iterations: int) -> dict:
    """Our ARAP release (its factorisation inside the timing): seconds, CPU, setup, map."""
    t0, c0 = time.perf_counter(), time.process_time()
    arap = ArapRelease(mesh.vertices, mesh.faces)
    t_pre = time.perf_counter() - t0
    uv, info = iterate(arap, start, Budget(iterations), tolerance=1e-300)
    t, c = time.perf_counter() - t0, time.process_time() - c0
    per = 1000 * (t - t_pre) / info["iterations"]
    print(f"ours   arap: {info['iterations']} iterations, {t:.2f} s (precompute {t_pre:.2f} s, "
          f"{per:.0f} ms/iteration; CPU {c:.2f} s)", flush=True)
    return {"t": t, "cpu": c, "pre": t_pre, "per": per, "uv": uv}


def _igl(mesh: Mesh, start, iterations: int) -> dict:
    """libigl's ARAP (peers.igl_arap times precomputation and solve): seconds, CPU, map."""
    c0 = time.process_time()
    uv, t = peers.igl_arap(mesh.vertices, mesh.faces, iterations, init=start)
    c = time.process_time() - c0
    print(f"libigl arap: {iterations} iterations, {t:.2f} s (CPU {c:.2f} s)", flush=True)
    return {"t": t, "cpu": c, "uv": uv}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="grid side (n x n vertices)")
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=2,
                    help="alternate ours and libigl this many times; the best of each counts")
    ap.add_argument("--write", action="store_true", help=f"write {DOC.name}")
    ap.add_argument("--sides", type=int, nargs="*", default=list(SIDES),
                    help="height-field sides of part 1 (none: skip it)")
    ap.add_argument("--repeats", type=int, default=3, help="calls per case of part 1")
    ap.add_argument("--no-arap", action="store_true", help="skip part 2")
    ap.add_argument("--case", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.case:
        print(json.dumps(_case(*json.loads(args.case))))
        return
    head = ["# Release speed", "",
            "Generated by `.venv/bin/python benchmarks/bench_release.py --write` (one run, "
            "this machine: 2 cores shared with other jobs).", ""]
    part1 = default_table(tuple(args.sides), args.repeats) if args.sides else []
    if args.no_arap:
        if args.write:
            DOC.write_text("\n".join(head + part1), encoding="utf-8")
            print(f"wrote {DOC}")
        return
    v, f = shapes.height_field(n=args.n)
    mesh = Mesh.from_arrays(v, f)
    print(f"height field: {mesh.n_vertices} vertices, {mesh.n_faces} faces", flush=True)
    t0 = time.perf_counter()
    start = flatten(mesh, FlattenOptions(method="fixed_circle", relax="none")).uv
    print(f"start (fixed circle): {time.perf_counter() - t0:.2f} s", flush=True)
    rounds = [(_ours(mesh, start, args.iterations), _igl(mesh, start, args.iterations))
              for _ in range(args.rounds)]
    ours = min((r[0] for r in rounds), key=lambda x: x["t"])
    igl = min((r[1] for r in rounds), key=lambda x: x["t"])
    m = measure(mesh.vertices, mesh.faces, ours["uv"], mesh.edges)
    m2 = measure(mesh.vertices, mesh.faces, igl["uv"], mesh.edges)
    print(f"ours   E_S {m.area_error:.4g} E_C {m.shape_error:.4g} flips {m.flipped_faces}; "
          f"libigl E_S {m2.area_error:.4g} E_C {m2.shape_error:.4g} flips {m2.flipped_faces}")
    ratio = ours["t"] / igl["t"]
    cpu_ratio = min(r[0]["cpu"] for r in rounds) / min(r[1]["cpu"] for r in rounds)
    each = ", ".join(f"{a['t']:.2f} / {b['t']:.2f} s = {a['t'] / b['t']:.3f}" for a, b in rounds)
    print(f"ratio ours / libigl (best of {args.rounds}): {ratio:.3f} (target <= 0.25); "
          f"CPU {cpu_ratio:.3f}; rounds: {each}")
    if args.write:
        DOC.write_text("\n".join(head + part1 + [
            "## ARAP against libigl's", "",
            "Height field z = 0.3 sin(x) "
            f"cos(y), {mesh.n_vertices} vertices, {mesh.n_faces} faces; both start from the "
            f"same fixed-circle map and run {args.iterations} ARAP local/global iterations; "
            "times include each side's precomputation, not the start. The two sides "
            f"alternate {args.rounds} times and the best time of each is shown; CPU is this "
            "process's user + system time over the same span. NUMPY_MADVISE_HUGEPAGE="
            f"{os.environ['NUMPY_MADVISE_HUGEPAGE']} for the whole run (see the script).", "",
            "| | seconds | CPU s | ms / iteration | E_S | E_C | flipped |",
            "|---|---:|---:|---:|---:|---:|---:|",
            f"| ours (`relax='arap'`) | {ours['t']:.2f} | {ours['cpu']:.2f} | "
            f"{ours['per']:.0f} (+ {ours['pre']:.2f} s setup) | "
            f"{m.area_error:.4g} | {m.shape_error:.4g} | {m.flipped_faces} |",
            f"| libigl `arap_precomputation` + `arap_solve` | {igl['t']:.2f} | "
            f"{igl['cpu']:.2f} | | {m2.area_error:.4g} | {m2.shape_error:.4g} | "
            f"{m2.flipped_faces} |", "",
            f"Ratio ours / libigl: **{ratio:.3f}** (issue 3's target: at most 0.25); in CPU "
            f"time {cpu_ratio:.3f}. Each round (ours / libigl): {each}.", ""]),
            encoding="utf-8")
        print(f"wrote {DOC}")


if __name__ == "__main__":
    main()
