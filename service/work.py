"""What a worker process runs: a request body or file in, the response bytes out.

Parsing, validation, flattening and encoding all happen here, in the worker, so the event
loop only moves bytes. The arrays are parsed by orjson and handed to numpy whole (no
pydantic per element); only the scalar fields go through the pydantic schema, by
:func:`parse_params`, the one options parser of every route (JSON body, upload form,
stored job). The JSON response is the core's one document (:mod:`flatten_core.document`,
as the CLI writes it).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import os
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import orjson
from pydantic import ValidationError

from flatten_core import document
from flatten_core import errors as core_errors
from flatten_core.cutting.darts import CutPattern, Dart
from flatten_core.cutting.seams import Notch, Seam
from flatten_core.export import flatten_result_glb, formats
from flatten_core.export.formats import OutputFormat
from flatten_core.export.options import ExportOptions
from flatten_core.layout.sheet import rebuild_patches
from flatten_core.mesh import Mesh
from flatten_core.mesh.io import SizeLimits, read_arrays
from flatten_core.metrics import measure
from flatten_core.pipeline import FlattenOptions, FlattenResult, flatten_arrays
from flatten_core.release import ReleaseReport

from .errors import (
    InvalidJson,
    InvalidRequest,
    code_for_field_errors,
    error_from_parts,
)
from .schemas import FileParams, JsonParams
from .settings import Settings

__all__ = ["limits_of", "lane_limits", "LANE_FILE_BYTES_PER_FACE", "progress_writer",
           "read_progress", "OutputFormat", "RequestParams",
           "parse_params", "flatten_json", "flatten_file", "options_of", "export_options_of",
           "warm_up", "flatten_job", "encode_stored", "pack_result", "unpack_result",
           "WorkReleased", "stop_when"]


def limits_of(settings: Settings) -> SizeLimits:
    """What one request may hold: ``FLATTEN_MAX_FILE_BYTES`` (a mesh file, inflated),
    ``FLATTEN_MAX_VERTICES`` and ``FLATTEN_MAX_FACES``."""
    return SizeLimits(settings.max_file_bytes, settings.max_vertices, settings.max_faces)


#: Bytes of an inflated mesh file per face that a small-mesh lane call reads at most
#: (ASCII OBJ and PLY take well under it): a small gzip upload that inflates past this is
#: handed back to the main lane before it is parsed whole.
LANE_FILE_BYTES_PER_FACE = 1024


def lane_limits(limits: SizeLimits, lane_faces: int) -> SizeLimits:
    """``limits`` narrowed to what the small-mesh lane takes: ``lane_faces`` faces, and
    :data:`LANE_FILE_BYTES_PER_FACE` bytes of file per face."""
    def least(a: int | None, b: int) -> int:
        return b if a is None else min(a, b)

    return SizeLimits(least(limits.max_bytes, lane_faces * LANE_FILE_BYTES_PER_FACE),
                      limits.max_vertices, least(limits.max_faces, lane_faces))


def _field_errors(exc: ValidationError, prefix: tuple[str, ...] = ("body",)) -> Exception:
    errors = [{"loc": [*prefix, *e["loc"]], "msg": e["msg"], "type": e["type"]}
              for e in exc.errors(include_url=False, include_context=False,
                                  include_input=False)]
    first = errors[0]
    where = ".".join(str(p) for p in first["loc"][len(prefix):]) or "body"
    return error_from_parts(code_for_field_errors(errors), f"{where}: {first['msg']}",
                            {"errors": errors})


@dataclass(frozen=True)
class RequestParams:
    """A request's options, parsed: the flattening and export options, the response's
    ``index_base``, and an upload's ``file_type`` field (None when absent)."""

    options: FlattenOptions
    export: ExportOptions
    index_base: int
    file_type: str | None = None

    def stored(self) -> dict[str, Any]:
        """The fields as a job stores them (``parse_params`` reads them back)."""
        return {"index_base": self.index_base, "options": asdict(self.options),
                "export": asdict(self.export)}


def parse_params(fields: Mapping[str, Any], upload: bool = False) -> RequestParams:
    """The one options parser: the fields of a JSON body (its arrays taken out), of an
    upload form (text values; ``upload`` adds ``file_type``) or of a stored job.

    Raises
    ------
    InvalidOption, InvalidIndexBase, InvalidRequest
        422 with the field errors (see :func:`~service.errors.code_for_field_errors`).
    """
    if upload:  # a form field left blank, or "null" (Swagger's for a null default): unset
        fields = {name: value for name, value in fields.items() if value not in ("", "null")}
    try:
        params = (FileParams if upload else JsonParams).model_validate(dict(fields))
    except ValidationError as exc:
        raise _field_errors(exc) from None
    return RequestParams(options_of(params), export_options_of(params), params.index_base,
                         getattr(params, "file_type", None))


