"""The input surface: the validated :class:`Mesh` (the one door in is
:meth:`Mesh.from_arrays`), its geometry (:mod:`.geometry`), topology (:mod:`.topology`)
and the file readers (:mod:`.io`).

The names below are imported on first use (PEP 562): reading :data:`FORMATS` (the CLI's
``--help``) imports neither numpy nor scipy.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    from .base import Mesh, repair_arrays, validate
    from .geometry import triangle_areas

__all__ = ["FORMATS", "Mesh", "repair_arrays", "triangle_areas", "validate"]

#: File types read (:data:`.io.LOADERS`), by extension (a trailing ``.gz`` is also accepted).
FORMATS: tuple[str, ...] = ("obj", "off", "ply", "stl", "glb", "gltf")

_HOMES = {"Mesh": ".base", "repair_arrays": ".base", "validate": ".base",
          "triangle_areas": ".geometry"}


def __getattr__(name: str) -> Any:
    if name in _HOMES:
        value = getattr(importlib.import_module(_HOMES[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
