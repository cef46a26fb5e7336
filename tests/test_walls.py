"""Walls against theory: a sphere on a floor (Hertz sphere-plane impact, restitution, the
2/7 law of a sliding sphere), walls at rest, moving and stress-controlled, the refusals,
the file items and the bit-exact resume. Closed forms are computed here, independently of
the engine (docs/ENGINE.md "Walls")."""

from __future__ import annotations

import math

import h5py
import numpy as np
import pytest
from scipy.integrate import quad, solve_ivp

from openmm_gran.engine.cell import Loading
from openmm_gran.engine.simulation import Simulation
from openmm_gran.engine.walls import Walls
from openmm_gran.errors import StateError
from openmm_gran.files import state_file as io
from openmm_gran.state.state import ContactModel, State

R = 1e-3  # m
E, NU, RHO = 70e9, 0.3, 2500.0
G = 9.81
BOX = 1e-2  # m


def mass(r=R):
    return RHO * 4.0 / 3.0 * math.pi * r**3


def hertz_constant(r=R, e_wall=E, nu_wall=NU):
    """k_H = (4/3) E* sqrt(R) of a sphere on a plane (R* = R)."""
    estar = 1.0 / ((1 - NU**2) / E + (1 - nu_wall**2) / e_wall)
    return 4.0 / 3.0 * estar * math.sqrt(r)


def sphere_on_floor(
    z,
    v=(0, 0, 0),
    w=(0, 0, 0),
    gravity=(0, 0, -G),
    friction=0.3,
    damping=0.0,
    walls=None,
    materials=None,
    **kw,
) -> State:
    walls = walls or Walls([2], [0.0], [1], [0])
    return State(
        radius=[R],
        position=[[BOX / 2, BOX / 2, z]],
        cell=np.diag([BOX] * 3),
        velocity=[list(v)],
        angular_velocity=[list(w)],
        materials=materials,
        contact_model=ContactModel(friction=friction, damping_ratio=damping, **kw),
        gravity=None if gravity is None else np.array(gravity, float),
        periodic=np.array([True, True, False]),
        walls=walls,
    )


def run_while(sim, cond, chunk, limit):
    n = 0
    while cond(sim):
        sim.run(chunk)
        n += chunk
        assert n < limit, "did not happen in the expected time"
    return n


# ------------------------------------------------------------------ the drop
def test_drop_impact_speed_hertz_contact_and_rebound():
    """A sphere dropped from a gap H on a floor: impact speed sqrt(2gH); the Hertz
    sphere-plane collision (zeta = 0): peak overlap (5 m v^2/(4 k_H))^(2/5), contact time
    2 (h_max/v) int_0^1 dx/sqrt(1 - x^(5/2)); rebound to the height H."""
    H = 2e-4
    m, kh = mass(), hertz_constant()
    v_in = math.sqrt(2 * G * H)
    h_max = (5 * m * v_in**2 / (4 * kh)) ** 0.4
    t_c = 2 * h_max / v_in * quad(lambda x: 1 / math.sqrt(1 - x**2.5), 0, 1)[0]
    dt = t_c / 200
    sim = Simulation(sphere_on_floor(R + H), platform="Numba", dt=dt, chunk=2000)
    t_fall = math.sqrt(2 * H / G)
    sim.run(int(0.99 * t_fall / dt))
    assert sim.wall_forces()[0] == 0.0
    while sim.wall_forces()[0] == 0.0:
        v_before = -sim.velocities()[0, 2]
        sim.run(1)
    assert v_before == pytest.approx(v_in, rel=2e-4)
    steps, zmin = 1, sim.positions()[0, 2]
    while sim.wall_forces()[0] > 0.0:
        sim.run(1)
        steps += 1
        zmin = min(zmin, sim.positions()[0, 2])
    assert R - zmin == pytest.approx(h_max, rel=2e-3)
    assert steps * dt == pytest.approx(t_c, rel=1.5e-2)  # dt = t_c/200 resolution
    sim.chunk = 500
    run_while(sim, lambda s: s.velocities()[0, 2] > 0, 500, 10**6)
    assert sim.positions()[0, 2] - R == pytest.approx(H, rel=1e-4)


