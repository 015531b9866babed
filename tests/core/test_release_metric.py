"""The E_S + E_C release: exact gradient, flip-free, strain-capped, lower paper errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flatten_core import FlattenOptions, Mesh, flatten, shapes
from flatten_core.mesh.io import load_mesh
from flatten_core.metrics import measure, signed_areas
from flatten_core.release.budget import Budget
from flatten_core.release.flip_guard import signed_double_areas
from flatten_core.release.metric import STRAIN_CAP_SLACK, MetricRelease, polish, strain_cap
from tests.conftest import DATA


def release_metric(vertices, faces, uv, max_iterations, keep="dominant", cap_strain=True):
    """The polish alone from ``uv``, strain capped at the start's worst edge (or not)."""
    obj = MetricRelease(vertices, faces)
    obj.max_strain = strain_cap(obj, uv) if cap_strain else None
    out, info = polish(obj, uv, Budget(max_iterations), keep=keep)
    return out, info


def _start(vertices, faces, relax="none"):
    mesh = Mesh.from_arrays(vertices, faces)
    return mesh, flatten(mesh, FlattenOptions(relax=relax, n_v=64,
                                              relax_time_limit="none")).uv


@pytest.mark.parametrize("bounded", [False, True])
@pytest.mark.parametrize("max_strain", [None, 2.0])
@pytest.mark.parametrize("delta", [1e-2, 1e-3])
def test_metric_gradient_matches_finite_differences(max_strain, delta, bounded):
    mesh, uv = _start(*shapes.sphere_cap(n=10))
    obj = MetricRelease(mesh.vertices, mesh.faces, max_strain=max_strain)
    if bounded:  # both penalties active: bounds under the errors at uv
        obj.evaluate(uv, delta, gradient=False)
        obj.bounds = (0.5 * obj.smoothed[0], 0.8 * obj.smoothed[1])
    _, g = obj.evaluate(uv, delta)
    rng = np.random.default_rng(1)
    for _ in range(4):
        d = rng.normal(size=uv.shape)
        h = 1e-8 * np.sqrt(obj.total_area)  # |x| smoothed over 1e-2: sharp curvature
        up = obj.evaluate(uv + h * d, delta, gradient=False)[0]
        down = obj.evaluate(uv - h * d, delta, gradient=False)[0]
        # (the round-off of the difference, about 1e-16 of the value over h, is absolute:
        # a direction nearly orthogonal to g gets it beside a tiny slope)
        assert (up - down) / (2 * h) == pytest.approx(
            float(np.vdot(g, d)), rel=1e-5, abs=1e-8 * np.linalg.norm(g) * np.linalg.norm(d))


class _Pull:
    """A further objective term: ``|uv - at|^2`` summed, with its gradient."""

    def __init__(self, at):
        self.at = at

    def energy(self, uv):
        return float(((uv - self.at) ** 2).sum())

    def gradient(self, uv):
        return 2.0 * (uv - self.at)


@pytest.mark.parametrize("bounded", [False, True])
@pytest.mark.parametrize("max_strain", [None, 2.0])
def test_fused_evaluation_is_the_separate_one_to_the_bit(max_strain, bounded):
    """One pass for value and gradient gives exactly what two give (the polish switches
    between them, so any difference would make its result depend on that switch), also
    when the penalty weights change between calls, and past the strain cap."""
    mesh, uv = _start(*shapes.sphere_cap(n=10))
    rng = np.random.default_rng(3)
    trials = [uv + 1e-3 * rng.normal(size=uv.shape) for _ in range(4)]
    fused, separate = (MetricRelease(mesh.vertices, mesh.faces, max_strain=max_strain)
                       for _ in range(2))
    for obj in (fused, separate):
        obj.terms = (_Pull(uv),)  # a further energy (as the seam chains add) joins both
        if bounded:  # the penalties switch on and off between the trials
            obj.evaluate(uv, 1e-2, gradient=False)
            obj.bounds = tuple(1.0001 * x for x in obj.smoothed)
    for x in (uv, *trials, uv):
        value, grad = fused.evaluate_fused(x, 1e-2)
        expected, expected_grad = separate.evaluate(x, 1e-2)
        assert value == expected
        assert np.array_equal(grad, expected_grad)
        assert fused.exact == separate.exact
    if max_strain is not None:  # past the cap: infinite, no gradient
        far = 10.0 * uv
        assert fused.evaluate_fused(far, 1e-2) == (np.inf, None)
        assert separate.evaluate(far, 1e-2) == (np.inf, None)


