"""Every export read back by an independent reader: ezdxf, xml.etree, Pillow.

Geometry is checked against the planar mesh's own boundary (``result.uv`` along
``result.mesh.boundary_loop``), recomputed here with plain numpy, and against analytic
truth on a flat rectangle (which the virtual boundary map with mean value weights
reproduces exactly, so its outline is a 50 x 30 rectangle up to a rigid motion).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import io
import json
import subprocess
import sys
import xml.etree.ElementTree as ET

import ezdxf
import numpy as np
import pytest
from PIL import Image
from scipy.spatial import cKDTree

from flatten_core import FlattenOptions, Mesh, errors, flatten
from flatten_core.cli import build_parser, export_options_from_args, main
from flatten_core.export import formats, picture
from flatten_core.export.dxf import write_dxf
from flatten_core.export.options import ExportOptions
from flatten_core.export.pattern import edge_trails, seam_outline
from flatten_core.export.svg import write_svg
from flatten_core.mesh.io import load_mesh
from flatten_core.metrics import measure
from tests.conftest import DATA, ROOT, shared_mesh

SVG = "{http://www.w3.org/2000/svg}"
#: AutoCAD's $INSUNITS codes (DXF reference, HEADER section), written out independently.
AUTOCAD_INSUNITS = {"unitless": 0, "in": 1, "ft": 2, "mm": 4, "cm": 5, "m": 6}
#: Millimetres per unit, by definition.
MM = {"unitless": 1.0, "mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4, "ft": 304.8}

RECT_W, RECT_H = 50.0, 30.0


def _shoelace(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _length(p: np.ndarray) -> float:
    return float(np.sum(np.hypot(*(np.roll(p, -1, axis=0) - p).T)))


def _grid(nx: int, ny: int, w: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    x, y = np.meshgrid(np.linspace(0, w, nx), np.linspace(0, h, ny))
    v = np.c_[x.ravel(), y.ravel(), np.zeros(nx * ny)]
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    return v, np.r_[np.c_[a, b, c], np.c_[a, c, d]]


@pytest.fixture(scope="module")
def rectangle():
    """A flat 50 x 30 grid, flattened exactly (E_S ~ 1e-16)."""
    v, f = _grid(6, 5, RECT_W, RECT_H)
    return flatten(Mesh.from_arrays(v, f),
                   FlattenOptions(method="virtual_boundary", weights="mean_value"))


@pytest.fixture(scope="module")
def nefertiti():
    # the paper's initial map at n_v = 64 (relax="none"): its A'/A spans 0.1..2, which
    # the picture tests below rely on; the default release brings it much closer to 1
    return flatten(load_mesh(DATA / "nefertiti.off"), FlattenOptions(relax="none", n_v=64))


def _outline(result) -> np.ndarray:
    return result.uv[result.mesh.boundary_loop]


def _interior_edge_count(result) -> int:
    # Each face has 3 edges; interior edges are shared by 2 faces, boundary ones by 1.
    return (3 * result.mesh.n_faces - len(result.mesh.boundary_loop)) // 2


def _read_dxf(data: bytes):
    return ezdxf.read(io.StringIO(data.decode("utf-8")))


def _polyline(doc, layer: str) -> np.ndarray:
    found = doc.modelspace().query(f'LWPOLYLINE[layer=="{layer}"]')
    assert len(found) == 1
    assert found[0].closed
    return np.array(found[0].get_points("xy"), dtype=float)


# --- DXF --------------------------------------------------------------------------------

@pytest.mark.parametrize("case", ["nefertiti", "rectangle"])
def test_dxf_outline_matches_planar_boundary(case, request):
    result = request.getfixturevalue(case)
    doc = _read_dxf(write_dxf(result))
    pts = _polyline(doc, "OUTLINE")
    expected = _outline(result)
    np.testing.assert_allclose(pts, expected, rtol=0, atol=1e-12)
    assert _length(pts) == pytest.approx(_length(expected), rel=1e-12)
    assert _shoelace(pts) == pytest.approx(_shoelace(expected), rel=1e-12)
    assert _shoelace(pts) > 0  # anticlockwise: the pattern is not mirrored


def test_dxf_rectangle_at_true_scale(rectangle):
    pts = _polyline(_read_dxf(write_dxf(rectangle)), "OUTLINE")
    assert _length(pts) == pytest.approx(2 * (RECT_W + RECT_H), rel=1e-9)
    assert _shoelace(pts) == pytest.approx(RECT_W * RECT_H, rel=1e-9)


@pytest.mark.parametrize("units", sorted(AUTOCAD_INSUNITS))
def test_dxf_insunits_from_units(rectangle, units):
    doc = _read_dxf(write_dxf(rectangle, ExportOptions(units=units)))
    assert doc.header["$INSUNITS"] == AUTOCAD_INSUNITS[units]


def _segments(paths: list[np.ndarray]) -> np.ndarray:
    """(k, 2, 2) the straight pieces of open polylines ``paths[i] (p_i, 2)``."""
    return np.concatenate([np.stack([p[:-1], p[1:]], axis=1) for p in paths])


def _drawn_edges(segments: np.ndarray, uv: np.ndarray, atol: float) -> np.ndarray:
    """(k, 2) sorted vertex pairs of drawn segments, each end snapped to its uv vertex."""
    dist, idx = cKDTree(uv).query(segments.reshape(-1, 2))
    assert dist.max() <= atol  # every drawn end is a planar vertex
    pairs = np.sort(idx.reshape(-1, 2), axis=1)
    return pairs[np.lexsort(pairs.T[::-1])]


def _interior_edges(result) -> np.ndarray:
    table = result.mesh.edge_table
    inner = table.edges[table.face_count == 2]  # rows sorted ascending
    return inner[np.lexsort(inner.T[::-1])]


def test_dxf_internal_edges_on_own_layer(nefertiti):
    plain = _read_dxf(write_dxf(nefertiti))
    assert len(plain.modelspace().query('*[layer=="INTERNAL_EDGES"]')) == 0
    doc = _read_dxf(write_dxf(nefertiti, ExportOptions(internal_edges=True)))
    polylines = doc.modelspace().query('LWPOLYLINE[layer=="INTERNAL_EDGES"]')
    assert all(not p.closed for p in polylines)
    drawn = _segments([np.array(p.get_points("xy")) for p in polylines])
    # Every interior edge is drawn, exactly once (a cutter scores each line once).
    assert len(drawn) == _interior_edge_count(nefertiti)
    np.testing.assert_array_equal(_drawn_edges(drawn, nefertiti.uv, atol=1e-12),
                                  _interior_edges(nefertiti))
    assert "INTERNAL_EDGES" in doc.layers


def test_dxf_seam_allowance_offsets_rectangle(rectangle):
    d = 2.0
    doc = _read_dxf(write_dxf(rectangle, ExportOptions(seam_allowance=d)))
    seam = _polyline(doc, "SEAM_ALLOWANCE")
    # Mitred corners: a W x H rectangle grows into a (W + 2d) x (H + 2d) rectangle.
    assert _shoelace(seam) == pytest.approx((RECT_W + 2 * d) * (RECT_H + 2 * d), rel=1e-9)
    assert _length(seam) == pytest.approx(2 * (RECT_W + RECT_H + 4 * d), rel=1e-9)
    assert len(doc.modelspace().query('LWPOLYLINE[layer=="OUTLINE"]')) == 1


def _point_segment_distance(points: np.ndarray, ring: np.ndarray) -> np.ndarray:
    a, b = ring, np.roll(ring, -1, axis=0)
    ab = b - a
    t = np.clip(((points[:, None, :] - a) * ab).sum(-1) / (ab * ab).sum(-1), 0, 1)
    closest = a + t[..., None] * ab
    return np.linalg.norm(points[:, None, :] - closest, axis=-1).min(axis=1)


def test_dxf_seam_allowance_keeps_its_distance(nefertiti):
    d = 0.15
    seam = _polyline(_read_dxf(write_dxf(nefertiti, ExportOptions(seam_allowance=d))),
                     "SEAM_ALLOWANCE")
    outline = _outline(nefertiti)
    # No seam vertex is closer than d to the outline (mitres may reach 2 d out) ...
    dist = _point_segment_distance(seam, outline)
    assert dist.min() >= d * (1 - 1e-9)
    assert dist.max() <= 2 * d * (1 + 1e-9)
    # ... and it encloses at least the outline's area plus a band of width d along it.
    assert _shoelace(seam) >= _shoelace(outline) + 0.9 * d * _length(outline)


def _check_trails(edges: np.ndarray, trails: list[np.ndarray]) -> None:
    """Trails are walks that together use every edge exactly once."""
    if len(edges) == 0:
        assert trails == []
        return
    steps = np.concatenate([np.c_[t[:-1], t[1:]] for t in trails])
    assert all(len(t) >= 2 for t in trails)
    np.testing.assert_array_equal(np.unique(np.sort(steps, axis=1), axis=0),
                                  np.unique(np.sort(edges, axis=1), axis=0))
    assert len(steps) == len(edges)


@pytest.mark.parametrize("case", ["triangle", "star", "path", "two_cycles", "empty"])
def test_edge_trails_small_graphs(case):
    edges = {
        "triangle": [[0, 1], [1, 2], [2, 0]],            # one closed walk
        "star": [[0, 1], [0, 2], [0, 3], [0, 4]],        # 4 odd leaves: 2 trails
        "path": [[3, 2], [1, 2], [0, 1]],
        "two_cycles": [[0, 1], [1, 2], [2, 0], [5, 6], [6, 7], [7, 5]],
        "empty": np.zeros((0, 2), dtype=int),
    }[case]
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    trails = edge_trails(edges)
    _check_trails(edges, trails)
    expected = {"triangle": 1, "star": 2, "path": 1, "two_cycles": 2, "empty": 0}[case]
    assert len(trails) == expected
    if case == "triangle":
        assert trails[0][0] == trails[0][-1]  # a closed walk comes back to its start


def test_edge_trails_cover_mesh_edges(nefertiti):
    edges = nefertiti.mesh.edges
    trails = edge_trails(edges)
    _check_trails(edges, trails)
    # Trails stop only at odd-degree vertices, so there are at least odd / 2 of them.
    degree = np.bincount(edges.ravel())
    assert len(trails) >= np.count_nonzero(degree % 2) // 2
    assert len(trails) < len(edges) / 4


def test_seam_outline_of_clockwise_and_folded_outlines():
    clockwise = np.array([[0, 0], [0, 1], [1, 1], [1, 0]], dtype=float)
    seam = seam_outline(clockwise, 0.1)
    assert _shoelace(seam) == pytest.approx(1.2 ** 2)  # anticlockwise, mitred square
    np.testing.assert_allclose(seam.min(axis=0), [-0.1, -0.1])
    # A bow tie (a folded boundary) is split into its two lobes and offset as one piece.
    bow_tie = np.array([[0, 0], [2, 2], [2, 0], [0, 2]], dtype=float)
    seam = seam_outline(bow_tie, 0.1)
    assert _shoelace(seam) > 2.0  # both lobes (area 1 each) plus the band
    assert _point_segment_distance(seam, bow_tie).min() >= 0.1 * (1 - 1e-9)


def test_dxf_label_carries_metrics(nefertiti):
    doc = _read_dxf(write_dxf(nefertiti, ExportOptions(units="mm")))
    texts = doc.modelspace().query('MTEXT[layer=="LABEL"]')
    assert len(texts) == 1
    text = texts[0].plain_text()
    m = nefertiti.metrics
    assert f"E_S {m.area_error:.4f}" in text
    assert f"E_C {m.shape_error:.4f}" in text
    assert f"flipped faces {m.flipped_faces}" in text
    assert "mm" in text
    none = _read_dxf(write_dxf(nefertiti, ExportOptions(label=False)))
    assert len(none.modelspace().query("MTEXT")) == 0


def test_dxf_and_svg_of_a_real_scan_match_its_boundary():
    result = flatten(load_mesh(shared_mesh("mountain.obj")))  # 50k faces, 636 on the rim
    expected = _outline(result)
    pts = _polyline(_read_dxf(write_dxf(result, ExportOptions(units="mm"))), "OUTLINE")
    assert len(pts) == len(result.mesh.boundary_loop) == 636
    assert _length(pts) == pytest.approx(_length(expected), rel=1e-12)
    assert _shoelace(pts) == pytest.approx(_shoelace(expected), rel=1e-12)
    svg_pts = _svg_polygon(_svg(write_svg(result, ExportOptions(units="mm"))), "OUTLINE")
    np.testing.assert_allclose(np.c_[svg_pts[:, 0], -svg_pts[:, 1]], expected,
                               rtol=1e-8, atol=1e-7)


# --- SVG --------------------------------------------------------------------------------

def _svg(data: bytes) -> ET.Element:
    root = ET.fromstring(data)
    assert root.tag == f"{SVG}svg"
    return root


def _svg_polygon(root: ET.Element, layer: str) -> np.ndarray:
    group = root.find(f"{SVG}g[@id='{layer}']")
    assert group is not None, layer
    polygons = group.findall(f"{SVG}polygon")
    assert len(polygons) == 1
    return np.array([[float(c) for c in pair.split(",")]
                     for pair in polygons[0].get("points").split()])


@pytest.mark.parametrize("units", ["mm", "cm", "in", "unitless"])
def test_svg_outline_matches_planar_boundary(nefertiti, units):
    root = _svg(write_svg(nefertiti, ExportOptions(units=units)))
    pts = _svg_polygon(root, "OUTLINE")
    # Back to input units: divide by mm per unit, undo SVG's downward y.
    back = np.c_[pts[:, 0], -pts[:, 1]] / MM[units]
    np.testing.assert_allclose(back, _outline(nefertiti), rtol=1e-8, atol=1e-9)


def test_svg_prints_at_one_to_one(rectangle):
    root = _svg(write_svg(rectangle, ExportOptions(units="cm")))
    width, height = root.get("width"), root.get("height")
    assert width.endswith("mm") and height.endswith("mm")
    _, _, vw, vh = map(float, root.get("viewBox").split())
    # One user unit per millimetre: the viewBox spans as many units as the page has mm.
    assert float(width[:-2]) == pytest.approx(vw)
    assert float(height[:-2]) == pytest.approx(vh)
    pts = _svg_polygon(root, "OUTLINE")
    assert _length(pts) == pytest.approx(10 * 2 * (RECT_W + RECT_H), rel=1e-8)  # cm -> mm
    # Drawn anticlockwise in u, v; with y down that is a negative shoelace: not mirrored.
    assert _shoelace(pts) == pytest.approx(-100 * RECT_W * RECT_H, rel=1e-8)
    # The whole pattern is inside the viewBox.
    x0, y0 = map(float, root.get("viewBox").split()[:2])
    assert pts[:, 0].min() > x0 and pts[:, 0].max() < x0 + vw
    assert pts[:, 1].min() > y0 and pts[:, 1].max() < y0 + vh


def test_svg_layers_follow_options(nefertiti, rectangle):
    root = _svg(write_svg(nefertiti, ExportOptions(units="mm", internal_edges=True,
                                                   seam_allowance=0.1)))
    ids = [g.get("id") for g in root.findall(f"{SVG}g")]
    assert ids == ["INTERNAL_EDGES", "OUTLINE", "SEAM_ALLOWANCE", "LABEL"]
    path = root.find(f"{SVG}g[@id='INTERNAL_EDGES']/{SVG}path").get("d")
    # "M x,y x,y ..." per polyline (implicit lineto), millimetres with y down.
    paths = [np.array([[float(c) for c in pair.split(",")] for pair in run.split()])
             for run in path.split("M")[1:]]
    drawn = _segments([np.c_[p[:, 0], -p[:, 1]] for p in paths])  # units are mm
    np.testing.assert_array_equal(_drawn_edges(drawn, nefertiti.uv, atol=1e-6),
                                  _interior_edges(nefertiti))
    label = "".join(root.find(f"{SVG}g[@id='LABEL']").itertext())
    assert f"E_S {nefertiti.metrics.area_error:.4f}" in label
    bare = _svg(write_svg(nefertiti, ExportOptions(label=False)))
    assert [g.get("id") for g in bare.findall(f"{SVG}g")] == ["OUTLINE"]
    d = 3.0
    seam = _svg_polygon(_svg(write_svg(rectangle, ExportOptions(units="mm", seam_allowance=d))),
                        "SEAM_ALLOWANCE")
    assert abs(_shoelace(seam)) == pytest.approx((RECT_W + 2 * d) * (RECT_H + 2 * d), rel=1e-8)


# --- distortion picture ---------------------------------------------------------------

@pytest.mark.parametrize("size", [(640, 480), (1001, 333), (200, 900)])
def test_picture_png_has_requested_size(nefertiti, size):
    width, height = size
    data = picture.write_picture(nefertiti, ExportOptions(image_width=width,
                                                          image_height=height))
    image = Image.open(io.BytesIO(data))
    assert image.format == "PNG"
    assert image.size == (width, height)
    pixels = np.asarray(image.convert("RGB"), dtype=int)
    # Red (stretched) and blue (shrunk) faces both show: nefertiti's A'/A spans 0.1..2.
    reddish = (pixels[..., 0] > pixels[..., 2] + 60).sum()
    bluish = (pixels[..., 2] > pixels[..., 0] + 60).sum()
    assert reddish > 0.005 * width * height and bluish > 0.005 * width * height


def test_picture_png_with_3d_patch(nefertiti):
    opts = ExportOptions(image_width=900, image_height=500, show_3d=True,
                         colour_by="edge_strain")
    image = Image.open(io.BytesIO(picture.write_picture(nefertiti, opts)))
    assert image.size == (900, 500)
    fig = picture.distortion_figure(nefertiti, opts)
    assert sum(ax.name == "3d" for ax in fig.axes) == 1


def test_picture_outlines_flipped_faces(rectangle):
    uv = rectangle.uv.copy()
    inner = np.setdiff1d(np.arange(len(uv)), rectangle.mesh.boundary_loop)[0]
    uv[inner] += (4 * RECT_W, 0.0)  # dragged far past the boundary: its fan folds over
    metrics = measure(rectangle.mesh.vertices, rectangle.mesh.faces, uv, rectangle.mesh.edges)
    assert metrics.flipped_faces > 0
    folded = dataclasses.replace(rectangle, uv=uv, metrics=metrics)
    fig = picture.distortion_figure(folded, ExportOptions(image_width=400, image_height=300))
    legend = fig.axes[0].get_legend()
    assert [t.get_text() for t in legend.get_texts()] == \
        [f"flipped faces ({metrics.flipped_faces})"]
    assert f"flipped {metrics.flipped_faces}" in fig.get_suptitle()
    assert picture.distortion_figure(rectangle).axes[0].get_legend() is None


def test_picture_svg_parses(nefertiti):
    root = _svg(picture.write_picture(nefertiti, ExportOptions(image_width=800,
                                                               image_height=600),
                                      image_format="svg"))
    # matplotlib writes SVG sizes in points: pixels / 100 dpi * 72.
    assert float(root.get("width").removesuffix("pt")) == pytest.approx(800 * 0.72)
    assert float(root.get("height").removesuffix("pt")) == pytest.approx(600 * 0.72)


def test_face_values_area_ratio_is_planar_over_3d_area(nefertiti):
    v, f, uv = nefertiti.mesh.vertices, nefertiti.mesh.faces, nefertiti.uv

    q = v[f]
    area3 = 0.5 * np.linalg.norm(np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]), axis=1)
    a, b = uv[f[:, 1]] - uv[f[:, 0]], uv[f[:, 2]] - uv[f[:, 0]]
    area2 = 0.5 * np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    np.testing.assert_allclose(picture.face_values(nefertiti, "area_ratio"), area2 / area3,
                               rtol=1e-10)


def test_face_values_edge_strain_is_most_strained_edge(nefertiti):
    v, f, uv = nefertiti.mesh.vertices, nefertiti.mesh.faces, nefertiti.uv
    nxt = np.roll(f, -1, axis=1)
    l3 = np.linalg.norm(v[f] - v[nxt], axis=-1)
    l2 = np.linalg.norm(uv[f] - uv[nxt], axis=-1)
    strain = (l2 - l3) / l3
    expected = strain[np.arange(len(f)), np.abs(strain).argmax(axis=1)]
    np.testing.assert_allclose(picture.face_values(nefertiti, "edge_strain"), expected,
                               rtol=1e-10, atol=1e-14)


def test_colour_norm_symmetric_about_exact(nefertiti, rectangle):
    ratio = picture.face_values(nefertiti, "area_ratio")
    norm, extend = picture.colour_norm(ratio, "area_ratio")
    assert norm.vmin * norm.vmax == pytest.approx(1.0)  # log-symmetric about 1
    assert norm.vmin < 1 < norm.vmax
    assert extend in ("min", "max", "both")  # 99 % limits: the extreme faces lie outside
    strain_norm, _ = picture.colour_norm(picture.face_values(nefertiti, "edge_strain"),
                                         "edge_strain")
    assert strain_norm.vmin == pytest.approx(-strain_norm.vmax)
    # An exact map is white: the limits fall back to +-1 %, and nothing sticks out.
    exact, exact_extend = picture.colour_norm(picture.face_values(rectangle, "area_ratio"),
                                              "area_ratio")
    assert exact.vmax == pytest.approx(1.01) and exact_extend == "neither"


def test_patch_on_table_is_rigid_and_faces_up(nefertiti):
    v, f = nefertiti.mesh.vertices, nefertiti.mesh.faces
    turned = picture.patch_on_table(v, f)
    pairs = nefertiti.mesh.edges
    np.testing.assert_allclose(np.linalg.norm(turned[pairs[:, 0]] - turned[pairs[:, 1]], axis=1),
                               np.linalg.norm(v[pairs[:, 0]] - v[pairs[:, 1]], axis=1),
                               rtol=1e-10)
    q = turned[f]
    normal = np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]).sum(axis=0)
    assert normal[2] > 0 and np.allclose(normal[:2], 0, atol=1e-9 * np.abs(normal).max())


# --- options and the format table -----------------------------------------------------

@pytest.mark.parametrize("bad", [
    {"units": "furlong"}, {"seam_allowance": -1.0}, {"seam_allowance": float("nan")},
    {"seam_allowance": True}, {"colour_by": "angle"}, {"image_width": 199},
    {"image_height": 100000}, {"image_width": 640.0}, {"label": "yes"}, {"show_3d": 1},
    {"internal_edges": None},
])
def test_export_options_reject_bad_values(bad):
    with pytest.raises(errors.InvalidOption) as info:
        ExportOptions(**bad)
    assert info.value.details["option"] == next(iter(bad))


def test_write_unknown_format_is_unsupported(nefertiti):
    with pytest.raises(errors.UnsupportedFormat):
        formats.write(nefertiti, "step")


def test_write_json_round_trips(nefertiti):
    doc = json.loads(formats.write(nefertiti, "json"))
    np.testing.assert_array_equal(np.array(doc["uv"]), nefertiti.uv)
    assert doc["metrics"]["area_error"] == nefertiti.metrics.area_error


def test_write_glb_delegates_or_says_unavailable(nefertiti):
    # flatten_core.export.gltf is the service engineer's module (issue 4).
    if importlib.util.find_spec("flatten_core.export.gltf") is None:
        with pytest.raises(errors.UnsupportedFormat, match="not available"):
            formats.write(nefertiti, "glb")
    else:
        assert formats.write(nefertiti, "glb")[:4] == b"glTF"


def test_media_types_cover_every_format():
    assert set(formats.MEDIA_TYPES) == set(formats.FORMATS) == set(formats.EXTENSIONS)
    assert formats.MEDIA_TYPES["svg"] == "image/svg+xml"
    assert formats.MEDIA_TYPES["png"] == "image/png"


# --- the CLI front of the formats -------------------------------------------------------
# (here rather than in test_cli.py: these test the export options' CLI names)

def test_cli_export_options_share_names_and_defaults():
    parser = build_parser()
    args = parser.parse_args(["x.off"])
    assert export_options_from_args(args) == ExportOptions()
    dests = {a.dest for a in parser._actions}
    assert set(ExportOptions.field_names()) <= dests
    args = parser.parse_args(["x.off", "--units", "cm", "--seam-allowance", "1.5",
                              "--internal-edges", "--no-label", "--colour-by",
                              "edge_strain", "--image-width", "320", "--image-height",
                              "200", "--show-3d"])
    assert export_options_from_args(args) == ExportOptions(
        units="cm", seam_allowance=1.5, internal_edges=True, label=False,
        colour_by="edge_strain", image_width=320, image_height=200, show_3d=True)


def test_cli_format_dxf_writes_readable_file(tmp_path, capsys):
    out = tmp_path / "pattern.dxf"
    assert main([str(DATA / "nefertiti.off"), "--format", "dxf", "--units", "mm",
                 "--relax-time-limit", "none", "-o", str(out)]) == 0
    doc = ezdxf.readfile(out)
    assert doc.header["$INSUNITS"] == 4
    result = flatten(load_mesh(DATA / "nefertiti.off"),
                     FlattenOptions(relax_time_limit="none"))
    assert _shoelace(_polyline(doc, "OUTLINE")) == pytest.approx(_shoelace(_outline(result)))
    assert "wrote" in capsys.readouterr().out


def test_cli_format_png_to_stdout(capsysbinary):
    assert main([str(DATA / "nefertiti.off"), "--format", "png", "--image-width", "320",
                 "--image-height", "240", "-o", "-"]) == 0
    image = Image.open(io.BytesIO(capsysbinary.readouterr().out))
    assert image.size == (320, 240)


def test_cli_non_json_format_needs_output(capsys):
    with pytest.raises(SystemExit) as info:
        main([str(DATA / "nefertiti.off"), "--format", "svg"])
    assert info.value.code == 2
    assert "-o" in capsys.readouterr().err


def test_cli_bad_export_option_exits_2(tmp_path, capsys):
    assert main([str(DATA / "nefertiti.off"), "--format", "png", "--image-width", "50",
                 "-o", str(tmp_path / "x.png")]) == 2
    assert "[invalid_option]" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


# --- docs and imports -------------------------------------------------------------------

EXPORT_MODULES = ["flatten_core.export.options", "flatten_core.export.pattern",
                  "flatten_core.export.dxf", "flatten_core.export.svg",
                  "flatten_core.export.picture", "flatten_core.export.formats"]


def _export_callables():
    import inspect

    for name in EXPORT_MODULES:
        mod = importlib.import_module(name)
        for attr in mod.__all__:
            obj = getattr(mod, attr)
            if inspect.isfunction(obj):
                yield f"{name}.{attr}", obj
            elif inspect.isclass(obj):
                for meth_name, meth in vars(obj).items():
                    if isinstance(meth, classmethod):
                        meth = meth.__func__
                    if inspect.isfunction(meth) and not meth_name.startswith("_"):
                        yield f"{name}.{attr}.{meth_name}", meth


@pytest.mark.parametrize("qualname", sorted(dict(_export_callables())))
def test_export_docstrings_match_signatures(qualname):
    import inspect

    from tests.test_docs import _documented

    fn = dict(_export_callables())[qualname]
    doc = inspect.getdoc(fn)
    assert doc, f"{qualname} has no docstring"
    documented = _documented(doc)
    if documented is not None:
        actual = [p for p in inspect.signature(fn).parameters if p not in ("self", "cls")]
        assert documented == actual, f"{qualname}: documented {documented}, got {actual}"


def test_cli_import_does_not_load_export_libraries():
    # flatten_core and its CLI stay usable without the export extra: the writers and
    # their libraries are imported only when a format needs them.
    code = ("import sys, flatten_core.cli, flatten_core.export.formats; "
            "print(sorted(m for m in ('ezdxf', 'shapely', 'matplotlib') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT).stdout
    assert out.strip() == "[]"


def test_cli_unwritable_output_exits_2(tmp_path, capsys):
    target = tmp_path / "missing" / "pattern.svg"
    assert main([str(DATA / "nefertiti.off"), "--format", "svg", "-o", str(target)]) == 2
    assert "cannot write" in capsys.readouterr().err
