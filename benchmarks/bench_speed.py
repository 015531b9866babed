"""Speed of flatten_core against libigl, and of the sparse solvers, in one run.

Run ``make bench`` (or ``.venv/bin/python benchmarks/bench_speed.py``). Every case runs in
its own subprocess so that its peak RSS is its own; each figure is the median of several
runs inside that process (the mesh is built or read before the clock starts). The script
prints the tables and the target checks, and writes ``docs/performance.md`` and
``docs/performance.png`` (time against faces, log-log) so the figures in the docs are
always the script's own.

Cases
-----
ours_vb      ``flatten_arrays`` with ``virtual_boundary``, inverse distance, n_v = 64:
             arrays in, validation, boundary, assembly, solve, UV and metrics out.
ours_fc      the same with ``fixed_circle``.
igl_harmonic libigl ``boundary_loop`` + ``map_vertices_to_circle`` + ``harmonic(..., 1)``.
igl_tutte    libigl uniform Tutte: ``adjacency_matrix`` Laplacian + ``min_quad_with_fixed``.
solver:NAME  factorise + solve (2 right-hand sides) of the virtual-boundary system
             ``L_II`` of the height field, with ``flatten_core.solve.Factorization``
             (``superlu_colamd`` calls SuperLU with the COLAMD ordering directly;
             ``cvxopt`` is given the vertex positions, as the pipeline does;
             ``sksparse_nd`` is ``sksparse`` given the vertex positions, ordered by
             nested dissection as the pipeline does, ``sksparse`` is its AMD).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from meshes import DISK_MESHES, SHARED_MESHES, height_field  # noqa: E402

ROOT = HERE.parent
TOOLS = ("ours_vb", "ours_fc", "igl_harmonic", "igl_tutte")
SOLVERS = ("cvxopt", "sksparse_minimal", "sksparse", "sksparse_nd", "superlu",
           "superlu_colamd", "amg")
#: How a case's process is set up: as the service's workers (their allocator settings and
#: ``service.executor.worker_environ(1)``), with glibc's default allocator, or with the
#: numeric libraries' default threads (OpenMP, OpenBLAS).
VARIANTS = ("service", "default malloc", "default threads")
#: Height-field grid sides: about 10k, 100k and 1M vertices.
SIDES = (100, 316, 1000)


# ----------------------------------------------------------------------------- child side
def _mesh(spec: dict) -> tuple[np.ndarray, np.ndarray]:
    if spec["mesh"].startswith("height_field:"):
        return height_field(int(spec["mesh"].split(":")[1]))
    from flatten_core.mesh.io import read_arrays

    return read_arrays(SHARED_MESHES / spec["mesh"])


def _ours(v, f, method):
    from flatten_core.pipeline import FlattenOptions, flatten_arrays

    options = FlattenOptions(method=method, weights="inverse_distance", n_v=64, relax="none")
    result = flatten_arrays(v, f, 0, options)
    t = result.timings_ms
    return {"solve_ms": t["solve"], "total_ms": t["total"],
            "stages_ms": t, "area_error": result.metrics.area_error,
            "flipped": result.metrics.flipped_faces}


def _igl_harmonic(v, f):
    import igl

    bnd = igl.boundary_loop(f)
    bnd_uv = igl.map_vertices_to_circle(v, bnd.astype(np.int32))
    uv = igl.harmonic(v, f, bnd, bnd_uv, 1)
    return {"n_uv": int(len(uv))}


def _igl_tutte(v, f):
    import igl
    import scipy.sparse as sp

    bnd = igl.boundary_loop(f)
    bnd_uv = igl.map_vertices_to_circle(v, bnd.astype(np.int32))
    adj = igl.adjacency_matrix(f).astype(np.float64)
    q = sp.csc_matrix(sp.diags(np.asarray(adj.sum(axis=1)).reshape(-1)) - adj)
    uv = igl.min_quad_with_fixed(q, np.zeros((len(v), 2)), bnd, bnd_uv,
                                 sp.csc_matrix((0, len(v))), np.zeros((0, 2)), True)
    return {"n_uv": int(len(uv))}


def _system(v, f):
    """L_II and the right-hand side of the virtual-boundary map (as the pipeline builds it)."""
    from flatten_core.maps import boundary, weights
    from flatten_core.mesh import Mesh

    mesh = Mesh.from_arrays(v, f)
    loop = mesh.boundary_loop
    aug = boundary.virtual_boundary(v, f, loop, 64, boundary.virtual_radius(mesh.area, "default"),
                                    boundary.fit_frame(v, loop))
    lap = weights.laplacian(weights.edge_weight_matrix(
        aug.vertices, aug.faces, "inverse_distance",
        edges=boundary.augmented_edges(aug, mesh.edges)))
    n = aug.n_original
    return lap[:n, :n].tocsc(), -(lap[:n, n:] @ aug.virtual_uv), v


def _solver(name, a, rhs, points):
    import scipy.sparse.linalg as spla

    from flatten_core.solve import Factorization

    t0 = time.perf_counter()
    if name == "superlu_colamd":
        lu = spla.splu(a, permc_spec="COLAMD")
        t1 = time.perf_counter()
        x = lu.solve(rhs)
    else:
        fac = (Factorization(a, symmetric=True, backend="sksparse", points=points)
               if name == "sksparse_nd"
               # cvxopt as the pipeline runs it: ordered by the positions' nested dissection
               else Factorization(a, symmetric=True, backend=name,
                                  points=points if name == "cvxopt" else None))
        t1 = time.perf_counter()
        x = fac.solve(rhs)
    t2 = time.perf_counter()
    res = float(np.linalg.norm(rhs - a @ x) / np.linalg.norm(rhs))
    return {"factor_ms": 1000 * (t1 - t0), "solve_ms": 1000 * (t2 - t1), "residual": res}


def run_case(spec: dict) -> dict:
    """Run one case ``spec["repeats"]`` times in this process; figures and peak RSS.

    Every case, ours and libigl's alike, runs with the allocator settings of the
    service's worker processes (``service.executor.tune_allocator``, and
    ``settle_memory`` between runs) unless ``spec["variant"] == "default malloc"``.
    """
    tuned = spec.get("variant", "service") != "default malloc"
    if tuned:
        from service.executor import settle_memory, tune_allocator

        if not tune_allocator():
            raise RuntimeError("the worker allocator settings did not take (glibc only)")
    v, f = _mesh(spec)
    tool = spec["tool"]
    if tool.startswith("solver:"):
        a, rhs, points = _system(v, f)
        v = f = None  # only the system (and the positions) stay in memory
        fn = lambda: _solver(tool.split(":", 1)[1], a, rhs, points)  # noqa: E731
        n_v, n_f = spec["n_vertices"], spec["n_faces"]
    else:
        n_v, n_f = len(v), len(f)
        fn = {"ours_vb": lambda: _ours(v, f, "virtual_boundary"),
              "ours_fc": lambda: _ours(v, f, "fixed_circle"),
              "igl_harmonic": lambda: _igl_harmonic(v, f),
              "igl_tutte": lambda: _igl_tutte(v, f)}[tool]
    # Warm up on a tiny mesh: imports, library loads and first-call setup stay off the clock.
    if tool.startswith("solver:"):
        _solver(tool.split(":", 1)[1], *_system(*height_field(12)))
    else:
        {"ours_vb": lambda x, y: _ours(x, y, "virtual_boundary"),
         "ours_fc": lambda x, y: _ours(x, y, "fixed_circle"),
         "igl_harmonic": _igl_harmonic, "igl_tutte": _igl_tutte}[tool](*height_field(12))
    times, extras = [], []
    baseline = settle_memory(None) if tuned else None
    for _ in range(spec["repeats"]):
        if tuned:
            settle_memory(baseline)  # as a worker does after each call
        t0 = time.perf_counter()
        extras.append(fn())
        times.append(time.perf_counter() - t0)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    out = {"mesh": spec["mesh"], "tool": tool, "variant": spec.get("variant", "service"),
           "n_vertices": n_v, "n_faces": n_f,
           "times_s": times, "median_s": float(np.median(times)), "peak_rss_mb": rss_mb}
    median_run = extras[int(np.argsort(times)[len(times) // 2])]
    out.update(median_run)
    if tool.startswith("solver:"):
        out["factor_s"] = float(np.median([e["factor_ms"] for e in extras])) / 1000
        out["solve_s"] = float(np.median([e["solve_ms"] for e in extras])) / 1000
    if tool.startswith("ours"):
        out["solve_share"] = float(np.median([e["solve_ms"] / e["total_ms"] for e in extras]))
        from flatten_core.solve import auto_backend

        out["backend"] = auto_backend(n_v)  # the virtual-boundary map solves for all n_v
    return out


# ---------------------------------------------------------------------------- parent side
def _spawn(spec: dict, timeout: float) -> dict:
    from service.executor import worker_environ

    cmd = [sys.executable, str(Path(__file__).resolve()), "--case", json.dumps(spec)]
    threads = worker_environ(1)
    env = {k: v for k, v in os.environ.items() if k not in threads}
    if spec.get("variant", "service") != "default threads":
        env.update(threads)
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                              cwd=str(ROOT), env=env)
    except subprocess.TimeoutExpired:
        return {**spec, "error": f"timed out after {timeout:.0f} s"}
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["?"])[-1]
        return {**spec, "error": last[:200]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _machine() -> dict:
    info = {"python": platform.python_version(), "platform": platform.platform(),
            "cores": os.cpu_count()}
    try:
        with open("/proc/cpuinfo") as fh:
            names = [ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")]
        info["cpu"] = names[0] if names else platform.processor()
    except OSError:
        info["cpu"] = platform.processor()
    try:
        import psutil

        info["memory_gib"] = round(psutil.virtual_memory().total / 2**30, 1)
    except ImportError:
        pass
    info["load_average_at_start"] = [round(x, 2) for x in os.getloadavg()]
    import scipy

    info["numpy"], info["scipy"] = np.__version__, scipy.__version__
    for mod, dist in (("igl", "libigl"), ("cvxopt", "cvxopt"),
                      ("sksparse_minimal", "sksparse-minimal"),
                      ("sksparse", "scikit-sparse"), ("pyamg", "pyamg")):
        try:
            from importlib.metadata import version

            __import__(mod)
            info[dist] = version(dist)
        except Exception:  # noqa: BLE001 - absent or broken: say so
            info[dist] = "not installed"
    from flatten_core.solve import SMALL_SYSTEM, auto_backend, available_backends

    info["solver_backends"] = list(available_backends())
    info["auto_backend"] = (f"{auto_backend(SMALL_SYSTEM - 1)} below {SMALL_SYSTEM} unknowns, "
                            f"{auto_backend(SMALL_SYSTEM)} from there")
    return info


def _fmt_s(x: float | None) -> str:
    return "-" if x is None else (f"{x:.3f}" if x < 10 else f"{x:.1f}")


def _label(mesh: str, n_v: int) -> str:
    if mesh.startswith("height_field:"):
        return f"height field {n_v / 1000:.0f}k"
    return mesh


def _slope(ns, ts) -> float:
    return float(np.polyfit(np.log(ns), np.log(ts), 1)[0])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--case", help=argparse.SUPPRESS)
    p.add_argument("--sides", type=int, nargs="+", default=list(SIDES),
                   help="height-field grid sides (default: 100 316 1000)")
    p.add_argument("--repeats", type=int, default=3, help="runs per case (median)")
    p.add_argument("--solver-repeats-1m", type=int, default=1,
                   help="runs per solver case at 1M vertices (the slow SuperLU ones)")
    p.add_argument("--no-shared", action="store_true", help="skip ../shared meshes")
    p.add_argument("--no-solvers", action="store_true", help="skip the solver table")
    p.add_argument("--out", default=str(ROOT / "docs" / "performance.md"))
    p.add_argument("--timeout", type=float, default=600.0, help="seconds per case")
    args = p.parse_args(argv)
    if args.case:
        print(json.dumps(run_case(json.loads(args.case))))
        return 0

    started = time.time()
    machine = _machine()
    print("machine:", json.dumps(machine))
    results: list[dict] = []

    def run(spec: dict) -> dict:
        r = _spawn(spec, args.timeout)
        results.append(r)
        if "error" in r:
            print(f"  {spec['mesh']:<40} {spec['tool']:<24} ERROR {r['error']}", flush=True)
        else:
            tag = r["tool"] + ("" if r["variant"] == "service" else f" ({r['variant']})")
            print(f"  {_label(r['mesh'], r['n_vertices']):<40} {tag:<24} "
                  f"{r['median_s']:8.3f} s  {r['peak_rss_mb']:7.0f} MB", flush=True)
        return r

    print("height field, end to end:")
    for side in args.sides:
        for tool in TOOLS:
            run({"mesh": f"height_field:{side}", "tool": tool, "repeats": args.repeats})
    print("largest height field, ours with glibc's default allocator, then with the "
          "libraries' default threads:")
    for variant in VARIANTS[1:]:
        run({"mesh": f"height_field:{max(args.sides)}", "tool": "ours_vb",
             "repeats": args.repeats, "variant": variant})
    if not args.no_solvers:
        print("height field, solvers on L_II (virtual boundary, inverse distance):")
        from flatten_core.solve import available_backends

        backends = [s for s in SOLVERS if s == "superlu_colamd" or s in available_backends()
                    or (s == "sksparse_nd" and "sksparse" in available_backends())]
        for side in args.sides:
            reps = args.solver_repeats_1m if side >= 1000 else args.repeats
            for name in backends:
                run({"mesh": f"height_field:{side}", "tool": f"solver:{name}",
                     "repeats": reps, "n_vertices": side * side,
                     "n_faces": 2 * (side - 1) ** 2})
    if not args.no_shared and SHARED_MESHES.is_dir():
        print("disk meshes of ../shared, end to end:")
        for name in DISK_MESHES:
            if (SHARED_MESHES / name).exists():
                for tool in TOOLS:
                    run({"mesh": name, "tool": tool, "repeats": args.repeats})
    elapsed = time.time() - started
    machine["load_average_at_end"] = [round(x, 2) for x in os.getloadavg()]
    report = _report(results, machine, elapsed, args)
    print(report["text"])
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(report["markdown"])
    _plot(results, out.with_suffix(".png"))
    (out.parent / "performance.json").write_text(json.dumps(
        {"machine": machine, "results": results}, indent=1))
    print(f"wrote {out}, {out.with_suffix('.png')} and {out.parent / 'performance.json'}")
    return 0


def _by(results, mesh, tool, variant="service"):
    for r in results:
        if (r["mesh"] == mesh and r["tool"] == tool and "error" not in r
                and r.get("variant", "service") == variant):
            return r
    return None


def _report(results: list[dict], machine: dict, elapsed: float, args) -> dict:
    lines = []
    md = ["# Performance", "",
          "Written by `benchmarks/bench_speed.py` (`make bench`); do not edit by hand.",
          f"Run of {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
          f"{elapsed / 60:.1f} min in all.", "",
          "Each case runs in its own subprocess: *median* of the runs in it (mesh built or "
          "read before the clock starts), *peak RSS* of that process (Python, numpy, scipy "
          "and libigl included). Ours is end to end: arrays in, validation, boundary, "
          "assembly, solve, UV and metrics out; libigl's peers do no validation and no "
          "metrics. The ratio is ours / libigl harmonic on the same mesh, in the same run. "
          "The solve share is the pipeline's `solve` stage (sparse ordering, factorisation "
          "and solve of the one system) over its total; assembly is not in it.", "",
          "Every case, libigl's included, runs with the glibc malloc settings of the "
          "service's worker processes (`service.executor.tune_allocator`: blocks up to "
          "1 GiB from the heap, up to 1 GiB of freed memory kept, `malloc_trim` between "
          "runs past 64 MB above the idle size) and their thread limits "
          "(`service.executor.worker_environ(1)`: one OpenMP, OpenBLAS and MKL thread). "
          "The row *ours_vb, default malloc* is the same pipeline with glibc's defaults: "
          "each freed temporary over 32 MB goes back to the system, and its next "
          "allocation page-faults again. The row *ours_vb, "
          "default threads* is the same with the libraries' default threads (OpenBLAS "
          "one per core, CHOLMOD's supernodal loops 4 OpenMP threads). A program calling "
          "`flatten_core` gets both defaults unless it sets them.",
          "", "## Machine", ""]
    for k, val in machine.items():
        md.append(f"- {k}: {val}")
    md += ["", "The machine is shared (2 cores); the load averages above say how busy it "
           "was. Ratios are measured in the same run, so they stay fair; absolute times "
           "move with the load.", ""]

    header = ("| mesh | V | F | case | runs | median s | peak RSS MB | ours / igl harmonic "
              "| solve share | notes |")
    md += ["## End to end", "", header, "|---|---:|---:|---|---:|---:|---:|---:|---:|---|"]
    meshes = list(dict.fromkeys(r["mesh"] for r in results if not r["tool"].startswith("s")))
    for mesh in meshes:
        igl_h = _by(results, mesh, "igl_harmonic")
        cases = [(tool, "service") for tool in TOOLS]
        cases[1:1] = [("ours_vb", v) for v in VARIANTS[1:] if _by(results, mesh, "ours_vb", v)]
        for tool, variant in cases:
            r = _by(results, mesh, tool, variant)
            if r is None:
                err = next((x.get("error") for x in results
                            if x["mesh"] == mesh and x["tool"] == tool), "missing")
                md.append(f"| {mesh} | | | {tool} | | | | | | {err} |")
                continue
            ratio = (f"{r['median_s'] / igl_h['median_s']:.2f}"
                     if igl_h and tool.startswith("ours") else "")
            share = f"{100 * r['solve_share']:.0f}%" if "solve_share" in r else ""
            notes = ""
            if tool.startswith("ours"):
                notes = f"backend {r['backend']}, E_S {r['area_error']:.3f}, flips {r['flipped']}"
            name = tool if variant == "service" else f"{tool}, {variant}"
            md.append(f"| {_label(mesh, r['n_vertices'])} | {r['n_vertices']} | "
                      f"{r['n_faces']} | {name} | {len(r['times_s'])} | "
                      f"{_fmt_s(r['median_s'])} | {r['peak_rss_mb']:.0f} | {ratio} | "
                      f"{share} | {notes} |")

    solver_rows = [r for r in results if r["tool"].startswith("solver:")]
    if solver_rows:
        md += ["", "## Solvers on the height-field system L_II", "",
               "Factorise and solve two right-hand sides of the virtual-boundary system "
               "(inverse distance, n_v = 64), one process per case; the residual is "
               "|b - A x| / |b|.", "",
               "| V | solver | runs | factor s | solve s | total s | residual | peak RSS MB |",
               "|---:|---|---:|---:|---:|---:|---:|---:|"]
        for r in solver_rows:
            if "error" in r:
                md.append(f"| {r['n_vertices']} | {r['tool'][7:]} | | | | | | {r['error']} |")
                continue
            md.append(f"| {r['n_vertices']} | {r['tool'][7:]} | {len(r['times_s'])} | "
                      f"{_fmt_s(r['factor_s'])} | {_fmt_s(r['solve_s'])} | "
                      f"{_fmt_s(r['median_s'])} | {r['residual']:.1e} | "
                      f"{r['peak_rss_mb']:.0f} |")

    # Target checks on the height field.
    hf = sorted({r["mesh"] for r in results if r["mesh"].startswith("height_field:")},
                key=lambda m: int(m.split(":")[1]))
    checks = []
    if hf:
        big, mid = hf[-1], (hf[-2] if len(hf) > 1 else None)
        vb, ih = _by(results, big, "ours_vb"), _by(results, big, "igl_harmonic")
        if vb and ih:
            ratio = vb["median_s"] / ih["median_s"]
            checks.append((f"{vb['n_vertices']} vertices, ours_vb / igl_harmonic <= 0.25",
                           f"{ratio:.2f} ({vb['median_s']:.2f} s vs {ih['median_s']:.2f} s)",
                           ratio <= 0.25))
            for variant in VARIANTS[1:]:
                plain = _by(results, big, "ours_vb", variant)
                if plain:
                    checks.append((f"{vb['n_vertices']} vertices, the same with {variant} "
                                   "(not the target's case)",
                                   f"{plain['median_s'] / ih['median_s']:.2f} "
                                   f"({plain['median_s']:.2f} s, stages ms "
                                   f"{plain['stages_ms']})", None))
        if vb:
            checks.append((f"{vb['n_vertices']} vertices, ours_vb peak RSS <= 1500 MB",
                           f"{vb['peak_rss_mb']:.0f} MB", vb["peak_rss_mb"] <= 1500))
            share = 1 - vb["solve_share"]
            checks.append((f"{vb['n_vertices']} vertices, all but factorise+solve <= 30%",
                           f"{100 * share:.0f}% (stages ms: {vb['stages_ms']})", share <= 0.30))
        if mid:
            r = _by(results, mid, "ours_vb")
            if r:
                checks.append((f"{r['n_vertices']} vertices, ours_vb < 0.5 s",
                               f"{r['median_s']:.3f} s", r["median_s"] < 0.5))
        if len(hf) >= 2:
            for tool in TOOLS + tuple(f"solver:{s}" for s in SOLVERS):
                pts = [_by(results, m, tool) for m in hf]
                if all(pts):
                    k = _slope([x["n_vertices"] for x in pts], [x["median_s"] for x in pts])
                    checks.append((f"scaling exponent of {tool} (time ~ V^k, "
                                   f"{len(pts)} height-field sizes)", f"k = {k:.2f}", None))
    md += ["", "## Targets (issue #7)", "", "| check | measured | met |", "|---|---|---|"]
    for name, value, ok in checks:
        md.append(f"| {name} | {value} | {'' if ok is None else ('yes' if ok else 'NO')} |")
        lines.append(f"{'' if ok is None else ('MET   ' if ok else 'MISSED')} {name}: {value}")
    md += ["", "![time against faces, log-log](performance.png)", ""]
    text = "\n".join(["", *[m for m in md if m.startswith("|")], "", *lines])
    return {"markdown": "\n".join(md) + "\n", "text": text}


def _plot(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5))
    styles = {"ours_vb": ("C0", "ours virtual_boundary"), "ours_fc": ("C2", "ours fixed_circle"),
              "igl_harmonic": ("C3", "libigl harmonic"), "igl_tutte": ("C1", "libigl Tutte")}
    for tool, (color, label) in styles.items():
        hf = sorted((r for r in results if r["tool"] == tool and "error" not in r
                     and r["mesh"].startswith("height_field:")), key=lambda r: r["n_faces"])
        disk = [r for r in results if r["tool"] == tool and "error" not in r
                and not r["mesh"].startswith("height_field:")]
        if hf:
            ax.plot([r["n_faces"] for r in hf], [r["median_s"] for r in hf], "-o",
                    color=color, label=f"{label} (height field)")
        if disk:
            ax.plot([r["n_faces"] for r in disk], [r["median_s"] for r in disk], "x",
                    color=color, label=f"{label} (disk meshes)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("faces")
    ax.set_ylabel("median wall time, s")
    ax.set_title("End to end time against mesh size")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
