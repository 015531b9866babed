"""Several patches on one sheet: each flattened on its own, then laid out without overlap.

A mesh of several edge-connected patches (a garment's panels, a part's pieces) is flattened
patch by patch through :func:`flatten_core.pipeline.flatten`. The patterns are then laid
out ``layout_gap`` apart: in rows of their least-area rectangles (:mod:`.rows`, the
default) or nested by their outlines (:mod:`.nesting`), and measured as placed into one
result of the whole mesh; :func:`stock` is the stock the layout uses.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace

import numpy as np

from flatten_core.mesh import Mesh
from flatten_core.metrics import Metrics, measure
from flatten_core.options import FlattenOptions
from flatten_core.release import ReleaseReport
from flatten_core.result import FlattenResult

from .nesting import nest
from .placement import Placement, place
from .rows import pack_rows

__all__ = ["PatchResult", "auto_gap", "rebuild_patches", "sheet_result", "stock"]

#: ``layout_gap="auto"``: this share of the square root of the mean patch area.
AUTO_GAP_SHARE = 0.05


@dataclass(frozen=True, eq=False)
class PatchResult:
    """One patch of a several-patch flattening.

    Attributes
    ----------
    number : int
        The patch's number (1, 2, ... in order of first face; :class:`mesh.Patch`).
    faces : (k,) int64
        Its rows of the validated input's faces; of a patch in pieces whose smooth seams
        split faces, its rows of the cut patch's (the planar mesh's) faces.
    vertices : (p,) int64
        Its rows of the input's vertices (not the points smooth seams added).
    loops : tuple of (b_i,) int64
        Its outline, then its holes, as vertex ids of the whole mesh.
    metrics : Metrics
        Of this patch alone (its faces only), as placed.
    placement : Placement
    options : dict
        The options as used for it (``n_v`` and ``radius`` resolved).
    warnings : tuple of str
    relax : ReleaseReport or None
    timings_ms : dict
        Its own stages, milliseconds.
    """

    number: int
    faces: np.ndarray
    vertices: np.ndarray
    loops: tuple[np.ndarray, ...]
    metrics: Metrics
    placement: Placement
    options: dict
    warnings: tuple[str, ...] = ()
    relax: ReleaseReport | None = None
    timings_ms: dict | None = None

    def summary(self) -> dict[str, object]:
        """JSON-ready: number, faces, metrics, placement, method, warnings, relax."""
        return {"patch": self.number, "faces": self.faces.tolist(),
                "metrics": self.metrics.summary(), "placement": self.placement.summary(),
                "method": self.options, "warnings": list(self.warnings),
                "relax": None if self.relax is None else self.relax.summary()}


def _own(ids: np.ndarray) -> np.ndarray:
    """``ids`` less the -1 of the points smooth seams added (no input vertex)."""
    return ids[ids >= 0]


def rebuild_patches(docs: list[dict], mesh: Mesh, uv: np.ndarray,
                    max_strain: float | None = None,
                    source: np.ndarray | None = None) -> tuple[PatchResult, ...]:
    """The :class:`PatchResult` of each ``PatchResult.summary()`` (plus its ``"loops"``,
    vertex id lists, and ``"angle"``, the turn in radians) of a stored result whose
    planar mesh is ``mesh`` (the cut one with darts, its vertices' input ids ``source``)
    and map ``uv``; the metrics are re-measured from the arrays against ``max_strain``
    (deterministic, as :func:`sheet_result` measures them)."""
    rows = [np.asarray(d["faces"], dtype=np.int64) for d in docs]
    kept = np.sort(np.concatenate(rows))  # the stored faces are the kept rows, in order
    out = []
    for d, own in zip(docs, rows, strict=True):
        faces = mesh.faces[np.searchsorted(kept, own)]
        p = d["placement"]
        relax = None if d.get("relax") is None else ReleaseReport(**d["relax"])
        out.append(PatchResult(
            number=d["patch"], faces=own,
            vertices=_own(np.unique(faces if source is None else source[faces])),
            loops=tuple(np.asarray(x, dtype=np.int64) for x in d["loops"]),
            metrics=measure(mesh.vertices, faces, uv, max_strain=max_strain),
            options=d["method"],
            placement=Placement(d.get("angle", float(np.deg2rad(p["rotation_deg"]))),
                                np.array(p["offset"]),
                                np.array(p["bounds"]), p["row"], p.get("sheet", 0)),
            warnings=tuple(d["warnings"]), relax=relax))
    return tuple(out)


def auto_gap(area: float, n_patches: int) -> float:
    """``layout_gap="auto"``: :data:`AUTO_GAP_SHARE` of sqrt(mean patch area), input units."""
    return AUTO_GAP_SHARE * float(np.sqrt(area / max(n_patches, 1)))


def _nested(patterns: list[np.ndarray], rims: list[np.ndarray], gap: float,
            options: FlattenOptions, numbers: list[int],
            ) -> tuple[list[Placement], tuple[str, ...]]:
    """``layout="nest"``: the patterns nested by their outlines (:func:`.nesting.nest`),
    each placement's bounds those of the pattern as placed."""
    nested = nest([np.asarray(uv)[rim] for uv, rim in zip(patterns, rims, strict=True)],
                  gap, options.sheet_width, options.sheet_length,
                  keep_axis=options.grain is not None, numbers=numbers)
    out = []
    for k, uv in enumerate(patterns):
        where = Placement(angle=float(nested.angles[k]), offset=nested.offsets[k],
                          bounds=np.zeros(4), row=None, sheet=int(nested.sheets[k]))
        placed = place(uv, where)
        out.append(replace(where, bounds=np.concatenate([placed.min(axis=0),
                                                         placed.max(axis=0)])))
    return out, nested.warnings


def sheet_result(mesh: Mesh, asked: FlattenOptions, options: FlattenOptions,
                 done: list, skipped: list[dict[str, object]]) -> FlattenResult:
    """The patterns ``done`` (``(patch, FlattenResult)`` pairs; a patch has ``number``,
    ``faces``, its rows of ``mesh.faces``, and ``vertices``, its (p,) ids in ``mesh`` in
    the order of its pattern's first p rows) laid out on one sheet as one result of
    ``mesh``: the metrics measured as placed, ``asked`` the options as the caller gave
    them, ``options`` as used (``grain`` as a direction)."""
    t0 = time.perf_counter()
    gap = (auto_gap(sum(r.mesh.area for _, r in done), len(done))
           if options.layout_gap == "auto" else float(options.layout_gap))
    # each pattern whole (with darts, the cut patch's), turned to its rectangle or, with
    # grain, kept as turned to it
    numbers = [p.number for p, _ in done]
    nest_warnings: tuple[str, ...] = ()
    if options.layout == "nest":
        placements, nest_warnings = _nested([r.planar_uv for _, r in done],
                                            [r.loops[0] for _, r in done], gap, options,
                                            numbers)
    else:
        placements = pack_rows([r.planar_uv for _, r in done], gap, options.sheet_width,
                            numbers, [r.loops[0] for _, r in done],
                            turn=options.grain is None)
    sheet = _Sheet(mesh, done, placements)
    layout_ms = 1000.0 * (time.perf_counter() - t0)
    limit = options.max_strain
    parts, loops = [], []
    for k, ((patch, r), where) in enumerate(zip(done, placements, strict=True)):
        own = tuple(sheet.ids[k][loop] for loop in r.loops)
        loops += own
        # measured as placed, as a stored result re-measures it (the same bits)
        placed = measure(sheet.vertices, sheet.faces[sheet.rows[k]], sheet.uv,
                         max_strain=limit)
        parts.append(PatchResult(number=patch.number, faces=patch.faces,
                                 vertices=patch.vertices, loops=own, metrics=placed,
                                 placement=where, options=r.options, warnings=r.warnings,
                                 relax=r.relax, timings_ms=r.timings_ms))
    if skipped:
        kept = np.sort(np.concatenate([p.faces for p in parts]))
        faces = mesh.faces[kept]
        faces.setflags(write=False)
        out_mesh = Mesh(mesh.vertices, faces, mesh.repairs)
    else:
        out_mesh = mesh
    cut = sheet.cut(out_mesh)
    planar = out_mesh if cut is None else cut.mesh
    metrics = measure(planar.vertices, planar.faces, sheet.uv, planar.edges,
                      face_areas=planar.face_areas, edge_lengths=planar.edge_lengths,
                      edge_face_counts=planar.edge_face_counts, max_strain=limit)
    timings: dict[str, float] = {}
    for _, r in done:
        for stage, ms in r.timings_ms.items():
            timings[stage] = round(timings.get(stage, 0.0) + ms, 3)
    timings["layout"] = round(layout_ms, 3)
    timings["metrics"] = round(timings.get("metrics", 0.0)
                               + 1000.0 * (time.perf_counter() - t0) - layout_ms, 3)
    timings["total"] = round(sum(v for k, v in timings.items() if k != "total"), 3)
    warnings = [f"patch {p.number}: {w}" for p in parts for w in p.warnings]
    warnings += list(nest_warnings)
    warnings += [f"patch {s['patch']} skipped ({s['code']}): {s['message']}"
                 for s in skipped]
    used = {**asdict(asked), "layout_gap": gap}
    if asked.grain is not None:
        used["grain"] = list(asked.grain)
    return FlattenResult(uv=sheet.uv[:mesh.n_vertices], mesh=out_mesh, metrics=metrics,
                         options=used, timings_ms=timings, warnings=tuple(warnings),
                         loops=tuple(loops), patches=tuple(parts), skipped=tuple(skipped),
                         cut=cut, reproducible=all(r.reproducible for _, r in done)
                         and not nest_warnings)


class _Sheet:
    """The patterns of several patches placed on one sheet, as one planar mesh.

    Planar vertex ids: the input's own vertices first (``uv`` rows, NaN for skipped
    patches), then each patch's dart copies, patch after patch.

    Attributes
    ----------
    ids : list of (N_k,) int64
        Each done patch's planar ids on the sheet, by its own planar ids.
    rows : list of (m_k,) int64
        Each done patch's rows of the input's faces.
    uv : (N, 2) float64
    vertices : (N, 3) float64
        ``mesh.vertices[source]``.
    faces : (m, 3) int64
        The input's faces, row for row, on the sheet's planar ids (rows of skipped
        patches keep their input ids; no vertex of theirs has a copy).
    source : (N,) int64
    """

    def __init__(self, mesh: Mesh, done: list, placements: list[Placement]) -> None:
        n = mesh.n_vertices
        self.ids, self.rows = [], []
        extra_uv, extra_source = [], []
        faces = np.array(mesh.faces, dtype=np.int64, copy=True)
        uv = np.full((n, 2), np.nan)
        self._darts: list = []
        self._stops: list[str] = []
        self._seams: list[np.ndarray] = []  # a patch in pieces: its seams, input ids
        self._pieces = len(done)
        count = n
        for (patch, r), where in zip(done, placements, strict=True):
            p = len(patch.vertices)
            planar = place(r.planar_uv, where)
            copies = len(planar) - p
            ids = np.concatenate([patch.vertices, np.arange(count, count + copies)])
            count += copies
            uv[patch.vertices] = planar[:p]
            extra_uv.append(planar[p:])
            if r.cut is not None:
                extra_source.append(patch.vertices[r.cut.source_vertex[p:]])
                self._darts += [replace(d, vertices=patch.vertices[d.vertices],
                                        planar=ids[d.planar]) for d in r.cut.darts]
                self._stops.append(r.cut.stop)
                self._seams.append(patch.vertices[r.cut.seams])
                self._pieces += r.cut.pieces - 1
            faces[patch.faces] = ids[r.planar_mesh.faces]
            self.ids.append(ids)
            self.rows.append(patch.faces)
        self.uv = np.concatenate([uv, *extra_uv]) if extra_uv else uv
        self.source = np.concatenate([np.arange(n), *extra_source]).astype(np.int64)
        self.vertices = mesh.vertices[self.source]
        self.faces = faces
        # every done patch's loops, outlines and holes
        self._length = float(sum(r.mesh.boundary_length for _, r in done))

    def cut(self, out_mesh: Mesh):
        """The sheet as one :class:`~flatten_core.cutting.darts.CutPattern` (the kept faces of
        ``out_mesh``), or None when no patch has a dart or pieces."""
        if not self._darts and not self._seams:
            return None
        from flatten_core.cutting.darts import CutPattern

        faces = self.faces[np.sort(np.concatenate(self.rows))]  # ``out_mesh``'s rows
        vertices = self.vertices
        vertices.setflags(write=False)
        faces.setflags(write=False)
        stop = next((s for s in self._stops if s != "limit_met"), "limit_met")
        seams = (np.concatenate(self._seams) if self._seams
                 else np.zeros((0, 2), dtype=np.int64))
        return CutPattern(mesh=Mesh(vertices, faces, out_mesh.repairs), uv=self.uv,
                          source_vertex=self.source, darts=tuple(self._darts), stop=stop,
                          boundary_length=self._length, pieces=self._pieces, seams=seams)


def stock(result) -> dict | None:
    """The ``sheet`` field of a several-pattern result: the stock its layout uses.

    ``{"layout", "width", "length", "sheets", "area", "pieces_area", "utilisation"}``:
    width across the roll (``sheet_width``, else the layout's extent along u), length
    along it (the layout's extent along v on a roll; ``sheets x sheet_length`` on sheets),
    input units; ``utilisation`` is the pieces' planar area over the stock's area. None
    for one pattern.
    """
    if not result.patches:
        return None
    o = result.options
    uv = np.asarray(result.planar_uv, dtype=np.float64)
    faces = result.planar_mesh.faces
    a, b, c = uv[faces[:, 0]], uv[faces[:, 1]], uv[faces[:, 2]]
    pieces_area = float(np.abs(0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
                                      - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))).sum())
    bounds = np.array([p.placement.bounds for p in result.patches])
    count = 1 + max(p.placement.sheet for p in result.patches)
    width = o.get("sheet_width") or float(bounds[:, 2].max() - min(0.0, bounds[:, 0].min()))
    length_each = o.get("sheet_length")
    length = (count * length_each if length_each
              else float(bounds[:, 3].max() - min(0.0, bounds[:, 1].min())))
    area = width * length
    return {"layout": o.get("layout", "rows"), "width": float(width),
            "length": float(length), "sheets": int(count), "area": float(area),
            "pieces_area": pieces_area,
            "utilisation": pieces_area / area if area > 0 else 0.0}
