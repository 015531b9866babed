"""Request and response models: the one source of the OpenAPI schema.

The options are not restated here: :class:`FlattenParams` is built from the fields of
:class:`flatten_core.pipeline.FlattenOptions` (names, ``Literal`` choices, defaults and the
descriptions of its docstring), so a method or value added to the core appears in the API
and its documentation without an edit here. This module adds only the transport: the
arrays, ``index_base``, and documentation of the numeric ranges that the core enforces.
This module imports pydantic only (the worker processes use it to validate).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import inspect
import re
import types
import typing
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationInfo,
    create_model,
    field_validator,
)
from pydantic_core import PydanticCustomError

from flatten_core.constants import TOL
from flatten_core.export.options import (
    MAX_IMAGE_PIXELS,
    MAX_IMAGE_SIDE,
    MAX_SEAM_ALLOWANCE,
    MIN_IMAGE_SIDE,
    ExportOptions,
)
from flatten_core.mesh.io import FORMATS as FILE_FORMATS
from flatten_core.metrics import Metrics
from flatten_core.pipeline import (
    MAX_DARTS,
    MAX_N_V,
    MAX_PIECES,
    MAX_STRAIN,
    METHODS,
    FlattenOptions,
)

__all__ = [
    "SURF1_EXAMPLE",
    "MAX_RELAX_ITERATIONS",
    "MAX_OUTLINE_LOOP",
    "OPTION_BOUNDS",
    "EXPORT_BOUNDS",
    "option_descriptions",
    "method_descriptions",
    "FlattenParams",
    "ExportParams",
    "export_descriptions",
    "JsonParams",
    "FlattenRequest",
    "FileParams",
    "FileUpload",
    "PlanarMesh",
    "DartInfo",
    "DartsSummary",
    "MetricsSummary",
    "PatchPlacement",
    "PatchSummary",
    "SkippedPatch",
    "SheetSummary",
    "MethodUsed",
    "FlattenResponse",
    "MethodInfo",
    "MethodsResponse",
    "Health",
    "Readiness",
    "Problem",
    "JobInfo",
]

#: The paper's Surf1 (Eq. 14), 1-based as printed: the Swagger example.
SURF1_EXAMPLE: dict[str, Any] = {
    "vertices": [[0.3, 0.4, 1.0], [0.6, 0.5, 1.0], [0.2, 0.2, 0.0], [0.1, 0.6, 0.0],
                 [0.4, 0.9, 0.0], [0.8, 0.7, 0.0], [0.7, 0.3, 0.0]],
    "faces": [[6, 5, 2], [6, 2, 7], [1, 5, 4], [1, 2, 5], [4, 3, 1], [3, 7, 1], [1, 7, 2]],
    "index_base": 1,
    "n_v": 64,
}

#: Most release iterations accepted (the compute time limit stops a long release anyway).
MAX_RELAX_ITERATIONS = 100_000
#: Longest relax_time_limit accepted, seconds (a day).
MAX_RELAX_SECONDS = 86_400.0
#: Highest outline_loop rank accepted: more loops than any mesh the service takes has
#: (each loop needs three boundary edges of its own faces).
MAX_OUTLINE_LOOP = 1_000_000

#: Bounds of every numeric option (pydantic constraints on its number branch, so they are
#: in the OpenAPI schema and ``GET /v1/methods``): those the core enforces, and the
#: transport's own caps; ``tests/service/test_schemas.py`` checks both sides.
OPTION_BOUNDS: dict[str, dict[str, float]] = {
    "n_v": {"ge": 3, "le": MAX_N_V},
    "radius": {"gt": 0, "le": TOL.max_coordinate},
    "relax_iterations": {"ge": 0, "le": MAX_RELAX_ITERATIONS},
    "relax_tolerance": {"gt": 0, "lt": 1},
    "relax_time_limit": {"gt": 0, "le": MAX_RELAX_SECONDS},
    "max_strain": {"gt": 0, "le": MAX_STRAIN},
    "darts": {"ge": 1, "le": MAX_DARTS},
    "max_pieces": {"ge": 1, "le": MAX_PIECES},
    "seam_tolerance": {"gt": 0, "lt": 1},
    "notch_spacing": {"ge": 0, "le": TOL.max_coordinate},
    "outline_loop": {"ge": 0, "le": MAX_OUTLINE_LOOP},
    "layout_gap": {"gt": 0, "le": TOL.max_coordinate},
    "sheet_width": {"gt": 0, "le": TOL.max_coordinate},
    "sheet_length": {"gt": 0, "le": TOL.max_coordinate},
}

#: The same for :class:`ExportOptions` (its bounds are the core's constants); besides,
#: ``image_width * image_height <= MAX_IMAGE_PIXELS``.
EXPORT_BOUNDS: dict[str, dict[str, float]] = {
    "seam_allowance": {"ge": 0, "le": MAX_SEAM_ALLOWANCE},
    "image_width": {"ge": MIN_IMAGE_SIDE, "le": MAX_IMAGE_SIDE},
    "image_height": {"ge": MIN_IMAGE_SIDE, "le": MAX_IMAGE_SIDE},
}



def _bounded(tp: Any, bounds: dict[str, float] | None) -> Any:
    """The core's type hint with its ``int`` or ``float`` branch constrained by ``bounds``
    (finite floats only); other branches (``Literal`` choices) are kept as they are."""
    if bounds is None:
        return tp
    if tp in (int, float):
        extra = {"allow_inf_nan": False} if tp is float else {}
        return Annotated[tp, Field(**bounds, **extra)]
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return typing.Union[tuple(_bounded(a, bounds) if a in (int, float) else a
                                  for a in args)]
    raise TypeError(f"no number branch in {tp!r} to bound")


def _attribute_docs(cls: type) -> dict[str, str]:
    """``{name: description}`` of a numpydoc ``Attributes`` section."""
    doc = inspect.cleandoc(cls.__doc__ or "")
    out: dict[str, str] = {}
    section = doc.split("Attributes\n----------", 1)
    if len(section) < 2:
        return out
    names: list[str] = []
    for line in section[1].splitlines():
        head = re.match(r"^(\w+(?:, \w+)*) :", line)
        if head:
            names = head.group(1).split(", ")  # "a, b : ..." documents both
            out.update(dict.fromkeys(names, ""))
        elif line.startswith(" ") and names:
            for name in names:
                out[name] = (out[name] + " " + line.strip()).strip()
        elif line.strip() and not line.startswith(" "):
            break
    return out


def _plain(text: str) -> str:
    """Sphinx markup to Markdown for people: ``x`` becomes `x`; the code references in
    parentheses (``(see :func:`x`)``, for developers) are dropped."""
    text = re.sub(r"\s*\((?:see )?:\w+:`~?[^`]+`\)", "", text)
    text = re.sub(r":\w+:`~?([^`]+)`", r"`\1`", text)
    return text.replace("``", "`")


def option_descriptions() -> dict[str, str]:
    """Each option's description, from the :class:`FlattenOptions` docstring."""
    return {name: _plain(text) for name, text in _attribute_docs(FlattenOptions).items()}


