"""The flip guard through its public functions: the flip-free step bound is the smallest
positive root of each face's signed-area quadratic (both roots of it, the linear case, no
root), and the boundary self-overlap test (crossings, adjacency, batching)."""

from __future__ import annotations

import numpy as np
import pytest

from flatten_core.release.flip_guard import boundary_self_overlaps, max_flip_free_step

FACE = np.array([[0, 1, 2]])
UV = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])  # twice its area: 1


def _step(a: float, b: float, c: float, d: float) -> float:
    """The bound for the unit triangle when vertex 1 moves by (a, b) and vertex 2 by
    (c, d): twice the area is 1 + (a + d) t + (a d - b c) t^2."""
    direction = np.array([[0.0, 0.0], [a, b], [c, d]])
    return max_flip_free_step(UV, direction, FACE)


def test_flip_free_step_smaller_of_two_positive_roots():
    # 1 - 2.5 t + t^2 = (1 - 2 t)(1 - t / 2): roots 0.5 and 2; the stable formula finds 0.5
    # as c0 / q, the second root of the pair
    assert _step(-2.0, 0.0, 0.0, -0.5) == pytest.approx(0.5, rel=1e-14)


def test_flip_free_step_positive_root_of_a_pair_of_opposite_sign():
    # 1 + 1.5 t - t^2: roots 2 and -0.5 (found as q / c2, the first of the pair)
    assert _step(2.0, 0.0, 0.0, -0.5) == pytest.approx(2.0, rel=1e-14)
    # 1 - t^2 from a shear of both vertices: roots +-1
    assert _step(0.0, 1.0, 1.0, 0.0) == pytest.approx(1.0, rel=1e-14)


def test_flip_free_step_linear_and_rootless_cases():
    assert _step(-2.0, 0.0, 0.0, 0.0) == pytest.approx(0.5, rel=1e-14)  # 1 - 2 t
    assert _step(3.0, 0.0, 0.0, 0.0) == np.inf  # 1 + 3 t: grows
    assert _step(1.0, 1.0, -1.0, 1.0) == np.inf  # 1 + 2 t + 2 t^2: no real root
    assert _step(0.0, 0.0, 0.0, 0.0) == np.inf  # nothing moves
    # a quadratic whose two roots are both negative: no flip ahead
    assert _step(1.5, 0.0, 0.0, 1.5) == np.inf  # 1 + 3 t + 2.25 t^2 = (1 + 1.5 t)^2


def test_flip_free_step_is_the_minimum_over_faces_and_respects_the_guard():
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    faces = np.array([[0, 1, 2], [1, 3, 2]])
    d = np.zeros((4, 2))
    d[3] = [-4.0, -4.0]  # face 1 flips at t = 1/8 ... 2A = 1 - 8 t
    d[2] = [0.0, -0.5]  # face 0 at t = 2 (2A = 1 - 0.5 t); face 1 changes as well
    both = max_flip_free_step(uv, d, faces)
    only0 = max_flip_free_step(uv, d, faces, np.array([True, False]))
    assert only0 == pytest.approx(2.0, rel=1e-14)
    assert both < only0 and both == pytest.approx(
        max_flip_free_step(uv, d, faces, np.array([False, True])), rel=1e-14)
    assert min(_areas(uv + 0.999 * both * d, faces)) > 0  # just short: nothing flipped
    assert min(_areas(uv + 1.001 * both * d, faces)) < 0  # just past: a face is


def _areas(uv: np.ndarray, faces: np.ndarray) -> np.ndarray:
    e1, e2 = uv[faces[:, 1]] - uv[faces[:, 0]], uv[faces[:, 2]] - uv[faces[:, 0]]
    return e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]


def test_boundary_self_overlaps_crossings_and_adjacency():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    bowtie = np.array([[0, 0], [1, 1], [1, 0], [0, 1]], float)
    loop = np.arange(4)
    assert not boundary_self_overlaps(square, loop)
    assert boundary_self_overlaps(bowtie, loop)
    assert not boundary_self_overlaps(bowtie[:3], np.arange(3))  # a triangle never does
    # a concave polygon whose segments' boxes overlap without crossing
    arrow = np.array([[0, 0], [4, 0], [4, 4], [2, 1], [0, 4]], float)
    assert not boundary_self_overlaps(arrow, np.arange(5))
    # the first and the last segment share vertex 0: adjacent, not a crossing
    assert not boundary_self_overlaps(square, np.array([0, 1, 2, 3]))


