"""The NumPy form of the contact law: geometry, the vectorised contact update, torques and
stresses. The law itself (normal, damping, tangential, cohesion sub-models and their formulas)
is defined once in :mod:`openmm_gran.contact`; this module evaluates those formulas with NumPy
(`contact_update`), for stresses, energies and probes, and as the reference the compiled
backends are tested against. docs/ENGINE.md specifies the update.

Units: SI. Sign conventions: n points from i to j, r = x_j + img∘L - x_i is the branch
vector, h = R_i + R_j - |r| the overlap (> 0 in contact), Fc the force exerted by i on j
(repulsive normal part along +n), S its tangential part.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from openmm_gran.analysis.network import overlap_from_branch  # noqa: F401 (the geometry lives in network)
from openmm_gran.contact.expr import numpy_function
from openmm_gran.contact.law import (
    ContactLaw,  # noqa: F401 (re-export)
    PairConstants,
)
from openmm_gran.contact.normal import Hertz

if TYPE_CHECKING:  # the annotations only
    from openmm_gran.state.state import Materials

_HERTZ = Hertz()
_fn = numpy_function(_HERTZ.formula("force"), ("h", "kh"))
_kn = numpy_function(_HERTZ.formula("stiffness"), ("h", "kh"))
_en = numpy_function(_HERTZ.formula("energy"), ("h", "kh"))


def pair_constants(
    i: np.ndarray,
    j: np.ndarray,
    radius: np.ndarray,
    material: np.ndarray,
    materials: Materials,
    mass: np.ndarray,
    law: ContactLaw | None = None,
) -> PairConstants:
    """Constants of the pairs (i[k], j[k]) (see `ContactLaw.pair_constants`); without a law,
    those of the default (cohesionless Hertz-Mindlin) model."""
    if law is None:
        from openmm_gran.state.state import ContactModel

        law = ContactLaw(ContactModel())
    return law.pair_constants(i, j, radius, material, materials, mass)


# The three functions below are the Hertz law's (the default model); the law of a run is
# `ContactLaw.normal_force` etc., which `contact_update` uses.
def normal_force(h: np.ndarray, hertz: np.ndarray) -> np.ndarray:
    """Elastic Hertz force k_H h^1.5 (N), zero for h <= 0."""
    hp = np.maximum(h, 0.0)
    return np.where(hp > 0, _fn(hp, hertz), 0.0)


def normal_stiffness(h: np.ndarray, hertz: np.ndarray) -> np.ndarray:
    """K_N = dF_N/dh = (3/2) k_H h^0.5 (N/m), zero for h <= 0."""
    hp = np.maximum(h, 0.0)
    return np.where(hp > 0, _kn(hp, hertz), 0.0)


def normal_energy(h: np.ndarray, hertz: np.ndarray) -> np.ndarray:
    """Elastic energy (2/5) k_H h^2.5 (J)."""
    hp = np.maximum(h, 0.0)
    return np.where(hp > 0, _en(hp, hertz), 0.0)


@dataclass
class ContactUpdate:
    """Result of one contact update (arrays of length P)."""

    force: np.ndarray  # Fc_new (P, 3), N, exerted by i on j
    normal: np.ndarray  # n (P, 3)
    overlap: np.ndarray  # h (P,), m
    normal_force: np.ndarray  # repulsive F_N (P,), damping included, >= 0
    elastic_normal: np.ndarray  # elastic normal force of the law, e.g. k_H h^1.5 (P,)
    tangential: np.ndarray  # S_new (P, 3)
    sliding: np.ndarray  # bool (P,), Coulomb cap active
    dissipated: np.ndarray  # energy dissipated in this step (P,), J
    elastic_energy: np.ndarray  # E_N + E_T (+ bridge potential) after the step (P,), J
    arm_i: np.ndarray  # lever arm R_i - h/2 (P,), m (0 when not touching)
    arm_j: np.ndarray  # lever arm R_j - h/2 (P,), m
    cohesion: np.ndarray | None = None  # central bridge force (P,), N (attraction < 0)
    #: rolling and twisting resistance (with law.rolls): history, moments, their energy
    #: (not in elastic_energy and dissipated, which are those of the forces)
    rolling: RollingUpdate | None = None


_FORMS: dict = {}


def _forms(law: ContactLaw) -> dict:
    """NumPy functions of the law's formulas (cached by kernel variant)."""
    key = law.kernel_key
    if key not in _FORMS:
        f = {"fd": numpy_function(law.damping.formula("force"), ("dn", "kn", "ms", "zeta", "gdt"))}
        if law.tangential.active:
            t = law.tangential
            f["kt"] = numpy_function(t.formula("stiffness"), ("at", "kn"))
            f["rescale"] = numpy_function(t.formula("rescale"), ("h", "ho"))
        _FORMS[key] = f
    return _FORMS[key]


