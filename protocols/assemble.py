"""Assembling isotropic states A, B, C, D and L of the reference studies ([Roux-lectures-2]
"Sample assembling procedures", [Roux-review] section 3.1).

    python -m protocols.assemble --recipe A|B|C|D|L --grains N --pressure PA --out OUT.h5
        [--seed S] [--platform NAME] [--inertial-number I] [--damping Z]
        [--polydispersity P] [--gas-compression isotropic|oedometric] [--table OUT.csv]
        [--rrd OUT.rrd] [--overwrite] [--resume]

Every recipe starts from a granular gas (random non-overlapping positions, Φ = 0.35 by
default, grains at rest) compressed isotropically to the target pressure P by the stress
servo of the engine, the strain rate bounded by the inertial number I (default 1e-3, Eq. 4
of [Roux-review]), then equilibrated with the engine's criteria (relative stress error, net force on
every grain / <F_N>, kinetic / elastic energy). The final state always has μ = 0.3.

* A -- μ = 0 while compressing (perfect lubrication), friction switched on (μ = 0.3) in the
  equilibrated frictionless packing, which is then re-equilibrated (nothing moves: the
  tangential forces start at zero). Dense (random close packing), well coordinated.
  The frictionless compression is *homothetic* (`HOMOTHETIC_COMPRESSION`; 3D, isotropic gas
  compression, final μ > 0, so C's step 1 too): one strain rate for the three axes,
  servo-controlled to the pressure P (`Loading.homothetic`), the stress criterion of the
  stage on the mean stress, the force and kinetic criteria unchanged. The frictionless
  packing then rests under a small deviatoric stress (1-4 % of P at 500 grains), which the
  ``final`` stage (μ = 0.3, one servo per axis, the default criteria on every axis) removes
  by an elastic strain of ~1e-4, in 1000-5000 steps, the contacts unchanged. With one
  servo per axis (before), the per-axis integral terms wound up in opposite directions once
  P was reached (deviatoric strain rates to ±1.2 s^-1, 40 % of the bound of I = 1e-3)
  because a frictionless packing yields to any strain that would remove its deviatoric
  stress: the servo sheared it for up to 1.2e6 steps. 500 grains, 10 kPa, seeds 7-15:
  1.05-2.13e6 steps before, 0.98-1.29e6 homothetic; Φ 0.6345 ± 0.0020 before, 0.6342 ±
  0.0009 after; z* 6.069 ± 0.012 before, 6.051 ± 0.008 after (the sheared packings kept
  a few more contacts; docs/RECIPES.md, "Recipe A: the homothetic frictionless
  compression"). /protocol stores ``compress_servo`` = "homothetic" (absent: one servo per
  axis).
* B -- μ = 0.02 while compressing (partial lubrication), then μ = 0.3. Slightly looser,
  well coordinated.
* C -- dense, poorly coordinated: numerical mimic of a strong vibration of a dense packing.
  1. a frictionless packing is assembled as for A (at the same pressure);
  2. it is *dilated* homothetically (positions and cell) by a relative length
     ``dilation`` (default 1%), which opens every contact (contact deflections are
     h/a ~ 1/κ ~ 1e-4 at 10-100 kPa) while keeping the RCP geometry, gaps ~ 1e-2 a;
  3. it is *agitated*: random Maxwellian velocities of r.m.s. ``agitation`` sqrt(P/ρ) per
     component (zero total momentum), elastic frictionless collisions (μ = 0, no damping)
     at fixed cell for ``agitation_time`` a/v0 (default 5, v0 the r.m.s. speed): every
     grain rattles in its cage many times (gaps ~ 1e-2 a) and the memory of the contact
     network is lost, while the density stays at the dilated RCP value (longer agitation
     of this dense elastic "hard-sphere" fluid starts ordering it: with 20 a/v0 the final
     Φ exceeded that of A by 0.014 in a 150-grain test, with 5 a/v0 it is +0.006);
  4. it is *recompressed* isotropically to P with μ = 0.3 and the normal damping (the
     velocities of the agitation are kept and are dissipated during the compression):
     friction stabilises the packing as soon as few contacts are formed, whence a density
     close to that of A but a much lower backbone coordination z* and many rattlers.
* D -- direct compression with μ = 0.3: loose, poorly coordinated.
* L -- loose, from wet beads [Roux-review, Sect. 3.1 and its ref. 49 [Than2017];
  Roux-lectures-1, "cohesive systems"]: "a compression cycle applied to initially wet beads,
  the liquid menisci being removed in the final state".
  1. consolidate: the gas, with μ = 0.3 and capillary cohesion (pendular bridges of
     :mod:`openmm_gran.contact.cohesion`, contact angle 0, bridge volume ``bridge_volume``
     = 1e-3 a³ by default), is compressed to the target pressure P and equilibrated there.
     (to the loose criteria of `Tolerances.fast`, like the drying stages). The capillary
     force F0 = π a γ cos θ is set by the reduced pressure of the
     consolidation, P* = P a²/F0 (``reduced_pressure``, of order one): cohesive packings
     collapse plastically under growing P* (Δ(1/Φ) ∝ -Δ ln P*, [Roux-lectures-1]), so P*
     fixes how loose the wet packing stays;
  2. dry1 .. dryK: the menisci dry slowly: F0 is halved ``drying_steps`` times (default 6,
     down to F0/64, P* = 64 P*_0) and the packing re-equilibrated at P after each (to the
     loose criteria of `Tolerances.fast`: the path must be quasi-static, the intermediate
     states need not meet the final criteria). A sudden
     removal makes the loose wet structure collapse dynamically (measured at 150 grains,
     I = 1e-3: Φ 0.528 wet -> 0.592 dry); slow drying lets it rearrange quasi-statically;
  3. final: the menisci are removed (cohesion "none") and the packing, now cohesionless, is
     re-equilibrated at P with μ = 0.3.
  With ``consolidation_pressure`` P_c (default P) the wet stages 1-2 run at P_c instead of
  P, with P* = P_c a²/F0 there ("dried at high pressure, then uncompressed",
  [Roux-lectures-1]). If P_c > P, stage 3 is split: ``removal``, the menisci are removed
  and the dry packing re-equilibrated at P_c; ``unload1 .. unloadM-1``, the pressure is
  lowered geometrically from P_c towards P by at most ``unloading_factor`` (default 2) per
  stage, each re-equilibrated (loose criteria); ``final`` at P (with a single jump from P_c to
  P, measured at 500 grains, P_c = 1e5 Pa, the pressure fell to ~0.3 kPa, z from 4.4 to 2.7,
  and the recompression densified the packing by 0.006). If P_c < P the final
  stage is a dry compression from P_c to P. The time step is that of the larger of P_c and
  P for every stage; /protocol stores ``consolidation_pressure``, ``final_stage``
  ("drying" at P, "unloading" or "dry compression") and, when unloading, the
  ``unloading_factor`` and the ``unloading_pressures`` of the stages (the last one P).
  Measured at 500 grains, 10 kPa (README, "Loose state L"): P_c = 100 kPa gives Φ = 0.5772
  (P* = 1, seeds 1-3) and 0.5777 (P* = 10, seeds 1-8), the default 0.5782 (seeds 1-5), and
  single runs with P_c from 30 kPa to 10 MPa, P* from 0.3 to 1000 at P_c, give 0.573-0.583,
  all above the reference's 0.571 ± 0.005 on average: the dry packing collapses to that
  density whatever its wet history, so the default stays P_c = P.
  The reference's Φ is not reached. No rolling resistance by default (``--rolling-length``
  adds one, below; [Roux-lectures-1] notes the influence of a small one on cohesive
  packings), and with the
  rotations blocked in the wet stages (its infinite limit, `bench/l_dry_floor.py`) the
  packing is Φ ≈ 0.53 after drying and still collapses to ≈ 0.577 in the final dry
  equilibrium; a finite one in the wet stages only (``--rolling-wet-only``, below), measured
  at 500 grains, 10 kPa, seeds 1-3, gives Φ = 0.5801 (p/a = 0.005) and 0.5789 (p/a = 0.05),
  against 0.5775 for the defaults: a rolling resistance of the wet stages does not lower it.
  ``keep_menisci`` (``--keep-menisci``): stage 1 only, at P (no --consolidation-pressure),
  with the final friction and the final equilibrium criteria, the bridges kept: the wet,
  cohesive state at P* = P a²/F0 (/protocol: ``keep_menisci`` = 1, ``final_stage`` "wet"),
  the start of the plastic compaction of [Roux-lectures-1] (reproduction
  ``cohesive-compaction``).

Rolling resistance (``rolling_length`` p/a, ``--rolling-length``; any 3D recipe): every stage
runs with the sub-model ``sds`` of :mod:`openmm_gran.contact.rolling` (contract section 7),
its moment capped as a length, |M| <= p F_crit with p = (p/a) a (``rolling_length`` in m),
the references' p/a = 0.005 of [Roux-lectures-1]; the sub-model has no default stiffness,
so k_roll is the Hertz K_N at the reference force π a² P/(6 x 0.64) of the largest pressure
of the recipe (the force of `default_dt`), γ_roll = 2 ζ sqrt(0.8 m k_roll)
(:meth:`AssemblySpec.rolling`). The state keeps the model, so a later compression of it
(protocols.isotropic) rolls with the same resistance. /protocol stores
``rolling_length_over_a`` and the four fields (absent: none, the runs of before unchanged).
With ``rolling_wet_only`` (``--rolling-wet-only``; recipe L, not with ``keep_menisci``) only
the wet stages (consolidation, drying) roll: the resistance is removed with the menisci
(stage ``final``, or ``removal`` when P_c > P; :func:`without_rolling`, the rolling history
of the pairs dropped), so the final state has none; /protocol adds ``rolling_wet_only`` = 1
(the four fields are then those of the wet stages).

"o" states (``--gas-compression oedometric``, contract section 8; [Roux-review] sect. 3.1:
"assembled by isotropically or oedometrically compressing the initial granular gas, which
duplicates each initial state: DHi/DHo, DLi/DLo, LLi/LLo"): every compression stage of the
recipe (A, B, D: compress and final; C: compress, recompress and final; L: every stage)
runs under the loading of :func:`protocols.oedometric.oedometric_loading`: the cell lengths
along x and y fixed (lateral strains zero), σzz servo-controlled to the stage's pressure,
the strain rate bounded by the inertial number as in the isotropic case. A -> DHo,
C -> DLo, D -> LLo. The target PA is then σzz (the lateral stresses are K0 σzz, measured),
and the equilibrium criteria are the same. C's dilation and agitation stay homothetic and
at fixed cell. /protocol stores ``gas_compression`` = "oedometric" (absent: isotropic, the
default, whose runs are unchanged bit for bit).

Stored in the output state: root attributes phi, e, z, x0, z_star, x2, z_star_star,
pressure, kappa, inertial_number, friction, damping_ratio, equilibrated; the group
/dimensionless (κ, I, μ, ζ); the group /protocol with the recipe and every parameter;
/cell/stress, /contacts/normal_force, /contacts/overlap. They are printed at the end.

A checkpoint OUT.checkpoint.h5 (state, bit-exact engine snapshot, stage, time step, table
so far, the command's parameters) is written at every stage boundary and, at the first
equilibrium check (or agitation block) after every ``--checkpoint-every`` seconds, through an
fsynced temporary file renamed into place, so that a kill at any instant (SIGKILL included)
leaves the last complete one; Ctrl-C/SIGTERM writes it before exiting (status 130).
``--resume`` continues from it and ends with the state and table of an uninterrupted run
(docs/FORMATS.md 2b; a Ctrl-C checkpoint taken between two checks continues exactly: the
resumed stage keeps the cadence of its equilibrium tests, `common.equilibrate`'s anchor,
and the engine its order of sums, bit for bit on Numba with one thread); it refuses a checkpoint
made with other parameters. An existing OUT.h5 is never replaced without --overwrite.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from openmm_gran.engine.cell import Loading
from openmm_gran.files.checkpoint import (
    not_stored,
    progress_extras,
    progress_keys,
    read_progress,
    stored,
    stored_field,
)
from openmm_gran.files.state_file import save_state
from openmm_gran.state.packing import granular_gas, granular_gas_2d
from openmm_gran.state.state import ContactModel, Materials

from . import common
from .common import Interrupted, ProtocolError, Tolerances

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Callable
    from pathlib import Path

    from openmm_gran.engine.simulation import EquilibriumReport
    from openmm_gran.state.state import State

RECIPES = ("A", "B", "C", "D", "L")
#: recipes of the disk packings ([Roux-review] Sect. 6: dense well (A) and poorly (C) coordinated)
RECIPES_2D = ("A", "C")
#: K_N of the 2D linear law (N/m); kappa = K_N/P sets the pressure
NORMAL_STIFFNESS_2D = 1e5
#: diameters uniform in [a(1-p), a(1+p)] with (1+p)/(1-p) = 13/7 ([Roux-review] Sect. 6)
POLYDISPERSITY_2D = 0.3
#: friction while compressing the gas, per recipe
ASSEMBLY_FRICTION = {"A": 0.0, "B": 0.02, "C": 0.0, "D": 0.3, "L": 0.3}
STAGES = ("compress", "agitate", "recompress", "final")
#: how the granular gas is compressed (contract section 8): on every axis to P, or along z
#: only to σzz = P with the lateral lengths fixed (the "o" states of [Roux-review] sect. 3.1)
GAS_COMPRESSIONS = ("isotropic", "oedometric")
#: recipe L: the liquid (water) and the bridges (contact angle 0, volume in units of a^3)
CONTACT_ANGLE = 0.0
BRIDGE_VOLUME = 1e-3
REDUCED_PRESSURE = 1.0
DRYING_STEPS = 6
DRYING_FACTOR = 2.0
#: recipe L with P_c > P: largest pressure ratio of one unloading stage
UNLOADING_FACTOR = 2.0
#: the frictionless compression of A and C (3D, isotropic, final μ > 0) is homothetic, its
#: strain rate servo-controlled to the mean stress (module doc, "Recipe A's compression")
HOMOTHETIC_COMPRESSION = True


@dataclass
class Stage:
    """One stage of a recipe, as data (:func:`recipe_stages`).

    ``kind`` "equilibrate": a Simulation of the stage's state with Coulomb coefficient
    ``friction`` and the bridges ``wet`` (capillary parameters, or {}) runs under
    ``loading`` until equilibrium (the "fast" criteria when ``fast``: the quasi-static path
    of L's wet stages). ``remove_menisci`` first removes the bridges (and ``remove_rolling``
    the rolling resistance, its history dropped: ``rolling_wet_only``); ``sets_dt`` keeps the
    stage's time step for the later stages; ``checkpoint_first`` writes a checkpoint before
    the run (unless the run resumes in this stage); ``report`` is printed before Φ at the
    end. ``kind`` "agitate": recipe C's dilation and agitation."""

    name: str
    kind: str = "equilibrate"
    friction: float = 0.3
    wet: dict = field(default_factory=dict)
    loading: object = None
    fast: bool = False
    remove_menisci: bool = False
    remove_rolling: bool = False
    sets_dt: bool = False
    checkpoint_first: bool = False
    report: str | None = None


