"""The metric polish from the default's own start (issue 26): how many of its steps the flip
bound cuts, and how soon its E_S + E_C comes within 1.10, 1.08 and 1.05 of the c910d4a full
release, for area barriers from several ratios A'/A.

For each mesh, the default pipeline runs once (in a process set up as a service worker, one
thread) and its polish's start and strain cap are kept; then the polish alone runs from that
start for each ``--barriers`` ratio (:class:`flatten_core.release.metric.MetricRelease`'s
``barrier_ratio``). Per row: CPU seconds of the polish, iterations, q = E_S + E_C over the
full release's (``bench_accuracy.FULL_AT_C910D4A``) at its end, the steps whose first trial
the flip bound cut (``t < 1`` from :func:`.flip_guard.safe_step`) and their median, and the
first iteration within each multiple of the full release. The polish runs its Python loop
here (the compiled stage takes the same steps, but records none), so its seconds are those
of that loop::

    .venv/bin/python benchmarks/bench_polish.py
    .venv/bin/python benchmarks/bench_polish.py --only camelhead.off --barriers 0.2 0.3 0.4 0.5
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from worker import as_a_worker  # noqa: E402

#: The multiples of the full release's E_S + E_C whose first iteration is printed.
WITHIN = (1.10, 1.08, 1.05)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", default=["three_peaks.off", "camelhead.off",
                                                    "bull_1.obj", "mountain.obj"])
    ap.add_argument("--barriers", nargs="*", type=float, default=[0.2, 0.4])
    args = ap.parse_args()
    as_a_worker()

    import bench_accuracy as ba
    import numpy as np

    from flatten_core import FlattenOptions, flatten_arrays, shapes
    from flatten_core.release import kernels, metric, recipes
    from flatten_core.release.budget import Budget
    from flatten_core.release.local_global import SpringRelease

    kernels.warm()
    flatten_arrays(*shapes.height_field(n=30), 0, FlattenOptions())  # imports, first calls
    kept: dict = {}
    original_polish, original_safe = recipes.polish, metric.safe_step

    def keeping(objective, uv, budget, tolerance=1e-6, **k):
        kept.update(start=np.array(uv), cap=objective.max_strain, tolerance=tolerance,
                    left=budget.left())
        return original_polish(objective, uv, budget, tolerance, **k)

    steps: list[float] = []

    def recording(bound: float) -> float:
        t = original_safe(bound)
        steps.append(t)
        return t

    for name in args.only:
        mesh = ba.load(name)
        if mesh is None:
            continue
        ref = sum(ba.FULL_AT_C910D4A[name])
        kept.clear()
        recipes.polish = keeping
        try:
            flatten_arrays(mesh.vertices, mesh.faces, 0, FlattenOptions())
        finally:
            recipes.polish = original_polish
        if not kept:  # (the cascade took it: no ordinary polish)
            print(f"{name}: the cascade's polish, not studied here")
            continue
        start = ba.row("", mesh, kept["start"], 0)
        print(f"{name}: {mesh.n_faces} faces; start q {(start['es'] + start['ec']) / ref:.3f}",
              flush=True)
        for ratio in args.barriers:
            objective = metric.MetricRelease(
                mesh.vertices, mesh.faces, spring=SpringRelease(mesh.vertices, mesh.faces),
                barrier_ratio=ratio)
            objective.max_strain = kept["cap"]
            objective._compiled = False  # the Python loop (the same steps), whose
            steps.clear()  # safe_step records them
            metric.safe_step = recording
            try:
                t0 = time.process_time()
                _, info = metric.polish(objective, kept["start"], Budget(kept["left"]),
                                        kept["tolerance"])
                cpu = time.process_time() - t0
            finally:
                metric.safe_step = original_safe
            e = np.array(info["energies"]) / ref
            cut = np.array([t for t in steps if t < 1.0])
            firsts = []
            for x in WITHIN:
                hit = np.flatnonzero(e <= x)
                firsts.append(f"{x:.2f}x at {hit[0] if len(hit) else '-'}")
            print(f"  barrier {ratio:.2f}: {cpu:6.3f} s  {info['iterations']:4d} it  q "
                  f"{info['final'] / ref:.3f}  cut by the flip bound {len(cut)} of "
                  f"{len(steps)} (median {np.median(cut) if len(cut) else 1.0:.3g}); "
                  + ", ".join(firsts), flush=True)


if __name__ == "__main__":
    main()
