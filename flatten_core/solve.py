"""Sparse linear solves of the barycentric system: one factorisation, many right-hand sides.

The paper inverts ``A = I - Lambda`` iteratively (Eqs. 5-7). Multiplying row i by its
weight sum turns it into the interior block of the graph Laplacian, ``L_II U_I = -L_IB U_B``,
which is symmetric positive definite for symmetric weights: a sparse Cholesky (CHOLMOD)
solves it exactly, and SuperLU (which every scipy install has) is the fallback. The factor
is kept so that later iterative steps (the energy release) reuse it.

Backends, and the order ``backend="auto"`` tries them in for a symmetric matrix (the
order is the measured one: ``benchmarks/bench_wheel_solvers.py``, ``benchmarks/
bench_speed.py``; figures in ``docs/performance.md`` and ``docs/cli_speed.md``):

``cvxopt``
    CHOLMOD inside cvxopt's self-contained wheel (``pip install 'flatten-service[fast]'``,
    what ``make install`` gets), ordered by :func:`nested_dissection` when the pipeline
    hands it the vertex positions: the fastest solver that installs from wheels alone,
    first on such an install at every size.
``sksparse``
    CHOLMOD from scikit-sparse 0.4.16 built against the system SuiteSparse
    (``apt-get install libsuitesparse-dev``), ordered by :func:`nested_dissection` too
    (CHOLMOD's own METIS ordering costs more than it saves here).
    First from :data:`SMALL_SYSTEM` unknowns when the system BLAS it loaded is an
    optimised one (OpenBLAS, MKL, BLIS); with Debian's reference BLAS it comes after the
    wheels. Below :data:`SMALL_SYSTEM` the wheels come first whatever the BLAS: with the
    libraries' default threads scikit-sparse's OpenMP and BLAS threads cost more to wake
    than they save.
``sksparse_minimal``
    CHOLMOD from the self-contained ``sksparse-minimal`` wheel: AMD ordering, its own
    reference BLAS; after cvxopt.
``superlu``
    scipy's SuperLU, ``MMD_AT_PLUS_A`` ordering for symmetric matrices, ``COLAMD``
    otherwise; always available; the only choice for a non-symmetric matrix.
``amg``
    pyamg smoothed-aggregation preconditioned CG (symmetric only, explicit choice; it
    needs ``pyamg``). Measured slower than CHOLMOD here, kept for the benchmark and for
    meshes whose factor would not fit in memory.
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import math
import os
import sys
import threading
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from . import errors
from .constants import TOL

__all__ = [
    "BACKENDS",
    "AUTO_ORDER",
    "DirichletSystem",
    "SIMPLICIAL_MAX_UNKNOWNS",
    "SMALL_SYSTEM",
    "Factorization",
    "auto_backend",
    "available_backends",
    "canonical_csc",
    "canonical_csr",
    "cholmod_available",
    "dirichlet_system",
    "nested_dissection",
    "refined_solve",
    "solve_dirichlet",
    "sparse_product",
    "split_free",
    "split_pinned",
    "symmetric_csr",
    "trim_heap",
    "system_blas_optimised",
]

#: Every backend name :class:`Factorization` knows.
BACKENDS: tuple[str, ...] = ("cvxopt", "sksparse_minimal", "sksparse", "superlu", "amg",
                             "cholmod")

#: backend -> the module that provides it. Each is imported the first time its backend
#: is used (a process pays for the one solver it runs); scikit-sparse at once when it is
#: installed, because the auto order depends on the BLAS it loads.
_MODULES = {"cvxopt": "cvxopt.cholmod", "sksparse_minimal": "sksparse_minimal",
            "sksparse": "sksparse.cholmod", "amg": "pyamg"}


def _installed(backend: str) -> bool:
    name = _MODULES[backend].split(".")[0]
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):  # pragma: no cover - a broken install
        return False


def _module(backend: str) -> Any:
    """The module of ``backend`` (see :data:`_MODULES`), imported on first use."""
    return importlib.import_module(_MODULES[backend])


_PRESENT = {b: _installed(b) for b in _MODULES}
if _PRESENT["sksparse"]:
    try:
        _module("sksparse")
    except ImportError:  # pragma: no cover - installed but its system library is gone
        _PRESENT["sksparse"] = False

_FAST_BLAS = ("openblas", "mkl", "blis")


def system_blas_optimised() -> bool:
    """Whether a system (not wheel-bundled) optimised BLAS is loaded in this process.

    scikit-sparse's CHOLMOD uses the system ``libblas.so.3``; Debian points it at the
    reference BLAS unless OpenBLAS (or BLIS, MKL) is installed. Read from the process's
    memory map (Linux); False where that is not available.
    """
    try:
        with open("/proc/self/maps") as fh:
            paths = {ln.split()[-1] for ln in fh if ".so" in ln}
    except OSError:  # pragma: no cover - not Linux
        return False
    system = [p for p in paths if "site-packages" not in p and ".libs/" not in p]
    return any(tag in p.lower() for p in system for tag in _FAST_BLAS)


#: What ``backend="auto"`` tries for a symmetric matrix from :data:`SMALL_SYSTEM`
#: unknowns, first available wins.
AUTO_ORDER: tuple[str, ...] = (
    ("sksparse", "cvxopt", "sksparse_minimal", "superlu")
    if _PRESENT["sksparse"] and system_blas_optimised()
    else ("cvxopt", "sksparse_minimal", "sksparse", "superlu"))

#: The self-contained wheels, in the order ``auto`` takes them below :data:`SMALL_SYSTEM`.
_WHEELS = ("cvxopt", "sksparse_minimal")


def available_backends() -> tuple[str, ...]:
    """Backends usable in this install (``superlu`` always), in :data:`BACKENDS` order."""
    present = {
        **_PRESENT,
        "superlu": True,
        "cholmod": cholmod_available(),
    }
    return tuple(b for b in BACKENDS if present[b])


def cholmod_available() -> bool:
    """Whether some CHOLMOD binding (cvxopt, sksparse-minimal or scikit-sparse) is here."""
    return _PRESENT["cvxopt"] or _PRESENT["sksparse_minimal"] or _PRESENT["sksparse"]


_ND_LEAF = 64  # vertices of a part that is not split further
#: Unknowns from which ``points`` order the factorisation by :func:`nested_dissection`;
#: below, CHOLMOD's own AMD is as fast or faster (measured in the commit that set it).
ND_MIN_UNKNOWNS = 200_000
_ND_MAX_LEVELS = 39  # base-3 keys of 39 digits fit in int64
_BASE3 = np.array([sum(((b >> k) & 1) * 3 ** k for k in range(8)) for b in range(256)],
                  dtype=np.int64)


def _base3(bits: np.ndarray) -> np.ndarray:
    """(k,) int64: the binary digits of ``bits`` (each below 2**40) read in base 3."""
    out = np.zeros(len(bits), dtype=np.int64)
    for k in range(5):
        out += _BASE3[(bits >> (8 * k)) & 255] * 3 ** (8 * k)
    return out


@functools.cache
def _ckdtree() -> type:
    """scipy's ``cKDTree``, without importing the rest of ``scipy.spatial`` when that is
    not imported yet: its ``__init__`` loads the distance metrics, rotations, Voronoi and
    Qhull (scipy.special with them), most of the ordering's time in a fresh process,
    while the compiled ``_ckdtree`` extension needs none of them. The public import
    whenever the extension cannot be loaded on its own, or another thread could be
    importing ``scipy.spatial`` meanwhile."""
    if "scipy.spatial" not in sys.modules and threading.active_count() == 1:
        try:
            return _ckdtree_alone()
        except Exception:  # noqa: BLE001 - any surprise: the public import below
            pass
    from scipy.spatial import cKDTree

    return cKDTree


def _ckdtree_alone() -> type:
    """``cKDTree`` from scipy's ``spatial/_ckdtree`` extension, loaded by its file. It is
    taken out of ``sys.modules`` again, so that a later ``import scipy.spatial`` imports
    it as usual (and binds it to the package)."""
    import importlib.util
    from importlib.machinery import EXTENSION_SUFFIXES

    import scipy

    folder = os.path.join(os.path.dirname(scipy.__file__), "spatial")
    path = next(p for p in (os.path.join(folder, "_ckdtree" + s) for s in EXTENSION_SUFFIXES)
                if os.path.exists(p))
    spec = importlib.util.spec_from_file_location("scipy.spatial._ckdtree", path)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    finally:
        sys.modules.pop(spec.name, None)
    return module.cKDTree


def _kd_parts(points: np.ndarray, leaf: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Recursive bisection of ``points : (n, d)`` by scipy's k-d tree (sliding midpoint).

    Each node splits at the midpoint of its points' bounding box along the longest side,
    until at most ``leaf`` points remain (coincident points stay together).

    Returns
    -------
    order : (n,) int64
        The points grouped by part (every part, at every level, is a contiguous run).
    code : (n,) int64
        By position in ``order``: the sides taken from the root, one bit a level (1 for
        the upper side), left-aligned to ``levels`` bits.
    levels : int
        Depth of the deepest part, at most ``_ND_MAX_LEVELS`` (deeper ones are not split).
    """
    tree = _ckdtree()(points, leafsize=leaf, balanced_tree=False, compact_nodes=True,
                   copy_data=False)
    sizes, paths, depths = [], [], []
    stack = [(tree.tree, 0, 0)]
    while stack:  # one Python step per node: 2 n / leaf of them (33k at 1M points)
        node, path, depth = stack.pop()
        if node.split_dim < 0 or depth == _ND_MAX_LEVELS:  # a part not split further
            sizes.append(node.children)
            paths.append(path)
            depths.append(depth)
        else:  # upper side pushed first: the parts come out in position order
            stack.append((node.greater, 2 * path + 1, depth + 1))
            stack.append((node.lesser, 2 * path, depth + 1))
    depth = np.array(depths, dtype=np.int64)
    levels = int(depth.max())
    code = np.repeat(np.array(paths, dtype=np.int64) << (levels - depth), sizes)
    return tree.indices.astype(np.int64), code, levels


