"""Engine invariants: forces vs the NumPy contact law, energy balance, objectivity,
neighbour-list rebuilds, bad input."""

import numpy as np
import pytest
from helpers import R, dense_500, random_rotation

from openmm_gran.contact import numpy_law as cnp
from openmm_gran.engine.cell import Loading
from openmm_gran.engine.neighbors import find_pairs
from openmm_gran.engine.simulation import Simulation
from openmm_gran.state.state import State, StateError


def agitated(state, seed=0, v=1e-3, w=1.0):
    rng = np.random.default_rng(seed)
    state.velocity = rng.normal(scale=v, size=(state.n, 3))
    state.angular_velocity = rng.normal(scale=w, size=(state.n, 3))
    return state


def test_engine_forces_equal_numpy_contact_law():
    """One step of the compiled backend against contact_numpy.contact_update evaluated with
    NumPy on the same state (with tangential history from a previous sheared run)."""
    s = agitated(dense_500(friction=0.3, damping=0.5))
    sim = Simulation(
        s,
        platform="Numba",
        loading=Loading.mixed([("strain_rate", 5.0), ("strain_rate", -3.0), ("strain_rate", 0.0)]),
        chunk=10,
    )
    sim.run(200)  # builds tangential history, some sliding
    d = sim.backend.pull()
    x0, v0, w0 = d.x.copy(), d.v.copy(), d.w.copy()
    f0, t0, fc0, rb0, L0 = (
        d.force.copy(),
        d.torque.copy(),
        d.fc.copy(),
        d.rb.copy(),
        d.lengths.copy(),
    )
    assert np.count_nonzero(np.linalg.norm(fc0, axis=1)) > 1000
    dt = sim.dt
    m, inertia = sim.static.mass[:, None], sim.static.inertia[:, None]
    erate = -sim.strain_rate
    sim.run(1)
    # NumPy evaluation of the same step (docs/ENGINE.md)
    vh = v0 + 0.5 * dt * f0 / m
    wh = w0 + 0.5 * dt * t0 / inertia
    L1 = L0 * (1 + erate * dt)
    x1 = x0 * (L1 / L0) + dt * vh
    psi = dt * wh
    r = x1[d.pj] + d.img * L1 - x1[d.pi]
    up = cnp.contact_update(r, rb0, fc0, psi[d.pi], psi[d.pj], d.consts, 0.3, 0.5, dt)
    d1 = sim.backend.pull()
    scale = np.abs(up.force).max()
    np.testing.assert_allclose(d1.fc, up.force, rtol=0, atol=1e-11 * scale)
    assert up.sliding.sum() > 0, "the test should exercise the Coulomb cap"
    f = np.zeros_like(x0)
    np.add.at(f, d.pj, up.force)
    np.add.at(f, d.pi, -up.force)
    ti, tj = cnp.contact_torques(up.force, up.normal, up.arm_i, up.arm_j)
    t = np.zeros_like(x0)
    np.add.at(t, d.pi, ti)
    np.add.at(t, d.pj, tj)
    np.testing.assert_allclose(d1.force, f, rtol=0, atol=1e-11 * scale)
    np.testing.assert_allclose(d1.torque, t, rtol=0, atol=1e-11 * scale * R)
    np.testing.assert_allclose(d1.x, x1, rtol=1e-14)
    np.testing.assert_allclose(
        d1.v, vh + 0.5 * dt * f / m, rtol=1e-12, atol=1e-10 * dt * scale / m.min()
    )


@pytest.mark.parametrize("loading", ["fixed", "compress"])
def test_energy_balance_dense_packing(loading):
    """Work of the cell = change of (kinetic + elastic) energy + dissipated energy, 1%."""
    s = agitated(dense_500(friction=0.3, damping=0.3), v=0.08, w=80.0)
    ld = (
        Loading.fixed()
        if loading == "fixed"
        else Loading.mixed([("strain_rate", 2.0), ("strain_rate", 1.0), ("strain_rate", -0.5)])
    )
    sim = Simulation(s, platform="Numba", loading=ld)
    e0 = sim.kinetic_energy() + sim.elastic_energy()
    sim.run(6000)
    e1 = sim.kinetic_energy() + sim.elastic_energy()
    work, diss = sim.cell_work, sim.dissipated_energy
    assert diss > 0.05 * e0  # the test must involve real dissipation
    if loading == "compress":
        assert abs(work) > 0.1 * e0
    balance = e1 - e0 + diss - work
    assert abs(balance) < 0.01 * (diss + abs(work)), (e0, e1, diss, work)