@dataclass
class AssemblySpec:
    """The checked parameters of an assembly (the arguments of :func:`assemble`)."""

    recipe: str
    grains: int
    pressure: float
    seed: int
    inertial_number: float
    damping: float
    friction: float
    assembly_friction: float
    polydispersity: float
    diameter: float
    young: float
    poisson: float
    density: float
    gas_fraction: float
    dilation: float
    agitation: float
    agitation_time: float
    reduced_pressure: float
    bridge_volume: float
    drying_steps: int
    drying_factor: float
    consolidation_pressure: float | None
    unloading_factor: float
    contact_angle: float
    dimension: int
    normal_stiffness: float
    gas_compression: str = "isotropic"
    rolling_length: float = 0.0
    keep_menisci: bool = False
    rolling_wet_only: bool = False

    @property
    def loading(self) -> Loading:
        """The loading of a compression stage to the assembly ``pressure`` (:meth:`loading_at`)."""
        return self.loading_at(self.pressure)

    def loading_at(self, pressure: float) -> Loading:
        """The loading of a compression stage to ``pressure``: isotropic (every axis
        servo-controlled to it), or, with ``gas_compression`` "oedometric", σzz
        servo-controlled to it with the lateral lengths fixed (the loading of
        :func:`protocols.oedometric.oedometric_loading`)."""
        if self.gas_compression == "oedometric":
            from .oedometric import oedometric_loading

            return oedometric_loading(pressure, self.inertial_number, self.dimension)
        return Loading.isotropic(pressure, self.inertial_number, dimension=self.dimension)

    def check(self) -> None:
        """ProtocolError naming the first bad parameter, before anything runs."""
        if self.recipe not in RECIPES:
            raise ProtocolError(
                f"--recipe must be one of {', '.join(RECIPES)}, got {self.recipe!r}"
            )
        if self.dimension not in (2, 3):
            raise ProtocolError(f"--dimension must be 2 or 3, got {self.dimension}")
        if self.dimension == 2 and self.recipe not in RECIPES_2D:
            raise ProtocolError(
                f"--recipe {self.recipe} is not available in 2D (disks): {', '.join(RECIPES_2D)}"
            )
        if self.dimension == 2:
            common.positive("--normal-stiffness", self.normal_stiffness)
        if self.gas_compression not in GAS_COMPRESSIONS:
            raise ProtocolError(
                f"--gas-compression must be one of "
                f"{', '.join(GAS_COMPRESSIONS)}, got {self.gas_compression!r}"
            )
        if self.gas_compression == "oedometric" and self.dimension != 3:
            raise ProtocolError("--gas-compression oedometric is for the 3D recipes")
        if int(self.grains) < 2:
            raise ProtocolError(f"--grains must be >= 2, got {self.grains}")
        for name, v in (
            ("--pressure", self.pressure),
            ("--inertial-number", self.inertial_number),
            ("--diameter", self.diameter),
            ("dilation", self.dilation),
            ("agitation", self.agitation),
            ("agitation_time", self.agitation_time),
        ):
            common.positive(name, v)
        common.positive("--damping", self.damping, allow_zero=True)
        common.positive("friction", self.friction, allow_zero=True)
        self._check_rolling_and_menisci()
        if self.recipe == "L":
            self._check_wet()

    def _check_rolling_and_menisci(self) -> None:
        common.positive("--rolling-length", self.rolling_length, allow_zero=True)
        if self.rolling_length > 0 and self.dimension != 3:
            raise ProtocolError("--rolling-length is for the 3D recipes")
        if self.keep_menisci and self.recipe != "L":
            raise ProtocolError("--keep-menisci is for recipe L (the wet recipe)")
        if (
            self.keep_menisci
            and self.consolidation_pressure is not None
            and float(self.consolidation_pressure) != float(self.pressure)
        ):
            raise ProtocolError(
                "--keep-menisci consolidates at --pressure: give no --consolidation-pressure"
            )
        check_rolling_wet_only(
            self.recipe, self.rolling_length, self.rolling_wet_only, self.keep_menisci
        )

    def _check_wet(self) -> None:
        for name, v in (
            ("--reduced-pressure", self.reduced_pressure),
            ("--bridge-volume", self.bridge_volume),
        ):
            common.positive(name, v)
        if int(self.drying_steps) != self.drying_steps or self.drying_steps < 0:
            raise ProtocolError(f"--drying-steps must be an integer >= 0, got {self.drying_steps}")
        common.positive("--consolidation-pressure", self.consolidation)
        if not self.drying_factor > 1:
            raise ProtocolError(f"--drying-factor must be > 1, got {self.drying_factor}")
        if self.consolidation > self.pressure and not self.unloading_factor > 1:
            raise ProtocolError(f"--unloading-factor must be > 1, got {self.unloading_factor}")

    # ---------------------------------------------------------------- recipe L
    @property
    def consolidation(self) -> float:
        """P_c (Pa), where the wet packing is consolidated (default: the target pressure)."""
        return float(
            self.pressure if self.consolidation_pressure is None else self.consolidation_pressure
        )

    @property
    def capillary_force(self) -> float:
        """F0 (N) giving the reduced pressure P* = P_c a^2/F0 (-) at P_c."""
        return self.consolidation * self.diameter**2 / self.reduced_pressure

    def wet(self) -> dict:
        """The capillary parameters of the consolidation (F0 = pi a gamma cos(theta)):
        surface_tension gamma (N/m), contact_angle theta (rad), bridge_volume (m^3)."""
        gamma = self.capillary_force / (math.pi * self.diameter * math.cos(self.contact_angle))
        return dict(
            cohesion="capillary",
            surface_tension=gamma,
            contact_angle=float(self.contact_angle),
            bridge_volume=float(self.bridge_volume) * self.diameter**3,
        )

    def rolling(self) -> dict:
        """The rolling-resistance fields of the contact model (module doc, "Rolling
        resistance"; {} without): sub-model ``sds`` capped as a length, p = rolling_length
        x a (m), k_roll = K_N of the Hertz contact at the reference force
        F = π a² P/(z Φ) (z = 6, Φ = 0.64) of the largest pressure of the recipe (N/m),
        γ_roll = 2 ζ sqrt(0.8 m k_roll) (N s/m), ζ the normal damping ratio and m the
        mass of a grain of diameter a (0.8 m: the mass of the rolling mode of two equal
        grains turning in opposition)."""
        if not self.rolling_length > 0:
            return {}
        a = float(self.diameter)
        p_max = max(float(self.pressure), self.consolidation if self.recipe == "L" else 0.0)
        force = math.pi * a * a * p_max / (6 * 0.64)
        hertz = ContactModel().law().normal
        glass = common.glass(self.young, self.poisson, self.density)
        k_roll = hertz.reference_stiffness(None, glass, force, a)
        mass = float(self.density) * math.pi * a**3 / 6
        return dict(
            rolling="sds",
            rolling_length=float(self.rolling_length) * a,
            rolling_stiffness=float(k_roll),
            rolling_damping=2.0 * float(self.damping) * math.sqrt(0.8 * mass * k_roll),
        )

    def unloading_pressures(self) -> list:
        """P_c > P: the pressures of the unloading stages (Pa), geometric, ratio <= factor."""
        p_c, p = self.consolidation, self.pressure
        n = max(1, math.ceil(math.log(p_c / p) / math.log(self.unloading_factor) - 1e-9))
        return [p_c * (p / p_c) ** (m / n) for m in range(1, n)]

    def params(self, tol: Tolerances) -> dict:
        """The protocol attributes written with the state (common.annotate)."""
        out = dict(
            recipe=self.recipe,
            grains=int(self.grains),
            target_pressure=float(self.pressure),
            seed=int(self.seed),
            inertial_number=float(self.inertial_number),
            damping_ratio=float(self.damping),
            friction=float(self.friction),
            assembly_friction=self.assembly_friction,
            polydispersity=float(self.polydispersity),
            diameter=float(self.diameter),
            young_modulus=float(self.young),
            poisson_ratio=float(self.poisson),
            density=float(self.density),
            gas_fraction=float(self.gas_fraction),
            stress_tol=tol.stress,
            force_tol=tol.force,
            kinetic_tol=tol.kinetic,
        )
        if self.recipe == "C":
            out.update(
                dilation=float(self.dilation),
                agitation=float(self.agitation),
                agitation_time=float(self.agitation_time),
            )
        if self.dimension == 2:
            out.update(
                dimension=2,
                normal_stiffness=float(self.normal_stiffness),
                kappa=float(self.normal_stiffness) / float(self.pressure),
            )
            for k in ("young_modulus", "poisson_ratio"):
                out.pop(k)
        if self.recipe == "L":
            out.update(self._wet_params())
        if self.rolling_length > 0:  # absent: no rolling resistance (as before)
            out["rolling_length_over_a"] = float(self.rolling_length)
            out.update(self.rolling())
        if self.rolling_wet_only:  # absent: in every stage (as before)
            out["rolling_wet_only"] = 1
        if self.gas_compression != "isotropic":  # absent: isotropic (as before)
            out["gas_compression"] = self.gas_compression
        if compress_loading(self).homothetic:  # absent: one servo per axis (as before)
            out["compress_servo"] = "homothetic"
        return out

    def _wet_params(self) -> dict:
        w = self.wet()
        p_c, p = self.consolidation, float(self.pressure)
        out = dict(
            reduced_pressure=float(self.reduced_pressure),
            capillary_force=self.capillary_force,
            consolidation_pressure=p_c,
            bridge_volume=w["bridge_volume"],
            surface_tension=w["surface_tension"],
            contact_angle=float(self.contact_angle),
        )
        if self.keep_menisci:  # the wet consolidated state itself, bridges kept
            return dict(out, keep_menisci=1, final_stage="wet")
        out.update(drying_steps=int(self.drying_steps), drying_factor=float(self.drying_factor))
        if p_c > p:
            out.update(
                final_stage="unloading",
                unloading_factor=float(self.unloading_factor),
                unloading_pressures=self.unloading_pressures() + [p],
            )
        else:
            out.update(final_stage="drying" if p_c == p else "dry compression")
        return out


