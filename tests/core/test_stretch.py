"""The stretch-minimising re-solve of a barycentric map (flatten_core.maps.stretch)."""

from __future__ import annotations

import numpy as np
import pytest

from flatten_core import FlattenOptions, Mesh, flatten, shapes
from flatten_core.maps import boundary, stretch, weights
from flatten_core.mesh.geometry import signed_areas
from flatten_core.metrics import area_error, shape_error


def _errors(mesh, uv):
    return area_error(mesh.vertices, mesh.faces, uv) + shape_error(mesh.vertices, mesh.faces, uv)


def _circle_system(mesh):
    r = float(np.sqrt(mesh.area / np.pi))
    fixed_uv = boundary.circle_boundary(mesh.vertices, mesh.boundary_loop, r)
    w = weights.edge_weight_matrix(mesh.vertices, mesh.faces, "inverse_distance")
    uv = flatten(mesh, FlattenOptions(method="fixed_circle", relax="none")).uv
    return w, fixed_uv, uv


def test_vertex_stretch_is_one_where_isometric():
    v, f = shapes.height_field(n=6)
    flat = np.column_stack([v[:, :2], np.zeros(len(v))])
    assert np.allclose(stretch.vertex_stretch(flat, f, flat[:, :2]), 1.0)
    # the plane shrunk by 2 in both directions: the map back onto the surface stretches 2x
    assert np.allclose(stretch.vertex_stretch(flat, f, 0.5 * flat[:, :2]), 2.0)


def test_a_deep_cap_opens_without_a_flip_and_keeps_the_circle():
    mesh = Mesh.from_arrays(*shapes.sphere_cap(n=16, half_angle=1.3))
    w, fixed_uv, uv0 = _circle_system(mesh)
    uv, solves = stretch.stretch_minimising(mesh.vertices, mesh.faces, w, mesh.boundary_loop,
                                            fixed_uv, uv0)
    assert solves >= 2
    assert _errors(mesh, uv) < 0.8 * _errors(mesh, uv0)
    assert np.all(signed_areas(uv, mesh.faces) > 0)
    np.testing.assert_allclose(uv[mesh.boundary_loop], fixed_uv)


def test_a_flat_disk_is_left_alone_when_nothing_improves():
    v, f = shapes.height_field(n=8)
    mesh = Mesh.from_arrays(np.column_stack([v[:, :2], np.zeros(len(v))]), f)
    w, fixed_uv, uv0 = _circle_system(mesh)
    uv, _ = stretch.stretch_minimising(mesh.vertices, mesh.faces, w, mesh.boundary_loop,
                                       fixed_uv, uv0)
    assert _errors(mesh, uv) <= _errors(mesh, uv0)


@pytest.mark.parametrize("relax", ["spring", "metric"])
def test_the_pipeline_reports_its_stretch_solves(relax):
    mesh = Mesh.from_arrays(*shapes.sphere_cap(n=14, half_angle=1.3))
    result = flatten(mesh, FlattenOptions(relax=relax, relax_time_limit="none",
                                          relax_start="method"))
    assert result.relax.stretch_solves >= 1
    assert result.metrics.flipped_faces == 0
    arap = flatten(mesh, FlattenOptions(relax="arap", relax_start="method"))
    assert arap.relax.stretch_solves == 0  # the pure releases start from the map as it is
