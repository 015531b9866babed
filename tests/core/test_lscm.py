"""LSCM: exact on developable patches, true scale, oriented, never collapsed."""

from __future__ import annotations

import numpy as np
import pytest

from flatten_core import FlattenOptions, Mesh, flatten, shapes
from flatten_core.maps import weights
from flatten_core.maps.lscm import farthest_boundary_pair, lscm
from flatten_core.metrics import measure, signed_areas


def _mesh(vertices, faces) -> Mesh:
    return Mesh.from_arrays(vertices, faces)


def test_lscm_flat_patch_is_congruent():
    rng = np.random.default_rng(7)
    x, y = np.meshgrid(np.linspace(0, 3, 8), np.linspace(0, 1, 6), indexing="ij")
    xy = np.stack([x.reshape(-1), y.reshape(-1)], 1)
    inner = np.all((xy > 0) & (xy < [3, 1]), axis=1)
    xy[inner] += rng.uniform(-0.05, 0.05, (inner.sum(), 2))
    mesh = _mesh(np.concatenate([xy, np.zeros((len(xy), 1))], 1), shapes.grid_faces(8, 6))
    uv = lscm(mesh.vertices, mesh.faces, mesh.boundary_loop)
    d3 = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    d2 = np.linalg.norm(uv[:, None] - uv[None], axis=2)
    np.testing.assert_allclose(d2, d3, atol=1e-9)
    assert np.all(signed_areas(uv, mesh.faces) > 0)


@pytest.mark.parametrize("make", [shapes.cylinder_strip, shapes.cone_sector])
def test_lscm_developable_is_isometric(make):
    mesh = _mesh(*make())
    uv = lscm(mesh.vertices, mesh.faces, mesh.boundary_loop)
    m = measure(mesh.vertices, mesh.faces, uv)
    assert m.area_error < 1e-9 and m.shape_error < 1e-9
    assert m.flipped_faces == 0


def test_lscm_true_scale_on_curved_patch():
    mesh = _mesh(*shapes.sphere_cap(n=16, radius=5.0))
    uv = lscm(mesh.vertices, mesh.faces, mesh.boundary_loop)
    planar_area = 0.5 * signed_areas(uv, mesh.faces).sum() * 2.0
    assert planar_area == pytest.approx(mesh.area, rel=1e-9)
    m = measure(mesh.vertices, mesh.faces, uv)
    assert m.flipped_faces == 0
    assert m.strain_max < 0.5  # no collapse: every edge keeps a sizeable length


def test_lscm_reversed_loop_gives_the_same_orientation():
    mesh = _mesh(*shapes.saddle(n=8))
    a = lscm(mesh.vertices, mesh.faces, mesh.boundary_loop)
    b = lscm(mesh.vertices, mesh.faces, mesh.boundary_loop[::-1])
    assert np.all(signed_areas(a, mesh.faces) > 0)
    np.testing.assert_allclose(np.abs(signed_areas(b, mesh.faces)),
                               signed_areas(a, mesh.faces), rtol=1e-8)
    assert np.all(signed_areas(b, mesh.faces) > 0)


def test_cotangent_laplacian_is_the_dirichlet_stiffness():
    """LSCM's conformal energy is built on it: u^T K u is the Dirichlet integral of u."""
    v, f = shapes.saddle(n=6)
    k = weights.laplacian(weights.cotangent(v, f))
    np.testing.assert_allclose(np.asarray(k.sum(axis=1)).ravel(), 0.0, atol=1e-12)
    np.testing.assert_allclose((k - k.T).toarray(), 0.0, atol=1e-14)
    # u = x on a planar patch: Dirichlet integral = area
    xy = np.stack([v[:, 0], v[:, 1], 0 * v[:, 0]], 1)
    kp = weights.laplacian(weights.cotangent(xy, f))
    assert xy[:, 0] @ kp @ xy[:, 0] == pytest.approx(4.0)  # [-1, 1]^2


def test_farthest_boundary_pair_spans_the_patch():
    v, f = shapes.cylinder_strip()
    mesh = _mesh(v, f)
    a, b = farthest_boundary_pair(mesh.vertices, mesh.boundary_loop)
    d = np.linalg.norm(mesh.vertices[a] - mesh.vertices[b])
    p = mesh.vertices[mesh.boundary_loop]
    assert d >= 0.95 * np.linalg.norm(p[:, None] - p[None], axis=2).max()


def test_flatten_method_lscm_reports_no_virtual_boundary():
    result = flatten(_mesh(*shapes.cone_sector()), FlattenOptions(method="lscm",
                                                                   relax="none"))
    assert result.augmented is None
    assert result.options["n_v"] is None
    assert result.metrics.area_error < 1e-9
