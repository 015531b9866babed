"""The command line, whole process: a 250k-vertex PLY in, the result on disk, against
libigl's Python doing the same in the same run.

Run ``.venv/bin/python benchmarks/bench_cli.py [--side 500] [--repeats 5]`` (needs the
``bench`` extra for libigl). It writes the height field (``--side`` squared vertices,
250k by default) as a binary PLY, then times whole processes, interleaved, each the
median of ``--repeats``:

flatten-mesh       ``flatten-mesh in.ply --relax none --n-v 64 -o out.json``: the paper's
                   map as published, JSON out (what a user's install runs: the console
                   script, the default threads)
flatten-mesh auto  the same with ``n_v=auto`` (three solves, the best kept)
libigl             ``python -c``: trimesh load (``process=False``), ``boundary_loop``,
                   ``map_vertices_to_circle``, ``harmonic(..., 1)``, ``np.save``
--help             ``flatten-mesh --help``

and the split of our process (imports, read, flatten, write), timed inside one more
run. Then the solvers that install from wheels, on the million-vertex height field's
system (``--solver-side``, 1000 by default; ``benchmarks/bench_wheel_solvers.py``): what
``make install`` should get. It prints the tables and rewrites ``docs/cli_speed.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

from bench_wheel_solvers import describe  # noqa: E402
from bench_wheel_solvers import measure as measure_solvers  # noqa: E402
from meshes import height_field  # noqa: E402

BIN = Path(sys.executable).parent
DOC = ROOT / "docs" / "cli_speed.md"

IGL = """
import sys, numpy as np, trimesh, igl
m = trimesh.load(sys.argv[1], process=False)
v, f = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
bnd = igl.boundary_loop(f)
uv = igl.harmonic(v, f, bnd, igl.map_vertices_to_circle(v, bnd), 1)
np.save(sys.argv[2], uv)
"""

SPLIT = """
import sys, time
t0 = time.perf_counter()
from flatten_core.cli import main
from flatten_core.mesh.io import read_arrays
from flatten_core import document, flatten_arrays
from flatten_core.options import FlattenOptions
t1 = time.perf_counter()
v, f = read_arrays(sys.argv[1])
t2 = time.perf_counter()
r = flatten_arrays(v, f, 0, FlattenOptions(relax="none", n_v=64))
t3 = time.perf_counter()
open(sys.argv[2], "wb").write(document.encode(r))
t4 = time.perf_counter()
import json
print(json.dumps({"import": t1 - t0, "read": t2 - t1, "flatten": t3 - t2, "write": t4 - t3,
                  "solve_ms": r.timings_ms["solve"], "stages_ms": r.timings_ms}))
"""


INPROCESS = """
import json, resource, sys, time
sys.path.insert(0, sys.argv[2])
from meshes import height_field
from flatten_core import flatten_arrays
from flatten_core.options import FlattenOptions
from flatten_core.solve import auto_backend
v, f = height_field(int(sys.argv[1]))
t0 = time.perf_counter()
r = flatten_arrays(v, f, 0, FlattenOptions(relax="none", n_v=64))
t = time.perf_counter() - t0
print(json.dumps({"n": len(v), "s": t, "backend": auto_backend(len(v)),
                  "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def _in_process(side: int) -> dict:
    """The 1M pipeline in one process on this install (default threads): time, peak RSS."""
    out = subprocess.run([sys.executable, "-c", INPROCESS, str(side), str(HERE)],
                         check=True, capture_output=True, text=True, cwd=str(ROOT)).stdout
    return json.loads(out.strip().splitlines()[-1])


def _time(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   cwd=str(ROOT))
    return time.perf_counter() - t0


def _write_ply(path: Path, side: int) -> tuple[int, int]:
    import trimesh

    v, f = height_field(side)
    trimesh.Trimesh(v, f, process=False).export(path, file_type="ply", encoding="binary")
    return len(v), len(f)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--side", type=int, default=500)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--solver-side", type=int, default=1000,
                   help="height field side of the solver comparison (0: skip it)")
    p.add_argument("--solver-repeats", type=int, default=3)
    p.add_argument("--no-write", action="store_true", help="do not rewrite docs/cli_speed.md")
    args = p.parse_args(argv)
    from flatten_core.solve import auto_backend

    tmp = Path(tempfile.mkdtemp(prefix="bench-cli-"))
    ply = tmp / "in.ply"
    n_v, n_f = _write_ply(ply, args.side)
    cases = {
        "flatten-mesh": [str(BIN / "flatten-mesh"), str(ply), "--relax", "none", "--n-v", "64",
                         "-o", str(tmp / "out.json")],
        "flatten-mesh auto": [str(BIN / "flatten-mesh"), str(ply), "--relax", "none",
                              "-o", str(tmp / "auto.json")],
        "libigl": [sys.executable, "-c", IGL, str(ply), str(tmp / "uv.npy")],
        "--help": [str(BIN / "flatten-mesh"), "--help"],
    }
    # The package's bytecode, as pip writes it on a wheel install: with
    # PYTHONDONTWRITEBYTECODE set (some shells and CI set it) an editable install would
    # compile every module of ours from source in every run, which no user's install does.
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(ROOT / "flatten_core")],
                   check=True, stdout=subprocess.DEVNULL)
    for cmd in cases.values():  # warm the page cache
        _time(cmd)
    times: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(args.repeats):
        for name, cmd in cases.items():
            times[name].append(_time(cmd))
    med = {k: float(np.median(t)) for k, t in times.items()}
    split = json.loads(subprocess.run([sys.executable, "-c", SPLIT, str(ply),
                                       str(tmp / "split.json")], check=True,
                                      capture_output=True, text=True,
                                      cwd=str(ROOT)).stdout.strip().splitlines()[-1])
    out_mb = (tmp / "out.json").stat().st_size / 1e6
    ratio = med["flatten-mesh"] / med["libigl"]
    lines = [
        f"{n_v} vertices, {n_f} faces (height field {args.side} x {args.side}, binary PLY "
        f"{ply.stat().st_size / 1e6:.1f} MB); JSON out {out_mb:.1f} MB",
        f"solver: {auto_backend(n_v)} (flatten_core.solve.auto_backend)",
    ]
    for name in cases:
        lines.append(f"{name:18s} median {med[name]:.3f} s  "
                     f"(runs {', '.join(f'{t:.2f}' for t in times[name])})")
    lines.append(f"flatten-mesh / libigl: {ratio:.2f} (target <= 0.5)")
    lines.append("our process, split: " + ", ".join(
        f"{k} {split[k]:.3f} s" for k in ("import", "read", "flatten", "write")))
    print("\n".join(lines), flush=True)
    big = _in_process(args.solver_side) if args.solver_side else None
    if big:
        print(f"in-process {big['n']} vertices: {big['s']:.2f} s, peak RSS "
              f"{big['rss_mb']:.0f} MB ({big['backend']})", flush=True)
    solvers = (measure_solvers(args.solver_side, args.solver_repeats,
                               log=lambda r: print(describe(r), flush=True))
               if args.solver_side else [])
    try:
        load = os.getloadavg()
    except OSError:  # pragma: no cover
        load = (float("nan"),) * 3
    if not args.no_write:
        DOC.write_text(_doc(args, n_v, n_f, med, times, split, ratio, auto_backend(n_v), load,
                            out_mb, solvers, big))
        print(f"wrote {DOC.relative_to(ROOT)}")
    return 0


