"""What a worker process runs: a request body or file in, the response bytes out.

Parsing, validation, flattening and encoding all happen here, in the worker, so the event
loop only moves bytes. The arrays are parsed by orjson and handed to numpy whole (no
pydantic per element); only the scalar fields go through the pydantic schema. The JSON
response is written by orjson straight from the numpy arrays.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import orjson
from pydantic import ValidationError

from flatten_core import errors as core_errors
from flatten_core.export import flatten_result_glb, formats
from flatten_core.export.formats import OutputFormat
from flatten_core.export.options import ExportOptions
from flatten_core.io import read_arrays
from flatten_core.pipeline import FlattenOptions, FlattenResult, flatten_arrays

from .errors import (
    InvalidJson,
    InvalidRequest,
    MeshTooLarge,
    code_for_field_errors,
    error_from_parts,
)
from .schemas import JsonParams

__all__ = ["Limits", "OutputFormat", "flatten_json", "flatten_file", "encode_json", "options_of",
           "export_options_of", "warm_up"]


@dataclass(frozen=True)
class Limits:
    """Mesh size limits of one request (``FLATTEN_MAX_VERTICES`` / ``_MAX_FACES``)."""

    max_vertices: int
    max_faces: int

    def check(self, n_vertices: int, n_faces: int) -> None:
        """Raise :class:`MeshTooLarge` (413) when a count is over its limit."""
        if n_vertices > self.max_vertices:
            raise MeshTooLarge(
                f"The mesh has {n_vertices} vertices; this service takes at most "
                f"{self.max_vertices} (FLATTEN_MAX_VERTICES).", n_vertices=n_vertices,
                limit=self.max_vertices)
        if n_faces > self.max_faces:
            raise MeshTooLarge(
                f"The mesh has {n_faces} faces; this service takes at most "
                f"{self.max_faces} (FLATTEN_MAX_FACES).", n_faces=n_faces,
                limit=self.max_faces)


def _field_errors(exc: ValidationError, prefix: tuple[str, ...] = ("body",)) -> Exception:
    errors = [{"loc": [*prefix, *e["loc"]], "msg": e["msg"], "type": e["type"]}
              for e in exc.errors(include_url=False, include_context=False,
                                  include_input=False)]
    first = errors[0]
    where = ".".join(str(p) for p in first["loc"][len(prefix):]) or "body"
    return error_from_parts(code_for_field_errors(errors), f"{where}: {first['msg']}",
                            {"errors": errors})


def options_of(params: Any) -> FlattenOptions:
    """The :class:`FlattenOptions` of a validated params model (same field names)."""
    return FlattenOptions(**{name: getattr(params, name)
                             for name in FlattenOptions.field_names()})


def export_options_of(params: Any) -> ExportOptions:
    """The :class:`ExportOptions` of a validated params model (same field names)."""
    return ExportOptions(**{name: getattr(params, name)
                            for name in ExportOptions.field_names()})


def encode_json(result: FlattenResult, index_base: int, extra_ms: dict[str, float]) -> bytes:
    """The ``FlattenResponse`` document, serialised from the arrays by orjson."""
    uv = np.ascontiguousarray(result.uv, dtype=np.float64)
    planar = np.column_stack([uv, np.zeros(len(uv))])
    doc = {
        "uv": uv,
        "planar_mesh": {"vertices": planar,
                        "faces": np.ascontiguousarray(result.faces + index_base),
                        "index_base": index_base},
        "metrics": result.metrics.summary(),
        "method": result.options,
        "timings_ms": {**extra_ms, **result.timings_ms},
        "repairs": list(result.mesh.repairs),
        "warnings": list(result.warnings),
    }
    return orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_SERIALIZE_DATACLASS)


def _encode(result: FlattenResult, fmt: OutputFormat, index_base: int,
            extra_ms: dict[str, float], export: ExportOptions) -> bytes:
    """JSON by :func:`encode_json`; every other format by the core's format table."""
    if fmt == "json":
        return encode_json(result, index_base, extra_ms)
    return formats.write(result, fmt, export)


def _count(value: Any) -> int:
    return len(value) if isinstance(value, (list, np.ndarray)) else 0


def warm_up() -> None:
    """Flatten a tiny mesh once, so a fresh worker's first request pays no lazy imports."""
    vertices = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.1], [0.0, 1.0, 0.1], [1.0, 1.0, 0.3]]
    faces = [[0, 1, 3], [0, 3, 2]]
    result = flatten_arrays(vertices, faces, 0, FlattenOptions(n_v=8))
    encode_json(result, 0, {})
    flatten_result_glb(result)


def flatten_json(body: bytes, fmt: OutputFormat, limits: Limits) -> bytes:
    """``POST /v1/flatten``: parse the JSON body, validate, flatten, encode.

    Raises
    ------
    InvalidJson, InvalidRequest, MeshTooLarge, FlattenError
    """
    t0 = time.perf_counter()
    try:
        doc = orjson.loads(body)
    except orjson.JSONDecodeError as exc:
        if "infinity" in str(exc):
            raise core_errors.NonFiniteCoordinates(
                f"A number in the body overflows a double ({exc}); coordinates must be "
                "finite.") from None
        raise InvalidJson(f"The body is not valid JSON: {exc}.") from None
    if not isinstance(doc, dict):
        raise InvalidRequest("The body must be a JSON object with vertices and faces.",
                             errors=[{"loc": ["body"], "msg": "expected an object",
                                      "type": "model_type"}])
    missing = [k for k in ("vertices", "faces") if k not in doc]
    if missing:
        errors = [{"loc": ["body", k], "msg": "Field required", "type": "missing"}
                  for k in missing]
        raise error_from_parts("invalid_array_shape", f"{missing[0]}: Field required",
                               {"errors": errors})
    vertices, faces = doc.pop("vertices"), doc.pop("faces")
    # A JSON [] has no column count; read it as the empty (0, 3) array it means here.
    vertices = np.zeros((0, 3)) if vertices == [] else vertices
    faces = np.zeros((0, 3), dtype=np.int64) if faces == [] else faces
    try:
        params = JsonParams.model_validate(doc)
    except ValidationError as exc:
        raise _field_errors(exc) from None
    options, export = options_of(params), export_options_of(params)
    limits.check(_count(vertices), _count(faces))
    parse_ms = round(1000.0 * (time.perf_counter() - t0), 3)
    result = flatten_arrays(vertices, faces, params.index_base, options)
    return _encode(result, fmt, params.index_base, {"parse": parse_ms}, export)


def flatten_file(data: bytes, file_type: str, options: FlattenOptions, export: ExportOptions,
                 index_base: int, fmt: OutputFormat, limits: Limits) -> bytes:
    """``POST /v1/flatten/file``: read the mesh file, flatten, encode.

    Raises
    ------
    UnsupportedFormat, UnreadableFile, MeshTooLarge, FlattenError
    """
    t0 = time.perf_counter()
    vertices, faces = read_arrays(data, file_type)
    limits.check(len(vertices), len(faces))
    parse_ms = round(1000.0 * (time.perf_counter() - t0), 3)
    result = flatten_arrays(vertices, faces, 0, options)
    return _encode(result, fmt, index_base, {"parse": parse_ms}, export)
