"""Accuracy study: our maps and releases beside libigl's LSCM, ARAP and SLIM, same run.

Writes ``docs/accuracy.md`` (tables), ``docs/accuracy_<mesh>.png`` (patterns coloured by
area distortion) and ``docs/accuracy_time.png`` (E_S + E_C against time, ours under time
limits of 1 to 16 times the map's, libigl's SLIM and ARAP iteration by iteration) and
prints the table as it goes::

    .venv/bin/python benchmarks/bench_accuracy.py            # all meshes present
    .venv/bin/python benchmarks/bench_accuracy.py --only nefertiti hand_lowres

It runs, peers included, with the thread limits and allocator settings of the service's
worker processes. Peers (PyPI ``libigl``, the ``bench`` extra) start from libigl's tutorial
map (harmonic, circle boundary) scaled to the surface's area: ``igl.lscm`` (two pins,
scaled to true area), ``igl.arap_solve`` (``max_iter`` = its default 10) and
``igl.slim_solve`` (symmetric Dirichlet, 5 iterations).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import peers  # noqa: E402
from worker import as_a_worker  # noqa: E402

from flatten_core import FlattenOptions, Mesh, flatten, flatten_arrays, shapes  # noqa: E402
from flatten_core.mesh.io import load_mesh  # noqa: E402
from flatten_core.metrics import measure  # noqa: E402
from flatten_core.release.budget import Budget  # noqa: E402
from flatten_core.release.flip_guard import boundary_self_overlaps  # noqa: E402
from flatten_core.release.metric import MetricRelease, polish  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data" / "meshes"
DOCS = ROOT / "docs"

DISKS = ["nefertiti.off", "hand_lowres.obj", "three_peaks.off", "camelhead.off",
         "mannequin-devil.off", "bull_1.obj", "mountain.obj", "face.obj", "bimba_i.obj",
         "igea_neckcut_DERIVED.ply"]

SURF1_V = np.array([[0.3, 0.4, 1.0], [0.6, 0.5, 1.0], [0.2, 0.2, 0.0], [0.1, 0.6, 0.0],
                    [0.4, 0.9, 0.0], [0.8, 0.7, 0.0], [0.7, 0.3, 0.0]])
SURF1_F = np.array([[6, 5, 2], [6, 2, 7], [1, 5, 4], [1, 2, 5], [4, 3, 1], [3, 7, 1],
                    [1, 7, 2]]) - 1

SYNTHETIC = {
    "height_field": lambda: shapes.height_field(n=60),
    "surf1": lambda: (SURF1_V, SURF1_F),
    "sphere_cap": lambda: shapes.sphere_cap(n=20),
    "saddle": lambda: shapes.saddle(n=20),
    "cylinder_strip": lambda: shapes.cylinder_strip(),
    "cone_sector": lambda: shapes.cone_sector(),
}

#: E_S and E_C of the full release at c910d4a (``relax_time_limit="none"`` with
#: ``relax_tolerance=1e-4``, docs/accuracy.md then): the quality the default is held to
#: (issue 26: E_S + E_C within 1.10x).
FULL_AT_C910D4A = {
    "nefertiti.off": (0.01203, 0.0378),
    "hand_lowres.obj": (0.2721, 0.538),
    "three_peaks.off": (0.02549, 0.2083),
    "camelhead.off": (0.05742, 0.2883),
    "mannequin-devil.off": (0.05887, 0.3629),
    "bull_1.obj": (0.008267, 0.03909),
    "mountain.obj": (0.009513, 0.0525),
    "face.obj": (0.04609, 0.3339),
    "bimba_i.obj": (0.05179, 0.4381),
    "igea_neckcut_DERIVED.ply": (0.0263, 0.452),
    "height_field": (0.002291, 0.003197),
    "surf1": (0.005442, 0.3106),
    "sphere_cap": (0.01556, 0.01849),
    "saddle": (0.01208, 0.02509),
    "cylinder_strip": (3.997e-13, 1.995e-13),
    "cone_sector": (2.848e-13, 1.625e-13),
}
#: The default's E_S + E_C over the full release's at c910d4a, at most.
QUALITY_TARGET = 1.10
#: The default's whole call over libigl's harmonic map + SLIM-5, at most: from 2k faces,
#: and below.
SPEED_TARGET, SMALL_SPEED_TARGET, SMALL_FACES = 0.5, 1.0, 2000
#: Time limits of our release in the time plot, as multiples of ``relax="none"``'s time.
TIME_MULTIPLES = (1, 2, 4, 8, 16)
#: libigl SLIM and ARAP iterations recorded for the time plot.
PEER_ITERATIONS = 10

#: (label, options) of our methods; the first is the default pipeline.
OURS = [
    ("default (best start + metric)", FlattenOptions()),
    ("thorough (relax_tolerance=1e-4)", FlattenOptions(relax_tolerance=1e-4)),
    ("best start + spring", FlattenOptions(relax="spring", relax_time_limit="none")),
    ("fixed_circle", FlattenOptions(method="fixed_circle", relax="none")),
    ("virtual_boundary 1/d", FlattenOptions(relax="none")),
    ("virtual_boundary uniform", FlattenOptions(weights="uniform", relax="none")),
    ("virtual_boundary auto radius", FlattenOptions(radius="auto", relax="none")),
    ("lscm", FlattenOptions(method="lscm", relax="none")),
    ("vb + arap", FlattenOptions(relax="arap", relax_start="method",
                                 relax_time_limit="none")),
    ("vb + symmetric_dirichlet", FlattenOptions(relax="symmetric_dirichlet",
                                                relax_start="method", relax_time_limit="none")),
    ("vb + spring", FlattenOptions(relax="spring", relax_start="method",
                                   relax_time_limit="none")),
    ("lscm + arap", FlattenOptions(method="lscm", relax="arap", relax_start="method",
                                   relax_time_limit="none")),
]

#: The map alone (``relax="none"``), the ``x none`` ratios' denominator.
NONE_LABEL = "virtual_boundary 1/d"
NONE_OPTIONS = dict(OURS)[NONE_LABEL]

#: Label of the E_C floor row: E_C alone minimised from the default's map, no strain cap.
FLOOR = "E_C floor (E_C alone, no cap)"
#: Our rows that take under this many seconds run ``QUICK_RUNS`` times (the default and the
#: map in alternation); the run of median time is reported (a single run of a few
#: milliseconds is mostly the machine's noise).
QUICK_S = 0.2
QUICK_RUNS = 5
#: The default and SLIM-5 (the ``x slim-5`` ratio's two sides) are timed in alternation,
#: this many pairs when both together take under ``PAIRED_S`` seconds (once above), and each
#: side's median is reported: timed apart, minutes between them, the ratio carried this
#: machine's drift (the same call's CPU time moves up to 2x between runs).
PAIRS = 3
PAIRED_S = 20.0
#: Iteration cap of the floor search.
FLOOR_ITERATIONS = 1000


def load(name: str) -> Mesh | None:
    if name in SYNTHETIC:
        return Mesh.from_arrays(*SYNTHETIC[name]())
    path = SHARED / name
    return load_mesh(path) if path.exists() else None


def row(label, mesh, uv, seconds, extra=""):
    m = measure(mesh.vertices, mesh.faces, uv, mesh.edges)
    overlap = boundary_self_overlaps(uv, mesh.boundary_loop)
    return dict(method=label, es=m.area_error, ec=m.shape_error, flips=m.flipped_faces,
                smax=m.strain_max, sp95=m.strain_p95, seconds=seconds,
                overlap=overlap, extra=extra, ratio=m.face_area_ratio, uv=uv)


def cpu() -> float:
    """This process's CPU seconds (user + system): with one thread for every library (see
    :func:`worker.as_a_worker`), the time a call takes on an idle core, far less sensitive to
    the other jobs on a shared machine than wall time."""
    return time.process_time()


def _timed(mesh: Mesh, opts: FlattenOptions) -> tuple[float, object]:
    """The whole call, validation to metrics: (CPU seconds, result)."""
    t0 = cpu()
    r = flatten_arrays(mesh.vertices, mesh.faces, options=opts)
    return cpu() - t0, r


def run_mesh(name: str, mesh: Mesh, floor: bool = False) -> tuple[list[dict], dict]:
    rows = []
    # the default and the map (the "x none" ratio's two sides) timed in alternation when
    # quick: measured apart, the default's runs first, the ratio carried the drift between
    runs = {OURS[0][0]: [_timed(mesh, OURS[0][1])], NONE_LABEL: [_timed(mesh, NONE_OPTIONS)]}
    if max(runs[OURS[0][0]][0][0], runs[NONE_LABEL][0][0]) <= QUICK_S:
        for _ in range(QUICK_RUNS - 1):
            runs[OURS[0][0]].append(_timed(mesh, OURS[0][1]))
            runs[NONE_LABEL].append(_timed(mesh, NONE_OPTIONS))
    v, f = mesh.vertices, mesh.faces
    slim5 = [_slim_from_start(v, f)]  # (uv, seconds), alternated with the default
    if runs[OURS[0][0]][0][0] + slim5[0][1] <= PAIRED_S:
        for _ in range(PAIRS - 1):
            runs[OURS[0][0]].append(_timed(mesh, OURS[0][1]))
            slim5.append(_slim_from_start(v, f))
    for label, opts in OURS:
        if label not in runs:  # (seconds, result): one, or a few when it is quick
            runs[label] = [_timed(mesh, opts)]
            while runs[label][0][0] <= QUICK_S and len(runs[label]) < QUICK_RUNS:
                runs[label].append(_timed(mesh, opts))
        dt, r = sorted(runs[label], key=lambda x: x[0])[len(runs[label]) // 2]
        extra = ""
        if r.relax is not None:
            extra = f"{r.relax.iterations} it, {r.relax.stop}"
        if r.options.get("n_v"):
            extra = (extra + "; " if extra else "") + f"n_v {r.options['n_v']}"
        rows.append(row(label, mesh, r.uv, dt, extra))
        print(_fmt(name, rows[-1]), flush=True)
    if floor:  # the lowest E_C our optimiser finds: is "E_C <= ARAP's / 2" reachable at all?
        t0 = cpu()
        objective = MetricRelease(v, f, area_weight=0.0)
        uv, rep = polish(objective, rows[1]["uv"], Budget(FLOOR_ITERATIONS), keep="last")
        rows.append(row(FLOOR, mesh, uv, cpu() - t0 + rows[1]["seconds"],
                        f"{rep['iterations']} it from the full release, {rep['stop']}"))
        print(_fmt(name, rows[-1]), flush=True)
    # in CPU seconds like ours: ARAP from the harmonic start without it, SLIM-5 with it
    # (as a libigl user runs it)
    init = peers.harmonic_init(v, f)
    peer_runs = [("libigl lscm", _cpu_of(lambda: peers.igl_lscm(v, f))),
                 ("libigl arap (10 it)", _cpu_of(lambda: peers.igl_arap(v, f, 10, init=init))),
                 # timed beside the default above: the run of median time
                 ("libigl slim (5 it)", sorted(slim5, key=lambda x: x[1])[len(slim5) // 2])]
    for label, (uv, dt) in peer_runs:
        rows.append(row(label, mesh, uv, dt))
        print(_fmt(name, rows[-1]), flush=True)
    return rows, time_series(mesh, rows)


def _slim_from_start(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, float]:
    """libigl's tutorial pipeline as a libigl user runs it: harmonic map + 5 SLIM
    iterations, timed together (uv, CPU seconds)."""
    t0 = cpu()
    uv, _ = peers.igl_slim(v, f, 5, peers.harmonic_init(v, f))
    return uv, cpu() - t0


def _cpu_of(fn) -> tuple[np.ndarray, float]:
    """``fn()``'s map and the CPU seconds of the call (the peers module's own figure is
    wall time)."""
    t0 = cpu()
    uv, _ = fn()
    return uv, cpu() - t0


def _score(mesh: Mesh, uv: np.ndarray) -> float:
    m = measure(mesh.vertices, mesh.faces, uv, mesh.edges)
    return m.area_error + m.shape_error


def time_series(mesh: Mesh, rows: list[dict]) -> dict[str, list[tuple[float, float]]]:
    """(seconds, E_S + E_C) points: ours under time limits of ``TIME_MULTIPLES`` times the
    map's (``relax="none"``) time, and our full default; libigl SLIM and ARAP after each of
    ``PEER_ITERATIONS`` iterations (one precomputation, one iteration a call)."""
    import igl

    v, f = mesh.vertices, mesh.faces
    none = next(r for r in rows if r["method"] == NONE_LABEL)
    ours = [(none["seconds"], none["es"] + none["ec"])]
    for k in TIME_MULTIPLES:
        t0 = cpu()
        r = flatten(mesh, FlattenOptions(relax_time_limit=max(1e-3, (k - 1) * none["seconds"])))
        ours.append((cpu() - t0, r.metrics.area_error + r.metrics.shape_error))
    ours.append((rows[0]["seconds"], rows[0]["es"] + rows[0]["ec"]))  # the default
    init = peers.harmonic_init(v, f)
    slim, arap = [], []
    t0 = cpu()
    data = igl.slim_precompute(np.asfortranarray(v), np.asfortranarray(f, dtype=np.int32),
                               np.asfortranarray(init),
                               igl.MappingEnergyType.SYMMETRIC_DIRICHLET,
                               np.zeros(0, dtype=np.int32),
                               np.asfortranarray(np.zeros((0, 2))), 0.0)
    spent = cpu() - t0
    for _ in range(PEER_ITERATIONS):
        t0 = cpu()
        uv = igl.slim_solve(data, 1)
        spent += cpu() - t0
        slim.append((spent, _score(mesh, np.ascontiguousarray(uv[:, :2]))))
    uv, spent = _cpu_of(lambda: peers.igl_arap(v, f, 1, init=init))
    arap.append((spent, _score(mesh, uv)))
    for _ in range(PEER_ITERATIONS - 1):
        uv, dt = _cpu_of(lambda x=uv: peers.igl_arap(v, f, 1, init=np.ascontiguousarray(x)))
        spent += dt  # (each call repeats the precomputation: an upper bound on its time)
        arap.append((spent, _score(mesh, uv)))
    return {"ours (time limit)": ours, "libigl slim": slim, "libigl arap": arap}


def time_figure(series: dict[str, dict[str, list[tuple[float, float]]]]) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(series)
    cols = 4
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    for ax in axes.ravel()[len(names):]:
        ax.set_axis_off()
    for ax, name in zip(axes.ravel(), names, strict=False):
        for label, style in (("ours (time limit)", "o-"), ("libigl slim", "s--"),
                             ("libigl arap", "^:")):
            pts = series[name][label]
            ax.plot([p[0] for p in pts], [p[1] for p in pts], style, ms=3, label=label)
        none_t = series[name]["ours (time limit)"][0][0]
        ax.axvline(5 * none_t, color="grey", lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("CPU seconds", fontsize=8)
        ax.set_ylabel("E_S + E_C", fontsize=8)
        ax.tick_params(labelsize=7)
    axes.ravel()[0].legend(fontsize=7)
    fig.suptitle("E_S + E_C against time (grey line: 5x the map's time)")
    fig.tight_layout()
    out = DOCS / "accuracy_time.png"
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out.name


def _fmt(name, r):
    return (f"{name:26s} {r['method']:34s} E_S {r['es']:.4g}  E_C {r['ec']:.4g}  "
            f"flips {r['flips']}  strain max {r['smax']:.3g} p95 {r['sp95']:.3g}  "
            f"overlap {'yes' if r['overlap'] else 'no'}  {r['seconds']:.3f} s  {r['extra']}")


def figure(name: str, mesh: Mesh, rows: list[dict]) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm

    pick = [r for r in rows if r["method"].startswith(("default", "libigl arap",
                                                       "libigl slim", "virtual_boundary 1"))]
    fig, axes = plt.subplots(1, len(pick), figsize=(4.2 * len(pick), 4.4))
    norm = TwoSlopeNorm(vmin=-2.0, vcenter=0.0, vmax=2.0)
    for ax, r in zip(np.atleast_1d(axes), pick, strict=True):
        log_ratio = np.log2(np.clip(r["ratio"], 1e-12, None))
        tpc = ax.tripcolor(r["uv"][:, 0], r["uv"][:, 1], mesh.faces,
                           facecolors=np.clip(log_ratio, -2, 2), cmap="coolwarm", norm=norm,
                           edgecolors="none")
        ax.set_aspect("equal")
        ax.set_axis_off()
        ax.set_title(f"{r['method']}\nE_S {r['es']:.3g}  E_C {r['ec']:.3g}  "
                     f"flips {r['flips']}", fontsize=9)
    fig.colorbar(tpc, ax=axes, shrink=0.7, label="log2(planar area / 3D area)")
    fig.suptitle(f"{name}: {mesh.n_vertices} vertices, {mesh.n_faces} faces")
    out = DOCS / f"accuracy_{Path(name).stem}.png"
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out.name


def write_markdown(results: dict[str, tuple[Mesh, list[dict], str]], path: Path,
                   time_fig: str = "") -> None:
    lines = ["# Accuracy study", "",
             "Generated by `.venv/bin/python benchmarks/bench_accuracy.py` (do not edit by "
             "hand). E_S is the area error (paper Eq. 10), E_C the shape error (Eqs. 12-13, "
             "per-triangle edges); lower is better, 0 is an exact development. Strain is "
             "|L' - L| / L per unique edge. Times are CPU seconds of this process (user + "
             "system) with one thread for every library, as the service's workers run, on "
             "this machine (2 cores, shared with other jobs: CPU time varies far less with "
             "their load than wall time); ours and libigl's alike: one run, or for our rows "
             f"under {QUICK_S} s the run of median time of {QUICK_RUNS}; the default and "
             f"SLIM-5 in {PAIRS} alternated pairs when both together take under {PAIRED_S:g} "
             "s, each side's median.", "",
             "Peers start from libigl's tutorial map (harmonic, circle boundary) scaled to "
             "the surface's area; `libigl arap` runs its default `max_iter` = 10, `libigl "
             "slim` 5 iterations of symmetric Dirichlet.", "",
             "## The default against the full release and SLIM-5 (issue 26)", "",
             "The default stops on work done (`relax_tolerance`, `relax_iterations`), never "
             "on a clock: the same mesh and options give the same pattern on any machine. "
             "`x slim-5` is its whole call (validation to metrics) "
             "over libigl's harmonic map + 5 SLIM iterations timed together, the two in "
             "alternation, "
             "both in CPU seconds of one thread "
             f"(targets: <= {SPEED_TARGET} from {SMALL_FACES} faces, <= "
             f"{SMALL_SPEED_TARGET} below); `q` its E_S + E_C over the full release's at "
             f"c910d4a (<= {QUALITY_TARGET}); `<= slim` E_S and E_C each no worse than "
             "SLIM-5's; `thorough` the same pipeline with `relax_tolerance=1e-4` (the full "
             "release of c910d4a).", "",
             "| mesh | faces | default s | slim-5 s | x slim-5 | speed | q | <= slim | flips "
             "| thorough s | thorough q |",
             "|---|---:|---:|---:|---:|---|---:|---|---:|---:|---:|"]
    for name, (mesh, rows, _) in results.items():
        d, full = rows[0], rows[1]
        s5 = next(r for r in rows if r["method"].startswith("libigl slim"))
        base = sum(FULL_AT_C910D4A.get(name, (float("nan"), float("nan"))))
        q = lambda r, b=base: (  # noqa: E731
            f"{(r['es'] + r['ec']) / b:.3f}" if b > 1e-9 else
            ("=" if r["es"] + r["ec"] <= 1e-9 else f"{r['es'] + r['ec']:.2g}"))
        x = d["seconds"] / s5["seconds"]
        target = SPEED_TARGET if mesh.n_faces >= SMALL_FACES else SMALL_SPEED_TARGET
        lines.append(
            f"| {name} | {mesh.n_faces} | {d['seconds']:.3f} | {s5['seconds']:.3f} | "
            f"{x:.2f} | {'met' if x <= target else 'not met'} | {q(d)} | "
            f"{'yes' if d['es'] <= s5['es'] and d['ec'] <= s5['ec'] else 'no'} | "
            f"{d['flips']} | {full['seconds']:.3f} | {q(full)} |")
    if time_fig:
        lines += ["", f"![E_S + E_C against time]({time_fig})"]
    lines += ["", "## Targets (issue 3) per mesh", "",
             "Default pipeline versus the peers: `<=slim` means E_S and E_C both no worse "
             "than libigl SLIM's; `<=arap/2` both at most half of libigl ARAP's. `E_C "
             f"floor` is the lowest E_C found by minimising E_C alone ({FLOOR_ITERATIONS} "
             "L-BFGS iterations from the default's map, no strain cap, E_S ignored): where "
             "it is above half of ARAP's E_C, no flip-free map we can find meets that "
             "target.", "",
             "| mesh | default E_S | default E_C | flips | slim E_S | slim E_C | arap E_S | "
             "arap E_C | E_C floor | <=slim | <=arap/2 |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---|"]
    for name, (_, rows, _) in results.items():
        d = rows[0]
        s = next(r for r in rows if r["method"].startswith("libigl slim"))
        a = next(r for r in rows if r["method"].startswith("libigl arap"))
        fl = next((r for r in rows if r["method"] == FLOOR), {"ec": float("nan")})
        ok_s = d["es"] <= s["es"] and d["ec"] <= s["ec"]
        ok_a = d["es"] <= 0.5 * a["es"] and d["ec"] <= 0.5 * a["ec"]
        lines.append(f"| {name} | {d['es']:.4g} | {d['ec']:.4g} | {d['flips']} | "
                     f"{s['es']:.4g} | {s['ec']:.4g} | {a['es']:.4g} | {a['ec']:.4g} | "
                     f"{fl['ec']:.4g} | {'yes' if ok_s else 'no'} | "
                     f"{'yes' if ok_a else 'no'} |")
    lines += ["", "## Which method when", "",
              "Lowest E_S + E_C among flip-free rows of each mesh (ours and peers):", "",
              "| mesh | best | E_S | E_C | default's E_S + E_C |", "|---|---|---:|---:|---:|"]
    for name, (_, rows, _) in results.items():
        ok = [r for r in rows if r["flips"] == 0 and r["method"] != FLOOR] or rows
        b = min(ok, key=lambda r: r["es"] + r["ec"])
        lines.append(f"| {name} | {b['method']} | {b['es']:.4g} | {b['ec']:.4g} | "
                     f"{rows[0]['es'] + rows[0]['ec']:.4g} |")
    lines += ["", "In words (see also docs/methods.md): pass nothing for the pattern that "
              "stops on work done (the same on every machine); `relax_tolerance=1e-4` for "
              "a little lower E_S and E_C at two to three times the time; "
              "`relax=spring` when the spread of strain matters "
              "more than its total (the default's polish never raises the worst edge "
              "strain, but it concentrates the misfit: the 95th percentile of strain "
              "rises on deep patches, see the tables); `method=lscm, relax=arap` when the "
              "patch is nearly developable and time matters; `relax=none` only to see the "
              "paper's initial map. `boundary overlaps` = yes means the pattern's outline "
              "crosses itself (no face is flipped, but two parts of the pattern cover the "
              "same spot): the mesh needs another cut there."]
    for name, (mesh, rows, fig) in results.items():
        lines += ["", f"## {name}", "",
                  f"{mesh.n_vertices} vertices, {mesh.n_faces} faces, boundary of "
                  f"{len(mesh.boundary_loop)} vertices.", "",
                  "| method | E_S | E_C | flipped | strain max | strain p95 | boundary "
                  "overlaps | s | notes |",
                  "|---|---:|---:|---:|---:|---:|---|---:|---|"]
        for r in rows:
            lines.append(f"| {r['method']} | {r['es']:.4g} | {r['ec']:.4g} | {r['flips']} | "
                         f"{r['smax']:.3g} | {r['sp95']:.3g} | "
                         f"{'yes' if r['overlap'] else 'no'} | {r['seconds']:.3f} | "
                         f"{r['extra']} |")
        if fig:
            lines += ["", f"![{name}]({fig})"]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")



def main() -> None:
    as_a_worker()
    from flatten_core.release import kernels

    kernels.warm()  # compiled (or loaded from numba's cache) before anything is timed
    flatten(Mesh.from_arrays(SURF1_V, SURF1_F), FlattenOptions())  # first calls, untimed
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", help="mesh names (stems) to run")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--out", default=str(DOCS / "accuracy.md"))
    ap.add_argument("--floor", action="store_true",
                    help=f"also the E_C floor ({FLOOR_ITERATIONS} iterations of E_C alone)")
    args = ap.parse_args()
    names = DISKS + list(SYNTHETIC)
    if args.only:
        names = [n for n in names if Path(n).stem in args.only]
    DOCS.mkdir(exist_ok=True)
    results = {}
    series = {}
    for name in names:
        mesh = load(name)
        if mesh is None:
            print(f"skip {name}: not present")
            continue
        rows, series[name] = run_mesh(name, mesh, args.floor)
        fig = "" if args.no_figures else figure(name, mesh, rows)
        results[name] = (mesh, rows, fig)
    time_fig = "" if args.no_figures or not series else time_figure(series)
    write_markdown(results, Path(args.out), time_fig)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
