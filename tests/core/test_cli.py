"""flatten-mesh: summary, JSON output, exit status 2 with the error's sentence."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from flatten_core import FlattenOptions, Mesh, flatten
from flatten_core.cli import build_parser, main, options_from_args
from tests.conftest import DATA, ROOT, SURF1_FACES, SURF1_VERTICES


@pytest.fixture
def surf1_json(tmp_path):
    path = tmp_path / "surf1.json"
    path.write_text(json.dumps({"vertices": SURF1_VERTICES.tolist(),
                                "faces": SURF1_FACES.tolist(), "index_base": 1}))
    return path


def test_cli_json_to_stdout_matches_library(surf1_json, capsys):
    assert main([str(surf1_json), "--n-v", "64", "--frame", "xy", "--relax-time-limit",
                 "none", "-o", "-"]) == 0
    doc = json.loads(capsys.readouterr().out)
    ref = flatten(Mesh.from_arrays(SURF1_VERTICES, SURF1_FACES, index_base=1),
                  FlattenOptions(n_v=64, frame="xy", relax_time_limit="none"))
    assert np.asarray(doc["uv"]).shape == (7, 2)
    np.testing.assert_allclose(doc["uv"], ref.uv)
    assert doc["metrics"]["area_error"] == pytest.approx(ref.metrics.area_error)
    assert {"area_error", "shape_error", "flipped_faces"} <= set(doc["metrics"])
    assert doc["planar_mesh"]["faces"] == (SURF1_FACES - 1).tolist()
    assert doc["planar_mesh"]["index_base"] == 0
    assert doc["method"]["n_v"] == 64


def test_cli_summary_and_output_file(tmp_path, capsys):
    out = tmp_path / "out.json"
    assert main([str(DATA / "nefertiti.off"), "--method", "fixed_circle",
                 "--weights", "mean_value", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "area error E_S" in text and "flipped faces   0" in text
    doc = json.loads(out.read_text())
    assert len(doc["uv"]) == 299 and doc["method"]["method"] == "fixed_circle"


def test_cli_bad_mesh_exit_2_no_traceback(tmp_path):
    tetra = tmp_path / "tetra.off"  # closed: no boundary to open it along
    tetra.write_text("OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n"
                     "3 0 2 1\n3 0 1 3\n3 1 2 3\n3 0 3 2\n")
    proc = subprocess.run([sys.executable, "-m", "flatten_core.cli", str(tetra)],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "error [mesh_closed]" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("args, code", [
    (["missing.obj"], "unreadable_file"),
    (["mesh.step"], "unsupported_format"),
])
def test_cli_bad_file(args, code, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mesh.step").write_text("ISO-10303-21;")
    assert main(args) == 2
    assert f"[{code}]" in capsys.readouterr().err


def test_cli_bad_json(tmp_path, capsys):
    path = tmp_path / "bad.json"
    path.write_text('{"vertices": [[0, 0, 0]], "faces": [[0, 1, 2]]}')
    assert main([str(path)]) == 2
    assert "[index_out_of_range]" in capsys.readouterr().err


def test_cli_bad_n_v_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as info:
        main([str(DATA / "nefertiti.off"), "--n-v", "many"])
    assert info.value.code == 2


def test_cli_option_names_are_flatten_options_fields():
    """One name per option: every FlattenOptions field is a CLI dest, with its default."""
    args = build_parser().parse_args(["x.obj"])
    assert options_from_args(args) == FlattenOptions()


def test_cli_relax_flags_reach_the_options():
    args = build_parser().parse_args([
        "mesh.off", "--method", "lscm", "--relax", "arap", "--relax-iterations", "7",
        "--relax-tolerance", "1e-3", "--relax-start", "method", "--radius", "auto"])
    opts = options_from_args(args)
    assert (opts.method, opts.relax, opts.relax_iterations, opts.relax_tolerance,
            opts.relax_start, opts.radius) == ("lscm", "arap", 7, 1e-3, "method", "auto")


def test_cli_json_output_carries_the_relax_report(tmp_path, capsys):
    src = tmp_path / "patch.json"
    src.write_text(json.dumps({
        "vertices": [[0, 0, 0], [1, 0, 0.2], [1, 1, 0], [0, 1, 0.1], [0.5, 0.5, 0.4]],
        "faces": [[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]]}))
    assert main([str(src), "--relax", "arap", "-o", "-"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["relax"]["energy"] == "arap"
    assert doc["relax"]["final_energy"] <= doc["relax"]["initial_energy"]
    assert doc["metrics"]["flipped_faces"] == 0


def test_cli_bad_relax_tolerance_exits_2(tmp_path, capsys):
    assert main(["missing.off", "--relax-tolerance", "2"]) == 2
    assert "relax_tolerance" in capsys.readouterr().err


def test_console_script_process_matches_main_with_argv(tmp_path):
    # argv None (the console script's own process) tunes malloc, defers numpy's unused
    # submodules and ends the process itself: the document is the one main(argv) writes,
    # the deferred modules stay unloaded, and reading one afterwards imports it for real.
    ours, theirs = tmp_path / "process.json", tmp_path / "argv.json"
    args = [str(DATA / "nefertiti.off"), "--relax", "none", "-q"]
    code = (
        "import sys\n"
        "from flatten_core import cli\n"
        "from flatten_core.cli import _NUMPY_EXTRAS, main\n"
        "ended = []\n"
        "cli._exit_now = ended.append  # the process goes on, to be inspected\n"
        f"sys.argv = ['flatten-mesh', *{args!r}, '-o', {str(ours)!r}]\n"
        "assert main() == 0 and ended == [0]\n"
        "lazy = [n for n in _NUMPY_EXTRAS if type(sys.modules['numpy.' + n]).__name__ "
        "== '_LazyModule']\n"
        "assert {'f2py', 'testing'} <= set(lazy), lazy\n"
        "import numpy as np\n"
        "np.testing.assert_array_equal(np.zeros(2), np.zeros(2))\n"
        "assert type(sys.modules['numpy.testing']).__name__ == 'module'\n")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=str(ROOT))
    assert main([*args, "-o", str(theirs)]) == 0
    a, b = json.loads(ours.read_text()), json.loads(theirs.read_text())
    for doc in (a, b):
        doc.pop("timings_ms")
    assert a == b


@pytest.mark.parametrize(("args", "status"), [(["--relax", "none"], 0),
                                              (["--n-v", "2"], 2)])
def test_console_script_exit_status_and_output(tmp_path, args, status):
    # The console script ends its process itself (no interpreter teardown): the status,
    # the summary on stdout and the file are all there.
    out = tmp_path / "out.json"
    proc = subprocess.run([sys.executable, "-c", "import sys\nfrom flatten_core.cli import "
                           "main\nsys.exit(main())", str(DATA / "nefertiti.off"), *args,
                           "-o", str(out)], capture_output=True, text=True, cwd=str(ROOT))
    assert proc.returncode == status, proc.stderr
    if status == 0:
        assert "area error E_S" in proc.stdout and "wrote" in proc.stdout
        assert len(json.loads(out.read_text())["uv"]) == 299
    else:
        assert "flatten-mesh: error [" in proc.stderr and not out.exists()


def test_cli_seam_options_reach_the_core():
    parser = build_parser()
    args = parser.parse_args(["x.off", "--max-strain", "0.05", "--max-pieces", "8",
                              "--seam-tolerance", "none", "--notch-spacing", "0"])
    options = options_from_args(args)
    assert options.seam_tolerance is None and options.notch_spacing == 0.0
    args = parser.parse_args(["x.off", "--seam-tolerance", "0.002", "--notch-spacing", "auto"])
    options = options_from_args(args)
    assert options.seam_tolerance == 0.002 and options.notch_spacing == "auto"
    assert FlattenOptions().seam_tolerance == options_from_args(
        parser.parse_args(["x.off"])).seam_tolerance == 0.005
