"""``flatten-mesh``: the command-line front, with the same option names as the API.

Flattening options are the fields of :class:`FlattenOptions`, export options the fields
of :class:`~flatten_core.export.options.ExportOptions`, ``--format`` one of
:data:`~flatten_core.export.formats.FORMATS`. Exit status 0 on success, 2 on bad input
(the error's code and sentence on stderr, no traceback).

Building the parser imports only the option tables (no scipy, no solver, no reader), so
``--help`` and a bad option answer at once; the pipeline, the reader and the writer of
the format asked for are imported when a mesh is flattened. JSON is the core's one
document (:mod:`flatten_core.document`, as the API answers it), written by orjson.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, get_args

from . import __version__, errors
from .export.formats import EXTENSIONS
from .export.formats import FORMATS as OUTPUT_FORMATS
from .export.options import COLOUR_BY, UNITS, ExportOptions
from .mesh import FORMATS
from .options import FlattenOptions, FrameName, Method, Relax, RelaxStart, Weights

if TYPE_CHECKING:  # pragma: no cover
    from .mesh import Mesh
    from .result import FlattenResult

__all__ = ["build_parser", "main", "options_from_args", "export_options_from_args"]

#: Seconds of work before the progress bar shows (short runs stay silent).
PROGRESS_DELAY_S = 1.0

_DEFAULTS = FlattenOptions()
_EXPORT_DEFAULTS = ExportOptions()


def _word_or(cast, *words: str, what: str):
    """An argparse type: one of ``words`` as it is, else ``cast(text)`` (``what`` names it)."""
    def parse(text: str):
        if text in words:
            return text
        try:
            return cast(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {', '.join(map(repr, words))} or {what}, got {text!r}") from None
    return parse


_n_v = _word_or(int, "auto", what="an integer")
_radius = _word_or(float, "default", "eq8", "auto", what="a length")
_time_limit = _word_or(float, "none", what="a number of seconds")
_gap = _word_or(float, "auto", what="a length")
_darts = _word_or(int, "none", "auto", what="a whole number")


def _tolerance(text: str) -> float | None:
    """``--seam-tolerance``: a number, or ``none`` (None: no matching)."""
    return None if text == "none" else _word_or(float, what="a number")(text)


def _grain(text: str) -> tuple:
    parts = [p for p in text.replace(",", " ").split() if p]
    try:
        if len(parts) == 2:
            return tuple(int(p) for p in parts)
        if len(parts) == 3:
            return tuple(float(p) for p in parts)
    except ValueError:
        pass
    raise argparse.ArgumentTypeError(
        f"expected a direction x,y,z or two vertex ids i,j; got {text!r}")


def build_parser() -> argparse.ArgumentParser:
    """The parser; each option's dest is the :class:`FlattenOptions` field of that name."""
    p = argparse.ArgumentParser(
        prog="flatten-mesh",
        description="Flatten a disk-topology triangle mesh into a planar pattern.")
    p.add_argument("input", help=f"mesh file ({', '.join(FORMATS)}) or a JSON file "
                   '{"vertices": [[x,y,z],...], "faces": [[i,j,k],...], "index_base": 0|1}')
    p.add_argument("--method", choices=get_args(Method), default=_DEFAULTS.method)
    p.add_argument("--weights", choices=get_args(Weights), default=_DEFAULTS.weights)
    p.add_argument("--n-v", dest="n_v", type=_n_v, default=_DEFAULTS.n_v,
                   help="virtual boundary nodes: an integer >= 3 or 'auto' (default: "
                   "the best of three measured)")
    p.add_argument("--radius", type=_radius, default=_DEFAULTS.radius,
                   help="virtual circle radius: 'default' (sqrt(2A/pi)), 'eq8' (A/pi), "
                   "'auto' (the best of three measured) or a length in input units")
    p.add_argument("--frame", choices=get_args(FrameName), default=_DEFAULTS.frame)
    p.add_argument("--relax", choices=get_args(Relax), default=_DEFAULTS.relax,
                   help=f"flip-free energy release (default {_DEFAULTS.relax})")
    p.add_argument("--relax-start", dest="relax_start", choices=get_args(RelaxStart),
                   default=_DEFAULTS.relax_start,
                   help="start the release from the best measured initial map (method's, "
                   "fixed circle's, LSCM's) or from the method's own")
    p.add_argument("--relax-iterations", dest="relax_iterations", type=int,
                   default=_DEFAULTS.relax_iterations,
                   help=f"cap on release iterations (default {_DEFAULTS.relax_iterations})")
    p.add_argument("--relax-tolerance", dest="relax_tolerance", type=float,
                   default=_DEFAULTS.relax_tolerance,
                   help="stop when the energy falls by less than this fraction "
                   f"(default {_DEFAULTS.relax_tolerance:g})")
    p.add_argument("--relax-time-limit", dest="relax_time_limit", type=_time_limit,
                   default=_DEFAULTS.relax_time_limit,
                   help="seconds the release may take, then it returns its best map so "
                   "far; 'auto' (default): the run ends at about 5x the initial map's "
                   "time; 'none': the "
                   "full release (lowest errors, the same on any machine)")
    p.add_argument("--max-strain", dest="max_strain", type=float,
                   default=_DEFAULTS.max_strain,
                   help="largest edge strain |L'-L|/L allowed, e.g. 0.05 (default: no "
                   "limit); the answer says whether it is met")
    p.add_argument("--darts", type=_darts, default=_DEFAULTS.darts,
                   help="cut darts where --max-strain is not met: 'none' (default), "
                   "'auto' or the most darts allowed")
    p.add_argument("--max-pieces", dest="max_pieces", type=int,
                   default=_DEFAULTS.max_pieces,
                   help="cut the patch into at most this many pieces where --max-strain "
                   "is not met (default 1: one piece)")
    p.add_argument("--seam-tolerance", dest="seam_tolerance", type=_tolerance,
                   default=_DEFAULTS.seam_tolerance,
                   help="pieces and darts: largest relative difference between a seam's "
                   "two sides' 2D lengths (default 0.005); 'none': no matching")
    p.add_argument("--notch-spacing", dest="notch_spacing", type=_gap,
                   default=_DEFAULTS.notch_spacing,
                   help="pieces and darts: input units between the notches on each seam, "
                   "'auto' (default: a quarter of the mean seam length) or 0 (none)")
    p.add_argument("--grain", type=_grain, default=_DEFAULTS.grain,
                   help="turn the pattern so this 3D direction x,y,z (or the direction "
                   "from vertex i to vertex j: i,j, 0-based) runs along +x")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="no progress bar (there is none either when stderr is not a "
                   "terminal)")
    p.add_argument("--repair", action="store_true", default=_DEFAULTS.repair,
                   help="merge zero-length edges, drop degenerate/duplicate faces and "
                   "unreferenced vertices, reorient faces; reports what changed")
    g = p.add_argument_group("holes and several patches")
    g.add_argument("--outline-loop", dest="outline_loop", type=int,
                   default=_DEFAULTS.outline_loop,
                   help="the boundary loop used as outline, by rank of 3D length (default "
                   "0, the longest); the others are holes")
    g.add_argument("--layout-gap", dest="layout_gap", type=_gap, default=_DEFAULTS.layout_gap,
                   help="several patches: space between them on the sheet, input units, or "
                   "'auto' (default)")
    g.add_argument("--sheet-width", dest="sheet_width", type=float,
                   default=_DEFAULTS.sheet_width,
                   help="several patches: no row of the layout wider than this (--layout nest: "
                   "the roll's width), input units")
    g.add_argument("--skip-bad-patches", dest="skip_bad_patches", action="store_true",
                   default=_DEFAULTS.skip_bad_patches,
                   help="several patches: flatten the good ones and list the others")
    g.add_argument("--layout", choices=("rows", "nest"), default=_DEFAULTS.layout,
                   help="several patches: 'rows' of bounding rectangles (default) or "
                   "'nest' their outlines close on a roll of --sheet-width")
    g.add_argument("--sheet-length", dest="sheet_length", type=float,
                   default=_DEFAULTS.sheet_length,
                   help="--layout nest: sheets of --sheet-width x this, input units "
                   "(default: one roll)")
    p.add_argument("-o", "--output",
                   help="output file, or '-' for stdout; needed for every format but json")
    p.add_argument("--format", choices=OUTPUT_FORMATS, default="json",
                   help="json: coordinates and metrics; dxf / svg: cut pattern at true "
                   "scale; png: distortion picture; glb: 3D mesh with UVs and the planar "
                   "mesh (default json)")
    e = p.add_argument_group("export options (dxf, svg, png)")
    e.add_argument("--units", choices=UNITS, default=_EXPORT_DEFAULTS.units,
                   help="what one input unit is: sets DXF $INSUNITS and the SVG's mm scale "
                   "(default unitless)")
    e.add_argument("--seam-allowance", dest="seam_allowance", type=float,
                   default=_EXPORT_DEFAULTS.seam_allowance,
                   help="offset outline this far outside the pattern, input units (0: none)")
    e.add_argument("--internal-edges", dest="internal_edges", action="store_true",
                   default=_EXPORT_DEFAULTS.internal_edges,
                   help="also draw the interior mesh edges, on their own layer")
    e.add_argument("--label", action=argparse.BooleanOptionalAction,
                   default=_EXPORT_DEFAULTS.label,
                   help="text label with the metrics (default on)")
    e.add_argument("--colour-by", dest="colour_by", choices=COLOUR_BY,
                   default=_EXPORT_DEFAULTS.colour_by,
                   help="picture colour: area ratio A'/A or edge strain (default area_ratio)")
    e.add_argument("--image-width", dest="image_width", type=int,
                   default=_EXPORT_DEFAULTS.image_width, help="picture width, pixels")
    e.add_argument("--image-height", dest="image_height", type=int,
                   default=_EXPORT_DEFAULTS.image_height, help="picture height, pixels")
    e.add_argument("--show-3d", dest="show_3d", action="store_true",
                   default=_EXPORT_DEFAULTS.show_3d,
                   help="draw the 3D patch beside the planar one in the picture")
    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    return p


