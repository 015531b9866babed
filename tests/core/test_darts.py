"""max_strain / limit_met and darts: the cut patch, its pattern and its exports."""

from __future__ import annotations

import io

import numpy as np
import pytest

from flatten_core import FlattenOptions, Mesh, document, errors, flatten, shapes
from flatten_core.cutting.darts import (
    angle_defects,
    closing_gap,
    curvature_score,
    cut_along,
    dart_path,
    vertex_strain,
)
from flatten_core.mesh.geometry import corner_angles
from flatten_core.mesh.topology import boundary_loops, euler_characteristic
from flatten_core.release.flip_guard import boundary_self_overlaps
from tests.conftest import flattened, shape_mesh


@pytest.fixture(scope="module")
def cap_mesh() -> Mesh:
    """A deep sphere cap: worst edge strain about 0.2 without darts."""
    return shape_mesh("deep_cap")


@pytest.fixture(scope="module")
def cut_result(cap_mesh):
    return flattened("deep_cap", FlattenOptions(max_strain=0.05, darts="auto"))


def _independent_strain(vertices, result) -> np.ndarray:
    """|strain| of every planar edge, from the response's planar mesh and source_vertex."""
    faces = result.cut.mesh.faces
    source = result.cut.source_vertex
    uv = result.cut.uv
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    l3 = np.linalg.norm(vertices[source[e[:, 0]]] - vertices[source[e[:, 1]]], axis=1)
    l2 = np.linalg.norm(uv[e[:, 0]] - uv[e[:, 1]], axis=1)
    return np.abs(l2 - l3) / l3


def _check_darts(mesh: Mesh, r) -> None:
    """Each dart starts on the original boundary or on an earlier dart (a branch) and runs
    inside; its two sides are paths along the cut patch's boundary that share the tip."""
    cut = r.cut
    loop = cut.mesh.boundary_loop
    boundary_edges = {frozenset(e) for e in zip(loop, np.roll(loop, -1), strict=True)}
    earlier: set[int] = set()
    branches = {int(d.vertices[0]) for d in cut.darts} - set(mesh.boundary_loop.tolist())
    for dart in cut.darts:
        assert dart.vertices[0] in mesh.boundary_loop or dart.vertices[0] in earlier
        earlier |= set(dart.vertices.tolist())
        assert not np.isin(dart.vertices[1:], mesh.boundary_loop).any()
        assert len(set(dart.vertices.tolist())) == len(dart.vertices)
        assert np.array_equal(cut.source_vertex[dart.planar], np.stack([dart.vertices] * 2))
        assert dart.planar[0, -1] == dart.planar[1, -1]
        assert (dart.planar[0, :-1] != dart.planar[1, :-1]).all()
        for side in dart.planar:  # boundary edges, but across a branch's mouth
            assert all(frozenset(e) in boundary_edges or cut.source_vertex[e[1]] in branches
                       for e in zip(side[:-1], side[1:], strict=True))
        assert dart.length == pytest.approx(np.linalg.norm(
            np.diff(mesh.vertices[dart.vertices], axis=0), axis=1).sum())


def test_cut_along_a_grid_path_keeps_a_disk():
    v, f = shapes.height_field(n=7, amplitude=0.2)
    mesh = Mesh.from_arrays(v, f)
    path = np.array([3, 10, 17, 24])  # boundary vertex 3 (top row) down the middle column
    assert 3 in mesh.boundary_loop and not np.isin(path[1:], mesh.boundary_loop).any()
    faces, copies = cut_along(mesh.faces, mesh.n_vertices, path)
    assert copies.tolist() == [49, 50, 51]
    source = np.r_[np.arange(49), path[:-1]]
    cut = Mesh.from_arrays(v[source], faces)  # validates: one component, a disk, manifold
    assert euler_characteristic(cut.faces) == 1
    loops = boundary_loops(cut.faces)
    assert len(loops) == 1
    assert len(loops[0]) == len(mesh.boundary_loop) + 2 * (len(path) - 1)
    assert np.count_nonzero(loops[0] == 24) == 1  # the tip is single
    assert set(path[:-1]) | set(copies) <= set(loops[0].tolist())


