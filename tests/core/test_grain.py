"""grain: the pattern turned rigidly so a 3D direction's image runs along +x."""

from __future__ import annotations

import numpy as np
import pytest

from flatten_core import FlattenOptions, Mesh, errors, flatten, shapes
from flatten_core.layout.grain import grain_direction, grain_image
from flatten_core.pipeline import flatten_arrays


def _rotation(seed: int) -> np.ndarray:
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def _planar_patch(seed: int):
    """A flat grid in z = 0, turned and moved in 3D: (vertices, faces, its xy, rotation)."""
    v, f = shapes.height_field(n=9, amplitude=0.0)
    q = _rotation(seed)
    return v @ q.T + np.array([1.0, -2.0, 0.5]), f, v[:, :2], q


def _image_of(xy: np.ndarray, uv: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Unit image of the planar direction d under the affine map xy -> uv (a fit)."""
    a = np.column_stack([xy, np.ones(len(xy))])
    coef = np.linalg.lstsq(a, uv, rcond=None)[0]
    img = coef[:2].T @ d
    return img / np.linalg.norm(img)


@pytest.mark.parametrize("angle", [0.0, 0.7, 2.5, -1.9])
def test_grain_turns_a_planar_patch_so_the_direction_runs_along_x(angle):
    v, f, xy, q = _planar_patch(3)
    d_plane = np.array([np.cos(angle), np.sin(angle)])
    grain = tuple(q @ np.r_[d_plane, 0.0])
    plain = flatten_arrays(v, f, options=FlattenOptions(method="lscm", relax="none"))
    turned = flatten_arrays(v, f, options=FlattenOptions(method="lscm", relax="none",
                                                         grain=grain))
    assert _image_of(xy, turned.uv, d_plane) == pytest.approx([1.0, 0.0], abs=1e-9)
    # rigid: every distance kept, the metrics unchanged
    i, j = turned.mesh.edges.T
    assert np.linalg.norm(turned.uv[i] - turned.uv[j], axis=1) == pytest.approx(
        np.linalg.norm(plain.uv[i] - plain.uv[j], axis=1), abs=1e-12)
    assert turned.metrics.area_error == pytest.approx(plain.metrics.area_error)
    # the turn is the angle of the plain pattern's image, undone
    before = _image_of(xy, plain.uv, d_plane)
    assert np.cos(turned.grain_turn) == pytest.approx(before[0], abs=1e-9)
    assert np.sin(turned.grain_turn) == pytest.approx(-before[1], abs=1e-9)


def test_grain_projects_the_direction_onto_the_faces_first():
    v, f, xy, q = _planar_patch(5)
    normal = q @ np.array([0.0, 0.0, 1.0])
    along = q @ np.array([0.6, 0.8, 0.0])
    r = flatten_arrays(v, f, options=FlattenOptions(method="lscm", relax="none",
                                                    grain=tuple(along + 3.0 * normal)))
    assert _image_of(xy, r.uv, np.array([0.6, 0.8])) == pytest.approx([1.0, 0.0], abs=1e-9)


def test_grain_of_two_vertices_is_the_direction_between_them():
    v, f, _, _ = _planar_patch(7)
    i, j = 0, 40
    opts = dict(method="lscm", relax="none")  # an exact development of a flat patch
    by_ids = flatten_arrays(v, f, options=FlattenOptions(**opts, grain=(i, j)))
    by_dir = flatten_arrays(v, f, options=FlattenOptions(**opts, grain=tuple(v[j] - v[i])))
    assert by_ids.uv == pytest.approx(by_dir.uv, abs=1e-12)
    d = by_ids.uv[j] - by_ids.uv[i]  # planar patch: the image of i -> j is the edge itself
    assert d[1] == pytest.approx(0.0, abs=1e-9) and d[0] > 0
    # 1-based ids name the same vertices when the faces are 1-based
    one_based = flatten_arrays(v, f + 1, index_base=1,
                               options=FlattenOptions(**opts, grain=(i + 1, j + 1)))
    assert one_based.uv == pytest.approx(by_ids.uv, abs=1e-12)


def test_grain_image_is_area_weighted_on_a_curved_patch():
    v, f = shapes.sphere_cap(n=10)
    mesh = Mesh.from_arrays(v, f)
    r = flatten(mesh, FlattenOptions(grain=(0.0, 1.0, 0.0)))
    img = grain_image(mesh.vertices, mesh.faces, r.uv, np.array([0.0, 1.0, 0.0]))
    assert img[1] == pytest.approx(0.0, abs=1e-9 * np.linalg.norm(img)) and img[0] > 0


@pytest.mark.parametrize("bad", [(0.0, 0.0, 0.0), (1, 1), (1.0, 2.0, 3.0, 4.0), (1.5, 2),
                                 (True, 1), (-1, 3), (float("nan"), 0.0, 1.0), "x", 3])
def test_grain_rejects_bad_values(bad):
    with pytest.raises(errors.InvalidOption) as info:
        FlattenOptions(grain=bad)
    assert info.value.details["option"] == "grain"


def test_grain_rejects_vertex_ids_out_of_range_and_a_normal_direction():
    v, f, _, q = _planar_patch(1)
    with pytest.raises(errors.InvalidOption, match="81 vertices"):
        flatten_arrays(v, f, options=FlattenOptions(relax="none", grain=(0, 81)))
    with pytest.raises(errors.InvalidOption, match="normal to the surface"):
        flatten_arrays(v, f, options=FlattenOptions(relax="none",
                                                    grain=tuple(q @ [0.0, 0.0, 1.0])))
    assert grain_direction(v, (0, 1)) == pytest.approx(
        (v[1] - v[0]) / np.linalg.norm(v[1] - v[0]))
