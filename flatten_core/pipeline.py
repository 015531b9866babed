"""One call from a mesh to its planar pattern: options in, result out.

:class:`FlattenOptions` (in :mod:`flatten_core.options`, re-exported here) owns every
option's name, allowed values and default; the CLI and the HTTP API reuse these names.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from . import errors
from .layout.sheet import sheet_result
from .maps import boundary, lscm, weights
from .maps.initial import (
    choose_virtual_boundary,
    circle_map,
    mesh_edge_data,
    patch_loops,
)
from .maps.patch_system import EDGE_WEIGHTS, PatchSystem
from .mesh import Mesh
from .mesh.geometry import signed_areas
from .metrics import measure
from .options import (
    MAX_DARTS,
    MAX_N_V,
    MAX_PIECES,
    MAX_STRAIN,
    METHODS,
    FlattenOptions,
    FrameName,
    Method,
    Radius,
    Relax,
    RelaxStart,
    Weights,
)
from .release import release
from .release.budget import Progress
from .release.start import (
    OPENED,
    STRETCH_SHARE,
    best_start,
    rival_starts,
    start_score,
    stretch_opened,
)
from .result import FlattenResult
from .solve import SMALL_SYSTEM

__all__ = [
    "Method",
    "Weights",
    "Radius",
    "FrameName",
    "Relax",
    "RelaxStart",
    "METHODS",
    "FlattenOptions",
    "FlattenResult",
    "MAX_N_V",
    "MAX_DARTS",
    "MAX_PIECES",
    "MAX_STRAIN",
    "flatten",
    "flatten_arrays",
]

#: Share of :func:`flatten`'s progress given to the initial map when a release follows.
MAP_SHARE = 0.1

class _Clock:
    """Wall time per stage, ms: each lap adds the time since the previous one to ``name``."""

    def __init__(self) -> None:
        self.times: dict[str, float] = {}
        self._t = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.times[name] = round(self.times.get(name, 0.0) + 1000.0 * (now - self._t), 3)
        self._t = now


def flatten(mesh: Mesh, options: FlattenOptions | None = None,
            progress: Progress | None = None,
            time_ceiling: float | None = None, *, smooth_seams: bool = True,
            ) -> FlattenResult:
    """Flatten a validated mesh: initial map, the optional energy release, pieces and
    darts where ``max_strain`` needs them, then the turn to the ``grain``.

    A patch with holes keeps them (see ``outline_loop``); a mesh of several patches is
    flattened patch by patch, each through this function, and laid out on one sheet
    (:func:`_flatten_patches`, :func:`.layout.sheet.sheet_result`).

    Parameters
    ----------
    mesh : Mesh
    options : FlattenOptions, optional
        Defaults to ``FlattenOptions()`` (the best pipeline measured in docs/accuracy.md).
    progress : callable, optional
        ``progress(stage, fraction)``: the stage (``map``, then the release's stages, then
        ``metrics``, ``darts``) and the fraction of the whole done, in [0, 1], never
        decreasing; 1 once the result is ready.
    time_ceiling : float, optional
        Seconds the release may take whatever ``relax_time_limit`` says (a service's
        deadline); with darts, all the re-flattenings together.
    smooth_seams : bool
        A patch in pieces has its seams along smooth curves through its faces, the faces
        they cross split (:mod:`flatten_core.cutting.seam_curves`), rather than along its edges,
        and a patch in one piece its darts (:mod:`flatten_core.cutting.dart_curves`; a
        piece's darts run along its edges);
        several patches' pieces are seamed along edges (their sheet keeps the input's
        faces row for row).
    """
    options = FlattenOptions() if options is None else options
    started = time.perf_counter()
    if mesh.n_patches > 1:
        result = _flatten_patches(mesh, options, progress, time_ceiling)
    elif options.max_pieces > 1:
        result = _flatten_in_pieces(mesh, options, progress, time_ceiling, smooth_seams)
    elif options.darts == "none":
        result = _flatten_patch(mesh, options, progress, time_ceiling)
    else:
        result = _flatten_with_darts(mesh, options, progress, time_ceiling,
                                     smooth=smooth_seams)
    if options.grain is not None and mesh.n_patches == 1 and options.max_pieces == 1:
        result = _turn_to_grain(result, options.grain)
    result = _finish_cut(result, options)  # notches, and the seams' report
    # the whole call's wall time: ``pieces`` and ``darts`` hold their re-flattenings,
    # whose stages are also listed, so the stages' sum would count them twice
    timings = dict(result.timings_ms)
    timings["total"] = round(1000.0 * (time.perf_counter() - started), 3)
    return replace(result, timings_ms=timings)


def _named(exc: errors.FlattenError, number: int, count: int) -> errors.FlattenError:
    """``exc`` raised by one patch's flattening, its sentence naming the patch."""
    return type(exc)(f"Patch {number} of {count}: {exc.message}", **exc.details,
                     patch=number)