def nested_dissection(points: np.ndarray, matrix: sp.spmatrix,
                      leaf: int = _ND_LEAF) -> np.ndarray:
    """Fill-reducing ordering of a symmetric matrix whose unknowns have positions.

    The points are bisected recursively (:func:`_kd_parts`: midpoint of each part's
    bounding box along its longest side, down to ``leaf`` points); of every matrix edge a
    split cuts, the endpoint on the lower side joins that split's separator, and the order
    is left part, right part, separator, recursively: a factor with fewer entries than
    AMD's on mesh-like systems, for a small part of the factorisation's time (figures in
    docs/methods.md, "Solver").

    Parameters
    ----------
    points : (n, d) float
        Position of each unknown (any unit).
    matrix : (n, n) sparse
        Symmetric pattern (both triangles).
    leaf : int

    Returns
    -------
    perm : (n,) int64
        New order: row ``k`` of the permuted matrix is row ``perm[k]``.
    """
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    order, code_by_position, levels = _kd_parts(pts, leaf)
    code = np.zeros(n, dtype=np.int64)
    code[order] = code_by_position  # by vertex
    # An edge is first cut at the level of its endpoints' first differing bit; a vertex
    # joins the earliest separator it is the lower endpoint of a cut edge for.
    m = sp.csc_matrix(matrix)
    col = np.repeat(np.arange(n), np.diff(m.indptr))
    lower = m.indices > col  # each edge once (the pattern is symmetric)
    i, j = m.indices[lower], col[lower]
    del col, lower
    x = code[i] ^ code[j]
    cut = np.flatnonzero(x)
    i, j = i[cut], j[cut]
    depth = levels - np.frexp(x[cut].astype(np.float64))[1]
    sep = np.full(n, levels, dtype=np.int64)
    np.minimum.at(sep, np.where(code[i] < code[j], i, j), depth)
    # Left part, right part, separator: digits 0, 1, 2 of a base-3 key.
    key = _base3(code)
    s = np.flatnonzero(sep < levels)
    top = sep[s]
    key[s] = (_base3(code[s] >> (levels - top)) * 3 + 2) * 3 ** (levels - 1 - top)
    return order[np.argsort(key[order], kind="stable")]


#: Unknowns below which a factor for many solves (``Factorization(many_solves=True)``) is
#: simplicial: from about this size the supernodal solve is as fast, and the simplicial
#: factorisation costs several times the supernodal one (docs/methods.md, "Solver").
SIMPLICIAL_MAX_UNKNOWNS = 50_000

#: Below this many unknowns ``auto`` takes a self-contained wheel first: scikit-sparse's
#: OpenMP and BLAS threads cost more to wake than they save on small systems (measured
#: by ``benchmarks/bench_speed.py``; docs/methods.md, "Solver").
SMALL_SYSTEM = 50_000


def auto_backend(n: int | None = None, symmetric: bool = True) -> str:
    """The backend ``backend="auto"`` uses here for an ``(n, n)`` matrix."""
    return _resolve("auto", symmetric, n)


#: Backends that factorise a complex matrix (Hermitian for the Cholesky ones).
COMPLEX_BACKENDS = ("cvxopt", "sksparse", "superlu")