def options_from_args(args: argparse.Namespace) -> FlattenOptions:
    """The :class:`FlattenOptions` named by parsed arguments (same field names)."""
    return FlattenOptions(**{name: getattr(args, name) for name in FlattenOptions.field_names()})


def export_options_from_args(args: argparse.Namespace) -> ExportOptions:
    """The :class:`ExportOptions` named by parsed arguments (same field names)."""
    return ExportOptions(**{name: getattr(args, name) for name in ExportOptions.field_names()})


def _read_input(path: str, repair: bool) -> Mesh:
    from .mesh import Mesh

    if path.lower().endswith(".json"):
        import orjson

        try:
            with open(path, "rb") as fh:
                doc = orjson.loads(fh.read())
        except OSError as exc:
            raise errors.UnreadableFile(f"Cannot open {path!r}: {exc.strerror}.") from None
        except orjson.JSONDecodeError as exc:
            raise errors.UnreadableFile(f"{path} is not valid JSON ({exc}).") from None
        if not isinstance(doc, dict) or "vertices" not in doc or "faces" not in doc:
            raise errors.UnreadableFile(
                'A JSON input must be an object with "vertices" and "faces" arrays.')
        return Mesh.from_arrays(doc["vertices"], doc["faces"],
                                index_base=doc.get("index_base", 0), repair=repair)
    from .mesh.io import load_mesh

    return load_mesh(path, repair=repair)


