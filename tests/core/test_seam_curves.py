"""Smooth seams: faces split along a field's zero set, and pieces whose outlines are curves."""

from __future__ import annotations

import numpy as np
import pytest

from flatten_core import FlattenOptions, Mesh, flatten, shapes
from flatten_core.cutting.seam_curves import SNAP, Refined, points_on_faces, split_along
from flatten_core.cutting.seams import outline_turning, pieces_turning
from flatten_core.document import document
from flatten_core.mesh.geometry import triangle_areas

LIMIT = 0.10


@pytest.fixture(scope="module")
def hemisphere() -> Mesh:
    return Mesh.from_arrays(*shapes.sphere_cap(n=24, half_angle=np.pi / 2))


@pytest.fixture(scope="module")
def smooth(hemisphere):
    return flatten(hemisphere, FlattenOptions(max_strain=LIMIT, max_pieces=8))


@pytest.fixture(scope="module")
def along_edges(hemisphere):
    return flatten(hemisphere, FlattenOptions(max_strain=LIMIT, max_pieces=8),
                   smooth_seams=False)


def _areas(vertices, faces):
    return triangle_areas(vertices, faces)


def _normals(vertices, faces):
    p = vertices[faces]
    return np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])


def test_outline_turning_is_one_for_a_convex_outline_and_more_for_a_zigzag():
    angle = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    circle = np.c_[np.cos(angle), np.sin(angle)]
    assert outline_turning(circle, np.arange(40)) == pytest.approx(1.0)
    # a square whose sides are staircases of 8 steps each: right-angle turns all along
    steps = [(0.0, 0.0)]
    for _ in range(8):
        x, y = steps[-1]
        steps += [(x + 1.0, y), (x + 1.0, y + 1.0)]
    stair = np.array(steps[:-1] + [(8.0, 8.0), (0.0, 8.0)])
    assert outline_turning(stair, np.arange(len(stair))) > 4.0


def test_split_faces_conserve_area_and_orientation(hemisphere):
    v, f = hemisphere.vertices, hemisphere.faces
    phi = v[:, 0] + 0.3 * v[:, 1] - 0.1  # a plane's trace: crosses many faces
    split = split_along(v, f, phi)
    points = split.vertices(v)
    assert len(split.t) > 10 and len(split.faces) > len(f)
    assert np.all((split.t >= SNAP) & (split.t <= 1.0 - SNAP))
    parts = _areas(points, split.faces)
    whole = _areas(v, f)
    np.testing.assert_allclose(np.bincount(split.parent, parts, len(f)), whole, rtol=1e-10)
    assert np.all(parts > 0)
    # every part turns as the face it lies in
    assert np.all((_normals(points, split.faces) * _normals(v, f)[split.parent]).sum(1) > 0)
    # a crossing moved onto a corner only where it lay within SNAP of it
    moved = split.field != phi
    assert moved.any() and np.all(split.field[moved] == 0.0)
    # each part is on one side: the field's sign at its corners agrees with ``side``
    value = np.r_[split.field, np.zeros(len(split.t))][split.faces]
    positive = np.where(value > 0, 1, np.where(value < 0, 0, -1))
    ok = (positive == split.side[:, None]) | (positive == -1)
    assert ok.all() and (positive >= 0).any(axis=1).all()
    # the new vertices lie on the field's zero set
    field = split.field
    interp = (1 - split.t) * field[split.ends[:, 0]] + split.t * field[split.ends[:, 1]]
    np.testing.assert_allclose(interp, 0.0, atol=1e-12)


def test_a_fixed_edge_gets_no_vertex(hemisphere):
    v, f = hemisphere.vertices, hemisphere.faces
    phi = v[:, 0] - 0.05
    free = split_along(v, f, phi)
    held = free.ends[:3]
    split = split_along(v, f, phi, fixed=held)
    keys = {tuple(sorted(e)) for e in split.ends.tolist()}
    assert not keys & {tuple(sorted(e)) for e in held.tolist()}