def _stored_params(params: Mapping[str, Any]) -> RequestParams:
    """:func:`parse_params` of a job's stored fields (see :meth:`RequestParams.stored`)."""
    return parse_params({**params["options"], **params["export"],
                         "index_base": params["index_base"]})


def options_of(params: Any) -> FlattenOptions:
    """The :class:`FlattenOptions` of a validated params model (same field names)."""
    return FlattenOptions(**{name: getattr(params, name)
                             for name in FlattenOptions.field_names()})


def export_options_of(params: Any) -> ExportOptions:
    """The :class:`ExportOptions` of a validated params model (same field names)."""
    return ExportOptions(**{name: getattr(params, name)
                            for name in ExportOptions.field_names()})


def _encode(result: FlattenResult, fmt: OutputFormat, index_base: int,
            extra_ms: dict[str, float], export: ExportOptions) -> bytes:
    """JSON by :func:`flatten_core.document.encode` (the request's ``index_base`` and the
    parse time); every other format by the core's format table."""
    if fmt == "json":
        return document.encode(result, index_base, extra_ms)
    return formats.write(result, fmt, export)


def _count(value: Any) -> int:
    return len(value) if isinstance(value, (list, np.ndarray)) else 0


def warm_up() -> None:
    """Flatten a small cap (the default, and ``relax="spring"`` for the opening the default
    skips after an LSCM start) and encode it, so a fresh worker's first request pays no
    lazy imports, and numba's kernels are compiled (or loaded from their disk cache: ``make
    install`` and the image fill it, so a fresh install's first request does not compile)."""
    from flatten_core import shapes

    vertices, faces = shapes.sphere_cap(n=8)
    for options in (FlattenOptions(), FlattenOptions(relax="spring")):
        result = flatten_arrays(vertices, faces, 0, options)
    document.encode(result)
    flatten_result_glb(result)


if __name__ == "__main__":  # ``python -m service.work``: fill numba's disk cache
    warm_up()


def _loads(body: bytes) -> Any:
    """The JSON document of a body. A number that overflows a double (``1e999``), which
    orjson refuses, is read as infinity by the standard parser instead, so that the check
    of the array or option holding it names it."""
    try:
        return orjson.loads(body)
    except orjson.JSONDecodeError as exc:
        if "infinity" not in str(exc):
            raise InvalidJson(f"The body is not valid JSON: {exc}.") from None
    try:
        return json.loads(body, parse_constant=_no_constant)
    except ValueError as exc:
        raise InvalidJson(f"The body is not valid JSON: {exc}.") from None


def _no_constant(name: str) -> None:
    raise ValueError(f"{name} is not a JSON number")


def _sized(rows: Any, name: str) -> Any:
    """``rows`` unchanged, once its first row is known to hold 3 values: numpy would build
    an (m, k) array of any width before the shape check could refuse it. A JSON ``[]``
    has no column count: it is read as the empty (0, 3) array it means here."""
    if isinstance(rows, list) and rows == []:
        return np.zeros((0, 3), dtype=np.int64 if name == "faces" else np.float64)
    if isinstance(rows, list) and isinstance(rows[0], list) and len(rows[0]) != 3:
        raise core_errors.InvalidArrayShape(
            f"{name} must have shape ({'m' if name == 'faces' else 'n'}, 3); its first row "
            f"holds {len(rows[0])} values.", shape=[len(rows), len(rows[0])])
    return rows


def _parse_json(body: bytes, limits: SizeLimits) -> tuple[Any, Any, RequestParams, float]:
    """``(vertices, faces, params, parse_ms)`` of a JSON request body (see flatten_json)."""
    t0 = time.perf_counter()
    doc = _loads(body)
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
    params = parse_params(doc)
    limits.check(_count(vertices), _count(faces))
    vertices, faces = _sized(vertices, "vertices"), _sized(faces, "faces")
    return vertices, faces, params, round(1000.0 * (time.perf_counter() - t0), 3)


