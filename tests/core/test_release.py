"""Energy release: monotone, flip-free, scale-true, exact on developable patches."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flatten_core import FlattenOptions, Mesh, errors, flatten, shapes
from flatten_core.metrics import measure, signed_areas
from flatten_core.release import recipes, release
from flatten_core.release.budget import Budget
from flatten_core.release.flip_guard import boundary_self_overlaps, max_flip_free_step
from flatten_core.release.local_global import ArapRelease, SpringRelease
from flatten_core.release.metric import MetricRelease
from flatten_core.release.symmetric_dirichlet import SymmetricDirichletRelease
from tests.conftest import DATA, ROOT

STEPPERS = {"arap": ArapRelease, "spring": SpringRelease,
            "symmetric_dirichlet": SymmetricDirichletRelease}


def make_stepper(vertices, faces, energy):
    return STEPPERS[energy](vertices, faces)


def _initial(vertices, faces):
    mesh = Mesh.from_arrays(vertices, faces)
    result = flatten(mesh, FlattenOptions(relax="none", n_v=64))
    return mesh, result.uv


@pytest.mark.parametrize("energy", ["arap", "spring", "symmetric_dirichlet"])
def test_relax_energy_decreases_monotonically(energy):
    mesh, uv0 = _initial(*shapes.sphere_cap(n=14))
    uv, report = release(mesh.vertices, mesh.faces, uv0, energy, iterations=60,
                         tolerance=1e-9, loop=mesh.boundary_loop)
    e = np.array(report.energies)
    assert len(e) == report.iterations - report.warm_start_iterations + 1 >= 5
    assert np.all(np.diff(e) <= 1e-15 * e[0]), e
    assert report.final_energy < 0.5 * report.initial_energy
    assert report.final_energy == pytest.approx(make_stepper(mesh.vertices, mesh.faces,
                                                             energy).energy_of(uv))


@settings(max_examples=25, deadline=None)
@given(nu=st.integers(4, 10), nv=st.integers(4, 10),
       amp=st.floats(0.0, 1.5), freq=st.floats(0.5, 3.0),
       jitter=st.floats(0.0, 0.3), seed=st.integers(0, 2 ** 31 - 1),
       energy=st.sampled_from(["arap", "spring", "symmetric_dirichlet"]))
def test_relax_never_inverts_a_face(nu, nv, amp, freq, jitter, seed, energy):
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, 1, nv), indexing="ij")
    x, y = x.reshape(-1), y.reshape(-1)
    h = jitter / max(nu, nv)
    inner = (x > 0) & (x < 1) & (y > 0) & (y < 1)
    x = x + inner * rng.uniform(-h, h, x.shape)
    y = y + inner * rng.uniform(-h, h, y.shape)
    z = amp * np.sin(freq * 3 * x) * np.cos(freq * 2 * y) + amp * x * y
    faces = shapes.grid_faces(nu, nv)
    mesh, uv = _initial(np.stack([x, y, z], 1), faces)
    assert np.all(signed_areas(uv, mesh.faces) > 0)
    stepper = make_stepper(mesh.vertices, mesh.faces, energy)
    guarded = np.ones(len(mesh.faces), dtype=bool)
    energy_before = stepper.energy_of(uv)
    for _ in range(15):
        before = uv
        uv, t = stepper.step(uv, guarded)
        assert 0 <= t <= 1
        if t == 0:  # no admissible decrease (symmetric Dirichlet's proxy can stall)
            assert uv is before
            break
        assert np.all(signed_areas(uv, mesh.faces) > 0)
        energy_now = stepper.energy_of(uv)
        assert energy_now <= energy_before * (1 + 1e-12) + 1e-300
        energy_before = energy_now


def _procrustes_error(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance between b and the rigid motion of a closest to it."""
    a0, b0 = a - a.mean(0), b - b.mean(0)
    u, _, vt = np.linalg.svd(a0.T @ b0)
    r = u @ vt
    return float(np.abs(a0 @ r - b0).max())


