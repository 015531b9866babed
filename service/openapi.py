"""Write the app's OpenAPI document: ``python -m service.openapi [PATH]`` (``make openapi``).

The document does not depend on settings (limits and keys are not in it), so the committed
``openapi/openapi.json`` is the same on every machine; a test fails when it is stale.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from .app import create_app
from .settings import Settings

__all__ = ["DEFAULT_PATH", "openapi_document", "render", "main"]

DEFAULT_PATH = Path(__file__).resolve().parents[1] / "openapi" / "openapi.json"


def openapi_document() -> dict[str, Any]:
    """The OpenAPI document of an app with default settings (no pool is started)."""
    return create_app(Settings(_env_file=None)).openapi()


def render(doc: dict[str, Any]) -> str:
    """Stable text: sorted keys, two-space indent, trailing newline."""
    return json.dumps(doc, indent=2, sort_keys=True, ensure_ascii=False) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Write the app's OpenAPI document to ``argv[0]`` (default ``openapi/openapi.json``)."""
    args = sys.argv[1:] if argv is None else argv
    path = Path(args[0]) if args else DEFAULT_PATH
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(render(openapi_document()), encoding="utf-8")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
