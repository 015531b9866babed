"""FlattenOptions validation and the pipeline's auto parameters and relax report."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flatten_core import FlattenOptions, Mesh, document, errors, flatten, shapes
from flatten_core.maps.initial import AUTO_RADIUS_FACTORS
from tests.conftest import flattened


@pytest.mark.parametrize("bad", [
    dict(relax="stretch"), dict(relax_iterations=-1), dict(relax_iterations=2.5),
    dict(relax_iterations=True), dict(relax_tolerance=0.0), dict(relax_tolerance=1.5),
    dict(relax_tolerance=float("nan")), dict(method="slim"), dict(radius="big"),
])
def test_options_reject_bad_values(bad):
    with pytest.raises(errors.InvalidOption) as info:
        FlattenOptions(**bad)
    assert info.value.details["option"] == next(iter(bad))


def test_auto_picks_the_measured_best_candidate():
    mesh = Mesh.from_arrays(*shapes.sphere_cap(n=12))
    result = flatten(mesh, FlattenOptions(n_v="auto", radius="auto", relax="none"))
    tried = result.auto_tried
    assert len(tried) == len(AUTO_RADIUS_FACTORS) + 2
    best = min(tried, key=tried.get)
    assert best == f"n_v={result.options['n_v']},radius={result.options['radius']:.6g}"
    m = result.metrics
    assert m.area_error + m.shape_error == pytest.approx(tried[best])
    # a fixed n_v and radius solve once
    fixed = flatten(mesh, FlattenOptions(n_v=32, radius="default", relax="none"))
    assert fixed.auto_tried is None


def test_document_carries_the_relax_report():
    mesh = Mesh.from_arrays(*shapes.saddle(n=8))
    # the full release: the default's (about 5x the map's time) can end before its first
    # iteration on a loaded machine
    doc = json.loads(document.encode(flatten(mesh, FlattenOptions(relax_time_limit="none"))))
    rep = doc["relax"]
    assert rep["energy"] == "metric" and rep["iterations"] >= 1
    assert rep["start"] in ("virtual_boundary", "fixed_circle", "lscm")
    assert set(doc["method"]) == set(FlattenOptions.field_names())
    assert rep["final_energy"] < rep["initial_energy"]
    assert rep["boundary_overlaps"] is False
    assert doc["metrics"]["flipped_faces"] == 0
    none = json.loads(document.encode(flatten(mesh, FlattenOptions(relax="none"))))
    assert none["relax"] is None


#: Stages that hold re-flattenings whose own stages are listed beside them.
_ENCLOSING = ("pieces", "darts", "total")


@pytest.mark.parametrize("shape, options", [
    ("saddle", dict(max_strain=0.05, max_pieces=8)),  # a saddle in pieces
    ("deep_cap", dict(max_strain=0.05, darts="auto")),  # a deep cap darted
])
def test_timings_total_covers_every_stage(shape, options):
    # total is the whole call: never less than the cutting stages nor the other stages'
    # sum (it once left the pieces stage out). The flattenings are
    # test_pieces's and test_darts's (tests.conftest.flattened).
    t = flattened(shape, FlattenOptions(**options)).timings_ms
    cutting = "pieces" if "max_pieces" in options else "darts"
    assert cutting in t
    assert t["total"] >= t[cutting]
    assert t["total"] >= max(v for k, v in t.items() if k != "total")
    assert t["total"] >= sum(v for k, v in t.items() if k not in _ENCLOSING) - 1e-2


def test_timings_total_of_several_patches_in_pieces():
    # two saddles, each in pieces: total covers both patches' pieces stages
    v, f = shapes.saddle(n=10, curvature=0.8)
    both = Mesh.from_arrays(np.vstack([v, v + [5.0, 0.0, 0.0]]), np.vstack([f, f + len(v)]))
    t = flatten(both, FlattenOptions(max_strain=0.05, max_pieces=4)).timings_ms
    assert {"pieces", "layout"} <= set(t)
    assert t["total"] >= t["pieces"]
    assert t["total"] >= sum(v for k, v in t.items() if k not in _ENCLOSING) - 1e-2


def test_timings_split_assembly_from_the_solve():
    # The benchmark's solve share reads "solve" alone: the sparse factorisation and solve.
    mesh = Mesh.from_arrays(*shapes.sphere_cap(n=12))
    one = flatten(mesh, FlattenOptions(n_v=32, relax="none")).timings_ms
    assert {"boundary", "assemble", "solve", "metrics"} <= set(one) and "score" not in one
    assert one["total"] >= sum(v for k, v in one.items() if k != "total") - 1e-2
    auto = flatten(mesh, FlattenOptions(n_v="auto", radius="auto", relax="none")).timings_ms
    assert {"assemble", "solve", "score"} <= set(auto)


def test_pattern_does_not_hang_on_whether_numpy_returns_an_array_itself(monkeypatch):
    """Pieces (the Python polish, its stages and the limit's tightening) give the same bits
    whether ``np.ascontiguousarray`` hands back a C-contiguous float64 array itself or a
    new view of it: numpy does the first for a kernel's output when numba compiled the
    kernel in the process, the second when numba loaded it from its disk cache (an equal
    dtype, not numpy's own object), so a fresh host and a warm one must agree."""
    from flatten_core.mesh.io import load_mesh
    from tests.conftest import DATA

    real = np.ascontiguousarray

    def itself(a, dtype=None, **kw):
        if (isinstance(a, np.ndarray) and a.ndim and a.flags.c_contiguous
                and (dtype is None or a.dtype == np.dtype(dtype))):
            return a
        return real(a, dtype=dtype, **kw)

    def view(a, dtype=None, **kw):
        out = real(a, dtype=dtype, **kw)
        return out.view() if out is a else out

    mesh = load_mesh(DATA / "nefertiti.off")
    uvs = []
    for variant in (itself, view):
        monkeypatch.setattr(np, "ascontiguousarray", variant)
        uvs.append(flatten(mesh, FlattenOptions(max_strain=0.1, max_pieces=4)).uv)
    monkeypatch.setattr(np, "ascontiguousarray", real)
    assert uvs[0].tobytes() == uvs[1].tobytes()


@pytest.mark.parametrize("which", ["strip", "surf1"])
def test_auto_n_v_skips_counts_only_where_a_rival_start_has_won(which, surf1):
    """The default's ``n_v="auto"`` stops after its first node count when the fixed
    circle's or LSCM's map scores under RIVAL_SHARE of it (a developable strip: LSCM is
    exact), and tries every count where the virtual boundary competes (Surf1, where it
    wins); every count the full search would try scores above the winning rival."""
    from flatten_core.maps import boundary
    from flatten_core.maps.initial import RIVAL_SHARE, choose_virtual_boundary, patch_loops
    from flatten_core.release.start import rival_starts, start_score

    mesh = (Mesh.from_arrays(*shapes.cylinder_strip()) if which == "strip"
            else Mesh.from_arrays(*surf1, index_base=1))
    options = FlattenOptions()
    result = flatten(mesh, options)
    loops = patch_loops(mesh)
    frame = boundary.fit_frame(mesh.vertices, loops[0], options.frame)
    full = choose_virtual_boundary(mesh, options, frame)[4]
    assert len(full) == 3
    rivals = [start_score(mesh, x, loops)[1]
              for x in rival_starts(mesh, options, loops).values()]
    first = next(iter(full.values()))
    if which == "strip":
        assert min(rivals) < RIVAL_SHARE * first
        assert list(result.auto_tried) == list(full)[:1]
        assert result.relax.start == "lscm" and min(rivals) < min(full.values())
    else:
        assert min(rivals) >= RIVAL_SHARE * first
        assert result.auto_tried == pytest.approx(full)
        assert result.relax.start == "virtual_boundary"


def test_auto_n_v_does_not_try_more_nodes_where_fewer_won():
    """Where max(16, b/2) virtual nodes beat max(64, b), ``n_v="auto"`` does not try twice
    max(64, b): the errors fall and rise again with the node count, and on a steep height
    field (where b/2 wins) the larger count scores worse indeed."""
    mesh = Mesh.from_arrays(*shapes.height_field(n=60))
    result = flatten(mesh, FlattenOptions(relax="none"))
    tried = result.auto_tried
    b = len(mesh.boundary_loop)
    assert len(tried) == 2 and result.options["n_v"] == max(16, b // 2)
    more = flatten(mesh, FlattenOptions(relax="none", n_v=2 * max(64, b),
                                        radius=result.options["radius"])).metrics
    assert more.area_error + more.shape_error > min(tried.values())
