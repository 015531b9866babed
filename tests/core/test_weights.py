"""Edge weights: positivity, symmetry, row sums and the precision each one promises."""

from __future__ import annotations

import numpy as np
import pytest

from flatten_core.maps import weights
from flatten_core.solve import solve_dirichlet
from tests.meshgen import delaunay_disk, grid_patch


@pytest.mark.parametrize("kind", ["uniform", "inverse_distance", "mean_value"])
def test_weights_positive_and_rows_normalise(kind):
    v, f = delaunay_disk(40, 16, np.random.default_rng(3), height=lambda x, y: x * y)
    w = weights.edge_weight_matrix(v, f, kind)
    assert w.min() >= 0 and np.all(w.data > 0)
    lam = weights.barycentric_matrix(w)
    np.testing.assert_allclose(np.asarray(lam.sum(axis=1)).ravel(), 1.0)
    assert weights.is_symmetric_kind(kind) == (abs(w - w.T).max() < 1e-12)


def test_inverse_distance_values():
    v = np.array([[0, 0, 0], [2, 0, 0], [0, 4, 0]], float)
    w = weights.inverse_distance(v, np.array([[0, 1, 2]])).toarray()
    assert w[0, 1] == pytest.approx(0.5) and w[0, 2] == pytest.approx(0.25)
    assert w[1, 2] == pytest.approx(1 / np.sqrt(20))


def test_laplacian_rows_sum_to_zero():
    v, f = grid_patch(4, 4)
    lap = weights.laplacian(weights.edge_weight_matrix(v, f, "cotangent"))
    np.testing.assert_allclose(np.asarray(lap.sum(axis=1)).ravel(), 0.0, atol=1e-12)


@pytest.mark.parametrize("kind", ["mean_value", "cotangent"])
def test_linear_precision_on_planar_mesh(kind):
    """Mean value and cotangent weights reproduce a planar mesh from its own boundary."""
    v, f = delaunay_disk(60, 24, np.random.default_rng(5))
    lap = weights.laplacian(weights.edge_weight_matrix(v, f, kind))
    rim = np.arange(24)
    uv, _ = solve_dirichlet(lap, rim, v[rim, :2], weights.is_symmetric_kind(kind))
    np.testing.assert_allclose(uv, v[:, :2], atol=1e-9)


def test_uniform_has_no_linear_precision():
    """The basic method moves interior vertices of an irregular planar mesh."""
    v, f = delaunay_disk(60, 24, np.random.default_rng(5))
    lap = weights.laplacian(weights.edge_weight_matrix(v, f, "uniform"))
    uv, _ = solve_dirichlet(lap, np.arange(24), v[:24, :2], True)
    assert np.abs(uv - v[:, :2]).max() > 1e-3


def test_cotangent_pairs_are_half_the_cotangents_of_the_angles():
    """The compiled pass against numpy's gathers on a curved grid: each corner's slot
    holds the edge of its next and previous corners and half the cotangent of its angle."""
    from flatten_core.maps.weights import cotangent_pairs

    rng = np.random.default_rng(5)
    x, y = np.meshgrid(np.linspace(0, 1, 7), np.linspace(0, 1, 6))
    v = np.column_stack([x.ravel(), y.ravel(), 0.3 * np.sin(3 * x.ravel()) * y.ravel()])
    v[:, :2] += 0.02 * rng.normal(size=(len(v), 2))
    i0 = np.arange(42).reshape(6, 7)
    a, b, c, d = i0[:-1, :-1].ravel(), i0[:-1, 1:].ravel(), i0[1:, :-1].ravel(), i0[1:, 1:].ravel()
    f = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    i, j, w = cotangent_pairs(v, f)
    p = v[f]
    e_next = np.roll(p, -1, axis=1) - p
    e_prev = np.roll(p, 1, axis=1) - p
    cos = np.einsum("mcd,mcd->mc", e_next, e_prev)
    sin = np.linalg.norm(np.cross(e_next, e_prev), axis=2)
    np.testing.assert_array_equal(i, np.roll(f, -1, axis=1).reshape(-1))
    np.testing.assert_array_equal(j, np.roll(f, 1, axis=1).reshape(-1))
    np.testing.assert_allclose(w, (0.5 * cos / sin).reshape(-1), rtol=1e-14, atol=0)
    assert i.dtype == f.dtype


def test_the_weight_matrix_is_scipys_sum_of_its_triangles_to_the_bit():
    """``_symmetric``'s compiled route gives scipy's ``U + U.T`` (dtypes, pattern, values,
    canonical format) on distinct edges; repeated edges, loops and zero weights (which
    scipy sums or drops) come out as scipy has them too."""
    import scipy.sparse as sp

    rng = np.random.default_rng(5)
    for t in range(300):
        n = int(rng.integers(2, 40))
        e = rng.integers(0, n, (int(rng.integers(1, 3 * n)), 2))
        if t % 3:
            e = e[e[:, 0] != e[:, 1]]
        if t % 2:  # distinct pairs
            key = np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1])
            e = e[np.sort(np.unique(key, return_index=True)[1])]
        w = rng.uniform(0.1, 3.0, len(e))
        if t % 7 == 0 and len(w):
            w[0] = 0.0
        got = weights._symmetric(n, e, w)
        lo, hi = np.minimum(e[:, 0], e[:, 1]), np.maximum(e[:, 0], e[:, 1])
        upper = sp.csr_matrix((w, (lo, hi)), shape=(n, n))
        want = (upper + upper.T).tocsr()
        for a, b in ((got.indptr, want.indptr), (got.indices, want.indices)):
            assert a.dtype == b.dtype
            np.testing.assert_array_equal(a, b)
        assert got.data.tobytes() == want.data.tobytes()
        assert got.has_canonical_format == want.has_canonical_format