@pytest.mark.parametrize("relax_kind", ["arap", "spring"])
def test_relax_flat_patch_comes_back_congruent(relax_kind):
    rng = np.random.default_rng(3)
    n = 9
    x, y = np.meshgrid(np.linspace(0, 2.0, n), np.linspace(0, 1.0, n), indexing="ij")
    xy = np.stack([x.reshape(-1), y.reshape(-1)], 1)
    inner = np.all((xy > 0) & (xy < [2.0, 1.0]), axis=1)
    xy[inner] += rng.uniform(-0.03, 0.03, (inner.sum(), 2))
    vertices = np.concatenate([xy, np.zeros((len(xy), 1))], 1)
    mesh = Mesh.from_arrays(vertices, shapes.grid_faces(n, n))
    result = flatten(mesh, FlattenOptions(relax=relax_kind, relax_tolerance=1e-12,
                                          relax_iterations=2000, relax_start="method",
                                          relax_time_limit="none"))
    # the initial (virtual boundary) map is far from congruent; the release makes it so
    assert result.relax.initial_energy > 1e-3
    assert _procrustes_error(xy, result.uv) < 1e-5
    assert result.metrics.area_error < 1e-5 and result.metrics.shape_error < 1e-5
    assert result.metrics.flipped_faces == 0


def test_relax_start_best_takes_the_exact_lscm_map_on_a_flat_patch():
    x, y = np.meshgrid(np.linspace(0, 2.0, 7), np.linspace(0, 1.0, 5), indexing="ij")
    v = np.stack([x.reshape(-1), y.reshape(-1), 0 * x.reshape(-1)], 1)
    result = flatten(Mesh.from_arrays(v, shapes.grid_faces(7, 5)))
    assert result.relax.start == "lscm"
    assert result.relax.initial_energy < 1e-11  # E_S + E_C (sums of absolute errors)
    assert result.relax.stop == "exact"
    assert _procrustes_error(v[:, :2], result.uv) < 1e-9


@pytest.mark.parametrize("make", [shapes.cylinder_strip, shapes.cone_sector])
@pytest.mark.parametrize("start", ["best", "method"])
def test_flatten_developable_below_1e4(make, start):
    result = flatten(Mesh.from_arrays(*make()), FlattenOptions(relax_start=start,
                                                               relax_time_limit="none"))
    assert result.metrics.area_error < 1e-4
    assert result.metrics.shape_error < 1e-4
    assert result.metrics.flipped_faces == 0


@pytest.mark.parametrize("make", [shapes.cylinder_strip, shapes.cone_sector])
def test_flatten_default_developable_below_1e4(make):
    result = flatten(Mesh.from_arrays(*make()))
    assert result.options["relax"] != "none"
    assert result.metrics.area_error < 1e-4
    assert result.metrics.shape_error < 1e-4
    assert result.metrics.flipped_faces == 0


def test_relax_keeps_true_scale_on_curved_patch():
    mesh, uv0 = _initial(*shapes.sphere_cap(n=14))
    uv0 = 3.0 * uv0  # a start three times too large
    uv, _ = release(mesh.vertices, mesh.faces, uv0, "arap", iterations=300)
    planar = measure(mesh.vertices, mesh.faces, uv)
    ratio = planar.face_area_ratio
    assert np.average(ratio, weights=mesh.face_areas) == pytest.approx(1.0, abs=0.05)


def test_max_flip_free_step_is_the_first_root():
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    faces = np.array([[0, 1, 2]])
    d = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, -2.0]])  # apex crosses the base at t = 0.5
    assert max_flip_free_step(uv, d, faces) == pytest.approx(0.5)
    d2 = np.array([[0.0, 0.0], [-2.0, 0.0], [0.0, 0.0]])  # degenerates at t = 0.5 too
    assert max_flip_free_step(uv, d2, faces) == pytest.approx(0.5)
    assert max_flip_free_step(uv, -d, faces) == np.inf  # growing only


def test_boundary_self_overlaps_detects_a_crossing():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    bowtie = np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    loop = np.arange(4)
    assert not boundary_self_overlaps(square, loop)
    assert boundary_self_overlaps(bowtie, loop)


def test_release_rejects_unknown_energy():
    v, f = shapes.saddle(n=4)
    with pytest.raises(errors.InvalidOption, match="relax must be one of"):
        release(v, f, v[:, :2], "stretchy")


