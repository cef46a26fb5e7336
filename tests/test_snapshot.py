"""Checkpoint snapshots continue a run bit for bit (openmm_gran/engine/snapshot.py).

A Simulation made from the checkpoint's state and given its engine snapshot must add its
floating-point sums in the order of the uninterrupted run: the Numba backend orders the
grains spatially at every push, so that order has to come from the positions of the last
list build (restored with the snapshot), not from the positions at the moment of the
restore."""

import h5py
import numpy as np
from helpers import data_file

from openmm_gran.engine.neighbors import spatial_order
from openmm_gran.engine.simulation import Simulation
from openmm_gran.engine.snapshot import restore_snapshot, write_snapshot
from openmm_gran.files.state_file import load_state


def test_restored_snapshot_continues_bit_for_bit(tmp_path):
    state = load_state(data_file("dense_500.h5"))
    state.velocity = np.random.default_rng(1).normal(0, 0.05, (state.n, 3))  # agitated
    one = {"threads": 1}
    ref = Simulation(state, platform="Numba", properties=one)
    ref.run(1000)
    run = Simulation(state, platform="Numba", properties=one)
    run.run(500)
    d, s = run.backend.pull(), run.static
    cell = 2.0 * float(s.radius.max()) + s.skin
    # the grains moved since the last build enough to change their spatial order (else
    # this test would not test the order)
    assert np.any(
        spatial_order(d.x, d.lengths, cell) != spatial_order(d.build_x, d.build_lengths, cell)
    )
    path = tmp_path / "snap.h5"
    with h5py.File(path, "w") as f:
        write_snapshot(f, run)
    resumed = Simulation(run.state(), platform="Numba", dt=run.dt, properties=one)
    restore_snapshot(resumed, path)
    resumed.run(500)
    a, b = ref.state(), resumed.state()
    assert a.step == b.step == 1000
    assert np.array_equal(a.position, b.position)
    assert np.array_equal(a.velocity, b.velocity)
    assert np.array_equal(a.angular_velocity, b.angular_velocity)


def test_equilibrate_resumed_mid_block_keeps_the_cadence_of_its_tests():
    """A run interrupted 700 steps into an equilibration (Ctrl-C stops between chunks, in
    the middle of a 500-step block) and continued with the anchor of the interrupted call
    tests at the same steps, stops at the same step and ends in the same state as the
    uninterrupted call."""
    from openmm_gran.engine.cell import Loading
    from protocols.common import Tolerances, equilibrate

    state = load_state(data_file("dense_500.h5"))
    loading = Loading.isotropic(2e5, 1e-2)  # never in equilibrium within 2000 steps
    tol = Tolerances(stress=1e-12, force=1e-12, kinetic=1e-20)
    one = {"threads": 1}

    def run(pre):
        sim = Simulation(state, platform="Numba", loading=loading, properties=one)
        checked = []
        on = lambda s: checked.append(s.step_count)  # noqa: E731
        anchor = None
        if pre:
            equilibrate(sim, tol, pre, 500, on_check=on)  # first block(s), as far as pre
            anchor = sim.equilibrate_anchor
            sim.run(700 - pre)  # ... interrupted at 700
        rep, done = equilibrate(sim, tol, 2000, 500, on_check=on, anchor=anchor)
        return sim, checked, done

    ref, checks_ref, done_ref = run(0)
    res, checks_res, done_res = run(500)
    assert checks_ref == [500, 1000, 1500, 2000] and done_ref == 2000
    assert checks_res == [500, 1000, 1500, 2000] and done_res == 2000
    assert np.array_equal(ref.state().position, res.state().position)
