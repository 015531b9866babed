"""Seams that match: the two sides of a seam (or of a dart) pulled to one planar length.

Two pieces released one by one lay their shared seam at two 2D lengths; sewn, the longer
side puckers. :func:`match_chains` makes the lengths equal inside the release: it
polishes each piece's map again (:func:`.metric.polish`, the flip guard, the scaffold
that keeps it one-to-one and a strain cap at the limit all kept) with one more term,
:class:`ChainLengths`, ``w sum_i ((L_i - T_i) / T_i)^2`` over the piece's seam sides
``L_i``, each ``T_i`` the mean of its seam's two sides, and :class:`SideBends` holding
each side's shape (without it the polish lengthens a side by bending it where short
edges turn at no cost to the strain cap). A piece's sides are independent
of the other pieces' once the targets are fixed, so each piece is polished on its own;
the targets are refreshed and the weight ``w`` grown until every seam's sides differ by
at most the tolerance (or the rounds run out: the caller reports the seams that do not).
The stretches of a seam between its notches are matched alike, so that the notches,
placed at the same points of the 3D seam, also sit at the same fractions of both sides.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .budget import Budget
from .local_global import SpringRelease
from .metric import BARRIER_RATIO, LIMIT_BARRIER_RATIO, MetricRelease, polish, worst_strain
from .scaffold import Scaffold

__all__ = ["ChainLengths", "SideBends", "Part", "Side", "side_length", "mismatch",
           "match_chains", "MATCH_WEIGHTS", "MATCH_ITERATIONS", "MATCH_TOLERANCE",
           "MATCH_BEND"]

#: The penalty weights ``w`` tried in turn (each round refreshes the targets): a seam
#: within a few per cent needs a weight near E_C's scale, the last tenths far more.
MATCH_WEIGHTS: tuple[float, ...] = (1.0, 10.0, 100.0, 1e3, 1e4, 1e5)
#: Polish iterations per piece and round at most.
MATCH_ITERATIONS = 200
#: Relative decrease of the objective over the polish's window that ends a round.
MATCH_TOLERANCE = 1e-7
#: Smoothing of the polish (the release's fine stage: the map is already released).
MATCH_SMOOTHING = (1e-3,)
#: :class:`SideBends`' weight over the length penalty's: the sides keep their shape, so
#: a side is lengthened or shortened by its edges' strains, not by bending it where a
#: split face's short edges turn at no cost to the strain cap (docs/darts.md).
MATCH_BEND = 0.02
#: A round aims each side at the middle, but counts the seam matched only when its
#: sides are within this share of the tolerance (so round-off keeps it inside).
TOLERANCE_MARGIN = 0.8


@dataclass(frozen=True)
class Part:
    """One piece's map, as :func:`match_chains` polishes it.

    Attributes
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    uv : (n, 2) float64
        Its one-to-one planar map, input units.
    loops : tuple of (b_i,) int64
        Its outline, then its holes (the scaffold keeps them apart).
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    loops: tuple[np.ndarray, ...]


#: One side of a seam, or of a stretch of one: ``(part index, (k, 2) int64 edges of that
#: part's vertex ids)``, or with a third item, ``(k,)`` float64 the share of each edge's
#: length that counts (a stretch between two notches starts and ends inside edges).
Side = tuple


def side_length(uv: np.ndarray, edges: np.ndarray, shares: np.ndarray | None = None,
                ) -> float:
    """Planar length of a seam side: the sum of ``|uv[a] - uv[b]|`` over ``edges (k, 2)``,
    each times its ``shares`` (k,) entry when given."""
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    lengths = np.linalg.norm(uv[edges[:, 0]] - uv[edges[:, 1]], axis=1)
    return float(lengths.sum() if shares is None else lengths @ np.asarray(shares))


def mismatch(a: float, b: float) -> float:
    """``|a - b|`` over the mean of the two lengths (0 when both are 0)."""
    mean = 0.5 * (a + b)
    return abs(a - b) / mean if mean > 0 else 0.0