def method_descriptions() -> dict[str, str]:
    """Each method's sentence from the ``method`` attribute (``name``: text ...)."""
    text = option_descriptions().get("method", "")
    parts = re.split(r"`(\w+)`:\s*", text)
    found = {parts[i]: parts[i + 1].strip() for i in range(1, len(parts) - 1, 2)}
    return {m: found.get(m, "") for m in METHODS}


def export_descriptions() -> dict[str, str]:
    """Each export option's description, from the :class:`ExportOptions` docstring."""
    return {name: _plain(text) for name, text in _attribute_docs(ExportOptions).items()}


def _dataclass_fields(cls: type, docs: dict[str, str],
                      bounds: dict[str, dict[str, float]]) -> dict[str, Any]:
    """pydantic field definitions of a frozen options dataclass: names, types (numbers
    bounded), defaults."""
    hints = typing.get_type_hints(cls)
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        out[f.name] = (_bounded(hints[f.name], bounds.get(f.name)),
                       Field(default, title=f.name, description=docs.get(f.name) or None))
    return out


def _pixels(cls: type, height: int, info: ValidationInfo) -> int:
    """``image_width * image_height`` within ``MAX_IMAGE_PIXELS``."""
    width = info.data.get("image_width")
    if isinstance(width, int) and width * height > MAX_IMAGE_PIXELS:
        raise PydanticCustomError(
            "too_many_pixels", "image_width x image_height must be at most {limit} pixels",
            {"limit": MAX_IMAGE_PIXELS})
    return height


