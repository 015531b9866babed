"""The API's option schema is FlattenOptions: same fields, choices and defaults."""

from __future__ import annotations

import dataclasses
import typing
from typing import get_args

import numpy as np
import pytest

from flatten_core import errors, flatten_arrays
from flatten_core.cli import build_parser
from flatten_core.export.options import ExportOptions
from flatten_core.metrics import Metrics
from flatten_core.pipeline import METHODS, FlattenOptions
from service.schemas import (
    EXPORT_RANGES,
    OPTION_RANGES,
    SURF1_EXAMPLE,
    ExportParams,
    FileParams,
    FlattenParams,
    FlattenRequest,
    JsonParams,
    MethodUsed,
    MetricsSummary,
    method_descriptions,
)
from tests.conftest import SURF1_FACES, SURF1_VERTICES


def _literal_values(tp) -> set:
    """Every Literal value inside a (possibly union) annotation."""
    if typing.get_origin(tp) is typing.Literal:
        return set(get_args(tp))
    return set().union(*(_literal_values(a) for a in get_args(tp))) if get_args(tp) else set()


def test_params_fields_equal_flatten_options_fields():
    names = list(FlattenOptions.field_names())
    export = list(ExportOptions.field_names())
    assert not set(names) & set(export)  # one name, one option
    assert list(FlattenParams.model_fields) == names
    assert list(ExportParams.model_fields) == export
    both = set(names) | set(export)
    assert set(JsonParams.model_fields) == both | {"index_base"}
    assert set(FlattenRequest.model_fields) == both | {"index_base", "vertices", "faces"}
    assert set(FileParams.model_fields) == both | {"index_base", "file_type"}
    assert list(MethodUsed.model_fields) == names


@pytest.mark.parametrize("core, params", [(FlattenOptions, FlattenParams),
                                          (ExportOptions, ExportParams)])
def test_params_defaults_equal_core_defaults(core, params):
    defaults = dataclasses.asdict(core())
    assert params().model_dump() == defaults
    schema = params.model_json_schema()["properties"]
    for name, value in defaults.items():
        assert schema[name]["default"] == value, name
        assert schema[name].get("description"), name


@pytest.mark.parametrize("core, params", [(FlattenOptions, FlattenParams),
                                          (ExportOptions, ExportParams)])
def test_params_choices_equal_core_literals(core, params):
    hints = typing.get_type_hints(core)
    schema = params.model_json_schema()["properties"]
    for name, tp in hints.items():
        choices = _literal_values(tp)
        if not choices:
            continue
        documented = set()
        for branch in schema[name].get("anyOf", [schema[name]]):
            documented |= set(branch.get("enum", [])) | (
                {branch["const"]} if "const" in branch else set())
        assert documented == choices, name


def test_params_methods_are_the_core_methods():
    assert set(get_args(typing.get_type_hints(FlattenOptions)["method"])) == set(METHODS)


def test_params_agree_with_cli_options():
    dests = {a.dest for a in build_parser()._actions}
    assert set(FlattenOptions.field_names()) <= dests


def test_params_every_value_the_core_accepts_validates():
    for method in METHODS:
        for n_v in ("auto", 3, 64):
            params = FlattenParams.model_validate({"method": method, "n_v": n_v})
            assert FlattenOptions(**params.model_dump()).n_v == n_v


def test_option_ranges_match_core_validation():
    assert OPTION_RANGES["n_v"] == {"minimum": 3}
    FlattenOptions(n_v=3)
    with pytest.raises(errors.InvalidOption):
        FlattenOptions(n_v=2)
    FlattenOptions(radius=1e-9)
    for bad in (0.0, -1.0):
        with pytest.raises(errors.InvalidOption):
            FlattenOptions(radius=bad)
    schema = FlattenParams.model_json_schema()["properties"]
    assert schema["n_v"]["minimum"] == 3
    assert schema["radius"]["exclusiveMinimum"] == 0


def test_export_ranges_match_core_validation():
    lo, hi = EXPORT_RANGES["image_width"]["minimum"], EXPORT_RANGES["image_width"]["maximum"]
    for name in ("image_width", "image_height"):
        ExportOptions(**{name: lo})
        ExportOptions(**{name: hi})
        for bad in (lo - 1, hi + 1):
            with pytest.raises(errors.InvalidOption):
                ExportOptions(**{name: bad})
    ExportOptions(seam_allowance=0.0)
    with pytest.raises(errors.InvalidOption):
        ExportOptions(seam_allowance=-1e-9)


def test_method_descriptions_cover_every_method():
    descriptions = method_descriptions()
    assert list(descriptions) == list(METHODS)
    assert "virtual boundary" in descriptions["virtual_boundary"]


def test_metrics_summary_model_equals_metrics_summary():
    result = flatten_arrays(SURF1_VERTICES, SURF1_FACES, 1)
    assert set(MetricsSummary.model_fields) == set(result.metrics.summary())
    MetricsSummary.model_validate(result.metrics.summary())
    scalar = {f.name for f in dataclasses.fields(Metrics)
              if typing.get_type_hints(Metrics)[f.name] in (float, int, float | None,
                                                             bool | None)}
    assert scalar == set(MetricsSummary.model_fields)
    limited = flatten_arrays(SURF1_VERTICES, SURF1_FACES, 1,
                             FlattenOptions(max_strain=0.5)).metrics.summary()
    assert MetricsSummary.model_validate(limited).max_strain == 0.5
    assert isinstance(limited["limit_met"], bool)


def test_surf1_example_is_the_papers_surf1():
    np.testing.assert_array_equal(SURF1_EXAMPLE["vertices"], SURF1_VERTICES)
    np.testing.assert_array_equal(SURF1_EXAMPLE["faces"], SURF1_FACES)
    assert SURF1_EXAMPLE["index_base"] == 1
    FlattenRequest.model_validate(SURF1_EXAMPLE)


def test_request_rejects_index_base_two():
    with pytest.raises(ValueError):
        JsonParams.model_validate({"index_base": 2})
