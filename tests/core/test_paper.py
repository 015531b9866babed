"""The paper's own numbers: Table 1 (Surf1 column), the worked example's nodes and faces (Eq. 15)
and its weights (Eq. 16) come out of the code."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import Delaunay

from flatten_core import FlattenOptions, Mesh, flatten
from flatten_core.maps import boundary, weights
from flatten_core.metrics import measure
from flatten_core.solve import solve_dirichlet

#: Table 1, Surf1: n_v -> (E_S, E_C) as printed.
TABLE1_SURF1 = {
    4: (0.8875, 0.7098),
    6: (0.8183, 0.6337),
    8: (0.7570, 0.5825),
    12: (0.6544, 0.5504),
    16: (0.5627, 0.5231),
    32: (0.3312, 0.4664),
    64: (0.2038, 0.4202),
}


@pytest.mark.parametrize("frame", ["fitted", "xy"])
def test_table1_surf1_reproduced(surf1, frame):
    vertices, faces = surf1
    mesh = Mesh.from_arrays(vertices, faces, index_base=1)
    got = {}
    for n_v, (e_s, e_c) in TABLE1_SURF1.items():
        result = flatten(mesh, FlattenOptions(method="virtual_boundary",
                                              weights="inverse_distance", n_v=n_v,
                                              frame=frame, relax="none"))
        m = result.metrics
        assert m.flipped_faces == 0
        assert abs(m.area_error - e_s) <= 0.05, (n_v, m.area_error, e_s)
        assert abs(m.shape_error - e_c) <= 0.02, (n_v, m.shape_error, e_c)
        got[n_v] = (m.area_error, m.shape_error)
    es = [got[n][0] for n in TABLE1_SURF1]
    ec = [got[n][1] for n in TABLE1_SURF1]
    assert np.all(np.diff(es) < 0), es  # the same downward trend as the paper
    assert np.all(np.diff(ec) < 0), ec


def test_eq16_row1_weights(surf1):
    """Row 1 of Lambda (Eq. 16): vertex 1's neighbours 2, 3, 4, 5, 7."""
    vertices, faces = surf1
    lam = weights.barycentric_matrix(
        weights.inverse_distance(vertices, faces - 1)).toarray()
    row = lam[0]
    np.testing.assert_allclose(row[[1, 2, 3, 4, 6]], [0.46, 0.14, 0.14, 0.13, 0.13],
                               atol=0.005)
    assert row[0] == 0 and row[5] == 0
    np.testing.assert_allclose(lam.sum(axis=1), 1.0)


def test_surf1_augmented_mesh_matches_worked_example(surf1):
    """n_v = 8: F* has 7 + 13 faces; the radius is the example's 0.96."""
    vertices, faces = surf1
    result = flatten(Mesh.from_arrays(vertices, faces, index_base=1),
                     FlattenOptions(n_v=8, frame="xy", relax="none"))
    aug = result.augmented
    assert aug.faces.shape == (20, 3)
    assert aug.vertices.shape == (15, 3)
    assert result.options["radius"] == pytest.approx(0.9649, abs=1e-4)
    # The virtual nodes lie on the circle, in the boundary's plane z = 0.
    ring = aug.vertices[aug.virtual]
    np.testing.assert_allclose(ring[:, 2], 0.0)
    centre = aug.frame.origin[:2]
    np.testing.assert_allclose(np.linalg.norm(ring[:, :2] - centre, axis=1), aug.radius)
    # Only the virtual nodes are fixed: the solution moved every original vertex.
    np.testing.assert_allclose(result.augmented_uv[aug.virtual], aug.virtual_uv)


# --- the worked example (Section 6, n_v = 8) and the virtual nodes' layout ----------------

#: The paper's layout of Surf1 (Eq. 15): the patch moved by rx = ry = r_v / 2 = 0.48 and the
#: circle centred at (r_v, r_v), so centred at (0.48, 0.48) in Eq. 14's coordinates.
PAPER_CENTRE = np.array([0.48, 0.48, 0.0])
PAPER_FRAME = boundary.Frame(PAPER_CENTRE, np.eye(3)[:2])

#: Eq. 15's virtual nodes (rows 8.. of X*) in the paper's coordinates, node k at
#: 225 + 45 k degrees. The printed X* lost rows: k = 0 and 4-7 are legible (k = 1-3 are
#: merged into one garbled row, "1.05 0.28").
EQ15_NODES = {0: (0.28, 0.28), 4: (1.65, 1.65), 5: (0.96, 1.93), 6: (0.28, 1.65),
              7: (0.0, 0.96)}

