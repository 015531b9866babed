"""Coarse-to-fine study (issue 26): the default's release with and without its cascade.

For each mesh, in one process set up as a service worker (one thread), CPU seconds
(``time.process_time``) of the whole call (``flatten_arrays``, validation to metrics) of
the default pipeline with the cascade (:mod:`flatten_core.release.multilevel`, the
library's default) and without it (``release(cascade=False)``), beside libigl's harmonic
map + 5 SLIM iterations timed the same way. Per row: x SLIM-5, q = E_S + E_C over the
c910d4a full release's (``bench_accuracy.FULL_AT_C910D4A``, or :data:`HELD_OUT`), E_S and
E_C against SLIM-5's, flips, iterations; for the cascade, the path each level's gate took
(the start's E_S + E_C against :data:`.multilevel.CASCADE_START_ERRORS`), the coarse
level's faces and iterations, the prolonged map's E_S + E_C over the coarse release's and
the fine polish's iterations. ``--force`` runs the cascade whatever the start (the gate's
study)::

    .venv/bin/python benchmarks/bench_multilevel.py                  # four study meshes
    .venv/bin/python benchmarks/bench_multilevel.py --only height_field --side 224
    .venv/bin/python benchmarks/bench_multilevel.py --force --only camelhead.off bimba_i.obj
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from worker import as_a_worker  # noqa: E402

#: E_S and E_C of the c910d4a full release (``relax_time_limit="none"``,
#: ``relax_tolerance=1e-4``, run in a c910d4a worktree) on held-out deep patches of
#: ../shared/data/meshes, loaded with ``repair=True``.
HELD_OUT = {"48.obj": (0.01064, 0.1299), "holes.off": (0.005520, 0.02855)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", default=["camelhead.off", "mountain.obj",
                                                    "holes.off", "height_field"])
    ap.add_argument("--side", type=int, default=0,
                    help="height_field's grid side (0: bench_accuracy's)")
    ap.add_argument("--force", action="store_true",
                    help="run the cascade whatever the start's E_S + E_C (no gate)")
    ap.add_argument("--no-base", action="store_true", help="skip the row without cascade")
    ap.add_argument("--no-slim", action="store_true",
                    help="skip libigl's SLIM-5 (minutes at 1M faces; the ratios then read nan)")
    args = ap.parse_args()
    as_a_worker()

    import bench_accuracy as ba
    import numpy as np
    import peers

    import flatten_core.pipeline as pipeline
    from flatten_core import FlattenOptions, Mesh, flatten_arrays, shapes
    from flatten_core.mesh.io import load_mesh
    from flatten_core.metrics import measure
    from flatten_core.release import kernels, multilevel

    kernels.warm()
    warm_v, warm_f = shapes.height_field(n=50)  # compile the kernels outside timing
    flatten_arrays(warm_v, warm_f, 0, FlattenOptions())
    original_release, original_cascade = pipeline.release, multilevel.cascade
    levels: list = []

    def traced(*a, **k):
        if args.force:
            k["gate"] = np.inf
        out = original_cascade(*a, **k)
        levels.append((len(a[1]), out[0] is not None, out[1]))
        return out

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
        for what in ("cascade",) if args.no_base else ("cascade", "none"):
            levels.clear()
            multilevel.cascade = traced
            if what == "none":
                pipeline.release = functools.partial(original_release, cascade=False)
            try:
                t0 = time.process_time()
                r = flatten_arrays(v, f, 0, FlattenOptions())
                cpu = time.process_time() - t0
            finally:
                pipeline.release, multilevel.cascade = original_release, original_cascade
            m = r.metrics
            both = m.area_error <= es_slim and m.shape_error <= ec_slim
            paths = "; ".join(
                f"{n} faces: start {i['start']:.3g}, " + (
                    (f"taken: coarse {i['coarse_faces']} faces {i['coarse_iterations']} it, "
                     f"prolonged/coarse {i['ratio']:.2f}, fine {i['iterations']} it")
                    if took else "ordinary release")
                for n, took, i in levels) or "no cascade"
            print(f"  {what:8s} {cpu:7.3f} s  x slim-5 {cpu / slim:5.2f}  q "
                  f"{(m.area_error + m.shape_error) / ref:5.3f}  E_S {m.area_error:.4g} "
                  f"E_C {m.shape_error:.4g} (<= slim-5: {both})  flips {m.flipped_faces}  "
                  f"{r.relax.iterations} it; {paths}", flush=True)


if __name__ == "__main__":
    main()
