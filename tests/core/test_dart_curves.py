"""Darts along smooth curves: a dart's slit moved off the mesh edges it was cut along."""

from __future__ import annotations

import numpy as np
import pytest

from flatten_core import FlattenOptions, flatten
from flatten_core.cutting.seams import dart_edges, pieces_turning
from flatten_core.document import document
from flatten_core.mesh.io import load_mesh
from flatten_core.release.chains import mismatch
from tests.conftest import DATA

LIMIT = 0.10


@pytest.fixture(scope="module")
def nefertiti():
    return load_mesh(DATA / "nefertiti.off")


@pytest.fixture(scope="module")
def curved(nefertiti):
    return flatten(nefertiti, FlattenOptions(max_strain=LIMIT, darts="auto"))


@pytest.fixture(scope="module")
def along_edges(nefertiti):
    return flatten(nefertiti, FlattenOptions(max_strain=LIMIT, darts="auto"),
                   smooth_seams=False)


def _side_turning(cut, dart) -> float:
    """Total turning of a dart's two sides in the plane over 2 pi (their inner
    vertices' exterior angles)."""
    out = 0.0
    for side in cut.sides_uv(dart):
        ahead = np.diff(side, axis=0)
        cross = ahead[:-1, 0] * ahead[1:, 1] - ahead[:-1, 1] * ahead[1:, 0]
        out += np.abs(np.arctan2(cross, (ahead[:-1] * ahead[1:]).sum(axis=1))).sum()
    return out / (2 * np.pi)


def test_a_dart_runs_on_a_curve_through_the_faces(nefertiti, curved, along_edges):
    """A scan's dart along edges zigzags; moved onto a curve its sides turn less, the
    outline too, and the dart is no longer; the limit still holds, nothing flips."""
    assert curved.metrics.limit_met and curved.metrics.flipped_faces == 0
    assert len(curved.cut.darts) == len(along_edges.cut.darts) >= 1
    cut = curved.cut
    assert (cut.source_vertex < 0).any()  # points the curve added, on input faces
    assert cut.mesh.n_faces > nefertiti.n_faces
    for c, e in zip(cut.darts, along_edges.cut.darts, strict=True):
        assert _side_turning(cut, c) < 0.8 * _side_turning(along_edges.cut, e)
        assert c.length <= e.length
    assert pieces_turning(curved)[0] < pieces_turning(along_edges)[0]
    # each point lies on its input face where the pattern's 3D mesh says
    face, weights = cut.sources(nefertiti)
    points = np.einsum("kc,kcd->kd", weights, nefertiti.vertices[nefertiti.faces[face]])
    np.testing.assert_allclose(points, cut.mesh.vertices, atol=1e-9)


def test_a_curved_darts_sides_are_matched(curved):
    cut = curved.cut
    assert cut.match is not None
    for dart in cut.darts:
        assert mismatch(*cut.side_lengths(dart_edges(dart.planar))) <= cut.seam_tolerance
    numbers: dict[int, int] = {}
    for n in cut.notches:
        numbers[n.number] = numbers.get(n.number, 0) + 1
    assert numbers and set(numbers.values()) == {2}


def test_curved_darts_are_reproducible_and_in_the_document(nefertiti, curved):
    again = flatten(nefertiti, FlattenOptions(max_strain=LIMIT, darts="auto"))
    assert curved.reproducible
    assert again.cut.uv.tobytes() == curved.cut.uv.tobytes()
    doc = document(curved)
    planar = doc["planar_mesh"]
    assert len(planar["source_vertex"]) == len(planar["vertices"])
    assert min(planar["source_vertex"]) == -1