def test_slit_start_opens_a_new_slit_one_to_one():
    """A flat grid's own layout, cut along a bent path: the start keeps every old vertex,
    puts each copy next to the vertex it was split from (the slit barely open), flips
    nothing and its outline does not cross itself, so a scaffold fills the slit (the
    closed slit's sides touch: no scaffold)."""
    from flatten_core.cutting.darts import slit_start
    from flatten_core.mesh.geometry import signed_areas
    from flatten_core.release.scaffold import frame_points, scaffold_faces

    v, f = shapes.height_field(n=7, amplitude=0.0)
    path = np.array([3, 10, 17, 24, 23, 30])  # down the middle, then bending left
    faces, copies = cut_along(f, len(v), path)
    parent = np.r_[np.arange(49), path[:-1]]
    cut = Mesh.from_arrays(v[parent], faces)
    closed = np.concatenate([v[:, :2], v[path[:-1], :2]])
    with pytest.raises(errors.SolverFailed):  # the sides lie on each other
        scaffold_faces(closed, cut.loops, frame_points(closed))
    start = slit_start(v[:, :2], cut, parent)
    assert start is not None and start.shape == (cut.n_vertices, 2)
    assert np.all(signed_areas(start, cut.faces) > 0)
    assert not boundary_self_overlaps(start, cut.loops)
    assert len(scaffold_faces(start, cut.loops, frame_points(start)))
    gap = np.linalg.norm(start[copies] - start[path[:-1]], axis=1)
    spacing = np.linalg.norm(v[1] - v[0])
    assert np.all(gap > 0) and np.all(gap < 0.2 * spacing)
    off = np.setdiff1d(np.arange(49), path)
    assert np.array_equal(start[off], v[off, :2])


def test_cut_along_refuses_a_path_that_does_not_split():
    v, f = shapes.height_field(n=5, amplitude=0.2)
    with pytest.raises(ValueError, match="does not separate"):
        cut_along(f, len(v), np.array([12, 13]))  # starts inside: no boundary to open


def _grid_with_a_cone(n=9, lift=0.4):
    """A flat n x n grid with one interior vertex (2, 2) lifted: curvature there only."""
    v, f = shapes.height_field(n=n, amplitude=0.0)
    cone = 2 * n + 2
    v = v.copy()
    v[cone, 2] = lift
    return Mesh.from_arrays(v, f), cone


def test_angle_defects_obey_gauss_bonnet():
    for v, f in (shapes.sphere_cap(n=12, half_angle=1.1), shapes.saddle(n=9)):
        mesh = Mesh.from_arrays(v, f)
        k = angle_defects(mesh)
        angles = corner_angles(mesh.vertices, mesh.faces)
        at = np.bincount(mesh.faces.reshape(-1), angles.reshape(-1), mesh.n_vertices)
        turning = (np.pi - at[mesh.boundary_loop]).sum()  # the boundary's geodesic turning
        assert k.sum() + turning == pytest.approx(2 * np.pi)  # a disk, exactly
        assert (k[mesh.boundary_loop] == 0).all()
    flat = Mesh.from_arrays(*shapes.height_field(n=6, amplitude=0.0))
    np.testing.assert_allclose(angle_defects(flat), 0.0, atol=1e-12)