def _resolve(backend: str, symmetric: bool, n: int | None = None,
             is_complex: bool = False) -> str:
    if (backend == "auto" and symmetric and n is not None and n < SMALL_SYSTEM
            and _PRESENT[_WHEELS[0]]):  # (the common case, read off at once)
        return _WHEELS[0]
    if is_complex and backend in ("auto", "cholmod"):
        present = available_backends()
        return next(b for b in COMPLEX_BACKENDS if b in present and (symmetric or b == "superlu"))
    if is_complex and backend not in COMPLEX_BACKENDS:
        raise errors.InvalidOption(
            f"The {backend} backend does not factorise complex matrices (use one of "
            f"{', '.join(COMPLEX_BACKENDS)}).", option="backend")
    if backend not in BACKENDS and backend != "auto":
        raise errors.InvalidOption(
            f"backend must be 'auto' or one of {', '.join(map(repr, BACKENDS))}; "
            f"got {backend!r}.", option="backend", allowed=["auto", *BACKENDS])
    if backend == "auto":
        if not symmetric:
            return "superlu"
        present = available_backends()
        if n is not None and n < SMALL_SYSTEM:
            wheel = next((b for b in _WHEELS if b in present), None)
            if wheel is not None:
                return wheel
        return next(b for b in AUTO_ORDER if b in present)
    if backend == "cholmod":  # any CHOLMOD binding, in the auto order
        backend = next((b for b in AUTO_ORDER if b in ("sksparse", "cvxopt", "sksparse_minimal")
                        and b in available_backends()), "cholmod")
    if backend != "superlu" and not symmetric:
        raise errors.InvalidOption(
            f"The {backend} backend needs a symmetric positive definite matrix; use "
            "'superlu' or 'auto' for a non-symmetric one.", option="backend")
    if backend not in available_backends():
        raise errors.InvalidOption(
            f"The {backend} backend is not installed here (available: "
            f"{', '.join(available_backends())}); see the README, section Solver.",
            option="backend")
    return backend


class _AmgSolver:
    """Smoothed-aggregation AMG hierarchy used as a CG preconditioner, one column at a time."""

    def __init__(self, matrix: sp.csr_matrix) -> None:
        self._matrix = matrix
        self._ml = _module("amg").smoothed_aggregation_solver(matrix, symmetry="hermitian")

    def __call__(self, b: np.ndarray) -> np.ndarray:
        cols = b.reshape(len(b), -1)
        # pyamg's tol is relative to |b|. Its warnings (indefinite preconditioner,
        # overflow) are left to the residual check to judge.
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            x = np.stack([self._ml.solve(cols[:, k], tol=TOL.amg_residual, accel="cg",
                                         maxiter=1000) for k in range(cols.shape[1])], axis=1)
        return x.reshape(b.shape)


#: Unknowns from which the C heap's free pages go back to the system before a CHOLMOD
#: factorisation (:func:`trim_heap`).
TRIM_MIN_UNKNOWNS = 500_000


def trim_heap() -> None:
    """Give the C heap's free pages back to the system (glibc's ``malloc_trim``), before
    the largest allocation of a run, the numeric factor. The arrays that validation and
    assembly freed leave holes in the heap between the ones still alive; the factor, a
    block mapped on its own, cannot reuse them, yet they count in the process's resident
    memory at its peak. Nothing happens without glibc."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        ctypes.CDLL(None).malloc_trim(0)
    except (OSError, AttributeError):  # pragma: no cover - not glibc
        pass


def _same_buffer(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether ``a`` and ``b`` are the same memory, dtype and length (a view that scipy's
    constructors take of an index array counts as that array)."""
    return a is b or (a.ctypes.data == b.ctypes.data and a.shape == b.shape
                      and a.dtype == b.dtype)


def _on_buffers(matrix: sp.spmatrix, held: sp.csc_matrix) -> bool:
    """Whether ``matrix`` is a real CSR matrix on ``held``'s very arrays (the CSC
    transpose :func:`_csc` made of it, or of one on those arrays): then ``held`` is
    ``matrix`` as :func:`_csc` would give it, its values the current ones."""
    return (sp.issparse(matrix) and matrix.format == "csr" and matrix.shape == held.shape
            and not np.iscomplexobj(matrix.data)  # (a complex one's CSC is its conjugate)
            and _same_buffer(matrix.data, held.data)
            and _same_buffer(matrix.indices, held.indices)
            and _same_buffer(matrix.indptr, held.indptr))


