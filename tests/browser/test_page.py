"""The page at ``/`` in a real browser: a mesh in, the API's answer shown, the downloads
readable; errors shown and recovered from; the API key asked for; Swagger's "Try it out"."""

from __future__ import annotations

import io
import json
import re

import ezdxf
import numpy as np
import pytest
import trimesh

from flatten_core import shapes
from flatten_core.mesh.io import read_arrays
from flatten_core.metrics import face_area_ratio
from tests.browser.conftest import non_background, open_page, saturated, start_service
from tests.conftest import DATA
from tests.meshgen import grid_patch, plate_with_holes

pytestmark = pytest.mark.timeout(300)  # several waits of up to ACTION_TIMEOUT_MS each

NEFERTITI = DATA / "nefertiti.off"
#: Fast options for the tests (the page's defaults come from GET /v1/methods).
#: A quick release with no time limit: the page's run and the API's give the same map.
FAST = {"relax": "spring", "relax_time_limit": "none"}
WAIT_MS = 60_000


def choose(page, options: dict[str, str]) -> None:
    """Set options in the page's form (each one's control is #opt-<name>)."""
    for name, value in options.items():
        control = page.locator(f"#opt-{name}")
        if control.evaluate("e => e.tagName") == "SELECT":
            control.select_option(value)
        else:
            control.fill(value)


def run(page) -> None:
    """Click Flatten and wait until the job has ended (metrics or the error box)."""
    page.get_by_test_id("run").click()
    page.wait_for_function(
        "() => !document.querySelector('#results').hidden || "
        "!document.querySelector('[data-testid=error]').hidden", timeout=WAIT_MS)


def drawn(page, testid: str, faces: int) -> None:
    """Wait until a view's last frame drew ``faces`` triangles."""
    page.wait_for_function(
        f"() => document.querySelector('[data-testid={testid}]').dataset.drawn === '{faces}'",
        timeout=WAIT_MS)


def flatten_on_page(page, path, options: dict[str, str], faces: int) -> None:
    """Open the page, set ``options``, flatten the mesh file ``path`` and wait until the
    pattern view drew its ``faces`` triangles, with no error shown."""
    page.goto("/")
    page.locator(f"#opt-{next(iter(options))}").wait_for()
    choose(page, options)
    page.get_by_test_id("mesh-file").set_input_files(path)
    run(page)
    assert page.get_by_test_id("error").is_hidden()
    drawn(page, "view-pattern", faces)


def api_flatten(service, path, **form) -> dict:
    with open(path, "rb") as fh:
        r = service.client.post("/v1/flatten/file", files={"file": (path.name, fh)}, data=form)
    return r.json()


def face_strain(vertices, uv, faces) -> np.ndarray:
    """(m,) signed strain of each face's most strained edge (the picture's colouring)."""
    p3, p2 = vertices[faces], uv[faces]
    l3 = np.linalg.norm(np.roll(p3, -1, axis=1) - p3, axis=2)
    l2 = np.linalg.norm(np.roll(p2, -1, axis=1) - p2, axis=2)
    s = (l2 - l3) / l3
    return s[np.arange(len(s)), np.abs(s).argmax(axis=1)]


