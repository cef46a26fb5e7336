"""Diagnostic for recipe L: is the final density set by the wet history or by the dry packing?

    python bench/l_dry_floor.py --seed S --out DIR [--grains 500] [--pressure 1e4]
        [--final-inertial-number I ...] [--final-damping Z ...]

Runs recipe L (`protocols.assemble`, defaults: consolidation at P* = 1, six drying stages,
menisci removed, μ = 0.3, Numba, one thread) with the grain **rotations blocked during the
wet stages** (consolidation and drying): the Numba step's rotational kick is set to zero
(inverse moments of inertia 0, spins 0), which is the limit of an infinite rolling and
twisting resistance, and the torque criterion of the equilibrium test is left out there
(an infinite rolling resistance balances any torque). The final stage, without menisci,
is the recipe's own: rotations free (blocked too with ``--keep-blocked``), the strict
criteria. The state just before the final
stage is saved (DIR/pre_final_S.h5), and the final stage is then re-run from it with each
``--final-inertial-number`` and ``--final-damping`` asked for (one variant at a time, the
others at the recipe's values). Prints and writes DIR/l_dry_floor_S.json: Φ before the
final stage, and Φ, z*, x0 of every final state measured by ``bench/check_state.py``
(h5py only, no project code).

What it showed (README, "Loose state L"): the wet packing with blocked rotations is far
looser (Φ = 0.529 at the end of drying instead of ≈ 0.57), and the final dry equilibrium
brings it back to the same Φ ≈ 0.576 as the free route: a rolling resistance during the
wet stages cannot make L looser; the dry μ = 0.3 packing's own stability sets Φ.

This is a measurement script: it reaches into the Numba backend's private arrays
(``_inertia``), which are not an interface.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def blocked_rotations(sim) -> None:
    """Make ``sim`` (Numba platform) run with zero rotational kick from now on and test
    equilibrium without the torque criterion."""
    b = sim.backend
    if not hasattr(b, "_inertia"):
        raise SystemExit("bench/l_dry_floor.py needs the Numba platform")
    push = b.push

    def push_blocked(dyn):
        dyn.w[:] = 0.0
        push(dyn)
        b._inertia[:] = np.inf  # hi = dt/(2 I) = 0 in the step: w stays 0

    b.push = push_blocked
    b.push(b.pull())
    equilibrium = sim.equilibrium

    def without_torque(stress_tol=1e-3, force_tol=1e-3, kinetic_tol=1e-6):
        r = equilibrium(stress_tol, force_tol, kinetic_tol)
        ok = (
            r.stress_error <= stress_tol
            and r.max_force_ratio <= force_tol
            and r.kinetic_ratio <= kinetic_tol
        )
        return dataclasses.replace(r, ok=bool(ok))

    sim.equilibrium = without_torque


def check(path) -> dict:
    out = subprocess.run(
        [sys.executable, str(HERE / "check_state.py"), str(path), "--json"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return json.loads(out)


def build_parser() -> argparse.ArgumentParser:
    """The command line of the benchmark."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--grains", type=int, default=500)
    p.add_argument("--pressure", type=float, default=1e4)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--final-inertial-number", type=float, nargs="*", default=[])
    p.add_argument("--final-damping", type=float, nargs="*", default=[])
    p.add_argument(
        "--keep-blocked",
        action="store_true",
        help="block the rotations in the recipe's final stage too (the infinite "
        "rolling resistance kept in the final state)",
    )
    return p


def main(argv=None) -> int:
    p = build_parser()
    a = p.parse_args(argv)
    os.environ.setdefault("OPENMM_GRAN_THREADS", "1")
    from openmm_gran.engine.cell import Loading
    from openmm_gran.files.state_file import load_state, save_state
    from protocols import assemble, common

    a.out.mkdir(parents=True, exist_ok=True)
    pre = a.out / f"pre_final_{a.seed}.h5"
    make_sim = common.make_sim
    seen = {}

    def make_sim_blocked(state, platform, loading, dt=None):
        if state.contact_model.cohesion == "none":  # the final stage
            save_state(state, pre, overwrite=True)
            seen["pre_phi"] = float(state.solid_fraction)
            seen["dt"] = dt
            sim = make_sim(state, platform, loading, dt)
            if a.keep_blocked:
                blocked_rotations(sim)
            return sim
        sim = make_sim(state, platform, loading, dt)
        blocked_rotations(sim)
        return sim

    common.make_sim = make_sim_blocked
    try:
        state, _ = assemble.assemble("L", a.grains, a.pressure, seed=a.seed, platform="Numba")
    finally:
        common.make_sim = make_sim
    recipe_out = a.out / f"L_blocked_wet_{a.seed}.h5"
    save_state(state, recipe_out, overwrite=True)
    rows = [
        dict(
            variant="recipe final stage" + (", rotations still blocked" if a.keep_blocked else ""),
            **check(recipe_out),
        )
    ]
    variants = [("inertial_number", x) for x in a.final_inertial_number] + [
        ("damping", z) for z in a.final_damping
    ]
    for kind, value in variants:
        st = load_state(pre)
        zeta = value if kind == "damping" else common.DAMPING
        inertial = value if kind == "inertial_number" else 1e-3
        st = common.with_contact_model(st, common.FRICTION, zeta)
        sim = common.make_sim(st, "Numba", Loading.isotropic(a.pressure, inertial), seen["dt"])
        rep, steps = common.equilibrate(sim, common.Tolerances(), 50_000_000, 500)
        path = a.out / f"final_{kind}_{value:g}_{a.seed}.h5"
        save_state(sim.state(), path, overwrite=True)
        rows.append(
            dict(
                variant=f"final stage, {kind} = {value:g}",
                equilibrated=rep.ok,
                steps=steps,
                **check(path),
            )
        )
    result = dict(
        seed=a.seed,
        grains=a.grains,
        pressure=a.pressure,
        phi_before_final=seen["pre_phi"],
        finals=rows,
    )
    for r in rows:
        print(
            f"seed {a.seed}: Φ before final {seen['pre_phi']:.4f}; {r['variant']}: "
            f"Φ = {r['phi']:.4f}, z* = {r['z_star']:.3f}, x0 = {r['x0']:.3f}"
        )
    (a.out / f"l_dry_floor_{a.seed}.json").write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
