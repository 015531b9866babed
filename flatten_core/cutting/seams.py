"""Seams of a patch cut into pieces: where they run, their two sides, and the notches.

A seam is a chain of the input's edges between two pieces (:func:`seam_chains`); each
piece's outline runs along it, so it has a side in each piece's pattern
(:func:`side_edges`). A dart is a seam of one piece with itself. Notches are the
marks a maker joins the sides by (:func:`place_notches`): at the same points of the 3D
seam on both sides, numbered so that notch 3 of piece A meets notch 3 of piece B; the
matching (:mod:`flatten_core.release.chains`) gives each stretch between two notches
one 2D length on both sides (:func:`stretches`), so the notches also sit at the same
arc-length fractions of both sides' 2D lengths.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from flatten_core.mesh import Mesh
from flatten_core.mesh.topology import face_neighbours

__all__ = ["Seam", "Notch", "piece_letter", "seam_chains", "side_edges", "dart_edges",
           "place_notches", "auto_notch_spacing", "notch_intervals", "stretches",
           "outline_turning", "pieces_turning", "cut_turning", "AUTO_NOTCH_SHARE"]

#: ``notch_spacing="auto"``: this share of the mean 3D length of the seams and darts (the
#: mean seam gets three notches, at its quarters).
AUTO_NOTCH_SHARE = 0.25


@dataclass(frozen=True)
class Seam:
    """One seam between two pieces.

    Attributes
    ----------
    vertices : (k + 1,) int64
        Input vertex ids along it (the same 3D chain for both sides).
    pieces : (int, int)
        The two pieces' numbers (1, 2, ...: their ``patches`` entries), the lower first.
    edges : (2, k, 2) int64
        Planar vertex ids of each side's edges, side 0 in ``pieces[0]``, side 1 in
        ``pieces[1]``, both in the order of ``vertices``.
    length : float
        Its 3D length, input units.
    """

    vertices: np.ndarray
    pieces: tuple[int, int]
    edges: np.ndarray
    length: float


class Notch(NamedTuple):
    """A match mark on one side of a seam or dart, in the cut pattern's ``uv``.

    ``piece``: the piece's number (1, 2, ...; letter :func:`piece_letter`); ``seam``: the
    seam's index in ``cut.joins``, or ``len(cut.joins) + i`` for dart ``i``; ``number``:
    1, 2, ... over the whole pattern, the same on both sides (A3 meets B3); ``point``
    (2,) float64 where the mark sits on the outline, input units; ``direction`` (2,)
    float64 the unit normal into the piece (the mark is cut along it).
    """

    piece: int
    seam: int
    number: int
    point: np.ndarray
    direction: np.ndarray

    @property
    def label(self) -> str:
        """``A3``: the piece's letter and the notch's number."""
        return f"{piece_letter(self.piece)}{self.number}"


def piece_letter(number: int) -> str:
    """The letter of piece ``number`` (1 -> A, 26 -> Z, 27 -> AA, ...)."""
    out = ""
    n = int(number)
    while n > 0:
        n, r = divmod(n - 1, 26)
        out = chr(65 + r) + out
    return out


def seam_chains(mesh: Mesh, labels: np.ndarray) -> list[tuple[int, int, np.ndarray]]:
    """The seams of ``mesh`` cut by the face ``labels`` (m,): ``(a, b, vertices)`` per
    chain of edges between pieces ``a < b`` (labels), ``vertices`` (k + 1,) int64 input
    ids from one end to the other (a closed chain starts and ends on one vertex). A
    chain ends where it meets the boundary or a third piece's seam."""
    neighbours = face_neighbours(mesh.faces)
    f = mesh.faces
    m = len(f)
    rows = np.repeat(np.arange(m), 3).reshape(-1, 3)
    other = np.maximum(neighbours, 0)
    cross = (neighbours >= 0) & (labels[other] != labels[:, None]) & (rows < neighbours)
    u, v = f[cross], np.roll(f, -1, axis=1)[cross]
    la, lb = labels[rows[cross]], labels[neighbours[cross]]
    lo, hi = np.minimum(la, lb), np.maximum(la, lb)
    out = []
    for a, b in sorted(set(zip(lo.tolist(), hi.tolist(), strict=True))):
        sel = (lo == a) & (hi == b)
        out += [(a, b, c) for c in _chains(u[sel], v[sel])]
    return out


