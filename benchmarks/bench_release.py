"""Speed of the ARAP release against libigl's ARAP, same mesh, start and iteration count.

The 1M-vertex height field ``z = 0.3 sin(x) cos(y)`` (1000 x 1000 grid, 2M faces); both
start from the same fixed-circle map and run the same number of local/global iterations.
Times include each side's precomputation (matrix build and factorisation) and exclude the
start. Heavy (a few GiB, minutes): run it once::

    .venv/bin/python benchmarks/bench_release.py            # n = 1000, 10 iterations
    .venv/bin/python benchmarks/bench_release.py --n 300    # a quick look
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import peers  # noqa: E402

from flatten_core import FlattenOptions, Mesh, flatten, shapes  # noqa: E402
from flatten_core.metrics import measure  # noqa: E402
from flatten_core.relax import Relaxer, relax  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="grid side (n x n vertices)")
    ap.add_argument("--iterations", type=int, default=10)
    args = ap.parse_args()
    v, f = shapes.height_field(n=args.n)
    mesh = Mesh.from_arrays(v, f)
    print(f"height field: {mesh.n_vertices} vertices, {mesh.n_faces} faces", flush=True)
    t0 = time.perf_counter()
    start = flatten(mesh, FlattenOptions(method="fixed_circle", relax="none")).uv
    print(f"start (fixed circle): {time.perf_counter() - t0:.2f} s", flush=True)

    t0 = time.perf_counter()
    relaxer = Relaxer(mesh.vertices, mesh.faces, "arap")
    t_pre = time.perf_counter() - t0
    uv, report = relax(mesh.vertices, mesh.faces, start, "arap",
                       max_iterations=args.iterations, tolerance=1e-300, relaxer=relaxer)
    t_ours = time.perf_counter() - t0
    m = measure(mesh.vertices, mesh.faces, uv, mesh.edges)
    print(f"ours   arap: {report.iterations} iterations, {t_ours:.2f} s "
          f"(precompute {t_pre:.2f} s, {1000 * (t_ours - t_pre) / report.iterations:.0f} "
          f"ms/iteration), E_S {m.area_error:.4g} E_C {m.shape_error:.4g} "
          f"flips {m.flipped_faces}", flush=True)

    t0 = time.perf_counter()
    uv_igl, t_igl = peers.igl_arap(mesh.vertices, mesh.faces, args.iterations, init=start)
    m2 = measure(mesh.vertices, mesh.faces, uv_igl, mesh.edges)
    print(f"libigl arap: {args.iterations} iterations, {t_igl:.2f} s, "
          f"E_S {m2.area_error:.4g} E_C {m2.shape_error:.4g} flips {m2.flipped_faces}",
          flush=True)
    print(f"ratio ours / libigl: {t_ours / t_igl:.3f} (target <= 0.25)")


if __name__ == "__main__":
    main()
