"""Seams that match and notches: each seam's two sides at one 2D length, marks to join by."""

from __future__ import annotations

import io
import re
from collections import Counter

import numpy as np
import pytest

from flatten_core import FlattenOptions, Mesh, document, errors, flatten, shapes
from flatten_core.cutting.seam_curves import points_on_faces
from flatten_core.cutting.seams import piece_letter, seam_chains, side_edges, stretches
from flatten_core.mesh.geometry import signed_areas
from flatten_core.release.chains import (
    ChainLengths,
    Part,
    SideBends,
    match_chains,
    mismatch,
    side_length,
)
from flatten_core.release.flip_guard import boundary_self_overlaps

LIMIT = 0.05
#: Tighter than the default, so the saddle's seam (2.4e-4 apart unmatched) must be matched.
TIGHT = 1e-4


@pytest.fixture(scope="module")
def saddle() -> Mesh:
    return Mesh.from_arrays(*shapes.saddle(n=12, curvature=0.8))


@pytest.fixture(scope="module")
def loose(saddle):
    return flatten(saddle, FlattenOptions(max_strain=LIMIT, max_pieces=8, seam_tolerance=None))


@pytest.fixture(scope="module")
def matched(saddle):
    return flatten(saddle, FlattenOptions(max_strain=LIMIT, max_pieces=8, seam_tolerance=TIGHT))


def _lengths(result):
    cut = result.cut
    return [cut.side_lengths(j.edges) for j in cut.joins]


def test_piece_letters_run_on_past_z():
    assert [piece_letter(k) for k in (1, 2, 26, 27, 28, 52, 53)] == [
        "A", "B", "Z", "AA", "AB", "AZ", "BA"]


def test_seams_are_listed_with_both_lengths(saddle, loose):
    cut = loose.cut
    assert cut.pieces >= 2 and len(cut.joins) >= 1
    listed = {tuple(sorted(e)) for e in cut.seams.tolist()}
    walked = {tuple(sorted(p)) for j in cut.joins
              for p in zip(j.vertices[:-1].tolist(), j.vertices[1:].tolist(), strict=True)}
    assert walked == listed  # the chains cover every seam edge once
    for j, (a, b) in zip(cut.joins, _lengths(loose), strict=True):
        assert j.pieces[0] < j.pieces[1]
        # both sides run along the seam's 3D chain: the same points on the input, edge
        # for edge (a smooth seam's points inside faces too; join ids are planar ones)
        x3 = points_on_faces(saddle.vertices, saddle.faces, *cut.sources(saddle))
        for side in j.edges:
            np.testing.assert_allclose(x3[side[:, 0]], x3[j.vertices[:-1]], atol=1e-12)
            np.testing.assert_allclose(x3[side[:, 1]], x3[j.vertices[1:]], atol=1e-12)
        # each side's 2D length is the 3D one within the strain limit
        assert abs(a - j.length) <= LIMIT * j.length and abs(b - j.length) <= LIMIT * j.length
    doc = document.document(loose, index_base=1)
    joins = doc["darts"]["joins"]
    assert len(joins) == len(cut.joins)
    for item, j in zip(joins, cut.joins, strict=True):
        assert item["vertices"] == (j.vertices + 1).tolist()
        assert item["labels"] == [piece_letter(p) for p in j.pieces]
        a, b = item["side_lengths"]
        assert item["mismatch"] == pytest.approx(abs(a - b) / (0.5 * (a + b)))
        assert item["within_tolerance"] is None  # not matched


def test_seam_sides_match_within_the_tolerance(saddle, loose, matched):
    before = [mismatch(a, b) for a, b in _lengths(loose)]
    assert max(before) > TIGHT  # so the match had work to do
    after = [mismatch(a, b) for a, b in _lengths(matched)]
    assert max(after) <= TIGHT
    cut = matched.cut
    assert cut.match["rounds"] >= 1 and max(cut.match["after"]) <= TIGHT
    assert matched.metrics.limit_met and matched.metrics.strain_max <= LIMIT
    assert matched.metrics.flipped_faces == 0
    for p in matched.patches:  # each piece still one-to-one
        assert not boundary_self_overlaps(cut.uv, p.loops)
    doc = document.document(matched)
    assert all(j["within_tolerance"] for j in doc["darts"]["joins"])
    assert doc["darts"]["mismatch_max"] <= TIGHT
    assert not any("seam_tolerance" in w for w in matched.warnings)


