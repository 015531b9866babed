"""The springs' compiled stage (:meth:`.local_global.SpringRelease.stage`,
:func:`.kernels.spring_stage`) against :func:`.recipes.iterate`'s Python loop, bit for bit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from flatten_core import FlattenOptions, Mesh, flatten, shapes
from flatten_core.release import kernels, recipes
from flatten_core.release.budget import Budget
from flatten_core.release.local_global import SpringRelease


def _start(vertices, faces, squeeze=1.0):
    """A mesh and its harmonic map, the map's y scaled by ``squeeze`` (a compressed start
    whose springs push against the flip guard)."""
    mesh = Mesh.from_arrays(vertices, faces)
    uv = flatten(mesh, FlattenOptions(relax="none")).uv.copy()
    uv[:, 1] *= squeeze
    return mesh, uv


STARTS = {
    "sphere_cap": lambda: _start(*shapes.sphere_cap(n=14)),
    "saddle": lambda: _start(*shapes.saddle(n=12, curvature=1.5)),
    "squeezed": lambda: _start(*shapes.sphere_cap(n=12, half_angle=1.2), squeeze=0.2),
}


def _run(mesh, uv, budget, python, cap=None, share=1.0, tolerance=1e-9):
    spring = SpringRelease(mesh.vertices, mesh.faces, edges=mesh.edges)
    if python:  # the loop in Python, as where the factor is not simplicial
        spring.stage = lambda *args: None
    return recipes.iterate(spring, uv, budget, tolerance, cap, share=share)


def _budgets(iterations, reported):
    return (Budget(iterations), Budget(iterations, time_limit=1e9),
            Budget(iterations, progress=lambda s, f, to=reported: to.append((s, f))))


@pytest.mark.parametrize("name", sorted(STARTS))
def test_compiled_springs_are_the_python_loop_to_the_bit(name):
    """Every budget shape (the stage's cap, the share of a recipe, the budget's end, a
    clock, progress to report) ends on the same map, iterations, least step, energies
    and stop as the Python loop, and spends the same iterations."""
    mesh, uv = STARTS[name]()
    stops = set()
    for iterations, cap, share, tolerance in (
            (200, None, 1.0, 1e-9), (200, None, 1.0, 1e-2),
            (200, recipes.SPRING_ITERATIONS, 0.5, 1e-9), (12, None, 0.5, 1e-9),
            (7, None, 1.0, 1e-9)):
        want_reported: list = []
        want_budget = Budget(iterations, progress=lambda s, f, to=want_reported: to.append(
            (s, f)))
        want_uv, want = _run(mesh, uv, want_budget, True, cap, share, tolerance)
        stops.add(want["stop"])
        reported: list = []
        for budget in _budgets(iterations, reported):
            got_uv, got = _run(mesh, uv, budget, False, cap, share, tolerance)
            assert np.array_equal(got_uv, want_uv)
            assert got == want
            assert budget.used == want_budget.used
        assert reported == want_reported
    assert {"iterations", "flip_guard"} <= stops


def test_compiled_springs_meet_the_flip_guard_and_the_tolerance():
    """The starts above reach the compiled stage's own stops: a step cut by the flip
    guard (the least step below 1) and the tolerance."""
    seen = []
    for make in STARTS.values():
        mesh, uv = make()
        for tolerance in (1e-9, 1e-2):
            spring = SpringRelease(mesh.vertices, mesh.faces)
            guarded = np.ones(len(mesh.faces), dtype=bool)
            _, energies, min_step, done, stop = spring.stage(uv, guarded, 500, tolerance,
                                                             1e-15, 1.0)
            assert done >= len(energies) >= 1
            assert np.all(np.diff([spring.energy_of(uv), *energies]) <= 0)
            seen.append((stop, min_step))
    assert any(m < 1.0 for _, m in seen)
    assert {s for s, _ in seen} == {"tolerance", "flip_guard"}


def test_a_solve_to_refine_goes_to_the_python_loop(monkeypatch):
    """A residual the compiled stage does not take as surely passing the Python loop's
    check (here: any, with the limit at 0) leaves that iteration to the Python loop,
    which refines it as before: the same result as the loop alone."""
    from flatten_core import constants

    mesh, uv = STARTS["sphere_cap"]()
    want_uv, want = _run(mesh, uv, Budget(30), True)
    spring = SpringRelease(mesh.vertices, mesh.faces)
    guarded = np.ones(len(mesh.faces), dtype=bool)
    monkeypatch.setattr(constants, "TOL", dataclasses.replace(constants.TOL, residual=0.0))
    assert spring.stage(uv, guarded, 5, 1e-9, 1e-15, 1.0)[3:] == (0, "")
    got_uv, got = _run(mesh, uv, Budget(30), False)
    assert np.array_equal(got_uv, want_uv) and got == want


def test_spring_stage_kernel_refuses_a_residual_above_its_limit():
    """:func:`.kernels.spring_stage` runs no iteration whose solve's residual is not below
    the limit it is given."""
    mesh, uv = STARTS["saddle"]()
    spring = SpringRelease(mesh.vertices, mesh.faces)
    lp, li, lx, perm = spring.factor_arrays(exact=True)
    k = spring.matrix
    last, rhs = spring._terms(uv)
    out = kernels.spring_stage(
        uv, rhs, last, 1.0, 5, 1e-9, 1e-15, spring._faces,
        np.ones(len(mesh.faces), dtype=bool), spring.edges, spring.lengths, spring.w,
        spring.total, spring.free, spring.pin, spring._k_fp, lp, li, lx, perm,
        k.indptr.astype(np.int64), k.indices.astype(np.int64), k.data, -1.0,
        1.25, 0.8, np.zeros(5))
    assert out[0] is uv and out[4:] == (0, 0, kernels.SPRING_REFINE)


def test_compiled_springs_halve_a_step_past_the_bound_as_the_loop_does(monkeypatch):
    """A step taken past the flip-free bound (a safety factor above 1, so that the
    trials are halved until every guarded face is positive) is halved alike in both
    loops."""
    from flatten_core.release import flip_guard, local_global

    for module in (flip_guard, local_global):
        monkeypatch.setattr(module, "STEP_SAFETY", 3.0)
    mesh, uv = STARTS["squeezed"]()
    got_uv, got = _run(mesh, uv, Budget(100), False)
    trials = []
    positive = kernels.all_positive
    monkeypatch.setattr(kernels, "all_positive",
                        lambda *args: trials.append(1) or positive(*args))
    want_uv, want = _run(mesh, uv, Budget(100), True)
    assert len(trials) > want["iterations"] >= 3  # (some steps halved)
    assert np.array_equal(got_uv, want_uv) and got == want


def test_split_pinned_is_split_free_with_a_dense_column():
    """:func:`.solve.split_pinned`: :func:`.solve.split_free`'s blocks for one fixed id,
    the fixed column dense, the same numbers and pattern."""
    from flatten_core.solve import split_free, split_pinned

    mesh, _ = STARTS["saddle"]()
    k = SpringRelease(mesh.vertices, mesh.faces).matrix
    for pin in (0, 7, k.shape[0] - 1):
        ff, column = split_pinned(k, pin)
        want_ff, want_fp = split_free(k, np.array([pin]))
        for a, b in ((ff.indptr, want_ff.indptr), (ff.indices, want_ff.indices),
                     (ff.data, want_ff.data), (column, want_fp.toarray().reshape(-1))):
            assert a.dtype == b.dtype and np.array_equal(a, b)
        assert np.count_nonzero(column) == len(k[pin].indices) - 1


def test_metric_release_takes_the_meshs_edges_and_areas_to_the_bit():
    """The polish's edges, rest lengths, faces per edge and areas from the mesh
    (``edge_data``, ``face_areas``) are the ones it finds itself, bit for bit."""
    from flatten_core.release.metric import MetricRelease

    for make in STARTS.values():
        mesh, _ = make()
        own = MetricRelease(mesh.vertices, mesh.faces)
        given = MetricRelease(mesh.vertices, mesh.faces, face_areas=mesh.face_areas,
                              edge_data=(mesh.edges, mesh.edge_lengths,
                                         mesh.edge_face_counts))
        for name in ("edges", "edge_rest", "edge_faces", "areas"):
            a, b = getattr(given, name), getattr(own, name)
            assert a.dtype == b.dtype and a.flags.writeable and np.array_equal(a, b), name


def test_compiled_boundary_crossing_answers_as_the_numpy_sweep():
    """:func:`.kernels.boundary_crossing` (what :func:`.flip_guard.boundary_self_overlaps`
    runs once the kernels are loaded) gives :meth:`.flip_guard._Segments.cross`'s answer:
    random loops (most of them crossing), simple stars, and loops on an integer grid
    whose segments touch, overlap and run collinear, one loop or several."""
    from flatten_core.release.flip_guard import _Segments

    rng = np.random.default_rng(5)
    answers = []
    for case in range(600):
        count = int(rng.integers(1, 4))
        sizes = rng.integers(3, 14, size=count)
        kind = case % 3
        uv = []
        for b in sizes:
            if kind == 0:
                pts = rng.normal(size=(b, 2))
            elif kind == 1:
                angle = np.sort(rng.uniform(0, 2 * np.pi, b))
                radius = rng.uniform(0.5, 1.0, b)
                pts = np.stack([radius * np.cos(angle), radius * np.sin(angle)], 1)
                pts += 3.0 * len(uv)
            else:
                pts = rng.integers(0, 4, size=(b, 2)).astype(float)
            uv.append(pts)
        offsets = np.cumsum([0, *sizes[:-1]])
        loops = [np.arange(o, o + b) for o, b in zip(offsets, sizes, strict=True)]
        uv = np.concatenate(uv)
        segments = _Segments(loops if count > 1 else loops[0])
        want = segments.cross(uv)
        got = kernels.boundary_crossing(uv, segments.start, segments.end)
        assert got == want, case
        answers.append(want)
    assert 100 < sum(answers) < 500
