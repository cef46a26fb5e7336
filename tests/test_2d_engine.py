"""2D in the engine: disks in a periodic 2D cell with the linear contact law, on the Numba
and OpenMM (Reference, CPU) backends.

The expected values are computed here from theory (the damped linear oscillator, impulse
balances of a sliding impact, sigma = (1/A) sum f r of a hand-built configuration) or by
an independent route (rotated configurations, a restart through the file, a second
backend), never taken from the code's own output.
"""

import math

import h5py
import numpy as np
import pytest
from helpers import numba_and_openmm_agree

from openmm_gran.analysis.measures import coordination_measures, rattlers
from openmm_gran.engine.cell import Loading
from openmm_gran.engine.simulation import Simulation
from openmm_gran.files.state_file import load_state, save_state
from openmm_gran.state.packing import granular_gas_2d
from openmm_gran.state.state import ContactModel, Materials, State, StateError

R = 1e-3  # disk radius (m)
RHO_A = 2.0  # areal density (kg/m^2)
KN = 1e5  # normal stiffness (N/m)
BOX = 20 * R
PLATFORMS = ["Numba", "Reference"]


def disk_mass(r=R, rho=RHO_A):
    return rho * math.pi * r * r


def two_disks(v_rel, zeta=0.0, friction=0.0, gap=0.0, offset_y=0.0, tangential="linear"):
    """Disks 0 and 1 at centre distance 2R + gap along x (1 shifted by offset_y along y),
    1 moving at v_rel (2,) relative to 0 (split symmetrically)."""
    c = BOX / 2
    x = np.array([[c - R - gap / 2, c], [c + R + gap / 2, c + offset_y]])
    v = np.array([-0.5 * np.asarray(v_rel, float), 0.5 * np.asarray(v_rel, float)])
    cm = ContactModel.linear(
        KN, friction=friction, damping_ratio=zeta, tangential=tangential, tangential_ratio=1.0
    )
    return State(
        radius=[R, R],
        position=x,
        cell=np.diag([BOX, BOX]),
        velocity=v,
        materials=Materials.disks(RHO_A),
        contact_model=cm,
        dimension=2,
    )


def contact_duration(sim, max_steps, energy=None):
    """(steps with a repulsive contact force, steps with overlap h > 0) of a collision that
    starts at the first step; ``energy`` (a list) collects kinetic + elastic energy."""
    force_steps = overlap_steps = 0
    for _ in range(max_steps):
        sim.run(1)
        if energy is not None:
            energy.append(sim.kinetic_energy() + sim.elastic_energy())
        c = sim.contacts()
        if len(c) == 0:
            if overlap_steps:
                break
            continue
        overlap_steps += 1
        force_steps += int(c.normal_force[0] > 0)
    return force_steps, overlap_steps


# ---------------------------------------------------------------- binary collisions
@pytest.mark.parametrize("platform", PLATFORMS)
@pytest.mark.parametrize("zeta", [0.0, 0.3])
def test_linear_collision_matches_the_damped_oscillator(platform, zeta):
    """Head-on impact with F_N = max(K_N h + 2 zeta sqrt(m* K_N) h', 0).

    h(t) = (v/w_d) exp(-zeta w t) sin(w_d t), w = sqrt(K_N/m*), w_d = w sqrt(1 - zeta^2).
    Without damping the contact lasts pi/w_d and e = 1. With damping the force, which is
    never tensile, vanishes where K_N h + c h' = 0, i.e. at h'' = 0:
    tan(w_d t) = 2 a b/(a^2 - b^2) (a = zeta w, b = w_d), w_d t_F = pi - 2 arctan(beta),
    beta = zeta/sqrt(1 - zeta^2), and there h'(t_F) = -v exp(-beta (pi - 2 arctan beta))
    (cos - beta sin = -1 at that angle): the grains leave with e = exp(-beta (pi -
    2 arctan beta)). (The textbook e = exp(-zeta pi/sqrt(1 - zeta^2)) is for a dashpot
    allowed to pull.) The overlap then closes at constant speed: h(t_F)/(e v) later."""
    v = 0.02
    m_star = disk_mass() / 2
    w = math.sqrt(KN / m_star)
    wd = w * math.sqrt(1 - zeta**2)
    beta = zeta / math.sqrt(1 - zeta**2)
    theta = math.pi - 2 * math.atan(beta)
    t_force = theta / wd
    e_theory = math.exp(-beta * theta)
    h_end = (v / wd) * math.exp(-zeta * w * t_force) * math.sin(theta)
    t_overlap = t_force + h_end / (e_theory * v)
    dt = (math.pi / w) / 400
    st = two_disks([-v, 0.0], zeta=zeta, gap=0.5 * v * dt)  # touching after one step
    sim = Simulation(st, platform=platform, dt=dt, chunk=1)
    energy = []
    nf, nh = contact_duration(sim, 2000, energy)
    ke0 = 0.5 * disk_mass() * v * v / 2  # two disks at +-v/2
    if zeta == 0:  # elastic: kinetic + K_N h^2/2 conserved through the contact, O(dt^2)
        assert np.max(np.abs(np.array(energy) / ke0 - 1)) < 1e-4
    assert abs(nf * dt - t_force) <= 1.5 * dt, (nf * dt, t_force)
    assert abs(nh * dt - t_overlap) <= 1.5 * dt, (nh * dt, t_overlap)
    if zeta == 0:
        assert abs(nh * dt - math.pi / w) <= 1.5 * dt
    vel = sim.velocities()
    e = (vel[1, 0] - vel[0, 0]) / v
    assert e == pytest.approx(e_theory, rel=2e-3)
    assert np.all(sim.angular_velocities() == 0.0)
    assert st.contact_model.restitution == pytest.approx(e_theory, rel=1e-12)