def test_dart_path_goes_to_the_most_curved_vertex_past_the_limit():
    mesh, cone = _grid_with_a_cone()
    flat = 6 * 9 + 6  # an interior vertex far from the cone
    score = curvature_score(mesh)
    assert score.argmax() == cone and score[flat] == 0
    strain = np.zeros(len(mesh.edges))
    around = lambda v: np.flatnonzero((mesh.edges == v).any(axis=1))  # noqa: E731
    strain[around(cone)] = 0.3
    strain[around(flat)] = -0.5  # more strained, but flat there
    path = dart_path(mesh, vertex_strain(mesh, strain), mesh.boundary_loop, max_strain=0.1)
    assert path[-1] == cone and path[0] in mesh.boundary_loop
    assert not np.isin(path[1:], mesh.boundary_loop).any()
    assert len(path) == 3  # two edges from the nearest side
    # within the limit around the cone: the dart goes where the limit fails
    strain[around(cone)] = 0.05
    path = dart_path(mesh, vertex_strain(mesh, strain), mesh.boundary_loop, max_strain=0.1)
    assert path[-1] in mesh.edges[around(flat)] and path[0] in mesh.boundary_loop
    # nowhere past it: the most curved vertex
    path = dart_path(mesh, np.zeros(mesh.n_vertices), mesh.boundary_loop, max_strain=0.1)
    assert path[-1] == cone


def test_a_saddle_scores_no_curvature_and_its_excess_is_not_aimed_at():
    """A dart opens where the surface lacks angle (a cone: its sides part); where it has
    too much (a saddle) its sides would have to overlap, which the one-to-one release
    forbids. So a saddle's vertices score 0, however large their defect, and the tip goes
    to the cone though the saddle's vertices are the more strained."""
    v, f = shapes.height_field(n=11, amplitude=0.0)
    v = v.copy()
    v[:, 2] = 0.4 * (v[:, 0] ** 2 - v[:, 1] ** 2)  # a saddle: every defect negative
    saddle = Mesh.from_arrays(v, f)
    assert angle_defects(saddle).min() < -0.02
    assert np.all(curvature_score(saddle) == 0)
    cone = 5 * 11 + 2
    v[cone, 2] += 0.3
    mesh = Mesh.from_arrays(v, f)
    worst = np.full(mesh.n_vertices, 0.2)
    worst[cone] = 0.15
    path = dart_path(mesh, worst, mesh.boundary_loop, 0.1)
    assert path[-1] == cone


def test_darts_meet_the_limit_on_a_deep_cap(cap_mesh, cut_result):
    r = cut_result
    assert r.metrics.max_strain == 0.05 and r.metrics.limit_met is True
    assert r.metrics.flipped_faces == 0
    cut = r.cut
    assert cut.stop == "limit_met" and 1 <= len(cut.darts) <= 12
    n = cap_mesh.n_vertices
    # the cut mesh is a disk, its faces the input's row for row
    assert len(boundary_loops(cut.mesh.faces)) == 1
    assert euler_characteristic(cut.mesh.faces) == 1
    Mesh.from_arrays(cut.mesh.vertices, cut.mesh.faces)
    assert np.array_equal(cut.source_vertex[cut.mesh.faces], cap_mesh.faces)
    assert np.array_equal(cut.source_vertex[:n], np.arange(n))
    assert r.uv == pytest.approx(cut.uv[:n])
    _check_darts(cap_mesh, r)
    # the limit holds when measured independently
    assert _independent_strain(cap_mesh.vertices, r).max() <= 0.05
    assert r.metrics.strain_max == pytest.approx(_independent_strain(cap_mesh.vertices,
                                                                      r).max())


def test_darts_run_on_from_a_tip_on_a_scan(monkeypatch):
    from flatten_core.cutting import darts
    from flatten_core.mesh.io import load_mesh
    from tests.conftest import DATA

    cuts = []

    def counted(faces, n_vertices, path):
        cuts.append(path)
        return cut_along(faces, n_vertices, path)

    monkeypatch.setattr(darts, "cut_along", counted)
    mesh = load_mesh(DATA / "nefertiti.off")
    r = flatten(mesh, FlattenOptions(max_strain=0.05, darts=4))
    assert len(cuts) > len(r.cut.darts)  # some cut ran a dart on from its tip
    assert r.metrics.flipped_faces == 0
    assert len(boundary_loops(r.cut.mesh.faces)) == 1
    _check_darts(mesh, r)
    if r.metrics.limit_met:
        assert _independent_strain(mesh.vertices, r).max() <= 0.05
    assert r.metrics.strain_max == pytest.approx(_independent_strain(mesh.vertices, r).max())


