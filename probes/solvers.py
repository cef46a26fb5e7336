"""Sparse solvers for the pinned stiffness matrices of contact networks.

* :func:`grain_of_free_dofs` and :func:`rigid_body_modes`: the near-nullspace of K restricted
  to the free DOFs, per grain aggregate: 3 translations (u~ = e_a, theta = 0) and 3 rotations
  (u~ = w x (x_i - x_root), theta = w, with minimum-image positions relative to the aggregate
  root). A rigid rotation of a cluster changes the relative displacement at a contact by
  h (w x n) only ([Roux-lectures-1] / lever arms R - h/2 of openmm_gran.contact_law: exactly 0),
  hence these are the low-energy modes smoothed aggregation must reproduce.
* :class:`AmgPreconditioner`: smoothed aggregation (pyamg) with the first level aggregated
  grain by grain (all DOFs of a grain in the same aggregate, aggregates from the contact
  graph), the rigid-body modes as candidates B, local (Gershgorin) weighting of the Jacobi
  prolongation smoother (no eigenvalue iterations in the setup), and a V-cycle applied to
  all right-hand sides at once with Chebyshev polynomial smoothing (symmetric, so the cycle
  is a symmetric positive definite preconditioner) and an exact sparse LU on the coarsest
  level.
* :func:`block_pcg`: independent preconditioned conjugate gradients for several right-hand
  sides, vectorised (one sparse matrix times a dense block per iteration); convergence is
  checked per column on the true residual and reported, never assumed.
* :func:`solve_spd`: direct (scipy splu, COLAMD) for small systems, AMG-PCG otherwise.
"""
from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla


class SolveError(RuntimeError):
    pass


