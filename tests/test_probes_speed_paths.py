"""The fast paths of issue 23 (probe speed) against independent computations written here:
MKL's sparse BLAS products (probes.solvers.fast_matmul) against dense products, PARDISO
found without importing pypardiso, the bordered solve of a load on the border alone against
a dense solve, and the AMG-preconditioned CG with those products against a dense solve."""

import ctypes
import sys

import numpy as np
import pytest
import scipy.sparse as sp

from probes import solvers


def _mkl_or_skip():
    pytest.importorskip("pypardiso")
    if solvers._mkl_library() is None:
        pytest.skip("no MKL library found")


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_fast_matmul_equals_dense_product(seed, dtype):
    """A @ X and A^T @ X by MKL (blocks of 1, 6 and 7 columns, empty rows, a rectangular
    A) against the dense products; a 1D vector and another dtype go to scipy."""
    _mkl_or_skip()
    rng = np.random.default_rng(seed)
    m, n = 300 + seed, 250
    A = sp.random(m, n, density=0.03, random_state=seed, format="csr", dtype=dtype)
    A = sp.csr_matrix(A.multiply(rng.normal(size=(m, 1)) > -0.5))  # some empty rows
    F = solvers.fast_matmul(A)
    assert isinstance(F, solvers._MklCsr)
    Ad = A.toarray().astype(np.float64)
    eps = np.finfo(dtype).eps
    for k in (1, 6, 7):
        X = rng.normal(size=(n, k)).astype(dtype)
        Y = F @ X
        assert Y.dtype == dtype and Y.shape == (m, k)
        ref = Ad @ X.astype(np.float64)
        scale = np.abs(Ad).sum(1, keepdims=True) * np.abs(X).max() + 1e-300
        assert np.all(np.abs(Y - ref) <= 50 * eps * scale)
        Xt = rng.normal(size=(m, k)).astype(dtype)
        Yt = F.T @ Xt  # the restriction P^T of the AMG cycle
        assert Yt.shape == (n, k) and F.T.shape == (n, m)
        scale_t = np.abs(Ad).sum(0)[:, None] * np.abs(Xt).max() + 1e-300
        assert np.all(np.abs(Yt - Ad.T @ Xt.astype(np.float64)) <= 50 * eps * scale_t)
    x = rng.normal(size=n)
    np.testing.assert_allclose(F @ x, Ad @ x, rtol=0, atol=1e-4 * np.abs(Ad @ x).max())
    Xc = rng.normal(size=(n, 3)).astype(np.complex128)
    np.testing.assert_allclose(F @ Xc, Ad @ Xc, atol=1e-4 * np.abs(Ad @ Xc).max())


def test_fast_matmul_falls_back_without_mkl(monkeypatch):
    """PROBES_FACTOR=scipy: no MKL anywhere, fast_matmul returns the scipy matrix."""
    monkeypatch.setattr(solvers, "_MKL_LIB", [])
    monkeypatch.setattr(solvers, "_PARDISO", [])
    monkeypatch.setenv("PROBES_FACTOR", "scipy")
    A = sp.random(20, 20, density=0.2, random_state=0, format="csr")
    assert solvers.fast_matmul(A) is A
    assert solvers.factor_backend() == "scipy-splu"


