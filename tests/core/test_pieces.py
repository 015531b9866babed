"""max_pieces: a patch cut into pieces (splices) where one piece cannot meet max_strain."""

from __future__ import annotations

import io

import numpy as np
import pytest

from flatten_core import FlattenOptions, Mesh, errors, flatten, shapes
from flatten_core.cutting.pieces import (
    DARTS_FIRST,
    _graph,
    _split_ring,
    _through,
    halve,
    merge_pieces,
    pieces_until,
    seam_edges,
    split_mesh,
    submesh,
)
from flatten_core.cutting.seam_curves import points_on_faces
from flatten_core.export.dxf import write_dxf
from flatten_core.mesh.geometry import signed_areas
from flatten_core.mesh.topology import face_neighbours
from flatten_core.release.flip_guard import boundary_self_overlaps
from tests.conftest import flattened, shape_mesh

LIMIT = 0.05


@pytest.fixture(scope="module")
def saddle() -> Mesh:
    """A saddle whose one-piece pattern strains past 5 %: its excess angle is what a
    dart cannot release."""
    return shape_mesh("saddle")


@pytest.fixture(scope="module")
def pieces(saddle):
    return flattened("saddle", FlattenOptions(max_strain=LIMIT, max_pieces=8))


def test_one_piece_fails_the_limit(saddle):
    r = flatten(saddle, FlattenOptions(max_strain=LIMIT))
    assert not r.metrics.limit_met and r.metrics.strain_max > LIMIT


def test_pieces_meet_the_limit_one_to_one(saddle, pieces):
    r, cut = pieces, pieces.cut
    assert r.metrics.limit_met and cut.stop == "limit_met"
    assert 2 <= cut.pieces <= 8 and len(r.patches) == cut.pieces
    # strain measured independently: each planar vertex's 3D point rebuilt from its input
    # face and barycentric weights (a point a smooth seam added lies inside a face)
    faces, uv = cut.mesh.faces, cut.uv
    x3 = points_on_faces(saddle.vertices, saddle.faces, *cut.sources(saddle))
    own = cut.source_vertex >= 0
    np.testing.assert_allclose(x3[own], saddle.vertices[cut.source_vertex[own]], atol=1e-12)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    l3 = np.linalg.norm(x3[e[:, 0]] - x3[e[:, 1]], axis=1)
    l2 = np.linalg.norm(uv[e[:, 0]] - uv[e[:, 1]], axis=1)
    assert (np.abs(l2 - l3) / l3).max() <= LIMIT
    assert (signed_areas(uv, faces) > 0).all()
    # each piece a disk of its own, lying nowhere on itself or on another
    rows = np.sort(np.concatenate([p.faces for p in r.patches]))
    assert np.array_equal(rows, np.arange(len(faces)))  # the cut's faces, split ones too
    for p in r.patches:
        assert len(p.loops) == 1
        assert not boundary_self_overlaps(uv, p.loops)
    assert np.array_equal(r.uv, uv[:saddle.n_vertices])


@pytest.fixture(scope="module")
def along_edges(saddle):
    """The same pieces with their seams left along the mesh edges the cuts followed."""
    return flatten(saddle, FlattenOptions(max_strain=LIMIT, max_pieces=8), smooth_seams=False)


def test_seams_lie_on_two_pieces(saddle, along_edges):
    pieces = along_edges
    cut = pieces.cut
    assert len(cut.seams) and cut.seam_length > 0
    edges = {tuple(e) for e in saddle.edges.tolist()}
    piece_of = np.zeros(saddle.n_faces, dtype=np.int64)
    for k, p in enumerate(pieces.patches):
        piece_of[p.faces] = k
    for a, b in cut.seams.tolist():
        assert (a, b) in edges
        both = np.flatnonzero((saddle.faces == a).any(axis=1) & (saddle.faces == b).any(axis=1))
        assert len(set(piece_of[both].tolist())) == 2
    summary = cut.summary()
    assert summary["pieces"] == cut.pieces and summary["seams"] == cut.seams.tolist()


