"""The page with a large result: how long until it is drawn, and how it answers after.

Starts the service on a free loopback port, makes a height field of about 1M faces
(``--side`` 707: 999,698 faces, 501,264 vertices, written as binary PLY), and in Debian's
Chromium (headless, WebGL on the CPU through SwiftShader: no GPU here) loads it on the
page, runs it with ``relax=none`` (the map alone: the page is measured, not the release)
and prints

- preview: file chosen -> its simplified surface drawn;
- job: Flatten clicked -> the job has succeeded (the service's work);
- drawn: job succeeded -> both views drawn (GLB fetched and parsed, per-face values,
  the display mesh), then the metrics (JSON fetched and parsed);
- a frame while orbiting: 20 drag steps over the 3D view, each waited for by Playwright,
  over 20, and the frames the page drew meanwhile;
- hover: the pointer rests on the pattern -> the face's values shown;
- the load average, since the cores are shared.

Run: ``.venv/bin/python benchmarks/bench_page.py [--side 707]`` (about 1.5 minutes).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from playwright.sync_api import sync_playwright  # noqa: E402

from tests.browser.conftest import CHROMIUM, CHROMIUM_ARGS  # noqa: E402
from tests.meshgen import grid_patch  # noqa: E402
from tests.service.procs import Service  # noqa: E402

WAIT_MS = 600_000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--side", type=int, default=707, help="grid cells per side")
    args = parser.parse_args()
    vertices, faces = grid_patch(args.side, args.side,
                                 height=lambda x, y: 0.3 * np.sin(3 * x) * np.cos(2 * y))
    with tempfile.TemporaryDirectory() as folder:
        mesh = Path(folder) / "field.ply"
        mesh.write_bytes(trimesh.Trimesh(vertices, faces, process=False).export(file_type="ply"))
        print(f"{len(faces):,} faces, {len(vertices):,} vertices, "
              f"{mesh.stat().st_size / 1e6:.1f} MB PLY")
        service = Service(workers=1, data_dir=Path(folder) / "jobs", job_timeout_s=WAIT_MS / 1e3)
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
                page = browser.new_page(viewport={"width": 1400, "height": 900})
                page.goto(service.url + "/")
                page.locator("#opt-relax").select_option("none")
                t = time.perf_counter()
                page.get_by_test_id("mesh-file").set_input_files(mesh)
                page.wait_for_function("() => document.querySelector('[data-testid=view-3d]')"
                                       ".dataset.drawn > 0", timeout=WAIT_MS)
                print(f"preview: {time.perf_counter() - t:.2f} s")
                t = time.perf_counter()
                page.get_by_test_id("run").click()
                page.wait_for_function("() => ['drawing', 'reading the metrics'].includes("
                                       "document.querySelector('#status').textContent)",
                                       timeout=WAIT_MS, polling=20)
                t1 = time.perf_counter()
                page.wait_for_function("() => document.querySelector('[data-testid="
                                       "view-pattern]').dataset.drawn > 0", timeout=WAIT_MS,
                                       polling=20)
                t2 = time.perf_counter()
                page.wait_for_function("() => !document.querySelector('#results').hidden",
                                       timeout=WAIT_MS, polling=20)
                t3 = time.perf_counter()
                print(f"job: {t1 - t:.2f} s; drawn {t2 - t1:.2f} s later, metrics "
                      f"{t3 - t2:.2f} s after that")
                print(page.get_by_test_id("view-note").inner_text())

                box = page.get_by_test_id("view-3d").bounding_box()
                x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
                page.evaluate("() => { window.frames_drawn = 0; const tick = () => { "
                              "window.frames_drawn++; requestAnimationFrame(tick); }; "
                              "requestAnimationFrame(tick); }")
                t = time.perf_counter()
                page.mouse.move(x, y)
                page.mouse.down()
                for i in range(20):
                    page.mouse.move(x + 8 * i, y + 3 * i)
                page.mouse.up()
                dt = time.perf_counter() - t
                frames = page.evaluate("() => window.frames_drawn")
                print(f"orbit: {1000 * dt / 20:.0f} ms per drag step, {frames} frames "
                      f"in {dt:.1f} s")

                box = page.get_by_test_id("view-pattern").bounding_box()
                t = time.perf_counter()
                page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
                page.wait_for_function("() => /^face/.test(document.querySelector('#hover')"
                                       ".textContent)", timeout=WAIT_MS, polling=10)
                print(f"hover: {1000 * (time.perf_counter() - t):.0f} ms (150 ms of it the "
                      f"rest); {page.locator('#hover').inner_text()}")
                browser.close()
        finally:
            service.stop()
    print("load average (1, 5, 15 min): " + ", ".join(f"{x:.1f}" for x in os.getloadavg()))


if __name__ == "__main__":
    main()