#: Every :class:`FlattenOptions` field, same name, type and default.
FlattenParams = create_model(
    "FlattenParams", __config__=ConfigDict(extra="forbid"),
    **_dataclass_fields(FlattenOptions, option_descriptions(), OPTION_BOUNDS))
FlattenParams.__doc__ = "The flattening options."

#: Every :class:`ExportOptions` field (DXF, SVG and PNG output; JSON and GLB ignore them).
ExportParams = create_model(
    "ExportParams", __config__=ConfigDict(extra="forbid"),
    __validators__={"pixels": field_validator("image_height")(_pixels)},
    **_dataclass_fields(ExportOptions, export_descriptions(), EXPORT_BOUNDS))
ExportParams.__doc__ = "The export options, for format=dxf, svg or png."

_IndexBase = Annotated[int, Field(ge=0, le=1,
    description="Index of the first vertex in `faces`: 0 or 1 (the paper's Surf1 is "
    "1-based). The response's `planar_mesh.faces` use the same base.")]
_Point3 = Annotated[list[float], Field(min_length=3, max_length=3)]
_Tri = Annotated[list[int], Field(min_length=3, max_length=3)]
_Point2 = Annotated[list[float], Field(min_length=2, max_length=2)]
_MaybePoint2 = Annotated[list[float | None], Field(min_length=2, max_length=2)]


class JsonParams(ExportParams, FlattenParams):
    """What a JSON request holds besides its arrays (validated on their own)."""

    index_base: _IndexBase = 0


class FlattenRequest(JsonParams):
    """A mesh as arrays, and the options (each defaults as in the core)."""

    model_config = ConfigDict(json_schema_extra={"examples": [SURF1_EXAMPLE]})

    vertices: list[_Point3] = Field(description="(n, 3) vertex positions, model units.")
    faces: list[_Tri] = Field(description="(m, 3) triangles as vertex indices, counted "
                              "from `index_base`: one or more patches (pieces joined "
                              "through edges, sharing no vertex), each a disk or a disk "
                              "with holes.")


def _format_name(value: Any) -> Any:
    """``.OFF``, ``off.gz`` and ``off`` alike name the format ``off``; blank is ``auto``."""
    if value is None:
        return "auto"
    if isinstance(value, str):
        value = value.strip().lower().lstrip(".")
        return (value[:-3] if value.endswith(".gz") else value) or "auto"
    return value


#: A mesh file's format, or ``auto`` (its name's extension): a choice with a valid
#: default, so Swagger's "Try it out" offers a list instead of pre-filling a wrong value.
_FileType = Annotated[Literal[("auto", *FILE_FORMATS)], BeforeValidator(_format_name)]


def _listed(value: Any) -> Any:
    """A form's text list, ``"1, 0, 0"`` or ``"[1, 0, 0]"``, as a list of numbers (each an
    int when it reads as one); anything else is left to the field's own validation."""
    if not isinstance(value, str):
        return value
    text = value.strip().removeprefix("[").removesuffix("]")
    items = [item.strip() for item in text.split(",")]
    try:
        return [int(item) if re.fullmatch(r"[+-]?\d+", item) else float(item)
                for item in items]
    except ValueError:
        return value


_FORM_GRAIN = FlattenParams.model_fields["grain"]


class FileParams(JsonParams):
    """The form fields of an upload besides ``file``: the options, ``index_base`` of the
    response and ``file_type``."""

    grain: Annotated[_FORM_GRAIN.annotation, BeforeValidator(_listed)] = Field(
        None, title="grain", description=f"{_FORM_GRAIN.description} In a form: one text "
        "field, the numbers separated by commas (`1, 0, 0` or `0, 5`).")

    index_base: _IndexBase = Field(0, description="Index base of `planar_mesh.faces` in "
                                   "the response (the file's own indexing is its format's).")
    file_type: _FileType = Field("auto", description="The file's format; `auto`: the "
                                 "file name's extension (a gzipped file may end in .gz).")