def flatten_json(body: bytes, fmt: OutputFormat, limits: SizeLimits,
                 release_seconds: float | None = None,
                 lane_faces: int | None = None) -> bytes | None:
    """``POST /v1/flatten``: parse the JSON body, validate, flatten (the release within
    ``release_seconds``, whatever the request asks), encode.

    With ``lane_faces`` (a call on the small-mesh lane), a mesh of more faces is not
    flattened: None tells the caller to send it to the main lane.

    Raises
    ------
    InvalidJson, InvalidRequest, MeshTooLarge, FlattenError
    """
    if lane_faces is not None:
        try:
            vertices, faces, params, parse_ms = _parse_json(body,
                                                            lane_limits(limits, lane_faces))
        except core_errors.MeshTooLarge:
            return None
    else:
        vertices, faces, params, parse_ms = _parse_json(body, limits)
    result = flatten_arrays(vertices, faces, params.index_base, params.options,
                            progress=_reports(None), time_ceiling=release_seconds)
    return _encode(result, fmt, params.index_base, {"parse": parse_ms}, params.export)


def flatten_file(data: bytes, file_type: str, params: RequestParams, fmt: OutputFormat,
                 limits: SizeLimits, release_seconds: float | None = None,
                 lane_faces: int | None = None) -> bytes | None:
    """``POST /v1/flatten/file``: read the mesh file (within ``limits``), flatten (the
    release within ``release_seconds``), encode; None with ``lane_faces`` when the mesh
    is over the small-mesh lane's bound (see :func:`flatten_json`).

    Raises
    ------
    UnsupportedFormat, UnreadableFile, FileTooLarge, MeshTooLarge, FlattenError
    """
    t0 = time.perf_counter()
    if lane_faces is not None:
        try:
            vertices, faces = read_arrays(data, file_type, lane_limits(limits, lane_faces))
        except (core_errors.MeshTooLarge, core_errors.FileTooLarge):
            return None
    else:
        vertices, faces = read_arrays(data, file_type, limits)
    parse_ms = round(1000.0 * (time.perf_counter() - t0), 3)
    result = flatten_arrays(vertices, faces, 0, params.options, progress=_reports(None),
                            time_ceiling=release_seconds)
    return _encode(result, fmt, params.index_base, {"parse": parse_ms}, params.export)


# -- asynchronous jobs: a compact result now, any output format later --------------------

def pack_result(result: FlattenResult, index_base: int, export: ExportOptions,
                extra_ms: dict[str, float]) -> bytes:
    """A job's stored result: the arrays (``.npz``, no pickle) and a small JSON header.

    ``vertices (n, 3) float64`` and ``faces (m, 3) int64`` of the validated (repaired)
    mesh, ``uv (n, 2) float64``, and as ``meta`` the document's header
    (:func:`flatten_core.document.header`: options used, timings, repairs, warnings ...),
    the response's ``index_base`` and the export options: everything every output format
    needs, in about half the bytes of the JSON answer.
    """
    meta = {"index_base": index_base, "export": asdict(export),
            **document.header(result, extra_ms)}
    arrays = {}
    cut = result.cut
    if cut is not None:  # the cut patch: its faces, vertex sources and map, and the darts
        meta["cut"] = {"stop": cut.stop, "boundary_length": cut.boundary_length,
                       "darts": [{"vertices": d.vertices.tolist(),
                                  "planar": d.planar.tolist(), "length": d.length}
                                 for d in cut.darts], "pieces": cut.pieces,
                       "joins": [{"vertices": j.vertices.tolist(), "pieces": list(j.pieces),
                                  "edges": j.edges.tolist(), "length": j.length}
                                 for j in cut.joins],
                       "notches": cut.notches_summary(),
                       "seam_tolerance": cut.seam_tolerance, "match": cut.match}
        arrays = {"cut_faces": cut.mesh.faces, "cut_source": cut.source_vertex,
                  "cut_uv": cut.uv, "cut_seams": cut.seams}
        if cut.source_face is not None:  # smooth seams: points on the input's faces
            arrays.update(cut_source_face=cut.source_face,
                          cut_source_barycentric=cut.source_barycentric,
                          cut_points=cut.mesh.vertices[cut.source_vertex < 0])
    if result.patches is not None:  # what rebuilds them: loops, and the turn in radians
        meta["patches"] = [{**doc, "loops": [x.tolist() for x in p.loops],
                            "angle": p.placement.angle}
                           for doc, p in zip(meta["patches"], result.patches, strict=True)]
    meta["loops"] = [loop.tolist() for loop in result.loops]
    out = io.BytesIO()
    np.savez(out, vertices=result.mesh.vertices, faces=result.mesh.faces, uv=result.uv,
             meta=np.frombuffer(orjson.dumps(meta), dtype=np.uint8), **arrays)
    return out.getvalue()


