"""Assembling isotropic states A, B, C, D and L of the reference studies ([Roux-lectures-2]
"Sample assembling procedures", [Roux-review] section 3.1).

    python -m protocols.assemble --recipe A|B|C|D|L --grains N --pressure PA --out OUT.h5
        [--seed S] [--platform NAME] [--inertial-number I] [--damping Z]
        [--polydispersity P] [--table OUT.csv] [--rrd OUT.rrd] [--overwrite] [--resume]

Every recipe starts from a granular gas (random non-overlapping positions, Φ = 0.35 by
default, grains at rest) compressed isotropically to the target pressure P by the stress
servo of the engine, the strain rate bounded by the inertial number I (default 1e-3, Eq. 4
of [Roux-review]), then equilibrated with the engine's criteria (relative stress error, net force on
every grain / <F_N>, kinetic / elastic energy). The final state always has μ = 0.3.

* A -- μ = 0 while compressing (perfect lubrication), friction switched on (μ = 0.3) in the
  equilibrated frictionless packing, which is then re-equilibrated (nothing moves: the
  tangential forces start at zero). Dense (random close packing), well coordinated.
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
     :mod:`openmm_gran.models.cohesion`, contact angle 0, bridge volume ``bridge_volume``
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
  The reference's Φ is not reached. No rolling resistance either: the model has none yet
  ([Roux-lectures-1] notes the influence of a small one on cohesive packings), but with the
  rotations blocked in the wet stages (its infinite limit, `bench/l_dry_floor.py`) the
  packing is Φ ≈ 0.53 after drying and still collapses to ≈ 0.577 in the final dry
  equilibrium, so a rolling resistance of the wet stages would not lower it either.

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
and the engine its order of sums, bit for bit on Numba with one thread); it refuses a checkpoint made with other parameters. An existing
OUT.h5 is never replaced without --overwrite.
"""
from __future__ import annotations

import argparse
import math
import sys

import numpy as np

from openmm_gran.cell import Loading
from openmm_gran.io import save_state
from openmm_gran.packing import granular_gas, granular_gas_2d
from openmm_gran.state import ContactModel, Materials

from . import common
from .common import Interrupted, ProtocolError, Tolerances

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
#: recipe L: the liquid (water) and the bridges (contact angle 0, volume in units of a^3)
CONTACT_ANGLE = 0.0
BRIDGE_VOLUME = 1e-3
REDUCED_PRESSURE = 1.0
DRYING_STEPS = 6
DRYING_FACTOR = 2.0
#: recipe L with P_c > P: largest pressure ratio of one unloading stage
UNLOADING_FACTOR = 2.0


