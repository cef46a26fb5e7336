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


def _spd_with_null_space(seed, n=240, nt=3, copies=12, block=8):
    """A sparse-stored symmetric positive semi-definite D whose null space is spanned by
    the nt orthonormal columns of T, spectrum on the complement: ``copies`` equal lowest
    eigenvalues (more than ``block``, so a block Krylov space holds only ``block`` of them),
    then a pair, then spread values. Returns (D, T, its eigenvalues on the complement)."""
    rng = np.random.default_rng(seed)
    Q = np.linalg.qr(rng.standard_normal((n, n)))[0]
    T, C = Q[:, :nt], Q[:, nt:]
    spec = np.concatenate(
        [np.full(copies, 1.0), [1.7, 1.7], np.geomspace(2.0, 400.0, n - nt - copies - 2)]
    )
    D = C @ np.diag(spec) @ C.T
    return sp.csr_matrix(0.5 * (D + D.T)), T, np.sort(spec)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_block_lanczos_equals_dense_eigh_with_degenerate_copies(seed):
    """The block Lanczos shift-invert (blocks of 8) on a random SPD matrix with a null
    space (3 directions, deflated) and a 12-fold lowest eigenvalue: the check for missed
    copies runs and every copy is found; eigenvalues equal to numpy.linalg.eigh's to 1e-10,
    the eigenspaces (projectors) to 1e-8, residuals on D below tol."""
    from probes.modes import _block_lanczos_shift_invert

    D, T, spec = _spd_with_null_space(seed)
    got, inv = _block_lanczos_shift_invert(D, T, 16, seed, tol=1e-9, block=8)
    assert got is not None and inv is not None
    lam, Y, info = got
    assert info["eigensolver"] == "block-lanczos" and info["block_size"] == 8
    assert info["deflation_rounds"] >= 1 and info["check_solves"] > 0
    ref, V = np.linalg.eigh(D.toarray() + 1e3 * (T @ T.T))
    np.testing.assert_allclose(lam, ref[:16], rtol=1e-10)
    np.testing.assert_allclose(lam, spec[:16], rtol=1e-10)
    assert np.abs(T.T @ Y).max() < 1e-10
    for g in (slice(0, 12), slice(12, 14)):  # the 12 copies, the pair
        P = Y[:, g] @ Y[:, g].T - V[:, g] @ V[:, g].T
        assert np.linalg.norm(P, 2) < 1e-8
    res = np.linalg.norm(D @ Y - Y * lam, axis=0) / lam
    assert res.max() <= 1e-9


def test_block_lanczos_without_check_misses_copies(monkeypatch):
    """The test above can fail: without the check for missed copies, blocks of 4 find at
    most 4 of the 12 copies in exact arithmetic, and the 12 lowest eigenvalues come out
    wrong (the block Lanczos returns pairs of the spectrum, not the lowest ones)."""
    from probes import modes

    D, T, spec = _spd_with_null_space(0)
    monkeypatch.setattr(modes, "_largest_cluster", lambda lam, rel=1e-3: 0)
    got, _ = modes._block_lanczos_shift_invert(D, T, 12, 0, tol=1e-9, block=4)
    assert got is not None and got[2]["check_solves"] == 0
    assert not np.allclose(got[0], spec[:12], rtol=1e-10)


@pytest.mark.parametrize("seed", [0, 2, 3])
def test_block_lanczos_fcc_eigenspaces_equal_dense(seed):
    """The real network with the degenerate fcc Bloch spectrum (108 grains, 324 DOFs; the
    30 lowest: 12 equal, then a set of more than 18, both above the block size 8), by the
    block Lanczos shift-invert (forced: below BLOCK_MIN_DOFS the default is ARPACK), to
    the relative residual 1e-8: the check for missed copies runs, the eigenvalues equal the
    analytic spectrum's and LAPACK's to 1e-10, the eigenspaces LAPACK's to 1e-8."""
    from test_probes_modes import _fcc, _subspace_gaps

    from probes.modes import lowest_modes

    net, ref = _fcc(3)
    d = lowest_modes(net, count=30, return_vectors=True)
    s = lowest_modes(
        net,
        count=30,
        dense_max=0,
        seed=seed,
        tol=1e-8,
        return_vectors=True,
        eigensolver="block-lanczos",
    )
    assert d["method"] == "dense-eigh" and s["solver"]["eigensolver"] == "block-lanczos"
    assert s["max_relative_residual"] <= 1e-8
    assert s["solver"]["check_solves"] > 0
    np.testing.assert_allclose(s["eigenvalues"], ref[3:33], rtol=1e-10)
    np.testing.assert_allclose(s["eigenvalues"], d["eigenvalues"], rtol=1e-10)
    gaps = _subspace_gaps(s["_vectors"], d["_vectors"], d["eigenvalues"])
    assert len(gaps) >= 1 and gaps.max() < 1e-8