@pytest.mark.parametrize("turn", [0.0, 0.3, np.pi / 2])
def test_boundary_self_overlaps_same_answer_along_either_sweep_axis(turn):
    """The pairs are swept along the wider axis: an ellipse 3:1 turned upright sweeps
    along v instead of u, and a late crossing is found either way."""
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    ellipse = np.column_stack([3 * np.cos(t), np.sin(t)])
    c, s = np.cos(turn), np.sin(turn)
    ellipse = ellipse @ np.array([[c, s], [-s, c]])
    loop = np.arange(40)
    assert not boundary_self_overlaps(ellipse, loop)
    folded = ellipse.copy()
    folded[[30, 31]] = folded[[31, 30]]  # two late vertices swapped: segments cross
    assert boundary_self_overlaps(folded, loop)


def test_flip_free_step_first_root_with_a_steep_quadratic():
    # 1 + 3.5 t - 2 t^2: roots 2 and -0.25; |c2| != 1, so q / c2 is told from q * c2
    assert _step(4.0, 0.0, 0.0, -0.5) == pytest.approx(2.0, rel=1e-14)
    # 1 - 5 t + 4 t^2 = (1 - t)(1 - 4 t): 0.25 as c0 / q, with c2 = 4
    assert _step(-4.0, 0.0, 0.0, -1.0) == pytest.approx(0.25, rel=1e-14)


def test_first_root_below_is_exact_up_to_it():
    from flatten_core.release.flip_guard import first_root

    c0 = np.array([1.0, 1.0, 1.0])
    c1 = np.array([-2.5, -0.1, 3.5])  # roots 0.5 (and 2); 10; 2 (quadratic, c2 < 0)
    c2 = np.array([1.0, 0.0, -2.0])
    assert first_root(c0, c1, c2) == pytest.approx(0.5, rel=1e-14)
    for below in (0.6, 1.0, 100.0):  # the first root is under each: found exactly
        assert first_root(c0, c1, c2, below) == pytest.approx(0.5, rel=1e-14)
    # under 0.4 nothing flips: the answer only has to exceed it (faces provably safe
    # on [0, 0.4] are skipped)
    assert first_root(c0, c1, c2, 0.4) > 0.4
    # a face whose quadratic dips below zero only through its t^2 term is kept: 1 - t^2 / 2
    # reaches 0 at sqrt(2), inside [0, 2]
    assert first_root(np.array([1.0]), np.array([0.0]), np.array([-0.5]), 2.0) == \
        pytest.approx(np.sqrt(2.0), rel=1e-14)


@pytest.mark.parametrize("offset", [(5.0, 7.0), (-3.0, 0.5)])
def test_boundary_self_overlaps_does_not_depend_on_where_the_pattern_is(offset):
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float) + offset
    bowtie = np.array([[0, 0], [1, 1], [1, 0], [0, 1]], float) + offset
    assert not boundary_self_overlaps(square, np.arange(4))
    assert boundary_self_overlaps(bowtie, np.arange(4))
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    circle = np.column_stack([np.cos(t), np.sin(t)]) + offset
    assert not boundary_self_overlaps(circle, np.arange(40))
    circle[[30, 31]] = circle[[31, 30]]
    assert boundary_self_overlaps(circle, np.arange(40))


def test_flip_free_step_small_root_is_accurate_when_the_roots_are_far_apart():
    # 1 - 1e8 t + t^2: roots 1e-8 and 1e8. The textbook formula loses the small one to
    # cancellation (25% off); the stable pair q / c2, c0 / q keeps it to the last digits.
    want = 2.0 / (1e8 + np.sqrt(1e16 - 4.0))
    assert _step(-1e8, 1.0, -1.0, 0.0) == pytest.approx(want, rel=1e-12)