class ChainLengths:
    """``w sum_i ((L_i - T_i) / T_i)^2``: chains of edges pulled to target planar lengths.

    Parameters
    ----------
    edges : (k, 2) int64
        Every chain's edges, vertex ids of the map.
    chain : (k,) int64
        Each edge's chain, 0 ... c - 1.
    targets : (c,) float64
        Each chain's target length ``T_i``, input units (> 0).
    weight : float
        ``w``.
    shares : (k,) float64, optional
        The share of each edge's length its chain counts (default all of it).
    """

    def __init__(self, edges: np.ndarray, chain: np.ndarray, targets: np.ndarray,
                 weight: float, shares: np.ndarray | None = None) -> None:
        self.edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
        self.chain = np.asarray(chain, dtype=np.int64)
        self.targets = np.asarray(targets, dtype=np.float64)
        self.weight = float(weight)
        self.shares = (np.ones(len(self.edges)) if shares is None
                       else np.asarray(shares, dtype=np.float64))

    def lengths(self, uv: np.ndarray) -> np.ndarray:
        """(c,) each chain's planar length in ``uv (n, 2)``."""
        d = uv[self.edges[:, 0]] - uv[self.edges[:, 1]]
        return np.bincount(self.chain, self.shares * np.linalg.norm(d, axis=1),
                           len(self.targets))

    def energy(self, uv: np.ndarray) -> float:
        """The penalty at ``uv (n, 2)``."""
        r = (self.lengths(uv) - self.targets) / self.targets
        return self.weight * float(r @ r)

    def gradient(self, uv: np.ndarray) -> np.ndarray:
        """(n, 2) its gradient at ``uv``."""
        d = uv[self.edges[:, 0]] - uv[self.edges[:, 1]]
        norm = np.linalg.norm(d, axis=1)
        total = np.bincount(self.chain, self.shares * norm, len(self.targets))
        scale = 2.0 * self.weight * (total - self.targets) / self.targets ** 2
        unit = d * (self.shares / np.maximum(norm, np.finfo(float).tiny)
                    * scale[self.chain])[:, None]
        grad = np.zeros_like(uv)
        np.add.at(grad, self.edges[:, 0], unit)
        np.add.at(grad, self.edges[:, 1], -unit)
        return grad


class SideBends:
    """``w sum_v (theta_v - theta0_v)^2`` over the seam sides' inner vertices: each one's
    turn ``theta_v`` (radians, signed) between its two side edges held to its turn
    ``theta0_v`` in the map the matching starts from. Only the bends: a side stretched or
    shrunk along itself keeps its turns.

    Parameters
    ----------
    triples : (t, 3) int64
        ``(u, v, w)``: each inner vertex ``v`` of a side and its neighbours along it.
    uv : (n, 2) float64
        The map the turns are held to.
    weight : float
        ``w``.
    """

    def __init__(self, triples: np.ndarray, uv: np.ndarray, weight: float) -> None:
        self.triples = np.asarray(triples, dtype=np.int64).reshape(-1, 3)
        self.rest = self._turns(uv)
        self.weight = float(weight)

    def _turns(self, uv: np.ndarray) -> np.ndarray:
        u, v, w = self.triples.T
        a, b = uv[v] - uv[u], uv[w] - uv[v]
        return np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], (a * b).sum(axis=1))

    def _change(self, uv: np.ndarray) -> np.ndarray:
        d = self._turns(uv) - self.rest
        return (d + np.pi) % (2.0 * np.pi) - np.pi

    def energy(self, uv: np.ndarray) -> float:
        """The penalty at ``uv (n, 2)``."""
        d = self._change(uv)
        return self.weight * float(d @ d)

    def gradient(self, uv: np.ndarray) -> np.ndarray:
        """(n, 2) its gradient at ``uv``."""
        u, v, w = self.triples.T
        a, b = uv[v] - uv[u], uv[w] - uv[v]
        tiny = np.finfo(float).tiny
        # d(angle of x)/dx = (-x_y, x_x) / |x|^2; the turn is angle(b) - angle(a)
        da = np.c_[-a[:, 1], a[:, 0]] / np.maximum((a * a).sum(axis=1), tiny)[:, None]
        db = np.c_[-b[:, 1], b[:, 0]] / np.maximum((b * b).sum(axis=1), tiny)[:, None]
        c = (2.0 * self.weight * self._change(uv))[:, None]
        grad = np.zeros_like(uv)
        np.add.at(grad, u, c * da)
        np.add.at(grad, v, -c * (da + db))
        np.add.at(grad, w, c * db)
        return grad


def side_triples(edges: np.ndarray) -> np.ndarray:
    """(t, 3) int64 ``(u, v, w)`` for each two consecutive edges of a side ``edges (k, 2)``
    (in order along it, either way round) that share a vertex ``v``."""
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    a, b = e[:-1], e[1:]
    v = np.where((a[:, 1] == b[:, 0]) | (a[:, 1] == b[:, 1]), a[:, 1],
                 np.where((a[:, 0] == b[:, 0]) | (a[:, 0] == b[:, 1]), a[:, 0], -1))
    keep = v >= 0
    u = np.where(a[:, 0] == v, a[:, 1], a[:, 0])
    w = np.where(b[:, 0] == v, b[:, 1], b[:, 0])
    return np.stack([u, v, w], axis=1)[keep]


