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
    EXPORT_BOUNDS,
    OPTION_BOUNDS,
    SURF1_EXAMPLE,
    ExportParams,
    FileParams,
    FileUpload,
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
    assert set(FileUpload.model_fields) == both | {"index_base", "file_type", "file"}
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


def _number_schema(schema: dict) -> dict:
    """The numeric branch of an option's JSON Schema (``anyOf`` with its choices)."""
    branches = schema.get("anyOf", [schema])
    return next(b for b in branches if b.get("type") in ("integer", "number"))


_KEYWORDS = {"ge": "minimum", "le": "maximum", "gt": "exclusiveMinimum",
             "lt": "exclusiveMaximum"}


@pytest.mark.parametrize("core, params, bounds", [
    (FlattenOptions, FlattenParams, OPTION_BOUNDS), (ExportOptions, ExportParams, EXPORT_BOUNDS)])
def test_every_numeric_option_is_bounded_on_both_sides(core, params, bounds):
    schema = params.model_json_schema()["properties"]
    hints = typing.get_type_hints(core)
    numeric = {name for name, tp in hints.items()
               if tp in (int, float) or {int, float} & set(get_args(tp))}
    assert numeric == set(bounds)
    for name in numeric:
        branch = _number_schema(schema[name])
        assert {"minimum", "exclusiveMinimum"} & set(branch), name
        assert {"maximum", "exclusiveMaximum"} & set(branch), name
        for key, value in bounds[name].items():
            assert branch[_KEYWORDS[key]] == value, (name, key)


def _outside(bound: dict[str, float], integral: bool) -> list[tuple[str, float]]:
    """``(bound keyword, value just outside it)`` for each side of ``bound``."""
    out = []
    for key, value in bound.items():
        if key in ("gt", "lt"):
            out.append((key, value))
        elif integral:
            out.append((key, value - 1 if key == "ge" else value + 1))
        else:
            out.append((key, value - 1e-9 if key == "ge" else value * (1 + 1e-6)))
    return out


#: Caps of the transport alone (the core accepts more: the CLI is not a shared service).
SCHEMA_ONLY = {("relax_iterations", "le"), ("radius", "le"), ("relax_time_limit", "le"),
               ("outline_loop", "le"), ("layout_gap", "le"), ("sheet_width", "le"),
               ("sheet_length", "le"), ("notch_spacing", "le")}
#: Options the core accepts only beside another (darts are cut against a strain limit).
COMPANIONS = {"darts": {"max_strain": 0.1}, "max_pieces": {"max_strain": 0.1},
              "sheet_length": {"layout": "nest", "sheet_width": 1.0}}


@pytest.mark.parametrize("core, params, bounds", [
    (FlattenOptions, FlattenParams, OPTION_BOUNDS), (ExportOptions, ExportParams, EXPORT_BOUNDS)])
def test_bounds_are_enforced_by_schema_and_core(core, params, bounds):
    """Values just outside each bound fail the schema, and the core's own validation
    (except :data:`SCHEMA_ONLY`); the bounds themselves pass both."""
    hints = typing.get_type_hints(core)
    for name, bound in bounds.items():
        integral = hints[name] is int or int in get_args(hints[name])
        for key, value in _outside(bound, integral):
            with pytest.raises(ValueError):
                params.model_validate({name: value})
            if (name, key) not in SCHEMA_ONLY:
                with pytest.raises(errors.InvalidOption):
                    core(**{name: value}, **COMPANIONS.get(name, {}))
        for value in (v for k, v in bound.items() if k in ("ge", "le")):
            assert getattr(params.model_validate({name: value}), name) == value
            core(**{name: value}, **COMPANIONS.get(name, {}))


@pytest.mark.parametrize("value", [float("nan"), float("inf"), "nan", "-inf"])
def test_float_options_refuse_nan_and_infinity(value):
    for name in ("radius", "relax_tolerance"):
        with pytest.raises(ValueError):
            FlattenParams.model_validate({name: value})
    with pytest.raises(ValueError):
        ExportParams.model_validate({"seam_allowance": value})


def test_picture_pixels_are_capped():
    from flatten_core.export.options import MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE

    side = MAX_IMAGE_SIDE
    assert side * side > MAX_IMAGE_PIXELS
    with pytest.raises(ValueError, match="pixels"):
        ExportParams.model_validate({"image_width": side, "image_height": side})
    with pytest.raises(errors.InvalidOption, match="pixels"):
        ExportOptions(image_width=side, image_height=side)
    ExportOptions(image_width=side, image_height=MAX_IMAGE_PIXELS // side)
    ExportParams.model_validate({"image_width": side, "image_height": MAX_IMAGE_PIXELS // side})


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
