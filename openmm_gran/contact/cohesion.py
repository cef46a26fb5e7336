"""Cohesion: pendular liquid bridges (capillary attraction).

Model [Pitois2000; Lian1993; as used by [Khamseh2015] and by the wet-bead
assemblies of [Roux-review], ref. 49 [Than2017]]: a bridge of liquid volume V, surface tension gamma
and contact angle theta between spheres of radii R_i, R_j forms when they touch and then attracts
them with a central force (N, attraction negative)

* in contact (h > 0): F_c = -F0, F0 = 2 pi R~ gamma cos(theta), R~ = 2 R_i R_j/(R_i + R_j)
  (the Derjaguin limit: F0 = 2 pi R gamma cos(theta) for equal spheres R);
* at a gap D = -h > 0: F_c(D) = -F0 [1 - 1/sqrt(1 + 2V/(pi R~ D^2))] (Maugis' approximation,
  as in Pitois et al. 2000), which decreases from F0 at D = 0;
* the bridge breaks at the rupture distance D0 = (1 + theta/2) V^(1/3) (Lian et al. 1993)
  and forms again only at the next contact.

The force derives from a potential while the bridge exists: with a = 2V/(pi R~),
U(D) = -F0 [(D0 - D) - sqrt(D0^2 + a) + sqrt(D^2 + a)] for 0 <= D <= D0 (U(D0) = 0),
U(h) = U(0) - F0 h in contact; a cycle contact -> rupture dissipates -U(0) (the energy
book-keeping counts U as stored energy, so its drop at formation is a loss).

The Coulomb cap uses the repulsive normal force only (|F_T| <= mu (F_el + F_d)^+ =
mu (N + F0) with N the net normal force in contact), as in the references' cohesive model.
History: whether a bridge joins a distant pair. The engine keeps it as a non-zero contact
force of a pair with h <= 0; the state file lists such pairs in ``/contacts/bridge_pairs``.
Candidate lists reach D0 beyond the skin, so that no bridge is lost at a rebuild.

Reduced pressure of the references: P* = P a^2 / F0 (a the diameter).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from openmm_gran.contact.base import Param, SubModel, positive

if TYPE_CHECKING:  # the annotations only
    import numpy as np


@dataclass
class NoCohesion(SubModel):
    """No cohesion (dry grains)."""

    name: str = "none"


@dataclass
class Capillary(SubModel):
    """Pendular liquid bridges (module doc): a central attraction (N, attraction negative)
    of ``surface_tension`` (N/m), ``contact_angle`` (rad) and ``bridge_volume`` (m^3),
    broken at the rupture distance D0 (m)."""

    name: str = "capillary"
    params: tuple = (
        Param(
            "surface_tension",
            "N/m",
            0.0,
            "gamma of the liquid",
            positive,
            "be > 0 N/m with capillary cohesion",
        ),
        Param(
            "contact_angle",
            "rad",
            0.0,
            "theta",
            lambda v: 0 <= v < math.pi / 2,
            "lie in [0, pi/2) rad (wetting liquid)",
        ),
        Param(
            "bridge_volume",
            "m^3",
            0.0,
            "liquid volume V of each bridge",
            positive,
            "be > 0 m^3 with capillary cohesion",
        ),
    )
    history: tuple = ("bridge",)
    formulas: dict = field(
        default_factory=lambda: {
            "contact_force": "-cf",
            "distant_force": "-cf*(1.0 - 1.0/sqrt(1.0 + ca/(g*g)))",
            "contact_energy": "-cf*((cd - sqrt(cd*cd + ca) + sqrt(ca)) + h)",
            "distant_energy": "-cf*((cd - g) - sqrt(cd*cd + ca) + sqrt(g*g + ca))",
        }
    )
    stiffness: str = "none in contact (constant force); enters K(2) through the net normal force"


COHESION = {"none": NoCohesion, "capillary": Capillary}


def capillary_constants(
    ri: np.ndarray, rj: np.ndarray, surface_tension: float, contact_angle: float, volume: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-pair (F0 (N), a = 2V/(pi R~) (m^2), D0 (m)) of the capillary model."""
    import numpy as np

    ri = np.asarray(ri, float)
    rj = np.asarray(rj, float)
    rt = 2.0 * ri * rj / (ri + rj)
    f0 = 2.0 * math.pi * rt * surface_tension * math.cos(contact_angle)
    a = 2.0 * volume / (math.pi * rt)
    d0 = np.full_like(rt, (1.0 + 0.5 * contact_angle) * volume ** (1.0 / 3.0))
    return f0, a, d0
