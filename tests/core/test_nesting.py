"""Nesting (``layout="nest"``): patterns packed by their outlines, ``layout_gap`` apart,
inside the roll or the sheets, turned freely or by 180 degrees with a grain, the same bits
every run; and the ``sheet`` the document reports, for rows too."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Polygon

from flatten_core import FlattenOptions, Mesh, document, errors, flatten, shapes
from flatten_core.layout.nesting import nest, outline_shape
from flatten_core.layout.sheet import stock
from flatten_core.mesh.io import load_mesh
from tests.meshgen import plate_with_holes

DATA = Path(__file__).resolve().parents[1] / "data"


def _l_shape(a: float, b: float) -> np.ndarray:
    return np.array([[0, 0], [a, 0], [a, b / 3], [a / 3, b / 3], [a / 3, b], [0, b]], float)


def _placed(outlines, nested):
    return [o @ np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]]).T + off
            for o, t, off in zip(outlines, nested.angles, nested.offsets, strict=True)]


@pytest.fixture(scope="module")
def mixed():
    """L shapes, triangles and a long bar of several sizes."""
    out = [_l_shape(3.0, 2.0), _l_shape(2.0, 2.5), _l_shape(1.5, 1.0),
           np.array([[0, 0], [2.5, 0], [0.3, 1.8]]), np.array([[0, 0], [1.0, 0], [0.5, 1.2]]),
           np.array([[0, 0], [5.0, 0], [5.0, 0.4], [0, 0.4]])]
    return [o + [7.0 * k, -3.0 * k] for k, o in enumerate(out)]


def test_outline_shape_holds_every_point_within_half_the_gap():
    o = _l_shape(3.0, 2.0)
    grown = outline_shape(o, 0.2)
    assert grown.contains(Polygon(o).buffer(0.1, quad_segs=32))


@pytest.mark.parametrize("keep_axis", [False, True])
def test_nest_keeps_the_gap_inside_the_roll(mixed, keep_axis):
    gap, width = 0.15, 6.0
    nested = nest(mixed, gap, sheet_width=width, keep_axis=keep_axis)
    polys = [Polygon(p) for p in _placed(mixed, nested)]
    for i in range(len(polys)):
        lo, hi = np.min(polys[i].exterior.coords, axis=0), np.max(polys[i].exterior.coords,
                                                                  axis=0)
        assert lo[0] >= -1e-9 and hi[0] <= width + 1e-9 and lo[1] >= -1e-9
        for j in range(i):
            assert polys[i].distance(polys[j]) >= gap * (1 - 1e-9)
    if keep_axis:  # only 0 or 180 degrees: +u stays on the grain's line
        assert np.allclose(np.sin(nested.angles), 0.0, atol=1e-9)
    assert (nested.sheets == 0).all()


def test_nest_is_the_same_every_run(mixed):
    a = nest(mixed, 0.1, sheet_width=6.0)
    b = nest(mixed, 0.1, sheet_width=6.0)
    assert a.angles.tobytes() == b.angles.tobytes()
    assert a.offsets.tobytes() == b.offsets.tobytes()


def test_nest_on_sheets_keeps_each_pattern_on_its_sheet(mixed):
    width, length, gap = 5.5, 2.6, 0.1
    nested = nest(mixed, gap, sheet_width=width, sheet_length=length)
    assert nested.sheets.max() >= 1  # 11.8 units of area, gaps aside, fill no 5.5 x 2.6 sheet
    for p, k in zip(_placed(mixed, nested), nested.sheets, strict=True):
        base = k * (length + gap)
        assert p[:, 0].min() >= -1e-9 and p[:, 0].max() <= width + 1e-9
        assert p[:, 1].min() >= base - 1e-9 and p[:, 1].max() <= base + length + 1e-9


def test_nest_refuses_a_pattern_wider_than_the_roll(mixed):
    with pytest.raises(errors.InvalidOption, match="fits no sheet_width") as info:
        nest(mixed, 0.1, sheet_width=0.3)
    assert info.value.details["option"] == "sheet_width"
    with pytest.raises(errors.InvalidOption) as info:
        nest(mixed, 0.1, sheet_width=6.0, sheet_length=1.0)
    assert info.value.details["option"] == "sheet_length"


@pytest.mark.parametrize("bad", [dict(layout="grid"), dict(sheet_length=3.0),
                                 dict(layout="nest", sheet_length=3.0),
                                 dict(layout="nest", sheet_width=3.0, sheet_length=-1.0),
                                 dict(layout="nest", sheet_width=3.0, sheet_length="roll")])
def test_nest_options_refused(bad):
    with pytest.raises(errors.InvalidOption) as info:
        FlattenOptions(**bad)
    assert info.value.details["option"] in ("layout", "sheet_length")


@pytest.fixture(scope="module")
def three_mesh():
    parts = [shapes.sphere_cap(n=10), shapes.saddle(n=9),
             plate_with_holes(10, 10, ((0.5, 0.5, 0.2),), size=(2.0, 2.0))]
    vertices, faces, n = [], [], 0
    for k, (v, f) in enumerate(parts):
        vertices.append(v + [6.0 * k, 0.0, 0.0])
        faces.append(f + n)
        n += len(v)
    return Mesh.from_arrays(np.vstack(vertices), np.vstack(faces))


def test_flatten_nest_reports_the_sheet_and_beats_rows(three_mesh):
    rows = flatten(three_mesh, FlattenOptions(relax="none", layout_gap=0.1))
    nested = flatten(three_mesh, FlattenOptions(relax="none", layout_gap=0.1, layout="nest",
                                                sheet_width=3.0))
    for r in (rows, nested):
        s = document.header(r)["sheet"]
        assert s == stock(r)
        assert s["area"] == pytest.approx(s["width"] * s["length"])
        assert 0 < s["utilisation"] <= 1
        # the pieces' area is the area inside their outlines, less their holes
        inside = sum(Polygon(r.uv[p.loops[0]], [r.uv[h] for h in p.loops[1:]]).area
                     for p in r.patches)
        assert s["pieces_area"] == pytest.approx(inside, rel=1e-9)
    s_rows, s_nest = stock(rows), stock(nested)
    assert s_rows["layout"] == "rows" and s_nest["layout"] == "nest"
    assert s_nest["width"] == 3.0
    assert s_nest["pieces_area"] == pytest.approx(s_rows["pieces_area"], rel=1e-9)
    assert s_nest["length"] == pytest.approx(
        max(p.placement.bounds[3] for p in nested.patches), rel=1e-12)
    # placed by rigid motions: each patch keeps its metrics, and no two come within the gap
    for a, b in zip(rows.patches, nested.patches, strict=True):
        assert b.metrics.area_error == pytest.approx(a.metrics.area_error, rel=1e-9)
        assert b.placement.row is None and a.placement.row is not None
    polys = [Polygon(nested.uv[p.loops[0]]) for p in nested.patches]
    for i in range(3):
        assert np.nanmax(nested.uv[nested.patches[i].loops[0]][:, 0]) <= 3.0 + 1e-9
        for j in range(i):
            assert polys[i].distance(polys[j]) >= 0.1 * (1 - 1e-9)


def test_boeing_nest_uses_less_stock_than_rows():
    mesh = load_mesh(DATA / "boeing.off")
    rows = stock(flatten(mesh, FlattenOptions(relax="none")))
    nested = flatten(mesh, FlattenOptions(relax="none", layout="nest"))
    s = stock(nested)
    assert s["utilisation"] > rows["utilisation"] + 0.05
    again = flatten(mesh, FlattenOptions(relax="none", layout="nest"))
    assert again.uv.tobytes() == nested.uv.tobytes()  # the same bits, run after run
    assert all(p.placement.sheet == 0 for p in nested.patches)


def test_flatten_nest_with_grain_turns_only_by_half_turns(three_mesh):
    r = flatten(three_mesh, FlattenOptions(relax="none", layout_gap=0.1, layout="nest",
                                           grain=(1.0, 0.0, 0.0)))
    for p in r.patches:  # each pattern was turned to the grain: only 0 or 180 degrees more
        assert abs(np.sin(p.placement.angle)) < 1e-9


def test_pieces_are_nested_on_sheets():
    mesh = Mesh.from_arrays(*shapes.saddle(n=12, curvature=0.8))
    r = flatten(mesh, FlattenOptions(max_strain=0.05, max_pieces=8, layout="nest",
                                     sheet_width=3.0, sheet_length=3.0, layout_gap=0.05))
    assert r.cut.pieces >= 2 and r.metrics.limit_met
    s = stock(r)
    assert s["layout"] == "nest" and s["length"] == pytest.approx(3.0 * s["sheets"])
    uv = r.planar_uv
    polys = [Polygon(uv[p.loops[0]]) for p in r.patches]
    for p, poly in zip(r.patches, polys, strict=True):
        lo = p.placement.sheet * (3.0 + 0.05)
        x0, y0, x1, y1 = poly.bounds
        assert x0 >= -1e-9 and x1 <= 3.0 + 1e-9 and lo - 1e-9 <= y0 and y1 <= lo + 3.0 + 1e-9
    for i in range(len(polys)):
        for j in range(i):
            assert polys[i].distance(polys[j]) >= 0.05 * (1 - 1e-9)
