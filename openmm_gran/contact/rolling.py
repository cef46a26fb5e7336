"""Rolling resistance: LAMMPS' ``rolling sds`` (spring-dashpot-slider).

Exactly the definitions of LAMMPS ``pair granular ... rolling sds k_roll gamma_roll mu_roll``
(src/GRANULAR/gran_sub_mod_rolling.cpp, granular_model.cpp), written in this engine's
conventions (docs/ENGINE.md "Rolling and twisting"). With n_L = -n the unit vector from j to i
(LAMMPS' nx), R* = R_i R_j/(R_i + R_j) (LAMMPS' Reff) and psi the rotation increments of the
step (rad):

* the rolling displacement u_r (m, history, in the tangent plane) is first carried with the
  contact: when |u_r . n| k_roll > 1e-10 F_r,crit it is projected on the plane normal to n
  and rescaled to its former length; then u_r += du, du = R* (psi_i - psi_j) x n_L (the
  rolling velocity of Wang et al. 2015, v_rl = du/dt);
* the rolling "force" F_r = -k_roll u_r - gamma_roll v_rl, capped at
  F_r,crit = mu_roll F_crit: beyond it F_r is scaled to the cap and
  u_r = -(F_r + gamma_roll v_rl)/k_roll (or F_r = 0 when u_r = 0);
* the moments M_i = R* n_L x F_r on i and M_j = -M_i on j (so |M| <= mu_roll R* F_crit).

F_crit is LAMMPS' ``Fncrit``: the repulsive normal force (elastic + viscous, >= 0; this
engine's normal force is always limited at 0, LAMMPS' ``limit_damping``), plus, with the
capillary cohesion, the bridge force F0 at contact (LAMMPS' DMT/JKR:
|F_ne + 2 F_pulloff| = repulsive part + pull-off force).

``rolling_length`` p (m) gives the cap as a length instead, the references' p/a (a the
diameter): |M| <= p F_crit, that is mu_roll = p/R* per pair (then ``rolling_friction``
must be 0). History: ``rolling_displacement`` (Nc, 3), m.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from openmm_gran.contact.base import Param, SubModel, non_negative, positive

if TYPE_CHECKING:  # the annotations only: numpy is imported where it is used
    import numpy as np

    from openmm_gran.state.state import ContactModel

ROLLING_PARAMS = (
    Param(
        "rolling_stiffness",
        "N/m",
        0.0,
        "k_roll of the rolling spring",
        positive,
        "be > 0 N/m with rolling 'sds'",
    ),
    Param(
        "rolling_damping",
        "N s/m",
        0.0,
        "gamma_roll of the rolling dashpot",
        non_negative,
        "be >= 0 N s/m",
    ),
    Param(
        "rolling_friction", "-", 0.0, "mu_roll: |F_r| <= mu_roll F_crit", non_negative, "be >= 0"
    ),
    Param(
        "rolling_length",
        "m",
        0.0,
        "p: |M_roll| <= p F_crit (mu_roll = p/R*; 0: use rolling_friction)",
        non_negative,
        "be >= 0 m",
    ),
)


@dataclass
class NoRolling(SubModel):
    """No rolling resistance."""

    name: str = "none"


@dataclass
class SDS(SubModel):
    """LAMMPS' ``rolling sds`` (module doc): k_roll (N/m), gamma_roll (N s/m), the cap
    mu_roll F_crit on the rolling "force" (N), moments |M| <= mu_roll R* F_crit (N m)."""

    name: str = "sds"
    params: tuple = ROLLING_PARAMS
    history: tuple = ("rolling_displacement",)
    formulas: dict = field(
        default_factory=lambda: {
            "stiffness": "kr",  # k_roll (N/m) on R* (psi_i - psi_j) x n_L
            "energy": "0.5*kr*u2",  # k_roll |u_r|^2 / 2 (J)
        }
    )
    stiffness: str = "K_R = k_roll R*^2 (N m/rad) on the two rolling rows (0 at the rolling cap)"

    def validate(self, model: ContactModel) -> str | None:
        msg = super().validate(model)
        if msg:
            return msg
        if min(model.rolling_length, model.rolling_friction) > 0:
            return (
                "contact_model.rolling_length and rolling_friction are two forms of "
                "the same cap: give one (the other 0), got "
                f"{model.rolling_length} m and {model.rolling_friction}"
            )
        return None


ROLLING = {"none": NoRolling, "sds": SDS}


def rolling_cap_coefficient(model: ContactModel, rstar: float | np.ndarray) -> np.ndarray:
    """mu_roll of the pairs of reduced radii ``rstar`` (m): rolling_friction, or
    rolling_length / R* when the cap is given as a length."""
    import numpy as np

    rstar = np.asarray(rstar, float)
    if model.rolling_length > 0:
        return model.rolling_length / rstar
    return np.full(rstar.shape, float(model.rolling_friction))