#: F* of Eq. 15, 1-based: the 7 faces of Eq. 14 and 13 joining the patch to the 8 nodes.
EQ15_FACES = np.array([
    [15, 4, 14], [5, 12, 13], [13, 14, 5], [5, 14, 4], [11, 12, 6], [6, 5, 2], [12, 5, 6],
    [7, 10, 11], [11, 6, 7], [7, 6, 2], [9, 10, 7], [15, 8, 3], [3, 4, 15], [3, 8, 9],
    [9, 7, 3], [1, 7, 2], [1, 3, 7], [4, 3, 1], [2, 5, 1], [1, 5, 4]])

#: Eq. 16, the rows of Lambda (1-based: row -> {column: lambda}), diagonals left out.
#: Row 3 lost a zero in print (its 0.14 is column 15: vertex 3 touches no node 14).
EQ16 = {
    1: {2: 0.46, 3: 0.14, 4: 0.14, 5: 0.13, 7: 0.13},
    2: {1: 0.53, 5: 0.15, 6: 0.16, 7: 0.16},
    3: {1: 0.10, 4: 0.25, 7: 0.20, 8: 0.18, 9: 0.14, 15: 0.14},
    4: {1: 0.11, 3: 0.27, 5: 0.26, 14: 0.17, 15: 0.19},
    5: {1: 0.08, 2: 0.08, 4: 0.21, 6: 0.20, 12: 0.11, 13: 0.16, 14: 0.16},
    6: {2: 0.11, 5: 0.25, 7: 0.28, 11: 0.17, 12: 0.19},
    7: {1: 0.09, 2: 0.09, 3: 0.19, 6: 0.24, 9: 0.12, 10: 0.14, 11: 0.13},
}


def _face_set(faces) -> set[tuple[int, ...]]:
    return {tuple(sorted(face)) for face in np.asarray(faces).tolist()}


def _paper_layout(surf1, n_v: int) -> tuple[Mesh, boundary.AugmentedMesh]:
    """Surf1 with n_v virtual nodes about the paper's centre, at our radius (0.9649)."""
    mesh = Mesh.from_arrays(*surf1, index_base=1)
    r_v = boundary.virtual_radius(mesh.area, "default")
    return mesh, boundary.virtual_boundary(mesh.vertices, mesh.faces, mesh.boundary_loop,
                                           n_v, r_v, PAPER_FRAME)


def _delaunay_faces(aug: boundary.AugmentedMesh) -> np.ndarray:
    """The paper's triangulation of the augmented points: Delaunay in the plane (Section 3:
    F is "generated by Delaunay Triangulation"), the patch's own faces kept."""
    tri = Delaunay(aug.vertices[:, :2]).simplices
    ring = tri[(tri >= aug.n_original).any(axis=1)]
    own = tri[(tri < aug.n_original).all(axis=1)]
    assert _face_set(own) == _face_set(aug.faces[:7])  # Surf1's F is its own Delaunay
    return np.concatenate([aug.faces[:7], ring])


def test_worked_example_virtual_nodes_are_eq15s(surf1):
    """n_v = 8: the nodes land on Eq. 15's printed coordinates (to their two decimals and
    the paper's rounded radius 0.96), anticlockwise from 225 degrees, in the plane z = 0."""
    mesh, aug = _paper_layout(surf1, 8)
    assert aug.radius == pytest.approx(0.9649, abs=1e-4)
    ring = aug.vertices[aug.virtual] + [0.48, 0.48, 0.0]  # into Eq. 15's coordinates
    for k, xy in EQ15_NODES.items():
        np.testing.assert_allclose(ring[k, :2], xy, atol=0.01, err_msg=f"node {k}")
    np.testing.assert_allclose(ring[:, 2], 0.0)


