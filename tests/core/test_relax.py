"""Energy release: monotone, flip-free, scale-true, exact on developable patches."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flatten_core import FlattenOptions, Mesh, errors, flatten, shapes
from flatten_core.mesh import triangle_areas
from flatten_core.metrics import measure, signed_areas
from flatten_core.relax import (
    Relaxer,
    boundary_self_overlaps,
    local_frames,
    make_relaxer,
    max_flip_free_step,
    relax,
)


def _initial(vertices, faces):
    mesh = Mesh.from_arrays(vertices, faces)
    result = flatten(mesh, FlattenOptions(relax="none", n_v=64))
    return mesh, result.uv


@pytest.mark.parametrize("energy", ["arap", "spring", "symmetric_dirichlet"])
def test_relax_energy_decreases_monotonically(energy):
    mesh, uv0 = _initial(*shapes.sphere_cap(n=14))
    uv, report = relax(mesh.vertices, mesh.faces, uv0, energy, max_iterations=60,
                       tolerance=1e-9, loop=mesh.boundary_loop)
    e = np.array(report.energies)
    assert len(e) == report.iterations + 1 >= 5
    assert np.all(np.diff(e) <= 1e-15 * e[0]), e
    assert report.final_energy < 0.5 * report.initial_energy
    assert report.final_energy == pytest.approx(make_relaxer(mesh.vertices, mesh.faces,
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
    relaxer = make_relaxer(mesh.vertices, mesh.faces, energy)
    guarded = np.ones(len(mesh.faces), dtype=bool)
    energy_before = relaxer.energy_of(uv)
    for _ in range(15):
        before = uv
        uv, t = relaxer.step(uv, guarded)
        assert 0 <= t <= 1
        if t == 0:  # no admissible decrease (symmetric Dirichlet's proxy can stall)
            assert uv is before
            break
        assert np.all(signed_areas(uv, mesh.faces) > 0)
        energy_now = relaxer.energy_of(uv)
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
                                          relax_iterations=2000, relax_start="method"))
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
    assert result.relax.initial_energy < 1e-20
    assert _procrustes_error(v[:, :2], result.uv) < 1e-9


@pytest.mark.parametrize("make", [shapes.cylinder_strip, shapes.cone_sector])
@pytest.mark.parametrize("start", ["best", "method"])
def test_flatten_developable_below_1e4(make, start):
    result = flatten(Mesh.from_arrays(*make()), FlattenOptions(relax_start=start))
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
    uv, _ = relax(mesh.vertices, mesh.faces, uv0, "arap", max_iterations=300)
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


def test_relaxer_rejects_unknown_energy():
    v, f = shapes.saddle(n=4)
    with pytest.raises(errors.InvalidOption, match="relax energy"):
        Relaxer(v, f, "stretchy")


@pytest.mark.parametrize("energy", ["arap", "spring"])
@pytest.mark.parametrize("pin", [0, 7, -1])
def test_relaxer_global_step_solves_the_pinned_system(energy, pin):
    # the global step from the textbook assembly (dense, every face's 3 x 3 block, the
    # pinned vertex's row and column deleted) against the relaxer's
    v, f = shapes.saddle(n=6)
    n = len(v)
    pin = pin % n
    mesh, uv = _initial(v, f)
    relaxer = Relaxer(mesh.vertices, mesh.faces, energy, pin=pin)
    k, rhs = np.zeros((n, n)), np.zeros((n, 2))
    if energy == "arap":
        _, grads = local_frames(mesh.vertices, mesh.faces)
        areas = triangle_areas(mesh.vertices, mesh.faces)
        for t, face in enumerate(mesh.faces):
            g = grads[t]  # (3, 2)
            k[np.ix_(face, face)] += areas[t] * g @ g.T
            u, s, wt = np.linalg.svd(uv[face].T @ g)  # Jacobian (2, 2)
            r = u @ wt
            if np.linalg.det(r) < 0:
                r = u @ np.diag([1.0, -1.0]) @ wt
            rhs[face] += areas[t] * g @ r.T
    else:
        for i, j in mesh.edges:
            length = np.linalg.norm(mesh.vertices[i] - mesh.vertices[j])
            w = 1.0 / length
            k[[i, j, i, j], [i, j, j, i]] += [w, w, -w, -w]
            d = uv[i] - uv[j]
            rhs[i] += w * length * d / np.linalg.norm(d)
            rhs[j] -= w * length * d / np.linalg.norm(d)
    free = np.delete(np.arange(n), pin)
    want = uv.copy()
    want[free] = np.linalg.solve(k[np.ix_(free, free)],
                                 rhs[free] - k[np.ix_(free, [pin])] @ uv[[pin]])
    got = relaxer.global_step(uv)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * np.abs(want).max())
    assert got[pin].tolist() == uv[pin].tolist()


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1), scale=st.floats(0.01, 3.0))
def test_max_flip_free_step_limit_keeps_bounds_below_it_exact(seed, scale):
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.linspace(0, 1, 6), np.linspace(0, 1, 6), indexing="ij")
    uv = np.stack([x.reshape(-1), y.reshape(-1)], 1)
    faces = shapes.grid_faces(6, 6)
    d = scale * rng.standard_normal(uv.shape) / 6
    exact = max_flip_free_step(uv, d, faces)
    for limit in (0.5, 1.25, 4.0):
        got = max_flip_free_step(uv, d, faces, limit=limit)
        if exact <= limit:
            assert got == exact
        else:
            assert got > limit
