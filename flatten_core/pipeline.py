"""One call from a mesh to its planar pattern: options in, result out.

:class:`FlattenOptions` owns every option's name, allowed values and default; the CLI and
the HTTP API reuse these names unchanged.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Literal, get_args

import numpy as np

from . import boundary, errors, weights
from .mesh import Mesh
from .metrics import Metrics, measure
from .solve import solve_dirichlet

__all__ = [
    "Method",
    "Weights",
    "Radius",
    "FrameName",
    "Relax",
    "METHODS",
    "FlattenOptions",
    "FlattenResult",
    "flatten",
    "flatten_arrays",
]

Method = Literal["virtual_boundary", "fixed_circle"]
Weights = Literal["inverse_distance", "uniform", "mean_value"]
RadiusRule = Literal["default", "eq8"]
Radius = RadiusRule | float
FrameName = Literal["fitted", "xy"]
Relax = Literal["none"]

METHODS: tuple[str, ...] = get_args(Method)


@dataclass(frozen=True)
class FlattenOptions:
    """How to flatten; every field has the same name in the CLI and the JSON API.

    Attributes
    ----------
    method : {"virtual_boundary", "fixed_circle"}
        ``virtual_boundary``: the paper's map with a dynamic virtual boundary (Algorithm 1).
        ``fixed_circle``: the classic map with the real boundary on a circle of the patch's
        area, by arc length.
    weights : {"inverse_distance", "uniform", "mean_value"}
        Convex combination weights: the paper's proposed 1/distance, its basic uniform
        (Tutte), or Floater's mean value.
    n_v : int >= 3 or "auto"
        Virtual nodes (virtual_boundary only); ``auto`` is :func:`boundary.auto_n_v`.
    radius : "default" | "eq8" | float
        Virtual circle radius rule (see :func:`boundary.virtual_radius`), input units.
    frame : {"fitted", "xy"}
        Plane of the virtual circle (see :func:`boundary.fit_frame`).
    relax : {"none"}
        Energy release after the initial map (only ``none`` so far).
    repair : bool
        Repair the mesh before validating (see :func:`mesh.repair_arrays`).
    """

    method: Method = "virtual_boundary"
    weights: Weights = "inverse_distance"
    n_v: int | Literal["auto"] = "auto"
    radius: Radius = "default"
    frame: FrameName = "fitted"
    relax: Relax = "none"
    repair: bool = False

    def __post_init__(self) -> None:
        _check_choice("method", self.method, Method)
        _check_choice("weights", self.weights, Weights)
        _check_choice("frame", self.frame, FrameName)
        _check_choice("relax", self.relax, Relax)
        if self.n_v != "auto":
            if isinstance(self.n_v, bool) or not isinstance(self.n_v, (int, np.integer)) \
                    or self.n_v < 3:
                raise errors.InvalidOption(
                    f"n_v must be an integer of at least 3 or 'auto'; got {self.n_v!r}.",
                    option="n_v")
        if self.radius not in get_args(RadiusRule):
            if isinstance(self.radius, bool) or not isinstance(self.radius, (int, float)) \
                    or not np.isfinite(self.radius) or self.radius <= 0:
                raise errors.InvalidOption(
                    "radius must be 'default', 'eq8' or a positive length; "
                    f"got {self.radius!r}.", option="radius")
        if not isinstance(self.repair, bool):
            raise errors.InvalidOption(f"repair must be true or false; got {self.repair!r}.",
                                       option="repair")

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
        The options actually used: ``n_v`` resolved to a number, ``radius`` to a length.
    augmented : AugmentedMesh or None
        For virtual_boundary: the mesh with its virtual nodes and annulus, and
    augmented_uv : (N, 2) float64 or None
        its planar map, virtual nodes included.
    timings_ms : dict
        Wall time of each stage, milliseconds.
    warnings : tuple of str
    """

    uv: np.ndarray
    mesh: Mesh
    metrics: Metrics
    options: dict[str, Any]
    augmented: boundary.AugmentedMesh | None = None
    augmented_uv: np.ndarray | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()

    @property
    def faces(self) -> np.ndarray:
        """(m, 3) int64 faces, 0-based (the same as the input's)."""
        return self.mesh.faces

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``uv``, ``faces``, ``metrics``, ``method``, ``timings_ms`` ..."""
        return {
            "uv": self.uv.tolist(),
            "faces": self.mesh.faces.tolist(),
            "metrics": self.metrics.summary(),
            "method": self.options,
            "timings_ms": self.timings_ms,
            "repairs": list(self.mesh.repairs),
            "warnings": list(self.warnings),
        }


class _Clock:
    def __init__(self) -> None:
        self.times: dict[str, float] = {}
        self._t = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.times[name] = round(1000.0 * (now - self._t), 3)
        self._t = now


def flatten(mesh: Mesh, options: FlattenOptions | None = None) -> FlattenResult:
    """Flatten a validated disk mesh.

    Parameters
    ----------
    mesh : Mesh
    options : FlattenOptions, optional
        Defaults to ``FlattenOptions()``.
    """
    options = FlattenOptions() if options is None else options
    clock = _Clock()
    v, f = mesh.vertices, mesh.faces
    loop = mesh.boundary_loop
    used = asdict(options)
    warnings: list[str] = []
    augmented = augmented_uv = None
    symmetric = weights.is_symmetric_kind(options.weights)
    if options.method == "virtual_boundary":
        r_v = boundary.virtual_radius(mesh.area, options.radius)
        n_v = (boundary.auto_n_v(len(v), len(loop)) if options.n_v == "auto"
               else int(options.n_v))
        frame = boundary.fit_frame(v, loop, options.frame)
        reach = float(np.linalg.norm(frame.to_plane(v[loop]), axis=1).max())
        if reach >= r_v:
            warnings.append(f"the virtual circle (radius {r_v:.6g}) does not enclose the "
                            f"boundary (which reaches {reach:.6g} from its centre): the "
                            "annulus folds in 3D and the map distorts more")
        augmented = boundary.virtual_boundary(v, f, loop, n_v, r_v, frame)
        clock.lap("boundary")
        lap = weights.laplacian(weights.edge_weight_matrix(
            augmented.vertices, augmented.faces, options.weights,
            edges=boundary.augmented_edges(augmented, mesh.edges)))
        clock.lap("assemble")
        # [0]: the factor is freed here, before the metrics allocate (peak memory).
        augmented_uv = solve_dirichlet(lap, augmented.virtual, augmented.virtual_uv,
                                       symmetric)[0]
        clock.lap("solve")
        uv = augmented_uv[: augmented.n_original]
        used.update(n_v=n_v, radius=r_v)
    else:
        r = float(np.sqrt(mesh.area / np.pi))
        fixed_uv = boundary.circle_boundary(v, loop, r)
        clock.lap("boundary")
        lap = weights.laplacian(weights.edge_weight_matrix(v, f, options.weights,
                                                           edges=mesh.edges))
        clock.lap("assemble")
        uv = solve_dirichlet(lap, loop, fixed_uv, symmetric)[0]
        clock.lap("solve")
        used.update(n_v=None, radius=r, frame=None)
    if not np.all(np.isfinite(uv)):
        raise errors.SolverFailed("The solve produced non-finite coordinates.")
    metrics = measure(v, f, uv, mesh.edges, face_areas=mesh.face_areas)
    clock.lap("metrics")
    clock.times["total"] = round(sum(clock.times.values()), 3)
    return FlattenResult(uv=uv, mesh=mesh, metrics=metrics, options=used,
                         augmented=augmented, augmented_uv=augmented_uv,
                         timings_ms=clock.times, warnings=tuple(warnings))


def flatten_arrays(vertices, faces, index_base: int = 0,
                   options: FlattenOptions | None = None) -> FlattenResult:
    """Validate ``vertices (n, 3)`` / ``faces (m, 3)`` and flatten them (see :func:`flatten`)."""
    options = FlattenOptions() if options is None else options
    t0 = time.perf_counter()
    mesh = Mesh.from_arrays(vertices, faces, index_base=index_base, repair=options.repair)
    validate_ms = round(1000.0 * (time.perf_counter() - t0), 3)
    result = flatten(mesh, options)
    result.timings_ms["validate"] = validate_ms
    result.timings_ms["total"] = round(result.timings_ms["total"] + validate_ms, 3)
    return result
