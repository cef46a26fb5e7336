"""Tensor of elastic moduli of the pinned contact network ([Roux-lectures-1],
[Roux-review] Sect. 2.3).

With U = (U1, gamma), U1 the free grain DOFs and gamma the engineering Voigt strain, the
stiffness matrix is [[Kt, L], [L^T, k]]. For each unit strain the non-affine relaxation solves
Kt U1 = -L gamma ([Roux-lectures-1]) and the stress increment is V dsigma = (k + L^T U1) gamma, so

    C = (k - L^T Kt^-1 L) / V          (6x6, Pa)

in the contract's engineering Voigt convention: dsigma_I = C_IJ gamma_J, order
(11, 22, 33, 23, 13, 12), gamma = (e11, e22, e33, 2e23, 2e13, 2e12), compression positive
(stress and strain signs both flip relative to the tension-positive convention, so C is the
usual one). Isotropic medium: C44 = G, C11 = B + 4G/3.

Solvers (:mod:`probes.solvers`): sparse LU (scipy splu, COLAMD) up to ``direct_max`` free
DOFs, otherwise conjugate gradients on the 6 right-hand sides together, preconditioned by
pyamg smoothed aggregation (grain aggregates, the 6 rigid-body modes of each aggregate as
near-nullspace, Chebyshev-smoothed V-cycle; the free DOFs numbered grain by grain, so that
the products read each grain's rows together and the first multigrid level is formed on 6x6
blocks: issue 23); relative residuals ||Kuu X + Kue|| / ||Kue|| are computed afresh and
reported, and a solve whose residual exceeds 1e-6 is an error.

Lever arms: the stiffness matrices use the grain radii R as lever arms, as the references
do; the engine uses R - h/2 (openmm_gran.contact.numpy_law.lever_arms), a relative difference
O(h/R) ~ 1e-4 on the rotational couplings.

Assembly: with K(1) alone (the default), the blocks Kuu, Kue, Kee of the pinned stiffness
are formed directly from the pinned rigidity matrix, Kuu = Gu^T Kc Gu with Gu = G Pu (Pu the
pinning basis columns of the free grain DOFs, Kc the diagonal elastic contact stiffness),
Kue = Gu^T Kc Ge, Kee = Ge^T Kc Ge (Ge = G Pe, the strain columns), without forming the full
K(1) and slicing it; with K(2) (``geometric``) the full P^T (K(1) + K(2)) P is formed and
split. The two give the same matrices up to rounding (tests).

Two dimensions (disks, ``net.dimension == 2``): the same condensation gives a 3x3 C over
(11, 22, 12) in N/m (stress = force per unit length, V = cell area), dsigma_I = C_IJ gamma_J
with gamma = (e11, e22, 2e12), compression positive. Isotropic 2D medium
(sigma = lambda tr(eps) 1 + 2 mu eps): C11 = C22 = lambda + 2 mu, C12 = lambda, C33 = mu;
the 2D bulk modulus B = lambda + mu relates P = tr(sigma)/2 to the area strain tr(eps),
the shear modulus is G = mu. The isotropic averages of an anisotropic C (the isotropic
projection of the tensor, as the 3D contract's B and G are):
B = (C11 + C22 + 2 C12)/4, G = (C11 + C22 - 2 C12 + 4 C33)/8. The elastic compliance
M^E = C^-1 (3x3, m/N) is :func:`network_compliance` of a network, :func:`elastic_compliance`
of a C (the "compliance" key).

Elastoplastic columns (``elastoplastic``, ``--elastoplastic``): the contacts at the Coulomb
limit (``sliding_contacts``), at the rolling cap (``rolling_capped_contacts``) or at the
twisting cap (``twisting_capped_contacts``) are elastic in the moduli, as the contact
stiffness of [Roux-lectures-1] is; with the option each column of C is the response to its
unit strain in the loading direction, the capped contacts that it loads being plastic
(:func:`elastoplastic_columns`, status iterated, direct solver; the response is not linear:
C then holds for positive strains only).

Command line: ``python -m probes.moduli STATE.h5 --json [--tangential mindlin|none]
[--geometric] [--elastoplastic] [--axis 0|1|2]`` (docs/FORMATS.md); a 2D state gives the 2D
keys (docs/OUTPUTS.md).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import TYPE_CHECKING

import numpy as np

from .tensors import isotropic_averages  # noqa: F401 (part of this module's API)

if TYPE_CHECKING:  # the annotations only
    from typing import Any

    import scipy.sparse as sp

    from .network import Pinning, ProbeNetwork

# The heavy modules (scipy.sparse and the probes built on it, h5py through the state reader,
# pyamg, rerun) are imported where they are used, so that ``--help`` and argument errors
# answer at once and a run pays only for what it uses.


#: singular values of C below this fraction of the largest are zero modes (round-off of a
#: floppy network is ~1e-15 of it; an anisotropic network's extremes differ by ~1e3 at most)
ZERO_MODE_TOL = 1e-9


def zero_modes(C: np.ndarray, tol: float = ZERO_MODE_TOL) -> int:
    """Number of zero modes of C (singular values <= tol x the largest): strain directions
    that cost no energy, a floppy network (e.g. frictionless, below isostaticity, with its
    mechanisms coupled to the strain)."""
    sv = np.linalg.svd(np.asarray(C, float), compute_uv=False)
    return int(np.sum(sv <= tol * sv.max())) if sv.size and sv.max() > 0 else int(sv.size)


def elastic_compliance(C: np.ndarray) -> np.ndarray:
    """M^E = C^-1 (1/Pa; m/N in 2D): d gamma = M^E d sigma in the Voigt order of C
    ((11, 22, 12) in 2D). A singular C (a floppy network: `zero_modes`) is an error naming
    it, numerically singular ones included (their inverse would be round-off)."""
    C = np.asarray(C, float)
    k = zero_modes(C)
    if k:
        raise ValueError(
            f"moduli: C ({C.shape[0]}x{C.shape[1]}) is singular, {k} zero "
            "mode(s): a floppy network, no elastic compliance"
        )
    try:
        return np.linalg.inv(C)
    except np.linalg.LinAlgError as exc:
        raise ValueError(
            f"moduli: C ({C.shape[0]}x{C.shape[1]}) is singular: no elastic compliance"
        ) from exc


def network_compliance(net: ProbeNetwork, geometric: bool = False, **kw: Any) -> np.ndarray:
    """M^E = C^-1 of the pinned network ``net`` (:func:`compute_moduli` with K(1), or
    K(1) + K(2) with ``geometric``): 6x6 in 1/Pa, or 3x3 over (11, 22, 12) in m/N in 2D,
    d gamma = M^E d sigma (engineering Voigt, compression positive)."""
    return elastic_compliance(np.array(compute_moduli(net, geometric=geometric, **kw)["C"]))


#: Voigt index (engineering order 11, 22, 33, 23, 13, 12) of the shear in the plane (i, j)
_SHEAR_INDEX = {frozenset((1, 2)): 3, frozenset((0, 2)): 4, frozenset((0, 1)): 5}


def transversely_isotropic(C: np.ndarray, axis: int = 2) -> dict:
    """Transversely isotropic constants of the 6x6 C about the symmetry axis ``axis``
    (0 = x, 1 = y, 2 = z; default z, the axis of the oedometric and triaxial loadings).

    In [Roux-review]'s labels (Eq. 9, index 1 = the symmetry axis L, 2 and 3 the transverse
    axes T): C11 = C_LL, C12 = C_LT, C22 = C_TT, C23 = C_TT', C44 the shear in the transverse
    plane, C55 the axial-transverse shears; each averaged over its equivalent entries of the
    symmetrised C. The engineering constants are those of the transversely isotropic
    projection (S = the inverse of its normal 3x3 block): E_L = 1/S_LL, E_T = 1/S_TT,
    nu_LT = -S_LT/S_LL (transverse contraction under an axial stress), nu_TT = -S_TT'/S_TT,
    G_LT = C55, G_TT = C44; ``C44_eq10`` = (C22 - C23)/2 (Eq. 10, = C44 for an exactly
    transversely isotropic C). Units: those of C."""
    C = np.asarray(C, float)
    if C.shape != (6, 6):
        raise ValueError(f"transversely_isotropic: C must be 6x6, got {C.shape}")
    if axis not in (0, 1, 2):
        raise ValueError(f"transversely_isotropic: axis must be 0, 1 or 2, got {axis!r}")
    Cs = 0.5 * (C + C.T)
    b, c = [k for k in range(3) if k != axis]
    s_lat = _SHEAR_INDEX[frozenset((b, c))]
    s_ax = [_SHEAR_INDEX[frozenset((axis, b))], _SHEAR_INDEX[frozenset((axis, c))]]
    c11, c12 = Cs[axis, axis], (Cs[axis, b] + Cs[axis, c]) / 2
    c22, c23 = (Cs[b, b] + Cs[c, c]) / 2, Cs[b, c]
    c44, c55 = Cs[s_lat, s_lat], (Cs[s_ax[0], s_ax[0]] + Cs[s_ax[1], s_ax[1]]) / 2
    out = dict(
        axis=int(axis),
        C11=float(c11),
        C12=float(c12),
        C22=float(c22),
        C23=float(c23),
        C44=float(c44),
        C55=float(c55),
        C44_eq10=float((c22 - c23) / 2),
    )
    M = np.array([[c11, c12, c12], [c12, c22, c23], [c12, c23, c22]])
    try:
        S = np.linalg.inv(M)
    except np.linalg.LinAlgError:
        return out
    out.update(
        E_L=float(1 / S[0, 0]),
        E_T=float(1 / S[1, 1]),
        nu_LT=float(-S[0, 1] / S[0, 0]),
        nu_TT=float(-S[1, 2] / S[1, 1]),
        G_LT=float(c55),
        G_TT=float(c44),
    )
    return out


def derived_constants(C: np.ndarray, axis: int = 2) -> dict:
    """Compliances and the constants derived from C: Young moduli E_i and Poisson ratios
    nu_ij = -S_ji/S_ii... (from the compliance S = C^-1), the transversely isotropic
    constants about the symmetry axis ``axis`` (default 2 = z, the loading axis of the
    oedometric and triaxial tests; :func:`transversely_isotropic`, key
    ``transversely_isotropic``, and under its former name ``transversely_isotropic_axis1``,
    "axis 1" being [Roux-review]'s label of the symmetry axis), bulk modulus of
    [Roux-review] Eq. 11 and the compliance S_P of Eq. 31 for K0 = 1.
    2D (3x3 C over (11, 22, 12)): compliance, E_1, E_2, nu12, nu21, the shear modulus C33
    and S_P = S11 + S22 + 2 S12 (area strain per unit isotropic stress increment)."""
    C = np.asarray(C)
    out = {}
    try:
        S = elastic_compliance(C)
    except ValueError:
        return out
    out["compliance"] = S.tolist()
    d = 2 if C.shape == (3, 3) else 3
    E = 1.0 / np.diag(S)[:d]
    out["young_moduli"] = E.tolist()
    out["poisson_ratios"] = {
        f"nu{a + 1}{b + 1}": float(-S[a, b] * E[a]) for a in range(d) for b in range(d) if a != b
    }
    out["S_P"] = float(S[:d, :d].sum())  # response to a stress increment prop. to 1
    if d == 2:
        out["shear_modulus_C33"] = float(C[2, 2])
        return out
    out["shear_moduli_voigt_44_55_66"] = [float(C[3, 3]), float(C[4, 4]), float(C[5, 5])]
    ti = transversely_isotropic(C, axis)
    out["transversely_isotropic"] = ti
    out["transversely_isotropic_axis1"] = {
        k: ti[k] for k in ("C11", "C12", "C22", "C23", "C44", "C55")
    }
    out["bulk_modulus_eq11"] = float(
        (C[0, 0] + 2 * (C[0, 1] + C[0, 2]) + C[1, 1] + C[2, 2] + 2 * C[1, 2]) / 9.0
    )
    return out


def split_blocks(K: sp.spmatrix, strain_cols: np.ndarray) -> tuple:
    """(Kuu (CSR), Kue, Keu, Kee (dense)) of a pinned stiffness K: u the free grain DOFs, e
    the strain columns."""
    import scipy.sparse as sp

    K = sp.csr_matrix(K)
    nf = K.shape[0]
    mask = np.ones(nf, bool)
    mask[strain_cols] = False
    uu = np.flatnonzero(mask)
    Kr = K[uu]
    Kuu = Kr[:, uu]
    Kue = Kr[:, strain_cols].toarray()
    del Kr
    Ks = K[strain_cols]
    Keu = Ks[:, uu].toarray()
    Kee = Ks[:, strain_cols].toarray()
    return Kuu, Kue, Keu, Kee


def structural_blocks(
    net: ProbeNetwork,
    pinning: Pinning,
    G: sp.spmatrix | None = None,
    cols: np.ndarray | None = None,
) -> tuple:
    """(Kuu, Kue, Keu, Kee) of the pinned structural stiffness K(1) = G^T Kc G (elastic
    contact stiffness), formed from the pinned rigidity matrix (module doc, "Assembly").
    ``cols``: the columns of the pinning basis that are the free DOFs, in the order of the
    rows of Kuu and Kue (default: the non-strain columns in order; :func:`compute_moduli`
    passes them grain by grain for the iterative solver, `probes.solvers.grain_major_columns`)."""
    import scipy.sparse as sp

    from .rigidity import rigidity_matrix
    from .stiffness import contact_stiffness

    if G is None:
        G = rigidity_matrix(net, pinning.layout)
    Kc = sp.coo_matrix(contact_stiffness(net))
    if np.any(Kc.row != Kc.col):
        raise ValueError("structural_blocks: the elastic contact stiffness is not diagonal")
    k = Kc.diagonal()
    P = sp.csc_matrix(pinning.basis)
    if cols is None:
        cols = pinning.free_cols
    Gu = sp.csr_matrix(G @ P[:, cols])
    Ge = (G @ P[:, pinning.strain_cols]).toarray()
    del G
    kGe = k[:, None] * Ge
    Kee = Ge.T @ kGe
    GuT = Gu.T.tocsr()
    Kue = np.asarray(GuT @ kGe)
    del kGe, Ge
    Gu.data *= np.repeat(k, np.diff(Gu.indptr))  # Kc Gu (Gu is not used afterwards)
    Kuu = sp.csr_matrix(GuT @ Gu)
    del GuT, Gu
    if net.law is not None and net.law.rolls:  # rolling and twisting springs: no strain
        from .stiffness import rotational_stiffness

        Pu = P[:, cols]
        Kuu = sp.csr_matrix(Kuu + Pu.T @ rotational_stiffness(net, pinning.layout) @ Pu)
    Kuu.sort_indices()
    return Kuu, Kue, Kue.T.copy(), Kee


def condense(
    K: sp.spmatrix | None,
    strain_cols: np.ndarray,
    volume: float,
    direct_max: int = 6000,
    rtol: float = 1e-8,
    symmetric: bool = True,
    near_null: np.ndarray | None = None,
    dof_aggregate: np.ndarray | None = None,
    blocks: tuple | None = None,
    amg_dtype: type = np.float32,
    dof_block: np.ndarray | None = None,
) -> tuple[np.ndarray, dict]:
    """Static condensation of K onto the strain columns: C = (Kee - Keu Kuu^-1 Kue) / V.
    Kuu is factorised once (splu) or solved by AMG-preconditioned CG (:mod:`probes.solvers`,
    multigrid cycle in ``amg_dtype``) for the 6 right-hand sides together. ``blocks``: the
    (Kuu, Kue, Keu, Kee) of K already split (K is then ignored; Kuu is overwritten).
    ``dof_block``: the grain of each DOF of Kuu when they are numbered grain by grain (the
    multigrid set-up then works on 6x6 blocks, :class:`probes.solvers.AmgPreconditioner`).
    Returns (C, info)."""
    from .solvers import SolveError, solve_spd

    if blocks is None:
        blocks = split_blocks(K, strain_cols)
    Kuu, Kue, Keu, Kee = blocks
    del blocks
    nu = Kuu.shape[0]
    t0 = time.perf_counter()
    if not symmetric:
        direct_max = max(direct_max, nu)  # CG needs a symmetric matrix
        if nu > 50000:
            raise SolveError(
                "non-symmetric stiffness (K(2) with tangential forces) too large "
                "for the direct solver"
            )
    X, info = solve_spd(
        Kuu,
        -Kue,
        direct_max=direct_max,
        rtol=rtol,
        near_null=near_null,
        dof_aggregate=dof_aggregate,
        symmetric=symmetric,
        overwrite_a=True,
        amg_dtype=amg_dtype,
        dof_block=dof_block,
    )
    info["solve_seconds"] = time.perf_counter() - t0
    C = (Kee + Keu @ X) / volume
    info["asymmetry"] = float(np.abs(C - C.T).max() / max(np.abs(C).max(), 1e-300))
    return C, info


def _density_and_wave_speeds(out: dict, net, C, B, Gm, axis: int) -> None:
    """The ``density`` and ``wave_speeds`` keys of :func:`compute_moduli`."""
    d = net.dimension
    # density of the sample: rho Phi in 3D (kg/m^3); in 2D the mass per unit area of the
    # cell (kg/m^2, masses per unit thickness), so that sqrt(modulus/density) is a speed
    if d == 3:
        rho = net.density * net.solid_fraction
    else:
        rho = float(np.sum(net.mass)) / net.volume if net.mass is not None else float("nan")
    if np.isfinite(rho) and rho > 0:
        # P-wave modulus of the isotropic average: B + 4G/3 in 3D, lambda + 2 mu = B + G in 2D
        mp = B + 4 * Gm / 3 if d == 3 else B + Gm
        out["density"] = rho
        out["wave_speeds"] = dict(
            V_P=float(np.sqrt(max(mp, 0) / rho)),
            V_S=float(np.sqrt(max(Gm, 0) / rho)),
            V_P_axes=[float(np.sqrt(max(C[a, a], 0) / rho)) for a in range(d)],
        )
        if d == 3 and not out["zero_modes"]:
            from openmm_gran.analysis.fabric import wave_speeds

            # Christoffel speeds along the symmetry axis and across it (P, SV, SH)
            w = wave_speeds(C, rho, axis)
            out["wave_speeds"].update(axis=w["axis"], along=w["along"], across=w["across"])


#: most status iterations of one elastoplastic column (:func:`elastoplastic_columns`)
ELASTOPLASTIC_MAX_ITER = 50


def _elastoplastic_stiffness(net, layout, G, Gr, U, K2):
    """K(1) (+ K2) in the full DOFs with the elastoplastic contacts that U loads (contact
    stiffness and rolling/twisting rows, :mod:`probes.stiffness`) and that status: the
    (sliding, rolling, twisting) masks of the backbone contacts."""
    import scipy.sparse as sp

    from .stiffness import (
        contact_stiffness,
        plastic_contacts,
        plastic_rotations,
        rotational_stiffness,
    )

    dU = G @ U
    K = G.T @ (contact_stiffness(net, dU=dU) @ G)
    status = [plastic_contacts(net, dU)]
    if net.law is not None and net.law.rolls and layout.rotations:
        dR = Gr @ U
        K = K + rotational_stiffness(net, layout, dU=dU, dR=dR)
        status += list(plastic_rotations(net, dU, dR))
    if K2 is not None:
        K = K + K2
    return sp.csr_matrix(K), status


def _factor(A):
    """LU of a pinned elastoplastic Kuu (nearly symmetric): symmetric mode, minimum degree
    on A + A^T (a fifth of COLAMD's fill on dense_500), threshold pivoting."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from .solvers import SolveError

    try:
        return spla.splu(
            sp.csc_matrix(A),
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.001,
            options=dict(SymmetricMode=True),
        )
    except RuntimeError as exc:  # a singular elastoplastic stiffness: a mechanism
        raise SolveError(f"elastoplastic stiffness: {exc}") from None


def _pinned_solve(K, pinning, cols):
    """Solve the pinned K for the unit strains ``cols``: (V dsigma (n_strain, k), the full
    U (layout.size, k)); a relative residual above 1e-8 is a SolveError."""
    import scipy.sparse as sp

    from .solvers import SolveError

    P = sp.csr_matrix(pinning.basis)
    Kuu, Kue, Keu, Kee = split_blocks(P.T @ K @ P, pinning.strain_cols)
    B = -Kue[:, cols]
    X = _factor(Kuu).solve(np.ascontiguousarray(B))
    res = np.linalg.norm(Kuu @ X - B, axis=0) / np.maximum(np.linalg.norm(B, axis=0), 1e-300)
    if np.any(res > 1e-8):
        raise SolveError(f"elastoplastic columns {cols}: relative residual {res.max():.2e}")
    Uf = np.zeros((P.shape[1], len(cols)))
    Uf[pinning.free_cols] = X
    Uf[pinning.strain_cols[cols], np.arange(len(cols))] = 1.0
    return Kee[:, cols] + Keu @ X, P @ Uf


def elastoplastic_columns(
    net: ProbeNetwork, pinning: Pinning, C: np.ndarray, geometric: bool = False
) -> tuple[np.ndarray, list]:
    """The columns of C (Pa; N/m in 2D) for unit strains in their loading direction
    (+gamma_J, compression positive): the contacts at the Coulomb limit, the rolling cap or
    the twisting cap that the response loads plastically take their elastoplastic
    stiffness (:func:`probes.stiffness.contact_stiffness`,
    :func:`probes.stiffness.rotational_contact_stiffness`), the others stay elastic. The
    status is iterated (elastic start; solve, re-evaluate, until the status that solved U
    is the one U loads), at most :data:`ELASTOPLASTIC_MAX_ITER` times (a SolveError
    naming the column beyond). A column whose status stays elastic is ``C``'s, unchanged.
    Returns (C, per column {iterations, sliding, rolling, twisting}: plastic counts)."""
    from .rigidity import rigidity_matrix, rotation_rows
    from .solvers import SolveError
    from .stiffness import geometric_stiffness

    lay = pinning.layout
    G = rigidity_matrix(net, lay)
    Gr = rotation_rows(net, lay) if lay.rotations else None
    K2 = geometric_stiffness(net, lay) if geometric else None
    C = np.array(C, float)
    ns = len(pinning.strain_cols)
    K, elastic = _elastoplastic_stiffness(net, lay, G, Gr, np.zeros(lay.size), K2)
    cols, Us = _pinned_solve(K, pinning, list(range(ns)))
    report = []
    for J in range(ns):
        col, U, prev = cols[:, J], Us[:, J], elastic
        for it in range(1, ELASTOPLASTIC_MAX_ITER + 2):
            K, status = _elastoplastic_stiffness(net, lay, G, Gr, U, K2)
            if all(np.array_equal(a, b) for a, b in zip(status, prev)):
                break
            if it > ELASTOPLASTIC_MAX_ITER:
                raise SolveError(
                    f"elastoplastic column {J}: the plastic status did not settle in "
                    f"{ELASTOPLASTIC_MAX_ITER} iterations"
                )
            c, u = _pinned_solve(K, pinning, [J])
            col, U, prev = c[:, 0], u[:, 0], status
        counts = [int(np.sum(a)) for a in status] + [0] * (3 - len(status))
        if any(counts):
            C[:, J] = col / net.volume
        names = ("sliding", "rolling", "twisting")
        report.append(dict(iterations=it, **dict(zip(names, counts))))
    return C, report


def capped_counts(net: ProbeNetwork) -> dict:
    """Backbone contacts at the Coulomb limit (``sliding_contacts``), at the rolling cap
    (``rolling_capped_contacts``) and at the twisting cap (``twisting_capped_contacts``),
    as the contact law decides (:mod:`probes.stiffness`)."""
    from .stiffness import rolling_capped_contacts, sliding_contacts, twisting_capped_contacts

    a = net.active
    return dict(
        sliding_contacts=int(sliding_contacts(net)[a].sum()),
        rolling_capped_contacts=int(rolling_capped_contacts(net)[a].sum()),
        twisting_capped_contacts=int(twisting_capped_contacts(net)[a].sum()),
    )


def _assemble(net: ProbeNetwork, pinning: Pinning, geometric: bool, direct_max: int) -> tuple:
    """(blocks, near_null, dof_aggregate, dof_block) of :func:`compute_moduli`: the blocks
    (Kuu, Kue, Keu, Kee) of the pinned stiffness, K(1) formed from the rigidity matrix
    (:func:`structural_blocks`) with the free DOFs numbered grain by grain when the
    iterative solver takes them (above ``direct_max``: the products of the CG read each
    grain's rows together, `probes.solvers.grain_major_columns`), K(1) + K(2) formed whole
    and split (:func:`split_blocks`); above ``direct_max`` the multigrid's near-nullspace,
    grain aggregates and the grain of each DOF (None otherwise, and the grain for K(2))."""
    import scipy.sparse as sp

    from .rigidity import rigidity_matrix
    from .solvers import grain_major_columns, grain_of_free_dofs, network_near_null
    from .stiffness import geometric_stiffness, structural_stiffness

    G = rigidity_matrix(net, pinning.layout)
    cols = None  # the free DOFs in the order of split_blocks (K(2)) or grain by grain
    if geometric:
        K = structural_stiffness(net, pinning.layout, G) + geometric_stiffness(net, pinning.layout)
        del G
        P = pinning.basis
        blocks = split_blocks(sp.csr_matrix(P.T @ K @ P), pinning.strain_cols)
        del K
    else:
        cols = pinning.free_cols
        if len(cols) > direct_max:
            cols = grain_major_columns(pinning.basis, pinning.layout, cols)
        blocks = structural_blocks(net, pinning, G, cols)
        del G
    nn = agg = grain = None
    if blocks[0].shape[0] > direct_max and net.position is not None:
        nn, agg = network_near_null(net, pinning, cols)
        if cols is not None:  # numbered grain by grain
            grain = grain_of_free_dofs(pinning.basis[:, cols], pinning.layout)
    return blocks, nn, agg, grain


def compute_moduli(
    net: ProbeNetwork,
    geometric: bool = False,
    direct_max: int = 6000,
    pinning: Pinning | None = None,
    axis: int = 2,
    elastoplastic: bool = False,
) -> dict:
    """Moduli of the pinned backbone network (a :class:`probes.network.ProbeNetwork`;
    ``pinning``: its :class:`probes.network.Pinning`, default ``pin(net, strain=True)``;
    ``axis``: the symmetry axis of the transversely isotropic constants, default z);
    returns a dict (see the contract). ``elastoplastic``: each column of C for its unit
    strain in the loading direction, with the contacts at a cap (Coulomb, rolling,
    twisting) that it loads plastic (:func:`elastoplastic_columns`, key
    ``elastoplastic_columns``); default the elastic moduli (every contact elastic)."""
    from .network import pin, tangential_name

    t0 = time.perf_counter()
    pinning = pinning or pin(net, strain=True)
    blocks, nn, agg, grain = _assemble(net, pinning, geometric, direct_max)
    t_asm = time.perf_counter() - t0
    C, info = condense(
        None,
        pinning.strain_cols,
        net.volume,
        direct_max=direct_max,
        symmetric=not geometric or not np.any(net.ft),
        near_null=nn,
        dof_aggregate=agg,
        blocks=blocks,
        dof_block=grain,
    )
    del blocks
    info["assembly_seconds"] = t_asm
    C, ep = elastoplastic_columns(net, pinning, C, geometric) if elastoplastic else (C, [])
    B, Gm = isotropic_averages(C)
    summ = net.summary()
    d = net.dimension
    out = dict(
        C=C.tolist(),
        bulk_modulus=B,
        shear_modulus=Gm,
        pressure=net.pressure(),
        coordination=summ["coordination"],
        backbone_coordination=summ["backbone_coordination"],
        rattler_fraction=summ["rattler_fraction"],
        stress=net.stress().tolist(),
        solid_fraction=net.solid_fraction,
        tangential=tangential_name(net),
        geometric=bool(geometric),
        dimension=d,
        network=summ,
        pinning=pinning.report,
        solver=info,
        **capped_counts(net),
        zero_modes=zero_modes(C),
    )
    out["elastoplastic"] = bool(elastoplastic)
    out["elastoplastic_columns"] = ep
    # the compliance and the constants derived from it exist only for a C without zero modes
    out.update(derived_constants(C, axis))
    _density_and_wave_speeds(out, net, C, B, Gm, axis)
    out["seconds"] = time.perf_counter() - t0
    return out


def build_parser() -> argparse.ArgumentParser:
    """The command line of the probe."""
    ap = argparse.ArgumentParser(
        prog="python -m probes.moduli", description="Elastic moduli of the pinned contact network"
    )
    ap.add_argument("state", help="state file (openmm-gran/state HDF5)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument(
        "--tangential",
        choices=["mindlin", "none"],
        default=None,
        help="tangential contact stiffness: mindlin (K_T of the contact law) or "
        "none (central forces only); default: the state's contact model",
    )
    ap.add_argument("--geometric", action="store_true", help="add the geometric stiffness K(2)")
    ap.add_argument(
        "--elastoplastic",
        action="store_true",
        help="each column for its unit strain in the loading direction, the contacts at "
        "the Coulomb limit, the rolling or the twisting cap that it loads plastic "
        "(default: elastic moduli)",
    )
    ap.add_argument(
        "--axis",
        type=int,
        default=2,
        choices=[0, 1, 2],
        help="symmetry axis of the transversely isotropic constants (0 = x, "
        "1 = y, 2 = z; default z, the axis of the oedometric and "
        "triaxial loadings)",
    )
    ap.add_argument(
        "--direct-max",
        type=int,
        default=6000,
        help="largest system (degrees of freedom) solved by sparse LU, above: "
        "AMG-preconditioned CG",
    )
    ap.add_argument(
        "--rrd", help="write the contact network with its force chains to this rerun file"
    )
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --rrd file")
    from openmm_gran.cli.arguments import use

    use(ap)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    from ._load import ProbeInputError, load_state, require_backbone
    from .estimates import estimates
    from .network import contact_network
    from .solvers import SolveError

    try:
        state = load_state(args.state)
        net = contact_network(state, args.tangential)
        require_backbone(net, args.state)
        out = compute_moduli(
            net,
            geometric=args.geometric,
            direct_max=args.direct_max,
            axis=args.axis,
            elastoplastic=args.elastoplastic,
        )
        out["estimates"] = estimates(net)
        out["file"] = args.state
        if args.rrd:
            from ._rerun import record_network

            record_network(
                args.rrd,
                [net],
                labels=[args.state],
                overwrite=args.overwrite,
                scalars=[
                    dict(
                        bulk_modulus=out["bulk_modulus"],
                        shear_modulus=out["shear_modulus"],
                        backbone_coordination=out["backbone_coordination"],
                    )
                ],
                application_id="probes-moduli",
            )
            out["rrd"] = args.rrd
    except (ProbeInputError, SolveError, FileExistsError) as exc:
        print(f"probes.moduli: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(out))
    else:
        # moduli and pressure of disks are forces per unit length (N/m)
        unit = "Pa" if int(out.get("dimension", 3)) == 3 else "N/m"
        print(
            f"B = {out['bulk_modulus']:.6g} {unit}, G = {out['shear_modulus']:.6g} {unit}, "
            f"P = {out['pressure']:.6g} {unit}, z = {out['coordination']:.4f}, "
            f"z* = {out['backbone_coordination']:.4f}, x0 = {out['rattler_fraction']:.4f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
