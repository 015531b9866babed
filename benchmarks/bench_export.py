"""How long each export takes next to the flattening it exports, measured in one run.

    .venv/bin/python benchmarks/bench_export.py [MESH ...]

Prints, per mesh, the best of 3 wall times of ``flatten`` and of every writer
(json, dxf with and without interior edges, svg, png, png with the 3D patch) and each
writer's ratio to the flattening. Defaults to tests/data/nefertiti.off and, when
../shared is present, mountain.obj (50k faces).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from flatten_core import flatten
from flatten_core.export import formats
from flatten_core.export.options import ExportOptions
from flatten_core.mesh.io import load_mesh

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = [ROOT / "tests" / "data" / "nefertiti.off",
           ROOT.parent / "shared" / "data" / "meshes" / "mountain.obj"]

CASES = [
    ("json", "json", ExportOptions()),
    ("dxf outline+label", "dxf", ExportOptions(units="mm")),
    ("dxf +edges +seam", "dxf", ExportOptions(units="mm", internal_edges=True,
                                              seam_allowance=1.0)),
    ("svg +edges +seam", "svg", ExportOptions(units="mm", internal_edges=True,
                                              seam_allowance=1.0)),
    ("png 1600x1000", "png", ExportOptions()),
    ("png +3d", "png", ExportOptions(show_3d=True)),
]


def best_of(fn, repeat: int = 3) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(paths: list[str]) -> None:
    meshes = [Path(p) for p in paths] or [p for p in DEFAULT if p.exists()]
    for path in meshes:
        mesh = load_mesh(path)
        t_flat, result = best_of(lambda m=mesh: flatten(m))
        print(f"{path.name}: {mesh.n_faces} faces; flatten {1000 * t_flat:.1f} ms")
        print(f"  {'writer':<20} {'ms':>9} {'x flatten':>10} {'bytes':>11}")
        for name, fmt, opts in CASES:
            t, data = best_of(lambda r=result, f=fmt, o=opts: formats.write(r, f, o))
            print(f"  {name:<20} {1000 * t:9.1f} {t / t_flat:10.2f} {len(data):11d}")


if __name__ == "__main__":
    main(sys.argv[1:])