def test_with_restitution_uses_the_linear_relation():
    cm = ContactModel.with_restitution(
        0.4, normal="linear", normal_stiffness=KN, tangential="linear"
    )
    beta = cm.damping_ratio / math.sqrt(1 - cm.damping_ratio**2)
    assert math.exp(-beta * (math.pi - 2 * math.atan(beta))) == pytest.approx(0.4, rel=1e-9)
    assert cm.restitution == pytest.approx(0.4, rel=1e-9)
    # the Hertz relation differs: the same e needs another damping ratio
    assert ContactModel.with_restitution(0.4).damping_ratio != pytest.approx(
        cm.damping_ratio, rel=1e-2
    )


@pytest.mark.parametrize("platform", PLATFORMS)
def test_oblique_sliding_impact_coulomb_cap_and_disk_rotation(platform):
    """Oblique impact, tangential speed large enough for the contact to slide throughout:
    the tangential impulse is mu times the normal one, and each disk spins up by
    l J_T / I with I = m R^2/2 (l = R - h/2 ~ R: 1 % tolerance covers h/R)."""
    mu = 0.3
    vn, vt = 0.02, 0.1  # slip at the contact point stays > 0 (3 mu (1+e) vn < vt)
    m = disk_mass()
    w = math.sqrt(KN / (m / 2))
    dt = (math.pi / w) / 400
    st = two_disks([-vn, vt], zeta=0.2, friction=mu, gap=0.5 * vn * dt)
    sim = Simulation(st, platform=platform, dt=dt, chunk=50)
    sim.run(1200)
    assert len(sim.contacts()) == 0
    v = sim.velocities()
    dvx = v[1, 0] - 0.5 * (-vn)
    dvy = v[1, 1] - 0.5 * vt
    j_n, j_t = m * dvx, m * dvy  # impulses on disk 1 (normal ~ x over the impact)
    assert j_n > 0 and j_t < 0
    assert abs(j_t) / j_n == pytest.approx(mu, rel=5e-3)
    om = sim.angular_velocities()
    inertia = 0.5 * m * R * R
    # disk 1 at +x receives -J_T along y at its contact point (-R, 0): torque (-R) x J_T
    # about z = (-R)(j_t) -> omega_1 = -R j_t / I > 0; disk 0 the opposite force at (+R, 0)
    assert om[1] == pytest.approx(-R * j_t / inertia, rel=1e-2)
    assert om[0] == pytest.approx(om[1], rel=1e-9)
    # momentum exactly, angular momentum (orbital + spin) to round-off
    np.testing.assert_allclose(v.sum(axis=0), [0.0, 0.0], atol=1e-15)
    x = sim.positions()
    lz = np.sum(m * (x[:, 0] * v[:, 1] - x[:, 1] * v[:, 0])) + np.sum(inertia * om)
    x0, v0 = st.position, st.velocity
    lz0 = np.sum(m * (x0[:, 0] * v0[:, 1] - x0[:, 1] * v0[:, 0]))
    assert lz == pytest.approx(lz0, rel=1e-9)


