"""E_S, E_C and local distortion against maps whose answer is known analytically."""

from __future__ import annotations

import numpy as np
import pytest

from flatten_core import Mesh, metrics, shapes
from flatten_core.metrics import measure, shape_error
from tests.meshgen import grid_patch


def test_identity_map_has_zero_error():
    v, f = grid_patch(5, 4, rng=np.random.default_rng(0), jitter=0.2)
    m = metrics.measure(v, f, v[:, :2])
    assert m.area_error == pytest.approx(0, abs=1e-14)
    assert m.shape_error == pytest.approx(0, abs=1e-14)
    assert m.strain_max == pytest.approx(0, abs=1e-14)
    assert m.flipped_faces == 0


@pytest.mark.parametrize("s", [0.5, 1.3])
def test_uniform_scaling(s):
    """Scaling by s: every area by s^2, every length by s."""
    v, f = grid_patch(4, 4)
    m = metrics.measure(v, f, s * v[:, :2])
    assert m.area_error == pytest.approx(abs(s * s - 1))
    assert m.shape_error == pytest.approx(abs(s - 1))
    assert m.shape_error_unique_edges == pytest.approx(abs(s - 1))
    np.testing.assert_allclose(m.face_area_ratio, s * s)
    np.testing.assert_allclose(m.edge_strain, s - 1)
    assert m.strain_p95 == pytest.approx(abs(s - 1))