class _CvxoptCholesky:
    """CHOLMOD through cvxopt, ordered by :func:`nested_dissection` of the unknowns'
    positions when they are given, by CHOLMOD's AMD otherwise.

    CHOLMOD reads the lower triangle only, and that triangle (a cvxopt spmatrix, real or
    complex Hermitian) is all this keeps of the matrix: it serves the factorisation, a
    refactorisation on the same pattern (new values written in place) and the residual's
    product (:meth:`matvec`), so no full copy of the matrix lives beside the factor.
    """

    def __init__(self, matrix: sp.csc_matrix, points: np.ndarray | None,
                 simplicial: bool = False) -> None:
        import cvxopt

        self._cvxopt, self._cholmod = cvxopt, _module("cvxopt")
        self._shape = matrix.shape
        self.is_complex = bool(np.iscomplexobj(matrix.data))
        perm = None
        if points is not None:
            perm = cvxopt.matrix(nested_dissection(points, matrix).astype(np.int64))
        self.lower = self._lower(matrix)
        # supernodal=1 (CHOLMOD_AUTO): CHOLMOD picks a supernodal factor where the flops
        # per nonzero pay for its dense blocks and a simplicial one below (cvxopt's
        # default, 2, always takes the supernodal: half the speed on a 1k-face patch).
        # supernodal=0 (``simplicial``): a factor for many solves; its factorisation is
        # slower but its solve, without a BLAS call per supernode, faster.
        # nmethods=1 with an order: CHOLMOD takes the given order as it is; by default it
        # also runs AMD to compare fills, doubling the analysis for no gain on mesh systems.
        options = self._cholmod.options
        options["supernodal"] = 0 if simplicial else 1
        self._simplicial = simplicial  # (else CHOLMOD's choice: maybe either)
        if perm is not None:
            options["nmethods"] = 1
        try:
            self._factor = (self._cholmod.symbolic(self.lower) if perm is None
                            else self._cholmod.symbolic(self.lower, p=perm))
        finally:
            options.pop("nmethods", None)
            options.pop("supernodal", None)
        if self._shape[0] >= TRIM_MIN_UNKNOWNS:
            trim_heap()
        self._numeric()

    def _numeric(self) -> None:
        """CHOLMOD's numeric factorisation of the kept triangle. A simplicial factor is
        LDL' (cvxopt asks for no LL'), which an indefinite matrix does not stop: its D
        (``sys=6`` solves D x = 1; a supernodal LL' factor's is the identity) must be
        positive, or this raises ArithmeticError as the supernodal factorisation does."""
        self._cholmod.numeric(self.lower, self._factor)
        d = self._cvxopt.matrix(1.0 + 0j if self.is_complex else 1.0, (self._shape[0], 1))
        self._cholmod.solve(self._factor, d, sys=6)
        d = np.asarray(d).reshape(-1).real
        if not np.all((d > 0.0) & (d < np.inf)):  # (NaN fails both)
            raise ArithmeticError("the matrix is not positive definite")
        self._handed_over = False

    @staticmethod
    def _lower_entries(matrix: sp.csc_matrix) -> tuple[np.ndarray, np.ndarray]:
        """Of a CSC matrix with sorted indices: the positions of its lower triangle's
        entries in ``data`` (column-major, as cvxopt stores them) and their columns."""
        cols = np.repeat(np.arange(matrix.shape[1], dtype=np.int64), np.diff(matrix.indptr))
        keep = np.flatnonzero(matrix.indices >= cols)
        return keep, cols[keep]

    def _lower(self, matrix: sp.csc_matrix):
        """The lower triangle as a cvxopt spmatrix (its entries per column kept beside it,
        for :meth:`refactorise`; below :data:`SMALL_SYSTEM` unknowns also its entries'
        positions and ``matrix``'s index arrays, so that a matrix on those very buffers
        (the same pattern, by construction: the callers that refactorise every step build
        each matrix on one pattern's arrays) skips the search)."""
        keep, cols = self._lower_entries(matrix)
        self._per_column = np.bincount(cols, minlength=self._shape[1])
        self._same = None
        if self._shape[0] < SMALL_SYSTEM:
            self._same = (matrix.indptr, matrix.indices, keep)
        dense = self._cvxopt.matrix
        values = dense(matrix.data[keep])
        rows = dense(matrix.indices[keep].astype(np.int64))
        del keep
        return self._cvxopt.spmatrix(values, rows, dense(cols), self._shape)

    def refactorise(self, matrix: sp.csc_matrix) -> None:
        """New values on the kept analysis (CHOLMOD's numeric step): written into the kept
        triangle when ``matrix``'s has its entries per column, else that triangle is built
        anew (a pattern within the analysed one, such as a sum that lost an exact zero)."""
        same = self._same
        if same is not None and _same_buffer(matrix.indptr, same[0]) and _same_buffer(
                matrix.indices, same[1]):
            self.lower.V = self._cvxopt.matrix(matrix.data[same[2]])
            self._numeric()
            return
        keep, cols = self._lower_entries(matrix)
        if len(keep) == len(self.lower) and np.array_equal(
                np.bincount(cols, minlength=self._shape[1]), self._per_column):
            self.lower.V = self._cvxopt.matrix(matrix.data[keep])
            if same is not None:  # the next matrix on these arrays skips the search
                self._same = (matrix.indptr, matrix.indices, keep)
        else:
            del keep, cols
            self.lower = self._lower(matrix)
        self._numeric()

    def lower_positions(self) -> np.ndarray | None:
        """(k,) the positions in ``data`` of the lower triangle's entries, column by column,
        of the matrices this factor refactorises on their very arrays (below
        :data:`SMALL_SYSTEM` unknowns); None above."""
        return None if self._same is None else self._same[2]

    def refactorise_lower(self, values: np.ndarray) -> None:
        """:meth:`refactorise` from the lower triangle's values alone, ``(k,)`` in the
        order of :meth:`lower_positions`."""
        self.lower.V = self._cvxopt.matrix(values)
        self._numeric()

    def matvec(self, x: np.ndarray) -> np.ndarray:
        """``A x`` for ``x : (n,)`` or ``(n, k)``, from the lower triangle: cvxopt's
        symmetric product, or for a Hermitian matrix ``L x + L^H x - diag(A) x``."""
        cx, base = self._cvxopt, self._cvxopt.base
        cols = x.reshape(len(x), -1)
        out = np.zeros(cols.shape, dtype=np.complex128 if self.is_complex else np.float64)
        for k in range(cols.shape[1]):
            xk = cx.matrix(np.ascontiguousarray(cols[:, k], dtype=out.dtype))
            y = cx.matrix(0j if self.is_complex else 0.0, (len(x), 1))
            if self.is_complex:
                base.gemv(self.lower, xk, y)
                base.gemv(self.lower, xk, y, trans="C", beta=1.0 + 0j)
                out[:, k] = np.asarray(y).reshape(-1) - self._diagonal() * cols[:, k]
            else:
                base.symv(self.lower, xk, y)
                out[:, k] = np.asarray(y).reshape(-1)
        return out.reshape(x.shape)

    def _diagonal(self) -> np.ndarray:
        """(n,) the diagonal of the kept triangle (the first entry of each column: the
        rows are sorted and every diagonal entry of a definite matrix is stored)."""
        colptr = np.asarray(self.lower.CCS[0]).reshape(-1)
        return np.asarray(self.lower.V).reshape(-1)[colptr[:-1]]

    def full(self) -> sp.csc_matrix:
        """The whole matrix (both triangles), built from the kept one."""
        colptr, rows, values = (np.asarray(x).reshape(-1) for x in self.lower.CCS)
        low = sp.csc_matrix((values, rows, colptr), shape=self._shape)
        return (low + low.conj().T - sp.diags(low.diagonal())).tocsc()

    def __call__(self, b: np.ndarray) -> np.ndarray:
        if self._handed_over:
            self._numeric()
        x = self._cvxopt.matrix(b.reshape(len(b), -1))
        self._cholmod.solve(self._factor, x)
        return np.asarray(x).reshape(b.shape)  # a view of cvxopt's buffer: no copy

    def in_place(self, columns: int):
        """A right-hand side ``(n, columns)`` (column-major: a view of a cvxopt matrix)
        and a function that solves in it, CHOLMOD writing the solution over it."""
        buffer = self._cvxopt.matrix(0.0, (self._shape[0], columns))
        solve, factor = self._cholmod.solve, self._factor

        def in_buffer() -> None:
            if self._handed_over:
                self._numeric()
            solve(factor, buffer)

        return np.asarray(buffer), in_buffer

    def _chose_simplicial(self) -> bool:
        """Whether CHOLMOD made this numeric factor simplicial by its own choice (cvxopt's
        ``diag`` takes a supernodal factor only)."""
        try:
            self._cholmod.diag(self._factor)
        except ValueError:
            return True
        return False

    def simplicial_arrays(self, chosen: bool = False) -> tuple[np.ndarray, ...] | None:
        """``(lp, li, lx, perm)``: a simplicial factor's ``L`` (packed CSC, uint32 column
        starts and rows, each column led by its diagonal, which holds ``D``) and the
        permutation ``perm`` (uint32, ``P b = b[perm]``), for
        :func:`.release.kernels.ldl_solve` (whose indices are unsigned: numba tests a
        signed index for a negative one at each use; and 32-bit: the solve streams its
        rows, and a factor below :data:`SIMPLICIAL_MAX_UNKNOWNS` unknowns has fewer than
        ``2**32`` entries);
        None for a complex factor or one not made simplicial (``simplicial=False``: then
        CHOLMOD's choice, supernodal from a few thousand unknowns; ``chosen``: the arrays
        also when that choice was a simplicial factor). CHOLMOD hands its arrays over and
        leaves the factor symbolic: the numeric factorisation runs again before this
        object's next solve, if one comes."""
        if self.is_complex or not (self._simplicial or chosen):
            return None
        if self._handed_over:  # (handed over before: its values again first)
            self._numeric()
        if not self._simplicial and not self._chose_simplicial():
            return None
        n = self._shape[0]
        perm = self._cvxopt.matrix(np.arange(n, dtype=np.float64))
        self._cholmod.solve(self._factor, perm, sys=7)  # x = P b of b = 0, 1, ...
        perm = np.asarray(perm).reshape(-1).astype(np.uint32)
        lp, li, lx = (np.asarray(x).reshape(-1) for x in
                      self._cholmod.getfactor(self._factor).CCS)
        self._handed_over = True
        return (lp.astype(np.uint32), li.astype(np.uint32), np.array(lx, dtype=np.float64),
                perm)


