"""The default's symmetric Dirichlet opening with and without its open-map end (issue 26):
the whole call's CPU time, the opening's, and the pattern's quality, side by side.

In one process set up as a service worker (one thread), each mesh is flattened with the
default options alternately with ``recipes.OPEN_AREA_SHARE`` at 0 (the opening ends on its
tolerance only, as before the open-map test) and at its value (``--share``), ``--rounds``
times each, beside libigl's harmonic map + 5 SLIM iterations in the same rounds (CPU time
moves with the machine's load: only figures from one run compare). Per row: the best CPU
seconds of the call and of the opening (:func:`flatten_core.release.recipes.iterate` on a
:class:`~flatten_core.release.symmetric_dirichlet.SymmetricDirichletRelease`), its steps,
the call over SLIM-5's, E_S, E_C, q = E_S + E_C over the c910d4a full release's
(``bench_accuracy.FULL_AT_C910D4A``), flips, the worst edge strain, the release's
iterations and the uv's hash (one hash: the rounds agree)::

    .venv/bin/python benchmarks/bench_opening.py
    .venv/bin/python benchmarks/bench_opening.py --only mountain.obj --rounds 5
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from worker import as_a_worker  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", default=["bull_1.obj", "camelhead.off",
                                                    "mountain.obj", "face.obj",
                                                    "mannequin-devil.off"])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--share", type=float, default=None,
                    help="OPEN_AREA_SHARE of the second variant (default: the library's)")
    args = ap.parse_args()
    as_a_worker()

    import bench_accuracy as ba
    import bench_release
    import numpy as np

    from flatten_core import flatten_arrays
    from flatten_core.release import kernels, recipes
    from flatten_core.release.symmetric_dirichlet import SymmetricDirichletRelease

    kernels.warm()
    share = recipes.OPEN_AREA_SHARE if args.share is None else args.share
    variants = {"tolerance only": 0.0, f"open at {share:g}": share}
    iterate, kept, spent = recipes.iterate, recipes.OPEN_AREA_SHARE, {}

    def timed(*a, **k):
        if not isinstance(a[0], SymmetricDirichletRelease):
            return iterate(*a, **k)
        t0 = time.process_time()
        out = iterate(*a, **k)
        spent["s"] = spent.get("s", 0.0) + time.process_time() - t0
        spent["steps"] = out[1]["iterations"]
        return out

    recipes.iterate = timed
    try:
        for name in args.only:
            mesh = ba.load(name)
            if mesh is None:
                print(f"{name}: not found", flush=True)
                continue
            full = sum(ba.FULL_AT_C910D4A[name]) if name in ba.FULL_AT_C910D4A else None
            runs = {label: [] for label in variants}
            slim = []
            for r in range(args.rounds):
                slim.append(bench_release._slim_cpu(mesh))
                order = list(variants) if r % 2 == 0 else list(variants)[::-1]
                for label in order:
                    recipes.OPEN_AREA_SHARE = variants[label]
                    spent.clear()
                    t0 = time.process_time()
                    result = flatten_arrays(mesh.vertices, mesh.faces)
                    runs[label].append((time.process_time() - t0, spent.get("s", 0.0),
                                        spent.get("steps", 0), result))
            s5 = min(slim)
            for label, rows in runs.items():
                call, opening = min(x[0] for x in rows), min(x[1] for x in rows)
                m, relax = rows[0][3].metrics, rows[0][3].relax
                hashes = {hashlib.sha1(np.ascontiguousarray(x[3].uv).tobytes()).hexdigest()[:10]
                          for x in rows}
                q = ("-" if full is None
                     else f"{(m.area_error + m.shape_error) / full:.4f}")
                print(f"{name:20s} {label:16s} call {call:.3f} s  opening {opening:.3f} s "
                      f"({rows[0][2]} steps)  x slim-5 {call / s5:.2f} (slim-5 {s5:.3f} s)  "
                      f"E_S {m.area_error:.5f}  E_C {m.shape_error:.5f}  q {q}  "
                      f"flips {m.flipped_faces}  strain max {m.strain_max:.3f}  "
                      f"{relax.iterations} it  uv {','.join(sorted(hashes))}", flush=True)
    finally:
        recipes.iterate, recipes.OPEN_AREA_SHARE = iterate, kept


if __name__ == "__main__":
    main()
