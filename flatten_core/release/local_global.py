"""Local/global releases with one factorisation: ARAP and springs.

Each iteration alternates a local step (the best rigid motion of every element for the
current map) and a global step (one sparse solve whose matrix depends only on the 3D mesh,
so it is factorised once and reused every iteration):

* :class:`ArapRelease`: Liu, Zhang, Xu, Gotsman and Gortler, "A local/global approach to
  mesh parameterization" (SGP 2008), ``E = sum_t A_t |J_t - R_t|_F^2 / sum_t A_t`` with
  ``J_t`` the 2x2 Jacobian of triangle t from its isometric 2D frame and ``R_t`` its
  closest rotation.
* :class:`SpringRelease`: the edge-length energy behind the paper's E_C (Wang, Smith and
  Yuen, "Surface flattening based on energy model", CAD 34, 2002), ``E = sum_e (l'_e -
  l_e)^2 / l_e / sum_e l_e``, in the local/global form of Liu et al., "Fast simulation of
  mass-spring systems" (2013): the local step fixes each edge's direction.

A step moves along ``d = u_global - u`` by ``t <= 1`` within the flip guard
(:mod:`.flip_guard`). For fixed local rotations the global energy is a convex quadratic in
``t`` minimised at ``t = 1``, so any ``t`` in ``(0, 1]`` lowers it, and the next local step
lowers it again: the energy decreases monotonically.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from flatten_core.mesh.topology import edge_table
from flatten_core.solve import Factorization, split_pinned, symmetric_csr

from .flip_guard import STEP_SAFETY, edge_vectors, safe_step

__all__ = ["LocalGlobalRelease", "ArapRelease", "SpringRelease", "local_frames"]


def local_frames(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each triangle laid isometrically in its own plane, and its hat-function gradients.

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64

    Returns
    -------
    frames : (m, 3, 2) float64
        Corner positions: corner 0 at the origin, corner 1 on the +x axis.
    gradients : (m, 3, 2) float64
        ``g_k`` with ``J_t = sum_k u_k g_k^T`` the Jacobian of any planar map ``u``.

    One compiled pass (:func:`flatten_core._assembly.frames_and_gradients`).
    """
    from flatten_core._assembly import frames_and_gradients

    return frames_and_gradients(np.ascontiguousarray(vertices, dtype=np.float64),
                                np.ascontiguousarray(faces, dtype=np.int64))



