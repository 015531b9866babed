"""Material limits: ``max_strain`` with ``darts="auto"`` on the deep and the gentle meshes.

For each mesh and strain limit it runs the default pipeline with ``max_strain`` and
``darts="auto"`` and records whether the limit is met, flips, darts cut, their length
against the boundary's, E_S, E_C, the worst strain and the time. Rows are appended to a
JSON-lines file as they finish (a long run can be stopped and resumed), and ``docs/darts.md``
is written from it with pictures of two patterns (its "Reading" section, written by hand,
is kept)::

    .venv/bin/python benchmarks/bench_darts.py                       # every mesh present
    .venv/bin/python benchmarks/bench_darts.py --only hand_lowres three_peaks
    .venv/bin/python benchmarks/bench_darts.py --only three_peaks --pieces 16  # in pieces
    .venv/bin/python benchmarks/bench_darts.py --report              # docs from the rows

It runs with the service's worker thread limits. ``--ceiling`` bounds each run (seconds,
the pipeline's ``time_ceiling``: no dart is started after it).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from worker import as_a_worker  # noqa: E402

from flatten_core import Mesh, shapes  # noqa: E402
from flatten_core.mesh.io import load_mesh  # noqa: E402
from flatten_core.pipeline import FlattenOptions, flatten  # noqa: E402

SHARED = ROOT.parent / "shared" / "data" / "meshes"
DOCS = ROOT / "docs"
ROWS = ROOT / "benchmarks" / "results" / "darts.jsonl"

#: Deep patches (worst edge strain of the default 1.4 to 15, docs/accuracy.md), smallest
#: first, and gentle ones.
DEEP = ["hand_lowres.obj", "three_peaks.off", "camelhead.off", "mannequin-devil.off",
        "face.obj", "bimba_i.obj", "igea_neckcut_DERIVED.ply"]
GENTLE = ["nefertiti.off", "mountain.obj", "height_field"]
#: Generated meshes run only when named with ``--only`` (a hemisphere: three gores at 0.05).
EXTRA = ["hemisphere"]
LIMITS = (0.10, 0.05)
#: The heading from which docs/darts.md is written by hand (kept when the rows are).
READING = "## Reading"
#: Meshes whose pattern is drawn (at the first limit).
PICTURES = ("nefertiti", "hand_lowres")


def load(name: str) -> Mesh | None:
    if name == "height_field":
        return Mesh.from_arrays(*shapes.height_field(n=60))
    if name == "hemisphere":
        return Mesh.from_arrays(*shapes.sphere_cap(n=40, half_angle=np.pi / 2))
    path = SHARED / name
    return load_mesh(path) if path.exists() else None


def stem(name: str) -> str:
    return name.split(".")[0]


#: The commit the rows without one came from (the first whole study, docs/darts.md's
#: history).
FIRST_STUDY = "dc71354"


def commit() -> str:
    """The short id of the checkout's commit, ``+`` when its flatten_core has changes."""
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True,
                          capture_output=True).stdout.strip()
    dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", "flatten_core"],
                           cwd=ROOT).returncode
    return head + ("+" if dirty else "")


def overlap_share(uv: np.ndarray, faces: np.ndarray) -> float:
    """The share of a pattern's area that lies on more of it (0: it lies flat once over;
    a closed dart whose sides cross by round-off counts its sliver)."""
    import shapely

    triangles = shapely.polygons(uv[faces])
    total = float(shapely.area(triangles).sum())
    return max(0.0, (total - float(shapely.union_all(triangles).area)) / total)