@pytest.mark.parametrize("factor", ["default", "scipy"])
def test_block_lanczos_dense_500_equals_arpack(factor, monkeypatch):
    """dense_500 (2952 free DOFs, Mindlin tangential stiffness): the block Lanczos and
    ARPACK's Lanczos on the same factorisation give the 20 lowest eigenvalues to 1e-10
    relative and the same eigenvectors (sin of the principal angles within each group of
    equal eigenvalues, bounded by residual / relative gap), with PARDISO and with the
    SciPy fallback factorisation (PROBES_FACTOR=scipy)."""
    from test_probes_modes import DENSE, _subspace_gaps

    from probes._load import load_state
    from probes.modes import lowest_modes
    from probes.network import contact_network

    if factor == "scipy":
        monkeypatch.setenv("PROBES_FACTOR", "scipy")
    elif solvers.factor_backend() != "pardiso":
        pytest.skip("the default factorisation is SciPy's here: the [scipy] case")
    net = contact_network(load_state(DENSE))
    a = lowest_modes(net, count=20, return_vectors=True, eigensolver="block-lanczos")
    b = lowest_modes(net, count=20, return_vectors=True, eigensolver="arpack")
    assert a["solver"]["eigensolver"] == "block-lanczos"
    assert b["solver"]["eigensolver"] == "arpack-lanczos"
    if factor == "scipy":
        assert a["solver"]["factorization"] == "scipy-splu"
    assert a["max_relative_residual"] <= 1e-6
    la, lb = np.array(a["eigenvalues"]), np.array(b["eigenvalues"])
    np.testing.assert_allclose(la, lb, rtol=1e-10)
    gap = np.min(np.diff(la) / la[1:])
    bound = 10 * max(a["max_relative_residual"], b["max_relative_residual"]) / gap
    assert np.all(_subspace_gaps(a["_vectors"], b["_vectors"], la) < bound)


def test_block_lanczos_refuses_indefinite_and_falls_back():
    """An indefinite D (one negative eigenvalue): the block Lanczos returns (None, None)
    (1/lambda of the negative lambda would be missed), as ARPACK's path does, and
    lowest_modes goes on to LOBPCG (test_probes_modes: unstable geometric modes)."""
    from probes.modes import _block_lanczos_shift_invert

    D, T, _ = _spd_with_null_space(1)
    C = D - 1.2 * sp.csr_matrix(np.eye(D.shape[0]) - T @ T.T)
    assert _block_lanczos_shift_invert(sp.csr_matrix(C), T, 8, 0, block=4) == (None, None)


def test_block_lanczos_falls_back_to_arpack_when_not_converged(monkeypatch):
    """A block Lanczos that does not converge within its basis (forced here; with PARDISO
    it happens to the fcc lattice's 30 lowest at the relative residual 1e-9: a set of more
    than 18 equal eigenvalues crossing the 30th) returns None with the factorisation;
    lowest_modes then runs ARPACK on it, whose answer is the analytic spectrum."""
    from test_probes_modes import _fcc

    from probes import modes

    net, ref = _fcc(3)
    monkeypatch.setattr(modes, "_block_krylov_ritz", lambda *a, **k: None)
    pb = modes._dynamical_matrix(net, False)
    got, inv = modes._block_lanczos_shift_invert(pb["D"], pb["T"], 30, 0, tol=1e-9)
    assert got is None and inv is not None
    s = modes.lowest_modes(net, count=30, dense_max=0, tol=1e-9, eigensolver="block-lanczos")
    assert s["solver"]["eigensolver"] == "arpack-lanczos"
    np.testing.assert_allclose(s["eigenvalues"], ref[3:33], rtol=1e-10)
