"""The client's models agree with openapi/openapi.json: each model has its component's
properties, no more and no fewer, the same required fields and the same types, so a
change to the service's schema fails here until the client follows."""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import types
import typing
from typing import Any

import pytest

from flatten_client import models
from tests.conftest import ROOT

OPENAPI = json.loads((ROOT / "openapi" / "openapi.json").read_text(encoding="utf-8"))
COMPONENTS = OPENAPI["components"]["schemas"]
_SCALARS = {str: "string", int: "integer", float: "number", bool: "boolean",
            dt.datetime: "date-time"}


def _schema_type(schema: Any) -> Any:
    """A JSON Schema as a comparable value (ignoring titles, descriptions, lengths)."""
    if schema is True or schema == {} or set(schema) <= {"title", "description", "default"}:
        return "any"
    if "$ref" in schema:
        return schema["$ref"].rsplit("/", 1)[1]
    if "anyOf" in schema:
        return frozenset(_schema_type(s) for s in schema["anyOf"])
    if "const" in schema:
        return ("enum", frozenset([schema["const"]]))
    if "enum" in schema:
        return ("enum", frozenset(schema["enum"]))
    kind = schema["type"]
    if kind == "array":
        return ("array", _schema_type(schema["items"]))
    if kind == "object":
        return ("object", _schema_type(schema.get("additionalProperties", True)))
    if kind == "string" and schema.get("format") == "date-time":
        return "date-time"
    return kind


def _hint_type(tp: Any) -> Any:
    """A type hint as the value :func:`_schema_type` gives its schema."""
    if tp is Any:
        return "any"
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        return frozenset("null" if a is type(None) else _hint_type(a) for a in args)
    if origin is typing.Literal:
        return ("enum", frozenset(args))
    if origin is list:
        return ("array", _hint_type(args[0]))
    if origin is dict:
        return ("object", _hint_type(args[1]))
    if dataclasses.is_dataclass(tp):
        return tp.__name__
    return _SCALARS[tp]


@pytest.mark.parametrize("name", sorted(models.MODELS))
def test_model_matches_its_openapi_component(name):
    cls, component = models.MODELS[name], COMPONENTS[name]
    fields = {f.name: f for f in dataclasses.fields(cls)}
    properties = component["properties"]
    assert set(fields) == set(properties), f"{name}: client {sorted(fields)}, " \
                                           f"service {sorted(properties)}"
    required = {n for n, f in fields.items() if f.default is dataclasses.MISSING
                and f.default_factory is dataclasses.MISSING}
    assert required == set(component.get("required", [])), name
    hints = typing.get_type_hints(cls)
    for field, schema in properties.items():
        assert _hint_type(hints[field]) == _schema_type(schema), f"{name}.{field}"


def test_every_response_component_has_a_model():
    """Every schema a route answers with (200/202, and the problem of every error) is one
    of the client's models: none is left to raw dicts."""
    answered = set()
    for path in OPENAPI["paths"].values():
        for operation in path.values():
            for response in operation["responses"].values():
                for content in response.get("content", {}).values():
                    ref = content.get("schema", {}).get("$ref")
                    if ref:
                        answered.add(ref.rsplit("/", 1)[1])
    assert answered and answered <= set(models.MODELS), answered - set(models.MODELS)


def test_formats_are_the_format_parameter_choices():
    parameter = next(p for p in OPENAPI["paths"]["/v1/flatten"]["post"]["parameters"]
                     if p["name"] == "format")
    choices = [s for s in parameter["schema"]["anyOf"] if "enum" in s][0]["enum"]
    assert list(models.FORMATS) == choices


def test_job_statuses_are_the_job_info_choices():
    assert list(models.JOB_STATUSES) == COMPONENTS["JobInfo"]["properties"]["status"]["enum"]


def test_hint_type_catches_a_drifted_model():
    """The comparison sees a changed type, a missing field and a field made optional."""
    @dataclasses.dataclass(frozen=True)
    class Drifted:
        type: str
        title: str
        status: float  # integer in the schema
        detail: str
        instance: str
        code: str | None = None  # required in the schema
        details: dict[str, Any] | None = None
        errors: list[dict[str, Any]] | None = None

    properties = COMPONENTS["Problem"]["properties"]
    hints = typing.get_type_hints(Drifted)
    assert _hint_type(hints["status"]) != _schema_type(properties["status"])
    assert _hint_type(hints["code"]) != _schema_type(properties["code"])
    assert _hint_type(hints["details"]) == _schema_type(properties["details"])


def test_from_dict_builds_nested_models_and_ignores_unknown_keys():
    job = models.from_dict(models.JobInfo, {
        "id": "a1", "status": "failed", "kind": "json", "created_at": "2026-01-02T03:04:05Z",
        "attempts": 1, "cancel_requested": False, "status_url": "/v1/jobs/a1",
        "result_url": "/v1/jobs/a1/result", "progress": 1, "added_later": [1, 2],
        "error": {"type": "urn:x:mesh_not_disk", "title": "t", "status": 422, "detail": "d",
                  "instance": "/v1/jobs", "code": "mesh_not_disk"}})
    assert job.created_at == dt.datetime(2026, 1, 2, 3, 4, 5, tzinfo=dt.timezone.utc)
    assert isinstance(job.error, models.Problem) and job.error.code == "mesh_not_disk"
    assert job.progress == 1.0 and isinstance(job.progress, float)
    assert job.done and not hasattr(job, "added_later")
    with pytest.raises(TypeError):
        models.from_dict(models.JobInfo, {"id": "a1"})
