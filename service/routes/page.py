"""The web page at ``GET /``: try a mesh, look at its pattern and distortion, download it.

The page is static (``service/static``: one HTML file, one script module, one stylesheet
and three.js vendored from npm) and talks to the API like any other client: options from
``GET /v1/methods``, the work as a job. ``GET /samples`` lists the small meshes bundled
with it and ``GET /samples/{name}`` serves one. None of these needs an API key (the page
asks for one when the API answers 401) and none is in the OpenAPI document.
"""

from __future__ import annotations

import base64
import functools
import hashlib
import re
from pathlib import Path

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse, HTMLResponse
from fastapi.staticfiles import StaticFiles

__all__ = ["router", "static_files", "STATIC", "SAMPLES", "samples", "content_security_policy"]

STATIC = Path(__file__).resolve().parents[1] / "static"
SAMPLES = STATIC / "samples"

router = APIRouter(include_in_schema=False)


def static_files() -> StaticFiles:
    """The page's assets, mounted at ``/static``."""
    return StaticFiles(directory=STATIC)


@functools.cache
def _page() -> tuple[bytes, str]:
    """The HTML and its Content-Security-Policy: scripts, styles, pictures and requests
    from this origin only, plus the one inline script, the import map, by its digest."""
    html = (STATIC / "index.html").read_bytes()
    inline = re.findall(rb"<script type=\"importmap\">(.*?)</script>", html, re.S)
    hashes = " ".join("'sha256-" + base64.b64encode(hashlib.sha256(s).digest()).decode()
                      + "'" for s in inline)
    return html, content_security_policy(hashes)


def content_security_policy(script_hashes: str) -> str:
    """The page's policy; ``script_hashes`` are the inline scripts' ``'sha256-...'``."""
    return ("default-src 'none'; "
            f"script-src 'self' {script_hashes}; style-src 'self'; img-src 'self' blob: data:; "
            "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'")


@router.get("/")
async def page() -> HTMLResponse:
    html, csp = _page()
    return HTMLResponse(html, headers={
        "Content-Security-Policy": csp, "X-Content-Type-Options": "nosniff",
        "Referrer-Policy": "no-referrer", "X-Frame-Options": "DENY",
        "Cache-Control": "no-cache"})


@functools.cache
def samples() -> dict[str, dict[str, str]]:
    """``{file name: {"source", "licence"}}`` of the bundled meshes, from the table of
    ``samples/README.md`` (a file is offered only with its licence line)."""
    out: dict[str, dict[str, str]] = {}
    for line in (SAMPLES / "README.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and (SAMPLES / cells[0]).is_file() and cells[0] != "file":
            out[cells[0]] = {"source": cells[1].replace("`", ""), "licence": cells[2]}
    return out


@router.get("/samples")
async def list_samples() -> dict[str, list[dict[str, object]]]:
    return {"samples": [{"name": name, "bytes": (SAMPLES / name).stat().st_size, **info}
                        for name, info in samples().items()]}


@router.get("/samples/{name}")
async def get_sample(name: str) -> FileResponse:
    if name not in samples():  # only the listed files: no path ever reaches the disk
        raise HTTPException(404, f"There is no sample {name!r}; GET /samples lists them.")
    return FileResponse(SAMPLES / name, media_type="application/octet-stream",
                        filename=name)
