"""What a worker process runs: a request body or file in, the response bytes out.

Parsing, validation, flattening and encoding all happen here, in the worker, so the event
loop only moves bytes. The arrays are parsed by orjson and handed to numpy whole (no
pydantic per element); only the scalar fields go through the pydantic schema. The JSON
response is written by orjson straight from the numpy arrays.
"""

from __future__ import annotations

import io
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from pydantic import ValidationError

from flatten_core import errors as core_errors
from flatten_core.darts import CutPattern, Dart
from flatten_core.export import flatten_result_glb, formats
from flatten_core.export.formats import OutputFormat
from flatten_core.export.options import ExportOptions
from flatten_core.mesh import Mesh
from flatten_core.mesh.io import read_arrays
from flatten_core.metrics import measure
from flatten_core.pipeline import FlattenOptions, FlattenResult, flatten_arrays
from flatten_core.release import ReleaseReport

from .errors import (
    InvalidJson,
    InvalidRequest,
    MeshTooLarge,
    code_for_field_errors,
    error_from_parts,
)
from .schemas import JsonParams

__all__ = ["Limits", "OutputFormat", "flatten_json", "flatten_file", "encode_json", "options_of",
           "export_options_of", "warm_up", "flatten_job", "encode_stored", "pack_result",
           "unpack_result"]