def assemble(recipe: str, grains: int, pressure: float = 1e4, *, seed: int = 0,
             platform: str = "auto", inertial_number: float = 1e-3,
             damping: float = common.DAMPING, friction: float = common.FRICTION,
             assembly_friction: float | None = None, polydispersity: float = 0.0,
             diameter: float = common.DIAMETER, young: float = common.YOUNG,
             poisson: float = common.POISSON, density: float = common.DENSITY,
             gas_fraction: float = 0.35, dilation: float = 0.01, agitation: float = 0.3,
             agitation_time: float = 5.0, reduced_pressure: float = REDUCED_PRESSURE,
             bridge_volume: float = BRIDGE_VOLUME, drying_steps: int = DRYING_STEPS,
             drying_factor: float = DRYING_FACTOR,
             consolidation_pressure: float | None = None,
             unloading_factor: float = UNLOADING_FACTOR,
             contact_angle: float = CONTACT_ANGLE, dimension: int = 3,
             normal_stiffness: float = NORMAL_STIFFNESS_2D, tol: Tolerances | None = None,
             max_steps: int = 50_000_000, check_every: int = 500, progress: bool = False,
             checkpoint: common.Checkpoint | None = None, resume: bool = False,
             recording: common.Recording | None = None, table: list | None = None,
             log=None):
    """Assemble an equilibrated isotropic state by recipe A, B, C or D (module doc).

    ``dimension`` 2: disks (module doc, "Disks"), recipes A and C only; ``pressure`` is then
    a force per unit length (N/m), and the law is `ContactModel.linear(normal_stiffness)`
    (``young``, ``poisson`` unused; ``density`` is the areal density, kg/m^2).

    Returns (state, measures dict). ``table`` (a list) receives one row per check of the
    compression stages: [stage index, step, time, pressure, phi, z, stress error].
    ``log`` (callable(str)) receives progress messages.
    """
    recipe = str(recipe).upper()
    if recipe not in RECIPES:
        raise ProtocolError(f"--recipe must be one of {', '.join(RECIPES)}, got {recipe!r}")
    dimension = int(dimension)
    if dimension not in (2, 3):
        raise ProtocolError(f"--dimension must be 2 or 3, got {dimension}")
    if dimension == 2 and recipe not in RECIPES_2D:
        raise ProtocolError(f"--recipe {recipe} is not available in 2D (disks): "
                            f"{', '.join(RECIPES_2D)}")
    if dimension == 2:
        common.positive("--normal-stiffness", normal_stiffness)
    if int(grains) < 2:
        raise ProtocolError(f"--grains must be >= 2, got {grains}")
    for name, v in (("--pressure", pressure), ("--inertial-number", inertial_number),
                    ("--diameter", diameter), ("dilation", dilation),
                    ("agitation", agitation), ("agitation_time", agitation_time)):
        common.positive(name, v)
    common.positive("--damping", damping, allow_zero=True)
    common.positive("friction", friction, allow_zero=True)
    tol = tol or Tolerances()
    log = log or (lambda s: None)
    mu_a = ASSEMBLY_FRICTION[recipe] if assembly_friction is None else float(assembly_friction)
    params = dict(recipe=recipe, grains=int(grains), target_pressure=float(pressure),
                  seed=int(seed), inertial_number=float(inertial_number),
                  damping_ratio=float(damping), friction=float(friction),
                  assembly_friction=mu_a, polydispersity=float(polydispersity),
                  diameter=float(diameter), young_modulus=float(young),
                  poisson_ratio=float(poisson), density=float(density),
                  gas_fraction=float(gas_fraction), stress_tol=tol.stress,
                  force_tol=tol.force, kinetic_tol=tol.kinetic)
    if recipe == "C":
        params.update(dilation=float(dilation), agitation=float(agitation),
                      agitation_time=float(agitation_time))
    stages = ["compress"] + (["agitate", "recompress"] if recipe == "C" else []) + ["final"]
    if dimension == 2:
        params.update(dimension=2, normal_stiffness=float(normal_stiffness),
                      kappa=float(normal_stiffness) / float(pressure))
        for k in ("young_modulus", "poisson_ratio"):
            params.pop(k)
    loading = Loading.isotropic(float(pressure), float(inertial_number), dimension=dimension)
    wet = {}
    if recipe == "L":
        for name, v in (("--reduced-pressure", reduced_pressure),
                        ("--bridge-volume", bridge_volume)):
            common.positive(name, v)
        if int(drying_steps) != drying_steps or drying_steps < 0:
            raise ProtocolError(f"--drying-steps must be an integer >= 0, got {drying_steps}")
        # the wet packing is consolidated at P_c (default: the target pressure), where the
        # capillary force F0 = pi a gamma cos(theta) gives it the reduced pressure
        # P* = P_c a^2/F0
        p_c = float(pressure if consolidation_pressure is None else consolidation_pressure)
        common.positive("--consolidation-pressure", p_c)
        f0 = p_c * float(diameter) ** 2 / float(reduced_pressure)
        gamma = f0 / (math.pi * float(diameter) * math.cos(contact_angle))
        wet = dict(cohesion="capillary", surface_tension=gamma,
                   contact_angle=float(contact_angle),
                   bridge_volume=float(bridge_volume) * float(diameter) ** 3)
        params.update(reduced_pressure=float(reduced_pressure), capillary_force=f0,
                      consolidation_pressure=p_c,
                      bridge_volume=wet["bridge_volume"], surface_tension=gamma,
                      contact_angle=float(contact_angle))
        if not drying_factor > 1:
            raise ProtocolError(f"--drying-factor must be > 1, got {drying_factor}")
        params.update(drying_steps=int(drying_steps), drying_factor=float(drying_factor))
        stages = ["consolidate"] + [f"dry{k}" for k in range(1, int(drying_steps) + 1)]
        if p_c > float(pressure):
            # dried at P_c, then uncompressed quasi-statically to P: the menisci are
            # removed and the dry packing equilibrated at P_c ("removal"), then the pressure
            # is lowered geometrically, by at most ``unloading_factor`` per stage
            if not unloading_factor > 1:
                raise ProtocolError(f"--unloading-factor must be > 1, got {unloading_factor}")
            n_unload = max(1, math.ceil(math.log(p_c / float(pressure))
                                        / math.log(float(unloading_factor)) - 1e-9))
            unload_p = [p_c * (float(pressure) / p_c) ** (m / n_unload)
                        for m in range(1, n_unload)]
            stages += ["removal"] + [f"unload{m}" for m in range(1, n_unload)]
            params.update(final_stage="unloading", unloading_factor=float(unloading_factor),
                          unloading_pressures=unload_p + [float(pressure)])
        else:
            params.update(final_stage="drying" if p_c == float(pressure)
                          else "dry compression")
        stages += ["final"]

    wet_loading = loading if recipe != "L" else Loading.isotropic(p_c, float(inertial_number))

    # ---------------------------------------------------------------- start / resume
    if resume:
        if checkpoint is None:
            raise ProtocolError("--resume needs a checkpoint")
        state = checkpoint.load()
        stage = str(state.extras.get("checkpoint_stage", ""))
        if stage not in stages:
            raise ProtocolError(f"{checkpoint.path}: checkpoint stage {stage!r} is not one "
                                f"of recipe {recipe}'s stages {stages}")
        old = state.extras.get("checkpoint_recipe")
        if old is not None and str(old) != recipe:
            raise ProtocolError(f"{checkpoint.path}: checkpoint of recipe {old}, not {recipe}")
        dt = float(state.extras.get("checkpoint_dt", 0.0)) or None
        agitated = int(state.step) - int(state.extras.get("checkpoint_agitate_start",
                                                          state.step))
        if table is not None:
            t = np.asarray(state.extras.get("assemble/table", np.zeros((0, 7))), float)
            table[:] = [list(r) for r in t.reshape(-1, 7)]
        resume_anchor = int(state.extras.get("checkpoint_anchor", -1))
        for k in ("checkpoint_stage", "checkpoint_recipe", "checkpoint_dt",
                  "checkpoint_agitate_start", "checkpoint_anchor", "assemble/table"):
            state.extras.pop(k, None)
        log(f"resuming recipe {recipe} at stage {stage!r} (step {state.step})")
    else:
        if dimension == 2:
            state = granular_gas_2d(int(grains),
                                    ContactModel.linear(float(normal_stiffness), mu_a,
                                                        damping_ratio=float(damping)),
                                    float(gas_fraction), float(diameter),
                                    float(polydispersity), int(seed),
                                    materials=Materials.disks(float(density)))
        else:
            state = granular_gas(int(grains), float(gas_fraction), float(diameter),
                                 float(polydispersity), int(seed),
                                 materials=common.glass(young, poisson, density),
                                 contact_model=ContactModel(mu_a, float(damping), "mindlin",
                                                            **wet))
        stage = stages[0]
        dt = None
        agitated = 0
        resume_anchor = -1
        if recipe == "L" and p_c < float(pressure):
            # one time step for every stage, that of the larger (final) pressure
            from openmm_gran.engine import default_dt
            dt = default_dt(state, loading)

    current = {"sim": None, "stage": stage, "dt": dt,
               "agitate_start": (state.step - agitated) if resume else 0}

    def ckpt_extras():
        sim = current["sim"]
        ex = {"checkpoint_stage": current["stage"], "checkpoint_recipe": recipe,
              "checkpoint_dt": float(current["dt"] or 0.0),
              "checkpoint_agitate_start": int(current["agitate_start"]),
              # the step the equilibrium tests of the stage count from (common.equilibrate)
              "checkpoint_anchor": int(getattr(sim, "equilibrate_anchor", -1)
                                       if sim is not None else -1)}
        if table is not None:
            ex["assemble/table"] = np.asarray(table, float).reshape(-1, 7)
        return ex

    def resumed(sim, name):
        # the Simulation of the stage the checkpoint was taken in continues bit for bit
        if resume and name == stage and checkpoint is not None:
            checkpoint.restore(sim)

    def periodic(sim):
        if checkpoint is not None:
            checkpoint(sim, ckpt_extras)

    def on_check(sim):
        if table is not None:
            phi = sim.state_solid_fraction()
            c = sim.contacts()
            table.append([stages.index(current["stage"]), sim.step_count, sim.time,
                          sim.pressure(), phi, 2.0 * len(c) / len(sim.static.radius),
                          common.stress_error(sim)])
        if recording is not None:
            recording.frame(sim, pressure=sim.pressure())

    def run_stage(sim, name):
        # the wet stages of L (consolidation, drying) need a quasi-static path, not the full
        # equilibrium of the final state (frictional cohesive packings creep for millions
        # of steps before they meet it)
        t = Tolerances.fast() if (name == "consolidate" or name.startswith("dry")
                                  or name == "removal" or name.startswith("unload")) else tol
        # the stage a checkpoint was taken in keeps the cadence of its equilibrium tests
        anchor = resume_anchor if (resume and name == stage and resume_anchor >= 0) else None
        rep, steps = common.equilibrate(sim, t, max_steps, check_every, progress,
                                        desc=f"{recipe}:{name}", checkpoint=periodic,
                                        on_check=on_check, anchor=anchor)
        log(f"{recipe}:{name}: {'equilibrium' if rep.ok else 'NOT equilibrated'} after "
            f"{steps} steps (stress err {rep.stress_error:.2g}, force ratio "
            f"{rep.max_force_ratio:.2g}, kinetic ratio {rep.kinetic_ratio:.2g})")
        return rep

    rep = None
    try:
        for name in stages[stages.index(stage):]:
            current["stage"] = name
            current["sim"] = None   # until the stage has its own (no checkpoint of another's)
            if name in ("compress", "consolidate"):   # consolidate: recipe L, wet, at P_c
                sim = common.make_sim(common.with_contact_model(state, mu_a, damping, **wet),
                                      platform, wet_loading, dt)
                dt = current["dt"] = sim.dt
                current["sim"] = sim
                resumed(sim, name)
                if checkpoint is not None and not resume:
                    checkpoint(sim, ckpt_extras, force=True)
                rep = run_stage(sim, name)
                state = sim.state()
                if name == "consolidate":
                    log(f"L:consolidate: P* = {reduced_pressure:g} (F0 = {f0:.4g} N), "
                        f"Φ = {state.solid_fraction:.4f}")
            elif name.startswith("dry"):   # recipe L: the menisci shrink, F0 halved
                k = int(name[3:])
                wet_k = dict(wet, surface_tension=wet["surface_tension"]
                             / float(drying_factor) ** k)
                sim = common.make_sim(common.with_contact_model(state, friction, damping,
                                                                **wet_k),
                                      platform, wet_loading, dt)
                current["sim"] = sim
                resumed(sim, name)
                rep = run_stage(sim, name)
                state = sim.state()
                log(f"L:{name}: P* = {reduced_pressure * float(drying_factor) ** k:g}, "
                    f"Φ = {state.solid_fraction:.4f}")
            elif name == "removal" or name.startswith("unload"):
                # recipe L, P_c > P: menisci removed at P_c, then uncompressed in stages
                p_k = p_c if name == "removal" else float(unload_p[int(name[6:]) - 1])
                if name == "removal":
                    state = common.with_contact_model(state, friction, damping,
                                                      cohesion="none")
                    for k in ("contacts/bridge_pairs", "contacts/bridge_image",
                              "contacts/normal_force"):
                        state.extras.pop(k, None)
                sim = common.make_sim(common.with_contact_model(state, friction, damping),
                                      platform, Loading.isotropic(p_k, float(inertial_number)),
                                      dt)
                current["sim"] = sim
                resumed(sim, name)
                rep = run_stage(sim, name)
                state = sim.state()
                log(f"L:{name}: dry, P = {p_k:.4g} Pa, Φ = {state.solid_fraction:.4f}")
            elif name == "agitate":
                state = _dilate_and_agitate(state, platform, dt, float(dilation),
                                            float(agitation), float(agitation_time),
                                            float(pressure), int(seed), log, progress,
                                            current, checkpoint, ckpt_extras,
                                            resume and stage == "agitate", check_every)
                current["stage"] = "recompress"
                if checkpoint is not None:
                    checkpoint.save(state.copy(), ckpt_extras)
            elif name == "recompress":
                sim = common.make_sim(common.with_contact_model(state, friction, damping),
                                      platform, loading, dt)
                current["sim"] = sim
                resumed(sim, name)
                rep = run_stage(sim, name)
                state = sim.state()
            elif name == "final":
                if recipe == "L":   # the menisci are removed
                    state = common.with_contact_model(state, friction, damping,
                                                      cohesion="none")
                    for k in ("contacts/bridge_pairs", "contacts/bridge_image",
                              "contacts/normal_force"):
                        state.extras.pop(k, None)   # forces re-made without the bridges
                sim = common.make_sim(common.with_contact_model(state, friction, damping),
                                      platform, loading, dt)
                dt = current["dt"] = sim.dt
                current["sim"] = sim
                resumed(sim, name)
                if checkpoint is not None and not (resume and stage == "final"):
                    checkpoint(sim, ckpt_extras, force=True)
                rep = run_stage(sim, name)
                state = sim.state()
    except KeyboardInterrupt:
        sim = current["sim"]
        if checkpoint is not None and checkpoint.enabled and sim is not None:
            checkpoint(sim, ckpt_extras, force=True)
            raise Interrupted(f"checkpoint {checkpoint.path} written at stage "
                              f"{current['stage']!r}; continue with --resume") from None
        raise

    for k in ("checkpoint_stage", "checkpoint_recipe", "checkpoint_dt",
              "checkpoint_agitate_start", "assemble/table"):
        state.extras.pop(k, None)
    params["dt"] = float(dt)
    m = common.annotate(state, params, inertial_number=float(inertial_number))
    state.extras["equilibrated"] = int(bool(rep.ok))
    m["equilibrated"] = bool(rep.ok)
    m["steps"] = int(state.step)
    return state, m