def test_match_chains_pulls_two_sides_together_within_the_strain_limit():
    # two copies of a flat patch, one laid 3 % larger: their shared outline side differs
    v, f = _grid(8)
    mesh = Mesh.from_arrays(v, f)
    uv = np.array(v[:, :2])
    loops = tuple(mesh.loops)
    side = mesh.boundary_loop[:8]
    edges = np.stack([side[:-1], side[1:]], axis=1)
    parts = [Part(v, f, uv, loops), Part(v, f, 1.03 * uv, loops)]
    assert mismatch(side_length(uv, edges), side_length(1.03 * uv, edges)) > 0.02
    uvs, report = match_chains(parts, [((0, edges), (1, edges))], 0.005, 0.04)
    assert mismatch(side_length(uvs[0], edges), side_length(uvs[1], edges)) <= 0.005
    assert report["rounds"] >= 1 and report["before"][0] > 0.02
    for out in uvs:
        assert np.all(signed_areas(out, f) > 0)
        lengths = np.linalg.norm(out[mesh.edges[:, 0]] - out[mesh.edges[:, 1]], axis=1)
        assert np.abs(lengths / mesh.edge_lengths - 1).max() <= 0.04  # the cap holds


def _grid(n):
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    v = np.c_[x.ravel(), y.ravel(), np.zeros(n * n)]
    ids = np.arange(n * n).reshape(n, n)
    a, b = ids[:-1, :-1].ravel(), ids[:-1, 1:].ravel()
    c, d = ids[1:, 1:].ravel(), ids[1:, :-1].ravel()
    return v, np.r_[np.c_[a, b, c], np.c_[a, c, d]]


def _assert_gradient(term, uv, h=1e-6):
    """``term.gradient(uv)`` against central differences of ``term.energy``."""
    grad = term.gradient(uv)
    for i in range(len(uv)):
        for k in range(2):
            e = np.zeros_like(uv)
            e[i, k] = h
            assert grad[i, k] == pytest.approx(
                (term.energy(uv + e) - term.energy(uv - e)) / (2 * h), rel=1e-5, abs=1e-7)


def test_chain_lengths_gradient_is_the_energy_s():
    rng = np.random.default_rng(3)
    uv = rng.normal(size=(6, 2))
    term = ChainLengths(np.array([[0, 1], [1, 2], [3, 4], [4, 5]]), np.array([0, 0, 1, 1]),
                        np.array([1.0, 2.0]), 7.0)
    _assert_gradient(term, uv)


def test_side_bends_gradient_is_the_energy_s():
    rng = np.random.default_rng(5)
    rest = rng.normal(size=(7, 2))
    term = SideBends(np.array([[0, 1, 2], [1, 2, 3], [4, 5, 6]]), rest, 3.0)
    assert term.energy(rest) == 0.0
    uv = rest + 0.1 * rng.normal(size=rest.shape)
    _assert_gradient(term, uv)
    # a side stretched along itself keeps its turns
    assert term.energy(1.1 * rest) == pytest.approx(0.0, abs=1e-20)


