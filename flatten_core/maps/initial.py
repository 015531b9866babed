"""The initial map of one patch, and the measured choice among candidates: the paper's
virtual boundary (Algorithm 1) for the ``n_v`` and radius ``auto`` measures, the fixed
circle, and the candidates' score (flipped faces, E_S + E_C).

``clock`` arguments take any object with ``lap(name)`` (the pipeline's stage clock): each
lap adds the time since the previous one to that stage.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from flatten_core import errors
from flatten_core.mesh import Mesh
from flatten_core.mesh.geometry import edge_lengths
from flatten_core.metrics import accuracy
from flatten_core.options import FlattenOptions
from flatten_core.solve import dirichlet_system

from . import boundary, weights
from .patch_system import EDGE_WEIGHTS, PatchSystem

__all__ = ["AUTO_RADIUS_FACTORS", "RIVAL_SHARE", "Clock", "virtual_map", "circle_map",
           "patch_loops", "mesh_edge_data", "score_map", "choose_virtual_boundary"]

#: Candidate radii of ``radius="auto"``, as multiples of sqrt(A / pi) (the radius of a
#: circle of the patch's area): from barely enclosing to four times the area.
AUTO_RADIUS_FACTORS = (1.2, 2.0 ** 0.5, 2.0)
#: ``n_v="auto"`` skips its further node counts when another start (the release's best
#: start: the fixed circle's or LSCM's map) already scores under this share of the first
#: count's E_S + E_C: the node count moved a candidate's score by at most a third on the
#: study meshes (docs/methods.md), so a candidate of another count could not win there.
RIVAL_SHARE = 0.5


class Clock(Protocol):
    """A stage clock: ``lap(name)`` adds the time since the last lap to ``name``."""

    def lap(self, name: str) -> None:
        """Add the time since the last lap to stage ``name``."""


def virtual_map(mesh: Mesh, n_v: int, r_v: float, frame: boundary.Frame,
                 kind: str, clock: Clock | None = None,
                 loops: tuple[np.ndarray, ...] | None = None,
                 system: PatchSystem | None = None,
                 ) -> tuple[boundary.AugmentedMesh, np.ndarray]:
    """The paper's map (Algorithm 1) for one ``n_v`` and radius: augmented mesh and uv.

    ``clock`` gets the laps ``assemble`` (virtual nodes, annulus, Laplacian) and ``solve``
    (the sparse factorisation and solve). ``loops``: the outline, then the holes (filled
    by virtual fans); default the mesh's (:func:`patch_loops`). ``system``: the patch's
    :class:`PatchSystem`, which assembles and solves an edge weighting (the candidates
    then share its pattern and factor); without it (mean value weights, which read the
    annulus's angles) the augmented mesh's whole Laplacian is built here.
    """
    loops = mesh.loops if loops is None else loops
    augmented = boundary.virtual_boundary(mesh.vertices, mesh.faces, loops[0],
                                          n_v, r_v, frame, loops[1:])
    if clock is not None:
        clock.lap("assemble")
    if system is not None:
        augmented_uv = system.virtual_map(augmented)
    else:
        lap = weights.laplacian(weights.edge_weight_matrix(augmented.vertices,
                                                           augmented.faces, kind))
        if clock is not None:
            clock.lap("assemble")
        dirichlet = dirichlet_system(lap, augmented.virtual, augmented.virtual_uv)
        del lap  # the full Laplacian goes before the factorisation (peak memory)
        augmented_uv = dirichlet.solve(weights.is_symmetric_kind(kind),
                                       points=augmented.vertices)[0]
    if clock is not None:
        clock.lap("solve")
    return augmented, augmented_uv


def patch_loops(mesh: Mesh, outline_loop: int = 0) -> tuple[np.ndarray, ...]:
    """A one-patch mesh's boundary loops, its outline first, then its holes longest first.

    ``outline_loop`` is the outline's rank in :attr:`Mesh.loops` (by 3D length, 0 the
    longest; the ``outline_loop`` option).
    """
    loops = mesh.loops
    if outline_loop >= len(loops):
        raise errors.InvalidOption(
            f"outline_loop is {outline_loop}, but the patch has {len(loops)} boundary "
            f"loop{'s' if len(loops) > 1 else ''} (ranked from 0, the longest).",
            option="outline_loop", loops=len(loops))
    return (loops[outline_loop], *loops[:outline_loop], *loops[outline_loop + 1:])


def circle_map(mesh: Mesh, kind: str, loops: tuple[np.ndarray, ...],
                clock: Clock | None = None,
                system: PatchSystem | None = None) -> tuple[np.ndarray, float]:
    """The classic map: the outline on a circle of the patch's area by arc length, the
    holes filled by virtual fans (:func:`boundary.hole_fans`) while solving; returns the
    (n, 2) map of the mesh's vertices and the radius. ``clock`` gets ``boundary``,
    ``assemble`` and ``solve``. ``system``: the patch's :class:`PatchSystem` (an edge
    weighting), whose Laplacian it then solves."""
    v, f, n = mesh.vertices, mesh.faces, mesh.n_vertices
    r = float(np.sqrt(mesh.area / np.pi))
    fixed_uv = boundary.circle_boundary(v, loops[0], r)
    if clock is not None:
        clock.lap("boundary")
    if system is not None:
        uv = system.circle_map(loops[0], fixed_uv)[:n]
        if clock is not None:
            clock.lap("solve")
        return uv, r
    edges, lengths = mesh.edges, mesh.edge_lengths
    if len(loops) > 1:
        centres, fans = boundary.hole_fans(v, loops[1:], n)
        v, f = np.concatenate([v, centres]), np.concatenate([f, fans])
        edges = boundary.extended_edges(f, n, mesh.edges)
        lengths = np.concatenate([lengths, edge_lengths(v, edges[len(mesh.edges):])])
    lap = weights.laplacian(weights.edge_weight_matrix(v, f, kind, edges=edges,
                                                       lengths=lengths))
    if clock is not None:
        clock.lap("assemble")
    system = dirichlet_system(lap, loops[0], fixed_uv)
    del lap  # before the factorisation allocates (peak memory)
    uv = system.solve(weights.is_symmetric_kind(kind), points=v)[0][:n]
    if clock is not None:
        clock.lap("solve")
    return uv, r


def mesh_edge_data(mesh: Mesh) -> dict[str, np.ndarray]:
    """What :func:`~flatten_core.metrics.measure` can reuse of the mesh's edges."""
    return {"edge_lengths": mesh.edge_lengths, "edge_face_counts": mesh.edge_face_counts}


