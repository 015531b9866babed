"""docs/page.png, the README's picture of the page: a real mesh flattened in a browser.

Starts the service on a free loopback port, opens ``GET /`` in Debian's Chromium
(``/usr/bin/chromium``, driven by Playwright as in tests/browser), clicks a bundled
sample (``nefertiti.off``, CGAL, CC0), runs it with the page's defaults (those of
``GET /v1/methods``), points at a face of the pattern and saves the window.

Run: ``make page-screenshot`` (or ``.venv/bin/python benchmarks/page_screenshot.py
docs/page.png``); about half a minute on 2 cores.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from playwright.sync_api import sync_playwright  # noqa: E402

from tests.browser.conftest import CHROMIUM, CHROMIUM_ARGS  # noqa: E402
from tests.service.procs import Service  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, nargs="?", default=ROOT / "docs" / "page.png")
    parser.add_argument("--sample", default="nefertiti.off", help="a name of GET /samples")
    parser.add_argument("--width", type=int, default=1400)
    parser.add_argument("--height", type=int, default=860)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as data:
        service = Service(workers=1, data_dir=data)
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
                page = browser.new_page(viewport={"width": args.width, "height": args.height})
                page.goto(service.url + "/")
                page.get_by_test_id(f"sample-{args.sample}").click()
                page.wait_for_function("() => document.querySelector('#file-info')"
                                       ".textContent.includes('faces')")
                page.get_by_test_id("run").click()
                page.wait_for_function("() => document.querySelector('#status').textContent"
                                       ".startsWith('done')", timeout=300_000)
                box = page.get_by_test_id("view-pattern").bounding_box()
                page.mouse.move(box["x"] + 0.45 * box["width"], box["y"] + 0.45 * box["height"])
                page.wait_for_function("() => /^face/.test(document.querySelector('#hover')"
                                       ".textContent)")
                page.wait_for_timeout(300)
                args.out.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(args.out))
                print(f"{args.out}: {page.locator('#status').inner_text()}; "
                      f"{page.locator('#hover').inner_text()}")
                browser.close()
        finally:
            service.stop()


if __name__ == "__main__":
    main()