def test_symmetric_dirichlet_global_step_minimises_slims_coupled_proxy():
    """The step solves SLIM's anisotropic proxy sum_t A_t |W_t (J_t - R_t)|^2, W_t =
    U diag(w) U^T: written here from the SVD with explicit 2x2 matrices, no perturbation
    of the returned map lowers it, and it lowers the proxy of the map it started from."""
    v, f = shapes.height_field(n=12)
    mesh, uv = _initial(v, f)
    sd = SymmetricDirichletRelease(mesh.vertices, mesh.faces)
    j = sd.jacobians(uv)
    u, s, vt = np.linalg.svd(j)
    w = np.sqrt((s + 1) * (s * s + 1) / s ** 3)
    weight = np.einsum("mij,mj,mkj->mik", u, w, u)
    rot = u @ vt

    def proxy(x):
        d = np.einsum("mij,mjk->mik", weight, sd.jacobians(x) - rot)
        return float((sd.areas * (d ** 2).sum(axis=(1, 2))).sum())

    target = sd.global_step(uv)
    best = proxy(target)
    assert best < proxy(uv)
    rng = np.random.default_rng(0)
    for _ in range(10):
        d = 1e-4 * rng.normal(size=uv.shape)
        assert proxy(target + d) >= best
    assert np.allclose(target[sd.pin], uv[sd.pin])  # the pinned vertex stays


@pytest.mark.parametrize("shuffle", [False, True])
def test_opening_layout_is_numpys_unique_and_einsum(shuffle):
    """The opening's layout, compiled: :func:`flatten_core._assembly.corner_pattern` is
    ``np.unique`` of every face's corner pairs (sorted rows and columns, each pair's place)
    and :func:`.kernels.corner_products` the einsum of the hat gradients, to the bit, in
    a mesh's order and with its faces and vertices shuffled (no spatial order)."""
    from flatten_core._assembly import corner_pattern
    from flatten_core.release import kernels
    from flatten_core.release.local_global import local_frames

    v, f = shapes.sphere_cap(n=9, half_angle=1.0)
    if shuffle:
        rng = np.random.default_rng(5)
        new = rng.permutation(len(v))
        f = np.argsort(new)[f][rng.permutation(len(f))]
        v = v[new]
    f = np.ascontiguousarray(f, dtype=np.int64)
    n = len(v)
    rows, cols, inv = corner_pattern(f, n)
    pairs = (f[:, :, None] * n + f[:, None, :]).reshape(-1)  # (9 m,) at 9 t + 3 k + l
    keys, where = np.unique(pairs, return_inverse=True)
    assert np.array_equal(rows * n + cols, keys) and np.array_equal(inv, where)
    _, grads = local_frames(v, f)
    want = np.einsum("mid,mjd->mij", grads, grads).reshape(len(f), 9)
    assert kernels.corner_products(np.ascontiguousarray(grads)).tobytes() == want.tobytes()


@pytest.mark.parametrize(("n", "kind"), [(12, "ldl"), (40, "cholmod")])
def test_symmetric_dirichlet_steps_without_scipy_are_cholmods_to_the_bit(n, kind):
    """After the first step's factor, the opening refactorises without a scipy matrix:
    compiled where CHOLMOD made that factor simplicial (a small patch), from the lower
    triangle's values where supernodal (a larger one). Either way every step is the
    CHOLMOD path's to the bit, and a refactorisation that fails hands the step back to
    that path."""
    from flatten_core.release import kernels

    mesh, uv0 = _initial(*shapes.height_field(n=n))
    guarded = np.ones(len(mesh.faces), dtype=bool)
    fast = SymmetricDirichletRelease(mesh.vertices, mesh.faces)
    slow = SymmetricDirichletRelease(mesh.vertices, mesh.faces)
    slow._ldl = False  # (CHOLMOD's own path every step)
    a = b = uv0
    for _ in range(4):
        (a, ta), (b, tb) = fast.step(a, guarded), slow.step(b, guarded)
        assert ta == tb > 0 and np.array_equal(a, b)
    assert fast._ldl[0] == kind
    target = slow.global_step(a)
    if kind == "ldl":
        real = kernels.ldl_refactor
        kernels.ldl_refactor = lambda *args: False
        try:
            assert np.array_equal(fast.global_step(a), target)
        finally:
            kernels.ldl_refactor = real
        assert fast._ldl is False  # (CHOLMOD's path from then on)
    else:
        assert np.array_equal(fast.global_step(a), target)


