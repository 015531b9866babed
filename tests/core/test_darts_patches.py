"""Darts, grain and the strain limit on parts: several patches on one sheet, and holes."""

from __future__ import annotations

import io

import ezdxf
import numpy as np
import pytest
from shapely.geometry import Polygon

from flatten_core import FlattenOptions, Mesh, document, flatten, flatten_arrays, shapes
from flatten_core.export.dxf import write_dxf
from tests.core.test_grain import _image_of, _planar_patch
from tests.meshgen import plate_with_holes


def _join(*parts, step: float = 6.0):
    """One mesh of several (vertices, faces) pieces, ``step`` apart along x."""
    vertices, faces, n = [], [], 0
    for k, (v, f) in enumerate(parts):
        vertices.append(v + [step * k, 0.0, 0.0])
        faces.append(f + n)
        n += len(v)
    return np.vstack(vertices), np.vstack(faces)


def _planar_strain(doc: dict, vertices: np.ndarray) -> np.ndarray:
    """|strain| of every edge of the answer's planar mesh, measured from it alone."""
    planar = doc["planar_mesh"]
    base = planar["index_base"]
    source = np.asarray(planar["source_vertex"]) - base
    pv = np.asarray(planar["vertices"])[:, :2]
    pf = np.asarray(planar["faces"]) - base
    e = np.concatenate([pf[:, [0, 1]], pf[:, [1, 2]], pf[:, [2, 0]]])
    l3 = np.linalg.norm(vertices[source[e[:, 0]]] - vertices[source[e[:, 1]]], axis=1)
    l2 = np.linalg.norm(pv[e[:, 0]] - pv[e[:, 1]], axis=1)
    return np.abs(l2 - l3) / l3


@pytest.fixture(scope="module")
def two_caps():
    """Two deep sphere caps as one mesh, flattened with max_strain 0.05 and darts."""
    mesh = Mesh.from_arrays(*_join(shapes.sphere_cap(n=16, half_angle=1.0),
                                   shapes.sphere_cap(n=12, half_angle=1.2)))
    return mesh, flatten(mesh, FlattenOptions(max_strain=0.05, darts="auto"))


def test_each_patch_gets_its_own_darts_on_one_planar_mesh(two_caps):
    mesh, r = two_caps
    n = mesh.n_vertices
    assert r.metrics.limit_met is True and r.metrics.flipped_faces == 0
    cut = r.cut
    assert cut.stop == "limit_met" and len(r.patches) == 2
    # the input's vertices first (uv: each one's first copy), faces row for row
    assert np.array_equal(cut.source_vertex[:n], np.arange(n))
    assert np.array_equal(cut.source_vertex[cut.mesh.faces], mesh.faces)
    np.testing.assert_array_equal(r.uv, cut.uv[:n])
    rims = np.concatenate(mesh.loops)
    for p in r.patches:
        own = set(p.vertices.tolist())
        mine = [d for d in cut.darts if int(d.vertices[0]) in own]
        assert mine, p.number  # both caps are too deep for 0.05 uncut
        outline = set(p.loops[0].tolist())
        for d in mine:
            assert set(d.vertices.tolist()) <= own  # a dart stays in its patch
            assert d.vertices[0] in rims and not np.isin(d.vertices[1:], rims).any()
            assert np.array_equal(cut.source_vertex[d.planar], np.stack([d.vertices] * 2))
            assert set(d.planar.ravel().tolist()) <= outline  # the outline runs along it
        # the patch's metrics, as placed, meet the limit too
        assert p.metrics.max_strain == 0.05 and p.metrics.limit_met is True
        assert np.array_equal(np.unique(cut.source_vertex[cut.mesh.faces[
            np.searchsorted(np.arange(mesh.n_faces), p.faces)]]), p.vertices)
    # the strain measured from the answer alone is within the limit
    doc = document.document(r, index_base=1)
    assert _planar_strain(doc, mesh.vertices).max() <= 0.05
    assert len(doc["planar_mesh"]["source_vertex"]) == len(doc["planar_mesh"]["vertices"])
    # laid out without overlap, each whole cut pattern (the darts opened) inside its place
    shapes_ = [Polygon(cut.uv[p.loops[0]]) for p in r.patches]
    assert not shapes_[0].intersects(shapes_[1])
    for p, poly in zip(r.patches, shapes_, strict=True):
        umin, vmin, umax, vmax = p.placement.bounds
        assert poly.bounds[0] >= umin - 1e-9 and poly.bounds[2] <= umax + 1e-9
        assert poly.bounds[1] >= vmin - 1e-9 and poly.bounds[3] <= vmax + 1e-9


def test_patches_with_darts_in_the_dxf(two_caps):
    _, r = two_caps
    dxf = ezdxf.read(io.StringIO(write_dxf(r).decode("utf-8")))
    layer = lambda name: [e for e in dxf.modelspace() if e.dxf.layer == name]  # noqa: E731
    assert len(layer("DARTS")) == 2 * len(r.cut.darts)
    outlines = layer("OUTLINE")
    assert len(outlines) == 2 and all(e.closed for e in outlines)
    assert sorted(len(e) for e in outlines) == sorted(len(p.loops[0]) for p in r.patches)


