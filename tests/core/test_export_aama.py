"""format=dxf-aama: one block per piece on the ASTM D6673 layers, read back with ezdxf."""

from __future__ import annotations

import io
from types import SimpleNamespace

import ezdxf
import numpy as np
import pytest
from shapely.geometry import Point, Polygon

from flatten_core import FlattenOptions, Mesh, flatten, shapes
from flatten_core.export.aama import notch_lines, piece_name, turn_points
from flatten_core.export.formats import EXTENSIONS, MEDIA_TYPES, write
from flatten_core.export.options import ExportOptions
from flatten_core.export.pattern import pattern_of
from tests.meshgen import plate_with_holes


@pytest.fixture(scope="module")
def three():
    """A sphere cap, a saddle and a plate with a hole, with a grain along x."""
    parts = [shapes.sphere_cap(n=10), shapes.saddle(n=9),
             plate_with_holes(10, 10, ((0.5, 0.5, 0.2),), size=(2.0, 2.0))]
    vertices, faces, n = [], [], 0
    for k, (v, f) in enumerate(parts):
        vertices.append(v + [6.0 * k, 0.0, 0.0])
        faces.append(f + n)
        n += len(v)
    mesh = Mesh.from_arrays(np.vstack(vertices), np.vstack(faces))
    return flatten(mesh, FlattenOptions(relax="none", layout_gap=0.2, grain=(1.0, 0.0, 0.0)))


def _read(result, **export):
    data = write(result, "dxf-aama", ExportOptions(**export))
    return ezdxf.read(io.StringIO(data.decode("utf-8")))


def _blocks(doc):
    """{name: (insert point (2,), entities by layer)} of the model space's inserts."""
    out = {}
    for ref in doc.modelspace().query("INSERT"):
        at = np.array(tuple(ref.dxf.insert))[:2]
        by_layer: dict[str, list] = {}
        for e in doc.blocks[ref.dxf.name]:
            by_layer.setdefault(e.dxf.layer, []).append(e)
        out[ref.dxf.name] = (at, by_layer)
    return out


def _points(polyline, at):
    return np.array([tuple(v.dxf.location)[:2] for v in polyline.vertices]) + at


def _same_ring(a, b):
    """Two closed polygons equal up to where they start (the writer keeps the start)."""
    return a.shape == b.shape and np.allclose(a, b, rtol=0, atol=1e-9 * np.abs(b).max())


def test_aama_one_block_per_piece_on_the_standard_layers(three):
    allowance = 0.05
    doc = _read(three, units="mm", seam_allowance=allowance)
    assert doc.dxfversion == "AC1015"
    assert doc.header["$INSUNITS"] == 4 and doc.header["$MEASUREMENT"] == 1
    pattern = pattern_of(three, ExportOptions(units="mm", seam_allowance=allowance))
    blocks = _blocks(doc)
    assert sorted(blocks) == ["A", "B", "C"]
    for piece in pattern.pieces:
        at, layers = blocks[piece_name(piece.number)]
        # 1: the cut line (the seam allowance's outline); 14: the sew lines as solved
        (boundary,) = [e for e in layers["1"] if e.dxftype() == "POLYLINE"]
        assert boundary.is_closed and _same_ring(_points(boundary, at), piece.seam)
        sew = [_points(e, at) for e in layers["14"]]
        assert len(sew) == 1 + len(piece.holes)
        assert _same_ring(sew[0], piece.outline)
        for got, hole in zip(sew[1:], piece.holes, strict=True):
            assert _same_ring(got, hole)
        # 11: the holes' cut lines
        cutouts = [_points(e, at) for e in layers.get("11", [])]
        assert len(cutouts) == len(piece.hole_seams)
        for got, ring in zip(cutouts, piece.hole_seams, strict=True):
            assert _same_ring(got, ring)
        # 2: every turn point is a vertex of the cut line, where it turns by 30 degrees
        ring = _points(boundary, at)
        corners = np.array([tuple(e.dxf.location)[:2] for e in layers["2"]]) + at
        assert len(corners) == len(turn_points(piece.seam)) >= 1
        assert all(np.min(np.linalg.norm(ring - c, axis=1)) < 1e-9 for c in corners)
        # 7: one grain line, inside the piece, along +u (each pattern turned to the grain,
        # rows keep that turn)
        (grain,) = layers["7"]
        ends = np.array([tuple(grain.dxf.start)[:2], tuple(grain.dxf.end)[:2]]) + at
        assert abs(ends[1, 1] - ends[0, 1]) <= 1e-9 * abs(ends[1, 0] - ends[0, 0])
        poly = Polygon(piece.outline, list(piece.holes))
        assert all(poly.buffer(1e-9).contains(Point(*e)) for e in ends)
        # piece system text on layer 1
        texts = {e.dxf.text for e in layers["1"] if e.dxftype() == "TEXT"}
        assert texts == {f"Piece Name: {piece_name(piece.number)}", "Size: BASE",
                         "Quantity: 1"}
        assert {e.dxf.text for e in layers["15"]} == set(piece.tag[1:])
    assert len(blocks["C"][1]["11"]) == 1  # the plate's hole is cut
    style = {e.dxf.text for e in doc.modelspace().query("TEXT") if e.dxf.layer == "1"}
    assert {"Style Name: flatten-service", "Sample Size: BASE", "Units: METRIC"} <= style


def test_aama_without_allowance_cuts_the_outline_and_says_inches():
    result = flatten(Mesh.from_arrays(*plate_with_holes(8, 8, ((0.5, 0.5, 0.2),))),
                     FlattenOptions(relax="none"))
    doc = _read(result, units="in", internal_edges=True)
    assert doc.header["$INSUNITS"] == 1 and doc.header["$MEASUREMENT"] == 0
    ((at, layers),) = _blocks(doc).values()
    uv = result.planar_uv
    (boundary,) = [e for e in layers["1"] if e.dxftype() == "POLYLINE"]
    assert _same_ring(_points(boundary, at), uv[result.loops[0]])
    (hole,) = layers["11"]
    assert _same_ring(_points(hole, at), uv[result.loops[1]])
    assert "14" not in layers  # no allowance: the cut line is the sew line
    # 8: the interior edges, each drawn once
    drawn = sum(len(e.vertices) - 1 for e in layers["8"])
    table = result.planar_mesh.edge_table
    assert drawn == int(np.count_nonzero(table.face_count == 2))
    style = {e.dxf.text for e in doc.modelspace().query("TEXT")}
    assert "Units: ENGLISH" in style


def test_aama_format_in_the_table():
    assert EXTENSIONS["dxf-aama"] == ".dxf" and MEDIA_TYPES["dxf-aama"] == "image/vnd.dxf"


def test_notch_lines_start_on_the_cut_line_and_go_inward():
    notch = SimpleNamespace(piece=2, point=np.array([1.0, 0.0]),
                            direction=np.array([0.0, 1.0]))
    ((piece, slit),) = notch_lines([notch], 0.2, 10.0)
    assert piece == 2
    np.testing.assert_allclose(slit, [[1.0, -0.2], [1.0, -0.1]])
    ((_, bare),) = notch_lines([notch], 0.0, 10.0)
    np.testing.assert_allclose(bare, [[1.0, 0.0], [1.0, 0.1]])


@pytest.mark.parametrize("number, name", [(None, "A"), (1, "A"), (26, "Z"), (27, "AA"),
                                          (53, "BA")])
def test_piece_name_letters(number, name):
    assert piece_name(number) == name
