"""What importing costs: flatten_core never loads the service, and the CLI's parser (its
``--help``) loads no numpy, scipy, solver or mesh reader library. Checked in fresh processes,
by the modules they end up holding (no timing)."""

from __future__ import annotations

import json
import subprocess
import sys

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
