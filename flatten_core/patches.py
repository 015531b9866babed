"""Several patches on one sheet: each flattened on its own, then laid out without overlap.

A mesh of several edge-connected patches (a garment's panels, a part's pieces) is flattened
patch by patch through :func:`flatten_core.pipeline.flatten`. Each pattern is then turned to
its bounding rectangle of least area, long side along u (rotating calipers: that rectangle
has a side on an edge of the convex hull, Freeman and Shapira 1975), and the rectangles are
packed in rows by first fit in order of decreasing height, ``layout_gap`` apart, no row
wider than ``sheet_width``. Turning and moving a pattern changes none of its metrics.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, replace

import numpy as np

from . import errors
from .mesh import Mesh
from .metrics import Metrics, measure
from .options import FlattenOptions
from .release import ReleaseReport
from .result import FlattenResult

__all__ = ["Placement", "PatchResult", "convex_hull", "min_area_rectangle", "layout",
           "place", "auto_gap", "rebuild_patches", "sheet_result"]

#: ``layout_gap="auto"``: this share of the square root of the mean patch area.
AUTO_GAP_SHARE = 0.05
#: Sheet widths tried without ``sheet_width`` (from the square root of the rectangles'
#: area to one row of all of them, geometrically spaced).
_WIDTH_TRIES = 12
#: Hull edges whose rectangles are measured per vectorised batch (bounds memory).
_CHUNK = 1024


@dataclass(frozen=True)
class Placement:
    """Where a pattern goes on the sheet: ``uv_sheet = uv @ R(angle).T + offset``.

    Attributes
    ----------
    angle : float
        Anticlockwise turn, radians (turns the pattern's least-area bounding rectangle
        onto the axes, its long side along u unless the sheet is too narrow for that).
    offset : (2,) float64
        Translation after the turn, input units.
    bounds : (4,) float64
        ``(umin, vmin, umax, vmax)`` of the turned rectangle on the sheet.
    row : int or None
        Row of the layout, 0 at the bottom (v = 0); None when nested
        (``layout="nest"``).
    sheet : int
        Which sheet it is on, 0 first (``sheet_length``); 0 on a roll.
    """

    angle: float
    offset: np.ndarray
    bounds: np.ndarray
    row: int | None
    sheet: int = 0

    def summary(self) -> dict[str, object]:
        """For JSON: the turn in degrees, offset, bounds, row and sheet."""
        return {"rotation_deg": float(np.rad2deg(self.angle)),
                "offset": [float(x) for x in self.offset],
                "bounds": [float(x) for x in self.bounds], "row": self.row,
                "sheet": self.sheet}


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


def convex_hull(points: np.ndarray) -> np.ndarray:
    """(h, 2) float64 the convex hull of ``points (p, 2)``, anticlockwise, collinear
    points dropped (Andrew's monotone chain; one pass in Python over the sorted points,
    so callers pass a pattern's outline, whose hull is the pattern's)."""
    p = np.unique(np.asarray(points, dtype=np.float64), axis=0)  # sorted by u, then v
    if len(p) < 3:
        return p
    pts = p.tolist()

    def chain(seq: list[list[float]]) -> list[list[float]]:
        out: list[list[float]] = []
        for q in seq:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (q[1] - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (q[0] - out[-2][0])) <= 0:
                out.pop()
            out.append(q)
        return out

    lower, upper = chain(pts), chain(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


def _rot(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def min_area_rectangle(points: np.ndarray) -> tuple[float, np.ndarray]:
    """The turn that puts the least-area bounding rectangle of ``points`` on the axes.

    Rotating calipers in vectorised form: one candidate per hull edge (turned onto +u),
    each measured over all hull points.

    Parameters
    ----------
    points : (p, 2) float
        Three or more, not all on one line (fewer hull points: no turn).

    Returns
    -------
    angle : float
        Anticlockwise turn, radians in (-pi, pi]; the rectangle's long side along u.
    bounds : (4,) float64
        ``(umin, vmin, umax, vmax)`` of the turned points.
    """
    hull = convex_hull(points)
    if len(hull) < 3:
        lo, hi = np.asarray(points).min(axis=0), np.asarray(points).max(axis=0)
        return 0.0, np.concatenate([lo, hi])
    edge = np.roll(hull, -1, axis=0) - hull
    phi = np.arctan2(edge[:, 1], edge[:, 0])
    best_area, best = np.inf, 0.0
    for start in range(0, len(phi), _CHUNK):
        t = -phi[start:start + _CHUNK]  # turns that lay these edges along +u
        c, s = np.cos(t), np.sin(t)
        u = np.outer(c, hull[:, 0]) - np.outer(s, hull[:, 1])
        v = np.outer(s, hull[:, 0]) + np.outer(c, hull[:, 1])
        area = np.ptp(u, axis=1) * np.ptp(v, axis=1)
        k = int(np.argmin(area))
        if area[k] < best_area:
            best_area, best = float(area[k]), float(t[k])
    turned = hull @ _rot(best).T
    w, h = np.ptp(turned, axis=0)
    # of the four turns that keep the rectangle on the axes, the smallest with u long
    candidates = [best + q * np.pi / 2 for q in ((0, 2) if w >= h else (1, 3))]
    angle = min((float(np.angle(np.exp(1j * a))) for a in candidates), key=abs)
    turned = hull @ _rot(angle).T
    return angle, np.concatenate([turned.min(axis=0), turned.max(axis=0)])


def place(uv: np.ndarray, placement: Placement) -> np.ndarray:
    """(p, 2) ``uv`` turned and moved to its place on the sheet."""
    return np.asarray(uv) @ _rot(placement.angle).T + placement.offset


def auto_gap(area: float, n_patches: int) -> float:
    """``layout_gap="auto"``: :data:`AUTO_GAP_SHARE` of sqrt(mean patch area), input units."""
    return AUTO_GAP_SHARE * float(np.sqrt(area / max(n_patches, 1)))


def layout(patterns: list[np.ndarray], gap: float, sheet_width: float | None = None,
           numbers: list[int] | None = None,
           rims: list[np.ndarray] | None = None, turn: bool = True) -> list[Placement]:
    """Turn each pattern to its least-area rectangle and pack the rectangles in rows.

    First fit by decreasing height: each rectangle goes into the first row with room
    left, else opens a new row ``gap`` above the last; rectangles in a row are ``gap``
    apart, so no two patterns overlap (their rectangles are disjoint).

    Parameters
    ----------
    patterns : list of (p_i, 2) float
        Planar coordinates of each patch, input units.
    gap : float > 0
        Space between rectangles, input units.
    sheet_width : float, optional
        No row wider than this; a rectangle longer than it is turned upright, and one that
        fits neither way raises ``invalid_option``. None: of a few widths from
        ``max(widest, sqrt(sum (w + gap)(h + gap)))`` to one row, the packing that fits
        the smallest square.
    numbers : list of int, optional
        The patches' numbers, for messages (default 1, 2, ...).
    rims : list of (b_i,) int, optional
        Each pattern's outline (vertex rows): the turn is found on its hull, which is the
        pattern's (default: every point); the rectangle always spans every point.
    turn : bool
        Turn each pattern to its least-area rectangle; False keeps every pattern as it is
        (``grain``: each was turned so the grain runs along +u), and a pattern wider than
        ``sheet_width`` then fails rather than stand upright.
    """
    numbers = list(range(1, len(patterns) + 1)) if numbers is None else numbers
    rims = [None] * len(patterns) if rims is None else rims
    turns, sizes = [], []
    for uv, number, rim in zip(patterns, numbers, rims, strict=True):
        uv = np.asarray(uv, dtype=np.float64)
        angle = min_area_rectangle(uv if rim is None else uv[rim])[0] if turn else 0.0
        w, h = np.ptp(uv @ _rot(angle).T, axis=0)
        if sheet_width is not None and w > sheet_width:
            if not turn:
                raise errors.InvalidOption(
                    f"Patch {number} is {w:.6g} wide along its grain; it fits no "
                    f"sheet_width of {sheet_width:.6g} (input units) without turning it "
                    "off the grain.", option="sheet_width", patch=number, width=float(w))
            if h > sheet_width:
                raise errors.InvalidOption(
                    f"Patch {number} is {h:.6g} x {w:.6g} at its smallest; it fits no "
                    f"sheet_width of {sheet_width:.6g} (input units).",
                    option="sheet_width", patch=number, width=float(h), height=float(w))
            angle, w, h = angle + np.pi / 2, h, w
        turns.append(angle)
        sizes.append((w, h))
    if sheet_width is not None:
        spot = _pack(sizes, gap, sheet_width)
    else:  # the narrowest of a few widths whose sheet needs the smallest square
        widest = max(w for w, _ in sizes)
        low = max(widest, float(np.sqrt(sum((w + gap) * (h + gap) for w, h in sizes))))
        high = max(low, sum(w + gap for w, _ in sizes))
        tries = [_pack(sizes, gap, x) for x in np.geomspace(low, high, _WIDTH_TRIES)]
        spot = min(tries, key=lambda t: _extent(t, sizes))
    out = []
    for i, uv in enumerate(patterns):
        r, u, v = spot[i]
        turned = np.asarray(uv) @ _rot(turns[i]).T
        lo = turned.min(axis=0)
        w, h = sizes[i]
        out.append(Placement(angle=float(turns[i]), offset=np.array([u, v]) - lo,
                             bounds=np.array([u, v, u + w, v + h]), row=r))
    return out


def _pack(sizes: list[tuple[float, float]], gap: float, width: float,
          ) -> dict[int, tuple[int, float, float]]:
    """First fit by decreasing height of rectangles ``(w, h)`` into rows of ``width``:
    ``{i: (row, u, v)}`` of each rectangle's lower-left corner."""
    order = sorted(range(len(sizes)), key=lambda i: -sizes[i][1])
    rows: list[list[float]] = []  # [bottom, height, next free u]
    spot: dict[int, tuple[int, float, float]] = {}
    for i in order:
        w, h = sizes[i]
        for r, (bottom, _, free) in enumerate(rows):
            if free + w <= width * (1 + 1e-12):
                spot[i] = (r, free, bottom)
                rows[r][2] = free + w + gap
                break
        else:
            bottom = rows[-1][0] + rows[-1][1] + gap if rows else 0.0
            rows.append([bottom, h, w + gap])
            spot[i] = (len(rows) - 1, 0.0, bottom)
    return spot


def _extent(spot: dict[int, tuple[int, float, float]],
            sizes: list[tuple[float, float]]) -> tuple[float, float]:
    """(larger side, area) of the sheet a packing covers: the square it needs first."""
    u = max(spot[i][1] + sizes[i][0] for i in spot)
    v = max(spot[i][2] + sizes[i][1] for i in spot)
    return max(u, v), u * v


def _nested(patterns: list[np.ndarray], rims: list[np.ndarray], gap: float,
            options: FlattenOptions, numbers: list[int],
            ) -> tuple[list[Placement], tuple[str, ...]]:
    """``layout="nest"``: the patterns nested by their outlines (:func:`nesting.nest`),
    each placement's bounds those of the pattern as placed."""
    from .nesting import nest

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
        placements = layout([r.planar_uv for _, r in done], gap, options.sheet_width,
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
        """The sheet as one :class:`~flatten_core.darts.CutPattern` (the kept faces of
        ``out_mesh``), or None when no patch has a dart or pieces."""
        if not self._darts and not self._seams:
            return None
        from .darts import CutPattern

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