class Factorization:
    """A square sparse matrix factorised once; :meth:`solve` takes any ``(n,)`` or ``(n, k)``.

    Setup (ordering, factorisation) happens here, once; :meth:`solve` is cheap and may be
    called every iteration of a later step with new right-hand sides.

    Parameters
    ----------
    matrix : (n, n) sparse, real or complex
        For ``symmetric=True`` the full symmetric (complex: Hermitian) matrix, both
        triangles.
    symmetric : bool
        The matrix is symmetric (Hermitian) positive definite: use Cholesky when
        available. A complex one needs ``cvxopt``, ``sksparse`` or ``superlu`` (``auto``
        picks the first installed).
    backend : {"auto", "cvxopt", "sksparse_minimal", "sksparse", "superlu", "amg", "cholmod"}
        ``auto``: for a symmetric matrix the first installed wheel (``cvxopt``,
        ``sksparse_minimal``) below :data:`SMALL_SYSTEM` unknowns, else the first
        available of :data:`AUTO_ORDER`; ``superlu`` (COLAMD) otherwise. ``cholmod``:
        whichever CHOLMOD binding is installed. The one chosen is in :attr:`backend`.
    points : (n, d) float, optional
        Positions of the unknowns (mesh vertices): from :data:`ND_MIN_UNKNOWNS` unknowns
        the ``cvxopt`` and ``sksparse`` backends order the matrix by
        :func:`nested_dissection` of them; smaller systems and the other backends ignore
        them.
    many_solves : bool
        The factor serves many solves (an iteration's preconditioner or global step):
        below :data:`SIMPLICIAL_MAX_UNKNOWNS` unknowns the ``cvxopt`` backend then makes a
        simplicial factor, dearer to compute once, cheaper to solve with every time
        (docs/methods.md, "Solver"); the other backends ignore it.

    Attributes
    ----------
    backend : str
        The backend actually used (never ``auto`` or ``cholmod``).
    matrix : (n, n) csc_matrix
        The matrix factorised; the ``cvxopt`` backend keeps only its lower triangle (all
        CHOLMOD reads) from :data:`SMALL_SYSTEM` unknowns and then builds this on demand
        (below, scipy's product for the residual is the faster one, its memory nothing).
    residual : float
        Relative residual of the last :meth:`solve` (NaN before the first).

    Raises
    ------
    InvalidOption
        Unknown or uninstalled backend, or a Cholesky backend for a non-symmetric matrix.
    SolverFailed
        The matrix could not be factorised (singular or not positive definite).
    """

    def __init__(self, matrix: sp.spmatrix, symmetric: bool, backend: str = "auto",
                 points: np.ndarray | None = None, many_solves: bool = False) -> None:
        self._matrix = _csc(matrix, symmetric)
        self.is_complex = bool(np.iscomplexobj(self._matrix.data))
        self.backend = _resolve(backend, symmetric, self._matrix.shape[0], self.is_complex)
        self.residual = float("nan")
        if self._matrix.shape[0] < ND_MIN_UNKNOWNS:
            points = None
        if self._matrix.shape[0] == 0:  # nothing to factorise (CHOLMOD crashes on 0 x 0)
            self._factor = None
            self._solve = np.zeros_like
            return
        try:
            if self.backend == "sksparse_minimal":
                # Its own copy of the arrays, alive as long as the factor: handing it arrays
                # shared with a caller's temporary matrix corrupted the heap once the factor
                # was freed (reproduced on Surf1's symmetric Dirichlet proxy, MALLOC_CHECK_=3).
                self._owned = sp.csc_matrix((self._matrix.data.copy(),
                                             self._matrix.indices.copy(),
                                             self._matrix.indptr.copy()),
                                            shape=self._matrix.shape)
                self._factor = _module("sksparse_minimal").SparseCholesky(self._owned)
                self._solve = self._factor.solve_A
            elif self.backend == "cvxopt":
                self._factor = _CvxoptCholesky(
                    self._matrix, points,
                    simplicial=many_solves and self._matrix.shape[0] < SIMPLICIAL_MAX_UNKNOWNS)
                self._solve = self._factor
                if self._matrix.shape[0] >= SMALL_SYSTEM:
                    self._matrix = None  # the factor keeps the lower triangle
            elif self.backend == "sksparse" and points is not None:
                perm = nested_dissection(points, self._matrix)
                factor = _module("sksparse").cholesky(self._matrix[perm][:, perm],
                                                    ordering_method="natural")
                self._factor = factor
                # (no reference to self: the factor goes as soon as the caller drops it)
                self._solve = lambda b: _unpermute(factor.solve_A(b[perm]), perm)
            elif self.backend == "sksparse":
                self._factor = _module("sksparse").cholesky(self._matrix)
                self._solve = self._factor.solve_A
            elif self.backend == "amg":
                self._factor = _AmgSolver(self._matrix.tocsr())
                self._solve = self._factor
            else:
                spec = "MMD_AT_PLUS_A" if symmetric else "COLAMD"
                from scipy.sparse.linalg import splu

                self._factor = splu(self._matrix, permc_spec=spec)
                self._solve = self._factor.solve
        except (RuntimeError, ValueError, ArithmeticError) as exc:
            raise errors.SolverFailed(
                f"The linear system could not be factorised ({exc}); the mesh may have "
                "vertices that no boundary reaches.") from None
        except Exception as exc:  # CholmodNotPositiveDefiniteError and kin
            if type(exc).__module__.startswith(("sksparse", "pyamg")):
                raise errors.SolverFailed(
                    f"The linear system could not be factorised ({exc}).") from None
            raise

    @property
    def matrix(self) -> sp.csc_matrix:
        """The matrix factorised (see the class's attributes)."""
        if self._matrix is None and self.backend == "cvxopt":
            return self._factor.full()
        return self._matrix

    def matvec(self, x: np.ndarray) -> np.ndarray:
        """``matrix @ x`` for ``x : (n,)`` or ``(n, k)`` (the cvxopt backend's from its
        lower triangle)."""
        if self._matrix is None and self.backend == "cvxopt":
            return self._factor.matvec(x)
        return sparse_product(self._matrix, x)

    def same_pattern(self, matrix: sp.spmatrix) -> bool:
        """Whether ``matrix`` (symmetric, both triangles) has this factor's pattern, to
        the stored entry, and :meth:`refactorise` keeps its analysis for it (a ``cvxopt``
        factor that still holds its matrix: below :data:`SMALL_SYSTEM` unknowns). A
        factorisation on the same pattern has the same analysis (the ordering reads the
        pattern only), so refactorising it gives the bits a new factor would."""
        if self.backend != "cvxopt" or self._factor is None or self._matrix is None:
            return False
        mine = self._matrix
        # (a real CSR matrix with sorted indices is its CSC transpose: its arrays as they are)
        other = (matrix if sp.issparse(matrix) and matrix.format == "csr"
                 and matrix.has_sorted_indices else _csc(matrix, True))
        return (mine.shape == other.shape and not np.iscomplexobj(other.data)
                and not self.is_complex and np.array_equal(mine.indptr, other.indptr)
                and np.array_equal(mine.indices, other.indices))

    def refactorise(self, matrix: sp.spmatrix) -> None:
        """Factorise, in place of the current factor, ``matrix`` of the same pattern.

        scikit-sparse and cvxopt keep this factor's symbolic analysis (ordering,
        elimination tree) and redo only the numeric factorisation; the other backends
        start afresh. For the symmetric Dirichlet release, whose matrix changes values but
        not pattern every iteration.

        Parameters
        ----------
        matrix : (n, n) sparse
            Symmetric positive definite, both triangles, the same pattern as
            :attr:`matrix`.

        Raises
        ------
        SolverFailed
            When it is not positive definite (the factor is then unusable).
        """
        if self.backend == "cvxopt" and self._factor is not None:
            self.residual = float("nan")
            held = self._matrix
            # a CSR matrix on the very buffers of the one held (its values rewritten in
            # place, as the stretch re-solves and the patch's candidates do) is that one
            m = held if held is not None and _on_buffers(matrix, held) else _csc(matrix, True)
            if self._matrix is not None:
                self._matrix = m
            try:
                self._factor.refactorise(m)
            except ArithmeticError as exc:
                raise errors.SolverFailed(
                    f"The linear system could not be factorised ({exc}).") from None
            return
        if self.backend != "sksparse" or self._factor is None:
            fresh = Factorization(matrix, symmetric=True, backend=self.backend)
            self.__dict__.update(fresh.__dict__)
            return
        self._matrix = sp.csc_matrix(matrix)
        self.residual = float("nan")
        try:
            self._factor.cholesky_inplace(self._matrix)
        except Exception as exc:  # CholmodNotPositiveDefiniteError and kin
            if type(exc).__module__.startswith("sksparse"):
                raise errors.SolverFailed(
                    f"The linear system could not be factorised ({exc}).") from None
            raise

    def lower_positions(self) -> np.ndarray | None:
        """For a ``cvxopt`` factor below :data:`SMALL_SYSTEM` unknowns: the positions in
        :attr:`matrix`'s ``data`` of its lower triangle's entries, column by column (what
        CHOLMOD reads, and :meth:`refactorise_lower` takes); None otherwise."""
        if self.backend != "cvxopt" or self._factor is None or self._matrix is None:
            return None
        return self._factor.lower_positions()

    def refactorise_lower(self, values: np.ndarray) -> None:
        """:meth:`refactorise` on this pattern from the lower triangle's values alone
        (``(k,)`` float64, in the order of :meth:`lower_positions`): CHOLMOD's numeric
        step without a scipy matrix. :attr:`matrix` is not updated, so the caller checks
        its solutions itself (``solve(..., check=False)``) until the next
        :meth:`refactorise`.

        Raises
        ------
        SolverFailed
            When the matrix is not positive definite (the factor is then unusable).
        """
        self.residual = float("nan")
        try:
            self._factor.refactorise_lower(values)
        except ArithmeticError as exc:
            raise errors.SolverFailed(
                f"The linear system could not be factorised ({exc}).") from None

    def solve(self, rhs: np.ndarray, check: bool = True) -> np.ndarray:
        """Solve ``matrix @ x = rhs``; one refinement step if the residual is too large.

        Parameters
        ----------
        rhs : (n,) or (n, k) float (complex for a complex matrix)
        check : bool
            Check the residual (refine, raise); False for a use that needs no exact
            solution (a preconditioner), which then skips the product and the norms.

        Returns
        -------
        x : same shape as ``rhs``, float64 (complex128 for a complex matrix)

        Raises :class:`~flatten_core.errors.SolverFailed` when the relative residual
        ``|b - A x| / |b|`` stays above ``TOL.residual``.
        """
        b = np.ascontiguousarray(rhs, dtype=np.complex128 if self.is_complex else np.float64)
        if not check:
            return self._solve(b)
        x, rel = refined_solve(self._solve, self._residual, b)
        if not np.isfinite(rel) or rel > TOL.residual:
            raise errors.SolverFailed(
                f"The linear solve did not converge (relative residual {rel:.2e}).",
                residual=rel)
        self.residual = rel
        return x


    def in_place(self, columns: int):
        """``(rhs, solve)``: a right-hand side ``(n, columns)`` float64 array and a function
        that overwrites it with ``matrix^-1 rhs`` (no residual check, as ``solve(...,
        check=False)``). For a preconditioner applied every iteration of a small system:
        the cvxopt backend then solves in the buffer itself, with none of :meth:`solve`'s
        conversions and copies. Real matrices only."""
        if self.backend == "cvxopt" and self._factor is not None and not self.is_complex:
            return self._factor.in_place(columns)
        rhs = np.zeros((self._matrix.shape[0], columns))

        def solve() -> None:
            rhs[...] = self._solve(rhs)

        return rhs, solve

    def simplicial_factor(self, chosen: bool = False) -> tuple[np.ndarray, ...] | None:
        """The factor as arrays for a compiled solve, ``(lp, li, lx, perm)`` (see
        :meth:`_CvxoptCholesky.simplicial_arrays`); None where there is none such (another
        backend, a supernodal or complex factor). ``chosen``: also a factor not asked to be
        simplicial (``many_solves=False``) that CHOLMOD made so, as it does on small
        systems."""
        if self.backend != "cvxopt" or self._factor is None:
            return None
        return self._factor.simplicial_arrays(chosen)

    def _residual(self, b: np.ndarray, x: np.ndarray) -> np.ndarray:
        """``b - A x``, in the product's own buffer (one temporary fewer beside the
        factor)."""
        r = self.matvec(x)
        return np.subtract(b, r, out=r)


