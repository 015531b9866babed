"""Property tests: on generated disks the barycentric maps never fold and stay finite.

Tutte/Floater: interior vertices as convex combinations (positive weights) of their
neighbours, boundary on a convex polygon, give an embedding. Both of our boundaries are
convex (the virtual polygon; the circle), so every generated disk must map flip-free.
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from flatten_core import FlattenOptions, Mesh, errors, flatten
from tests.meshgen import bent_strip, delaunay_disk, grid_patch, polar_disk

HEIGHTS = [
    None,
    lambda x, y: 0.3 * np.sin(2 * x) * np.cos(2 * y),
    lambda x, y: np.sqrt(np.maximum(4.0 - x ** 2 - y ** 2, 0.0)),  # sphere cap
    lambda x, y: 0.5 * (x ** 2 - y ** 2),  # saddle
]


@st.composite
def disk_meshes(draw):
    kind = draw(st.sampled_from(["polar", "grid", "bent", "delaunay"]))
    seed = draw(st.integers(0, 2 ** 31 - 1))
    height = HEIGHTS[draw(st.integers(0, len(HEIGHTS) - 1))]
    irregular = draw(st.booleans())
    rng = np.random.default_rng(seed) if irregular else None
    if kind == "polar":
        amp = draw(st.sampled_from([0.0, 0.2, 0.45]))  # convex, then ever less convex
        v, f = polar_disk(draw(st.integers(2, 7)), draw(st.integers(6, 30)), amp=amp,
                          k=draw(st.integers(2, 7)), rng=rng, jitter=0.8, height=height)
    elif kind == "grid":
        v, f = grid_patch(draw(st.integers(1, 12)), draw(st.integers(1, 12)), height=height,
                          rng=rng, jitter=0.6)
    elif kind == "bent":  # a C-shaped outline: not star-shaped about its centre
        v, f = bent_strip(draw(st.integers(4, 20)), draw(st.integers(1, 5)),
                          sweep_deg=draw(st.floats(90.0, 340.0)), rng=rng, height=height)
    else:
        v, f = delaunay_disk(draw(st.integers(0, 80)), draw(st.integers(3, 40)),
                             np.random.default_rng(seed), height=height)
    return v, f


OPTIONS = [
    FlattenOptions(method="virtual_boundary", weights=w, n_v=n, relax="none")
    for w in ["inverse_distance", "uniform", "mean_value"] for n in ["auto", 8, 200]
] + [
    FlattenOptions(method="fixed_circle", weights=w, relax="none")
    for w in ["inverse_distance", "uniform", "mean_value"]
]


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(disk_meshes(), st.sampled_from(OPTIONS))
def test_maps_are_flip_free_and_finite(mesh_arrays, options):
    v, f = mesh_arrays
    try:
        mesh = Mesh.from_arrays(v, f)
    except errors.MeshError as exc:  # a generator may make a sliver; never a non-disk
        assert exc.code == "degenerate_faces", exc.message
        event("degenerate generated mesh")
        return
    event("flattened")
    result = flatten(mesh, options)
    assert np.isfinite(result.uv).all()
    assert result.metrics.flipped_faces == 0
    if result.augmented is not None:  # the whole augmented map is an embedding too
        from flatten_core.metrics import flipped_faces
        assert flipped_faces(result.augmented_uv, result.augmented.faces) == 0