def check_rolling_wet_only(
    recipe: str, rolling_length: float, wet_only: bool, keep_menisci: bool
) -> None:
    """ProtocolError unless ``wet_only`` (``--rolling-wet-only``) comes with recipe L, a
    rolling resistance ``rolling_length`` p/a > 0 (-) and menisci that are removed."""
    if not wet_only:
        return
    if str(recipe).upper() != "L":
        raise ProtocolError("--rolling-wet-only is for recipe L (the wet recipe)")
    if not float(rolling_length) > 0:
        raise ProtocolError("--rolling-wet-only needs a --rolling-length > 0")
    if keep_menisci:
        raise ProtocolError(
            "--rolling-wet-only removes the rolling resistance with the menisci: "
            "not with --keep-menisci"
        )


def without_rolling(state: State) -> State:
    """A copy of ``state`` without rolling resistance: the rolling fields of its contact
    model set to ContactModel's defaults (sub-model "none"), the rolling history of the
    pairs dropped (/contacts/rolling_displacement; /contacts/twist_angle too without
    twisting resistance)."""
    none = ContactModel()
    fields = ("rolling", "rolling_stiffness", "rolling_damping", "rolling_friction")
    s = state.copy()
    s.contact_model = dataclasses.replace(
        s.contact_model, **{k: getattr(none, k) for k in fields + ("rolling_length",)}
    )
    s.extras.pop("contacts/rolling_displacement", None)
    if s.contact_model.twisting == "none":  # the history of neither resistance is used
        s.extras.pop("contacts/twist_angle", None)
    return s


