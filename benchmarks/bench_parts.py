"""Holes and several patches: our pipeline beside libigl's LSCM and ARAP, same meshes.

Writes ``docs/parts.md`` (with ``--write``) and prints each row as it goes::

    .venv/bin/python benchmarks/bench_parts.py --write
    .venv/bin/python benchmarks/bench_parts.py --only holes.off plate_wavy
    .venv/bin/python benchmarks/bench_parts.py --nesting --write  # rows against nest

``--nesting`` lays the pieces of a few several-pattern results out in rows and nested
(``layout="nest"``, :mod:`flatten_core.layout.nesting`) and replaces the "Nesting" section of
``docs/parts.md`` (the rest of the file is kept).

Meshes: patches with holes, generated (plates cut by round holes and bent onto height
fields, one wrapped on a cylinder, which develops exactly) and real (``holes.off``, a
face mask with six holes); several-patch parts: ``boeing.off`` (an unwelded CAD part:
122 planar pieces, some with holes) and two real scans cut into panels along planes
(:func:`cut_by_planes`: each face goes to the side of its centroid, the vertices on a
cut are doubled, no triangle is moved or changed). Peers run per patch (PyPI
``libigl``, the ``bench`` extra): ``igl.lscm`` (two pins) scaled to true area and
``igl.arap_solve`` (10 iterations) from libigl's harmonic start, as in
``bench_accuracy.py``; libigl has no layout, so only the patches' maps are compared.
It runs with the thread limits and allocator settings of the service's workers.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import peers  # noqa: E402
from worker import as_a_worker  # noqa: E402

from flatten_core import FlattenOptions, Mesh, errors, flatten, shapes  # noqa: E402
from flatten_core.maps import boundary  # noqa: E402
from flatten_core.mesh import topology  # noqa: E402
from flatten_core.mesh.io import load_mesh  # noqa: E402
from flatten_core.metrics import measure  # noqa: E402
from flatten_core.release.flip_guard import boundary_self_overlaps  # noqa: E402
from tests.meshgen import plate_with_holes  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data" / "meshes"
DOCS = ROOT / "docs"

THREE = ((0.25, 0.3, 0.1), (0.7, 0.62, 0.16), (0.33, 0.72, 0.09))
FIVE = THREE + ((0.75, 0.25, 0.08), (0.52, 0.45, 0.06))


def _cylinder(plate: tuple) -> tuple:
    v, f = plate
    t = 2.0 * v[:, 0]  # the unit plate wrapped on a cylinder of radius 1 through 2 rad
    return np.c_[np.sin(t), v[:, 1], np.cos(t)], f


def split_fans(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Give every fan of faces round a vertex its own copy of the vertex (a bow tie left
    by a cut becomes two vertices at one position, as on a seam)."""
    table = topology.edge_table(f)
    h1, h2 = table.interior_pairs[:, 0], table.interior_pairs[:, 1]
    consistent = table.consistent_pairs

    def nxt(h):
        return h - h % 3 + (h % 3 + 1) % 3

    rows = np.concatenate([h1, nxt(h1)])
    cols = np.concatenate([np.where(consistent, nxt(h2), h2),
                           np.where(consistent, h2, nxt(h2))])
    import scipy.sparse as sp
    from scipy.sparse import csgraph

    graph = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(3 * len(f),) * 2)
    n_fans, label = csgraph.connected_components(graph.tocsr(), directed=False)
    vertex_of_fan = np.zeros(n_fans, dtype=np.int64)
    vertex_of_fan[label] = f.reshape(-1)
    return v[vertex_of_fan], label.reshape(-1, 3).astype(np.int64)


def cut_by_planes(v: np.ndarray, f: np.ndarray, normals: list) -> tuple[np.ndarray, np.ndarray]:
    """Cut a mesh into panels by planes through its centroid (unit ``normals``): each
    face goes to the side of its centroid, vertices on a cut are doubled per panel."""
    centre = v.mean(axis=0)
    side = np.zeros(len(f), dtype=np.int64)
    for k, n in enumerate(normals):
        side += (((v[f].mean(axis=1) - centre) @ np.asarray(n, float)) > 0) << k
    key = f * (1 << len(normals)) + side[:, None]
    ids, inverse = np.unique(key.reshape(-1), return_inverse=True)
    return split_fans(v[ids >> len(normals)], inverse.reshape(-1, 3))


