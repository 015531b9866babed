"""The page's routes without a browser: the HTML and its policy, every script it loads,
the vendored three.js and its licence, and the bundled samples."""

from __future__ import annotations

import base64
import hashlib
import json
import re
from urllib.parse import urljoin

import pytest

from service.routes.page import SAMPLES, STATIC
from tests.conftest import DATA, ROOT
from tests.service.conftest import make_client


@pytest.fixture(scope="module")
def client():
    with make_client(workers=1) as c:
        yield c


def _import_map(html: str) -> tuple[str, dict[str, str]]:
    text = re.search(r'<script type="importmap">(.*?)</script>', html, re.S).group(1)
    return text, json.loads(text)["imports"]


def _resolve(specifier: str, base: str, imports: dict[str, str]) -> str:
    """A module specifier as the browser resolves it (import map, then relative URL)."""
    if specifier in imports:
        return imports[specifier]
    for prefix, target in imports.items():
        if prefix.endswith("/") and specifier.startswith(prefix):
            return target + specifier[len(prefix):]
    return urljoin(base, specifier)


def test_page_served_with_a_policy_allowing_only_its_own_assets(client):
    r = client.get("/")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    html = r.text
    importmap, _ = _import_map(html)
    digest = base64.b64encode(hashlib.sha256(importmap.encode()).digest()).decode()
    csp = dict(part.strip().split(" ", 1) for part in r.headers["content-security-policy"]
               .split(";"))
    assert csp["default-src"] == "'none'"
    assert csp["script-src"] == f"'self' 'sha256-{digest}'"
    assert csp["connect-src"] == csp["style-src"] == "'self'"
    assert csp["frame-ancestors"] == "'none'"
    assert r.headers["x-content-type-options"] == "nosniff"
    # Nothing from another origin: every src and href is this service's own.
    for url in re.findall(r'(?:src|href)="([^"]+)"', html):
        assert url.startswith("/") or url == "data:,", url
    for testid in ("mesh-file", "run", "view-3d", "view-pattern", "error", "download-dxf",
                   "download-svg", "download-png", "download-glb", "download-json"):
        assert f'data-testid="{testid}"' in html, testid


def test_page_every_module_it_imports_is_served(client):
    html = client.get("/").text
    _, imports = _import_map(html)
    todo = [re.search(r'<script type="module" src="([^"]+)"', html).group(1)]
    seen = set()
    while todo:
        url = todo.pop()
        if url in seen:
            continue
        seen.add(url)
        r = client.get(url)
        assert r.status_code == 200, url
        assert r.headers["content-type"].startswith("text/javascript"), url
        for spec in re.findall(r"^\s*(?:import|export)\b[^'\"]*?from\s+'([^']+)'", r.text, re.M):
            todo.append(_resolve(spec, url, imports))
    assert "/static/vendor/three/three.core.js" in seen
    assert "/static/vendor/three/addons/loaders/GLTFLoader.js" in seen
    assert client.get("/static/style.css").status_code == 200


def test_page_vendored_three_is_the_makefiles_version_with_its_licence():
    version = re.search(r"^THREE_VERSION\s*:=\s*(\S+)", (ROOT / "Makefile").read_text(),
                        re.M).group(1)
    three = STATIC / "vendor" / "three"
    revision = re.search(r"const REVISION = '(\d+)'", (three / "three.core.js").read_text())
    assert revision.group(1) == version.split(".")[1]
    assert "MIT License" in (three / "LICENSE").read_text()
    assert version in (three / "VERSION").read_text()


def test_page_samples_are_the_test_meshes_with_their_licences(client):
    listed = client.get("/samples").json()["samples"]
    assert {s["name"] for s in listed} == {"nefertiti.off", "three_peaks.off",
                                           "hand_lowres.obj"}
    for sample in listed:
        assert sample["licence"].startswith(("CC0", "CC BY")), sample
        body = client.get(f"/samples/{sample['name']}").content
        assert body == (DATA / sample["name"]).read_bytes() == \
            (SAMPLES / sample["name"]).read_bytes()
        assert sample["bytes"] == len(body)


@pytest.mark.parametrize("name", ["README.md", "missing.off", "..%2Fapp.js",
                                  "..%2F..%2Froutes%2Fpage.py"])
def test_page_sample_outside_the_list_is_404(client, name):
    r = client.get(f"/samples/{name}")
    assert r.status_code == 404
    assert r.headers["content-type"] == "application/problem+json"


def test_page_needs_no_api_key_but_the_api_does():
    with make_client(workers=1, api_keys=["k"]) as c:
        for path in ("/", "/static/app.js", "/samples", "/samples/nefertiti.off"):
            assert c.get(path).status_code == 200, path
        assert c.get("/v1/methods").status_code == 401
        assert c.get("/v1/methods", headers={"X-API-Key": "k"}).status_code == 200


def test_page_routes_stay_out_of_the_openapi_document(client):
    paths = client.get("/openapi.json").json()["paths"]
    assert not {"/", "/samples", "/samples/{name}"} & set(paths)


def test_page_browser_tests_leave_no_event_loop_behind():
    """Later tests call asyncio.run: once test_page.py's module ended (it runs first),
    Playwright's event loop must be gone from this thread."""
    import asyncio

    with pytest.raises(RuntimeError, match="no running event loop"):
        asyncio.get_running_loop()
