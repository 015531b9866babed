"""Coarse-to-fine study (issue 26): does a coarse level cut the default's fine polish?

For each mesh, in one process set up as a service worker (one thread), CPU seconds
(``time.process_time``) of the whole call (``flatten_arrays``, validation to metrics) of:

* the default pipeline (its release: opening, springs, the metric polish), and
* the same pipeline whose release runs on a coarse level of about ``n / ratio`` vertices
  (``benchmarks/coarse_to_fine.py``: half-edge collapses that keep the fine start
  flip-free, the recipe ``--coarse`` there, prolongation, then the fine metric polish with
  ``--smoothing``), falling back to the default's release where the prolonged map flips,

beside libigl's harmonic map + 5 SLIM iterations timed the same way. Per row: x SLIM-5,
q = E_S + E_C over the c910d4a full release's (``bench_accuracy.FULL_AT_C910D4A``), E_S
and E_C against SLIM-5's, flips, the fine polish's iterations and the iteration at which
its E_S + E_C first comes within ``QUALITY_TARGET`` of the full release ("reach")::

    .venv/bin/python benchmarks/bench_multilevel.py                  # four study meshes
    .venv/bin/python benchmarks/bench_multilevel.py --only height_field --side 224
    .venv/bin/python benchmarks/bench_multilevel.py --variants spring:8 --smoothing 1e-2 1e-3
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


#: E_S and E_C of the c910d4a full release (``relax_time_limit="none"``,
#: ``relax_tolerance=1e-4``, run in a c910d4a worktree) on held-out deep patches of
#: ../shared/data/meshes, loaded with ``repair=True``.
HELD_OUT = {"48.obj": (0.01064, 0.1299), "holes.off": (0.005520, 0.02855)}


def _as_a_worker() -> None:
    """Restart with the service workers' thread limits (read at import) and allocator."""
    from service.executor import tune_allocator, worker_environ

    env = worker_environ(1)
    if any(os.environ.get(k) != v for k, v in env.items()):
        os.execve(sys.executable, [sys.executable, *sys.argv], {**os.environ, **env})
    tune_allocator()