def score_map(mesh: Mesh, uv: np.ndarray) -> tuple[int, float]:
    """A candidate map's flipped faces and E_S + E_C."""
    es, ec, flipped = accuracy(mesh.vertices, mesh.faces, uv, mesh.edges,
                               face_areas=mesh.face_areas, **mesh_edge_data(mesh))
    return flipped, es + ec


def choose_virtual_boundary(mesh: Mesh, options: FlattenOptions, frame: boundary.Frame,
                            clock: Clock | None = None, system: PatchSystem | None = None,
                            rival: Callable[[], float] | None = None,
                            ) -> tuple[int, float, boundary.AugmentedMesh, np.ndarray,
                                       dict[str, float], tuple[int, float] | None]:
    """Resolve ``n_v`` and ``radius`` (``auto`` by measurement) and solve the paper's map.

    ``radius="auto"`` first tries ``AUTO_RADIUS_FACTORS`` times sqrt(A / pi); then
    ``n_v="auto"`` tries ``max(16, b // 2)``, ``max(64, b)`` and twice that (b boundary
    vertices) at the chosen radius, the last only when the first did not beat
    ``max(64, b)``: the errors fall and then rise again with the node count
    (:func:`boundary.auto_n_v`), so where fewer nodes win, more do not. Each candidate is
    one sparse solve; the one with the least E_S + E_C (and no flipped face) wins, a few
    solves in all. ``clock`` (the pipeline's) gets the laps ``assemble``, ``solve`` and
    ``score``, summed over them.
    ``system``: the patch's :class:`PatchSystem`, which the candidates then share (made
    here for an edge weighting when not given). ``rival()``: the least E_S + E_C of the
    other starts the map competes with (the release's best start), asked for once the
    radius is chosen; when it is under :data:`RIVAL_SHARE` of the best candidate's, the
    further ``n_v`` candidates are not tried (none of them would be the start).

    Returns
    -------
    n_v, radius, augmented, augmented_uv, tried, measured
        ``tried`` maps each candidate (``"n_v=..,radius=.."``) to its E_S + E_C (inf
        where it flips a face); empty when neither is ``auto`` (the one candidate is not
        scored). ``measured``: the winner's :func:`score_map` (flipped faces, E_S + E_C),
        None when it was not scored.
    """
    loops = patch_loops(mesh, options.outline_loop)
    b = len(loops[0])
    base_n_v = boundary.auto_n_v(mesh.n_vertices, b)
    n_v = base_n_v if options.n_v == "auto" else int(options.n_v)
    if options.radius == "auto":
        base = float(np.sqrt(mesh.area / np.pi))
        radii = [f * base for f in AUTO_RADIUS_FACTORS]
    else:
        radii = [boundary.virtual_radius(mesh.area, options.radius)]
    tried: dict[str, float] = {}
    best: tuple[float, int, float, Any, Any, tuple[int, float] | None] | None = None
    # One candidate wins unmeasured: its metrics would only be computed twice (they are
    # the result's own, measured once by the caller).
    lone = len(radii) == 1 and options.n_v != "auto"

    if system is None and options.weights in EDGE_WEIGHTS and not lone:
        system = PatchSystem(mesh, options.weights, loops)

    def attempt(k: int, r: float) -> None:
        nonlocal best
        aug, auv = virtual_map(mesh, k, r, frame, options.weights, clock, loops, system)
        if lone:
            best = (0.0, k, r, aug, auv, None)
            return
        measured = score_map(mesh, auv[: aug.n_original])
        flipped, score = measured
        score = np.inf if flipped else score
        if clock is not None:
            clock.lap("score")
        tried[f"n_v={k},radius={r:.6g}"] = score
        if best is None or score < best[0]:
            best = (score, k, r, aug, auv, measured)

    for r in radii:
        attempt(n_v, r)
    first = best[0]  # (the first count's least score over the radii)
    if options.n_v == "auto" and not (rival is not None and np.isfinite(first)
                                      and rival() < RIVAL_SHARE * first):
        r = best[2]
        for k in sorted({max(16, b // 2), 2 * base_n_v}):
            if k > n_v and best[1] < n_v and np.isfinite(first):
                break  # fewer nodes beat the first count: more would not (unimodal)
            attempt(k, r)
    if system is not None:  # its factor goes before the release allocates (peak memory)
        system.release_factor()
    _, n_v, r_v, augmented, augmented_uv, measured = best
    return n_v, r_v, augmented, augmented_uv, tried, measured