def test_compiled_ldl_factor_is_cholmods_and_fails_where_it_fails():
    """:func:`.kernels.ldl_refactor` on the first factor's analysis gives the numeric
    factor CHOLMOD computes afresh at another map, entry for entry, and
    :func:`.kernels.ldl_solve1` its solution; on an indefinite matrix it reports the
    failure CHOLMOD's factorisation raises."""
    from flatten_core import solve
    from flatten_core.release import kernels

    mesh, uv0 = _initial(*shapes.height_field(n=10))
    sd = SymmetricDirichletRelease(mesh.vertices, mesh.faces)
    uv, t = sd.step(uv0, np.ones(len(mesh.faces), dtype=bool))
    assert t > 0 and sd._ldl is None  # (the layout waits for a second step)
    sd._ldl = sd._compiled_layout()
    assert sd._ldl[0] == "ldl"
    lp, li, lx, perm, layout, w, y = sd._ldl[1:]
    x = np.zeros_like(y)
    k, b = sd.proxy(uv)
    fresh = solve.Factorization(k, symmetric=True)
    want = fresh.solve(b, check=False).copy()
    flp, fli, flx, fperm = fresh.simplicial_factor(chosen=True)
    assert np.array_equal(flp, lp) and np.array_equal(fli, li) and np.array_equal(fperm, perm)
    vals, rhs = sd._proxy_values(uv)
    assert np.array_equal(rhs, b)
    assert kernels.ldl_refactor(vals, *layout, lp, li, lx, w)
    assert np.array_equal(lx, flx)
    kernels.ldl_solve1(lp, li, lx, perm, b, x, y)
    assert np.array_equal(x, want)
    assert not kernels.ldl_refactor(-vals, *layout, lp, li, lx, w)
    assert not w.any()  # (its scratch left clean for the next one)
    with pytest.raises(errors.SolverFailed):
        solve.Factorization(-k, symmetric=True)


def test_arap_energy_and_matrix_match_the_textbook_forms():
    """The complex local step and merged assembly agree with sum_t A_t |J_t - R_t|^2 from
    the SVD and with the stiffness sum_t A_t G_t G_t^T assembled as 9 entries per face."""
    import scipy.sparse as sp

    from flatten_core.mesh import triangle_areas
    from flatten_core.release.local_global import local_frames
    from flatten_core.release.symmetric_dirichlet import _svd2

    mesh, uv = _initial(*shapes.sphere_cap(n=10))
    v, f = mesh.vertices, mesh.faces
    arap = ArapRelease(v, f)
    areas = triangle_areas(v, f)
    _, grads = local_frames(v, f)
    jac = np.einsum("mkr,mkd->mrd", uv[f], grads)
    _, _, sig = _svd2(jac)
    expected = float((areas * ((sig - 1.0) ** 2).sum(axis=1)).sum() / areas.sum())
    assert arap.energy_of(uv) == pytest.approx(expected, rel=1e-10)
    vals = np.einsum("mid,mjd->mij", areas[:, None, None] * grads, grads).reshape(-1)
    rows, cols = np.repeat(f, 3, axis=1).reshape(-1), np.tile(f, (1, 3)).reshape(-1)
    textbook = sp.csr_matrix((vals, (rows, cols)), shape=(len(v), len(v)))
    assert arap.matrix.has_sorted_indices
    assert np.array_equal(arap.matrix.indptr, textbook.indptr)  # same pattern,
    assert np.array_equal(arap.matrix.indices, textbook.indices)  # zeros included
    assert abs(arap.matrix - textbook).max() < 1e-12 * abs(textbook).max()


def test_symmetric_csr_keeps_exact_zeros():
    from flatten_core.solve import symmetric_csr

    i = np.array([0, 1, 2, 1], dtype=np.int32)
    j = np.array([1, 2, 0, 0], dtype=np.int32)
    w = np.array([1.0, 0.0, 2.0, -1.0])  # (0, 1) and (1, 0) cancel to an exact zero
    k = symmetric_csr(i, j, w, np.array([5.0, 6.0, 7.0]))
    assert k.nnz == 9 and k.has_sorted_indices
    np.testing.assert_array_equal(k.toarray(), [[5, 0, 2], [0, 6, 0], [2, 0, 7]])


@pytest.mark.parametrize("energy", ["arap", "spring", "metric"])
def test_release_time_limit_returns_the_best_map_so_far(energy):
    """A limit that ends the release early: stop says so, the map is flip-free and no worse
    than the start in the recipe's energy; a limit already passed returns the start."""
    mesh, uv0 = _initial(*shapes.sphere_cap(n=24))
    v, f = mesh.vertices, mesh.faces
    full = release(v, f, uv0, energy, iterations=400, tolerance=1e-12)[1]
    uv, report = release(v, f, uv0, energy, iterations=400, tolerance=1e-12,
                         time_limit=0.3 * full.seconds)
    assert report.stop == "time_limit" and not report.converged
    assert report.iterations < full.iterations  # (0 when setup alone outlasts the limit)
    assert np.all(signed_areas(uv, f) > 0)
    assert report.final_energy <= report.initial_energy
    uv, report = release(v, f, uv0, energy, iterations=400, time_limit=1e-9)
    assert report.stop == "time_limit"
    assert report.final_energy <= report.initial_energy


