"""The layout of the Numba backend: its own spatial order of grains and pairs is invisible
to the engine, and threads give bit for bit the run of one thread, rebuilds included."""

import numpy as np
import pytest
from helpers import data_file, dense_500, load_h5

from openmm_gran.engine.cell import Loading
from openmm_gran.engine.simulation import Simulation
from openmm_gran.state.state import State


def _agitate(s, v=2e-2, w=20.0, seed=0):
    rng = np.random.default_rng(seed)
    s.velocity = rng.normal(scale=v, size=(s.n, 3))
    s.angular_velocity = rng.normal(scale=w, size=(s.n, 3))
    return s


def _permuted(s: State, perm) -> State:
    return State(
        radius=s.radius[perm],
        position=s.position[perm],
        cell=s.cell,
        materials=s.materials,
        velocity=s.velocity[perm],
        angular_velocity=s.angular_velocity[perm],
        material=s.material[perm],
        fixed=s.fixed[perm],
        contact_model=s.contact_model,
    )


def test_grain_order_of_the_file_does_not_change_the_run():
    """The same packing with its grains listed in a random order: the backend sorts both
    spatially, the engine sees its own order; the runs agree to round-off (summation order
    of the forces within a cell may differ), pair arrays included."""
    s = _agitate(dense_500())
    perm = np.random.default_rng(1).permutation(s.n)
    a = Simulation(s, platform="Numba")
    b = Simulation(_permuted(s, perm), platform="Numba")
    for sim in (a, b):
        sim.run(300)
    scale = np.abs(a.positions()).max()
    np.testing.assert_allclose(b.positions(), a.positions()[perm], rtol=0, atol=1e-13 * scale)
    vs = np.abs(a.velocities()).max()
    np.testing.assert_allclose(b.velocities(), a.velocities()[perm], rtol=0, atol=1e-9 * vs)
    # net forces on grains: differences of contact forces (the scale of the round-off)
    da, db = a.backend.pull(), b.backend.pull()
    np.testing.assert_allclose(db.force, da.force[perm], rtol=0, atol=1e-9 * np.abs(da.fc).max())
    assert len(a.contacts()) == len(b.contacts()) > 0
    assert b.dissipated_energy == a.dissipated_energy or abs(
        b.dissipated_energy - a.dissipated_energy
    ) <= 1e-9 * abs(a.dissipated_energy)


def test_threads_reproduce_one_thread_through_rebuilds_and_fixed_grains():
    """Compression with neighbour-list rebuilds, some grains fixed: two threads give the
    positions, velocities, forces, contact history and energies of one thread exactly."""
    s = _agitate(load_h5(data_file("dense_4000.h5")), v=0.1, w=100.0)
    s.fixed = np.zeros(s.n, bool)
    s.fixed[::97] = True
    runs = []
    for threads in (1, 2):
        sim = Simulation(
            s,
            platform="Numba",
            skin=1e-6,
            properties={"threads": threads},
            loading=Loading.mixed([("strain_rate", 20.0)] * 3),
        )
        sim.run(150)
        d = sim.backend.pull()
        assert sim.rebuilds >= 1
        runs.append(
            (
                sim.positions(),
                sim.velocities(),
                sim.angular_velocities(),
                d.force,
                d.torque,
                d.fc,
                d.rb,
                np.array([sim.dissipated_energy, sim.cell_work]),
            )
        )
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)
    assert np.all(runs[0][1][s.fixed] == 0.0)


#: kernel variants of other tests (compiled once): rolling sds + twisting marshall
#: (test_rolling), capillary bridges (test_contact_model)
_VARIANTS = {
    "default": {},
    "rolling": dict(
        rolling="sds",
        rolling_stiffness=4e5,
        rolling_damping=0.0,
        rolling_friction=0.05,
        twisting="marshall",
    ),
    "capillary": dict(
        cohesion="capillary", surface_tension=0.0725, contact_angle=0.2, bridge_volume=1e-12
    ),
}


@pytest.mark.parametrize("variant", sorted(_VARIANTS))
def test_one_pass_step_gives_the_bits_of_the_two_pass_step(variant):
    """The j-side sums of each chunk of pairs added per grain in the pass over the pairs
    (one thread, numba_kernel._jbuf) against those gathered after it (threads, _jside),
    both summing in the order of the two-pass step they replaced: the same positions,
    velocities, spins, forces, torques, contact and rolling history and energies, bit for
    bit, under compression through list rebuilds, with chunks of 100 pairs (many grains'
    pairs split between two chunks)."""
    from openmm_gran.state.state import ContactModel

    s = _agitate(dense_500(), v=0.3, w=300.0)
    s.contact_model = ContactModel(0.3, 0.5, "mindlin", **_VARIANTS[variant])
    runs = []
    for fused in (True, False):
        sim = Simulation(
            s,
            platform="Numba",
            skin=5e-6,
            properties={"fused": fused},
            loading=Loading.mixed([("strain_rate", 20.0)] * 3),
        )
        sim.backend.chunk = 100
        sim.run(150)
        d = sim.backend.pull()
        assert sim.rebuilds >= 1 and len(sim.contacts()) > 1000
        extras = [np.asarray(d.extras[k]) for k in sorted(d.extras) if k.startswith("contacts/")]
        runs.append(
            [sim.positions(), sim.velocities(), sim.angular_velocities(), d.force, d.torque]
            + [d.fc, d.rb, np.array([sim.dissipated_energy, sim.cell_work]), *extras]
        )
    assert len(runs[0]) == len(runs[1])
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)


