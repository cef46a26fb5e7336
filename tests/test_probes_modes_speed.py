"""The cheaper block Lanczos of the modes (issue 23): the residual product D Qn only once its
lower bound allows convergence (``RESIDUAL_GATE``), against numpy.linalg.eigh and against
the old behaviour (the product at every block), over several seeds; and why the second
Gram-Schmidt pass stays (one pass loses orthogonality and does not converge)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from probes import modes


def _spd(seed, n=300, nt=3):
    """A sparse-stored SPD matrix on the complement of nt orthonormal columns T (its null
    space), a spread spectrum with a near-degenerate pair among the lowest."""
    rng = np.random.default_rng(seed)
    Q = np.linalg.qr(rng.standard_normal((n, n)))[0]
    T, C = Q[:, :nt], Q[:, nt:]
    spec = np.sort(np.concatenate([[1.0, 1.0 + 1e-7], rng.uniform(1.2, 500.0, n - nt - 2)]))
    D = C @ np.diag(spec) @ C.T
    return sp.csr_matrix(0.5 * (D + D.T)), T, spec


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_block_lanczos_gated_equals_dense_eigh(seed):
    """Block Lanczos (blocks of 8) with the gated residual: the 20 lowest eigenvalues
    equal LAPACK's to 1e-10 relative, the eigenvectors orthonormal to 1e-12 and
    orthogonal to the null space, residual <= tol."""
    D, T, spec = _spd(seed)
    got, _ = modes._block_lanczos_shift_invert(D, T, 20, seed, tol=1e-9, block=8)
    assert got is not None
    lam, Y, info = got
    ref = np.linalg.eigh(D.toarray() + 1e4 * (T @ T.T))[0]
    np.testing.assert_allclose(lam, ref[:20], rtol=1e-10)
    np.testing.assert_allclose(lam, spec[:20], rtol=1e-10)
    assert np.abs(Y.T @ Y - np.eye(20)).max() < 1e-12
    assert np.abs(T.T @ Y).max() < 1e-10
    assert modes._relative_residuals(D, lam, Y).max() <= 1e-9


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gated_residual_matches_the_old_steps(seed, monkeypatch):
    """The same blocks, solves and eigenvalues (to 1e-10) as the old steps, D Qn at every
    block (RESIDUAL_GATE infinite): a gate that skipped a converged block would take more
    blocks."""
    D, T, _ = _spd(seed)
    new, _ = modes._block_lanczos_shift_invert(D, T, 20, seed, tol=1e-8, block=8)
    monkeypatch.setattr(modes, "RESIDUAL_GATE", np.inf)
    old, _ = modes._block_lanczos_shift_invert(D, T, 20, seed, tol=1e-8, block=8)
    assert new[2]["blocks"] == old[2]["blocks"] and new[2]["solves"] == old[2]["solves"]
    np.testing.assert_allclose(new[0], old[0], rtol=1e-10)


def _one_pass_block(inv, V, m, b_last, Y0):
    """_krylov_block with one classical Gram-Schmidt pass (the rejected shortcut)."""
    W = inv(V[:, m - b_last : m])
    C = V[:, :m].T @ W
    W -= V[:, :m] @ C
    Qn, R = np.linalg.qr(W)
    return C, Qn, R


@pytest.mark.parametrize("seed", [0, 1])
def test_block_basis_stays_orthogonal_where_one_pass_does_not(seed, monkeypatch):
    """Every new block of the block Lanczos is orthogonal to the basis to 1e-12 over a run
    that goes deep into the spectrum (relative residual 1e-9 on the matrices above). With
    one Gram-Schmidt pass the loss of orthogonality grows block by block (A amplifies the
    round-off left along converged Ritz vectors) past 1e-6: the second pass is needed."""
    D, T, _ = _spd(seed)
    inv, _ = modes._exact_inverse(D, T)
    X = inv.project(np.random.default_rng(seed).standard_normal((D.shape[0], 8)))
    for block, bound in [(modes._krylov_block, 1e-12), (_one_pass_block, None)]:
        worst = []

        def recording(inv, V, m, b_last, Y0, block=block, worst=worst):
            C, Qn, R = block(inv, V, m, b_last, Y0)
            worst.append(float(np.abs(V[:, :m].T @ Qn).max()))
            return C, Qn, R

        monkeypatch.setattr(modes, "_krylov_block", recording)
        modes._block_krylov_ritz(D, inv, X, 20, 1e-9, 240)
        if bound is not None:
            assert max(worst) < bound
        else:
            assert max(worst) > 1e-6


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lobpcg_single_precision_cycle_equals_analytic(seed):
    """LOBPCG + AMG with the single-precision V-cycle (AMG_DTYPE, the path above
    FACTOR_MAX, forced here) in blocks of twice the count: the fcc lattice's 12 equal
    lowest modes give the analytic eigenvalues to 1e-10 relative, residuals <= 1e-6."""
    from test_probes_modes import _fcc

    net, ref = _fcc(3)
    r = modes.lowest_modes(net, count=12, dense_max=0, factor_max=0, seed=seed)
    assert r["method"] == "lobpcg-amg" and r["solver"]["amg_precision"] == "float32"
    assert r["solver"]["block_size"] == 24  # modes._lobpcg_block: 12 + max(5, 12)
    assert r["solver"]["lobpcg"] == "soft-locking"  # not the fallback
    assert r["max_relative_residual"] <= 1e-6
    np.testing.assert_allclose(r["eigenvalues"], ref[3:15], rtol=1e-10)


def test_lobpcg_cycle_precision_does_not_change_the_modes(monkeypatch):
    """dense_500 with central forces (1476 free DOFs): the 8 lowest eigenvalues with the
    V-cycle in single precision equal LAPACK's and those with the cycle in double (the old
    path) to 1e-10: only the preconditioner's quality depends on its precision."""
    from test_probes_modes import DENSE

    from probes._load import load_state
    from probes.network import contact_network

    net = contact_network(load_state(DENSE), "none")
    d = modes.lowest_modes(net, count=8)
    a = modes.lowest_modes(net, count=8, dense_max=0, factor_max=0)
    monkeypatch.setattr(modes, "AMG_DTYPE", np.float64)
    b = modes.lowest_modes(net, count=8, dense_max=0, factor_max=0)
    assert (a["solver"]["amg_precision"], b["solver"]["amg_precision"]) == ("float32", "float64")
    assert d["method"] == "dense-eigh" and a["max_relative_residual"] <= 1e-6
    np.testing.assert_allclose(a["eigenvalues"], d["eigenvalues"], rtol=1e-10)
    np.testing.assert_allclose(a["eigenvalues"], b["eigenvalues"], rtol=1e-10)
