"""The service's documents as frozen dataclasses, one per OpenAPI component of the same name.

Each class mirrors ``components.schemas.<Name>`` of ``openapi/openapi.json``: the same
field names, a field without a default exactly where the schema requires one, and the
schema's types (``tests/client/test_models.py`` compares them in both directions, so a
change to the service's schema fails a test until the client follows). Built with
:func:`from_dict`, which converts nested documents, lists and timestamps by the type
hints, and ignores keys this client does not know (a newer server's additions).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import functools
import types
import typing
from typing import Any, Literal, TypeVar

__all__ = [
    "FORMATS",
    "OutputFormat",
    "JOB_STATUSES",
    "PlanarMesh",
    "MetricsSummary",
    "MethodUsed",
    "RelaxSummary",
    "DartInfo",
    "SeamInfo",
    "NotchInfo",
    "DartsSummary",
    "PatchPlacement",
    "SheetSummary",
    "PatchSummary",
    "SkippedPatch",
    "FlattenResponse",
    "Problem",
    "JobInfo",
    "MethodInfo",
    "MethodsResponse",
    "Health",
    "Readiness",
    "MODELS",
    "from_dict",
]

#: The result formats of ``?format=`` (the OpenAPI enum of the parameter).
OutputFormat = Literal["json", "glb", "dxf", "svg", "png", "dxf-aama"]
FORMATS: tuple[str, ...] = typing.get_args(OutputFormat)

JobStatus = Literal["queued", "running", "succeeded", "failed", "cancelled"]
#: Every job status; the last three are final.
JOB_STATUSES: tuple[str, ...] = typing.get_args(JobStatus)

_frozen = dataclasses.dataclass(frozen=True)


@_frozen
class PlanarMesh:
    """The pattern as a mesh: ``vertices`` (n, 3) ``[u, v, 0]`` in model units (``None``
    for skipped patches), ``faces`` (m, 3) in ``index_base``."""

    vertices: list[list[float | None]]
    faces: list[list[int]]
    index_base: Literal[0, 1]
    source_vertex: list[int] | None = None
    source_face: list[int] | None = None
    source_barycentric: list[list[float]] | None = None


@_frozen
class MetricsSummary:
    """Accuracy of a pattern: E_S, E_C, area ratios, edge strain, flips (lower is better)."""

    area_error: float
    shape_error: float
    shape_error_unique_edges: float
    flipped_faces: int
    area_ratio_min: float
    area_ratio_max: float
    strain_max: float
    strain_p95: float
    max_strain: float | None
    limit_met: bool | None


@_frozen
class MethodUsed:
    """The options as used (``n_v`` resolved to a count, ``radius`` to a length)."""

    method: Any
    weights: Any
    n_v: Any
    radius: Any
    frame: Any
    relax: Any
    relax_iterations: Any
    relax_tolerance: Any
    relax_time_limit: Any
    relax_start: Any
    repair: Any
    max_strain: Any
    darts: Any
    max_pieces: Any
    grain: Any
    seam_tolerance: Any
    notch_spacing: Any
    outline_loop: Any
    layout: Any
    layout_gap: Any
    sheet_width: Any
    sheet_length: Any
    skip_bad_patches: Any


@_frozen
class RelaxSummary:
    """What the energy release did: energy, start, iterations, why it stopped."""

    energy: str
    start: str
    iterations: int
    initial_energy: float
    final_energy: float
    converged: bool
    stop: str
    boundary_overlaps: bool
    min_step: float
    warm_start_iterations: int
    stretch_solves: int = 0


@_frozen
class DartInfo:
    """One dart: its input vertices boundary to tip, its two sides as [u, v] polylines."""

    vertices: list[int]
    sides: list[list[list[float]]]
    length: float
    side_lengths: list[float]
    mismatch: float


@_frozen
class SeamInfo:
    """One seam between two pieces: their numbers and letters, its input vertices, its 3D
    length, both sides' 2D lengths and their relative mismatch."""

    pieces: list[int]
    labels: list[str]
    vertices: list[int]
    length: float
    side_lengths: list[float]
    mismatch: float
    within_tolerance: bool | None


@_frozen
class NotchInfo:
    """A match mark: its piece, seam (or dart), number and label (``A3`` meets ``B3``),
    its point on the pattern and the unit normal into the piece."""

    piece: int
    seam: int
    number: int
    label: str
    point: list[float]
    direction: list[float]


@_frozen
class DartsSummary:
    """The darts and pieces cut so that the pattern meets ``max_strain``."""

    stop: Literal["limit_met", "cap", "no_candidate", "time_limit"]
    count: int
    total_length: float
    boundary_length: float
    length_ratio: float
    items: list[DartInfo]
    pieces: int
    seam_length: float
    seams: list[list[int]]
    joins: list[SeamInfo] = dataclasses.field(default_factory=list)
    notches: list[NotchInfo] = dataclasses.field(default_factory=list)
    seam_tolerance: float | None = None
    mismatch_max: float = 0.0
    match: dict[str, Any] | None = None


