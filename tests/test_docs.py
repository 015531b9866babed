"""The docs agree with the code: docstrings with signatures in every module, the
settings table with the settings, Table 1 with its script, links with files."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re
import subprocess
import sys

import pytest

import flatten_client
import flatten_core
import service
from tests.conftest import ROOT

#: Every module of flatten_core, service and flatten_client (the CLI, the app and the
#: release included).
MODULES = sorted(
    m.name for pkg in (flatten_core, service, flatten_client)
    for m in pkgutil.walk_packages(pkg.__path__, f"{pkg.__name__}.")
    if not m.name.endswith("__main__"))


def _documented(doc: str) -> list[str] | None:
    """Names listed in a numpydoc ``Parameters`` section, or None without one."""
    m = re.search(r"Parameters\n\s*-+\n(.*?)(\n\s*\n\s*[A-Z][a-z]+\n\s*-+\n|\Z)", doc, re.S)
    if not m:
        return None
    names = []
    for line in m.group(1).splitlines():
        hit = re.match(r"^(\w+(?:, \w+)*)\s*(:|$)", line)  # "a, b : int" names both
        if hit:
            names.extend(hit.group(1).split(", "))
    return names


def _public_callables():
    for name in MODULES:
        mod = importlib.import_module(name)
        for attr in getattr(mod, "__all__", []):
            obj = getattr(mod, attr)
            if getattr(obj, "__module__", name) != name:
                continue  # re-exported: checked in its own module
            if inspect.isfunction(obj):
                yield f"{name}.{attr}", obj
            elif inspect.isclass(obj):
                for meth_name, meth in vars(obj).items():
                    if inspect.isfunction(meth) and not meth_name.startswith("_"):
                        yield f"{name}.{attr}.{meth_name}", meth
                    if isinstance(meth, classmethod) and not meth_name.startswith("_"):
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


def test_every_module_is_checked():
    # walk_packages found the subpackages' modules, not only the top level
    assert {"flatten_core.mesh.geometry", "flatten_core.document", "flatten_core.cli",
            "service.work", "service.routes.flatten"} <= set(MODULES)
    assert len(CALLABLES) > 100


def test_every_module_has_a_docstring():
    missing = [name for name in MODULES if not (importlib.import_module(name).__doc__ or
                                                 "").strip()]
    assert not missing, missing


def test_settings_table_names_every_setting():
    from service.settings import Settings

    text = (ROOT / "docs" / "deployment.md").read_text(encoding="utf-8")
    table = set(re.findall(r"^\| `(FLATTEN_\w+)`(?:, `(FLATTEN_\w+)`)?", text, re.M))
    documented = {name for row in table for name in row if name}
    expected = {f"FLATTEN_{name.upper()}" for name in Settings.model_fields}
    assert documented == expected, (documented ^ expected)


def test_reproduction_table1_is_the_scripts_output():
    out = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "table1.py"), "--frame",
                          "xy"], capture_output=True, text=True, check=True).stdout
    printed = [ln for ln in out.splitlines() if ln.startswith("|")]
    doc = (ROOT / "docs" / "reproduction.md").read_text(encoding="utf-8")
    shown = doc.split("<!-- table1 -->")[1].split("<!-- /table1 -->")[0].strip().splitlines()
    assert shown == printed, "docs/reproduction.md: paste benchmarks/table1.py --frame xy"


DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_links_and_named_scripts_exist(doc):
    text = doc.read_text(encoding="utf-8")
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text):
        if target.startswith(("http://", "https://")):
            continue
        assert (doc.parent / target).exists(), f"{doc.name}: broken link {target}"
    for script in re.findall(r"benchmarks/\w+\.py", text):
        assert (ROOT / script).exists(), f"{doc.name} names {script}, which is gone"


def test_readme_is_a_front_door():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 150, len(lines)
    text = "\n".join(lines)
    for doc in ("api", "cli", "methods", "accuracy", "performance", "deployment",
                "reproduction"):
        assert f"](docs/{doc}.md)" in text, doc
    # a line for each package of the map
    for pkg in ("flatten_core/mesh/", "flatten_core/maps/", "flatten_core/export/",
                "service/"):
        assert f"| `{pkg}`" in text, pkg