def hertz_restitution(zeta):
    """e of the dimensionless Hertz collision h'' = -max(h^1.5 + 2 zeta sqrt(1.5) h^0.25
    h', 0) from h = 0, h' = 1, integrated here (unit m* and k_H)."""

    def rhs(t, y):
        h, u = y
        f = max(h**1.5 + 2 * zeta * math.sqrt(1.5) * max(h, 0) ** 0.25 * u, 0.0) if h > 0 else 0.0
        return [u, -f]

    def out(t, y):
        return y[0] + 1e-12 if t > 1e-3 else 1.0

    out.terminal = True
    sol = solve_ivp(rhs, (0, 50), [0, 1], events=out, rtol=1e-11, atol=1e-13, max_step=1e-3)
    return -sol.y[1, -1]


@pytest.mark.parametrize("zeta", [0.1, 0.4])
def test_restitution_hertz_sphere_on_plane(zeta):
    """Normal impact without gravity: v_out/v_in is the damped Hertz oscillator's e."""
    v0 = 0.2
    m, kh = mass(), hertz_constant()
    h_max = (5 * m * v0**2 / (4 * kh)) ** 0.4
    dt = h_max / v0 / 100
    sim = Simulation(
        sphere_on_floor(R + 0.02 * h_max, v=(0, 0, -v0), gravity=None, damping=zeta),
        platform="Numba",
        dt=dt,
        chunk=20,
    )
    run_while(sim, lambda s: s.wall_forces()[0] == 0, 1, 10)
    run_while(sim, lambda s: s.wall_forces()[0] > 0, 20, 10**5)
    e = sim.velocities()[0, 2] / v0
    assert e == pytest.approx(hertz_restitution(zeta), rel=3e-3)


def test_restitution_linear_law():
    """Linear law (K_N constant): e = exp(-beta (pi - 2 arctan beta)), beta = zeta /
    sqrt(1 - zeta^2) (the no-tension rule ends the force where K_N h + F_d = 0)."""
    zeta, kn, v0 = 0.3, 1e5, 0.1
    beta = zeta / math.sqrt(1 - zeta**2)
    e_th = math.exp(-beta * (math.pi - 2 * math.atan(beta)))
    dt = math.sqrt(mass() / kn) / 200
    st = sphere_on_floor(
        R + v0 * dt * 0.5,
        v=(0, 0, -v0),
        gravity=None,
        damping=zeta,
        normal="linear",
        normal_stiffness=kn,
        tangential="linear",
        tangential_ratio=0.8,
    )
    sim = Simulation(st, platform="Numba", dt=dt, chunk=10)
    run_while(sim, lambda s: s.positions()[0, 2] > R, 1, 100)
    run_while(sim, lambda s: s.positions()[0, 2] < R, 10, 10**5)
    # first order in dt: -1.0e-3, -5.1e-4, -2.5e-4 at dt = T/100, T/200, T/400
    assert sim.velocities()[0, 2] / v0 == pytest.approx(e_th, rel=1e-3)