def _plate_with_a_hole_and_a_cone():
    """A flat 15 x 15 plate with a hole in the middle and one vertex lifted beside the
    hole (its curvature there only): the hole's rim is nearer it than the outline."""
    v, f = plate_with_holes(15, 15, holes=((0.5, 0.5, 0.13),))
    cone = int(np.argmin(np.hypot(v[:, 0] - 0.5, v[:, 1] - 0.72)))
    v = v.copy()
    v[cone, 2] = 0.08
    return Mesh.from_arrays(v, f), cone


def test_a_dart_starts_on_the_nearer_rim_and_the_hole_stays_a_hole():
    from flatten_core.cutting.darts import cut_until, dart_path, vertex_strain

    mesh, cone = _plate_with_a_hole_and_a_cone()
    outline, hole = mesh.loops
    strain = np.zeros(len(mesh.edges))
    strain[np.flatnonzero((mesh.edges == cone).any(axis=1))] = 0.3
    path = dart_path(mesh, vertex_strain(mesh, strain), np.concatenate(mesh.loops), 0.1)
    assert path[-1] == cone and path[0] in hole  # the hole's rim is the nearer
    # cut (a scripted flattening, met once a vertex is split): two loops still, the
    # hole's running along the dart's two sides
    from types import SimpleNamespace

    def pattern(m: Mesh, edge_strain: np.ndarray) -> SimpleNamespace:
        met = m.n_vertices > mesh.n_vertices
        metrics = SimpleNamespace(limit_met=met, strain_max=0.01 if met else 0.3,
                                  edge_strain=edge_strain)
        return SimpleNamespace(metrics=metrics, uv=np.zeros((m.n_vertices, 2)),
                               timings_ms={})

    _, cut = cut_until(mesh, pattern(mesh, strain), 0.1, 4,
                       lambda m, left, start: pattern(m, np.full(len(m.edges), 0.3)))
    assert len(cut.darts) == 1 and cut.darts[0].vertices[0] in hole
    loops = cut.mesh.loops
    assert len(loops) == 2
    rim = next(loop for loop in loops if set(hole.tolist()) <= set(cut.source_vertex[loop]))
    assert set(cut.darts[0].planar.ravel().tolist()) <= set(rim.tolist())


def test_darts_on_a_patch_with_a_hole_never_answer_worse_than_none():
    """The release is guarded against holes crossing the outline; the answer keeps its
    loops, flips nothing, and is no more strained than the pattern without darts."""
    mesh, _ = _plate_with_a_hole_and_a_cone()
    plain = flatten(mesh, FlattenOptions(max_strain=0.005))
    r = flatten(mesh, FlattenOptions(max_strain=0.005, darts=3))
    assert r.metrics.flipped_faces == 0 and len(r.loops) == 2
    assert r.metrics.strain_max <= plain.metrics.strain_max
    planar_uv = r.planar_uv
    assert not Polygon(planar_uv[r.loops[0]]).exterior.intersects(
        Polygon(planar_uv[r.loops[1]]).exterior)


def test_grain_turns_every_patch_and_the_layout_keeps_the_turn():
    (va, fa, xya, qa), (vb, fb, xyb, qb) = _planar_patch(3), _planar_patch(8)
    v, f = _join((va, fa), (vb, fb), step=20.0)
    direction = np.array([0.3, 1.0, 0.2])
    base = FlattenOptions(method="lscm", relax="none")
    plain = flatten_arrays(v, f, options=base)
    r = flatten_arrays(v, f, options=FlattenOptions(method="lscm", relax="none",
                                                    grain=tuple(direction)))
    assert [p.placement.angle for p in r.patches] == [0.0, 0.0]
    assert any(abs(p.placement.angle) > 1e-6 for p in plain.patches)  # else a weak test
    for p, xy, q in zip(r.patches, (xya, xyb), (qa, qb), strict=True):
        local = q.T @ direction  # the direction in the patch's own plane: its x, y part
        img = _image_of(xy, r.uv[p.vertices], local[:2] / np.linalg.norm(local[:2]))
        assert img == pytest.approx([1.0, 0.0], abs=1e-9), p.number
        assert p.options["grain"] == list(direction)
    assert r.options["grain"] == list(direction)
    assert r.metrics.area_error == pytest.approx(plain.metrics.area_error, abs=1e-12)
    # two vertex ids of the whole mesh: the direction from one to the other, every patch
    i, j = len(va) + 1, len(va) + 7  # both in the second patch
    by_ids = flatten_arrays(v, f, options=FlattenOptions(method="lscm", relax="none",
                                                         grain=(i, j)))
    assert by_ids.options["grain"] == [i, j]
    d = by_ids.uv[j] - by_ids.uv[i]
    assert d[1] == pytest.approx(0.0, abs=1e-9) and d[0] > 0  # a flat patch: exactly +x


def test_grain_refuses_a_sheet_too_narrow_along_it():
    from flatten_core import errors

    (va, fa, _, _), (vb, fb, _, _) = _planar_patch(3), _planar_patch(8)
    v, f = _join((va, fa), (vb, fb), step=20.0)
    with pytest.raises(errors.InvalidOption, match="along its grain"):
        flatten_arrays(v, f, options=FlattenOptions(method="lscm", relax="none",
                                                    grain=(1.0, 0.0, 0.0), sheet_width=1.0))
