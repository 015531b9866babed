"""A job's stored result keeps holes and patches: every format answers as the sync route."""

from __future__ import annotations

import numpy as np
import orjson

from flatten_core import FlattenOptions, document, flatten_arrays
from flatten_core.export import formats
from flatten_core.export.options import ExportOptions
from service.work import pack_result, unpack_result
from tests.meshgen import plate_with_holes
from tests.service.meshes import sheet


def _part():
    """A plate with two holes, a sheet, and a closed tetrahedron (skipped)."""
    v1, f1 = plate_with_holes(12, 12, ((0.3, 0.3, 0.12), (0.7, 0.6, 0.15)))
    v2, f2 = sheet(5)
    tet = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float) + 9
    tf = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    v = np.vstack([v1, v2 + [3, 0, 0], tet])
    f = np.vstack([f1, f2 + len(v1), tf + len(v1) + len(v2)])
    return flatten_arrays(v, f, options=FlattenOptions(relax="none", skip_bad_patches=True))


def test_stored_result_of_patches_with_holes_round_trips():
    result = _part()
    assert len(result.patches) == 2 and len(result.skipped) == 1 and len(result.loops) == 4
    export = ExportOptions(seam_allowance=0.02)
    back, base, export_back, _ = unpack_result(pack_result(result, 1, export, {}))
    assert base == 1 and export_back == export
    for a, b in zip(back.loops, result.loops, strict=True):
        np.testing.assert_array_equal(a, b)
    assert back.skipped == result.skipped
    for a, b in zip(back.patches, result.patches, strict=True):
        assert a.number == b.number and a.faces.tolist() == b.faces.tolist()
        np.testing.assert_array_equal(a.vertices, b.vertices)
        assert a.metrics.summary() == b.metrics.summary()
        assert a.placement.summary() == b.placement.summary()
    sync, stored = (orjson.loads(document.encode(r, 1)) for r in (result, back))
    assert stored == sync
    assert stored["loops"][0][0] == int(result.loops[0][0]) + 1  # the answer's index base
    for fmt in ("svg", "glb"):
        assert formats.write(back, fmt, export) == formats.write(result, fmt, export)
