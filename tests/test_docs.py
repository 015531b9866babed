"""Docstrings agree with signatures: every documented parameter exists and vice versa."""

from __future__ import annotations

import importlib
import inspect
import re

import pytest

MODULES = ["flatten_core.mesh", "flatten_core.mesh.topology", "flatten_core.maps.boundary",
           "flatten_core.maps.weights", "flatten_core.metrics", "flatten_core.solve",
           "flatten_core.pipeline", "flatten_core.mesh.io", "flatten_core.release.recipes",
           "flatten_core.release.flip_guard", "flatten_core.release.metric",
           "flatten_core.release.budget", "flatten_core.release.local_global"]


def _documented(doc: str) -> list[str] | None:
    """Names listed in a numpydoc ``Parameters`` section, or None without one."""
    m = re.search(r"Parameters\n\s*-+\n(.*?)(\n\s*\n\s*[A-Z][a-z]+\n\s*-+\n|\Z)", doc, re.S)
    if not m:
        return None
    names = []
    for line in m.group(1).splitlines():
        hit = re.match(r"^(\w+)\s*(:|$)", line)
        if hit:
            names.append(hit.group(1))
    return names


def _public_callables():
    for name in MODULES:
        mod = importlib.import_module(name)
        for attr in getattr(mod, "__all__", []):
            obj = getattr(mod, attr)
            if inspect.isfunction(obj):
                yield f"{name}.{attr}", obj
            elif inspect.isclass(obj):
                for meth_name, meth in vars(obj).items():
                    if inspect.isfunction(meth) and not meth_name.startswith("_"):
                        yield f"{name}.{attr}.{meth_name}", meth
                    if isinstance(meth, classmethod):
                        yield f"{name}.{attr}.{meth_name}", meth.__func__


CALLABLES = dict(_public_callables())


@pytest.mark.parametrize("qualname", sorted(CALLABLES))
def test_documented_parameters_match_signature(qualname):
    fn = CALLABLES[qualname]
    doc = inspect.getdoc(fn)
    assert doc, f"{qualname} has no docstring"
    documented = _documented(doc)
    if documented is None:
        return  # a one-line docstring that names its arguments in the sentence
    actual = [p for p in inspect.signature(fn).parameters if p not in ("self", "cls")]
    assert documented == actual, f"{qualname}: documented {documented}, signature {actual}"
