"""Eigenmodes and stability of the pinned contact network ([Roux-lectures-1], "Stiffness matrix
and stability"; issue 3 "Eigenmodes").

The cell is held fixed (no strain DOFs). With K the pinned stiffness matrix (K(1), plus K(2)
with ``geometric``) and M the diagonal mass matrix (m_i for translations, I_i = (2/5) m_i R_i^2
for rotations of spheres, I_i = m_i R_i^2 / 2 about z for disks in 2D, m_i then a mass per
unit thickness), the modes solve K x = lambda M x, i.e. the dynamical matrix
D = M^-1/2 K_s M^-1/2 (K_s = (K + K^T)/2, the symmetric part: K(2) is not symmetric when
tangential forces are present; the asymmetry is reported) has eigenvalues lambda = omega^2
(s^-2). By Sylvester's law of inertia D and K_s have the same number of negative eigenvalues,
so the smallest lambda gives the stability verdict: K_s positive definite means a positive
second-order work dU.K.dU for every increment of the free DOFs ("stable"), a negative
lambda_min an unstable direction (its eigenvector).

Solvers: dense LAPACK eigh (all eigenvalues, so the full density of states) up to
``dense_max`` DOFs. Above, up to ``factor_max`` DOFs (default :data:`FACTOR_MAX`, per
factorisation backend), shift-invert at 0 ("shift-invert"): D is factorised exactly
(:class:`probes.solvers.SpdFactor`: PARDISO's supernodal Cholesky when pypardiso is
installed, else SuperLU), with the deflated translations grounded
(:class:`_FactorisedInverse`), and the lowest modes are the largest eigenvalues of D^+,
found from :data:`BLOCK_MIN_DOFS` free DOFs by a block Lanczos whose solves are blocks of
:data:`BLOCK_SIZE` right-hand sides (:func:`_block_lanczos_shift_invert`, "block-lanczos"),
below (and should it fail) by ARPACK's implicitly restarted Lanczos (scipy ``eigsh``),
each followed by a deflated pass that finds the copies of degenerate eigenvalues its start
block misses (:func:`_block_missed_copies`, :func:`_missed_copies`); should that fail, by
a restarted block Krylov method with Rayleigh-Ritz on D (:func:`_shift_invert`). When D
does not factorise as positive definite (K(2) of an unstable state: indefinite;
mechanisms: singular), or above ``factor_max``,
LOBPCG (scipy) on D, preconditioned by the exact factorisation of K(1) when it exists
("lobpcg-direct"), else by the smoothed-aggregation V-cycle of :mod:`probes.solvers` built
on K(1) with the aggregates' rigid-body modes ("lobpcg-amg"). Every returned pair is
checked: relative residual ||D y - lambda y|| / (|lambda| ||y||), reported, and the command
fails when it exceeds 1e-4.

Participation ratio of a mode (mass-weighted vector y, e_g = sum of y^2 over the DOFs of
grain g, over the N_g grains having free DOFs): PR = (sum e_g)^2 / (N_g sum e_g^2), 1 for a
uniform motion, ~1/N_g for one grain.

Command line: ``python -m probes.modes STATE.h5 --json [--count 20] [--geometric]
[--tangential mindlin|none] [--rrd FILE [--overwrite]]``; the rerun file holds the grains
and, for each mode, the translations as arrows on the grains (Recorder.log_vectors).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .network import Pinning, ProbeNetwork, pin, tangential_name
from .rigidity import rigidity_matrix
from .solvers import (
    AmgPreconditioner,
    SolveError,
    SpdFactor,
    factor_backend,
    grain_aggregates,
    grain_of_free_dofs,
    rigid_body_modes,
)
from .stiffness import geometric_stiffness, structural_stiffness

if TYPE_CHECKING:  # the annotations only
    from pathlib import Path


def pinned_stiffness(
    net: ProbeNetwork, geometric: bool = False, pinning: Pinning | None = None
) -> tuple[sp.csr_matrix, sp.csr_matrix, Pinning]:
    """(K1_free, K_free, pinning) at fixed cell: K(1) and the matrix analysed (K(1) or
    K(1) + K(2)) restricted to the free DOFs."""
    pinning = pinning or pin(net, strain=False, pin_translation=False)
    lay = pinning.layout
    P = pinning.basis
    K1 = structural_stiffness(net, lay, rigidity_matrix(net, lay))
    K1f = sp.csr_matrix(P.T @ K1 @ P)
    Kf = K1f
    if geometric:
        Kf = sp.csr_matrix(K1f + P.T @ geometric_stiffness(net, lay) @ P)
    return K1f, Kf, pinning


#: moment of inertia I = c m R^2 of a grain, per dimension: sphere 2/5, disk 1/2 (about z)
INERTIA_FACTOR = {3: 0.4, 2: 0.5}


def grain_masses(net: ProbeNetwork) -> np.ndarray:
    """(N,) masses (kg): ``net.mass``, or from the density (3D spheres only; a 2D network
    must carry its masses, per unit thickness)."""
    if net.mass is not None:
        return np.asarray(net.mass, float)
    if net.dimension != 3:
        raise ValueError(
            "modes: a 2D network needs its grain masses (net.mass, kg per unit thickness)"
        )
    return net.density * 4 / 3 * np.pi * net.radius**3


def free_masses(net: ProbeNetwork, pinning: Pinning) -> np.ndarray:
    """Diagonal of P^T M P (exact: every column of P lives on one grain, unit norm, and the
    rotational inertia of a sphere is isotropic; a disk has one rotation)."""
    lay = pinning.layout
    m = grain_masses(net)
    full = np.zeros(lay.size)
    full[: lay.rot0] = np.repeat(m, lay.n_trans)
    if lay.rotations:
        full[lay.rot0 : lay.strain0] = np.repeat(
            INERTIA_FACTOR[lay.dimension] * m * net.radius**2, lay.n_rot
        )
    P = sp.csr_matrix(pinning.basis)
    return np.asarray(P.multiply(P).T @ full).ravel()


def participation_ratios(Y: np.ndarray, grain: np.ndarray) -> np.ndarray:
    """PR of each column of Y (mass-weighted modes), DOFs grouped by ``grain``."""
    g, inv = np.unique(grain, return_inverse=True)
    e = np.zeros((len(g), Y.shape[1]))
    np.add.at(e, inv, Y**2)
    return (e.sum(0) ** 2) / (len(g) * np.maximum((e**2).sum(0), 1e-300))


def density_of_states(omega: np.ndarray, bins: int = 40) -> dict:
    """Histogram of the angular frequencies omega (rad/s), normalised to unit integral."""
    w = np.asarray(omega)
    if w.size == 0:
        return dict(bin_edges=[], density=[])
    lo, hi = float(w.min()), float(w.max())
    if hi - lo <= 1e-6 * max(abs(hi), 1e-300):  # one (degenerate) frequency
        lo, hi = lo * (1 - 1e-6), hi * (1 + 1e-6) + 1e-300
    hist, edges = np.histogram(w, bins=bins, range=(lo, hi), density=True)
    return dict(bin_edges=edges.tolist(), density=hist.tolist())


#: default ``factor_max`` of :func:`lowest_modes` (free DOFs up to which the lowest modes are
#: found by shift-invert Lanczos on an exact factorisation), per factorisation backend
#: (:func:`probes.solvers.factor_backend`), from the measurements of docs/PERFORMANCE.md
#: (issue 23): PARDISO's Cholesky of the N = 4000 packing (23,610 DOFs) costs a fraction of
#: LOBPCG + AMG; SciPy's SuperLU fills far more (45 M entries there, minutes), so it is used
#: only up to about 1000 grains.
FACTOR_MAX = {"pardiso": 60000, "scipy-splu": 8000}

#: block size of the block Lanczos shift-invert (:func:`_block_lanczos_shift_invert`): at
#: N = 4000 (23,613 DOFs, PARDISO, one thread) blocks of 4, 8, 16, 24 needed 152, 200, 288,
#: 360 solves for the 20 lowest modes, 2.39, 2.26, 2.51, 3.26 s (docs/PERFORMANCE.md)
BLOCK_SIZE = 8

#: fewest free DOFs for which the default shift-invert is the block Lanczos: at N = 500
#: (2952 DOFs) ARPACK's fewer solves win (184 vectors, 0.20 s for the 20 lowest modes,
#: against 224 in blocks of 8, 0.25-0.29 s); at N = 4000 (23,613) the blocks do
#: (docs/PERFORMANCE.md)
BLOCK_MIN_DOFS = 10000


class _FactorisedInverse:
    """Exact inverse of the mass-weighted pinned stiffness D1 on the complement of the
    deflated translations T (orthonormal columns spanning its null space, possibly none):
    x = Q D1^+ Q b with Q = 1 - T T^T. D1 is factorised with d DOFs S removed ("grounded",
    S the rows of T picked by a pivoted QR, T_S non-singular): the grounded matrix is
    positive definite when the null space of D1 is span(T), and for b orthogonal to T its
    solution padded with zeros on S solves D1 z = b exactly (the residual lives on S and is
    orthogonal to T, so T_S^T r_S = 0, r_S = 0). Used as the preconditioner of LOBPCG: the
    exact inverse makes each iteration a block inverse iteration (shift-invert at 0)."""

    def __init__(self, D1, T):
        import scipy.linalg as sla

        t0 = time.perf_counter()
        n = D1.shape[0]
        self.T = T
        keep = np.ones(n, bool)
        if T.shape[1]:
            _, _, piv = sla.qr(T.T, mode="economic", pivoting=True)
            keep[piv[: T.shape[1]]] = False
        self.keep = np.flatnonzero(keep)
        D1 = sp.csr_matrix(D1)
        self.factor = SpdFactor(D1[self.keep][:, self.keep])
        self.n = n
        self.info = dict(
            factorization=self.factor.backend,
            factor_entries=self.factor.factor_entries,
            grounded_dofs=int(n - len(self.keep)),
            factor_seconds=time.perf_counter() - t0,
        )

    def project(self, B: np.ndarray) -> np.ndarray:
        """B with its components along the deflated translations removed, Q B."""
        return B - self.T @ (self.T.T @ B) if self.T.shape[1] else B

    def __call__(self, b):
        b = np.asarray(b, float)
        one = b.ndim == 1
        B = b[:, None] if one else b
        T = self.T
        if T.shape[1]:
            B = B - T @ (T.T @ B)
        Z = np.zeros_like(B)
        Z[self.keep] = self.factor.solve(B[self.keep])
        if T.shape[1]:
            Z -= T @ (T.T @ Z)
        return Z[:, 0] if one else Z


def _relative_residuals(D, lam, Y) -> np.ndarray:
    """||D y - lambda y|| / |lambda| (-) of each pair (lam[k], Y[:, k]): the acceptance
    test of every iterative method here (:func:`_accepted`)."""
    return np.linalg.norm(D @ Y - Y * lam, axis=0) / np.maximum(np.abs(lam), 1e-300)


def _accepted(D, lam, Y, tol) -> bool:
    """Every pair's relative residual (:func:`_relative_residuals`) finite and <= ``tol``."""
    res = _relative_residuals(D, lam, Y)
    return bool(np.all(np.isfinite(res)) and res.max() <= tol)


