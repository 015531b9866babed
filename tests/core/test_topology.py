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


def _graph_route(f: np.ndarray, table: topology.EdgeTable):
    n_comp, labels = topology.face_components(f, table)
    return (n_comp, labels, topology.boundary_loops(f, table),
            bool(table.consistent_pairs.all()))


def test_compiled_validation_topology_is_the_graph_route():
    """Validation's compiled components and loops (``mesh.base._topology`` once numba is
    loaded) give the graph route's counts, labels, loops (order and direction) and
    orientation flag: on disks, a disk with holes, two patches, shuffled faces, a bow tie
    and a flipped face (the last two fall back to the graph route)."""
    import flatten_core.mesh._topology_kernels  # noqa: F401 - loads numba: the compiled pass
    from flatten_core.mesh import base

    v, f = grid_patch(6, 5)
    rng = np.random.default_rng(4)
    holes = np.delete(f, [6, 36, 23, 53], axis=0)  # two interior quads apart: two holes
    _, disk = polar_disk(3, 10)
    bow = np.array([[0, 1, 2], [0, 3, 4]])  # two triangles at one vertex
    cases = {"grid": f, "holes": holes, "two": np.concatenate([f, disk + len(v)]),
             "shuffled": holes[rng.permutation(len(holes))], "bow tie": bow,
             "flipped": np.concatenate([f[:1, ::-1], f[1:]]), "disk": disk}
    compiled = 0
    for name, faces in cases.items():
        faces = np.ascontiguousarray(faces, dtype=np.int64)
        want = _graph_route(faces, topology.edge_table(faces))
        assert name != "holes" or len(want[2]) == 3
        got = base._topology(faces, topology.edge_table(faces))
        assert got[0] == want[0] and got[3] == want[3], name
        np.testing.assert_array_equal(got[1], want[1], err_msg=name)
        assert got[1].dtype == want[1].dtype
        assert len(got[2]) == len(want[2]), name
        for a, b in zip(got[2], want[2], strict=True):
            np.testing.assert_array_equal(a, b, err_msg=name)
        from flatten_core.mesh._topology_kernels import manifold_topology

        t = topology.edge_table(faces)
        ok, *_rest, consistent, _, _ = manifold_topology(
            faces, t.face_count, t.half_edges_by_edge, t.edge_start, int(faces.max()) + 1)
        compiled += bool(ok and consistent)
    assert compiled == 5  # all but the bow tie and the flipped face