HOLES = {
    "plate_wavy": lambda: plate_with_holes(40, 40, THREE, rng=np.random.default_rng(1),
                                           jitter=0.3,
                                           height=lambda x, y: 0.3 * np.sin(3 * x)
                                           * np.cos(2 * y)),
    "cap_with_holes": lambda: plate_with_holes(
        40, 40, FIVE, rng=np.random.default_rng(0), jitter=0.3,
        height=lambda x, y: np.sqrt(1.5 - (x - 0.5) ** 2 - (y - 0.5) ** 2)),
    "saddle_with_holes": lambda: plate_with_holes(
        30, 30, THREE, rng=np.random.default_rng(2), jitter=0.3,
        height=lambda x, y: 0.8 * ((x - 0.5) ** 2 - (y - 0.5) ** 2)),
    "sheet_wavy_strong": lambda: plate_with_holes(
        24, 24, THREE, rng=np.random.default_rng(4), jitter=0.3,
        height=lambda x, y: 0.6 * np.sin(4 * x) * np.sin(3 * y)),
    "cylinder_with_holes": lambda: _cylinder(plate_with_holes(48, 24, THREE)),
    "plate_grid_holes": lambda: plate_with_holes(30, 20, ((0.3, 0.3, 0.1), (0.7, 0.6, 0.15)),
                                                 size=(3.0, 2.0)),
    "holes.off": lambda: load_mesh(SHARED / "holes.off"),
}

PARTS = {
    "boeing.off": lambda: load_mesh(SHARED / "boeing.off"),
    "mannequin-devil quarters": lambda: Mesh.from_arrays(*cut_by_planes(
        *_arrays(load_mesh(SHARED / "mannequin-devil.off")), [[1, 0, 0], [0, 1, 0]])),
    "face.obj halves": lambda: Mesh.from_arrays(*cut_by_planes(
        *_arrays(load_mesh(SHARED / "face.obj")), [[1, 0, 0]])),
}

HOW = {
    "plate_wavy": "unit plate, 40 x 40 grid (random diagonals, jitter 0.3), 3 round holes, "
                  "z = 0.3 sin 3x cos 2y",
    "cap_with_holes": "unit plate, 40 x 40 grid (jittered), 5 holes, on the sphere of radius "
                      "sqrt 1.5",
    "saddle_with_holes": "unit plate, 30 x 30 grid (jittered), 3 holes, z = 0.8 (x^2 - y^2)",
    "sheet_wavy_strong": "unit plate, 24 x 24 grid (jittered), 3 holes, "
                         "z = 0.6 sin 4x sin 3y (the guard's hard case)",
    "cylinder_with_holes": "48 x 24 plate with 3 holes wrapped on a cylinder (developable: "
                           "exact answer 0)",
    "plate_grid_holes": "flat 3 x 2 plate, 30 x 20 grid, 2 staircase holes centred on grid "
                        "points (flat: exact answer 0)",
    "holes.off": "CGAL's face mask (CC0): an outline and six holes",
    "boeing.off": "CGAL's unwelded CAD part (CC0): 122 planar pieces, some with holes",
    "mannequin-devil quarters": "mannequin-devil.off (CGAL, CC0) cut by the planes x = 0 "
                                "and y = 0 through its centroid: four quarter panels",
    "face.obj halves": "face.obj (libigl tutorial data) cut by the plane x = 0 through its "
                       "centroid: two halves",
}

OURS = [
    ("default (best start + metric)", FlattenOptions()),
    ("relax=spring", FlattenOptions(relax="spring")),
    ("virtual_boundary, relax=none", FlattenOptions(relax="none")),
    ("fixed_circle, relax=none", FlattenOptions(method="fixed_circle", relax="none")),
    ("lscm, relax=none", FlattenOptions(method="lscm", relax="none")),
]