def test_a_refined_patch_places_its_new_vertices_on_input_faces(hemisphere):
    """Two splits in turn (the second across the first's parts): each vertex's input
    face and weights give its 3D point, and each face lies in its input face."""
    refined = Refined.of(hemisphere)
    rows = np.arange(hemisphere.n_faces)
    ids = np.arange(hemisphere.n_vertices)
    v = hemisphere.vertices
    refined = refined.with_piece_split(rows, ids, split_along(v, hemisphere.faces,
                                                              v[:, 0] - 0.05),
                                       hemisphere.faces)
    mesh = refined.mesh
    rows = np.arange(mesh.n_faces)
    ids = np.arange(mesh.n_vertices)
    refined = refined.with_piece_split(
        rows, ids, split_along(mesh.vertices, mesh.faces, mesh.vertices[:, 1] + 0.02),
        hemisphere.faces)
    mesh = refined.mesh
    assert refined.n_added > 0
    np.testing.assert_allclose(points_on_faces(v, hemisphere.faces, refined.source_face,
                                               refined.barycentric), mesh.vertices,
                               atol=1e-12)
    np.testing.assert_allclose(refined.barycentric.sum(axis=1), 1.0)
    np.testing.assert_array_equal(mesh.vertices[:hemisphere.n_vertices], v)
    area = np.bincount(refined.face_source, mesh.face_areas, hemisphere.n_faces)
    np.testing.assert_allclose(area, hemisphere.face_areas, rtol=1e-10)


def test_smooth_seams_give_pieces_whose_outlines_turn_little(smooth, along_edges):
    """The hemisphere in gores: along the edges each gore's outline zigzags; with the
    seams through the faces each turns at most 2.5 times over 2 pi, as many pieces, the
    seams no longer."""
    assert smooth.metrics.limit_met and smooth.metrics.flipped_faces == 0
    assert smooth.cut.pieces == along_edges.cut.pieces > 1
    turning = pieces_turning(smooth)
    assert turning.mean() <= 2.5 and turning.max() <= 3.0
    assert pieces_turning(along_edges).mean() > 2 * turning.mean()
    assert smooth.cut.seam_length <= along_edges.cut.seam_length
    assert smooth.cut.mesh.n_faces > smooth.mesh.n_faces  # faces were split


def test_smooth_seams_match_and_are_notched_on_both_sides(smooth):
    joins = smooth.cut.seams_summary()
    assert joins and all(j["within_tolerance"] for j in joins)
    assert max(j["mismatch"] for j in joins) <= smooth.options["seam_tolerance"]
    by_number: dict[int, list[int]] = {}
    for n in smooth.cut.notches:
        by_number.setdefault(n.number, []).append(n.piece)
    assert by_number
    for number, pieces in by_number.items():
        seam = smooth.cut.joins[next(n.seam for n in smooth.cut.notches
                                     if n.number == number)]
        assert sorted(pieces) == sorted(seam.pieces), number


def test_the_document_places_every_planar_vertex_on_an_input_face(smooth):
    doc = document(smooth, index_base=1)
    planar = doc["planar_mesh"]
    source = np.asarray(planar["source_vertex"])
    face = np.asarray(planar["source_face"]) - 1
    weights = np.asarray(planar["source_barycentric"])
    mesh = smooth.mesh
    points = points_on_faces(mesh.vertices, mesh.faces, face, weights)
    np.testing.assert_allclose(points, smooth.cut.mesh.vertices, atol=1e-12)
    new = source == -1
    assert new.any() and (source[:mesh.n_vertices] == np.arange(mesh.n_vertices) + 1).all()
    np.testing.assert_allclose(mesh.vertices[source[~new] - 1], points[~new], atol=1e-12)
    # the pieces' faces are rows of the planar faces, all of them once
    rows = np.sort(np.concatenate([p["faces"] for p in doc["patches"]]))
    np.testing.assert_array_equal(rows, np.arange(len(planar["faces"])))