# ---------------------------------------------------------------- packings
def compressed_packing(n=40, friction=0.3, seed=3, kappa=1e3):
    """A 2D packing compressed to P = K_N/kappa with friction, then agitated."""
    cm = ContactModel.linear(KN, friction=0.0, damping_ratio=0.5)
    gas = granular_gas_2d(
        n, cm, 0.45, diameter=2 * R, polydispersity=0.3, seed=seed, materials=Materials.disks(RHO_A)
    )
    p = KN / kappa
    sim = Simulation(gas, platform="Numba", loading=Loading.isotropic(p, 5e-2, dimension=2))
    sim.run_until(
        lambda s: len(s.contacts()) > 1.5 * n and s.pressure() > 0.8 * p,
        max_steps=400_000,
        check_every=2000,
    )
    sim.set_friction(friction)
    sim.run(2000)
    st = sim.state()
    assert len(st.contacts) > n
    return st


@pytest.fixture(scope="module")
def packing():
    st = compressed_packing()
    rng = np.random.default_rng(0)
    st.velocity = rng.normal(scale=0.01, size=(st.n, 2))
    st.angular_velocity = rng.normal(scale=20.0, size=st.n)
    return st


@pytest.mark.parametrize("platform", PLATFORMS)
def test_planarity_is_exactly_preserved(packing, platform):
    """With friction, damping, servo and rebuilds, the z positions, z velocities, z forces
    and the x, y angular velocities and torques stay exactly 0 (IEEE zeros, not small)."""
    ld = Loading.mixed([("stress", KN / 1e3), ("strain_rate", 1.0)])
    sim = Simulation(packing, platform=platform, loading=ld, chunk=25, skin=0.002 * R)
    sim.run(1000)
    assert sim.rebuilds >= 1
    d = sim.backend.pull()
    assert len(sim.contacts()) > packing.n and sim.contacts().sliding.any()
    for name, a in (
        ("x_z", d.x[:, 2]),
        ("v_z", d.v[:, 2]),
        ("F_z", d.force[:, 2]),
        ("w_xy", d.w[:, :2]),
        ("T_xy", d.torque[:, :2]),
        ("Fc_z", d.fc[:, 2]),
        ("rb_z", d.rb[:, 2]),
    ):
        assert np.all(a == 0.0), name
    assert np.abs(d.w[:, 2]).max() > 0 and np.abs(d.torque[:, 2]).max() > 0
    assert sim.positions().shape == (packing.n, 2)
    assert sim.angular_velocities().shape == (packing.n,)


#: CPU is marked slow, as in test_backends_agree: a new OpenMM Context per rebuild (about 5 s
#: here), and CPU = Reference is checked on its own by
#: test_openmm_backend.py::test_reference_and_cpu_agree
@pytest.mark.parametrize("platform", ["Reference", pytest.param("CPU", marks=pytest.mark.slow)])
def test_openmm_and_numba_2d_runs_agree(packing, platform):
    """The same 2D run (servo on axis 1, strain rate on axis 2, rebuilds, friction switched
    on mid-run) on OpenMM and Numba, as the 3D test_backends_agree."""
    st = packing.copy()
    st.contact_model.friction = 0.0
    ld = Loading.biaxial(KN / 1e3, 2.0)
    runs = numba_and_openmm_agree(st, ld, platform, skin=0.002 * R, spins=True)
    a, b = runs["Numba"], runs[platform]
    np.testing.assert_allclose(b.stress(), a.stress(), rtol=0, atol=1e-8 * np.abs(a.stress()).max())