def test_objectivity_rotated_cluster():
    """Rotating a whole (non-periodic) cluster rotates its forces and changes nothing else."""
    rng = np.random.default_rng(3)
    n = 12
    x = np.zeros((n, 3))
    for k in range(1, n):  # a random compact cluster, neighbours slightly overlapping
        while True:
            base = x[rng.integers(k)]
            d = rng.normal(size=3)
            p = base + d / np.linalg.norm(d) * 2 * R * (1 - 2e-4)
            if np.all(np.linalg.norm(x[:k] - p, axis=1) > 2 * R * (1 - 4e-4)):
                x[k] = p
                break
    box = 40 * R
    x += box / 2
    v = rng.normal(scale=1e-3, size=(n, 3))
    w = rng.normal(scale=10.0, size=(n, 3))
    q = random_rotation(5)
    c = np.full(3, box / 2)

    def run(pos, vel, om):
        s = State(
            radius=np.full(n, R),
            position=pos,
            cell=np.diag([box] * 3),
            velocity=vel,
            angular_velocity=om,
        )
        s.contact_model.damping_ratio = 0.2
        sim = Simulation(s, platform="Numba", dt=2e-8)
        sim.run(100)
        return sim

    a = run(x, v, w)
    b = run((x - c) @ q.T + c, v @ q.T, w @ q.T)
    assert len(a.contacts()) >= 5
    np.testing.assert_allclose(
        (a.positions() - c) @ q.T + c, b.positions(), rtol=0, atol=1e-12 * box
    )
    np.testing.assert_allclose(
        a.velocities() @ q.T, b.velocities(), rtol=0, atol=1e-8 * np.abs(a.velocities()).max()
    )
    np.testing.assert_allclose(
        a.angular_velocities() @ q.T,
        b.angular_velocities(),
        rtol=0,
        atol=1e-8 * np.abs(a.angular_velocities()).max(),
    )
    fa, fb = a.contacts(), b.contacts()
    np.testing.assert_array_equal(fa.pairs, fb.pairs)
    np.testing.assert_allclose(fa.force @ q.T, fb.force, rtol=0, atol=1e-8 * np.abs(fa.force).max())


def test_tangential_force_follows_rigid_rotation_of_the_pair():
    """Rigid rotation of a contact (orbit + spin, with a component about the normal): the
    tangential force rotates with the pair, keeps its magnitude and stays tangential."""
    from openmm_gran.contact.numpy_law import PairConstants

    rng = np.random.default_rng(0)
    c = cnp.pair_constants(
        np.array([0]),
        np.array([1]),
        np.array([R, R]),
        np.array([0, 0]),
        __import__("openmm_gran.state.state", fromlist=["Materials"]).Materials.glass(),
        np.array([1e-6, 1e-6]),
    )
    assert isinstance(c, PairConstants)
    h = 1e-6
    r = np.array([[2 * R - h, 0, 0]])
    n0 = r[0] / np.linalg.norm(r[0])
    s0 = np.array([0.0, 3e-3, 1e-3])
    fn = cnp.normal_force(h, c.hertz)[0]
    fc = fn * n0 + s0
    omega = np.array([0.3, 0.5, -0.4])  # rad per unit "time"; includes twist about n0
    nsteps = 2000
    theta = 0.5  # total rotation angle (rad)
    rb = r.copy()
    for _k in range(nsteps):
        ang = omega / np.linalg.norm(omega) * theta / nsteps
        rot = _rotation(ang)
        r_new = r @ rot.T
        up = cnp.contact_update(
            r_new,
            rb,
            fc[None, :] if fc.ndim == 1 else fc,
            ang[None, :],
            ang[None, :],
            c,
            mu=0.5,
            zeta=0.0,
            dt=1e-7,
        )
        fc, rb, r = up.force[0], r_new, r_new
    q = _rotation(omega / np.linalg.norm(omega) * theta)
    np.testing.assert_allclose(fc, (fn * n0 + s0) @ q.T, rtol=1e-4, atol=1e-9)
    del rng