def test_page_shows_the_apis_answer_and_downloads_it(page, service):
    want = api_flatten(service, NEFERTITI, **FAST)
    page.goto("/")
    choose(page, FAST)
    page.get_by_test_id("mesh-file").set_input_files(NEFERTITI)
    drawn(page, "view-3d", 562)  # the surface shows before any run
    run(page)
    assert page.get_by_test_id("error").is_hidden()

    for name, value in want["metrics"].items():
        if value is None:  # max_strain and limit_met without a strain limit: no row
            assert page.get_by_test_id(f"metric-{name}").count() == 0, name
            continue
        cell = page.get_by_test_id(f"metric-{name}")
        assert float(cell.get_attribute("data-value")) == pytest.approx(value, rel=1e-12), name
        assert float(cell.inner_text()) == pytest.approx(value, rel=1e-3), name
    for name in ("area_error", "shape_error", "flipped_faces"):
        assert page.get_by_test_id(f"metric-{name}").is_visible()
    vertices, faces = read_arrays(NEFERTITI.read_bytes(), "off")
    uv = np.array(want["uv"])
    area3 = float(trimesh.triangles.area(vertices[faces]).sum())
    assert float(page.get_by_test_id("metric-area_3d").get_attribute("data-value")) \
        == pytest.approx(area3, rel=1e-5)

    drawn(page, "view-3d", 562)
    drawn(page, "view-pattern", 562)
    for testid in ("view-3d", "view-pattern"):
        shot = page.get_by_test_id(testid).screenshot()
        assert non_background(shot) > 0.05, testid
        assert saturated(shot) > 20, testid  # coloured by A'/A, not plain grey

    # Hovering a face of the pattern reads its A'/A and strain, as measured from the API's uv.
    box = page.get_by_test_id("view-pattern").bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.wait_for_function("() => /^face \\d+/.test(document.querySelector('#hover').textContent)")
    text = page.locator("#hover").inner_text()
    face, ratio, strain = re.match(r"face (\d+): A'/A ([\d.e+-]+), strain ([\d.e+-]+)",
                                   text).groups()
    f = int(face)
    assert float(ratio) == pytest.approx(face_area_ratio(vertices, faces, uv)[f], rel=2e-3)
    assert float(strain) == pytest.approx(face_strain(vertices, uv, faces)[f], rel=1e-2, abs=1e-4)

    # Downloads, named after the input file.
    files = {}
    for fmt in ("dxf", "svg", "png", "glb", "json"):
        with page.expect_download() as info:
            page.get_by_test_id(f"download-{fmt}").click()
        download = info.value
        assert download.suggested_filename == f"nefertiti.{fmt}"
        files[fmt] = download.path()
    doc = ezdxf.readfile(files["dxf"])
    outline = [e for e in doc.modelspace() if e.dxftype() == "LWPOLYLINE"
               and e.dxf.layer == "OUTLINE"]
    assert len(outline) == 1 and outline[0].closed
    points = np.array(outline[0].get_points("xy"))
    np.testing.assert_allclose(points.min(axis=0), uv.min(axis=0), atol=1e-9)
    np.testing.assert_allclose(points.max(axis=0), uv.max(axis=0), atol=1e-9)
    assert files["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert b"<svg" in files["svg"].read_bytes()[:2000]
    assert files["glb"].read_bytes()[:4] == b"glTF"
    assert json.loads(files["json"].read_bytes())["metrics"] == want["metrics"]

    # colour_by (an export option) recolours the views by edge strain, 0 in the middle.
    page.locator("#opt-colour_by").select_option("edge_strain")
    page.wait_for_function("() => document.querySelector('#colour-label').textContent"
                           ".startsWith('strain')")
    ticks = [float(t) for t in page.locator("#colour-ticks span").all_inner_texts()]
    assert ticks[1] == 0 and ticks[0] == -ticks[2] < 0


def write_obj(path, vertices, faces):
    """``path`` with the mesh written as OBJ (1-based faces)."""
    path.write_text("\n".join([f"v {x} {y} {z}" for x, y, z in vertices]
                              + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]))
    return path


def _green(png: bytes) -> int:
    """Pixels of a screenshot in the darts' green (DART_COLOUR in app.js), antialiased
    lines included: green above red and blue by 30 (the RdBu scale has no such colour)."""
    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)
    return int((rgb[..., 1] - np.maximum(rgb[..., 0], rgb[..., 2]) > 30).sum())


def _purple(png: bytes) -> int:
    """Pixels of the seams' purple: red and blue well above green."""
    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)
    return int((np.minimum(rgb[..., 0], rgb[..., 2]) - rgb[..., 1] > 50).sum())


def test_page_draws_the_darts_and_the_strain_limit(page, service, tmp_path):
    vertices, faces = shapes.sphere_cap(n=16, half_angle=1.0)
    cap = write_obj(tmp_path / "cap.obj", vertices, faces)
    options = {"max_strain": "0.05", "darts": "auto", "grain": "1, 0, 0"}
    want = api_flatten(service, cap, **options)
    assert want["darts"]["count"] >= 1
    flatten_on_page(page, cap, options, len(faces))
    pattern = page.get_by_test_id("view-pattern")
    assert pattern.get_attribute("data-darts") == str(want["darts"]["count"])
    assert page.get_by_test_id("metric-limit_met").inner_text() == (
        "yes" if want["metrics"]["limit_met"] else "no")
    assert page.get_by_test_id("metric-darts").get_attribute("data-value") == str(
        want["darts"]["count"])
    assert _green(pattern.screenshot()) > 20  # the darts' sides are drawn
    assert _green(page.get_by_test_id("view-3d").screenshot()) == 0


