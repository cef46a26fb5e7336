"""bench/l_dry_floor.py blocks the rotations it says it blocks (the recipe-L diagnostic of
the README relies on it): with a tangential force and hence a torque on both grains, the
spins stay exactly 0 and the grains still translate; the same run without the block spins
them up (so the test can fail)."""

import importlib.util
from pathlib import Path

import numpy as np
from helpers import R, pair_state

from openmm_gran.engine.cell import Loading
from openmm_gran.engine.simulation import Simulation

spec = importlib.util.spec_from_file_location(
    "l_dry_floor", Path(__file__).resolve().parents[1] / "bench" / "l_dry_floor.py"
)
l_dry_floor = importlib.util.module_from_spec(spec)
spec.loader.exec_module(l_dry_floor)


def _sliding_pair():
    # overlapping pair, grain 1 moving along y relative to grain 0: tangential force, torque
    return pair_state(-2e-3 * R, v_rel=(0.0, 0.05, 0.0), friction=0.3, damping=0.3)


def test_blocked_rotations_keep_spins_zero_and_drop_the_torque_criterion():
    free = Simulation(_sliding_pair(), platform="Numba", loading=Loading.fixed())
    free.run(20)
    assert np.abs(free.state().angular_velocity).max() > 0.0
    assert np.abs(free.backend.pull().torque).max() > 0.0

    sim = Simulation(_sliding_pair(), platform="Numba", loading=Loading.fixed())
    l_dry_floor.blocked_rotations(sim)
    x0 = sim.state().position.copy()
    sim.run(20)
    d = sim.backend.pull()
    assert np.abs(d.torque).max() > 0.0  # the contact does exert a torque
    assert np.all(d.w == 0.0)  # and nothing turns
    assert np.abs(sim.state().position - x0).max() > 0.0
    assert sim.equilibrium.__name__ == "without_torque"
