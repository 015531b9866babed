"""/docs and /redoc work without a CDN: every script and stylesheet is served by the app."""

from __future__ import annotations

import re

from fastapi.testclient import TestClient

from service.app import create_app
from service.settings import Settings


def test_docs_assets_are_local():
    with TestClient(create_app(Settings(workers=1))) as client:
        for page in ["/docs", "/redoc"]:
            html = client.get(page).text
            urls = re.findall(r'(?:src|href)="([^"]+)"', html) + re.findall(
                r"(?:src|href)='([^']+)'", html)
            assets = [u for u in urls if u.endswith((".js", ".css"))]
            assert assets, page
            for url in assets:
                assert url.startswith("/"), f"{page} loads {url} from outside"
                assert client.get(url).status_code == 200, url