@pytest.mark.parametrize("bounded", [False, True])
@pytest.mark.parametrize("max_strain", [None, 2.0])
def test_trial_and_its_gradient_are_the_evaluations_to_the_bit(max_strain, bounded):
    """The line search's compiled trial (step, sign check and value in one call) and the
    gradient from its kept square roots give exactly :meth:`evaluate`'s value and gradient
    at ``uv + t d``; a step that inverts a guarded face is refused, and the gradient of a
    point that is not the last trial's is computed afresh (still the same)."""
    mesh, uv = _start(*shapes.sphere_cap(n=10))
    rng = np.random.default_rng(5)
    guarded = signed_double_areas(uv, mesh.faces) > 0
    fast, separate = (MetricRelease(mesh.vertices, mesh.faces, max_strain=max_strain)
                      for _ in range(2))
    for obj in (fast, separate):
        obj.terms = (_Pull(uv),)
        if bounded:
            obj.evaluate(uv, 1e-2, gradient=False)
            obj.bounds = tuple(1.0001 * x for x in obj.smoothed)
    for _ in range(4):
        d = 1e-3 * rng.normal(size=uv.shape)
        new, positive, value = fast.trial(uv, d, 0.5, guarded, 1e-2)
        assert positive
        assert np.array_equal(new, uv + 0.5 * d)
        expected, expected_grad = separate.evaluate(new, 1e-2)
        assert value == expected
        assert fast.exact == separate.exact
        assert np.array_equal(fast.gradient(new, 1e-2), expected_grad)
        assert np.array_equal(fast.gradient(new.copy(), 1e-2), expected_grad)
    flip = np.zeros_like(uv)
    f = int(np.flatnonzero(guarded)[0])
    a, b = mesh.faces[f, :2]
    flip[a], flip[b] = uv[b] - uv[a], uv[a] - uv[b]  # swaps two corners: inverts face f
    assert fast.trial(uv, flip, 1.0, guarded, 1e-2)[1] is False


def test_kept_roots_serve_only_their_own_smoothing():
    """A trial's kept square roots are of its smoothing delta: the gradient at that very
    point at another delta (the polish's next stage) is computed afresh, exactly
    :meth:`evaluate`'s there. (They served it, 0.03 off, whenever the stage's first point
    was the last trial's array object; ``np.ascontiguousarray(x, dtype=np.float64)``
    returns ``x`` itself for a kernel's output when numba compiled the kernel in the
    process, a new view when it loaded it from its disk cache (an equal dtype, not
    numpy's own object): the Python polish's pattern hung on that.)"""
    mesh, uv = _start(*shapes.sphere_cap(n=10))
    guarded = signed_double_areas(uv, mesh.faces) > 0
    fast, separate = (MetricRelease(mesh.vertices, mesh.faces) for _ in range(2))
    d = 1e-3 * np.random.default_rng(7).normal(size=uv.shape)
    new, positive, _ = fast.trial(uv, d, 0.5, guarded, 1e-2)
    assert positive
    _, expected = separate.evaluate(new.copy(), 1e-4)
    assert np.array_equal(fast.gradient(new, 1e-4), expected)  # the same object
    assert np.array_equal(fast.gradient(new, 1e-2), separate.evaluate(new.copy(), 1e-2)[1])


@pytest.mark.parametrize("bounded", [False, True])
def test_compiled_line_search_is_the_python_one_to_the_bit(bounded):
    """The polish's line search in one compiled call takes the same trial as the loop over
    :meth:`MetricRelease.trial` (which the polish keeps for scaffolds, further terms and
    admissibility tests): the same step, point, value, exact errors and gradient; uphill,
    within its trials, it gives up (None)."""
    from flatten_core.release.metric import _line_search

    mesh, uv = _start(*shapes.sphere_cap(n=10))
    guarded = signed_double_areas(uv, mesh.faces) > 0
    rng = np.random.default_rng(7)
    obj = MetricRelease(mesh.vertices, mesh.faces, max_strain=0.5)
    if bounded:
        obj.evaluate(uv, 1e-2, gradient=False)
        obj.bounds = tuple(0.9 * x for x in obj.smoothed)  # the penalties act
    value, g = obj.evaluate(uv, 1e-2)
    taken = 0
    for scale in (1e-3, 1e-2, 1e-1, 1.0):
        d = -g * scale / np.abs(g).max() + 0.2 * scale * rng.normal(size=uv.shape)
        slope = float((g * d).sum())
        got = obj.line_search(uv, d, 1.0, slope, value, guarded, 1e-2, 40)
        exact = obj.exact
        want = _line_search(obj, uv, d, 1.0, slope, value, guarded, 1e-2, None)
        assert (got is None) == (want is None)
        if got is not None:
            taken += 1
            assert got[1] == want[1] and got[2] == want[2]
            assert np.array_equal(got[0], want[0])
            assert exact == obj.exact
            assert np.array_equal(got[3], obj.gradient(want[0], 1e-2))
            assert np.array_equal(got[3], obj.evaluate(want[0], 1e-2)[1])
    assert taken >= 2
    d = -g / np.abs(g).max()  # uphill: no trial is taken
    assert obj.line_search(uv, -d, 1.0, 1e-300, value, guarded, 1e-2, 5) is None