@dataclass(frozen=True)
class Limits:
    """Mesh size limits of one request (``FLATTEN_MAX_VERTICES`` / ``_MAX_FACES``), and the
    seconds its release may take at most (``release_seconds``; None: what it asks for)."""

    max_vertices: int
    max_faces: int
    release_seconds: float | None = None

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
    planar_uv = np.ascontiguousarray(result.planar_uv, dtype=np.float64)
    planar = np.column_stack([planar_uv, np.zeros(len(planar_uv))])
    cut = result.cut
    darts = None
    if cut is not None:
        darts = cut.summary()
        for item in darts["items"]:
            item["vertices"] = [i + index_base for i in item["vertices"]]
    doc = {
        "uv": uv,
        "planar_mesh": {"vertices": planar,
                        "faces": np.ascontiguousarray(result.planar_mesh.faces + index_base),
                        "index_base": index_base,
                        "source_vertex": None if cut is None else np.ascontiguousarray(
                            cut.source_vertex + index_base)},
        "metrics": result.metrics.summary(),
        "method": result.options,
        "timings_ms": {**extra_ms, **result.timings_ms},
        "repairs": list(result.mesh.repairs),
        "warnings": list(result.warnings),
        "relax": None if result.relax is None else result.relax.summary(),
        "auto_tried": result.auto_tried,
        "darts": darts,
        "grain_turn": result.grain_turn,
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


def _parse_json(body: bytes, limits: Limits) -> tuple[Any, Any, Any, float]:
    """``(vertices, faces, params, parse_ms)`` of a JSON request body (see flatten_json)."""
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
    limits.check(_count(vertices), _count(faces))
    return vertices, faces, params, round(1000.0 * (time.perf_counter() - t0), 3)


def flatten_json(body: bytes, fmt: OutputFormat, limits: Limits) -> bytes:
    """``POST /v1/flatten``: parse the JSON body, validate, flatten, encode.

    Raises
    ------
    InvalidJson, InvalidRequest, MeshTooLarge, FlattenError
    """
    vertices, faces, params, parse_ms = _parse_json(body, limits)
    options, export = options_of(params), export_options_of(params)
    result = flatten_arrays(vertices, faces, params.index_base, options,
                            time_ceiling=limits.release_seconds)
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
    result = flatten_arrays(vertices, faces, 0, options, time_ceiling=limits.release_seconds)
    return _encode(result, fmt, index_base, {"parse": parse_ms}, export)


# -- asynchronous jobs: a compact result now, any output format later --------------------

def pack_result(result: FlattenResult, index_base: int, export: ExportOptions,
                extra_ms: dict[str, float]) -> bytes:
    """A job's stored result: the arrays (``.npz``, no pickle) and a small JSON header.

    ``vertices (n, 3) float64`` and ``faces (m, 3) int64`` of the validated (repaired)
    mesh, ``uv (n, 2) float64``, and as ``meta`` the options used, timings, repairs,
    warnings, the response's ``index_base`` and the export options: everything every
    output format needs, in about half the bytes of the JSON answer.
    """
    meta = {"index_base": index_base, "export": asdict(export), "options": result.options,
            "timings_ms": {**extra_ms, **result.timings_ms},
            "repairs": list(result.mesh.repairs), "warnings": list(result.warnings),
            "relax": None if result.relax is None else result.relax.summary(),
            "auto_tried": result.auto_tried, "grain_turn": result.grain_turn}
    arrays = {}
    cut = result.cut
    if cut is not None:  # the cut patch: its faces, vertex sources and map, and the darts
        meta["cut"] = {"stop": cut.stop, "boundary_length": cut.boundary_length,
                       "darts": [{"vertices": d.vertices.tolist(),
                                  "planar": d.planar.tolist(), "length": d.length}
                                 for d in cut.darts]}
        arrays = {"cut_faces": cut.mesh.faces, "cut_source": cut.source_vertex,
                  "cut_uv": cut.uv}
    out = io.BytesIO()
    np.savez(out, vertices=result.mesh.vertices, faces=result.mesh.faces, uv=result.uv,
             meta=np.frombuffer(orjson.dumps(meta), dtype=np.uint8), **arrays)
    return out.getvalue()


def unpack_result(data: bytes) -> tuple[FlattenResult, int, ExportOptions, dict[str, float]]:
    """``(result, index_base, export, timings_ms)`` of :func:`pack_result`'s bytes.

    The mesh was validated when the job ran, so it is rebuilt without re-validation; the
    metrics are re-measured from the same arrays (:func:`flatten_core.metrics.measure`,
    deterministic), so every format matches what the synchronous route answers.
    """
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        vertices, faces, uv = npz["vertices"], npz["faces"], npz["uv"]
        meta = orjson.loads(npz["meta"].tobytes())
        cut_arrays = ({k: npz[k] for k in ("cut_faces", "cut_source", "cut_uv")}
                      if "cut" in meta else None)
    vertices.setflags(write=False)
    faces.setflags(write=False)
    mesh = Mesh(vertices, faces, tuple(meta["repairs"]))
    limit = meta["options"].get("max_strain")
    cut = None
    if cut_arrays is None:
        metrics = measure(vertices, faces, uv, mesh.edges, max_strain=limit)
    else:
        source = cut_arrays["cut_source"]
        cut_vertices = vertices[source]
        cut_faces = cut_arrays["cut_faces"]
        cut_vertices.setflags(write=False)
        cut_faces.setflags(write=False)
        cut_mesh = Mesh(cut_vertices, cut_faces, mesh.repairs)
        darts = tuple(Dart(vertices=np.asarray(d["vertices"], dtype=np.int64),
                           planar=np.asarray(d["planar"], dtype=np.int64),
                           length=d["length"]) for d in meta["cut"]["darts"])
        cut = CutPattern(mesh=cut_mesh, uv=cut_arrays["cut_uv"], source_vertex=source,
                         darts=darts, stop=meta["cut"]["stop"],
                         boundary_length=meta["cut"]["boundary_length"])
        metrics = measure(cut_vertices, cut_faces, cut.uv, cut_mesh.edges, max_strain=limit)
    relax = None if meta.get("relax") is None else ReleaseReport(**meta["relax"])
    result = FlattenResult(uv=uv, mesh=mesh, metrics=metrics, options=meta["options"],
                           timings_ms=meta["timings_ms"], warnings=tuple(meta["warnings"]),
                           relax=relax, auto_tried=meta.get("auto_tried"), cut=cut,
                           grain_turn=meta.get("grain_turn"))
    return result, meta["index_base"], ExportOptions(**meta["export"]), meta["timings_ms"]


#: Least seconds between two progress writes of a job.
PROGRESS_INTERVAL_S = 0.2


def progress_writer(path: str | None) -> Callable[[str, float], None] | None:
    """A :func:`flatten_arrays` ``progress`` callback that writes ``[stage, fraction]`` to
    ``path`` (JSON, replaced atomically, at most every ``PROGRESS_INTERVAL_S`` and always at
    the end); None without a path. A path it cannot write (a remote worker without the
    service's data directory) only loses the reports."""
    if path is None:
        return None
    last = [0.0]

    def write(stage: str, fraction: float) -> None:
        now = time.monotonic()
        if fraction < 1.0 and now - last[0] < PROGRESS_INTERVAL_S:
            return
        last[0] = now
        tmp = f"{path}.tmp"
        try:
            with open(tmp, "wb") as out:
                out.write(orjson.dumps([stage, round(float(fraction), 4)]))
            os.replace(tmp, path)
        except OSError:
            pass

    return write


def read_progress(path: str | os.PathLike) -> tuple[str, float] | None:
    """The ``(stage, fraction)`` last written by :func:`progress_writer`, or None."""
    try:
        stage, fraction = orjson.loads(Path(path).read_bytes())
        return str(stage), float(fraction)
    except (OSError, ValueError, TypeError):
        return None


def flatten_job(kind: str, data: bytes, params: dict[str, Any], limits: Limits,
                progress_path: str | None = None) -> bytes:
    """An asynchronous job: the stored input in, :func:`pack_result`'s bytes out; the
    progress goes to ``progress_path`` (:func:`progress_writer`) while it runs.

    Parameters
    ----------
    kind : {"json", "file"}
        ``json``: ``data`` is a ``POST /v1/jobs`` body (arrays and options, as
        ``/v1/flatten``). ``file``: ``data`` is a mesh file and ``params`` holds
        ``file_type``, ``index_base``, ``options`` and ``export`` (the form fields).

    Raises
    ------
    InvalidJson, InvalidRequest, MeshTooLarge, UnsupportedFormat, UnreadableFile,
    FlattenError
    """
    if kind == "json":
        vertices, faces, body_params, parse_ms = _parse_json(data, limits)
        options, export = options_of(body_params), export_options_of(body_params)
        index_base, read_base = body_params.index_base, body_params.index_base
    else:
        t0 = time.perf_counter()
        vertices, faces = read_arrays(data, params["file_type"])
        limits.check(len(vertices), len(faces))
        parse_ms = round(1000.0 * (time.perf_counter() - t0), 3)
        options = FlattenOptions(**params["options"])
        export = ExportOptions(**params["export"])
        index_base, read_base = params["index_base"], 0
    result = flatten_arrays(vertices, faces, read_base, options,
                            progress=progress_writer(progress_path))
    return pack_result(result, index_base, export, {"parse": parse_ms})


def encode_stored(data: bytes, fmt: OutputFormat) -> bytes:
    """One output format of a stored job result (the bytes ``/v1/flatten`` would answer)."""
    result, index_base, export, _ = unpack_result(data)
    if fmt == "json":
        return encode_json(result, index_base, {})
    return formats.write(result, fmt, export)
