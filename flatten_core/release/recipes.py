"""``release()``: every recipe of the flip-free energy release, one function.

A recipe is a sequence of stages that share one :class:`.budget.Budget` (iterations and
time) and report progress through it:

* ``arap``, ``symmetric_dirichlet``: that energy's iterations alone.
* ``spring``: symmetric Dirichlet iterations open a compressed start up first (springs alone,
  like ARAP, stall against the flip guard on a deep patch; the symmetric Dirichlet energy,
  infinite at inversion, does not), then springs.
* ``metric``: those two (on a patch below :data:`OPENING_MIN_FACES` faces without a strain
  limit, the springs alone), then the polish of the paper's own errors E_S + E_C
  (:mod:`.metric`) from whichever of the two maps has the lower E_S + E_C, strain capped.
  With a strain limit ``max_strain``, the polish starts from the best map within it (the
  cap then min(own cap, limit)); when none is, tightening stages first pull the worst
  edges in (:mod:`.limit`), and the cap holds whatever they reach.

Every stage stops on work done (its tolerance, the iterations); only a ``time_limit`` the
caller gives lets the clock end one, and then the result depends on the machine.
"""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np

from flatten_core import errors
from flatten_core.mesh import triangle_areas

from . import multilevel
from .budget import Budget, Progress
from .flip_guard import boundary_self_overlaps, overlap_guard, signed_double_areas
from .limit import start_within
from .local_global import ArapRelease, LocalGlobalRelease, SpringRelease
from .metric import BARRIER_RATIO, LIMIT_BARRIER_RATIO, MetricRelease, polish, strain_cap
from .report import ReleaseReport
from .scaffold import Scaffold, ScaffoldRelease
from .symmetric_dirichlet import SymmetricDirichletRelease

__all__ = ["Energy", "ENERGIES", "release", "iterate", "WARM_START_ITERATIONS",
           "WARM_START_TOLERANCE", "METRIC_OPENING_TOLERANCE", "OPENING_MIN_FACES",
           "SPRING_ITERATIONS", "ENERGY_FLOOR"]

Energy = Literal["arap", "spring", "symmetric_dirichlet", "metric"]
ENERGIES: tuple[str, ...] = get_args(Energy)