# ------------------------------------------------------------------ the 2/7 law
@pytest.mark.parametrize("mu", [0.2, 0.5])
def test_sliding_then_rolling_two_sevenths_law(mu):
    """A sphere launched without spin along a floor slides with deceleration mu g, then
    rolls at 5/7 of its initial speed (angular momentum about the contact point)."""
    v0 = 0.1
    m, kh = mass(), hertz_constant()
    h_eq = (m * G / kh) ** (2 / 3)
    kn = 1.5 * kh * math.sqrt(h_eq)
    dt = 2 * math.pi * math.sqrt(m / kn) / 60
    sim = Simulation(
        sphere_on_floor(R - h_eq, v=(v0, 0, 0), friction=mu, damping=0.5),
        platform="Numba",
        dt=dt,
        chunk=1000,
    )
    t_roll = 2 * v0 / (7 * mu * G)
    sim.run(int(0.5 * t_roll / dt))
    # sliding: v = v0 - mu g t, omega R = (5/2) mu g t
    t = sim.time
    assert sim.velocities()[0, 0] == pytest.approx(v0 - mu * G * t, rel=2e-3)
    assert sim.angular_velocities()[0, 1] * R == pytest.approx(2.5 * mu * G * t, rel=2e-3)
    sim.run(int(1.5 * t_roll / dt))
    v = sim.velocities()[0, 0]
    assert v == pytest.approx(5 / 7 * v0, rel=1e-3)
    # rolling: the contact point at rest (lever arm R - h/2)
    h = R - sim.positions()[0, 2]
    slip = v - sim.angular_velocities()[0, 1] * (R - h / 2)
    assert abs(slip) < 1e-3 * v0


# ------------------------------------------------------------------ at rest
def test_stack_at_rest_floor_carries_the_weight():
    """A vertical stack of 5 spheres (several radii) at rest on a floor: the floor
    carries m g summed over the stack, each contact the weight of the spheres above."""
    radii = np.array([1.0, 0.8, 1.2, 0.9, 1.0]) * R
    z = np.cumsum(2 * radii) - radii - 1e-9 * np.arange(1, 6)
    n = len(radii)
    st = State(
        radius=radii,
        position=np.c_[np.full(n, BOX / 2), np.full(n, BOX / 2), z],
        cell=np.diag([BOX, BOX, 4 * BOX]),
        contact_model=ContactModel(friction=0.3, damping_ratio=0.7),
        gravity=np.array([0, 0, -G]),
        periodic=np.array([True, True, False]),
        walls=Walls([2], [0.0], [1], [0]),
    )
    sim = Simulation(st, platform="Numba")
    weights = st.mass * G
    sim.run(40000)
    assert sim.wall_forces()[0] == pytest.approx(weights.sum(), rel=1e-6)
    c = sim.contacts()
    order = np.argsort(c.pairs[:, 0])
    above = [weights[k + 1 :].sum() for k in c.pairs[order, 0]]
    np.testing.assert_allclose(c.normal_force[order], above, rtol=1e-6)
    # the horizontal position of the stack is untouched (exact symmetry)
    np.testing.assert_array_equal(sim.positions()[:, :2], st.position[:, :2])


def test_moving_wall_carries_a_sphere():
    """A floor moving up at a prescribed speed: its position is p0 + n v dt, and a sphere
    resting on it ends up moving with it; the wall's work is the energy it gave."""
    m, kh = mass(), hertz_constant()
    h_eq = (m * G / kh) ** (2 / 3)
    vw = 1e-3
    st = sphere_on_floor(R - h_eq, damping=0.7, walls=Walls([2], [0.0], [1], [0], velocity=[vw]))
    sim = Simulation(st, platform="Numba")
    n = 20000
    sim.run(n)
    p = sim.wall_positions()[0]
    assert p == pytest.approx(n * vw * sim.dt, rel=1e-12)
    assert sim.velocities()[0, 2] == pytest.approx(vw, rel=1e-3)
    assert sim.positions()[0, 2] - p == pytest.approx(R - h_eq, rel=1e-5)
    # energy: kinetic + elastic + dissipated = work of the wall + work of gravity
    e_el = 0.4 * kh * (R - (sim.positions()[0, 2] - p)) ** 2.5
    total = sim.kinetic_energy() + e_el + sim.dissipated_energy
    assert total == pytest.approx(sim.wall_work + sim.gravity_work, rel=1e-6)
    assert sim.gravity_work == pytest.approx(
        -m * G * (sim.positions()[0, 2] - st.position[0, 2]), rel=1e-9
    )


