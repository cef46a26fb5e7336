"""Tangential elasticity with Coulomb friction.

The tangential force S is incremental [Roux-review, Sect. 2; Agnolin & Roux 2007]:
S' = (S carried with the rigid rotation of the pair, docs/ENGINE.md) x rescale, trial
S_tr = S' - K_T Delta_t, and the Coulomb cap |S| <= mu F_N with F_N the repulsive normal
force (elastic + viscous, >= 0). Sub-models differ by K_T and by the rescale:

* ``mindlin``: K_T = alpha_T K_N with alpha_T = 4 G*/E* (= 2(1-nu)/(2-nu) for one material),
  the simplified Hertz-Mindlin law of the references [Mindlin-Deresiewicz1953]; on unloading
  (h < h_o) S is multiplied by K_T(h)/K_T(h_o) = sqrt(h/h_o), so that no elastic energy is
  created when the normal force decreases;
* ``linear``: K_T = alpha_T K_N with a given constant ratio ``tangential_ratio`` (default
  Mindlin's alpha_T) and no rescale (the Cundall-Strack spring);
* ``none``: no tangential force at all (frictionless, central forces).

History: the tangential force S of the last step (N), per contact.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from openmm_gran.contact.base import Param, SubModel, non_negative

if TYPE_CHECKING:  # the annotations only
    from openmm_gran.state.state import ContactModel

#: K_T/K_N of the tangential spring (0: Mindlin's 4G*/E* from the materials)
TANGENTIAL_RATIO = Param(
    "tangential_ratio",
    "-",
    0.0,
    "K_T/K_N (0: Mindlin's 4 G*/E*)",
    non_negative,
    "be > 0 (or 0 for Mindlin's value)",
)


@dataclass
class Mindlin(SubModel):
    """Mindlin's tangential law (with normal "hertz"): K_T = alpha_T K_N (N/m), alpha_T =
    4 G*/E* (-) or ``tangential_ratio``, the elastic tangential force rescaled by
    K_T(h)/K_T(h_o) on unloading; Coulomb's |F_T| <= mu F_N."""

    name: str = "mindlin"
    params: tuple = (TANGENTIAL_RATIO,)
    reads: dict = field(
        default_factory=lambda: {
            "friction": ("-", "Coulomb coefficient mu"),
            "materials": ("Pa, -", "alpha_T = 4 G*/E* from E and nu"),
        }
    )
    #: K_T is rescaled with the Hertz stiffness on unloading
    requires_normal: tuple = ("hertz",)
    history: tuple = ("tangential_force",)
    formulas: dict = field(
        default_factory=lambda: {
            "stiffness": "at*kn",
            # K_T(h)/K_T(h_o) when unloading; used with 0 < h, 0 < ho
            "rescale": "select(step(h-ho), 1.0, sqrt(h/ho))",
            "energy_coefficient": "at*kn",  # E_T = |S|^2 / (2 K_T)
        }
    )
    stiffness: str = "K_T = alpha_T K_N on the two tangential rows of G (0 where sliding)"

    def validate(self, model: ContactModel) -> str | None:
        if model.normal not in self.requires_normal:
            return (
                "contact_model.tangential 'mindlin' rescales K_T with the Hertz "
                f"stiffness; with normal {model.normal!r} use tangential 'linear' (K_T = "
                "tangential_ratio K_N) or 'none'"
            )
        return super().validate(model)


@dataclass
class Linear(SubModel):
    """The linear tangential law: K_T = ``tangential_ratio`` K_N (N/m), no rescale;
    Coulomb's |F_T| <= mu F_N."""

    name: str = "linear"
    params: tuple = (TANGENTIAL_RATIO,)
    reads: dict = field(default_factory=lambda: {"friction": ("-", "Coulomb coefficient mu")})
    history: tuple = ("tangential_force",)
    formulas: dict = field(
        default_factory=lambda: {
            "stiffness": "at*kn",
            "rescale": "1.0",
            "energy_coefficient": "at*kn",
        }
    )
    stiffness: str = "K_T = tangential_ratio K_N on the tangential rows of G"


@dataclass
class NoTangential(SubModel):
    """No tangential force: frictionless, central contact forces."""

    name: str = "none"
    params: tuple = (TANGENTIAL_RATIO,)  # stored in every file; unused here
    stiffness: str = "none: frictionless network, rotations do not enter"


TANGENTIAL = {"mindlin": Mindlin, "linear": Linear, "none": NoTangential}