def _summary(result: FlattenResult) -> str:
    m = result.metrics
    o = result.options
    loops = result.loops or (result.mesh.boundary_loop,)
    parts = f"{len(result.patches)} patches, " if result.patches else ""
    lines = [
        f"{result.mesh.n_vertices} vertices, {result.mesh.n_faces} faces, {parts}"
        f"{len(loops)} boundary loop{'s' if len(loops) > 1 else ''} "
        f"({sum(len(x) for x in loops)} vertices)",
        f"method {o['method']}"
        + (f" ({o['weights']} weights" if o["weights"] else "")
        + (f", n_v={o['n_v']}, radius={o['radius']:.6g}"
           if isinstance(o["n_v"], int) and isinstance(o["radius"], float) else "")
        + (")" if o["weights"] else ""),
        f"area error E_S  {m.area_error:.4f}",
        f"shape error E_C {m.shape_error:.4f}",
        f"flipped faces   {m.flipped_faces}",
        f"edge strain     max {m.strain_max:.4f}, p95 {m.strain_p95:.4f}",
        f"time            {result.timings_ms.get('total', 0.0):.1f} ms",
    ]
    if m.max_strain is not None:
        lines.insert(-1, f"strain limit    {m.max_strain:g}: "
                     f"{'met' if m.limit_met else 'NOT met'}")
    if result.cut is not None:
        c = result.cut
        lines.insert(-1, f"darts           {len(c.darts)} (stop: {c.stop}), length "
                     f"{c.total_length:.6g} = {c.total_length / c.boundary_length:.3f} "
                     "of the boundary")
        if c.pieces > 1:
            from .cutting.seams import pieces_turning

            turning = pieces_turning(result)
            lines.insert(-1, f"pieces          {c.pieces}, seams {c.seam_length:.6g} = "
                         f"{c.seam_length / c.boundary_length:.3f} of the boundary, "
                         f"outline turning {turning.mean():.2f} mean, "
                         f"{turning.max():.2f} most")
        if c.joins or c.darts:
            worst = c.summary()["mismatch_max"]
            tol = ("not matched" if c.seam_tolerance is None
                   else f"seam_tolerance {c.seam_tolerance:g}")
            lines.insert(-1, f"seam sides      {len(c.joins)} seams, {len(c.darts)} darts: "
                         f"differ by {worst:.4f} at most ({tol}), {len(c.notches)} notches")
    if result.relax is not None:
        r = result.relax
        start = r.start
        lines.insert(2, f"relax {r.energy} from the {start} map: {r.iterations} iterations, "
                     f"energy "
                     f"{r.initial_energy:.4g} -> {r.final_energy:.4g} (stop: {r.stop}), "
                     f"boundary overlaps itself: {'yes' if r.boundary_overlaps else 'no'}")
    for patch in result.patches or ():
        pm = patch.metrics
        lines.append(f"patch {patch.number}: {len(patch.faces)} faces, {len(patch.loops) - 1} "
                     f"holes, E_S {pm.area_error:.4f}, E_C {pm.shape_error:.4f}, flipped "
                     f"{pm.flipped_faces}, turned {patch.placement.summary()['rotation_deg']:.1f}"
                     f" deg, row {patch.placement.row}")
    lines += [f"repair: {c}" for c in result.mesh.repairs]
    lines += [f"warning: {w}" for w in result.warnings]
    return "\n".join(lines)