def _canonical(cls: type, data: np.ndarray, indices: np.ndarray, indptr: np.ndarray,
               shape: tuple[int, int]) -> sp.spmatrix:
    """A ``cls`` (scipy's CSR or CSC matrix class) on these very arrays, built without
    scipy's checks when they are what its constructor would keep as they are: 1-D
    int32 indices and pointers, ``len(indptr)`` one past the compressed axis,
    ``indptr[-1]`` the entries; otherwise by scipy's constructor (which then converts
    or raises). scipy's checks of a small patch's matrix cost more than its use."""
    if (indices.dtype == np.int32 and indptr.dtype == np.int32 and data.ndim == 1
            and indices.ndim == 1 and indptr.ndim == 1
            and len(indptr) == shape[cls is sp.csc_matrix] + 1
            and len(data) == len(indices) == indptr[-1] and max(shape) < 2**31 - 1):
        m = cls.__new__(cls)
        m._shape, m.maxprint = (int(shape[0]), int(shape[1])), _MAXPRINT
        m.data, m.indices, m.indptr = data, indices, indptr
        return m
    return cls((data, indices, indptr), shape=shape)


#: scipy's default ``maxprint`` (what its constructor sets).
_MAXPRINT = sp.csr_matrix((1, 1)).maxprint


def canonical_csr(data: np.ndarray, indices: np.ndarray, indptr: np.ndarray,
                  shape: tuple[int, int]) -> sp.csr_matrix:
    """``sp.csr_matrix((data, indices, indptr), shape=shape)`` for arrays that make a
    valid CSR matrix (indices in range, pointers non-decreasing from 0), the same matrix
    on the same arrays, without the constructor's checks where it would keep them as
    they are (int32 indices); see :func:`_canonical`."""
    return _canonical(sp.csr_matrix, data, indices, indptr, shape)


