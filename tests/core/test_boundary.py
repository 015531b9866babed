"""The fixed circle and the dynamic virtual boundary (Algorithm 1, steps 1-7)."""

from __future__ import annotations

import numpy as np
import pytest

from flatten_core import FlattenOptions, Mesh, errors, flatten
from flatten_core.maps import boundary
from flatten_core.metrics import signed_areas
from tests.meshgen import bent_strip, polar_disk, sphere_cap


def test_circle_boundary_arc_length_spacing():
    v = np.array([[0, 0, 0], [2, 0, 0], [2, 1, 0], [0, 1, 0]], float)  # perimeter 6
    uv = boundary.circle_boundary(v, np.arange(4), radius=3.0)
    np.testing.assert_allclose(np.linalg.norm(uv, axis=1), 3.0)
    angles = np.mod(np.arctan2(uv[:, 1], uv[:, 0]), 2 * np.pi)
    np.testing.assert_allclose(angles, 2 * np.pi * np.array([0, 2, 3, 5]) / 6)


def test_virtual_radius_rules():
    assert boundary.virtual_radius(np.pi / 2, "default") == pytest.approx(1.0)
    assert boundary.virtual_radius(np.pi, "eq8") == pytest.approx(1.0)
    assert boundary.virtual_radius(1.0, 2.5) == 2.5
    with pytest.raises(errors.InvalidOption):
        boundary.virtual_radius(1.0, -1.0)


def test_auto_n_v_rule():
    assert boundary.auto_n_v(7, 5) == 64
    assert boundary.auto_n_v(10_000, 400) == 400


def test_fit_frame_follows_a_tilted_patch():
    v, f = sphere_cap(4, 16, cap_deg=40)
    rot = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0]
    if np.linalg.det(rot) < 0:
        rot[:, 0] *= -1
    m = Mesh.from_arrays(v @ rot.T + [5, -2, 1], f)
    frame = boundary.fit_frame(m.vertices, m.boundary_loop)
    normal = np.cross(*frame.axes)
    assert abs(normal @ (rot @ [0, 0, 1])) == pytest.approx(1.0)
    ring = frame.to_plane(m.vertices[m.boundary_loop])
    np.testing.assert_allclose(np.linalg.norm(ring, axis=1), np.sin(np.deg2rad(40)),
                               rtol=1e-9)


@pytest.mark.parametrize("n_v", [3, 5, 64, 300])
def test_virtual_boundary_strip_is_a_valid_annulus(n_v):
    v, f = polar_disk(3, 20, amp=0.3)
    m = Mesh.from_arrays(v, f)
    frame = boundary.fit_frame(m.vertices, m.boundary_loop)
    aug = boundary.virtual_boundary(m.vertices, m.faces, m.boundary_loop, n_v, 3.0, frame)
    b = len(m.boundary_loop)
    assert len(aug.faces) == len(f) + b + n_v
    augmented = Mesh.from_arrays(aug.vertices, aug.faces)  # a disk, consistently oriented
    assert sorted(augmented.boundary_loop.tolist()) == aug.virtual.tolist()
    # With nodes dense enough that each rim point sees its virtual node within 90 degrees,
    # every strip triangle is also anticlockwise laid out in the frame. (With few nodes
    # some are not, as in the paper's n_v = 4: only the topology matters to the map.)
    if n_v >= 64:
        strip = aug.faces[len(f):]
        planar = frame.to_plane(aug.vertices)
        assert np.all(signed_areas(planar, strip) > 0)


def test_virtual_boundary_non_star_outline_still_valid():
    v, f = bent_strip(24, 3, sweep_deg=330)
    m = Mesh.from_arrays(v, f)
    result = flatten(m, FlattenOptions(n_v=48, relax="none"))
    Mesh.from_arrays(result.augmented.vertices, result.augmented.faces)
    assert result.metrics.flipped_faces == 0


def test_virtual_boundary_rejects_small_n_v():
    with pytest.raises(errors.InvalidOption):
        FlattenOptions(n_v=2)