@pytest.mark.parametrize("loading", ["fixed", "strained"])
def test_energy_balance_2d(packing, loading):
    """Work of the cell = change of (kinetic + elastic) energy + dissipated energy, 1 %
    (kinetic energy with I = m R^2/2, elastic K_N h^2/2 + |F_T|^2/(2 K_T))."""
    st = packing.copy()
    st.velocity *= 5
    st.angular_velocity *= 5
    ld = (
        Loading.fixed(2)
        if loading == "fixed"
        else Loading.mixed([("strain_rate", 3.0), ("strain_rate", -1.5)])
    )
    sim = Simulation(st, platform="Numba", loading=ld)
    # kinetic energy from the state, independently of the engine
    ke0 = 0.5 * np.sum(st.mass * np.sum(st.velocity**2, axis=1)) + 0.5 * np.sum(
        0.5 * st.mass * st.radius**2 * st.angular_velocity**2
    )
    assert sim.kinetic_energy() == pytest.approx(ke0, rel=1e-12)
    e0 = sim.kinetic_energy() + sim.elastic_energy()
    sim.run(8000)
    e1 = sim.kinetic_energy() + sim.elastic_energy()
    work, diss = sim.cell_work, sim.dissipated_energy
    assert diss > 0.3 * ke0  # most of the agitation is dissipated
    if loading == "strained":
        assert abs(work) > 0.3 * ke0
    balance = e1 - e0 + diss - work
    assert abs(balance) < 0.01 * (diss + abs(work)), (e0, e1, diss, work)


def test_objectivity_in_the_plane():
    """A rigid rotation (angle about z) of a non-periodic cluster rotates the forces,
    velocities and positions and leaves the spins unchanged."""
    rng = np.random.default_rng(3)
    n = 10
    x = np.zeros((n, 2))
    for k in range(1, n):
        while True:
            a = rng.uniform(0, 2 * np.pi)
            p = x[rng.integers(k)] + 2 * R * (1 - 2e-3) * np.array([np.cos(a), np.sin(a)])
            if np.all(np.linalg.norm(x[:k] - p, axis=1) > 2 * R * (1 - 4e-3)):
                x[k] = p
                break
    box = 40 * R
    c = np.full(2, box / 2)
    x += c
    v = rng.normal(scale=2e-3, size=(n, 2))
    w = rng.normal(scale=300.0, size=n)
    phi = 0.7
    q = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
    cm = ContactModel.linear(KN, friction=0.3, damping_ratio=0.2)

    def run(pos, vel):
        s = State(
            radius=np.full(n, R),
            position=pos,
            cell=np.diag([box, box]),
            velocity=vel,
            angular_velocity=w,
            contact_model=cm,
            dimension=2,
        )
        sim = Simulation(s, platform="Numba", dt=2e-8)
        sim.run(150)
        return sim

    a = run(x, v)
    b = run((x - c) @ q.T + c, v @ q.T)
    fa, fb = a.contacts(), b.contacts()
    assert len(fa) >= 5
    np.testing.assert_allclose(
        (a.positions() - c) @ q.T + c, b.positions(), rtol=0, atol=1e-12 * box
    )
    np.testing.assert_allclose(
        a.velocities() @ q.T, b.velocities(), rtol=0, atol=1e-8 * np.abs(a.velocities()).max()
    )
    np.testing.assert_allclose(
        a.angular_velocities(),
        b.angular_velocities(),
        rtol=0,
        atol=1e-8 * np.abs(a.angular_velocities()).max(),
    )
    np.testing.assert_array_equal(fa.pairs, fb.pairs)
    np.testing.assert_allclose(
        fa.force[:, :2] @ q.T, fb.force[:, :2], rtol=0, atol=1e-8 * np.abs(fa.force).max()
    )
    assert np.abs(fa.tangential_force).max() > 1e-3 * np.abs(fa.force).max()


def test_exact_restart_through_a_2d_file(packing, tmp_path):
    """2N steps == N steps, save (2D file), load, N steps, under a moving cell."""
    n = 300
    ld = Loading.mixed([("stress", KN / 1e3), ("strain_rate", 0.5)])
    a = Simulation(packing, platform="Numba", loading=ld)
    a.run(2 * n)
    b = Simulation(packing, platform="Numba", loading=ld)
    b.run(n)
    assert b.contacts().sliding.any()
    save_state(b.state(), tmp_path / "half.h5")
    with h5py.File(tmp_path / "half.h5") as f:
        assert int(f.attrs["dimension"]) == 2
        assert f["grains/position"].shape == (packing.n, 2)
        assert f["contacts/tangential_force"].shape[1] == 2
    half = load_state(tmp_path / "half.h5")
    assert half.dimension == 2
    c = Simulation(half, platform="Numba", dt=b.dt, loading=ld)
    c.run(n)
    d = c.positions() - a.positions()
    d -= np.rint(d / a.lengths) * a.lengths
    assert np.max(np.abs(d)) <= 1e-12 * np.max(np.abs(a.positions()))
    np.testing.assert_allclose(
        c.velocities(), a.velocities(), rtol=0, atol=1e-8 * np.abs(a.velocities()).max()
    )
    np.testing.assert_allclose(
        c.angular_velocities(),
        a.angular_velocities(),
        rtol=0,
        atol=1e-8 * np.abs(a.angular_velocities()).max(),
    )
    np.testing.assert_allclose(c.lengths, a.lengths, rtol=1e-14)
    assert c.step_count == a.step_count


