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


def test_the_darts_study_writes_a_row_in_pieces(tmp_path):
    mesh = Mesh.from_arrays(*shapes.saddle(n=12, curvature=0.8))
    row, result = bench_darts.run("saddle", mesh, 0.03, None, max_pieces=8)  # (one piece
    # meets 0.05)
    assert row["max_pieces"] == 8 and row["pieces"] == result.cut.pieces >= 2
    assert row["seam_ratio"] == pytest.approx(result.cut.seam_length
                                              / result.cut.boundary_length)
    one = {**row, "max_pieces": 1, "pieces": 1, "seam_ratio": 0.0, "met": False}
    out = tmp_path / "darts.md"
    bench_darts.report([one, row], out)
    text = out.read_text(encoding="utf-8")
    assert f"| {row['pieces']} of 8 | {row['seam_ratio']:.3f} |" in text
    assert "In one piece: limit met on 0 of 1 runs" in text and "in pieces: on 1 of 1" in text