def test_flatten_time_limit_warns_and_reports():
    mesh = Mesh.from_arrays(*shapes.sphere_cap(n=24))
    result = flatten(mesh, FlattenOptions(relax_time_limit=1e-6))
    assert result.relax.stop == "time_limit"
    assert any("deadline" in w and "machine's speed" in w for w in result.warnings)
    assert result.reproducible is False
    assert result.metrics.flipped_faces == 0


@pytest.mark.parametrize("relax_kind", ["none", "arap", "metric"])
def test_flatten_progress_grows_to_one_through_named_stages(relax_kind, monkeypatch):
    seen = []
    # every stage: the opening also runs on this start, which is open already
    # (recipes.open_enough would skip it) on a patch this small (OPENING_MIN_FACES)
    monkeypatch.setattr(recipes, "OPEN_AREA_SHARE", 0.0)
    monkeypatch.setattr(recipes, "OPENING_MIN_FACES", 0)
    mesh = Mesh.from_arrays(*shapes.sphere_cap(n=16))
    # the full release: under a time limit a stage may be skipped (the opening) or cut
    flatten(mesh, FlattenOptions(relax=relax_kind, relax_time_limit="none"),
            lambda s, x: seen.append((s, x)))
    fractions = [x for _, x in seen]
    assert fractions[0] == 0.0 and fractions[-1] == 1.0
    assert all(0.0 <= x <= 1.0 for x in fractions)
    assert all(b >= a for a, b in zip(fractions, fractions[1:], strict=False))
    stages = {s for s, _ in seen}
    assert {"map", "metrics"} <= stages
    if relax_kind == "metric":
        assert {"symmetric_dirichlet", "polish"} <= stages
        assert len(seen) > 10  # one report per iteration
    elif relax_kind == "arap":
        assert "arap" in stages


def test_flatten_rejects_a_bad_time_limit():
    for bad in (0, -1.0, float("nan"), True, "soon"):
        with pytest.raises(errors.InvalidOption, match="relax_time_limit"):
            FlattenOptions(relax_time_limit=bad)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1), scale=st.floats(0.01, 3.0))
def test_compiled_flip_bound_equals_the_numpy_one(seed, scale):
    """The polish's compiled bound (one loop) is the flip guard's: the same first root of
    every face's signed-area quadratic, including the second root of a quadratic."""
    from flatten_core.release import kernels

    mesh, uv = _initial(*shapes.sphere_cap(n=8))
    rng = np.random.default_rng(seed)
    d = scale * rng.normal(size=uv.shape)
    guarded = np.ones(len(mesh.faces), dtype=bool)
    expected = max_flip_free_step(uv, d, mesh.faces)
    got = kernels.flip_free_bound(uv, d, mesh.faces, guarded, np.inf)
    assert got == pytest.approx(expected, rel=1e-9) or (np.isinf(got) and np.isinf(expected))
    t = min(got, 1.0)
    assert kernels.all_positive(uv + 0.999 * t * d, mesh.faces, guarded)
    if np.isfinite(got):
        assert not kernels.all_positive(uv + 1.001 * got * d, mesh.faces, guarded)


def test_first_root_takes_the_smaller_root_of_a_quadratic():
    """c(t) = (t - 0.5)(t - 2) = 1 - 2.5 t + t^2: positive until 0.5; and a quadratic whose
    roots are 3 and -1 (c = -(t - 3)(t + 1)) gives 3."""
    from flatten_core.release import kernels
    from flatten_core.release.flip_guard import first_root

    assert first_root(np.array([1.0]), np.array([-2.5]), np.array([1.0])) == pytest.approx(0.5)
    assert first_root(np.array([3.0]), np.array([2.0]), np.array([-1.0])) == pytest.approx(3.0)
    # one face whose signed area is 1 - 2.5 t + t^2 along d: corners (0,0), (1,0), (0,1)
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    faces = np.array([[0, 1, 2]])
    d = np.array([[0.0, 0.0], [-1.0, 0.0], [0.0, -1.5]])  # (1 - t)(1 - 1.5 t): roots 2/3, 1
    bound = kernels.flip_free_bound(uv, d, faces, np.ones(1, dtype=bool), np.inf)
    assert bound == pytest.approx(2.0 / 3.0)
    assert max_flip_free_step(uv, d, faces) == pytest.approx(2.0 / 3.0)