# ---------------------------------------------------------------- stress, loadings
def test_stress_of_a_hand_built_configuration():
    """sigma = (1/A) sum_c f_c (x) r_c (N/m) with f = K_N h n (at rest), A = L1 L2 of a
    rectangular cell, computed here from the positions."""
    L = np.array([12 * R, 9 * R])
    x = np.array(
        [
            [3 * R, 3 * R],
            [4.99 * R, 3.1 * R],
            [3.05 * R, 4.98 * R],
            [11 * R, 7 * R],
            [12.99 * R, 7.1 * R],
        ]
    )  # last pair across x = L1
    cm = ContactModel.linear(KN, friction=0.3, damping_ratio=0.5)
    st = State(radius=np.full(5, R), position=x, cell=np.diag(L), contact_model=cm, dimension=2)
    sim = Simulation(st, platform="Numba")
    sig = np.zeros((2, 2))
    nc = 0
    e_el = 0.0
    for i in range(5):
        for j in range(i + 1, 5):
            r = x[j] - x[i]
            r -= np.rint(r / L) * L
            h = 2 * R - np.linalg.norm(r)
            if h > 0:
                nc += 1
                f = KN * h * r / np.linalg.norm(r)
                sig += np.outer(f, r)
                e_el += 0.5 * KN * h * h
    sig /= L[0] * L[1]
    assert nc == 3
    assert sim.elastic_energy() == pytest.approx(e_el, rel=1e-12)
    np.testing.assert_allclose(sim.stress(), sig, rtol=1e-12, atol=1e-12 * np.abs(sig).max())
    assert sim.pressure() == pytest.approx(np.trace(sig) / 2, rel=1e-12)
    assert sim.volume == pytest.approx(L[0] * L[1], rel=1e-15)
    net = sim.contacts()
    assert net.dimension == 2 and net.volume == pytest.approx(L[0] * L[1])
    np.testing.assert_allclose(
        net.stress()[:2, :2], sig, rtol=1e-12, atol=1e-12 * np.abs(sig).max()
    )
    assert sim.state().extras["cell/stress"].shape == (2, 2)


def test_isotropic_2d_compression_reaches_its_target_and_equilibrium():
    """Stress targets on axes 1 and 2 (N/m): the servo brings a gas to P and equilibrium;
    the packing fraction is the disks' area over the cell area."""
    cm = ContactModel.linear(KN, friction=0.3, damping_ratio=0.5)
    gas = granular_gas_2d(40, cm, 0.4, diameter=2 * R, polydispersity=0.3, seed=5)
    p = KN / 1e3
    sim = Simulation(gas, platform="Numba", loading=Loading.isotropic(p, 1e-2, dimension=2))
    rep = sim.equilibrate(400_000, stress_tol=1e-2, force_tol=1e-2, kinetic_tol=1e-5)
    assert rep.ok, rep
    sig = sim.stress()
    np.testing.assert_allclose(np.diag(sig), [p, p], rtol=1e-2)
    st = sim.state()
    assert st.solid_fraction == pytest.approx(
        np.sum(np.pi * st.radius**2) / np.prod(sim.lengths), rel=1e-14
    )
    assert 0.75 < st.solid_fraction < 0.9
    assert sim.dimensionless()["kappa"] == pytest.approx(1e3, rel=2e-2)


def test_a_2d_simulation_refuses_out_of_plane_loadings():
    st = two_disks([-0.01, 0.0])
    with pytest.raises(ValueError, match="axis 3"):
        Simulation(st, platform="Numba", loading=Loading.isotropic(10.0))
    sim = Simulation(st, platform="Numba", loading=Loading.fixed())  # z rate 0: accepted
    with pytest.raises(ValueError, match="axis 3"):
        sim.set_loading(Loading.oedometric(1.0, axis=2))
    with pytest.raises(ValueError, match="3 axes"):
        Simulation(two_disks_3d(), platform="Numba", loading=Loading.biaxial(10.0, 1.0))


