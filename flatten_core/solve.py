"""Sparse linear solves of the barycentric system: one factorisation, many right-hand sides.

The paper inverts ``A = I - Lambda`` iteratively (Eqs. 5-7). Multiplying row i by its
weight sum turns it into the interior block of the graph Laplacian, ``L_II U_I = -L_IB U_B``,
which is symmetric positive definite for symmetric weights: a sparse Cholesky (CHOLMOD)
solves it exactly, with SuperLU as the fallback that every scipy install has. The factor
is kept so that later iterative steps (the energy release) reuse it.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from . import errors
from .constants import TOL

__all__ = ["Factorization", "cholmod_available", "solve_dirichlet"]

try:  # CHOLMOD as a self-contained wheel (pip install sksparse-minimal)
    from sksparse_minimal import SparseCholesky as _Cholesky
except ImportError:  # pragma: no cover - depends on the install
    _Cholesky = None


def cholmod_available() -> bool:
    """Whether the CHOLMOD backend can be used in this install."""
    return _Cholesky is not None


class Factorization:
    """A square sparse matrix factorised once; :meth:`solve` takes any ``(n,)`` or ``(n, k)``.

    Parameters
    ----------
    matrix : (n, n) sparse
    symmetric : bool
        The matrix is symmetric positive definite: use Cholesky when available.
    backend : {"auto", "cholmod", "superlu"}
    """

    def __init__(self, matrix: sp.spmatrix, symmetric: bool, backend: str = "auto") -> None:
        self.matrix = sp.csc_matrix(matrix)
        if backend == "auto":
            backend = "cholmod" if symmetric and cholmod_available() else "superlu"
        if backend == "cholmod" and not (symmetric and cholmod_available()):
            raise errors.InvalidOption("The cholmod backend needs a symmetric matrix and "
                                       "the sksparse-minimal package.")
        self.backend = backend
        try:
            if backend == "cholmod":
                self._factor = _Cholesky(self.matrix)
                self._solve = self._factor.solve_A
            else:
                spec = "MMD_AT_PLUS_A" if symmetric else "COLAMD"
                self._factor = spla.splu(self.matrix, permc_spec=spec)
                self._solve = self._factor.solve
        except RuntimeError as exc:
            raise errors.SolverFailed(
                f"The linear system could not be factorised ({exc}); the mesh may have "
                "vertices that no boundary reaches.") from None

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """Solve ``matrix @ x = rhs``; one refinement step if the residual is too large.

        Raises :class:`~flatten_core.errors.SolverFailed` when the relative residual stays
        above ``TOL.residual``.
        """
        b = np.asarray(rhs, dtype=np.float64)
        x = self._solve(b)
        scale = max(float(np.linalg.norm(b)), np.finfo(float).tiny)
        r = b - self.matrix @ x
        if np.linalg.norm(r) / scale > TOL.residual:
            x = x + self._solve(r)
            r = b - self.matrix @ x
        rel = float(np.linalg.norm(r) / scale)
        if not np.isfinite(rel) or rel > TOL.residual:
            raise errors.SolverFailed(
                f"The linear solve did not converge (relative residual {rel:.2e}).",
                residual=rel)
        self.residual = rel
        return x


def solve_dirichlet(lap: sp.spmatrix, fixed: np.ndarray, fixed_values: np.ndarray,
                    symmetric: bool) -> tuple[np.ndarray, Factorization | None]:
    """Solve ``L U = 0`` on the free vertices with ``U[fixed] = fixed_values``.

    Parameters
    ----------
    lap : (N, N) sparse
        Laplacian ``D - W``.
    fixed : (b,) int
        Vertices held in place (the boundary polygon).
    fixed_values : (b, 2) float
        Their planar positions.
    symmetric : bool
        ``lap`` is symmetric (then ``L_II`` is SPD).

    Returns
    -------
    uv : (N, 2) float64
        All positions, fixed ones included.
    factor : Factorization or None
        Of ``L_II``, for reuse; None when no vertex is free.
    """
    lap = sp.csr_matrix(lap)
    n = lap.shape[0]
    is_free = np.ones(n, dtype=bool)
    is_free[fixed] = False
    free = np.flatnonzero(is_free)
    uv = np.zeros((n, 2))
    uv[fixed] = fixed_values
    if len(free) == 0:  # every vertex is on the boundary: nothing to solve
        return uv, None
    l_ii = lap[free][:, free]
    l_ib = lap[free][:, fixed]
    rhs = -(l_ib @ fixed_values)
    factor = Factorization(l_ii, symmetric=symmetric)
    uv[free] = factor.solve(rhs)
    return uv, factor
