"""Twisting resistance: LAMMPS' ``twisting marshall`` and ``twisting sds``.

Exactly the definitions of LAMMPS ``pair granular`` (src/GRANULAR/gran_sub_mod_twisting.cpp,
Marshall 2009 eqs. 29-34, 44), in this engine's conventions (docs/ENGINE.md "Rolling and
twisting"). With n_L = -n (LAMMPS' nx, from j to i) and psi the rotation increments:

* the twist angle theta (rad, history) += dtheta, dtheta = (psi_i - psi_j) . n_L
  (omega_T dt, eq. 29);
* the twisting moment M_t = -k_t theta - gamma_t omega_T (eq. 30), capped at
  M_t,crit = mu_t F_crit (eq. 44): beyond it theta = (M_t,crit s - gamma_t omega_T)/k_t and
  M_t = -M_t,crit s, with s = sign(omega_T) (eq. 34, as LAMMPS writes it: the sign of the
  twist rate, not of the moment);
* the moments M_t n_L on i and -M_t n_L on j.

``sds``: k_t = twisting_stiffness (N m/rad), gamma_t = twisting_damping (N m s/rad),
mu_t = twisting_friction (LAMMPS' mu_twist: the moment cap is mu_t F_crit in N m, so
mu_t is a length in m although the file lists it as dimensionless, as LAMMPS does).
``marshall``: from the tangential model and the contact radius a = sqrt(h R*) (eq. 32):
k_t = k_tang a^2/2, gamma_t = gamma_tang a^2/2 (0 here: the tangential models have no
dashpot), mu_t = (2/3) mu a, with k_tang LAMMPS' tangential coefficient ``k``: for
``mindlin`` (LAMMPS mindlin, k = 8 G*) K_T/a, for ``linear`` (LAMMPS linear_history) K_T.
(With mindlin LAMMPS' k_t = 4 G* a^2 therefore has the unit N, not N m/rad: kept as LAMMPS
has it, so that runs compare step by step.)

F_crit: as for the rolling resistance (openmm_gran.contact.rolling). History:
``twist_angle`` (Nc,), rad.

Each sub-model writes its constants once, as formulas: ``stiffness`` k_t, ``cap`` mu_t and
``cap_slope`` d mu_t/dh (how the cap grows with the overlap, for the probes' elastoplastic
twisting row); :func:`twisting_constants` evaluates them with NumPy (the NumPy contact law
and the probes), the OpenMM backend reads ``stiffness``; the Numba kernel writes the same
expressions in its template (numba_kernel._TWIST_MARSHALL).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from openmm_gran.contact.base import Param, SubModel, non_negative, positive

if TYPE_CHECKING:  # the annotations only
    from openmm_gran.contact.law import ContactLaw
    from openmm_gran.state.state import ContactModel

_K = Param(
    "twisting_stiffness",
    "N m/rad",
    0.0,
    "k_twist of 'sds'",
    positive,
    "be > 0 N m/rad with twisting 'sds'",
)
_G = Param(
    "twisting_damping", "N m s/rad", 0.0, "gamma_twist of 'sds'", non_negative, "be >= 0 N m s/rad"
)
_MU = Param(
    "twisting_friction",
    "-",
    0.0,
    "mu_twist of 'sds': |M_t| <= mu_twist F_crit (N m: LAMMPS' mu_twist, a length)",
    non_negative,
    "be >= 0",
)


@dataclass
class NoTwisting(SubModel):
    """No twisting resistance."""

    name: str = "none"


@dataclass
class TwistSDS(SubModel):
    """LAMMPS' ``twisting sds`` (module doc): k_t (N m/rad), gamma_t (N m s/rad), the cap
    mu_t F_crit (N m)."""

    name: str = "sds"
    params: tuple = (_K, _G, _MU)
    history: tuple = ("twist_angle",)
    formulas: dict = field(
        default_factory=lambda: {
            "stiffness": "ktw",  # k_t (N m/rad)
            "cap": "mutw",  # mu_t (m): |M_t| <= mu_t F_crit
            "cap_slope": "0.0",  # d mu_t / dh (-)
        }
    )
    stiffness: str = "k_twist (N m/rad) on the twisting row (0 at the twisting cap)"


@dataclass
class Marshall(SubModel):
    """LAMMPS' ``twisting marshall`` (module doc): k_t, gamma_t and mu_t from the
    tangential model and the contact radius a = sqrt(h R*) (m)."""

    name: str = "marshall"
    params: tuple = ()
    reads: dict = field(
        default_factory=lambda: {
            "friction": ("-", "mu of the tangential model: mu_t = (2/3) mu a"),
            "tangential": ("-", "k_tang: K_T/a (mindlin) or K_T (linear)"),
        }
    )
    history: tuple = ("twist_angle",)
    formulas: dict = field(
        default_factory=lambda: {
            "stiffness": "0.5*ktang*a*a",  # k_t = k_tang a^2/2 (eq. 32)
            "cap": "(2.0/3.0)*mu*a",  # mu_t = (2/3) mu a (m, eq. 44)
            "cap_slope": "mu*a/(3.0*h)",  # d mu_t / dh, a = sqrt(h R*) (-)
        }
    )
    stiffness: str = "k_tang a^2/2 on the twisting row (0 at the twisting cap)"

    def validate(self, model: ContactModel) -> str | None:
        if model.tangential not in ("mindlin", "linear"):
            return (
                "contact_model.twisting 'marshall' takes its constants from the "
                f"tangential model; tangential {model.tangential!r} has none (use "
                "'mindlin' or 'linear', or twisting 'sds')"
            )
        return super().validate(model)


TWISTING = {"none": NoTwisting, "marshall": Marshall, "sds": TwistSDS}


def marshall_ktang(tangential: str) -> str:
    """The expression of LAMMPS' tangential coefficient k over the kernel variables
    (at, kn, a): K_T/a for mindlin (8 G* with Hertz), K_T for linear."""
    return "at*kn/a" if tangential == "mindlin" else "at*kn"


def twisting_constants(
    law: ContactLaw, h: np.ndarray, rstar: np.ndarray, alpha_t: np.ndarray, kn: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(k_t (N m/rad), gamma_t (N m s/rad), mu_t (m), d mu_t/dh (-)) per pair of the law's
    twisting sub-model, from its formulas ``stiffness``, ``cap`` and ``cap_slope``: ``sds``
    reads its parameters, ``marshall`` the contact radius a = sqrt(h R*) and LAMMPS'
    tangential coefficient k_tang (:func:`marshall_ktang` over K_T/K_N ``alpha_t`` and K_N
    ``kn``, N/m); h overlaps (m), rstar R* (m), arrays of one length. Zeros where apart
    (marshall: a = 0). The NumPy form of the constants the backends write from the same
    formulas (numpy_law.rolling_update, the probes' twisting springs and caps)."""
    import numpy as np

    from openmm_gran.contact.expr import numpy_function

    t, m = law.twisting, law.model
    h = np.asarray(h, float)
    P = h.shape
    if t.name == "sds":
        args = ("ktw", "mutw")
        vals = (float(m.twisting_stiffness), float(m.twisting_friction))
        k, mu_t, slope = (
            np.full(P, float(numpy_function(t.formula(s), args)(*vals)))
            for s in ("stiffness", "cap", "cap_slope")
        )
        return k, np.full(P, float(m.twisting_damping)), mu_t, slope
    a = np.sqrt(np.maximum(h, 0.0) * np.asarray(rstar, float))
    on = a > 0
    a1 = np.where(on, a, 1.0)
    ktang = numpy_function(marshall_ktang(law.tangential.name), ("at", "kn", "a"))
    kta = np.where(on, ktang(alpha_t, kn, a1), 0.0)
    k = numpy_function(t.formula("stiffness"), ("ktang", "a"))(kta, a)
    mu = law.friction
    mu_t = numpy_function(t.formula("cap"), ("mu", "a"))(mu, a)
    slope = numpy_function(t.formula("cap_slope"), ("mu", "a", "h"))(mu, a1, np.where(on, h, 1.0))
    return k, np.zeros(P), mu_t, np.where(on, slope, 0.0)