def _tangential_step(
    r, frictional, F, c, kn, n, n_o, psi_i, psi_j, s, s_mag, h_o, hp, touching, dt_vec, mu, f_n
):
    """The tangential force of the step (rotated, rescaled, Coulomb-capped), the sliding mask
    and the tangential energy of contact_update (zeros without friction)."""
    s_new = np.zeros_like(r)
    sliding = np.zeros(len(r), bool)
    e_t = np.zeros(len(r))
    if frictional:
        kt = F["kt"](c.alpha_t, kn)
        phi = np.cross(n_o, n) + (0.5 * np.einsum("ij,ij->i", psi_i + psi_j, n))[:, None] * n
        s1 = s + np.cross(phi, s)
        s1 -= np.einsum("ij,ij->i", s1, n)[:, None] * n
        s1_mag = np.sqrt(np.einsum("ij,ij->i", s1, s1))
        s1 *= np.where(s1_mag > 0, s_mag / np.where(s1_mag > 0, s1_mag, 1.0), 0.0)[:, None]
        both = (h_o > 0) & touching
        scale = np.where(both, F["rescale"](np.where(both, hp, 1.0), np.where(both, h_o, 1.0)), 1.0)
        kt_safe = np.where(kt > 0, kt, 1.0)
        s1 *= scale[:, None]
        s_tr = s1 - kt[:, None] * dt_vec
        tr_mag = np.sqrt(np.einsum("ij,ij->i", s_tr, s_tr))
        cap = mu * f_n
        sliding = tr_mag > cap
        factor = np.where(sliding, cap / np.where(tr_mag > 0, tr_mag, 1.0), 1.0)
        s_new = s_tr * factor[:, None]
        new_mag2 = np.einsum("ij,ij->i", s_new, s_new)
        e_t = np.where(touching, new_mag2 / (2 * kt_safe), 0.0)
    return s_new, sliding, e_t


def contact_update(
    r: np.ndarray,
    rb: np.ndarray,
    fc: np.ndarray,
    psi_i: np.ndarray,
    psi_j: np.ndarray,
    c: PairConstants,
    mu: float,
    zeta: float,
    dt: float,
    tangential: str = "mindlin",
    law: ContactLaw | None = None,
    ur: np.ndarray | None = None,
    tw: np.ndarray | None = None,
) -> ContactUpdate:
    """One step of the contact law for every pair, vectorised (see docs/ENGINE.md).

    r: current branch vectors (P, 3); rb: branch vectors of the last step; fc: contact
    forces of the last step; psi_i, psi_j: rotation increments of the step (rad, (P, 3)).
    ``law`` gives the sub-models (default: ContactModel(mu, zeta, tangential)); mu and zeta
    are always taken from the arguments. ur, tw: rolling history (`_rolling_step`).
    """
    if law is None:
        from openmm_gran.state.state import ContactModel

        law = ContactLaw(ContactModel(friction=mu, damping_ratio=zeta, tangential=tangential))
    F = _forms(law)
    r = np.asarray(r, float)
    h, d = overlap_from_branch(r, c.ri, c.rj)
    touching = h > 0
    safe_d = np.where(d > 0, d, 1.0)
    n = r / safe_d[:, None]
    hp = np.where(touching, h, 0.0)
    f_el = law.normal_force(hp, c.hertz)
    kn = law.normal_stiffness(hp, c.hertz)
    rb_norm = np.sqrt(np.einsum("ij,ij->i", rb, rb))
    n_o = rb / np.where(rb_norm > 0, rb_norm, 1.0)[:, None]
    li, lj = lever_arms(h, c.ri, c.rj)
    delta = (r - rb) - np.cross(li[:, None] * psi_i + lj[:, None] * psi_j, 0.5 * (n + n_o))
    dn = np.einsum("ij,ij->i", delta, n)
    dt_vec = delta - dn[:, None] * n
    f_d = np.where(touching, F["fd"](dn, kn, c.mstar, zeta, dt), 0.0)
    f_n = np.maximum(f_el + f_d, 0.0)
    # state of the last step: overlap, tangential force, bridge
    h_o = c.ri + c.rj - rb_norm
    s = fc - np.einsum("ij,ij->i", fc, n_o)[:, None] * n_o
    s_mag = np.sqrt(np.einsum("ij,ij->i", s, s))
    frictional = law.tangential.active and mu > 0
    bridged_o = (h_o > 0) | (np.einsum("ij,ij->i", fc, fc) > 0)
    e_old = law.normal_energy(h_o, c.hertz) + law.cohesion_energy(h_o, bridged_o, c)
    if frictional:
        kt_o = F["kt"](c.alpha_t, law.normal_stiffness(h_o, c.hertz))
        e_old = e_old + np.where(h_o > 0, s_mag**2 / (2 * np.where(kt_o > 0, kt_o, 1.0)), 0.0)

    s_new, sliding, e_t = _tangential_step(
        r, frictional, F, c, kn, n, n_o, psi_i, psi_j, s, s_mag, h_o, hp, touching, dt_vec, mu, f_n
    )
    f_coh = law.cohesion_force(h, bridged_o | touching, c)
    force = (f_n + f_coh)[:, None] * n + s_new
    force[~touching] = f_coh[~touching, None] * n[~touching]
    s_new[~touching] = 0.0
    f_n = np.where(touching, f_n, 0.0)
    bridged = touching | (f_coh != 0)
    e_new = law.normal_energy(hp, c.hertz) + e_t + law.cohesion_energy(h, bridged, c)
    # dissipation: trapezoidal work of the contact force minus the change of stored energy
    dissip = -0.5 * np.einsum("ij,ij->i", fc + force, delta) - (e_new - e_old)
    rolling = _rolling_step(law, n, n_o, psi_i, psi_j, c, h, f_n - f_coh, ur, tw, dt)
    return ContactUpdate(
        force, n, h, f_n, f_el, s_new, sliding & touching, dissip, e_new, li, lj, f_coh, rolling
    )


