"""Small meshes for the service tests: a parametric sheet, and one input per core defect."""

from __future__ import annotations

import numpy as np

from flatten_core.mesh.base import MAX_PATCHES
from tests.conftest import SURF1_FACES, SURF1_VERTICES


def sheet(k: int) -> tuple[np.ndarray, np.ndarray]:
    """A k x k grid on a paraboloid cap: a disk with 2 (k - 1)^2 faces, 0-based."""
    x, y = np.meshgrid(np.linspace(-1.0, 1.0, k), np.linspace(-1.0, 1.0, k))
    vertices = np.column_stack([x.ravel(), y.ravel(), 0.3 * (x.ravel() ** 2 + y.ravel() ** 2)])
    i = np.arange(k * k).reshape(k, k)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    faces = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    return vertices, faces


def _torus(nu: int = 6, nv: int = 5) -> tuple[np.ndarray, np.ndarray]:
    u, v = np.meshgrid(np.arange(nu) * 2 * np.pi / nu, np.arange(nv) * 2 * np.pi / nv,
                       indexing="ij")
    r = 2.0 + np.cos(v)
    vertices = np.column_stack([(r * np.cos(u)).ravel(), (r * np.sin(u)).ravel(),
                                np.sin(v).ravel()])
    i = np.arange(nu * nv).reshape(nu, nv)
    a = i.ravel()
    b = np.roll(i, -1, axis=0).ravel()
    c = np.roll(i, -1, axis=1).ravel()
    d = np.roll(np.roll(i, -1, axis=0), -1, axis=1).ravel()
    return vertices, np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])


def _moebius(n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    theta = 2 * np.pi * np.arange(n) / n

    def point(s: float) -> np.ndarray:
        r = 1.0 + s * np.cos(theta / 2)
        return np.column_stack([r * np.cos(theta), r * np.sin(theta), s * np.sin(theta / 2)])

    vertices = np.concatenate([point(0.3), point(-0.3)])  # top 0..n-1, bottom n..2n-1
    faces = []
    for i in range(n):  # a small fixture, not a hot path
        t, b = i, n + i
        tj, bj = (i + 1, n + i + 1) if i + 1 < n else (n, 0)  # the twist swaps the sides
        faces += [[t, b, tj], [b, bj, tj]]
    return vertices, np.array(faces)


def bad_inputs() -> dict[str, dict]:
    """``{code: JSON body}``: one request per defect the core's validation detects."""
    v1, f1 = SURF1_VERTICES.tolist(), SURF1_FACES.tolist()
    flipped = [list(reversed(f1[0][:2])) + [f1[0][2]]] + f1[1:]
    torus_v, torus_f = _torus()
    moebius_v, moebius_f = _moebius()
    fan = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]]
    bow_tie = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [-1, 0, 0], [-1, -1, 0]]
    tetra = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
    soup_f = np.arange(3 * (MAX_PATCHES + 1)).reshape(-1, 3)
    soup_v = (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)[None]
              + 2.0 * np.arange(MAX_PATCHES + 1)[:, None, None] * [1, 0, 0]).reshape(-1, 3)
    return {
        "invalid_array_shape": {"vertices": [[0, 0], [1, 0], [0, 1]], "faces": [[0, 1, 2]]},
        "invalid_index_base": {"vertices": v1, "faces": f1, "index_base": 2},
        "empty_mesh": {"vertices": [], "faces": []},
        "index_out_of_range": {"vertices": v1, "faces": f1[:-1] + [[1, 7, 8]],
                               "index_base": 1},
        "degenerate_faces": {"vertices": [[0, 0, 0], [1, 0, 0], [2, 0, 0]],
                             "faces": [[0, 1, 2]]},
        "unreferenced_vertices": {"vertices": v1 + [[5.0, 5.0, 5.0]], "faces": f1,
                                  "index_base": 1},
        "duplicate_vertices": {"vertices": [[0, 0, 0], [1e-11, 0, 0], [0, 1, 0],
                                            [100, 100, 0]],
                               "faces": [[0, 1, 2], [1, 3, 2]]},
        "mesh_non_manifold_edge": {"vertices": fan, "faces": [[0, 1, 2], [1, 0, 3],
                                                              [0, 1, 4]]},
        "mesh_non_manifold_vertex": {"vertices": bow_tie, "faces": [[0, 1, 2], [0, 3, 4]]},
        "mesh_several_components": {  # a soup: more separate triangles than MAX_PATCHES
            "vertices": soup_v.tolist(), "faces": soup_f.tolist()},
        "mesh_closed": {"vertices": tetra, "faces": [[0, 2, 1], [0, 1, 3], [1, 2, 3],
                                                     [0, 3, 2]]},
        "mesh_non_orientable": {"vertices": moebius_v.tolist(), "faces": moebius_f.tolist()},
        "mesh_not_disk": {"vertices": torus_v.tolist(), "faces": torus_f[1:].tolist()},
        "mesh_inconsistent_orientation": {"vertices": v1, "faces": flipped, "index_base": 1},
        "invalid_option": {"vertices": v1, "faces": f1, "index_base": 1,
                           "method": "no_such_method"},
    }