def _polished(mesh, uv, budget, keep, python=False):
    obj = MetricRelease(mesh.vertices, mesh.faces)
    obj.max_strain = strain_cap(obj, uv)
    if python:  # the loop in Python, as for a supernodal factor
        obj._compiled = False
    return polish(obj, uv, budget, keep=keep)


@pytest.mark.parametrize("keep", ["dominant", "last"])
def test_compiled_polish_is_the_python_loop_to_the_bit(keep, monkeypatch):
    """A stage of the polish run as one compiled call (:func:`.kernels.polish_stage`, the
    preconditioner solved on CHOLMOD's simplicial factor) takes the Python loop's every
    step: the same map, iterations, step, energies and stop, also when the budget ends in
    a stage; it runs in calls of ``CALL_ITERATIONS``, with a clock or progress to report
    of :func:`~flatten_core.release.metric.chunk` iterations, and ends the same."""
    from flatten_core.release import metric

    monkeypatch.setattr(metric, "CHUNK_ITERATIONS", 5)  # (several chunks below)
    monkeypatch.setattr(metric, "CALL_ITERATIONS", 7)
    mesh, uv = _start(*shapes.sphere_cap(n=14))
    for iterations in (500, 23):
        want_uv, want = _polished(mesh, uv, Budget(iterations), keep, python=True)
        assert want["iterations"] > 2 * metric.chunk(len(uv))
        reported: list[float] = []
        for budget in (Budget(iterations), Budget(iterations, time_limit=1e9),
                       Budget(iterations, progress=lambda s, f, to=reported: to.append(f))):
            got_uv, got = _polished(mesh, uv, budget, keep)
            assert np.array_equal(got_uv, want_uv)
            assert got == want
            assert budget.used == want["iterations"]
        assert len(reported) >= 3 and reported == sorted(reported)
    assert want["stop"] == "iterations"


class _Ticking(Budget):
    """A budget whose clock reads one second per iteration spent."""

    @property
    def seconds(self) -> float:
        return float(self.used)


def test_compiled_polish_looks_at_its_deadline_between_chunks(monkeypatch):
    """With a clock the compiled polish runs chunks of iterations and looks at the clock
    between them: the deadline stops it at the first chunk's end past it, on the map the
    same iterations take without a clock."""
    from flatten_core.release import metric

    monkeypatch.setattr(metric, "CHUNK_ITERATIONS", 5)
    mesh, uv = _start(*shapes.sphere_cap(n=14))
    assert metric.chunk(len(uv)) == 5
    out, info = _polished(mesh, uv, _Ticking(500, time_limit=30.5), "last")
    assert info["stop"] == "time_limit" and info["iterations"] == 35
    want_uv, want = _polished(mesh, uv, Budget(35), "last", python=True)
    assert np.array_equal(out, want_uv) and info["energies"] == want["energies"]


