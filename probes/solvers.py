"""Sparse solvers for the pinned stiffness matrices of contact networks.

* :func:`grain_of_free_dofs` and :func:`rigid_body_modes`: the near-nullspace of K restricted
  to the free DOFs, per grain aggregate: 3 translations (u~ = e_a, theta = 0) and 3 rotations
  (u~ = w x (x_i - x_root), theta = w, with minimum-image positions relative to the aggregate
  root). A rigid rotation of a cluster changes the relative displacement at a contact by
  h (w x n) only ([Roux-lectures-1] / lever arms R - h/2 of openmm_gran.contact.numpy_law: exactly
  0), hence these are the low-energy modes smoothed aggregation must reproduce.
* :class:`AmgPreconditioner`: smoothed aggregation (pyamg) with the first level aggregated
  grain by grain (all DOFs of a grain in the same aggregate, aggregates from the contact
  graph), the rigid-body modes as candidates B, local (Gershgorin) weighting of the Jacobi
  prolongation smoother (no eigenvalue iterations in the setup), and a V-cycle applied to
  all right-hand sides at once with Chebyshev polynomial smoothing (symmetric, so the cycle
  is a symmetric positive definite preconditioner) and an exact sparse LU on the coarsest
  level. With the DOFs numbered grain by grain (``dof_block``) the first level is formed on
  b x b blocks (:func:`padded_bsr`, :func:`_first_level`: pyamg's prolongator and Galerkin
  product, the same to rounding, at half the set-up time at N = 1e5), and each level's
  restriction is stored as a CSR matrix of its own (a product with a transpose is a
  scatter).
* :func:`block_pcg`: independent preconditioned conjugate gradients for several right-hand
  sides, vectorised (one sparse matrix times a dense block per iteration); convergence is
  checked per column on the true residual and reported, never assumed.
* :func:`solve_spd`: direct (:class:`SpdFactor` for symmetric positive definite matrices;
  scipy splu with COLAMD and partial pivoting otherwise; ``method`` "direct", the backend
  under ``factorization``) for small systems, AMG-PCG otherwise.
* :class:`SpdFactor`: the direct factorisation of a sparse symmetric positive definite
  matrix used by every direct solve of the probes (the moduli's direct path, the modes, the
  stress probes' bordered system): a supernodal Cholesky with a nested-dissection (METIS)
  ordering, Intel MKL PARDISO through the optional package pypardiso (``pip install
  openmm-gran[fast]``; x86-64 wheels from PyPI, no system library), else scipy's SuperLU in
  symmetric mode (:func:`splu_symmetric`, minimum degree, the fallback); an indefinite
  matrix, which PARDISO's Cholesky refuses, also goes to SuperLU. ``PROBES_FACTOR=scipy``
  in the environment forces the fallback. Both give the same solutions to round-off
  (tests).
* :func:`fast_matmul`: the products of a CSR matrix with (n, k) blocks (the multigrid
  cycle's smoothing, prolongation and restriction, the block CG's A P) by MKL's sparse BLAS
  (``mkl_sparse_?_mm``, from the same mkl_rt library as PARDISO) where it is found, scipy's
  otherwise (in double precision equal to scipy's to the last bit on the development
  machine, the moduli of the benchmark unchanged), on one core 1.9x (double) and 4.6x (single
  precision) faster than scipy for 6 columns (N = 32,000 stiffness, 7.7 M entries).
  The library is found from the ``mkl`` package's file list (``_mkl_rt_path``): importing
  pypardiso would search sys.prefix recursively for it, 0.5-3 s per process.
* :class:`BorderedLU`: direct solves of a sparse symmetric matrix bordered by a few dense
  rows and columns (the strain DOFs of a stress-controlled stiffness): the sparse LU of the
  interior (as solve_spd) and the dense Schur complement of the border, without the fill
  the dense border causes in an LU of the whole matrix.

Precision: the outer conjugate gradients, their residuals and the reported (true) residual
are in double precision. The multigrid cycle used as a preconditioner may run in single
precision (``AmgPreconditioner(..., dtype=np.float32)``, used by the moduli): it halves the
memory traffic of the smoothing sweeps, which dominate the solve, and only the quality of
the preconditioner depends on it, not the accuracy of the solution (the CG uses the
flexible Polak-Ribiere beta, which tolerates the slightly non-symmetric rounding of a single
precision cycle; in exact arithmetic it equals the usual Fletcher-Reeves beta).
"""

from __future__ import annotations

import ctypes
import os
import time
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Callable

    from numpy.typing import DTypeLike
    from scipy.sparse.linalg import SuperLU

    from probes.network import DofLayout, Pinning, ProbeNetwork


class SolveError(RuntimeError):
    pass


def grain_of_free_dofs(P: sp.spmatrix, layout: DofLayout) -> np.ndarray:
    """Grain index of every column of the pinning basis P (each column lives on one grain;
    strain columns get -1)."""
    Pc = sp.csc_matrix(P)
    first = Pc.indices[Pc.indptr[:-1]]
    g = np.where(
        first < layout.rot0, first // layout.n_trans, (first - layout.rot0) // layout.n_rot
    )
    if layout.strain:
        g = np.where(first >= layout.strain0, -1, g)
    return g


def grain_major_columns(P: sp.spmatrix, layout: DofLayout, cols: np.ndarray) -> np.ndarray:
    """The columns ``cols`` of the pinning basis P reordered grain by grain (stable: within a
    grain its translations, then its rotations, as in ``cols``). A stiffness whose rows and
    columns follow this order has each grain's DOFs next to each other: its products with
    (n, k) blocks read the rows of the block grain by grain instead of from two distant
    halves (translations, rotations), 1.5-2x faster at N = 1e5 (issue 23); the solutions
    are the same up to the order of the sums."""
    cols = np.asarray(cols)
    g = grain_of_free_dofs(sp.csc_matrix(P)[:, cols], layout)
    return cols[np.argsort(g, kind="stable")]