def _stored_in_numpy(sim) -> float:
    """The energy stored in the contacts (J) from the engine's NumPy side: elastic (normal
    and tangential) + capillary bridges + rolling springs 1/2 k_r |u|^2 + twisting springs
    1/2 k_t theta^2 (k_t from the twisting sub-model's formulas)."""
    from openmm_gran.contact.numpy_law import _twisting_constants, overlap_from_branch

    e = sim.elastic_energy() + sim.bridge_energy()
    d, law = sim.backend.pull(), sim.law
    if law.rolls:
        c = d.consts
        h, _ = overlap_from_branch(d.rb, c.ri, c.rj)
        u, th = d.extras["rolling_displacement"], d.extras["twist_angle"]
        e += 0.5 * law.model.rolling_stiffness * float(np.sum(u * u))
        kt = _twisting_constants(law, c, h, c.ri * c.rj / (c.ri + c.rj))[0]
        e += float(np.sum(0.5 * kt * th * th))
    return e


def _stored_in_kernel(sim) -> float:
    """The energy stored in the contacts (J) as the Numba kernel takes it to close the
    dissipation books of a call (numba_kernel._stored_energy on the backend's arrays)."""
    from openmm_gran.engine.backends.numba_kernel import kernel

    b = sim.backend
    c = b._consts
    k = kernel(b.static.law())
    args = (b._fc, b._rb, c[0], c[1], c[3], c[4], c[5], c[6], c[7], float(b.static.friction))
    return float(k._stored_energy(*args, *b._rt))


@pytest.mark.parametrize("variant", ["default", "rolling", "capillary"])
def test_dissipation_does_not_depend_on_how_the_run_is_cut_into_calls(variant):
    """The kernel takes the change of the contacts' stored energy once per call
    (numba_kernel._advance, `_stored_energy` at its start and at its end, early ends at
    a list rebuild included), not per pair and step: runs cut into calls of 150 and of 1
    step, under compression through rebuilds, give the same bits of the state and the
    same dissipated energy to round-off of the stored energy; and the books balance:
    kinetic + stored energy + dissipation - work of the cell is conserved to the
    velocity-Verlet error (here < 1 % of the dissipation, the stored energy counted whole:
    elastic, bridges, rolling and twisting springs). The stored energy the kernel takes
    equals the engine's NumPy sum of the same energies to 1e-12: the rolling, twisting and
    bridge terms are each about 2e-3 of the dissipation, below what the balance resolves."""
    from openmm_gran.state.state import ContactModel

    s = _agitate(dense_500(), v=0.3, w=300.0)
    s.contact_model = ContactModel(0.3, 0.5, "mindlin", **_VARIANTS[variant])
    runs = []
    for chunk in (150, 1):
        sim = Simulation(
            s,
            platform="Numba",
            skin=5e-6,
            chunk=chunk,
            loading=Loading.mixed([("strain_rate", 20.0)] * 3),
        )
        e0 = sim.kinetic_energy() + _stored_in_numpy(sim)
        sim.run(150)
        assert sim.rebuilds >= 1 and len(sim.contacts()) > 1000
        stored = _stored_in_numpy(sim)
        assert abs(_stored_in_kernel(sim) - stored) < 1e-12 * stored
        e1 = sim.kinetic_energy() + stored
        runs.append((sim.positions(), sim.dissipated_energy, sim.elastic_energy()))
        balance = e1 - e0 + sim.dissipated_energy - sim.cell_work
        assert sim.dissipated_energy > 0.1 * e0
        assert abs(balance) < 1e-2 * sim.dissipated_energy, (e0, e1, sim.dissipated_energy)
    (x, diss, e_el) = runs[0]
    for x_k, diss_k, _ in runs[1:]:
        np.testing.assert_array_equal(x_k, x)
        assert abs(diss_k - diss) < 1e-12 * (diss + e_el), (diss_k, diss, e_el)


def test_energy_books_of_a_packing_at_rest_close_to_round_off():
    """A dense packing at rest under its own contact forces: over 2000 steps cut into calls
    of 50 and of 7 steps, kinetic + elastic energy + dissipation - work of the cell stays
    constant to 1e-13 of the elastic energy (measured 4e-15), and the dissipation does not
    depend on the cut. The stored energy of before, per pair and step, was taken by two
    formulas of the overlap (in the pass and at a call's start) that differ at round-off,
    once a call: the books were off by 1.5e-11 (calls of 50) to 1.1e-10 (calls of 7) of the
    elastic energy, 5 to 30 times the dissipation itself."""
    runs = []
    for chunk in (50, 7):
        sim = Simulation(dense_500(), platform="Numba", chunk=chunk)
        e_el = sim.elastic_energy()
        e0 = sim.kinetic_energy() + e_el
        sim.run(2000)
        e1 = sim.kinetic_energy() + sim.elastic_energy()
        balance = e1 - e0 + sim.dissipated_energy - sim.cell_work
        assert abs(balance) < 1e-13 * e_el, (balance, e_el, sim.dissipated_energy)
        runs.append(sim.dissipated_energy)
    assert abs(runs[1] - runs[0]) < 1e-13 * e_el