def _reference_sums_and_gradient(obj, uv, delta, max_strain):
    """The objective's sums and gradient parts as one plain loop computes them, every
    division done (the kernels skip those a product shows to be clear of a barrier)."""
    import math

    es = ec = bar = xes = xec = sbar = 0.0
    g = np.zeros((3, len(uv), 2))
    near_at = 0.1 * max_strain
    wa = wb = 1.0 / obj.total_area
    wl = ws = 1.0 / obj.total_length
    for (ia, ib), l0, w in zip(obj.edges, obj.edge_rest, obj.edge_faces, strict=True):
        ia, ib, l0, w = int(ia), int(ib), float(l0), float(w)
        ex, ey = float(uv[ib, 0] - uv[ia, 0]), float(uv[ib, 1] - uv[ia, 1])
        length = math.sqrt(ex * ex + ey * ey)
        dl = length - l0
        eps = delta * l0
        root = math.sqrt(dl * dl + eps * eps)
        inv = w / max(length, 1e-300)
        ec += w * (root - eps)
        xec += w * abs(dl)
        c = wl * dl / root * inv
        g[1, ib] += (c * ex, c * ey)
        g[1, ia] -= (c * ex, c * ey)
        margin = max_strain - abs(dl) / l0
        assert margin > 0
        if margin < near_at:
            lm = math.log(margin / near_at)
            sbar += w * l0 * lm * lm
            sgn = 1.0 if dl > 0 else (-1.0 if dl < 0 else 0.0)
            c = -ws * 2.0 * lm / margin * sgn * inv
            g[2, ib] += (c * ex, c * ey)
            g[2, ia] -= (c * ex, c * ey)
    for (i0, i1, i2), at in zip(obj.faces, obj.areas, strict=True):
        (x0, y0), (x1, y1), (x2, y2) = (map(float, uv[i]) for i in (i0, i1, i2))
        at = float(at)
        a = 0.5 * ((x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0))
        xes += abs(abs(a) - at)
        if a > 0:
            da = a - at
            eps = delta * at
            root = math.sqrt(da * da + eps * eps)
            es += root - eps
            parts = [(0, wa * da / root)]
            r = a / at
            if r < obj.barrier_ratio:
                lg = math.log(r / obj.barrier_ratio)
                bar += at * lg * lg
                parts.append((2, wb * 2.0 * at * lg / a))
            for part, ga in parts:
                g[part, i0] += (-0.5 * ga * (y2 - y1), 0.5 * ga * (x2 - x1))
                g[part, i1] += (-0.5 * ga * (y0 - y2), 0.5 * ga * (x0 - x2))
                g[part, i2] += (-0.5 * ga * (y1 - y0), 0.5 * ga * (x1 - x0))
    return (es, ec, bar, xes, xec, sbar), g