def _dilate_and_agitate(state, platform, dt, dilation, agitation, agitation_time, pressure,
                        seed, log, progress, current, checkpoint=None, extras=None,
                        resume=False, block=500):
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
        current["sim"] = sim
        log(f"C:agitate: resumed after {sim.step_count - current['agitate_start']} of "
            f"{steps} steps")
        return _agitate(sim, steps, current, checkpoint, extras, progress, block)
    s = common.with_contact_model(state, 0.0, 0.0)
    f = 1.0 + dilation
    s.position = s.position * f
    s.cell = s.cell * f
    d = int(s.dimension)
    s.contacts = type(s.contacts)(np.zeros((0, 2), np.int64), np.zeros((0, d), np.int64),
                                  np.zeros((0, d)))          # every contact is open now
    for k in list(s.extras):
        if k.startswith("contacts/") or k == "cell/stress":
            s.extras.pop(k)
    rng = np.random.default_rng(seed + 7919)
    rho = float(s.materials.density[0])
    sd = agitation * math.sqrt(pressure / rho)        # per component (m/s)
    v = rng.normal(0.0, sd, size=(s.n, d))
    v -= np.average(v, axis=0, weights=s.mass)
    s.velocity = v
    s.angular_velocity = np.zeros((s.n, 3) if d == 3 else s.n)
    v0 = math.sqrt(float(d)) * sd
    a = 2.0 * float(s.radius.mean())
    steps = int(math.ceil(agitation_time * a / v0 / dt))
    sim = common.make_sim(s, platform, Loading.fixed(d), dt)
    current["sim"] = sim
    current["agitate_start"] = sim.step_count
    log(f"C:agitate: dilated by {dilation:g}, Φ={s.solid_fraction:.4f}, v_rms={v0:.3g} m/s, "
        f"{steps} steps of elastic frictionless agitation")
    if checkpoint is not None:
        checkpoint(sim, extras, force=True)
    return _agitate(sim, steps, current, checkpoint, extras, progress, block)