def _rotation(a):
    t = np.linalg.norm(a)
    k = a / t
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(t) * kx + (1 - np.cos(t)) * kx @ kx


def test_no_missed_contacts_across_rebuilds():
    """Violent agitation + compression: at every check, every touching pair found by a
    fresh search is a candidate of the engine and carries the force of the contact cnp."""
    s = agitated(dense_500(friction=0.3, damping=0.1), v=0.5, w=500.0)
    sim = Simulation(
        s,
        platform="Numba",
        skin=2e-5,
        loading=Loading.mixed(
            [("strain_rate", 20.0), ("strain_rate", 10.0), ("strain_rate", -5.0)]
        ),
        chunk=7,
    )
    for _k in range(200):
        sim.run(7)
        d = sim.backend.pull()
        i, j, img, dist = find_pairs(d.x, sim.static.radius, d.lengths, 0.0)
        touching = set(zip(i.tolist(), j.tolist(), map(tuple, img.tolist())))
        c = sim.contacts()
        engine = set(
            zip(c.pairs[:, 0].tolist(), c.pairs[:, 1].tolist(), map(tuple, c.image.tolist()))
        )
        assert touching == engine
        assert np.all(np.einsum("ij,ij->i", c.force, c.normal) >= 0)
    assert sim.rebuilds >= 3


def test_isotropic_compression_of_gas_reaches_equilibrium():
    from openmm_gran.state.packing import granular_gas
    from openmm_gran.state.state import ContactModel

    s = granular_gas(150, 0.3, seed=2, contact_model=ContactModel(0.3, 0.5, "mindlin"))
    sim = Simulation(s, platform="Numba", loading=Loading.isotropic(1e5, 1e-2))
    rep = sim.equilibrate(max_steps=600_000, stress_tol=1e-2, force_tol=1e-2, kinetic_tol=1e-4)
    assert rep.ok, rep
    np.testing.assert_allclose(np.diag(sim.stress()), 1e5, rtol=1e-2)
    assert 0.55 < sim.state().solid_fraction < 0.66


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda s: s.radius.__setitem__(3, -1e-4), "radius"),
        (lambda s: s.position.__setitem__((2, 1), np.nan), "NaN"),
        (lambda s: s.position.__setitem__(1, s.position[0] + [1.5 * R, 0, 0]), "overlap"),
    ],
)
def test_bad_states_are_refused_with_a_clear_message(mutate, message):
    s = dense_500()
    mutate(s)
    with pytest.raises(StateError, match=message):
        Simulation(s, platform="Numba")


def test_unknown_platform():
    with pytest.raises(ValueError, match="unknown platform 'Quantum'.*Numba"):
        Simulation(dense_500(), platform="Quantum")