def grain_aggregates(
    n_grains: int, i: np.ndarray, j: np.ndarray, grains: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Aggregates of the given grains on the contact graph (pyamg standard aggregation).
    Returns (aggregate index per grain (-1 outside ``grains``), root grain per aggregate)."""
    from pyamg.aggregation.aggregate import standard_aggregation

    grains = np.unique(grains)
    loc = -np.ones(n_grains, np.int64)
    loc[grains] = np.arange(len(grains))
    keep = (loc[i] >= 0) & (loc[j] >= 0) & (i != j)
    a, b = loc[i[keep]], loc[j[keep]]
    m = len(grains)
    A = sp.csr_matrix((np.ones(2 * len(a)), (np.r_[a, b], np.r_[b, a])), shape=(m, m))
    A.data[:] = 1.0
    A = A + sp.eye(m, format="csr")
    Agg, roots = standard_aggregation(A.tocsr())
    Agg = sp.csr_matrix(Agg)
    agg_local = -np.ones(m, np.int64)
    rows = np.repeat(np.arange(m), np.diff(Agg.indptr))
    agg_local[rows] = Agg.indices
    # isolated grains (no aggregate) get an aggregate of their own
    lone = np.flatnonzero(agg_local < 0)
    nagg = Agg.shape[1]
    agg_local[lone] = nagg + np.arange(len(lone))
    roots = np.concatenate([np.asarray(roots, np.int64), lone])
    agg = -np.ones(n_grains, np.int64)
    agg[grains] = agg_local
    return agg, grains[roots]


def rigid_body_modes(
    position: np.ndarray,
    lengths: np.ndarray,
    layout: DofLayout,
    P: sp.spmatrix,
    agg: np.ndarray,
    roots: np.ndarray,
) -> np.ndarray:
    """(n_free, 6) rigid-body modes of each aggregate in the free DOFs (P^T of the full
    layout vectors; P has orthonormal columns); (n_free, 3) in 2D (u_x, u_y and the
    rotation about z: u = w e_z x (x_i - x_root), theta_z = w)."""
    n = layout.n
    d, axes = layout.n_trans, layout.rotation_axes
    nm = d + len(axes)
    Bf = np.zeros((layout.size, nm))
    dx = np.zeros((n, 3))
    ok = agg >= 0
    dd = position[ok] - position[roots[agg[ok]]]
    dd -= lengths * np.round(dd / lengths)
    dx[ok] = dd
    tr = layout.trans(np.arange(n))
    for a in range(d):
        Bf[tr[:, a], a] = 1.0
    rc = layout.rot(np.arange(n)) if layout.rotations else None
    for k, b in enumerate(axes):
        w = np.zeros(3)
        w[b] = 1.0
        u = np.cross(w, dx)
        for a in range(d):
            Bf[tr[:, a], d + k] = u[:, a]
        if layout.rotations:
            Bf[rc[:, k], d + k] = 1.0
    return np.asarray(P.T @ Bf)


def _chebyshev(A, dinv, b, x, lmax, degree, lower=1 / 30.0):
    """Chebyshev iteration for A x = b preconditioned by diag(dinv), on [lower*lmax, lmax]
    (Saad, Iterative methods, Alg. 12.1), b and x (n, k) blocks (x None: zero initial guess,
    which saves a product with A); returns x."""
    lmin = lower * lmax
    theta = 0.5 * (lmax + lmin)
    delta = 0.5 * (lmax - lmin)
    sigma = theta / delta
    rho = 1.0 / sigma
    # in-place updates of the arrays owned here (b and the caller's x are left alone); the
    # residual updates r -= A d in one pass where A is MKL's (_sub_product)
    r = np.array(b, copy=True)
    if x is not None:
        _sub_product(A, x, r)
        x = x.copy()
    d = dinv * r
    d /= theta
    t = np.empty_like(d)
    for k in range(degree):
        if x is None:
            x = d.copy()
        else:
            x += d
        if k == degree - 1:
            break
        _sub_product(A, d, r)
        rho_new = 1.0 / (2 * sigma - rho)
        np.multiply(dinv, r, out=t)
        t *= 2 * rho_new / delta
        d *= rho_new * rho
        d += t
        rho = rho_new
    return x


def _sub_product(A, X, Y):
    """Y -= A @ X in place (:meth:`_MklCsr.sub_product` for MKL's matrices)."""
    if isinstance(A, _MklCsr):
        A.sub_product(X, Y)
    else:
        Y -= A @ X


def _lambda_max(A, dinv, iters=12, seed=0):
    """Upper estimate of the largest eigenvalue of D^-1 A by power iteration (x 1.1)."""
    rng = np.random.default_rng(seed)
    v = rng.standard_normal((A.shape[0], 2)).astype(A.dtype)  # no upcast of A
    lam = 1.0
    for _ in range(iters):
        w = dinv * (A @ v)
        lam = float(np.max(np.linalg.norm(w, axis=0) / np.linalg.norm(v, axis=0)))
        v = w / np.linalg.norm(w, axis=0)
    return 1.1 * lam


def splu_symmetric(A: sp.spmatrix) -> SuperLU:
    """scipy splu of a symmetric positive definite sparse matrix: symmetric mode, minimum
    degree ordering on A + A^T, no pivoting."""
    import scipy.sparse.linalg as spla

    return spla.splu(
        sp.csc_matrix(A),
        permc_spec="MMD_AT_PLUS_A",
        diag_pivot_thresh=0.0,
        options=dict(SymmetricMode=True),
    )


_PARDISO = []  # [the pardiso function of MKL] once found, [None] when absent


def _pardiso_function():
    """MKL's ``pardiso`` (ctypes, argument types set), or None without pypardiso or with
    ``PROBES_FACTOR=scipy``."""
    if os.environ.get("PROBES_FACTOR", "").strip().lower() in ("scipy", "splu"):
        return None
    if not _PARDISO:
        fn = _mkl_rt_pardiso()
        if fn is None:  # no library found directly: as pypardiso finds it
            try:
                import pypardiso
            except (ImportError, OSError):  # not installed, or no MKL library
                fn = None
            else:
                fn = pypardiso.ps._mkl_pardiso  # its argtypes are already set
        _PARDISO.append(fn)
    return _PARDISO[0]


def _mkl_rt_path() -> str | None:
    """Path of the mkl_rt library: ``PYPARDISO_MKL_RT``, else the file of that name in the
    installed ``mkl`` package (shortest path first), else None."""
    import importlib.metadata as md

    path = os.environ.get("PYPARDISO_MKL_RT")
    if path is not None:
        return path
    try:
        dist = md.distribution("mkl")
    except md.PackageNotFoundError:
        return None
    found = sorted((f for f in dist.files or [] if "mkl_rt" in f.name), key=lambda f: len(str(f)))
    return str(dist.locate_file(found[0])) if found else None


def _mkl_rt_pardiso():
    """MKL's ``pardiso`` loaded from the mkl_rt library of the installed ``mkl`` package
    (the dependency of pypardiso; its file list names the library), with the argument types
    pypardiso sets; None without pypardiso, without the library or when it does not load.
    Importing pypardiso itself searches sys.prefix/lib recursively for the library when
    ``ctypes.util.find_library`` does not find it: 1.5-3 s per process (issue 23)."""
    import importlib.util

    if importlib.util.find_spec("pypardiso") is None:
        return None
    path = _mkl_rt_path()
    if path is None:
        return None
    try:
        fn = ctypes.CDLL(path).pardiso
    except (OSError, AttributeError):
        return None
    i32, vp = ctypes.POINTER(ctypes.c_int32), ctypes.POINTER(None)
    # pt; maxfct, mnum, mtype, phase, n; a; ia, ja, perm, nrhs, iparm, msglvl; b, x; error
    fn.argtypes = [ctypes.POINTER(ctypes.c_int64)] + [i32] * 5 + [vp] + [i32] * 6
    fn.argtypes += [vp, vp, i32]
    fn.restype = None
    return fn


_MKL_LIB = []  # [the mkl_rt library] once loaded, [None] when absent


def _mkl_library():
    """The mkl_rt library of MKL (ctypes.CDLL) as found for PARDISO, or None (no pypardiso,
    ``PROBES_FACTOR=scipy``, or no library found without the recursive search)."""
    if not _MKL_LIB:
        fn = _pardiso_function()
        lib = None
        if fn is not None:
            path = _mkl_rt_path()
            try:
                lib = ctypes.CDLL(path) if path else None
            except OSError:
                lib = None
        _MKL_LIB.append(lib)
    return _MKL_LIB[0]


class _MklCsr:
    """Y = A @ X for a CSR matrix A (float64 or float32) and a row-major (n, k) block X by
    MKL's sparse BLAS (``mkl_sparse_?_mm``, zero-based CSR sharing A's arrays, no
    ``mkl_sparse_optimize``: no copy of A), ``A @ x`` of scipy for anything else (1D
    vectors, other dtypes). On one core it takes 0.5 (float64) and 0.2 (float32) of the time
    of scipy's ``csr_matvecs`` for 6 columns (issue 23, docs/PERFORMANCE.md); in float64 its
    results were equal to scipy's to the last bit on the development machine."""

    def __init__(self, A: sp.csr_matrix, lib: ctypes.CDLL):
        self.A = A
        self.shape = A.shape
        self.dtype = A.dtype
        self._lib = lib
        self._ct = ctypes
        self._indptr = np.ascontiguousarray(A.indptr, dtype=np.int32)
        self._indices = np.ascontiguousarray(A.indices, dtype=np.int32)
        self._data = np.ascontiguousarray(A.data)
        real = ctypes.c_double if A.dtype == np.float64 else ctypes.c_float
        create = (
            lib.mkl_sparse_d_create_csr if real is ctypes.c_double else lib.mkl_sparse_s_create_csr
        )
        self._mm = lib.mkl_sparse_d_mm if real is ctypes.c_double else lib.mkl_sparse_s_mm
        vp, ci = ctypes.c_void_p, ctypes.c_int
        self._mm.argtypes = [ci, real, vp, _MatrixDescr, ci, vp, ci, ci, real, vp, ci]
        self._mm.restype = ci
        self._descr = _MatrixDescr(20, 0, 0)  # SPARSE_MATRIX_TYPE_GENERAL
        self._h = ctypes.c_void_p()
        p = self._indptr.ctypes.data
        err = create(
            ctypes.byref(self._h),
            0,  # SPARSE_INDEX_BASE_ZERO
            ctypes.c_int(A.shape[0]),
            ctypes.c_int(A.shape[1]),
            vp(p),
            vp(p + 4),
            vp(self._indices.ctypes.data),
            vp(self._data.ctypes.data),
        )
        if err:
            self._h = None
            raise OSError(f"mkl_sparse_create_csr failed (status {err})")

    def __matmul__(self, X):
        return self._product(X, False)

    @property
    def T(self) -> _MklTranspose:
        """A^T as an operator (``A.T @ X`` by MKL, SPARSE_OPERATION_TRANSPOSE)."""
        return _MklTranspose(self)

    def sub_product(self, X: np.ndarray, Y: np.ndarray) -> None:
        """Y -= A @ X in place, in one pass of MKL (alpha = -1, beta = 1; a C-contiguous
        (n, k) Y of A's dtype), by scipy's product and a subtraction for anything else."""
        X = np.asarray(X)
        ok = Y.ndim == 2 and Y.dtype == self.dtype and Y.flags.c_contiguous
        if not ok or X.ndim != 2 or X.dtype != self.dtype or Y.shape != (self.shape[0], X.shape[1]):
            Y -= self.A @ X
            return
        self._product(X, False, out=Y)

    def _product(self, X, transpose, out=None):
        X = np.asarray(X)
        rows, cols = self.shape[::-1] if transpose else self.shape
        if X.ndim != 2 or X.dtype != self.dtype or X.shape[0] != cols or not X.size:
            return (self.A.T if transpose else self.A) @ X
        X = np.ascontiguousarray(X)
        k = X.shape[1]
        # out: Y = out - A X (alpha -1, beta 1), else Y = A X
        Y = np.empty((rows, k), self.dtype) if out is None else out
        alpha, beta = (1.0, 0.0) if out is None else (-1.0, 1.0)
        op = 11 if transpose else 10
        err = self._mm(
            op, alpha, self._h, self._descr, 101, X.ctypes.data, k, k, beta, Y.ctypes.data, k
        )
        if err:  # op 10 (11): SPARSE_OPERATION_NON_TRANSPOSE (TRANSPOSE); 101: ROW_MAJOR
            raise SolveError(f"mkl_sparse_mm failed (status {err})")
        return Y

    def diagonal(self) -> np.ndarray:
        return self.A.diagonal()

    def __del__(self):
        if getattr(self, "_h", None) is not None:
            try:
                self._lib.mkl_sparse_destroy(self._h)
            except Exception:
                pass
            self._h = None


class _MatrixDescr(ctypes.Structure):
    """MKL's ``struct matrix_descr`` (type, mode, diag)."""

    _fields_ = [("type", ctypes.c_int), ("mode", ctypes.c_int), ("diag", ctypes.c_int)]


class _MklTranspose:
    """The transpose of an :class:`_MklCsr` as an operator (``@`` only)."""

    def __init__(self, M: _MklCsr):
        self.M = M
        self.shape = M.shape[::-1]
        self.dtype = M.dtype

    def __matmul__(self, X):
        return self.M._product(X, True)


def fast_matmul(A: sp.spmatrix) -> _MklCsr | sp.spmatrix:
    """A (CSR, float64 or float32) wrapped for fast ``A @ X`` of (n, k) blocks by MKL's sparse
    BLAS (:class:`_MklCsr`) when MKL is found (pypardiso installed, ``PROBES_FACTOR`` not
    scipy), else A itself."""
    lib = _mkl_library()
    if lib is None or not sp.isspmatrix_csr(A) or A.dtype not in (np.float64, np.float32):
        return A
    if A.nnz >= 2**31 or max(A.shape) >= 2**31:
        return A
    try:
        return _MklCsr(A, lib)
    except (OSError, AttributeError):
        return A


def factor_backend() -> str:
    """Name of the backend :class:`SpdFactor` uses: "pardiso" or "scipy-splu"."""
    return "pardiso" if _pardiso_function() is not None else "scipy-splu"


class _NotPositiveDefinite(RuntimeError):
    pass


class _PardisoCholesky:
    """Sparse Cholesky of an SPD matrix by MKL PARDISO (mtype 2: real symmetric positive
    definite; METIS nested dissection, supernodal factorisation, PARDISO's defaults except
    ``iparm(37) = -80``: the matrix is converted to variable-block (VBSR) storage, rows of
    80 % equal sparsity in one block, e.g. the 6 DOFs of a grain). The upper triangle of A
    is passed (CSR, one-based); solves for (n,) or (n, k) right-hand sides. VBSR, measured
    on the N = 4000 grain block (23,613 unknowns, one core): analysis 0.05 s instead of
    0.29 s, factorisation 1.37-1.47 s instead of 1.25-1.27 s, one solve 16 ms instead of
    34-42 ms, the same numerical memory (iparm(17), 124 MB); solutions equal to 1.1e-13."""

    #: iparm(37) (zero-based 36): the VBSR threshold, percent (negative: convert to VBSR)
    VBSR = -80

    def __init__(self, A, fn):
        import ctypes

        self._fn = fn
        self._ct = ctypes
        U = sp.triu(A, format="csr")
        U.sort_indices()
        if np.any(np.diff(U.indptr) == 0):
            raise _NotPositiveDefinite("empty row")
        self.n = U.shape[0]
        self._a = np.ascontiguousarray(U.data, dtype=np.float64)
        self._ia = (U.indptr + 1).astype(np.int32)
        self._ja = (U.indices + 1).astype(np.int32)
        if len(self._a) >= 2**31:
            raise _NotPositiveDefinite("too many entries for 32-bit PARDISO indices")
        self._pt = np.zeros(64, np.int64)
        self._iparm = np.zeros(64, np.int32)
        # iparm(1) = 1: the values given here, zero (PARDISO's default) for the rest
        self._iparm[[0, 1, 9, 17, 36]] = [1, 2, 8, -1, self.VBSR]  # 2: METIS; 17: report
        self._perm = np.zeros(self.n, np.int32)
        self._alive = True
        err = self._call(12, np.zeros((self.n, 1), order="F"))[1]
        if err:
            self.free()
            raise _NotPositiveDefinite(f"PARDISO error {err}")

    def _call(self, phase, b):
        ct = self._ct
        ip = ct.POINTER(ct.c_int32)
        dp = ct.POINTER(ct.c_double)
        x = np.zeros_like(b, order="F")
        err = ct.c_int32(0)
        nrhs = 1 if b.ndim == 1 else b.shape[1]
        self._fn(
            self._pt.ctypes.data_as(ct.POINTER(ct.c_int64)),
            ct.byref(ct.c_int32(1)),
            ct.byref(ct.c_int32(1)),
            ct.byref(ct.c_int32(2)),
            ct.byref(ct.c_int32(phase)),
            ct.byref(ct.c_int32(self.n)),
            self._a.ctypes.data_as(dp),
            self._ia.ctypes.data_as(ip),
            self._ja.ctypes.data_as(ip),
            self._perm.ctypes.data_as(ip),
            ct.byref(ct.c_int32(nrhs)),
            self._iparm.ctypes.data_as(ip),
            ct.byref(ct.c_int32(0)),
            b.ctypes.data_as(dp),
            x.ctypes.data_as(dp),
            ct.byref(err),
        )
        return x, int(err.value)

    def solve(self, B):
        B = np.asarray(B, np.float64)
        X, err = self._call(33, np.asfortranarray(B))
        if err:
            raise SolveError(f"PARDISO solve failed (error {err})")
        return np.ascontiguousarray(X)

    @property
    def factor_entries(self) -> int:
        # iparm(17): the numerical factorisation's memory in KiB, as 8-byte words (iparm(18),
        # the nonzeros of the factor, counts blocks in VBSR storage)
        return int(self._iparm[16]) * 128

    def free(self):
        if self._alive:
            self._alive = False
            self._call(-1, np.zeros((0, 1), order="F"))

    def __del__(self):
        try:
            self.free()
        except Exception:
            pass


class SpdFactor:
    """Direct factorisation of a sparse symmetric positive definite matrix (module doc):
    PARDISO's supernodal Cholesky (METIS ordering) when pypardiso is installed, else (or
    for an indefinite matrix, or with ``backend="scipy-splu"``) :func:`splu_symmetric`.
    ``solve(B)`` for (n,) or (n, k) B; ``backend`` names the one used; RuntimeError (the
    scipy one: "Factor is exactly singular") for a singular matrix, as splu."""

    def __init__(self, A: sp.spmatrix | np.ndarray, backend: str | None = None):
        A = sp.csr_matrix(A, dtype=np.float64)
        self.n = A.shape[0]
        backend = backend or factor_backend()
        if backend not in ("pardiso", "scipy-splu"):
            raise ValueError(f"SpdFactor: unknown backend {backend!r} (pardiso, scipy-splu)")
        self._f = None
        if backend == "pardiso":
            fn = _pardiso_function()
            if fn is None:
                raise ValueError("SpdFactor: backend pardiso needs the package pypardiso")
            try:
                self._f = _PardisoCholesky(A, fn)
            except _NotPositiveDefinite:
                backend = "scipy-splu"  # indefinite or singular: as before
        if self._f is None:
            self._lu = splu_symmetric(A)
        self.backend = backend

    def solve(self, B: np.ndarray) -> np.ndarray:
        B = np.asarray(B, np.float64)
        if self._f is not None:
            return self._f.solve(B)
        return self._lu.solve(np.ascontiguousarray(B))

    @property
    def positive_definite(self) -> bool:
        """Whether the factorised matrix is positive definite (PARDISO's Cholesky: always,
        it refuses others; SuperLU without pivoting, same row and column orders: the signs
        of the pivots, diag(U), give the inertia by Sylvester's law)."""
        if self._f is not None:
            return True
        lu = self._lu
        return bool(np.array_equal(lu.perm_r, lu.perm_c) and np.all(lu.U.diagonal() > 0))

    @property
    def factor_entries(self) -> int:
        """Entries of the factor(s) (PARDISO: the 8-byte words of its numerical
        factorisation's memory, L and its work space; SuperLU: the entries of L + U)."""
        if self._f is not None:
            return self._f.factor_entries
        return int(self._lu.L.nnz + self._lu.U.nnz)


class BorderedLU:
    """Direct solver of A x = r for a sparse symmetric positive (semi)definite A whose rows
    and columns ``border`` (a few, e.g. the strain DOFs) are dense: the interior block
    A_ii by `SpdFactor`, the border by its dense Schur complement
    S = A_bb - A_bi A_ii^-1 A_ib, then x_b = S^-1 (r_b - A_bi A_ii^-1 r_i) and
    x_i = A_ii^-1 r_i - (A_ii^-1 A_ib) x_b. The answers of an LU of the whole A, to
    round-off; an LU of the whole A fills in along the dense border (a stress-controlled
    stiffness of 4000 spheres: 110 s with COLAMD). RuntimeError if A_ii is singular,
    numpy.linalg.LinAlgError if S is. ``schur`` is S (the moduli C times the volume when
    the border is the strain of a pinned stiffness)."""

    def __init__(self, A: sp.spmatrix | np.ndarray, border: np.ndarray):
        A = sp.csr_matrix(A)
        n = A.shape[0]
        self.n = n
        self.border = np.asarray(border, int)
        mask = np.ones(n, bool)
        mask[self.border] = False
        self.interior = np.flatnonzero(mask)
        rows_i, rows_b = A[self.interior], A[self.border]
        self.lu = SpdFactor(rows_i[:, self.interior])
        a_ib = rows_i[:, self.border].toarray()
        self.a_bi = rows_b[:, self.interior].toarray()
        self.y = self.lu.solve(a_ib)  # A_ii^-1 A_ib
        self.schur = rows_b[:, self.border].toarray() - self.a_bi @ self.y

    def solve(self, r: np.ndarray) -> np.ndarray:
        r = np.asarray(r, float)
        R = r.reshape(self.n, -1)
        Ri = R[self.interior]
        if Ri.any():
            zi = self.lu.solve(np.ascontiguousarray(Ri))
        else:  # a load on the border alone (stress increments): A_ii^-1 0 = 0, no solve
            zi = np.zeros_like(Ri)
        xb = np.linalg.solve(self.schur, R[self.border] - self.a_bi @ zi)
        X = np.empty_like(R)
        X[self.interior] = zi - self.y @ xb
        X[self.border] = xb
        return X.reshape(r.shape)


class _CoarseSolver:
    """Exact solve on the coarsest level: dense Cholesky (LAPACK) up to 5000 unknowns, else
    sparse LU."""

    def __init__(self, A):
        import scipy.linalg as sla

        if A.shape[0] <= 5000:
            D = A.toarray()
            try:
                self._cho = sla.cho_factor(0.5 * (D + D.T))
                self.solve = lambda b: sla.cho_solve(self._cho, b)
                return
            except np.linalg.LinAlgError:
                pass
        import scipy.sparse.linalg as spla

        self._lu = spla.splu(sp.csc_matrix(A))
        self.solve = lambda b: self._lu.solve(np.ascontiguousarray(b))


def _block_positions(dof_block: np.ndarray) -> tuple | None:
    """For DOFs numbered block by block (``dof_block`` nondecreasing, e.g. the grain of each
    DOF in grain-major order): (pos, first, b), pos the index of each DOF in the padded
    numbering of b = the largest block's size DOFs per block, first the first DOF of each
    block. None when the DOFs are not numbered block by block."""
    g = np.asarray(dof_block)
    if g.size == 0 or np.any(np.diff(g) < 0):
        return None
    first = np.flatnonzero(np.r_[True, g[1:] != g[:-1]])
    count = np.diff(np.r_[first, g.size])
    b = int(count.max())
    pos = np.repeat(np.arange(len(first)) * b, count) + (
        np.arange(g.size) - np.repeat(first, count)
    )
    return pos, first, b


def padded_bsr(A: sp.csr_matrix, pos: np.ndarray, b: int) -> sp.bsr_matrix:
    """A (CSR, n x n) as a BSR matrix with b x b blocks in the padded numbering ``pos``
    (:func:`_block_positions`: row and column i of A become pos[i]), the padding DOFs
    decoupled with a unit diagonal (an SPD A stays SPD; A's DOFs see the same matrix).
    pos is increasing, so each row's column indices stay in order: no sorting, and the
    padding rows are inserted between A's rows (one entry each)."""
    A = sp.csr_matrix(A)
    A.sort_indices()
    n_pad = (int(pos[-1]) // b + 1) * b
    pad = np.ones(n_pad, bool)
    pad[pos] = False
    pad = np.flatnonzero(pad)
    at = A.indptr[np.searchsorted(pos, pad)]  # the entry before which each padding row goes
    indices = np.insert(pos.astype(A.indices.dtype)[A.indices], at, pad)  # no int64 copy
    data = np.insert(A.data, at, 1.0)
    length = np.ones(n_pad, np.int64)
    length[pos] = np.diff(A.indptr)
    indptr = np.r_[0, np.cumsum(length)].astype(A.indptr.dtype)
    Ap = sp.csr_matrix((data, indices, indptr), shape=(n_pad, n_pad))
    Ap.has_sorted_indices = True
    return Ap.tobsr(blocksize=(b, b))


def _first_level(A: sp.bsr_matrix, B: np.ndarray, AggOp: sp.csr_matrix, omega: float = 4 / 3):
    """The first level of pyamg's smoothed aggregation (``aggregate="predefined"``,
    ``smooth=("jacobi", {"omega": omega, "weighting": "local"})``), formed here without
    pyamg's three copies of A (|A|, D^-1 A, omega D^-1 A: 0.6 GB at N = 1e5): the tentative
    prolongator T and coarse candidates Bc of pyamg's ``fit_candidates``, the smoothed
    P = T - omega D^-1 (A T) with D the Gershgorin row sums sum_j |A_ij|, and the Galerkin
    Ac = P^T (A P) (pyamg: (P^T A) P, the same to rounding). Returns (P, Ac, Bc)."""
    from pyamg.aggregation.tentative import fit_candidates

    T, Bc = fit_candidates(AggOp, B)
    br = A.blocksize[0]
    step = 1 << 20  # |A| a chunk of blocks at a time
    part = np.concatenate(
        [np.abs(A.data[k : k + step]).sum(axis=2) for k in range(0, len(A.data), step)]
    )  # (blocks, br): each block's row sums; every block row holds its diagonal block
    rowsum = np.add.reduceat(part, A.indptr[:-1], axis=0).ravel()
    del part
    w = np.zeros_like(rowsum)
    w[rowsum != 0] = omega / rowsum[rowsum != 0]
    AT = sp.bsr_matrix(A @ T)
    AT.data *= np.repeat(w.reshape(-1, br), np.diff(AT.indptr), axis=0)[:, :, None]
    P = sp.bsr_matrix(T - AT)
    del AT, T
    Ac = sp.bsr_matrix(P.T @ sp.bsr_matrix(A @ P))
    return P, Ac, Bc


def _sa_hierarchy(A, B, dof_aggregate, dof_block, max_coarse, max_levels):
    """The smoothed-aggregation hierarchy of A (module doc): ([(A_k, P_k)] of the levels
    above the coarsest, the coarsest matrix, [nnz of each level]). pyamg forms it; with the
    aggregates of the first level given (``dof_aggregate``) and the DOFs numbered block by
    block (``dof_block``, e.g. grain by grain, one aggregate per block) the first level is
    formed by :func:`_first_level` on A as a BSR matrix of b x b blocks
    (:func:`padded_bsr`, B zero on the padding, so that P is zero there), with pyamg's
    dense block products instead of 1x1 ones and without its copies of A, and pyamg
    forms the levels below: the same hierarchy up to rounding, in half the time at
    N = 1e5 (issue 23)."""
    import pyamg

    n = A.shape[0]
    kw = dict(
        symmetry="hermitian",
        max_coarse=max_coarse,
        coarse_solver="splu",
        smooth=("jacobi", {"omega": 4.0 / 3.0, "weighting": "local"}),
        improve_candidates=None,
        keep=False,
    )
    blocks = None
    if dof_aggregate is not None and dof_block is not None and n > max_coarse:
        blocks = _block_positions(dof_block)  # (pyamg coarsens a level above max_coarse)
    if blocks is not None:
        pos, first, b = blocks
        agg = np.asarray(dof_aggregate)[first]
        if not np.array_equal(dof_aggregate, np.repeat(agg, np.diff(np.r_[first, n]))):
            blocks = None  # a block split between aggregates: pyamg's own first level
    top = []
    if blocks is not None:
        Bp = np.zeros((len(first) * b, B.shape[1]))
        Bp[pos] = B
        AggOp = sp.csr_matrix((np.ones(len(first)), (np.arange(len(first)), agg)))
        P, A1, B = _first_level(padded_bsr(A, pos, b), Bp, AggOp)
        del Bp
        top = [(A, sp.csr_matrix(P)[pos])]  # P on A's own DOFs (zero on the padding)
        A, max_levels = A1, max_levels - 1
        strength, aggregate = [], []
    else:
        strength = [None] if dof_aggregate is not None else []
        aggregate = []
        if dof_aggregate is not None:
            AggOp = sp.csr_matrix((np.ones(n), (np.arange(n), dof_aggregate)))
            aggregate = [("predefined", {"AggOp": AggOp})]
    ml = pyamg.smoothed_aggregation_solver(
        A,
        B=B,
        strength=strength + ["symmetric"] * max_levels,
        aggregate=aggregate + ["standard"] * max_levels,
        max_levels=max_levels,
        **kw,
    )
    levels = top + [(lv.A, lv.P) for lv in ml.levels[:-1]]
    nnz = [int(a.nnz) for a, _ in levels] + [int(ml.levels[-1].A.nnz)]
    return levels, ml.levels[-1].A, nnz


class AmgPreconditioner:
    """Smoothed-aggregation hierarchy (pyamg) applied as a multi-RHS V-cycle.
    ``max_coarse`` counts block rows (pyamg: 6 unknowns per block below the first level).
    ``dtype``: floating type of the cycle (np.float32: single-precision smoothing, restriction
    and prolongation, the coarsest level solved in double; the input is rounded to it and
    the output returned in double). The strength of connection is not computed on the first
    level when its aggregates are given (``dof_aggregate``): with predefined aggregates and
    an unfiltered Jacobi prolongation smoother pyamg does not use it. ``dof_block``: the
    block (grain) of each DOF when the DOFs are numbered block by block; the first level is
    then set up on b x b blocks (:func:`_sa_hierarchy`, the same hierarchy)."""

    def __init__(
        self,
        A: sp.spmatrix | np.ndarray,
        B: np.ndarray,
        dof_aggregate: np.ndarray | None = None,
        max_coarse: int = 60,
        degree: int = 3,
        max_levels: int = 10,
        dtype: DTypeLike = np.float64,
        dof_block: np.ndarray | None = None,
    ):
        t0 = time.perf_counter()
        A = sp.csr_matrix(A)
        self.dtype = np.dtype(dtype)
        levels, Ac, nnz = _sa_hierarchy(A, B, dof_aggregate, dof_block, max_coarse, max_levels)
        self.info = dict(
            amg_levels=len(levels) + 1,
            amg_unknowns=[int(a.shape[0]) for a, _ in levels] + [int(Ac.shape[0])],
            amg_operator_complexity=float(sum(nnz) / nnz[0]),
            smoother=f"chebyshev{degree}",
            amg_precision=self.dtype.name,
        )
        self.levels = []
        for k in range(len(levels)):
            Al, Pl = levels[k]
            levels[k] = None  # free the hierarchy's copies level by level
            Al = A if k == 0 else sp.csr_matrix(Al)  # level 0: A itself
            Ac_ = self._cast(Al)
            dinv = (1.0 / Al.diagonal())[:, None].astype(self.dtype)
            # A and P multiplied by MKL's sparse BLAS where available (fast_matmul)
            Ac_ = fast_matmul(Ac_)
            lmax = _lambda_max(Ac_, dinv)  # in the cycle's precision
            Pc = sp.csr_matrix(Pl, dtype=self.dtype)
            del Al, Pl
            # the restriction R = P^T stored as a CSR matrix of its own (in the cycle's
            # precision): a product with the transpose of a CSR matrix is a scatter, by MKL
            # 5x slower than with R itself (level 0 at N = 1e5, issue 23)
            Rl = fast_matmul(Pc.T.tocsr())
            self.levels.append(dict(A=Ac_, P=fast_matmul(Pc), R=Rl, dinv=dinv, lmax=lmax))
        Ac = sp.csc_matrix(Ac)
        self.coarse = _CoarseSolver(Ac) if Ac.shape[0] else None
        self.degree = degree
        self.setup_seconds = time.perf_counter() - t0
        self.info["amg_setup_seconds"] = self.setup_seconds

    def _cast(self, M):
        """M in the cycle's dtype (a single-precision copy of the values sharing M's index
        arrays; M itself in double)."""
        M = sp.csr_matrix(M)
        if M.dtype == self.dtype:
            return M
        return sp.csr_matrix((M.data.astype(self.dtype), M.indices, M.indptr), shape=M.shape)

    def _cycle(self, k, b):
        if k == len(self.levels):
            if not self.coarse:
                return b * 0
            return self.coarse.solve(np.ascontiguousarray(b, float)).astype(self.dtype)
        L = self.levels[k]
        x = _chebyshev(L["A"], L["dinv"], b, None, L["lmax"], self.degree)
        r = np.array(b, copy=True)
        _sub_product(L["A"], x, r)  # r = b - A x
        x += L["P"] @ self._cycle(k + 1, L["R"] @ r)
        del r
        return _chebyshev(L["A"], L["dinv"], b, x, L["lmax"], self.degree)

    def __call__(self, b):
        b = np.asarray(b)
        one = b.ndim == 1
        x = self._cycle(0, np.asarray(b[:, None] if one else b, self.dtype))
        x = np.asarray(x, float)
        return x[:, 0] if one else x


def block_pcg(
    A: sp.spmatrix | np.ndarray,
    B: np.ndarray,
    M: Callable[[np.ndarray], np.ndarray],
    rtol: float = 1e-8,
    maxiter: int = 1000,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Preconditioned CG for each column of B (vectorised). Returns (X, iterations per
    column, relative residual ||B - A X|| / ||B|| per column, computed afresh).
    beta is the flexible (Polak-Ribiere) one, r_k+1.(z_k+1 - z_k) / r_k.z_k, equal to the
    usual r_k+1.z_k+1 / r_k.z_k for a symmetric preconditioner, robust to a preconditioner
    that is symmetric only up to rounding (single-precision cycle)."""
    B = np.asarray(B, float)
    k = B.shape[1]
    A = fast_matmul(A)  # MKL's sparse BLAS where available, the same products
    X = np.zeros_like(B)
    bn = np.linalg.norm(B, axis=0)
    R = B.copy()

    def apply(R):  # the preconditioned residual, never an alias of R
        Z = M(R)
        return Z.copy() if np.shares_memory(Z, R) else Z

    Z = apply(R)
    Pd = Z.copy()
    rz = np.einsum("ij,ij->j", R, Z)
    its = np.zeros(k, int)
    done = bn == 0
    for it in range(1, maxiter + 1):
        if done.all():
            break
        AP = A @ Pd
        pap = np.einsum("ij,ij->j", Pd, AP)
        if np.any((pap <= 0) & ~done):
            raise SolveError(
                "conjugate gradients: non-positive curvature p.Ap <= 0 (matrix not"
                " positive definite: mechanisms left in the pinned network)"
            )
        alpha = np.where(done, 0.0, rz / np.where(pap > 0, pap, 1.0))
        X += alpha * Pd
        R -= alpha * AP
        del AP
        rn = np.sqrt(np.einsum("ij,ij->j", R, R))  # the column norms, 4x faster than norm
        its[~done] = it
        done = done | (rn <= rtol * bn)
        if done.all():
            break
        Zn = apply(R)
        rz_new = np.einsum("ij,ij->j", R, Zn)
        rz_old_new = np.einsum("ij,ij->j", R, Z)
        beta = np.where(done, 0.0, (rz_new - rz_old_new) / np.where(rz != 0, rz, 1.0))
        beta = np.maximum(beta, 0.0)
        rz = rz_new
        Z = Zn
        Pd *= beta
        Pd += Z
    res = np.linalg.norm(B - A @ X, axis=0) / np.maximum(bn, 1e-300)
    return X, its, res


def solve_spd(
    A: sp.spmatrix | np.ndarray,
    B: np.ndarray,
    direct_max: int = 6000,
    rtol: float = 1e-8,
    near_null: np.ndarray | None = None,
    dof_aggregate: np.ndarray | None = None,
    check: float = 1e-6,
    symmetric: bool = True,
    overwrite_a: bool = False,
    amg_dtype: DTypeLike = np.float64,
    dof_block: np.ndarray | None = None,
) -> tuple[np.ndarray, dict]:
    """Solve A X = B (B (n, k)). Returns (X, info).

    ``symmetric``: A is symmetric positive definite (required above ``direct_max``); the
    direct solver is then :class:`SpdFactor`, otherwise scipy splu with COLAMD and partial
    pivoting. Above ``direct_max``: AMG-preconditioned CG on the diagonally scaled S A S
    (S = diag(A)^-1/2; ``amg_dtype``, ``dof_block``: :class:`AmgPreconditioner`), in A's
    own arrays with ``overwrite_a`` (A is then destroyed; one copy less). The relative residual
    ||A X - B|| / ||B|| per column is computed afresh from the matrix (for CG as
    ||S^-1 (S A S Y - S B)|| with X = S Y, the same vector) and a solve whose largest one
    exceeds ``check`` is an error."""
    t0 = time.perf_counter()
    if not (sp.issparse(A) and A.format == "csr" and A.dtype == np.float64):
        A = sp.csr_matrix(A, dtype=float)
        overwrite_a = True
    n = A.shape[0]
    B = np.asarray(B, float)
    bn = np.maximum(np.linalg.norm(B, axis=0), 1e-300)
    info = dict(n_unknowns=int(n))
    if n == 0:
        return np.zeros((0, B.shape[1])), dict(info, method="none", relative_residual=0.0)
    if n <= direct_max:
        import scipy.sparse.linalg as spla

        info["method"] = "direct"
        try:
            if symmetric:
                lu = SpdFactor(A)
                info["factorization"] = lu.backend
            else:
                lu = spla.splu(A.tocsc(), permc_spec="COLAMD")
                info["factorization"] = "scipy-splu-colamd"
        except RuntimeError as exc:
            raise SolveError(
                f"stiffness matrix is singular ({exc}): the pinned network still has mechanisms"
            ) from exc
        with np.errstate(all="ignore"):
            X = lu.solve(B)
            res = np.linalg.norm(A @ X - B, axis=0) / bn
    else:
        if not symmetric:
            raise SolveError("conjugate gradients need a symmetric matrix")
        d = A.diagonal()
        if np.any(d <= 0):
            raise SolveError("stiffness matrix has non-positive diagonal entries: unpinned DOFs")
        s = 1.0 / np.sqrt(d)
        As = A if overwrite_a else A.copy()
        del A
        As.data *= np.repeat(s, np.diff(As.indptr))
        As.data *= s[As.indices]
        Bn = None if near_null is None else near_null / s[:, None]
        M = AmgPreconditioner(As, Bn, dof_aggregate, dtype=amg_dtype, dof_block=dof_block)
        sB = s[:, None] * B
        Y, its, _ = block_pcg(As, sB, M, rtol=rtol)
        amg_info = M.info
        del M
        X = s[:, None] * Y
        res = np.linalg.norm((As @ Y - sB) / s[:, None], axis=0) / bn
        info.update(method="amg-pcg", cg_iterations=its.tolist(), cg_rtol=rtol)
        info.update(amg_info)
    info["relative_residual"] = float(res.max()) if np.all(np.isfinite(res)) else float("inf")
    info["solve_seconds"] = time.perf_counter() - t0
    if not np.all(np.isfinite(X)) or info["relative_residual"] > check:
        raise SolveError(
            f"solve failed: relative residual {info['relative_residual']:.3g}"
            " (singular or ill-conditioned pinned stiffness: mechanisms left)"
        )
    return X, info


def network_near_null(
    net: ProbeNetwork, pinning: Pinning, cols: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(B, dof_aggregate) for the free DOFs ``cols`` (default: all non-strain columns) of a
    pinned network: grain aggregates on the backbone contact graph and their rigid modes."""
    P = sp.csc_matrix(pinning.basis)[:, pinning.free_cols if cols is None else cols]
    g = grain_of_free_dofs(P, pinning.layout)
    a = net.active
    agg, roots = grain_aggregates(net.n, net.i[a], net.j[a], g[g >= 0])
    B = rigid_body_modes(net.position, net.lengths, pinning.layout, P, agg, roots)
    return B, agg[g]


def _lexico_argmin(rows, x, Binv, a, tol):
    """Row of ``rows`` with the lexicographically smallest (x_i, Binv_i,:) / a_i (the ratio
    test of a lexicographically perturbed right-hand side q + (eps, eps^2, ...)); ties within
    ``tol`` (relative) go to the next key, the rows of Binv being independent."""
    keys = x[rows] / a[rows]
    for k in range(-1, Binv.shape[1]):
        if k >= 0:
            keys = Binv[rows, k] / a[rows]
        best = keys.min()
        near = keys <= best + tol * max(1.0, abs(best))
        rows, keys = rows[near], keys[near]
        if len(rows) == 1:
            break
    return int(rows[0])


def lemke(
    M: np.ndarray,
    q: np.ndarray,
    d: np.ndarray | None = None,
    max_pivots: int | None = None,
    refactor: int = 50,
    tol: float = 1e-11,
) -> dict:
    """Solve the linear complementarity problem LCP(q, M): find z with
    z >= 0, w = q + M z >= 0, z.w = 0, by Lemke's complementary pivoting ([Cottle-Pang-Stone],
    The Linear Complementarity Problem, Sect. 4.4) with covering vector ``d`` > 0 (default 1).

    The path: w = q + M z + d z0 with the artificial z0 >= 0 started at max(-q_i/d_i), then
    one pivot at a time, the variable entering being the complement of the one that left,
    until z0 leaves (a solution) or the entering column has no positive entry (a secondary
    ray: for a copositive-plus M the LCP then has no solution; for a general M no conclusion).
    Degenerate steps are resolved by the lexicographic ratio test (the perturbation
    q + (eps, eps^2, ...)): every basis on the path is then visited at most once and the
    number of bases is finite, so the method terminates without cycling. Revised form: the
    m x m basis inverse is updated in place at each pivot (BLAS dger) and, every ``refactor``
    pivots, recomputed from the basis columns if B x = q has drifted by more than 1e-12
    (q scaled to max|q| = 1); the solution is polished at the end by solving
    M_SS z_S = -q_S on the final sliding set S (z_S basic, w_S = 0). ``max_pivots`` (default
    max(1000, 20 m)) is a last guard against a floating-point loop.

    Returns dict(z, w, pivots, status): status "solution" or "ray"; z and w of the last
    complementary basis (status "solution" only; None otherwise) and "violation" =
    max(-min z, -min w, max |z_i w_i|) of the problem scaled to max|q| = 1; on a ray,
    "ray_z" is the z part of its direction (>= 0: the pairs whose z grows without bound)."""
    M = np.asarray(M, float)
    q = np.asarray(q, float)
    m = len(q)
    if m == 0 or q.min() >= 0:
        return dict(z=np.zeros(m), w=q.copy(), pivots=0, status="solution", violation=0.0)
    d = np.ones(m) if d is None else np.asarray(d, float)
    if np.any(d <= 0):
        raise ValueError("lemke: the covering vector must be positive")
    max_pivots = max(1000, 20 * m) if max_pivots is None else int(max_pivots)
    # scale invariance: the path is followed for q / max|q| (the tolerances are relative)
    qscale = float(np.abs(q).max())
    q = q / qscale
    status, basis, x, pivots, ray = _lemke_path(M, q, d, tol, max_pivots, refactor)
    if status == "ray":
        return dict(
            z=None,
            w=None,
            pivots=pivots,
            status="ray",
            violation=float("inf"),
            ray_z=np.maximum(ray[m : 2 * m], 0.0),
        )
    return _lemke_solution(M, q, qscale, basis, x, pivots)


def _lcp_column(M, d, v):
    """The column of variable ``v`` in w - M z - d z0 = q: w_i = i, z_i = m + i, z0 = 2m."""
    m = len(d)
    if v < m:
        c = np.zeros(m)
        c[v] = 1.0
        return c
    if v < 2 * m:
        return -M[:, v - m]
    return -d


def _pivot(x, Binv, a, r):
    """Pivot on row ``r`` with the entering column ``a`` (= Binv times the column): the
    basic values ``x`` in place, the basis inverse by a rank-1 update (BLAS dger), returned."""
    from scipy.linalg.blas import dger

    piv = a[r]
    x[r] /= piv
    Binv[r] /= piv
    a_ = a.copy()
    a_[r] = 0.0
    x -= a_ * x[r]
    return dger(-1.0, a_, Binv[r].copy(), a=Binv, overwrite_a=True)


def _lemke_path(M, q, d, tol, max_pivots, refactor):
    """Lemke's path from z0 entering to z0 leaving ("solution") or a secondary ray ("ray"):
    (status, basis, x, pivots, ray direction or None); see :func:`lemke`."""
    m = len(q)
    Binv = np.asfortranarray(np.eye(m))  # Fortran order: in-place rank-1 updates (dger)
    basis = np.arange(m)  # variable per row: w_i = i, z_i = m + i, z0 = 2m
    x = q.copy()
    # z0 enters where q_i/d_i is (lexicographically) most negative: all w >= 0 afterwards
    entering = 2 * m
    a = -d.copy()
    r = _lexico_argmin(np.arange(m), x, Binv, -a, tol)
    pivots = 0
    while True:
        Binv = _pivot(x, Binv, a, r)
        leaving = int(basis[r])
        basis[r] = entering
        pivots += 1
        if leaving == 2 * m:
            return "solution", basis, x, pivots, None
        if pivots >= max_pivots:
            raise SolveError(
                f"lemke: no termination in {max_pivots} pivots "
                f"({m} complementarity pairs): round-off loop"
            )
        if pivots % refactor == 0:
            # round-off check: the basic values against the basis columns (O(m^2)); the
            # inverse is recomputed (O(m^3)) only when they drift
            B = np.stack([_lcp_column(M, d, v) for v in basis], axis=1)
            if np.abs(B @ x - q).max() > 1e-12:
                Binv = np.asfortranarray(np.linalg.inv(B))
                x = Binv @ q
        entering = leaving + m if leaving < m else leaving - m
        a = Binv @ _lcp_column(M, d, entering)
        amax = np.abs(a).max()
        rows = np.flatnonzero(a > tol * max(amax, 1e-300))
        if len(rows) == 0:
            # the ray: the entering variable grows, the basic ones change by -a per unit
            ray = np.zeros(2 * m + 1)
            ray[entering] = 1.0
            ray[basis] -= a
            return "ray", basis, x, pivots, ray
        # basic values round-off negative count as 0 in the ratio test
        x = np.maximum(x, 0.0)
        r = _lexico_argmin(rows, x, Binv, a, tol)


def _lemke_solution(M, q, qscale, basis, x, pivots) -> dict:
    """The solution of the final complementary basis, polished by solving
    M_SS z_S = -q_S on its sliding set S (basic values where that system is singular)."""
    m = len(q)
    S = np.sort(basis[(basis >= m) & (basis < 2 * m)] - m)
    z = np.zeros(m)
    if len(S):
        try:
            z[S] = np.linalg.solve(M[np.ix_(S, S)], -q[S])
        except np.linalg.LinAlgError:
            for v, val in zip(basis, x):
                if m <= v < 2 * m:
                    z[v - m] = val
    w = q + M @ z
    viol = max(-z.min(), -w.min(), np.abs(z * w).max(), 0.0)
    return dict(z=z * qscale, w=w * qscale, pivots=pivots, status="solution", violation=float(viol))