def test_budget_begins_no_iteration_that_would_end_past_its_limit(monkeypatch):
    """An iteration as long as the last one is not begun when it would end past the
    limit; a stage's first spend (its span holds the stage's setup) gives no estimate."""
    from flatten_core.release import budget as budget_module

    now = [100.0]
    monkeypatch.setattr(budget_module.time, "perf_counter", lambda: now[0])
    b = Budget(50, time_limit=3.5)
    now[0] = 102.0
    b.spend("x")  # the stage's setup and first iteration: no estimate yet
    assert b.exhausted() == ""
    now[0] = 102.4
    b.spend("x")  # an estimate from here on: the span since the last spend
    assert b.exhausted() == ""
    now[0] = 103.0
    b.spend("x")
    assert not b.expired()  # within the limit ...
    assert b.exhausted() == "time_limit"  # ... but one more such iteration would end past it
    now[0] = 103.2
    b.spend("y")  # a new stage: its first span holds its setup, no estimate
    assert b.exhausted() == ""
    assert Budget(50).exhausted() == ""


def test_local_frames_lay_each_face_flat_with_its_gradients():
    """The compiled frames keep each face's edge lengths (corner 0 at the origin, corner 1
    on +x, corner 2 above), and the gradients give the identity Jacobian on the frame
    itself and sum to zero over each face's corners."""
    from flatten_core.release.local_global import local_frames

    rng = np.random.default_rng(11)
    v = rng.normal(size=(30, 3))
    f = np.array([rng.choice(30, 3, replace=False) for _ in range(40)])
    frames, grads = local_frames(v, f)
    p = v[f]
    for a, b in ((0, 1), (1, 2), (2, 0)):
        np.testing.assert_allclose(np.linalg.norm(frames[:, a] - frames[:, b], axis=1),
                                   np.linalg.norm(p[:, a] - p[:, b], axis=1), rtol=1e-12)
    assert np.all(frames[:, 0] == 0) and np.all(frames[:, 1, 1] == 0)
    assert np.all(frames[:, 2, 1] > 0)
    jac = np.einsum("mkr,mkd->mrd", frames, grads)
    np.testing.assert_allclose(jac, np.broadcast_to(np.eye(2), jac.shape), atol=1e-9)
    np.testing.assert_allclose(grads.sum(axis=1), 0.0, atol=1e-9)


def test_open_enough_reads_the_share_of_area_squeezed_below_the_barrier():
    """``open_enough``: an isometric map is open; one squeezed to a quarter of its area is
    not; a map squeezing a strip of about a twentieth of the sheet is open only for a
    share above that strip's."""
    v, f = shapes.height_field(n=21, amplitude=0.0)  # a flat sheet: its xy is isometric
    uv = np.ascontiguousarray(v[:, :2])
    assert recipes.open_enough(v, f)(uv)
    assert not recipes.open_enough(v, f)(0.5 * uv)
    squeezed = uv.copy()
    x0 = uv[:, 0].min()
    width = uv[:, 0].max() - x0
    strip = uv[:, 0] <= x0 + 0.05 * width  # the first column of cells, squeezed in x
    squeezed[strip, 0] = x0 + 0.3 * (uv[strip, 0] - x0)
    squeezed[~strip, 0] -= 0.7 * 0.05 * width
    assert not recipes.open_enough(v, f, share=0.01)(squeezed)
    assert recipes.open_enough(v, f, share=0.1)(squeezed)