#: Symmetric Dirichlet iterations that open the start of ``spring`` and ``metric`` (at most).
WARM_START_ITERATIONS = 100
#: Relative energy change that ends the opening of ``spring`` (it only has to open the map
#: up; the springs do the rest).
WARM_START_TOLERANCE = 1e-2
#: The same for ``metric``, far looser: its polish takes the map from wherever the
#: opening ends, and a step (a 2n x 2n refactorisation) that lowers the energy by
#: less than this share costs more than the polish iterations it saves; a compressed
#: start (a fixed circle's) opens by far more a step and keeps going (docs/methods.md).
METRIC_OPENING_TOLERANCE = 0.4
#: The same for an injective release, whose one-to-one start (a circle's or the virtual
#: boundary's, where the best start crossed itself) lies far from the pattern: the looser
#: end left the darted patterns' worst strains far higher (docs/darts.md).
INJECTIVE_OPENING_TOLERANCE = 1e-3
#: The opening of ``metric`` also ends (or never starts) once the faces its map squeezes
#: below the polish's barrier ratio (area ``A'/A`` under :data:`.metric.BARRIER_RATIO`)
#: hold less than this share of the surface: the map is open, and the polish's barrier
#: holds the few faces left (a further symmetric Dirichlet step, a 2n x 2n factorisation,
#: costs several polish iterations). Deep patches keep far more area squeezed and end on
#: the tolerance.
OPEN_AREA_SHARE = 5e-3
#: Faces from which the ``metric`` polish (without a strain limit or ``injective``) is
#: opened first. On a smaller patch an opening step (CHOLMOD's analysis and factorisation
#: of the 2n x 2n proxy) costs about 30 polish iterations, and the polish reaches the same
#: errors from the stretch re-solves' or LSCM's start without it; from a few thousand
#: faces a deep patch's polish crawls without it (docs/methods.md, "The opening below
#: OPENING_MIN_FACES").
OPENING_MIN_FACES = 4000
#: The ``metric`` opening's start energy above which its first step is the isotropic one
#: (:meth:`.symmetric_dirichlet.SymmetricDirichletRelease.isotropic_target`): faces
#: squeezed on average to a few per cent of their area (a uniform scale of 0.14 gives
#: 100), as a fixed circle leaves a deep patch. SLIM's first step on such a start runs
#: into the flip bound; the isotropic one takes most of the squeeze out (docs/methods.md).
#: Only from :data:`OPENING_MIN_FACES` faces, where the opening runs at all (below, a
#: SLIM step costs a few milliseconds and the isotropic step let more of them run than it
#: saved: hand_lowres 1 step -> 4).
ISOTROPIC_OPENING_ENERGY = 100.0
#: After an isotropic step, :func:`open_enough` ends the opening only from this many
#: steps on: that step spreads the squeeze over every face, so few faces are below the
#: barrier's ratio while the map is still far from open.
ISOTROPIC_OPEN_AFTER = 3
#: Energy below which a map counts as exact (relative to the energy's unit scale).
ENERGY_FLOOR = 1e-15
#: Relative energy change that ends the springs of ``metric`` at the latest: they are cheap
#: (one solve each), and the polish holds E_C under theirs.
SPRING_TOLERANCE = 1e-6
#: Most spring iterations of ``metric``: on nearly developable patches the springs creep
#: for dozens of iterations that the polish would redo anyway.
SPRING_ITERATIONS = 10
#: Fractions of the budget (iterations or time) by which the opening and the springs of
#: ``metric`` end at the latest: the polish always gets the rest.
OPENING_SHARE, SPRING_SHARE = 0.35, 0.5
#: A symmetric Dirichlet step's cost in sparse solves of the initial map (its 2n x 2n
#: refactorisation and line search), taken on the low side: under a time limit the opening
#: is skipped when one step would not fit in its share. A step dearer than this still
#: ends well inside the whole limit (the share is about a third of it), while too high a
#: figure skips the opening on small patches, where it does the most (docs/release_speed.md).
OPENING_STEP_SOLVES = 5.0

Stepper = LocalGlobalRelease | SymmetricDirichletRelease


def iterate(stepper: Stepper, uv: np.ndarray, budget: Budget, tolerance: float,
            cap: int | None = None, share: float = 1.0,
            admissible=None, done=None) -> tuple[np.ndarray, dict]:
    """Run ``stepper``'s flip-guarded iterations from ``uv`` until the relative energy
    change falls below ``tolerance``, the energy is exact, ``done(uv)`` holds (checked at
    the start and after every step; :func:`open_enough`), ``cap`` iterations (default:
    the budget's), the budget is spent or ``share`` of it (a stage's part of a recipe);
    ``admissible`` (:func:`.flip_guard.overlap_guard`) holds every step too.

    Returns
    -------
    uv : (n, 2) float64
    info : dict
        ``stop``, ``iterations``, ``min_step``, ``energies`` (the start's first).
    """
    faces = stepper.faces
    guarded = signed_double_areas(uv, faces) > 0
    energies = [stepper.energy_of(uv)]
    stop = "exact" if energies[0] <= ENERGY_FLOOR else ""
    if not stop and done is not None and done(uv):
        stop = "tolerance"
    min_step = 1.0
    it = 0
    cap = budget.left() if cap is None else min(cap, budget.left())
    # the springs without further tests: the iterations in compiled calls (one for all
    # that the checks below let run, or one an iteration with a clock or progress)
    compiled = isinstance(stepper, SpringRelease) and admissible is None and done is None
    clocked = budget.time_limit is not None or budget.progress is not None
    while not stop:
        if it >= cap:
            stop = budget.exhausted() or "iterations"
            break
        if budget.exhausted() == "time_limit":  # (one as long as the last would end past it)
            stop = "time_limit"
            break
        if budget.fraction() >= share:
            stop = "iterations"
            break
        if compiled:
            ran = stepper.stage(uv, guarded, 1 if clocked else budget.room(cap - it, share),
                                tolerance, ENERGY_FLOOR, min_step)
            compiled = ran is not None
            if ran is not None:
                uv, found, min_step, count, stop = ran
                energies.extend(found)
                it += count
                if count:
                    budget.spend(stepper.energy, count)
                if count or stop:
                    continue
                compiled = False  # a solve to refine: this iteration in Python
        new, t = stepper.step(uv, guarded, admissible)
        e = stepper.energy_of(new)
        it += 1
        budget.spend(stepper.energy)
        if t == 0.0 or e > energies[-1]:  # no admissible progress (round-off only)
            stop = "flip_guard" if t < 1.0 else "tolerance"
            break
        min_step = min(min_step, t)
        uv = new
        change = (energies[-1] - e) / max(energies[-1], np.finfo(float).tiny)
        energies.append(e)
        if e <= ENERGY_FLOOR:
            stop = "exact"
        elif change < tolerance:
            stop = "tolerance" if t == 1.0 else "flip_guard"
        elif done is not None and done(uv):
            stop = "tolerance"
    return uv, {"stop": stop, "iterations": it, "min_step": float(min_step),
                "energies": tuple(energies)}