def test_pieces_export_as_patches(pieces):
    import ezdxf

    doc = ezdxf.read(io.StringIO(write_dxf(pieces).decode("utf-8")))
    outlines = [e for e in doc.modelspace() if e.dxf.layer == "OUTLINE"]
    assert len(outlines) == pieces.cut.pieces
    for line, p in zip(outlines, pieces.patches, strict=True):
        assert len(line) == len(p.loops[0])


def test_split_mesh_gives_each_piece_its_own_vertices(saddle):
    labels = halve(saddle, np.arange(saddle.n_vertices, dtype=float), LIMIT)
    assert labels is not None and labels.max() >= 1
    faces, source = split_mesh(saddle, labels)
    assert np.array_equal(source[faces], saddle.faces)  # row for row, the same corners
    assert np.array_equal(source[:saddle.n_vertices], np.arange(saddle.n_vertices))
    for a in range(labels.max() + 1):
        for b in range(a):
            assert not np.intersect1d(faces[labels == a], faces[labels == b]).size
    seams = seam_edges(saddle, labels)
    on_seam = np.unique(seams)
    copies = len(source) - saddle.n_vertices
    assert copies >= len(on_seam)  # every seam vertex has a copy in its other piece
    split = Mesh.from_arrays(saddle.vertices[source], faces)
    assert split.n_patches == labels.max() + 1
    for k in range(labels.max() + 1):
        piece, _ = submesh(saddle, np.flatnonzero(labels == k))
        assert len(piece.loops) == 1


def test_a_patch_too_small_to_cut_across_is_cut_only_through_a_strained_vertex():
    fan = _saddle_fan()
    assert halve(fan, np.zeros(fan.n_vertices), LIMIT) is None
    worst = np.zeros(fan.n_vertices)
    worst[0] = 2 * LIMIT
    assert np.bincount(halve(fan, worst, LIMIT)).tolist() == [3, 3]


@pytest.mark.parametrize("bad", [0, 257, True, 2.5, "auto"])
def test_max_pieces_rejects_bad_values(bad):
    with pytest.raises(errors.InvalidOption, match="max_pieces"):
        FlattenOptions(max_strain=0.1, max_pieces=bad)


def test_max_pieces_needs_max_strain():
    with pytest.raises(errors.InvalidOption, match="needs max_strain"):
        FlattenOptions(max_pieces=4)


def test_each_patch_of_several_is_cut_into_its_own_pieces(saddle):
    v, f = saddle.vertices, saddle.faces
    two = Mesh.from_arrays(np.concatenate([v, v + [5.0, 0.0, 0.0]]),
                           np.concatenate([f, f + len(v)]))
    r = flatten(two, FlattenOptions(max_strain=LIMIT, max_pieces=8))
    assert r.metrics.limit_met and len(r.patches) == 2
    cut = r.cut
    assert cut.pieces >= 4 and len(cut.seams)
    halves = cut.seams >= len(v)
    assert (halves.all(axis=1) | ~halves.any(axis=1)).all()  # no seam joins the two
    assert halves.all(axis=1).any() and (~halves).all(axis=1).any()


def test_a_few_darts_come_before_pieces():
    """A cap that a dart or two brings within the limit stays one piece."""
    cap = Mesh.from_arrays(*shapes.sphere_cap(n=16, half_angle=1.0))
    r = flatten(cap, FlattenOptions(max_strain=LIMIT, darts="auto", max_pieces=8))
    assert r.metrics.limit_met and r.patches is None
    assert 1 <= len(r.cut.darts) <= DARTS_FIRST and r.cut.pieces == 1