def _flatten_patches(mesh: Mesh, options: FlattenOptions | None = None,
                    progress: Progress | None = None,
                    time_ceiling: float | None = None) -> FlattenResult:
    """Flatten every patch of ``mesh`` and lay them out on one sheet.

    ``uv`` keeps one row per input vertex (patches share none); ``patches`` says where
    each went. A patch that cannot be flattened (its defect from validation, or a failed
    solve) raises its error naming it, or with ``skip_bad_patches`` is listed in
    ``skipped`` (its ``uv`` rows NaN, its faces left out of ``mesh``); an invalid option
    always raises. ``progress`` and ``time_ceiling`` as :func:`flatten`'s: each
    patch gets its share of both by its faces (of the time left when it starts).
    """
    options = FlattenOptions() if options is None else options
    asked = options
    if options.grain is not None and len(options.grain) == 2:  # ids of the whole mesh
        from .layout.grain import grain_direction

        options = replace(options, grain=tuple(
            float(x) for x in grain_direction(mesh.vertices, options.grain)))
    count = mesh.n_patches
    done: list[tuple[object, FlattenResult]] = []
    skipped: list[dict[str, object]] = []
    first_error: errors.FlattenError | None = None
    deadline = None if time_ceiling is None else time.perf_counter() + time_ceiling
    left = mesh.n_faces
    for patch in mesh.patches:
        exc = patch.defect
        share = len(patch.faces) / max(mesh.n_faces, 1)
        base = 1.0 - left / max(mesh.n_faces, 1)
        left -= len(patch.faces)
        if exc is None:
            inner = None if progress is None else (
                lambda stage, x, b=base, w=share: progress(stage, min(1.0, b + w * x)))
            ceiling = None if deadline is None else max(  # its share of the time left
                0.0, (deadline - time.perf_counter()) * len(patch.faces)
                / (left + len(patch.faces)))
            try:
                done.append((patch, flatten(patch.mesh, options, inner, ceiling,
                                            smooth_seams=False)))
                continue
            except errors.InvalidOption as err:
                raise _named(err, patch.number, count) from None
            except errors.FlattenError as err:
                exc = _named(err, patch.number, count)
        if not options.skip_bad_patches:
            raise type(exc)(f"{exc.message} Pass skip_bad_patches=true to flatten the "
                            "other patches.", **exc.details)
        first_error = first_error or exc
        skipped.append({"patch": patch.number, "code": exc.code, "message": exc.message,
                        "faces": patch.faces.tolist()})
    if not done:
        raise first_error
    return sheet_result(mesh, asked, options, done, skipped)


def _finish_cut(result: FlattenResult, options: FlattenOptions) -> FlattenResult:
    """``result`` with the notches on its seams and darts (``notch_spacing``), in the
    final pattern's coordinates, and a warning for each seam or dart whose sides differ
    by more than ``seam_tolerance``."""
    cut = result.cut
    if cut is None:
        return result
    from .cutting import seams
    from .release.chains import mismatch

    face_piece = np.ones(cut.mesh.n_faces, dtype=np.int64)
    if result.patches:
        kept = np.sort(np.concatenate([p.faces for p in result.patches]))
        for p in result.patches:
            face_piece[np.searchsorted(kept, p.faces)] = p.number
    vertex_face = np.zeros(cut.mesh.n_vertices, dtype=np.int64)  # a face of each vertex
    vertex_face[cut.mesh.faces.reshape(-1)] = np.repeat(np.arange(cut.mesh.n_faces), 3)
    dart_pieces = [int(face_piece[vertex_face[d.planar[0, -1]]]) for d in cut.darts]
    sewn = cut.sewn(dart_pieces)
    spacing = _notch_spacing(options, [x[2] for x in sewn])
    notches = seams.place_notches(cut.uv, cut.mesh.vertices, cut.mesh.faces, sewn, spacing)
    cut = replace(cut, notches=notches)
    warnings = list(result.warnings)
    if options.seam_tolerance is not None and sewn:
        off = [mismatch(*cut.side_lengths(edges)) for _, edges, _ in sewn]
        bad = [x for x in off if x > options.seam_tolerance]
        if bad:
            warnings.append(f"{len(bad)} of {len(sewn)} seams and darts have sides "
                            f"differing by more than seam_tolerance "
                            f"{options.seam_tolerance:g} (the worst by {max(bad):.4g}): the "
                            "strain limit or the rounds of the matching held them")
    used = dict(result.options)
    used.update(seam_tolerance=options.seam_tolerance, notch_spacing=spacing)
    return replace(result, cut=cut, warnings=tuple(warnings), options=used)


