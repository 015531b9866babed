"""Several patches: each flattened as if alone, turned to its least-area rectangle, laid
out without overlap; bad patches named or skipped; every output shows every patch."""

from __future__ import annotations

import io

import ezdxf
import numpy as np
import orjson
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from flatten_core import FlattenOptions, Mesh, document, errors, flatten, flatten_arrays, shapes
from flatten_core.export.dxf import write_dxf
from flatten_core.export.formats import write
from flatten_core.export.gltf import flatten_result_glb
from flatten_core.layout.placement import convex_hull, min_area_rectangle, place
from flatten_core.layout.rows import pack_rows
from tests.meshgen import plate_with_holes

TETRA_V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
TETRA_F = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])


def _join(*parts):
    """One mesh of several (vertices, faces) pieces, and each piece's vertex offset."""
    vertices, faces, starts, n = [], [], [], 0
    for k, (v, f) in enumerate(parts):
        vertices.append(v + [6.0 * k, 0.0, 0.0])
        faces.append(f + n)
        starts.append(n)
        n += len(v)
    return np.vstack(vertices), np.vstack(faces), starts


@pytest.fixture(scope="module")
def three():
    """A sphere cap, a saddle and a plate with a hole, as one mesh."""
    parts = [shapes.sphere_cap(n=10), shapes.saddle(n=9),
             plate_with_holes(10, 10, ((0.5, 0.5, 0.2),), size=(2.0, 2.0))]
    v, f, starts = _join(*parts)
    return parts, v, f, starts


def _rect(deg: float, w: float = 3.0, h: float = 1.0) -> np.ndarray:
    t = np.deg2rad(deg)
    r = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    return np.array([[0, 0], [w, 0], [w, h], [0, h]], float) @ r.T + [5.0, -2.0]


def test_convex_hull_anticlockwise_without_inner_points():
    pts = np.array([[0, 0], [2, 0], [2, 2], [0, 2], [1, 1], [1, 0], [0.5, 1.5]], float)
    hull = convex_hull(pts)
    assert sorted(map(tuple, hull)) == [(0, 0), (0, 2), (2, 0), (2, 2)]
    x, y = hull[:, 0], hull[:, 1]
    assert np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0


@pytest.mark.parametrize("deg", [0.0, 17.0, 45.0, 90.0, 133.0, -60.0])
def test_min_area_rectangle_of_a_turned_rectangle(deg):
    angle, (u0, v0, u1, v1) = min_area_rectangle(_rect(deg))
    assert (u1 - u0, v1 - v0) == pytest.approx((3.0, 1.0), abs=1e-12)  # long side along u
    turned = (np.rad2deg(angle) + deg) % 180.0
    assert min(turned, 180.0 - turned) == pytest.approx(0.0, abs=1e-9)
    assert abs(angle) <= np.pi / 2 + 1e-12  # the smaller of the two equivalent turns


@st.composite
def patterns(draw):
    k = draw(st.integers(1, 9))
    out = []
    for _ in range(k):
        n = draw(st.integers(3, 12))
        t = np.sort(draw(st.lists(st.floats(0, 2 * np.pi), min_size=n, max_size=n,
                                  unique=True)))
        r = np.array(draw(st.lists(st.floats(0.2, 3.0), min_size=n, max_size=n)))
        sx = draw(st.floats(0.2, 4.0))
        pts = np.c_[sx * r * np.cos(t), r * np.sin(t)] + draw(st.floats(-50, 50))
        if abs(Polygon(pts).area) < 1e-3 or not Polygon(pts).is_valid:
            pts = np.array([[0, 0], [sx, 0], [sx, 1.0], [0, 1.0]])
        out.append(pts)
    return out


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(patterns(), st.floats(0.01, 1.0), st.one_of(st.none(), st.floats(4.0, 30.0)))
def test_two_patches_never_overlap_in_the_layout(shapes_, gap, sheet_width):
    try:
        where = pack_rows(shapes_, gap, sheet_width)
    except errors.InvalidOption as exc:  # a pattern wider than the sheet either way
        assert sheet_width is not None and exc.details["option"] == "sheet_width"
        return
    placed = [Polygon(place(p, w)) for p, w in zip(shapes_, where, strict=True)]
    for i in range(len(placed)):
        u0, v0, u1, v1 = where[i].bounds
        assert u0 >= -1e-9 and v0 >= -1e-9
        if sheet_width is not None:
            assert u1 <= sheet_width * (1 + 1e-9)
        x0, y0, x1, y1 = placed[i].bounds  # the pattern inside its rectangle
        assert x0 >= u0 - 1e-9 and y0 >= v0 - 1e-9 and x1 <= u1 + 1e-9 and y1 <= v1 + 1e-9
        for j in range(i):
            assert placed[i].distance(placed[j]) >= gap * (1 - 1e-9)
            assert placed[i].intersection(placed[j]).area == 0.0