def _exact_inverse(D, T, inv=None):
    """(inv, ok): ``inv`` or a new :class:`_FactorisedInverse` of D on the complement of T
    (None when D does not factorise), and whether it is positive definite (when it is not,
    1/lambda of a negative lambda would be missed: the shift-invert methods give up)."""
    if inv is None:
        try:
            inv = _FactorisedInverse(D, T)
        except RuntimeError:
            return None, False
    return inv, bool(inv.factor.positive_definite)


def _shift_invert(D, T, count, seed, tol=1e-8, steps=None, max_cycles=60, inv=None):
    """Lowest ``count`` eigenpairs of D on the complement of T by block shift-invert at 0:
    block Krylov subspaces [X, D^+ X, ..., (D^+)^steps X] (steps 8) of the exact D^+
    (:class:`_FactorisedInverse`), Rayleigh-Ritz with D on each, restarted from the lowest
    Ritz vectors (block size count + max(5, count/2), as LOBPCG's: a degenerate eigenvalue
    of any multiplicity up to it is found, which a single-vector Lanczos may miss), until
    every relative residual ||D y - lambda y|| / |lambda| <= ``tol``. None when D (grounded)
    does not factorise as positive definite (singular: mechanisms; with K(2), indefinite:
    unstable) or does not converge, left to LOBPCG. ``inv``: the factorisation of D if
    made already (by the Lanczos methods). Returns (lambda, Y, info)."""
    import scipy.linalg as sla

    t0 = time.perf_counter()
    inv, ok = _exact_inverse(D, T, inv)
    if not ok:
        return None
    n = D.shape[0]
    b = count + max(5, count // 2)
    if steps is None:  # Krylov depth 8, fewer where the basis would pass ~400 MB
        steps = int(max(2, min(8, 400e6 / (8.0 * b * n) - 1)))
    if (steps + 1) * b > n - T.shape[1]:
        return None
    rng = np.random.default_rng(seed)
    X = inv(rng.standard_normal((n, b)))
    solves = 1
    for cycle in range(1, max_cycles + 1):  # noqa: B007 (reported after the loop)
        blocks = [sla.qr(X, mode="economic")[0]]
        for _ in range(steps):
            W = inv(blocks[-1])
            solves += 1
            for _ in range(2):  # block Gram-Schmidt, twice
                for Q in blocks:
                    W -= Q @ (Q.T @ W)
            blocks.append(sla.qr(W, mode="economic")[0])
        V = np.hstack(blocks)
        H = V.T @ (D @ V)
        theta, S = np.linalg.eigh(0.5 * (H + H.T))
        X = V @ S[:, :b]
        lam = theta[:count]
        Y = X[:, :count]
        res = _relative_residuals(D, lam, Y)
        if res.max() <= tol:
            break
    else:
        return None
    info = dict(
        inv.info,
        method="shift-invert",
        block_size=int(b),
        krylov_steps=steps,
        cycles=cycle,
        block_solves=solves,
        shift_invert_tol=tol,
        eigen_seconds=time.perf_counter() - t0,
    )
    return lam, Y, info


def _missed_copies(D, apply, lam, Y, count, rng, tol, detect_tol=1e-3):
    """Copies of degenerate eigenvalues that single-vector Lanczos missed (in exact
    arithmetic its Krylov space holds one direction per eigenspace; in floating point it
    finds most copies, not always all: fcc lattices, tests). ARPACK is run again on D^+
    deflated by the pairs found, (1 - Y Y^T) D^+ (1 - Y Y^T), for its largest value 1/mu to
    ``detect_tol``: the largest value of an operator is the one Lanczos finds first, and a
    missed pair would be it. mu below (1 + 10 ``detect_tol``) times the ``count``-th lambda
    flags a missed pair; the 3 largest values are then computed to ``tol``, those with
    mu <= lambda_count (1 + 1e-9) added to the basis (Rayleigh-Ritz of D on it), and the
    test repeated until nothing is flagged. Returns (lambda, Y, rounds)."""
    for rounds in range(1, count + 1):

        def deflated(b, Y=Y):
            b = b - Y @ (Y.T @ b)
            z = apply(b)
            return z - Y @ (Y.T @ z)

        op = spla.LinearOperator(D.shape, matvec=deflated, dtype=float)
        v0 = deflated(rng.standard_normal(D.shape[0]))
        cut = np.sort(lam)[count - 1]
        nu = spla.eigsh(op, k=1, which="LA", v0=v0, tol=detect_tol, return_eigenvectors=False)
        flagged = int(np.sum(nu * cut * (1 + 10 * detect_tol) > 1.0))
        if not flagged:
            return lam, Y, rounds
        nu, Z = spla.eigsh(op, k=flagged + 2, which="LA", v0=v0, tol=tol)
        new = nu * cut * (1 + 1e-9) >= 1.0
        if not new.any():
            return lam, Y, rounds
        Z = Z[:, new] - Y @ (Y.T @ Z[:, new])
        V = np.hstack([Y, np.linalg.qr(Z)[0]])
        theta, S = np.linalg.eigh(V.T @ (D @ V))
        lam, Y = theta, V @ S
    return lam, Y, rounds


#: the residual ||D y - lambda y|| / lambda of the block Lanczos' Ritz pairs costs a product
#: D Qn; it is skipped while its lower bound lambda_1 ||R s_last|| exceeds RESIDUAL_GATE
#: times the tolerance (at N = 4000: 4 products instead of 23, the same blocks and pairs)
RESIDUAL_GATE = 2.0


def _krylov_block(inv, V, m, b_last, Y0):
    """The next block of a block Lanczos on A = D^+: W = A Q (Q = V[:, m - b_last : m], the
    last block), projected off ``Y0`` (if any), orthogonalised against V[:, :m] twice
    (classical block Gram-Schmidt; one pass is not enough: A amplifies the round-off left
    along the converged Ritz vectors, the loss of orthogonality grew 2-4x per block in
    tests/test_probes_modes_speed.py) and QR-orthonormalised, directions below 1e-10 of the
    block dropped. Returns (C = V^T A Q, the new block Qn, R with A Q = V C + Qn R)."""
    W = inv(V[:, m - b_last : m])
    if Y0 is not None:
        W -= Y0 @ (Y0.T @ W)
    Vm = V[:, :m]
    C = Vm.T @ W
    W -= Vm @ C
    C2 = Vm.T @ W
    W -= Vm @ C2
    Qn, R = np.linalg.qr(W)
    keep = np.abs(np.diag(R)) > 1e-10 * max(float(np.abs(R).max()), 1e-300)
    return C + C2, Qn[:, keep], R[keep]


def _block_krylov_ritz(D, inv, X, count, tol, max_dim, Y0=None, on_d=True):
    """Block Lanczos (block Krylov) for the ``count`` largest eigenvalues mu = 1/lambda of
    A = D^+ (``inv``, applied to blocks), i.e. the lowest lambda of D, on the complement of
    the translations (and of the orthonormal columns ``Y0`` when given): the basis V is
    [X, A X, A^2 X, ...], fully reorthogonalised (:func:`_krylov_block`), with
    Rayleigh-Ritz of A on it (H = V^T A V from the Gram-Schmidt coefficients). The residual
    of a Ritz pair of D (lambda = 1/mu, y = V s) is known without forming y: A y - mu y =
    Qn R s_last, so D y - lambda y = -lambda D Qn R s_last, ||D y - lambda y|| / lambda =
    ||(D Qn) R s_last||; it is at least lambda_1 ||R s_last|| (Qn is orthogonal to T), so
    D Qn is formed only once max ||R s_last|| / mu_1 <= :data:`RESIDUAL_GATE` ``tol``
    (mu_1: the largest Ritz value, 1/lambda_1 once converged; the factor covers its error;
    a product skipped wrongly can only add blocks, never accept a pair).
    When the ``count`` of them are below ``tol``, y is formed,
    Rayleigh-Ritz of D on the ``count`` vectors, and the residuals computed again on D
    itself. Returns (lambda, Y, blocks, solves) or None when the basis would pass
    ``max_dim`` columns or the Krylov space is exhausted. ``on_d`` False: the criterion is
    the residual of A, ||A y - mu y|| = ||R s_last|| <= ``tol`` mu (an eigenvalue of A
    within ``tol`` mu of mu), and Y is None (the eigenvalues only, for detection)."""
    n = D.shape[0]
    V, H = np.empty((n, max_dim), order="F"), np.zeros((max_dim, max_dim))
    if Y0 is not None:
        X = X - Y0 @ (Y0.T @ X)
    Q = np.linalg.qr(X)[0]
    m = b = Q.shape[1]
    V[:, :m] = Q
    blocks = solves = 0
    while True:
        C, Qn, R = _krylov_block(inv, V, m, b, Y0)
        blocks, solves = blocks + 1, solves + b
        H[:m, m - b : m] = C
        Hm = H[:m, :m]
        mu, S = np.linalg.eigh(0.5 * (Hm + Hm.T))
        mu, S = mu[::-1][:count], S[:, ::-1][:, :count]
        if len(mu) == count and np.all(mu > 0):
            RS = R @ S[m - b : m]
            if not on_d:  # ||A y - mu y|| <= tol mu: an eigenvalue mu (1 +- tol)
                if np.all(np.linalg.norm(RS, axis=0) <= tol * mu):
                    return 1.0 / mu, None, blocks, solves
            elif (
                np.linalg.norm(RS, axis=0).max() <= RESIDUAL_GATE * tol * mu[0]
                and np.linalg.norm((D @ Qn) @ RS, axis=0).max() <= tol
            ):
                Y = V[:, :m] @ S
                lam, S2 = np.linalg.eigh(Y.T @ (D @ Y))
                Y = Y @ S2
                if _accepted(D, lam, Y, tol):
                    return lam, Y, blocks, solves
        if Qn.shape[1] == 0 or m + Qn.shape[1] > max_dim:
            return None
        H[m : m + Qn.shape[1], m - b : m] = R
        b = Qn.shape[1]
        V[:, m : m + b] = Qn
        m += b


def _block_missed_copies(D, inv, lam, Y, count, seed, tol, block, max_dim, detect_tol=1e-3):
    """:func:`_missed_copies` with block solves: block Lanczos (:func:`_block_krylov_ritz`)
    on D deflated by the pairs found, from a random block, for its lowest value mu, to the
    relative residual ``detect_tol`` of D^+ (as ARPACK's: 1/mu within ``detect_tol`` of an
    eigenvalue of the deflated D^+); mu below (1 + 10 ``detect_tol``) times the
    ``count``-th lambda flags a missed pair; the 3 lowest deflated pairs are then computed
    to ``tol``, those with
    mu <= lambda_count (1 + 1e-9) added (Rayleigh-Ritz of D on the basis), and the test
    repeated until nothing is flagged. Returns (lambda, Y, rounds, solves) or None when a
    block Lanczos run does not converge within ``max_dim``."""
    rng = np.random.default_rng(seed + 1)
    solves = 0
    for rounds in range(1, count + 1):  # noqa: B007 (returned)
        cut = np.sort(lam)[count - 1]
        X = inv.project(rng.standard_normal((D.shape[0], block)))
        got = _block_krylov_ritz(D, inv, X, 1, detect_tol, max_dim, Y0=Y, on_d=False)
        if got is None:
            return None
        solves += got[3]
        if got[0][0] > cut * (1 + 10 * detect_tol):
            break
        got = _block_krylov_ritz(D, inv, X, 3, tol, max_dim, Y0=Y)
        if got is None:
            return None
        solves += got[3]
        new = got[0] <= cut * (1 + 1e-9)
        if not new.any():
            break
        Z = got[1][:, new] - Y @ (Y.T @ got[1][:, new])
        V = np.hstack([Y, np.linalg.qr(Z)[0]])
        theta, S = np.linalg.eigh(V.T @ (D @ V))
        lam, Y = theta, V @ S  # all kept (copies of lambda_count beyond it stop the test)
    order = np.argsort(lam)[:count]
    return lam[order], Y[:, order], rounds, solves


def _largest_cluster(lam, rel=1e-3):
    """Size of the largest group of eigenvalues of the sorted ``lam`` whose neighbours are
    within ``rel`` (relative) of each other: near-degenerate copies."""
    split = np.flatnonzero(np.diff(lam) > rel * np.abs(lam[1:])) + 1
    return int(max(len(g) for g in np.split(np.asarray(lam), split)))


def _block_lanczos_shift_invert(D, T, count, seed, tol=1e-6, block=None, inv=None):
    """Lowest ``count`` eigenpairs of D on the complement of T by block Lanczos
    shift-invert at 0 (:func:`_block_krylov_ritz`: the largest 1/lambda of the exact D^+
    of :class:`_FactorisedInverse`, applied to blocks of ``block`` vectors, default
    :data:`BLOCK_SIZE`; PARDISO solves a block several times faster per vector than one
    vector) from a seeded random block orthogonal to T, to the relative residual
    ||D y - lambda y|| / |lambda| <= ``tol`` on D itself, then the deflated check for
    missed copies of degenerate eigenvalues (:func:`_block_missed_copies`, single-vector
    blocks: it needs few). The check runs when the pairs found hold a group of at least
    max(2, block / 2) near-equal eigenvalues (:func:`_largest_cluster`, within 1e-3): the
    block Krylov space of a random b-block holds min(m, b) directions of an eigenspace of
    multiplicity m, so a copy among the ``count`` lowest can be missing only when b copies
    of one eigenvalue were found (near-degenerate ones converge as slowly; the margin b / 2
    covers them). None when D
    (grounded) does not factorise as positive definite (mechanisms; K(2) of an unstable
    state) or when it does not converge within the basis size (memory-capped at ~400 MB):
    the caller then tries ARPACK (:func:`_lanczos_shift_invert`) and the rest of the chain.
    Returns (lambda, Y, info) or (None, inverse or None)."""
    t0 = time.perf_counter()
    inv, ok = _exact_inverse(D, T, inv)
    if not ok:
        return None, None
    n, nt = D.shape[0], T.shape[1]
    b = int(block or BLOCK_SIZE)
    max_dim = int(min(n - nt, max(count + 4 * b, 60 * b), max(count + 2 * b, 4e8 / (8 * n))))
    if count + 2 * b > max_dim:
        return None, inv
    t1 = time.perf_counter()
    X = inv.project(np.random.default_rng(seed).standard_normal((n, b)))
    got = _block_krylov_ritz(D, inv, X, count, tol, max_dim)
    if got is None:
        return None, inv
    lam, Y, blocks, solves = got
    t2 = time.perf_counter()
    rounds = check_solves = 0
    if _largest_cluster(lam) >= max(2, b // 2):  # a copy may be missing: the check
        more = _block_missed_copies(D, inv, lam, Y, count, seed, tol, 1, max_dim)
        if more is None:
            return None, inv
        lam, Y, rounds, check_solves = more
    if not _accepted(D, lam, Y, tol):
        return None, inv
    info = dict(
        inv.info,
        method="shift-invert",
        eigensolver="block-lanczos",
        block_size=b,
        blocks=int(blocks),
        solves=int(solves + check_solves),
        check_solves=int(check_solves),
        deflation_rounds=int(rounds),
        lanczos_seconds=t2 - t1,
        check_seconds=time.perf_counter() - t2,
        eigen_seconds=time.perf_counter() - t0,
    )
    return (lam, Y, info), inv


def _lanczos_shift_invert(D, T, count, seed, tol=1e-6, inv=None):
    """Lowest ``count`` eigenpairs of D on the complement of T by shift-invert at 0 with
    ARPACK's implicitly restarted Lanczos (scipy ``eigsh(sigma=0, OPinv=...)``) on the exact
    inverse of :class:`_FactorisedInverse`: the largest 1/lambda of D^+ (the translations T
    are its null space, so they never come out). ``count + max(5, count/2)`` Ritz pairs are
    asked for (as LOBPCG's block size), the start vector is a random one orthogonal to T.
    ARPACK's own tolerance is 1e-4 ``tol`` on the Ritz values of D^+; the pairs kept must
    meet ``tol`` on the relative residual ||D y - lambda y|| / |lambda| of D itself. None when
    D (grounded) does not factorise as positive definite (mechanisms; K(2) of an unstable
    state), when ARPACK does not converge or when the residuals miss ``tol``: the caller then
    tries the block Krylov method (:func:`_shift_invert`, same factorisation) and LOBPCG.
    Returns (lambda, Y, info) or (None, inverse or None)."""
    t0 = time.perf_counter()
    inv, ok = _exact_inverse(D, T, inv)
    if not ok:
        return None, None
    n, nt = D.shape[0], T.shape[1]
    k = count + max(5, count // 2)
    if k >= n - nt - 1:
        return None, inv
    rng = np.random.default_rng(seed)
    v0 = rng.standard_normal(n)
    v0 -= T @ (T.T @ v0) if nt else 0.0
    solves = [0]

    def apply(b):
        solves[0] += 1
        return inv(b)

    op = spla.LinearOperator(D.shape, matvec=apply, dtype=float)
    try:
        lam, Y = spla.eigsh(D, k=k, sigma=0.0, which="LM", OPinv=op, v0=v0, tol=1e-4 * tol)
        lam, Y, rounds = _missed_copies(D, apply, lam, Y, count, rng, 1e-4 * tol)
    except spla.ArpackNoConvergence:
        return None, inv
    order = np.argsort(lam)[:count]
    lam, Y = lam[order], Y[:, order]
    if not _accepted(D, lam, Y, tol):
        return None, inv
    info = dict(
        inv.info,
        method="shift-invert",
        eigensolver="arpack-lanczos",
        ritz_pairs=int(k),
        solves=solves[0],
        arpack_tol=1e-4 * tol,
        deflation_rounds=rounds,
        eigen_seconds=time.perf_counter() - t0,
    )
    return (lam, Y, info), inv


def _translations(net: ProbeNetwork, pinning: Pinning, w: np.ndarray) -> np.ndarray:
    """(n_free, d) orthonormal mass-weighted uniform translations (a periodic cell without
    supports: exact zero modes of K, deflated instead of pinning a grain, which would leave
    d spurious soft modes with lambda ~ 1/N); (n_free, 0) when some grain is fixed."""
    n = pinning.basis.shape[1]
    if net.fixed.any():
        return np.zeros((n, 0))
    lay = pinning.layout
    full = np.zeros((lay.size, lay.n_trans))
    for a in range(lay.n_trans):
        full[lay.trans(np.arange(net.n))[:, a], a] = 1.0
    T = np.asarray(pinning.basis.T @ full) / w[:, None]
    return np.linalg.qr(T)[0]


def _dynamical_matrix(net: ProbeNetwork, geometric: bool) -> dict:
    """The pinned problem: K(1), the analysed K, its symmetric part mass-weighted
    (D = M^-1/2 K_s M^-1/2), the free masses, the weights M^-1/2, the translations T."""
    K1, K, pinning = pinned_stiffness(net, geometric)
    n = K.shape[0]
    if n == 0:
        raise SolveError("no free degrees of freedom (no backbone)")
    asym = float(abs(K - K.T).max() / max(abs(K).max(), 1e-300))
    Ks = 0.5 * (K + K.T) if asym > 0 else K
    mf = free_masses(net, pinning)
    w = 1.0 / np.sqrt(mf)
    Wd = sp.diags(w)
    return dict(
        K1=K1,
        K=K,
        D=sp.csr_matrix(Wd @ Ks @ Wd),
        Wd=Wd,
        w=w,
        mf=mf,
        pinning=pinning,
        asym=asym,
        T=_translations(net, pinning, w),
        n=n,
    )


def _dense_modes(D, T, count):
    """Every eigenpair of D by LAPACK (the translations shifted above the spectrum and
    dropped): (lambda, Y, all lambda, info)."""
    n, nt = D.shape[0], T.shape[1]
    Dd = D.toarray()
    shift = 2.0 * float(np.abs(Dd).sum(1).max()) + 1.0
    lam_all, V = np.linalg.eigh(Dd + shift * (T @ T.T))
    lam_all, V = lam_all[: n - nt], V[:, : n - nt]  # translations moved to the top
    return lam_all[:count], V[:, :count], lam_all, dict(method="dense-eigh")


#: iterations of :func:`_lobpcg` between two exact products D X (the rotations carry D X
#: along otherwise, with a round-off that grows slowly)
LOBPCG_REFRESH = 10


def _lobpcg_block(count: int) -> int:
    """Block size of LOBPCG for the ``count`` lowest pairs: count + max(5, count), twice
    ``count`` from 5 on (issue 23: 20 modes with the single-precision cycle, blocks of 40
    against 30: N = 4000 81 / 116 iterations, 7.7 / 7.2 s CPU; N = 32,000 60 / 288
    iterations, 62 / 134 s CPU; the more guard vectors, the larger the gap LOBPCG converges
    with, and the less a cluster straddling the block's edge slows it; scipy's LOBPCG, which
    converged every column, guard vectors included, paid for them at N = 1e5: 76 / 53
    iterations, 321 / 232 s CPU. :func:`_lobpcg` neither preconditions nor waits for
    them: blocks of 40 there, 39 iterations, 149 s; docs/PERFORMANCE.md, stop 34)."""
    return int(count + max(5, count))


def _orthonormal_block(Z, AZ, drop=1e-10):
    """Z (with AZ = D Z, or None) made orthonormal by the eigenvectors of its Gram matrix,
    scaled: directions below ``drop`` of its largest singular value dropped. Returns
    (Z, AZ) transformed alike."""
    s, V = np.linalg.eigh(Z.T @ Z)
    keep = s > (drop**2) * max(float(s.max()) if len(s) else 0.0, 1e-300)
    S = V[:, keep] / np.sqrt(s[keep])
    return Z @ S, (None if AZ is None else AZ @ S)


def _orthonormalised(X):
    """X with orthonormal columns spanning the same space: Cholesky QR (a Gram product and a
    triangular solve, where Householder QR of the block cost 0.5 s at N = 32,000), a
    second pass unless the Gram matrix was the identity to 1e-6 (one pass leaves about
    eps cond(X)^2), Householder QR when the Gram matrix is not safely positive definite
    (cond(X) above about 1e6)."""
    import scipy.linalg as sla

    for _ in range(2):
        G = X.T @ X
        try:
            L = np.linalg.cholesky(G)
        except np.linalg.LinAlgError:
            return np.linalg.qr(X)[0]
        d = np.diag(L)
        if d.min() <= 1e-6 * d.max():
            return np.linalg.qr(X)[0]
        X = sla.solve_triangular(L, X.T, lower=True).T
        if np.abs(G - np.eye(len(G))).max() <= 1e-6:
            break
    return X


def _lobpcg_converged(lam, R, count, tol):
    """Per column: ||r|| <= ``tol`` |lambda| (relative, as the acceptance test
    :func:`_relative_residuals` of unit vectors), with |lambda| floored at 1e-3 of the
    largest |lambda| of the ``count`` lowest: a lambda near zero (K(2) near a loss of
    stability) is converged to ``tol`` of that scale, above the round-off of D. Returns
    the mask."""
    r = np.linalg.norm(R, axis=0)
    scale = float(np.abs(lam[:count]).max())
    return r <= tol * np.maximum(np.abs(lam), 1e-3 * scale)


def _lobpcg_ritz(X, AX, lam, W, AW, P, AP):
    """Rayleigh-Ritz of D on span [X, W, P] (each block orthonormal, X the Ritz vectors:
    X^T D X = diag(lam)), as the generalised symmetric problem of its Gram matrices (no
    orthogonalisation against X: eight products n x k x k). Returns (theta, C) with the
    coefficients C of [X; W; P], or None when the Gram matrix is not positive definite
    (the caller retries without P)."""
    import scipy.linalg as sla

    blocks, ablocks = [X, W, P], [AX, AW, AP]
    m = [b.shape[1] for b in blocks]
    o = np.concatenate([[0], np.cumsum(m)])
    GA, GB = np.zeros((o[-1], o[-1])), np.eye(o[-1])
    GA[: m[0], : m[0]] = np.diag(lam)
    for i in range(3):
        for j in range(max(i, 1), 3):
            GA[o[i] : o[i + 1], o[j] : o[j + 1]] = blocks[i].T @ ablocks[j]
            if j > i:
                GB[o[i] : o[i + 1], o[j] : o[j + 1]] = blocks[i].T @ blocks[j]
    GA = np.triu(GA) + np.triu(GA, 1).T
    GB = np.triu(GB) + np.triu(GB, 1).T
    try:
        return sla.eigh(GA, GB)
    except (sla.LinAlgError, ValueError):
        return None


def _lobpcg(D, T, prec, count, seed, tol, maxiter):
    """LOBPCG (Knyazev's locally optimal block preconditioned CG) on D preconditioned by
    ``prec``, on the complement of T, in blocks of :func:`_lobpcg_block` vectors:
    Rayleigh-Ritz (:func:`_lobpcg_ritz`) on [X, W, P], X the block's Ritz vectors, W the
    preconditioned residuals and P the previous updates of the ``count`` wanted columns not
    yet converged (soft locking, :func:`_lobpcg_converged`), stopped when the wanted ones
    are converged. The guard vectors stay in the Rayleigh-Ritz, where they widen the gap
    the wanted ones converge with, but are neither preconditioned nor waited for: scipy's
    lobpcg (:func:`_lobpcg_scipy`, the fallback) converges every column of the block, and
    at N = 32,000 a third of its CPU time went to guard vectors after the 20 lowest had
    converged (docs/PERFORMANCE.md, stop 34). D W is the one product with D of an
    iteration; D X and D P follow the Rayleigh-Ritz rotations, and X is orthonormalised
    again with D X formed anew every :data:`LOBPCG_REFRESH` iterations and before the
    stop. Returns (lambda, Y, block size, iterations) or None (no convergence in
    ``maxiter`` iterations, too few DOFs for the block)."""
    n, nt = D.shape[0], T.shape[1]
    k = _lobpcg_block(count)
    if 3 * k > n - nt:  # too few DOFs for [X, W, P]: scipy's (it solves densely)
        return None
    proj = (lambda B: B - T @ (T.T @ B)) if nt else (lambda B: B)  # noqa: E731
    X = proj(prec(np.random.default_rng(seed).standard_normal((n, k))))
    P = AP = X[:, :0]
    exact, done = False, np.zeros(k, bool)
    for it in range(maxiter + 1):
        if not exact and (it % LOBPCG_REFRESH == 0 or done[:count].all()):
            # (first, periodically and to confirm a stop): X orthonormal, D X exact
            X = _orthonormalised(proj(X))
            AX = D @ X
            lam, C = np.linalg.eigh(0.5 * (X.T @ AX + AX.T @ X))
            X, AX, exact = X @ C, AX @ C, True
        R = AX - X * lam
        done = _lobpcg_converged(lam, R, count, tol)
        if done[:count].all():
            if exact:
                return lam[:count], X[:, :count], k, it
            continue
        exact = False
        act = ~done
        act[count:] = False  # the guard vectors: in the Rayleigh-Ritz, not preconditioned
        W, _ = _orthonormal_block(proj(prec(R[:, act])), None)
        AW = D @ W
        if P.shape[1]:
            P, AP = _orthonormal_block(P[:, act], AP[:, act])
        got = _lobpcg_ritz(X, AX, lam, W, AW, P, AP)
        if got is None:  # [X, W, P] nearly dependent: without P
            P = AP = X[:, :0]
            got = _lobpcg_ritz(X, AX, lam, W, AW, P, AP)
            if got is None:
                return None
        theta, C = got
        lam, C = theta[:k], C[:, :k]
        cx, cw = C[:k], C[k : k + W.shape[1]]
        cp = C[k + W.shape[1] :]
        P, AP = W @ cw + P @ cp, AW @ cw + AP @ cp
        X, AX = X @ cx + P, AX @ cx + AP
    return None


def _lobpcg_scipy(D, T, prec, count, seed, tol, maxiter):
    """The fallback of :func:`_lobpcg` (and its method before issue 23's stop 34): scipy's
    LOBPCG on D preconditioned by ``prec``, deflating T, in blocks of
    :func:`_lobpcg_block` vectors. Returns (lambda, Y, block size, iterations). scipy's
    tolerance is absolute on the residual norms of unit vectors: a few iterations first
    estimate the eigenvalues, then tol = rtol lambda_count."""
    n, nt = D.shape[0], T.shape[1]
    Mop = spla.LinearOperator(D.shape, matvec=prec, matmat=prec, dtype=float)
    rng = np.random.default_rng(seed)
    k = _lobpcg_block(count)
    X = prec(rng.standard_normal((n, k)))
    X -= T @ (T.T @ X)
    its = 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        for stage, (t_abs, mi) in enumerate([(None, 15), (None, maxiter)]):
            if stage == 1:
                t_abs = tol * float(np.abs(lam[:count]).max())  # noqa: F821 (lam of stage 0)
            lam, X, hist = spla.lobpcg(
                D,
                X,
                M=Mop,
                Y=T if nt else None,
                largest=False,
                tol=t_abs,
                maxiter=mi,
                retResidualNormsHistory=True,
            )
            its += len(hist)
            r = _relative_residuals(D, lam, X)
            if stage == 1 or np.sort(r)[:count].max() <= tol:
                break
    order = np.argsort(lam)[:count]
    return lam[order], X[:, order], k, its


#: floating type of the V-cycle preconditioning LOBPCG ("lobpcg-amg"): single precision, as
#: the moduli's (probes.solvers.AmgPreconditioner): half the memory traffic of the
#: smoothing; only the preconditioner's quality depends on it, the residuals are checked in
#: double. CPU time, single against double: N = 4000 9.0 / 18.9 s (116 / 158 iterations),
#: 32,000 134 / 146 s (288 / 145), 1e5 232-282 / 369 s (53 / 52); the eigenvalues of the
#: double-precision cycle to 4e-15 (docs/PERFORMANCE.md)
AMG_DTYPE = np.float32


def _amg_preconditioner(net, P_, D1, w, nt):
    """Smoothed-aggregation V-cycle (in :data:`AMG_DTYPE`) on the mass-weighted K(1) (grain
    aggregates, their rigid-body modes), regularised when the translations make it
    semi-definite."""
    P = sp.csc_matrix(P_.basis)
    g = grain_of_free_dofs(P, P_.layout)
    a = net.active
    agg, roots = grain_aggregates(net.n, net.i[a], net.j[a], g)
    B = rigid_body_modes(net.position, net.lengths, P_.layout, P, agg, roots)
    D1 = D1 + sp.diags(1e-8 * D1.diagonal()) if nt else D1  # semi-definite
    return AmgPreconditioner(D1, B / w[:, None], agg[g], dtype=AMG_DTYPE)


def _iterative_modes(net, pb, count, geometric, tol, maxiter, seed, factor_max, eigensolver):
    """The lowest modes above ``dense_max``: shift-invert up to ``factor_max`` free DOFs, by
    block Lanczos (``eigensolver`` "block-lanczos", the default) or ARPACK's Lanczos (also
    the fallback of the former, on the same factorisation), then the restarted block
    Krylov shift-invert, then LOBPCG preconditioned by the exact
    factorisation of K(1) ("lobpcg-direct") or by AMG ("lobpcg-amg"). (lambda, Y, info)."""
    D, T, n = pb["D"], pb["T"], pb["n"]
    nt = T.shape[1]
    if factor_max is None:
        factor_max = FACTOR_MAX[factor_backend()]
    if n <= factor_max and count < (n - nt) // 2:
        got, inv = None, None
        if eigensolver is None:
            eigensolver = "block-lanczos" if n >= BLOCK_MIN_DOFS else "arpack"
        if eigensolver == "block-lanczos":  # None, None: singular or indefinite
            got, inv = _block_lanczos_shift_invert(D, T, count, seed, tol=tol)
        if got is None and (inv is not None or eigensolver != "block-lanczos"):
            got, inv = _lanczos_shift_invert(D, T, count, seed, tol=tol, inv=inv)
        if got is None and inv is not None:
            got = _shift_invert(D, T, count, seed, tol=tol, inv=inv)  # None: indefinite
            if got is not None:
                got[2]["eigensolver"] = "block-krylov"
        if got is not None:
            return got
    D1 = sp.csr_matrix(pb["Wd"] @ pb["K1"] @ pb["Wd"])
    prec = None
    if n <= factor_max:
        try:
            # K(1) is symmetric up to round-off: its symmetric part is factorised
            prec = _FactorisedInverse(D if not geometric else 0.5 * (D1 + D1.T), T)
            method = "lobpcg-direct"
        except RuntimeError:  # singular K(1) (mechanisms): the AMG path says so
            prec = None
    if prec is None:
        prec = _amg_preconditioner(net, pb["pinning"], D1, pb["w"], nt)
        method = "lobpcg-amg"
    got, impl = _lobpcg(D, T, prec, count, seed, tol, maxiter), "soft-locking"
    if got is None:  # not converged in maxiter: scipy's LOBPCG, as before stop 34
        got, impl = _lobpcg_scipy(D, T, prec, count, seed, tol, maxiter), "scipy"
    lam, Y, k, its = got
    return (
        lam,
        Y,
        dict(
            prec.info,
            method=method,
            block_size=k,
            lobpcg=impl,
            lobpcg_tol=tol,
            lobpcg_iterations=its,
        ),
    )


def _stability(pb, lam, Y, count, seed, n_probes):
    """The stability verdict from lambda_min and the second-order work dU.K.dU / dU.M.dU
    over the modes and ``n_probes`` random increments (translations removed)."""
    D, T, w, mf, K = pb["D"], pb["T"], pb["w"], pb["mf"], pb["K"]
    rng = np.random.default_rng(seed + 1)
    R = rng.standard_normal((pb["n"], n_probes)) * w[:, None]  # random dU (physical)
    X = Y * w[:, None]  # modes as dU
    R = R - (T @ (T.T @ (R / w[:, None]))) * w[:, None] if T.shape[1] else R
    probes = np.concatenate([X, R], axis=1)
    w2 = np.einsum("ij,ij->j", probes, K @ probes) / np.einsum(
        "ij,ij->j", probes, mf[:, None] * probes
    )
    scale = float(np.median(D.diagonal()))
    lmin = float(lam[0])
    verdict = (
        "stable" if lmin > 1e-9 * scale else ("marginal" if lmin > -1e-9 * scale else "unstable")
    )
    return X, dict(
        verdict=verdict,
        smallest_eigenvalue=lmin,
        diagonal_scale=scale,
        second_order_work_min=float(w2.min()),
        second_order_work_min_random=float(w2[count:].min()),
        n_probe_directions=int(probes.shape[1]),
        note="lambda = omega^2 of M^-1/2 K_s M^-1/2 (s^-2); second-order"
        " work dU.K.dU / dU.M.dU over the modes and random dU",
    )


def lowest_modes(
    net: ProbeNetwork,
    count: int = 20,
    geometric: bool = False,
    dense_max: int = 2500,
    tol: float = 1e-6,
    maxiter: int = 400,
    n_probes: int = 32,
    seed: int = 0,
    return_vectors: bool = False,
    factor_max: int | None = None,
    eigensolver: str | None = None,
) -> dict:
    """Lowest ``count`` eigenpairs of the pinned network at fixed cell (module doc).
    ``factor_max``: largest number of free DOFs for which the exact factorisation is used
    (shift-invert, else as LOBPCG's preconditioner; default :data:`FACTOR_MAX` of the
    backend), above it LOBPCG with AMG. ``eigensolver``: the shift-invert method,
    "block-lanczos" (:func:`_block_lanczos_shift_invert`, ARPACK as its fallback) or
    "arpack" (:func:`_lanczos_shift_invert`, the method before it); None (default): the
    block Lanczos from :data:`BLOCK_MIN_DOFS` free DOFs, ARPACK below."""
    if eigensolver not in (None, "block-lanczos", "arpack"):
        raise ValueError(f"eigensolver {eigensolver!r}: block-lanczos or arpack")
    t0 = time.perf_counter()
    pb = _dynamical_matrix(net, geometric)
    D, T, n = pb["D"], pb["T"], pb["n"]
    nt = T.shape[1]
    count = int(min(count, n - nt))
    info = dict(n_free=int(n), asymmetry=pb["asym"], deflated_translations=int(nt))
    full_spectrum = None
    if n <= dense_max:
        lam, Y, full_spectrum, more = _dense_modes(D, T, count)
    else:
        lam, Y, more = _iterative_modes(
            net, pb, count, geometric, tol, maxiter, seed, factor_max, eigensolver
        )
    info.update(more)
    res = np.linalg.norm(D @ Y - Y * lam, axis=0) / (
        np.maximum(np.abs(lam), 1e-300) * np.linalg.norm(Y, axis=0)
    )
    info["max_relative_residual"] = float(res.max())
    pinning = pb["pinning"]
    pr = participation_ratios(Y, grain_of_free_dofs(pinning.basis, pinning.layout))
    X, stability = _stability(pb, lam, Y, count, seed, n_probes)
    omega = np.sqrt(np.maximum(lam, 0.0))
    out = dict(
        eigenvalues=lam.tolist(),
        angular_frequencies=omega.tolist(),
        frequencies_hz=(omega / (2 * np.pi)).tolist(),
        participation_ratios=pr.tolist(),
        relative_residuals=res.tolist(),
        max_relative_residual=info["max_relative_residual"],
        method=info["method"],
        solver=info,
        geometric=bool(geometric),
        tangential=tangential_name(net),
        pinning=pinning.report,
        stability=stability,
    )
    if full_spectrum is not None:
        out["density_of_states"] = dict(
            density_of_states(np.sqrt(np.maximum(full_spectrum, 0))), complete=True
        )
        scale = stability["diagonal_scale"]
        out["negative_eigenvalues"] = int(np.sum(full_spectrum < -1e-9 * scale))
    else:
        out["density_of_states"] = dict(
            density_of_states(omega, bins=min(10, count)), complete=False
        )
    out["seconds"] = time.perf_counter() - t0
    if return_vectors:
        out["_vectors"] = np.asarray(pinning.basis @ X)  # full-layout dU of each mode
        out["_layout"] = pinning.layout
    return out


def record_modes(
    path: str | Path, net: ProbeNetwork, result: dict, overwrite: bool = False, max_modes: int = 20
) -> None:
    """Grains and the translation field of each mode as arrows (rerun)."""
    from openmm_gran.files.recording import Recorder

    V, lay = result["_vectors"], result["_layout"]
    x = np.mod(net.position, net.lengths)
    alive = ~net.rattler
    with Recorder(
        path, cell=net.lengths, application_id="probes-modes", overwrite=overwrite
    ) as rec:
        rec.log_grains(
            0.0,
            x,
            net.radius,
            colors_by="coordination",
            coordination=net.coordination_counts(net.active),
        )
        for k in range(min(max_modes, V.shape[1])):
            u = np.zeros((lay.n, 3))
            u[:, : lay.n_trans] = V[: lay.rot0, k].reshape(-1, lay.n_trans)
            umax = np.linalg.norm(u, axis=1).max()
            scale = 2.0 * net.radius.mean() / umax if umax > 0 else 1.0
            rec.log_vectors(f"mode_{k:02d}", x[alive], u[alive], scale=scale)


def main(argv: list[str] | None = None) -> int:
    from ._load import ProbeInputError, load_state, require_backbone
    from .network import contact_network

    ap = argparse.ArgumentParser(
        prog="python -m probes.modes",
        description="Lowest eigenmodes and stability of the pinned contact network (cell fixed)",
    )
    ap.add_argument("state", help="state file (openmm-gran/state HDF5)")
    ap.add_argument(
        "--json", action="store_true", help="print one JSON object (keys: docs/OUTPUTS.md)"
    )
    ap.add_argument("--count", type=int, default=20, help="number of lowest eigenmodes computed")
    ap.add_argument(
        "--geometric",
        action="store_true",
        help="add the geometric stiffness K(2) (default: K(1) only)",
    )
    ap.add_argument(
        "--tangential",
        choices=["mindlin", "none"],
        default=None,
        help="tangential contact stiffness: mindlin (K_T of the contact law) or "
        "none (central forces only); default: the state's contact model",
    )
    ap.add_argument(
        "--dense-max",
        type=int,
        default=2500,
        help="largest number of degrees of freedom solved densely; above: "
        "shift-invert Lanczos on an exact factorisation, or LOBPCG",
    )
    ap.add_argument("--rrd", help="write the mode arrows to this rerun file")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --rrd file")
    from openmm_gran.cli.arguments import use

    use(ap)
    args = ap.parse_args(argv)
    try:
        if args.count < 1:
            raise ProbeInputError(f"--count must be >= 1, got {args.count}")
        if args.rrd and not args.overwrite and os.path.exists(args.rrd):
            raise FileExistsError(f"{args.rrd} exists (pass --overwrite to replace it)")
        state = load_state(args.state)
        net = contact_network(state, args.tangential)
        require_backbone(net, args.state)
        out = lowest_modes(
            net, args.count, args.geometric, dense_max=args.dense_max, return_vectors=bool(args.rrd)
        )
        if out["max_relative_residual"] > 1e-4:
            raise SolveError(
                f"eigenpairs not converged: relative residual {out['max_relative_residual']:.3g}"
            )
        if args.rrd:
            record_modes(args.rrd, net, out, overwrite=args.overwrite)
            out["rrd"] = args.rrd
        out.pop("_vectors", None)
        out.pop("_layout", None)
        out["file"] = args.state
        out.update(net.summary())
    except (ProbeInputError, SolveError, FileExistsError) as exc:
        print(f"probes.modes: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"{out['method']}: lambda_min = {out['stability']['smallest_eigenvalue']:.6g}"
            f" s^-2 ({out['stability']['verdict']}), lowest f = "
            f"{out['frequencies_hz'][0]:.6g} Hz, residual {out['max_relative_residual']:.2g}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