def test_a_cut_along_a_finger_runs_over_its_tip():
    """A tube closed by a cap, open at one end (a finger): a cut across it is a ring,
    which would leave the rest a hole; the cut along it runs from the open end over the
    most curved vertex (the cap's apex) and back, into two disks."""
    n_around, n_along = 16, 10
    t = np.linspace(0.0, 2.0 * np.pi, n_around, endpoint=False)
    rings = [np.c_[np.cos(t), np.sin(t), np.full(n_around, z)]
             for z in np.linspace(0.0, 3.0, n_along)]
    rings += [np.c_[r * np.cos(t), r * np.sin(t), np.full(n_around, 3.0 + h)]
              for r, h in ((0.8, 0.6), (0.45, 0.9))]
    v = np.concatenate(rings + [[[0.0, 0.0, 3.98]]])
    faces = []
    for k in range(len(rings) - 1):
        a, b = k * n_around, (k + 1) * n_around
        for i in range(n_around):
            j = (i + 1) % n_around
            faces += [[a + i, a + j, b + j], [a + i, b + j, b + i]]
    top, last = len(v) - 1, (len(rings) - 1) * n_around
    faces += [[last + i, last + (i + 1) % n_around, top] for i in range(n_around)]
    finger = Mesh.from_arrays(v, np.array(faces))
    assert len(finger.loops) == 1
    labels = _through(finger, _graph(finger), face_neighbours(finger.faces),
                      np.ones(finger.n_vertices), LIMIT)
    assert labels is not None and labels.max() == 1
    for k in range(2):
        piece, ids = submesh(finger, np.flatnonzero(labels == k))
        assert len(piece.loops) == 1
        assert top in ids and (finger.vertices[ids, 2] < 0.5).any()  # tip to open end


def test_the_pieces_label_says_each_was_released(pieces):
    from flatten_core.export.pattern import made_by

    assert made_by(pieces)[0] == "release metric per patch"


def test_a_band_between_two_loops_is_opened_into_two_disks():
    """What a ring cut leaves with a hole (here a tube: two loops) is cut
    between its loops twice, on opposite sides, into two disks of about half each."""
    n_around, n_along = 24, 8
    t = np.linspace(0.0, 2.0 * np.pi, n_around, endpoint=False)
    v = np.concatenate([np.c_[np.cos(t), np.sin(t), np.full(n_around, z)]
                        for z in np.linspace(0.0, 2.0, n_along)])
    faces = [[k * n_around + i, k * n_around + (i + 1) % n_around,
              (k + 1) * n_around + (i + 1) % n_around] for k in range(n_along - 1)
             for i in range(n_around)]
    faces += [[k * n_around + i, (k + 1) * n_around + (i + 1) % n_around,
               (k + 1) * n_around + i] for k in range(n_along - 1) for i in range(n_around)]
    band = Mesh.from_arrays(v, np.array(faces))
    assert len(band.loops) == 2
    labels = _split_ring(band)
    assert labels is not None and set(labels.tolist()) == {0, 1}
    for k in range(2):
        piece, _ = submesh(band, np.flatnonzero(labels == k))
        assert len(piece.loops) == 1
    assert 0.3 < labels.mean() < 0.7


def test_no_darts_first_where_one_piece_is_far_past_the_limit(saddle, monkeypatch):
    """A few darts lower the strain a few fold at most: a patch whose one-piece strain is
    more than DARTS_FIRST_REACH times the limit is cut into pieces without them."""
    from flatten_core import pipeline
    from flatten_core.cutting.pieces import DARTS_FIRST_REACH

    limit = 0.02
    one = flatten(saddle, FlattenOptions(max_strain=limit))
    assert one.metrics.strain_max > DARTS_FIRST_REACH * limit
    darted = []
    real = pipeline._flatten_with_darts
    monkeypatch.setattr(pipeline, "_flatten_with_darts",
                        lambda mesh, *a, **k: darted.append(mesh) or real(mesh, *a, **k))
    r = flatten(saddle, FlattenOptions(max_strain=limit, darts=2, max_pieces=4))
    assert r.cut.pieces > 1
    assert all(m is not saddle for m in darted)  # only pieces were darted


