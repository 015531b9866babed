"""Distortion picture (matplotlib, Agg): where the pattern stretches, shrinks or shears.

The planar mesh is drawn with each face coloured by its area ratio A'/A (log scale,
blue shrunk, red stretched, white exact) or by the strain of its most strained edge
(linear, symmetric about 0), with a colour bar and the metrics in the title; flipped
faces are outlined in black, outlines and holes drawn, darts in orange, and every patch
of several numbered. Optionally the 3D patch, coloured alike, sits beside it.
This is the only module of ``flatten_core`` that imports matplotlib, and it never
touches pyplot or the global backend: figures are drawn on their own Agg canvas.
"""

from __future__ import annotations

import io
import textwrap
from typing import Literal

import matplotlib
import numpy as np
from matplotlib import colors
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from flatten_core import errors
from flatten_core.cutting.seams import piece_letter
from flatten_core.export.options import ExportOptions
from flatten_core.export.pattern import made_by, notches_of, pieces_of
from flatten_core.mesh.geometry import signed_areas
from flatten_core.result import FlattenResult

__all__ = ["DPI", "ImageFormat", "face_values", "face_edge_strain", "colour_norm",
           "patch_on_table", "distortion_figure", "write_picture", "write_png"]

ImageFormat = Literal["png", "svg"]

#: Pixels per inch: the figure is ``image_width / DPI`` by ``image_height / DPI`` inches.
DPI = 100
#: Colour limits cover this central share of the face values; the colour bar shows
#: arrows when values lie outside (one sliver face must not wash out the rest).
_CLIP_PERCENT = 99.0


def face_edge_strain(result: FlattenResult) -> np.ndarray:
    """(m,) float64 per face, the signed strain (L' - L) / L of its most strained edge.

    A face's three edges are looked up in the mesh's edge table, whose order is the one
    ``result.metrics.edge_strain`` is measured in.
    """
    table = result.planar_mesh.edge_table
    strain = np.asarray(result.metrics.edge_strain, dtype=np.float64)
    if len(strain) != len(table.edges):
        raise errors.InvalidOption(
            "metrics.edge_strain does not follow the mesh's edges; re-measure the result.",
            option="colour_by")
    per_corner = strain[table.edge_of_half.reshape(-1, 3)]  # (m, 3)
    pick = np.abs(per_corner).argmax(axis=1)
    return per_corner[np.arange(len(per_corner)), pick]


def face_values(result: FlattenResult, colour_by: str) -> np.ndarray:
    """(m,) float64 the quantity each face is coloured by (``area_ratio``: A'/A)."""
    if colour_by == "area_ratio":
        return np.asarray(result.metrics.face_area_ratio, dtype=np.float64)
    if colour_by == "edge_strain":
        return face_edge_strain(result)
    raise errors.InvalidOption(f"colour_by must be 'area_ratio' or 'edge_strain'; got "
                               f"{colour_by!r}.", option="colour_by")


def colour_norm(values: np.ndarray, colour_by: str) -> tuple[colors.Normalize, str]:
    """The colour scale for ``values`` and the colour bar's ``extend`` setting.

    ``area_ratio``: a log scale symmetric about 1 (a face at half the area is as far from
    white as one at twice). ``edge_strain``: linear, symmetric about 0. Both span the
    central :data:`_CLIP_PERCENT` of the values, at least +-1 % so an exact map is white.
    """
    lo_q, hi_q = (100.0 - _CLIP_PERCENT) / 2, 100.0 - (100.0 - _CLIP_PERCENT) / 2
    if colour_by == "area_ratio":
        logs = np.log(np.clip(values, np.finfo(float).tiny, None))
        reach = max(np.abs(np.percentile(logs, [lo_q, hi_q])).max(), np.log(1.01))
        norm: colors.Normalize = colors.LogNorm(vmin=np.exp(-reach), vmax=np.exp(reach))
        over, under = logs.max() > reach, logs.min() < -reach
    else:
        reach = max(np.abs(np.percentile(values, [lo_q, hi_q])).max(), 0.01)
        norm = colors.Normalize(vmin=-reach, vmax=reach)
        over, under = values.max() > reach, values.min() < -reach
    extend = {(True, True): "both", (True, False): "max", (False, True): "min",
              (False, False): "neither"}[(bool(over), bool(under))]
    return norm, extend


def _title(result: FlattenResult, options: ExportOptions) -> str:
    m = result.metrics
    what = ("area ratio A'/A per face" if options.colour_by == "area_ratio"
            else "strain of each face's most strained edge")
    count = f"{len(result.patches)} patches, " if result.patches else ""
    return (f"{'; '.join(made_by(result))}; {count}{result.mesh.n_faces} faces: {what}\n"
            f"E_S {m.area_error:.4f}   E_C {m.shape_error:.4f}   flipped {m.flipped_faces}   "
            f"A'/A {m.area_ratio_min:.3g}..{m.area_ratio_max:.3g}   "
            f"|strain| max {m.strain_max:.3g}, p95 {m.strain_p95:.3g}")