def test_pardiso_found_without_importing_pypardiso(monkeypatch):
    """The PARDISO entry point comes from the mkl package's library (no import of
    pypardiso, whose import searches sys.prefix recursively), and its Cholesky solves a
    random SPD system as a dense solve does, for several seeds."""
    pytest.importorskip("pypardiso")
    monkeypatch.setattr(solvers, "_PARDISO", [])
    monkeypatch.delenv("PROBES_FACTOR", raising=False)
    fn = solvers._mkl_rt_pardiso()
    if fn is None:
        pytest.skip("mkl_rt not found from the mkl package")
    had = "pypardiso" in sys.modules
    got = solvers._pardiso_function()
    addr = [ctypes.cast(f, ctypes.c_void_p).value for f in (fn, got)]
    assert addr[0] and addr[0] == addr[1]
    assert had or "pypardiso" not in sys.modules
    for seed in range(3):
        rng = np.random.default_rng(seed)
        M = sp.random(120, 120, density=0.05, random_state=seed)
        A = sp.csr_matrix(M @ M.T + sp.eye(120))
        B = rng.normal(size=(120, 4))
        X = solvers.SpdFactor(A, backend="pardiso").solve(B)
        ref = np.linalg.solve(A.toarray(), B)
        assert np.abs(X - ref).max() < 1e-11 * np.abs(ref).max()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bordered_solve_of_border_loads(seed):
    """BorderedLU: a load on the border rows alone (no interior solve) and a mixed load,
    against a dense solve of the whole bordered matrix, with each backend."""
    rng = np.random.default_rng(seed)
    n, nb = 80, 4
    M = sp.random(n, n, density=0.06, random_state=seed)
    A = (M @ M.T + sp.eye(n)).toarray()
    border = np.sort(rng.choice(n, nb, replace=False))
    A[border, :] += 0.1 * rng.normal(size=(nb, n))  # dense border rows and columns
    A = 0.5 * (A + A.T)
    A[border, border] += 10 * n
    backends = ["scipy-splu"] + (["pardiso"] if solvers.factor_backend() == "pardiso" else [])
    for be in backends:
        monkey_env = {"scipy-splu": "scipy", "pardiso": ""}[be]
        old = solvers._PARDISO[:]
        if monkey_env:
            solvers._PARDISO[:] = [None]
        try:
            lu = solvers.BorderedLU(sp.csr_matrix(A), border)
        finally:
            solvers._PARDISO[:] = old
        assert lu.lu.backend == be
        F = np.zeros((n, 3))
        F[border, :] = rng.normal(size=(nb, 3))
        ref = np.linalg.solve(A, F)
        assert np.abs(lu.solve(F) - ref).max() < 1e-10 * np.abs(ref).max()
        G = F + rng.normal(size=(n, 3))
        ref = np.linalg.solve(A, G)
        assert np.abs(lu.solve(G) - ref).max() < 1e-10 * np.abs(ref).max()
        np.testing.assert_allclose(lu.solve(G[:, 0]), ref[:, 0], rtol=0, atol=1e-10)


def test_amg_pcg_with_fast_products_solves():
    """solve_spd's AMG-PCG path (float32 cycle, MKL products where found) on a random SPD
    block system against a dense solve: the CG's true residual meets its tolerance."""
    rng = np.random.default_rng(4)
    n = 600
    M = sp.random(n, n, density=0.01, random_state=4)
    A = sp.csr_matrix(M @ M.T + sp.diags(rng.uniform(1, 2, n)))
    B = rng.normal(size=(n, 6))
    X, info = solvers.solve_spd(
        A, B, direct_max=0, rtol=1e-10, near_null=np.ones((n, 1)), amg_dtype=np.float32
    )
    assert info["method"] == "amg-pcg" and info["relative_residual"] < 1e-9
    ref = np.linalg.solve(A.toarray(), B)
    assert np.abs(X - ref).max() < 1e-7 * np.abs(ref).max()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pardiso_block_storage_solves_grain_blocks(seed):
    """PARDISO's Cholesky with the variable-block storage (iparm(37) < 0) on a matrix made
    of 6x6 blocks (6 DOFs per node of a random graph, as a grain block is), against a dense
    solve; the same matrix made indefinite is refused and solved by the SuperLU fallback."""
    if solvers.factor_backend() != "pardiso":
        pytest.skip("PARDISO not installed")
    assert solvers._PardisoCholesky.VBSR < 0
    rng = np.random.default_rng(seed)
    g = sp.random(60, 60, density=0.06, random_state=seed)
    g = sp.csr_matrix((g + g.T) != 0, dtype=float)
    lap = sp.diags(np.asarray(g.sum(1)).ravel()) - g  # graph Laplacian (PSD)
    b = rng.normal(size=(6, 6))
    A = sp.csr_matrix(sp.kron(lap + sp.eye(60), b @ b.T + np.eye(6)))  # SPD, 6x6 blocks
    assert np.linalg.eigvalsh(A.toarray())[0] > 0
    B = rng.normal(size=(A.shape[0], 3))
    f = solvers.SpdFactor(A, backend="pardiso")
    assert f.backend == "pardiso" and f.positive_definite and f.factor_entries > 0
    ref = np.linalg.solve(A.toarray(), B)
    assert np.abs(f.solve(B) - ref).max() < 1e-11 * np.abs(ref).max()
    C = sp.csr_matrix(A - sp.eye(A.shape[0]) * 1.01 * np.linalg.eigvalsh(A.toarray())[3])
    h = solvers.SpdFactor(C, backend="pardiso")
    assert h.backend == "scipy-splu" and not h.positive_definite
    ref = np.linalg.solve(C.toarray(), B)
    assert np.abs(h.solve(B) - ref).max() < 1e-8 * np.abs(ref).max()
