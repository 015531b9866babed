"""Validation: every defect is fed in and comes back with its code and a useful sentence."""

from __future__ import annotations

import numpy as np
import pytest

from flatten_core import errors, shapes
from flatten_core.mesh import Mesh, topology
from flatten_core.mesh import base as mesh
from tests.meshgen import bent_strip, grid_patch, polar_disk


@pytest.fixture(autouse=True, params=["sequential", "threaded"])
def validation_path(request, monkeypatch):
    """Every test here runs twice: big meshes validate their geometry in a thread beside
    the topology, and must find the same first defect as small ones."""
    if request.param == "threaded":
        monkeypatch.setattr(mesh, "_THREADED_FACES", 0)
    return request.param


def square():
    """Two triangles of the unit square, a valid disk."""
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    return v, f


def raises(code, vertices, faces, match=None, **kw):
    with pytest.raises(errors.FlattenError) as info:
        Mesh.from_arrays(vertices, faces, **kw)
    assert info.value.code == code, info.value.message
    if match:
        assert match in info.value.message
    assert info.value.message.endswith(".")
    return info.value


def test_from_arrays_valid_square_read_only():
    m = Mesh.from_arrays(*square())
    assert m.vertices.dtype == np.float64 and m.faces.dtype == np.int64
    assert not m.vertices.flags.writeable and not m.faces.flags.writeable
    assert m.area == pytest.approx(1.0)
    assert sorted(m.boundary_loop.tolist()) == [0, 1, 2, 3]


def test_from_arrays_does_not_write_inputs():
    v, f = square()
    f1 = f + 1
    Mesh.from_arrays(v, f1, index_base=1)
    assert f1.min() == 1 and v.flags.writeable


def test_from_arrays_one_based(surf1):
    m = Mesh.from_arrays(*surf1, index_base=1)
    assert m.faces.min() == 0 and m.faces.max() == 6


def test_invalid_array_shape_vertices():
    v, f = square()
    raises("invalid_array_shape", v[:, :2], f, match="(n, 3)")


def test_invalid_array_shape_faces_quads():
    v, _ = square()
    raises("invalid_array_shape", v, [[0, 1, 2, 3]], match="triangles")


def test_invalid_array_shape_ragged():
    raises("invalid_array_shape", [[0, 0, 0], [1, 0]], [[0, 1, 2]])


def test_invalid_array_shape_fractional_index():
    v, _ = square()
    raises("invalid_array_shape", v, [[0, 1, 2.5]], match="whole-number")


def test_empty_mesh():
    raises("empty_mesh", np.zeros((0, 3)), np.zeros((0, 3), int))


def test_non_finite_coordinates():
    v, f = square()
    v[2, 1] = np.nan
    e = raises("non_finite_coordinates", v, f, match="NaN")
    assert e.details["vertices"] == [2]


def test_invalid_index_base():
    raises("invalid_index_base", *square(), index_base=2)


def test_index_out_of_range():
    v, f = square()
    e = raises("index_out_of_range", v, f + 1, match="index_base=0")
    assert e.details["faces"] == [1]


def test_index_out_of_range_one_based_zero():
    v, f = square()
    raises("index_out_of_range", v, f, index_base=1)


def test_degenerate_faces_repeated_vertex():
    v, f = square()
    f = np.vstack([f, [[0, 0, 1]]])
    raises("degenerate_faces", v, f, match="zero area")


def test_degenerate_faces_collinear():
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [1, 1, 0]], float)
    f = np.array([[0, 1, 3], [1, 2, 3], [0, 2, 1]])
    e = raises("degenerate_faces", v, f)
    assert e.details["faces"] == [2]


def test_needle_faces_are_not_degenerate():
    """A 0.01-degree needle (real scans have them) is kept."""
    eps = np.tan(np.deg2rad(0.01))
    v = np.array([[0, 0, 0], [1, 0, 0], [0.5, eps, 0], [0.5, -1, 0]], float)
    f = np.array([[0, 1, 2], [0, 3, 1]])
    Mesh.from_arrays(v, f)


def test_unreferenced_vertices():
    v, f = square()
    v = np.vstack([v, [[5, 5, 5]]])
    e = raises("unreferenced_vertices", v, f)
    assert e.details["vertices"] == [4]


def test_duplicate_vertices_zero_length_edge():
    v, f = square()
    v = np.vstack([v, v[2:3]])  # vertex 4 sits on vertex 2 ...
    f = np.array([[0, 1, 4], [4, 2, 3], [0, 4, 3]])  # ... and edge 4-2 joins them
    raises("duplicate_vertices", v, f, match="same position")


