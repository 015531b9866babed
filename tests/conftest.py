"""Shared fixtures: the paper's Surf1, the repo's own meshes, and ../shared when present."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

if TYPE_CHECKING:
    from flatten_core import FlattenOptions, FlattenResult, Mesh

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
SHARED_MESHES = ROOT.parent / "shared" / "data" / "meshes"

#: The paper's Surf1 (Eq. 14): 7 vertices, 7 faces, 1-based indices.
SURF1_VERTICES = np.array([
    [0.3, 0.4, 1.0], [0.6, 0.5, 1.0], [0.2, 0.2, 0.0], [0.1, 0.6, 0.0],
    [0.4, 0.9, 0.0], [0.8, 0.7, 0.0], [0.7, 0.3, 0.0],
])
SURF1_FACES = np.array([
    [6, 5, 2], [6, 2, 7], [1, 5, 4], [1, 2, 5], [4, 3, 1], [3, 7, 1], [1, 7, 2],
])


@pytest.fixture
def surf1() -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces) of Surf1, faces 1-based as printed."""
    return SURF1_VERTICES.copy(), SURF1_FACES.copy()


@pytest.fixture(scope="session")
def client():
    """The default app (open, default limits) in a TestClient, its pool started once for
    the session: the service's and the client's tests share it."""
    from tests.service.conftest import make_client

    with make_client() as c:
        yield c


def shared_mesh(name: str) -> Path:
    """Path of a mesh in ../shared/data/meshes, skipping the test when it is absent."""
    path = SHARED_MESHES / name
    if not path.exists():
        pytest.skip(f"{path} is not available (../shared is absent)")
    return path


#: Shapes that tests in several modules flatten with the same options (:func:`flattened`).
SHARED_SHAPES = {
    "deep_cap": ("sphere_cap", {"n": 16, "half_angle": 1.0}),  # worst strain about 0.2
    "saddle": ("saddle", {"n": 12, "curvature": 0.8}),  # one piece strains past 5 %
}


@functools.cache
def shape_mesh(name: str) -> Mesh:
    """The :data:`SHARED_SHAPES` mesh ``name``, made once per session (never mutate it)."""
    from flatten_core import Mesh, shapes

    shape, kwargs = SHARED_SHAPES[name]
    return Mesh.from_arrays(*getattr(shapes, shape)(**kwargs))


@functools.cache
def flattened(name: str, options: FlattenOptions | None = None) -> FlattenResult:
    """``flatten(shape_mesh(name), options)``, computed once per session: the tests of
    several modules read the same (deterministic) result, and never mutate it."""
    from flatten_core import flatten

    return flatten(shape_mesh(name), options)
