"""Voigt and Reuss estimates of the elastic moduli ([Roux-review] Sect. 4.2, [Roux-lectures-1]).

Two forms of each:

* the closed formulas of [Roux-review] for equal spheres of diameter a (Eqs. 12-13, 23-29 Voigt,
  30-32 Reuss), using z (backbone contacts per grain of the whole sample), Phi, P, E~ = E/(1-nu^2),
  alpha_T = K_T/K_N and the reduced moments of the normal forces;
* the exact discrete bounds of the same network the moduli are computed on: Voigt =
  affine trial field (u~ = 0, theta = 0): C^V = k/V with k the strain block of K(1), and the
  optimal-common-spin version (all theta_i equal, optimised, [Roux-review] Eq. 29 in discrete form),
  both upper bounds of C in the sense of quadratic forms, hence B^V >= B and G^V >= G for the
  contract averages; Reuss = trial forces df = (dP/P) f balancing a stress increment
  proportional to the current stress ([Roux-lectures-1] variational approach II):
  S_P^R = sum_c (F_N^2/K_N + |F_T|^2/K_T) / (V P^2) >= S_P = s.M.s (s = sigma/P in Voigt
  order), so B^R = 1/S_P^R <= 1/S_P <= B (contract average).

Two dimensions (disks): the discrete bounds hold as they are, with C^V a 3x3 matrix over
(11, 22, 12) (N/m), the common spin the single theta_z, V the cell area, P = tr(sigma)/2 and
s = (s11, s22, s12); C <= C^V and s.M.s <= S_P^R as before. The closed formulas of
[Roux-review] are for Hertzian spheres and are not evaluated in 2D.
"""

from __future__ import annotations

import numpy as np

from .network import ProbeNetwork, layout_of
from .rigidity import rigidity_matrix
from .stiffness import contact_stiffness
from .tensors import isotropic_averages


def _isotropic(C):
    return isotropic_averages(C)


def voigt_formula(net: ProbeNetwork) -> dict:
    """[Roux-review] Eqs. 23-29 (equal spheres, a = mean diameter): the Voigt moduli of
    the closed formulas of Hertzian spheres and their scale C0 (Pa), with Z(1/3) (-)."""
    a = net.active
    fn, nn = net.fn[a], net.normal[a]
    nb = net.n
    z = 2.0 * a.sum() / nb
    phi = net.solid_fraction
    P = _backbone_pressure(net)
    Et = net.young_modulus / (1 - net.poisson_ratio**2)
    nu = net.poisson_ratio
    alpha = (2 - 2 * nu) / (2 - nu) if net.frictional else 0.0
    Z13 = np.mean(fn ** (1 / 3)) / np.mean(fn) ** (1 / 3)
    BV = 0.5 * Z13 * (z * phi * Et / (3 * np.pi)) ** (2 / 3) * P ** (1 / 3)
    GV = (6 + 9 * alpha) / 10 * BV
    C0 = 3 ** (4 / 3) / (2 * np.pi ** (2 / 3)) * (z * phi) ** (2 / 3) * Et ** (2 / 3) * P ** (1 / 3)
    f = fn / fn.mean()
    A = np.array([np.mean(f ** (1 / 3) * nn[:, k] ** 2) for k in range(3)])
    Bm = np.array(
        [
            [np.mean(f ** (1 / 3) * nn[:, p] ** 2 * nn[:, q] ** 2) for q in range(3)]
            for p in range(3)
        ]
    )
    C = np.zeros((6, 6))
    for p in range(3):
        C[p, p] = C0 * ((1 - alpha) * Bm[p, p] + alpha * A[p])
        for q in range(p + 1, 3):
            C[p, q] = C[q, p] = C0 * (1 - alpha) * Bm[p, q]
    # shear moduli: Eq. 28 (no spin) generalised to the three planes, Eq. 29 (common spin)
    planes = {3: (1, 2), 4: (0, 2), 5: (0, 1)}
    C_spin = C.copy()
    for I, (p, q) in planes.items():
        C[I, I] = C0 * ((1 - alpha) * Bm[p, q] + 0.25 * alpha * (A[p] + A[q]))
        C_spin[I, I] = C0 * ((1 - alpha) * Bm[p, q] + alpha * A[p] * A[q] / (A[p] + A[q]))
    B, G = _isotropic(C_spin)
    return dict(
        B_voigt_eq23=float(BV),
        G_voigt_eq23=float(GV),
        C0=float(C0),
        Z_1_3=float(Z13),
        C_voigt_eq26_29=C_spin.tolist(),
        B_voigt_eq26_29=B,
        G_voigt_eq26_29=G,
        C44_voigt_eq28_no_spin=[float(C[k, k]) for k in (3, 4, 5)],
    )


