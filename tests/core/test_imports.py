"""What importing costs: flatten_core never loads the service, and the CLI's parser (its
``--help``) loads no numpy, scipy, solver or mesh reader library. Checked in fresh processes,
by the modules they end up holding (no timing). And the order of the cutting and the
layout, read from their source: each module imports only downward."""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT


def _modules_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys, json\n"
                          "print(json.dumps(sorted(sys.modules)))"],
                         capture_output=True, text=True, check=True, cwd=ROOT).stdout
    return set(json.loads(out.strip().splitlines()[-1]))


def test_flatten_core_never_imports_the_service():
    loaded = _modules_after(
        "import pkgutil, importlib, flatten_core\n"
        "for m in pkgutil.walk_packages(flatten_core.__path__, 'flatten_core.'):\n"
        "    importlib.import_module(m.name)")
    assert "flatten_core.pipeline" in loaded
    top = {name.split(".")[0] for name in loaded}
    assert not top & {"service", "fastapi", "starlette", "uvicorn", "pydantic"}, top


def test_the_stages_import_no_pipeline():
    """The pipeline hands a mesh down its stages: none of them imports it back (the
    cutting, the layout on the stock, the initial maps and their choice, the release's
    start, the result, the document and the writers)."""
    stages = ["flatten_core.layout.sheet", "flatten_core.layout.nesting",
              "flatten_core.layout.grain", "flatten_core.cutting.darts",
              "flatten_core.cutting.pieces", "flatten_core.cutting.seams",
              "flatten_core.maps.initial", "flatten_core.release.start", "flatten_core.result",
              "flatten_core.document", "flatten_core.export.formats", "flatten_core.export.svg",
              "flatten_core.export.dxf", "flatten_core.export.picture"]
    loaded = _modules_after("\n".join(f"import {name}" for name in stages))
    assert set(stages) <= loaded and "flatten_core.pipeline" not in loaded


#: The layers of flatten_core below the cutting and the layout (their __init__ docstrings
#: name them); anything else of flatten_core (the pipeline, the document, the writers,
#: the CLI, the package's own lazy names) is above.
LOWER_LAYERS = ("errors", "constants", "options", "mesh", "metrics", "release", "result")
#: The packages of the cutting and the layout, lowest first: each may import the ones
#: before it.
CUT_AND_LAY_OUT = ("cutting", "layout")


def stated_order(package: Path) -> list[str]:
    """The package's modules in the order its __init__ docstring lists them (a line that
    starts with a module's name and two spaces), lowest first."""
    doc = ast.get_docstring(ast.parse((package / "__init__.py").read_text())) or ""
    names = {p.stem for p in package.glob("*.py")} - {"__init__"}
    return [m.group(1) for line in doc.splitlines()
            if (m := re.match(r"(\w+)\s{2,}\S", line)) and m.group(1) in names]


