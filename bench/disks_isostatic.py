"""Engine check of the frictionless rigid-disk limit ([Roux-lectures-1]: z* = 4 for disks):
N polydisperse disks (radii uniform in [0.7, 1.3] x mean, R_max/R_min = 13/7) compressed
isotropically with the linear law, mu = 0, to kappa = K_N/P, equilibrated in three stages of
growing strictness, then z* counted on the saved state by an independent route (h5py,
brute-force overlaps, iterative removal of disks with fewer than 3 contacts).

    nice python bench/disks_isostatic.py [--grains 500] [--kappa 1e5] [--seed 7] [--out F.h5]

Not an assembly protocol (protocols.assemble --dimension 2 is that); a check that the 2D
engine reaches the isostatic state of frictionless disks.
"""

from __future__ import annotations

import argparse
import time

import h5py
import numpy as np


def independent_z_star(path):
    """(z*, x0, Phi) of a 2D state file, from its positions and radii only."""
    with h5py.File(path, "r") as f:
        x = f["grains/position"][()]
        r = f["grains/radius"][()]
        L = np.diag(f["cell/matrix"][()])
    d = x[None] - x[:, None]
    d -= np.rint(d / L) * L
    h = r[:, None] + r[None] - np.linalg.norm(d, axis=-1)
    i, j = np.nonzero(np.triu(h > 0, 1))
    n = len(r)
    alive = np.ones(n, bool)
    while True:
        k = alive[i] & alive[j]
        c = np.bincount(np.r_[i[k], j[k]], minlength=n)
        new = alive & (c < 3)
        if not new.any():
            break
        alive &= ~new
    k = alive[i] & alive[j]
    return 2 * k.sum() / alive.sum(), 1 - alive.mean(), np.pi * np.sum(r**2) / np.prod(L)


def main(argv=None):
    from openmm_gran.engine.cell import Loading
    from openmm_gran.engine.simulation import Simulation
    from openmm_gran.files.state_file import save_state
    from openmm_gran.state.packing import granular_gas_2d
    from openmm_gran.state.state import ContactModel

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--grains", type=int, default=500)
    ap.add_argument("--kappa", type=float, default=1e5)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", default="disks_isostatic.h5")
    a = ap.parse_args(argv)
    kn = 1e5  # N/m; only kappa matters
    p = kn / a.kappa
    gas = granular_gas_2d(
        a.grains,
        ContactModel.linear(kn, friction=0.0, damping_ratio=0.5),
        0.45,
        diameter=2e-3,
        polydispersity=0.3,
        seed=a.seed,
    )
    sim = Simulation(gas, platform="Numba")
    t0 = time.time()
    for stage, (ftol, ktol, inertial) in enumerate(
        [(1e-2, 1e-5, 1e-2), (1e-3, 1e-7, 1e-3), (1e-4, 1e-9, 1e-4)]
    ):
        sim.set_loading(Loading.isotropic(p, inertial, dimension=2), keep_integral=True)
        rep = sim.equilibrate(
            3_000_000, stress_tol=1e-3, force_tol=ftol, kinetic_tol=ktol, check_every=5000
        )
        print(
            f"stage {stage}: equilibrated {rep.ok} at step {sim.step_count}, "
            f"{time.time() - t0:.0f} s, P/P* = {sim.pressure() / p:.6f}, "
            f"force ratio {rep.max_force_ratio:.2g}, kinetic ratio {rep.kinetic_ratio:.2g}",
            flush=True,
        )
    save_state(sim.state(), a.out, overwrite=True)
    zs, x0, phi = independent_z_star(a.out)
    print(f"{a.out}: z* = {zs:.4f} (isostatic: 4), x0 = {x0:.3f}, Phi = {phi:.4f}")


if __name__ == "__main__":
    main()
