"""Where a release starts: the best of the initial maps, and a barycentric start opened
up by stretch-minimising re-solves (:mod:`flatten_core.maps.stretch`) before the release.
"""

from __future__ import annotations

import numpy as np

from flatten_core import errors
from flatten_core.maps import boundary, lscm, stretch, weights
from flatten_core.maps.initial import circle_map, score_map
from flatten_core.mesh import Mesh
from flatten_core.mesh.geometry import edge_lengths
from flatten_core.options import FlattenOptions
from flatten_core.solve import Factorization

from .flip_guard import boundary_self_overlaps

__all__ = ["OPENED", "STRETCH_SHARE", "METRIC_STRETCH_ITERATIONS", "stretch_opened",
           "rival_starts", "start_score", "best_start"]

#: Recipes whose start is first opened by :mod:`.maps.stretch` when it is a barycentric map
#: (the pure ARAP and symmetric Dirichlet releases start from the map as it is).
OPENED = ("spring", "metric")
#: Share of a deadline the stretch re-solves may take at most.
STRETCH_SHARE = 0.35
#: Most stretch re-solves before the ``metric`` release (``spring``'s take
#: :data:`.maps.stretch.ITERATIONS`): its symmetric Dirichlet opening goes on from there,
#: each later re-solve a factorisation for a smaller gain.
METRIC_STRETCH_ITERATIONS = 3


def stretch_opened(mesh: Mesh, options: FlattenOptions, start: str, uv: np.ndarray,
                    augmented: boundary.AugmentedMesh | None,
                    augmented_uv: np.ndarray | None, loops: tuple[np.ndarray, ...],
                    time_limit: float | None,
                    analysed: Factorization | None = None) -> tuple[np.ndarray, int]:
    """``uv`` re-solved by :func:`.maps.stretch.stretch_minimising` when ``start`` is one of
    the barycentric maps (the virtual boundary's, on its augmented mesh with any holes'
    fans, or the fixed circle's of a patch without holes); other starts come back as they
    are; at most :data:`METRIC_STRETCH_ITERATIONS` re-solves before ``relax="metric"``.
    ``loops``: the outline, then the holes; ``analysed``: the start's own factor, the
    virtual boundary's (:attr:`.maps.patch_system.PatchSystem.kept`) or the fixed
    circle's (:attr:`~.maps.patch_system.PatchSystem.circle_kept`), whose analysis the
    re-solves of its map reuse where their pattern is its own. Returns (uv (n, 2),
    re-solves)."""
    v, f = mesh.vertices, mesh.faces
    kind = options.weights
    if start == "virtual_boundary" and augmented is not None:
        edges = boundary.augmented_edges(augmented, mesh.edges)
        lengths = None
        if kind == "inverse_distance":
            lengths = np.concatenate([mesh.edge_lengths,
                                      edge_lengths(augmented.vertices, edges[len(mesh.edges):])])
        w = weights.edge_weight_matrix(augmented.vertices, augmented.faces, kind,
                                       edges=edges, lengths=lengths)
        system = (augmented.virtual, augmented.virtual_uv, augmented_uv, augmented.vertices)
    elif start == "fixed_circle" and len(loops) == 1:
        w = weights.edge_weight_matrix(v, f, kind, edges=mesh.edges, lengths=mesh.edge_lengths)
        r = float(np.sqrt(mesh.area / np.pi))
        system = (loops[0], boundary.circle_boundary(v, loops[0], r), uv, v)
    else:
        return uv, 0
    fixed, fixed_uv, uv0, points = system
    out, solves = stretch.stretch_minimising(v, f, w, fixed, fixed_uv, uv0, points=points,
                                             iterations=(METRIC_STRETCH_ITERATIONS
                                                         if options.relax == "metric"
                                                         else stretch.ITERATIONS),
                                             time_limit=time_limit, analysed=analysed)
    return np.ascontiguousarray(out[: mesh.n_vertices]), solves


def rival_starts(mesh: Mesh, options: FlattenOptions, loops: tuple[np.ndarray, ...],
                 circle: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The maps the method's map competes with in :func:`best_start`, by name: the fixed
    circle's (``circle`` when the caller has it) and LSCM's (where it solves), each (n, 2)
    unless it is the method's own. ``loops``: the outline, then the holes."""
    rivals = {}
    if options.method != "fixed_circle":
        rivals["fixed_circle"] = (circle_map(mesh, options.weights, loops)[0]
                                  if circle is None else circle)
    if options.method != "lscm":
        try:
            rivals["lscm"] = lscm.lscm(mesh.vertices, mesh.faces, loops[0], loops[1:],
                                       mesh.area)
        except errors.SolverFailed:
            pass
    return rivals


def start_score(mesh: Mesh, uv: np.ndarray, loops: tuple[np.ndarray, ...],
                injective: bool = False,
                measured: tuple[int, float] | None = None) -> tuple[bool, float]:
    """A start's key in :func:`best_start`: (whether it is unfit, E_S + E_C). Unfit: it
    flips a face or, with holes or ``injective``, a loop crosses another or itself (the
    release's guard holds only a start that has none; the barycentric maps never do).
    ``measured``: its :func:`.maps.initial.score_map` when the caller has it."""
    flipped, score = score_map(mesh, uv) if measured is None else measured
    bad = flipped > 0 or ((len(loops) > 1 or injective)
                          and bool(boundary_self_overlaps(uv, loops)))
    return bad, score


def best_start(mesh: Mesh, options: FlattenOptions, uv: np.ndarray,
                loops: tuple[np.ndarray, ...], circle: np.ndarray | None = None,
                injective: bool = False,
                measured: tuple[int, float] | None = None,
                rivals: dict[str, np.ndarray] | None = None,
                scores: dict[str, tuple[bool, float]] | None = None
                ) -> tuple[np.ndarray, str]:
    """The initial map with the least E_S + E_C among the method's, fixed circle's and
    LSCM's; maps that flip faces (or, with holes or ``injective``, whose loops cross)
    only when all do (:func:`start_score`). Returns (uv, name of the winner). ``loops``:
    the outline, then the holes; ``circle``: the fixed circle's map when the caller has
    it; ``measured``: the method's map's :func:`.maps.initial.score_map` when the caller
    has it (the virtual boundary's search scored its winner); ``rivals`` and ``scores``:
    :func:`rival_starts` and their :func:`start_score` by name, when the caller has them
    (the virtual boundary's search asked for them)."""
    candidates = {options.method: uv}
    candidates.update(rival_starts(mesh, options, loops, circle) if rivals is None
                      else rivals)
    known = {} if scores is None else dict(scores)

    def key(item: tuple[str, np.ndarray]) -> tuple[bool, float]:
        name, x = item
        if name not in known:
            known[name] = start_score(mesh, x, loops, injective,
                                      measured if name == options.method else None)
        return known[name]

    name, best = min(candidates.items(), key=key)
    return best, name