def two_disks_3d():
    return State(
        radius=[R, R],
        position=[[5 * R, 5 * R, 5 * R], [8 * R, 5 * R, 5 * R]],
        cell=np.diag([BOX] * 3),
    )


# ---------------------------------------------------------------- files and errors
def test_2d_state_file_round_trip(packing, tmp_path):
    st = packing.copy()
    st.extras["cell/stress"] = np.array([[1.0, 0.1], [0.1, 2.0]])
    save_state(st, tmp_path / "s.h5")
    with h5py.File(tmp_path / "s.h5") as f:
        assert int(f.attrs["dimension"]) == 2
        assert f["grains/angular_velocity"].shape == (st.n,)
        assert f["cell/matrix"].shape == (2, 2)
        assert "young_modulus" not in f["materials"]
        g = f["contact_model"].attrs
        assert g["normal"] == "linear" and float(g["normal_stiffness"]) == KN
    t = load_state(tmp_path / "s.h5")
    assert t.dimension == 2
    for name in ("radius", "position", "velocity", "angular_velocity", "cell"):
        np.testing.assert_array_equal(getattr(t, name), getattr(st, name))
    np.testing.assert_array_equal(t.contacts.image, st.contacts.image)
    np.testing.assert_array_equal(t.contacts.tangential_force, st.contacts.tangential_force)
    assert t.contact_model == st.contact_model
    np.testing.assert_array_equal(t.materials.density, [RHO_A])
    np.testing.assert_array_equal(t.mass, RHO_A * np.pi * st.radius**2)
    np.testing.assert_array_equal(t.inertia, 0.5 * t.mass * st.radius**2)


def _write_2d(path, **override):
    n = 2
    data = {
        "grains/radius": np.full(n, R),
        "grains/position": [[5 * R, 5 * R], [8 * R, 5 * R]],
        "grains/angular_velocity": np.zeros(n),
        "materials/density": [RHO_A],
        "cell/matrix": np.diag([BOX, BOX]),
    }
    data.update(override)
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "openmm-gran/state"
        f.attrs["version"] = 1
        f.attrs["dimension"] = 2
        for k, v in data.items():
            if v is not None:
                f.create_dataset(k, data=np.asarray(v))
        g = f.create_group("contact_model")
        g.attrs["normal"] = "linear"
        g.attrs["normal_stiffness"] = KN
        g.attrs["tangential"] = "linear"
        g.attrs["tangential_ratio"] = 0.5


@pytest.mark.parametrize(
    "field,value",
    [
        ("grains/position", np.zeros((2, 3))),
        ("grains/angular_velocity", np.zeros((2, 3))),
        ("cell/matrix", np.diag([BOX] * 3)),
        ("grains/velocity", np.zeros((2, 3))),
    ],
)
def test_bad_2d_file_shapes_name_the_field(tmp_path, field, value):
    p = tmp_path / "bad.h5"
    _write_2d(p, **{field: value})
    with pytest.raises(StateError, match=f"{field}.*dimension = 2"):
        load_state(p)


def test_minimal_2d_file_loads_and_runs(tmp_path):
    p = tmp_path / "ok.h5"
    _write_2d(p)
    st = load_state(p)
    assert st.dimension == 2 and st.contact_model.normal == "linear"
    assert np.isnan(st.materials.young_modulus).all()
    Simulation(st, platform="Numba").run(10)


def test_bad_2d_states_are_refused_with_a_clear_message():
    good = two_disks([-0.01, 0.0])
    bad = good.copy()
    bad.position = np.zeros((2, 3))
    with pytest.raises(StateError, match=r"grains/position has shape \(2, 3\).*2D"):
        bad.validate()
    bad = good.copy()
    bad.contact_model = ContactModel()  # Hertz
    with pytest.raises(StateError, match="normal 'linear'"):
        bad.validate()
    with pytest.raises(StateError, match="mindlin"):
        ContactModel(normal="linear", normal_stiffness=KN).validate()
    with pytest.raises(StateError, match="normal_stiffness"):
        ContactModel(normal="linear", tangential="linear").validate()
    bad = good.copy()
    bad.contact_model.tangential_ratio = 0.0  # Mindlin's ratio needs E, nu
    with pytest.raises(StateError, match="young_modulus is required"):
        bad.validate()
    with pytest.raises(StateError, match="dimension"):
        State(radius=[R], position=[[0, 0]], cell=np.eye(2), dimension=4)


