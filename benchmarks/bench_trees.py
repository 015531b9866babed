"""The default's whole call (``flatten_arrays``) from two source trees, alternated call by
call between two worker processes, one per tree::

    .venv/bin/python benchmarks/bench_trees.py --old /work/main --new .
    .venv/bin/python benchmarks/bench_trees.py --old /work/main --new . --calls 31 \\
        --only sheet nefertiti

CPU milliseconds of one thread per call (each worker runs with the service workers'
settings, :func:`worker.as_a_worker`), the median of ``--calls`` calls of each side, and
whether the two trees' ``uv`` are the same bits. The CPU time of this machine drifts up to
2x over minutes: only sides timed in alternation compare code.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

#: The meshes timed by default: the service benchmark's 1k-face sheet and the study
#: meshes up to camelhead's 22k faces.
MESHES = ("sheet", "nefertiti.off", "sphere_cap", "saddle", "hand_lowres.obj",
          "three_peaks.off", "camelhead.off")


def _arrays(name: str) -> tuple[np.ndarray, np.ndarray]:
    import bench_accuracy
    from bench_service import sheet

    if name == "sheet":
        return sheet(24)
    mesh = bench_accuracy.load(name)
    if mesh is None:
        raise SystemExit(f"{name}: not present")
    return mesh.vertices, mesh.faces


def serve() -> None:
    """A worker: reads mesh names, one a line; answers each with a JSON line of the call's
    CPU milliseconds, the uv's hash and the release's iterations."""
    from worker import as_a_worker

    as_a_worker()
    from flatten_core import FlattenOptions, flatten_arrays
    from flatten_core.release import kernels

    kernels.warm()
    loaded: dict = {}
    for line in sys.stdin:
        name = line.strip()
        if name not in loaded:
            loaded[name] = _arrays(name)
            flatten_arrays(*loaded[name], options=FlattenOptions())  # first call, untimed
        start = time.process_time()
        result = flatten_arrays(*loaded[name], options=FlattenOptions())
        ms = 1000.0 * (time.process_time() - start)
        digest = hashlib.sha256(np.ascontiguousarray(result.uv).tobytes()).hexdigest()[:16]
        print(json.dumps({"ms": ms, "uv": digest, "iterations": result.relax.iterations}),
              flush=True)


def _worker(tree: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    return subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--serve"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                            env=env, cwd=str(tree))


def _call(worker: subprocess.Popen, name: str) -> dict:
    worker.stdin.write(name + "\n")
    worker.stdin.flush()
    return json.loads(worker.stdout.readline())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    if sys.argv[1:] == ["--serve"]:
        serve()
        return
    ap.add_argument("--old", type=Path, required=True, help="the first tree (e.g. main)")
    ap.add_argument("--new", type=Path, required=True, help="the second tree")
    ap.add_argument("--calls", type=int, default=21, help="timed calls of each side")
    ap.add_argument("--only", nargs="*", help="mesh names (stems; 'sheet' for the sheet; "
                    "any other name bench_accuracy.load takes, such as surf1 or "
                    "cylinder_strip)")
    args = ap.parse_args()
    names = [n for n in MESHES if not args.only or Path(n).stem in args.only]
    names += [n for n in args.only or () if n not in {Path(m).stem for m in MESHES}]
    old, new = _worker(args.old.resolve()), _worker(args.new.resolve())
    print("| mesh | faces | old ms | new ms | new / old | iterations | same uv |")
    print("|---|---:|---:|---:|---:|---:|---|")
    try:
        for name in names:
            faces = len(_arrays(name)[1])
            times: dict = {"old": [], "new": []}
            seen: dict = {}
            for k in range(args.calls):
                order = (("old", old), ("new", new)) if k % 2 == 0 else (
                    ("new", new), ("old", old))
                for side, worker in order:
                    out = _call(worker, name)
                    times[side].append(out["ms"])
                    seen[side] = out
            a, b = float(np.median(times["old"])), float(np.median(times["new"]))
            same = seen["old"]["uv"] == seen["new"]["uv"]
            print(f"| {name} | {faces} | {a:.1f} | {b:.1f} | {b / a:.2f} | "
                  f"{seen['old']['iterations']} / {seen['new']['iterations']} | "
                  f"{'yes' if same else 'no'} |", flush=True)
    finally:
        for worker in (old, new):
            worker.stdin.close()
            worker.wait()


if __name__ == "__main__":
    main()