def run(name: str, mesh: Mesh, limit: float, ceiling: float | None,
        max_pieces: int = 1) -> tuple[dict, object]:
    from flatten_core.cutting.darts import closing_gap

    gap = closing_gap(mesh, limit)
    t0 = time.perf_counter()
    r = flatten(mesh, FlattenOptions(max_strain=limit, darts="auto", max_pieces=max_pieces),
                time_ceiling=ceiling)
    seconds = time.perf_counter() - t0
    m = r.metrics
    cut = r.cut
    return {
        "mesh": stem(name), "vertices": mesh.n_vertices, "faces": mesh.n_faces,
        "limit": limit, "met": bool(m.limit_met), "flips": m.flipped_faces,
        "darts": 0 if cut is None else len(cut.darts),
        "stop": "limit_met" if cut is None else cut.stop,
        "ratio": 0.0 if cut is None else cut.total_length / cut.boundary_length,
        "max_pieces": max_pieces, "pieces": 1 if cut is None else cut.pieces,
        "seam_ratio": 0.0 if cut is None else cut.seam_length / cut.boundary_length,
        "es": m.area_error, "ec": m.shape_error, "smax": m.strain_max,
        "seconds": round(seconds, 2), "ceiling": ceiling,
        "cones": int((gap > 0).sum()), "saddles": int((gap < 0).sum()),
        "overlap": overlap_share(r.planar_uv, r.planar_mesh.faces),
        **_seams(cut), "match_seconds": round(r.timings_ms.get("seams", 0.0) / 1000.0, 2),
        **_outlines(r),
        "commit": commit(),
    }, r


def _seams(cut) -> dict:
    """The seams' and darts' worst side mismatch as released and after the matching
    (``seam_tolerance``), the seam seconds and the notches."""
    if cut is None:
        return {"mismatch_before": 0.0, "mismatch": 0.0, "notches": 0}
    s = cut.summary()
    before = s["mismatch_max"] if cut.match is None else max(cut.match["before"], default=0.0)
    return {"mismatch_before": before, "mismatch": s["mismatch_max"],
            "notches": len(cut.notches), "seams": len(cut.joins)}


def _outlines(result) -> dict:
    """The pieces' outline turning (:func:`flatten_core.cutting.seams.pieces_turning`: mean and
    most; :func:`flatten_core.cutting.seams.cut_turning`: its part on the seams and darts,
    mean) and the smallest piece's share of the surface."""
    from flatten_core.cutting.seams import cut_turning, pieces_turning

    turning = pieces_turning(result)
    area = result.planar_mesh.face_areas
    shares = ([float(area[p.faces].sum() / area.sum()) for p in result.patches]
              if result.patches else [1.0])
    return {"turning": float(turning.mean()), "turning_max": float(turning.max()),
            "cut_turning": float(cut_turning(result).mean()), "smallest": min(shares)}