# ---------------------------------------------------------------- measures, packing
def test_rattlers_of_disks():
    """Frictionless disks need 3 contacts (d + 1), frictional ones 2; removal is iterative.
    Grain 0 has 3 contacts (1, 2, 3); 1-2-3 form a triangle: 1, 2, 3 have 3 contacts each
    frictionless. Grain 4 touches only 3 and 5; 5 touches only 4."""
    pairs = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [2, 3], [1, 3], [3, 4], [4, 5]])
    fr = rattlers(pairs, 6, frictionless=True, dimension=2)
    np.testing.assert_array_equal(fr, [False, False, False, False, True, True])
    fc = rattlers(pairs, 6, frictionless=False, dimension=2)
    # frictional: 5 has 1 contact -> removed, then 4 has 1 -> removed
    np.testing.assert_array_equal(fc, [False, False, False, False, True, True])
    # the 3D frictionless rule (4 contacts) would remove everything
    assert rattlers(pairs, 6, frictionless=True).all()
    m = coordination_measures(pairs, 6, frictionless=True, dimension=2)
    assert m["z_star"] == pytest.approx(2 * 6 / 4)


def test_granular_gas_2d_has_no_overlaps_and_the_requested_sizes():
    cm = ContactModel.linear(KN)
    g = granular_gas_2d(150, cm, 0.45, diameter=2 * R, polydispersity=0.3, seed=1, aspect_ratio=1.5)
    assert g.dimension == 2 and g.position.shape == (150, 2)
    L = g.lengths
    assert L[1] / L[0] == pytest.approx(1.5)
    assert np.pi * np.sum(g.radius**2) / (L[0] * L[1]) == pytest.approx(0.45)
    assert g.radius.min() >= 0.7 * R and g.radius.max() <= 1.3 * R
    assert g.radius.max() / g.radius.min() > 1.7  # 1.3/0.7 = 13/7
    d = g.position[:, None, :] - g.position[None, :, :]
    d -= np.rint(d / L) * L
    dist = np.linalg.norm(d, axis=-1) + np.eye(150) * 1e9
    assert np.all(dist >= g.radius[:, None] + g.radius[None, :])
    assert np.all((g.position >= 0) & (g.position < L))


def test_gran_info_and_gran_run_on_a_2d_file(packing, tmp_path):
    """`gran info --json` gives the 2D measures (P = tr sigma / 2 in N/m from K_N h, Phi
    from areas, rattlers with the disk rule); `gran run` writes 3D-layout frames, z = 0."""
    import json
    import subprocess
    import sys

    save_state(packing, tmp_path / "p.h5")
    out = subprocess.run(
        [sys.executable, "-m", "openmm_gran", "info", str(tmp_path / "p.h5"), "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    info = json.loads(out.stdout)
    assert info["dimension"] == 2
    x, L, r = packing.position, packing.lengths, packing.radius
    d = x[None] - x[:, None]
    d -= np.rint(d / L) * L
    dist = np.linalg.norm(d, axis=-1)
    h = np.where(np.triu(np.ones((packing.n,) * 2, bool), 1), r[:, None] + r[None] - dist, 0)
    iu = np.nonzero(h > 0)
    fn = KN * h[iu]
    p_normal = np.sum(fn * dist[iu]) / (2 * L[0] * L[1])  # tr(sum f_n r)/(2A)
    assert info["n_contacts"] == len(fn)
    assert info["pressure"] == pytest.approx(p_normal, rel=1e-9)  # tangential: no trace
    assert info["solid_fraction"] == pytest.approx(np.pi * np.sum(r**2) / (L[0] * L[1]))
    assert info["kappa"] == pytest.approx(KN / p_normal, rel=1e-9)
    assert info["rattler_min_contacts"] == 2
    subprocess.run(
        [
            sys.executable,
            "-m",
            "openmm_gran",
            "run",
            str(tmp_path / "p.h5"),
            "--out",
            str(tmp_path / "r.h5"),
            "--steps",
            "100",
            "--every",
            "50",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    with h5py.File(tmp_path / "r.h5") as f:
        assert f["trajectory/position"].shape == (3, packing.n, 3)
        assert np.all(f["trajectory/position"][:, :, 2] == 0)
        assert np.all(f["trajectory/angular_velocity"][:, :, :2] == 0)
        np.testing.assert_array_equal(f["trajectory/position"][0, :, :2], packing.position)
    assert load_state(tmp_path / "r.h5").dimension == 2


def test_frozen_contact_list_and_impulses_in_2d(packing, tmp_path):
    """The frozen list survives a 2D file; impulses (N, 2) and angular impulses (N,)
    change v by J/m and omega by J_w/(m R^2/2) exactly."""
    sim = Simulation(packing, platform="Numba")
    nf = sim.freeze_contacts(True)
    assert nf == len(sim.contacts())
    st = sim.state()
    assert st.extras["contacts/frozen_image"].shape == (nf, 2)
    save_state(st, tmp_path / "f.h5")
    again = Simulation(load_state(tmp_path / "f.h5"), platform="Numba")
    assert again.contacts_frozen
    np.testing.assert_array_equal(again._frozen[2][:, 2], 0)
    rng = np.random.default_rng(2)
    j = rng.normal(scale=1e-9, size=(packing.n, 2))
    jw = rng.normal(scale=1e-12, size=packing.n)
    v0, w0 = sim.velocities(), sim.angular_velocities()
    sim.apply_impulses(j, jw)
    m = RHO_A * np.pi * packing.radius**2
    np.testing.assert_allclose(sim.velocities() - v0, j / m[:, None], rtol=1e-9)
    np.testing.assert_allclose(
        sim.angular_velocities() - w0, jw / (0.5 * m * packing.radius**2), rtol=1e-9
    )
    with pytest.raises(ValueError, match=rf"shape \({packing.n}, 2\)"):
        sim.apply_impulses(np.zeros((packing.n, 3)))


def test_linear_law_is_dimension_independent_spheres():
    """The linear law in 3D (LAMMPS' hooke): a head-on sphere collision has the restitution
    exp(-beta (pi - 2 arctan beta)) of the damped oscillator too (derivation above)."""
    zeta, v = 0.2, 0.02
    r = R
    m = 2500.0 * 4 / 3 * math.pi * r**3
    w = math.sqrt(KN / (m / 2))
    dt = (math.pi / w) / 400
    beta = zeta / math.sqrt(1 - zeta**2)
    c = BOX / 2
    gap = 0.5 * v * dt
    st = State(
        radius=[r, r],
        position=[[c - r - gap / 2, c, c], [c + r + gap / 2, c, c]],
        cell=np.diag([BOX] * 3),
        velocity=[[v / 2, 0, 0], [-v / 2, 0, 0]],
        contact_model=ContactModel.linear(KN, friction=0.3, damping_ratio=zeta),
    )
    sim = Simulation(st, platform="Numba", dt=dt)
    sim.run(800)
    assert len(sim.contacts()) == 0
    vel = sim.velocities()
    assert (vel[1, 0] - vel[0, 0]) / v == pytest.approx(
        math.exp(-beta * (math.pi - 2 * math.atan(beta))), rel=2e-3
    )


def test_summary_of_a_2d_state(packing):
    """measures.summary in 2D: Phi from areas, P = tr sigma / 2 (N/m), and the 2D form of
    Eq. 6, P = z Phi <F_N>/(pi a) (from (1/2A) sum F_N |r| with |r| ~ a, N/A = 4 Phi/(pi
    a^2)), which a polydisperse packing meets to a few per cent."""
    from openmm_gran.analysis.measures import summary
    from openmm_gran.analysis.network import contacts_of_state

    s = summary(packing)
    net = contacts_of_state(packing)
    assert net.dimension == 2 and np.all(net.branch[:, 2] == 0)
    f = net.force[:, :2]
    sig = np.einsum("ca,cb->ab", f, net.branch[:, :2]) / np.prod(packing.lengths)
    net_p = np.trace(sig) / 2
    assert s["pressure"] == pytest.approx(net_p, rel=1e-12)
    assert s["phi"] == pytest.approx(
        np.pi * np.sum(packing.radius**2) / np.prod(packing.lengths), rel=1e-14
    )
    assert s["pressure_eq6"] == pytest.approx(net_p, rel=5e-2)
    assert s["axis"] == 1 and s["stress_ratio"] == pytest.approx(sig[0, 0] / sig[1, 1])