def test_darts_stop_at_the_cap_and_say_so(cap_mesh):
    limited = flatten(cap_mesh, FlattenOptions(max_strain=0.005))
    r = flatten(cap_mesh, FlattenOptions(max_strain=0.005, darts=2))
    assert r.metrics.limit_met is False
    assert r.cut.stop == "cap" and len(r.cut.darts) <= 2
    k = len(r.cut.darts)
    assert any(f"not met after {k} darts" in w for w in r.warnings)
    # the answer is the least strained pattern tried: never worse than no dart
    assert r.metrics.strain_max <= limited.metrics.strain_max


def test_the_release_alone_tightens_to_a_limit_its_start_is_past(cap_mesh):
    plain = flattened("deep_cap")
    assert plain.metrics.strain_max > 0.15  # the deep cap's own worst strain
    r = flattened("deep_cap", FlattenOptions(max_strain=0.10))
    assert r.metrics.limit_met is True and r.metrics.flipped_faces == 0
    assert r.cut is None


def test_a_strain_limit_releases_without_a_deadline(cap_mesh):
    """The default (no deadline) under max_strain is the same pattern as 'none' said
    outright, on any machine; a deadline is the caller's to give."""
    default = flattened("deep_cap", FlattenOptions(max_strain=0.10))
    full = flatten(cap_mesh, FlattenOptions(max_strain=0.10, relax_time_limit="none"))
    assert default.options["relax_time_limit"] == "none" and default.reproducible
    np.testing.assert_array_equal(default.uv, full.uv)


def test_no_dart_when_the_limit_already_holds(cap_mesh):
    r = flatten(cap_mesh, FlattenOptions(max_strain=5.0, darts="auto"))
    assert r.cut is None and r.metrics.limit_met is True
    assert r.metrics.max_strain == 5.0


def test_max_strain_alone_reports_the_limit(cap_mesh):
    plain = flattened("deep_cap")
    assert plain.metrics.max_strain is None and plain.metrics.limit_met is None
    assert document.document(plain)["metrics"]["limit_met"] is None
    limited = flatten(cap_mesh, FlattenOptions(max_strain=0.15))
    assert limited.metrics.max_strain == 0.15
    assert limited.metrics.limit_met == (limited.metrics.strain_max <= 0.15)
    # the release honours a limit its start can meet: never past it
    loose = plain.metrics.strain_max * 1.01
    kept = flatten(cap_mesh, FlattenOptions(max_strain=loose))
    assert kept.metrics.limit_met is True and kept.metrics.strain_max <= loose


def test_darts_in_the_document(cut_result):
    doc = document.document(cut_result, index_base=1)
    assert doc["metrics"]["limit_met"] is True
    d = doc["darts"]
    assert d["stop"] == "limit_met" and d["count"] == len(d["items"])
    assert d["length_ratio"] == pytest.approx(d["total_length"] / d["boundary_length"])
    planar = doc["planar_mesh"]
    assert len(planar["source_vertex"]) == len(planar["vertices"])
    # 1-based like the faces; the input's own vertices come first, in order
    n = cut_result.mesh.n_vertices
    np.testing.assert_array_equal(planar["source_vertex"][:n], np.arange(1, n + 1))
    assert planar["faces"].min() == 1 and planar["faces"].max() == len(planar["vertices"])
    assert all(min(item["vertices"]) >= 1 for item in d["items"])


