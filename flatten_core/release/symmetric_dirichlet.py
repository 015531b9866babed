"""Symmetric Dirichlet release: SLIM's reweighted local/global iterations.

``E = sum_t A_t (|J_t|_F^2 + |J_t^-1|_F^2 - 4) / sum_t A_t``, infinite at an inverted
face, minimised by SLIM's reweighted proxy (Rabinovich, Poranne, Panozzo and
Sorkine-Hornung, "Scalable locally injective mappings", TOG 2017): its anisotropic weights
depend on the map, so its ``2n x 2n`` matrix (the two coordinates coupled) is refactorised
every iteration on a fixed pattern, and a backtracking line search within the flip guard
keeps the energy decreasing.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from flatten_core import errors
from flatten_core._assembly import corner_pattern, pinned_block_layout
from flatten_core.constants import TOL
from flatten_core.mesh import triangle_areas
from flatten_core.solve import Factorization, refined_solve

from .flip_guard import STEP_SAFETY, safe_step
from .local_global import local_frames

__all__ = ["SymmetricDirichletRelease", "slim_terms", "MAX_SLIM_WEIGHT", "RIDGE"]

#: Cap on SLIM's squared per-face weights (singular values below about 1e-5 saturate).
MAX_SLIM_WEIGHT = 1e16
#: Relative ridge added to SLIM's proxy when round-off makes it indefinite.
RIDGE = 1e-12


def _svd2(j: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-form signed SVD of (m, 2, 2) Jacobians: angles phi, theta and (m, 2) sigma
    with ``J = Rot(phi) diag(sigma) Rot(theta)``, sigma_2 < 0 for an inverted face."""
    e = 0.5 * (j[:, 0, 0] + j[:, 1, 1])
    f = 0.5 * (j[:, 0, 0] - j[:, 1, 1])
    g = 0.5 * (j[:, 1, 0] + j[:, 0, 1])
    h = 0.5 * (j[:, 1, 0] - j[:, 0, 1])
    q, r = np.hypot(e, h), np.hypot(f, g)
    a1, a2 = np.arctan2(g, f), np.arctan2(h, e)
    return 0.5 * (a2 + a1), 0.5 * (a2 - a1), np.stack([q + r, q - r], axis=1)