def report(rows: list[dict], out: Path) -> None:
    lines = [
        "# Material limits: strain cap and darts",
        "",
        "`max_strain` with `darts=\"auto\"` (at most "
        f"{_auto()} darts), the default pipeline otherwise. Written by "
        "`benchmarks/bench_darts.py` (rows in `benchmarks/results/darts.jsonl`); "
        "service worker thread limits, on a shared 2-core machine with other jobs "
        "running (times are wall times there, up to several times an idle machine's).",
        "",
        "Columns: limit met, flipped faces, the share of the pattern's area that lies on "
        "more of it (`overlap %`: parts folded over others, which cannot be cut from one "
        "sheet as they lie; a closed dart whose sides cross by round-off shows a trace), "
        "darts cut, their total 3D length over the "
        "boundary's, why the cutting stopped (`limit_met`, `cap`, `no_candidate`, "
        "`time_limit`: the run's `--ceiling`), E_S, E_C, the worst edge strain reached, "
        "wall time.",
        "",
        "How it works (`flatten_core/cutting/darts.py`, `flatten_core/release/limit.py`): the "
        "metric polish takes the limit as its strain cap when its start is within it; "
        "when not, tightening stages (each caps the strain just above the map's own "
        "worst, so the barrier pushes the worst edges in) pull it towards the limit "
        "first. When the limit still fails, darts are cut: each the shortest 3D path "
        "along mesh edges to the vertex with the most angle deficit about it (the "
        "positive part of the angle defect over two rings: the strain a flat pattern "
        "cannot avoid is the surface's Gaussian curvature, a vertex on a cut sheds its "
        "own, and only a deficit opens a dart; a saddle's excess presses its sides "
        "together) among those the last "
        "pattern strains past the limit, from an unused vertex of the original boundary "
        "or on from an earlier dart's tip (that dart then runs deeper); its vertices are "
        "split (the tip kept single, the patch stays a disk). When a batch leaves the "
        "worst strain where it was, the next aims first at the vertices past the limit "
        "whose corners cannot open to 2 pi within it (`closing_gap`), branching off a "
        "dart's side when earlier darts fence them off. The cuts come in batches "
        "of 1, 2, 4 ... between flattenings by the whole default pipeline, each pattern "
        "(the first too) held one-to-one: a start whose outline does not cross itself, "
        "and a scaffold of triangles between the outline and a frame about it that keeps "
        "a dart's sides apart (`flatten_core/release/scaffold.py`). Each cut patch is "
        "released twice, the less strained kept: from the last pattern with the new "
        "slits opened a little (`slit_start`: each slit vertex moved into the patch along "
        "its inner angle's bisector), and afresh from the usual one-to-one starts. When a "
        "batch meets the limit its shortest prefix that does is found by bisection; at "
        f"most {_auto()} darts and {_rounds()} cuts per dart. When the limit is not met, "
        "the answer is the least strained pattern tried.",
        "",
        "`cones / saddles`: the input's interior vertices whose fan of corner angles "
        "cannot close flat with every edge within the limit "
        "(`flatten_core.cutting.darts.closing_gap`): at a cone point the corners cannot open to "
        "2 pi (no pattern meets the limit unless a dart runs through it), at a saddle they "
        "cannot fold to 2 pi (a dart helps only where its opening further on can take the "
        "excess; a dart's tip there cannot). `commit`: the code that made the row "
        "(`+`: with uncommitted changes to `flatten_core`).",
        "",
        "`pieces`: with `--pieces N` (`max_pieces=N`, `flatten_core/cutting/pieces.py`), the "
        "pieces the patch was cut into (of at most N) where one piece failed the limit "
        "with at most 3 darts: the most strained piece is cut in two across its most "
        "strained vertex (a level set of the difference of 3D distances to the ends of its "
        "longest extent through it), or, where every such cut would be a ring leaving a "
        "hole, along the surface from the boundary over its most curved strained vertex "
        "and back (a piece under 8 faces only so, through its strained vertex); each "
        "piece is flattened one-to-one; then pieces that meet the limit are joined again "
        "where their union still does, smallest first; a piece that still fails is "
        "darted, and the pieces are laid out as several patches. `seam / boundary "
        "length`: the seams' "
        "3D length over the boundary's. Rows without pieces are one piece "
        "(`max_pieces=1`).",
        "",
        "`seam mismatch %`: the largest relative difference `|L_a - L_b| / mean` between "
        "the 2D lengths of a seam's (or dart's) two sides as the pieces' own releases left "
        "them -> after the matching (`seam_tolerance`, default 0.5 %: each piece polished "
        "again with a penalty pulling each of its seam sides to the mean of both and "
        "another holding each side's bends, `flatten_core/release/chains.py`, the strain "
        "cap and the flip guard kept; the "
        "stretches between notches are matched alike, so the notches meet). `notches`: "
        "the match marks on the seams and darts (`notch_spacing=\"auto\"`, both sides'). "
        "`time s (matching)`: the matching's share of the wall time in brackets. Blank: a "
        "row from before the columns.",
        "",
        "`turning`: the total turning of each piece's outline in the plane over 2 pi "
        "(`flatten_core.cutting.seams.outline_turning`: the sum of the exterior angles' sizes; 1 "
        "for a convex outline, more where it zigzags), mean over the pieces, and in "
        "brackets the most; `on cuts`: its part at the outline's vertices between two "
        "edges of a seam or a dart (`flatten_core.cutting.seams.cut_turning`: the input's "
        "own boundary left out), mean. The seams run along smooth curves through the faces, "
        "the faces they cross split (`flatten_core/cutting/seam_curves.py`: each seam's "
        "chain of edges averaged into a curve, held at its ends and at the cone points a "
        "cut ran through, and the signed distance across the surface from it split along; "
        "`flatten_core.cutting.pieces.smooth_until`: every seam on its first curve at "
        "once, a failing piece released again from its pattern with the edges' strains "
        "pulled in (`strain_start`); when a piece then fails the limit, its seams seam by "
        "seam, the first of "
        "`SMOOTH_LEVELS` (the curve of 12 or 8 rounds of averaging, 12 with more cone "
        "points held, 4) under which both its pieces still meet the limit, a failing "
        "piece released again from that start, from its pattern before the move and from "
        "its least strained, the levels after the first within `SMOOTH_RELEASES` releases "
        "a piece; "
        "else the seam stays on its edges), "
        "and so do the darts of a patch in one piece where the curved darts' pattern still "
        "meets the limit (`flatten_core/cutting/dart_curves.py`; a piece's darts run along "
        "its edges). `smallest %`: the smallest piece's share of the surface's area.",
        "",
        "| mesh | vertices | limit | cones / saddles | met | flips | overlap % | darts | "
        "dart / boundary length | pieces | seam / boundary length | turning | on cuts | "
        "smallest % | seam mismatch % | "
        "notches | stop | E_S | E_C | worst strain | time s (matching) | commit |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
        "---|",
    ]
    for r in rows:
        lines.append(f"| {r['mesh']} | {r['vertices']} | {r['limit']:g} | "
                     f"{r.get('cones', '')} / {r.get('saddles', '')} | "
                     f"{'yes' if r['met'] else 'no'} | {r['flips']} | "
                     f"{_percent(r.get('overlap'))} | {r['darts']} | "
                     f"{r['ratio']:.3f} | {_pieces(r)} | {r.get('seam_ratio', 0.0):.3f} | "
                     f"{_turning(r)} | {_cut_turning(r)} | {_smallest(r)} | {_mismatch(r)} | "
                     f"{r.get('notches', '')} | {r['stop']} | "
                     f"{r['es']:.4g} | {r['ec']:.4g} | "
                     f"{r['smax']:.3g} | {r['seconds']:.1f}{_matching(r)} | "
                     f"{r.get('commit', FIRST_STUDY)} |")
    one = [r for r in rows if r.get("max_pieces", 1) == 1]
    met = [r for r in one if r["met"]]
    cut = [r for r in rows if r.get("max_pieces", 1) > 1]
    bare = [f"{r['mesh']} at {r['limit']:g}" for r in one if not r["met"] and not r["darts"]]

    lines += ["", f"In one piece: limit met on {len(met)} of {len(one)} runs ("
              f"{sum(not r['darts'] for r in met)} of them without a dart)" + (
                  f"; in pieces: on {sum(r['met'] for r in cut)} of {len(cut)}" if cut
                  else "") + "; flipped faces "
              f"on {sum(r['flips'] > 0 for r in rows)}; more than 0.1 % of the pattern lying "
              f"on itself on {sum(r.get('overlap', 0.0) > 1e-3 for r in rows)} (of "
              f"{sum('overlap' in r for r in rows)} measured)."]
    if bare:
        lines += ["", "Not met and answered without a dart (no dart tried lowered the worst "
                  "strain, or no time was left for one): " + ", ".join(bare) + "."]
    done = {(r["mesh"], r["limit"]) for r in rows}
    missing = [f"{stem(n)} at {lim:g}" for n in GENTLE + DEEP for lim in LIMITS
               if (stem(n), lim) not in done]
    if missing:
        lines += ["", "Not run here (the shared machine's time; run them with `--only`): "
                  + ", ".join(missing) + "."]
    for name in PICTURES:
        for figure in sorted({_figure(name, r.get("max_pieces", 1)) for r in rows
                              if r["mesh"] == name} | {name}):
            fig = DOCS / f"darts_{figure}.png"
            if fig.exists():
                lines += ["", f"![{figure}]({fig.name})"]
    text = "\n".join(lines) + "\n"
    old = out.read_text(encoding="utf-8") if out.exists() else ""
    if READING in old:  # the hand-written reading below the generated part is kept
        text += "\n" + old[old.index(READING):]
    out.write_text(text, encoding="utf-8")