def test_each_darts_sides_match_and_carry_notches(cut_result):
    """The default seam_tolerance holds each dart's two sides to one 2D length (the
    release alone leaves them 3 % apart on this cap), within the limit, and the notches
    sit on both sides, numbered alike."""
    from flatten_core.cutting.seams import dart_edges
    from flatten_core.release.chains import mismatch

    cut = cut_result.cut
    assert cut.seam_tolerance == 0.005 and cut.match is not None
    assert max(cut.match["before"]) > cut.seam_tolerance  # there was work to do
    for dart in cut.darts:
        assert mismatch(*cut.side_lengths(dart_edges(dart.planar))) <= 0.005
    assert cut_result.metrics.limit_met and cut_result.metrics.flipped_faces == 0
    numbers: dict[int, int] = {}
    for n in cut.notches:
        assert n.piece == 1 and n.label == f"A{n.number}"
        numbers[n.number] = numbers.get(n.number, 0) + 1
    assert numbers and set(numbers.values()) == {2}  # one on each side


def test_dxf_darts_read_back(cut_result):
    import ezdxf

    from flatten_core.export.dxf import write_dxf

    doc = ezdxf.read(io.StringIO(write_dxf(cut_result).decode("utf-8")))
    lines = [e for e in doc.modelspace() if e.dxf.layer == "DARTS"]
    cut = cut_result.cut
    assert len(lines) == 2 * len(cut.darts)
    for k, dart in enumerate(cut.darts):
        for side in range(2):
            pts = np.array([p[:2] for p in lines[2 * k + side].get_points("xy")])
            assert pts == pytest.approx(cut.uv[dart.planar[side]], abs=1e-9)
    outline = [e for e in doc.modelspace() if e.dxf.layer == "OUTLINE"][0]
    assert len(outline) == len(cut.mesh.boundary_loop)  # the outline runs along the darts


def test_svg_glb_and_picture_carry_the_darts(cut_result):
    from flatten_core.export import formats

    svg = formats.write(cut_result, "svg").decode("utf-8")
    assert 'id="DARTS"' in svg and svg.count("<polyline") == 2 * len(cut_result.cut.darts)
    assert formats.write(cut_result, "png")[:8] == b"\x89PNG\r\n\x1a\n"
    import trimesh

    glb = trimesh.load(io.BytesIO(formats.write(cut_result, "glb")), file_type="glb")
    counts = sorted(len(g.vertices) for g in glb.geometry.values())
    assert len(cut_result.cut.uv) in counts


@pytest.mark.parametrize("bad", [
    dict(max_strain=0.0), dict(max_strain=-0.1), dict(max_strain=float("nan")),
    dict(max_strain=True), dict(max_strain="0.1"), dict(max_strain=float("inf")),
    dict(darts=0, max_strain=0.1), dict(darts=-2, max_strain=0.1),
    dict(darts="many", max_strain=0.1), dict(darts=True, max_strain=0.1),
    dict(darts=2.5, max_strain=0.1), dict(darts="auto"),
])
def test_limit_options_reject_bad_values(bad):
    with pytest.raises(errors.InvalidOption) as info:
        FlattenOptions(**bad)
    option = "darts" if "darts" in bad else "max_strain"
    assert info.value.details["option"] == option
    assert info.value.message.endswith(".")


def test_cuts_come_in_growing_batches_and_the_fewest_that_meet_are_kept(cap_mesh):
    """A scripted re-flattening that meets the limit once 12 vertices are split: batches of
    1, 2, 4 ... cuts, each flattened once, then bisection to the shortest prefix."""
    from types import SimpleNamespace

    from flatten_core.cutting.darts import cut_until

    n = cap_mesh.n_vertices
    tried: list[int] = []

    def pattern(m: Mesh) -> SimpleNamespace:
        split = m.n_vertices - n
        met = split >= 12
        metrics = SimpleNamespace(limit_met=met, strain_max=0.05 if met else 1.0 / (1 + split),
                                  edge_strain=np.full(len(m.edges), 0.5))
        return SimpleNamespace(metrics=metrics, uv=np.zeros((m.n_vertices, 2)),
                               timings_ms={})

    def reflatten(m: Mesh, seconds_left, start):
        tried.append(m.n_vertices - n)
        return pattern(m)

    result, cut = cut_until(cap_mesh, pattern(cap_mesh), 0.1, 12, reflatten, growth=2)
    kept = cut.mesh.n_vertices - n
    assert result.metrics.limit_met and cut.stop == "limit_met" and kept >= 12
    assert all(t < 12 for t in tried if t < kept)  # every smaller patch tried failed
    assert kept == min(t for t in tried if t >= 12)
    assert len(tried) < sum(len(d.vertices) - 1 for d in cut.darts)  # fewer flattenings
    _check_darts(cap_mesh, SimpleNamespace(cut=cut))


