"""The cascade (coarse-to-fine ``metric`` release): the hierarchy keeps the start
flip-free, prolongation stays flip-free, the gate takes it on a smooth patch and drops it
on a deep one, and the result is the same to the bit on every run."""

from __future__ import annotations

import hashlib
import subprocess
import sys

import numpy as np

import flatten_core.pipeline as pipeline
from flatten_core import FlattenOptions, Mesh, flatten, shapes
from flatten_core.mesh.io import load_mesh
from flatten_core.metrics import measure, signed_areas
from flatten_core.release import multilevel
from flatten_core.release.budget import Budget
from flatten_core.release.recipes import release
from tests.conftest import DATA, ROOT


def _start(mesh: Mesh) -> np.ndarray:
    """The start the default pipeline hands its release (after the stretch re-solves)."""
    seen = []

    def record(vertices, faces, uv, *args, **kwargs):
        seen.append(np.array(uv))
        return uv, original(vertices, faces, uv, *args, **kwargs)[1]

    original = pipeline.release
    pipeline.release = record
    try:
        flatten(mesh, FlattenOptions(relax_iterations=1))
    finally:
        pipeline.release = original
    return seen[0]


def _smooth() -> Mesh:
    return Mesh.from_arrays(*shapes.height_field(n=50))  # 4802 faces


def test_hierarchy_keeps_the_boundary_and_the_start_positive():
    mesh = _smooth()
    uv = _start(mesh)
    h = multilevel.coarsen(mesh.vertices, mesh.faces, uv, mesh.boundary_loop,
                           len(mesh.vertices) // 8)
    assert len(h.faces) < len(mesh.faces) / 4
    assert np.all(np.isin(mesh.boundary_loop, h.kept))  # the loop stays whole
    np.testing.assert_array_equal(h.coarse_vertices, mesh.vertices[h.kept])
    coarse = Mesh.from_arrays(h.coarse_vertices, h.faces)  # a manifold disk again
    assert len(coarse.boundary_loop) == len(mesh.boundary_loop)
    assert np.all(signed_areas(h.restrict(uv), h.faces) > 0)


def test_prolonged_maps_are_flip_free():
    mesh = _smooth()
    uv = _start(mesh)
    h = multilevel.coarsen(mesh.vertices, mesh.faces, uv, mesh.boundary_loop,
                           len(mesh.vertices) // 8)
    loop = h.to_coarse(mesh.boundary_loop)
    released, _ = release(h.coarse_vertices, h.faces, h.restrict(uv), "metric", loop=loop)
    for coarse_uv in (h.restrict(uv), released):
        fine, _ = multilevel.prolong(h, coarse_uv)
        np.testing.assert_array_equal(fine[h.kept], coarse_uv)
        assert np.all(signed_areas(fine, mesh.faces) > 0)


def test_gate_takes_the_cascade_on_a_smooth_patch():
    mesh = _smooth()
    uv = _start(mesh)
    tol = FlattenOptions().relax_tolerance
    out, info = multilevel.cascade(mesh.vertices, mesh.faces, uv, (mesh.boundary_loop,),
                                   Budget(500), tol)
    assert info["start"] <= multilevel.CASCADE_START_ERRORS
    assert out is not None
    assert np.all(signed_areas(out, mesh.faces) > 0)
    alone, rep = release(mesh.vertices, mesh.faces, uv, "metric", loop=mesh.boundary_loop,
                         tolerance=tol, cascade=False)
    ours = measure(mesh.vertices, mesh.faces, out, mesh.edges)
    ref = measure(mesh.vertices, mesh.faces, alone, mesh.edges)
    # the quality bar (within 1.10x of the release on this level alone), in at most half
    # the fine iterations that release takes
    assert (ours.area_error + ours.shape_error
            <= 1.10 * (ref.area_error + ref.shape_error))
    assert info["iterations"] <= rep.iterations / 2, (info["iterations"], rep.iterations)


def test_gate_drops_the_cascade_on_a_deep_patch():
    mesh = load_mesh(DATA / "three_peaks.off")
    uv = _start(mesh)
    budget = Budget(500)
    out, info = multilevel.cascade(mesh.vertices, mesh.faces, uv, mesh.loops, budget, 1e-6)
    assert out is None and info["start"] > multilevel.CASCADE_START_ERRORS
    assert budget.used == 0  # nothing spent: the ordinary release gets the whole budget


def test_a_dropped_cascade_leaves_the_release_unchanged():
    mesh = Mesh.from_arrays(*shapes.saddle(n=50, curvature=4.0))  # deep, 4802 faces
    assert mesh.n_faces >= multilevel.CASCADE_MIN_FACES
    uv = _start(mesh)
    assert multilevel.cascade(mesh.vertices, mesh.faces, uv, mesh.loops, Budget(500),
                              1e-6)[0] is None
    kept, rep = release(mesh.vertices, mesh.faces, uv, "metric", loop=mesh.loops,
                        iterations=60)
    alone, rep_alone = release(mesh.vertices, mesh.faces, uv, "metric", loop=mesh.loops,
                               iterations=60, cascade=False)
    np.testing.assert_array_equal(kept, alone)
    assert rep.iterations == rep_alone.iterations


def _digest(uv: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(uv).tobytes()).hexdigest()


def test_the_cascade_is_deterministic_across_runs_and_processes():
    mesh = _smooth()
    first = flatten(mesh, FlattenOptions()).uv
    again = flatten(mesh, FlattenOptions()).uv
    np.testing.assert_array_equal(first, again)
    code = ("import hashlib, numpy as np\n"
            "from flatten_core import FlattenOptions, Mesh, flatten, shapes\n"
            "uv = flatten(Mesh.from_arrays(*shapes.height_field(n=50)), FlattenOptions()).uv\n"
            "print(hashlib.sha256(np.ascontiguousarray(uv).tobytes()).hexdigest())\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=600, check=True,
                         env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert out.stdout.strip() == _digest(first)


def test_an_exact_start_takes_no_cascade():
    # a developable strip: its start is exact to round-off, which the release on its own
    # level keeps in a few iterations and a prolonged map would not be
    mesh = Mesh.from_arrays(*shapes.cylinder_strip(n_around=100, n_along=30))  # 5742 faces
    assert mesh.n_faces >= multilevel.CASCADE_MIN_FACES
    uv = _start(mesh)
    out, info = multilevel.cascade(mesh.vertices, mesh.faces, uv, mesh.loops, Budget(500),
                                   1e-6)
    assert out is None and info["start"] <= multilevel.CASCADE_START_FLOOR