def test_layout_turns_long_sides_along_u_and_fills_rows():
    rects = [_rect(d, 4.0, 1.0) for d in (10.0, 50.0, 80.0)]
    where = pack_rows(rects, 0.5, sheet_width=9.0)
    widths = [w.bounds[2] - w.bounds[0] for w in where]
    assert widths == pytest.approx([4.0, 4.0, 4.0])
    assert sorted(w.row for w in where) == [0, 0, 1]  # two fit in 9, the third goes up
    upright = pack_rows([_rect(0.0, 4.0, 1.0)], 0.5, sheet_width=2.0)[0]
    assert upright.bounds[2] - upright.bounds[0] == pytest.approx(1.0)  # turned to fit
    with pytest.raises(errors.InvalidOption, match="fits no sheet_width") as info:
        pack_rows([_rect(0.0, 4.0, 3.0)], 0.5, sheet_width=2.0, numbers=[7])
    assert info.value.details["patch"] == 7


def test_several_patches_each_flattened_as_alone(three):
    parts, v, f, starts = three
    # no time limit: two time-limited releases of one patch need not stop at one iteration
    options = FlattenOptions(relax="spring", layout_gap=0.25, relax_time_limit="none")
    result = flatten(Mesh.from_arrays(v, f), options)
    assert result.uv.shape == (len(v), 2) and np.isfinite(result.uv).all()
    assert [p.number for p in result.patches] == [1, 2, 3]
    assert result.options["layout_gap"] == 0.25 and result.relax is None
    for p, (pv, pf), start in zip(result.patches, parts, starts, strict=True):
        alone = flatten(Mesh.from_arrays(pv, pf), options)
        assert p.metrics.area_error == pytest.approx(alone.metrics.area_error, rel=1e-9)
        assert p.metrics.shape_error == pytest.approx(alone.metrics.shape_error, rel=1e-9)
        # placed by a rigid motion: the same edge lengths as the patch alone
        ours = result.uv[start + pf]
        np.testing.assert_allclose(np.linalg.norm(ours[:, 0] - ours[:, 1], axis=1),
                                   np.linalg.norm(alone.uv[pf][:, 0] - alone.uv[pf][:, 1],
                                                  axis=1), rtol=1e-9)
        assert len(p.loops) == len(alone.loops)
    # holes of the third patch stay holes, in whole-mesh vertex ids
    assert len(result.patches[2].loops) == 2 and len(result.loops) == 4
    polys = [Polygon(result.uv[p.loops[0]], [result.uv[h] for h in p.loops[1:]])
             for p in result.patches]
    for i in range(3):
        for j in range(i):
            assert polys[i].distance(polys[j]) >= 0.25 * (1 - 1e-9)
    total = sum(pm.metrics.area_error * Mesh.from_arrays(*pp).area
                for pm, pp in zip(result.patches, parts, strict=True))
    assert result.metrics.area_error == pytest.approx(
        total / sum(Mesh.from_arrays(*pp).area for pp in parts), rel=1e-9)


def test_sheet_width_bounds_every_row(three):
    _, v, f, _ = three
    result = flatten_arrays(v, f, options=FlattenOptions(relax="none", sheet_width=4.5,
                                                         layout_gap=0.1))
    assert max(p.placement.bounds[2] for p in result.patches) <= 4.5
    assert np.nanmax(result.uv[:, 0]) <= 4.5 + 1e-9
    assert len({p.placement.row for p in result.patches}) >= 2


