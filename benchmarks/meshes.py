"""Benchmark meshes: the height field of issue #7 and the disk meshes in ../shared."""

from __future__ import annotations

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED_MESHES = ROOT.parent / "shared" / "data" / "meshes"

#: Disk meshes of ../shared/data/meshes (README "disk" group), smallest first.
DISK_MESHES = (
    "nefertiti.off", "hand_lowres.obj", "three_peaks.off", "camelhead.off",
    "mannequin-devil.off", "bull_1.obj", "mountain.obj", "face.obj", "bimba_i.obj",
    "igea_neckcut_DERIVED.ply", "igea_neckcut_loop1_SYNTHETIC.ply.gz",
)


def height_field(side: int) -> tuple[np.ndarray, np.ndarray]:
    """z = 0.3 sin(x) cos(y) on a ``side x side`` grid over [-pi, pi]^2.

    Returns
    -------
    vertices : (side**2, 3) float64
    faces : (2 (side - 1)**2, 3) int64
        Each grid square split along its diagonal, anticlockwise seen from +z.
    """
    t = np.linspace(-np.pi, np.pi, side)
    x, y = np.meshgrid(t, t, indexing="xy")
    vertices = np.stack([x.ravel(), y.ravel(), 0.3 * np.sin(x.ravel()) * np.cos(y.ravel())],
                        axis=1)
    idx = np.arange(side * side, dtype=np.int64).reshape(side, side)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, d], axis=1), np.stack([a, d, c], axis=1)])
    return vertices, faces