class LocalGlobalRelease:
    """One mesh's local/global release: the global matrix (``matrix``, (n, n)) built by the
    subclass, factorised once with ``pin`` held.

    Parameters
    ----------
    vertices : (n, 3) float64
        The 3D surface (its triangles are the rest shape).
    faces : (m, 3) int64
    pin : int
        Vertex held in place (the energies are invariant under translation).
    """

    energy = ""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, pin: int = 0) -> None:
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        n = len(self.vertices)
        self.pin = int(pin)
        self._corners = tuple(np.ascontiguousarray(self.faces[:, k]) for k in range(3))
        # (the kernels' layout, writable: one numba type whatever the caller's flags)
        self._faces = np.array(self.faces, dtype=np.int64, order="C")
        k = self._setup()
        self.matrix = k
        # (map, its edges, ARAP's (rotations, energy) or None): the last map seen
        self._cache: tuple | None = None
        free = np.ones(n, dtype=bool)
        free[self.pin] = False
        self.free = np.flatnonzero(free)
        # the free block and the pin's column (dense), split on first use: a release whose
        # start is already exact needs neither
        self._k_ff: sp.csr_matrix | None = None
        self._pin_column: np.ndarray | None = None
        self._factor: Factorization | None = None

    def _split(self) -> None:
        """The free block and the pin's column, split once."""
        if self._pin_column is None:
            self._k_ff, self._pin_column = split_pinned(self.matrix, self.pin)

    @property
    def _k_fp(self) -> np.ndarray:
        """(f,) the global matrix's column of the pin on the free rows."""
        self._split()
        return self._pin_column

    @property
    def factor(self) -> Factorization:
        """The global matrix with the pin held, factorised on first use (a release whose
        start is already exact never solves), ordered by a nested dissection of the 3D
        positions as the initial maps are; it serves every iteration's solve (and the
        metric polish's preconditioner)."""
        if self._factor is None:
            self._split()
            self._factor = Factorization(self._k_ff, symmetric=True,
                                         points=self.vertices[self.free], many_solves=True)
            self._k_ff = None
        return self._factor

    def _setup(self) -> sp.csr_matrix:
        """Per-mesh constants; returns the (n, n) global matrix."""
        raise NotImplementedError

    def _rhs(self, uv: np.ndarray) -> np.ndarray:
        """(n, 2) right-hand side of the global step for the local step of ``uv``."""
        raise NotImplementedError

    def energy_of(self, uv: np.ndarray) -> float:
        """The dimensionless energy of a map ``uv : (n, 2)`` (local step already optimal)."""
        raise NotImplementedError

    def _edges(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Edges of the map ``uv`` (:func:`.flip_guard.edge_vectors`), cached for the last
        map."""
        if self._cache is None or self._cache[0] is not uv:
            self._cache = (uv, edge_vectors(uv, self._corners), None)
        return self._cache[1]

    def global_step(self, uv: np.ndarray) -> np.ndarray:
        """The map minimising the energy with the local rigid motions of ``uv`` fixed."""
        out = np.array(uv, dtype=np.float64, copy=True)
        b = self._rhs(uv)[self.free] - self._k_fp[:, None] * uv[self.pin]
        out[self.free] = self.factor.solve(b)
        return out

    def step(self, uv: np.ndarray, guarded: np.ndarray,
             admissible=None) -> tuple[np.ndarray, float]:
        """One local/global iteration with the flip guard; returns the new map and ``t``.

        The full step's edges give the direction's (``e(uv + d) - e(uv)``, exact up to
        round-off, which only moves the bound by as much: :func:`.kernels.step_bound`);
        the trials are halved until every guarded face is positive
        (:func:`.kernels.all_positive`) and ``admissible``
        (:func:`.flip_guard.overlap_guard`) holds.
        """
        from . import kernels

        d = self.global_step(uv) - uv
        new = uv + d
        guarded = np.ascontiguousarray(guarded, dtype=np.bool_)
        # compiled: the bound of the step's edges (the full step's minus the map's) and
        # the trials' sign checks
        t = safe_step(kernels.step_bound(uv, new, self._faces, guarded, 1.0 / STEP_SAFETY))
        # guard against round-off at the bound: halve until every guarded face is positive
        for _ in range(30):
            if t < 1.0:
                new = uv + t * d
            if kernels.all_positive(new, self._faces, guarded) and (
                    admissible is None or admissible(new)):
                return new, t
            t *= 0.5
        return uv, 0.0  # only the overlap guard reaches this: no admissible step


class ArapRelease(LocalGlobalRelease):
    """As-rigid-as-possible: cotangent matrix, closest rotation per face."""

    energy = "arap"

    def _setup(self) -> sp.csr_matrix:
        """Per-face constants of the local step, the rhs operator and the (n, n) cotangent
        matrix.

        Each triangle in its isometric frame has corners 0, ``l1`` and ``x2 + i y2``
        (complex); its area-weighted hat gradients ``A G_k`` (complex ``gx + i gy``) are
        ``(-y2 + i (x2 - l1)) / 2``, ``(y2 - i x2) / 2`` and ``i l1 / 2``. A planar map
        acts on the frame as ``v -> a v + b conj(v)`` with ``a = sum_k u_k conj(G_k) / 2``
        (its closest rotation is ``a / |a|``) and ``b = sum_k u_k G_k / 2``.
        """
        f0, f1, f2 = self._corners
        n, m = len(self.vertices), len(self.faces)
        v = [np.ascontiguousarray(self.vertices[:, c]) for c in range(3)]
        e1 = [c[f1] - c[f0] for c in v]
        e2 = [c[f2] - c[f0] for c in v]
        l1 = np.sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2])
        dot = e1[0] * e2[0] + e1[1] * e2[1] + e1[2] * e2[2]
        cross = np.sqrt((e1[1] * e2[2] - e1[2] * e2[1]) ** 2
                        + (e1[2] * e2[0] - e1[0] * e2[2]) ** 2
                        + (e1[0] * e2[1] - e1[1] * e2[0]) ** 2)
        x2, y2 = dot / l1, cross / l1
        self.areas = 0.5 * cross
        self.total = float(self.areas.sum())
        self._weight = 2.0 * self.areas / self.total  # energy = sum w ((|a| - 1)^2 + |b|^2)
        # a, b from the planar edges: (e1 (y2 +- i x2) -+ i l1 e2) / 4A
        quarter = 0.5 / cross
        self._ky, self._kx, self._kl = y2 * quarter, x2 * quarter, l1 * quarter
        # complex rhs operator (n, m): column t holds A_t G_k at its corners' rows
        g0y, g1y, g2y = 0.5 * (x2 - l1), -0.5 * x2, 0.5 * l1  # imaginary parts of A G_k
        h = 0.5 * y2  # real parts: -h, h, 0
        ag = np.zeros((m, 3), dtype=np.complex128)
        ag.real[:, 0], ag.real[:, 1] = -h, h
        ag.imag[:, 0], ag.imag[:, 1], ag.imag[:, 2] = g0y, g1y, g2y
        self._rhs_operator = sp.csc_matrix(
            (ag.reshape(-1), self.faces.astype(np.int32).reshape(-1),
             np.arange(0, 3 * m + 1, 3, dtype=np.int32)), shape=(n, m))
        # K_ij = sum_t (A g_i . A g_j) / A over the faces' corner pairs; rows sum to 0
        inv = 1.0 / self.areas
        w = np.concatenate([(g0y * g1y - h * h) * inv, g1y * g2y * inv, g2y * g0y * inv])
        i = np.concatenate([f0, f1, f2]).astype(np.int32)
        j = np.concatenate([f1, f2, f0]).astype(np.int32)
        diag = -(np.bincount(i, weights=w, minlength=n) + np.bincount(j, weights=w, minlength=n))
        return symmetric_csr(i, j, w, diag)

    def _rotations(self, uv: np.ndarray) -> tuple[np.ndarray, float]:
        """Per face the closest rotation ``a / |a|`` as a unit complex number ((m,)
        complex128), and the energy ``sum_t A_t |J_t - R_t|_F^2 / sum_t A_t`` with
        ``|J - R|_F^2 = 2 (|a| - 1)^2 + 2 |b|^2`` (see :meth:`_setup`).

        Cached with the map's edges, since :func:`relax` evaluates the energy of the map
        it steps from next.
        """
        e1, e2 = self._edges(uv)
        if self._cache[2] is not None:
            return self._cache[2]
        p1, q1, p2, q2 = e1.real, e1.imag, e2.real, e2.imag
        br, bi = p1 * self._ky, q1 * self._ky
        u = q2 * self._kl
        u -= q1 * self._kx
        v = p1 * self._kx
        v -= p2 * self._kl
        a = np.zeros(len(p1), dtype=np.complex128)
        ar, ai = a.real, a.imag
        np.add(br, u, out=ar)
        np.add(bi, v, out=ai)
        br -= u
        bi -= v
        h = np.abs(a)
        br *= br
        bi *= bi
        br += bi
        # einsum, not np.dot: OpenBLAS's threaded ddot costs more than it saves on shared cores
        energy = float(np.einsum("i,i->", self._weight, (h - 1.0) ** 2)
                       + np.einsum("i,i->", self._weight, br))
        if not h.all():  # a = 0 (a degenerate or inverted face): any rotation is closest
            ar[h == 0], h[h == 0] = 1.0, 1.0
        ar /= h
        ai /= h
        out = (a, energy)
        self._cache = (uv, self._cache[1], out)
        return out

    def energy_of(self, uv: np.ndarray) -> float:
        return self._rotations(np.asarray(uv, dtype=np.float64))[1]

    def _rhs(self, uv: np.ndarray) -> np.ndarray:
        # rhs_k += A_t R_t g_k, in complex numbers A_t G_k z_t with z_t the rotation
        n = len(uv)
        return (self._rhs_operator @ self._rotations(uv)[0]).view(np.float64).reshape(n, 2)


class SpringRelease(LocalGlobalRelease):
    """Springs on the unique edges, stiffness 1 / rest length. ``edges``: the faces' unique
    edges in :func:`.mesh.topology.edge_table`'s order (``Mesh.edges``) when the caller
    has them (found here otherwise)."""

    energy = "spring"

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, pin: int = 0,
                 edges: np.ndarray | None = None) -> None:
        self._given_edges = edges
        super().__init__(vertices, faces, pin)

    def _setup(self) -> sp.csr_matrix:
        n = len(self.vertices)
        self._terms_of: tuple | None = None  # (map, its energy, its right-hand side)
        self._arrays: tuple | bool | None = None  # :meth:`factor_arrays`' (False: none)
        self._exact = False  # ... and whether they solve as CHOLMOD does to the bit
        self._laplacian: tuple | None = None  # :meth:`laplacian_arrays`'
        edges = self._given_edges
        self._given_edges = None
        self.edges = np.ascontiguousarray(edge_table(self.faces).edges if edges is None
                                          else edges, dtype=np.int64)
        d = self.vertices[self.edges[:, 0]] - self.vertices[self.edges[:, 1]]
        self.lengths = np.linalg.norm(d, axis=1)
        self.total = float(self.lengths.sum())
        self.w = 1.0 / self.lengths
        i, j = self.edges[:, 0].astype(np.int32), self.edges[:, 1].astype(np.int32)
        w = self.w
        diag = np.bincount(i, weights=w, minlength=n) + np.bincount(j, weights=w, minlength=n)
        return symmetric_csr(i, j, -w, diag)

    def _terms(self, uv: np.ndarray) -> tuple[float, np.ndarray]:
        """The energy and the global step's right-hand side at ``uv`` in one compiled pass
        over the edges (:func:`.kernels.spring_terms`), kept for the last map: the driver
        asks for the energy of the map it steps from next."""
        from . import kernels

        if self._terms_of is None or self._terms_of[0] is not uv:
            total, rhs = kernels.spring_terms(np.ascontiguousarray(uv, dtype=np.float64),
                                              self.edges, self.lengths, self.w)
            self._terms_of = (uv, total / self.total, rhs)
        return self._terms_of[1], self._terms_of[2]

    def energy_of(self, uv: np.ndarray) -> float:
        return float(self._terms(uv)[0])

    def _rhs(self, uv: np.ndarray) -> np.ndarray:
        return self._terms(uv)[1]

    def factor_arrays(self, exact: bool = False) -> tuple | None:
        """The spring factor as arrays for compiled solves, ``(lp, li, lx, perm)``
        (:meth:`~flatten_core.solve.Factorization.simplicial_factor`), checked once
        against CHOLMOD's own solve of a fixed right-hand side; None where the factor is
        not simplicial or :func:`.kernels.ldl_solve` does not solve as CHOLMOD does (to
        round-off; with ``exact``, to the bit). Taken once for the springs' compiled
        stage and the polish's (CHOLMOD hands the arrays over: a second taking would
        factorise again)."""
        if self._arrays is None:
            from . import kernels

            self._arrays = False
            factor = self.factor
            rhs, solve = factor.in_place(2)
            rhs[...] = b = np.cos(np.arange(2.0 * len(rhs))).reshape(-1, 2)
            solve()
            arrays = factor.simplicial_factor()
            if arrays is not None:
                kernels.ldl_solve(*arrays, b, np.zeros_like(b))
                if np.abs(b - rhs).max() <= 1e-12 * np.abs(rhs).max():
                    self._arrays = arrays
                    self._exact = bool(np.array_equal(b, rhs))
        if not self._arrays or (exact and not self._exact):
            return None
        return self._arrays

    def laplacian_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The spring Laplacian's CSR arrays for the compiled stages (the springs' residual,
        the polish's L-BFGS update), ``(indptr, indices, data)``: uint32 indices, as
        :meth:`factor_arrays`' (they serve only below
        :data:`~flatten_core.solve.SIMPLICIAL_MAX_UNKNOWNS` unknowns)."""
        if self._laplacian is None:
            k = self.matrix
            self._laplacian = (k.indptr.astype(np.uint32), k.indices.astype(np.uint32),
                               np.ascontiguousarray(k.data, dtype=np.float64))
        return self._laplacian

    def stage(self, uv: np.ndarray, guarded: np.ndarray, iterations: int,
              tolerance: float, floor: float, min_step: float
              ) -> tuple[np.ndarray, list, float, int, str] | None:
        """Up to ``iterations`` of :func:`.recipes.iterate`'s loop from ``uv`` without an
        ``admissible`` or ``done`` test, as one compiled call (:func:`.kernels.spring_stage`:
        every operation the loop's, in its order); None where the factor's arrays are not
        CHOLMOD's to the bit (:meth:`factor_arrays`: then the loop runs in Python).

        Returns ``(uv, energies, min_step, done, stop)``: the map, the accepted iterates'
        energies, the least step, the iterations run and the stop (``""``: the
        iterations all run, or a solve's residual left to the Python loop's refinement).
        """
        from flatten_core.constants import TOL

        from . import kernels

        arrays = self.factor_arrays(exact=True)
        if arrays is None:
            return None
        uv = np.ascontiguousarray(uv, dtype=np.float64)
        last, rhs = self._terms(uv)
        energies = np.zeros(max(int(iterations), 0))
        # (a residual within half the solve's tolerance: the Python loop's check, made on
        # its own product, then surely passes without a refinement)
        uv, rhs, last, min_step, done, kept, outcome = kernels.spring_stage(
            uv, rhs, float(last), float(min_step), int(iterations), float(tolerance),
            float(floor), self._faces, np.ascontiguousarray(guarded, dtype=np.bool_),
            self.edges, self.lengths, self.w, self.total, self.free, self.pin, self._k_fp,
            *arrays, *self.laplacian_arrays(), 0.5 * TOL.residual, 1.0 / STEP_SAFETY, STEP_SAFETY,
            energies)
        self._terms_of = (uv, float(last), rhs)
        stop = {kernels.SPRING_EXACT: "exact", kernels.SPRING_TOLERANCE: "tolerance",
                kernels.SPRING_FLIP_GUARD: "flip_guard"}.get(outcome, "")
        return uv, energies[:kept].tolist(), float(min_step), int(done), stop
