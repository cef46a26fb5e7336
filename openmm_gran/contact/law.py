"""The contact law: one object composed of sub-models, asked by everyone.

`ContactLaw(model)` composes the sub-models named by a `ContactModel` (normal, damping,
tangential, cohesion, rolling) and answers, for the engine, the measures and the probes:

* ``frictionless``: no tangential force can exist (tangential "none" or mu = 0);
* ``cohesive``: attractive bridges act;
* ``sliding(normal_force, tangential_force)``: contacts at the Coulomb limit, with the one
  tolerance ``SLIDING_TOL``; ``rolling_capped`` and ``twisting_capped`` the same test for
  the rolling and twisting caps (on ``critical_force``, LAMMPS' Fncrit);
* ``pair_constants(...)``: the per-pair constants every kernel reads;
* ``stiffness(h, consts)``: K_N and K_T of contacts (what the probes assemble);
* ``normal_force(h, consts)``, ``energy(...)``: NumPy forms of the formulas.

The backends are generated from the same formulas (``kernel_key`` names the variant):
:mod:`openmm_gran.engine.backends.numba_kernel` writes the Numba step, the OpenMM backend writes its
Lepton passes, :mod:`openmm_gran.contact.numpy_law` evaluates the update with NumPy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from openmm_gran.contact.cohesion import COHESION, capillary_constants
from openmm_gran.contact.damping import Viscous
from openmm_gran.contact.expr import numpy_function
from openmm_gran.contact.normal import NORMAL
from openmm_gran.contact.rolling import ROLLING
from openmm_gran.contact.tangential import TANGENTIAL
from openmm_gran.contact.twisting import TWISTING

if TYPE_CHECKING:  # the annotations only
    from openmm_gran.state.state import ContactModel, Materials

#: relative tolerance of the Coulomb test |F_T| >= mu F_N (1 - SLIDING_TOL): a contact is
#: sliding when its tangential force is at the cap to within round-off of the update
SLIDING_TOL = 1e-9


def at_coulomb_limit(
    repulsive_normal_force: np.ndarray,
    tangential_magnitude: np.ndarray,
    mu: float | np.ndarray,
    tol: float = SLIDING_TOL,
) -> np.ndarray:
    """The one sliding test: |F_T| >= mu F_N (1 - tol) with F_N > 0 (N, arrays; mu one
    coefficient or one per contact)."""
    fn = np.asarray(repulsive_normal_force, float)
    return (np.asarray(tangential_magnitude, float) >= mu * fn * (1 - tol)) & (fn > 0)


@dataclass
class PairConstants:
    """Per-pair constants of the contact law (arrays of length P).

    hertz: the normal law's constant ``kh``: k_H = (4/3) E* sqrt(R*) (N/m^1.5) of Hertz,
    or K_N (N/m) of the linear law; alpha_t: K_T/K_N (-); mstar: reduced mass
    (kg); ri, rj: radii (m); cap_force F0 (N), cap_a = 2V/(pi R~) (m^2), cap_rupture D0 (m)
    of the capillary bridges (zeros without cohesion).
    """

    hertz: np.ndarray
    alpha_t: np.ndarray
    mstar: np.ndarray
    ri: np.ndarray
    rj: np.ndarray
    cap_force: np.ndarray | None = None
    cap_a: np.ndarray | None = None
    cap_rupture: np.ndarray | None = None

    def __post_init__(self):
        z = np.zeros(len(np.atleast_1d(self.hertz)))
        for name in ("cap_force", "cap_a", "cap_rupture"):
            if getattr(self, name) is None:
                setattr(self, name, z.copy())


def effective_moduli(
    E_i: np.ndarray, nu_i: np.ndarray, E_j: np.ndarray, nu_j: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """E* and G* of two elastic spheres (Pa): 1/E* = sum (1-nu^2)/E,
    1/G* = sum 2(2-nu)(1+nu)/E (Mindlin)."""
    estar = 1.0 / ((1 - nu_i**2) / E_i + (1 - nu_j**2) / E_j)
    gstar = 1.0 / (2 * (2 - nu_i) * (1 + nu_i) / E_i + 2 * (2 - nu_j) * (1 + nu_j) / E_j)
    return estar, gstar


class ContactLaw:
    """The composed contact law of a `ContactModel` (see the module docstring)."""

    def __init__(self, model: ContactModel):
        from openmm_gran.errors import StateError

        model.validate()
        self.model = model
        self.damping = Viscous()
        try:
            self.normal = NORMAL[model.normal]()
            self.tangential = TANGENTIAL[model.tangential]()
            self.cohesion = COHESION[model.cohesion]()
            self.rolling = ROLLING[model.rolling]()
            self.twisting = TWISTING[model.twisting]()
        except KeyError as exc:  # validate() names the field; this is a safety net
            raise StateError(f"unknown contact sub-model {exc}") from None
        self._fn = numpy_function(self.normal.formula("force"), ("h", "kh"))
        self._kn = numpy_function(self.normal.formula("stiffness"), ("h", "kh"))
        self._en = numpy_function(self.normal.formula("energy"), ("h", "kh"))
        if self.cohesive:
            args = ("h", "g", "cf", "ca", "cd")
            c = self.cohesion
            self._coh = [
                numpy_function(c.formula(s), args)
                for s in ("contact_force", "distant_force", "contact_energy", "distant_energy")
            ]

    # ------------------------------------------------------------ the questions
    @property
    def friction(self) -> float:
        """The Coulomb friction coefficient mu (-)."""
        return float(self.model.friction)

    @property
    def frictionless(self) -> bool:
        """No tangential force can exist: tangential model "none", or mu = 0 (whatever
        the tangential model says). The probes then use the frictionless network."""
        return (not self.tangential.active) or self.model.friction == 0

    @property
    def cohesive(self) -> bool:
        """A cohesion sub-model is on (capillary bridges)."""
        return self.cohesion.active

    @property
    def rescales_on_unloading(self) -> bool:
        """The tangential force is rescaled when K_T falls (Mindlin's unloading)."""
        return self.tangential.formulas.get("rescale", "1.0") != "1.0"

    def sliding(
        self, repulsive_normal_force: np.ndarray, tangential_force: np.ndarray
    ) -> np.ndarray:
        """Contacts at the Coulomb limit: |F_T| >= mu F_N (1 - SLIDING_TOL) with F_N the
        repulsive normal force (N, (Nc,)), F_T (Nc, 3) or magnitudes (Nc,). All False
        when frictionless; never for contacts without a repulsive force."""
        fn = np.asarray(repulsive_normal_force, float)
        ft = np.asarray(tangential_force, float)
        mag = np.linalg.norm(ft, axis=-1) if ft.ndim == 2 else np.abs(ft)
        if self.frictionless:
            return np.zeros(fn.shape, bool)
        return at_coulomb_limit(fn, mag, self.friction)

    @staticmethod
    def critical_force(
        repulsive_normal_force: np.ndarray, cohesion_force: np.ndarray | None = None
    ) -> np.ndarray:
        """LAMMPS' ``Fncrit`` of the rolling and twisting caps (N): the repulsive normal
        force plus the pull-off force of the bridge, F_crit = F_N - F_coh (F_coh <= 0 the
        capillary force; openmm_gran.contact.rolling). The Coulomb cap of the tangential
        force takes the repulsive part alone (:meth:`sliding`)."""
        fn = np.asarray(repulsive_normal_force, float)
        return fn if cohesion_force is None else fn - np.asarray(cohesion_force, float)

    def rolling_capped(
        self, critical_force: np.ndarray, rolling_force: np.ndarray, rstar: np.ndarray
    ) -> np.ndarray:
        """Contacts at the rolling cap: |F_r| >= mu_roll F_crit (1 - SLIDING_TOL) with
        F_crit > 0 (:meth:`critical_force`, N), F_r the rolling "force" (Nc, 3) or its
        magnitude (N; k_roll |u_r| at rest), mu_roll per pair of reduced radii ``rstar``
        (m; rolling_friction, or rolling_length/R*). All False without rolling resistance."""
        from openmm_gran.contact.rolling import rolling_cap_coefficient

        fc = np.asarray(critical_force, float)
        if not self.rolling.active:
            return np.zeros(fc.shape, bool)
        fr = np.asarray(rolling_force, float)
        mag = np.linalg.norm(fr, axis=-1) if fr.ndim == 2 else np.abs(fr)
        return at_coulomb_limit(fc, mag, rolling_cap_coefficient(self.model, rstar))

    def twisting_capped(
        self, critical_force: np.ndarray, twisting_moment: np.ndarray, mu_twist: np.ndarray
    ) -> np.ndarray:
        """Contacts at the twisting cap: |M_t| >= mu_t F_crit (1 - SLIDING_TOL) with
        F_crit > 0 (N), M_t the twisting moment (N m; k_t |theta| at rest), mu_t (m) per
        pair (openmm_gran.contact.twisting.twisting_constants). All False without twisting
        resistance."""
        fc = np.asarray(critical_force, float)
        if not self.twisting.active:
            return np.zeros(fc.shape, bool)
        return at_coulomb_limit(fc, np.abs(np.asarray(twisting_moment, float)), mu_twist)

    @property
    def kernel_key(self) -> tuple:
        """The variant of the generated kernels: which sub-models (not parameter values)."""
        key = (
            self.normal.name,
            self.damping.name,
            self.tangential.name,
            self.cohesion.name,
            self.rolling.name,
        )
        # without twisting the key (and so the generated kernel) is that of before
        return key + ((self.twisting.name,) if self.twisting.active else ())

    @property
    def rolls(self) -> bool:
        """Rolling or twisting resistance acts (a moment history per contact)."""
        return self.rolling.active or self.twisting.active

    # ------------------------------------------------------------ constants
    def pair_constants(
        self,
        i: np.ndarray,
        j: np.ndarray,
        radius: np.ndarray,
        material: np.ndarray,
        materials: Materials,
        mass: np.ndarray,
    ) -> PairConstants:
        """Constants of the pairs (i[k], j[k]) from grain radii (m), materials and masses."""
        i = np.asarray(i, np.int64)
        j = np.asarray(j, np.int64)
        ri, rj = radius[i].astype(float), radius[j].astype(float)
        ratio = self.model.tangential_ratio
        fixed_ratio = self.tangential.name == "linear" and ratio > 0
        if self.needs_elastic_constants:
            self.check_materials(materials)
        E = np.asarray(materials.young_modulus, float)[material]
        nu = np.asarray(materials.poisson_ratio, float)[material]
        with np.errstate(invalid="ignore"):  # NaN E, nu (2D files) where they are unused
            estar, gstar = effective_moduli(E[i], nu[i], E[j], nu[j])
        if self.normal.needs_materials:
            rstar = ri * rj / (ri + rj)
            hertz = (4.0 / 3.0) * estar * np.sqrt(rstar)
        else:
            hertz = np.full(len(i), float(self.model.normal_stiffness))
        if ratio > 0 and (fixed_ratio or not self.tangential.active):
            alpha_t = np.full(len(i), float(ratio))
        else:
            # Mindlin's value (also reported, unused, for tangential "none"); 0 when the
            # elastic constants are absent and the law does not need them
            alpha_t = np.nan_to_num(4.0 * gstar / estar, nan=0.0)
        mstar = mass[i] * mass[j] / (mass[i] + mass[j])
        pc = PairConstants(hertz, alpha_t, mstar, ri, rj)
        if self.cohesive:
            m = self.model
            pc.cap_force, pc.cap_a, pc.cap_rupture = capillary_constants(
                ri, rj, m.surface_tension, m.contact_angle, m.bridge_volume
            )
        return pc

    @property
    def needs_elastic_constants(self) -> bool:
        """Whether the grains' E and nu enter the law: Hertz's k_H, or Mindlin's
        K_T/K_N = 4G*/E* (tangential "mindlin", or "linear" with tangential_ratio 0)."""
        t = self.tangential
        return bool(
            self.normal.needs_materials
            or t.name == "mindlin"
            or (t.name == "linear" and not self.model.tangential_ratio > 0)
        )

    def check_materials(self, materials: Materials) -> None:
        """StateError naming the field when E or nu are needed but absent or invalid."""
        from openmm_gran.errors import StateError

        for name in ("young_modulus", "poisson_ratio"):
            a = np.asarray(getattr(materials, name), float)
            if a.size == 0 or not np.all(np.isfinite(a)):
                why = (
                    "normal 'hertz'"
                    if self.normal.needs_materials
                    else f"tangential {self.tangential.name!r} with tangential_ratio "
                    f"{self.model.tangential_ratio:g} (Mindlin's 4G*/E*)"
                )
                raise StateError(
                    f"materials/{name} is required by the contact model "
                    f"({why}) but is absent or not finite"
                )

    def interaction_range(self, radius: np.ndarray) -> float:
        """How far beyond contact a pair may interact (m): the largest rupture distance."""
        if not self.cohesive:
            return 0.0
        m = self.model
        return float((1.0 + 0.5 * m.contact_angle) * m.bridge_volume ** (1.0 / 3.0))

    # ------------------------------------------------------------ NumPy forms
    def normal_force(self, h: np.ndarray, hertz: np.ndarray) -> np.ndarray:
        """Elastic normal force (N, repulsive positive) at the overlaps ``h`` (m) of pairs of
        Hertz constants ``hertz`` (k_H, N/m^1.5; K_N in N/m for the linear law), 0 where
        h <= 0."""
        h = np.asarray(h, float)
        return np.where(h > 0, self._fn(np.maximum(h, 0.0), hertz), 0.0)

    def normal_stiffness(self, h: np.ndarray, hertz: np.ndarray) -> np.ndarray:
        """K_N (N/m) at the overlaps ``h`` (m) (``hertz`` as in :meth:`normal_force`), 0
        where h <= 0."""
        h = np.asarray(h, float)
        return np.where(h > 0, self._kn(np.maximum(h, 0.0), hertz), 0.0)

    def normal_energy(self, h: np.ndarray, hertz: np.ndarray) -> np.ndarray:
        """Elastic normal energy (J) at the overlaps ``h`` (m) of pairs of Hertz constants
        ``hertz`` (k_H, N/m^1.5; K_N in N/m for the linear law), 0 where h <= 0."""
        h = np.asarray(h, float)
        return np.where(h > 0, self._en(np.maximum(h, 0.0), hertz), 0.0)

    def stiffness(self, h: np.ndarray, consts: PairConstants) -> tuple[np.ndarray, np.ndarray]:
        """(K_N, K_T) of contacts (N/m); K_T = 0 when frictionless."""
        kn = self.normal_stiffness(h, consts.hertz)
        if self.frictionless:
            return kn, np.zeros_like(kn)
        return kn, np.asarray(consts.alpha_t, float) * kn

    def _bridges(
        self, h, bridged, consts: PairConstants, contact: int, distant: int, at_zero_gap: bool
    ):
        h = np.asarray(h, float)
        if not self.cohesive:
            return np.zeros_like(h)
        g = -h
        args = (h, g, consts.cap_force, consts.cap_a, consts.cap_rupture)
        live = (
            np.asarray(bridged, bool)
            & (g < consts.cap_rupture)
            & ((g >= 0) if at_zero_gap else (g > 0))
        )
        return np.where(
            h > 0, self._coh[contact](*args), np.where(live, self._coh[distant](*args), 0.0)
        )

    def cohesion_force(
        self, h: np.ndarray, bridged: np.ndarray, consts: PairConstants
    ) -> np.ndarray:
        """Central capillary force (N, attraction negative) of pairs with overlap h (m);
        ``bridged`` (bool) says whether a bridge joins each pair (always for h > 0)."""
        return self._bridges(h, bridged, consts, 0, 1, at_zero_gap=False)

    def cohesion_energy(
        self, h: np.ndarray, bridged: np.ndarray, consts: PairConstants
    ) -> np.ndarray:
        """Potential energy of the bridges (J, <= 0; see openmm_gran.contact.cohesion)."""
        return self._bridges(h, bridged, consts, 2, 3, at_zero_gap=True)

    def describe(self) -> dict:
        """Sub-models and their declarations (for docs, `gran info` and the state file)."""
        out = {}
        for role in ("normal", "damping", "tangential", "cohesion", "rolling", "twisting"):
            s = getattr(self, role)
            out[role] = dict(
                name=s.name, parameters=s.parameters, history=list(s.history), stiffness=s.stiffness
            )
        return out
