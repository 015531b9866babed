"""GET /v1/methods lists the core's methods and options with their defaults and ranges."""

from __future__ import annotations

import dataclasses

from flatten_core.export.options import ExportOptions
from flatten_core.pipeline import METHODS, FlattenOptions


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
    assert params["n_v"]["minimum"] == 3
    export = body["export_parameters"]
    assert list(export) == list(ExportOptions.field_names())
    for name, default in dataclasses.asdict(ExportOptions()).items():
        assert export[name]["default"] == default