class FileUpload(FileParams):
    """A mesh file upload (multipart/form-data): the file, and the options as form fields
    with the JSON route's names (numbers and booleans as text)."""

    file: bytes = Field(description=f"The mesh file: {', '.join(FILE_FORMATS)}; gzip "
                        "accepted (by its content), also as `.gz` in its name.",
                        json_schema_extra={"format": "binary",
                                           "contentMediaType": "application/octet-stream"})


class PlanarMesh(BaseModel):
    vertices: list[list[float | None]] = Field(
        description="(n, 3) planar vertices `[u, v, 0]`, model units (true scale); "
        "`[null, null, 0]` for the vertices of skipped patches.")
    faces: list[list[int]] = Field(description="(m, 3) triangles, using the request's "
                                   "`index_base`: those of the flattened patches, row for "
                                   "row; where smooth seams split faces (pieces, "
                                   "`max_pieces`), then the other parts of the split faces "
                                   "(`patches[].faces` are rows of these).")
    index_base: Literal[0, 1] = Field(description="Index base of `faces` (the request's).")
    source_vertex: list[int] | None = Field(
        None, description="With darts or pieces: for each planar vertex, the input vertex "
        "it came from (counted from `index_base`), or -1 for a point a smooth seam added on "
        "an input face (see `source_face`); a seam's or dart's vertices are split, so the "
        "planar mesh has more vertices than the input. Null without a cut (the planar "
        "vertices are the input's, one to one).")
    source_face: list[int] | None = Field(
        None, description="With darts or pieces: for each planar vertex, an input face it "
        "lies on (a row of the request's `faces`, counted from `index_base`). Null without "
        "a cut.")
    source_barycentric: list[list[float]] | None = Field(
        None, description="With darts or pieces: (N, 3) each planar vertex's weights on "
        "the corners of its `source_face`: its 3D point is their sum of the corners' "
        "positions times the weights (an input vertex: a weight of 1 on its corner). Null "
        "without a cut.")


def _metric_fields() -> dict[str, Any]:
    hints = typing.get_type_hints(Metrics)
    docs = {k: _plain(v) for k, v in _attribute_docs(Metrics).items()}
    return {f.name: (hints[f.name], Field(description=docs.get(f.name) or None))
            for f in dataclasses.fields(Metrics)
            if hints[f.name] in (float, int, float | None, bool | None)}


#: The scalar fields of :class:`flatten_core.metrics.Metrics` (its ``summary()``).
MetricsSummary = create_model("MetricsSummary", **_metric_fields())
MetricsSummary.__doc__ = "Accuracy of the pattern (lower is better)."

#: The options as used: same names, ``n_v`` a count and ``radius`` a length.
MethodUsed = create_model("MethodUsed", **{
    name: (Any, Field(title=name, description=f"As used. {option_descriptions().get(name, '')}"
                      .strip()))
    for name in FlattenOptions.field_names()})
MethodUsed.__doc__ = ("The options actually used: n_v resolved to a count and radius to a "
                      "length (null where the method has none).")


class RelaxSummary(BaseModel):
    """What the energy release did."""

    energy: str = Field(description="The energy released last (`arap`, `spring`, ...).")
    start: str = Field(description="The initial map it started from (`slit` for a patch "
                       "cut by darts: its last pattern, the new slits opened).")
    iterations: int
    initial_energy: float
    final_energy: float
    converged: bool
    stop: str = Field(description="Why it stopped: `tolerance` (converged), `exact`, "
                      "`iterations` (the cap), `flip_guard` (steps shrank against "
                      "inversion, or with holes against a hole crossing the outline) or "
                      "`time_limit` (the best map found in time).")
    boundary_overlaps: bool = Field(description="The pattern's outline crosses itself (or a "
                                    "hole crosses the outline or another hole).")
    min_step: float
    warm_start_iterations: int
    stretch_solves: int = Field(0, description="Re-solves of the barycentric start with "
                                "weights scaled by each vertex's stretch, before the "
                                "release (Yoshizawa et al. 2004; 0 for other starts).")