def test_page_draws_the_pieces_of_a_patch_cut_to_meet_the_limit(page, service, tmp_path):
    """A saddle that no one piece lays within 5 %: with max_pieces the page draws every
    face of every piece and says how many pieces, as the API does."""
    vertices, faces = shapes.saddle(n=12, curvature=0.8)
    saddle = write_obj(tmp_path / "saddle.obj", vertices, faces)
    options = {"max_strain": "0.05", "max_pieces": "8"}
    want = api_flatten(service, saddle, **options)
    assert want["darts"]["pieces"] >= 2 and want["metrics"]["limit_met"]
    # the pattern's faces: the input's, those a smooth seam crosses split in three
    assert len(want["planar_mesh"]["faces"]) >= len(faces)
    flatten_on_page(page, saddle, options, len(want["planar_mesh"]["faces"]))
    assert page.get_by_test_id("metric-pieces").get_attribute("data-value") == str(
        want["darts"]["pieces"])
    assert page.get_by_test_id("metric-limit_met").inner_text() == "yes"
    # each piece labelled in both views, the notches drawn in the pattern, the seams on
    # the surface (purple)
    letters = " ".join(chr(64 + p["patch"]) for p in want["patches"])
    for view in ("view-pattern", "view-3d"):
        assert page.get_by_test_id(view).get_attribute("data-pieces") == letters
    pattern = page.get_by_test_id("view-pattern")
    assert pattern.get_attribute("data-notches") == str(len(want["darts"]["notches"]))
    assert float(page.get_by_test_id("metric-seam_mismatch").get_attribute("data-value")
                 ) == pytest.approx(want["darts"]["mismatch_max"])
    assert _purple(page.get_by_test_id("view-3d").screenshot()) > 20


def test_page_draws_every_patch_of_a_part_with_holes(page, service, tmp_path):
    """Two patches (a plate with two holes, a bent sheet) laid out on one sheet: the form
    takes the layout's options, the pattern view draws every face of both patches, and
    the metrics and the JSON download are the API's."""
    v1, f1 = plate_with_holes(12, 12, height=lambda x, y: 0.2 * x * y)
    v2, f2 = grid_patch(6, 6, height=lambda x, y: 0.3 * x * x)
    part = tmp_path / "part.off"
    part.write_bytes(trimesh.Trimesh(np.vstack([v1, v2 + [2.0, 0.0, 0.0]]),
                                     np.vstack([f1, f2 + len(v1)]), process=False)
                     .export(file_type="off").encode())
    options = {**FAST, "layout_gap": "0.5"}
    want = api_flatten(service, part, **options)
    assert len(want["patches"]) == 2 and len(want["loops"]) == 4
    page.goto("/")
    choose(page, FAST)
    page.locator("#opt-layout_gap").select_option("#")  # 'auto' or a number: the number
    page.locator("#opt-layout_gap-number").fill(options["layout_gap"])
    page.get_by_test_id("mesh-file").set_input_files(part)
    run(page)
    assert page.get_by_test_id("error").is_hidden()
    drawn(page, "view-pattern", len(f1) + len(f2))
    assert non_background(page.get_by_test_id("view-pattern").screenshot()) > 0.05
    for name, value in want["metrics"].items():
        if value is None:  # max_strain and limit_met without a strain limit: no row
            continue
        cell = page.get_by_test_id(f"metric-{name}")
        assert float(cell.get_attribute("data-value")) == pytest.approx(value, rel=1e-12), name
    with page.expect_download() as info:
        page.get_by_test_id("download-json").click()
    doc = json.loads(info.value.path().read_bytes())
    assert doc["method"]["layout_gap"] == 0.5
    assert [p["placement"] for p in doc["patches"]] == [p["placement"] for p in want["patches"]]


