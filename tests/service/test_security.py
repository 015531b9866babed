"""Security headers: every answer has them; an HTML page's policy allows its own assets and
its own inline scripts only, and /docs and /redoc still work under it in a real browser."""

from __future__ import annotations

import base64
import hashlib
import re
import shutil
import subprocess

import pytest

from service.security import API_POLICY, page_policy
from tests.service.procs import Service


def _directives(policy: str) -> dict[str, list[str]]:
    return {d.split()[0]: d.split()[1:] for d in (p.strip() for p in policy.split(";")) if d}


def test_security_headers_on_api_answers_and_problems(client):
    for r in (client.get("/v1/methods"), client.get("/v2/nothing"), client.get("/healthz"),
              client.post("/v1/flatten", content=b"{", headers={"Content-Type":
                                                                 "application/json"})):
        assert r.headers["x-content-type-options"] == "nosniff"
        assert r.headers["referrer-policy"] == "no-referrer"
        assert r.headers["content-security-policy"] == API_POLICY


@pytest.mark.parametrize("page", ["/docs", "/redoc", "/docs/oauth2-redirect"])
def test_page_policy_allows_own_assets_and_its_inline_scripts(client, page):
    r = client.get(page)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    policy = _directives(r.headers["content-security-policy"])
    assert policy["default-src"] == ["'self'"] and policy["frame-ancestors"] == ["'none'"]
    assert policy["connect-src"] == ["'self'"] and policy["object-src"] == ["'none'"]
    inline = [m for m in re.findall(r"<script(?![^>]*src=)[^>]*>(.*?)</script>", r.text,
                                    re.S) if m.strip()]
    want = {"'sha256-" + base64.b64encode(hashlib.sha256(s.encode()).digest()).decode() + "'"
            for s in inline}
    assert set(policy["script-src"]) == {"'self'", *want}
    assert "'unsafe-inline'" not in policy["script-src"]
    assert not any(src.startswith(("http:", "https:")) or src == "*"
                   for values in policy.values() for src in values)
    for src in re.findall(r'(?:src|href)="([^"]+)"', r.text):  # the page's own assets
        assert src.startswith("/"), src
    assert r.headers["x-frame-options"] == "DENY"


def test_page_policy_hashes_each_inline_script_and_not_external_ones():
    html = (b"<html><script>one()</script><script type='module' src='/static/app.js'>"
            b"</script><SCRIPT type=\"importmap\">{}</SCRIPT><script> </script></html>")
    scripts = _directives(page_policy(html))["script-src"]
    digest = {"'sha256-" + base64.b64encode(hashlib.sha256(b).digest()).decode() + "'"
              for b in (b"one()", b"{}")}
    assert set(scripts) == {"'self'", *digest}


@pytest.mark.skipif(shutil.which("chromium") is None, reason="needs headless chromium")
def test_docs_pages_render_under_the_policy_in_a_browser(tmp_path):
    """Swagger UI lists the operations and ReDoc renders them; the only thing the policy
    blocks is ReDoc's logo from its CDN (the page's own assets only)."""
    service = Service(data_dir=tmp_path, workers=1)
    try:
        for page, rendered in (("/docs", "opblock"), ("/redoc", "api-content")):
            out = subprocess.run(
                ["chromium", "--headless", "--no-sandbox", "--disable-gpu",
                 "--enable-logging=stderr", "--v=0", "--virtual-time-budget=8000",
                 f"--user-data-dir={tmp_path / 'chromium'}", "--dump-dom",
                 service.url + page], capture_output=True, text=True, timeout=120)
            assert rendered in out.stdout, page
            blocked = [line for line in out.stderr.splitlines()
                       if "Content Security Policy" in line
                       and "cdn.redoc.ly/redoc/logo-mini.svg" not in line]
            assert not blocked, blocked
    finally:
        service.stop()