def _figure(name: str, max_pieces: int) -> str:
    """The picture's name: the mesh's, with ``_pieces`` for a run in pieces."""
    return name if max_pieces == 1 else f"{name}_pieces"


def _pieces(row: dict) -> str:
    """A table cell: pieces cut, of the most allowed ("1" for a one-piece run)."""
    most = row.get("max_pieces", 1)
    return "1" if most == 1 else f"{row['pieces']} of {most}"


def _mismatch(row: dict) -> str:
    """A table cell: the worst seam or dart mismatch before -> after the matching, %."""
    if "mismatch" not in row:
        return ""
    if not row["darts"] and row.get("pieces", 1) <= 1:
        return "-"
    return f"{100 * row['mismatch_before']:.2f} -> {100 * row['mismatch']:.2f}"


def _turning(row: dict) -> str:
    """A table cell: the outlines' mean turning (the most in brackets), blank before."""
    if "turning" not in row:
        return ""
    return f"{row['turning']:.2f} ({row['turning_max']:.2f})"


def _cut_turning(row: dict) -> str:
    """A table cell: the outlines' mean turning on the seams and darts, blank before."""
    return f"{row['cut_turning']:.2f}" if "cut_turning" in row else ""


def _smallest(row: dict) -> str:
    """A table cell: the smallest piece's share of the surface, %, blank before."""
    return "" if "smallest" not in row else f"{100 * row['smallest']:.1f}"