def test_kernels_skip_only_divisions_that_cannot_matter():
    """The kernels skip an edge's strain division and a face's area-ratio division when
    a product shows it clear of its barrier; with the cap and the ratio set right at some
    edge's strain (over 0.9, where its barrier starts) and some face's ratio, and a hair
    either side, the sums, value and gradient are a plain loop's with every division done,
    to the bit."""
    mesh, uv = _start(*shapes.sphere_cap(n=8))
    obj = MetricRelease(mesh.vertices, mesh.faces)
    lengths = np.linalg.norm(uv[obj.edges[:, 1]] - uv[obj.edges[:, 0]], axis=1)
    strains = np.abs(lengths - obj.edge_rest) / obj.edge_rest
    ratios = signed_double_areas(uv, obj.faces) / 2.0 / obj.areas
    top = float(strains.max())
    ks = np.argsort(strains)[::-1][:3]  # (feasible with their barrier's start at 0.9 cap)
    fs = np.argsort(ratios)[[0, 2, len(ratios) // 2]]
    checked = 0
    for k, f in zip(ks, fs, strict=True):
        for hair in (1.0 - 1e-12, 1.0, 1.0 + 1e-12):
            cap = float(strains[k]) / 0.9 * hair
            if not cap > top:
                continue
            checked += 1
            obj.max_strain = cap
            obj.barrier_ratio = float(ratios[f]) * hair
            sums, parts = _reference_sums_and_gradient(obj, uv, 1e-2, cap)
            value, grad = obj.evaluate(uv, 1e-2)
            assert (*obj.smoothed, *obj.exact) == (
                sums[0] / obj.total_area, sums[1] / obj.total_length,
                sums[3] / obj.total_area, sums[4] / obj.total_length)
            assert value == (sums[0] / obj.total_area + sums[2] / obj.total_area
                             + sums[1] / obj.total_length + sums[5] / obj.total_length)
            assert np.array_equal(grad, parts[0] + parts[1] + parts[2])
            new, positive, trial_value = obj.trial(uv, np.zeros_like(uv), 0.0,
                                                   np.ones(len(obj.faces), bool), 1e-2)
            assert positive and trial_value == value
            assert np.array_equal(obj.gradient(new, 1e-2), grad)
    assert checked >= 4


def test_metric_exact_errors_are_the_papers():
    mesh, uv = _start(*shapes.saddle(n=8))
    m = measure(mesh.vertices, mesh.faces, uv)
    obj = MetricRelease(mesh.vertices, mesh.faces)
    es, ec = obj.errors_of(uv)
    assert (es, ec) == pytest.approx((m.area_error, m.shape_error), rel=1e-12)
    obj.evaluate(uv, 1e-3, gradient=False)
    assert obj.exact == pytest.approx((es, ec), rel=1e-12)


@pytest.mark.parametrize("make", [shapes.sphere_cap, shapes.saddle])
def test_release_metric_bounds_stop_trading_one_error_for_the_other(make):
    """Unbounded, the sum buys E_S with E_C (E_C rises above the spring map's); with the
    default bounds both fall, E_S by at least a third."""
    mesh, uv0 = _start(*make(n=14), relax="spring")
    es0, ec0 = MetricRelease.exact_errors(mesh.vertices, mesh.faces, uv0)
    uv, _ = release_metric(mesh.vertices, mesh.faces, uv0, 300, keep="last")
    assert MetricRelease.exact_errors(mesh.vertices, mesh.faces, uv)[1] > ec0
    uv, _ = release_metric(mesh.vertices, mesh.faces, uv0, 300)
    es, ec = MetricRelease.exact_errors(mesh.vertices, mesh.faces, uv)
    assert es < 0.67 * es0 and ec < ec0


@pytest.mark.parametrize("make", [shapes.sphere_cap, shapes.saddle, shapes.height_field])
def test_release_metric_never_worse_than_its_start_and_caps_strain(make):
    """From the spring release of a smooth patch: neither error rises, no edge stretches
    beyond the cap (STRAIN_CAP_SLACK times the start's worst strain), no face flips."""
    mesh, uv0 = _start(*make(n=14))
    m0 = measure(mesh.vertices, mesh.faces, uv0)
    uv, report = release_metric(mesh.vertices, mesh.faces, uv0, max_iterations=300)
    m = measure(mesh.vertices, mesh.faces, uv)
    assert m.flipped_faces == 0
    assert m.area_error <= m0.area_error and m.shape_error <= m0.shape_error
    assert m.strain_max <= STRAIN_CAP_SLACK * m0.strain_max + 1e-8
    assert report["iterations"] > 0
    assert report["final"] == pytest.approx(m.area_error + m.shape_error)
    assert report["energies"][0] == pytest.approx(m0.area_error + m0.shape_error)


@pytest.mark.parametrize("name", ["three_peaks.off", "hand_lowres.obj"])
def test_relax_metric_lowers_both_errors_on_real_meshes(name):
    mesh = load_mesh(DATA / name)
    spring = flatten(mesh, FlattenOptions(relax="spring", relax_time_limit="none")).metrics
    result = flatten(mesh, FlattenOptions(relax="metric", relax_time_limit="none"))
    m = result.metrics
    assert m.flipped_faces == 0
    assert m.area_error < spring.area_error and m.shape_error < spring.shape_error
    assert m.area_error + m.shape_error < 0.8 * (spring.area_error + spring.shape_error)
    assert m.strain_max <= STRAIN_CAP_SLACK * spring.strain_max + 1e-8
    assert result.relax.energy == "metric" and result.relax.warm_start_iterations > 0


def test_release_metric_without_cap_may_exceed_the_start_strain_but_not_flip():
    v, f = shapes.sphere_cap(n=14, half_angle=1.2)
    mesh, uv0 = _start(v, f, relax="spring")
    uv, _ = release_metric(mesh.vertices, mesh.faces, uv0, max_iterations=300,
                           cap_strain=False)
    assert np.all(signed_areas(uv, mesh.faces) > 0)


@settings(max_examples=15, deadline=None)
@given(nu=st.integers(4, 9), nv=st.integers(4, 9), amp=st.floats(0.0, 1.5),
       freq=st.floats(0.5, 3.0), seed=st.integers(0, 2 ** 31 - 1))
def test_release_metric_never_inverts_a_face(nu, nv, amp, freq, seed):
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, 1, nv), indexing="ij")
    x, y = x.reshape(-1), y.reshape(-1)
    z = amp * np.sin(freq * 3 * x) * np.cos(freq * 2 * y) + rng.uniform(0, 0.05, x.shape)
    mesh = Mesh.from_arrays(np.stack([x, y, z], 1), shapes.grid_faces(nu, nv))
    # Tutte's theorem: convex boundary, positive weights, so the start is an embedding
    uv0 = flatten(mesh, FlattenOptions(method="fixed_circle", relax="none")).uv
    assert np.all(signed_areas(uv0, mesh.faces) > 0)
    uv, report = release_metric(mesh.vertices, mesh.faces, uv0, max_iterations=60,
                                cap_strain=bool(seed % 2))
    assert np.all(signed_areas(uv, mesh.faces) > 0)
    assert report["final"] <= report["energies"][0] * (1 + 1e-9)