def test_the_matching_keeps_a_side_s_shape_where_its_edges_are_short():
    """A flat patch whose side has every other vertex moved next to its neighbour (short
    edges and thin faces, as a curve crossing near corners leaves them), matched with a
    copy 15 % larger under a 0.05 cap: the sides meet the tolerance and stay straight
    (without the bends held, the larger copy's side bent at its short edges)."""
    n = 9
    v, f = _grid(n)
    step = 1.0 / (n - 1)
    for i in range(1, n - 1, 2):  # the row y = 0 runs over ids 0 ... n - 1
        v[i, 0] = v[i - 1, 0] + 0.03 * step
    mesh = Mesh.from_arrays(v, f)
    side = np.arange(n)
    edges = np.stack([side[:-1], side[1:]], axis=1)
    uv = np.array(v[:, :2])
    parts = [Part(v, f, uv, tuple(mesh.loops)), Part(v, f, 1.15 * uv, tuple(mesh.loops))]
    uvs, _ = match_chains(parts, [((0, edges), (1, edges))], 0.005, 0.05)
    assert mismatch(side_length(uvs[0], edges), side_length(uvs[1], edges)) <= 0.005
    for out in uvs:
        p = out[side]
        a, b = p[1:-1] - p[:-2], p[2:] - p[1:-1]
        turns = np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], (a * b).sum(axis=1))
        assert np.abs(turns).sum() < 0.006


def _on_side(uv, edges, point):
    """The edge of ``edges`` ``point`` lies on, and its parameter there."""
    p, q = uv[edges[:, 0]], uv[edges[:, 1]]
    d = q - p
    t = np.clip(((point - p) * d).sum(axis=1) / (d * d).sum(axis=1), 0, 1)
    gap = np.linalg.norm(p + t[:, None] * d - point, axis=1)
    k = int(np.argmin(gap))
    return k, float(t[k]), float(gap[k])


def test_notches_sit_at_the_same_fractions_of_both_sides(saddle, matched):
    cut = matched.cut
    assert cut.notches
    by_number: dict[int, list] = {}
    for n in cut.notches:
        by_number.setdefault(n.number, []).append(n)
    assert sorted(by_number) == list(range(1, len(by_number) + 1))
    sewn = cut.sewn()
    for number, pair in by_number.items():
        assert len(pair) == 2 and pair[0].seam == pair[1].seam
        pieces, edges, length = sewn[pair[0].seam]
        assert {n.piece for n in pair} == set(pieces)
        assert {n.label for n in pair} == {f"{piece_letter(p)}{number}" for p in pieces}
        fractions, points3 = [], []
        for n in pair:
            side = edges[list(pieces).index(n.piece)]
            k, t, gap = _on_side(cut.uv, side, n.point)
            assert gap <= 1e-9 * length
            steps = np.linalg.norm(cut.uv[side[:, 1]] - cut.uv[side[:, 0]], axis=1)
            fractions.append((steps[:k].sum() + t * steps[k]) / steps.sum())
            a, b = saddle.vertices[cut.source_vertex[side[k]]]
            points3.append(a + t * (b - a))
            assert np.linalg.norm(n.direction) == pytest.approx(1.0)
        # the stretches between notches matched: the same fractions of both 2D sides
        assert fractions[0] == pytest.approx(fractions[1], abs=2 * TIGHT)
        # and mapped back along the seam, the two marks meet at one point of it
        assert np.linalg.norm(points3[0] - points3[1]) <= 1e-9 * length
    # the notch's direction points into its piece: a short step along it is inside
    from shapely.geometry import Point, Polygon

    outlines = {p.number: Polygon(cut.uv[p.loops[0]]) for p in matched.patches}
    for n in cut.notches:
        step = 1e-3 * cut.joins[0].length
        assert outlines[n.piece].contains(Point(*(n.point + step * n.direction)))


def test_stretches_split_a_seam_at_its_notches():
    lengths = np.array([1.0, 3.0, 2.0, 2.0])
    parts = stretches(lengths, 4)  # notches at 2, 4 and 6 of 8
    assert [r.tolist() for r, _ in parts] == [[0, 1], [1], [2], [3]]
    for rows, share in parts:
        assert share @ lengths[rows] == pytest.approx(2.0)
    assert sum(share.sum() for _, share in parts) == pytest.approx(len(lengths))


