"""Fixtures of the browser tests: the service in its own uvicorn process on a free
loopback port, and Debian's Chromium (/usr/bin/chromium) driven by Playwright.

Playwright cannot download a browser here, so it launches the system's. Without Chromium
or Playwright the tests skip, saying why, except under CI (``CI=true``), where they fail:
``.ci/run`` installs Chromium, so a missing one there is a broken CI, not a reason to skip.
"""

from __future__ import annotations

import io
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from tests.service.procs import Service

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]
#: The views' background (style: BACKGROUND in service/static/app.js), RGB.
BACKGROUND = (0xE4, 0xE7, 0xEB)
VIEWPORT = {"width": 1400, "height": 900}
#: The longest any one browser action or wait may take, ms.
ACTION_TIMEOUT_MS = 90_000


def _missing() -> str | None:
    """Why the browser tests cannot run here, or None."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "playwright is not installed (pip install -e '.[test]')"
    if not CHROMIUM.exists():
        return f"{CHROMIUM} is missing (apt-get install chromium; .ci/run does it)"
    return None


@pytest.fixture(scope="module")
def chromium() -> Iterator[object]:
    """A Playwright Browser on Debian's Chromium, for one test module: Playwright's sync
    API runs an event loop in this thread until it closes, and later tests call
    asyncio.run."""
    reason = _missing()
    if reason:
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(f"CI must run the browser tests: {reason}")
        pytest.skip(reason)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield browser
        browser.close()


def start_service(tmp_path_factory, **settings) -> Service:
    """The service with its job store in a fresh folder (one worker: two cores here)."""
    folder = tmp_path_factory.mktemp("page-jobs")
    service = Service(workers=1, data_dir=folder, **settings)
    service.folder = folder
    return service


@pytest.fixture(scope="module")
def service(tmp_path_factory, chromium) -> Iterator[Service]:
    """The open service (no API keys), started once per test module."""
    s = start_service(tmp_path_factory)
    yield s
    s.stop()
    shutil.rmtree(s.folder, ignore_errors=True)


def open_page(chromium, url: str):
    """A fresh browser context (own storage) and its page, failing on any script error."""
    context = chromium.new_context(viewport=VIEWPORT, accept_downloads=True, base_url=url)
    # every action and wait may take this long (Playwright's default is 30 s): on two
    # busy cores a page load, a click's answer or a frame can take longer
    context.set_default_timeout(ACTION_TIMEOUT_MS)
    page = context.new_page()
    page.script_errors = []
    page.on("pageerror", page.script_errors.append)
    return context, page


@pytest.fixture
def page(chromium, service):
    context, page = open_page(chromium, service.url)
    yield page
    errors = page.script_errors
    context.close()
    assert not errors, f"script errors on the page: {errors}"


def non_background(png: bytes, tolerance: int = 12) -> float:
    """Fraction of a screenshot's pixels that differ from the views' background."""
    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)
    far = np.abs(rgb - np.array(BACKGROUND)).max(axis=2) > tolerance
    return float(far.mean())


def saturated(png: bytes, spread: int = 40) -> int:
    """Pixels of a screenshot with a clear colour (channels apart by more than ``spread``)."""
    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)
    return int(((rgb.max(axis=2) - rgb.min(axis=2)) > spread).sum())
