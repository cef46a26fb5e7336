"""Degrees of indeterminacy of the pinned contact network by sparse inertia counts, and the
reduced shear modulus g_a against z* ([Roux-review] Eqs. 33-35, Fig. 14).

k = dim Ker G (mechanisms) and h = dim Ker G^T (self-stresses) are counted without a dense
SVD: with D_c the column scaling making diag(G^T G) = 1, the number of eigenvalues of the
symmetric positive semi-definite A = D_c G^T G D_c below a threshold tau is, by Sylvester's
law of inertia, the number of negative pivots of the LDL^T factorisation of A - tau I
(computed as a sparse LU with diagonal pivoting in symmetric mode, scipy/SuperLU, for which
the diagonal of U is D when the row and column permutations coincide, which is checked).
Likewise h from D_r G G^T D_r. Before that, G is scaled to unit columns then unit rows
(kernel dimensions unchanged; rotation columns would otherwise carry R ~ 5e-4 and put
genuine eigenvalues near 1e-7). The count is repeated at tau and 1e-3 tau; equal counts mean
no eigenvalue lies in between (numerical zeros are ~1e-15: "gap_ok"). Both are computed
independently, so the identity N_f + h = m N_c + k is a check, not an assumption.

Reduced shear modulus ([Roux-review], Fig. 14: "G divided by density and average contact
stiffness"): g_a = G a / (Phi <K_N>) with a the mean diameter and <K_N> the mean normal stiffness of
the backbone contacts (dimensionless; our reading of the figure's normalisation, which only
fixes the constant in G proportional to H). Predicted degrees of force indeterminacy:
frictionless H = n (1 - x0)(z* - 6)/2 (Eq. 33), frictional H = 3 n (1 - x0)(z** - 4)/2 with
z** = z* + 2 x2 / (3 (1 - x0)) (Eqs. 34, 35); periodic cells add O(1) global terms (the 3
translations, 6 strains when these are DOFs).

Two dimensions (disks): per disk f = 3 DOFs (u_x, u_y, theta_z) with friction, f = 2
without; per contact m = 2 rows with friction, 1 without. With n_b = n (1 - x0) backbone
disks, H - K = m N_c - f n_b = n_b (m z*/2 - f): frictionless H = n_b (z* - 4)/2 (rigid
frictionless disks are isostatic at z* = 4), frictional H = n_b (z* - 3) (no correction for
2-coordinated disks: they have no free rotation, probes.network), plus the O(1) global
terms (2 translations, 3 strains). These are the "H_predicted" values; g_a is
G a^(d-2)/(Phi <K_N>), i.e. G/(Phi <K_N>) in 2D (G and K_N both in N/m).

Command line: ``python -m probes.indeterminacy STATE.h5 [STATE2.h5 ...] --json
[--tangential mindlin|none] [--strain]``: k, h, the identity, Eq. 33/35, g_a per state, and
with several states a linear fit g_a = c (z - z0) (z = z* frictionless, z** frictional).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .network import ProbeNetwork, pin
from .rigidity import rigidity_matrix
from .solvers import SolveError


def count_below(A: sp.spmatrix, tau: float) -> int:
    """Number of eigenvalues of the symmetric sparse A below tau (inertia of A - tau I)."""
    A = sp.csc_matrix(A)
    n = A.shape[0]
    if n == 0:
        return 0
    M = sp.csc_matrix(A - tau * sp.eye(n, format="csc"))
    lu = spla.splu(
        M, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True)
    )
    if not np.array_equal(lu.perm_r, lu.perm_c):
        raise SolveError(
            "inertia count: the factorisation left the diagonal (row and "
            "column permutations differ)"
        )
    d = lu.U.diagonal()
    if not np.all(np.isfinite(d)) or np.any(d == 0):
        raise SolveError("inertia count: zero pivot (tau is an eigenvalue)")
    return int(np.sum(d < 0))


def _normalised_gram(A):
    """D A D with D = diag(A)^-1/2 on the non-zero diagonal (zero rows/cols stay zero)."""
    d = A.diagonal()
    s = np.where(d > 0, 1.0 / np.sqrt(np.where(d > 0, d, 1.0)), 0.0)
    return sp.csc_matrix(A.multiply(s[:, None]).multiply(s[None, :])), int(np.sum(d == 0))


def sparse_indeterminacy(
    G: sp.spmatrix, basis: sp.spmatrix | None = None, tau: float = 1e-9
) -> dict:
    """k, h of G (restricted to the columns of ``basis``) by inertia counts (module doc)."""
    t0 = time.perf_counter()
    A = sp.csr_matrix(G @ basis if basis is not None else G)
    nrow, ncol = A.shape
    out = dict(n_free=int(ncol), n_rows=int(nrow), method="sparse-inertia", tau=tau)
    # A_s = D_r A D_c, columns then rows scaled to unit norm (rotation columns carry R ~ 5e-4
    # otherwise): kernel dimensions of A_s and A_s^T are those of A and A^T, and A_s^T A_s,
    # A_s A_s^T share their non-zero spectrum, so both counts see the same gap
    cn = np.sqrt(np.asarray(A.multiply(A).sum(0)).ravel())
    A = sp.csr_matrix(A.multiply(np.where(cn > 0, 1 / np.where(cn > 0, cn, 1), 0)[None, :]))
    rn = np.sqrt(np.asarray(A.multiply(A).sum(1)).ravel())
    A = sp.csr_matrix(A.multiply(np.where(rn > 0, 1 / np.where(rn > 0, rn, 1), 0)[:, None]))
    for name, M in (("k", A.T @ A), ("h", A @ A.T)):
        Mn, zero = _normalised_gram(sp.csr_matrix(M))
        # zero rows/columns stay zero: eigenvalue 0, counted (-tau pivot)
        c1 = count_below(Mn, tau)
        c2 = count_below(Mn, 1e-3 * tau)
        out[name] = c1
        out[f"{name}_gap_ok"] = bool(c1 == c2)
        out[f"zero_{'columns' if name == 'k' else 'rows'}"] = zero
    out["rank"] = ncol - out["k"]
    out["identity_holds"] = bool(ncol + out["h"] == nrow + out["k"])
    out["seconds"] = time.perf_counter() - t0
    return out


def network_indeterminacy(
    net: ProbeNetwork, strain: bool = False, tau: float = 1e-9, pin_translation: bool = False
) -> dict:
    """k and h of the pinned backbone (rattlers out, 2-coordinated spins and frictionless
    rotations pinned; global translations free unless ``pin_translation``; strain DOFs
    only with ``strain``), with the predictions of [Roux-review] Eqs. 33-35."""
    p = pin(net, strain=strain, pin_translation=pin_translation)
    G = rigidity_matrix(net, p.layout)
    r = sparse_indeterminacy(G, p.basis, tau)
    s = net.summary()
    n, x0, zs = s["n_grains"], s["rattler_fraction"], s["backbone_coordination"]
    d = net.dimension
    m = p.layout.n_trans if net.frictional else 1  # rows per contact
    f = p.layout.n_trans + (p.layout.n_rot if net.frictional else 0)  # DOFs per grain
    if net.frictional and d == 3:
        zss = s["corrected_coordination_zss"]
        r["H_eq35"] = 1.5 * n * (1 - x0) * (zss - 4)
        r["z_for_fit"] = zss
    else:
        zss = zs
        if d == 3:
            r["H_eq33"] = 0.5 * n * (1 - x0) * (zs - 6)
        r["z_for_fit"] = zs
    # n_b (m z/2 - f): Eqs. 33/35 in 3D (with z** frictional), module doc in 2D
    r["H_predicted"] = n * (1 - x0) * (m * zss / 2 - f)
    r["isostatic_coordination"] = 2 * f / m
    r["dimension"] = d
    r["m"] = m
    r["n_contacts_backbone"] = s["n_backbone_contacts"]
    r["pinning"] = p.report
    r["network"] = s
    return r


def reduced_shear_modulus(net: ProbeNetwork, shear_modulus: float) -> float:
    """g_a = G a^(d-2) / (Phi <K_N>) (-) (module doc): G a/(Phi <K_N>) in 3D, G/(Phi <K_N>)
    in 2D, with the ``shear_modulus`` G (Pa; N/m in 2D), a the mean diameter of the
    backbone (m) and <K_N> its mean normal stiffness (N/m)."""
    a = 2.0 * net.radius[~net.rattler].mean()
    return float(
        shear_modulus * a ** (net.dimension - 2) / (net.solid_fraction * net.kn[net.active].mean())
    )


def reduced_shear_modulus_lectures(net: ProbeNetwork, shear_modulus: float) -> float:
    """g_a of [Roux-lectures-1] (the slide "G has anomalous scaling with pressure", used in
    [Roux-review] Fig. 14 and by ``python -m protocols.reproduce ga-zstar``), 3D only:

        g_a = G z^(1/3) / (Ẽ^(2/3) P^(1/3) Z(1/3) (1 - x0) Φ^(2/3))

    z = 2 N_c/N (all grains), Ẽ = E/(1 - ν²), P the pressure of the network's stress,
    Z(1/3) = <F_N^(1/3)>/<F_N>^(1/3) over the contacts carrying a force, x0 the rattler
    fraction. It differs from :func:`reduced_shear_modulus` (G a/(Φ <K_N>)) by the (1 - x0)
    factor and by expressing <K_N> through P: with the Hertz law (K_N = 3^(1/3) Ẽ^(2/3)
    a^(1/3) F_N^(1/3)/2) and P = z Φ <F_N>/(π a²), G a/(Φ <K_N>) = 2 (1 - x0) g_a/(3π)^(1/3)
    for monodisperse beads, to the difference between the backbone's and all contacts'
    averages (tests/test_reproductions.py checks it)."""
    if net.dimension != 3:
        raise ValueError("the g_a of [Roux-lectures-1] is defined for spheres (3D)")
    fn = np.asarray(net.fn, float)
    fn = fn[fn > 0]
    s = net.summary()
    z, x0 = s["coordination"], s["rattler_fraction"]
    z13 = float(np.mean(fn ** (1 / 3)) / np.mean(fn) ** (1 / 3))
    e_tilde = net.young_modulus / (1 - net.poisson_ratio**2)
    return float(
        shear_modulus
        * z ** (1 / 3)
        / (
            e_tilde ** (2 / 3)
            * net.pressure() ** (1 / 3)
            * z13
            * (1 - x0)
            * net.solid_fraction ** (2 / 3)
        )
    )


def fit_ga(z: np.ndarray, ga: np.ndarray) -> dict:
    """Least-squares line g_a = c (z - z0); returns {"slope": c, "z0": z0} (both -), or {}
    with fewer than two distinct z."""
    z, ga = np.asarray(z, float), np.asarray(ga, float)
    if len(z) < 2 or np.ptp(z) == 0:
        return {}
    c, b = np.polyfit(z, ga, 1)
    return dict(slope=float(c), z0=float(-b / c))


def build_parser() -> argparse.ArgumentParser:
    """The command line of the probe."""
    ap = argparse.ArgumentParser(
        prog="python -m probes.indeterminacy",
        description="Degrees of indeterminacy k, h of the pinned contact network, and g_a vs z*",
    )
    ap.add_argument("states", nargs="+", metavar="STATE.h5", help="one or more state files")
    ap.add_argument(
        "--json", action="store_true", help="print one JSON object (keys: docs/OUTPUTS.md)"
    )
    ap.add_argument(
        "--tangential",
        choices=["mindlin", "none"],
        default=None,
        help="tangential contact stiffness: mindlin (K_T of the contact law) or "
        "none (central forces only); default: the state's contact model",
    )
    ap.add_argument(
        "--strain",
        action="store_true",
        help="include the 6 strain degrees of freedom (default: cell fixed)",
    )
    ap.add_argument(
        "--tau",
        type=float,
        default=1e-9,
        help="eigenvalue threshold of the inertia counts, relative to the "
        "largest diagonal entry (-)",
    )
    ap.add_argument(
        "--rrd",
        help="write the contact networks (one frame per state) with "
        "their force chains to this rerun file",
    )
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --rrd file")
    from openmm_gran.cli.arguments import use

    use(ap)
    return ap


def main(argv: list[str] | None = None) -> int:
    from ._load import ProbeInputError, load_state, require_backbone
    from .moduli import compute_moduli
    from .network import contact_network

    ap = build_parser()
    args = ap.parse_args(argv)
    rows, nets = [], []
    try:
        for path in args.states:
            net = contact_network(load_state(path), args.tangential)
            require_backbone(net, path)
            r = network_indeterminacy(net, strain=args.strain, tau=args.tau)
            m = compute_moduli(net)
            r["shear_modulus"] = m["shear_modulus"]
            r["g_a"] = reduced_shear_modulus(net, m["shear_modulus"])
            r["file"] = path
            rows.append(r)
            if args.rrd:
                nets.append(net)
        if args.rrd:
            from ._rerun import record_network

            record_network(
                args.rrd,
                nets,
                labels=args.states,
                overwrite=args.overwrite,
                scalars=[
                    dict(
                        k=float(r["k"]),
                        h=float(r["h"]),
                        g_a=r["g_a"],
                        shear_modulus=r["shear_modulus"],
                    )
                    for r in rows
                ],
                application_id="probes-indeterminacy",
            )
    except (ProbeInputError, SolveError, FileExistsError) as exc:
        print(f"probes.indeterminacy: error: {exc}", file=sys.stderr)
        return 2
    out = dict(states=rows, fit=fit_ga([r["z_for_fit"] for r in rows], [r["g_a"] for r in rows]))
    if args.rrd:
        out["rrd"] = args.rrd
    if args.json:
        print(json.dumps(out))
    else:
        for r in rows:
            print(
                f"{r['file']}: k = {r['k']}, h = {r['h']}, identity "
                f"{'holds' if r['identity_holds'] else 'FAILS'}, g_a = {r['g_a']:.4g}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())


def dilute(net: ProbeNetwork, n_remove: int, seed: int = 0) -> ProbeNetwork:
    """A copy of ``net`` with ``n_remove`` random backbone contacts deleted and the rattlers
    recomputed (a numerical experiment on the G proportional to H relation: the stiffness
    K(1) needs no force balance, so the diluted network is probed as it is)."""
    from .network import rattler_min_contacts, remove_rattlers

    rng = np.random.default_rng(seed)
    act = np.flatnonzero(net.active)
    drop = rng.choice(act, size=min(int(n_remove), len(act)), replace=False)
    keep = np.ones(net.nc, bool)
    keep[drop] = False
    b = dataclasses.replace(net, contacts=net.contacts.subset(keep), rattler=None, active=None)
    remove_rattlers(b, rattler_min_contacts(net.dimension, net.frictional))
    return b