def test_page_shows_a_bad_meshs_problem_and_stays_usable(page, service, tmp_path):
    bad = tmp_path / "bad.off"
    bad.write_text("OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 nan\n1 1 0\n3 0 1 3\n3 0 3 2\n")
    problem = api_flatten(service, bad)
    assert problem["code"] == "non_finite_coordinates"
    # large_faces: draw the result as a large one (the 1M-face path) to test it on a small mesh.
    page.goto("/?large_faces=100")
    page.get_by_test_id("mesh-file").set_input_files(bad)
    run(page)
    error = page.get_by_test_id("error")
    assert error.is_visible()
    assert page.locator("#error-title").inner_text() == problem["title"]
    assert page.locator("#error-detail").inner_text() == problem["detail"]
    assert page.locator("#results").is_hidden()

    # Still usable: a bundled sample runs, and the error goes away.
    page.get_by_test_id("sample-nefertiti.off").click()
    page.wait_for_function("() => document.querySelector('#file-info').textContent"
                           ".startsWith('nefertiti.off')")
    assert error.is_hidden()
    choose(page, FAST)
    run(page)
    assert error.is_hidden()
    want = api_flatten(service, NEFERTITI, **FAST)
    assert float(page.get_by_test_id("metric-area_error").get_attribute("data-value")) \
        == pytest.approx(want["metrics"]["area_error"], rel=1e-12)
    note = page.get_by_test_id("view-note").inner_text()
    shown = int(re.search(r"Large mesh \(562 faces\): drawn simplified to ([\d,]+) faces",
                          note).group(1).replace(",", ""))
    assert 50 < shown < 562
    for testid in ("view-3d", "view-pattern"):
        drawn(page, testid, shown)
        assert non_background(page.get_by_test_id(testid).screenshot()) > 0.05
    # The hover reads a face of the full mesh, after the pointer rests.
    box = page.get_by_test_id("view-pattern").bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.wait_for_function("() => /^face \\d+/.test(document.querySelector('#hover').textContent)")
    assert int(re.match(r"face (\d+)", page.locator("#hover").inner_text()).group(1)) < 562


def test_page_asks_for_the_api_key(chromium, tmp_path_factory):
    keyed = start_service(tmp_path_factory, api_keys="page-secret")
    context, page = open_page(chromium, keyed.url)
    try:
        page.goto("/")
        key = page.get_by_test_id("api-key")
        key.wait_for()
        key.fill("wrong")
        page.get_by_test_id("api-key-submit").click()
        page.wait_for_function("() => document.querySelector('#key-reason').textContent"
                               ".includes('not valid')")
        assert page.locator("#key-box").is_visible()
        key.fill("page-secret")
        page.get_by_test_id("api-key-submit").click()
        page.locator("#opt-relax").wait_for()
        assert page.locator("#key-box").is_hidden()
        assert page.evaluate("() => sessionStorage.getItem('flatten-api-key')") == "page-secret"
        choose(page, FAST)
        page.get_by_test_id("mesh-file").set_input_files(NEFERTITI)
        run(page)
        assert page.get_by_test_id("error").is_hidden()
        assert page.get_by_test_id("metric-flipped_faces").inner_text() == "0"
        assert not page.script_errors
    finally:
        context.close()
        keyed.stop()


def test_swagger_upload_try_it_out_as_prefilled_answers_200(page):
    page.goto("/docs")
    op = page.locator("#operations-flatten-flatten_file")
    op.locator(".opblock-summary").click()
    op.locator("button.try-out__btn").click()
    op.locator("input[type=file]").set_input_files(NEFERTITI)
    op.locator("button.execute").click()
    code = op.locator(".live-responses-table tbody .response-col_status").first
    code.wait_for(timeout=WAIT_MS)
    assert code.inner_text().strip() == "200"


def test_page_cancels_a_running_job(page, tmp_path):
    vertices, faces = grid_patch(150, 150, height=lambda x, y: 0.3 * np.sin(3 * x) * np.cos(2 * y))
    big = tmp_path / "sheet.off"
    big.write_bytes(trimesh.Trimesh(vertices, faces, process=False).export(file_type="off")
                    .encode())
    page.goto("/")
    page.locator("#opt-relax").wait_for()
    # a release that runs until it is cancelled: one of the default's length could end
    # between two of the page's polls on a loaded machine, and the page never showed it
    # running
    page.locator("#opt-relax_time_limit").select_option("none")
    choose(page, {"relax_iterations": "100000", "relax_tolerance": "1e-12"})
    page.get_by_test_id("mesh-file").set_input_files(big)
    page.get_by_test_id("run").click()
    page.wait_for_function("() => document.querySelector('#status').textContent"
                           ".startsWith('running')", timeout=WAIT_MS)
    assert page.get_by_test_id("progress").is_visible()
    page.get_by_test_id("cancel").click()
    page.wait_for_function("() => document.querySelector('#status').textContent === "
                           "'cancelled'", timeout=WAIT_MS)
    assert page.get_by_test_id("error").is_hidden()
    assert page.get_by_test_id("run").is_enabled()
    assert page.get_by_test_id("cancel").is_hidden()