def compress_loading(spec: AssemblySpec) -> Loading:
    """The loading of the ``compress`` stage of recipes A to D: ``spec.loading``, made
    homothetic (`Loading.homothetic`: one strain rate servo-controlled to the pressure)
    when the gas is compressed isotropically without friction to a frictional final state
    in 3D (recipes A and C with the default μ = 0.3; `HOMOTHETIC_COMPRESSION`, module doc)."""
    loading = spec.loading
    if homothetic_compression(
        spec.recipe, spec.assembly_friction, spec.friction, spec.dimension, spec.gas_compression
    ):
        loading = dataclasses.replace(loading, homothetic=True)
    return loading


def homothetic_compression(
    recipe: str, assembly_friction: float, friction: float, dimension: int, gas_compression: str
) -> bool:
    """Whether the compress stage is homothetic (`compress_loading`): recipes other than L,
    in 3D, the gas compressed isotropically with a frictionless law (assembly_friction, -)
    to a frictional final state (friction, -); whether a law is frictionless is the
    contact law's decision (`ContactLaw.frictionless`)."""

    def frictionless(mu: float) -> bool:
        return ContactModel(friction=float(mu)).law().frictionless

    return bool(
        HOMOTHETIC_COMPRESSION
        and str(recipe).upper() != "L"
        and frictionless(assembly_friction)
        and not frictionless(friction)
        and int(dimension) == 3
        and gas_compression == "isotropic"
    )


def recipe_stages(spec: AssemblySpec) -> list:
    """The stages of ``spec``'s recipe (module doc), as data."""
    mu, loading = spec.friction, spec.loading
    if spec.recipe != "L":
        stages = [
            Stage(
                "compress",
                friction=spec.assembly_friction,
                loading=compress_loading(spec),
                sets_dt=True,
                checkpoint_first=True,
            )
        ]
        if spec.recipe == "C":
            stages += [
                Stage("agitate", kind="agitate"),
                Stage("recompress", friction=mu, loading=loading),
            ]
        return stages + [
            Stage("final", friction=mu, loading=loading, sets_dt=True, checkpoint_first=True)
        ]
    wet, p_c = spec.wet(), spec.consolidation
    wet_loading = spec.loading_at(p_c)
    if spec.keep_menisci:
        return [_wet_state_stage(spec)]
    stages = [
        Stage(
            "consolidate",
            friction=spec.assembly_friction,
            wet=wet,
            loading=wet_loading,
            fast=True,
            sets_dt=True,
            checkpoint_first=True,
            report=f"L:consolidate: P* = {spec.reduced_pressure:g} "
            f"(F0 = {spec.capillary_force:.4g} N), ",
        )
    ]
    for k in range(1, int(spec.drying_steps) + 1):  # the menisci shrink, F0 halved
        wet_k = dict(wet, surface_tension=wet["surface_tension"] / spec.drying_factor**k)
        stages.append(
            Stage(
                f"dry{k}",
                friction=mu,
                wet=wet_k,
                loading=wet_loading,
                fast=True,
                report=f"L:dry{k}: P* = {spec.reduced_pressure * spec.drying_factor**k:g}, ",
            )
        )
    if p_c > spec.pressure:
        # dried at P_c, then uncompressed quasi-statically to P: the menisci removed and
        # the dry packing equilibrated at P_c ("removal"), then the pressure lowered
        # geometrically, by at most ``unloading_factor`` per stage
        for m, p_k in enumerate([p_c] + spec.unloading_pressures()):
            name = "removal" if m == 0 else f"unload{m}"
            stages.append(
                Stage(
                    name,
                    friction=mu,
                    loading=spec.loading_at(p_k),
                    fast=True,
                    remove_menisci=m == 0,
                    remove_rolling=m == 0 and spec.rolling_wet_only,
                    report=f"L:{name}: dry, P = {p_k:.4g} Pa, ",
                )
            )
    return stages + [
        Stage(
            "final",
            friction=mu,
            loading=loading,
            remove_menisci=True,
            remove_rolling=spec.rolling_wet_only,
            sets_dt=True,
            checkpoint_first=True,
        )
    ]


def _wet_state_stage(spec: AssemblySpec) -> Stage:
    """Recipe L with ``keep_menisci``: stage 1 only, at P, with the final friction and the
    final criteria, the bridges kept."""
    return Stage(
        "consolidate",
        friction=spec.friction,
        wet=spec.wet(),
        loading=spec.loading,
        sets_dt=True,
        checkpoint_first=True,
        report=f"L:consolidate: wet, menisci kept, P* = {spec.reduced_pressure:g} "
        f"(F0 = {spec.capillary_force:.4g} N), ",
    )


