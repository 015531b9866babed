"""Every example in README.md and docs/ runs as written from a clone, and every picture
there is made by the command written beside it.

A fenced ``sh`` or ``python`` block is an example unless the line before it is an HTML
comment ``<!-- not run: why -->``. Examples run in a scratch folder that holds the
clone's ``tests``, ``examples`` and ``benchmarks`` and its ``.venv`` (so the commands are
the docs' own, paths and all), the ``sh`` ones under ``bash -e``; ``curl`` examples run
against a service of their own (``localhost:8000`` becomes its address, and curl fails
on an HTTP error). A picture ``![...](docs/x.png)`` must follow the block whose command
writes it (``-o docs/x.png``); that command runs at a small image size, and the picture
in the repo must have the size the command states.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT

DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
#: Documents written by a benchmark script say so on their first lines; their tables
#: and pictures are that script's (tests/test_docs.py checks the script exists).
GENERATED = re.compile(r"(Written|Generated) by `[^`]*benchmarks/\w+\.py")
BLOCK = re.compile(r"(?P<before>[^\n]*)\n```(?P<lang>sh|python)\n(?P<body>.*?)\n```", re.S)
PICTURE = re.compile(r"!\[[^\]]*\]\((?P<path>docs/[^)]+\.png)\)")
VENV = Path(sys.prefix)


def _hand_written(path: Path) -> bool:
    return not GENERATED.search("\n".join(path.read_text(encoding="utf-8").splitlines()[:5]))


def _blocks() -> list[tuple[str, str, str, int]]:
    """(document, language, body, offset) of every example block of the hand-written docs."""
    out = []
    for doc in DOCS:
        if not _hand_written(doc):
            continue
        text = "\n" + doc.read_text(encoding="utf-8")
        for m in BLOCK.finditer(text):
            if m.group("before").strip().startswith("<!-- not run"):
                continue
            out.append((doc.relative_to(ROOT).as_posix(), m.group("lang"), m.group("body"),
                        m.start("body")))
    return out


BLOCKS = _blocks()


def _scratch(tmp_path: Path) -> Path:
    for name in ("tests", "examples", "benchmarks"):
        (tmp_path / name).symlink_to(ROOT / name)
    (tmp_path / ".venv").symlink_to(VENV)
    (tmp_path / "docs").mkdir()
    return tmp_path


def _run(body: str, lang: str, cwd: Path, env: dict[str, str] | None = None,
         timeout: float = 600) -> subprocess.CompletedProcess:
    cmd = (["bash", "-e", "-o", "pipefail", "-c", body] if lang == "sh"
           else [sys.executable, "-c", body])
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})


def _outputs(body: str) -> list[str]:
    """Files the commands write (``-o FILE``; not ``-o -``)."""
    return [p for p in re.findall(r"-o (\S+)", body) if p != "-"]


def _picture_blocks() -> dict[str, tuple[str, str]]:
    """picture path -> (document, the block before it that writes it)."""
    found = {}
    for doc in DOCS:
        if not _hand_written(doc):
            continue
        text = "\n" + doc.read_text(encoding="utf-8")
        for pic in PICTURE.finditer(text):
            before = [m for m in BLOCK.finditer(text[:pic.start()]) if m.group("lang") == "sh"]
            body = before[-1].group("body") if before else ""
            found[pic.group("path")] = (doc.relative_to(ROOT).as_posix(), body)
    return found


PICTURES = _picture_blocks()


def _id(block) -> str:
    doc, lang, body, offset = block
    first = body.strip().splitlines()[0][:40]
    return f"{doc}:{offset}:{lang}:{first}"


NEEDS_SERVER = [b for b in BLOCKS if "curl " in b[2]]
#: Python examples of flatten_client, which talk to a service at localhost:8000.
CLIENT = [b for b in BLOCKS if b[1] == "python" and "localhost:8000" in b[2]]
PICTURE_BODIES = {body for _, body in PICTURES.values()}
LOCAL = [b for b in BLOCKS if "curl " not in b[2] and b[2] not in PICTURE_BODIES
         and b not in CLIENT]


def test_the_docs_have_examples_and_each_kind_is_run():
    langs = {lang for _, lang, _, _ in BLOCKS}
    assert langs == {"sh", "python"}, langs
    assert NEEDS_SERVER, "the curl examples are found"
    assert CLIENT, "the client examples are found"
    assert any("README.md" == d for d, _, _, _ in BLOCKS)


@pytest.mark.parametrize("block", LOCAL, ids=_id)
def test_example_runs_as_written(block, tmp_path):
    doc, lang, body, _ = block
    cwd = _scratch(tmp_path)
    proc = _run(body, lang, cwd)
    assert proc.returncode == 0, f"{doc}:\n{body}\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
    for out in _outputs(body):
        assert (cwd / out).stat().st_size > 0, f"{doc}: {out} not written"


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    from tests.service.procs import Service

    server = Service(workers=1, data_dir=tmp_path_factory.mktemp("examples-data"))
    yield server
    server.kill()


@pytest.mark.skipif(shutil.which("curl") is None or shutil.which("jq") is None,
                    reason="the curl examples need curl and jq")
@pytest.mark.parametrize("block", NEEDS_SERVER, ids=_id)
def test_curl_example_runs_against_the_service(block, service, tmp_path):
    doc, lang, body, _ = block
    address = f"127.0.0.1:{service.port}"
    script = re.sub(r"(localhost|127\.0\.0\.1):8000", address, body)
    script = script.replace("curl -s ", "curl -sf ")
    assert script.count(address) == body.count("localhost:8000") + body.count("127.0.0.1:8000")
    cwd = _scratch(tmp_path)
    proc = _run(script, lang, cwd, timeout=300)
    assert proc.returncode == 0, f"{doc}:\n{script}\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
    for out in _outputs(body):
        assert (cwd / out).stat().st_size > 0, f"{doc}: {out} not written"


@pytest.mark.parametrize("block", CLIENT, ids=_id)
def test_client_example_runs_against_the_service(block, service, tmp_path):
    doc, lang, body, _ = block
    script = body.replace("localhost:8000", f"127.0.0.1:{service.port}")
    cwd = _scratch(tmp_path)
    proc = _run(script, lang, cwd, timeout=300)
    assert proc.returncode == 0, f"{doc}:\n{script}\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
    for out in re.findall(r"download\([^)]*\"([\w-]+\.\w+)\"\)", body):
        assert (cwd / out).stat().st_size > 0, f"{doc}: {out} not written"


@pytest.mark.parametrize("picture", sorted(PICTURES))
def test_picture_is_made_by_the_command_beside_it(picture, tmp_path):
    from PIL import Image

    doc, body = PICTURES[picture]
    assert f"-o {picture}" in body, f"{doc}: no command writing {picture} right before it"
    width = int(re.search(r"--image-width (\d+)", body).group(1))
    height = int(re.search(r"--image-height (\d+)", body).group(1))
    assert Image.open(ROOT / picture).size == (width, height), \
        f"{picture} is not the size its command makes: run the command again"
    small = body.replace(f"--image-width {width}", "--image-width 400")
    small = small.replace(f"--image-height {height}", "--image-height 250")
    cwd = _scratch(tmp_path)
    proc = _run(small, "sh", cwd)
    assert proc.returncode == 0, f"{doc}:\n{small}\n{proc.stderr[-2000:]}"
    assert Image.open(cwd / picture).size == (400, 250)
