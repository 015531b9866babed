"""What one flattening gives: :class:`FlattenResult`, the pattern and how good it is.

Its own module so that the stages (``patches``, ``export``, ``document``) and the pipeline
that makes it all import it from below, none from the pipeline.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .maps import boundary
from .mesh import Mesh
from .metrics import Metrics
from .release import ReleaseReport

if TYPE_CHECKING:
    from .layout.sheet import PatchResult

__all__ = ["FlattenResult"]


@dataclass(frozen=True)
class FlattenResult:
    """A planar pattern and how good it is.

    Attributes
    ----------
    uv : (n, 2) float64
        Planar coordinates of the mesh's vertices, input units (true scale).
    mesh : Mesh
        The (validated, possibly repaired) input.
    metrics : Metrics
    options : dict
        The options actually used (the FlattenOptions fields): ``n_v`` resolved to a
        number, ``radius`` to a length.
    augmented : AugmentedMesh or None
        For virtual_boundary: the mesh with its virtual nodes and annulus, and
    augmented_uv : (N, 2) float64 or None
        its initial planar map, virtual nodes included (before any release).
    timings_ms : dict
        Wall time of each stage, milliseconds: ``boundary``, ``assemble`` (the
        Laplacian, and the virtual nodes and annulus), ``solve`` (the sparse
        factorisation and solve), ``score`` (measuring ``auto``'s candidates), ``relax``,
        ``metrics``, ``layout`` (several patches or pieces), ``pieces`` and ``darts``
        (each the whole cutting stage, the re-flattenings whose stages are listed too),
        ``seams`` (the matching of the seams' sides, part of ``pieces`` or ``darts``),
        and ``total``, the wall time of the whole call (``validate`` too from
        :func:`flatten_arrays`): at least every stage, and at least the sum of the
        stages other than ``pieces`` and ``darts``.
    warnings : tuple of str
    relax : ReleaseReport or None
        What the energy release did (the initial map it started from, iterations, final
        energy, stop reason, boundary self-overlap); None with ``relax="none"``.
    auto_tried : dict or None
        E_S + E_C of each candidate ``"n_v=..,radius=.."`` that ``auto`` measured.
    loops : tuple of (b_i,) int64
        The pattern's boundary loops as vertex ids of :attr:`planar_mesh` (the input's
        own without darts): the outline, then the holes (:func:`.maps.initial.patch_loops`); with
        several patches, patch after patch.
    patches : tuple of PatchResult or None
        Several patches (:mod:`flatten_core.layout.sheet`): each one's faces, loops, metrics and
        placement on the sheet; None for one patch, whose ``uv`` is its map as solved.
    skipped : tuple of dict
        Patches left out by ``skip_bad_patches``: ``{"patch", "code", "message",
        "faces"}`` each (their vertices' ``uv`` rows are NaN, their faces not in ``mesh``).
    cut : CutPattern or None
        With darts cut or the patch in pieces (``max_pieces``): the cut patch (or
        patches), its planar map (more vertices than the input, see ``source_vertex``),
        the darts and the seams (:class:`flatten_core.cutting.darts.CutPattern`); then ``uv``
        holds each input vertex's first copy and ``metrics`` are the cut pattern's. None
        otherwise.
    grain_turn : float or None
        With ``grain``: the angle the pattern was turned, radians anticlockwise (with
        several patches, None: each patch's turn is its placement's).
    reproducible : bool
        No deadline (``relax_time_limit``, or a service's ``time_ceiling``) cut a stage
        short: the same mesh and options give this pattern bit for bit on any machine.
        False: it depends on the machine's speed and load.
    """

    uv: np.ndarray
    mesh: Mesh
    metrics: Metrics
    options: dict[str, Any]
    augmented: boundary.AugmentedMesh | None = None
    augmented_uv: np.ndarray | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    relax: ReleaseReport | None = None
    auto_tried: dict[str, float] | None = None
    loops: tuple[np.ndarray, ...] = ()
    patches: tuple[PatchResult, ...] | None = None
    skipped: tuple[dict[str, Any], ...] = ()
    cut: Any = None
    grain_turn: float | None = None
    reproducible: bool = True

    @property
    def faces(self) -> np.ndarray:
        """(m, 3) int64 faces, 0-based (the input's, less those of skipped patches)."""
        return self.mesh.faces

    @property
    def planar_mesh(self) -> Mesh:
        """The patch the pattern is a map of: the cut patch with darts, else the input."""
        return self.mesh if self.cut is None else self.cut.mesh

    @property
    def planar_uv(self) -> np.ndarray:
        """(N, 2) float64 planar coordinates of :attr:`planar_mesh`'s vertices."""
        return self.uv if self.cut is None else self.cut.uv