def test_duplicate_positions_without_edge_are_allowed():
    """A cut seam (as in bull_1.obj): an annulus slit along a ray has its slit vertices
    twice at one position, joined by no edge; it is a disk and must be accepted."""
    v, f = bent_strip(8, 3, sweep_deg=360.0)
    assert len(np.unique(np.round(v, 12), axis=0)) < len(v)
    m = Mesh.from_arrays(v, f)
    assert len(m.boundary_loop) == 2 * (8 + 3)


def test_non_manifold_edge():
    v, f = square()
    v = np.vstack([v, [[0.5, 0.5, 1.0]]])
    f = np.vstack([f, [[0, 2, 4]]])
    e = raises("mesh_non_manifold_edge", v, f, match="more than two faces")
    assert e.details["edges"] == [[0, 2]]


def test_non_manifold_vertex_bow_tie():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]], float)
    f = np.array([[0, 1, 2], [0, 3, 4]])
    e = raises("mesh_non_manifold_vertex", v, f, match="bow tie")
    assert e.details["vertices"] == [0]


def test_non_manifold_vertex_inside_one_patch():
    """A strip wound once round, its inner corners at the two ends welded: one patch (every
    face reaches every other across edges) whose weld vertex joins two fans of faces. The
    bow tie above is two patches sharing a vertex, refused by the split into patches; this
    one reaches the fan count of the patch check."""
    nx, ny = 12, 2
    v, f = bent_strip(nx, ny, sweep_deg=360.0)
    column, row = np.divmod(np.arange(len(v)), ny + 1)
    v[:, 2] = 0.5 * (column / nx) * row  # a helix but for the inner rim (row 0): no
    end = nx * (ny + 1)  # two vertices share a place but the inner corners, welded here
    np.testing.assert_allclose(v[end], v[0], atol=1e-12)
    assert len(Mesh.from_arrays(v, f).boundary_loop) == 2 * (nx + ny)  # unwelded: a disk
    f = np.where(f == end, 0, f)
    f = np.where(f > end, f - 1, f)
    v = np.delete(v, end, axis=0)
    assert topology.face_components(f)[0] == 1
    e = raises("mesh_non_manifold_vertex", v, f, match="separate fans of faces")
    assert e.details == {"count": 1, "vertices": [0]}


def test_several_patches_each_a_mesh_of_its_own():
    v, f = square()
    v2 = np.vstack([v, v + [3, 0, 0]])
    f2 = np.vstack([f, f + 4])
    m = Mesh.from_arrays(v2, f2)
    assert m.n_patches == 2 and m.patch_labels.tolist() == [0, 0, 1, 1]
    one, two = m.patches
    assert (one.number, two.number) == (1, 2) and one.defect is two.defect is None
    assert two.faces.tolist() == [2, 3] and two.vertices.tolist() == [4, 5, 6, 7]
    np.testing.assert_array_equal(two.mesh.vertices, v + [3, 0, 0])
    np.testing.assert_array_equal(two.mesh.faces, f)
    assert two.mesh.area == pytest.approx(1.0) and len(two.mesh.loops) == 1


def test_several_components_beyond_max_patches(monkeypatch):
    monkeypatch.setattr(mesh, "MAX_PATCHES", 3)
    v, f = square()
    v4 = np.vstack([v + [3 * k, 0, 0] for k in range(4)])
    f4 = np.vstack([f + 4 * k for k in range(4)])
    e = raises("mesh_several_components", v4, f4, match="4 separate pieces")
    assert e.details == {"count": 4, "limit": 3}


def test_patch_defect_kept_named_and_raised_by_validate():
    v, f = square()
    tet_v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float) + 5
    tet_f = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]]) + 4
    m = Mesh.from_arrays(np.vstack([v, tet_v]), np.vstack([f, tet_f]))
    good, closed = m.patches
    assert good.defect is None and closed.mesh is None
    assert closed.defect.code == "mesh_closed"
    assert closed.defect.message.startswith("Patch 2 of 2 (4 faces from face row 2)")
    assert closed.defect.details == {"patch": 2, "patch_faces": 4}
    with pytest.raises(errors.MeshClosed, match="Patch 2 of 2"):
        mesh.validate(np.vstack([v, tet_v]), np.vstack([f, tet_f]))