def _agitate(sim, steps, current, checkpoint, extras, progress, block):
    """Run the agitation from current["agitated"] to ``steps`` steps, in blocks of
    ``block`` (a multiple of the engine chunk, so that the chunks are those of one
    sim.run(steps)), checkpointing between blocks."""
    bar = None
    if progress:
        from openmm_gran.reporters import progress_bar
        bar = progress_bar(steps, initial=sim.step_count - current["agitate_start"],
                           desc="C:agitate")
    try:
        while (done := sim.step_count - current["agitate_start"]) < steps:
            # blocks counted from the start of the agitation: the chunks of one run
            k = min(int(block) - done % int(block), steps - done)
            sim.run(k)
            if bar is not None:
                bar.update(k)
            if checkpoint is not None and sim.step_count - current["agitate_start"] < steps:
                checkpoint(sim, extras)
    finally:
        if bar is not None:
            bar.close()
    return sim.state()


# ------------------------------------------------------------------ CLI
def build_parser() -> argparse.ArgumentParser:
    from openmm_gran.clihelp import integer
    p = argparse.ArgumentParser(  # HelpFormatter set by common.add_common_arguments
        prog="python -m protocols.assemble",
        description="Assemble an equilibrated isotropic packing of glass beads by recipe "
                    "A, B, C, D or L (see the module documentation) and write it as an "
                    "openmm-gran state (final friction 0.3).")
    p.add_argument("--recipe", required=True, type=str.upper, choices=RECIPES,
                   help="assembly recipe of the reference studies (required; see the "
                        "module doc). L comes out at Φ ≈ 0.578 at 10 kPa on average, "
                        "above the reference's 0.571 ± 0.005 (README, 'Loose state L')")
    p.add_argument("--grains", required=True, type=integer, metavar="N",
                   help="number of grains (required)")
    p.add_argument("--pressure", type=float, default=None,
                   help="target pressure (Pa; required in 3D; in 2D, N/m, default K_N/kappa)")
    p.add_argument("--dimension", type=int, choices=(2, 3), default=3,
                   help="3: spheres (default); 2: polydisperse disks, radii uniform in "
                        "[R_min, 13 R_min/7] (recipes A, C; the linear law of "
                        "ContactModel.linear; module doc, 'Disks')")
    p.add_argument("--kappa", type=float, default=None,
                   help="2D: stiffness number kappa = K_N/P that sets the pressure "
                        "(required in 2D unless --pressure is given)")
    p.add_argument("--normal-stiffness", type=float, default=NORMAL_STIFFNESS_2D,
                   help=f"2D: normal stiffness K_N of the linear law (N/m, default "
                        f"{NORMAL_STIFFNESS_2D:g})")
    p.add_argument("--out", required=True, help="output state (HDF5)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the initial gas")
    damp = p.add_mutually_exclusive_group()
    damp.add_argument("--damping", type=float, default=common.DAMPING,
                      help="normal viscous damping ratio ζ (fraction of critical, default 0.5)")
    damp.add_argument("--restitution", type=float, default=None, metavar="E",
                      help="coefficient of restitution of binary collisions (0 < e <= 1), "
                           "instead of --damping (converted to the damping ratio of the "
                           "Hertz contact, openmm_gran.models.damping; default: none)")
    p.add_argument("--polydispersity", type=float, default=None, dest="polydispersity_given",
                   metavar="P",
                   help="diameters uniform in [a(1-p), a(1+p)] (default 0: monodisperse "
                        "spheres; 0.3 for disks: radii uniform in [R_min, 13 R_min/7])")
    p.add_argument("--diameter", type=float, default=common.DIAMETER, help="mean diameter (m)")
    p.add_argument("--friction", type=float, default=common.FRICTION,
                   help="friction of the final state (default 0.3)")
    p.add_argument("--assembly-friction", type=float, default=None,
                   help="friction while compressing (default by recipe: A 0, B 0.02, C 0, "
                        "D 0.3)")
    p.add_argument("--gas-fraction", type=float, default=0.35,
                   help="solid fraction of the initial gas (default 0.35)")
    p.add_argument("--dilation", type=float, default=0.01,
                   help="recipe C: relative dilation of the frictionless packing")
    p.add_argument("--agitation", type=float, default=0.3,
                   help="recipe C: r.m.s. velocity per component in units of sqrt(P/ρ)")
    p.add_argument("--agitation-time", type=float, default=5.0,
                   help="recipe C: agitation duration in units of a/v_rms")
    p.add_argument("--reduced-pressure", type=float, default=REDUCED_PRESSURE,
                   help="recipe L: reduced pressure P* = P_c a^2/F0 of the wet packing at "
                        "the consolidation pressure P_c (default: the target pressure), "
                        "which sets the capillary force F0 "
                        f"(default {REDUCED_PRESSURE:g})")
    p.add_argument("--consolidation-pressure", type=float, default=None, metavar="PC",
                   help="recipe L: pressure (Pa) at which the wet packing is consolidated "
                        "and dried, before it is brought to --pressure dry: uncompressed "
                        "in stages (--unloading-factor) if PC is larger, compressed if it "
                        "is smaller (default: --pressure)")
    p.add_argument("--unloading-factor", type=float, default=UNLOADING_FACTOR,
                   help="recipe L with --consolidation-pressure above --pressure: the dry "
                        "packing is uncompressed from PC to --pressure in geometric stages "
                        "of at most this pressure ratio, each equilibrated "
                        f"(default {UNLOADING_FACTOR:g})")
    p.add_argument("--drying-steps", type=int, default=DRYING_STEPS,
                   help="recipe L: the menisci are dried in this many stages, F0 halved and "
                        "the packing re-equilibrated at each, before they are removed "
                        f"(default {DRYING_STEPS})")
    p.add_argument("--drying-factor", type=float, default=DRYING_FACTOR,
                   help="recipe L: F0 is divided by this factor at each drying stage "
                        f"(default {DRYING_FACTOR:g})")
    p.add_argument("--bridge-volume", type=float, default=BRIDGE_VOLUME,
                   help="recipe L: liquid volume per bridge in units of a^3 "
                        f"(default {BRIDGE_VOLUME:g})")
    p.add_argument("--table", default=None,
                   help="CSV of the compression (stage, step, time, pressure, phi, z, "
                        "stress_error)")
    common.add_plot_argument(p, "the compression (P, Φ, z against time)")
    common.add_common_arguments(p, 1e-3)
    return p