class DartInfo(BaseModel):
    """One dart: a slit cut from the boundary inward along mesh edges."""

    vertices: list[int] = Field(description="Vertex ids along the dart (counted "
                                "from `index_base`): the input's, or on a piece whose "
                                "seams split faces, ids of `planar_mesh.vertices` (the "
                                "first copies; below the input's vertex count the "
                                "input's own), from its boundary vertex (on a "
                                "patch's outline or a hole's rim, or on an earlier "
                                "dart's side: a branch) to its tip.")
    sides: list[list[_Point2]] = Field(description="Its two sides in the pattern: two "
                                       "polylines of [u, v] points, boundary to tip.")
    length: float = Field(description="Its 3D length, model units.")
    side_lengths: list[float] = Field(description="Its two sides' lengths in the pattern, "
                                      "model units.")
    mismatch: float = Field(description="`|a - b| / mean` of the two side lengths.")


class SeamInfo(BaseModel):
    """One seam between two pieces: where it runs and how well its sides match."""

    pieces: list[int] = Field(description="The two pieces' numbers (their `patches` "
                              "entries), the lower first.")
    labels: list[str] = Field(description="Their letters (1: A, 2: B, ...), as the "
                              "notches and the exports name them.")
    vertices: list[int] = Field(description="Vertex ids along the seam (counted "
                                "from `index_base`): ids of `planar_mesh.vertices`, the "
                                "first copy of each point (below the input's vertex count "
                                "the input's own vertices; above it points a smooth seam "
                                "added, placed on the input by `source_face`).")
    length: float = Field(description="Its 3D length, model units.")
    side_lengths: list[float] = Field(description="Its side's length in each piece's "
                                      "pattern, model units.")
    mismatch: float = Field(description="`|a - b| / mean` of the two side lengths.")
    within_tolerance: bool | None = Field(description="Whether the mismatch is within "
                                          "`seam_tolerance` (null: no matching asked).")


class NotchInfo(BaseModel):
    """A notch (match mark) on one side of a seam or dart."""

    piece: int = Field(description="The piece's number.")
    seam: int = Field(description="Index of its seam in `joins`, or `len(joins) + i` for "
                      "dart `i` of `items`.")
    number: int = Field(description="Its number, the same on both sides of the seam.")
    label: str = Field(description="Piece letter and number: `A3` meets `B3`.")
    point: _Point2 = Field(description="Where it sits on the outline, [u, v].")
    direction: _Point2 = Field(description="Unit normal into the piece: the mark's way.")


class DartsSummary(BaseModel):
    """The darts cut so that the pattern meets `max_strain`."""

    stop: Literal["limit_met", "cap", "no_candidate", "time_limit"] = Field(
        description="Why the cutting ended: `limit_met` (the limit holds), `cap` (the "
        "most darts `darts` allows), `no_candidate` (no interior vertex left to cut to) "
        "or `time_limit` (the service's time ran out).")
    count: int = Field(description="Darts cut.")
    total_length: float = Field(description="Their 3D length together, model units.")
    boundary_length: float = Field(description="3D length of the input's boundary loops "
                                   "(outlines and holes of the flattened patches).")
    length_ratio: float = Field(description="total_length / boundary_length.")
    items: list[DartInfo]
    pieces: int = Field(description="Pieces the patch was cut into where darts alone "
                        "could not meet the limit (`max_pieces`; 1: one piece). Each is "
                        "one of `patches`.")
    seam_length: float = Field(description="3D length of the seams between the pieces, "
                               "model units.")
    seams: list[list[int]] = Field(description="The edges between two pieces, as "
                                   "pairs of vertex ids as the joins' `vertices` (counted "
                                   "from `index_base`): each lies on both pieces' "
                                   "outlines.")
    joins: list[SeamInfo] = Field(default_factory=list, description="Each seam between "
                                  "two pieces, with both sides' 2D lengths.")
    seam_tolerance: float | None = Field(None, description="The `seam_tolerance` the sides "
                                         "were matched to (null: not matched).")
    mismatch_max: float = Field(0.0, description="The largest mismatch of a seam or dart.")
    match: dict[str, Any] | None = Field(None, description="What the matching did: "
                                         "`before` and `after` (each seam's then each "
                                         "dart's mismatch), `rounds`, `weight`, "
                                         "`iterations`.")
    notches: list[NotchInfo] = Field(default_factory=list, description="The notches on "
                                     "every seam and dart (`notch_spacing`).")