def test_every_format_writes_a_pattern_with_smooth_seams(smooth):
    """The split faces and added points go through every writer: the DXF files read
    back with each piece's outline, the GLB holds the planar mesh's vertices."""
    import io

    import ezdxf

    from flatten_core.export.formats import FORMATS, write
    from flatten_core.export.options import ExportOptions

    for name in FORMATS:
        data = write(smooth, name, ExportOptions())
        assert len(data) > 100, name
        if name.startswith("dxf"):
            doc = ezdxf.read(io.StringIO(data.decode()))
            assert len(doc.modelspace()) + len(doc.blocks) > smooth.cut.pieces, name


def _surface_turning(mesh: Mesh, labels: np.ndarray) -> np.ndarray:
    """(k,) each piece's outline turning on the surface itself, over 2 pi: the sum of
    ``|pi - its corner angles there|`` (what a release without strain turns it by)."""
    from flatten_core.cutting.pieces import submesh
    from flatten_core.mesh.geometry import corner_angles

    out = []
    for k in range(int(labels.max()) + 1):
        piece, _ = submesh(mesh, np.flatnonzero(labels == k))
        angles = np.bincount(piece.faces.ravel(),
                             corner_angles(piece.vertices, piece.faces).ravel(),
                             piece.n_vertices)
        out.append(np.abs(np.pi - angles[piece.loops[0]]).sum() / (2 * np.pi))
    return np.array(out)


def test_a_staircase_seam_becomes_a_curve_that_turns_little():
    """A sheet cut along a slanted line's staircase of edges: each piece's outline turns
    at each step (8 times over); moved onto a smooth curve through the faces, each turns
    little more than a quadrilateral does (1: the kinks left are where a crossing moved
    onto a corner, within SNAP of it), and the seam is shorter."""
    from flatten_core.cutting.pieces import seam_edges, smooth_pieces

    sheet = Mesh.from_arrays(*shapes.height_field(n=24, amplitude=0.2))
    centre = sheet.vertices[sheet.faces].mean(axis=1)
    labels = (centre[:, 0] + 0.45 * centre[:, 1] > 0.3).astype(np.int64)
    refined, smooth = smooth_pieces(sheet, labels)
    assert refined.n_added > 10
    before, after = _surface_turning(sheet, labels), _surface_turning(refined.mesh, smooth)
    assert before.min() > 2.0
    assert after.max() <= 1.6

    def length(mesh, lab):
        e = seam_edges(mesh, lab)
        return np.linalg.norm(mesh.vertices[e[:, 0]] - mesh.vertices[e[:, 1]], axis=1).sum()

    assert length(refined.mesh, smooth) < 0.95 * length(sheet, labels)
    # the pieces keep their sides: each face's area goes to the piece it mostly lay in
    share = np.bincount(refined.face_source[smooth == 1],
                        refined.mesh.face_areas[smooth == 1], sheet.n_faces)
    moved = np.abs(share / sheet.face_areas - labels) > 0.5
    assert moved.mean() < 0.05


