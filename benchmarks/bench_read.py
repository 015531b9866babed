"""Mesh readers against trimesh, and how fast and small each limit's refusal is.

    .venv/bin/python benchmarks/bench_read.py [GRID_SIDE]

Writes a GRID_SIDE^2-vertex sheet (default 500: 250k vertices, 498k faces) as binary and
ASCII PLY, OBJ and OFF (trimesh's writers), then prints per file the best of 5 wall times
of ``read_arrays`` and of ``trimesh.load(process=False)`` (its import not counted) and
their ratio. Then, each in a fresh process, the wall time and peak RSS growth of refusing
a 1 GiB gzip bomb (1 MB sent, 64 MiB limit), a PLY header declaring 2e9 vertices, and an
OBJ holding twice the vertex limit.
"""

from __future__ import annotations

import io
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flatten_core.mesh.io import read_arrays  # noqa: E402


def _sheet(k: int) -> tuple[np.ndarray, np.ndarray]:
    x, y = np.meshgrid(np.linspace(-1.0, 1.0, k), np.linspace(-1.0, 1.0, k))
    v = np.column_stack([x.ravel(), y.ravel(), 0.3 * (x.ravel() ** 2 + y.ravel() ** 2)])
    i = np.arange(k * k).reshape(k, k)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    return v, np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])


def _best(fn, n: int = 5) -> float:
    best = float("inf")
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


_REFUSAL = """
import sys, time
sys.path.insert(0, {root!r})
from tests.core.test_limits import gzip_bomb, hwm
from flatten_core import errors
from flatten_core.mesh.io import SizeLimits, read_arrays
data = {make}
before = hwm()
t0 = time.perf_counter()
try:
    read_arrays(data, {kind!r}, SizeLimits(max_bytes=64 << 20, max_vertices=1_000_000))
except errors.FlattenError as exc:
    took = time.perf_counter() - t0
    grown = hwm() - before
    print(exc.code, f"{{1000 * took:.1f}} ms", f"+{{grown / 1024:.1f}} MB RSS",
          f"{{len(data) / 1e6:.2f}} MB sent")
"""

REFUSALS = [
    ("gzip bomb, 1 GiB inflated", "gzip_bomb(1 << 30)", "off"),
    ("PLY declaring 2e9 vertices",
     "b'ply\\nformat ascii 1.0\\nelement vertex 2000000000\\nproperty float x\\n"
     "property float y\\nproperty float z\\nelement face 1\\n"
     "property list uchar int vertex_indices\\nend_header\\n'", "ply"),
    ("OBJ holding 2M vertices", "b'v 0 0 0\\n' * 2_000_000", "obj"),
]


def main() -> None:
    import trimesh

    k = int(sys.argv[1]) if len(sys.argv) > 1 else 500
    v, f = _sheet(k)
    mesh = trimesh.Trimesh(v, f, process=False)
    print(f"sheet: {len(v)} vertices, {len(f)} faces")
    print(f"{'file':<12}{'MB':>7}{'ours ms':>10}{'trimesh ms':>12}{'ratio':>8}")
    with tempfile.TemporaryDirectory() as tmp:
        for label, kind, kwargs in [("ply binary", "ply", {}),
                                    ("ply ascii", "ply", {"encoding": "ascii"}),
                                    ("obj", "obj", {}), ("off", "off", {})]:
            data = mesh.export(file_type=kind, **kwargs)
            data = data.encode() if isinstance(data, str) else data
            path = Path(tmp) / f"m.{kind}"
            path.write_bytes(data)
            ours = _best(lambda p=path: read_arrays(p))
            theirs = _best(lambda d=data, t=kind: trimesh.load(io.BytesIO(d), file_type=t,
                                                               process=False))
            print(f"{label:<12}{len(data) / 1e6:>7.1f}{1000 * ours:>10.1f}"
                  f"{1000 * theirs:>12.1f}{ours / theirs:>8.2f}")
    print("\nrefusals (fresh process each):")
    for label, make, kind in REFUSALS:
        script = _REFUSAL.format(root=str(ROOT), make=make, kind=kind)
        out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                             check=True).stdout.strip()
        print(f"  {label:<28} {out}")


if __name__ == "__main__":
    main()