def test_radius_inside_boundary_warns():
    v, f = polar_disk(3, 16)
    result = flatten(Mesh.from_arrays(v, f), FlattenOptions(radius=0.5, relax="none"))
    assert any("does not enclose" in w for w in result.warnings)
    assert result.metrics.flipped_faces == 0


# --- the virtual nodes' layout (Eq. 9) -----------------------------------------------------

def _wrapped_deg(angles: np.ndarray) -> np.ndarray:
    """Angles in degrees brought into [-180, 180)."""
    return np.mod(np.asarray(angles) + 180.0, 360.0) - 180.0


def _check_ring(ring: np.ndarray, centre: np.ndarray, axes: np.ndarray, normal: np.ndarray,
                r_v: float) -> None:
    """The nodes ``ring : (n_v, 3)`` lie in the plane through ``centre`` normal to
    ``normal``, at ``r_v`` from it, node k at 225 + k 360 / n_v degrees in ``axes``."""
    n_v = len(ring)
    d = ring - centre
    np.testing.assert_allclose(d @ normal, 0.0, atol=1e-12)  # in the plane
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), r_v, rtol=1e-12)  # one radius
    angles = np.degrees(np.arctan2(d @ axes[1], d @ axes[0]))
    expected = boundary.START_ANGLE_DEG + 360.0 * np.arange(n_v) / n_v
    assert boundary.START_ANGLE_DEG == 225.0  # the worked example's (Eq. 15) start
    np.testing.assert_allclose(_wrapped_deg(angles - expected), 0.0, atol=1e-9)
    # The same without any axes: equal chords all round, the closing one included (a
    # polygon whose angles do not add up to 360 degrees fails here), each turning
    # anticlockwise about the normal, and the nodes' centroid the centre.
    chords = np.linalg.norm(np.roll(d, -1, axis=0) - d, axis=1)
    np.testing.assert_allclose(chords, 2 * r_v * np.sin(np.pi / n_v), rtol=1e-12)
    np.testing.assert_allclose(np.cross(d, np.roll(d, -1, axis=0)) @ normal,
                               r_v ** 2 * np.sin(2 * np.pi / n_v), rtol=1e-9)
    np.testing.assert_allclose(d.mean(axis=0), 0.0, atol=1e-12 * r_v)


@pytest.mark.parametrize("n_v", [3, 4, 7, 8, 64])
def test_virtual_nodes_in_the_xy_frame(surf1, n_v):
    """frame="xy" (the paper's layout of Surf1): the nodes in the plane z = 0 of its
    boundary, about the boundary's centroid, the x axis at 0 degrees."""
    m = Mesh.from_arrays(*surf1, index_base=1)
    r_v = boundary.virtual_radius(m.area, "default")
    result = flatten(m, FlattenOptions(n_v=n_v, frame="xy", relax="none"))
    aug = result.augmented
    assert aug.radius == pytest.approx(r_v) and len(aug.virtual_uv) == n_v
    centre = m.vertices[m.boundary_loop].mean(axis=0)
    assert centre[2] == 0.0
    np.testing.assert_allclose(aug.frame.axes, np.eye(3)[:2])
    ring = aug.vertices[aug.virtual]
    _check_ring(ring, centre, np.eye(3)[:2], np.array([0.0, 0.0, 1.0]), r_v)
    # The fixed planar polygon is that circle (and the solve kept the nodes on it).
    np.testing.assert_allclose(aug.virtual_uv, ring[:, :2] - centre[:2], atol=1e-12)
    np.testing.assert_allclose(result.augmented_uv[aug.virtual], aug.virtual_uv)