def patch_on_table(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n, 3) the patch turned so its mean normal points up (+z), longest spread along x.

    matplotlib's 3D axes keep z vertical on screen; turning the patch to lie "on a
    table" gives every patch the same oblique view, whatever its file's up axis.
    The motion is rigid (a rotation about the centroid), so shapes are not distorted.
    """
    p = vertices[faces]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]).sum(axis=0)  # 2 x area-weighted
    centred = vertices - vertices.mean(axis=0)
    length = np.linalg.norm(normal)
    if length == 0:  # a closed-looking patch has no mean side; keep the file's axes
        return centred
    n = normal / length
    flat = centred - np.outer(centred @ n, n)
    _, _, vt = np.linalg.svd(flat, full_matrices=False)
    e1 = vt[0] - (vt[0] @ n) * n
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    return centred @ np.stack([e1, e2, n], axis=1)


def distortion_figure(result: FlattenResult, options: ExportOptions | None = None) -> Figure:
    """A matplotlib :class:`Figure` (on an Agg canvas) of the flattening's distortion.

    Text scales with the picture (10 pt at 1200 x 750 px), so small pictures keep room
    for the plot.

    Parameters
    ----------
    result : FlattenResult
    options : ExportOptions, optional
        Reads ``colour_by``, ``image_width``, ``image_height`` and ``show_3d``.
    """
    options = ExportOptions() if options is None else options
    with matplotlib.rc_context({"font.size": _font_pt(options)}):
        return _draw(result, options)


def _font_pt(options: ExportOptions) -> float:
    """Base font size: 10 pt at 1200 x 750 px, scaled with the picture (5 to 20 pt)."""
    return 10.0 * float(np.clip(min(options.image_width / 1200,
                                    options.image_height / 750), 0.5, 2.0))


def _drawn(result: FlattenResult) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(uv, vertices, faces, ids)`` to draw, of the planar mesh (with darts the cut one):
    the vertices of skipped patches (NaN uv, in no face) left out, ``ids`` the planar row
    of each drawn vertex."""
    uv = np.asarray(result.planar_uv, dtype=np.float64)
    planar = result.planar_mesh
    faces = planar.faces
    if np.isfinite(uv).all():
        return uv, planar.vertices, faces, np.arange(len(uv))
    ids = np.unique(faces)
    return uv[ids], planar.vertices[ids], np.searchsorted(ids, faces), ids