def _rot(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([np.stack([c, -s], axis=1), np.stack([s, c], axis=1)], axis=1)


class SymmetricDirichletRelease:
    """SLIM iterations on the symmetric Dirichlet energy (see the module docstring).

    The proxy of every iteration is a ``2(n-1) x 2(n-1)`` system coupling the two planar
    coordinates (SLIM's anisotropic weights); its sparsity pattern is fixed, so the
    pattern and the map from per-face entries to it are built here once, and the
    factorisation reuses its symbolic analysis where the backend allows
    (:meth:`~flatten_core.solve.Factorization.refactorise`).

    Parameters
    ----------
    vertices : (n, 3) float64
    faces : (m, 3) int64
    pin : int
        Vertex held in place (the energy is invariant under translation).
    isotropic_above : float, optional
        A start whose energy is above this takes one :meth:`isotropic_target` step first
        (:attr:`isotropic` then True); None: SLIM's steps only.
    """

    energy = "symmetric_dirichlet"

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, pin: int = 0,
                 isotropic_above: float | None = None) -> None:
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.array(faces, dtype=np.int64, order="C")  # writable: one numba type
        self.areas = triangle_areas(self.vertices, self.faces)
        self.total = float(self.areas.sum())
        _, self.grads = local_frames(self.vertices, self.faces)
        n = len(self.vertices)
        self.n = n
        self.pin = int(pin)
        free = np.ones(n, dtype=bool)
        free[self.pin] = False
        self.free = np.flatnonzero(free)
        self._system: tuple | None = None  # :meth:`_layout`'s, made on first use
        self._factor: Factorization | None = None
        # :meth:`_compiled_layout`'s: None before the second step (made from the first
        # one's factor), False where the compiled refactorisation does not apply (a
        # supernodal factor, a ridge, a failure)
        self._ldl: tuple | bool | None = None
        self._ridged = False  # the last :meth:`solve_proxy` needed a ridge
        self._last: tuple[np.ndarray, float] | None = None  # (map, its energy)
        self.isotropic_above = isotropic_above
        self.isotropic = False  # the first step was :meth:`isotropic_target`'s
        self.steps = 0  # :meth:`step`s taken

    def jacobians(self, uv: np.ndarray) -> np.ndarray:
        """(m, 2, 2) Jacobians of the map on each face (compiled: :mod:`.kernels`)."""
        from . import kernels

        return kernels.jacobians(np.ascontiguousarray(uv, dtype=np.float64), self.faces,
                                 self.grads)

    def energy_of(self, uv: np.ndarray) -> float:
        """Dimensionless symmetric Dirichlet energy (``inf`` if a face is inverted; one
        compiled pass over the faces, :func:`.kernels.symmetric_dirichlet_energy`). The
        last map's is kept: the line search's accepted trial is the map :func:`.recipes.
        iterate` asks about next, and the next step starts from (maps are never changed
        in place here)."""
        from . import kernels

        if self._last is not None and self._last[0] is uv:
            return self._last[1]
        e = float(kernels.symmetric_dirichlet_energy(
            np.ascontiguousarray(uv, dtype=np.float64), self.faces, self.grads,
            self.areas) / self.total)
        self._last = (uv, e)
        return e

    def global_step(self, uv: np.ndarray) -> np.ndarray:
        """The minimiser of SLIM's reweighted proxy ``sum_t A_t |W_t (J_t - R_t)|_F^2``
        (:func:`slim_terms`): its Hessian couples the coordinates through ``W_t^2``, so the
        system is the ``2n`` one built in ``__init__``, refactorised every iteration. The
        line search in :meth:`step` on the true energy makes it a descent method.

        Where CHOLMOD made the first factor simplicial (small systems), the later ones are
        compiled (:meth:`_compiled_solve`): the same operations, hence the same bits.
        """
        if self._ldl is None and self._factor is not None:  # a second step: the layout
            self._ldl = self._compiled_layout()  # (an opening of one step needs none)
        if self._ldl:
            out = self._compiled_solve(uv)
            if out is not None:
                return out
            self._ldl = False  # CHOLMOD's own path from here, its ridge if need be
        return self.solve_proxy(*self.proxy(uv), uv, reuse=True)

    def isotropic_target(self, uv: np.ndarray) -> np.ndarray:
        """``uv`` moved by the proxy's residual ``b - K x`` at ``x = uv`` (SLIM's proxy
        has the energy's gradient there, where its weights are not capped) preconditioned
        by the proxy's isotropic part, ``(K_uu + K_vv) / 2`` for both coordinates: one
        ``(n-1) x (n-1)`` factorisation (a new one: it is made once) instead of the
        ``2(n-1)`` one, a descent direction whatever the weights. On a strongly
        compressed start (a fixed circle's on a deep patch) it takes most of the
        compression out in one step, where SLIM's own step runs into the flip bound
        (docs/methods.md). Raises :class:`~flatten_core.errors.SolverFailed` where
        round-off leaves that block indefinite (:meth:`step` then takes SLIM's)."""
        from . import kernels

        pattern, take = self._layout()[3:5]
        vals, b = self._proxy_values(uv)
        nf = len(self.free)
        x = np.concatenate([uv[self.free, 0], uv[self.free, 1]])
        r = np.zeros_like(b)
        kernels.csr_residual(pattern.indptr, pattern.indices, vals, take, b, x, r)
        indptr, indices, uu = self._isotropic_layout()
        nnz = len(vals) // 3
        block = sp.csr_matrix((0.5 * (vals[uu] + vals[uu + 2 * nnz]), indices, indptr),
                              shape=(nf, nf))
        d = Factorization(block, symmetric=True).solve(
            np.ascontiguousarray(np.stack([r[:nf], r[nf:]], axis=1)))
        return self._placed(uv, x + np.concatenate([d[:, 0], d[:, 1]]))

    def _isotropic_layout(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The ``uu`` block of :meth:`proxy`'s pattern (its first ``n-1`` rows and
        columns: each row's entries there come first, its columns sorted): ``indptr,
        indices`` and each entry's place in the uu block's values (``vals[:nnz]``; the
        vv block's is that plus ``2 nnz``)."""
        pattern, take = self._layout()[3:5]
        nf = len(self.free)
        rows = np.repeat(np.arange(2 * nf), np.diff(pattern.indptr))
        keep = (rows < nf) & (pattern.indices < nf)
        indptr = np.zeros(nf + 1, dtype=pattern.indptr.dtype)
        np.cumsum(np.bincount(rows[keep], minlength=nf), out=indptr[1:])
        return indptr, pattern.indices[keep], take[keep]

    def proxy(self, uv: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
        """SLIM's proxy at ``uv`` on the free unknowns (the pinned vertex removed): the
        ``2(n-1) x 2(n-1)`` matrix, ``[u, v]`` blocks, and its right-hand side (one
        compiled pass over the faces, :func:`.kernels.slim_proxy`)."""
        vals, rhs = self._proxy_values(uv)
        pattern, take = self._layout()[3:5]
        k_ff = sp.csr_matrix((vals[take], pattern.indices, pattern.indptr),
                             shape=pattern.shape)
        return k_ff, rhs

    def _proxy_values(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`proxy`'s values on the n x n pattern (``vals (3 nnz,)``, see
        :meth:`_layout`) and its right-hand side ``(2(n-1),)``."""
        from . import kernels

        gg, inv, nnz, _, _, fp_rows, fp_take = self._layout()
        vals, full = kernels.slim_proxy(np.ascontiguousarray(uv, dtype=np.float64),
                                        self.faces, self.grads, self.areas, gg, inv, nnz,
                                        MAX_SLIM_WEIGHT)
        rhs = np.concatenate([full[self.free, 0], full[self.free, 1]])
        # the pinned vertex's pull: its two columns' entries, (u, v) of it
        rhs[fp_rows] -= vals[fp_take] @ uv[self.pin]  # (each row once)
        return vals, rhs

    def _compiled_layout(self) -> tuple | bool:
        """What :meth:`_compiled_solve` needs, from the factor the first step made: for a
        simplicial one, its pattern and ordering (:func:`.kernels.ldl_layout`) and
        scratch arrays; for a supernodal one, the place in the proxy's values of each
        entry of the lower triangle CHOLMOD reads. False where the factor is not
        CHOLMOD's of the proxy itself (another backend, a ridge) or does not refactorise
        on its pattern's arrays (from :data:`~flatten_core.solve.SMALL_SYSTEM` unknowns)."""
        from . import kernels

        keep = None if self._ridged or self._factor is None else (
            self._factor.lower_positions())
        if keep is None:
            return False
        pattern, take = self._layout()[3:5]
        arrays = self._factor.simplicial_factor(chosen=True)
        if arrays is None:
            return ("cholmod", take[keep])
        lp, li, lx, perm = arrays  # (unsigned, as the compiled loops take them)
        layout = kernels.ldl_layout(pattern.indptr, pattern.indices, take,
                                    *(a.astype(np.int64) for a in (perm, lp, li)))
        n = len(perm)
        return ("ldl", lp, li, np.zeros_like(lx), perm,
                tuple(a.astype(np.uint64) for a in layout), np.zeros(n), np.zeros(n))

    def _compiled_solve(self, uv: np.ndarray) -> np.ndarray | None:
        """:meth:`solve_proxy`'s result without its scipy matrix: the factor refactorised
        from the proxy's values, in compiled code where it is simplicial
        (:func:`.kernels.ldl_refactor`, :func:`.kernels.ldl_solve1`), else by CHOLMOD from
        its lower triangle alone (:meth:`~flatten_core.solve.Factorization.
        refactorise_lower`); then the residual check of :meth:`~flatten_core.solve.
        Factorization.solve` (:func:`~flatten_core.solve.refined_solve`), its
        product compiled (:func:`.kernels.csr_residual`). None where CHOLMOD's would have
        failed (the caller then takes its path, which fails the same way and adds the
        ridge)."""
        from . import kernels

        pattern, take = self._layout()[3:5]
        vals, b = self._proxy_values(uv)
        if self._ldl[0] == "ldl":
            lp, li, lx, perm, layout, w, y = self._ldl[1:]
            if not kernels.ldl_refactor(vals, *layout, lp, li, lx, w):
                return None

            def solve(rhs: np.ndarray) -> np.ndarray:
                out = np.zeros_like(rhs)
                kernels.ldl_solve1(lp, li, lx, perm, rhs, out, y)
                return out
        else:
            try:
                self._factor.refactorise_lower(vals[self._ldl[1]])
            except errors.SolverFailed:
                return None

            def solve(rhs: np.ndarray) -> np.ndarray:
                return self._factor.solve(rhs, check=False)

        def residual(rhs: np.ndarray, x: np.ndarray) -> np.ndarray:
            r = np.zeros_like(rhs)
            kernels.csr_residual(pattern.indptr, pattern.indices, vals, take, rhs, x, r)
            return r

        x, rel = refined_solve(solve, residual, b)
        if not np.isfinite(rel) or rel > TOL.residual:
            return None
        return self._placed(uv, x)

    def _placed(self, uv: np.ndarray, x: np.ndarray) -> np.ndarray:
        """A copy of ``uv (n, 2)`` with its free vertices at the proxy's solution ``x
        (2(n-1),)`` (:meth:`proxy`'s ``[u, v]`` blocks)."""
        out = np.array(uv, dtype=np.float64, copy=True)
        nf = len(self.free)
        out[self.free, 0] = x[:nf]
        out[self.free, 1] = x[nf:]
        return out

    def _layout(self) -> tuple:
        """The proxy's per-mesh layout, made on first use (a start that is already exact
        needs none): per face ``G_kl = g_k . g_l`` ((m, 9): the Hessian block of corner
        pair (k, l) and coordinate pair (s, s') is ``A_t (W_t^2)_ss' G_kl``), the n x n
        pattern shared by the three blocks (uu, uv = vu, vv) with the place of each face's
        corner pair in it, and the free system's layout (:func:`_free_layout`)."""
        if self._system is None:
            from . import kernels

            gg = kernels.corner_products(np.ascontiguousarray(self.grads))
            rows, cols, inv = corner_pattern(self.faces, self.n)
            self._system = (gg, inv, len(rows), *_free_layout(rows, cols, self.n, self.pin))
        return self._system

    def solve_proxy(self, k_ff: sp.csr_matrix, b: np.ndarray, uv: np.ndarray,
                    reuse: bool) -> np.ndarray:
        """``uv`` with its free vertices set to the solution of ``k_ff x = b`` (the layout
        of :meth:`proxy`); ``reuse``: ``k_ff`` has the last factor's pattern, so only its
        numeric factorisation is redone."""
        ridge = 0.0
        self._ridged = True  # (until a factorisation without one succeeds)
        for _ in range(4):
            try:
                matrix = k_ff if ridge == 0.0 else k_ff + ridge * sp.identity(
                    k_ff.shape[0], format="csr")
                if ridge == 0.0 and reuse and self._factor is not None:
                    self._factor.refactorise(matrix)
                else:
                    self._factor = Factorization(matrix, symmetric=True)
                x = self._factor.solve(b)
                self._ridged = ridge != 0.0
                return self._placed(uv, x)
            except (errors.SolverFailed, ValueError):
                # round-off made the proxy indefinite: a relative ridge restores it (it
                # only shortens the step; the line search still guarantees a decrease)
                self._factor = None
                ridge = (RIDGE * float(k_ff.diagonal().max()) if ridge == 0.0
                         else 1e3 * ridge)
        raise errors.SolverFailed("The symmetric Dirichlet proxy could not be factorised; "
                                  "the initial map is nearly collapsed.")

    def step(self, uv: np.ndarray, guarded: np.ndarray,
             admissible=None) -> tuple[np.ndarray, float]:
        """One SLIM iteration: flip-capped, then halved until the energy decreases (and
        ``admissible``, :func:`.flip_guard.overlap_guard`, holds). The bound and the
        trials' sign checks are compiled passes (:func:`.kernels.flip_free_bound`,
        :func:`.kernels.all_positive`)."""
        from . import kernels

        target = None
        if (self.steps == 0 and self.isotropic_above is not None
                and self.energy_of(uv) > self.isotropic_above):
            try:
                target = self.isotropic_target(uv)
                self.isotropic = True
            except errors.SolverFailed:  # round-off made it indefinite: SLIM's step
                pass
        if target is None:
            target = self.global_step(uv)
        self.steps += 1
        d = target - uv
        guarded = np.ascontiguousarray(guarded, dtype=np.bool_)
        t = safe_step(kernels.flip_free_bound(uv, d, self.faces, guarded, 1.0 / STEP_SAFETY))
        e0 = self.energy_of(uv) if np.all(guarded) else np.inf
        for _ in range(40):
            new = uv + t * d
            if kernels.all_positive(new, self.faces, guarded) and (
                    not np.isfinite(e0) or self.energy_of(new) <= e0) and (
                    admissible is None or admissible(new)):
                return new, t
            t *= 0.5
        return uv, 0.0


def slim_terms(uv: np.ndarray, faces: np.ndarray, grads: np.ndarray, areas: np.ndarray,
               ) -> tuple[np.ndarray, ...]:
    """Per face, SLIM's reweighted proxy of the symmetric Dirichlet energy at ``uv``.

    With ``J_t = U diag(s) V^T``, ``R_t = U V^T`` and ``W_t = U diag(w) U^T``,
    ``w_i^2 = (s_i + 1)(s_i^2 + 1) / s_i^3`` (Rabinovich et al. 2017, Sec. 4-5), the proxy
    ``sum_t A_t |W_t (J_t - R_t)|_F^2`` has, per face, the symmetric 2 x 2 coupling
    ``A_t W_t^2 = [[a00, a01], [a01, a11]]`` (its Hessian block of corners k, l is that times
    ``g_k . g_l``) and, per corner k, the right-hand side ``A_t W_t^2 R_t g_k``.

    Parameters
    ----------
    uv : (n, 2) float64
    faces : (m, 3) int64
    grads : (m, 3, 2) float64
        Hat-function gradients of each face's rest shape (:func:`.local_global.local_frames`).
    areas : (m,) float64
        Each face's weight ``A_t``.

    Returns
    -------
    a00, a01, a11 : (m,) float64
    wx, wy : (m, 3) float64
        The right-hand side's two coordinates at each corner.
    """
    phi, theta, sig = _svd2(np.einsum("mkr,mkd->mrd", uv[faces], grads))
    s = np.maximum(sig, 1e-8)
    w2 = np.minimum((s + 1.0) * (s * s + 1.0) / s ** 3, MAX_SLIM_WEIGHT)
    c, sn = np.cos(phi), np.sin(phi)
    # A_t W_t^2 = A_t U diag(w^2) U^T, U = Rot(phi)
    a00 = areas * (c * c * w2[:, 0] + sn * sn * w2[:, 1])
    a01 = areas * (c * sn * (w2[:, 0] - w2[:, 1]))
    a11 = areas * (sn * sn * w2[:, 0] + c * c * w2[:, 1])
    del c, sn, w2, s, sig
    # rhs of corner k, coordinate r: (A_t W_t^2 R_t g_k)_r, R_t = Rot(phi + theta)
    ang = phi + theta
    rc, rs = np.cos(ang), np.sin(ang)
    m00, m01 = a00 * rc + a01 * rs, -a00 * rs + a01 * rc  # (A W^2 R), row 0
    m10, m11 = a01 * rc + a11 * rs, -a01 * rs + a11 * rc  # row 1
    gx, gy = grads[:, :, 0], grads[:, :, 1]  # (m, 3)
    wx = m00[:, None] * gx + m01[:, None] * gy
    wy = m10[:, None] * gx + m11[:, None] * gy
    return a00, a01, a11, wx, wy


def _free_layout(r: np.ndarray, c: np.ndarray, n: int, pin: int,
                 ) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray, np.ndarray]:
    """The layout of the proxy's ``[[uu, uv], [uv, vv]]`` system without the pinned
    vertex's two rows and columns, from the (nnz,) entries ``(r, c)`` of the n x n
    pattern shared by the three blocks (sorted by row, then column; the blocks' values
    are ``vals[0:nnz]``, ``vals[nnz:2 nnz]``, ``vals[2 nnz:3 nnz]``); compiled
    (:func:`flatten_core._assembly.pinned_block_layout`).

    Returns
    -------
    k_ff : (2 (n - 1), 2 (n - 1)) csr_matrix
        The pattern (sorted indices), its data unset.
    take : (nnz(k_ff),) intp
        The value of each of its entries: ``k_ff.data = vals[take]``.
    fp_rows, fp_take : (k,) intp, (k, 2) intp
        The pinned columns' entries: row ``fp_rows[i]`` holds ``vals[fp_take[i, 0]]`` in
        the pin's u column and ``vals[fp_take[i, 1]]`` in its v column.
    """
    indices, indptr, take, fp_rows, fp_take = pinned_block_layout(r, c, n, pin)
    nf = n - 1
    k_ff = sp.csr_matrix((np.zeros(len(indices)), indices, indptr), shape=(2 * nf, 2 * nf))
    return k_ff, take, fp_rows, fp_take