@dataclass
class AssemblyProgress:
    """Where an assembly is, as its checkpoint stores it (state extras ``checkpoint_*``,
    written and read by openmm_gran.files.checkpoint from the fields): the stage, the recipe,
    the time step, the first step of the agitation, the step the equilibrium tests of the
    stage count from; the table rows so far go with it (``assemble/table``)."""

    stage: str = stored()
    recipe: str = stored()
    dt: float | None = stored(None, none=0.0)
    agitate_start: int = stored(0, missing=None)  # absent: the checkpoint's step
    anchor: int = stored(-1)
    sim: object = not_stored()  # the Simulation of the running stage

    def extras(self, table: list | None) -> dict:
        sim = self.sim
        # the step the equilibrium tests of the stage count from (common.equilibrate)
        anchor = int(getattr(sim, "equilibrate_anchor", -1) if sim is not None else -1)
        ex = progress_extras(dataclasses.replace(self, anchor=anchor))
        if table is not None:
            ex[TABLE_KEY] = np.asarray(table, float).reshape(-1, 7)
        return ex

    @classmethod
    def restore(
        cls, state: State, recipe: str, names: list, path: str | Path, table: list | None
    ) -> tuple[AssemblyProgress, int]:
        """(progress, anchor) of a checkpoint ``state`` (its keys removed from the extras);
        ``table`` (a list or None) gets the stored rows."""
        stage = str(stored_field(state.extras, "stage", ""))
        if stage not in names:
            raise ProtocolError(
                f"{path}: checkpoint stage {stage!r} is not one of recipe {recipe}'s stages {names}"
            )
        old = stored_field(state.extras, "recipe")
        if old is not None and str(old) != recipe:
            raise ProtocolError(f"{path}: checkpoint of recipe {old}, not {recipe}")
        rows = state.extras.pop(TABLE_KEY, np.zeros((0, 7)))
        if table is not None:
            table[:] = [list(r) for r in np.asarray(rows, float).reshape(-1, 7)]
        progress = read_progress(cls, state.extras, recipe=recipe)
        if progress.agitate_start is None:
            progress.agitate_start = int(state.step)
        anchor, progress.anchor = progress.anchor, -1
        return progress, anchor


#: the table rows of an assembly in its checkpoint's state extras
TABLE_KEY = "assemble/table"
#: the keys of an assembly's progress in its checkpoint's state extras
_PROGRESS_KEYS = progress_keys(AssemblyProgress) + (TABLE_KEY,)


class StageRunner:
    """Runs the stages of a recipe once: checkpoints, resume, Ctrl-C and the log of every
    stage (module doc). ``options``: the run options (platform, tolerances, limits,
    progress, log); ``table`` (list or None) and ``recording`` receive the checks."""

    def __init__(
        self,
        spec: AssemblySpec,
        stages: list,
        options: common.RunOptions,
        checkpoint: common.Checkpoint | None = None,
        recording: common.Recording | None = None,
        table: list | None = None,
    ):
        self.spec, self.stages, self.opt = spec, stages, options
        self.names = [s.name for s in stages]
        self.checkpoint, self.recording, self.table = checkpoint, recording, table
        self.progress = AssemblyProgress(self.names[0], spec.recipe)
        self.resumed_stage, self.anchor = None, -1

    # ------------------------------------------------------------ start / resume
    def initial_state(self) -> State:
        s = self.spec
        if s.dimension == 2:
            return granular_gas_2d(
                int(s.grains),
                ContactModel.linear(
                    float(s.normal_stiffness), s.assembly_friction, damping_ratio=float(s.damping)
                ),
                float(s.gas_fraction),
                float(s.diameter),
                float(s.polydispersity),
                int(s.seed),
                materials=Materials.disks(float(s.density)),
            )
        wet = s.wet() if s.recipe == "L" else {}
        state = granular_gas(
            int(s.grains),
            float(s.gas_fraction),
            float(s.diameter),
            float(s.polydispersity),
            int(s.seed),
            materials=common.glass(s.young, s.poisson, s.density),
            contact_model=ContactModel(
                s.assembly_friction, float(s.damping), "mindlin", **wet, **s.rolling()
            ),
        )
        if s.recipe == "L" and s.consolidation < float(s.pressure):
            # one time step for every stage, that of the larger (final) pressure
            from openmm_gran.engine.simulation import default_dt

            self.progress.dt = default_dt(state, s.loading)
        return state

    def resume(self) -> State:
        if self.checkpoint is None:
            raise ProtocolError("--resume needs a checkpoint")
        state = self.checkpoint.load()
        self.progress, self.anchor = AssemblyProgress.restore(
            state, self.spec.recipe, self.names, self.checkpoint.path, self.table
        )
        self.resumed_stage = self.progress.stage
        self.opt.log(
            f"resuming recipe {self.spec.recipe} at stage "
            f"{self.progress.stage!r} (step {state.step})"
        )
        return state

    # ------------------------------------------------------------ running
    def run(self, state: State) -> tuple[State, EquilibriumReport | None]:
        """Run the stages from the current one; returns (state, last EquilibriumReport)."""
        rep = None
        start = self.names.index(self.progress.stage)
        try:
            for stage in self.stages[start:]:
                self.progress.stage = stage.name
                self.progress.sim = None  # until the stage has its own
                if stage.kind == "agitate":
                    state = self._agitate(state)
                else:
                    state, rep = self._equilibrate(stage, state)
        except KeyboardInterrupt:
            self._interrupted()
        return state, rep

    def _interrupted(self):
        sim, ck = self.progress.sim, self.checkpoint
        if ck is not None and ck.enabled and sim is not None:
            ck(sim, self._extras, force=True)
            raise Interrupted(
                f"checkpoint {ck.path} written at stage "
                f"{self.progress.stage!r}; continue with --resume"
            ) from None
        raise  # the KeyboardInterrupt being handled

    def _extras(self):
        return self.progress.extras(self.table)

    def _periodic(self, sim):
        if self.checkpoint is not None:
            self.checkpoint(sim, self._extras)

    def _equilibrate(self, stage: Stage, state):
        s, here = self.spec, self.resumed_stage == stage.name
        if stage.remove_menisci and s.recipe == "L":
            state = common.with_contact_model(state, stage.friction, s.damping, cohesion="none")
            for k in ("contacts/bridge_pairs", "contacts/bridge_image", "contacts/normal_force"):
                state.extras.pop(k, None)  # forces re-made without the bridges
        if stage.remove_rolling and state.contact_model.rolling != "none":
            state = without_rolling(state)
            self.opt.log(f"{s.recipe}:{stage.name}: rolling resistance removed with the menisci")
        sim = common.make_sim(
            common.with_contact_model(state, stage.friction, s.damping, **stage.wet),
            self.opt.platform,
            stage.loading,
            self.progress.dt,
        )
        if stage.sets_dt:
            self.progress.dt = sim.dt
        self.progress.sim = sim
        if here and self.checkpoint is not None:
            # the Simulation of the stage the checkpoint was taken in continues bit for bit
            self.checkpoint.restore(sim)
        if stage.checkpoint_first and self.checkpoint is not None and not here:
            self.checkpoint(sim, self._extras, force=True)
        rep = self._run_to_equilibrium(sim, stage, here)
        state = sim.state()
        if stage.report is not None:
            self.opt.log(f"{stage.report}Φ = {state.solid_fraction:.4f}")
        return state, rep

    def _run_to_equilibrium(self, sim, stage: Stage, here: bool):
        tol = Tolerances.fast() if stage.fast else self.opt.tol
        # the stage a checkpoint was taken in keeps the cadence of its equilibrium tests
        anchor = self.anchor if (here and self.anchor >= 0) else None
        rep, steps = common.equilibrate(
            sim,
            tol,
            self.opt.max_steps,
            self.opt.check_every,
            self.opt.progress,
            desc=f"{self.spec.recipe}:{stage.name}",
            checkpoint=self._periodic,
            on_check=self._on_check,
            anchor=anchor,
        )
        self.opt.log(
            f"{self.spec.recipe}:{stage.name}: "
            f"{'equilibrium' if rep.ok else 'NOT equilibrated'} after {steps} steps "
            f"(stress err {rep.stress_error:.2g}, force ratio "
            f"{rep.max_force_ratio:.2g}, kinetic ratio {rep.kinetic_ratio:.2g})"
        )
        return rep

    def _on_check(self, sim):
        if self.table is not None:
            phi = sim.state_solid_fraction()
            c = sim.contacts()
            self.table.append(
                [
                    self.names.index(self.progress.stage),
                    sim.step_count,
                    sim.time,
                    sim.pressure(),
                    phi,
                    2.0 * len(c) / len(sim.static.radius),
                    common.stress_error(sim),
                ]
            )
        if self.recording is not None:
            self.recording.frame(sim, pressure=sim.pressure())

    def _agitate(self, state):
        s, o = self.spec, self.opt
        state = _dilate_and_agitate(
            state,
            o.platform,
            self.progress.dt,
            float(s.dilation),
            float(s.agitation),
            float(s.agitation_time),
            float(s.pressure),
            int(s.seed),
            o.log,
            o.progress,
            self.progress,
            self.checkpoint,
            self._extras,
            self.resumed_stage == "agitate",
            o.check_every,
        )
        self.progress.stage = "recompress"
        if self.checkpoint is not None:
            self.checkpoint.save(state.copy(), self._extras)
        return state