def test_a_seam_whose_curve_runs_through_vertices_only_still_moves():
    """A coarse sheet whose seam detours from A over M to B about one face (A, B, M) of
    the lower piece: the curve (the detour averaged away, its ends held) is the edge A-B
    itself, so its field changes sign on no edge and the split adds no vertex; the face
    still goes to the side the curve leaves it on, and both pieces' outlines turn as a
    rectangle's does (on three_peaks such seams, on its coarse faces, had stayed on their
    edges)."""
    from flatten_core.cutting.pieces import seam_edges, smooth_pieces

    v = np.array([[0, -1, 0], [1, -1, 0], [2, -1, 0], [0, 0, 0], [2, 0, 0], [1, 0.7, 0],
                  [0, 2, 0], [1, 2, 0], [2, 2, 0], [0, -2, 0], [1, -2, 0], [2, -2, 0]],
                 dtype=np.float64)
    f = np.array([[9, 10, 0], [10, 1, 0], [10, 11, 1], [11, 2, 1],  # below
                  [0, 1, 3], [1, 4, 3], [1, 2, 4], [3, 4, 5],  # ... and the tooth
                  [3, 5, 6], [5, 7, 6], [5, 8, 7], [5, 4, 8]])
    sheet = Mesh.from_arrays(v, f)
    labels = np.array([0] * 8 + [1] * 4)
    before = _surface_turning(sheet, labels)
    refined, smooth = smooth_pieces(sheet, labels)
    assert refined.n_added == 0
    np.testing.assert_array_equal(smooth, [0] * 7 + [1] * 5)
    np.testing.assert_array_equal(seam_edges(refined.mesh, smooth), [[3, 4]])
    after = _surface_turning(refined.mesh, smooth)
    assert before[1] > 1.2  # the upper piece bends in about the tooth
    np.testing.assert_allclose(after, [1.0, 1.0])


def test_two_chains_whose_curves_together_fail_are_smoothed_one_at_a_time():
    """hand_lowres's pieces as cut at 0.10 (tests/data/hand_lowres_pieces.txt): pieces 0
    and 3 meet along two chains, and both curves at once cut a strip of piece 0 off (a
    third part, a bow tie), so the seam had stayed on its edges. One chain alone, the
    other held on its edges, leaves two valid pieces: that chain becomes a curve, the
    other keeps its input vertices (but for a point or two of a neighbouring seam's
    curve), and every piece is still one of its own."""
    from flatten_core.cutting.pieces import _all_valid, smooth_pieces
    from flatten_core.cutting.seams import seam_chains
    from flatten_core.mesh.io import load_mesh
    from tests.conftest import DATA

    hand = load_mesh(DATA / "hand_lowres.obj")
    text = (DATA / "hand_lowres_pieces.txt").read_text().split()
    labels = np.array([int(c) for c in "".join(text)], dtype=np.int64)
    assert [(a, b) for a, b, _ in seam_chains(hand, labels)].count((0, 3)) == 2
    refined, smooth = smooth_pieces(hand, labels)
    n = hand.n_vertices
    chains = [path for a, b, path in seam_chains(refined.mesh, smooth) if (a, b) == (0, 3)]
    assert len(chains) == 2
    share = sorted(float(np.mean(path >= n)) for path in chains)  # points a curve added
    assert share[1] > 0.5 and share[0] < 0.2  # (a neighbouring seam's curve may add one)
    assert smooth.max() == labels.max()
    assert _all_valid(refined.mesh, smooth, len(hand.loops))


def test_islands_a_curve_leaves_join_the_side_about_them():
    from flatten_core.cutting.pieces import _two_parts
    from flatten_core.mesh.topology import face_neighbours

    sheet = Mesh.from_arrays(*shapes.height_field(n=12, amplitude=0.0))
    centre = sheet.vertices[sheet.faces].mean(axis=1)
    side = (centre[:, 0] > 0).astype(np.int64)
    island = np.argmin(np.linalg.norm(centre[:, :2] - [-2.0, -2.0], axis=1))
    ring = face_neighbours(sheet.faces)[island]
    side[np.r_[island, ring[ring >= 0]]] = 1  # 4 faces of side 1 inside side 0
    parts = _two_parts(face_neighbours(sheet.faces), side)
    assert parts is not None and parts.max() == 1
    np.testing.assert_array_equal(parts == parts[np.flatnonzero(centre[:, 0] > 0)[0]],
                                  centre[:, 0] > 0)