def _validated(vertices: np.ndarray, faces: np.ndarray, skipped: bool) -> Mesh:
    """A stored mesh rebuilt by :meth:`Mesh.from_arrays` (the one door in); with skipped
    patches, whose vertices are in no face, the rest is validated and the mesh keeps every
    vertex, as :func:`flatten_core.layout.sheet.sheet_result` built it."""
    if not skipped:
        return Mesh.from_arrays(vertices, faces)
    ids = np.unique(faces)
    Mesh.from_arrays(vertices[ids], np.searchsorted(ids, faces))
    return Mesh(vertices, faces)


def _stored_cut(mesh: Mesh, stored: dict[str, Any], arrays: dict[str, np.ndarray],
                skipped: bool) -> CutPattern:
    """The darts' cut of a stored result: the cut patch rebuilt on ``mesh``'s vertices
    (``source_vertex`` picks them) and validated as :func:`_validated` does."""
    source = arrays["cut_source"]
    face, weights = arrays.get("cut_source_face"), arrays.get("cut_source_barycentric")
    points = mesh.vertices[np.maximum(source, 0)]
    if face is not None:  # the points smooth seams added, as the cut computed them
        points[source < 0] = arrays["cut_points"]
    cut_mesh = dataclasses.replace(_validated(points, arrays["cut_faces"], skipped),
                                   repairs=mesh.repairs)
    darts = tuple(Dart(vertices=np.asarray(d["vertices"], dtype=np.int64),
                       planar=np.asarray(d["planar"], dtype=np.int64), length=d["length"])
                  for d in stored["darts"])
    return CutPattern(mesh=cut_mesh, uv=arrays["cut_uv"], source_vertex=source,
                      darts=darts, stop=stored["stop"],
                      boundary_length=stored["boundary_length"],
                      pieces=stored.get("pieces", 1),
                      seams=arrays.get("cut_seams", np.zeros((0, 2), dtype=np.int64)),
                      joins=tuple(Seam(vertices=np.asarray(j["vertices"], dtype=np.int64),
                                       pieces=tuple(j["pieces"]),
                                       edges=np.asarray(j["edges"], dtype=np.int64).reshape(
                                           2, -1, 2), length=j["length"])
                                  for j in stored.get("joins", ())),
                      notches=tuple(Notch(n["piece"], n["seam"], n["number"],
                                          np.asarray(n["point"]), np.asarray(n["direction"]))
                                    for n in stored.get("notches", ())),
                      seam_tolerance=stored.get("seam_tolerance"), match=stored.get("match"),
                      source_face=face, source_barycentric=weights)


def unpack_result(data: bytes) -> tuple[FlattenResult, int, ExportOptions, dict[str, float]]:
    """``(result, index_base, export, timings_ms)`` of :func:`pack_result`'s bytes.

    The mesh is rebuilt by :meth:`Mesh.from_arrays` (it passed the same validation when
    the job ran; with skipped patches, the vertices of its faces); the metrics are
    re-measured from the same arrays (:func:`flatten_core.metrics.measure`,
    deterministic), so every format matches what the synchronous route answers.
    """
    with np.load(io.BytesIO(data), allow_pickle=False) as npz:
        vertices, faces, uv = npz["vertices"], npz["faces"], npz["uv"]
        meta = orjson.loads(npz["meta"].tobytes())
        cut_arrays = ({k: npz[k] for k in ("cut_faces", "cut_source", "cut_uv",
                                           "cut_seams", "cut_source_face",
                                           "cut_source_barycentric", "cut_points")
                       if k in npz.files}
                      if "cut" in meta else None)
    mesh = _validated(vertices, faces, bool(meta.get("skipped")))
    if meta["repairs"]:  # the stored arrays are repair's output; keep what it changed
        mesh = dataclasses.replace(mesh, repairs=tuple(meta["repairs"]))
    # "options": the key of results stored before the header was the document's
    options = meta["method"] if "method" in meta else meta["options"]
    limit = options.get("max_strain")
    cut = None if cut_arrays is None else _stored_cut(mesh, meta["cut"], cut_arrays,
                                                      bool(meta.get("skipped")))
    planar = mesh if cut is None else cut.mesh
    planar_uv = uv if cut is None else cut.uv
    metrics = measure(planar.vertices, planar.faces, planar_uv, planar.edges,
                      max_strain=limit)
    relax = None if meta.get("relax") is None else ReleaseReport(**meta["relax"])
    patches = meta.get("patches")
    result = FlattenResult(uv=uv, mesh=mesh, metrics=metrics, options=options,
                           timings_ms=meta["timings_ms"], warnings=tuple(meta["warnings"]),
                           relax=relax, auto_tried=meta.get("auto_tried"),
                           loops=tuple(np.asarray(x, dtype=np.int64)
                                       for x in meta.get("loops", ())),
                           patches=None if patches is None else rebuild_patches(
                               patches, planar, planar_uv, limit,
                               None if cut is None else cut.source_vertex),
                           skipped=tuple(meta.get("skipped", ())), cut=cut,
                           grain_turn=meta.get("grain_turn"),
                           reproducible=meta.get("reproducible", True))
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