def _arrays(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    return np.array(mesh.vertices), np.array(mesh.faces)


def _mesh(arrays_or_mesh) -> Mesh:
    return arrays_or_mesh if isinstance(arrays_or_mesh, Mesh) else Mesh.from_arrays(
        *arrays_or_mesh)


def _overlaps(mesh: Mesh, uv: np.ndarray) -> int:
    """Patches whose boundary loops cross (a loop itself, or a hole the outline)."""
    return sum(boundary_self_overlaps(uv[p.vertices], p.mesh.loops) for p in mesh.patches)


def _row(label: str, mesh: Mesh, uv: np.ndarray, wall: float, cpu: float, extra: str = ""):
    m = measure(mesh.vertices, mesh.faces, uv)
    return dict(method=label, es=m.area_error, ec=m.shape_error, flips=m.flipped_faces,
                smax=m.strain_max, overlaps=_overlaps(mesh, uv), wall=wall, cpu=cpu,
                extra=extra)


def _peer(fn, mesh: Mesh) -> tuple[np.ndarray, float, float]:
    """A libigl map of every patch (each on its own), assembled per vertex."""
    uv = np.zeros((mesh.n_vertices, 2))
    wall = cpu = 0.0
    for p in mesh.patches:
        c0 = time.process_time()
        out, dt = fn(np.asarray(p.mesh.vertices), np.asarray(p.mesh.faces))
        cpu += time.process_time() - c0
        wall += dt
        uv[p.vertices] = out
    return uv, wall, cpu


def run(name: str, mesh: Mesh) -> list[dict]:
    rows = []
    for label, opts in OURS:
        t0, c0 = time.perf_counter(), time.process_time()
        r = flatten(mesh, opts)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        extra = ""
        if r.relax is not None:
            extra = f"from {r.relax.start}, {r.relax.iterations} it, {r.relax.stop}"
        if r.patches is not None:
            b = np.array([p.placement.bounds for p in r.patches])
            sheet = np.ptp(b[:, [0, 2]]) * np.ptp(b[:, [1, 3]])
            drawn = sum(abs(_area(r.uv[p.loops[0]])) - sum(abs(_area(r.uv[h]))
                                                            for h in p.loops[1:])
                        for p in r.patches)
            extra = (f"sheet {np.ptp(b[:, [0, 2]]):.3g} x {np.ptp(b[:, [1, 3]]):.3g}, "
                     f"{100 * drawn / sheet:.0f}% covered, layout "
                     f"{r.timings_ms['layout']:.0f} ms")
        rows.append(_row(label, mesh, r.uv, wall, cpu, extra))
        rows[-1]["result"] = r
        print(_fmt(name, rows[-1]), flush=True)
    for label, fn in [("libigl lscm", peers.igl_lscm),
                      ("libigl arap (10 it)", lambda v, f: peers.igl_arap(v, f, 10))]:
        uv, wall, cpu = _peer(fn, mesh)
        rows.append(_row(label, mesh, uv, wall, cpu))
        print(_fmt(name, rows[-1]), flush=True)
    return rows


def _area(p: np.ndarray) -> float:
    return 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))


def _fmt(name: str, r: dict) -> str:
    return (f"{name:26s} {r['method']:30s} E_S {r['es']:.4g}  E_C {r['ec']:.4g}  "
            f"flips {r['flips']}  overlaps {r['overlaps']}  {r['wall']:.2f} s "
            f"(cpu {r['cpu']:.2f})  {r['extra']}")


def _holes_only(loops, uv):
    """The overlap guard as the release runs it: holes only (a disk's lone outline
    unguarded, its crossing only reported)."""
    from flatten_core.release.flip_guard import overlap_guard

    return overlap_guard(loops, uv)


def guard_study(meshes: dict[str, Mesh]) -> list[str]:
    """The default and spring releases of patches with holes, with and without the
    overlap guard."""
    import flatten_core.release.recipes as recipes

    lines = ["| mesh | release | guard | E_S | E_C | flips | overlaps | cpu s |",
             "|---|---|---|---:|---:|---:|---:|---:|"]
    real = recipes.overlap_guard
    for name, mesh in meshes.items():
        for label, opts in OURS[:2]:
            for mode, guard in (("on", real), ("off", lambda *a: None)):
                recipes.overlap_guard = guard
                try:
                    c0 = time.process_time()
                    r = flatten(mesh, opts)
                    cpu = time.process_time() - c0
                finally:
                    recipes.overlap_guard = real
                m = r.metrics
                lines.append(f"| {name} | {label} | {mode} | {m.area_error:.4g} | "
                             f"{m.shape_error:.4g} | {m.flipped_faces} | "
                             f"{_overlaps(mesh, r.uv)} | {cpu:.2f} |")
                print(lines[-1], flush=True)
    return lines


def _study_meshes() -> dict[str, Mesh]:
    """The accuracy study's disks (``bench_accuracy.py``: 10 real, 6 generated)."""
    import bench_accuracy

    out = {}
    for name in [*bench_accuracy.DISKS, *bench_accuracy.SYNTHETIC]:
        mesh = bench_accuracy.load(name)
        if mesh is not None:
            out[name] = mesh
    return out


