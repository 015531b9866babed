"""Patches with holes: every map keeps them open, the release never lets one cross the
outline, planar patches come back congruent, and the outputs draw every loop."""

from __future__ import annotations

import io

import ezdxf
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from flatten_core import FlattenOptions, Mesh, errors, flatten, solve
from flatten_core.export.dxf import write_dxf
from flatten_core.export.options import ExportOptions
from flatten_core.export.svg import write_svg
from flatten_core.maps import boundary, lscm
from flatten_core.maps.initial import patch_loops
from flatten_core.mesh.io import load_mesh
from flatten_core.metrics import flipped_faces, shape_error
from flatten_core.release.flip_guard import boundary_self_overlaps
from tests.conftest import DATA
from tests.meshgen import plate_with_holes

THREE_HOLES = ((0.25, 0.3, 0.1), (0.7, 0.62, 0.16), (0.33, 0.72, 0.09))


def _shoelace(p: np.ndarray) -> float:
    return 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))


def _rigid_fit(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``b`` moved by the rotation and translation that best fit it onto ``a`` (Kabsch)."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((b - cb).T @ (a - ca))
    r = u @ vt
    assert np.linalg.det(r) > 0  # a rotation: the pattern is not mirrored
    return (b - cb) @ r + ca


@pytest.fixture(scope="module")
def curved_plate() -> Mesh:
    v, f = plate_with_holes(24, 24, THREE_HOLES, rng=np.random.default_rng(3), jitter=0.3,
                            height=lambda x, y: 0.25 * np.sin(3 * x) * np.cos(2 * y))
    return Mesh.from_arrays(v, f)


@pytest.mark.parametrize("options", [
    FlattenOptions(),
    FlattenOptions(relax="spring"),
    FlattenOptions(method="fixed_circle", relax="arap", relax_start="method",
                   relax_time_limit="none"),  # the full release: ARAP converges to it
    FlattenOptions(method="lscm", relax="none"),
])
def test_planar_patch_with_holes_comes_back_congruent(options):
    v, f = plate_with_holes(16, 12, THREE_HOLES, rng=np.random.default_rng(7), jitter=0.3,
                            size=(30.0, 20.0))
    mesh = Mesh.from_arrays(v, f)
    assert len(mesh.loops) == 4
    result = flatten(mesh, options)
    fitted = _rigid_fit(v[:, :2], result.uv)
    np.testing.assert_allclose(fitted, v[:, :2], rtol=0, atol=1e-6)
    assert result.metrics.area_error < 1e-6 and result.metrics.flipped_faces == 0
    for loop in result.loops:  # outline and holes: the same polygons, the same areas
        assert _shoelace(result.uv[loop]) == pytest.approx(_shoelace(v[loop, :2]), rel=1e-6)
    assert len(result.loops) == 4 and _shoelace(result.uv[result.loops[0]]) > 0
    assert all(_shoelace(result.uv[h]) < 0 for h in result.loops[1:])


@pytest.mark.parametrize("options", [
    FlattenOptions(relax="none"),
    FlattenOptions(relax="none", weights="uniform", n_v=12),
    FlattenOptions(relax="none", weights="mean_value"),
    FlattenOptions(method="fixed_circle", relax="none"),
    FlattenOptions(method="fixed_circle", relax="none", weights="mean_value"),
    FlattenOptions(method="lscm", relax="none"),
])
def test_every_initial_map_keeps_the_holes_open(curved_plate, options):
    result = flatten(curved_plate, options)
    assert result.metrics.flipped_faces == 0 and np.isfinite(result.uv).all()
    assert len(result.metrics.face_area_ratio) == curved_plate.n_faces  # real faces only
    assert not boundary_self_overlaps(result.uv, result.loops)
    for hole in result.loops[1:]:  # each hole still a hole: an empty, clockwise polygon
        assert _shoelace(result.uv[hole]) < 0
    if result.augmented is not None:  # the filled (augmented) map is an embedding
        aug = result.augmented
        holes = curved_plate.loops[1:]
        assert len(aug.vertices) == curved_plate.n_vertices + len(aug.virtual_uv) + len(holes)
        assert flipped_faces(result.augmented_uv, aug.faces) == 0


def test_hole_fans_close_each_hole_consistently(curved_plate):
    loops = curved_plate.loops
    n = curved_plate.n_vertices
    centres, fans = boundary.hole_fans(curved_plate.vertices, loops[1:], n)
    assert centres.shape == (3, 3) and len(fans) == sum(len(h) for h in loops[1:])
    filled = np.concatenate([curved_plate.faces, fans])
    from flatten_core.mesh import topology

    table = topology.edge_table(filled)
    assert set(np.unique(table.face_count)) == {1, 2}  # manifold
    assert table.consistent_pairs.all()  # oriented like the patch
    (only,) = topology.boundary_loops(filled, table)  # a disk again: the outline alone
    assert sorted(only.tolist()) == sorted(loops[0].tolist())
    assert topology.euler_characteristic(filled, table) == 1


@pytest.mark.parametrize("hole_radius", [0.03, 0.06])
def test_lscm_with_holes_is_their_area_free_map(hole_radius):
    """The holes' terms make LSCM the conformal map of the surface as it is; without them
    the signed area is the outline's, holes included, and the map is far worse. A hole of
    one or two faces keeps that bare energy bounded below (its system positive definite),
    so the bare map is solved and the two are compared on every run."""
    v, f = plate_with_holes(12, 12, ((0.5, 0.5, hole_radius),), rng=np.random.default_rng(3),
                            jitter=0.3, height=lambda x, y: 0.25 * np.sin(3 * x) * np.cos(2 * y))
    mesh = Mesh.from_arrays(v, f)
    outline, hole = mesh.loops
    uv = lscm.lscm(mesh.vertices, mesh.faces, outline, (hole,))
    bare = lscm.lscm(mesh.vertices, mesh.faces, outline)
    assert flipped_faces(uv, mesh.faces) == 0
    assert _shoelace(uv[hole]) < 0  # the hole stays a hole, walked with its faces
    assert shape_error(v, f, uv) < 0.02
    assert shape_error(v, f, uv) < 0.5 * shape_error(v, f, bare)


def test_lscm_without_the_holes_terms_is_refused_on_larger_holes(curved_plate):
    """Larger holes make the bare energy unbounded below (growing a hole lowers it):
    a Cholesky backend refuses its system rather than return a map."""
    if not {"cvxopt", "sksparse"} & set(solve.available_backends()):
        pytest.skip("no complex Cholesky backend installed (superlu solves indefinite systems)")
    with pytest.raises(errors.SolverFailed):
        lscm.lscm(curved_plate.vertices, curved_plate.faces, curved_plate.loops[0])


def test_outline_loop_names_a_hole_as_outline(curved_plate):
    loops = patch_loops(curved_plate, 2)
    assert loops[0] is curved_plate.loops[2] and len(loops) == 4
    result = flatten(curved_plate, FlattenOptions(relax="none", outline_loop=2))
    assert result.loops[0] is curved_plate.loops[2]
    assert result.metrics.flipped_faces == 0
    with pytest.raises(errors.InvalidOption, match="4 boundary loops") as info:
        flatten(curved_plate, FlattenOptions(outline_loop=4))
    assert info.value.details == {"option": "outline_loop", "loops": 4}


@pytest.mark.parametrize("bad", [-1, 1.5, True, "longest"])
def test_outline_loop_rejects_bad_values(bad):
    with pytest.raises(errors.InvalidOption) as info:
        FlattenOptions(outline_loop=bad)
    assert info.value.details["option"] == "outline_loop"


def test_boundary_self_overlaps_sees_a_hole_crossing_the_outline():
    square = np.array([[0, 0], [4, 0], [4, 4], [0, 4]], float)
    inside = np.array([[1, 1], [1, 2], [2, 2], [2, 1]], float)  # clockwise, inside
    uv = np.vstack([square, inside])
    loops = (np.arange(4), np.arange(4, 8))
    assert not boundary_self_overlaps(uv, loops)
    assert not boundary_self_overlaps(uv, loops[0])  # one loop as before
    moved = uv.copy()
    moved[4:] += [2.5, 0.0]  # the hole now pokes out through the right side
    assert boundary_self_overlaps(moved, loops)
    assert not boundary_self_overlaps(moved, loops[1])  # each loop alone is simple
    two = np.vstack([square, inside, inside + [0.5, 0.5]])  # two holes crossing
    assert boundary_self_overlaps(two, (np.arange(4), np.arange(4, 8), np.arange(8, 12)))


# --- outputs ------------------------------------------------------------------------------

def _closed_polylines(doc, layer: str) -> list[np.ndarray]:
    found = doc.modelspace().query(f'LWPOLYLINE[layer=="{layer}"]')
    assert all(p.closed for p in found)
    return [np.array(p.get_points("xy"), dtype=float) for p in found]


@pytest.fixture(scope="module")
def holes_off():
    """holes.off (a face mask: an outline and six holes), the initial map."""
    return flatten(load_mesh(DATA / "holes.off"), FlattenOptions(relax="none"))


def test_dxf_draws_every_loop_read_back(holes_off):
    doc = ezdxf.read(io.StringIO(write_dxf(holes_off).decode("utf-8")))
    (outline,) = _closed_polylines(doc, "OUTLINE")
    holes = _closed_polylines(doc, "HOLES")
    np.testing.assert_allclose(outline, holes_off.uv[holes_off.loops[0]], rtol=0, atol=1e-12)
    assert len(holes) == 6
    for drawn, loop in zip(holes, holes_off.loops[1:], strict=True):
        np.testing.assert_allclose(drawn, holes_off.uv[loop], rtol=0, atol=1e-12)
    assert "HOLES" in doc.layers


def test_seam_allowance_goes_inward_on_holes(holes_off):
    d = 0.02
    doc = ezdxf.read(io.StringIO(write_dxf(holes_off, ExportOptions(seam_allowance=d))
                                 .decode("utf-8")))
    seams = _closed_polylines(doc, "SEAM_ALLOWANCE")
    assert len(seams) == 7  # the grown outline and the six shrunk holes
    outline = holes_off.uv[holes_off.loops[0]]
    grown = max(seams, key=lambda p: abs(_shoelace(p)))
    assert abs(_shoelace(grown)) > abs(_shoelace(outline))
    for hole in holes_off.loops[1:]:
        ring = holes_off.uv[hole]
        inner = min(seams, key=lambda p: np.linalg.norm(p.mean(0) - ring.mean(0)))
        assert abs(_shoelace(inner)) < abs(_shoelace(ring))  # the hole shrank ...
        gap = np.min(np.linalg.norm(inner[:, None] - ring[None], axis=2))
        assert gap >= d * (1 - 1e-9)  # ... by at least the allowance


def test_svg_holes_layer(holes_off):
    import xml.etree.ElementTree as ET

    root = ET.fromstring(write_svg(holes_off))
    svg = "{http://www.w3.org/2000/svg}"
    ids = [g.get("id") for g in root.findall(f"{svg}g")]
    assert ids == ["OUTLINE", "HOLES", "LABEL"]
    holes = root.find(f"{svg}g[@id='HOLES']").findall(f"{svg}polygon")
    assert len(holes) == 6
    back = np.array([[float(c) for c in pair.split(",")]
                     for pair in holes[0].get("points").split()])
    np.testing.assert_allclose(np.c_[back[:, 0], -back[:, 1]],
                               holes_off.uv[holes_off.loops[1]], rtol=1e-8, atol=1e-9)


# --- property: the release never lets a hole cross the outline ----------------------------

@st.composite
def plates_with_holes(draw):
    n = draw(st.integers(1, 3))
    holes = [(draw(st.floats(0.2, 0.8)), draw(st.floats(0.2, 0.8)), draw(st.floats(0.05, 0.15)))
             for _ in range(n)]
    height = draw(st.sampled_from([
        None,
        lambda x, y: 0.3 * np.sin(3 * x) * np.cos(2 * y),
        lambda x, y: np.sqrt(np.maximum(2.0 - (x - 0.5) ** 2 - (y - 0.5) ** 2, 0.0)),
        lambda x, y: 0.6 * ((x - 0.5) ** 2 - (y - 0.5) ** 2),
        # wavy: without the overlap guard most releases here let a hole cross the outline
        lambda x, y: 0.6 * np.sin(4 * x) * np.sin(3 * y),
    ]))
    seed = draw(st.integers(0, 2 ** 31 - 1))
    k = draw(st.integers(8, 16))
    return plate_with_holes(k, k, tuple(holes), height=height,
                            rng=np.random.default_rng(seed), jitter=0.3)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(plates_with_holes(), st.sampled_from(["arap", "spring", "symmetric_dirichlet",
                                             "metric"]))
def test_release_never_lets_a_hole_cross_the_outline(arrays, relax):
    try:
        mesh = Mesh.from_arrays(*arrays)
    except errors.MeshError as exc:  # holes that touch the rim or each other at a corner
        assert exc.code in ("mesh_non_manifold_vertex", "degenerate_faces"), exc.message
        assume(False)
    assume(len(mesh.loops) > 1)
    event(f"{len(mesh.loops) - 1} holes")
    result = flatten(mesh, FlattenOptions(relax=relax, relax_iterations=80))
    assert result.metrics.flipped_faces == 0
    assert not result.relax.boundary_overlaps
    assert not boundary_self_overlaps(result.uv, result.loops)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2 ** 31 - 1), st.integers(1, 4))