def _reach(energies, ref: float, target: float):
    """First iteration whose E_S + E_C is within ``target`` of ``ref`` (None: never)."""
    for i, e in enumerate(energies):
        if e <= target * ref:
            return i
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", default=["camelhead.off", "bull_1.obj", "face.obj",
                                                    "height_field"])
    ap.add_argument("--side", type=int, default=0,
                    help="height_field's grid side (0: bench_accuracy's)")
    ap.add_argument("--variants", nargs="*", default=["metric:2", "metric:4", "metric:8"],
                    help="recipe:ratio on the coarse level (recipe metric or spring)")
    ap.add_argument("--smoothing", type=float, nargs="*", default=[1e-3],
                    help="the fine polish's smoothing stages")
    ap.add_argument("--levels", type=int, default=1,
                    help="coarse levels (each n / ratio of the one above)")
    ap.add_argument("--barycentric", action="store_true",
                    help="prolong by barycentric coordinates in the coarse fan (else the "
                    "similarity fit of each ring)")
    ap.add_argument("--no-base", action="store_true", help="skip the default's row")
    ap.add_argument("--no-slim", action="store_true",
                    help="skip libigl's SLIM-5 (minutes at 1M faces; the ratios then read nan)")
    args = ap.parse_args()
    _as_a_worker()

    import bench_accuracy as ba
    import coarse_to_fine
    import numpy as np
    import peers

    import flatten_core.pipeline as pipeline
    from flatten_core import FlattenOptions, Mesh, flatten_arrays, shapes
    from flatten_core.mesh.io import load_mesh
    from flatten_core.metrics import measure
    from flatten_core.release import kernels, recipes
    from flatten_core.release.report import ReleaseReport

    kernels.warm()
    warm_v, warm_f = shapes.height_field(n=12)  # compile the study's kernels outside timing
    flatten_arrays(warm_v, warm_f, 0, FlattenOptions(relax="none"))
    coarse_to_fine.coarse_to_fine(warm_v, warm_f, flatten_arrays(
        warm_v, warm_f, 0, FlattenOptions(relax="none")).uv,
        (Mesh.from_arrays(warm_v, warm_f).boundary_loop,), 5, 5e-4, 2.0)
    original, original_polish = pipeline.release, recipes.polish
    target = ba.QUALITY_TARGET
    for name in args.only:
        if name == "height_field" and args.side:
            mesh, label = Mesh.from_arrays(*shapes.height_field(n=args.side)), \
                f"height_field (side {args.side})"
        elif name in HELD_OUT:
            path = ba.SHARED / name
            mesh = load_mesh(path, repair=True) if path.exists() else None
            label = name
        else:
            mesh, label = ba.load(name), name
        if mesh is None:
            continue
        ref = sum(HELD_OUT[name] if name in HELD_OUT else ba.FULL_AT_C910D4A[name])
        v, f = mesh.vertices, mesh.faces
        if args.no_slim:
            slim, es_slim, ec_slim = float("nan"), np.inf, np.inf
        else:
            t0 = time.process_time()
            slim_uv, _ = peers.igl_slim(v, f, 5, peers.harmonic_init(v, f))
            slim = time.process_time() - t0
            ms = measure(v, f, slim_uv, mesh.edges)
            es_slim, ec_slim = ms.area_error, ms.shape_error
        print(f"{label}: {mesh.n_faces} faces; slim-5 {slim:.3f} s CPU, E_S "
              f"{es_slim:.4g} E_C {ec_slim:.4g}", flush=True)

        def row(what, r, cpu, extra, slim=slim, ref=ref, bound=(es_slim, ec_slim)):
            m = r.metrics
            both = m.area_error <= bound[0] and m.shape_error <= bound[1]
            print(f"  {what:10s} {cpu:7.3f} s  x slim-5 {cpu / slim:5.2f}  q "
                  f"{(m.area_error + m.shape_error) / ref:5.3f}  E_S {m.area_error:.4g} "
                  f"E_C {m.shape_error:.4g} (<= slim-5: {both})  flips {m.flipped_faces}  "
                  f"{r.relax.iterations} it; {extra}", flush=True)

        if not args.no_base:
            seen: dict = {}

            def traced(objective, uv, *a, _seen=seen, **k):
                out = original_polish(objective, uv, *a, **k)
                _seen.update(out[1])
                return out

            recipes.polish = traced
            try:
                t0 = time.process_time()
                r = flatten_arrays(v, f, 0, FlattenOptions())
                cpu = time.process_time() - t0
            finally:
                recipes.polish = original_polish
            e = seen["energies"]
            row("default", r, cpu, f"polish {seen['iterations']} it from q {e[0] / ref:.3f}, "
                f"reach {_reach(e, ref, target)}")
        for variant in args.variants:
            coarse, ratio = variant.split(":")
            seen = {}

            def hooked(vv, ff, uv, energy, *a, _ratio=float(ratio), _coarse=coarse,
                       _seen=seen, **k):
                out = coarse_to_fine.coarse_to_fine(
                    vv, ff, uv, tuple(k["loop"]), k["iterations"], k["tolerance"], _ratio,
                    smoothing=tuple(args.smoothing), coarse=_coarse, levels=args.levels,
                    barycentric=args.barycentric)
                if out is None:
                    _seen["fell back"] = True
                    return original(vv, ff, uv, energy, *a, **k)
                uvf, info = out
                _seen.update(info)
                return uvf, ReleaseReport(
                    energy, k.get("start", ""), info["coarse_iterations"]
                    + info["fine_iterations"], float(info["energies"][0]), info["final"],
                    info["stop"] in ("tolerance", "exact"), info["stop"], False, 1.0)

            pipeline.release = hooked
            try:
                t0 = time.process_time()
                r = flatten_arrays(v, f, 0, FlattenOptions())
                cpu = time.process_time() - t0
            finally:
                pipeline.release = original
            if "fell back" in seen:
                extra = "the prolonged map flipped: the default's release"
            else:
                e = seen["energies"]
                extra = (f"coarse {seen['coarse_faces']} faces, {seen['coarse_iterations']} "
                         f"it; fine {seen['fine_iterations']} it from q {e[0] / ref:.3f} "
                         f"({seen['fallbacks']} vertices on the wedge fallback), reach "
                         f"{_reach(e, ref, target)}; CPU s " + ", ".join(
                             f"{k} {x:.3f}" for k, x in seen["seconds"].items()))
            row(variant, r, cpu, extra)


if __name__ == "__main__":
    main()
