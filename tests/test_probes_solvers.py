"""Solvers (probes.solvers), tiling, contact-history matching, elastoplastic contact
stiffness."""

import numpy as np
import pytest
import scipy.sparse as sp
from helpers import shared_data  # noqa: E402

from openmm_gran.state.state import Contacts
from probes import lattices
from probes._load import load_state
from probes.moduli import compute_moduli
from probes.network import contact_network
from probes.solvers import SolveError, block_pcg, solve_spd
from probes.stiffness import contact_stiffness

DENSE = shared_data("dense_500.h5")


def test_tiled_packing_has_the_same_moduli_amg():
    """dense_500 tiled 2x2x2 (N = 4000, AMG-PCG path) is the same periodic medium: same C."""
    st = load_state(DENSE)
    m1 = compute_moduli(contact_network(st))
    t = lattices.tile(st, (2, 2, 2))
    assert t.n == 4000 and np.allclose(t.lengths, 2 * st.lengths)
    net = contact_network(t)
    assert net.active.sum() == 8 * contact_network(st).active.sum()
    m8 = compute_moduli(net)
    assert m8["solver"]["method"] == "amg-pcg" and m8["solver"]["relative_residual"] < 1e-6
    np.testing.assert_allclose(m8["C"], m1["C"], rtol=1e-6, atol=1e-7 * np.abs(m1["C"]).max())


def test_block_pcg_checks_convergence():
    rng = np.random.default_rng(0)
    n = 200
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    A = sp.csr_matrix((Q * np.logspace(0, 4, n)) @ Q.T)
    B = rng.normal(size=(n, 3))
    X, its, res = block_pcg(A, B, lambda r: r, rtol=1e-10, maxiter=1000)
    assert np.all(res < 1e-9) and np.allclose(A @ X, B, atol=1e-8 * np.abs(B).max())
    # not enough iterations: the residual says so
    _, _, res = block_pcg(A, B, lambda r: r, rtol=1e-10, maxiter=5)
    assert np.all(res > 1e-6)


def test_solve_spd_refuses_singular():
    A = sp.diags([1.0, 2.0, 0.0, 3.0]).tocsr()
    with pytest.raises(SolveError):
        solve_spd(A, np.ones((4, 1)), direct_max=100)
    with pytest.raises(SolveError):
        solve_spd(A, np.ones((4, 1)), direct_max=0)


def test_contact_history_matched_to_contacts():
    st = lattices.fcc(1, tangential="mindlin")
    net0 = contact_network(st)
    c = [3, 7]
    f = np.array([[1e-3, 2e-3, 3e-3], [0.0, 0.0, 5e-3]])
    # history lists contact 3, 7 and one pair that is not in contact (ignored)
    st.contacts = Contacts(
        pairs=np.array([[net0.i[c[1]], net0.j[c[1]]], [0, 0], [net0.i[c[0]], net0.j[c[0]]]]),
        image=np.array([net0.image[c[1]], [5, 5, 5], net0.image[c[0]]]),
        tangential_force=np.array([f[1], [9.0, 9, 9], f[0]]),
    )
    net = contact_network(st)
    for k, fk in zip(c, f):
        n = net.normal[k]
        np.testing.assert_allclose(net.ft[k], fk - np.dot(fk, n) * n)
    others = np.setdiff1d(np.arange(net.nc), c)
    assert not net.ft[others].any()


def test_elastoplastic_contact_stiffness():
    """A contact at the Coulomb limit loaded further in the sliding direction: dF_T.t1 =
    mu dF_N (row (mu K_N, 0, 0)); unloading (or not at the limit): elastic."""
    st = lattices.fcc(1, tangential="mindlin")
    net = contact_network(st)
    n = net.normal[0]
    t = np.cross(n, [1.0, 0, 0]) if abs(n[0]) < 0.9 else np.cross(n, [0, 1.0, 0])
    t /= np.linalg.norm(t)
    net.ft[0] = net.friction * net.fn[0] * t  # contact 0 at the limit
    nc = net.nc
    dU = np.zeros((nc, 3))
    dU[:, 1] = 1e-9  # slip along t1 everywhere
    K = contact_stiffness(net, dU=dU.ravel()).toarray()
    kn, kt = net.kn, net.kt
    assert K[1, 1] == 0 and K[1, 0] == pytest.approx(net.friction * kn[0])
    assert K[2, 2] == pytest.approx(kt[0])
    assert K[4, 4] == pytest.approx(kt[1]) and K[4, 3] == 0  # elastic contact
    dU[0, 1] = -1e-9  # unloading: elastic again
    K = contact_stiffness(net, dU=dU.ravel()).toarray()
    assert K[1, 1] == pytest.approx(kt[0]) and K[1, 0] == 0


