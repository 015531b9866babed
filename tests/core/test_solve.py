"""Accuracy of every installed solver backend, symmetric and not, and their agreement."""

from __future__ import annotations

import gc
import weakref

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from flatten_core import errors
from flatten_core.maps import weights
from flatten_core.mesh.topology import boundary_loops
from flatten_core.solve import (
    AUTO_ORDER,
    BACKENDS,
    SMALL_SYSTEM,
    Factorization,
    available_backends,
    dirichlet_system,
    nested_dissection,
    solve_dirichlet,
)

SYMMETRIC = [b for b in available_backends() if b != "cholmod"]


def _grid(side: int, jitter: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Planar triangulated grid on [0, 1]^2 (z = 0), interior vertices optionally jittered."""
    t = np.linspace(0.0, 1.0, side)
    x, y = np.meshgrid(t, t, indexing="xy")
    v = np.stack([x.ravel(), y.ravel(), np.zeros(side * side)], axis=1)
    if jitter:
        inner = (x.ravel() > 0) & (x.ravel() < 1) & (y.ravel() > 0) & (y.ravel() < 1)
        rng = np.random.default_rng(seed)
        v[inner, :2] += jitter / side * rng.uniform(-1, 1, (int(inner.sum()), 2))
    idx = np.arange(side * side).reshape(side, side)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    f = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.int64)
    return v, f


def _interior_system(kind: str, side: int = 24, jitter: float = 0.0):
    v, f = _grid(side, jitter)
    lap = weights.laplacian(weights.edge_weight_matrix(v, f, kind))
    loop = boundary_loops(f)[0]
    return v, f, lap, loop


def _spd(side: int = 24) -> tuple[sp.csc_matrix, np.ndarray]:
    v, f, lap, loop = _interior_system("inverse_distance", side, jitter=0.3)
    free = np.setdiff1d(np.arange(len(v)), loop)
    a = sp.csc_matrix(lap[free][:, free])
    rhs = -(lap[free][:, loop] @ v[loop, :2])
    return a, rhs


def _rel_residual(a, x, b) -> float:
    return float(np.linalg.norm(b - a @ x) / np.linalg.norm(b))


@pytest.mark.parametrize("backend", SYMMETRIC)
def test_factorization_symmetric_residual_small(backend):
    a, rhs = _spd()
    fac = Factorization(a, symmetric=True, backend=backend)
    x = fac.solve(rhs)
    assert fac.backend == backend
    assert x.shape == rhs.shape
    assert _rel_residual(a, x, rhs) <= 1e-10
    assert fac.residual <= 1e-10


@pytest.mark.parametrize("backend", SYMMETRIC)
def test_factorization_backends_agree(backend):
    a, rhs = _spd()
    reference = Factorization(a, symmetric=True, backend="superlu").solve(rhs)
    x = Factorization(a, symmetric=True, backend=backend).solve(rhs)
    assert np.max(np.abs(x - reference)) <= 1e-9 * np.max(np.abs(reference))


@pytest.mark.parametrize("backend", [b for b in SYMMETRIC if b != "amg"])
def test_factorization_refactorise_solves_the_new_values(backend):
    a, rhs = _spd()
    fac = Factorization(a, symmetric=True, backend=backend)
    assert _rel_residual(a, fac.solve(rhs), rhs) <= 1e-10
    d = sp.diags(np.linspace(1.0, 3.0, a.shape[0]))
    b = sp.csc_matrix(d @ a @ d)  # same pattern, other values, still SPD
    fac.refactorise(b)
    assert fac.backend == backend
    x = fac.solve(rhs)
    assert _rel_residual(b, x, rhs) <= 1e-10
    assert _rel_residual(a, x, rhs) > 1e-3  # it is the new matrix's solution


@pytest.mark.skipif("cvxopt" not in SYMMETRIC, reason="cvxopt not installed")
def test_refactorised_in_place_on_its_own_buffers_solves_as_a_fresh_factor():
    """A CSR matrix whose values are rewritten in its own arrays and refactorised (the
    stretch re-solves' and the patch candidates' route) is solved as a fresh factor of
    those values solves it, to the bit, residual included; another matrix of the same
    pattern after it is taken as itself, also when refactorised again on its arrays."""
    a, rhs = _spd()
    a = sp.csr_matrix(a)
    a.sort_indices()
    fac = Factorization(a, symmetric=True, backend="cvxopt")
    assert fac.matrix is not None and np.shares_memory(fac.matrix.data, a.data)
    rng = np.random.default_rng(4)
    original = a.data.copy()
    for _ in range(3):
        d = rng.uniform(1.0, 3.0, a.shape[0])
        rows = np.repeat(np.arange(a.shape[0]), np.diff(a.indptr))
        a.data[:] = original * d[rows] * d[a.indices]  # D A D in place: still SPD
        fac.refactorise(a)
        x = fac.solve(rhs)
        fresh = Factorization(sp.csr_matrix(a.copy()), symmetric=True, backend="cvxopt")
        assert x.tobytes() == fresh.solve(rhs).tobytes()
        assert fac.residual == fresh.residual and _rel_residual(a, x, rhs) <= 1e-10
    other = sp.csr_matrix((original.copy(), a.indices.copy(), a.indptr.copy()), shape=a.shape)
    for step in range(2):  # the second on the arrays the first found its entries in
        other.data *= 1.0 + step
        fac.refactorise(other)
        fresh = Factorization(sp.csr_matrix(other.copy()), True, "cvxopt")
        assert fac.solve(rhs).tobytes() == fresh.solve(rhs).tobytes()


@pytest.mark.parametrize("backend", SYMMETRIC)
def test_factorization_reused_for_new_rhs(backend):
    a, rhs = _spd()
    fac = Factorization(a, symmetric=True, backend=backend)
    rng = np.random.default_rng(3)
    for b in (rhs[:, 0], rng.standard_normal(a.shape[0]), rng.standard_normal((a.shape[0], 3))):
        x = fac.solve(b)
        assert x.shape == b.shape
        assert _rel_residual(a, x, b) <= 1e-10


@pytest.mark.parametrize("backend", SYMMETRIC)
def test_factorization_in_place_solves_in_its_buffer_as_solve_does(backend):
    """The preconditioner's path: the solution written over the buffer, each call anew,
    the same numbers as :meth:`Factorization.solve` without the check."""
    a, rhs = _spd()
    fac = Factorization(a, symmetric=True, backend=backend)
    buffer, solve = fac.in_place(2)
    assert buffer.shape == rhs.shape and buffer.dtype == np.float64
    for b in (rhs, np.random.default_rng(5).standard_normal(rhs.shape)):
        buffer[...] = b
        solve()
        assert np.array_equal(buffer, fac.solve(b, check=False))
        assert _rel_residual(a, buffer, b) <= 1e-10


@pytest.mark.skipif("cvxopt" not in SYMMETRIC, reason="cvxopt is not installed")
def test_simplicial_factor_solves_as_cholmod_does_to_the_bit():
    """The factor a compiled loop solves with (the polish's): the arrays of CHOLMOD's
    simplicial LDL' and its permutation, solved by :func:`.kernels.ldl_solve` in
    CHOLMOD's own order, give CHOLMOD's solution to the bit (columns alone and in chains
    of two and three alike), and the factorisation still solves after handing them over;
    a supernodal factor has none."""
    from flatten_core.release import kernels

    a, rhs = _spd(30)
    fac = Factorization(a, symmetric=True, backend="cvxopt", many_solves=True)
    lp, li, lx, perm = fac.simplicial_factor()
    n = a.shape[0]
    assert lp.shape == (n + 1,) and np.array_equal(np.sort(perm), np.arange(n))
    assert np.all(lx[lp[:-1]] > 0)  # each column led by its entry of D
    counts = np.diff(lp)
    chained = (counts[:-1] == counts[1:] + 1) & (li[lp[:-2] + 1] == np.arange(1, n))
    assert chained.sum() > n // 4  # (the chained branches are run)
    assert {lp.dtype, li.dtype, perm.dtype} == {np.dtype(np.uint32)}  # (as the polish's)
    arrays = (lp, li, lx, perm)
    for b in (rhs, np.random.default_rng(5).standard_normal(rhs.shape) * 1e3):
        x = np.array(b, order="C")
        kernels.ldl_solve(*arrays, x, np.zeros_like(x))
        assert np.array_equal(x, fac.solve(b, check=False))
        assert _rel_residual(a, x, b) <= 1e-10
    again = fac.simplicial_factor()  # (handed over twice: factorised again between)
    assert all(np.array_equal(x, y) for x, y in zip(again, (lp, li, lx, perm), strict=True))
    default = Factorization(a, symmetric=True, backend="cvxopt")  # (CHOLMOD's choice)
    assert default.simplicial_factor() is None
    chosen = default.simplicial_factor(chosen=True)  # (small: CHOLMOD made it simplicial)
    assert all(np.array_equal(x, y) for x, y in zip(chosen, (lp, li, lx, perm), strict=True))


def test_factorization_nonsymmetric_superlu_residual_small():
    v, f, lap, loop = _interior_system("mean_value", jitter=0.3)
    free = np.setdiff1d(np.arange(len(v)), loop)
    a = lap[free][:, free]
    assert abs(a - a.T).max() > 1e-3  # really non-symmetric
    rhs = -(lap[free][:, loop] @ v[loop, :2])
    fac = Factorization(a, symmetric=False)
    assert fac.backend == "superlu"
    assert _rel_residual(a, fac.solve(rhs), rhs) <= 1e-10


@pytest.mark.parametrize("backend", [b for b in SYMMETRIC if b != "superlu"])
def test_factorization_cholesky_rejects_nonsymmetric(backend):
    a, _ = _spd(8)
    with pytest.raises(errors.InvalidOption):
        Factorization(a, symmetric=False, backend=backend)


def test_factorization_unknown_backend_rejected():
    a, _ = _spd(8)
    with pytest.raises(errors.InvalidOption) as info:
        Factorization(a, symmetric=True, backend="umfpack")
    assert info.value.code == "invalid_option"


def test_factorization_auto_is_first_available():
    big = sp.diags([-np.ones(SMALL_SYSTEM - 1), 2.5 * np.ones(SMALL_SYSTEM),
                    -np.ones(SMALL_SYSTEM - 1)], [-1, 0, 1], format="csc")
    expected = next(b for b in AUTO_ORDER if b in available_backends())
    assert Factorization(big, symmetric=True).backend == expected
    a, _ = _spd(8)  # small: a self-contained wheel first (no BLAS threads to wake)
    wheels = [b for b in ("cvxopt", "sksparse_minimal") if b in available_backends()]
    small = wheels[0] if wheels else expected
    assert Factorization(a, symmetric=True).backend == small
    assert set(available_backends()) <= set(BACKENDS)
    assert "superlu" in available_backends()


@pytest.mark.parametrize("backend", SYMMETRIC)
def test_factorization_singular_raises_solver_failed(backend):
    # Two vertices joined to each other only: a Laplacian block with a null vector.
    a = sp.csc_matrix(np.array([[1.0, -1.0, 0.0], [-1.0, 1.0, 0.0], [0.0, 0.0, 2.0]]))
    with pytest.raises(errors.SolverFailed):
        Factorization(a, symmetric=True, backend=backend).solve(np.array([1.0, 0.0, 1.0]))


@pytest.mark.parametrize("kind, backend", [("uniform", b) for b in SYMMETRIC]
                         + [("mean_value", "auto")])
def test_solve_dirichlet_linear_precision(kind, backend):
    # Uniform weights on the regular grid, and mean value weights on any planar mesh,
    # reproduce linear functions: boundary at (x, y) gives uv == (x, y) everywhere.
    jitter = 0.3 if kind == "mean_value" else 0.0
    v, f, lap, loop = _interior_system(kind, side=20, jitter=jitter)
    uv, fac = solve_dirichlet(lap, loop, v[loop, :2], symmetric=kind == "uniform",
                              backend=backend)
    assert np.max(np.abs(uv - v[:, :2])) <= 1e-10
    assert np.array_equal(uv[loop], v[loop, :2])
    assert fac.residual <= 1e-10


def test_solve_dirichlet_trailing_fixed_matches_general_path():
    # The fast path (fixed vertices last, in any order) equals the general one.
    v, f, lap, loop = _interior_system("inverse_distance", side=16, jitter=0.2)
    n = len(v)
    order = np.concatenate([np.setdiff1d(np.arange(n), loop), loop[::-1]])
    p = sp.csr_matrix((np.ones(n), (np.arange(n), order)), shape=(n, n))
    lap_last = p @ lap @ p.T  # vertex k of the new numbering is order[k]
    fixed_last = np.arange(n - len(loop), n)[::-1]  # in reverse: order must not matter
    values = v[order[fixed_last], :2]
    uv_last, _ = solve_dirichlet(lap_last, fixed_last, values, symmetric=True)
    uv, _ = solve_dirichlet(lap, loop, v[loop, :2], symmetric=True)
    assert np.max(np.abs(uv_last - uv[order])) <= 1e-12


@pytest.mark.parametrize("trailing", [False, True])
def test_dirichlet_system_lets_the_laplacian_go(trailing):
    # The pipeline drops the full Laplacian before factorising (peak memory): the system
    # shares no array with it, and solving it is solve_dirichlet, to the last bit.
    v, f, lap, loop = _interior_system("inverse_distance", side=16, jitter=0.2)
    fixed = loop
    if trailing:  # the virtual boundary's layout: the fixed vertices last
        n = len(v)
        order = np.concatenate([np.setdiff1d(np.arange(n), loop), loop])
        p = sp.csr_matrix((np.ones(n), (np.arange(n), order)), shape=(n, n))
        lap, v = (p @ lap @ p.T).tocsr(), v[order]
        fixed = np.arange(n - len(loop), n)
    expected, _ = solve_dirichlet(lap, fixed, v[fixed, :2], symmetric=True)
    system = dirichlet_system(lap, fixed, v[fixed, :2])
    for part in (system.l_ii.data, system.l_ii.indices, system.l_ii.indptr, system.rhs):
        for arr in (lap.data, lap.indices, lap.indptr):
            assert not np.shares_memory(part, arr)
    ref = weakref.ref(lap)
    del lap
    gc.collect()
    assert ref() is None
    uv, factor = system.solve(symmetric=True)
    assert np.array_equal(uv, expected)
    assert factor.residual <= 1e-10



def test_factorization_cholmod_alias_is_a_cholmod_binding():
    a, rhs = _spd(8)
    bindings = ("sksparse", "cvxopt", "sksparse_minimal")
    if not any(b in available_backends() for b in bindings):
        with pytest.raises(errors.InvalidOption):
            Factorization(a, symmetric=True, backend="cholmod")
        return
    fac = Factorization(a, symmetric=True, backend="cholmod")
    assert fac.backend in bindings
    assert _rel_residual(a, fac.solve(rhs), rhs) <= 1e-10


def test_auto_order_ends_in_superlu():
    # Whatever is installed, the chain ends in the backend every scipy has.
    assert AUTO_ORDER[-1] == "superlu"
    assert set(AUTO_ORDER) == {"cvxopt", "sksparse", "sksparse_minimal", "superlu"}


def test_factorization_of_empty_system_solves_to_empty():
    """A 0 x 0 system (every vertex fixed) must not reach CHOLMOD, which corrupts the heap."""
    from flatten_core.solve import Factorization, available_backends

    for backend in available_backends():
        if backend == "cholmod":
            continue
        f = Factorization(sp.csr_matrix((0, 0)), symmetric=True, backend=backend)
        assert f.solve(np.zeros((0, 2))).shape == (0, 2)


_REFACTORISE = """
import numpy as np
import scipy.sparse as sp
from flatten_core.solve import Factorization
from flatten_core.maps.lscm import lscm
from flatten_core.mesh import Mesh
from flatten_core.release import symmetric_dirichlet

X = [[0.3, 0.4, 1], [0.6, 0.5, 1], [0.2, 0.2, 0], [0.1, 0.6, 0], [0.4, 0.9, 0],
     [0.8, 0.7, 0], [0.7, 0.3, 0]]
F = [[6, 5, 2], [6, 2, 7], [1, 5, 4], [1, 2, 5], [4, 3, 1], [3, 7, 1], [1, 7, 2]]
m = Mesh.from_arrays(X, F, 1)

class Cholmod(Factorization):  # the proxy's changing matrix, on the CHOLMOD wheel
    def __init__(self, matrix, symmetric, backend="auto"):
        super().__init__(matrix, True, "sksparse_minimal")

symmetric_dirichlet.Factorization = Cholmod
uv = lscm(m.vertices, m.faces, m.boundary_loop)
proxy = symmetric_dirichlet.SymmetricDirichletRelease(m.vertices, m.faces)
for _ in range(100):
    uv = proxy.global_step(uv)
print("ok")
"""


def test_sksparse_minimal_refactorised_every_iteration_keeps_the_heap_intact():
    """A new factor per iteration of temporary matrices, freed at once: with glibc's heap
    checks on, this aborted (``realloc(): invalid next size``) while the wheel was handed
    arrays shared with the caller's temporaries."""
    import os
    import subprocess
    import sys

    from flatten_core.solve import available_backends

    if "sksparse_minimal" not in available_backends():
        pytest.skip("sksparse-minimal is not installed")
    proc = subprocess.run([sys.executable, "-c", _REFACTORISE], capture_output=True,
                          text=True, env={**os.environ, "MALLOC_CHECK_": "3"}, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr[-2000:]


def _is_permutation(perm: np.ndarray, n: int) -> bool:
    return perm.shape == (n,) and np.array_equal(np.sort(perm), np.arange(n))


def _natural_fill(a: sp.spmatrix) -> int:
    """Entries of the Cholesky factor of ``a`` in the given order (SuperLU, no pivoting)."""
    lu = spla.splu(sp.csc_matrix(a), permc_spec="NATURAL", diag_pivot_thresh=0.0,
                   options={"SymmetricMode": True})
    return lu.L.nnz


def test_nested_dissection_cuts_fill_against_the_natural_order():
    v, _, lap, _ = _interior_system("uniform", side=100)
    perm = nested_dissection(v, lap)
    assert _is_permutation(perm, len(v))
    natural = _natural_fill(lap)
    nested = _natural_fill(lap[perm][:, perm])
    # Row-major order is banded (fill ~ n^1.5); the dissection's is ~ n log n.
    assert nested < 0.5 * natural


def test_nested_dissection_on_small_and_coincident_points():
    a, _ = _spd(6)
    n = a.shape[0]
    assert _is_permutation(nested_dissection(np.zeros((n, 3)), a, leaf=4), n)  # no split
    assert np.array_equal(nested_dissection(np.ones((n, 2)), a), np.arange(n))  # one leaf
    assert _is_permutation(nested_dissection(np.zeros((0, 3)), sp.csc_matrix((0, 0))), 0)


@pytest.mark.parametrize("backend", SYMMETRIC)
def test_factorization_with_points_solves_the_original_order(backend):
    v, f, lap, loop = _interior_system("inverse_distance", side=40, jitter=0.3)
    free = np.setdiff1d(np.arange(len(v)), loop)
    a = sp.csc_matrix(lap[free][:, free])
    rhs = -(lap[free][:, loop] @ v[loop, :2])
    reference = Factorization(a, symmetric=True, backend="superlu").solve(rhs)
    fac = Factorization(a, symmetric=True, backend=backend, points=v[free])
    x = fac.solve(rhs)
    assert _rel_residual(a, x, rhs) <= 1e-10
    assert np.max(np.abs(x - reference)) <= 1e-9 * np.max(np.abs(reference))
    assert _rel_residual(a, fac.solve(rhs[:, 0]), rhs[:, 0]) <= 1e-10  # (n,) too


@pytest.mark.parametrize("backend", SYMMETRIC)
def test_factorization_is_freed_without_the_cycle_collector(backend):
    # The pipeline drops the factor before the metrics allocate; a reference cycle would
    # keep it (600 MB at a million unknowns) until the collector ran.
    v, f, lap, loop = _interior_system("inverse_distance", side=12, jitter=0.3)
    free = np.setdiff1d(np.arange(len(v)), loop)
    a = sp.csc_matrix(lap[free][:, free])
    gc.disable()
    try:
        for points in (None, v[free]):
            ref = weakref.ref(Factorization(a, symmetric=True, backend=backend, points=points))
            assert ref() is None, points
    finally:
        gc.enable()


CHOLMODS = [b for b in ("cvxopt", "sksparse_minimal", "sksparse") if b in available_backends()]


@pytest.mark.parametrize("backend", CHOLMODS)
def test_cholmod_bindings_agree_to_1e10_with_and_without_ordering(backend):
    # Every CHOLMOD binding, ordered by nested dissection or by its own AMD, gives the same
    # map to 1e-10 of its size: switching the default solver changes no result.
    v, f, lap, loop = _interior_system("inverse_distance", side=40, jitter=0.3)
    free = np.setdiff1d(np.arange(len(v)), loop)
    a = sp.csc_matrix(lap[free][:, free])
    rhs = -(lap[free][:, loop] @ v[loop, :2])
    reference = Factorization(a, symmetric=True, backend=CHOLMODS[0]).solve(rhs)
    scale = np.max(np.abs(reference))
    for points in (None, v[free]):
        x = Factorization(a, symmetric=True, backend=backend, points=points).solve(rhs)
        assert np.max(np.abs(x - reference)) <= 1e-10 * scale, points is None


@pytest.mark.skipif("cvxopt" not in available_backends(), reason="cvxopt not installed")
def test_cvxopt_not_positive_definite_is_solver_failed():
    a = sp.csc_matrix(np.array([[1.0, 2.0], [2.0, 1.0]]))
    with pytest.raises(errors.SolverFailed):
        Factorization(a, symmetric=True, backend="cvxopt")


@pytest.mark.skipif("cvxopt" not in available_backends(), reason="needs cvxopt")
def test_cvxopt_lower_triangle_alone_solves_refactorises_and_multiplies(monkeypatch):
    """From SMALL_SYSTEM unknowns the cvxopt backend keeps only the lower triangle: its
    residual product, its refactorisation in place, its pattern check and the matrix it
    rebuilds on demand agree with the full matrix's (forced here on a small system)."""
    import flatten_core.solve as solve

    monkeypatch.setattr(solve, "SMALL_SYSTEM", 0)
    a, rhs = _spd(12)
    fac = Factorization(a, symmetric=True, backend="cvxopt")
    assert fac._matrix is None
    assert abs(fac.matrix - a).max() < 1e-15 * abs(a).max()
    x = np.random.default_rng(0).normal(size=(a.shape[0], 2))
    assert np.allclose(fac.matvec(x), a @ x, rtol=0, atol=1e-13 * abs(a).max())
    assert np.allclose(a @ fac.solve(rhs), rhs, atol=1e-10)
    b = (a + sp.diags(np.full(a.shape[0], 0.5))).tocsc()
    fac.refactorise(b)
    assert np.allclose(b @ fac.solve(rhs), rhs, atol=1e-10)
    c = b.tolil()  # an entry fewer (a sum that lost an exact zero): the triangle is rebuilt
    i, j = b.nonzero()
    k = np.flatnonzero(i > j)[0]
    c[i[k], j[k]] = c[j[k], i[k]] = 0.0
    c = c.tocsc()
    c.eliminate_zeros()
    fac.refactorise(c)
    assert np.allclose(c @ fac.solve(rhs), rhs, atol=1e-10)


@pytest.mark.parametrize("small", [True, False])
@pytest.mark.skipif("cvxopt" not in available_backends(), reason="needs cvxopt")
def test_cvxopt_hermitian_complex_system_matches_its_real_form(monkeypatch, small):
    """A complex Hermitian matrix K + iB (B antisymmetric) is factorised as it is; its
    solution is that of the real 2n form [[K, -B], [B, K]] (LSCM's system)."""
    import flatten_core.solve as solve

    if not small:
        monkeypatch.setattr(solve, "SMALL_SYSTEM", 0)
    k, rhs = _spd(10)
    n = k.shape[0]
    rng = np.random.default_rng(1)
    upper = sp.random(n, n, density=0.05, random_state=2, format="csr")
    anti = 0.1 * (upper - upper.T)
    h = (k + 1j * anti).tocsr()
    fac = Factorization(h, symmetric=True)
    assert fac.backend in solve.COMPLEX_BACKENDS and fac.is_complex
    b = rhs[:, 0] + 1j * rng.normal(size=n)
    z = fac.solve(b)
    real = sp.bmat([[k, -anti], [anti, k]], format="csc")
    xy = spla.spsolve(real, np.concatenate([b.real, b.imag]))
    assert np.allclose(z.real, xy[:n], atol=1e-10) and np.allclose(z.imag, xy[n:], atol=1e-10)


def test_split_free_matches_fancy_indexing():
    """The free block and the free rows' fixed columns (one compiled pass) are scipy's fancy
    indexing's (values, sorted pattern, explicit zeros kept), fixed ids in any order."""
    from flatten_core.solve import split_free

    rng = np.random.default_rng(3)
    a, _ = _spd(9)
    a = sp.csr_matrix(a)
    a.data[::7] = 0.0  # explicit zeros stay entries
    n = a.shape[0]
    for fixed in (np.array([0]), np.array([n - 1]), rng.choice(n, 11, replace=False)):
        free = np.setdiff1d(np.arange(n), fixed)
        l_ii, l_ib = split_free(a, fixed)
        want = a[free][:, free]
        want.sort_indices()
        assert l_ii.has_sorted_indices and l_ii.nnz == want.nnz
        assert np.array_equal(l_ii.indptr, want.indptr)
        assert np.array_equal(l_ii.indices, want.indices)
        assert np.array_equal(l_ii.data, want.data)
        assert np.array_equal(l_ib.toarray(), a[free][:, fixed].toarray())


def test_symmetric_csr_sums_pairs_keeps_zeros_and_sorts():
    """Each pair (min, max) once per triangle, duplicates summed (either order given),
    exact zeros kept in the pattern, the diagonal stored, columns ascending."""
    from flatten_core.solve import symmetric_csr

    rng = np.random.default_rng(3)
    n = 40
    pairs = np.unique(np.sort(rng.integers(0, n, (120, 2)), axis=1), axis=0)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    twice = rng.random(len(pairs)) < 0.5  # these listed again, reversed
    i = np.concatenate([pairs[:, 0], pairs[twice, 1]]).astype(np.int32)
    j = np.concatenate([pairs[:, 1], pairs[twice, 0]]).astype(np.int32)
    w = rng.normal(size=len(i))
    w[: len(pairs)][rng.random(len(pairs)) < 0.2] = 0.0
    w[len(pairs):][w[: len(pairs)][twice] == 0.0] = 0.0  # some pairs sum to exact zero
    perm = rng.permutation(len(i))
    i, j, w = i[perm], j[perm], w[perm]
    diag = rng.normal(size=n)
    m = symmetric_csr(i, j, w, diag)
    dense = np.diag(diag)
    np.add.at(dense, (i, j), w)
    np.add.at(dense, (j, i), w)
    np.testing.assert_allclose(m.toarray(), dense, rtol=0, atol=1e-15)
    assert m.has_sorted_indices and m.indices.dtype == np.int32
    stored = {(r, c) for r in range(n) for c in m.indices[m.indptr[r]:m.indptr[r + 1]]}
    want = {(int(a), int(b)) for a, b in pairs} | {(int(b), int(a)) for a, b in pairs}
    assert stored == want | {(r, r) for r in range(n)}
    assert m.nnz == len(stored)  # no duplicate entries


@pytest.mark.parametrize("fmt", ["csr", "csc"])
def test_canonical_matrix_is_scipys_on_the_same_arrays(fmt):
    """The unchecked constructor gives scipy's matrix (class, shape, dtypes, the very
    arrays, flags, products), and hands arrays scipy would convert to scipy."""
    from flatten_core.solve import canonical_csc, canonical_csr

    make = canonical_csr if fmt == "csr" else canonical_csc
    cls = sp.csr_matrix if fmt == "csr" else sp.csc_matrix
    rng = np.random.default_rng(5)
    a = sp.random(7, 5, density=0.4, format=fmt, random_state=rng, dtype=np.float64)
    a.sort_indices()
    ours = make(a.data, a.indices.astype(np.int32), a.indptr.astype(np.int32), a.shape)
    want = cls((a.data, a.indices.astype(np.int32), a.indptr.astype(np.int32)),
               shape=a.shape)
    assert type(ours) is cls and ours.shape == want.shape == (7, 5)
    assert ours.data is a.data  # no copy
    for x in ("data", "indices", "indptr"):
        assert getattr(ours, x).dtype == getattr(want, x).dtype
        assert np.array_equal(getattr(ours, x), getattr(want, x))
    assert ours.has_sorted_indices and ours.has_canonical_format
    x = rng.normal(size=(5, 2))
    assert np.array_equal(ours @ x, want @ x)
    assert np.array_equal(ours.toarray(), want.toarray())
    assert (ours - want).nnz == 0 and ours.maxprint == want.maxprint
    # int64 indices (which scipy narrows) and a short pointer (which it rejects) go to scipy
    wide = make(a.data, a.indices.astype(np.int64), a.indptr.astype(np.int64), a.shape)
    assert wide.indices.dtype == cls((a.data, a.indices.astype(np.int64),
                                      a.indptr.astype(np.int64)), shape=a.shape).indices.dtype
    with pytest.raises(ValueError):
        make(a.data, a.indices.astype(np.int32), a.indptr[:-1].astype(np.int32), a.shape)


@pytest.mark.parametrize("fmt", ["csr", "csc"])
@pytest.mark.parametrize("dtype", [np.float64, np.complex128])
def test_sparse_product_is_scipys_to_the_bit(fmt, dtype):
    """scipy's product kernel called at once gives ``matrix @ x``'s bits, for a vector, a
    column and several columns; other operands take scipy's ``@``."""
    from flatten_core.solve import sparse_product

    rng = np.random.default_rng(7)
    a = sp.random(9, 6, density=0.5, format=fmt, random_state=rng).astype(dtype)
    if dtype is np.complex128:
        a.data = a.data + 1j * rng.normal(size=a.nnz)
    for shape in ((6,), (6, 1), (6, 3)):
        x = rng.normal(size=shape).astype(dtype)
        got, want = sparse_product(a, x), a @ x
        assert got.shape == want.shape and got.dtype == want.dtype
        assert np.array_equal(got, want)
    x = np.asfortranarray(rng.normal(size=(6, 2)).astype(dtype))  # (scipy's route)
    assert np.array_equal(sparse_product(a, x), a @ x)
