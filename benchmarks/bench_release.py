"""Speed of the release: the default pipeline against its own map, and the ARAP release
against libigl's ARAP.

1. The default pipeline (best start + ``relax=metric``, stopping on work done) against
   ``relax="none"`` (the map) on height fields of about 1k, 10k, 100k and 1M faces,
   each case in its own process set up as a service worker (its thread limits and
   allocator), so its peak RSS is its own: CPU seconds of its one thread (median of
   ``--repeats``), peak RSS,
   E_S and E_C, and the ratios default / map (issue 26's targets: 100k in 2 s, 1M in 30 s,
   within 1.5x the map's peak memory).
2. Where the default's time goes (``--stages``): on the study meshes, the CPU seconds of
   each stage (the initial maps and their choice, the best start, the stretch re-solves,
   the opening and springs, the polish) beside libigl's harmonic map + 5 SLIM iterations
   in the same process, and the cost of each step of one polish iteration.
3. ARAP: the 1M-vertex height field ``z = 0.3 sin(x) cos(y)`` (1000 x 1000 grid, 2M faces); both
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
from worker import as_a_worker  # noqa: E402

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
        t0 = time.process_time()  # CPU: one thread, the load of other jobs left out
        r = flatten_arrays(v, f, 0, options)
        times.append(time.process_time() - t0)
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
             f"CPU seconds of that one thread, the median of {repeats} calls of "
             "`flatten_arrays` (validation to metrics), "
             "peak RSS the process's. The default's release stops on work done "
             "(`relax_tolerance`, `relax_iterations`): the same pattern on any machine.", "",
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


#: Study meshes of part 2 (those present) and how often each is flattened.
STAGE_MESHES = ("nefertiti.off", "sphere_cap", "hand_lowres.obj", "three_peaks.off",
                "height_field", "camelhead.off", "bull_1.obj", "face.obj")


def _stage_clock(acc: dict[str, float]):
    """Wrap the pipeline's stages so each adds its CPU seconds to ``acc``; returns undo.
    The release's ``iterate`` counts as the opening (symmetric Dirichlet) or the springs
    by its stepper."""
    import flatten_core.pipeline as pipeline
    from flatten_core.release import recipes
    from flatten_core.release.symmetric_dirichlet import SymmetricDirichletRelease

    def iterated(a) -> str:
        return "opening" if isinstance(a[0], SymmetricDirichletRelease) else "springs"

    spots = [(pipeline, "choose_virtual_boundary", "maps"), (pipeline, "best_start",
             "best start"), (pipeline, "stretch_opened", "stretch"),
             (recipes, "iterate", iterated), (recipes, "polish", "polish"),
             (pipeline, "measure", "metrics")]
    saved = []
    for module, name, label in spots:
        fn = getattr(module, name)
        saved.append((module, name, fn))

        def timed(*a, _fn=fn, _label=label, **k):
            t0 = time.process_time()
            try:
                return _fn(*a, **k)
            finally:
                key = _label(a) if callable(_label) else _label
                acc[key] = acc.get(key, 0.0) + time.process_time() - t0
        setattr(module, name, timed)
    return lambda: [setattr(m, n, f) for m, n, f in saved]


def _polish_steps(mesh: Mesh, uv: np.ndarray) -> dict[str, float]:
    """Microseconds of each step of one polish iteration at ``uv`` (median of 50)."""
    from flatten_core.release import kernels
    from flatten_core.release.metric import MetricRelease, _direction, _Memory

    obj = MetricRelease(mesh.vertices, mesh.faces)
    obj.max_strain = 1e3
    _, g = obj.evaluate(uv, 1e-3)
    pairs = _Memory(len(uv))
    rng = np.random.default_rng(0)
    k = obj._spring.matrix
    for _ in range(10):
        a = rng.normal(size=uv.shape)
        a[obj._spring.pin] = 0.0
        pairs.offer(uv + a, uv, g + 2.0 * a, g, k)
    d, _ = _direction(g, pairs, obj)
    rhs, solve, _ = obj._preconditioner()
    guarded = np.ones(mesh.n_faces, dtype=bool)
    steps = {"value": lambda: obj.evaluate(uv, 1e-3, gradient=False),
             "gradient": lambda: obj.gradient(uv, 1e-3),
             "preconditioner solve": solve,
             "direction (all of it)": lambda: _direction(g, pairs, obj),
             "flip-free bound": lambda: kernels.flip_free_bound(uv, d, obj.faces, guarded,
                                                                1.25)}
    out = {}
    for label, fn in steps.items():
        times = []
        for _ in range(50):
            t0 = time.process_time()
            fn()
            times.append(time.process_time() - t0)
        out[label] = 1e6 * float(np.median(times))
    return out


def stage_table() -> list[str]:
    """Part 2, printed as it goes; returns its markdown lines."""
    import bench_accuracy

    from flatten_core import flatten_arrays
    from flatten_core.release import kernels

    kernels.warm()
    lines = ["## Where the default's time goes", "",
             "CPU seconds of each stage of the default's whole call (`flatten_arrays`: "
             "validation to metrics; `other` is validation, the Laplacians and the "
             "factorisations the stages share; `maps` includes the best start's rival "
             "maps, the fixed circle's and LSCM's, where the virtual boundary's search "
             "makes them first, below 50 000 vertices, to skip the node counts that cannot "
             "win) on the study meshes, one thread, in this "
             "process, beside libigl's harmonic map + 5 SLIM iterations timed the same "
             "way (the best of 3 of each on meshes under 20k faces). CPU time, not wall "
             "time: the machine is shared, and a process's own CPU seconds vary far less "
             "with the load.", "",
             "| mesh | faces | default s | slim-5 s | x slim-5 | maps | best start | "
             "stretch | opening | springs | polish | metrics | other | iterations |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    steps_rows = []
    for name in STAGE_MESHES:
        mesh = bench_accuracy.load(name)
        if mesh is None:
            continue
        runs = 3 if mesh.n_faces < 20000 else 1
        best = None
        for _ in range(runs):
            acc: dict[str, float] = {}
            undo = _stage_clock(acc)
            try:
                t0 = time.process_time()
                r = flatten_arrays(mesh.vertices, mesh.faces)
                total = time.process_time() - t0
            finally:
                undo()
            if best is None or total < best[0]:
                best = (total, acc, r)
        slim = min(_slim_cpu(mesh) for _ in range(runs))
        total, acc, r = best
        other = total - sum(acc.values())
        cells = " | ".join(f"{acc.get(k, 0.0):.3f}" for k in (
            "maps", "best start", "stretch", "opening", "springs", "polish", "metrics"))
        row = (f"| {name} | {mesh.n_faces} | {total:.3f} | {slim:.3f} | "
               f"{total / slim:.2f} | {cells} | {other:.3f} | {r.relax.iterations} "
               f"({r.relax.warm_start_iterations} before the polish) |")
        print(row, flush=True)
        lines.append(row)
        steps_rows.append((name, mesh.n_faces, _polish_steps(mesh, r.uv)))
    lines += ["", "One polish iteration, step by step (microseconds, median of 50, at the "
              "default's pattern): an iteration evaluates the value once per line-search "
              "trial (one to three), the gradient once, and the direction once (the "
              "preconditioner's solve in place and the L-BFGS loops; the product with its "
              "matrix is in the update of the memory, once an iteration).", "",
              "| mesh | faces | " + " | ".join(steps_rows[0][2]) + " |",
              "|---|---:|" + "---:|" * len(steps_rows[0][2])]
    for name, faces, st in steps_rows:
        lines.append(f"| {name} | {faces} | " + " | ".join(f"{x:.0f}" for x in st.values())
                     + " |")
    return lines + [""]


def _slim_cpu(mesh: Mesh) -> float:
    """CPU seconds of libigl's harmonic map + 5 SLIM iterations on ``mesh``."""
    t0 = time.process_time()
    peers.igl_slim(mesh.vertices, mesh.faces, 5, peers.harmonic_init(mesh.vertices,
                                                                      mesh.faces))
    return time.process_time() - t0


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
    ap.add_argument("--stages", action="store_true",
                    help="part 2: where the default's time goes on the study meshes")
    ap.add_argument("--no-arap", action="store_true", help="skip part 3")
    ap.add_argument("--case", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.case:
        print(json.dumps(_case(*json.loads(args.case))))
        return
    head = ["# Release speed", "",
            "Generated by `.venv/bin/python benchmarks/bench_release.py --write` (one run, "
            "this machine: 2 cores shared with other jobs). Times of the default are CPU "
            "seconds of one thread (the process's user + system time, every library held "
            "to one thread as in the service's workers): on a shared machine they vary far "
            "less with the other jobs' load than wall time.", ""]
    if args.stages:  # (a new process: before anything runs)
        as_a_worker()
    part1 = default_table(tuple(args.sides), args.repeats) if args.sides else []
    if args.stages:
        part1 += stage_table()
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