def test_stress_controlled_wall_reaches_its_stress():
    """A sphere between a floor and a stress-controlled lid (no gravity): the lid's force
    reaches sigma* A, the floor carries the same force, and each overlap is Hertz's
    (F/k_H)^(2/3)."""
    L = 4 * R
    sigma = 2e4
    area = L * L
    F = sigma * area
    h = (F / hertz_constant()) ** (2 / 3)
    walls = Walls([2, 2], [0.0, 2 * R + 5e-6], [1, -1], [0, 0], stress=[np.nan, sigma])
    st = State(
        radius=[R],
        position=[[L / 2, L / 2, R + 1e-6]],
        cell=np.diag([L, L, L]),
        contact_model=ContactModel(friction=0.3, damping_ratio=0.7),
        periodic=np.array([True, True, False]),
        walls=walls,
    )
    sim = Simulation(st, platform="Numba", loading=Loading.fixed(), chunk=50)
    sim.loading = Loading(max_inertial_number=1e-2)
    sim.run(60000)
    f = sim.wall_forces()
    assert f[1] == pytest.approx(F, rel=1e-3)
    assert f[0] == pytest.approx(F, rel=1e-3)
    assert sim.wall_stresses()[1] == pytest.approx(sigma, rel=1e-3)
    assert sim.wall_positions()[1] == pytest.approx(2 * R - 2 * h, rel=1e-6)


# ------------------------------------------------------------------ energy
def test_energy_balance_oblique_bounces_with_spin():
    """Damped, frictional, oblique bounces with spin under gravity: after the bounces,
    in flight, kinetic + dissipated = work of gravity + initial kinetic (no stored
    energy); dissipation > 0."""
    st = sphere_on_floor(
        R + 1e-5, v=(0.05, -0.02, -0.1), w=(30.0, 10.0, 5.0), friction=0.4, damping=0.3
    )
    sim = Simulation(st, platform="Numba", dt=2e-8, chunk=500)
    ke0 = sim.kinetic_energy()
    sim.run(20000)
    assert sim.dissipated_energy > 0.01 * ke0
    run_while(sim, lambda s: s.wall_forces()[0] > 0, 100, 10**6)
    balance = sim.kinetic_energy() + sim.dissipated_energy - sim.gravity_work
    assert balance == pytest.approx(ke0, rel=1e-5)
    assert sim.wall_work == 0.0


