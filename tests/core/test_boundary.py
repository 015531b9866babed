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
