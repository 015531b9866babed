"""The paper's own numbers: Table 1 (Surf1 column) and Eq. 16 come out of the code."""

from __future__ import annotations

import numpy as np
import pytest

from flatten_core import FlattenOptions, Mesh, flatten
from flatten_core.maps import weights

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