def match_chains(parts: Sequence[Part], pairs: Sequence[tuple[Side, Side]],
                 tolerance: float, max_strain: float | None,
                 scales: Sequence[float | None] | None = None,
                 ) -> tuple[list[np.ndarray], dict]:
    """Polish the ``parts`` until each pair of sides has one planar length.

    Parameters
    ----------
    parts : sequence of Part
    pairs : sequence of (Side, Side)
        The two sides of each seam or dart (a dart's both in one part), or of a stretch
        of one (between two notches).
    tolerance : float
        The largest relative difference ``|L_a - L_b| / scale`` a pair may keep.
    max_strain : float, optional
        The strain limit: a part that meets it keeps it (the polish's cap, which no step
        crosses); a part past it (or without a limit) keeps its own worst strain.
    scales : sequence of float or None, optional
        Each pair's ``scale``: None (the default) the mean of its two lengths; a stretch
        of a seam is measured against the whole seam's length.

    Returns
    -------
    uvs : list of (n_p, 2) float64
        Each part's map (the input's own array where it was not polished).
    report : dict
        ``before`` and ``after`` (the mismatch of each pair with no scale given: the
        whole seams and darts), ``rounds``, ``weight`` (the last used; 0 when nothing
        needed a polish), ``iterations`` (all polishes together).
    """
    uvs = [np.asarray(p.uv, dtype=np.float64) for p in parts]
    sides = [tuple((s[0], np.asarray(s[1], dtype=np.int64).reshape(-1, 2),
                    s[2] if len(s) > 2 else None) for s in pair) for pair in pairs]
    scales = [None] * len(sides) if scales is None else list(scales)
    whole = np.array([x is None for x in scales], dtype=bool)

    def lengths() -> np.ndarray:
        return np.array([[side_length(uvs[k], e, w) for k, e, w in pair] for pair in sides]
                        ).reshape(-1, 2)

    def mismatches(ls: np.ndarray) -> np.ndarray:
        return np.array([mismatch(a, b) if x is None else abs(a - b) / x
                         for (a, b), x in zip(ls, scales, strict=True)])

    now = lengths()
    before = mismatches(now)
    objectives: dict[int, MetricRelease] = {}
    bends: dict[int, np.ndarray] = {}  # each part's sides' inner vertices
    rest: dict[int, np.ndarray] = {}  # ... and the map they keep their bends of
    rounds = iterations = 0
    weight = 0.0
    for weight in MATCH_WEIGHTS:
        failing = mismatches(now) > TOLERANCE_MARGIN * tolerance
        if not failing.any():
            break
        rounds += 1
        targets = now.mean(axis=1)
        touched = sorted({side[0] for i in np.flatnonzero(failing) for side in sides[i]})
        for k in touched:
            edges, chain, aims, shares = [], [], [], []
            for i, pair in enumerate(sides):
                for part, e, w in pair:
                    if part == k and targets[i] > 0:
                        edges.append(e)
                        shares.append(np.ones(len(e)) if w is None else w)
                        chain.append(np.full(len(e), len(aims)))
                        aims.append(targets[i])
            objective = objectives.get(k)
            if objective is None:
                objective = objectives[k] = _objective(parts[k], uvs[k], max_strain)
                # the sides' shape as the matching found them (every side of the part)
                triples = [side_triples(e) for i, pair in enumerate(sides)
                           for part, e, _ in pair if part == k and whole[i]]
                bends[k] = np.unique(np.concatenate(triples), axis=0) if triples else (
                    np.zeros((0, 3), dtype=np.int64))
                rest[k] = uvs[k]
            objective.terms = (ChainLengths(np.concatenate(edges), np.concatenate(chain),
                                            np.array(aims), weight,
                                            np.concatenate(shares)),
                               SideBends(bends[k], rest[k], MATCH_BEND * weight))
            uvs[k], info = polish(objective, uvs[k], Budget(MATCH_ITERATIONS), MATCH_TOLERANCE,
                                  keep="last", smoothing=MATCH_SMOOTHING)
            objective.terms = ()
            iterations += info["iterations"]
        now = lengths()
    return uvs, {"before": before[whole].tolist(), "after": mismatches(now)[whole].tolist(),
                 "rounds": rounds, "weight": weight if rounds else 0.0,
                 "iterations": iterations}


def _objective(part: Part, uv: np.ndarray, max_strain: float | None) -> MetricRelease:
    """The part's smoothed E_S + E_C with its scaffold and strain cap: the limit when its
    map meets it, else its own worst strain (so no edge gets worse than it was)."""
    objective = MetricRelease(part.vertices, part.faces,
                              spring=SpringRelease(part.vertices, part.faces),
                              barrier_ratio=(BARRIER_RATIO if max_strain is None
                                             else LIMIT_BARRIER_RATIO))
    objective.scaffold = Scaffold(tuple(part.loops), len(part.vertices))
    worst = worst_strain(objective, uv)
    cap = max_strain if max_strain is not None and worst <= max_strain else worst
    objective.max_strain = float(cap) + 1e-12 if cap == worst else float(cap)
    return objective