def grain_of_free_dofs(P, layout) -> np.ndarray:
    """Grain index of every column of the pinning basis P (each column lives on one grain;
    strain columns get -1)."""
    Pc = sp.csc_matrix(P)
    first = Pc.indices[Pc.indptr[:-1]]
    g = np.where(first < layout.rot0, first // 3, (first - layout.rot0) // 3)
    if layout.strain:
        g = np.where(first >= layout.strain0, -1, g)
    return g


def grain_aggregates(n_grains: int, i: np.ndarray, j: np.ndarray, grains: np.ndarray):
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


def rigid_body_modes(position, lengths, layout, P, agg, roots) -> np.ndarray:
    """(n_free, 6) rigid-body modes of each aggregate in the free DOFs (P^T of the full
    layout vectors; P has orthonormal columns)."""
    n = layout.n
    Bf = np.zeros((layout.size, 6))
    idx = 3 * np.arange(n)
    dx = np.zeros((n, 3))
    ok = agg >= 0
    d = position[ok] - position[roots[agg[ok]]]
    d -= lengths * np.round(d / lengths)
    dx[ok] = d
    for a in range(3):
        Bf[idx + a, a] = 1.0
    for b in range(3):
        w = np.zeros(3)
        w[b] = 1.0
        u = np.cross(w, dx)
        for a in range(3):
            Bf[idx + a, 3 + b] = u[:, a]
        if layout.rotations:
            Bf[layout.rot0 + idx + b, 3 + b] = 1.0
    return np.asarray(P.T @ Bf)


def _chebyshev(A, dinv, b, x, lmax, degree, lower=1 / 30.0):
    """Chebyshev iteration for A x = b preconditioned by diag(dinv), on [lower*lmax, lmax]
    (Saad, Iterative methods, Alg. 12.1), b and x (n, k) blocks; returns x."""
    lmin = lower * lmax
    theta = 0.5 * (lmax + lmin)
    delta = 0.5 * (lmax - lmin)
    sigma = theta / delta
    rho = 1.0 / sigma
    r = b - A @ x
    d = (dinv * r) / theta
    for k in range(degree):
        x = x + d
        if k == degree - 1:
            break
        r = r - A @ d
        rho_new = 1.0 / (2 * sigma - rho)
        d = rho_new * rho * d + (2 * rho_new / delta) * (dinv * r)
        rho = rho_new
    return x


def _lambda_max(A, dinv, iters=12, seed=0):
    """Upper estimate of the largest eigenvalue of D^-1 A by power iteration (x 1.1)."""
    rng = np.random.default_rng(seed)
    v = rng.standard_normal((A.shape[0], 2))
    lam = 1.0
    for _ in range(iters):
        w = dinv * (A @ v)
        lam = float(np.max(np.linalg.norm(w, axis=0) / np.linalg.norm(v, axis=0)))
        v = w / np.linalg.norm(w, axis=0)
    return 1.1 * lam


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
        self._lu = spla.splu(sp.csc_matrix(A))
        self.solve = lambda b: self._lu.solve(np.ascontiguousarray(b))


class AmgPreconditioner:
    """Smoothed-aggregation hierarchy (pyamg) applied as a multi-RHS V-cycle.
    ``max_coarse`` counts block rows (pyamg: 6 unknowns per block below the first level)."""

    def __init__(self, A, B, dof_aggregate=None, max_coarse: int = 60, degree: int = 3,
                 max_levels: int = 10):
        import pyamg

        t0 = time.perf_counter()
        A = sp.csr_matrix(A)
        n = A.shape[0]
        agg = [("predefined", {"AggOp": sp.csr_matrix(
            (np.ones(n), (np.arange(n), dof_aggregate)),
            shape=(n, int(dof_aggregate.max()) + 1))})] if dof_aggregate is not None else []
        agg += ["standard"] * max_levels
        self.ml = pyamg.smoothed_aggregation_solver(
            A, B=B, symmetry="hermitian", aggregate=agg, max_levels=max_levels,
            max_coarse=max_coarse, coarse_solver="splu",
            smooth=("jacobi", {"omega": 4.0 / 3.0, "weighting": "local"}),
            improve_candidates=None, keep=False)
        self.levels = []
        for lev in self.ml.levels[:-1]:
            Al = sp.csr_matrix(lev.A)
            dinv = 1.0 / Al.diagonal()
            self.levels.append(dict(A=Al, P=sp.csr_matrix(lev.P), R=sp.csr_matrix(lev.P).T.tocsr(),
                                    dinv=dinv[:, None], lmax=_lambda_max(Al, dinv[:, None])))
        Ac = sp.csc_matrix(self.ml.levels[-1].A)
        self.coarse = _CoarseSolver(Ac) if Ac.shape[0] else None
        self.degree = degree
        self.setup_seconds = time.perf_counter() - t0
        self.info = dict(amg_levels=len(self.ml.levels),
                         amg_unknowns=[int(lv.A.shape[0]) for lv in self.ml.levels],
                         amg_operator_complexity=float(self.ml.operator_complexity()),
                         amg_setup_seconds=self.setup_seconds, smoother=f"chebyshev{degree}")

    def _cycle(self, k, b):
        if k == len(self.levels):
            return self.coarse.solve(np.ascontiguousarray(b)) if self.coarse else b * 0
        L = self.levels[k]
        x = _chebyshev(L["A"], L["dinv"], b, np.zeros_like(b), L["lmax"], self.degree)
        r = b - L["A"] @ x
        x = x + L["P"] @ self._cycle(k + 1, L["R"] @ r)
        return _chebyshev(L["A"], L["dinv"], b, x, L["lmax"], self.degree)

    def __call__(self, b):
        b = np.asarray(b)
        one = b.ndim == 1
        x = self._cycle(0, b[:, None] if one else b)
        return x[:, 0] if one else x


def block_pcg(A, B, M, rtol=1e-8, maxiter=1000):
    """Preconditioned CG for each column of B (vectorised). Returns (X, iterations per
    column, relative residual ||B - A X|| / ||B|| per column, computed afresh)."""
    B = np.asarray(B, float)
    k = B.shape[1]
    X = np.zeros_like(B)
    bn = np.linalg.norm(B, axis=0)
    R = B.copy()
    Z = M(R)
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
            raise SolveError("conjugate gradients: non-positive curvature p.Ap <= 0 (matrix not"
                             " positive definite: mechanisms left in the pinned network)")
        alpha = np.where(done, 0.0, rz / np.where(pap > 0, pap, 1.0))
        X += alpha * Pd
        R -= alpha * AP
        rn = np.linalg.norm(R, axis=0)
        its[~done] = it
        done = done | (rn <= rtol * bn)
        if done.all():
            break
        Z = M(R)
        rz_new = np.einsum("ij,ij->j", R, Z)
        beta = np.where(done, 0.0, rz_new / np.where(rz != 0, rz, 1.0))
        rz = rz_new
        Pd = Z + beta * Pd
    res = np.linalg.norm(B - A @ X, axis=0) / np.maximum(bn, 1e-300)
    return X, its, res


def solve_spd(A, B, direct_max=6000, rtol=1e-8, near_null=None, dof_aggregate=None,
              check=1e-6):
    """Solve A X = B (A symmetric positive definite, B (n, k)). Returns (X, info)."""
    t0 = time.perf_counter()
    A = sp.csr_matrix(A)
    n = A.shape[0]
    info = dict(n_unknowns=int(n))
    if n == 0:
        return np.zeros((0, B.shape[1])), dict(info, method="none", relative_residual=0.0)
    if n <= direct_max:
        info["method"] = "splu"
        try:
            lu = spla.splu(A.tocsc(), permc_spec="COLAMD")
        except RuntimeError as exc:
            raise SolveError(f"stiffness matrix is singular ({exc}): the pinned network "
                             "still has mechanisms") from exc
        X = lu.solve(np.asarray(B, float))
        res = np.linalg.norm(A @ X - B, axis=0) / np.maximum(np.linalg.norm(B, axis=0), 1e-300)
    else:
        d = A.diagonal()
        if np.any(d <= 0):
            raise SolveError("stiffness matrix has non-positive diagonal entries: unpinned DOFs")
        s = 1.0 / np.sqrt(d)
        As = A.copy()
        As.data *= s[np.repeat(np.arange(n), np.diff(As.indptr))] * s[As.indices]
        Bn = None if near_null is None else near_null / s[:, None]
        M = AmgPreconditioner(As, Bn, dof_aggregate)
        Y, its, _ = block_pcg(As, s[:, None] * B, M, rtol=rtol)
        X = s[:, None] * Y
        res = np.linalg.norm(A @ X - B, axis=0) / np.maximum(np.linalg.norm(B, axis=0), 1e-300)
        info.update(M.info, method="amg-pcg", cg_iterations=its.tolist(), cg_rtol=rtol)
    info["relative_residual"] = float(res.max())
    info["solve_seconds"] = time.perf_counter() - t0
    if not np.all(np.isfinite(X)) or info["relative_residual"] > check:
        raise SolveError(f"solve failed: relative residual {info['relative_residual']:.3g}"
                         " (singular or ill-conditioned pinned stiffness: mechanisms left)")
    return X, info


def network_near_null(net, pinning, cols=None):
    """(B, dof_aggregate) for the free DOFs ``cols`` (default: all non-strain columns) of a
    pinned network: grain aggregates on the backbone contact graph and their rigid modes."""
    P = sp.csc_matrix(pinning.basis)
    if cols is None:
        mask = np.ones(P.shape[1], bool)
        mask[pinning.strain_cols] = False
        cols = np.flatnonzero(mask)
    P = P[:, cols]
    g = grain_of_free_dofs(P, pinning.layout)
    a = net.active
    agg, roots = grain_aggregates(net.n, net.i[a], net.j[a], g[g >= 0])
    B = rigid_body_modes(net.position, net.lengths, pinning.layout, P, agg, roots)
    return B, agg[g]
