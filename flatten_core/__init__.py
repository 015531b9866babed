"""flatten_core: flatten disk-topology triangle meshes into planar patterns.

The names below are imported on first use (PEP 562), so ``import flatten_core`` (and the
CLI's ``--help``) costs no numpy or scipy.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    from .errors import FlattenError, MeshError
    from .mesh import Mesh
    from .options import FlattenOptions
    from .pipeline import flatten, flatten_arrays
    from .result import FlattenResult

__all__ = ["FlattenError", "MeshError", "Mesh", "FlattenOptions", "FlattenResult", "flatten",
           "flatten_arrays"]
__version__ = "0.1.0"

#: Where each lazily imported name lives.
_HOMES = {"FlattenError": ".errors", "MeshError": ".errors", "Mesh": ".mesh",
          "FlattenOptions": ".options", "FlattenResult": ".result", "flatten": ".pipeline",
          "flatten_arrays": ".pipeline"}


def __getattr__(name: str) -> Any:
    if name in _HOMES:
        value = getattr(importlib.import_module(_HOMES[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_HOMES])