def canonical_csc(data: np.ndarray, indices: np.ndarray, indptr: np.ndarray,
                  shape: tuple[int, int]) -> sp.csc_matrix:
    """:func:`canonical_csr`'s CSC sibling (``indptr`` over the columns)."""
    return _canonical(sp.csc_matrix, data, indices, indptr, shape)


def sparse_product(matrix: sp.spmatrix, x: np.ndarray) -> np.ndarray:
    """``matrix @ x`` for ``x : (n,)`` or ``(n, k)``: scipy's own product kernel
    (``csr_matvec(s)``, ``csc_matvec(s)``: the same numbers) called at once for a
    CSR or CSC matrix and a C-contiguous float64 or complex128 ``x`` of its dtype, without
    scipy's dispatch; scipy's ``@`` otherwise."""
    fmt = matrix.format if sp.issparse(matrix) else None
    if (fmt in ("csr", "csc") and x.__class__ is np.ndarray and x.dtype == matrix.data.dtype
            and x.dtype in (np.float64, np.complex128) and x.flags.c_contiguous
            and x.ndim in (1, 2) and x.shape[0] == matrix.shape[1]):
        from scipy.sparse import _sparsetools

        rows, cols = matrix.shape
        if x.ndim == 1 or x.shape[1] == 1:
            out = np.zeros(rows, dtype=x.dtype)
            getattr(_sparsetools, fmt + "_matvec")(rows, cols, matrix.indptr, matrix.indices,
                                                   matrix.data, x.reshape(-1), out)
            return out if x.ndim == 1 else out.reshape(rows, 1)
        out = np.zeros((rows, x.shape[1]), dtype=x.dtype)
        getattr(_sparsetools, fmt + "_matvecs")(rows, cols, x.shape[1], matrix.indptr,
                                                matrix.indices, matrix.data, x.reshape(-1),
                                                out.reshape(-1))
        return out
    return matrix @ x


def symmetric_csr(i: np.ndarray, j: np.ndarray, w: np.ndarray,
                   diag: np.ndarray) -> sp.csr_matrix:
    """The (n, n) CSR matrix ``sum_k w_k (E_ij + E_ji) + diag(diag)`` (``i != j``, (k,) int32;
    n = len(diag)), duplicates summed, sorted, exact zeros kept.

    Built as the strict upper triangle (half the entries to sort) merged row by row with its
    transpose and the diagonal; scipy's ``U + U.T`` would drop exact zeros, and a different
    pattern can change CHOLMOD's ordering (AMD, or METIS at 5 s more on the 1M height field).
    """
    from ._assembly import symmetric_csr_arrays

    n = len(diag)
    data, indices, indptr = symmetric_csr_arrays(
        np.ascontiguousarray(i), np.ascontiguousarray(j),
        np.ascontiguousarray(w, dtype=np.float64), np.ascontiguousarray(diag, dtype=np.float64))
    return canonical_csr(data, indices, indptr, (n, n))


def _csc(matrix: sp.spmatrix, symmetric: bool) -> sp.csc_matrix:
    """``matrix`` as CSC with sorted indices; a real symmetric CSR matrix is its own CSC
    transpose, so its arrays are reused as they are (no copy)."""
    if (symmetric and sp.issparse(matrix) and matrix.format == "csr"
            and not np.iscomplexobj(matrix.data)):
        m = matrix if matrix.has_sorted_indices else matrix.sorted_indices()
        return canonical_csc(m.data, m.indices, m.indptr, m.shape)
    if (sp.issparse(matrix) and matrix.format == "csr" and matrix.indices.dtype == np.int32
            and matrix.indptr.dtype == np.int32 and max(matrix.shape) < 2**31 - 1
            and matrix.data.dtype in (np.float64, np.complex128)):
        # scipy's tocsc (its transpose kernel: sorted columns), without its checks
        from scipy.sparse._sparsetools import csr_tocsc

        rows, cols = matrix.shape
        indptr = np.zeros(cols + 1, dtype=np.int32)
        indices = np.zeros(matrix.nnz, dtype=np.int32)
        data = np.zeros(matrix.nnz, dtype=matrix.data.dtype)
        csr_tocsc(rows, cols, matrix.indptr, matrix.indices, matrix.data, indptr, indices,
                  data)
        m = canonical_csc(data, indices, indptr, matrix.shape)
        m.has_sorted_indices = True
        return m
    m = sp.csc_matrix(matrix)
    return m if m.has_sorted_indices else m.sorted_indices()


def _unpermute(y: np.ndarray, perm: np.ndarray) -> np.ndarray:
    """``x`` with ``x[perm] = y``: a solution of the permuted system in the original order."""
    x = np.zeros_like(y)
    x[perm] = y
    return x


@dataclass(frozen=True)
class DirichletSystem:
    """``L_II U_I = rhs``: the free rows and columns of a Laplacian, with the fixed
    vertices' values moved to the right-hand side (:func:`dirichlet_system`). It holds
    no reference to the Laplacian it was cut from, which can go before the factorisation
    allocates.

    Attributes
    ----------
    n : int
        Vertices, fixed ones included.
    fixed : (b,) int64
    fixed_values : (b, 2) float64
    free : (n - b,) int64 or slice
        The free vertices (an empty slice when there is none).
    l_ii : (n - b, n - b) csr_matrix or None
        None when no vertex is free.
    rhs : (n - b, 2) float64 or None
    """

    n: int
    fixed: np.ndarray
    fixed_values: np.ndarray
    free: slice | np.ndarray
    l_ii: sp.csr_matrix | None
    rhs: np.ndarray | None

    def solve(self, symmetric: bool, backend: str = "auto",
              points: np.ndarray | None = None,
              ) -> tuple[np.ndarray, Factorization | None]:
        """Factorise ``L_II`` and solve; parameters and returns as :func:`solve_dirichlet`'s."""
        if self.l_ii is None:  # every vertex is on the boundary: nothing to solve
            uv = np.zeros((self.n, 2))
            uv[self.fixed] = self.fixed_values
            return uv, None
        points = None if points is None else points[self.free]
        factor = Factorization(self.l_ii, symmetric=symmetric, backend=backend,
                               points=points)
        uv = np.zeros((self.n, 2))
        uv[self.fixed] = self.fixed_values
        uv[self.free] = factor.solve(self.rhs)
        return uv, factor


