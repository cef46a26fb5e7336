"""The LOBPCG of the modes above the factorisation's reach (issue 23, stop 34): soft locking,
stopped when the wanted pairs are converged (not the guard vectors), against LAPACK on
matrices of known spectrum (a near-degenerate pair, a null space deflated, a negative
eigenvalue as in an unstable K(2)), over several seeds, and its fallback to scipy's."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from probes import modes


def _matrix(seed, spec_low, n=400, nt=3):
    """A sparse-stored symmetric matrix with the eigenvalues ``spec_low`` followed by a
    spread spectrum in [2, 600], on the complement of nt orthonormal columns T (its null
    space); its shifted inverse (D + 3 - lambda_min) ^ -1 as an inexact SPD
    preconditioner."""
    rng = np.random.default_rng(seed)
    Q = np.linalg.qr(rng.standard_normal((n, n)))[0]
    T, C = Q[:, :nt], Q[:, nt:]
    spec = np.sort(np.concatenate([spec_low, rng.uniform(2.0, 600.0, n - nt - len(spec_low))]))
    D = C @ np.diag(spec) @ C.T
    D = 0.5 * (D + D.T)
    M = np.linalg.inv(D + (3.0 - min(spec[0], 0.0)) * np.eye(n))
    return sp.csr_matrix(D), T, spec, lambda B: M @ B


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize(
    "spec_low",
    [[1.0, 1.0 + 1e-7, 1.3], [-0.5, 0.0, 1.0, 1.1]],
    ids=["near-degenerate", "indefinite"],
)
def test_lobpcg_equals_lapack(seed, spec_low):
    """The 12 lowest pairs (blocks of 24): eigenvalues equal to the known spectrum and to
    LAPACK's to 1e-10 of the largest of them (0 and a negative one included), relative
    residuals <= tol (or the round-off floor of a zero eigenvalue), vectors orthonormal
    and orthogonal to the deflated null space, well within maxiter."""
    D, T, spec, prec = _matrix(seed, spec_low)
    got = modes._lobpcg(D, T, prec, 12, seed, 1e-8, 200)
    assert got is not None
    lam, Y, k, its = got
    assert k == 24 and its < 100
    ref = np.linalg.eigh(D.toarray() + 1e4 * (T @ T.T))[0]
    scale = np.abs(spec[:12]).max()
    np.testing.assert_allclose(lam, spec[:12], rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(lam, ref[:12], rtol=0, atol=1e-10 * scale)
    r = np.linalg.norm(D @ Y - Y * lam, axis=0)
    assert np.all(r <= 1e-8 * np.maximum(np.abs(lam), 1e-3 * scale))
    assert np.abs(Y.T @ Y - np.eye(12)).max() < 1e-12
    assert np.abs(T.T @ Y).max() < 1e-10


def test_lobpcg_does_not_wait_for_the_guard_vectors(monkeypatch):
    """At the stop the 12 wanted pairs are converged and the guard vectors of the block
    (12 more) are not all: the stop test looks at the wanted ones only."""
    D, T, _, prec = _matrix(0, [1.0, 1.0 + 1e-7, 1.3])
    seen = []
    test = modes._lobpcg_converged
    monkeypatch.setattr(modes, "_lobpcg_converged", lambda *a: seen.append(test(*a)) or seen[-1])
    assert modes._lobpcg(D, T, prec, 12, 0, 1e-8, 200) is not None
    assert seen[-1][:12].all() and not seen[-1][12:].all()


def test_lobpcg_falls_back_to_scipy(monkeypatch):
    """Should the soft-locking LOBPCG not converge, scipy's runs (reported as "scipy"),
    with the same eigenvalues: the fcc lattice's 12 equal lowest modes, analytic."""
    from test_probes_modes import _fcc

    net, ref = _fcc(3)
    monkeypatch.setattr(modes, "_lobpcg", lambda *a: None)
    r = modes.lowest_modes(net, count=12, dense_max=0, factor_max=0)
    assert r["solver"]["lobpcg"] == "scipy" and r["max_relative_residual"] <= 1e-6
    np.testing.assert_allclose(r["eigenvalues"], ref[3:15], rtol=1e-10)


@pytest.mark.parametrize("cond", [1.0, 1e3, 1e5, 1e9])
def test_orthonormalised_keeps_the_span(cond):
    """LOBPCG's X made orthonormal (Cholesky QR, twice when X is not orthonormal already;
    Householder QR when its Gram matrix is ill-conditioned, here at cond 1e9): orthonormal
    to 1e-12 and spanning the columns given (the projection of each onto the result
    returns it)."""
    rng = np.random.default_rng(3)
    U = np.linalg.qr(rng.standard_normal((500, 12)))[0]
    X = (
        U
        @ np.diag(np.geomspace(1.0, 1.0 / cond, 12))
        @ np.linalg.qr(rng.standard_normal((12, 12)))[0]
    )
    Q = modes._orthonormalised(X)
    assert Q.shape == X.shape
    assert np.abs(Q.T @ Q - np.eye(12)).max() < 1e-12
    assert np.abs(X - Q @ (Q.T @ X)).max() < 1e-12 * np.abs(X).max()