def test_boundary_self_overlaps_agrees_with_every_pair(seed, n_loops):
    rng = np.random.default_rng(seed)
    sizes = rng.integers(3, 12, n_loops)
    uv = rng.uniform(0, 1, (sizes.sum(), 2))
    loops = np.split(np.arange(sizes.sum()), np.cumsum(sizes)[:-1])
    a = np.concatenate([uv[x] for x in loops])
    c = np.concatenate([uv[np.roll(x, -1)] for x in loops])
    start = np.concatenate(loops)
    end = np.concatenate([np.roll(x, -1) for x in loops])

    def cross(p, q, r, s):
        def side(o, x, y):
            return (x[0] - o[0]) * (y[1] - o[1]) - (x[1] - o[1]) * (y[0] - o[0])
        return side(p, q, r) * side(p, q, s) < 0 and side(r, s, p) * side(r, s, q) < 0

    brute = any(cross(a[i], c[i], a[j], c[j]) for i in range(len(a)) for j in range(i)
                if len({start[i], end[i], start[j], end[j]}) == 4)
    assert boundary_self_overlaps(uv, loops) == brute


MAPS = [FlattenOptions(method="virtual_boundary", weights=w, n_v=n, relax="none")
        for w in ("inverse_distance", "uniform", "mean_value") for n in ("auto", 8)] + [
    FlattenOptions(method="fixed_circle", weights=w, relax="none")
    for w in ("inverse_distance", "uniform", "mean_value")]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(plates_with_holes(), st.sampled_from(MAPS))