def test_shape_error_counts_interior_edges_twice():
    """Two triangles sharing one edge; only the shared edge is stretched (by 0.5 of 1)."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    f = np.array([[0, 1, 2], [1, 3, 2]])
    uv = v[:, :2].copy()
    uv[[1, 2]] += [[0.25, -0.25], [-0.25, 0.25]]  # diagonal 1-2: sqrt2 -> 1.5 sqrt2
    l_sum_tri = 4 + 2 * np.sqrt(2)
    l_sum_unique = 4 + np.sqrt(2)
    d = 0.5 * np.sqrt(2)
    # Edges 0-1, 0-2, 1-3, 2-3 change too; compute them.
    moved = np.array([np.linalg.norm(uv[a] - uv[b]) for a, b in [(0, 1), (0, 2), (1, 3),
                                                                  (2, 3)]])
    rest = np.abs(moved - 1).sum()
    m = metrics.measure(v, f, uv)
    assert m.shape_error == pytest.approx((2 * d + rest) / l_sum_tri)
    assert m.shape_error_unique_edges == pytest.approx((d + rest) / l_sum_unique)


def test_flipped_faces_counted():
    v, f = grid_patch(2, 2)
    uv = v[:, :2].copy()
    uv[:, 0] *= -1  # a mirror flips every face
    assert metrics.flipped_faces(uv, f) == len(f)
    assert metrics.flipped_faces(v[:, :2], f) == 0


def test_measure_from_edge_counts_matches_the_face_edge_sums():
    # E_C's sums over every face's three edges, read off the unique edges weighted by
    # their face counts, equal the direct sums; with or without the mesh's cached edge
    # data (the pipeline passes it, the service's job results re-measure without) the
    # figures are identical to the last bit.
    v, f = shapes.sphere_cap(n=12)
    mesh = Mesh.from_arrays(v, f)
    rng = np.random.default_rng(5)
    uv = mesh.vertices[:, :2] * rng.uniform(0.8, 1.2, (mesh.n_vertices, 2))
    direct = measure(mesh.vertices, mesh.faces, uv, mesh.edges)
    reused = measure(mesh.vertices, mesh.faces, uv, mesh.edges, face_areas=mesh.face_areas,
                     edge_lengths=mesh.edge_lengths, edge_face_counts=mesh.edge_face_counts)
    assert reused.shape_error == pytest.approx(direct.shape_error, rel=1e-12)
    assert reused.shape_error == pytest.approx(shape_error(mesh.vertices, mesh.faces, uv),
                                               rel=1e-12)
    assert reused.summary() == direct.summary()
    assert measure(mesh.vertices, mesh.faces, uv).summary() == direct.summary()
    with pytest.raises(ValueError):
        measure(mesh.vertices, mesh.faces, uv, mesh.edges[::-1])


def _random_map():
    """A jittered patch (area not 1) and a map that changes every face differently."""
    v, f = grid_patch(6, 5, rng=np.random.default_rng(1), jitter=0.2)
    v = v * [2.7, 1.9, 1.0]
    rng = np.random.default_rng(2)
    uv = v[:, :2] * rng.uniform(0.7, 1.3, (len(v), 2)) + rng.normal(0, 0.01, (len(v), 2))
    return v, f, uv


def test_metric_functions_agree_with_measure_and_their_definitions():
    v, f, uv = _random_map()
    m = measure(v, f, uv)
    a3 = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]),
                              axis=1)
    e1, e2 = uv[f[:, 1]] - uv[f[:, 0]], uv[f[:, 2]] - uv[f[:, 0]]
    a2 = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    want_es = np.abs(a3 - a2).sum() / a3.sum()  # Eq. 10
    assert a3.sum() != pytest.approx(1.0)  # so a product is told from a quotient
    assert metrics.area_error(v, f, uv) == pytest.approx(want_es, rel=1e-12)
    assert m.area_error == pytest.approx(want_es, rel=1e-12)
    np.testing.assert_allclose(metrics.face_area_ratio(v, f, uv), a2 / a3, rtol=1e-12)
    np.testing.assert_allclose(m.face_area_ratio, a2 / a3, rtol=1e-12)
    edges = m.edges
    l3 = np.linalg.norm(v[edges[:, 0]] - v[edges[:, 1]], axis=1)
    l2 = np.linalg.norm(uv[edges[:, 0]] - uv[edges[:, 1]], axis=1)
    np.testing.assert_allclose(metrics.edge_strain(v, uv, edges), (l2 - l3) / l3, rtol=1e-12)
    np.testing.assert_allclose(m.edge_strain, (l2 - l3) / l3, rtol=1e-12)
    want_unique = np.abs(l3 - l2).sum() / l3.sum()
    assert metrics.shape_error_unique_edges(v, f, uv) == pytest.approx(want_unique, rel=1e-12)
    assert metrics.shape_error_unique_edges(v, f, uv, edges) == pytest.approx(want_unique,
                                                                             rel=1e-12)
    assert m.strain_p95 == pytest.approx(np.percentile(np.abs((l2 - l3) / l3), 95), rel=1e-12)
    assert m.strain_max == pytest.approx(np.abs((l2 - l3) / l3).max(), rel=1e-12)


def test_a_collapsed_face_counts_as_flipped():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    f = np.array([[0, 1, 2], [1, 3, 2]])
    uv = v[:, :2].copy()
    uv[3] = [0.5, 0.5]  # on the diagonal 1-2: face 1 has zero area
    assert metrics.flipped_faces(uv, f) == 1
    assert measure(v, f, uv).flipped_faces == 1
    uv[3] = [0.25, 0.25]  # past it, turned over: a small negative area (|2A| < 1)
    assert metrics.flipped_faces(uv, f) == 1 and measure(v, f, uv).flipped_faces == 1


def test_metrics_are_frozen():
    import dataclasses

    v, f, uv = _random_map()
    with pytest.raises(dataclasses.FrozenInstanceError):
        measure(v, f, uv).area_error = 0.0


def test_signed_areas_are_the_cross_products_of_the_face_edges_to_the_bit():
    """``signed_areas`` (by coordinate columns) is half the cross product
    ``(b - a) x (c - a)`` of each face's rows, the same sums to the bit (signed zeros
    included), whatever the index dtype and memory layout; positive anticlockwise."""
    from flatten_core.mesh.geometry import signed_areas

    rng = np.random.default_rng(6)
    for t in range(200):
        n, m = int(rng.integers(3, 60)), int(rng.integers(0, 80))
        uv = rng.standard_normal((n, 2)) * 10.0 ** rng.uniform(-6, 6)
        uv[rng.integers(0, n, 3)] = 0.0
        uv[rng.integers(0, n, 2)] *= -0.0
        faces = rng.integers(0, n, (m, 3))
        faces = faces.astype(np.int32) if t % 3 == 0 else faces
        faces = np.asfortranarray(faces) if t % 4 == 0 else faces
        a, b, c = uv[faces[:, 0]], uv[faces[:, 1]], uv[faces[:, 2]]
        u, v = b - a, c - a
        want = 0.5 * (u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])
        got = signed_areas(np.asfortranarray(uv) if t % 5 == 0 else uv, faces)
        assert got.dtype == np.float64 and got.tobytes() == want.tobytes()
    square = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 3.0]])
    assert signed_areas(square, np.array([[0, 1, 2], [0, 2, 1]])).tolist() == [3.0, -3.0]


def test_percentile_is_numpys_to_the_bit():
    """The metrics' percentile is np.percentile's (linear method) to the bit: sizes from
    one value up, ties, repeated values, a NaN."""
    from flatten_core.metrics import percentile

    rng = np.random.default_rng(0)
    for n in [*range(1, 60), 257, 4097]:
        for kind in range(3):
            x = np.abs(rng.normal(size=n)) * 10.0 ** float(rng.integers(-6, 3))
            if kind == 1:
                x = np.round(x, 1)
            elif kind == 2:
                x[:] = x[0]
            for q in (95, 50, 5, 100, 0, 99.9):
                assert percentile(x, q) == float(np.percentile(x, q))
    assert np.isnan(percentile(np.array([1.0, np.nan, 2.0]), 95))