def test_patch_with_non_manifold_edge_is_named_with_mesh_indices():
    v, f = square()
    fan_v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], float) + 5
    fan_f = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]]) + 4
    m = Mesh.from_arrays(np.vstack([v, fan_v]), np.vstack([f, fan_f]))
    defect = m.patches[1].defect
    assert defect.code == "mesh_non_manifold_edge"
    assert defect.details["edges"] == [[4, 5]] and defect.details["patch"] == 2


def test_mesh_with_holes_outline_first_by_3d_length():
    """A 4-vertex square outline round a 16-vertex hole: by vertex count the hole would
    come first; by 3D length the outline does."""
    from scipy.spatial import Delaunay

    t = 2 * np.pi * np.arange(16) / 16
    xy = np.r_[[[-1, -1], [1, -1], [1, 1], [-1, 1]], 0.3 * np.c_[np.cos(t), np.sin(t)]]
    f = Delaunay(xy).simplices
    f = f[np.linalg.norm(xy[f].mean(axis=1), axis=1) > 0.3]
    a, b, c = xy[f[:, 0]], xy[f[:, 1]], xy[f[:, 2]]
    cw = ((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]) < 0
    f[cw] = f[cw][:, ::-1]
    v = np.c_[xy, np.zeros(len(xy))]
    m = Mesh.from_arrays(v, f)
    outline, hole = m.loops
    assert sorted(outline.tolist()) == [0, 1, 2, 3] and len(hole) == 16
    assert m.boundary_loop is outline
    assert mesh._loop_length(v, outline) == pytest.approx(8.0)

    def shoelace(p):
        return 0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])

    # the outline runs anticlockwise with the faces, the hole clockwise
    assert shoelace(v[outline]) > 0 > shoelace(v[hole])


def test_mesh_has_holes_accepted_annulus():
    v, f = polar_disk(3, 12)
    keep = ~np.any(f == 0, axis=1)  # remove the centre fan: an annulus
    m = Mesh.from_arrays(v[1:], f[keep] - 1)
    assert [len(x) for x in m.loops] == [12, 12] and m.n_patches == 1


def test_mesh_non_orientable_moebius():
    n = 12
    t = 2 * np.pi * np.arange(n) / n
    w = np.array([-0.3, 0.3])
    pts = [[(1 + s * np.cos(a / 2)) * np.cos(a), (1 + s * np.cos(a / 2)) * np.sin(a),
            s * np.sin(a / 2)] for a in t for s in w]
    v = np.array(pts)
    f = []
    for i in range(n):
        a, b = 2 * i, 2 * i + 1
        if i < n - 1:
            c, d = 2 * i + 2, 2 * i + 3
        else:  # the half twist: the far edge joins reversed
            c, d = 1, 0
        f += [[a, c, b], [b, c, d]]
    raises("mesh_non_orientable", v, np.array(f), match="non-orientable")


def test_mesh_not_disk_handle():
    """A torus with one face removed: one boundary loop, Euler characteristic -1."""
    n, k = 8, 6
    u, w = np.meshgrid(2 * np.pi * np.arange(n) / n, 2 * np.pi * np.arange(k) / k,
                       indexing="ij")
    v = np.stack([(2 + np.cos(w)) * np.cos(u), (2 + np.cos(w)) * np.sin(u), np.sin(w)],
                 -1).reshape(-1, 3)
    idx = np.arange(n * k).reshape(n, k)
    a = idx.reshape(-1)
    b = np.roll(idx, -1, 0).reshape(-1)
    c = np.roll(np.roll(idx, -1, 0), -1, 1).reshape(-1)
    d = np.roll(idx, -1, 1).reshape(-1)
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])[1:]
    e = raises("mesh_not_disk", v, f, match="Euler characteristic -1")
    assert e.details["handles"] == 1
    # two faces removed: two loops (an outline and a hole) and still one handle
    e = raises("mesh_not_disk", v, np.delete(f, 20, axis=0), match="2 boundary loops")
    assert (e.details["handles"], e.details["loops"]) == (1, 2)


def test_inconsistent_orientation():
    v, f = grid_patch(3, 3)
    f = f.copy()
    f[4] = f[4][::-1]
    raises("mesh_inconsistent_orientation", v, f, match="repair=true")


def test_repair_reorients_and_reports():
    v, f = grid_patch(3, 3)
    f = f.copy()
    f[4] = f[4][::-1]
    m = Mesh.from_arrays(v, f, repair=True)
    assert m.repairs == ("reoriented 1 faces consistently",)
    np.testing.assert_array_equal(m.faces[4], f[4][::-1])