class PatchPlacement(BaseModel):
    """Where a patch went on the sheet: `uv = R(rotation_deg) uv_solved + offset`."""

    rotation_deg: float = Field(description="Anticlockwise turn, degrees (its least-area "
                                "bounding rectangle onto the axes; 0 with `grain`, whose "
                                "turn the pattern already has).")
    offset: _Point2 = Field(description="Translation after the turn, model units.")
    bounds: list[float] = Field(description="`[umin, vmin, umax, vmax]` of its rectangle "
                                "on the sheet, model units.")
    row: int | None = Field(description="Row of the layout, 0 at the bottom; null with "
                            "`layout=nest`.")
    sheet: int = Field(0, description="Its sheet, 0 first (`sheet_length`); 0 on a roll.")


class SheetSummary(BaseModel):
    """The stock a several-patch layout uses, and how much of it the pieces cover."""

    layout: Literal["rows", "nest"]
    width: float = Field(description="Across the roll: `sheet_width`, else the layout's "
                         "extent along u, model units.")
    length: float = Field(description="Along the roll: the layout's extent along v (on "
                          "sheets, `sheets x sheet_length`), model units.")
    sheets: int = Field(description="Sheets used (1 on a roll).")
    area: float = Field(description="width x length, model units squared.")
    pieces_area: float = Field(description="The patterns' planar area together.")
    utilisation: float = Field(description="pieces_area / area.")


class PatchSummary(BaseModel):
    """One patch of several: its faces, how well it flattened, and where it went."""

    patch: int = Field(description="The patch's number: 1, 2, ... in order of first face.")
    faces: list[int] = Field(description="Its rows of the request's `faces` (after "
                             "`repair`, of the repaired ones), 0-based; of a piece "
                             "whose smooth seams split faces, its rows of "
                             "`planar_mesh.faces`.")
    metrics: MetricsSummary  # type: ignore[valid-type]
    placement: PatchPlacement
    method: MethodUsed  # type: ignore[valid-type]
    warnings: list[str]
    relax: RelaxSummary | None = None


class SkippedPatch(BaseModel):
    """A patch `skip_bad_patches` left out, and why (its error)."""

    patch: int
    code: str = Field(description="The error it would have failed with "
                      "(`mesh_closed`, `mesh_non_manifold_edge`, ...).")
    message: str
    faces: list[int] = Field(description="Its rows of the request's `faces` (after "
                             "`repair`, of the repaired ones), 0-based.")


class FlattenResponse(BaseModel):
    """The planar pattern of the request's mesh, and how good it is."""

    uv: list[_MaybePoint2] = Field(description="(n, 2) planar coordinates per vertex, "
                                   "model units; rows follow the vertices (after "
                                   "`repair`, the repaired ones); `[null, null]` for the "
                                   "vertices of skipped patches. With darts, a vertex "
                                   "split along a dart has several planar copies: `uv` "
                                   "holds its first (the whole pattern is `planar_mesh` "
                                   "with `source_vertex`).")
    planar_mesh: PlanarMesh
    metrics: MetricsSummary  # type: ignore[valid-type]
    method: MethodUsed  # type: ignore[valid-type]
    timings_ms: dict[str, float] = Field(description="Wall time of each stage, ms "
                                         "(`parse` is the service's; the rest the core's). "
                                         "`total` is the core's whole call: at least "
                                         "every stage (`pieces` and `darts` hold the "
                                         "re-flattenings listed beside them).")
    repairs: list[str] = Field(description="What `repair` changed, one sentence each.")
    warnings: list[str]
    reproducible: bool = Field(
        True, description="False where a deadline (`relax_time_limit`, or the synchronous "
        "routes' share of FLATTEN_COMPUTE_TIMEOUT_S) cut the release short: the pattern "
        "then depends on the machine's speed and load. True: the same mesh and options "
        "give this pattern bit for bit.")
    relax: RelaxSummary | None = Field(
        None, description="The energy release's report (null with `relax=none`).")
    auto_tried: dict[str, float] | None = Field(
        None, description="With `n_v`/`radius` `auto`: each candidate tried and its "
        "E_S + E_C (the least was kept).")
    loops: list[list[int]] = Field(
        [], description="The pattern's boundary loops as indices of "
        "`planar_mesh.vertices` (the request's `index_base`; without darts the input's "
        "vertex indices): each patch's outline, then its holes.")
    patches: list[PatchSummary] | None = Field(
        None, description="Several patches: each one's faces, metrics and placement on "
        "the sheet (null for one patch).")
    skipped: list[SkippedPatch] = Field(
        [], description="Patches left out by `skip_bad_patches`, with their error.")
    sheet: SheetSummary | None = Field(
        None, description="Several patches: the stock the layout uses (null for one).")
    darts: DartsSummary | None = Field(
        None, description="The darts cut (null when `darts` is `none` or none was needed).")
    grain_turn: float | None = Field(
        None, description="With `grain`: the angle the pattern was turned, radians "
        "anticlockwise (several patches: null; each patch's `placement` and `method` "
        "keep its own).")


