"""Output formats by name: one table from ``format`` to writer, media type and extension.

The CLI's ``--format`` and the API's ``?format=`` take the same names
(:data:`OutputFormat`). Writers are imported on first use, so ``flatten_core`` stays
importable without the ``export`` extra; a format whose writer is missing raises
``unsupported_format`` with the reason instead of failing at import.
"""

from __future__ import annotations

import importlib
import json
from typing import Literal, get_args

from flatten_core import errors
from flatten_core.export.options import ExportOptions
from flatten_core.pipeline import FlattenResult

__all__ = ["OutputFormat", "FORMATS", "MEDIA_TYPES", "EXTENSIONS", "write"]

OutputFormat = Literal["json", "glb", "dxf", "svg", "png"]
FORMATS: tuple[str, ...] = get_args(OutputFormat)

#: Media type of each format (DXF: IANA's ``image/vnd.dxf``; GLB: ``model/gltf-binary``).
MEDIA_TYPES: dict[str, str] = {
    "json": "application/json",
    "glb": "model/gltf-binary",
    "dxf": "image/vnd.dxf",
    "svg": "image/svg+xml",
    "png": "image/png",
}

#: File name extension of each format, with the dot.
EXTENSIONS: dict[str, str] = {name: f".{name}" for name in FORMATS}

#: format -> (its module under flatten_core.export, what that module needs).
_WRITERS: dict[str, tuple[str, str]] = {
    "glb": ("gltf", "the glTF writer"),
    "dxf": ("dxf", "ezdxf and shapely (pip install 'flatten-service[export]')"),
    "svg": ("svg", "shapely (pip install 'flatten-service[export]')"),
    "png": ("picture", "matplotlib (pip install 'flatten-service[export]')"),
}


def _module(format: str):
    name, needs = _WRITERS[format]
    try:
        return importlib.import_module(f"{__package__}.{name}")
    except ModuleNotFoundError as exc:
        missing = exc.name or "?"
        raise errors.UnsupportedFormat(
            f"The {format} format needs {needs}; module {missing!r} is missing.",
            format=format, missing=missing) from None


def write(result: FlattenResult, format: OutputFormat = "json",
          options: ExportOptions | None = None) -> bytes:
    """``result`` encoded as ``format`` (one of :data:`FORMATS`), ready to send or save.

    Parameters
    ----------
    result : FlattenResult
    format : {"json", "glb", "dxf", "svg", "png"}
        ``svg`` is the cut pattern; ``png`` the distortion picture (its SVG form is
        :func:`flatten_core.export.picture.write_picture` with ``image_format="svg"``).
    options : ExportOptions, optional
        Export options; ``json`` and ``glb`` ignore them.

    Raises
    ------
    UnsupportedFormat
        Unknown ``format``, or its writer or a library it needs is not installed.
    """
    if format not in FORMATS:
        raise errors.UnsupportedFormat(
            f"format must be one of {', '.join(FORMATS)}; got {format!r}.",
            format=format, allowed=list(FORMATS))
    options = ExportOptions() if options is None else options
    if format == "json":
        return json.dumps(result.to_dict()).encode("utf-8")
    module = _module(format)
    if format == "glb":
        return module.flatten_result_glb(result)  # write_glb is its array-level form
    if format == "dxf":
        return module.write_dxf(result, options)
    if format == "svg":
        return module.write_svg(result, options)
    return module.write_picture(result, options, image_format="png")