def test_barycentric_maps_of_patches_with_holes_are_embeddings(arrays, options):
    """Filled by their fans, the patches are disks: Tutte and Floater make the map an
    embedding, so no face flips and no hole meets the outline or another hole."""
    try:
        mesh = Mesh.from_arrays(*arrays)
    except errors.MeshError as exc:
        assert exc.code in ("mesh_non_manifold_vertex", "degenerate_faces"), exc.message
        assume(False)
    result = flatten(mesh, options)
    assert np.isfinite(result.uv).all() and result.metrics.flipped_faces == 0
    for p in mesh.patches:  # a hole cutting the plate in two leaves several patches
        assert not boundary_self_overlaps(result.uv[p.vertices], p.mesh.loops)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2 ** 31 - 1))
def test_overlap_guard_never_admits_a_crossing(seed):
    """The guard's shortcut (no vertex moved half the clearance of the last clear map)
    never lets through a map whose loops cross, and refuses every map that crosses."""
    from flatten_core.release.flip_guard import overlap_guard

    rng = np.random.default_rng(seed)
    t = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    outline = np.c_[np.cos(t), np.sin(t)] * 2.0
    hole = (np.c_[np.cos(-t), np.sin(-t)] * rng.uniform(0.3, 1.5)
            + rng.uniform(-0.3, 0.3, 2))
    uv = np.vstack([outline, hole])
    loops = (np.arange(24), np.arange(24, 48))
    guard = overlap_guard(loops, uv)
    assert guard is not None
    current = uv
    for _ in range(30):
        new = current + rng.normal(0, rng.choice([1e-3, 1e-2, 0.1, 0.4]), uv.shape)
        crosses = boundary_self_overlaps(new, loops)
        assert guard(new) == (not crosses)
        if not crosses:
            current = new


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2 ** 31 - 1))
def test_overlap_guard_holds_a_disks_outline(seed):
    """One loop alone (a disk), when asked (``disks``): a map whose outline crosses itself
    is refused, every other admitted, given as the one loop or as a sequence of one."""
    from flatten_core.release.flip_guard import overlap_guard

    rng = np.random.default_rng(seed)
    t = np.linspace(0, 2 * np.pi, 30, endpoint=False)
    uv = np.c_[np.cos(t), np.sin(t)] * rng.uniform(0.5, 2.0, (30, 1))  # a star, simple
    loop = np.arange(30)
    assert overlap_guard(loop, uv) is None  # the release leaves a disk's outline free
    guards = [overlap_guard(loop, uv, disks=True), overlap_guard((loop,), uv, disks=True)]
    assert None not in guards
    current = [uv, uv]
    for _ in range(30):
        for k, guard in enumerate(guards):
            new = current[k] + rng.normal(0, rng.choice([1e-3, 1e-2, 0.1, 0.5]), uv.shape)
            crosses = boundary_self_overlaps(new, loop)
            assert guard(new) == (not crosses)
            if not crosses:
                current[k] = new


def test_overlap_guard_holds_nothing_it_cannot_keep():
    """No guard without loops, for a start whose outline already crosses itself (the
    release reports it) or touches itself (no clearance to keep)."""
    from flatten_core.release.flip_guard import overlap_guard

    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    assert overlap_guard(None, square) is None
    assert overlap_guard(np.arange(4), square) is None  # a disk: the release leaves it free
    assert overlap_guard(np.arange(4), square, disks=True) is not None
    bowtie = square[[0, 2, 1, 3]]
    assert overlap_guard(np.arange(4), bowtie, disks=True) is None
    # a vertex on a segment it does not belong to: touching, not crossing
    touching = np.array([[0, 0], [2, 0], [2, 2], [1, 0], [0, 2]], float)
    assert not boundary_self_overlaps(touching, np.arange(5))
    assert overlap_guard(np.arange(5), touching, disks=True) is None