# ------------------------------------------------------------------ files, resume
def _box_state(seed=0, n=27):
    """Grains in a laterally periodic box between a floor and a lid moving down."""
    rng = np.random.default_rng(seed)
    L = 12 * R
    g = (np.arange(n) % 9, np.arange(n) // 9)
    x = np.c_[(g[0] % 3 + 0.5) * L / 3, (g[0] // 3 + 0.5) * L / 3, 2 * R + 2.4 * R * g[1]]
    x += rng.normal(0, 0.1 * R, (n, 3))
    radii = R * rng.uniform(0.3, 0.45, n)
    x[:9, 2] = radii[:9] * (1 - 1e-4)  # the first layer touches the floor
    v = rng.normal(0, 0.2, (n, 3))
    v[:9, 2] = -0.05
    walls = Walls([2, 2], [0.0, 10 * R], [1, -1], [0, 0], velocity=[0.0, -0.02])
    return State(
        radius=radii,
        position=x,
        cell=np.diag([L, L, 10 * R]),
        velocity=v,
        contact_model=ContactModel(friction=0.4, damping_ratio=0.3),
        gravity=np.array([0.5, 0, -G]),
        periodic=np.array([True, True, False]),
        walls=walls,
    )


def _disk_box_state(seed=0, n=12):
    """Disks (linear law) in a laterally periodic 2D box between a floor and a lid
    moving down, under gravity."""
    rng = np.random.default_rng(seed)
    L = 8 * R
    x = np.c_[(np.arange(n) % 4 + 0.5) * L / 4, 2 * R + 2.4 * R * (np.arange(n) // 4)]
    x += rng.normal(0, 0.1 * R, (n, 2))
    radii = R * rng.uniform(0.6, 0.9, n)
    x[:4, 1] = radii[:4] * (1 - 1e-3)
    v = rng.normal(0, 0.2, (n, 2))
    v[:4, 1] = -0.05
    walls = Walls([1, 1], [0.0, 9 * R], [1, -1], [0, 0], velocity=[0.0, -0.02])
    return State(
        radius=radii,
        position=x,
        cell=np.diag([L, 10 * R]),
        velocity=v,
        angular_velocity=rng.normal(0, 50, n),
        dimension=2,
        contact_model=ContactModel.linear(1e4, friction=0.4, damping_ratio=0.3),
        gravity=np.array([0.5, -G, 0]),
        periodic=np.array([True, False, True]),
        walls=walls,
    )


def test_state_file_round_trip_and_items(tmp_path):
    st = _box_state()
    sim = Simulation(st, platform="Numba", dt=2e-7)
    sim.run(5)
    s1 = sim.state()
    assert len(s1.walls.contact_pairs) > 0
    p = tmp_path / "w.h5"
    io.save_state(s1, p)
    with h5py.File(p) as f:
        for key in (
            "cell/gravity",
            "cell/periodic",
            "walls/axis",
            "walls/position",
            "walls/side",
            "walls/material",
            "walls/velocity",
            "walls/stress",
            "walls/contacts/pairs",
            "walls/contacts/tangential_force",
        ):
            assert key in f, key
        assert f["walls/contacts/tangential_force"].shape[1] == 3
    s2 = io.load_state(p)
    np.testing.assert_array_equal(s2.gravity, s1.gravity)
    np.testing.assert_array_equal(s2.periodic, [True, True, False])
    for k in (
        "axis",
        "position",
        "side",
        "material",
        "velocity",
        "contact_pairs",
        "tangential_force",
    ):
        np.testing.assert_array_equal(getattr(s2.walls, k), getattr(s1.walls, k))
    assert not any(k.startswith("walls/axis") for k in s2.extras)
    # a state without the items writes none of them
    plain = State(radius=[R], position=[[0.0, 0.0, 0.0]], cell=np.diag([BOX] * 3))
    io.save_state(plain, tmp_path / "p.h5")
    with h5py.File(tmp_path / "p.h5") as f:
        assert "walls" not in f and "gravity" not in f["cell"] and "periodic" not in f["cell"]
    assert io.load_state(tmp_path / "p.h5").walls is None


@pytest.mark.parametrize("servo", [False, True])
def test_resume_from_snapshot_bit_for_bit(tmp_path, servo):
    """A run resumed from a checkpoint (state + engine snapshot) gives the bits of the
    uninterrupted run: walls (moving or stress-controlled), their history, gravity."""
    from openmm_gran.engine.snapshot import restore_snapshot, write_snapshot

    st = _box_state(seed=3)
    if servo:
        st.walls.velocity[1] = 0.0
        st.walls.stress[1] = 50.0
    a = Simulation(st, platform="Numba", dt=2e-7, chunk=300)
    a.run(2000)
    with h5py.File(tmp_path / "ck.h5", "w") as f:
        io.write_state(f, a.state())
        write_snapshot(f, a)
    a.run(4000)
    b = Simulation(io.load_state(tmp_path / "ck.h5"), platform="Numba", dt=2e-7, chunk=300)
    restore_snapshot(b, tmp_path / "ck.h5")
    b.run(4000)
    da, db = a.backend.pull(), b.backend.pull()
    for k in ("x", "v", "w", "wall_position", "wall_fc", "wall_rb"):
        np.testing.assert_array_equal(getattr(db, k), getattr(da, k), err_msg=k)
    assert db.gravity_work == da.gravity_work and db.wall_work == da.wall_work
    assert a.rebuilds == b.rebuilds


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_state_file_continuation_follows_the_run(tmp_path, seed):
    """A run continued from its state file (new list, history from the file) follows the
    uninterrupted one to round-off."""
    st = _box_state(seed=seed)
    a = Simulation(st, platform="Numba", dt=2e-7)
    a.run(2000)
    io.save_state(a.state(), tmp_path / "s.h5")
    b = Simulation(io.load_state(tmp_path / "s.h5"), platform="Numba", dt=2e-7)
    a.run(300)
    b.run(300)
    np.testing.assert_allclose(b.positions(), a.positions(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.wall_forces(), a.wall_forces(), rtol=1e-7)


# ------------------------------------------------------------------ refusals
@pytest.mark.parametrize(
    "change, words",
    [
        (lambda s: setattr(s.walls, "position", np.array([R * 1.5])), "behind wall 0"),
        (lambda s: setattr(s, "periodic", np.array([True, True, True])), "periodic"),
        (lambda s: setattr(s, "gravity", np.array([0, np.nan, -G])), "cell/gravity contains NaN"),
        (lambda s: setattr(s.walls, "side", np.array([0])), "walls/side"),
        (lambda s: setattr(s.walls, "axis", np.array([3])), "walls/axis"),
        (lambda s: setattr(s.walls, "material", np.array([1])), "walls/material"),
        (lambda s: setattr(s.walls, "position", np.array([np.inf])), "walls/position"),
        (lambda s: setattr(s.walls, "velocity", np.array([np.nan])), "walls/velocity"),
    ],
)
def test_bad_walls_are_refused_with_one_line(change, words):
    st = sphere_on_floor(R)
    change(st)
    with pytest.raises(StateError, match=words) as e:
        Simulation(st, platform="Numba")
    assert "\n" not in str(e.value)


def test_loading_that_strains_a_bounded_axis_is_refused():
    with pytest.raises(ValueError, match="axis 2 is bounded"):
        Simulation(sphere_on_floor(R), platform="Numba", loading=Loading.isotropic(1e5))
    # the periodic axes may be loaded
    Simulation(
        sphere_on_floor(R),
        platform="Numba",
        loading=Loading.mixed([("strain_rate", 1.0), ("strain_rate", 0.0), ("strain_rate", 0.0)]),
    )


def test_bounded_axis_is_not_wrapped_nor_searched_through():
    """Two grains at the bottom and the top of a bounded axis of a short cell are no
    pair (they would be through the periodic image), and a grain above the cell length
    stays there."""
    from openmm_gran.engine.neighbors import find_pairs

    L = 6 * R
    x = np.array([[BOX / 2, BOX / 2, 1.05 * R], [BOX / 2, BOX / 2, L - 1.05 * R]])
    r = np.full(2, R)
    Lv = np.array([BOX, BOX, L])
    assert len(find_pairs(x, r, Lv, 0.2 * R)[0]) == 1
    assert len(find_pairs(x, r, Lv, 0.2 * R, periodic=[True, True, False])[0]) == 0
    st = State(
        radius=r,
        position=x + [0, 0, 2 * L],
        cell=np.diag(Lv),
        periodic=np.array([True, True, False]),
        gravity=np.zeros(3),
    )
    sim = Simulation(st, platform="Numba", dt=1e-7)
    sim.run(10)
    np.testing.assert_array_equal(sim.positions()[:, 2], st.position[:, 2])
    assert len(sim.backend.pull().pi) == 0


# ------------------------------------------------------------------ backends agree
@pytest.mark.parametrize("two_d", [pytest.param(False, marks=pytest.mark.slow), True])
def test_numba_and_openmm_reference_agree(two_d):
    """Grains pressed on a floor by a lid moving down, with gravity, friction and
    damping: the Numba and OpenMM Reference trajectories agree to round-off over a few
    hundred steps, wall forces and positions included."""
    st = _disk_box_state(seed=4) if two_d else _box_state(seed=4, n=18)
    out = {}
    for plat in ("Numba", "Reference"):
        sim = Simulation(st, platform=plat, dt=2e-7 if two_d else 4e-8, chunk=50)
        frames = []
        for _ in range(30):
            sim.run(10)
            frames.append(
                (
                    sim.positions(),
                    sim.velocities(),
                    sim.angular_velocities(),
                    sim.wall_forces(),
                    sim.wall_positions(),
                )
            )
        out[plat] = frames
    touched = 0
    for fa, fb in zip(out["Numba"], out["Reference"]):
        for a, b in zip(fa, fb):
            scale = max(np.max(np.abs(a)), 1e-300)
            assert np.max(np.abs(a - b)) <= 1e-10 * scale
        touched += fa[3][0] > 0
    assert touched >= 3  # the floor carried grains during the comparison


# ------------------------------------------------------------------ outputs
def test_trajectory_and_recording_carry_the_walls(tmp_path):
    """/trajectory gains wall_position and wall_force (F, W), the rerun recording draws
    the walls as plates at their positions, frame by frame."""
    from openmm_gran.files.trajectory import TrajectoryWriter, read_frame
    from openmm_gran.reporters import RerunReporter, TrajectoryReporter

    st = _box_state(seed=2)
    sim = Simulation(st, platform="Numba", dt=2e-7, chunk=100)
    with h5py.File(tmp_path / "t.h5", "w") as f:
        w = TrajectoryWriter(f, st.n, 5, sim.dt)
        sim.reporters.append(TrajectoryReporter(w, 5))
        rep = RerunReporter(tmp_path / "r.rrd", 5, sim=sim)
        sim.reporters.append(rep)
        pos, force = [], []
        for _ in range(3):
            sim.run(5)
            pos.append(sim.wall_positions())
            force.append(sim.wall_forces())
        rep.close()
        np.testing.assert_array_equal(f["trajectory/wall_position"][()], pos)
        np.testing.assert_array_equal(f["trajectory/wall_force"][()], force)
        assert f["trajectory/wall_force"].shape == (3, 2)
    assert read_frame(tmp_path / "t.h5", -1)["wall_position"][1] == pos[-1][1]
    assert pos[-1][1] == pytest.approx(10 * R - 0.02 * 15 * sim.dt, rel=1e-12)
    assert force[0][0] > 0
    from test_recording import entity_rows

    rows = entity_rows(tmp_path / "r.rrd", "/walls")
    assert [r["frame"] for r in rows] == [0, 1, 2, 3]
    lid = [
        np.asarray(r["Boxes3D:centers"][1])[2] - np.asarray(r["Boxes3D:half_sizes"][1])[2]
        for r in rows[1:]
    ]
    np.testing.assert_allclose(lid, [p[1] for p in pos], rtol=1e-6)  # float32


def test_gran_run_continues_a_state_with_walls(tmp_path):
    """`gran run` continues the gravity and walls of a state: the output has them, the
    lid moved at its velocity, and /trajectory has the wall columns."""
    from openmm_gran.cli.gran import main

    st = _box_state(seed=5)
    io.save_state(st, tmp_path / "in.h5")
    rc = main(
        [
            "run",
            str(tmp_path / "in.h5"),
            "--out",
            str(tmp_path / "out.h5"),
            "--steps",
            "200",
            "--every",
            "50",
            "--dt",
            "2e-7",
            "--platform",
            "Numba",
        ]
    )
    assert rc in (0, None)
    out = io.load_state(tmp_path / "out.h5")
    np.testing.assert_array_equal(out.gravity, st.gravity)
    np.testing.assert_array_equal(out.periodic, st.periodic)
    assert out.walls.position[1] == pytest.approx(10 * R - 0.02 * 200 * 2e-7, rel=1e-12)
    with h5py.File(tmp_path / "out.h5") as f:
        assert f["trajectory/wall_position"].shape == (5, 2)