def imported_modules(path: Path, package: str) -> list[tuple[int, str]]:
    """``(line, absolute module)`` of every import in the file ``path`` of ``package``
    (``flatten_core.cutting``), at any depth (in functions and TYPE_CHECKING blocks
    too); ``from flatten_core import errors`` counts as ``flatten_core.errors`` when that
    is a module, else as ``flatten_core`` itself."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module
            for a in node.names:
                sub = ROOT.joinpath(*module.split("."), a.name)
                is_module = sub.with_suffix(".py").is_file() or sub.is_dir()
                out.append((node.lineno, f"{module}.{a.name}" if is_module else module))
    return out


def order_violations(root: Path, packages: tuple[str, ...] = CUT_AND_LAY_OUT,
                     lower: tuple[str, ...] = LOWER_LAYERS) -> list[str]:
    """Each import of a module of ``root``'s ``packages`` against the stated order: of a
    later module of its own package or of a later package, of flatten_core outside
    ``lower``, or of the service; and each module its docstring does not list."""
    problems = []
    for rank, name in enumerate(packages):
        package = root / name
        order = stated_order(package)
        modules = sorted(p.stem for p in package.glob("*.py") if p.stem != "__init__")
        if sorted(order) != modules:
            problems.append(f"flatten_core.{name}'s docstring lists {order}, its modules "
                            f"are {modules}")
        for path in sorted(package.glob("*.py")):
            own = f"flatten_core.{name}.{path.stem}"
            allowed = {f"flatten_core.{name}.{m}" for m in order[:order.index(path.stem)]
                       } if path.stem in order else set()
            for line, module in imported_modules(path, f"flatten_core.{name}"):
                parts = module.split(".")
                if parts[0] in ("service", "fastapi", "starlette", "flatten_client"):
                    problems.append(f"{own}:{line} imports {module}")
                if parts[0] != "flatten_core" or module == f"flatten_core.{name}":
                    continue
                if len(parts) > 1 and parts[1] in lower:
                    continue
                if len(parts) > 1 and parts[1] in packages[:rank]:
                    continue  # a lower package
                if len(parts) > 2 and parts[1] == name and module in allowed:
                    continue
                problems.append(f"{own}:{line} imports {module}, against the order")
    return problems


def test_cutting_and_layout_import_only_downward():
    """Every import of flatten_core.cutting and flatten_core.layout, read from the source
    (lazy ones in functions too), follows the order their __init__ docstrings state."""
    assert stated_order(ROOT / "flatten_core" / "cutting") == [
        "seam_curves", "seams", "darts", "pieces", "dart_curves"]
    assert stated_order(ROOT / "flatten_core" / "layout")[-1] == "sheet"
    assert order_violations(ROOT / "flatten_core") == []


@pytest.mark.parametrize(("where", "line", "found"), [
    ("cutting/seams.py", "from .pieces import pieces_until", "flatten_core.cutting.pieces"),
    ("cutting/darts.py", "from flatten_core.layout.sheet import stock",
     "flatten_core.layout.sheet"),
    ("layout/grain.py", "from flatten_core.pipeline import flatten",
     "flatten_core.pipeline"),
    ("layout/rows.py", "from flatten_core import flatten", "flatten_core"),
    ("layout/placement.py", "import flatten_core.document", "flatten_core.document"),
    ("cutting/pieces.py", "from service import errors", "service.errors"),
])
def test_an_import_against_the_order_is_named(tmp_path, where, line, found):
    """A copy of both packages with one import added upward or across: the check names
    it, and only it."""
    for name in CUT_AND_LAY_OUT:
        (tmp_path / name).mkdir()
        for path in (ROOT / "flatten_core" / name).glob("*.py"):
            (tmp_path / name / path.name).write_text(path.read_text())
    target = tmp_path / where
    target.write_text(target.read_text() + f"\n\ndef _upward():\n    {line}\n")
    problems = order_violations(tmp_path)
    assert len(problems) == 1 and f" imports {found}" in problems[0], problems


def test_cli_parser_loads_no_numerics():
    loaded = _modules_after("from flatten_core.cli import build_parser\nbuild_parser()")
    top = {name.split(".")[0] for name in loaded}
    assert not top & {"numpy", "scipy", "trimesh", "cvxopt", "sksparse_minimal",
                      "matplotlib", "orjson"}, top & {"numpy", "scipy", "trimesh", "cvxopt"}
    assert "flatten_core.pipeline" not in loaded


def test_the_parsers_file_types_are_the_readers():
    from flatten_core.mesh import FORMATS
    from flatten_core.mesh.io import LOADERS

    assert tuple(LOADERS) == FORMATS


def test_help_prints_every_option_of_the_core():
    from flatten_core.export.options import ExportOptions
    from flatten_core.options import FlattenOptions

    text = subprocess.run([sys.executable, "-m", "flatten_core.cli", "--help"],
                          capture_output=True, text=True, check=True, cwd=ROOT).stdout
    for name in (*FlattenOptions.field_names(), *ExportOptions.field_names()):
        flag = "--" + name.replace("_", "-")
        assert flag in text, flag


def test_the_ordering_loads_the_kd_tree_alone():
    """The nested-dissection order's k-d tree comes without the rest of scipy.spatial, and
    a later import of scipy.spatial still gives the same class, bound to its package."""
    loaded = _modules_after(
        "import numpy as np\n"
        "from flatten_core import solve\n"
        "tree = solve._ckdtree()(np.random.default_rng(0).random((500, 3)), leafsize=64)\n"
        "assert tree.indices.shape == (500,)")
    assert "scipy.spatial" not in loaded
    assert "scipy.spatial._ckdtree" not in loaded
    _modules_after(
        "from flatten_core import solve\n"
        "tree_class = solve._ckdtree()\n"
        "import scipy.spatial\n"
        "assert scipy.spatial.cKDTree is tree_class\n"
        "assert scipy.spatial._ckdtree.cKDTree is tree_class")


def test_validation_loads_the_graph_traversals_alone():
    """Validation's components and loops come from csgraph's compiled traversals without
    the package's __init__ (its Laplacian imports scipy.sparse.linalg and scipy.linalg);
    a later import of scipy.sparse.csgraph is the whole package, with the same functions."""
    loaded = _modules_after(
        "import numpy as np\n"
        "from flatten_core.mesh import Mesh\n"
        "v = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.5]])\n"
        "m = Mesh.from_arrays(v, np.array([[0, 1, 2], [1, 3, 2]]))\n"
        "assert len(m.boundary_loop) == 4 and m.n_patches == 1")
    assert not {"scipy.sparse.csgraph", "scipy.sparse.linalg", "scipy.linalg"} & loaded
    _modules_after(
        "from flatten_core import _csgraph\n"
        "from scipy.sparse import csgraph\n"
        "assert csgraph.connected_components is _csgraph.connected_components\n"
        "assert csgraph.depth_first_order is _csgraph.depth_first_order\n"
        "assert csgraph._traversal.connected_components is _csgraph.connected_components\n"
        "assert callable(csgraph.dijkstra) and callable(csgraph.laplacian)")


def test_with_other_threads_the_public_imports_are_used():
    """The stand-in and the extension loaded by its file only happen while the process
    has one thread: with another running (a Dask worker's, a server's), validation and
    the ordering import scipy.sparse.csgraph and scipy.spatial as usual."""
    loaded = _modules_after(
        "import threading, time, numpy as np\n"
        "threading.Thread(target=time.sleep, args=(5,), daemon=True).start()\n"
        "from flatten_core.mesh import Mesh\n"
        "from flatten_core.solve import _ckdtree\n"
        "v = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.5]])\n"
        "m = Mesh.from_arrays(v, np.array([[0, 1, 2], [1, 3, 2]]))\n"
        "assert len(m.boundary_loop) == 4\n"
        "_ckdtree()")
    assert {"scipy.sparse.csgraph", "scipy.spatial"} <= loaded
