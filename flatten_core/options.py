"""The flattening options: every option's name, allowed values and default, in one place.

The CLI, the JSON API and the docs use these names unchanged (:class:`FlattenOptions`).
This module imports neither numpy nor scipy, so the CLI's ``--help`` stays quick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from numbers import Integral, Real
from typing import Any, Literal, get_args

from . import errors

__all__ = ["Method", "Weights", "Radius", "FrameName", "Relax", "RelaxStart", "Layout",
           "METHODS",
           "MAX_N_V", "MAX_STRAIN", "MAX_DARTS", "MAX_PIECES", "FlattenOptions"]

Method = Literal["virtual_boundary", "fixed_circle", "lscm"]
Weights = Literal["inverse_distance", "uniform", "mean_value"]
RadiusRule = Literal["default", "eq8", "auto"]
Radius = RadiusRule | float
FrameName = Literal["fitted", "xy"]
Relax = Literal["none", "arap", "symmetric_dirichlet", "spring", "metric"]
RelaxStart = Literal["best", "method"]
Layout = Literal["rows", "nest"]

METHODS: tuple[str, ...] = get_args(Method)

#: Most virtual nodes ``n_v`` accepted: each adds a vertex and a face to the system solved
#: (``auto`` stays far below it; it never exceeds twice the boundary's vertex count).
MAX_N_V = 100_000
#: Largest max_strain accepted: an edge laid at a hundred times its length; beyond it a
#: limit limits nothing (the deep study meshes' worst strain is about 15).
MAX_STRAIN = 100.0
#: Most darts a request may ask for (each is another release of the whole patch).
MAX_DARTS = 64
#: Most pieces a request may cut a patch into (each cut is two more releases): a
#: head's ears, nose and horns at 0.10 take over 100 cuts before pieces are joined.
MAX_PIECES = 256


@dataclass(frozen=True)
class FlattenOptions:
    """How to flatten; every field has the same name in the CLI and the JSON API.

    Attributes
    ----------
    method : {"virtual_boundary", "fixed_circle", "lscm"}
        ``virtual_boundary``: the paper's map with a dynamic virtual boundary (Algorithm 1).
        ``fixed_circle``: the classic map with the real boundary on a circle of the patch's
        area, by arc length.
        ``lscm``: least-squares conformal map with a free boundary, at true scale
        (:func:`maps.lscm.lscm`); best on nearly developable patches, can fold on strongly
        curved ones.
    weights : {"inverse_distance", "uniform", "mean_value"}
        Convex combination weights: the paper's proposed 1/distance, its basic uniform
        (Tutte), or Floater's mean value.
    n_v : int from 3 to MAX_N_V, or "auto"
        Virtual nodes (virtual_boundary only). ``auto`` measures: it solves with
        ``n_v`` in {max(16, b/2), max(64, b), 2 max(64, b)} (b boundary vertices) and keeps
        the one with the least E_S + E_C (see :func:`.maps.initial.choose_virtual_boundary`),
        the largest only where max(16, b/2) did not beat max(64, b); before a release from
        the best start, only max(64, b) where the fixed circle's or LSCM's map already
        scores under half of it (that map is then the start).
    radius : "default" | "eq8" | "auto" | float
        Radius of the virtual circle (see :func:`boundary.virtual_radius`), input units:
        ``default`` a circle of twice the patch's area A, sqrt(2 A / pi); ``eq8`` A / pi
        as the paper's Eq. 8 prints it (not a length, for comparison); ``auto`` measures
        a few radii from just enclosing the patch's area to twice it, like ``n_v``
        (:data:`.maps.initial.AUTO_RADIUS_FACTORS`); a number: that radius.
    frame : {"fitted", "xy"}
        Plane of the virtual circle (see :func:`boundary.fit_frame`): ``fitted`` the
        least-squares plane of the boundary, whatever the patch's pose; ``xy`` the paper's
        layout, the plane z = mean boundary z.
    relax : {"none", "arap", "symmetric_dirichlet", "spring", "metric"}
        Energy release after the initial map, flip-free (:mod:`flatten_core.release`):
        ``arap`` as-rigid-as-possible (Liu et al. 2008); ``symmetric_dirichlet`` SLIM's
        energy (Rabinovich et al. 2017), which resists inversion; ``spring`` the
        edge-length energy behind E_C (Wang et al. 2002), warm-started by up to 100
        symmetric Dirichlet iterations; ``metric`` (the default) those two (the springs
        alone on a patch below 4000 faces without ``max_strain``), then the
        paper's own errors E_S + E_C minimised directly
        (:mod:`flatten_core.release.metric`), never raising either error nor the worst
        edge strain of the balanced map (lowest E_S and E_C measured, see
        docs/accuracy.md).
    relax_start : {"best", "method"}
        Where the release starts: ``best`` the initial map with the least E_S + E_C
        among the method's own, the fixed circle's and LSCM's (flip-free ones first; a
        few extra solves), ``method`` the method's own map.
    relax_iterations : int >= 0
        Cap on release iterations (all stages of ``spring`` and ``metric`` together).
    relax_tolerance : float > 0
        The release stops when the energy falls by less than this fraction in an
        iteration (``metric``'s polish: over ten iterations, less than ten times it).
    relax_time_limit : float > 0 | "none"
        A deadline the caller asks for, seconds: the release starts no iteration after
        it and returns its best map so far, never worse than its start (``relax.stop =
        "time_limit"``, a warning, and ``reproducible`` false in the document: where a
        deadline cuts the release, the pattern depends on the machine's speed and load).
        ``"none"`` (the default; None, JSON null, alike): no deadline; the release stops
        on work done alone (``relax_tolerance``, ``relax_iterations``), so the same mesh
        and options give the same pattern, bit for bit, on any machine and under any load.
    repair : bool
        Repair the mesh before validating (see :func:`mesh.repair_arrays`): merge
        vertices joined by a zero-length edge, drop degenerate and duplicate faces and
        unused vertices, orient the faces alike; the result lists what changed.
    max_strain : float in (0, MAX_STRAIN] or None
        The largest edge strain ``|L' - L| / L`` the pattern may have (a material's
        stretch limit, e.g. 0.05). The ``metric`` release honours it where a map can (its
        strain cap); the answer's ``limit_met`` says whether it holds. None (the default): no
        limit.
    darts : "none" | "auto" | int from 1 to MAX_DARTS
        When ``max_strain`` is not met, cut darts (slits from the boundary inward along
        mesh edges, to where the surface's curvature concentrates among the vertices
        past the limit) and flatten again, until the
        limit holds or this many darts are cut (``auto``: at most 12
        (:data:`flatten_core.cutting.darts.AUTO_DARTS`)); the answer's ``darts`` says which
        (:mod:`flatten_core.cutting.darts`). Needs ``max_strain``.
    max_pieces : int from 1 to MAX_PIECES
        When ``max_strain`` is not met (with ``darts``, by the patch with at most 3
        darts), cut the patch into at most this many pieces (splices: each cut runs across
        the most strained piece, through its most strained vertex), each flattened on its
        own, pieces that meet the limit joined again where their union still does, and,
        with ``darts``, darted where one still fails; the pieces are laid out as
        several patches are, and the answer's
        ``patches`` lists them (:mod:`flatten_core.cutting.pieces`). For the saddles a dart
        cannot release. 1 (the default): one piece. Needs ``max_strain``.
    seam_tolerance : float in (0, 1) or None
        With ``max_pieces`` or ``darts``: the largest relative difference
        ``|L_a - L_b| / mean`` between the 2D lengths of a seam's two sides (and a
        dart's), 0.005 (0.5 %) by default. The pieces' maps are polished together with a
        penalty pulling each seam's sides to one length, the flip guard, the one-to-one
        scaffold and the strain limit kept (:mod:`flatten_core.release.chains`); the
        answer's ``joins`` (in ``darts``) lists each seam's lengths, and a warning any
        left outside.
        None: no matching (the sides as the pieces' own releases leave them).
    notch_spacing : float >= 0 or "auto"
        With ``max_pieces`` or ``darts``: input units between the notches (match marks)
        on every seam and dart, at the same arc-length fractions of both sides and
        numbered alike (A3 meets B3); a seam of 3D length L gets
        ``max(2, round(L / notch_spacing)) - 1``. ``auto`` (the default): a quarter of
        the mean seam length (:data:`flatten_core.cutting.seams.AUTO_NOTCH_SHARE`); 0: none.
    grain : [x, y, z] | [i, j] | None
        A 3D direction (or two vertex ids, from ``i`` towards ``j``, counted from the
        input's ``index_base``) that the pattern's +x axis follows: the pattern is turned
        rigidly so that the direction's image, area-weighted over the faces, points along
        +x (:mod:`flatten_core.layout.grain`). With several patches, each is turned so, and the
        layout keeps that turn instead of the smallest bounding rectangle's. None (the
        default) keeps the map's orientation.
    outline_loop : int >= 0
        Which boundary loop of a patch is its outline, by rank of 3D length: 0 (the
        default) the longest, 1 the next ... The others are holes: every method keeps
        them open (the barycentric maps fill each with a virtual fan while solving, LSCM
        and the releases leave them free).
    layout_gap : float > 0 or "auto"
        Several patches only: the space left between their bounding rectangles on the
        sheet, input units (``auto``: a twentieth of the square root of the mean patch
        area). Set it to at least twice the export's ``seam_allowance``.
    sheet_width : float > 0 or None
        Several patches only: the width no row of patches may exceed, input units (a
        patch wider than it in both its turns fails with ``invalid_option``); None lays
        them out on a near-square sheet. With ``layout="nest"``: the width of the roll
        or of the sheets (None: about the square root of the patterns' area).
    layout : {"rows", "nest"}
        Several patches (or pieces) only: ``rows`` packs their least-area bounding
        rectangles in rows; ``nest`` packs their outlines close together on a roll of
        ``sheet_width`` (as short as it can) or on sheets of ``sheet_width`` x
        ``sheet_length``, any turn (only 180 degrees with ``grain``), ``layout_gap``
        apart (:mod:`flatten_core.layout.nesting`): sparrow's nesting with a fixed seed and a
        budget of evaluations, the same layout on any machine. The answer's ``sheet``
        gives the stock used and its utilisation.
    sheet_length : float > 0 or None
        ``layout="nest"`` only: the length of each sheet, input units (needs
        ``sheet_width``); None: one roll.
    skip_bad_patches : bool
        Several patches only: flatten the patches that can be flattened and list the
        others in ``skipped`` with the reason, instead of failing with the first bad
        patch's error.
    """

    method: Method = "virtual_boundary"
    weights: Weights = "inverse_distance"
    n_v: int | Literal["auto"] = "auto"
    radius: Radius = "default"
    frame: FrameName = "fitted"
    relax: Relax = "metric"
    relax_iterations: int = 500
    relax_tolerance: float = 5e-4
    relax_time_limit: float | Literal["none"] | None = "none"
    relax_start: RelaxStart = "best"
    repair: bool = False
    max_strain: float | None = None
    darts: int | Literal["none", "auto"] = "none"
    max_pieces: int = 1
    seam_tolerance: float | None = 0.005
    notch_spacing: float | Literal["auto"] = "auto"
    grain: tuple[float, float, float] | tuple[int, int] | None = None
    # -- holes and several patches (flatten_core/layout/) --
    outline_loop: int = 0
    layout_gap: float | Literal["auto"] = "auto"
    sheet_width: float | None = None
    skip_bad_patches: bool = False
    layout: Layout = "rows"
    sheet_length: float | None = None

    def __post_init__(self) -> None:
        _check_choice("method", self.method, Method)
        _check_choice("weights", self.weights, Weights)
        _check_choice("frame", self.frame, FrameName)
        _check_choice("relax", self.relax, Relax)
        _check_choice("relax_start", self.relax_start, RelaxStart)
        if self.n_v != "auto":
            if isinstance(self.n_v, bool) or not isinstance(self.n_v, Integral) \
                    or not 3 <= self.n_v <= MAX_N_V:
                raise errors.InvalidOption(
                    f"n_v must be an integer from 3 to {MAX_N_V} or 'auto'; got "
                    f"{self.n_v!r}.", option="n_v")
        if self.radius not in get_args(RadiusRule):
            if isinstance(self.radius, bool) or not isinstance(self.radius, (int, float)) \
                    or not math.isfinite(self.radius) or self.radius <= 0:
                raise errors.InvalidOption(
                    "radius must be 'default', 'eq8', 'auto' or a positive length; "
                    f"got {self.radius!r}.", option="radius")
        if isinstance(self.relax_iterations, bool) or not isinstance(
                self.relax_iterations, Integral) or self.relax_iterations < 0:
            raise errors.InvalidOption(
                "relax_iterations must be a whole number of at least 0; "
                f"got {self.relax_iterations!r}.", option="relax_iterations")
        if isinstance(self.relax_tolerance, bool) or not isinstance(
                self.relax_tolerance, (int, float)) or not math.isfinite(self.relax_tolerance) \
                or not 0 < self.relax_tolerance < 1:
            raise errors.InvalidOption(
                "relax_tolerance must be a number between 0 and 1 (exclusive); "
                f"got {self.relax_tolerance!r}.", option="relax_tolerance")
        if self.relax_time_limit not in (None, "none") and (
                isinstance(self.relax_time_limit, bool)
                or not isinstance(self.relax_time_limit, (int, float))
                or not math.isfinite(self.relax_time_limit) or self.relax_time_limit <= 0):
            raise errors.InvalidOption(
                "relax_time_limit must be 'none' (or null: no deadline) or a positive number "
                "of seconds; "
                f"got {self.relax_time_limit!r}.", option="relax_time_limit")
        if not isinstance(self.repair, bool):
            raise errors.InvalidOption(f"repair must be true or false; got {self.repair!r}.",
                                       option="repair")
        self._check_limits()
        self._check_parts()

    def _check_limits(self) -> None:
        """``max_strain``, ``darts``, ``max_pieces`` and ``grain`` (the material limits)."""
        if self.max_strain is not None and (
                isinstance(self.max_strain, bool) or not isinstance(self.max_strain, Real)
                or not math.isfinite(self.max_strain)
                or not 0 < self.max_strain <= MAX_STRAIN):
            raise errors.InvalidOption(
                f"max_strain must be a number above 0 and at most {MAX_STRAIN:g}, or null; "
                f"got {self.max_strain!r}.", option="max_strain")
        if self.darts not in ("none", "auto") and (
                isinstance(self.darts, bool) or not isinstance(self.darts, Integral)
                or not 1 <= self.darts <= MAX_DARTS):
            raise errors.InvalidOption(
                f"darts must be 'none', 'auto' or a whole number from 1 to {MAX_DARTS}; "
                f"got {self.darts!r}.", option="darts")
        if self.darts != "none" and self.max_strain is None:
            raise errors.InvalidOption(
                "darts needs max_strain: darts are cut where the strain limit is not met; "
                "give max_strain (e.g. 0.05) or darts='none'.", option="darts")
        if isinstance(self.max_pieces, bool) or not isinstance(self.max_pieces, Integral) \
                or not 1 <= self.max_pieces <= MAX_PIECES:
            raise errors.InvalidOption(
                f"max_pieces must be a whole number from 1 to {MAX_PIECES}; "
                f"got {self.max_pieces!r}.", option="max_pieces")
        if self.max_pieces > 1 and self.max_strain is None:
            raise errors.InvalidOption(
                "max_pieces needs max_strain: a patch is cut into pieces where the strain "
                "limit is not met; give max_strain (e.g. 0.05) or max_pieces=1.",
                option="max_pieces")
        if self.seam_tolerance is not None and (
                isinstance(self.seam_tolerance, bool)
                or not isinstance(self.seam_tolerance, Real)
                or not math.isfinite(self.seam_tolerance)
                or not 0 < self.seam_tolerance < 1):
            raise errors.InvalidOption(
                "seam_tolerance must be a number above 0 and below 1 (0.005: 0.5 %), or "
                f"null; got {self.seam_tolerance!r}.", option="seam_tolerance")
        if self.notch_spacing != "auto" and (
                isinstance(self.notch_spacing, bool) or not isinstance(self.notch_spacing, Real)
                or not math.isfinite(self.notch_spacing) or self.notch_spacing < 0):
            raise errors.InvalidOption(
                "notch_spacing must be 'auto' or a length of at least 0 in input units "
                f"(0: no notches); got {self.notch_spacing!r}.", option="notch_spacing")
        if self.grain is not None:
            g = self.grain
            ok = isinstance(g, (list, tuple)) and len(g) in (2, 3) and not any(
                isinstance(x, bool) for x in g)
            if ok and len(g) == 2:
                ok = all(isinstance(x, Integral) for x in g) and g[0] != g[1] and min(g) >= 0
            elif ok:
                ok = all(isinstance(x, Real) and math.isfinite(x) for x in g) and any(
                    x != 0 for x in g)
            if not ok:
                raise errors.InvalidOption(
                    "grain must be a non-zero 3D direction [x, y, z] or two distinct "
                    f"vertex ids [i, j]; got {g!r}.", option="grain")
            object.__setattr__(self, "grain", tuple(g))

    def _check_parts(self) -> None:
        """The options of holes and several patches."""
        if isinstance(self.outline_loop, bool) or not isinstance(
                self.outline_loop, Integral) or self.outline_loop < 0:
            raise errors.InvalidOption(
                "outline_loop must be a whole number of at least 0 (0: the longest loop); "
                f"got {self.outline_loop!r}.", option="outline_loop")
        _check_choice("layout", self.layout, Layout)
        for name, value, unset in (("layout_gap", self.layout_gap, "auto"),
                                   ("sheet_width", self.sheet_width, None),
                                   ("sheet_length", self.sheet_length, None)):
            if value is None if unset is None else (isinstance(value, str) and value == unset):
                continue
            if isinstance(value, bool) or not isinstance(value, Real) \
                    or not math.isfinite(value) or value <= 0:
                raise errors.InvalidOption(
                    f"{name} must be a positive length in input units or {unset!r}; "
                    f"got {value!r}.", option=name)
        if self.sheet_length is not None and (self.layout != "nest"
                                              or self.sheet_width is None):
            raise errors.InvalidOption(
                "sheet_length needs layout='nest' and a sheet_width: sheets of "
                "sheet_width x sheet_length are filled by nesting.", option="sheet_length")
        if not isinstance(self.skip_bad_patches, bool):
            raise errors.InvalidOption(
                f"skip_bad_patches must be true or false; got {self.skip_bad_patches!r}.",
                option="skip_bad_patches")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """The option names, in declaration order (the CLI and API use exactly these)."""
        return tuple(f.name for f in fields(cls))


def _check_choice(name: str, value: Any, literal: Any) -> None:
    allowed = get_args(literal)
    if value not in allowed:
        raise errors.InvalidOption(
            f"{name} must be one of {', '.join(map(repr, allowed))}; got {value!r}.",
            option=name, allowed=list(allowed))