@pytest.mark.parametrize("n_v", [5, 8, 64])
def test_virtual_nodes_in_the_fitted_frame_of_a_tilted_patch(n_v):
    """frame="fitted" on a cap turned and moved in space: the nodes lie in the plane of
    its rim, at r_v from the rim's centre, anticlockwise about the faces' side."""
    v, f = sphere_cap(4, 16, cap_deg=40)
    rot = np.linalg.qr(np.random.default_rng(5).normal(size=(3, 3)))[0]
    if np.linalg.det(rot) < 0:
        rot[:, 0] *= -1
    shift = np.array([5.0, -2.0, 1.0])
    m = Mesh.from_arrays(v @ rot.T + shift, f)
    axis = rot @ [0.0, 0.0, 1.0]  # the cap's axis, on its faces' side
    centre = shift + np.cos(np.deg2rad(40)) * axis  # the rim's centre
    result = flatten(m, FlattenOptions(n_v=n_v, radius=1.5, frame="fitted", relax="none"))
    aug = result.augmented
    frame = aug.frame
    np.testing.assert_allclose(frame.origin, centre, atol=1e-12)
    np.testing.assert_allclose(frame.axes @ frame.axes.T, np.eye(2), atol=1e-12)
    assert np.cross(*frame.axes) @ axis == pytest.approx(1.0)  # anticlockwise seen from
    ring = aug.vertices[aug.virtual]  # the faces' side
    _check_ring(ring, centre, frame.axes, axis, 1.5)
    np.testing.assert_allclose(aug.virtual_uv, frame.to_plane(ring), atol=1e-12)
    # the rim is in that plane too: the circle is concentric with it
    rim = m.vertices[m.boundary_loop] - centre
    np.testing.assert_allclose(rim @ axis, 0.0, atol=1e-12)
    assert result.metrics.flipped_faces == 0


@pytest.mark.parametrize("n_v", [5, 16, 64])
def test_the_shared_patch_system_solves_the_virtual_map_of_the_whole_laplacian(n_v):
    """:class:`PatchSystem`'s virtual map (the annulus's rim rows summed into the patch's
    shared Laplacian, :class:`..._Rim`) is the map of the augmented mesh's own Laplacian,
    with holes filled, for each ``n_v`` (the strip's walk and the rim's layout are the
    compiled :func:`flatten_core._assembly.annulus_strip` and ``rim_arrays``)."""
    from flatten_core.maps.initial import patch_loops, virtual_map
    from flatten_core.maps.patch_system import PatchSystem
    from tests.meshgen import plate_with_holes

    mesh = Mesh.from_arrays(*plate_with_holes())  # (lifted off the plane: a curved map)
    mesh = Mesh.from_arrays(mesh.vertices + [[0, 0, 1]] * (mesh.vertices[:, :1] ** 2),
                            mesh.faces)
    loops = patch_loops(mesh)
    assert len(loops) == 3
    frame = boundary.fit_frame(mesh.vertices, loops[0])
    r = boundary.virtual_radius(mesh.area, "default")
    system = PatchSystem(mesh, "inverse_distance", loops)
    for radius in (r, 1.5 * r):  # a second radius refactorises the kept factor
        aug, shared = virtual_map(mesh, n_v, radius, frame, "inverse_distance", loops=loops,
                                  system=system)
        _, whole = virtual_map(mesh, n_v, radius, frame, "inverse_distance", loops=loops)
        np.testing.assert_allclose(shared, whole, rtol=0, atol=1e-12 * radius)
        assert shared.shape == (len(aug.vertices), 2)


def test_extended_edges_are_the_unique_sorted_sides_of_the_virtual_faces():
    """``extended_edges`` appends the sides touching a virtual vertex, each once, ascending
    and in lexicographic order (``np.unique(axis=0)``'s), to the patch's own edges."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        n, n_v = int(rng.integers(1, 30)), int(rng.integers(0, 20))
        faces = rng.integers(0, n + n_v, (int(rng.integers(0, 40)), 3))
        edges = rng.integers(0, n, (int(rng.integers(0, 5)), 2))
        strip = faces[faces.max(axis=1) >= n]
        sides = np.stack([strip, np.roll(strip, -1, axis=1)], axis=2).reshape(-1, 2)
        sides = np.sort(sides[(sides >= n).any(axis=1)], axis=1)
        want = np.concatenate([edges, np.unique(sides, axis=0)]).astype(np.int64)
        got = boundary.extended_edges(faces, n, edges)
        assert got.dtype == np.int64
        np.testing.assert_array_equal(got, want)
