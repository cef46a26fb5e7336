"""Normal elastic force: Hertz (the law of the 3D sphere studies) or linear.

* ``hertz``: F_N = k_H h^(3/2), K_N = dF_N/dh = (3/2) k_H h^(1/2), elastic energy
  (2/5) k_H h^(5/2), k_H = (4/3) E* sqrt(R*) [Roux-review, Eq. 1; Johnson 1985];
* ``linear``: F_N = K_N h with a constant normal stiffness K_N (N/m, the ContactModel field
  ``normal_stiffness``), energy K_N h^2/2: the law of the 2D disk studies [Roux-review,
  Sect. 6], whose stiffness number is kappa = K_N/P (P a force per unit length in 2D;
  [Roux-lectures-1]: kappa = K_N/(a^(d-2) P) in d dimensions), and LAMMPS' ``hooke``. It is
  dimension independent (valid for spheres too).

h > 0 in contact (m). Both formulas are written over the per-pair constant ``kh`` that the
kernels carry: k_H of Hertz (N/m^1.5), or K_N itself for the linear law (N/m), so that the
Numba kernel and the OpenMM passes take either law from these strings without a new
argument (`ContactLaw.pair_constants` fills ``kh``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from openmm_gran.contact.base import Param, SubModel, positive

if TYPE_CHECKING:  # the annotations only
    from openmm_gran.state.state import ContactModel, Materials


@dataclass
class Hertz(SubModel):
    """The Hertz normal law of spheres: F_N = k_H h^(3/2) (N), K_N = (3/2) k_H h^(1/2)
    (N/m), energy (2/5) k_H h^(5/2) (J), at the overlap h (m), with k_H = (4/3) E* sqrt(R*)
    (N/m^1.5) from the grains' E (Pa) and nu (-)."""

    name: str = "hertz"
    reads: dict = field(
        default_factory=lambda: {"materials": ("Pa, -", "E, nu of the grains give E* and k_H")}
    )
    formulas: dict = field(
        default_factory=lambda: {
            "force": "kh*h*sqrt(h)",
            "stiffness": "1.5*kh*sqrt(h)",
            "energy": "0.4*kh*h*h*sqrt(h)",
        }
    )
    stiffness: str = "K_N = (3/2) k_H h^(1/2) on the normal rows of G"
    #: k_H needs the grains' elastic constants (E, nu)
    needs_materials: bool = True

    def reference_stiffness(
        self, model: ContactModel, materials: Materials, force: float, diameter: float
    ) -> float:
        """K_N (N/m) of a contact carrying ``force`` (N) between grains of ``diameter``
        (m) of material 0: (3^(1/3)/2) E~^(2/3) a^(1/3) F^(1/3), Eq. 2 of [Roux-review]."""
        E = materials.young_modulus[0]
        nu = materials.poisson_ratio[0]
        et = E / (1 - nu**2)
        return 3 ** (1 / 3) / 2 * et ** (2 / 3) * diameter ** (1 / 3) * force ** (1 / 3)

    def stiffness_number(
        self,
        model: ContactModel,
        materials: Materials,
        pressure: float,
        diameter: float,
        dimension: int = 3,
    ) -> float:
        """kappa = (E~/P)^(2/3) (-) at the pressure P (Pa), E~ = E/(1 - nu^2) of material 0
        (Eq. 7 of [Roux-review])."""
        E = float(materials.young_modulus[0])
        nu = float(materials.poisson_ratio[0])
        return float((E / (1 - nu * nu) / pressure) ** (2.0 / 3.0))

    #: how `gran info` writes the definition of kappa
    kappa_definition = {3: "((E/(1-nu^2))/P)^(2/3)", 2: "((E/(1-nu^2))/P)^(2/3)"}


@dataclass
class Linear(SubModel):
    """The linear normal law (the 2D studies'): F_N = K_N h (N), energy K_N h^2 / 2 (J), with
    the constant ``normal_stiffness`` K_N (N/m) at the overlap h (m)."""

    name: str = "linear"
    params: tuple = (
        Param(
            "normal_stiffness",
            "N/m",
            0.0,
            "constant normal stiffness K_N (kh carries it)",
            positive,
            "be > 0 N/m with the linear normal law",
        ),
    )
    formulas: dict = field(
        default_factory=lambda: {
            "force": "kh*h",
            "stiffness": "kh",
            "energy": "0.5*kh*h*h",
        }
    )
    stiffness: str = "K_N = normal_stiffness on the normal rows of G"
    needs_materials: bool = False

    def reference_stiffness(
        self, model: ContactModel, materials: Materials | None, force: float, diameter: float
    ) -> float:
        """K_N itself (N/m): the stiffness does not depend on the force."""
        return float(model.normal_stiffness)

    def stiffness_number(
        self,
        model: ContactModel,
        materials: Materials,
        pressure: float,
        diameter: float,
        dimension: int = 3,
    ) -> float:
        """kappa = K_N/(a^(d-2) P) (-) (K_N/P in 2D, [Roux-lectures-1]; a the mean
        ``diameter``, m; P the pressure, Pa, N/m in 2D)."""
        return float(model.normal_stiffness / (float(diameter) ** (int(dimension) - 2) * pressure))

    kappa_definition = {3: "K_N/(aP)", 2: "K_N/P"}


NORMAL = {"hertz": Hertz, "linear": Linear}