def _matching(row: dict) -> str:
    """A table cell's tail: the matching's seconds (part of the time), when it ran."""
    return f" ({row['match_seconds']:.1f})" if row.get("match_seconds") else ""


def _percent(value: float | None) -> str:
    """A table cell: a share as a percentage, blank for a row from before the column."""
    if value is None:
        return ""
    return f"{100 * value:.2g}" if value >= 1e-6 else "0"  # below: round-off


def _auto() -> int:
    from flatten_core.cutting.darts import AUTO_DARTS

    return AUTO_DARTS


def _rounds() -> int:
    from flatten_core.cutting.darts import ROUNDS_PER_DART

    return ROUNDS_PER_DART



def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", help="mesh names (stems) to run")
    ap.add_argument("--limits", nargs="*", type=float, default=list(LIMITS))
    ap.add_argument("--ceiling", type=float, default=None,
                    help="seconds per run (no dart starts after it)")
    ap.add_argument("--pieces", type=int, default=1,
                    help="max_pieces of each run (default 1: one piece)")
    ap.add_argument("--report", action="store_true", help="only write docs/darts.md")
    ap.add_argument("--out", default=str(DOCS / "darts.md"))
    args = ap.parse_args()
    if not args.report:
        as_a_worker()
        from flatten_core.export.options import ExportOptions
        from flatten_core.export.picture import write_picture
        from flatten_core.release import kernels

        kernels.warm()
        ROWS.parent.mkdir(parents=True, exist_ok=True)
        for name in GENTLE + DEEP + EXTRA:
            if (args.only and stem(name) not in args.only) or (
                    name in EXTRA and not args.only):
                continue
            mesh = load(name)
            if mesh is None:
                print(f"{name}: not found, skipped", flush=True)
                continue
            for limit in args.limits:
                row, result = run(name, mesh, limit, args.ceiling, args.pieces)
                print(json.dumps(row), flush=True)
                with ROWS.open("a", encoding="utf-8") as fh:
                    fh.write(json.dumps(row) + "\n")
                if stem(name) in PICTURES and limit == args.limits[0]:
                    figure = DOCS / f"darts_{_figure(stem(name), args.pieces)}.png"
                    figure.write_bytes(write_picture(
                        result, ExportOptions(colour_by="edge_strain", image_width=1400,
                                              image_height=800, show_3d=True)))
    rows: dict[tuple, dict] = {}
    if ROWS.exists():
        for line in ROWS.read_text(encoding="utf-8").splitlines():
            r = json.loads(line)
            rows[(r["mesh"], r["limit"], r.get("max_pieces", 1))] = r  # the latest wins
    order = [stem(n) for n in GENTLE + DEEP + EXTRA]
    report(sorted(rows.values(), key=lambda r: (order.index(r["mesh"])
                                                if r["mesh"] in order else 99, -r["limit"],
                                                r.get("max_pieces", 1))),
           Path(args.out))


if __name__ == "__main__":
    main()