#: glibc's ``mallopt`` parameters (malloc.h).
_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4


def _reuse_freed_memory() -> None:
    """Have glibc's malloc serve every block from its heap and keep freed memory there
    (no ``mmap`` per large block, no trimming), so that each stage reuses the pages the
    one before it freed instead of faulting in fresh ones (figures in the commit that added
    this). For a process that runs one command and exits; without glibc nothing changes."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # pragma: no cover - no C library or no mallopt
        return
    mallopt(_M_MMAP_MAX, 0)
    mallopt(_M_TRIM_THRESHOLD, 1 << 30)


#: numpy's submodules that no command uses but scipy's array-API layer would import at
#: once: ``scipy._lib.array_api_compat`` clones numpy's namespace by reading every name
#: of it, and numpy imports a submodule when its name is first read (f2py and testing,
#: with unittest, are most of the cost). Deferred by :func:`_defer_numpy_extras`.
_NUMPY_EXTRAS = ("f2py", "testing", "polynomial", "ctypeslib", "char", "rec", "strings")


def _defer_numpy_extras() -> None:
    """Bind each of :data:`_NUMPY_EXTRAS` not yet imported to a lazy module
    (``importlib.util.LazyLoader``): reading its name costs nothing, its first attribute
    read imports it for real, so code that uses one still works. For the console
    script's process only (see :func:`main`); any surprise leaves numpy as it is."""
    import importlib.util

    import numpy

    for name in _NUMPY_EXTRAS:
        full = f"numpy.{name}"
        if full in sys.modules:
            continue
        try:
            spec = importlib.util.find_spec(full)
            if spec is None or spec.loader is None:
                continue
            spec.loader = importlib.util.LazyLoader(spec.loader)
            module = importlib.util.module_from_spec(spec)
            sys.modules[full] = module
            spec.loader.exec_module(module)
        except Exception:  # noqa: BLE001 - numpy keeps importing it itself
            sys.modules.pop(full, None)
            continue
        setattr(numpy, name, module)


