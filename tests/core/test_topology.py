"""Edges, boundary loops, fans and orientation on small meshes with known answers."""

from __future__ import annotations

import numpy as np

from flatten_core.mesh import Mesh, topology
from tests.meshgen import grid_patch, polar_disk


def test_edge_table_counts_grid():
    _, f = grid_patch(3, 2)
    t = topology.edge_table(f)
    # A 3x2 grid of quads: (3+1)*2 + 3*(2+1) axis edges + 6 diagonals.
    assert len(t.edges) == 8 + 9 + 6
    assert np.count_nonzero(t.face_count == 1) == 2 * (3 + 2)
    assert set(np.unique(t.face_count)) == {1, 2}
    np.testing.assert_array_equal(np.sort(t.half_edges, 1), t.edges[t.edge_of_half])


def test_boundary_loop_follows_face_direction():
    """The loop keeps the surface on its left: anticlockwise for CCW faces."""
    v, f = polar_disk(3, 10)
    (loop,) = topology.boundary_loops(f)
    assert sorted(loop.tolist()) == list(range(21, 31))
    p = v[loop, :2]
    q = np.roll(p, -1, axis=0)
    assert np.sum(p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]) > 0
    (rev,) = topology.boundary_loops(f[:, ::-1])
    assert rev[0] == loop[0] and rev[1] == loop[-1]


def test_boundary_loops_of_annulus_longest_first():
    _, f = polar_disk(3, 12)
    f = f[~np.any(f == 0, axis=1)]
    loops = topology.boundary_loops(f)
    assert [len(x) for x in loops] == [12, 12]


def test_fan_counts():
    _, f = polar_disk(2, 8)
    fans = topology.vertex_fan_counts(f, 17)
    assert np.all(fans == 1)
    bow = np.array([[0, 1, 2], [0, 3, 4]])
    np.testing.assert_array_equal(topology.vertex_fan_counts(bow, 5), [2, 1, 1, 1, 1])


def test_orientation_classes_repairs_flips():
    _, f = grid_patch(4, 4)
    f2 = f.copy()
    flipped = [3, 7, 8]
    f2[flipped] = f2[flipped][:, ::-1]
    orientable, flip, inconsistent = topology.orientation_classes(f2)
    assert orientable and inconsistent > 0
    np.testing.assert_array_equal(np.flatnonzero(flip), flipped)
    assert topology.orientation_classes(f)[2] == 0


def test_euler_characteristic():
    _, f = grid_patch(3, 3)
    assert topology.euler_characteristic(f) == 1
    tet = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    assert topology.euler_characteristic(tet) == 2


def test_mesh_boundary_loop_cached_and_ccw(surf1):
    m = Mesh.from_arrays(*surf1, index_base=1)
    assert m.boundary_loop is m.boundary_loop
    assert sorted(m.boundary_loop.tolist()) == [2, 3, 4, 5, 6]


def test_face_components_and_orientation_of_consistent_pieces():
    # two consistently oriented squares sharing only a corner (a bow tie): two face
    # components, orientable, nothing to flip (the cover's consistent fast path)
    faces = np.array([[0, 1, 2], [0, 2, 3], [2, 4, 5], [2, 5, 6]])
    count, label = topology.face_components(faces)
    assert count == 2
    assert label.tolist() == [0, 0, 1, 1]
    orientable, flip, inconsistent = topology.orientation_classes(faces)
    assert orientable and inconsistent == 0 and not flip.any()
    cover = topology.edge_table(faces).orientation_cover
    m = len(faces)
    assert np.all(cover[:m] != cover[m:])  # a face and its flip never meet
    assert len(np.unique(cover)) == 4


def test_face_neighbours_across_each_half_edge():
    """Two triangles on one edge: each sees the other across it, -1 elsewhere; on a grid
    the relation is symmetric and the -1s are the boundary's half-edges."""
    f = np.array([[0, 1, 2], [2, 1, 3]])
    np.testing.assert_array_equal(topology.face_neighbours(f), [[-1, 1, -1], [0, -1, -1]])
    _, f = grid_patch(3, 2)
    across = topology.face_neighbours(f)
    rows, corner = np.nonzero(across >= 0)
    back = across[across[rows, corner]]
    assert np.all(np.any(back == rows[:, None], axis=1))
    t = topology.edge_table(f)
    assert np.count_nonzero(across < 0) == np.count_nonzero(t.face_count == 1)