def dirichlet_system(lap: sp.spmatrix, fixed: np.ndarray,
                     fixed_values: np.ndarray) -> DirichletSystem:
    """The system of ``L U = 0`` on the free vertices with ``U[fixed] = fixed_values``.

    Parameters
    ----------
    lap : (N, N) sparse
        Laplacian ``D - W``.
    fixed : (b,) int
        Vertices held in place (the boundary polygon).
    fixed_values : (b, 2) float
        Their planar positions.
    """
    lap = lap if sp.isspmatrix_csr(lap) else sp.csr_matrix(lap)
    n = lap.shape[0]
    fixed = np.asarray(fixed, dtype=np.int64)
    fixed_values = np.asarray(fixed_values, dtype=np.float64)
    is_free = np.ones(n, dtype=bool)
    is_free[fixed] = False
    n_free = n - int(np.count_nonzero(~is_free))
    if n_free == 0:
        return DirichletSystem(n, fixed, fixed_values, slice(0, 0), None, None)
    # (fixed vertices that are the last ones give the blocks scipy's slices would, to the
    # bit, in this one pass)
    l_ii, l_ib = split_free(lap, fixed)
    return DirichletSystem(n, fixed, fixed_values, np.flatnonzero(is_free), l_ii,
                           -sparse_product(l_ib, fixed_values))


def refined_solve(solve: Callable[[np.ndarray], np.ndarray],
                  residual: Callable[[np.ndarray, np.ndarray], np.ndarray],
                  b: np.ndarray) -> tuple[np.ndarray, float]:
    """``(x, rel)``: ``x = solve(b)`` and, where its relative residual ``|residual(b, x)| /
    |b|`` (``residual``: ``b - A x``) is above ``TOL.residual``, one refinement step ``x +
    solve(r)``; ``rel`` the final relative residual (not finite, or still above the
    tolerance: the solve failed). :meth:`Factorization.solve`'s check, for a caller that
    solves with its own factor."""
    x = solve(b)
    scale = max(_norm(b), _TINY)
    r = residual(b, x)
    rel = _norm(r) / scale
    if rel > TOL.residual:
        x = x + solve(r)
        r = residual(b, x)
        rel = _norm(r) / scale
    return x, rel


_TINY = float(np.finfo(float).tiny)


def _norm(x: np.ndarray) -> float:
    """``float(np.linalg.norm(x))`` (the 2-norm of all entries, to the bit: numpy's own
    steps, the entries' dot product and its square root), without its dispatch."""
    x = x.ravel(order="K")
    if np.iscomplexobj(x):
        return math.sqrt(x.real.dot(x.real) + x.imag.dot(x.imag))
    return math.sqrt(x.dot(x))


def _split_arrays(matrix: sp.spmatrix, fixed: np.ndarray) -> tuple[np.ndarray, ...]:
    """:func:`split_free`'s blocks as arrays, ``(ii_data, ii_cols, ii_ptr, ib_data,
    ib_cols, ib_ptr)`` (int32 indices below 2^31 - 1 rows)."""
    from ._assembly import split_free_arrays

    if not sp.isspmatrix_csr(matrix):  # (a CSR matrix as it is: no new object)
        matrix = sp.csr_matrix(matrix)
    if not matrix.has_sorted_indices:
        matrix = matrix.sorted_indices()
    n = matrix.shape[0]
    fixed = np.asarray(fixed, dtype=np.int64)
    is_free = np.ones(n, dtype=bool)
    is_free[fixed] = False
    index = np.int32 if n < 2**31 - 1 else np.int64
    slot = np.cumsum(is_free) - 1  # each free id's place among them
    place = np.full(n, -1, dtype=np.int64)
    place[fixed] = np.arange(len(fixed))
    # one compiled pass over the entries (a dozen masks and gathers cost more on a small
    # patch); (l_ib's columns follow ``fixed``'s order: not necessarily sorted in a row)
    ii_data, ii_cols, ii_ptr, ib_data, ib_cols, ib_ptr = split_free_arrays(
        matrix.indptr, matrix.indices, matrix.data, is_free, slot, place)
    return (ii_data, ii_cols.astype(index), ii_ptr.astype(index), ib_data,
            ib_cols.astype(index), ib_ptr.astype(index))


def split_free(matrix: sp.csr_matrix, fixed: np.ndarray,
               ) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """Of an (n, n) sparse matrix: the (f, f) block of the rows and
    columns not in ``fixed`` ((b,) distinct ids; f = n - b, in order; sorted) and the (f, b)
    block of those rows and the ``fixed`` columns (in ``fixed``'s order), zeros kept;
    in one pass over the entries (scipy's fancy indexing costs more than the
    factorisation of a small patch's system)."""
    ii_data, ii_cols, ii_ptr, ib_data, ib_cols, ib_ptr = _split_arrays(matrix, fixed)
    f, b = len(ii_ptr) - 1, len(np.atleast_1d(fixed))
    return (canonical_csr(ii_data, ii_cols, ii_ptr, (f, f)),
            canonical_csr(ib_data, ib_cols, ib_ptr, (f, b)))


def split_pinned(matrix: sp.csr_matrix, pin: int) -> tuple[sp.csr_matrix, np.ndarray]:
    """:func:`split_free` with one fixed id ``pin``, its (f, 1) block as the dense (f,)
    column it is (the same numbers: each row holds the pin's entry at most once), with
    no sparse matrix built for it."""
    ii_data, ii_cols, ii_ptr, ib_data, _, ib_ptr = _split_arrays(matrix, np.array([pin]))
    f = len(ii_ptr) - 1
    column = np.zeros(f)
    column[np.repeat(np.arange(f), np.diff(ib_ptr))] = ib_data
    return canonical_csr(ii_data, ii_cols, ii_ptr, (f, f)), column


def solve_dirichlet(lap: sp.spmatrix, fixed: np.ndarray, fixed_values: np.ndarray,
                    symmetric: bool, backend: str = "auto",
                    points: np.ndarray | None = None,
                    ) -> tuple[np.ndarray, Factorization | None]:
    """Solve ``L U = 0`` on the free vertices with ``U[fixed] = fixed_values``
    (:func:`dirichlet_system`, then :meth:`DirichletSystem.solve`; a caller that can let
    go of ``lap`` before the factorisation calls those two itself).

    Parameters
    ----------
    lap, fixed, fixed_values
        As :func:`dirichlet_system`'s.
    symmetric : bool
        ``lap`` is symmetric (then ``L_II`` is SPD).
    backend : str
        See :class:`Factorization`.
    points : (N, d) float, optional
        Vertex positions, for the ordering (see :class:`Factorization`).

    Returns
    -------
    uv : (N, 2) float64
        All positions, fixed ones included.
    factor : Factorization or None
        Of ``L_II`` (its matrix and residual); None when no vertex is free.
    """
    return dirichlet_system(lap, fixed, fixed_values).solve(symmetric, backend, points)
