"""The default's whole call on the small patches beside libigl's harmonic map + 5 SLIM
iterations, alternated call by call in one process (issue 26: at most 1x below 2k faces),
and the service benchmark's 1058-face sheet::

    .venv/bin/python benchmarks/bench_small.py                 # median of 9 of each
    .venv/bin/python benchmarks/bench_small.py --repeats 15 --only nefertiti sheet

CPU seconds of one thread (the service worker's settings, :func:`worker.as_a_worker`); on a
shared machine the medians move with the load, their ratio much less (both sides alternate).
``bench_accuracy.py`` times the same pair once per mesh among its other rows.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_accuracy  # noqa: E402
import peers  # noqa: E402
from bench_service import sheet  # noqa: E402
from worker import as_a_worker  # noqa: E402

#: The study meshes below 2000 faces, and the service benchmark's sheet.
SMALL = ("nefertiti.off", "hand_lowres.obj", "surf1", "sphere_cap", "saddle",
         "cylinder_strip", "cone_sector", "sheet")


def _arrays(name: str) -> tuple[np.ndarray, np.ndarray] | None:
    if name == "sheet":
        return sheet(24)
    mesh = bench_accuracy.load(name)
    return None if mesh is None else (mesh.vertices, mesh.faces)


def main() -> None:
    as_a_worker()
    from flatten_core import FlattenOptions, Mesh, flatten, flatten_arrays
    from flatten_core.release import kernels

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=9, help="calls of each, alternated")
    ap.add_argument("--only", nargs="*", help="mesh names (stems; 'sheet' for the sheet)")
    args = ap.parse_args()
    kernels.warm()
    flatten(Mesh.from_arrays(bench_accuracy.SURF1_V, bench_accuracy.SURF1_F),
            FlattenOptions())  # first calls, untimed
    names = [n for n in SMALL if not args.only or Path(n).stem in args.only]
    print("| mesh | faces | default ms | slim-5 ms | x slim-5 | iterations |")
    print("|---|---:|---:|---:|---:|---:|")
    for name in names:
        arrays = _arrays(name)
        if arrays is None:
            print(f"skip {name}: not present")
            continue
        v, f = arrays
        ours, slim = [], []
        for _ in range(args.repeats):
            t0 = time.process_time()
            result = flatten_arrays(v, f)
            ours.append(time.process_time() - t0)
            t0 = time.process_time()
            peers.igl_slim(v, f, 5, peers.harmonic_init(v, f))
            slim.append(time.process_time() - t0)
        a, b = float(np.median(ours)), float(np.median(slim))
        print(f"| {name} | {len(f)} | {1e3 * a:.2f} | {1e3 * b:.2f} | {a / b:.2f} | "
              f"{result.relax.iterations} |", flush=True)


if __name__ == "__main__":
    main()