def disk_guard_study(meshes: dict[str, Mesh], runs: int = 2) -> tuple[list[str], str]:
    """The default pipeline on disks with the overlap guard (as run) and with the guard
    on holes only (as the release runs), interleaved A B B A ... so that a drift of the machine's
    load falls on both; CPU seconds of the whole call. Returns the table and a summary."""
    import flatten_core.release.recipes as recipes

    real = recipes.overlap_guard
    lines = ["| mesh | faces | guard | E_S | E_C | flips | overlaps | refused steps | "
             "cpu s (each run) |", "|---|---:|---|---:|---:|---:|---:|---:|---|"]
    total = {"on": 0.0, "off": 0.0}
    quiet = {"on": 0.0, "off": 0.0}  # meshes where the guard refused no step
    refused = [0]
    inside = {"checks": 0, "cpu": 0.0}  # the guard's own CPU, printed (not in the table)

    def counted(loops, uv):
        c0 = time.process_time()
        guard = real(loops, uv, disks=True)
        inside["cpu"] += time.process_time() - c0
        if guard is None:
            return None

        def admissible(new):
            c0 = time.process_time()
            ok = guard(new)
            inside["cpu"] += time.process_time() - c0
            inside["checks"] += 1
            refused[0] += not ok
            return ok
        return admissible

    for name, mesh in meshes.items():
        cpu: dict[str, list[float]] = {"on": [], "off": []}
        seen: dict[str, tuple] = {}
        order = [("on", "off")[(k + k // 2) % 2] for k in range(2 * runs)]  # on off off on
        for mode in order:
            recipes.overlap_guard = counted if mode == "on" else _holes_only
            refused[0] = 0
            inside.update(checks=0, cpu=0.0)
            try:
                c0 = time.process_time()
                r = flatten(mesh, FlattenOptions())
                cpu[mode].append(time.process_time() - c0)
            finally:
                recipes.overlap_guard = real
            if mode == "on":
                print(f"{name}: {inside['checks']} guard checks, {inside['cpu']:.3f} s of "
                      f"{cpu[mode][-1]:.2f} s CPU in the guard "
                      f"({100 * inside['cpu'] / cpu[mode][-1]:.1f} %)", flush=True)
            seen[mode] = (r.metrics, _overlaps(mesh, r.uv), refused[0])
        for mode in ("on", "off"):
            m, crosses, n_refused = seen[mode]
            best = min(cpu[mode])
            total[mode] += best
            if seen["on"][2] == 0:
                quiet[mode] += best
            label = "disks too" if mode == "on" else "holes only"
            lines.append(f"| {name} | {mesh.n_faces} | {label} | "
                         f"{m.area_error:.4g} | {m.shape_error:.4g} | {m.flipped_faces} | "
                         f"{crosses} | "
                         f"{n_refused if mode == 'on' else '-'} | "
                         f"{', '.join(f'{c:.2f}' for c in cpu[mode])} |")
            print(lines[-1], flush=True)
    summary = (f"Sum of each mesh's faster run: {total['on']:.1f} s with the guard on disks, "
               f"{total['off']:.1f} s without ({100 * (total['on'] / total['off'] - 1):+.1f}"
               f" %); over the meshes where it refused no step, {quiet['on']:.1f} s against "
               f"{quiet['off']:.1f} s ({100 * (quiet['on'] / max(quiet['off'], 1e-9) - 1):+.1f}"
               " %).")
    print(summary, flush=True)
    return lines, summary


def lift_study(meshes: dict[str, Mesh]) -> list[str]:
    """The initial maps with the holes' virtual vertex at the centroid and lifted."""
    lines = ["| mesh | map | lift 0: E_S / E_C / flips | lift 0.25 (used) |",
             "|---|---|---|---|"]
    keep = boundary.HOLE_LIFT
    maps = [("virtual_boundary 1/d", FlattenOptions(relax="none")),
            ("virtual_boundary mean value", FlattenOptions(relax="none",
                                                           weights="mean_value")),
            ("fixed_circle 1/d", FlattenOptions(method="fixed_circle", relax="none"))]
    for name, mesh in meshes.items():
        for label, opts in maps:
            cells = []
            for lift in (0.0, keep):
                boundary.HOLE_LIFT = lift
                try:
                    m = flatten(mesh, opts).metrics
                    cells.append(f"{m.area_error:.4f} / {m.shape_error:.4f} / "
                                 f"{m.flipped_faces}")
                except Exception as exc:  # noqa: BLE001 - the flat fan's failure, shown
                    cells.append(f"fails: {getattr(exc, 'code', type(exc).__name__)}")
                finally:
                    boundary.HOLE_LIFT = keep
            lines.append(f"| {name} | {label} | {cells[0]} | {cells[1]} |")
            print(lines[-1], flush=True)
    return lines


def table(results: dict[str, tuple[Mesh, list[dict]]]) -> list[str]:
    lines = ["| mesh | default E_S | E_C | flips | spring E_S | E_C | libigl lscm E_S | "
             "E_C | flips | libigl arap E_S | E_C | flips | default <= both | "
             "spring <= both |", "|---|" + "---:|" * 11 + "---|---|"]
    for name, (_, rows) in results.items():
        d, s = rows[0], rows[1]
        lscm = next(r for r in rows if r["method"] == "libigl lscm")
        arap = next(r for r in rows if r["method"].startswith("libigl arap"))

        def ok(r, peers=(lscm, arap)):
            return (r["flips"] == 0 and r["overlaps"] == 0
                    and all(r["es"] <= p["es"] + 1e-9 and r["ec"] <= p["ec"] + 1e-9
                            for p in peers))
        lines.append(f"| {name} | {d['es']:.4g} | {d['ec']:.4g} | {d['flips']} | "
                     f"{s['es']:.4g} | {s['ec']:.4g} | {lscm['es']:.4g} | {lscm['ec']:.4g} | "
                     f"{lscm['flips']} | {arap['es']:.4g} | {arap['ec']:.4g} | "
                     f"{arap['flips']} | {'yes' if ok(d) else 'no'} | "
                     f"{'yes' if ok(s) else 'no'} |")
    return lines


#: Cases whose default pattern is drawn into docs/ (the picture format of the service).
PICTURES = {"holes.off": "parts_holes.png", "boeing.off": "parts_boeing.png",
            "mannequin-devil quarters": "parts_mannequin.png"}


def pictures(results) -> dict[str, str]:
    """The default pipeline's distortion picture of each of :data:`PICTURES` present."""
    from flatten_core.export.formats import write
    from flatten_core.export.options import ExportOptions

    out = {}
    for name, file in PICTURES.items():
        if name in results:
            data = write(results[name][1][0]["result"], "png",
                         ExportOptions(image_width=1200, image_height=800))
            (DOCS / file).write_bytes(data)
            out[name] = file
    return out


HOW_IT_WORKS = [
    "## How it works", "",
    "- **Holes.** A patch's boundary loops are ranked by 3D length; the longest is the "
    "outline (`outline_loop` names another by rank), the others are holes. The "
    "barycentric maps (`virtual_boundary`, `fixed_circle`) fill each hole while solving "
    "with a fan from one virtual vertex near its centroid, weighted like the annulus, and "
    "drop it after: the filled patch is a disk, so the map is an embedding. LSCM and every "
    "release leave holes free. The flip guard holds every face, and each release step is "
    "also held to 'no boundary segment crosses another', so no outline crosses itself and "
    "no hole crosses the outline or another hole. Metrics count only real faces.",
    "- **Several patches.** The faces joined through edges form a patch; each is checked "
    "and flattened on its own (a plain loop in one worker: the pool already keeps every "
    "core busy with whole requests), then turned to its least-area bounding rectangle "
    "(rotating calipers on its outline's hull), long side along u, and packed in rows "
    "(first fit, decreasing height) `layout_gap` apart, no row wider than `sheet_width`. "
    "A patch that cannot be flattened fails the request naming it (`Patch 3 of 5 ...`, "
    "`details.patch`), or with `skip_bad_patches` is listed in `skipped`. `uv` keeps one "
    "row per input vertex; the answer adds `loops`, `patches` (faces, metrics, placement) "
    "and `skipped`.",
    "- **Nesting.** `layout=\"nest\"` packs the patterns by their outlines instead "
    "(sparrow through spyrrow: any turn, or 0/180 degrees with `grain`; a fixed seed and "
    "a budget of evaluations, so the layout is the same on any machine), on a roll of "
    "`sheet_width` or on sheets of `sheet_width` x `sheet_length`; the answer's `sheet` "
    "gives the stock used and `utilisation` (the pieces' area over it), for rows too. "
    "See \"Nesting\" below.",
    "- **Outputs.** DXF and SVG: `OUTLINE` and `HOLES` layers, the seam allowance "
    "outward on outlines and inward on holes, each patch's number and metrics inside it; "
    "GLB: one mesh, the placed UVs; the picture draws every loop and numbers the "
    "patches.", "",
]


def write_markdown(results, guard, disks, lift, path: Path, load: str,
                   figures: dict[str, str] | None = None) -> None:
    figures = figures or {}
    lines = [
        "# Holes and several patches", "",
        "Generated by `.venv/bin/python benchmarks/bench_parts.py --write` (do not edit by "
        f"hand); one run on this machine (2 cores shared with other sessions; {load}), "
        "with the service workers' thread limits, so compare times within a table only. "
        "E_S is the area error (paper Eq. 10) and E_C the shape error (Eqs. 12-13) over "
        "every real face (virtual ones never count), `flips` the faces with signed area "
        "<= 0, `overlaps` the patches whose boundary loops cross (a loop itself, or a "
        "hole the outline or another hole). Peers run on each patch alone.", "",
        "The default pipeline is the best initial map, then the metric release "
        "(`relax_iterations` 500); `relax=spring` is shown beside it.", "",
        *HOW_IT_WORKS,
        "## Against libigl", "",
        "`<= both`: no flip, no overlap, and E_S and E_C both no worse than libigl "
        "LSCM's and ARAP's.", "",
        *table(results), "",
        "## The overlap guard", "",
        "Every release step is also held to 'no boundary segment crosses another' "
        "(`flatten_core.release.flip_guard.overlap_guard`); without it a hole can cross "
        "the outline, or an outline itself, with every face positive (the sheet overlaps "
        "itself). Off is the release as it was before holes:", "",
        *guard, "",
        "### On disks", "",
        "The release does not hold a disk's outline: where it would act it costs too much "
        "(below, bull_1). The default pipeline on the "
        "accuracy study's disks (`bench_accuracy.py`) and the mannequin's quarter panels, "
        "with the guard on disks too (`disks too`) and on holes only (as the release runs), "
        f"interleaved, {disks['runs']} runs each; `refused steps` counts the steps the "
        "guard turned down (where it counts 0 it changed nothing and only cost its checks):",
        "", *disks["lines"], "", disks["summary"], "",
        "## The holes' virtual vertex", "",
        "Each hole is filled while solving by a fan from one virtual vertex; at the loop's "
        "centroid a fan triangle can be flat (a staircase hole cut from a grid has loop "
        "edges on lines through its centre), which mean value weights cannot take. "
        "Lifted a quarter of the loop's mean radius off its plane "
        "(`boundary.HOLE_LIFT`), none is:", "",
        *lift, "",
    ]
    for name, (mesh, rows) in results.items():
        holes = sum(len(p.mesh.loops) - 1 for p in mesh.patches if p.mesh is not None)
        lines += [f"## {name}", "", f"{HOW.get(name, '')}: {mesh.n_vertices} vertices, "
                  f"{mesh.n_faces} faces, {mesh.n_patches} patch"
                  f"{'es' if mesh.n_patches > 1 else ''}, {holes} holes.", "",
                  "| method | E_S | E_C | flips | strain max | overlaps | s | cpu s | notes |",
                  "|---|---:|---:|---:|---:|---:|---:|---:|---|"]
        for r in rows:
            lines.append(f"| {r['method']} | {r['es']:.4g} | {r['ec']:.4g} | {r['flips']} | "
                         f"{r['smax']:.3g} | {r['overlaps']} | {r['wall']:.2f} | "
                         f"{r['cpu']:.2f} | {r['extra']} |")
        if name in figures:
            lines += ["", f"![{name}, default pipeline]({figures[name]})"]
        lines.append("")
    old = path.read_text(encoding="utf-8") if path.exists() else ""
    if NESTING_START in old:  # the nesting study is its own run (--nesting)
        kept = NESTING_START + old.split(NESTING_START, 1)[1].split(NESTING_END, 1)[0]
        lines += [kept + NESTING_END, ""]
    path.write_text("\n".join(lines), encoding="utf-8")


NESTING_START, NESTING_END = "<!-- nesting:start -->", "<!-- nesting:end -->"


def _mix() -> Mesh:
    """A mix of our own: 24 patches of six kinds and several sizes (caps, saddles, plates
    with holes, cylinder strips, cone sectors, height fields), as one mesh."""
    rng = np.random.default_rng(7)
    parts = []
    for k in range(24):
        scale = float(rng.uniform(0.4, 1.6))
        kind = k % 6
        if kind == 0:
            v, f = shapes.sphere_cap(n=12, half_angle=float(rng.uniform(0.4, 0.9)))
        elif kind == 1:
            v, f = shapes.saddle(n=10, curvature=float(rng.uniform(0.2, 0.6)))
        elif kind == 2:
            v, f = plate_with_holes(12, 8, ((0.5, 0.5, 0.18),), size=(2.0, 1.0))
        elif kind == 3:
            v, f = shapes.cylinder_strip(n_around=16, n_along=4,
                                         angle=float(rng.uniform(1.0, 3.0)))
        elif kind == 4:
            v, f = shapes.cone_sector(n_around=16, n_along=5)
        else:
            v, f = shapes.height_field(n=10, amplitude=0.2)
            v = v / np.ptp(v[:, 0])
        parts.append((scale * np.asarray(v, float) + [4.0 * k, 0.0, 0.0], np.asarray(f)))
    vertices, faces, n = [], [], 0
    for v, f in parts:
        vertices.append(v)
        faces.append(f + n)
        n += len(v)
    return Mesh.from_arrays(np.vstack(vertices), np.vstack(faces))


#: The nesting study's cases: (how the pieces are made, mesh, options).
NESTING = {
    "boeing.off (122 pieces)": (
        "CGAL's CAD part, `relax=none` (its pieces are planar: every map is exact)",
        lambda: load_mesh(ROOT / "tests" / "data" / "boeing.off"),
        FlattenOptions(relax="none")),
    "hand_lowres pieces at 0.10": (
        "the darts study's run: `max_strain=0.10, darts=auto, max_pieces=256`",
        lambda: load_mesh(ROOT / "tests" / "data" / "hand_lowres.obj"),
        FlattenOptions(max_strain=0.10, darts="auto", max_pieces=256)),
    "mannequin-devil quarters": (
        HOW["mannequin-devil quarters"], PARTS["mannequin-devil quarters"], FlattenOptions()),
    "mix of 24": ("`_mix()`: 24 generated patches of six kinds, scales 0.4 to 1.6, "
                  "`relax=none`", _mix, FlattenOptions(relax="none")),
}


def _outlines(result) -> tuple[list[np.ndarray], float, float]:
    """Each pattern's outline as laid out, the gap used and the pieces' planar area."""
    from flatten_core.layout.sheet import stock

    uv = result.planar_uv
    return ([np.asarray(uv[p.loops[0]], dtype=np.float64) for p in result.patches],
            float(result.options["layout_gap"]), stock(result)["pieces_area"])


def _stock_of(placed: list[np.ndarray], width: float | None) -> tuple[float, float]:
    """(width, length) of the stock the placed outlines cover, as
    :func:`flatten_core.layout.sheet.stock` measures it."""
    pts = np.vstack(placed)
    w = width if width is not None else float(pts[:, 0].max() - min(0.0, pts[:, 0].min()))
    return w, float(pts[:, 1].max() - min(0.0, pts[:, 1].min()))


def _rows(outlines, gap, width):
    from flatten_core.layout.placement import place
    from flatten_core.layout.rows import pack_rows

    t0 = time.perf_counter()
    where = pack_rows(outlines, gap, width)
    dt = time.perf_counter() - t0
    return [place(o, w) for o, w in zip(outlines, where, strict=True)], dt


def _nest(outlines, gap, width, evaluations=None):
    from flatten_core.layout import nesting

    budget = nesting.NEST_EVALUATIONS
    if evaluations is not None:
        nesting.NEST_EVALUATIONS = evaluations
    try:
        t0, c0 = time.perf_counter(), time.process_time()
        n = nesting.nest(outlines, gap, width)
        dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        nesting.NEST_EVALUATIONS = budget
    placed = [o @ np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]).T + off
              for o, a, off in zip(outlines, n.angles, n.offsets, strict=True)]
    return placed, dt, cpu, n


def _busy(seconds: float) -> None:
    end = time.perf_counter() + seconds
    x = 0
    while time.perf_counter() < end:
        x += 1


def nesting_study(only: list[str] | None = None) -> list[str]:
    """Rows against nest on each of :data:`NESTING`: utilisation and time; the nested
    layout run again with both cores kept busy, to show it is the same bits."""
    import multiprocessing as mp

    from flatten_core.layout import nesting

    lines = [
        "| pieces | patterns | gap | layout | roll width | length | utilisation | s | "
        "cpu s |", "|---|---:|---:|---|---:|---:|---:|---:|---:|"]
    notes = []
    for name, (how, make, options) in NESTING.items():
        if only and name not in only:
            continue
        try:
            mesh = _mesh(make())
        except errors.UnreadableFile:
            print(f"skip {name}: not present")
            continue
        t0 = time.perf_counter()
        result = flatten(mesh, options)
        made = time.perf_counter() - t0
        outlines, gap, area = _outlines(result)
        placed, dt = _rows(outlines, gap, None)
        w_rows, l_rows = _stock_of(placed, None)
        rows = [("rows, near-square sheet", w_rows, l_rows, dt, dt)]
        _, dt = _rows(outlines, gap, w_rows)
        for label, width, evals in (
                ("nest, the rows' width", w_rows, None),
                ("nest, its own width", None, None),
                (f"nest, the rows' width, {5 * nesting.NEST_EVALUATIONS:,} evaluations",
                 w_rows, 5 * nesting.NEST_EVALUATIONS)):
            placed, dt, cpu, n = _nest(outlines, gap, width, evals)
            w, length = _stock_of(placed, width)
            rows.append((label, w, length, dt, cpu))
            if label == "nest, the rows' width":
                first = n
        for label, w, length, dt, cpu in rows:
            lines.append(f"| {name} | {len(outlines)} | {gap:.3g} | {label} | {w:.4g} | "
                         f"{length:.4g} | {area / (w * length):.3f} | {dt:.2f} | "
                         f"{cpu:.2f} |")
            print(lines[-1], flush=True)
        hogs = [mp.Process(target=_busy, args=(max(5.0, 3 * rows[1][3]),)) for _ in range(2)]
        for h in hogs:
            h.start()
        try:
            _, loaded, _, again = _nest(outlines, gap, w_rows)
        finally:
            for h in hogs:
                h.join()
        same = (again.angles.tobytes() == first.angles.tobytes()
                and again.offsets.tobytes() == first.offsets.tobytes())
        notes.append(f"- {name}: {how}; flattened in {made:.1f} s. Nested again with two "
                     f"busy processes on the 2 cores: {loaded:.2f} s, "
                     f"{'the same bits' if same else 'A DIFFERENT LAYOUT'}.")
        print(notes[-1], flush=True)
    return lines + [""] + notes


def nesting_section(study: list[str], load: str) -> list[str]:
    from flatten_core.layout import nesting

    return [
        NESTING_START, "## Nesting", "",
        "Generated by `.venv/bin/python benchmarks/bench_parts.py --nesting --write` "
        f"(one run, {load}). The patterns of each result, laid out again from their "
        "outlines: in rows (`layout=\"rows\"`, their least-area rectangles, on the "
        "near-square sheet rows choose without `sheet_width`) and nested "
        f"(`layout=\"nest\"`: sparrow, seed {nesting.NEST_SEED}, one thread, "
        f"{nesting.NEST_EVALUATIONS:,} evaluations) on a roll as wide as the rows' sheet "
        "and on a roll of its own width (the square root of the grown outlines' area). "
        "`utilisation` is the pieces' planar area over width x length of the stock; `s` "
        "and `cpu s` the layout's own time. PackingSolver, the other kept nesting "
        "library, has no wheel for this Python (3.11; its PyPI releases need 3.12), and "
        "the binary inside `pyckingsolver` (a shapely front to it) needs glibc 2.38, "
        "newer than this machine's 2.36: it was not measured.", "",
        *study, "", NESTING_END]


def write_nesting(section: list[str], path: Path) -> None:
    """Replace the nesting section of ``path`` (or append it)."""
    text = path.read_text(encoding="utf-8")
    block = "\n".join(section)
    if NESTING_START in text:
        head, rest = text.split(NESTING_START, 1)
        text = head + block + rest.split(NESTING_END, 1)[1]
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    path.write_text(text, encoding="utf-8")



def main() -> None:
    as_a_worker()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", help="case names to run")
    ap.add_argument("--write", action="store_true", help="write docs/parts.md")
    ap.add_argument("--disk-runs", type=int, default=2,
                    help="runs per mode of the disk guard study (default 2)")
    ap.add_argument("--nesting", action="store_true",
                    help="only the nesting study (rows against nest); with --write it "
                    "replaces the Nesting section of docs/parts.md")
    ap.add_argument("--disk-guard", action="store_true",
                    help="only the disk guard study, on the accuracy study's disks")
    args = ap.parse_args()
    load = f"load average {os.getloadavg()[0]:.1f} at the start"
    if args.disk_guard:
        disk_guard_study(_study_meshes(), args.disk_runs)
        return
    if args.nesting:
        section = nesting_section(nesting_study(args.only), load)
        if args.write:
            write_nesting(section, DOCS / "parts.md")
            print(f"wrote the Nesting section of {DOCS / 'parts.md'}")
        return
    results = {}
    for name, make in {**HOLES, **PARTS}.items():
        if args.only and name not in args.only:
            continue
        try:
            mesh = _mesh(make())
        except errors.UnreadableFile:
            print(f"skip {name}: not present")
            continue
        results[name] = (mesh, run(name, mesh))
    hard = {n: m for n, (m, _) in results.items()
            if n in ("holes.off", "sheet_wavy_strong", "plate_wavy")}
    guard = guard_study(hard) if hard else []
    disks = {**({} if args.only else _study_meshes()),
             **{n: m for n, (m, _) in results.items() if n == "mannequin-devil quarters"}}
    lines, summary = disk_guard_study(disks, args.disk_runs) if disks else ([], "")
    lift = lift_study({n: m for n, (m, _) in results.items() if n in HOLES})
    if args.write:
        write_markdown(results, guard, dict(lines=lines, summary=summary, runs=args.disk_runs),
                       lift, DOCS / "parts.md", load, pictures(results))
        print(f"wrote {DOCS / 'parts.md'}")


if __name__ == "__main__":
    main()