def _finish(state, rep, runner, spec, options, inertial_number):
    """The state and measures of a finished assembly: progress keys dropped, annotated."""
    for k in _PROGRESS_KEYS:
        if k != "checkpoint_anchor":
            state.extras.pop(k, None)
    params = spec.params(options.tol)
    params["dt"] = float(runner.progress.dt)
    m = common.annotate(state, params, inertial_number=float(inertial_number))
    state.extras["equilibrated"] = int(bool(rep.ok))
    m["equilibrated"] = bool(rep.ok)
    m["steps"] = int(state.step)
    return state, m


def assemble(
    recipe: str,
    grains: int,
    pressure: float = 1e4,
    *,
    seed: int = 0,
    platform: str = "auto",
    inertial_number: float = 1e-3,
    damping: float = common.DAMPING,
    friction: float = common.FRICTION,
    assembly_friction: float | None = None,
    polydispersity: float = 0.0,
    diameter: float = common.DIAMETER,
    young: float = common.YOUNG,
    poisson: float = common.POISSON,
    density: float = common.DENSITY,
    gas_fraction: float = 0.35,
    dilation: float = 0.01,
    agitation: float = 0.3,
    agitation_time: float = 5.0,
    reduced_pressure: float = REDUCED_PRESSURE,
    bridge_volume: float = BRIDGE_VOLUME,
    drying_steps: int = DRYING_STEPS,
    drying_factor: float = DRYING_FACTOR,
    consolidation_pressure: float | None = None,
    unloading_factor: float = UNLOADING_FACTOR,
    contact_angle: float = CONTACT_ANGLE,
    dimension: int = 3,
    normal_stiffness: float = NORMAL_STIFFNESS_2D,
    tol: Tolerances | None = None,
    max_steps: int = 50_000_000,
    check_every: int = 500,
    progress: bool = False,
    checkpoint: common.Checkpoint | None = None,
    resume: bool = False,
    recording: common.Recording | None = None,
    table: list | None = None,
    log: Callable[[str], None] | None = None,
    gas_compression: str = "isotropic",
    rolling_length: float = 0.0,
    keep_menisci: bool = False,
    rolling_wet_only: bool = False,
) -> tuple[State, dict]:
    """Assemble an equilibrated isotropic state by recipe A, B, C, D or L (module doc):
    the recipe's stages (:func:`recipe_stages`) run by a :class:`StageRunner`.
    ``gas_compression`` "oedometric": every compression stage along z only, σzz servo-
    controlled to the stage's pressure with the lateral lengths fixed (module doc, "o"
    states). ``rolling_length`` (p/a, -), ``rolling_wet_only`` and ``keep_menisci``: module
    doc.

    ``dimension`` 2: disks (module doc, "Disks"), recipes A and C only; ``pressure`` is then
    a force per unit length (N/m), and the law is `ContactModel.linear(normal_stiffness)`
    (``young``, ``poisson`` unused; ``density`` is the areal density, kg/m^2).

    Returns (state, measures dict). ``table`` (a list) receives one row per check of the
    compression stages: [stage index, step, time, pressure, phi, z, stress error].
    ``log`` (callable(str)) receives progress messages.
    """
    recipe = str(recipe).upper()
    mu_a = ASSEMBLY_FRICTION.get(recipe, 0.0) if assembly_friction is None else assembly_friction
    # the 29 fields of the spec packed, not one a line (the 80-line limit of tests/test_layout.py)
    # fmt: off
    spec = AssemblySpec(
        recipe, int(grains), float(pressure), int(seed), float(inertial_number), float(damping),
        float(friction), float(mu_a), float(polydispersity), float(diameter), float(young),
        float(poisson), float(density), float(gas_fraction), float(dilation), float(agitation),
        float(agitation_time), float(reduced_pressure), float(bridge_volume), drying_steps,
        float(drying_factor), consolidation_pressure, float(unloading_factor),
        float(contact_angle), int(dimension), float(normal_stiffness), str(gas_compression),
        float(rolling_length), bool(keep_menisci), bool(rolling_wet_only),
    )
    # fmt: on
    spec.check()
    options = common.RunOptions(
        platform, tol or Tolerances(), max_steps, check_every, progress, log or (lambda s: None)
    )
    runner = StageRunner(spec, recipe_stages(spec), options, checkpoint, recording, table)
    state = runner.resume() if resume else runner.initial_state()
    state, rep = runner.run(state)
    return _finish(state, rep, runner, spec, options, inertial_number)


def _dilate_and_agitate(
    state,
    platform,
    dt,
    dilation,
    agitation,
    agitation_time,
    pressure,
    seed,
    log,
    progress,
    current,
    checkpoint=None,
    extras=None,
    resume=False,
    block=500,
):
    """Stage 2-3 of recipe C (module doc): homothetic dilation, elastic frictionless
    agitation at fixed cell, in blocks of ``block`` steps with periodic checkpoints
    (``resume``: ``state`` is a checkpoint taken during the agitation, which continues).
    Returns the agitated state (velocities kept)."""
    a = 2.0 * float(state.radius.mean())
    sd = agitation * math.sqrt(pressure / float(state.materials.density[0]))
    steps = int(math.ceil(agitation_time * a / (math.sqrt(float(state.dimension)) * sd) / dt))
    if resume:
        sim = common.make_sim(state, platform, Loading.fixed(state.dimension), dt)
        checkpoint.restore(sim)
        current.sim = sim
        log(f"C:agitate: resumed after {sim.step_count - current.agitate_start} of {steps} steps")
        return _agitate(sim, steps, current, checkpoint, extras, progress, block)
    s = common.with_contact_model(state, 0.0, 0.0)
    f = 1.0 + dilation
    s.position = s.position * f
    s.cell = s.cell * f
    d = int(s.dimension)
    s.contacts = type(s.contacts)(
        np.zeros((0, 2), np.int64), np.zeros((0, d), np.int64), np.zeros((0, d))
    )  # every contact is open now
    for k in list(s.extras):
        if k.startswith("contacts/") or k == "cell/stress":
            s.extras.pop(k)
    rng = np.random.default_rng(seed + 7919)
    rho = float(s.materials.density[0])
    sd = agitation * math.sqrt(pressure / rho)  # per component (m/s)
    v = rng.normal(0.0, sd, size=(s.n, d))
    v -= np.average(v, axis=0, weights=s.mass)
    s.velocity = v
    s.angular_velocity = np.zeros((s.n, 3) if d == 3 else s.n)
    v0 = math.sqrt(float(d)) * sd
    a = 2.0 * float(s.radius.mean())
    steps = int(math.ceil(agitation_time * a / v0 / dt))
    sim = common.make_sim(s, platform, Loading.fixed(d), dt)
    current.sim = sim
    current.agitate_start = sim.step_count
    log(
        f"C:agitate: dilated by {dilation:g}, Φ={s.solid_fraction:.4f}, v_rms={v0:.3g} m/s, "
        f"{steps} steps of elastic frictionless agitation"
    )
    if checkpoint is not None:
        checkpoint(sim, extras, force=True)
    return _agitate(sim, steps, current, checkpoint, extras, progress, block)


def _agitate(sim, steps, current, checkpoint, extras, progress, block):
    """Run the agitation from current.agitate_start to ``steps`` steps, in blocks of
    ``block`` (a multiple of the engine chunk, so that the chunks are those of one
    sim.run(steps)), checkpointing between blocks."""
    bar = None
    if progress:
        from openmm_gran.reporters import progress_bar

        bar = progress_bar(steps, initial=sim.step_count - current.agitate_start, desc="C:agitate")
    try:
        while (done := sim.step_count - current.agitate_start) < steps:
            # blocks counted from the start of the agitation: the chunks of one run
            k = min(int(block) - done % int(block), steps - done)
            sim.run(k)
            if bar is not None:
                bar.update(k)
            if checkpoint is not None and sim.step_count - current.agitate_start < steps:
                checkpoint(sim, extras)
    finally:
        if bar is not None:
            bar.close()
    return sim.state()


# ------------------------------------------------------------------ CLI
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(  # HelpFormatter set by common.add_common_arguments
        prog="python -m protocols.assemble",
        description="Assemble an equilibrated isotropic packing of glass beads by recipe "
        "A, B, C, D or L (see the module documentation) and write it as an "
        "openmm-gran state (final friction 0.3).",
    )
    _add_sample_arguments(p)
    _add_contact_arguments(p)
    _add_recipe_arguments(p)
    _add_cohesion_arguments(p)
    p.add_argument(
        "--table",
        default=None,
        help="CSV of the compression (stage, step, time, pressure, phi, z, stress_error)",
    )
    common.add_plot_argument(p, "the compression (P, Φ, z against time)")
    common.add_common_arguments(p, 1e-3)
    return p


def _add_sample_arguments(p) -> None:
    """Recipe, size, pressure, dimension, output, seed, gas compression."""
    from openmm_gran.cli.arguments import integer

    p.add_argument(
        "--recipe",
        required=True,
        type=str.upper,
        choices=RECIPES,
        help="assembly recipe of the reference studies (required; see the "
        "module doc). L comes out at Φ ≈ 0.578 at 10 kPa on average, "
        "above the reference's 0.571 ± 0.005 (README, 'Loose state L')",
    )
    p.add_argument(
        "--grains", required=True, type=integer, metavar="N", help="number of grains (required)"
    )
    p.add_argument(
        "--pressure",
        type=float,
        default=None,
        help="target pressure (Pa; required in 3D; in 2D, N/m, default K_N/kappa)",
    )
    p.add_argument(
        "--dimension",
        type=int,
        choices=(2, 3),
        default=3,
        help="3: spheres (default); 2: polydisperse disks, radii uniform in "
        "[R_min, 13 R_min/7] (recipes A, C; the linear law of "
        "ContactModel.linear; module doc, 'Disks')",
    )
    p.add_argument(
        "--kappa",
        type=float,
        default=None,
        help="2D: stiffness number kappa = K_N/P that sets the pressure "
        "(required in 2D unless --pressure is given)",
    )
    p.add_argument(
        "--normal-stiffness",
        type=float,
        default=NORMAL_STIFFNESS_2D,
        help=f"2D: normal stiffness K_N of the linear law (N/m, default {NORMAL_STIFFNESS_2D:g})",
    )
    p.add_argument("--out", required=True, help="output state (HDF5)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the initial gas")
    p.add_argument(
        "--gas-compression",
        choices=GAS_COMPRESSIONS,
        default="isotropic",
        help="how the granular gas is compressed: isotropic (default), or "
        "oedometric, along z only to σzz = --pressure with the lateral "
        "lengths fixed, in every compression stage: the anisotropic 'o' "
        "states of [Roux-review] sect. 3.1 (A -> DHo, C -> DLo, D -> LLo; "
        "3D only)",
    )


def _add_contact_arguments(p) -> None:
    """Damping or restitution, polydispersity, diameter, frictions."""
    damp = p.add_mutually_exclusive_group()
    damp.add_argument(
        "--damping",
        type=float,
        default=common.DAMPING,
        help="normal viscous damping ratio ζ (fraction of critical, default 0.5)",
    )
    damp.add_argument(
        "--restitution",
        type=float,
        default=None,
        metavar="E",
        help="coefficient of restitution of binary collisions (0 < e <= 1), "
        "instead of --damping (converted to the damping ratio of the "
        "Hertz contact, openmm_gran.contact.damping; default: none)",
    )
    p.add_argument(
        "--polydispersity",
        type=float,
        default=None,
        dest="polydispersity_given",
        metavar="P",
        help="diameters uniform in [a(1-p), a(1+p)] (default 0: monodisperse "
        "spheres; 0.3 for disks: radii uniform in [R_min, 13 R_min/7])",
    )
    p.add_argument("--diameter", type=float, default=common.DIAMETER, help="mean diameter (m)")
    p.add_argument(
        "--friction",
        type=float,
        default=common.FRICTION,
        help="friction of the final state (default 0.3)",
    )
    p.add_argument(
        "--assembly-friction",
        type=float,
        default=None,
        help="friction while compressing (default by recipe: A 0, B 0.02, C 0, D 0.3)",
    )


def _add_recipe_arguments(p) -> None:
    """The gas, and the parameters of recipes C and L."""
    p.add_argument(
        "--gas-fraction",
        type=float,
        default=0.35,
        help="solid fraction of the initial gas (default 0.35)",
    )
    p.add_argument(
        "--dilation",
        type=float,
        default=0.01,
        help="recipe C: relative dilation of the frictionless packing",
    )
    p.add_argument(
        "--agitation",
        type=float,
        default=0.3,
        help="recipe C: r.m.s. velocity per component in units of sqrt(P/ρ)",
    )
    p.add_argument(
        "--agitation-time",
        type=float,
        default=5.0,
        help="recipe C: agitation duration in units of a/v_rms",
    )
    p.add_argument(
        "--reduced-pressure",
        type=float,
        default=REDUCED_PRESSURE,
        help="recipe L: reduced pressure P* = P_c a^2/F0 of the wet packing at "
        "the consolidation pressure P_c (default: the target pressure), "
        "which sets the capillary force F0 "
        f"(default {REDUCED_PRESSURE:g})",
    )
    p.add_argument(
        "--consolidation-pressure",
        type=float,
        default=None,
        metavar="PC",
        help="recipe L: pressure (Pa) at which the wet packing is consolidated "
        "and dried, before it is brought to --pressure dry: uncompressed "
        "in stages (--unloading-factor) if PC is larger, compressed if it "
        "is smaller (default: --pressure)",
    )
    p.add_argument(
        "--unloading-factor",
        type=float,
        default=UNLOADING_FACTOR,
        help="recipe L with --consolidation-pressure above --pressure: the dry "
        "packing is uncompressed from PC to --pressure in geometric stages "
        "of at most this pressure ratio, each equilibrated "
        f"(default {UNLOADING_FACTOR:g})",
    )
    p.add_argument(
        "--drying-steps",
        type=int,
        default=DRYING_STEPS,
        help="recipe L: the menisci are dried in this many stages, F0 halved and "
        "the packing re-equilibrated at each, before they are removed "
        f"(default {DRYING_STEPS})",
    )
    p.add_argument(
        "--drying-factor",
        type=float,
        default=DRYING_FACTOR,
        help="recipe L: F0 is divided by this factor at each drying stage "
        f"(default {DRYING_FACTOR:g})",
    )
    p.add_argument(
        "--bridge-volume",
        type=float,
        default=BRIDGE_VOLUME,
        help=f"recipe L: liquid volume per bridge in units of a^3 (default {BRIDGE_VOLUME:g})",
    )