class WorkReleased(Exception):  # noqa: N818 - a signal to stop, not a failure
    """Raised at a progress report of work whose result nobody waits for any more (see
    :func:`stop_when`): it stops the flattening there."""


_STOP = threading.local()


@contextlib.contextmanager
def stop_when(released: Callable[[], bool]) -> Iterator[None]:
    """Within the block, in this thread, the flattening asks ``released()`` at each of its
    progress reports (every release iteration) and stops with :class:`WorkReleased` once
    it is true. A Dask task uses it (:func:`service.executor._guarded`): Dask cannot stop a
    running call, so a task whose caller died or gave up stops itself instead of holding
    its worker to the end."""
    _STOP.released = released
    try:
        yield
    finally:
        _STOP.released = None


def _reports(path: str | None) -> Callable[[str, float], None] | None:
    """The ``progress`` callback of a flattening: :func:`progress_writer`'s to ``path``,
    and the check of :func:`stop_when` when one is in force; None when neither is."""
    write = progress_writer(path)
    released = getattr(_STOP, "released", None)
    if released is None:
        return write

    def report(stage: str, fraction: float) -> None:
        if released():
            raise WorkReleased("the caller no longer waits for this work")
        if write is not None:
            write(stage, fraction)

    return report


def read_progress(path: str | os.PathLike) -> tuple[str, float] | None:
    """The ``(stage, fraction)`` last written by :func:`progress_writer`, or None."""
    try:
        stage, fraction = orjson.loads(Path(path).read_bytes())
        return str(stage), float(fraction)
    except (OSError, ValueError, TypeError):
        return None


def flatten_job(kind: str, data: bytes, params: dict[str, Any], limits: SizeLimits,
                progress_path: str | None = None) -> bytes:
    """An asynchronous job: the stored input in, :func:`pack_result`'s bytes out; the
    progress goes to ``progress_path`` (:func:`progress_writer`) while it runs.

    Parameters
    ----------
    kind : {"json", "file"}
        ``json``: ``data`` is a ``POST /v1/jobs`` body (arrays and options, as
        ``/v1/flatten``). ``file``: ``data`` is a mesh file and ``params`` holds
        ``file_type`` and the form fields as :meth:`RequestParams.stored` wrote them.
    data : bytes
        The stored input: the JSON body, or the mesh file.
    params : dict
        The job's record parameters (``kind`` and, for files, the form fields).
    limits : SizeLimits
        The file and mesh size limits.
    progress_path : str, optional
        Where the release's progress is written (:func:`progress_writer`).

    Raises
    ------
    InvalidJson, InvalidRequest, MeshTooLarge, FileTooLarge, UnsupportedFormat,
    UnreadableFile, FlattenError
    """
    if kind == "json":
        vertices, faces, parsed, parse_ms = _parse_json(data, limits)
        read_base = parsed.index_base
    else:
        t0 = time.perf_counter()
        parsed = _stored_params(params)
        vertices, faces = read_arrays(data, params["file_type"], limits)
        parse_ms = round(1000.0 * (time.perf_counter() - t0), 3)
        read_base = 0
    result = flatten_arrays(vertices, faces, read_base, parsed.options,
                            progress=_reports(progress_path))
    return pack_result(result, parsed.index_base, parsed.export, {"parse": parse_ms})


def encode_stored(data: bytes, fmt: OutputFormat) -> bytes:
    """One output format of a stored job result (the bytes ``/v1/flatten`` would answer)."""
    result, index_base, export, _ = unpack_result(data)
    if fmt == "json":
        return document.encode(result, index_base)
    return formats.write(result, fmt, export)
