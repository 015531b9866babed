"""Output formats by name: one table from ``format`` to writer, media type and extension.

The CLI's ``--format`` and the API's ``?format=`` take the same names
(:data:`OutputFormat`). Writers are imported on first use, so ``flatten_core`` stays
importable without the ``export`` extra; a format whose writer is missing raises
``unsupported_format`` with the reason instead of failing at import. Importing this module
costs no numpy: the CLI's ``--help`` reads :data:`FORMATS`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import TYPE_CHECKING, Literal, get_args

from flatten_core import errors
from flatten_core.export.options import ExportOptions

if TYPE_CHECKING:  # pragma: no cover - the CLI reads FORMATS without importing the pipeline
    from flatten_core.result import FlattenResult

__all__ = ["OutputFormat", "FORMATS", "MEDIA_TYPES", "EXTENSIONS", "write"]

OutputFormat = Literal["json", "glb", "dxf", "svg", "png", "dxf-aama"]
FORMATS: tuple[str, ...] = get_args(OutputFormat)

#: Media type of each format (DXF: IANA's ``image/vnd.dxf``; GLB: ``model/gltf-binary``).
MEDIA_TYPES: dict[str, str] = {
    "json": "application/json",
    "glb": "model/gltf-binary",
    "dxf": "image/vnd.dxf",
    "svg": "image/svg+xml",
    "png": "image/png",
    "dxf-aama": "image/vnd.dxf",
}

#: File name extension of each format, with the dot.
EXTENSIONS: dict[str, str] = {name: f".{name.split('-')[0]}" for name in FORMATS}

#: format -> (module under flatten_core, its writer ``(result, options) -> bytes``, what
#: that module needs). Imported on first use.
_WRITERS: dict[str, tuple[str, str, str]] = {
    "json": ("document", "write_json", "orjson"),
    "glb": ("export.gltf", "flatten_result_glb", "the glTF writer"),
    "dxf": ("export.dxf", "write_dxf", "ezdxf and shapely (pip install 'flatten-service[export]')"),
    "svg": ("export.svg", "write_svg", "shapely (pip install 'flatten-service[export]')"),
    "png": ("export.picture", "write_png",
            "matplotlib (pip install 'flatten-service[export]')"),
    "dxf-aama": ("export.aama", "write_dxf_aama",
                 "ezdxf and shapely (pip install 'flatten-service[export]')"),
}


def _writer(format: str) -> Callable[[FlattenResult, ExportOptions], bytes]:
    name, function, needs = _WRITERS[format]
    try:
        module = importlib.import_module(f"flatten_core.{name}")
    except ModuleNotFoundError as exc:
        missing = exc.name or "?"
        raise errors.UnsupportedFormat(
            f"The {format} format needs {needs}; module {missing!r} is missing.",
            format=format, missing=missing) from None
    return getattr(module, function)


def write(result: FlattenResult, format: OutputFormat = "json",
          options: ExportOptions | None = None) -> bytes:
    """``result`` encoded as ``format`` (one of :data:`FORMATS`), ready to send or save.

    Parameters
    ----------
    result : FlattenResult
    format : {"json", "glb", "dxf", "svg", "png", "dxf-aama"}
        ``json`` is :mod:`flatten_core.document` (0-based faces); ``svg`` the cut
        pattern; ``dxf-aama`` the pattern as AAMA / ASTM D6673 blocks
        (:mod:`flatten_core.export.aama`); ``png`` the distortion picture (its SVG form is
        :func:`flatten_core.export.picture.write_picture` with ``image_format="svg"``).
    options : ExportOptions, optional
        Export options; ``json`` and ``glb`` ignore them.

    Raises
    ------
    UnsupportedFormat
        Unknown ``format``, or its writer or a library it needs is not installed.
    """
    if format not in _WRITERS:
        raise errors.UnsupportedFormat(
            f"format must be one of {', '.join(FORMATS)}; got {format!r}.",
            format=format, allowed=list(FORMATS))
    return _writer(format)(result, ExportOptions() if options is None else options)
