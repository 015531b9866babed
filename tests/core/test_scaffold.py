"""The scaffold release keeps a slit patch's pattern one-to-one (flatten_core.release.scaffold)."""

import numpy as np
import pytest

from flatten_core import FlattenOptions, shapes
from flatten_core.cutting.darts import cut_along
from flatten_core.mesh import Mesh
from flatten_core.pipeline import _flatten_patch
from flatten_core.release.flip_guard import boundary_self_overlaps, signed_double_areas
from flatten_core.release.scaffold import Scaffold, frame_points, scaffold_faces


def _slit_saddle(n: int = 21, amplitude: float = 0.3) -> Mesh:
    """A saddle ``z = a (x^2 - y^2)`` slit from its edge's middle to its centre: its
    excess angle makes a free pattern lay the slit's sides over each other."""
    v, f = shapes.height_field(n)[:2]
    v = np.c_[v[:, 0], v[:, 1], amplitude * (v[:, 0] ** 2 - v[:, 1] ** 2)]
    mesh = Mesh(v, f)
    c = n // 2
    path = np.array([c + n * k for k in range(c + 1)])
    faces, _ = cut_along(mesh.faces, mesh.n_vertices, path)
    return Mesh(mesh.vertices[np.r_[np.arange(mesh.n_vertices), path[:-1]]], faces)


def test_scaffold_fills_the_gap_between_the_pattern_and_its_frame():
    mesh = Mesh(*shapes.height_field(9)[:2])
    uv = mesh.vertices[:, :2].copy()
    frame = frame_points(uv)
    faces = scaffold_faces(uv, mesh.loops, frame)
    both = np.concatenate([uv, frame])
    area = signed_double_areas(both, faces)
    assert np.all(area > 0)  # counter-clockwise
    box = np.ptp(frame, axis=0).prod()
    pattern = signed_double_areas(uv, mesh.faces).sum() / 2
    assert area.sum() / 2 + pattern == pytest.approx(box, rel=1e-12)
    assert set(np.unique(faces[faces < len(uv)])) <= set(mesh.loops[0].tolist())


def test_scaffold_energy_is_zero_at_rest_and_its_gradient_is_exact():
    mesh = Mesh(*shapes.height_field(8)[:2])
    uv = mesh.vertices[:, :2].copy()
    scaffold = Scaffold(mesh.loops, len(uv))
    scaffold.rebuild(uv, 1.0)
    assert abs(scaffold.energy(uv)) < 1e-12
    rng = np.random.default_rng(0)
    x = uv + 0.01 * rng.standard_normal(uv.shape)
    d = rng.standard_normal(uv.shape)
    h = 1e-6
    numeric = (scaffold.energy(x + h * d) - scaffold.energy(x - h * d)) / (2 * h)
    assert (scaffold.gradient(x) * d).sum() == pytest.approx(numeric, rel=1e-5)
    assert scaffold.energy(uv * [1.0, -1.0]) == np.inf  # mirrored: every face inverted


def test_injective_release_keeps_a_slit_saddle_one_to_one():
    """Without the scaffold the release lays the slit's sides over each other (the
    saddle's excess angle); with it they stay apart and no face flips."""
    mesh = _slit_saddle()
    options = FlattenOptions(relax_time_limit="none")
    free = _flatten_patch(mesh, options)
    held = _flatten_patch(mesh, options, injective=True)
    assert boundary_self_overlaps(free.uv, free.loops)
    assert not boundary_self_overlaps(held.uv, held.loops)
    assert held.metrics.flipped_faces == 0
    assert held.relax.stop in ("tolerance", "iterations")


def test_thin_scaffold_faces_take_an_equilateral_rest_shape():
    """A sliver's own gradients are near-singular; below the threshold it gets those of an
    equilateral triangle of the threshold's area (libigl's adjusted_grad), which map that
    triangle to itself."""
    from flatten_core.release.scaffold import _gradients_2d

    points = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 1e-9], [0.0, 1.0]])
    faces = np.array([[0, 1, 2], [0, 1, 3]])
    g = _gradients_2d(points, faces, 1e-3)
    np.testing.assert_allclose(g.sum(axis=1), 0.0, atol=1e-9)  # partition of unity
    side = np.sqrt(2e-3 / np.sqrt(3.0))
    eq = np.array([[0.0, 0.0], [side, 0.0], [0.5 * side, 0.5 * np.sqrt(3.0) * side]])
    np.testing.assert_allclose(eq.T @ g[0], np.eye(2), atol=1e-12)
    np.testing.assert_allclose(points[faces[1]].T @ g[1], np.eye(2), atol=1e-12)