def _rolling_step(law, n, n_o, psi_i, psi_j, c, h, f_crit, ur, tw, dt):
    """`rolling_update` of a contact update when the law has rolling or twisting resistance
    (else None): ur (P, 3), tw (P,) are the rolling displacement and twist angle of the
    last step (zero when None); f_crit is taken where the pairs touch."""
    if not law.rolls:
        return None
    P = len(h)
    return rolling_update(
        law,
        n,
        n_o,
        psi_i,
        psi_j,
        c,
        h,
        np.where(h > 0, f_crit, 0.0),
        np.zeros((P, 3)) if ur is None else ur,
        np.zeros(P) if tw is None else tw,
        dt,
    )


@dataclass
class RollingUpdate:
    """Result of one step of the rolling and twisting resistance (arrays of length P)."""

    rolling_displacement: np.ndarray  # u_r after the step (P, 3), m
    twist_angle: np.ndarray  # theta after the step (P,), rad
    moment: np.ndarray  # moment on i (P, 3), N m (-moment on j)
    energy: np.ndarray  # k_roll |u_r|^2/2 + k_t theta^2/2 (P,), J
    at_cap: np.ndarray  # bool (P,): rolling or twisting at its cap


def rolling_update(
    law: ContactLaw,
    n: np.ndarray,
    n_o: np.ndarray,
    psi_i: np.ndarray,
    psi_j: np.ndarray,
    c: PairConstants,
    h: np.ndarray,
    f_crit: np.ndarray,
    ur: np.ndarray,
    tw: np.ndarray,
    dt: float,
) -> RollingUpdate:
    """One step of the rolling (``sds``) and twisting (``marshall``/``sds``) resistance,
    vectorised: LAMMPS' definitions (openmm_gran.contact.rolling, .twisting; docs/ENGINE.md).
    n, n_o: normals now and at the last step (i to j); psi: rotation increments (rad);
    h: overlaps; f_crit: LAMMPS' Fncrit (N); ur (P, 3), tw (P,): history of the last step."""
    m = law.model
    t = h > 0
    rstar = c.ri * c.rj / (c.ri + c.rj)
    rel = np.asarray(psi_i, float) - np.asarray(psi_j, float)
    n_mid = -0.5 * (n + n_o)  # LAMMPS' nx (j to i), over the step
    moment = np.zeros_like(n)
    energy = np.zeros(len(h))
    cap = np.zeros(len(h), bool)
    u_new = np.zeros_like(n)
    th_new = np.zeros(len(h))
    dot = lambda a, b: np.einsum("ij,ij->i", a, b)  # noqa: E731
    if law.rolling.active:
        from openmm_gran.contact.rolling import rolling_cap_coefficient

        kr, gr = float(m.rolling_stiffness), float(m.rolling_damping)
        frc = rolling_cap_coefficient(m, rstar) * f_crit
        u = np.array(ur, float)
        ud = dot(u, n)
        proj = u - ud[:, None] * n
        pm = np.linalg.norm(proj, axis=1)
        sc = np.where(pm > 0, np.linalg.norm(u, axis=1) / np.where(pm > 0, pm, 1.0), 0.0)
        u = np.where((np.abs(ud) * kr > 1e-10 * frc)[:, None], proj * sc[:, None], u)
        du = rstar[:, None] * np.cross(rel, n_mid)
        v = du / dt
        u = u + du
        fr = -kr * u - gr * v
        fm = np.linalg.norm(fr, axis=1)
        over = fm > frc
        nzu = np.linalg.norm(u, axis=1) != 0
        fs = np.where(over, np.where(nzu, frc / np.where(fm > 0, fm, 1.0), 0.0), 1.0)
        u = np.where((over & nzu)[:, None], (-fs[:, None] * fr - gr * v) / kr, u)
        fr = fr * fs[:, None]
        u_new = np.where(t[:, None], u, 0.0)
        fr = np.where(t[:, None], fr, 0.0)
        moment -= rstar[:, None] * np.cross(n, fr)
        energy += 0.5 * kr * dot(u_new, u_new)
        cap |= over & t
    if law.twisting.active:
        kt, gt, mt_ = _twisting_constants(law, c, h, rstar)
        dth = dot(rel, n_mid)
        om = dth / dt
        th = np.asarray(tw, float) + dth
        mt = -kt * th - gt * om
        sg = np.sign(om)
        mtc = mt_ * f_crit
        over = np.abs(mt) > mtc
        th = np.where(
            over, np.where(kt > 0, (mtc * sg - gt * om) / np.where(kt > 0, kt, 1.0), 0.0), th
        )
        mt = np.where(over, -mtc * sg, mt)
        th_new = np.where(t, th, 0.0)
        moment -= np.where(t, mt, 0.0)[:, None] * n
        energy += 0.5 * kt * th_new**2
        cap |= over & t
    return RollingUpdate(u_new, th_new, moment, energy, cap)


