"""Darts along smooth curves: a dart's slit moved off the mesh edges it was cut along.

A dart (:mod:`.darts`) is a path of mesh edges, a staircase, so both its sides zigzag in
the pattern as a seam along edges does. Here, as a seam is moved (:mod:`.seam_curves`),
the path is smoothed into a curve held at its mouth on the boundary, its tip and the
cone points it runs through (:func:`.seam_curves.curve_field`); the faces about it are
split along the curve (:func:`.seam_curves.split_along`), and the patch is cut along the
new edges from the mouth to the tip (:func:`.darts.cut_along`). Its two sides are then a
dart's as before (``Dart.planar``), so the release's matching ties them as it ties any
dart's (``seam_tolerance``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from flatten_core import errors
from flatten_core.mesh import Mesh

from .darts import CutPattern, Dart, angle_defects, cut_along
from .pieces import PIN_DEFECTS, _held_edges, _shortest_path, submesh
from .seam_curves import Refined, curve_field, rings, split_along

__all__ = ["CORRIDOR_RINGS", "CurvedDarts", "smooth_darts"]

#: Rings of vertices about a dart whose faces its curve may cross (within the band
#: :func:`.seam_curves.curve_field` takes from the curve).
CORRIDOR_RINGS = 3


def _zero_path(vertices: np.ndarray, faces: np.ndarray, side: np.ndarray,
               start: int, end: int) -> np.ndarray | None:
    """The shortest chain (3D length) from ``start`` to ``end`` along the edges between
    faces of the two ``side`` s (0, 1): the curve's zero set as split edges; None when
    none joins them."""
    a = faces.reshape(-1)
    b = np.roll(faces, -1, axis=1).reshape(-1)
    s = np.repeat(side, 3)
    n = len(vertices)
    key = np.minimum(a, b) * n + np.maximum(a, b)
    keys, inverse = np.unique(key, return_inverse=True)
    sides = np.zeros((len(keys), 2), dtype=np.int64)
    np.add.at(sides, (inverse, s), 1)
    both = (sides[:, 0] == 1) & (sides[:, 1] == 1)
    u, w = keys[both] // n, keys[both] % n
    d = np.linalg.norm(vertices[u] - vertices[w], axis=1)
    graph = sp.csr_matrix((np.r_[d, d], (np.r_[u, w], np.r_[w, u])), shape=(n, n))
    ends = np.zeros(n, dtype=bool)
    ends[end] = True
    path = _shortest_path(graph, start, ends)
    return None if path is None else np.array(path, dtype=np.int64)


@dataclass(frozen=True)
class CurvedDarts:
    """Darts moved onto curves (:func:`smooth_darts`).

    Attributes
    ----------
    refined : Refined
        The patch split along the curves: the input's vertices and faces first.
    cut : CutPattern
        The patch cut along them: ``source_vertex`` ids of ``refined.mesh`` (below n the
        input's own), each dart's ``vertices`` of ``refined.mesh`` too; ``uv`` zeros.
    moved : (k,) int64
        The darts that moved (indices into ``cut.darts``).
    """

    refined: Refined
    cut: CutPattern
    moved: np.ndarray


def _touches_outline(faces: np.ndarray, n: int, path: np.ndarray,
                     held: np.ndarray) -> bool:
    """Whether a vertex of ``path`` after its first lies on the patch's own outline (the
    outline of ``faces`` less the ``held`` edges, where the rest of the patch lies
    across): a slit there would cut a piece off, or run along the edge."""
    a = faces.reshape(-1)
    b = np.roll(faces, -1, axis=1).reshape(-1)
    key = np.minimum(a, b) * n + np.maximum(a, b)
    keys, count = np.unique(key, return_counts=True)
    rim = keys[count == 1]
    if len(held):
        rim = np.setdiff1d(rim, np.minimum(held[:, 0], held[:, 1]) * n
                           + np.maximum(held[:, 0], held[:, 1]))
    on = np.zeros(n, dtype=bool)
    on[rim // n] = True
    on[rim % n] = True
    return bool(on[path[1:]].any())


def smooth_darts(mesh: Mesh, cut: CutPattern) -> CurvedDarts | None:
    """The darts of ``cut`` (of the patch ``mesh``, none a branch of another nor run on
    from another's tip: no vertex shared) moved onto smooth curves.

    Each dart's corridor (the faces within :data:`CORRIDOR_RINGS` rings of it, no
    other's) is split along its curve; a dart whose curve leaves its corridor, or does
    not join its mouth to its tip, stays along its edges. The cut pattern's ``uv`` is
    not made here (all zeros): the caller flattens the new cut patch.

    Returns
    -------
    CurvedDarts or None
        None when no dart moved.
    """
    darts = cut.darts
    if not darts:
        return None
    n = mesh.n_vertices
    on_loop = np.zeros(n, dtype=bool)
    on_loop[np.concatenate(mesh.loops)] = True
    count = np.bincount(np.concatenate([d.vertices for d in darts]), minlength=n)
    defect = np.abs(angle_defects(mesh))
    refined = Refined.of(mesh)
    taken = np.zeros(mesh.n_faces, dtype=bool)  # input faces in a moved dart's corridor
    paths: list[np.ndarray] = []
    moved = False
    moved_darts = []
    for dart in darts:
        path = np.asarray(dart.vertices, dtype=np.int64)
        if len(path) < 3 or (count[path] > 1).any() or not on_loop[path[0]]:
            paths.append(path)
            continue
        whole = refined.mesh
        near = rings(mesh, path, CORRIDOR_RINGS)[mesh.faces].all(axis=1)
        if (near & taken).any():  # beside a dart moved already: stays along its edges
            paths.append(path)
            continue
        rows = np.flatnonzero(near)
        try:
            corridor, ids = submesh(whole, rows)
        except errors.MeshError:
            paths.append(path)
            continue
        local = np.searchsorted(ids, path)
        pinned = local[np.r_[0, len(path) - 1, 1 + np.flatnonzero(
            defect[path[1:-1]] > PIN_DEFECTS[0])]]
        phi = curve_field(corridor, [local], None, pinned)
        held = _held_edges(whole, corridor, ids)
        # no point on the other darts' edges either: they are cut along as they are
        others = [np.c_[d.vertices[:-1], d.vertices[1:]] for d in darts if d is not dart]
        if others:
            other = np.concatenate(others)
            inside = np.isin(other, ids).all(axis=1)
            held = np.concatenate([held, np.searchsorted(ids, other[inside])])
        split = split_along(corridor.vertices, corridor.faces, phi, held)
        new_path = _zero_path(split.vertices(corridor.vertices), split.faces, split.side,
                              int(local[0]), int(local[-1]))
        if not len(split.t) or new_path is None or _touches_outline(
                split.faces, len(corridor.vertices) + len(split.t), new_path,
                _held_edges(whole, corridor, ids)):
            paths.append(path)
            continue
        m_before = whole.n_vertices
        refined = refined.with_piece_split(rows, ids, split, mesh.faces)
        at = np.concatenate([ids, np.arange(m_before, m_before + len(split.t))])
        paths.append(at[new_path])
        taken[rows] = True
        moved = True
        moved_darts.append(len(paths) - 1)
    if not moved:
        return None
    whole = refined.mesh
    faces = whole.faces
    source = np.arange(whole.n_vertices, dtype=np.int64)
    out = []
    for path in paths:
        try:
            faces, copies = cut_along(faces, len(source), path)
        except (ValueError, IndexError):  # no disk cut along it
            return None
        source = np.concatenate([source, source[path[:-1]]])
        length = float(np.linalg.norm(np.diff(whole.vertices[path], axis=0), axis=1).sum())
        out.append(Dart(vertices=path, planar=np.stack([np.append(copies, path[-1]), path]),
                        length=length))
    faces.setflags(write=False)
    vertices = whole.vertices[source]
    vertices.setflags(write=False)
    cut_mesh = Mesh(vertices, faces, mesh.repairs)
    return CurvedDarts(refined, CutPattern(mesh=cut_mesh, uv=np.zeros((len(source), 2)),
                                           source_vertex=source, darts=tuple(out),
                                           stop=cut.stop,
                                           boundary_length=cut.boundary_length),
                       np.array(moved_darts, dtype=np.int64))