TABLE_COLUMNS = ["stage", "step", "time", "pressure", "phi", "z", "stress_error"]


def _main(args) -> int:
    if args.restitution is not None:
        from openmm_gran.models.damping import damping_ratio_from_restitution
        try:
            args.damping = damping_ratio_from_restitution(
                args.restitution, "linear" if args.dimension == 2 else "hertz")
        except ValueError as exc:
            raise ProtocolError(f"--restitution: {exc}") from None
    if args.dimension == 2:
        if args.pressure is None:
            if args.kappa is None:
                raise ProtocolError("2D: give --kappa (kappa = K_N/P sets the pressure) or "
                                    "--pressure (N/m)")
            common.positive("--kappa", args.kappa)
            args.pressure = args.normal_stiffness / args.kappa
        elif args.kappa is not None:
            raise ProtocolError("2D: give --kappa or --pressure, not both")
        args.polydispersity = POLYDISPERSITY_2D if args.polydispersity_given is None \
            else args.polydispersity_given
    else:
        if args.pressure is None:
            raise ProtocolError("--pressure is required (3D)")
        if args.kappa is not None:
            raise ProtocolError("--kappa is for 2D packings (--dimension 2); in 3D give "
                                "--pressure")
        args.polydispersity = 0.0 if args.polydispersity_given is None \
            else args.polydispersity_given
    tol = common.tolerances(args)
    params = {k: getattr(args, k) for k in (
        "recipe", "grains", "pressure", "seed", "inertial_number", "damping",
        "polydispersity", "diameter", "friction", "assembly_friction", "gas_fraction",
        "dilation", "agitation", "agitation_time", "reduced_pressure",
        "bridge_volume", "drying_steps", "drying_factor", "consolidation_pressure",
        "unloading_factor",
        "dimension", "normal_stiffness")}
    params.update(stress_tol=tol.stress, force_tol=tol.force, kinetic_tol=tol.kinetic,
                  table=bool(args.table))
    ck = common.Checkpoint(args.out, args.checkpoint_every, enabled=args.checkpoint_every > 0,
                           params=params)
    args.resume = common.check_outputs([args.out, args.table, args.rrd, args.plot], args.overwrite,
                                       args.resume, ck)
    rec = common.Recording(args.rrd, overwrite=args.overwrite)
    table = [] if (args.table or args.plot) else None
    try:
        state, m = assemble(
            args.recipe, args.grains, args.pressure, seed=args.seed, platform=args.platform,
            inertial_number=args.inertial_number, damping=args.damping,
            friction=args.friction, assembly_friction=args.assembly_friction,
            polydispersity=args.polydispersity, diameter=args.diameter,
            gas_fraction=args.gas_fraction, dilation=args.dilation,
            agitation=args.agitation, agitation_time=args.agitation_time,
            reduced_pressure=args.reduced_pressure, bridge_volume=args.bridge_volume,
            drying_steps=args.drying_steps, drying_factor=args.drying_factor,
            consolidation_pressure=args.consolidation_pressure,
            unloading_factor=args.unloading_factor, dimension=args.dimension,
            normal_stiffness=args.normal_stiffness, tol=tol,
            max_steps=args.max_steps, progress=not args.quiet, checkpoint=ck,
            resume=args.resume, recording=rec, table=table,
            log=lambda s: print(s, file=sys.stderr))
    finally:
        rec.close()
    save_state(state, args.out, overwrite=args.overwrite)
    if table is not None and args.table:
        common.write_csv(args.table, TABLE_COLUMNS, table, args.overwrite)
    if table is not None:
        common.write_plot(args.plot, TABLE_COLUMNS, table, args.overwrite,
                          title=f"assembly, recipe {args.recipe}, N = {args.grains}, "
                                f"P = {args.pressure:g} {common.stress_unit(args.dimension)}",
                          dimension=args.dimension)
    ck.remove()
    print(f"recipe {args.recipe}: N={args.grains}  "
          + common.format_measures(m, int(getattr(state, "dimension", 3))))
    if not m["equilibrated"]:
        print(f"python -m protocols.assemble: warning: equilibrium criteria not met within "
              f"--max-steps {args.max_steps}; {args.out} written with attribute "
              f"equilibrated = 0", file=sys.stderr)
        return common.EXIT_NOT_EQUILIBRATED
    return 0


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return common.run_cli("python -m protocols.assemble", _main, args)


if __name__ == "__main__":
    sys.exit(main())