def _twisting_constants(law: ContactLaw, c: PairConstants, h, rstar):
    """(k_t, gamma_t, mu_t) per pair of the twisting sub-model, from its formulas
    (openmm_gran.contact.twisting.twisting_constants)."""
    from openmm_gran.contact.twisting import twisting_constants

    kn = law.normal_stiffness(np.maximum(h, 0.0), c.hertz)
    return twisting_constants(law, h, rstar, c.alpha_t, kn)[:3]


def lever_arms(h: np.ndarray, ri: np.ndarray, rj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distances from the centres to the contact point, R - h/2 (m), zero when h <= 0.
    They sum to the centre distance, which makes a rigid rotation of a pair produce no
    relative displacement of the contact points (objectivity)."""
    t = h > 0
    return np.where(t, ri - 0.5 * h, 0.0), np.where(t, rj - 0.5 * h, 0.0)


def contact_torques(
    fc: np.ndarray, n: np.ndarray, arm_i: np.ndarray, arm_j: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Torques on i and j of contact forces fc (by i on j): T_i = -l_i n×Fc,
    T_j = -l_j n×Fc, with l the lever arms (see `lever_arms`)."""
    nxf = np.cross(n, fc)
    return -arm_i[:, None] * nxf, -arm_j[:, None] * nxf


def contact_stress(fc: np.ndarray, r: np.ndarray, volume: float) -> np.ndarray:
    """Contact part of Eq. 5 of [Roux-review]: (1/V) sum_c Fc_a r_b (Pa, compression positive)."""
    return np.einsum("ca,cb->ab", fc, r) / volume


def kinetic_stress(mass: np.ndarray, v: np.ndarray, volume: float) -> np.ndarray:
    """Kinetic part of Eq. 5 of [Roux-review]: (1/V) sum_i m v_a v_b (Pa)."""
    return np.einsum("i,ia,ib->ab", mass, v, v) / volume


def tangential_stiffness_ratio(nu: float | np.ndarray) -> float | np.ndarray:  # noqa: D103
    """K_T/K_N = 2(1-nu)/(2-nu) (-) for contacts between grains of one material of Poisson
    ratio nu (-)."""
    return 2 * (1 - nu) / (2 - nu)