def _chains(u: np.ndarray, v: np.ndarray) -> list[np.ndarray]:
    """The edges ``(u_i, v_i)`` walked into chains, split where a vertex has other than
    two of them; each chain from its lower end."""
    adjacent: dict[int, list[int]] = {}
    for e, (a, b) in enumerate(zip(u.tolist(), v.tolist(), strict=True)):
        adjacent.setdefault(a, []).append(e)
        adjacent.setdefault(b, []).append(e)
    used = np.zeros(len(u), dtype=bool)
    ends = sorted(x for x, es in adjacent.items() if len(es) != 2)
    out = []

    def walk(start: int) -> None:
        for e in adjacent[start]:
            if used[e]:
                continue
            path, at = [start], start
            while True:
                used[e] = True
                at = int(v[e]) if int(u[e]) == at else int(u[e])
                path.append(at)
                if len(adjacent[at]) != 2:
                    break
                nxt = [x for x in adjacent[at] if not used[x]]
                if not nxt:
                    break
                e = nxt[0]
            out.append(np.array(path, dtype=np.int64))

    for x in ends:
        walk(x)
    for x in sorted(adjacent):  # closed chains left
        if any(not used[e] for e in adjacent[x]):
            walk(x)
    return out


def side_edges(input_faces: np.ndarray, planar_faces: np.ndarray, face_piece: np.ndarray,
               piece: int, vertices: np.ndarray) -> np.ndarray:
    """(k, 2) int64 the planar vertex ids of the edges along ``vertices`` (k + 1,) input
    ids in the pattern of ``piece``: each edge of its faces (``face_piece == piece``)
    between two consecutive ``vertices``, in their order. ``input_faces`` and
    ``planar_faces`` (m, 3) are the same faces row for row, on input and planar ids."""
    rows = np.flatnonzero(face_piece == piece)
    fi, fp = input_faces[rows], planar_faces[rows]
    a, b = fi.reshape(-1), np.roll(fi, -1, axis=1).reshape(-1)
    pa, pb = fp.reshape(-1), np.roll(fp, -1, axis=1).reshape(-1)
    n = int(max(input_faces.max(), vertices.max())) + 1
    key = np.minimum(a, b) * n + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    s, t = vertices[:-1], vertices[1:]
    want = np.minimum(s, t) * n + np.maximum(s, t)
    at = order[np.searchsorted(key[order], want)]
    if not np.array_equal(key[at], want):
        raise ValueError(f"the chain does not run along piece {piece}'s edges")
    forward = a[at] == s
    return np.stack([np.where(forward, pa[at], pb[at]), np.where(forward, pb[at], pa[at])],
                    axis=1).astype(np.int64)


def dart_edges(planar: np.ndarray) -> np.ndarray:
    """(2, k, 2) int64 the edges of a dart's two sides (``Dart.planar`` (2, k + 1))."""
    planar = np.asarray(planar, dtype=np.int64)
    return np.stack([planar[:, :-1], planar[:, 1:]], axis=2)


def auto_notch_spacing(lengths: np.ndarray) -> float:
    """``notch_spacing="auto"``: :data:`AUTO_NOTCH_SHARE` of the mean of the 3D
    ``lengths`` of the seams and darts (0 when there are none)."""
    return AUTO_NOTCH_SHARE * float(np.mean(lengths)) if len(lengths) else 0.0