@_frozen
class PatchPlacement:
    """Where a patch went on the sheet: ``uv = R(rotation_deg) uv_solved + offset``."""

    rotation_deg: float
    offset: list[float]
    bounds: list[float]
    row: int | None
    sheet: int = 0


@_frozen
class SheetSummary:
    """The stock a layout of several patches uses: its extent, sheets and utilisation."""

    layout: Literal["rows", "nest"]
    width: float
    length: float
    sheets: int
    area: float
    pieces_area: float
    utilisation: float


@_frozen
class PatchSummary:
    """One patch of several: its faces, metrics, placement, options used."""

    patch: int
    faces: list[int]
    metrics: MetricsSummary
    placement: PatchPlacement
    method: MethodUsed
    warnings: list[str]
    relax: RelaxSummary | None = None


@_frozen
class SkippedPatch:
    """A patch ``skip_bad_patches`` left out, with the error ``code`` it would have had."""

    patch: int
    code: str
    message: str
    faces: list[int]


@_frozen
class FlattenResponse:
    """The JSON result of a flattening (docs/api.md, "The result"): ``uv`` (n, 2) in model
    units, the planar mesh, metrics, the options used, and the reports."""

    uv: list[list[float | None]]
    planar_mesh: PlanarMesh
    metrics: MetricsSummary
    method: MethodUsed
    timings_ms: dict[str, float]
    repairs: list[str]
    warnings: list[str]
    reproducible: bool = True
    relax: RelaxSummary | None = None
    auto_tried: dict[str, float] | None = None
    loops: list[list[int]] = dataclasses.field(default_factory=list)
    patches: list[PatchSummary] | None = None
    skipped: list[SkippedPatch] = dataclasses.field(default_factory=list)
    darts: DartsSummary | None = None
    grain_turn: float | None = None
    sheet: SheetSummary | None = None


@_frozen
class Problem:
    """An RFC 9457 problem document with the stable ``code`` to branch on."""

    type: str
    title: str
    status: int
    detail: str
    instance: str
    code: str
    details: dict[str, Any] | None = None
    errors: list[dict[str, Any]] | None = None


@_frozen
class JobInfo:
    """An asynchronous job: its status, progress (0 to 1, or None), times and error."""

    id: str
    status: JobStatus
    kind: Literal["json", "file"]
    created_at: dt.datetime
    attempts: int
    cancel_requested: bool
    status_url: str
    result_url: str
    progress: float | None = None
    stage: str | None = None
    started_at: dt.datetime | None = None
    finished_at: dt.datetime | None = None
    expires_at: dt.datetime | None = None
    error: Problem | None = None

    @property
    def done(self) -> bool:
        """The job is final: succeeded, failed or cancelled."""
        return self.status in ("succeeded", "failed", "cancelled")


@_frozen
class MethodInfo:
    name: str
    description: str


@_frozen
class MethodsResponse:
    """The methods, and each option as a JSON Schema (type, choices, default, range)."""

    methods: list[MethodInfo]
    parameters: dict[str, dict[str, Any]]
    export_parameters: dict[str, dict[str, Any]]


@_frozen
class Health:
    status: Literal["ok"] = "ok"


@_frozen
class Readiness:
    """``GET /readyz``: whether the worker pool can take work, and its counts."""

    status: Literal["ready", "not_ready"]
    workers: int
    alive: int
    running: int
    queued: int
    max_jobs: int


#: Every model, by the name of its OpenAPI component.
MODELS: dict[str, type] = {cls.__name__: cls for cls in (
    PlanarMesh, MetricsSummary, MethodUsed, RelaxSummary, DartInfo, SeamInfo, NotchInfo,
    DartsSummary,
    PatchPlacement, SheetSummary, PatchSummary, SkippedPatch, FlattenResponse, Problem, JobInfo,
    MethodInfo, MethodsResponse, Health, Readiness)}

T = TypeVar("T")


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _convert(tp: Any, value: Any) -> Any:
    """``value`` (decoded JSON) as the type hint ``tp`` describes."""
    if value is None or tp is Any:
        return value
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        branches = [a for a in typing.get_args(tp) if a is not type(None)]
        return _convert(branches[0], value) if len(branches) == 1 else value
    if origin is list:
        (item,) = typing.get_args(tp)
        return [_convert(item, v) for v in value]
    if origin is dict:
        _, item = typing.get_args(tp)
        return {k: _convert(item, v) for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value)
    if tp is dt.datetime:
        return dt.datetime.fromisoformat(value)
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def from_dict(cls: type[T], data: dict[str, Any]) -> T:
    """An instance of the model ``cls`` from its decoded JSON document (unknown keys are
    ignored; a missing required key raises ``TypeError``)."""
    hints = _hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: _convert(hints[k], v) for k, v in data.items() if k in known})
