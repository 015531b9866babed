"""Property: whatever JSON the request schema admits, and whatever corrupted file is
uploaded, the answer is 200 or a 4xx problem whose code has that status in the error
table; never a 5xx.

The options are drawn from their own JSON Schema (``GET /v1/methods`` publishes the same),
so a bound added to an option is exercised at once. Values that are admitted but only
slow (thousands of virtual nodes or release iterations, multi-megapixel pictures) are
capped here to keep the run short; that they are bounded at all is tested in
``test_limits.py``.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from service.errors import STATUS_BY_CODE
from service.schemas import ExportParams, FlattenParams
from tests.core.test_io_properties import FILES, corrupted
from tests.service.meshes import sheet

#: Caps of this test only (see the module docstring): option -> largest value drawn.
FAST = {"n_v": 200, "relax_iterations": 30, "image_width": 400, "image_height": 400,
        "darts": 3}


def _number(schema: dict[str, Any], name: str, integer: bool) -> st.SearchStrategy:
    lo = schema.get("minimum", schema.get("exclusiveMinimum"))
    hi = schema.get("maximum", schema.get("exclusiveMaximum"))
    hi = min(hi, FAST[name]) if name in FAST and hi is not None else hi
    if integer:
        return st.integers(lo, hi)
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False,
                     exclude_min="exclusiveMinimum" in schema,
                     exclude_max="exclusiveMaximum" in schema)


def from_schema(schema: dict[str, Any], name: str) -> st.SearchStrategy:
    """Values one option's JSON Schema admits (the keywords our schemas use)."""
    if "anyOf" in schema:
        return st.one_of([from_schema(branch, name) for branch in schema["anyOf"]])
    if "enum" in schema:
        return st.sampled_from(schema["enum"])
    if "const" in schema:
        return st.just(schema["const"])
    kind = schema.get("type")
    if kind in ("integer", "number"):
        return _number(schema, name, kind == "integer")
    if kind == "boolean":
        return st.booleans()
    if kind == "null":
        return st.none()
    if kind == "array" and "prefixItems" in schema:  # a fixed-length list (grain)
        return st.tuples(*(from_schema(item, name) for item in schema["prefixItems"])
                         ).map(list)
    raise AssertionError(f"{name}: no strategy for {schema}")


def options() -> st.SearchStrategy:
    """Any subset of the options; ``relax_iterations`` always (the default 500 of the
    default release is the slow part of a request)."""
    props = {**FlattenParams.model_json_schema()["properties"],
             **ExportParams.model_json_schema()["properties"]}
    return st.fixed_dictionaries(
        {"relax_iterations": from_schema(props.pop("relax_iterations"), "relax_iterations")},
        optional={name: from_schema(schema, name) for name, schema in props.items()})


FINITE = st.floats(allow_nan=False, allow_infinity=False)
SMALL = st.floats(-10, 10, allow_nan=False)
MESHES = [sheet(k) for k in (3, 4, 6)]


@st.composite
def requests(draw) -> dict[str, Any]:
    """A request the schema admits: a small valid mesh (mostly) or arbitrary arrays."""
    body = draw(options())
    if draw(st.booleans()):
        v, f = draw(st.sampled_from(MESHES))
        body["vertices"], body["faces"] = v.tolist(), (f + body.get("index_base", 0)).tolist()
    else:
        coord = draw(st.sampled_from([FINITE, SMALL]))
        body["vertices"] = draw(st.lists(st.lists(coord, min_size=3, max_size=3),
                                         max_size=12))
        body["faces"] = draw(st.lists(st.lists(st.integers(-2, 2 ** 64), min_size=3,
                                               max_size=3), max_size=12))
    return body


def _is_answer(r) -> None:
    event(f"status {r.status_code}")
    if r.status_code == 200:
        return
    assert 400 <= r.status_code < 500, r.text
    assert r.headers["content-type"] == "application/problem+json", r.text
    problem = r.json()
    assert STATUS_BY_CODE[problem["code"]] == r.status_code == problem["status"], r.text
    assert problem["detail"]


FORMATS = st.sampled_from(["json", "json", "glb", "dxf", "svg", "png"])


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(body=requests(), fmt=FORMATS)
def test_any_admitted_json_request_is_answered(client, body, fmt):
    content = json.dumps(body).encode()  # stdlib: also integers past 64 bits
    r = client.post(f"/v1/flatten?format={fmt}", content=content,
                    headers={"Content-Type": "application/json"})
    _is_answer(r)
    if r.status_code == 200 and fmt == "json":
        assert np.isfinite(np.array(r.json()["uv"], dtype=float)).all()


def _form(values: dict[str, Any]) -> dict[str, str]:
    """Form fields as a browser sends them: text."""
    return {k: json.dumps(v) if isinstance(v, bool) else str(v) for k, v in values.items()
            if v is not None}


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(case=st.one_of(corrupted(), st.sampled_from(sorted(FILES)).map(FILES.get)),
       opts=options(), named=st.booleans())
def test_any_upload_is_answered(client, case, opts, named):
    file_type, data = case
    opts.pop("file_type", None)
    fields = _form(opts)
    name = f"mesh.{file_type}"
    if not named:
        name, fields["file_type"] = "upload.bin", file_type
    r = client.post("/v1/flatten/file", files={"file": (name, data)}, data=fields)
    _is_answer(r)