def test_seams_across_a_peaked_surface_turn_little_once_smooth():
    """tests/data's three peaks cut into three bands along edges (each outline turns
    over 12 times on the surface): on smooth seams each turns at most 3 times, 2.5 in
    the mean (the sheet's own corners and the peaks' slopes included), the seams
    shorter."""
    from flatten_core.cutting.pieces import seam_edges, smooth_pieces
    from flatten_core.mesh.io import load_mesh
    from tests.conftest import DATA

    mesh = load_mesh(DATA / "three_peaks.off")
    centre = mesh.vertices[mesh.faces].mean(axis=1)
    x = centre[:, 0] + 0.3 * centre[:, 1]
    labels = np.digitize(x, np.quantile(x, [1 / 3, 2 / 3])).astype(np.int64)
    refined, smooth = smooth_pieces(mesh, labels)
    before, after = _surface_turning(mesh, labels), _surface_turning(refined.mesh, smooth)
    assert before.min() > 12.0
    assert after.mean() <= 2.5 and after.max() <= 3.0

    def length(m, lab):
        e = seam_edges(m, lab)
        return np.linalg.norm(m.vertices[e[:, 0]] - m.vertices[e[:, 1]], axis=1).sum()

    assert length(refined.mesh, smooth) < 0.9 * length(mesh, labels)


def test_the_turning_on_cuts_leaves_the_boundary_out(smooth, along_edges):
    """The hemisphere's gores: the part of each outline's turning on its seams is less
    than the whole (the rim is the input's own), and much less than along edges."""
    from flatten_core.cutting.seams import cut_turning

    on_cuts, whole = cut_turning(smooth), pieces_turning(smooth)
    assert np.all(on_cuts < whole) and np.all(on_cuts > 0)
    assert cut_turning(along_edges).mean() > 2 * on_cuts.mean()
    # a pattern in one piece without a cut has none
    plain = flatten(Mesh.from_arrays(*shapes.sphere_cap(n=10)))
    assert cut_turning(plain).tolist() == [0.0]


def test_two_pieces_meeting_twice_get_both_seams_smooth():
    """A sheet's lower part meets an arch along two chains, one each side of a notch, the
    vertex ids running so the two chains walk opposite ways: each chain takes its own
    sides, both become curves (none left along edges, no island), and the outlines turn
    little."""
    from flatten_core.cutting.pieces import smooth_pieces
    from flatten_core.cutting.seams import seam_chains

    v, f = shapes.height_field(n=30, amplitude=0.2)
    key = np.where(v[:, 0] > 0, 100 - v[:, 0], v[:, 0] - 100) * 1000 + v[:, 1]
    order = np.argsort(key, kind="stable")
    new_id = np.zeros(len(v), dtype=np.int64)
    new_id[order] = np.arange(len(v))
    sheet = Mesh.from_arrays(v[order], new_id[f])
    centre = sheet.vertices[sheet.faces].mean(axis=1)
    x, y = centre[:, 0], centre[:, 1]
    low = y < 0.3 * x + 0.1
    notch = ~low & (np.abs(x) <= 1.2) & (y < 1.6)
    labels = np.where(low, 0, np.where(notch, 2, 1)).astype(np.int64)
    assert [(a, b) for a, b, _ in seam_chains(sheet, labels)].count((0, 1)) == 2
    refined, smooth = smooth_pieces(sheet, labels)
    n = sheet.n_vertices
    twice = [path for a, b, path in seam_chains(refined.mesh, smooth) if (a, b) == (0, 1)]
    assert len(twice) == 2 and all((path >= n).any() for path in twice)
    before, after = _surface_turning(sheet, labels), _surface_turning(refined.mesh, smooth)
    assert np.all(after[:2] < 0.5 * before[:2]) and after.max() <= 2.5