def test_repair_drops_degenerate_and_unreferenced():
    v, f = square()
    v = np.vstack([v, [[9, 9, 9]]])
    f = np.vstack([f, [[1, 1, 2]]])
    m = Mesh.from_arrays(v, f, repair=True)
    assert m.n_faces == 2 and m.n_vertices == 4
    assert any("degenerate" in r for r in m.repairs)
    assert any("unreferenced" in r for r in m.repairs)


def test_repair_merges_zero_length_edge():
    v, f = square()
    v = np.vstack([v, v[2:3]])
    f = np.array([[0, 1, 4], [4, 2, 3], [0, 4, 3], [1, 2, 4]])
    m = Mesh.from_arrays(v, f, repair=True)
    assert m.n_vertices == 4
    assert any("merged 1 vertices" in r for r in m.repairs)


def test_repair_nothing_to_do_reports_nothing():
    assert Mesh.from_arrays(*square(), repair=True).repairs == ()


def test_repair_cannot_fix_topology():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    with pytest.raises(errors.MeshClosed):
        Mesh.from_arrays(v, f, repair=True)


def test_mesh_edge_data_from_validation_matches_recomputed():
    # lengths and face counts kept from validation equal what the properties compute
    v, f = shapes.sphere_cap(n=10)
    mesh = Mesh.from_arrays(v, f)
    fresh = Mesh(mesh.vertices, mesh.faces)  # no pre-filled caches
    np.testing.assert_array_equal(mesh.edges, fresh.edges)
    np.testing.assert_allclose(mesh.edge_lengths, fresh.edge_lengths, rtol=1e-15)
    d = mesh.vertices[mesh.edges[:, 0]] - mesh.vertices[mesh.edges[:, 1]]
    np.testing.assert_allclose(mesh.edge_lengths, np.linalg.norm(d, axis=1), rtol=1e-14)
    np.testing.assert_array_equal(mesh.edge_face_counts, fresh.edge_face_counts)
    assert set(np.unique(mesh.edge_face_counts)) == {1, 2}
    boundary = mesh.edges[mesh.edge_face_counts == 1]
    assert len(boundary) == len(mesh.boundary_loop)


def test_edge_lengths_compiled_are_numpys_to_the_bit():
    """The compiled squared lengths and face edge lengths are the numpy route's bits
    (planar and 3D, int32 or int64 ids, negative ids as numpy reads them), and an id out
    of range raises as numpy's gather does."""
    import flatten_core.mesh._geometry_kernels as kernels
    from flatten_core.mesh import geometry

    rng = np.random.default_rng(11)
    for d in (2, 3):
        points = rng.normal(size=(50, d)) * 10.0 ** rng.integers(-3, 4, size=(50, 1))
        cols = np.ascontiguousarray(points.T)

        def numpy_route(a, b, cols=cols):  # (the numpy route of squared_lengths)
            out = np.zeros(len(a))
            for c in cols:
                diff = c[b] - c[a]
                out += diff * diff
            return out

        a, b = rng.integers(-50, 50, size=(2, 200))
        for ids in (np.int64, np.int32):
            got = geometry.squared_lengths(cols, a.astype(ids), b.astype(ids))
            assert np.array_equal(got, numpy_route(a, b))
        faces = rng.integers(0, 50, size=(80, 3))
        f = faces.T
        want = np.stack([np.sqrt(numpy_route(f[c], f[(c + 1) % 3])) for c in range(3)],
                        axis=1)
        assert np.array_equal(geometry.triangle_edge_lengths(points, faces), want)
        assert np.array_equal(kernels.triangle_edge_lengths_kernel(cols, faces), want)
        with pytest.raises(IndexError):
            kernels.squared_lengths_kernel(cols, np.array([0]), np.array([50]))
        if d == 2:  # signed areas: the numpy route's products and differences
            x, y = cols
            f0, f1, f2 = faces.T
            want = 0.5 * ((x[f1] - x[f0]) * (y[f2] - y[f0]) - (y[f1] - y[f0]) * (x[f2] - x[f0]))
            assert np.array_equal(geometry.signed_areas(points, faces), want)
        if d == 3:  # twice the areas: the numpy route's products and sums
            f0, f1, f2 = (np.ascontiguousarray(x) for x in faces.T)
            u = [c[f1] - c[f0] for c in cols]
            w = [c[f2] - c[f0] for c in cols]
            cx, cy = u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2]
            cz = u[0] * w[1] - u[1] * w[0]
            want = np.sqrt(cx * cx + cy * cy + cz * cz)
            assert np.array_equal(geometry.double_areas(cols, f0, f1, f2), want)
            assert np.array_equal(geometry.triangle_areas(points, faces), 0.5 * want)