def open_enough(vertices: np.ndarray, faces: np.ndarray, share: float | None = None,
                areas: np.ndarray | None = None):
    """The test that ends the ``metric`` opening early: ``done(uv)`` is True when the faces
    ``uv (n, 2)`` squeezes below :data:`.metric.BARRIER_RATIO` of their area (or inverts)
    hold less than ``share`` of the surface's area (default :data:`OPEN_AREA_SHARE`);
    ``areas (m,)``: the faces' (``triangle_areas``'), when the caller has them."""
    share = OPEN_AREA_SHARE if share is None else share
    rest = 2.0 * (triangle_areas(vertices, faces) if areas is None
                  else np.asarray(areas, dtype=np.float64))  # (m,) twice each face's area
    limit = share * float(rest.sum())

    def done(uv: np.ndarray) -> bool:
        squeezed = signed_double_areas(uv, faces) < BARRIER_RATIO * rest
        return float(rest[squeezed].sum()) < limit

    return done


def release(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray,
            energy: str = "metric", *, iterations: int = 500, tolerance: float = 1e-6,
            time_limit: float | None = None, loop: np.ndarray | None = None,
            start: str = "given", progress: Progress | None = None,
            solve_seconds: float = 0.0, max_strain: float | None = None,
            injective: bool = False, cascade: bool = True,
            edges: np.ndarray | None = None, edge_lengths: np.ndarray | None = None,
            edge_face_counts: np.ndarray | None = None,
            face_areas: np.ndarray | None = None) -> tuple[np.ndarray, ReleaseReport]:
    """Release the strain of a planar map ``uv`` of ``(vertices, faces)`` without flips.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    uv : (n, 2) float64
        Initial map, input units (any map: virtual boundary, LSCM, ...). Faces it already
        inverts are not guarded (and reported by the metrics); all others stay positive.
    energy : {"arap", "spring", "symmetric_dirichlet", "metric"}
        The recipe (see the module docstring).
    iterations : int
        Cap on iterations, all stages together.
    tolerance : float
        A stage ends when an iteration lowers its energy by less than this fraction.
    time_limit : float, optional
        Seconds: no iteration starts after it; the best map so far is returned (``stop =
        "time_limit"``), never worse than ``uv`` in the recipe's energy.
    loop : (b,) int64 or a sequence of them, optional
        Boundary loop, for the self-overlap report (skipped when absent); a patch with
        holes passes all its loops, and then no step lets a hole cross the outline or
        another hole (:func:`.flip_guard.overlap_guard`).
    start : str
        Name of the initial map, for the report.
    progress : callable, optional
        ``progress(stage, fraction)`` after every iteration (see :class:`.budget.Budget`).
    solve_seconds : float
        Seconds of one sparse solve of the initial map (0: unknown): with a time limit,
        the symmetric Dirichlet opening of ``spring`` and ``metric`` is skipped when one of
        its steps (:data:`OPENING_STEP_SOLVES` such solves) would not fit in its share.
    max_strain : float, optional
        Limit on every edge's ``|L' - L| / L`` that the ``metric`` polish honours where
        it can (see the module docstring); the other recipes ignore it.
    injective : bool
        Keep a one-to-one start one-to-one: the symmetric Dirichlet iterations run with a
        scaffold (:class:`.scaffold.ScaffoldRelease`) and every step holds the outline
        too (:func:`.flip_guard.overlap_guard` with ``disks``); for a patch cut by darts,
        whose slit sides the map lays close together. Needs ``loop`` and a one-to-one
        start (ignored otherwise).
    cascade : bool
        ``metric`` on a patch of at least :data:`.multilevel.CASCADE_MIN_FACES` faces with
        ``loop``, without ``max_strain`` or ``injective``: where the start is nearly
        isometric (:func:`.multilevel.cascade`'s gate), release a coarse level first,
        prolong it and polish; everywhere else (and with False) the release on this level
        alone.
    edges : (k, 2) int64, optional
        The faces' unique edges (``Mesh.edges``: :func:`.mesh.topology.edge_table`'s),
        when the caller has them: the springs' (found anew otherwise).
    edge_lengths, edge_face_counts : (k,) float64, (k,) int, optional
        Those edges' 3D lengths and faces (``Mesh.edge_lengths``, ``Mesh.edge_face_counts``),
        with ``edges``: the polish's (found anew otherwise).
    face_areas : (m,) float64, optional
        The faces' areas (``Mesh.face_areas``): the opening's test's and the polish's.

    Returns
    -------
    uv : (n, 2) float64
        The released map, true scale (input units).
    report : ReleaseReport
    """
    if energy not in ENERGIES:
        raise errors.InvalidOption(
            f"relax must be one of {', '.join(map(repr, ENERGIES))}; got {energy!r}.",
            option="relax", allowed=list(ENERGIES))
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    uv = np.array(uv, dtype=np.float64, copy=True)
    if energy != "arap":  # compile or load the kernels outside the time limit
        from . import kernels

        kernels.warm()
    budget = Budget(iterations, time_limit, progress)
    if injective and (loop is None or np.any(signed_double_areas(uv, faces) <= 0)
                      or boundary_self_overlaps(uv, loop)):
        injective = False  # a start that is not one-to-one: nothing to keep
    # holes (or, injective, the outline too): none may cross the outline or another
    guard = overlap_guard(loop, uv, disks=injective)
    loops = None if loop is None else (
        (loop,) if isinstance(loop, np.ndarray) else tuple(loop))
    held = None if injective else guard  # the scaffolded stages need no guard

    def opening(isotropic: bool = False) -> SymmetricDirichletRelease:
        return (ScaffoldRelease(vertices, faces, loops) if injective
                else SymmetricDirichletRelease(vertices, faces, isotropic_above=(
                    ISOTROPIC_OPENING_ENERGY if isotropic else None)))

    warm = 0
    multi = None
    if (cascade and energy == "metric" and loops is not None and not injective
            and max_strain is None and len(faces) >= multilevel.CASCADE_MIN_FACES):
        multi, cinfo = multilevel.cascade(vertices, faces, uv, loops, budget, tolerance)
    if multi is not None:
        out, info = multi, cinfo
        warm = info["coarse_iterations"]
        initial = sum(MetricRelease.exact_errors(vertices, faces, uv))
        final = info["final"]
        if final > initial:  # (never seen: the prolonged map is far better than a start)
            out, final = uv, initial
        if info["stop"] != "time_limit" and budget.expired():
            info["stop"] = "time_limit"
    elif energy in ("arap", "symmetric_dirichlet"):
        stepper = ArapRelease(vertices, faces) if energy == "arap" else opening()
        initial = stepper.energy_of(uv)
        out, info = iterate(stepper, uv, budget, tolerance,
                            admissible=guard if energy == "arap" else held)
        final = info["energies"][-1]
    else:
        polished = energy == "metric"
        share = OPENING_SHARE if polished else 1.0
        small = (polished and not injective and max_strain is None
                 and len(faces) < OPENING_MIN_FACES)
        if small:  # the polish opens it by itself
            opened, first = uv, {"iterations": 0}
        elif time_limit is None or OPENING_STEP_SOLVES * solve_seconds <= share * time_limit:
            end = (INJECTIVE_OPENING_TOLERANCE if injective
                   else METRIC_OPENING_TOLERANCE if polished else WARM_START_TOLERANCE)
            early = (open_enough(vertices, faces, areas=face_areas) if polished
                     and not injective
                     and max_strain is None and OPEN_AREA_SHARE > 0 else None)
            # (the patch has OPENING_MIN_FACES faces or more wherever ``early`` is made)
            stepper = opening(isotropic=early is not None)
            done = early
            if early is not None:  # (after an isotropic step, from its ISOTROPIC_OPEN_AFTER)
                def done(x: np.ndarray) -> bool:
                    return ((not stepper.isotropic or stepper.steps >= ISOTROPIC_OPEN_AFTER)
                            and early(x))
            opened, first = iterate(stepper, uv, budget, max(tolerance, end),
                                    WARM_START_ITERATIONS, share=share, admissible=held,
                                    done=done)
        else:  # one step would outlast the opening's share: the springs open it instead
            opened, first = uv, {"iterations": 0}
        # factorised once: springs and polish
        spring = SpringRelease(vertices, faces, edges=edges)
        if energy == "spring":
            initial = spring.energy_of(uv)
            out, info = iterate(spring, opened, budget, tolerance, admissible=guard)
            warm = first["iterations"]
            final = info["energies"][-1]
        else:
            sprung, second = iterate(spring, opened, budget, min(tolerance, SPRING_TOLERANCE),
                                     SPRING_ITERATIONS, share=SPRING_SHARE, admissible=guard)
            warm = first["iterations"] + second["iterations"]
            objective = MetricRelease(vertices, faces, spring=spring, barrier_ratio=(
                BARRIER_RATIO if max_strain is None else LIMIT_BARRIER_RATIO),
                edge_data=None if edges is None or edge_lengths is None
                or edge_face_counts is None else (edges, edge_lengths, edge_face_counts),
                face_areas=face_areas)
            if injective:
                objective.scaffold = Scaffold(loops, len(vertices))
            score: dict[int, float] = {}
            for x in (uv, opened, sprung):  # (the same array when a stage did not move it)
                if id(x) not in score:
                    score[id(x)] = sum(objective.errors_of(x))
            best = min((sprung, opened), key=lambda x: score[id(x)])
            cap = strain_cap(objective, best)
            if max_strain is not None:  # the limit's start and cap (:mod:`.limit`)
                best, cap, tightened = start_within(objective, (sprung, opened, uv), score,
                                                    best, max_strain, budget, tolerance,
                                                    admissible=held)
                warm += tightened
            objective.max_strain = cap
            out, info = polish(objective, best, budget, tolerance, admissible=held)
            initial = score[id(uv)]
            final = info["final"]
            if final > initial and max_strain is None:  # the opening made it worse and
                # the polish had no time (under a limit, the start may be outside it)
                out, final = uv, initial
            if info["stop"] != "time_limit" and budget.expired():
                info["stop"] = "time_limit"
    if not np.all(np.isfinite(out)):
        raise errors.SolverFailed("The energy release produced non-finite coordinates.")
    overlaps = bool(boundary_self_overlaps(out, loop)) if loop is not None else False
    stop = info["stop"]
    report = ReleaseReport(energy=energy, start=start,
                           iterations=info["iterations"] + warm,
                           initial_energy=float(initial), final_energy=float(final),
                           converged=stop in ("tolerance", "exact"), stop=stop,
                           boundary_overlaps=overlaps, min_step=info["min_step"],
                           warm_start_iterations=warm, seconds=round(budget.seconds, 6),
                           energies=info["energies"])
    budget.report(energy)
    return out, report