def test_iterate_ends_when_done_holds_and_the_metric_opening_asks_it():
    """``done`` ends a stage where it holds (at the start: no step); the ``metric`` release
    passes :func:`.recipes.open_enough` to its opening (none of it with a zero share)."""
    mesh, uv0 = _initial(*shapes.sphere_cap(n=14))
    sd = SymmetricDirichletRelease(mesh.vertices, mesh.faces)
    _, info = recipes.iterate(sd, uv0, Budget(50), 1e-12, done=lambda uv: True)
    assert info["iterations"] == 0 and info["stop"] == "tolerance"
    seen = []
    _, info = recipes.iterate(sd, uv0, Budget(50), 1e-12,
                              done=lambda uv: seen.append(uv) or len(seen) > 2)
    assert info["iterations"] == 2 and info["stop"] == "tolerance"
    _, info = recipes.iterate(sd, uv0, Budget(50), 1e-12, done=lambda uv: False)
    assert info["iterations"] > 2
    asked = []
    real = recipes.open_enough

    def spy(vertices, faces, share=None, areas=None):
        test = real(vertices, faces, share, areas)
        return lambda uv: asked.append(test(uv)) or asked[-1]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(recipes, "open_enough", spy)
        mp.setattr(recipes, "OPENING_MIN_FACES", 0)  # (this patch would skip the opening)
        release(mesh.vertices, mesh.faces, uv0, "metric", loop=mesh.boundary_loop,
                cascade=False)
        assert asked and all(not a for a in asked[:-1])  # it ended on the first True, if any
        asked.clear()
        mp.setattr(recipes, "OPEN_AREA_SHARE", 0.0)
        release(mesh.vertices, mesh.faces, uv0, "metric", loop=mesh.boundary_loop,
                cascade=False)
        assert not asked


def test_metric_opens_the_start_only_from_opening_min_faces(monkeypatch):
    """The ``metric`` release takes symmetric Dirichlet steps before its springs only on a
    patch of at least OPENING_MIN_FACES faces (below, the polish opens the start itself),
    and never under a strain limit's rule; either way every face stays positive and
    both errors fall."""
    mesh, uv0 = _initial(*shapes.sphere_cap(n=14, half_angle=1.2))
    monkeypatch.setattr(recipes, "OPEN_AREA_SHARE", 0.0)  # (the start is open enough)
    start = sum(MetricRelease.exact_errors(mesh.vertices, mesh.faces, uv0))
    m = mesh.n_faces
    for threshold, opened in ((m, True), (m + 1, False)):
        monkeypatch.setattr(recipes, "OPENING_MIN_FACES", threshold)
        stages = set()
        uv, report = release(mesh.vertices, mesh.faces, uv0, "metric",
                             loop=mesh.boundary_loop, cascade=False,
                             progress=lambda stage, x, seen=stages: seen.add(stage))
        assert ("symmetric_dirichlet" in stages) is opened
        assert np.all(signed_areas(uv, mesh.faces) > 0)
        assert report.final_energy < start
    # a strain limit's release keeps its opening whatever the size
    stages = set()
    release(mesh.vertices, mesh.faces, uv0, "metric", loop=mesh.boundary_loop,
            cascade=False, max_strain=0.5, progress=lambda stage, x: stages.add(stage))
    assert "symmetric_dirichlet" in stages


def _compressed(n: int, power: float = 4.0):
    """A flat ``n x n`` sheet and a map of it squeezed toward its centre (each vertex's
    offset scaled by its max-norm radius to the power ``power - 1``): the boundary in
    place, the middle faces squeezed to a tiny share of their area, as a fixed circle
    squeezes a deep patch (symmetric Dirichlet energy far above 100)."""
    v, f = shapes.height_field(n=n, amplitude=0.0)
    c = v[:, :2] - v[:, :2].mean(axis=0)
    r = np.abs(c).max(axis=1)
    return v, f, np.ascontiguousarray(c * ((r / r.max()) ** (power - 1))[:, None])


def test_isotropic_step_opens_a_compressed_start_then_slim_steps_follow():
    """Above ``isotropic_above`` the first step is :meth:`isotropic_target`'s, flip-free
    and a large decrease of the energy; later steps (and every step of a start below it,
    or where its factorisation fails) are SLIM's, bit for bit."""
    v, f, uv = _compressed(16)
    guarded = np.ones(len(f), dtype=bool)
    plain = SymmetricDirichletRelease(v, f)
    iso = SymmetricDirichletRelease(v, f, isotropic_above=100.0)
    e0 = plain.energy_of(uv)
    assert e0 > 1e4
    new, t = iso.step(uv, guarded)
    assert iso.isotropic and iso.steps == 1 and 0 < t <= 1
    assert np.all(signed_areas(new, f) > 0)
    assert iso.energy_of(new) < 1e-3 * e0
    # the second step is SLIM's: the same bits as a plain stepper's from there
    again, _ = iso.step(new, guarded)
    ref, _ = SymmetricDirichletRelease(v, f).step(new, guarded)
    assert np.array_equal(again, ref)
    # below the threshold, or where the isotropic factorisation fails: SLIM's first step
    low = SymmetricDirichletRelease(v, f, isotropic_above=10 * e0)
    first, _ = low.step(uv, guarded)
    slim, _ = plain.step(uv, guarded)
    assert not low.isotropic and np.array_equal(first, slim)
    failing = SymmetricDirichletRelease(v, f, isotropic_above=100.0)

    def fail(_uv):
        raise errors.SolverFailed("indefinite")

    failing.isotropic_target = fail
    first, _ = failing.step(uv, guarded)
    assert not failing.isotropic and np.array_equal(first, slim)


