"""GET /v1/methods lists the core's methods and options with their defaults and ranges."""

from __future__ import annotations

import dataclasses

from flatten_core.export.options import MAX_IMAGE_SIDE, MAX_SEAM_ALLOWANCE, ExportOptions
from flatten_core.pipeline import MAX_N_V, METHODS, FlattenOptions
from service.schemas import MAX_RELAX_ITERATIONS


def test_methods_lists_core_methods_and_parameters(client):
    r = client.get("/v1/methods")
    assert r.status_code == 200
    body = r.json()
    assert [m["name"] for m in body["methods"]] == list(METHODS)
    assert all(m["description"] for m in body["methods"])
    params = body["parameters"]
    assert list(params) == list(FlattenOptions.field_names())
    for name, default in dataclasses.asdict(FlattenOptions()).items():
        assert params[name]["default"] == default
    assert params["method"]["enum"] == list(METHODS)
    number = next(b for b in params["n_v"]["anyOf"] if b.get("type") == "integer")
    assert (number["minimum"], number["maximum"]) == (3, MAX_N_V)
    assert params["relax_iterations"]["maximum"] == MAX_RELAX_ITERATIONS
    export = body["export_parameters"]
    assert list(export) == list(ExportOptions.field_names())
    for name, default in dataclasses.asdict(ExportOptions()).items():
        assert export[name]["default"] == default
    assert export["image_width"]["maximum"] == MAX_IMAGE_SIDE
    assert export["seam_allowance"]["maximum"] == MAX_SEAM_ALLOWANCE