def test_bad_patch_fails_naming_it_or_is_skipped(three):
    _, v, f, _ = three
    v2 = np.vstack([v, TETRA_V + 30])
    f2 = np.vstack([f, TETRA_F + len(v)])
    with pytest.raises(errors.MeshClosed) as info:
        flatten_arrays(v2, f2, options=FlattenOptions(relax="none"))
    assert info.value.details["patch"] == 4
    assert info.value.message.startswith("Patch 4 of 4")
    assert "skip_bad_patches=true" in info.value.message
    result = flatten_arrays(v2, f2, options=FlattenOptions(relax="none",
                                                           skip_bad_patches=True))
    (skipped,) = result.skipped
    assert skipped["patch"] == 4 and skipped["code"] == "mesh_closed"
    assert skipped["faces"] == list(range(len(f), len(f) + 4))
    assert np.isnan(result.uv[len(v):]).all() and np.isfinite(result.uv[:len(v)]).all()
    assert result.mesh.n_faces == len(f)
    assert any("patch 4 skipped (mesh_closed)" in w for w in result.warnings)
    doc = orjson.loads(document.encode(result))
    assert doc["skipped"][0]["code"] == "mesh_closed" and len(doc["patches"]) == 3
    # every output takes the skipped patch's absence
    for fmt in ("dxf", "svg", "png"):
        assert write(result, fmt)
    import trimesh

    glb = trimesh.load(io.BytesIO(flatten_result_glb(result)), file_type="glb", process=False)
    assert sum(len(g.faces) for g in glb.geometry.values()) == 2 * len(f)


def test_every_patch_bad_raises_the_first():
    v = np.vstack([TETRA_V, TETRA_V + 5])
    f = np.vstack([TETRA_F, TETRA_F + 4])
    with pytest.raises(errors.MeshClosed, match="Patch 1 of 2"):
        flatten_arrays(v, f, options=FlattenOptions(skip_bad_patches=True))


def test_outline_loop_beyond_a_patch_names_it(three):
    _, v, f, _ = three
    with pytest.raises(errors.InvalidOption, match="Patch 1 of 3") as info:
        flatten_arrays(v, f, options=FlattenOptions(relax="none", outline_loop=1))
    assert info.value.details["patch"] == 1


@pytest.mark.parametrize("bad", [dict(layout_gap=0.0), dict(layout_gap=-1.0),
                                 dict(layout_gap="wide"), dict(layout_gap=None),
                                 dict(sheet_width=0.0), dict(sheet_width=float("inf")),
                                 dict(sheet_width="auto"), dict(skip_bad_patches=1)])
def test_part_options_reject_bad_values(bad):
    with pytest.raises(errors.InvalidOption) as info:
        FlattenOptions(**bad)
    assert info.value.details["option"] == next(iter(bad))


def test_dxf_of_several_patches_has_every_loop_and_number(three):
    _, v, f, _ = three
    result = flatten_arrays(v, f, options=FlattenOptions(relax="none"))
    doc = ezdxf.read(io.StringIO(write_dxf(result).decode("utf-8")))
    msp = doc.modelspace()
    drawn = [np.array(p.get_points("xy")) for layer in ("OUTLINE", "HOLES")
             for p in msp.query(f'LWPOLYLINE[layer=="{layer}"]')]
    assert all(p.closed for p in msp.query("LWPOLYLINE"))
    assert len(drawn) == len(result.loops) == 4
    for loop in result.loops:  # each loop once, point for point
        matches = [d for d in drawn if d.shape == (len(loop), 2)
                   and np.allclose(d, result.uv[loop], rtol=0, atol=1e-12)]
        assert len(matches) == 1
    texts = [t.plain_text() for t in msp.query('MTEXT[layer=="LABEL"]')]
    assert len(texts) == 4  # the sheet's label and one per patch
    for p in result.patches:
        (tag,) = [t for t in texts if t.startswith(f"patch {p.number}\n")]
        assert f"E_S {p.metrics.area_error:.4f}" in tag
        inside = [t for t in msp.query('MTEXT[layer=="LABEL"]')
                  if t.plain_text().startswith(f"patch {p.number}\n")][0].dxf.insert
        poly = Polygon(result.uv[p.loops[0]], [result.uv[h] for h in p.loops[1:]])
        from shapely.geometry import Point

        assert poly.contains(Point(inside[0], inside[1]))  # the tag sits on its patch
    assert "3 patches" in next(t for t in texts if t.startswith("flatten-service"))


def test_json_of_skipped_patches_is_valid_json(three):
    import json

    _, v, f, _ = three
    v2 = np.vstack([v, TETRA_V + 30])
    f2 = np.vstack([f, TETRA_F + len(v)])
    result = flatten_arrays(v2, f2, options=FlattenOptions(relax="none",
                                                           skip_bad_patches=True))
    doc = json.loads(write(result, "json"), parse_constant=lambda c: pytest.fail(c))
    assert doc["uv"][-1] == [None, None] and None not in doc["uv"][0]
    assert [p["patch"] for p in doc["patches"]] == [1, 2, 3]
