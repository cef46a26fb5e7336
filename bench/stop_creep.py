"""Why the dynamic stress probes (probes.stress_probes --dynamic) converge badly at the
creep stops of a triaxial test (docs/PROBES.md, "Dynamic probes at the creep stops").

    python bench/stop_creep.py [STATE.h5] [--amplitude 1e-4] [--direction 3] [--blocks 30]

From the stop state equilibrated at fixed cell (probes.stress_probes.equilibrated_state),
the stress increment amplitude * p in direction ``direction`` of 16 is servo-controlled
exactly as dynamic_response does it, and every 2000 steps the equilibrium test of the probe
(stress within 2e-3 |dσ| of the targets, force ratio 1e-4, kinetic ratio 1e-10) and the
strain are printed: the stress error against its tolerance, and how the strain keeps
moving (creep) after the test has passed.
"""

import argparse

import numpy as np

from openmm_gran.engine.cell import Loading
from openmm_gran.engine.simulation import Simulation
from openmm_gran.files.state_file import load_state
from probes.stress_probes import _voigt, directions, equilibrated_state


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("state", nargs="?", default="data/lara004_seed1_stop05.h5")
    ap.add_argument("--amplitude", type=float, default=1e-4)
    ap.add_argument("--direction", type=int, default=3)
    ap.add_argument("--blocks", type=int, default=30)
    a = ap.parse_args()
    st, eq = equilibrated_state(load_state(a.state))
    print("equilibrated at fixed cell:", eq)
    sim = Simulation(st.copy(), platform="Numba")
    s0 = _voigt(sim.stress())
    ds = a.amplitude * s0[:3].mean() * directions(16, 2)[a.direction][:3]
    target = s0[:3] + ds
    sim.set_loading(Loading.mixed([("stress", v) for v in target], 1e-3))
    tol = 2e-3 * np.linalg.norm(ds) / target.max()
    print(f"relative stress tolerance {tol:.3g}")
    for _ in range(a.blocks):
        sim.run(2000)
        r = sim.equilibrium(tol, 1e-4, 1e-10)
        print(
            f"step {sim.step_count}: ok {int(r.ok)} stress error {r.stress_error:.3g} "
            f"force {r.max_force_ratio:.3g} kinetic {r.kinetic_ratio:.3g} strain "
            + " ".join(f"{e:.4g}" for e in sim.strain),
            flush=True,
        )


if __name__ == "__main__":
    main()