def test_a_moved_seam_s_piece_starts_where_its_pattern_was():
    """On a flat sheet a piece's pattern is its own xy: after its seam moves onto a curve,
    the warm start keeps the vertices it had and puts the ones the seam brought (and the
    points it added) where the sheet has them, one-to-one (the conformal fill of an
    isometry is the isometry)."""
    from flatten_core.cutting.pieces import smooth_pieces, submesh, warm_start

    sheet = Mesh.from_arrays(*shapes.height_field(n=20, amplitude=0.0))
    centre = sheet.vertices[sheet.faces].mean(axis=1)
    labels = (centre[:, 0] + 0.45 * centre[:, 1] > 0.3).astype(np.int64)
    refined, smooth = smooth_pieces(sheet, labels)
    assert refined.n_added > 5
    for k in (0, 1):
        _, before = submesh(sheet, np.flatnonzero(labels == k))
        piece, ids = submesh(refined.mesh, np.flatnonzero(smooth == k))
        assert not np.isin(ids, before).all()  # the seam moved over some of its faces
        start = warm_start(piece, ids, sheet.vertices[before, :2], before)
        assert start is not None
        np.testing.assert_allclose(start, piece.vertices[:, :2], atol=1e-9)
    # no vertex kept: nothing to start from
    piece, ids = submesh(refined.mesh, np.flatnonzero(smooth == 0))
    assert warm_start(piece, ids, np.zeros((1, 2)), np.array([10 ** 6])) is None


def test_a_start_past_the_limit_has_its_edges_pulled_in_one_to_one():
    """strain_start takes a pattern whose edges are past the limit (a cap's plan view,
    its rim shrunk by the cosine) to one within it, every face turned as before and the
    outline simple; the pattern's own worst edge was far past."""
    from flatten_core.cutting.pieces import strain_start
    from flatten_core.mesh.geometry import signed_areas
    from flatten_core.metrics import edge_strain
    from flatten_core.release.flip_guard import boundary_self_overlaps

    cap = Mesh.from_arrays(*shapes.sphere_cap(n=16, half_angle=0.7))
    plan = cap.vertices[:, :2].copy()
    before = np.abs(edge_strain(cap.vertices, plan, cap.edges)).max()
    assert before > 2 * LIMIT
    start = strain_start(cap, plan, LIMIT)
    assert start is not None
    assert np.abs(edge_strain(cap.vertices, start, cap.edges)).max() < LIMIT
    assert (signed_areas(start, cap.faces) > 0).all()
    assert not boundary_self_overlaps(start, list(cap.loops))


def test_a_piece_that_fails_from_its_own_start_is_released_again_from_the_strain_start():
    """_released, asked for the limit, gives the release the strain start after its own
    start fails: with a release that keeps its start, the answer meets the limit where
    its own start (the plan view) did not, and without a limit to aim at nothing else
    is tried."""
    from flatten_core.cutting.pieces import _released
    from flatten_core.metrics import edge_strain

    cap = Mesh.from_arrays(*shapes.sphere_cap(n=16, half_angle=0.7))
    starts = []

    class _Kept:
        def __init__(self, uv):
            worst = float(np.abs(edge_strain(cap.vertices, uv, cap.edges)).max())
            self.uv, self.metrics = uv, _Limit(worst <= LIMIT)
            self.metrics.strain_max = worst

    def release(piece, start_uv=None):
        starts.append(start_uv is not None)
        return _Kept(piece.vertices[:, :2].copy() if start_uv is None else start_uv)

    out = _released(cap, release, True, None, LIMIT, ("strain",))
    assert out.metrics.limit_met and starts == [False, True]
    starts.clear()
    assert not _released(cap, release, True, None, None, ("strain",)).metrics.limit_met
    assert starts == [False]


class _Limit:
    """A piece's metrics as smooth_until reads them: met or not (no limit value: no
    strain start)."""

    def __init__(self, met: bool) -> None:
        self.limit_met, self.strain_max = met, 0.0 if met else 1.0
        self.max_strain = None


