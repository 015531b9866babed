"""Writers of flattening results: glTF binary, DXF and SVG cut patterns, PNG pictures.

Each writer takes a result (or plain arrays) and returns bytes; none of them knows about
HTTP or files. :mod:`.formats` is the table from format name to writer; the writers are
imported on first use, so the table costs nothing until a format is written.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["distortion_colors", "flatten_result_glb", "write_glb"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        return getattr(importlib.import_module(".gltf", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