def notch_intervals(length: float, spacing: float) -> int:
    """The stretches ``q`` a seam of 3D ``length`` is notched into: ``max(2, round(length
    / spacing))`` (``q - 1`` notches per side); 1 (none) when ``spacing`` is 0."""
    return 1 if spacing <= 0 else max(2, int(round(length / spacing)))


def stretches(lengths: np.ndarray, q: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The ``q`` stretches of a seam between its notches: for each, ``(edges, shares)``,
    the rows of the seam's edges it covers and the share of each one's length, so that
    its length on a side is ``sum(shares * edge lengths)``. ``lengths`` (k,): the seam
    edges' 3D lengths; the notches sit at the fractions ``j / q`` of the 3D length."""
    cum = np.r_[0.0, np.cumsum(lengths)]
    bounds = np.arange(q + 1) / q * cum[-1]
    out = []
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        rows = np.flatnonzero((cum[:-1] < b) & (cum[1:] > a) & (lengths > 0))
        share = (np.minimum(b, cum[rows + 1]) - np.maximum(a, cum[rows])) / lengths[rows]
        out.append((rows, share))
    return out


def place_notches(uv: np.ndarray, points: np.ndarray, faces: np.ndarray,
                  sides: list[tuple[tuple[int, int], np.ndarray, float]],
                  spacing: float) -> tuple[Notch, ...]:
    """Notches on each seam: ``q - 1`` per side (:func:`notch_intervals`) at the 3D
    seam's fractions ``j / q``, each side's edge there at the same parameter, numbered on
    through the pattern.

    Parameters
    ----------
    uv : (N, 2) float64
        The cut pattern's planar coordinates.
    points : (N, 3) float64
        Its vertices' 3D positions (the cut mesh's ``vertices``).
    faces : (m, 3) int64
        Its faces (planar ids), whose third corner says which way a side's inside lies.
    sides : list of ((piece_a, piece_b), (2, k, 2) int64 edges, length)
        Each seam (then each dart): its two pieces' numbers, its sides' edges
        (:attr:`Seam.edges`, :func:`dart_edges`) and its 3D length; the notches' ``seam``
        is its index here.
    spacing : float
        Input units between notches; 0: none.
    """
    if spacing <= 0:
        return ()
    inward = _inward_table(faces)
    out = []
    number = 0
    for s, (pieces, edges, _) in enumerate(sides):
        l3 = np.linalg.norm(points[edges[0][:, 0]] - points[edges[0][:, 1]], axis=1)
        q = notch_intervals(float(l3.sum()), spacing)
        cum = np.r_[0.0, np.cumsum(l3)]
        at = np.arange(1, q) / q * cum[-1]
        k = np.clip(np.searchsorted(cum, at, side="right") - 1, 0, len(l3) - 1)
        t = np.clip((at - cum[k]) / np.maximum(l3[k], np.finfo(float).tiny), 0.0, 1.0)
        for side, piece in zip(edges, pieces, strict=True):
            spots, directions = _at(uv, side, k, t, inward)
            out += [Notch(int(piece), s, number + j + 1, p, d)
                    for j, (p, d) in enumerate(zip(spots, directions, strict=True))]
        number += q - 1
    return tuple(out)


def _inward_table(faces: np.ndarray):
    """``third(a, b) -> c``: for each directed planar edge of ``faces``, the face's third
    corner (arrays; -1 where the edge is no face's)."""
    a, b = faces.reshape(-1), np.roll(faces, -1, axis=1).reshape(-1)
    c = np.roll(faces, -2, axis=1).reshape(-1)
    n = int(faces.max()) + 1
    key = np.minimum(a, b) * n + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]

    def third(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        want = np.minimum(x, y) * n + np.maximum(x, y)
        at = np.clip(np.searchsorted(sorted_key, want), 0, len(key) - 1)
        found = sorted_key[at] == want
        return np.where(found, c[order[at]], -1)

    return third


def _at(uv: np.ndarray, edges: np.ndarray, k: np.ndarray, t: np.ndarray, inward,
        ) -> tuple[np.ndarray, np.ndarray]:
    """Points (q, 2) at parameters ``t`` along the edges ``edges[k]`` (rows of (k, 2)),
    and the unit normals (q, 2) there pointing to the side of each edge's face."""
    p, r = uv[edges[k, 0]], uv[edges[k, 1]]
    points = p + t[:, None] * (r - p)
    step = np.linalg.norm(r - p, axis=1)
    tangent = (r - p) / np.maximum(step, np.finfo(float).tiny)[:, None]
    left = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    c = inward(edges[k, 0], edges[k, 1])
    towards = uv[np.maximum(c, 0)] - p
    sign = np.where((towards * left).sum(axis=1) >= 0, 1.0, -1.0)
    return points, left * sign[:, None]


def outline_turning(uv: np.ndarray, loop: np.ndarray) -> float:
    """Total turning of a planar outline over 2 pi: the sum of ``|exterior angle|`` at
    each vertex of ``loop`` (b,) in ``uv`` (N, 2), divided by 2 pi. 1 for a convex
    outline, more where it bends back and forth (a seam's zigzag along mesh edges)."""
    p = np.asarray(uv, dtype=np.float64)[np.asarray(loop, dtype=np.int64)]
    ahead = np.roll(p, -1, axis=0) - p
    back = p - np.roll(p, 1, axis=0)
    turn = np.arctan2(back[:, 0] * ahead[:, 1] - back[:, 1] * ahead[:, 0],
                      (back * ahead).sum(axis=1))
    return float(np.abs(turn).sum() / (2.0 * np.pi))


def pieces_turning(result) -> np.ndarray:
    """(k,) float64 :func:`outline_turning` of each piece's (or patch's) outline in a
    FlattenResult's planar pattern; one value for a pattern in one piece."""
    loops = ([p.loops[0] for p in result.patches] if result.patches
             else [result.loops[0]])
    return np.array([outline_turning(result.planar_uv, loop) for loop in loops])


def cut_turning(result) -> np.ndarray:
    """(k,) float64 the part of :func:`pieces_turning` on each piece's cuts: the sizes of
    the exterior angles, over 2 pi, at its outline's vertices whose two outline edges
    both lie on a seam or a dart (an edge another outline edge, of this piece or
    another, meets in 3D); the input's own boundary, jagged or not, is left out."""
    loops = ([p.loops[0] for p in result.patches] if result.patches
             else [result.loops[0]])
    uv = np.asarray(result.planar_uv, dtype=np.float64)
    points = np.asarray(result.planar_mesh.vertices, dtype=np.float64)
    # one id per 3D point (the copies of a vertex on a cut's sides share it)
    _, spot = np.unique(np.round(points, 9), axis=0, return_inverse=True)
    spot = spot.reshape(-1)
    n = int(spot.max()) + 1
    ends = [(spot[loop], spot[np.roll(loop, -1)]) for loop in loops]
    keys = np.concatenate([np.minimum(a, b) * n + np.maximum(a, b) for a, b in ends])
    unique, count = np.unique(keys, return_counts=True)
    out = []
    for loop, (a, b) in zip(loops, ends, strict=True):
        ahead_cut = count[np.searchsorted(unique, np.minimum(a, b) * n + np.maximum(a, b))] > 1
        both = ahead_cut & np.roll(ahead_cut, 1)  # the edges after and before each vertex
        p = uv[np.asarray(loop, dtype=np.int64)]
        ahead = np.roll(p, -1, axis=0) - p
        back = p - np.roll(p, 1, axis=0)
        turn = np.arctan2(back[:, 0] * ahead[:, 1] - back[:, 1] * ahead[:, 0],
                          (back * ahead).sum(axis=1))
        out.append(float(np.abs(turn[both]).sum() / (2.0 * np.pi)))
    return np.array(out)