def _draw(result: FlattenResult, options: ExportOptions) -> Figure:
    uv, vertices, faces, ids = _drawn(result)
    values = face_values(result, options.colour_by)
    norm, extend = colour_norm(values, options.colour_by)
    cmap = "RdBu_r"

    fig = Figure(figsize=(options.image_width / DPI, options.image_height / DPI), dpi=DPI,
                 layout="constrained")
    FigureCanvasAgg(fig)
    if options.show_3d:
        ax3 = fig.add_subplot(1, 2, 1, projection="3d")
        ax2 = fig.add_subplot(1, 2, 2)
        v = patch_on_table(vertices, faces)
        face_rgba = matplotlib.colormaps[cmap](norm(values))
        ax3.add_collection3d(Poly3DCollection(v[faces], facecolors=face_rgba, linewidths=0,
                                              edgecolors=face_rgba, shade=True,
                                              antialiased=False))
        lo, hi = v.min(axis=0), v.max(axis=0)
        ax3.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), zlim=(lo[2], hi[2]))
        ax3.set_title("3D patch (mean normal up)")
        ax3.set_box_aspect(np.maximum(hi - lo, 1e-3 * (hi - lo).max()), zoom=1.3)
        ax3.view_init(elev=35.0, azim=-60.0)
        ax3.set_axis_off()
    else:
        ax2 = fig.add_subplot(1, 1, 1)
    coloured = ax2.tripcolor(uv[:, 0], uv[:, 1], faces, facecolors=values, cmap=cmap,
                             norm=norm, edgecolors="none")
    bad = faces[signed_areas(uv, faces) <= 0]
    if len(bad):
        ax2.triplot(uv[:, 0], uv[:, 1], bad, color="black", linewidth=0.6,
                    label=f"flipped faces ({len(bad)})")
        ax2.legend(loc="upper right")
    pieces = pieces_of(result)
    extent = float(np.ptp(uv, axis=0).max())
    cut = result.cut
    lettered = cut is not None and (cut.pieces > 1 or bool(cut.notches))
    for number, outline, holes, _ in pieces:
        for loop in (outline, *holes):
            ring = np.searchsorted(ids, loop)
            ax2.plot(*uv[np.r_[ring, ring[:1]]].T, color="black", linewidth=0.5)
        if len(pieces) > 1 or lettered:  # each patch's number (a piece's letter),
            rim = uv[np.searchsorted(ids, outline)]  # smaller on small patches
            share = float(np.ptp(rim, axis=0).min()) / max(extent, np.finfo(float).tiny)
            name = piece_letter(number or 1) if lettered else str(number)
            ax2.annotate(name, rim.mean(axis=0), ha="center", va="center",
                         weight="bold",
                         fontsize=_font_pt(options) * float(np.clip(share / 0.08, 0.35, 1.0)))
    if result.cut is not None and result.cut.darts:
        sides = [np.searchsorted(ids, side) for dart in result.cut.darts
                 for side in dart.planar]
        for k, side in enumerate(sides):
            ax2.plot(*uv[side].T, color="#ff7f00", linewidth=1.2,
                     label=None if k else f"darts ({len(result.cut.darts)})")
        ax2.legend(loc="upper right")
    marks = notches_of(result)
    for k, n in enumerate(marks):  # the match marks, labelled so that A3 meets B3
        ax2.plot(*np.stack([n.start, n.end]).T, color="#00a0a0", linewidth=1.0,
                 label=None if k else f"notches ({len(marks)})")
        ax2.annotate(n.label, n.label_at, ha="center", va="center", color="#006060",
                     fontsize=0.45 * _font_pt(options))
    if marks:
        ax2.legend(loc="upper right")
    ax2.set_aspect("equal")
    ax2.set(xlabel="u (input units)", ylabel="v (input units)", title="planar pattern")
    # The bar hangs off the plot itself, so it stays beside the pattern whatever its aspect.
    bar = fig.colorbar(coloured, cax=ax2.inset_axes((1.04, 0.0, 0.035, 1.0)), extend=extend)
    bar.set_label(_bar_label(values, norm, options.colour_by))
    # The bar shows the part of the scale the faces use (the scale stays symmetric, so
    # white is exact); faces beyond the scale are the arrows its label counts.
    lo_v, hi_v = max(norm.vmin, float(values.min())), min(norm.vmax, float(values.max()))
    if lo_v < hi_v:
        bar.ax.set_ylim(lo_v, hi_v)
    if options.colour_by == "area_ratio":
        ticks = np.geomspace(lo_v, hi_v, 5) if lo_v < hi_v else np.array([lo_v])
        bar.set_ticks(ticks, labels=[f"{t:.3g}" for t in ticks])
        bar.ax.minorticks_off()
    # Wrap the title to the picture's width (a character is about 0.55 em wide).
    title_pt = 1.1 * _font_pt(options)
    chars = max(24, int(options.image_width / (0.55 * title_pt * DPI / 72)))
    title = "\n".join(textwrap.fill(line, chars) for line in _title(result, options).split("\n"))
    fig.suptitle(title, fontsize=title_pt)
    return fig


def _bar_label(values: np.ndarray, norm: colors.Normalize, colour_by: str) -> str:
    """The colour bar's label: the quantity, and when the colour scale clips faces, how
    many on each side and the real extreme (the arrows at the bar's ends)."""
    name = ("A'/A (log scale; 1 = exact)" if colour_by == "area_ratio"
            else "(L' - L) / L (0 = exact)")
    clipped = []
    below = int(np.count_nonzero(values < norm.vmin))
    above = int(np.count_nonzero(values > norm.vmax))
    if below:
        clipped.append(f"{below} faces below {norm.vmin:.3g} (min {values.min():.3g})")
    if above:
        clipped.append(f"{above} faces above {norm.vmax:.3g} (max {values.max():.3g})")
    return "; ".join([name, *clipped])


def write_picture(result: FlattenResult, options: ExportOptions | None = None,
                  image_format: ImageFormat = "png") -> bytes:
    """The distortion picture as PNG (``image_width`` x ``image_height`` pixels) or SVG.

    Parameters
    ----------
    result : FlattenResult
    options : ExportOptions, optional
    image_format : {"png", "svg"}

    Returns
    -------
    bytes
        The encoded image.
    """
    if image_format not in ("png", "svg"):
        raise errors.UnsupportedFormat(
            f"The distortion picture is written as 'png' or 'svg', not {image_format!r}.")
    options = ExportOptions() if options is None else options
    buf = io.BytesIO()
    # Ticks and their labels are made while drawing: draw under the same font size.
    with matplotlib.rc_context({"font.size": _font_pt(options)}):
        _draw(result, options).savefig(buf, format=image_format, dpi=DPI)
    return buf.getvalue()


def write_png(result: FlattenResult, options: ExportOptions | None = None) -> bytes:
    """The distortion picture as PNG: the ``png`` entry of the format table.

    Parameters
    ----------
    result : FlattenResult
    options : ExportOptions, optional
    """
    return write_picture(result, options, image_format="png")