def _notch_spacing(options: FlattenOptions, lengths: list[float]) -> float:
    """``notch_spacing`` in input units (``auto``: from the 3D ``lengths`` of the seams and
    darts, :func:`.cutting.seams.auto_notch_spacing`)."""
    from .cutting import seams

    if options.notch_spacing == "auto":
        return seams.auto_notch_spacing(np.array(lengths))
    return float(options.notch_spacing)


def _stretch_pairs(results: list[FlattenResult], whole: list, options: FlattenOptions,
                   ) -> tuple[list, list]:
    """The pairs :func:`_match_sides` matches, and their scales: each seam or dart of
    ``whole`` (``((piece, edges), (piece, edges))``, the sides along one 3D chain), then
    the stretches between its notches (:func:`.cutting.seams.stretches`), each measured
    against the whole's 3D length, so that the notches meet on both sides."""
    from .cutting import seams

    lengths = []
    for (k, e), _ in whole:
        p3 = results[k].planar_mesh.vertices
        lengths.append(np.linalg.norm(p3[e[:, 0]] - p3[e[:, 1]], axis=1))
    spacing = _notch_spacing(options, [float(x.sum()) for x in lengths])
    pairs, scales = list(whole), [None] * len(whole)
    for ((ka, ea), (kb, eb)), l3 in zip(whole, lengths, strict=True):
        q = seams.notch_intervals(float(l3.sum()), spacing)
        if q < 2:
            continue
        for rows, share in seams.stretches(l3, q):
            pairs.append(((ka, ea[rows], share), (kb, eb[rows], share)))
            scales.append(float(l3.sum()))
    return pairs, scales


def _with_planar_uv(result: FlattenResult, uv: np.ndarray,
                    max_strain: float | None) -> FlattenResult:
    """``result`` with its planar map (``planar_uv``, the cut patch's with darts) set to
    ``uv`` and its metrics measured again."""
    pm = result.planar_mesh
    metrics = measure(pm.vertices, pm.faces, uv, pm.edges, face_areas=pm.face_areas,
                      max_strain=max_strain, **mesh_edge_data(pm))
    cut = None if result.cut is None else replace(result.cut, uv=uv)
    return replace(result, uv=uv[:result.mesh.n_vertices], cut=cut, metrics=metrics)


def _match_sides(results: list[FlattenResult], whole: list, options: FlattenOptions,
                 ) -> tuple[list[FlattenResult], dict]:
    """The pieces' patterns ``results`` polished together until the two sides of each
    seam or dart in ``whole`` (``((piece, (k, 2) planar edges), (piece, edges))``, piece
    indices of ``results``), and of each stretch between its notches, have one length
    within ``seam_tolerance`` (:func:`.release.chains.match_chains`); the pieces no seam
    needed moved come back as they were."""
    from .release.chains import Part, match_chains

    parts = [Part(r.planar_mesh.vertices, r.planar_mesh.faces, r.planar_uv, r.loops)
             for r in results]
    pairs, scales = _stretch_pairs(results, whole, options)
    uvs, report = match_chains(parts, pairs, options.seam_tolerance, options.max_strain,
                               scales)
    out = [r if uv is r.planar_uv else _with_planar_uv(r, uv, options.max_strain)
           for r, uv in zip(results, uvs, strict=True)]
    return out, report


def _dart_pairs(piece: int, cut: Any) -> list:
    """The ``(side, side)`` pairs of ``cut``'s darts, all in ``piece``."""
    from .cutting.seams import dart_edges

    return [((piece, e[0]), (piece, e[1])) for e in (dart_edges(d.planar) for d in cut.darts)]


@dataclass(frozen=True)
class _Piece:
    """A piece of a spliced patch as :func:`.layout.sheet.sheet_result` takes it: its
    number (1, 2, ...), its rows of the faces and its (p,) vertex ids on the split mesh,
    in its pattern's order."""

    number: int
    faces: np.ndarray
    vertices: np.ndarray