def _solver_table(rows: list[dict], args) -> str:
    if not rows:
        return ""
    body = "\n".join(
        f"| `{r['solver']}` | {r['factor_s']:.2f} | {r['solve_s']:.2f} | {r['total_s']:.2f} | "
        f"{', '.join(f'{t:.2f}' for t in r['all_s'])} | {r['peak_rss_mb']:.0f} |"
        for r in sorted(rows, key=lambda r: r["total_s"]))
    return f"""
## The solver a plain install gets

The virtual-boundary system `L_II` of the height field, {rows[0]['n']} unknowns,
factorised and solved for both coordinates, one thread, each solver in its own process,
median of {args.solver_repeats} runs (`benchmarks/bench_wheel_solvers.py --side \
{args.solver_side}`, run by this script). Only solvers that install from wheels, with no
system library (scikit-sparse needs `apt-get install libsuitesparse-dev`). `cvxopt` is
ordered by the pipeline's nested dissection, `cvxopt_amd` by CHOLMOD's AMD, `superlu` is
scipy's, always there.

| solver | factorise, s | 2 solves, s | total, s | runs, s | peak RSS, MB |
|---|---:|---:|---:|---|---:|
{body}
"""


def _doc(args, n_v, n_f, med, times, split, ratio, backend, load, out_mb, solvers,
         big) -> str:
    runs = {k: ", ".join(f"{t:.2f}" for t in v) for k, v in times.items()}
    stages = ", ".join(f"{k} {v:.0f}" for k, v in split["stages_ms"].items())
    return f"""# The command line, whole process

Written by `.venv/bin/python benchmarks/bench_cli.py --side {args.side} --repeats \
{args.repeats}` (do not edit by hand; run it again). Machine: {platform.machine()}, \
{os.cpu_count()} cores, Python {platform.python_version()}, load average \
{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} at the end of the run.

The input is the height field z = 0.3 sin(x) cos(y), {n_v} vertices and {n_f} faces, as a
binary PLY; the output a file. Every figure is a whole process (start, imports, read,
compute, write), the median of {args.repeats} runs interleaved with the others, with the
environment a user's shell gives (the libraries' default threads). Our solver here:
`{backend}` (what `backend="auto"` picks on this install: `docs/methods.md`, Solver).

| process | median, s | runs, s |
|---|---|---|
| `flatten-mesh in.ply --relax none --n-v 64 -o out.json` | {med['flatten-mesh']:.3f} | \
{runs['flatten-mesh']} |
| `flatten-mesh in.ply --relax none -o out.json` (n_v auto: three solves) | \
{med['flatten-mesh auto']:.3f} | {runs['flatten-mesh auto']} |
| libigl: trimesh load, `harmonic`, `np.save` | {med['libigl']:.3f} | {runs['libigl']} |
| `flatten-mesh --help` | {med['--help']:.3f} | {runs['--help']} |

**flatten-mesh / libigl: {ratio:.2f}** (target: at most 0.5). The JSON is {out_mb:.1f} MB
(uv, the planar mesh and the metrics) where libigl's `.npy` holds the uv alone.

Our process, split (one more run, timed inside): imports {split['import']:.3f} s, reading
the PLY {split['read']:.3f} s, validation and the map {split['flatten']:.3f} s, writing the
JSON {split['write']:.3f} s. The core's stages, ms: {stages}.
{_in_process_line(big)}{_solver_table(solvers, args)}"""


def _in_process_line(big: dict | None) -> str:
    if not big:
        return ""
    return f"""
## A million vertices in one process

`flatten_arrays` on the height field, {big['n']} vertices (validation, the virtual
boundary with `n_v=64`, `relax=none`, metrics), the default threads, solver
`{big['backend']}`: {big['s']:.2f} s, peak RSS of the whole process {big['rss_mb']:.0f} MB
(target: within 1.5 GB).
"""


if __name__ == "__main__":
    sys.exit(main())