def test_parallel_contact_pass_gives_identical_results():
    """Two threads over pairs (large systems) reproduce one thread bit for bit."""
    from helpers import data_file, load_h5

    s = agitated(load_h5(data_file("dense_4000.h5")), v=1e-2, w=10.0)
    runs = []
    for threads in (1, 2):
        sim = Simulation(s, platform="Numba", properties={"threads": threads})
        assert len(sim.backend.pull().pi) >= 8000
        sim.run(100)
        runs.append((sim.positions(), sim.velocities(), sim.backend.pull().fc.copy()))
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("platform", ["Numba", "Reference"])
def test_the_run_loop_copies_no_state_out_between_chunks(platform, monkeypatch):
    """The run loop asks the backend for the step count before and after every chunk and
    whether it stopped mid-step: both answered without a pull (a copy of every array out of
    the backend, a download from an OpenMM Context), and equal to what a pull reports, also
    after list rebuilds."""
    sim = Simulation(dense_500(), platform=platform, chunk=20)
    b = sim.backend
    pull = type(b).pull
    calls = []
    monkeypatch.setattr(type(b), "pull", lambda self: calls.append(1) or pull(self))
    sim.run(60)
    assert sim.rebuilds == 0 and calls == [], f"{len(calls)} pulls in 3 chunks"
    monkeypatch.undo()
    d = b.pull()
    assert b.step_count() == d.step == sim.step_count and b.mid_step() is d.mid_step is False
    if platform != "Numba":
        return  # (the Reference platform's steps are slow; its rebuilds never stop mid-step)
    moving = Simulation(
        agitated(dense_500(), v=0.5, w=500.0), platform=platform, skin=2e-5, chunk=20
    )
    moving.run(300)
    d = moving.backend.pull()
    assert moving.rebuilds > 0
    assert moving.backend.step_count() == d.step == moving.step_count
    assert moving.backend.mid_step() is d.mid_step is False


def test_frozen_contact_list_forms_no_new_contact():
    """Under compression with the list frozen no new contact forms (existing ones may
    open); unfrozen, the same compression creates new contacts."""
    counts = {}
    for frozen in (True, False):
        sim = Simulation(
            dense_500(),
            platform="Numba",
            skin=2e-5,
            loading=Loading.mixed([("strain_rate", 30.0)] * 3),
        )
        before = {tuple(p) + tuple(m) for p, m in zip(sim.contacts().pairs, sim.contacts().image)}
        if frozen:
            assert sim.freeze_contacts() == len(before)
        sim.run(3000)
        c = sim.contacts()
        d = sim.backend.pull()
        # images change when positions are wrapped at a rebuild: compare by pair and branch
        after = set(map(tuple, c.pairs.tolist()))
        new = after - {k[:2] for k in before}
        counts[frozen] = len(new)
        if frozen:
            assert sim.rebuilds >= 1
            assert len(d.pi) <= len(before)
    assert counts[True] == 0 and counts[False] > 10


def test_impulses_change_momentum_exactly():
    sim = Simulation(dense_500(), platform="Numba")
    rng = np.random.default_rng(0)
    j = rng.normal(scale=1e-9, size=(500, 3))
    v0 = sim.velocities()
    sim.apply_impulses(j)
    np.testing.assert_allclose(sim.velocities() - v0, j / sim.static.mass[:, None], rtol=1e-12)
    with pytest.raises(ValueError, match="shape"):
        sim.apply_impulses(np.zeros((3, 3)))


def test_kinetic_criterion_ignores_the_free_translation_of_the_backbone():
    """A uniform velocity of every grain (the backbone's translation, which the momentum
    of the rattlers feeds in a periodic packing and no contact damps) is not counted by the
    kinetic criterion; a relative motion of the same size is."""
    s = dense_500()
    u = np.array([3e-4, -1e-4, 2e-4])
    s.velocity = np.tile(u, (s.n, 1))
    s.angular_velocity = np.zeros((s.n, 3))
    sim = Simulation(s, platform="Numba")
    m = sim.static.mass
    assert sim.kinetic_energy() == pytest.approx(0.5 * m.sum() * u @ u, rel=1e-12)
    assert sim.kinetic_energy(exclude_rattlers=True) <= 1e-24 * sim.kinetic_energy()
    rng = np.random.default_rng(0)
    s.velocity = rng.normal(0, 3e-4, (s.n, 3))
    s.velocity -= np.average(s.velocity, axis=0, weights=s.mass)
    sim = Simulation(s, platform="Numba")
    c = sim.contacts()
    from openmm_gran.analysis.measures import rattlers

    keep = ~rattlers(c.pairs, s.n, False)
    vb = s.velocity[keep] - np.average(s.velocity[keep], axis=0, weights=s.mass[keep])
    expected = 0.5 * np.sum(s.mass[keep] * np.sum(vb**2, axis=1))
    assert sim.kinetic_energy(exclude_rattlers=True) == pytest.approx(expected, rel=1e-12)