def _flatten_in_pieces(mesh: Mesh, options: FlattenOptions, progress: Progress | None,
                       time_ceiling: float | None, smooth: bool = True) -> FlattenResult:
    """The patch in one piece (with ``darts``, with at most :data:`.cutting.pieces.DARTS_FIRST`
    darts when its one-piece strain is within :data:`.cutting.pieces.DARTS_FIRST_REACH` times the
    limit); while ``max_strain`` fails, cut into pieces (:func:`.cutting.pieces.pieces_until`),
    each flattened one-to-one and, with ``darts``, darted where it still fails; laid out
    as several patches (:func:`.layout.sheet.sheet_result`).

    The result is of the input ``mesh``: ``patches`` lists the pieces (their ``faces``
    rows of the cut patch's, the input's row for row unless a seam split some,
    ``vertices`` input ids), ``cut`` the split patch (each piece on vertices of its own,
    ``source_vertex`` the input's ids, -1 for a point a ``smooth`` seam added, which
    ``source_face`` and ``source_barycentric`` place on an input face), its darts and its
    seams (vertex ids of the split patch's first copies: below n the input's own)."""
    from .cutting.darts import CutPattern
    from .cutting.pieces import (
        DARTS_FIRST,
        DARTS_FIRST_REACH,
        pieces_until,
        seam_edges,
        smooth_until,
        split_mesh,
    )
    from .cutting.seam_curves import Refined

    started = time.perf_counter()
    deadline = None if time_ceiling is None else started + time_ceiling
    one = replace(options, darts="none", max_pieces=1, grain=None)

    def left() -> float | None:
        return None if deadline is None else max(deadline - time.perf_counter(), 1e-3)

    def report(share: float) -> None:
        if progress is not None:
            progress("pieces", min(share, 0.99))

    first = _flatten_patch(mesh, one, None, time_ceiling, injective=True)
    if options.darts != "none" and not first.metrics.limit_met and (  # a few darts first
            first.metrics.strain_max <= DARTS_FIRST_REACH * options.max_strain):
        few = DARTS_FIRST if options.darts == "auto" else min(
            DARTS_FIRST, int(options.darts))
        darted = _flatten_with_darts(mesh, replace(options, darts=few, max_pieces=1,
                                                   grain=None), None, left(), first=first,
                                     smooth=smooth)
        if darted.metrics.limit_met:
            return darted if options.grain is None else _turn_to_grain(darted,
                                                                       options.grain)
    def piece(m: Mesh, start_uv: np.ndarray | None = None) -> FlattenResult:
        return _flatten_patch(m, one, None, left(), injective=True, start_uv=start_uv)

    labels, results, stop = pieces_until(
        mesh, first, piece, options.max_strain, options.max_pieces, deadline,
        time.perf_counter, report)
    grain = options.grain
    if grain is not None and len(grain) == 2:  # vertex ids: a direction of the whole
        from .layout.grain import grain_direction

        grain = tuple(float(x) for x in grain_direction(mesh.vertices, grain))
    if len(results) == 1:  # no cut could be made: the patch in one piece, as without
        result = first if options.darts == "none" else _flatten_with_darts(
            mesh, replace(options, max_pieces=1), progress, left(), first=first,
            smooth=smooth)
        return result if grain is None else _turn_to_grain(result, grain)
    refined = Refined.of(mesh)
    # the caller's deadline may leave no time for smooth seams: then the answer says so
    late = smooth and deadline is not None and time.perf_counter() >= deadline
    if smooth and not late:
        # seams onto smooth curves where the pieces still meet the limit
        refined, labels, results = smooth_until(mesh, labels, results, piece, deadline,
                                                time.perf_counter)
    whole = refined.mesh  # the patch, its faces split along smooth seams
    faces, source = split_mesh(whole, labels)
    done, dart_stops = [], []
    for k, r in enumerate(results):
        rows = np.flatnonzero(labels == k)
        sub = r.mesh  # the piece (:func:`.cutting.pieces.submesh` of its rows)
        if options.darts != "none" and not r.metrics.limit_met:
            r = _flatten_with_darts(sub, replace(options, max_pieces=1, grain=None), None,
                                    left(), first=r)
            dart_stops.append("limit_met" if r.cut is None else r.cut.stop)
        if grain is not None:
            r = _turn_to_grain(r, grain)
        own = np.zeros(sub.n_vertices, dtype=np.int64)  # the piece's vertices, split ids
        own[sub.faces] = faces[rows]
        done.append((_Piece(k + 1, rows, own), r))
    from .cutting import seams

    chains = seams.seam_chains(whole, labels)
    match = None
    if options.seam_tolerance is not None:  # each seam's two sides to one length
        t_match = time.perf_counter()
        pairs = []
        for a, b, path in chains:
            pairs.append(tuple(
                (k, seams.side_edges(whole.faces[done[k][0].faces],
                                     done[k][1].planar_mesh.faces,
                                     np.zeros(len(done[k][0].faces), dtype=np.int64), 0,
                                     path)) for k in (a, b)))
        for k, (_, r) in enumerate(done):
            if r.cut is not None:
                pairs += _dart_pairs(k, r.cut)
        matched, match = _match_sides([r for _, r in done], pairs, options)
        done = [(p, r) for (p, _), r in zip(done, matched, strict=True)]
        match_ms = round(1000.0 * (time.perf_counter() - t_match), 3)
    split = Mesh(whole.vertices[source], faces, mesh.repairs)
    sheet = sheet_result(split, options, replace(options, grain=grain), done, [])
    # back to the split patch's ids (its first n vertices are the input's own), then
    # to the input's: a vertex a seam added is a point of an input face
    n = mesh.n_vertices
    cut = sheet.cut
    if cut is None:
        cut = CutPattern(mesh=split, uv=sheet.uv, source_vertex=source, darts=(),
                         stop="limit_met", boundary_length=0.0)
    else:
        cut = replace(cut, source_vertex=source[cut.source_vertex],
                      darts=tuple(replace(d, vertices=source[d.vertices]) for d in cut.darts))
    if sheet.metrics.limit_met:
        stop = "limit_met"
    elif stop == "limit_met":  # every piece met it alone; their darts then did not
        stop = next((s for s in dart_stops if s != "limit_met"), "cap")
    v3 = whole.vertices
    joins = tuple(seams.Seam(
        vertices=path, pieces=(a + 1, b + 1),
        edges=np.stack([seams.side_edges(whole.faces, cut.mesh.faces, labels, k, path)
                        for k in (a, b)]),
        length=float(np.linalg.norm(np.diff(v3[path], axis=0), axis=1).sum()))
        for a, b, path in chains)
    cut = replace(cut, stop=stop, boundary_length=mesh.boundary_length,
                  seams=seam_edges(whole, labels), pieces=len(results),
                  joins=joins, seam_tolerance=options.seam_tolerance, match=match)
    cut = _on_input(cut, refined, n)
    pieces = tuple(replace(p, vertices=_input_ids(np.unique(source[p.vertices]), n))
                   for p in sheet.patches)
    warnings = list(sheet.warnings)
    if late:
        warnings.append("the deadline left no time to move the seams onto smooth curves: "
                        "they run along mesh edges, so the pattern depends on the "
                        "machine's speed (run it as a job for the whole pattern)")
    if not sheet.metrics.limit_met:
        warnings.append(f"max_strain {options.max_strain:g} is not met in {len(results)} "
                        f"pieces (stop: {cut.stop}); the worst edge strain is "
                        f"{sheet.metrics.strain_max:.4g} (allow more pieces or darts)")
    timings = dict(sheet.timings_ms)
    timings["pieces"] = round(1000.0 * (time.perf_counter() - started), 3)
    if match is not None:  # the matching, part of ``pieces``
        timings["seams"] = match_ms
    if progress is not None:
        progress("pieces", 1.0)
    return replace(sheet, uv=sheet.uv[:n], mesh=mesh, cut=cut, patches=pieces,
                   warnings=tuple(warnings), timings_ms=timings,
                   reproducible=sheet.reproducible and first.reproducible
                   and stop != "time_limit" and not late)


def _input_ids(ids: np.ndarray, n: int) -> np.ndarray:
    """The ids of ``ids`` (ascending) below ``n``: the input's own vertices."""
    return ids[ids < n]


def _on_input(cut: Any, refined: Any, n: int) -> Any:
    """``cut`` (its ``source_vertex`` ids of ``refined.mesh``, the input's ``n`` vertices
    first) with each planar vertex's input vertex (-1 for a point a seam added) and the
    input face and barycentric weights of every one
    (:class:`flatten_core.cutting.seam_curves.Refined`)."""
    at = cut.source_vertex
    return replace(cut, source_vertex=np.where(at < n, at, -1).astype(np.int64),
                   source_face=refined.source_face[at],
                   source_barycentric=refined.barycentric[at])


def _flatten_with_darts(mesh: Mesh, options: FlattenOptions, progress: Progress | None,
                        time_ceiling: float | None,
                        first: FlattenResult | None = None,
                        smooth: bool = False) -> FlattenResult:
    """:func:`_flatten_patch`, then darts (:func:`.cutting.darts.cut_until`) while the
    limit fails. ``first``: the patch's one-to-one pattern already made (else it is made here).

    Each cut patch is flattened with its outline the loop that holds the input's outline
    (a dart from a hole lengthens that hole's loop, which could then outrank it), and
    every pattern, the first too, one-to-one (``injective``): a dart's sides, laid close
    together by the map, would otherwise cross as the release opens them, and a pattern
    that lies on itself cannot be cut from a sheet. With ``smooth``, darts that meet the
    limit are moved onto smooth curves (:func:`.cutting.dart_curves.smooth_darts`) and the
    patch flattened once more; kept when that still meets it."""
    from .cutting import darts
    from .cutting.dart_curves import smooth_darts

    cap = darts.AUTO_DARTS if options.darts == "auto" else int(options.darts)
    share = 1.0 / (1 + cap)
    if first is None:
        first = _flatten_patch(mesh, options, None if progress is None else (
            lambda stage, x: progress(stage, share * x)), time_ceiling, injective=True)
    if first.metrics.limit_met:
        return first
    started = time.perf_counter()
    deadline = None if time_ceiling is None else started + time_ceiling
    on_outline = int(first.loops[0][0])  # keeps its id on the cut patch's outline

    def reflatten(cut_mesh: Mesh, seconds_left: float | None,
                  start: np.ndarray | None) -> FlattenResult:
        rank = next(k for k, loop in enumerate(cut_mesh.loops) if on_outline in loop)
        return _flatten_patch(cut_mesh, replace(options, outline_loop=rank), None,
                              seconds_left, injective=True, start_uv=start)

    result, cut = darts.cut_until(
        mesh, first, options.max_strain, cap, reflatten,
        deadline=deadline, clock=time.perf_counter,
        progress=None if progress is None else (
            lambda k: progress("darts", share * (1 + k))))
    n = mesh.n_vertices
    late = False
    if smooth and cut.darts and result.metrics.limit_met:  # the darts onto smooth curves
        late = deadline is not None and time.perf_counter() >= deadline
        moved = None if late else smooth_darts(mesh, cut)
        if moved is not None:
            refined, curved = moved.refined, moved.cut
            # from the first pattern with the curved slits opened (each split face lies
            # in an input face, so it carries over one-to-one), and afresh
            on_first = np.einsum("kc,kcd->kd", refined.barycentric,
                                 first.uv[mesh.faces[refined.source_face]])
            again = None
            for start in (darts.slit_start(on_first, curved.mesh, curved.source_vertex),
                          None):
                left = None if deadline is None else max(deadline - time.perf_counter(),
                                                         1e-3)
                r = reflatten(curved.mesh, left, start)
                if again is None or r.metrics.strain_max < again.metrics.strain_max:
                    again = r
                if again.metrics.limit_met:
                    break
            if again.metrics.limit_met and again.metrics.flipped_faces == 0:
                result = again
                cut = _on_input(replace(curved, uv=again.uv), refined, n)
    match_ms = None
    if cut.darts and options.seam_tolerance is not None:  # each dart's sides to one length
        t_match = time.perf_counter()
        (result,), match = _match_sides([result], _dart_pairs(0, cut), options)
        cut = replace(cut, uv=result.uv, seam_tolerance=options.seam_tolerance, match=match)
        match_ms = round(1000.0 * (time.perf_counter() - t_match), 3)
    used = dict(result.options)
    used.update(darts=options.darts, outline_loop=options.outline_loop)
    timings = dict(first.timings_ms) if result is first else {
        k: round(first.timings_ms.get(k, 0.0) + v, 3) for k, v in result.timings_ms.items()}
    timings["darts"] = round(1000.0 * (time.perf_counter() - started), 3)
    if match_ms is not None:  # the matching, part of ``darts``
        timings["seams"] = match_ms
    warnings = list(first.warnings) + [w for w in result.warnings if w not in first.warnings]
    if cut.stop != "limit_met":
        cones = int(np.count_nonzero(darts.closing_gap(cut.mesh, options.max_strain) > 0))
        warnings.append(f"max_strain {options.max_strain:g} is not met after "
                        f"{len(cut.darts)} darts (stop: {cut.stop}); the worst edge "
                        f"strain is {result.metrics.strain_max:.4g}" + (
                            f"; {cones} vertices cannot lie flat within the limit unless "
                            "a dart runs through them (allow more darts)" if cones else ""))
    if late:
        warnings.append("the deadline left no time to move the darts onto smooth curves: "
                        "they run along mesh edges, so the pattern depends on the "
                        "machine's speed (run it as a job for the whole pattern)")
    if progress is not None:
        progress("darts", 1.0)
    return FlattenResult(uv=result.uv[:n], mesh=mesh, metrics=result.metrics, options=used,
                         timings_ms=timings, warnings=tuple(warnings), relax=result.relax,
                         auto_tried=result.auto_tried, loops=result.loops,
                         cut=cut if cut.darts else None,
                         reproducible=first.reproducible and result.reproducible
                         and cut.stop != "time_limit" and not late)


def _turn_to_grain(result: FlattenResult, grain: tuple) -> FlattenResult:
    """``result`` turned rigidly so the grain's image runs along +x (metrics unchanged)."""
    from .layout.grain import apply_grain, grain_direction

    pm = result.planar_mesh
    direction = grain_direction(result.mesh.vertices, grain)
    planar, turn = apply_grain(pm.vertices, pm.faces, result.planar_uv, direction)
    n = result.mesh.n_vertices
    used = dict(result.options)
    used["grain"] = list(grain)
    cut = None if result.cut is None else replace(result.cut, uv=planar)
    return replace(result, uv=planar[:n], options=used, cut=cut,
                   augmented=None, augmented_uv=None,
                   grain_turn=float(turn))


def _flatten_patch(mesh: Mesh, options: FlattenOptions,
                   progress: Progress | None = None,
                   time_ceiling: float | None = None,
                   injective: bool = False,
                   start_uv: np.ndarray | None = None) -> FlattenResult:
    """Flatten one validated patch (holes kept): initial map, then the optional energy
    release. Parameters as :func:`flatten`'s; ``injective``: a one-to-one start (no
    flipped face, no loop crossing another or itself) kept one-to-one by the release
    (``release(injective=True)``); ``start_uv`` (n, 2): the release's start instead of
    the method's map (a cut patch's :func:`.cutting.darts.slit_start`), used only with a
    release.
    """
    released = options.relax != "none"
    # the map is a fixed share of the whole: small beside a release, everything without
    map_share = MAP_SHARE if released else 0.9
    if progress is not None:
        progress("map", 0.0)
    clock = _Clock()
    v, f = mesh.vertices, mesh.faces
    loops = patch_loops(mesh, options.outline_loop)  # the outline, then the holes
    loop = loops[0]
    # (every field is immutable: a shallow dict is asdict's, without its deep copy)
    used = {x.name: getattr(options, x.name) for x in fields(options)}
    warnings: list[str] = []
    augmented = augmented_uv = None
    auto_tried = measured = None
    given = start_uv is not None and released  # a start of the caller's (darts)
    start = "slit" if given else options.method
    best = released and options.relax_start == "best" and not given
    # one Laplacian of the patch for the barycentric maps of an edge weighting
    # one system for several barycentric solves (a lone one frees its full Laplacian
    # before its factorisation instead: peak memory)
    several = best or (options.method == "virtual_boundary" and "auto" in (
        options.n_v, options.radius))
    system = (PatchSystem(mesh, options.weights, loops)
              if options.weights in EDGE_WEIGHTS and several and not given else None)
    # the best start's rivals, made early when the virtual boundary's search asks for
    # them (a small patch's: their factors then live beside the candidates')
    rivals: dict[str, np.ndarray] | None = None
    rival_scores: dict[str, tuple[bool, float]] = {}

    def rival() -> float:
        nonlocal rivals
        rivals = rival_starts(mesh, options, loops, circle_map(
            mesh, options.weights, loops, system=system)[0])
        for name, x in rivals.items():
            rival_scores[name] = start_score(mesh, x, loops, injective)
        clock.lap("score")
        return min((x for bad, x in rival_scores.values() if not bad), default=np.inf)

    if given:
        uv = np.asarray(start_uv, dtype=np.float64)
        used.update(n_v=None, radius=None, frame=None)
    elif options.method == "virtual_boundary":
        frame = boundary.fit_frame(v, loop, options.frame)
        clock.lap("boundary")
        n_v, r_v, augmented, augmented_uv, tried, measured = choose_virtual_boundary(
            mesh, options, frame, clock, system,
            rival=rival if best and mesh.n_vertices < SMALL_SYSTEM else None)
        reach = float(np.linalg.norm(frame.to_plane(v[loop]), axis=1).max())
        if reach >= r_v:
            warnings.append(f"the virtual circle (radius {r_v:.6g}) does not enclose the "
                            f"boundary (which reaches {reach:.6g} from its centre): the "
                            "annulus folds in 3D and the map distorts more")
        uv = augmented_uv[: augmented.n_original]
        used.update(n_v=n_v, radius=r_v)
        if tried:  # (what auto measured: one candidate when a rival won early)
            auto_tried = tried
    elif options.method == "fixed_circle":
        uv, r = circle_map(mesh, options.weights, loops, clock, system)
        used.update(n_v=None, radius=r, frame=None)
    else:  # lscm
        uv = lscm.lscm(v, f, loop, loops[1:], mesh.area)
        clock.lap("solve")
        used.update(n_v=None, radius=None, frame=None, weights=None)
    if not np.all(np.isfinite(uv)):
        raise errors.SolverFailed("The solve produced non-finite coordinates.")
    report = None
    analysed = None if system is None else system.kept  # (a small patch's only)
    circle = None if not best or options.method == "fixed_circle" or rivals else circle_map(
        mesh, options.weights, loops, system=system)[0]
    circled = None if system is None else system.circle_kept  # (the circle's, if made)
    system = None  # before the LSCM candidate allocates (peak memory)
    if best:
        uv, start = best_start(mesh, options, uv, loops, circle, injective, measured,
                               rivals, rival_scores)
    if progress is not None:
        progress("map", map_share)
    if options.relax != "none":
        initial_flips = int(np.count_nonzero(signed_areas(uv, f) <= 0))
        if initial_flips:
            warnings.append(f"the initial map flips {initial_flips} faces; the release "
                            "keeps every other face positive but cannot unflip those")
        inner = None if progress is None else (
            lambda stage, x: progress(stage, map_share + (0.99 - map_share) * x))
        limit = None if options.relax_time_limit == "none" else options.relax_time_limit
        if time_ceiling is not None:
            limit = time_ceiling if limit is None else min(limit, time_ceiling)
        t_open = time.perf_counter()
        solves = 0
        if options.relax in OPENED and weights.is_symmetric_kind(options.weights):
            uv, solves = stretch_opened(mesh, options, start, uv, augmented, augmented_uv,
                                        loops,
                                        None if limit is None else STRETCH_SHARE * limit,
                                        {"virtual_boundary": analysed,
                                         "fixed_circle": circled}.get(start))
        analysed = circled = None
        if limit is not None:
            limit = max(limit - (time.perf_counter() - t_open), 1e-6)
        map_solves = max(1, len(auto_tried or {}))  # the map's own solves, alike in cost
        uv, report = release(v, f, uv, options.relax, iterations=options.relax_iterations,
                             tolerance=options.relax_tolerance, time_limit=limit,
                             loop=loops, start=start, progress=inner,
                             max_strain=options.max_strain, injective=injective,
                             edges=mesh.edges, face_areas=mesh.face_areas,
                             **mesh_edge_data(mesh),
                             solve_seconds=clock.times.get("solve", 0.0) / 1000.0 / map_solves)
        report = replace(report, stretch_solves=solves)
        if report.stop == "time_limit":
            warnings.append(f"the release stopped at its deadline ({limit:g} s) after "
                            f"{report.iterations} iterations: this is its best map so far, "
                            "and it depends on the machine's speed and load; allow more "
                            "time (relax_time_limit), or run it as a job, for the pattern "
                            "that stops on work done")
        if report.boundary_overlaps:
            warnings.append("the released pattern's boundary crosses itself (or a hole "
                            "crosses the outline or another hole): the pattern overlaps "
                            "itself; try relax='none' or another method")
        clock.lap("relax")
    metrics = measure(v, f, uv, mesh.edges, face_areas=mesh.face_areas,
                      max_strain=options.max_strain, **mesh_edge_data(mesh))
    clock.lap("metrics")
    clock.times["total"] = round(sum(clock.times.values()), 3)
    if progress is not None:
        progress("metrics", 1.0)
    return FlattenResult(uv=uv, mesh=mesh, metrics=metrics, options=used,
                         augmented=augmented, augmented_uv=augmented_uv,
                         timings_ms=clock.times, warnings=tuple(warnings), relax=report,
                         auto_tried=auto_tried, loops=loops,
                         reproducible=report is None or report.stop != "time_limit")


def flatten_arrays(vertices, faces, index_base: int = 0,
                   options: FlattenOptions | None = None,
                   progress: Progress | None = None,
                   time_ceiling: float | None = None) -> FlattenResult:
    """Validate ``vertices (n, 3)`` / ``faces (m, 3)`` and flatten them (see :func:`flatten`,
    which gets ``progress`` and ``time_ceiling``)."""
    options = FlattenOptions() if options is None else options
    t0 = time.perf_counter()
    mesh = Mesh.from_arrays(vertices, faces, index_base=index_base, repair=options.repair)
    validate_ms = round(1000.0 * (time.perf_counter() - t0), 3)
    if options.grain is not None and len(options.grain) == 2 and index_base:
        options = replace(options, grain=tuple(int(x) - index_base for x in options.grain))
    result = flatten(mesh, options, progress, time_ceiling)
    result.timings_ms["validate"] = validate_ms
    result.timings_ms["total"] = round(result.timings_ms["total"] + validate_ms, 3)
    return result