def reuss_formula(net: ProbeNetwork) -> dict:
    """[Roux-review] Eqs. 13 and 32: Z~(5/3) (-), the Reuss compliance S_P (1/Pa) and its
    bulk modulus B = 1/S_P (Pa)."""
    a = net.active
    fn = net.fn[a]
    ftn = np.linalg.norm(net.ft[a], axis=1)
    z = 2.0 * a.sum() / net.n
    phi = net.solid_fraction
    P = _backbone_pressure(net)
    Et = net.young_modulus / (1 - net.poisson_ratio**2)
    nu = net.poisson_ratio
    alpha = (2 - 2 * nu) / (2 - nu) if net.frictional else np.inf
    rtn = np.where(fn > 0, ftn / np.where(fn > 0, fn, 1), 0)
    Zt = np.mean(fn ** (5 / 3) * (1 + rtn**2 / alpha)) / np.mean(fn) ** (5 / 3)
    SP = 2 * (3 * np.pi / (z * phi)) ** (2 / 3) * Zt / (Et ** (2 / 3) * P ** (1 / 3))
    return dict(Z_tilde_5_3=float(Zt), S_P_reuss_eq32=float(SP), B_reuss_eq32=float(1 / SP))


def _backbone_pressure(net: ProbeNetwork) -> float:
    """tr(sigma)/d of the backbone contacts (Pa; N/m in 2D)."""
    a = net.active
    f = net.fn[a, None] * net.normal[a] + net.ft[a]
    return float(np.einsum("ca,ca->", f, net.branch[a]) / (net.dimension * net.volume))


def voigt_discrete(net: ProbeNetwork) -> dict:
    """Exact affine (Voigt) moduli of the network (Pa; N/m in 2D): without and with the
    optimal common spin."""
    lay = layout_of(net)
    G = rigidity_matrix(net, lay)
    Kc = contact_stiffness(net)
    Ge = G[:, lay.strain0 : lay.strain0 + lay.n_strain].toarray()
    CV = Ge.T @ (Kc @ Ge) / net.volume
    B, Gm = _isotropic(CV)
    out = dict(C_voigt=CV.tolist(), B_voigt=B, G_voigt=Gm)
    if lay.rotations:
        nr = lay.n_rot
        Gw = np.stack(
            [
                np.asarray(G[:, lay.rot0 + a : lay.strain0 : nr].sum(axis=1)).ravel()
                for a in range(nr)
            ],
            axis=1,
        )
        Kww = Gw.T @ (Kc @ Gw)
        Kwe = Gw.T @ (Kc @ Ge)
        CVs = CV - Kwe.T @ np.linalg.lstsq(Kww, Kwe, rcond=None)[0] / net.volume
        B2, G2 = _isotropic(CVs)
        out.update(C_voigt_spin=CVs.tolist(), B_voigt_spin=B2, G_voigt_spin=G2)
    return out


def reuss_discrete(net: ProbeNetwork) -> dict:
    """The discrete Reuss bound (module doc): S_P_reuss = sum_c (F_N^2/K_N + |F_T|^2/K_T) /
    (V P^2) (1/Pa; m/N in 2D) over the backbone contacts, B_reuss = 1/S_P_reuss (Pa; N/m),
    the stress direction s = sigma/P (Voigt order) and the backbone pressure P."""
    a = net.active
    fn, kn, kt = net.fn[a], net.kn[a], net.kt[a]
    ft2 = np.sum(net.ft[a] ** 2, axis=1)
    P = _backbone_pressure(net)
    w = fn**2 / kn + np.where(kt > 0, ft2 / np.where(kt > 0, kt, 1), 0)
    SP = float(w.sum() / (net.volume * P**2))
    f = fn[:, None] * net.normal[a] + net.ft[a]
    sig = np.einsum("ca,cb->ab", f, net.branch[a]) / net.volume
    s = np.array([sig[a, b] for a, b in layout_of(net).voigt]) / P
    return dict(S_P_reuss=SP, B_reuss=1.0 / SP, stress_direction=s.tolist(), backbone_pressure=P)


def estimates(net: ProbeNetwork) -> dict:
    """All estimates of ``net``: the discrete Voigt and Reuss bounds, and in 3D the closed
    formulas of [Roux-review] (:func:`voigt_formula`, :func:`reuss_formula`); moduli in Pa
    (N/m in 2D), keys in docs/OUTPUTS.md (``estimates`` of probes.moduli)."""
    out = {}
    out.update(voigt_discrete(net))
    out.update(reuss_discrete(net))
    if net.dimension == 2:  # the closed formulas are those of Hertzian spheres
        return out
    out.update(voigt_formula(net))
    out.update(reuss_formula(net))
    return out