def test_each_cut_patch_is_released_from_the_last_pattern_and_afresh(cap_mesh):
    """Every cut patch gets two releases, one from the last pattern's opened slits, one
    from the usual starts; the less strained pattern is the one the search goes on
    with (scripted flattenings: the fresh one is the less strained here)."""
    from types import SimpleNamespace

    from flatten_core.cutting.darts import cut_until

    calls: list[bool] = []

    def pattern(m: Mesh, strain: float) -> SimpleNamespace:
        metrics = SimpleNamespace(limit_met=strain <= 0.1, strain_max=strain,
                                  edge_strain=np.full(len(m.edges), strain))
        return SimpleNamespace(metrics=metrics, uv=m.vertices[:, :2].copy(),
                               timings_ms={})

    def reflatten(m: Mesh, seconds_left, start):
        calls.append(start is not None)
        return pattern(m, 0.3 if start is not None else 0.05)

    result, cut = cut_until(cap_mesh, pattern(cap_mesh, 0.5), 0.1, 12, reflatten)
    assert calls == [True, False]  # the cap's own layout opened, then afresh
    assert result.metrics.strain_max == 0.05 and cut.stop == "limit_met"


def _cone_fan(k: int, height: float) -> Mesh:
    """A cone's fan: apex 0 over a regular k-gon of unit radius (rim 1..k), apex raised."""
    t = 2 * np.pi * np.arange(k) / k
    v = np.vstack([[0.0, 0.0, height], np.c_[np.cos(t), np.sin(t), np.zeros(k)]])
    f = np.array([[0, 1 + i, 1 + (i + 1) % k] for i in range(k)])
    return Mesh.from_arrays(v, f)


@pytest.mark.parametrize("height", [0.3, 0.8, 1.5])
def test_closing_gap_of_a_cone_apex_is_the_law_of_cosines(height):
    """The apex's fan closes flat only when its corners can open to 2 pi: each at most
    the angle with spokes (1 - s) and rim (1 + s) times their lengths."""
    k = 7
    mesh = _cone_fan(k, height)
    spoke = np.hypot(1.0, height)
    rim = 2 * np.sin(np.pi / k)
    for s in (0.01, 0.05, 0.1, 0.3):
        widest = 2 * np.arcsin(min(1.0, rim * (1 + s) / (2 * spoke * (1 - s))))
        gap = closing_gap(mesh, s)
        assert gap[1:].tolist() == [0.0] * k  # the rim is the boundary
        assert gap[0] == pytest.approx(max(0.0, 2 * np.pi - k * widest), abs=1e-12)
    assert closing_gap(_cone_fan(k, 0.0), 1e-6)[0] == 0.0  # flat: it closes as it is


def test_closing_gap_of_a_saddle_is_negative():
    """A monkey-saddle fan (its rim up and down in turn) has more than 2 pi about the
    apex: within a small limit its corners cannot fold to 2 pi, within a large one they
    can."""
    k = 8
    mesh = _cone_fan(k, 0.0)
    v = mesh.vertices.copy()
    v[1:, 2] = 0.5 * (-1.0) ** np.arange(k)
    saddle = Mesh.from_arrays(v, mesh.faces)
    assert angle_defects(saddle)[0] < -1.0
    assert closing_gap(saddle, 0.05)[0] < 0
    assert closing_gap(saddle, 0.6)[0] == 0.0