def _grain_block():
    """Kuu of dense_500 (free grain DOFs of the pinned K(1), strain pinned out) and the
    right-hand sides -Kue of the moduli."""
    from probes.moduli import structural_blocks
    from probes.network import pin

    net = contact_network(load_state(DENSE))
    Kuu, Kue, _, _ = structural_blocks(net, pin(net, strain=True))
    return Kuu, -Kue


def _backends():
    from probes import solvers

    return ["scipy-splu"] + (["pardiso"] if solvers.factor_backend() == "pardiso" else [])


def test_spd_factor_solves_the_grain_block():
    """SpdFactor (each available backend) solves the dense_500 grain block: residual at
    round-off, the same X as a dense Cholesky (LAPACK) written here, vectors and blocks."""
    import scipy.linalg as sla

    from probes.solvers import SpdFactor

    A, B = _grain_block()
    X_ref = sla.cho_solve(sla.cho_factor(A.toarray()), B)
    for be in _backends():
        f = SpdFactor(A, backend=be)
        assert f.backend == be and f.positive_definite
        X = f.solve(B)
        assert np.linalg.norm(A @ X - B) < 1e-13 * np.linalg.norm(B)
        assert np.abs(X - X_ref).max() < 1e-10 * np.abs(X_ref).max()
        np.testing.assert_allclose(f.solve(B[:, 2]), X[:, 2], rtol=0, atol=1e-12 * np.abs(X).max())


def test_spd_factor_backends_agree(monkeypatch):
    """PARDISO's Cholesky and the SciPy fallback give the same solutions to 1e-10 (each
    backend named, whatever PROBES_FACTOR a run of the suite sets)."""
    pytest.importorskip("pypardiso")
    monkeypatch.delenv("PROBES_FACTOR", raising=False)
    from probes.solvers import SpdFactor

    A, B = _grain_block()
    Xp = SpdFactor(A, backend="pardiso").solve(B)
    Xs = SpdFactor(A, backend="scipy-splu").solve(B)
    assert np.abs(Xp - Xs).max() < 1e-10 * np.abs(Xs).max()


def test_spd_factor_singular_and_indefinite():
    """A singular matrix is a RuntimeError, as splu; an indefinite one is solved (LU
    without pivoting, as before) and reported not positive definite (pivot signs)."""
    from probes.solvers import SpdFactor

    for be in _backends():
        with pytest.raises(RuntimeError):
            SpdFactor(sp.diags([1.0, 2.0, 0.0, 3.0]).tocsr(), backend=be)
        rng = np.random.default_rng(3)
        Q, _ = np.linalg.qr(rng.normal(size=(30, 30)))
        A = sp.csr_matrix((Q * np.r_[-1.0, np.linspace(1, 5, 29)]) @ Q.T)
        f = SpdFactor(A, backend=be)
        assert not f.positive_definite and f.backend == "scipy-splu"
        b = rng.normal(size=30)
        np.testing.assert_allclose(A @ f.solve(b), b, atol=1e-10)
        g = SpdFactor(sp.csr_matrix((Q * np.linspace(1, 5, 30)) @ Q.T), backend=be)
        assert g.positive_definite and g.backend == be


def test_bordered_lu_equals_whole_solve():
    """BorderedLU of a stress-controlled K (dense strain rows and columns): the solution of
    a dense solve of the whole matrix, and the Schur complement k - L^T Kt^-1 L written
    here, with each backend."""
    from probes import solvers
    from probes.network import pin
    from probes.rigidity import rigidity_matrix

    net = contact_network(load_state(DENSE))
    pinning = pin(net, strain=True)
    Gf = sp.csr_matrix(rigidity_matrix(net, pinning.layout) @ pinning.basis)
    K = sp.csr_matrix(Gf.T @ contact_stiffness(net) @ Gf)
    sc = pinning.strain_cols
    Kd = K.toarray()
    rng = np.random.default_rng(5)
    F = rng.normal(size=(K.shape[0], 2))
    X_ref = np.linalg.solve(Kd, F)
    ii = np.setdiff1d(np.arange(K.shape[0]), sc)
    S_ref = Kd[np.ix_(sc, sc)] - Kd[np.ix_(sc, ii)] @ np.linalg.solve(
        Kd[np.ix_(ii, ii)], Kd[np.ix_(ii, sc)]
    )
    for be in _backends():
        saved = list(solvers._PARDISO)
        if be == "scipy-splu":
            solvers._PARDISO[:] = [None]
        try:
            lu = solvers.BorderedLU(K, sc)
        finally:
            solvers._PARDISO[:] = saved
        assert lu.lu.backend == be
        np.testing.assert_allclose(lu.schur, S_ref, rtol=1e-9, atol=1e-10 * np.abs(S_ref).max())
        X = lu.solve(F)
        assert np.abs(X - X_ref).max() < 1e-9 * np.abs(X_ref).max()
        np.testing.assert_allclose(lu.solve(F[:, 0]), X[:, 0], rtol=0, atol=1e-12 * np.abs(X).max())