def test_metric_opening_takes_the_isotropic_step_on_large_compressed_starts():
    """The ``metric`` opening's first step is the isotropic one only on a patch of at least
    :data:`.recipes.OPENING_MIN_FACES` faces whose start's energy is above
    :data:`.recipes.ISOTROPIC_OPENING_ENERGY`; after it, :func:`.recipes.open_enough` is
    asked only from :data:`.recipes.ISOTROPIC_OPEN_AFTER` steps on."""
    calls, asked = [], []
    real_target = SymmetricDirichletRelease.isotropic_target
    real_open = recipes.open_enough

    def target(self, uv):
        calls.append(len(uv))
        return real_target(self, uv)

    def spy(vertices, faces, share=None, areas=None):
        test = real_open(vertices, faces, share, areas)
        return lambda uv: asked.append(test(uv)) or asked[-1]

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(SymmetricDirichletRelease, "isotropic_target", target)
        mp.setattr(recipes, "open_enough", spy)
        steps = []
        real_step = SymmetricDirichletRelease.step
        mp.setattr(SymmetricDirichletRelease, "step",
                   lambda self, *a, **k: steps.append(1) or real_step(self, *a, **k))
        v, f, uv = _compressed(50)  # 4802 faces
        assert len(f) >= recipes.OPENING_MIN_FACES
        out, report = release(v, f, uv, "metric", tolerance=5e-4,
                              loop=Mesh.from_arrays(v, f).boundary_loop, cascade=False)
        assert calls == [len(v)]
        assert len(steps) >= recipes.ISOTROPIC_OPEN_AFTER
        # asked at the start, then from the ISOTROPIC_OPEN_AFTER-th step on
        assert len(asked) == 1 + len(steps) - recipes.ISOTROPIC_OPEN_AFTER + 1
        assert np.all(signed_areas(out, f) > 0)
        assert report.final_energy < 1e-6  # a flat sheet: exact again
        calls.clear()
        v, f, uv = _compressed(16)  # 450 faces: no opening (OPENING_MIN_FACES)
        release(v, f, uv, "metric", tolerance=5e-4,
                loop=Mesh.from_arrays(v, f).boundary_loop, cascade=False)
        assert not calls
        v, f, uv = _compressed(50, power=1.3)  # a mild squeeze: below the threshold
        sd = SymmetricDirichletRelease(v, f)
        assert sd.energy_of(uv) < recipes.ISOTROPIC_OPENING_ENERGY
        release(v, f, uv, "metric", tolerance=5e-4,
                loop=Mesh.from_arrays(v, f).boundary_loop, cascade=False)
        assert not calls


_WARM_COVERS = """
import sys
from flatten_core import FlattenOptions, flatten_arrays
from flatten_core.mesh.io import load_mesh
from flatten_core.release import kernels
kernels.warm()
def counts():
    return {(m.__name__, k): len(o.signatures) for m in list(sys.modules.values())
            if getattr(m, "__name__", "").startswith("flatten_core")
            for k, o in vars(m).items() if hasattr(o, "signatures") and hasattr(o, "py_func")}
before = counts()
for name, repair in (("nefertiti.off", False), ("holes.off", True)):
    mesh = load_mesh(sys.argv[1] + "/" + name, repair=repair)
    flatten_arrays(mesh.vertices, mesh.faces, 0, FlattenOptions())
after = counts()
print(sorted(k[1] for k in after if after[k] != before.get(k)))
"""


def test_warm_compiles_every_signature_the_default_takes():
    """After ``kernels.warm()`` a default call, on a disk or a patch with holes (whose
    polish is the Python loop), compiles no numba signature of its own: a worker's first
    request would otherwise pay the compilation (seconds without numba's disk cache)."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _WARM_COVERS, str(DATA)], cwd=ROOT,
                         capture_output=True, text=True, timeout=600, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout
