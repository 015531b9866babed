"""The flip guard through its public functions: the flip-free step bound is the smallest
positive root of each face's signed-area quadratic (both roots of it, the linear case, no
root), and the boundary self-overlap test (crossings, adjacency, batching)."""

from __future__ import annotations

import numpy as np
import pytest

from flatten_core.release.flip_guard import (
    STEP_SAFETY,
    boundary_self_overlaps,
    max_flip_free_step,
    safe_step,
    signed_double_areas,
)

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


def test_signed_double_areas_orientation_size_and_place():
    faces = np.array([[0, 1, 2], [0, 2, 1]])
    assert signed_double_areas(UV, faces).tolist() == [1.0, -1.0]
    # a 3 x 4 right triangle away from the origin: twice its area is 12, whatever its place
    uv = np.array([[2.0, 3.0], [5.0, 3.0], [2.0, 7.0]])
    assert signed_double_areas(uv, faces).tolist() == [12.0, -12.0]
    assert signed_double_areas(uv + [-7.5, 11.0], faces).tolist() == [12.0, -12.0]


def test_safe_step_keeps_off_the_bound_and_at_most_one():
    assert safe_step(np.inf) == 1.0
    assert safe_step(10.0) == 1.0
    assert safe_step(1.0 / STEP_SAFETY) == pytest.approx(1.0)  # just a full step
    assert safe_step(1.0) == STEP_SAFETY
    assert safe_step(0.5) == pytest.approx(STEP_SAFETY * 0.5)
    assert safe_step(1e-9) == pytest.approx(STEP_SAFETY * 1e-9)


def test_boundary_self_overlaps_needs_each_segment_to_separate_the_other():
    """Segment 3-4 (x = 2) separates the ends of segment 0-1, but lies wholly above it and
    their boxes overlap: no crossing. A test of one side only would call it one."""
    poly = np.array([[0, 0], [4, 1], [4, 4], [2, 1.5], [2, 0.9]], float)
    assert not boundary_self_overlaps(poly, np.arange(5))
    poly[4] = [2, 0.1]  # now below segment 0-1 at x = 2 (y = 0.5): they cross
    assert boundary_self_overlaps(poly, np.arange(5))


def _reference_step(uv: np.ndarray, d: np.ndarray, faces: np.ndarray) -> float:
    """The bound computed another way: each face's doubled area at t = 0, 1, 2 by the
    cross product, the quadratic through them, its roots by numpy.roots."""
    a0, a1, a2 = (_areas(uv + t * d, faces) for t in (0.0, 1.0, 2.0))
    best = np.inf
    for p0, p1, p2 in zip(a0, a1, a2, strict=True):
        coefficients = [(p0 - 2 * p1 + p2) / 2, (-3 * p0 + 4 * p1 - p2) / 2, p0]
        roots = np.roots(np.trim_zeros(coefficients, "f"))
        positive = roots.real[(np.abs(roots.imag) < 1e-12) & (roots.real > 0)]
        best = min(best, positive.min(initial=np.inf))
    return best


def test_flip_free_step_on_random_triangles_matches_the_roots_of_their_areas():
    """Triangles in general position (no unit edges or axis alignment to hide a sign or a
    swapped term), each alone and all together."""
    rng = np.random.default_rng(7)
    found = 0
    for _ in range(200):
        uv = rng.normal(size=(3, 2)) * rng.uniform(0.1, 10.0) + rng.normal(size=2) * 5
        if _areas(uv, FACE)[0] < 0:
            uv = uv[[0, 2, 1]]
        d = rng.normal(size=(3, 2)) * rng.uniform(0.1, 10.0)
        want = _reference_step(uv, d, FACE)
        got = max_flip_free_step(uv, d, FACE)
        assert got == pytest.approx(want, rel=1e-8), (uv, d)
        found += np.isfinite(want)
    assert found > 100  # most directions flip the face somewhere ahead
    uv = rng.normal(size=(30, 2)) * 3
    faces = rng.integers(0, 30, size=(40, 3))
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2])
                  & (faces[:, 0] != faces[:, 2])]
    faces = np.where((_areas(uv, faces) < 0)[:, None], faces[:, [0, 2, 1]], faces)
    d = rng.normal(size=(30, 2))
    assert max_flip_free_step(uv, d, faces) == pytest.approx(_reference_step(uv, d, faces),
                                                             rel=1e-8)


def test_signed_double_areas_of_random_triangles():
    rng = np.random.default_rng(3)
    uv = rng.normal(size=(50, 2)) * 4 + 2
    faces = np.array([rng.permutation(50)[:3] for _ in range(60)])
    assert signed_double_areas(uv, faces) == pytest.approx(_areas(uv, faces), rel=1e-12)


def test_first_root_double_small_discriminant_and_the_below_edge():
    from flatten_core.release.flip_guard import first_root

    one = np.array([1.0])
    # 1 - 2 t + t^2 = (1 - t)^2: the area touches zero at t = 1 (a double root)
    assert _step(-1.0, 0.0, 0.0, -1.0) == 1.0
    # 1 - 2.1 t + t^2: real roots although the discriminant (0.41) is under 1
    assert first_root(one, np.array([-2.1]), one) == pytest.approx(
        (2.1 - np.sqrt(0.41)) / 2, rel=1e-14)
    # a face whose root is exactly at `below` is kept: the answer is exact up to it
    assert first_root(one, np.array([-0.5]), np.array([0.0]), 2.0) == 2.0
    # c1 in (0, 1) and a tiny negative c2: the far root to full precision (the sign of
    # sqrt chosen by c1's, never c1 minus a nearly equal sqrt)
    c1, c2 = 0.5, -1e-10
    want = (c1 + np.sqrt(c1 * c1 - 4 * c2)) / (-2 * c2)
    assert first_root(one, np.array([c1]), np.array([c2])) == pytest.approx(want, rel=1e-12)
    # c1 in (-1, 0) and a tiny positive c2: the near root to full precision
    c1, c2 = -0.5, 1e-10
    want = 2.0 / (-c1 + np.sqrt(c1 * c1 - 4 * c2))
    assert first_root(one, np.array([c1]), np.array([c2])) == pytest.approx(want, rel=1e-12)
    # 0.5 - 1.5 t + t^2: roots 0.5 and 1, with q = 1 exactly
    assert first_root(np.array([0.5]), np.array([-1.5]), one) == 0.5


@pytest.mark.parametrize("scale", [1.0, 1e-3, 1e3])
@pytest.mark.parametrize("start", [0, 3])  # the separating segment second, then first
def test_boundary_one_sided_separation_at_any_scale(scale, start):
    poly = np.array([[0, 0], [4, 1], [4, 4], [2, 1.5], [2, 0.9]], float) * scale
    loop = np.roll(np.arange(5), -start)
    assert not boundary_self_overlaps(poly, loop)
    poly[4] = np.array([2, 0.1]) * scale
    assert boundary_self_overlaps(poly, loop)


@pytest.mark.parametrize("swap", [(38, 39), (0, 1)])
def test_boundary_self_overlaps_of_the_last_segment(swap):
    """Crossings that involve the closing segment (from the last vertex to the first): the
    pair (first, last) is the only one skipped as adjacent."""
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    circle = np.column_stack([np.cos(t), np.sin(t)])
    circle[list(swap)] = circle[list(swap[::-1])]
    assert boundary_self_overlaps(circle, np.arange(40))


def test_step_bound_is_first_root_of_the_steps_edges():
    """The local/global releases' compiled bound (:func:`.kernels.step_bound`) is the numpy
    form's to the bit: :func:`first_root` of :func:`area_coefficients` of the map's edges
    and the full step's minus them, below the same ``below``, guarded faces only."""
    from flatten_core.release import kernels
    from flatten_core.release.flip_guard import area_coefficients, edge_vectors, first_root

    rng = np.random.default_rng(7)
    n, m = 60, 90
    faces = np.ascontiguousarray(rng.integers(0, n, (m, 3)), dtype=np.int64)
    corners = tuple(np.ascontiguousarray(faces[:, k]) for k in range(3))
    for scale in (0.01, 0.3, 3.0):
        uv = rng.normal(size=(n, 2))
        new = uv + scale * rng.normal(size=(n, 2))
        guarded = rng.random(m) < 0.7
        e, e_new = edge_vectors(uv, corners), edge_vectors(new, corners)
        coeffs = area_coefficients(e, (e_new[0] - e[0], e_new[1] - e[1]))
        for below in (1.25, np.inf):
            want = first_root(*(c[guarded] for c in coeffs), below=below)
            got = kernels.step_bound(uv, new, faces, guarded, below)
            assert got == want or (np.isinf(got) and np.isinf(want))