class _Piece:
    """A piece's flattening as smooth_until reads it: its own xy, the limit met or not."""

    def __init__(self, piece: Mesh, met: bool) -> None:
        self.uv, self.metrics = piece.vertices[:, :2].copy(), _Limit(met)


def _three_strips() -> tuple[Mesh, np.ndarray]:
    """A flat 20 x 20 sheet in three slanted strips: (mesh, face labels 0-2)."""
    sheet = Mesh.from_arrays(*shapes.height_field(n=20, amplitude=0.0))
    centre = sheet.vertices[sheet.faces].mean(axis=1)
    slant = centre[:, 0] + 0.3 * centre[:, 1]
    return sheet, np.where(slant < -1.2, 0, np.where(slant > 1.2, 2, 1)).astype(np.int64)


def test_each_seam_is_smoothed_only_where_its_pieces_still_meet_the_limit():
    """smooth_until keeps a seam on its curve only when both its pieces still meet the
    limit: with a flattening that fails every piece holding added points near one seam,
    that seam stays along its edges and the other becomes a curve."""
    from flatten_core.cutting.pieces import smooth_until, submesh
    from flatten_core.cutting.seams import seam_chains

    sheet, labels = _three_strips()
    assert {(a, b) for a, b, _ in seam_chains(sheet, labels)} == {(0, 1), (1, 2)}

    calls = []

    def flatten_piece(piece, start_uv=None):  # fails a piece with a point added on x < 0
        calls.append(start_uv is not None)
        added = ~np.isin(np.round(piece.vertices, 9), np.round(sheet.vertices, 9)).all(axis=1)
        return _Piece(piece, not (added & (piece.vertices[:, 0] < -1.0)).any())

    results = [_Piece(submesh(sheet, np.flatnonzero(labels == k))[0], True) for k in range(3)]
    refined, smooth, out = smooth_until(sheet, labels, results, flatten_piece)
    assert all(r.metrics.limit_met for r in out)
    assert any(calls)  # a failing piece was released again from a start
    moved = refined.face_source
    # the seam between 1 and 2 (x > 0) moved onto its curve, the one between 0 and 1 not
    kept_01 = set(np.flatnonzero(labels == 0).tolist())
    assert set(moved[smooth == 0].tolist()) == kept_01
    assert refined.n_added > 5
    assert not np.array_equal(np.sort(moved[smooth == 2]), np.flatnonzero(labels == 2))
    # with a flattening every piece passes, both seams move
    refined, smooth, _ = smooth_until(sheet, labels, results,
                                      lambda p, start_uv=None: _Piece(p, True))
    assert set(refined.face_source[smooth == 0].tolist()) != kept_01


def test_smooth_until_spends_a_bounded_number_of_releases():
    """When no seam can move, smooth_until stops after the first level on every seam and
    SMOOTH_RELEASES a piece on the later ones (not every level on every seam), and
    leaves the pieces as cut."""
    from flatten_core.cutting.pieces import SMOOTH_LEVELS, SMOOTH_RELEASES, smooth_until, submesh

    sheet, labels = _three_strips()

    calls = []

    def flatten_piece(piece, start_uv=None):  # fails every piece a seam's move changed
        calls.append(start_uv is not None)
        added = ~np.isin(np.round(piece.vertices, 9), np.round(sheet.vertices, 9)).all(axis=1)
        return _Piece(piece, not added.any())

    results = [_Piece(submesh(sheet, np.flatnonzero(labels == k))[0], True) for k in range(3)]
    refined, smooth, out = smooth_until(sheet, labels, results, flatten_piece)
    assert refined.n_added == 0 and np.array_equal(smooth, labels)
    assert out == results
    pieces, seams, tries = 3, 2, 3  # a level's trial: a piece from 3 starts, then stop
    every_level = pieces + len(SMOOTH_LEVELS) * seams * tries
    bound = pieces + seams * tries + SMOOTH_RELEASES * pieces + tries
    assert bound < every_level
    assert seams * tries < len(calls) <= bound
