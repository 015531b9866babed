"""The benchmark scripts that write docs, run at a small size: a renamed option or result
field breaks here, not in the next study."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from flatten_core import Mesh, shapes
from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_darts  # noqa: E402


def test_overlap_share_counts_area_lying_twice():
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    assert bench_darts.overlap_share(uv, np.array([[0, 1, 2], [1, 3, 2]])) == 0.0
    folded = uv.copy()
    folded[3] = [0.5, 0.0]  # the second triangle laid inside the first, same orientation
    share = bench_darts.overlap_share(folded, np.array([[0, 1, 2], [1, 2, 3]]))
    assert share == pytest.approx(0.25 / 0.75)  # areas 0.5 and 0.25, union 0.5


def test_the_darts_study_writes_a_row_and_keeps_the_reading(tmp_path):
    mesh = Mesh.from_arrays(*shapes.sphere_cap(n=10, half_angle=1.0))
    row, result = bench_darts.run("sphere_cap", mesh, 0.05, None)
    assert row["met"] is result.metrics.limit_met and row["flips"] == 0
    assert row["darts"] == (0 if result.cut is None else len(result.cut.darts))
    assert 0.0 <= row["overlap"] < 1.0 and row["cones"] >= 0 and row["saddles"] >= 0
    out = tmp_path / "darts.md"
    out.write_text("an earlier table\n\n## Reading\n\nkept by hand\n", encoding="utf-8")
    bench_darts.report([row], out)
    text = out.read_text(encoding="utf-8")
    assert "| sphere_cap | " in text and "an earlier table" not in text
    assert text.endswith("## Reading\n\nkept by hand\n")