@contextlib.contextmanager
def _progress_bar(quiet: bool) -> Iterator[Callable[[str, float], None] | None]:
    """A ``progress(stage, fraction)`` drawing a bar on stderr, shown only on a terminal,
    without ``--quiet``, and once the work has taken over ``PROGRESS_DELAY_S``."""
    if quiet or not sys.stderr.isatty():
        yield None
        return
    from tqdm import tqdm

    with tqdm(total=1.0, delay=PROGRESS_DELAY_S, file=sys.stderr, leave=False,
              bar_format="{desc:<20} {percentage:3.0f}% |{bar}| {elapsed}") as bar:
        def progress(stage: str, fraction: float) -> None:
            bar.set_description_str(stage, refresh=False)
            bar.update(max(0.0, fraction - bar.n))

        yield progress


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit status. ``argv`` None (the console script: this
    process runs the one command) also tunes the allocator (:func:`_reuse_freed_memory`),
    defers numpy's unused submodules (:func:`_defer_numpy_extras`) and ends the process
    itself once done (:func:`_exit_now`); a caller passing ``argv`` keeps its process as
    it is."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if argv is None:
        _reuse_freed_memory()
        _defer_numpy_extras()
        status = _run(parser, args)
        _exit_now(status)
        return status  # (when _exit_now returns: a test's stand-in)
    return _run(parser, args)


def _exit_now(status: int) -> None:
    """End the console script's process with ``status`` once its output is flushed,
    without the interpreter's teardown (freeing every module and object of numpy,
    scipy and the solver one by one, which the system does at once; figures in the commit
    that added this). The command has closed its output file; nothing else is pending."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


def _run(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    """:func:`main` once the arguments are parsed; returns the exit status."""
    if args.format != "json" and args.output is None:
        parser.error(f"--format {args.format} writes a file: give -o FILE "
                     f"(e.g. -o pattern{EXTENSIONS[args.format]}) or -o - for stdout")
    try:
        options = options_from_args(args)
        export_options = export_options_from_args(args)
        mesh = _read_input(args.input, options.repair)
        from .export.formats import write
        from .pipeline import flatten

        with _progress_bar(args.quiet) as progress:
            result = flatten(mesh, options, progress)
        data = write(result, args.format, export_options)
        # written after the document, not appended to it (no copy of the whole)
        end = b"\n" if args.format == "json" else b""
    except errors.FlattenError as exc:
        print(f"flatten-mesh: error [{exc.code}]: {exc.message}", file=sys.stderr)
        return 2
    if args.output is None:
        print(_summary(result))
    elif args.output == "-":
        sys.stdout.flush()
        sys.stdout.buffer.write(data)
        sys.stdout.buffer.write(end)
        sys.stdout.buffer.flush()
    else:
        try:
            with open(args.output, "wb") as fh:
                fh.write(data)
                fh.write(end)
        except OSError as exc:
            print(f"flatten-mesh: error: cannot write {args.output!r}: {exc.strerror}.",
                  file=sys.stderr)
            return 2
        print(_summary(result))
        print(f"wrote {args.output} ({args.format}, {len(data) + len(end)} bytes)")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
