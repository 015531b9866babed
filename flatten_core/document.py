"""The one JSON document of a flattening: what the CLI writes, ``POST /v1/flatten``
answers and a job's result returns (the API's ``FlattenResponse``).

``uv (n, 2)``, ``planar_mesh`` (the pattern as a mesh: vertices ``(N, 3)`` with z = 0,
faces ``(M, 3)`` in the caller's ``index_base``; with darts or pieces N > n,
``source_vertex (N,)`` names each planar vertex's input vertex (-1 for a point a smooth
seam added), and ``source_face (N,)`` / ``source_barycentric (N, 3)`` an input face it
lies on and its weights on that face's corners; where smooth seams split faces, M > m and
``patches[].faces`` are rows of these faces), ``metrics``, ``method`` (the options as
used), ``timings_ms``, ``repairs``, ``warnings``, ``reproducible`` (false where a deadline
cut a stage short), ``relax``, ``auto_tried``, for holes and several patches ``loops``
(each patch's outline, then its holes, as indices of ``planar_mesh.vertices`` in the
caller's ``index_base``), ``patches`` (per patch its faces, metrics and placement; null
for one patch), ``skipped`` and ``sheet`` (the stock the layout uses), and ``darts``
and ``grain_turn``. The arrays stay numpy
arrays until orjson writes them (no ``tolist()``); the ``uv`` rows of skipped patches'
vertices, NaN, are written as null (JSON has no NaN).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import orjson

if TYPE_CHECKING:  # pragma: no cover - the writers import no pipeline at run time
    from flatten_core.export.options import ExportOptions
    from flatten_core.result import FlattenResult

__all__ = ["header", "darts_summary", "document", "encode", "write_json"]

_ORJSON = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_SERIALIZE_DATACLASS


def header(result: FlattenResult, extra_ms: dict[str, float] | None = None) -> dict[str, Any]:
    """The document's fields other than the arrays (small; a job stores them as they are).

    Parameters
    ----------
    result : FlattenResult
    extra_ms : dict, optional
        Timings of stages outside the core (the service's ``parse``), milliseconds; they
        come first in ``timings_ms``.
    """
    return {
        "metrics": result.metrics.summary(),
        "method": result.options,
        "timings_ms": {**(extra_ms or {}), **result.timings_ms},
        "repairs": list(result.mesh.repairs),
        "warnings": list(result.warnings),
        "reproducible": result.reproducible,
        "relax": None if result.relax is None else result.relax.summary(),
        "auto_tried": result.auto_tried,
        "patches": None if result.patches is None else [p.summary() for p in result.patches],
        "skipped": list(result.skipped),
        "sheet": _sheet(result),
        "grain_turn": result.grain_turn,
    }


def _sheet(result: FlattenResult) -> dict[str, Any] | None:
    """The ``sheet`` field: the stock of a several-patch layout (:func:`.layout.sheet.stock`)."""
    if not result.patches:
        return None
    from flatten_core.layout.sheet import stock

    return stock(result)


def darts_summary(result: FlattenResult, index_base: int = 0) -> dict[str, Any] | None:
    """The ``darts`` field: why the cutting ended, the darts' count and lengths, each
    dart's input vertex ids (in ``index_base``), planar sides, their 2D lengths and
    mismatch, the pieces and their seams, each seam (``joins``: its two pieces, input
    vertex ids, 3D length, both sides' 2D lengths, the relative mismatch, whether within
    ``seam_tolerance``), what the matching did and the notches; None without darts or
    pieces.

    Parameters
    ----------
    result : FlattenResult
    index_base : {0, 1}
    """
    if result.cut is None:
        return None
    out = result.cut.summary()
    for item in out["items"]:
        item["vertices"] = [i + index_base for i in item["vertices"]]
    out["seams"] = [[a + index_base, b + index_base] for a, b in out["seams"]]
    for join in out["joins"]:
        join["vertices"] = [i + index_base for i in join["vertices"]]
    return out


def document(result: FlattenResult, index_base: int = 0,
             extra_ms: dict[str, float] | None = None) -> dict[str, Any]:
    """The document as a dict whose arrays are numpy arrays.

    Parameters
    ----------
    result : FlattenResult
    index_base : {0, 1}
        Base of ``planar_mesh.faces`` (the request's; the core's faces are 0-based).
    extra_ms : dict, optional
        See :func:`header`.
    """
    uv = np.ascontiguousarray(result.uv, dtype=np.float64)
    planar_uv = result.planar_uv
    planar = np.zeros((len(planar_uv), 3))
    planar[:, :2] = planar_uv
    faces = np.ascontiguousarray(result.planar_mesh.faces, dtype=np.int64)
    source = face = weights = None
    if result.cut is not None:
        own = result.cut.source_vertex
        source = np.ascontiguousarray(np.where(own >= 0, own + index_base, -1),
                                      dtype=np.int64)
        face, weights = result.cut.sources(result.mesh)
        face = np.ascontiguousarray(face + index_base, dtype=np.int64)
        weights = np.ascontiguousarray(weights, dtype=np.float64)
    return {
        "uv": uv,
        "planar_mesh": {"vertices": planar,
                        "faces": faces + index_base if index_base else faces,
                        "index_base": index_base,
                        "source_vertex": source,
                        "source_face": face,
                        "source_barycentric": weights},
        "loops": [loop + index_base if index_base else loop for loop in result.loops],
        **header(result, extra_ms),
        "darts": darts_summary(result, index_base),
    }


def encode(result: FlattenResult, index_base: int = 0,
           extra_ms: dict[str, float] | None = None) -> bytes:
    """The document as JSON bytes (orjson, straight from the arrays).

    Parameters
    ----------
    result : FlattenResult
    index_base : {0, 1}
    extra_ms : dict, optional
        See :func:`document`.
    """
    return orjson.dumps(document(result, index_base, extra_ms), option=_ORJSON)


def write_json(result: FlattenResult, options: ExportOptions | None = None) -> bytes:
    """The ``json`` entry of the format table: :func:`encode` with 0-based faces.

    Parameters
    ----------
    result : FlattenResult
    options : ExportOptions, optional
        Unused: the document has no export options (the table gives every writer them).
    """
    del options
    return encode(result)