def test_pieces_that_meet_the_limit_together_are_joined_again():
    """A gentle patch cut in four: each pair that meets the limit as one is joined, until
    the one piece it needs is left; the saddle's pieces, which cannot, stay apart."""
    mesh = Mesh.from_arrays(*shapes.height_field(n=12))

    def flatten_piece(m, limit=LIMIT):
        return flatten(m, FlattenOptions(max_strain=limit))

    tiny = 1e-6  # no piece meets it: four cuts
    labels, _, _ = pieces_until(mesh, flatten_piece(mesh, tiny),
                                lambda m: flatten_piece(m, tiny), tiny, 4)
    rows = [np.flatnonzero(labels == k) for k in range(4)]

    results = [flatten_piece(submesh(mesh, own)[0]) for own in rows]
    assert all(r.metrics.limit_met for r in results)
    joined, patterns = merge_pieces(mesh, rows, results, flatten_piece)
    assert len(joined) == 1 and np.array_equal(joined[0], np.arange(mesh.n_faces))
    assert patterns[0].metrics.limit_met and patterns[0].mesh.n_faces == mesh.n_faces


def test_pieces_are_joined_only_within_the_limit(saddle):
    """The saddle in eight pieces flattened against a tighter limit than they were cut
    for: a join is kept only where the union's pattern meets it, the rows still
    partition the faces."""
    labels, _, _ = pieces_until(
        saddle, flatten(saddle, FlattenOptions(max_strain=1e-6)),
        lambda m: flatten(m, FlattenOptions(max_strain=1e-6)), 1e-6, 8)
    rows = [np.flatnonzero(labels == k) for k in range(int(labels.max()) + 1)]
    results = [flatten(submesh(saddle, own)[0], FlattenOptions(max_strain=LIMIT))
               for own in rows]
    kept, patterns = merge_pieces(
        saddle, rows, results, lambda m: flatten(m, FlattenOptions(max_strain=LIMIT)))
    assert 1 < len(kept) < len(rows)  # some joined, not all: the whole fails LIMIT
    assert all(p.metrics.limit_met for p in patterns)
    assert np.array_equal(np.sort(np.concatenate(kept)), np.arange(saddle.n_faces))
    assert [p.mesh.n_faces for p in patterns] == [len(k) for k in kept]


def test_progress_is_the_share_of_faces_in_pieces_that_meet_the_limit(saddle):
    seen = []
    r = flatten(saddle, FlattenOptions(max_strain=LIMIT, max_pieces=8),
                progress=lambda stage, share: seen.append((stage, share)))
    shares = [s for stage, s in seen if stage == "pieces"]
    assert r.metrics.limit_met and shares[-1] == 1.0
    assert len(shares) >= r.cut.pieces - 1 and shares == sorted(shares)
    assert 0.0 < shares[0] < 1.0  # the first cut leaves some piece past the limit


def test_a_fan_about_a_saddle_is_cut_through_its_vertex():
    """Six faces about one vertex with 4 rad of excess angle (the ring zigzags): no dart
    can release it and the fan is too small for a cut across, so it is cut along, through
    that vertex, into two halves of three faces that lie flat."""
    fan = _saddle_fan()
    assert not flatten(fan, FlattenOptions(max_strain=LIMIT)).metrics.limit_met
    r = flatten(fan, FlattenOptions(max_strain=LIMIT, max_pieces=4))
    assert r.metrics.limit_met and r.cut.pieces == 2
    assert sorted(len(p.faces) for p in r.patches) == [3, 3]
    assert (r.cut.seams == 0).any(axis=1).all()  # every seam edge runs from the vertex


def _saddle_fan() -> Mesh:
    """Six faces about vertex 0, their ring zigzagging up and down: 4.2 rad of excess."""
    angle = np.linspace(0, 2 * np.pi, 6, endpoint=False)
    ring = np.c_[np.cos(angle), np.sin(angle), 0.9 * np.cos(3 * angle)]
    return Mesh.from_arrays(np.vstack([[0.0, 0.0, 0.0], ring]),
                            np.array([[0, 1 + i, 1 + (i + 1) % 6] for i in range(6)]))