def test_unmatched_notches_still_meet_on_the_3d_seam(saddle, loose):
    """Without matching the stretches' 2D lengths differ, but each notch pair still
    marks one point of the seam (its 3D fraction on both sides)."""
    cut = loose.cut
    sewn = cut.sewn()
    pairs: dict[int, list] = {}
    for n in cut.notches:
        pairs.setdefault(n.number, []).append(n)
    for pair in pairs.values():
        pieces, edges, length = sewn[pair[0].seam]
        at = []
        for n in pair:
            side = edges[list(pieces).index(n.piece)]
            k, t, _ = _on_side(cut.uv, side, n.point)
            a, b = saddle.vertices[cut.source_vertex[side[k]]]
            at.append(a + t * (b - a))
        assert np.linalg.norm(at[0] - at[1]) <= 1e-9 * length


def test_notch_spacing_sets_the_count_and_zero_turns_them_off(saddle):
    cut = flatten(saddle, FlattenOptions(max_strain=LIMIT, max_pieces=8,
                                         notch_spacing=0)).cut
    assert cut.notches == ()
    seam = cut.joins[0]
    spaced = flatten(saddle, FlattenOptions(max_strain=LIMIT, max_pieces=8,
                                            notch_spacing=seam.length / 6))
    per_seam = Counter(n.seam for n in spaced.cut.notches)
    assert per_seam[0] == 2 * 5  # q = 6 intervals: 5 marks on each side
    assert spaced.options["notch_spacing"] == pytest.approx(seam.length / 6)


def test_seam_chains_split_at_a_third_piece():
    mesh = Mesh.from_arrays(*_grid(7))
    centre = mesh.vertices[mesh.faces].mean(axis=1)
    labels = (centre[:, 0] > 0.5).astype(np.int64) + 2 * (centre[:, 1] > 0.5)
    chains = seam_chains(mesh, labels)
    assert sorted((a, b) for a, b, _ in chains) == [(0, 1), (0, 2), (1, 3), (2, 3)]
    for a, b, path in chains:
        for k in (a, b):  # a side in each of its pieces
            e = side_edges(mesh.faces, mesh.faces, labels, k, path)
            assert np.array_equal(e[:, 0], path[:-1]) and np.array_equal(e[:, 1], path[1:])


def test_dxf_and_svg_carry_the_notches_and_piece_letters(matched):
    import ezdxf

    from flatten_core.export import formats

    cut = matched.cut
    labels = Counter(n.label for n in cut.notches)
    doc = ezdxf.read(io.StringIO(formats.write(matched, "dxf").decode("utf-8")))
    assert "NOTCHES" in doc.layers
    msp = doc.modelspace()
    lines = [e for e in msp if e.dxf.layer == "NOTCHES" and e.dxftype() == "LINE"]
    texts = [e for e in msp if e.dxf.layer == "NOTCHES" and e.dxftype() == "TEXT"]
    assert len(lines) == len(cut.notches)
    assert Counter(t.dxf.text for t in texts) == labels
    starts = np.array([[e.dxf.start.x, e.dxf.start.y] for e in lines])
    assert starts == pytest.approx(np.array([n.point for n in cut.notches]), abs=1e-9)
    tags = {e.plain_text() for e in msp if e.dxf.layer == "LABEL" and e.dxftype() == "MTEXT"}
    assert {piece_letter(p.number) for p in matched.patches} <= tags
    svg = formats.write(matched, "svg").decode("utf-8")
    group = svg[svg.index('id="NOTCHES"'):]
    group = group[:group.index("</g>")]
    assert group.count("<line ") == len(cut.notches)
    assert Counter(re.findall(r">([A-Z]+[0-9]+)</text>", group)) == labels
    assert formats.write(matched, "png")[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("bad", [dict(seam_tolerance=0.0), dict(seam_tolerance=1.0),
                                 dict(seam_tolerance=-0.1), dict(seam_tolerance=True),
                                 dict(seam_tolerance="0.01"), dict(notch_spacing=-1.0),
                                 dict(notch_spacing="many"), dict(notch_spacing=float("nan"))])
def test_seam_options_reject_bad_values(bad):
    with pytest.raises(errors.InvalidOption) as info:
        FlattenOptions(max_strain=0.1, **bad)
    assert info.value.details["option"] == next(iter(bad))
