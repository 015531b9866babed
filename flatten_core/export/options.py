"""How a flattening is written out: one frozen options object for every export format.

:class:`ExportOptions` owns the names, allowed values and defaults of the export options,
as :class:`flatten_core.pipeline.FlattenOptions` does for the flattening; the CLI reads
its fields by name and the HTTP layer can reuse them unchanged. Each writer reads only
the fields that concern it (``units`` the DXF and SVG patterns, ``colour_by`` the
picture ...).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from numbers import Integral, Real
from typing import Any, Literal, get_args

from flatten_core import errors
from flatten_core.constants import TOL

__all__ = [
    "Units",
    "ColourBy",
    "UNITS",
    "COLOUR_BY",
    "INSUNITS",
    "MM_PER_UNIT",
    "MIN_IMAGE_SIDE",
    "MAX_IMAGE_SIDE",
    "MAX_IMAGE_PIXELS",
    "MAX_SEAM_ALLOWANCE",
    "ExportOptions",
]

Units = Literal["unitless", "mm", "cm", "m", "in", "ft"]
ColourBy = Literal["area_ratio", "edge_strain"]

UNITS: tuple[str, ...] = get_args(Units)
COLOUR_BY: tuple[str, ...] = get_args(ColourBy)

#: DXF ``$INSUNITS`` code of each unit (AutoCAD's table: 0 unitless, 1 inches, 2 feet,
#: 4 millimetres, 5 centimetres, 6 metres).
INSUNITS: dict[str, int] = {"unitless": 0, "in": 1, "ft": 2, "mm": 4, "cm": 5, "m": 6}

#: Millimetres per input unit, for the SVG's millimetre viewBox. ``unitless`` is drawn at
#: one unit to the millimetre (the SVG says so in its ``<desc>``).
MM_PER_UNIT: dict[str, float] = {"unitless": 1.0, "mm": 1.0, "cm": 10.0, "m": 1000.0,
                                 "in": 25.4, "ft": 304.8}

#: Smallest picture side in pixels (below it the title and colour bar leave no plot).
MIN_IMAGE_SIDE = 200
#: Largest picture side in pixels (a 16k PNG is already ~1 GiB of RGBA while drawing).
MAX_IMAGE_SIDE = 8192
#: Most pixels of a picture, width times height (4096 x 4096, or 8192 x 2048).
MAX_IMAGE_PIXELS = 4096 * 4096
#: Widest seam allowance, input units: the largest coordinate validation accepts.
MAX_SEAM_ALLOWANCE = TOL.max_coordinate


@dataclass(frozen=True)
class ExportOptions:
    """What goes into a pattern or picture; each field has one name in the CLI and API.

    Attributes
    ----------
    units : {"unitless", "mm", "cm", "m", "in", "ft"}
        What one input unit is. It sets the DXF's ``$INSUNITS`` and the SVG's scale to
        millimetres; the coordinates themselves stay in input units (true scale).
        ``unitless`` writes ``$INSUNITS = 0`` and draws one unit per millimetre in SVG.
    seam_allowance : float from 0 to MAX_SEAM_ALLOWANCE
        Width of the seam (or cutting) allowance in input units: an outline offset
        outward by this much goes on its own layer. 0 leaves it out.
    internal_edges : bool
        Also draw the mesh's interior edges, on their own layer (fold or score lines,
        and a check of the triangulation).
    label : bool
        Add a text label with the method and the metrics (E_S, E_C, flips, strain).
    colour_by : {"area_ratio", "edge_strain"}
        What the picture colours each planar face by: its area ratio A'/A, or the
        engineering strain (L' - L) / L of its most strained edge.
    image_width, image_height : int
        Picture size in pixels (PNG) or in pixels at 100 dpi (SVG picture), each side
        and the pixel count bounded (the bounds are in the schema).
    show_3d : bool
        Draw the 3D patch, coloured alike, beside the planar one in the picture.
    """

    units: Units = "unitless"
    seam_allowance: float = 0.0
    internal_edges: bool = False
    label: bool = True
    colour_by: ColourBy = "area_ratio"
    image_width: int = 1600
    image_height: int = 1000
    show_3d: bool = False

    def __post_init__(self) -> None:
        _check_choice("units", self.units, UNITS)
        _check_choice("colour_by", self.colour_by, COLOUR_BY)
        if isinstance(self.seam_allowance, bool) \
                or not isinstance(self.seam_allowance, Real) \
                or not math.isfinite(self.seam_allowance) \
                or not 0 <= self.seam_allowance <= MAX_SEAM_ALLOWANCE:
            raise errors.InvalidOption(
                f"seam_allowance must be a length from 0 to {MAX_SEAM_ALLOWANCE:g} in input "
                f"units; got {self.seam_allowance!r}.", option="seam_allowance")
        for name in ("internal_edges", "label", "show_3d"):
            if not isinstance(getattr(self, name), bool):
                raise errors.InvalidOption(
                    f"{name} must be true or false; got {getattr(self, name)!r}.", option=name)
        for name in ("image_width", "image_height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, Integral) \
                    or not MIN_IMAGE_SIDE <= value <= MAX_IMAGE_SIDE:
                raise errors.InvalidOption(
                    f"{name} must be a whole number of pixels from {MIN_IMAGE_SIDE} to "
                    f"{MAX_IMAGE_SIDE}; "
                    f"got {value!r}.", option=name)
        if self.image_width * self.image_height > MAX_IMAGE_PIXELS:
            raise errors.InvalidOption(
                f"image_width x image_height must be at most {MAX_IMAGE_PIXELS} pixels "
                f"({MAX_IMAGE_PIXELS >> 12} x 4096); got {self.image_width} x "
                f"{self.image_height}.", option="image_height")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """The option names, in declaration order."""
        return tuple(f.name for f in fields(cls))


def _check_choice(name: str, value: Any, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise errors.InvalidOption(
            f"{name} must be one of {', '.join(map(repr, allowed))}; got {value!r}.",
            option=name, allowed=list(allowed))
