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


def test_stretch_blocks_are_split_free_of_the_laplacian():
    """Each re-solve's blocks, written into the first one's layout, are
    ``split_free(laplacian(W), fixed)`` to the bit (pattern and values), for new weights on
    the same pattern; a pattern with a stored diagonal takes that route itself."""
    import scipy.sparse as sp

    from flatten_core.maps.weights import edge_weight_matrix, laplacian
    from flatten_core.mesh.topology import boundary_loops
    from flatten_core.solve import split_free
    from tests.meshgen import grid_patch

    v, f = grid_patch(6, 5)
    w0 = sp.csr_matrix(edge_weight_matrix(v, f, "inverse_distance"))
    fixed = boundary_loops(f)[0]
    rng = np.random.default_rng(2)
    for k, pattern in enumerate((w0, w0 + sp.identity(w0.shape[0], format="csr"))):
        pattern = sp.csr_matrix(pattern)
        blocks = stretch._Blocks(pattern, fixed)
        assert blocks.fast == (k == 0)
        for _ in range(2):
            data = pattern.data * rng.uniform(0.5, 2.0, pattern.nnz)
            got = blocks(data)
            want = split_free(laplacian(sp.csr_matrix((data, pattern.indices, pattern.indptr),
                                                      shape=pattern.shape)), fixed)
            for a, b in zip(got, want, strict=True):
                np.testing.assert_array_equal(a.indptr, b.indptr)
                np.testing.assert_array_equal(a.indices, b.indices)
                assert a.data.tobytes() == b.data.tobytes()


def test_the_virtual_boundary_factor_serves_the_re_solves_to_the_bit():
    """The re-solves on the virtual boundary map's own factor (its analysis kept, not
    made anew) give the very bits of the ones with a factor of their own; a factor of
    another pattern is not taken."""
    from flatten_core.maps.initial import choose_virtual_boundary, patch_loops
    from flatten_core.maps.patch_system import PatchSystem

    mesh = Mesh.from_arrays(*shapes.sphere_cap(n=12, half_angle=1.2))
    options = FlattenOptions()
    loops = patch_loops(mesh)
    system = PatchSystem(mesh, options.weights, loops)
    frame = boundary.fit_frame(mesh.vertices, loops[0], options.frame)
    _, _, aug, aug_uv, _, _ = choose_virtual_boundary(mesh, options, frame, system=system)
    assert system.kept is not None
    edges = boundary.augmented_edges(aug, mesh.edges)
    w = weights.edge_weight_matrix(aug.vertices, aug.faces, "inverse_distance", edges=edges)
    args = (mesh.vertices, mesh.faces, w, aug.virtual, aug.virtual_uv, aug_uv)
    alone, solves = stretch.stretch_minimising(*args, points=aug.vertices, iterations=3)
    shared, again = stretch.stretch_minimising(*args, points=aug.vertices, iterations=3,
                                               analysed=system.kept)
    assert solves >= 1 and again == solves
    assert alone.tobytes() == shared.tobytes()
    from flatten_core.solve import split_free

    lap = weights.laplacian(weights.edge_weight_matrix(mesh.vertices, mesh.faces,
                                                       "inverse_distance"))
    assert system.kept.same_pattern(lap)  # every vertex of the patch is free
    assert not system.kept.same_pattern(split_free(lap, loops[0])[0])  # the circle's


def test_the_fixed_circle_factor_serves_its_re_solves_to_the_bit():
    """The re-solves of the fixed circle's map on the circle's own factor (kept by the
    patch system) give the bits of the ones with a factor of their own."""
    from flatten_core.maps.initial import circle_map, patch_loops
    from flatten_core.maps.patch_system import PatchSystem

    mesh = Mesh.from_arrays(*shapes.sphere_cap(n=12, half_angle=1.2))
    loops = patch_loops(mesh)
    system = PatchSystem(mesh, "inverse_distance", loops)
    uv, r = circle_map(mesh, "inverse_distance", loops, system=system)
    assert system.circle_kept is not None
    w = weights.edge_weight_matrix(mesh.vertices, mesh.faces, "inverse_distance",
                                   edges=mesh.edges, lengths=mesh.edge_lengths)
    args = (mesh.vertices, mesh.faces, w, loops[0],
            boundary.circle_boundary(mesh.vertices, loops[0], r), uv)
    alone, solves = stretch.stretch_minimising(*args, points=mesh.vertices, iterations=3)
    circle_values = system.circle_kept.matrix.data.copy()
    shared, again = stretch.stretch_minimising(*args, points=mesh.vertices, iterations=3,
                                               analysed=system.circle_kept)
    assert solves >= 1 and again == solves
    assert alone.tobytes() == shared.tobytes()
    # (taken: refactorised with a re-solve's weights, not left for a factor of their own)
    assert not np.array_equal(system.circle_kept.matrix.data, circle_values)