def _add_cohesion_arguments(p) -> None:
    """The wet state of recipe L kept, and the rolling resistance of any recipe."""
    p.add_argument(
        "--keep-menisci",
        action="store_true",
        help="recipe L: stop after the wet consolidation at --pressure (stage 1, "
        "equilibrated to the final criteria) and keep the capillary bridges: a "
        "cohesive state at the reduced pressure --reduced-pressure",
    )
    p.add_argument(
        "--rolling-length",
        type=float,
        default=0.0,
        metavar="P_OVER_A",
        help="rolling resistance (sub-model sds) in every stage, the moment capped at "
        "p F_crit with p = P_OVER_A x the mean diameter (the references' p/a; "
        "default 0: none; module doc, 'Rolling resistance')",
    )
    p.add_argument(
        "--rolling-wet-only",
        action="store_true",
        help="recipe L with --rolling-length: the rolling resistance in the wet stages "
        "only (consolidation and drying), removed with the menisci",
    )


TABLE_COLUMNS = ["stage", "step", "time", "pressure", "phi", "z", "stress_error"]


def _pressure_and_polydispersity(args) -> None:
    """args.pressure (2D: from --kappa) and args.polydispersity, by dimension, or a
    ProtocolError naming the missing or conflicting option."""
    if args.dimension == 2:
        if args.pressure is None:
            if args.kappa is None:
                raise ProtocolError(
                    "2D: give --kappa (kappa = K_N/P sets the pressure) or --pressure (N/m)"
                )
            common.positive("--kappa", args.kappa)
            args.pressure = args.normal_stiffness / args.kappa
        elif args.kappa is not None:
            raise ProtocolError("2D: give --kappa or --pressure, not both")
        args.polydispersity = (
            POLYDISPERSITY_2D if args.polydispersity_given is None else args.polydispersity_given
        )
    else:
        if args.pressure is None:
            raise ProtocolError("--pressure is required (3D)")
        if args.kappa is not None:
            raise ProtocolError("--kappa is for 2D packings (--dimension 2); in 3D give --pressure")
        args.polydispersity = (
            0.0 if args.polydispersity_given is None else args.polydispersity_given
        )


def _checkpoint_params(args, tol) -> dict:
    """The parameters the checkpoint records (a resume must give the same)."""
    params = {
        k: getattr(args, k)
        for k in (
            "recipe",
            "grains",
            "pressure",
            "seed",
            "inertial_number",
            "damping",
            "polydispersity",
            "diameter",
            "friction",
            "assembly_friction",
            "gas_fraction",
            "dilation",
            "agitation",
            "agitation_time",
            "reduced_pressure",
            "bridge_volume",
            "drying_steps",
            "drying_factor",
            "consolidation_pressure",
            "unloading_factor",
            "dimension",
            "normal_stiffness",
        )
    }
    if args.gas_compression != "isotropic":  # absent: isotropic (older checkpoints)
        params["gas_compression"] = args.gas_compression
    if args.rolling_length:  # absent: none (older checkpoints)
        params["rolling_length"] = args.rolling_length
    if args.keep_menisci:
        params["keep_menisci"] = True
    if args.rolling_wet_only:  # absent: in every stage (older checkpoints)
        params["rolling_wet_only"] = True
    recipe = str(args.recipe).upper()
    mu_a = ASSEMBLY_FRICTION.get(recipe, 0.0)
    mu_a = mu_a if args.assembly_friction is None else args.assembly_friction
    # absent: one servo per axis (older checkpoints, refused: compress_loading)
    if homothetic_compression(recipe, mu_a, args.friction, args.dimension, args.gas_compression):
        params["compress_servo"] = "homothetic"
    params.update(
        stress_tol=tol.stress, force_tol=tol.force, kinetic_tol=tol.kinetic, table=bool(args.table)
    )
    return params


def _assemble_of_args(args, tol, ck, table):
    """assemble() with the arguments of the command line, recording to --rrd: (state, measures)."""
    rec = common.Recording(args.rrd, overwrite=args.overwrite)
    try:
        state, m = assemble(
            args.recipe,
            args.grains,
            args.pressure,
            seed=args.seed,
            platform=args.platform,
            inertial_number=args.inertial_number,
            damping=args.damping,
            friction=args.friction,
            assembly_friction=args.assembly_friction,
            polydispersity=args.polydispersity,
            diameter=args.diameter,
            gas_fraction=args.gas_fraction,
            dilation=args.dilation,
            agitation=args.agitation,
            agitation_time=args.agitation_time,
            reduced_pressure=args.reduced_pressure,
            bridge_volume=args.bridge_volume,
            drying_steps=args.drying_steps,
            drying_factor=args.drying_factor,
            consolidation_pressure=args.consolidation_pressure,
            unloading_factor=args.unloading_factor,
            dimension=args.dimension,
            normal_stiffness=args.normal_stiffness,
            tol=tol,
            gas_compression=args.gas_compression,
            rolling_length=args.rolling_length,
            keep_menisci=args.keep_menisci,
            rolling_wet_only=args.rolling_wet_only,
            max_steps=args.max_steps,
            progress=not args.quiet,
            checkpoint=ck,
            resume=args.resume,
            recording=rec,
            table=table,
            log=lambda s: print(s, file=sys.stderr),
        )
    finally:
        rec.close()
    return state, m


def _main(args) -> int:
    if args.restitution is not None:
        from openmm_gran.contact.damping import damping_ratio_from_restitution

        try:
            args.damping = damping_ratio_from_restitution(
                args.restitution, "linear" if args.dimension == 2 else "hertz"
            )
        except ValueError as exc:
            raise ProtocolError(f"--restitution: {exc}") from None
    _pressure_and_polydispersity(args)
    check_rolling_wet_only(
        args.recipe, args.rolling_length, args.rolling_wet_only, args.keep_menisci
    )
    tol = common.tolerances(args)
    params = _checkpoint_params(args, tol)
    ck = common.Checkpoint(
        args.out, args.checkpoint_every, enabled=args.checkpoint_every > 0, params=params
    )
    args.resume = common.check_outputs(
        [args.out, args.table, args.rrd, args.plot], args.overwrite, args.resume, ck
    )
    table = [] if (args.table or args.plot) else None
    state, m = _assemble_of_args(args, tol, ck, table)
    save_state(state, args.out, overwrite=args.overwrite)
    if table is not None and args.table:
        common.write_csv(args.table, TABLE_COLUMNS, table, args.overwrite)
    if table is not None:
        common.write_plot(
            args.plot,
            TABLE_COLUMNS,
            table,
            args.overwrite,
            title=f"assembly, recipe {args.recipe}, N = {args.grains}, "
            f"P = {args.pressure:g} {common.stress_unit(args.dimension)}",
            dimension=args.dimension,
        )
    ck.remove()
    print(
        f"recipe {args.recipe}: N={args.grains}  "
        + common.format_measures(m, int(getattr(state, "dimension", 3)))
    )
    if not m["equilibrated"]:
        print(
            f"python -m protocols.assemble: warning: equilibrium criteria not met within "
            f"--max-steps {args.max_steps}; {args.out} written with attribute "
            f"equilibrated = 0",
            file=sys.stderr,
        )
        return common.EXIT_NOT_EQUILIBRATED
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return common.run_cli("python -m protocols.assemble", _main, args)


if __name__ == "__main__":
    sys.exit(main())