def _plate_with_a_spike():
    """A flat plate with a broad bump and, beside it, one raised vertex (a spike)."""
    v, f = shapes.height_field(n=21)
    v = v.copy()
    x, y = v[:, 0] - v[:, 0].mean(), v[:, 1] - v[:, 1].mean()
    span = np.ptp(v[:, 0])
    r = np.hypot(x + 0.2 * span, y)
    bump = r < 0.3 * span
    v[:, 2] = 0.0
    v[bump, 2] = 0.2 * span * np.cos(r[bump] / (0.3 * span) * np.pi / 2) ** 2
    spike = int(np.argmin(np.hypot(x - 0.25 * span, y)))
    v[spike, 2] = 0.02 * span
    return Mesh.from_arrays(v, f), bump, spike


def test_a_stalled_dart_runs_to_a_vertex_whose_fan_cannot_close():
    """The spike's fan cannot close within the limit, the bump's can: the curvature rule
    aims at the bump, the stalled rule (forced_first) at the spike; when no start reaches
    it, the dart branches off the boundary it is fenced by, or, at the cap, is not cut."""
    mesh, bump, spike = _plate_with_a_spike()
    assert np.flatnonzero(closing_gap(mesh, 0.02) > 0).tolist() == [spike]
    score = curvature_score(mesh)
    assert score[bump].max() > score[spike]
    worst = np.full(mesh.n_vertices, 0.05)  # every vertex past the limit
    starts = mesh.boundary_loop
    assert dart_path(mesh, worst, starts, 0.02)[-1] != spike
    path = dart_path(mesh, worst, starts, 0.02, forced_first=True)
    assert path[-1] == spike and path[0] in starts
    far = starts[:1]  # a start whose shortest way in leads elsewhere still reaches it
    assert dart_path(mesh, worst, far, 0.02, forced_first=True)[0] == far[0]
    none = starts[:0]  # no start: a branch off any boundary vertex, unless at the cap
    branch = dart_path(mesh, worst, none, 0.02, forced_first=True)
    assert branch[-1] == spike and branch[0] in starts
    assert dart_path(mesh, worst, none, 0.02, forced_first=True, branch=False) is None


def test_darts_on_the_hand_lower_its_strain_and_stay_one_to_one():
    """The glove-like hand (its wrist's edges laid at 2.3 times their length without
    darts): its darts bring the worst strain under a tenth of that, and the darted
    pattern lies flat without lying on itself (a free release laid 27 % of its area twice
    to meet 0.10, docs/darts.md), so 0.10 is not met and the answer says so."""
    from flatten_core.mesh.io import load_mesh
    from tests.conftest import DATA

    mesh = load_mesh(DATA / "hand_lowres.obj")
    assert (closing_gap(mesh, 0.10) > 0).sum() == 1
    r = flatten(mesh, FlattenOptions(max_strain=0.10, darts="auto"))
    assert r.metrics.flipped_faces == 0 and 0 < len(r.cut.darts) <= 12
    assert r.metrics.strain_max < 0.23
    loops = boundary_loops(r.cut.mesh.faces)
    assert len(loops) == 1
    assert not boundary_self_overlaps(r.planar_uv, loops)
    assert r.metrics.limit_met is (r.cut.stop == "limit_met")
    if not r.metrics.limit_met:
        assert any("is not met after" in w for w in r.warnings)
    _check_darts(mesh, r)


def test_the_warning_counts_the_vertices_a_dart_must_still_reach():
    """At the cap, the warning says how many cone points (no pattern within the limit
    leaves them interior) the cut patch still has, so the caller knows more darts are
    needed rather than another limit."""
    from flatten_core.mesh.io import load_mesh
    from tests.conftest import DATA

    mesh = load_mesh(DATA / "hand_lowres.obj")
    r = flatten(mesh, FlattenOptions(max_strain=0.03, darts=1))
    assert r.metrics.limit_met is False
    patch = mesh if r.cut is None else r.cut.mesh
    cones = int((closing_gap(patch, 0.03) > 0).sum())
    assert cones > 0
    assert any(f"; {cones} vertices cannot lie flat within the limit" in w
               for w in r.warnings)