def test_worked_example_faces_are_the_delaunay_of_our_nodes(surf1):
    """F* (all 20 faces, node k as vertex 8 + k) is the Delaunay triangulation of the
    patch and our 8 nodes: the paper's own connectivity pins each node's angle. Our ring
    (walked by polar angle) has 9 of its 13 ring faces; the other 4 are the same two
    quads split by the other diagonal."""
    mesh, aug = _paper_layout(surf1, 8)
    paper = _face_set(EQ15_FACES - 1)
    assert _face_set(_delaunay_faces(aug)) == paper
    ours = _face_set(aug.faces)
    assert len(ours) == 20 and len(ours & paper) == 16
    quads = [{frozenset(a) | frozenset(b) for a in side for b in side
              if a != b and len(set(a) & set(b)) == 2} for side in (ours - paper, paper - ours)]
    assert quads[0] == quads[1] and len(quads[0]) == 2


def test_worked_example_weights_are_eq16(surf1):
    """Lambda of F* over our X* (Algorithm 1, steps 10-11) is Eq. 16 to its two decimals,
    every row, the nodes' columns included. One printed entry is off: row 5's weight of
    node 14 (printed 0.16, 0.139 here; the rest of row 5 matches, and a 0.16 would put
    node 14 nearer vertex 5 than Eq. 15 prints it)."""
    mesh, aug = _paper_layout(surf1, 8)
    lam = weights.barycentric_matrix(
        weights.inverse_distance(aug.vertices, EQ15_FACES - 1)).toarray()
    for i, row in EQ16.items():
        for j in range(1, 16):
            if (i, j) == (5, 14):
                assert lam[4, 13] == pytest.approx(0.139, abs=0.005)
                continue
            assert lam[i - 1, j - 1] == pytest.approx(row.get(j, 0.0), abs=0.006), (i, j)


def test_table1_with_the_papers_ring_is_the_inverse_distance_weights(surf1):
    """With the paper's own ring (the Delaunay triangulation about the paper's centre, as
    F* is) and our radius, every row of Table 1 comes out, E_S to 0.001 and E_C to 0.002
    (measured: 0.0004 and 0.0014 at most, both at n_v = 4), with the proposed weights
    only: Tutte's uniform ones miss every row's E_S by over 0.015. So the table pins the
    weights and the nodes: a start angle 1 degree off already moves E_S by 0.0025."""
    mesh = Mesh.from_arrays(*surf1, index_base=1)
    for n_v, (e_s, e_c) in TABLE1_SURF1.items():
        _, aug = _paper_layout(surf1, n_v)
        faces = _delaunay_faces(aug)
        got = {}
        for kind in ("inverse_distance", "uniform"):
            lap = weights.laplacian(weights.edge_weight_matrix(aug.vertices, faces, kind))
            uv, _ = solve_dirichlet(lap, aug.virtual, aug.virtual_uv, symmetric=True)
            got[kind] = measure(mesh.vertices, mesh.faces, uv[:mesh.n_vertices])
        ours, basic = got["inverse_distance"], got["uniform"]
        assert abs(ours.area_error - e_s) <= 0.001, (n_v, ours.area_error, e_s)
        assert abs(ours.shape_error - e_c) <= 0.002, (n_v, ours.shape_error, e_c)
        assert abs(basic.area_error - e_s) > 0.01, (n_v, basic.area_error, e_s)
        assert ours.flipped_faces == 0


@pytest.mark.parametrize("n_v", [4, 6])
def test_table1_few_nodes_exact_and_not_uniform(surf1, n_v):
    """With 4 and 6 nodes the pipeline's own ring and centre (frame xy) give Table 1's
    printed figures to 0.0025 (measured 0.0011 at most), and uniform weights miss them by
    over 0.015. Eq. 9's angles divided by n_v + 1 move E_S by 0.014, a radius 5 % off by
    0.0034; slips of a few degrees are left to the layout tests and the paper's ring."""
    mesh = Mesh.from_arrays(*surf1, index_base=1)
    e_s, e_c = TABLE1_SURF1[n_v]
    got = {kind: flatten(mesh, FlattenOptions(method="virtual_boundary", weights=kind,
                                              n_v=n_v, frame="xy", relax="none")).metrics
           for kind in ("inverse_distance", "uniform")}
    ours, basic = got["inverse_distance"], got["uniform"]
    assert abs(ours.area_error - e_s) <= 0.0025, (ours.area_error, e_s)
    assert abs(ours.shape_error - e_c) <= 0.0025, (ours.shape_error, e_c)
    assert abs(basic.area_error - e_s) > 0.015, (basic.area_error, e_s)
    assert abs(basic.shape_error - e_c) > 0.015, (basic.shape_error, e_c)
