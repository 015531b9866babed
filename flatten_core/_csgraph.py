"""scipy's graph traversals (``connected_components``, ``depth_first_order``) without the
rest of ``scipy.sparse.csgraph``.

The package's ``__init__`` imports its Laplacian, which imports ``scipy.sparse.linalg``
and with it ``scipy.linalg``: most of the import time of validation in a fresh process
(figures in the commit that added this module), for two functions of the compiled
``_traversal`` extension that need none of it. That extension is imported under an
unexecuted stand-in for the package; the stand-in and the submodules are then taken out
of ``sys.modules`` again, so that a later ``import scipy.sparse.csgraph`` imports the
package as usual (its ``_traversal`` is then this one: scipy's compiled modules are
loaded once per process). Only while this is the process's one thread (no other thread
can import the package and find the stand-in meanwhile: a Dask worker's or a server's
threads get the public import); whenever that fails, or the package is imported already,
the public import.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import threading
from types import ModuleType

__all__ = ["connected_components", "depth_first_order"]

_PACKAGE = "scipy.sparse.csgraph"


def _traversal() -> ModuleType:
    if _PACKAGE not in sys.modules and threading.active_count() == 1:
        try:
            return _traversal_alone()
        except Exception:  # noqa: BLE001 - any surprise: the public import below
            pass
    return importlib.import_module(_PACKAGE)


def _traversal_alone() -> ModuleType:
    import scipy.sparse  # noqa: F401 - the extension's own imports need it loaded

    spec = importlib.util.find_spec(_PACKAGE)
    if spec is None or spec.submodule_search_locations is None:
        raise ImportError(_PACKAGE)
    stand_in = importlib.util.module_from_spec(spec)  # its __path__, not its code
    sys.modules[_PACKAGE] = stand_in
    try:
        module = importlib.import_module(_PACKAGE + "._traversal")
    finally:
        if sys.modules.get(_PACKAGE) is stand_in:
            del sys.modules[_PACKAGE]
        for name in [m for m in sys.modules if m.startswith(_PACKAGE + ".")]:
            del sys.modules[name]
    module.connected_components  # noqa: B018 - both names there, or the public import
    module.depth_first_order  # noqa: B018
    return module


_module = _traversal()
connected_components = _module.connected_components
depth_first_order = _module.depth_first_order
del _module