class MethodInfo(BaseModel):
    name: str
    description: str


class MethodsResponse(BaseModel):
    """The methods, and each option as a JSON Schema (type, choices, default, range)."""

    methods: list[MethodInfo]
    parameters: dict[str, dict[str, Any]] = Field(description="The flattening options.")
    export_parameters: dict[str, dict[str, Any]] = Field(
        description="The export options (format=dxf, svg or png).")


class Health(BaseModel):
    status: Literal["ok"] = "ok"


class Readiness(BaseModel):
    status: Literal["ready", "not_ready"]
    workers: int = Field(description="Worker processes configured.")
    alive: int = Field(description="Worker processes alive.")
    running: int = Field(description="Jobs running now.")
    queued: int = Field(description="Jobs waiting for a worker.")
    max_jobs: int = Field(description="Admission bound on running + queued jobs.")


class Problem(BaseModel):
    """An error (RFC 9457 problem details) with the stable `code` to branch on."""

    type: str = Field(description="URI naming the problem; it ends in `code`.")
    title: str
    status: int
    detail: str = Field(description="What is wrong and what to do, for a person.")
    instance: str = Field(description="The request path.")
    code: str = Field(description="Stable machine-readable code (`mesh_not_disk`, ...).")
    details: dict[str, Any] | None = Field(None, description="Small facts (counts, first "
                                           "offending indices).")
    errors: list[dict[str, Any]] | None = Field(None, description="Field errors of a "
                                                "request that failed validation.")


class JobInfo(BaseModel):
    """An asynchronous job: where it is, and where its result will be."""

    id: str = Field(description="The job's id (in its URLs).")
    status: Literal["queued", "running", "succeeded", "failed", "cancelled"] = Field(
        description="`queued` until a worker takes it, `running`, then one of "
        "`succeeded`, `failed` (see `error`) or `cancelled`.")
    kind: Literal["json", "file"] = Field(description="`json` (arrays, POST /v1/jobs) or "
                                          "`file` (an upload, POST /v1/jobs/file).")
    progress: float | None = Field(None, description="Fraction done, 0 to 1, growing "
                                   "while it runs; 1 when it succeeded; null before a "
                                   "worker reports.")
    stage: str | None = Field(None, description="What the worker is doing: `map` (the "
                              "initial map), the release's stages (`symmetric_dirichlet`, "
                              "`spring`, `polish`, ...), `metrics`; with `max_pieces`, "
                              "`pieces` (its progress the share of the faces in pieces "
                              "that meet `max_strain`).")
    created_at: dt.datetime = Field(description="When it was accepted (UTC).")
    started_at: dt.datetime | None = Field(None, description="When a worker last took it.")
    finished_at: dt.datetime | None = None
    expires_at: dt.datetime | None = Field(None, description="When the finished job and "
                                           "its result are deleted (FLATTEN_RESULT_TTL_S).")
    attempts: int = Field(description="Times a worker took it (more than 1 after its "
                          "service or worker died and it was re-queued).")
    cancel_requested: bool = Field(description="DELETE asked to stop it while running.")
    error: Problem | None = Field(None, description="Why it failed (problem+json, as the "
                                  "synchronous route would have answered).")
    status_url: str = Field(description="This document's URL.")
    result_url: str = Field(description="GET it for the result once `succeeded`.")
