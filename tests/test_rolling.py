"""Rolling ('sds') and twisting ('marshall', 'sds') resistance against theory: a pair rolled
and twisted by a known relative rotation (spring law, then the cap), the period and energy
of an elastic rolling spring, objectivity, the NumPy reference step, the history through
state files and snapshots. LAMMPS' definitions (openmm_gran/contact/rolling.py, twisting.py)
are re-derived here from the formulas of LAMMPS' pair granular documentation."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest
from helpers import R, random_rotation

from openmm_gran.engine.simulation import Simulation
from openmm_gran.state.state import ContactModel, Materials, State, StateError

E, NU = 70e9, 0.3
RSTAR = R / 2  # LAMMPS' Reff = R_i R_j / (R_i + R_j), equal spheres
ESTAR = E / (2 * (1 - NU**2))
GSTAR = E / (4 * (2 - NU) * (1 + NU))
H0 = 1e-6  # overlap of the pairs (m)


def hertz_force(h):
    return 4 / 3 * ESTAR * math.sqrt(RSTAR) * h**1.5


def pair(spin0, spin1, model: ContactModel, density=1e15, h=H0) -> State:
    """Two equal beads on the x axis (0 at left), overlap h, spins (rad/s) given; the huge
    density keeps the spins and the overlap constant over the test (relative changes
    < 1e-6)."""
    box = 20 * R
    c = box / 2
    x = np.array([[c - R + h / 2, c, c], [c + R - h / 2, c, c]])
    mats = Materials(np.array([E]), np.array([NU]), np.array([density]))
    return State(
        radius=np.array([R, R]),
        position=x,
        cell=np.diag([box] * 3),
        materials=mats,
        angular_velocity=np.array([spin0, spin1], float),
        contact_model=model,
    )


def model(**kw) -> ContactModel:
    return ContactModel(friction=0.3, damping_ratio=0.0, **kw)


#: the two kernel variants of these tests (each compiles once): rolling sds with twisting
#: marshall (LAMMPS' comparison, bench/lammps_rolling.py) or sds
SDS = dict(
    rolling="sds",
    rolling_stiffness=4e5,
    rolling_damping=0.0,
    rolling_friction=0.05,
    twisting="marshall",
)


def steps(sim, n, every=1):
    """Run n steps in chunks of ``every``; yield (step, torque on 0, normal force,
    overlap)."""
    for _ in range(n // every):
        sim.run(every)
        d = sim.backend.pull()
        c = sim.contacts()
        yield sim.step_count, d.torque[0].copy(), float(c.normal_force[0]), float(c.overlap[0])


# ------------------------------------------------------------------ the spring law, the cap
@pytest.mark.parametrize("cap", ["friction", "length"])
def test_rolled_pair_spring_law_then_cap(cap):
    """Opposite spins w, -w about z: pure rolling (no slip of the contact points, F_T = 0).
    u_r = R* (psi_0 - psi_1) x n_L = -2 R* w t e_y, M_0 = R* n_L x (-k u_r) =
    -2 k R*^2 w t e_z (K_R = k R*^2 N m/rad), until |M| = mu_roll R* F_N."""
    w, dt, k, mu = 10.0, 1e-7, SDS["rolling_stiffness"], SDS["rolling_friction"]
    kw = dict(SDS)
    if cap == "length":  # the same cap as a length: p = mu_roll R*
        kw.update(rolling_friction=0.0, rolling_length=mu * RSTAR)
    sim = Simulation(pair((0, 0, w), (0, 0, -w), model(**kw)), platform="Numba", dt=dt)
    cap_moment = mu * RSTAR * hertz_force(H0)
    seen_spring = seen_cap = 0
    for n, tq, fn, _ in steps(sim, 400, 10):
        assert fn == pytest.approx(hertz_force(H0), rel=1e-5)  # the beads part slowly
        assert abs(tq[0]) < 1e-12 * cap_moment and abs(tq[1]) < 1e-12 * cap_moment
        cap_moment = mu * RSTAR * fn
        spring = 2 * k * RSTAR**2 * w * n * dt
        if spring < 0.99 * cap_moment:
            assert -tq[2] == pytest.approx(spring, rel=1e-5)
            seen_spring += 1
        elif spring > 1.01 * cap_moment:
            assert -tq[2] == pytest.approx(cap_moment, rel=1e-6)
            seen_cap += 1
    assert seen_spring >= 5 and seen_cap >= 5
    # torque on 1 is the opposite (no tangential force: pure rolling)
    d = sim.backend.pull()
    np.testing.assert_allclose(d.torque[1], -d.torque[0], rtol=1e-12)
    u = d.extras["rolling_displacement"][0]
    # at the cap: u_r = -F_r/k with |F_r| = mu F_N, along -e_y
    assert u[1] == pytest.approx(-mu * fn / k, rel=1e-6)


@pytest.mark.parametrize("kind", ["sds", "marshall"])
def test_twisted_pair_spring_then_cap(kind):
    """Opposite spins about the normal x: theta = (psi_0 - psi_1).n_L = -2 w t,
    M_t = -k_t theta along n_L = -e_x on 0, capped at mu_t F_N. Marshall (LAMMPS):
    k_t = k_tang a^2/2 with k_tang = 8 G* (LAMMPS' mindlin coefficient), a = sqrt(h R*),
    mu_t = (2/3) mu a."""
    w, dt = 0.01, 1e-7
    if kind == "sds":
        m = model(**{**SDS, "twisting": "sds"}, twisting_stiffness=0.5, twisting_friction=3e-7)
    else:
        m = model(**SDS)
    sim = Simulation(pair((w, 0, 0), (-w, 0, 0), m), platform="Numba", dt=dt)
    seen = {"spring": 0, "cap": 0}
    for n, tq, fn, h in steps(sim, 400, 10):
        a = math.sqrt(h * RSTAR)  # the current contact radius (the beads part slowly)
        kt, mut = (0.5, 3e-7) if kind == "sds" else (0.5 * 8 * GSTAR * a * a, 2 / 3 * 0.3 * a)
        cap = mut * fn
        spring = 2 * kt * w * n * dt
        assert abs(tq[1]) + abs(tq[2]) < 1e-12 * cap
        if spring < 0.99 * cap:
            assert -tq[0] == pytest.approx(spring, rel=1e-5)
            seen["spring"] += 1
        elif spring > 1.01 * cap:
            assert -tq[0] == pytest.approx(cap, rel=1e-6)
            seen["cap"] += 1
    assert min(seen.values()) >= 5, seen


# ------------------------------------------------------------ energy of an elastic spring
def chain(spin, kw, density=2500.0) -> State:
    """Two beads in a periodic x row (centre distance 2R - h, cell 2(2R - h)): each touches
    the other on both sides, the normal forces balance; opposite spins roll both contacts
    without slip."""
    d = 2 * R - H0
    L = np.array([2 * d, 20 * R, 20 * R])
    x = np.array([[0.25 * L[0], 10 * R, 10 * R], [0.75 * L[0], 10 * R, 10 * R]])
    mats = Materials(np.array([E]), np.array([NU]), np.array([density]))
    return State(
        radius=np.array([R, R]),
        position=x,
        cell=np.diag(L),
        materials=mats,
        angular_velocity=np.array([(0, 0, spin), (0, 0, -spin)], float),
        contact_model=model(**kw),
    )


def test_elastic_rolling_spring_period_and_energy():
    """Grain 0 feels -2 K_R (theta_0 - theta_1) from each of its two contacts, theta_1 =
    -theta_0: I theta'' = -4 K_R theta, period 2 pi sqrt(I / (4 k R*^2)); the rotational
    energy and the springs' k|u|^2/2 exchange without loss."""
    k, w0 = 1e3, 5.0
    s = chain(w0, {**SDS, "rolling_stiffness": k, "rolling_friction": 10.0})
    sim = Simulation(s, platform="Numba", chunk=20)
    inertia = float(s.inertia[0])
    period = 2 * math.pi * math.sqrt(inertia / (4 * k * RSTAR**2))
    e0 = inertia * w0**2  # two grains, 2 * I w^2 / 2
    t, wz, energy = [], [], []
    nsteps = int(1.6 * period / sim.dt)
    for _ in range(nsteps // 20):
        sim.run(20)
        d = sim.backend.pull()
        u = d.extras["rolling_displacement"]
        t.append(sim.time)
        wz.append(d.w[0, 2])
        energy.append(inertia * np.sum(d.w[:, 2] ** 2) / 2 + 0.5 * k * np.sum(u * u))
    wz, t = np.array(wz), np.array(t)
    assert np.max(np.abs(np.array(energy) / e0 - 1)) < 1e-4
    assert abs(sim.dissipated_energy) < 1e-4 * e0
    # zero crossings of w(t) = w0 cos(2 pi t / T): a quarter and three quarters of T
    cross = t[:-1][np.sign(wz[:-1]) != np.sign(wz[1:])]
    assert len(cross) >= 2
    assert cross[1] - cross[0] == pytest.approx(period / 2, rel=2e-2)


def test_damped_rolling_spring_energy_book():
    """With a rolling dashpot the rotational energy decays and the engine's dissipation
    accounts for it: kinetic + stored + dissipated stays the initial energy."""
    k, w0 = 1e3, 5.0
    s = chain(
        w0, {**SDS, "rolling_stiffness": k, "rolling_damping": 1e-2, "rolling_friction": 10.0}
    )
    sim = Simulation(s, platform="Numba", chunk=50)
    inertia = float(s.inertia[0])
    e0 = inertia * w0**2
    sim.run(3000)
    d = sim.backend.pull()
    u = d.extras["rolling_displacement"]
    e = inertia * np.sum(d.w[:, 2] ** 2) / 2 + 0.5 * k * np.sum(u * u)
    assert e < 0.5 * e0
    assert (e + sim.dissipated_energy) / e0 == pytest.approx(1.0, abs=2e-3)


# ------------------------------------------------------------------------- objectivity
def rolled_dense(seed=3, steps=60, **kw):
    """data/dense_500.h5 agitated (velocities, spins), rolling and twisting resistance."""
    from helpers import data_file

    from openmm_gran.files.state_file import load_state

    s = load_state(data_file("dense_500.h5"))
    rng = np.random.default_rng(seed)
    s.velocity = rng.normal(0, 0.02, (s.n, 3))
    s.angular_velocity = rng.normal(0, 0.02 / R, (s.n, 3))
    s.contact_model = dataclasses.replace(s.contact_model, **{**SDS, **kw})
    return s


def test_moments_are_frame_indifferent():
    """The whole input of a rolled and twisted pair rotated by Q: the moments and the
    history come out rotated by Q, the rolling in its spring, the twist at its cap (to the
    round-off of the overlap, 1e-12 of the forces at the first step, growing with the
    steps)."""
    base = dict(rolling_stiffness=4e5, rolling_friction=0.05)
    w0 = np.array([3.0, -2.0, 10.0])
    for seed in (0, 1, 2):
        Q = random_rotation(seed)
        out = []
        for rot in (np.eye(3), Q):
            s = pair(rot @ w0, -(rot @ w0), model(**{**SDS, **base}))
            c = s.position.mean(axis=0)
            s.position = (s.position - c) @ rot.T + c
            sim = Simulation(s, platform="Numba", dt=1e-7)
            sim.run(60)
            d = sim.backend.pull()
            out.append(
                (
                    d.torque.copy(),
                    d.extras["rolling_displacement"].copy(),
                    d.extras["twist_angle"].copy(),
                )
            )
        (t0, u0, th0), (t1, u1, th1) = out
        scale = np.abs(t0).max()
        np.testing.assert_allclose(t1, t0 @ Q.T, rtol=0, atol=1e-7 * scale)
        np.testing.assert_allclose(u1, u0 @ Q.T, rtol=0, atol=1e-7 * np.abs(u0).max())
        np.testing.assert_allclose(th1, th0, rtol=1e-7)


def test_rigid_rotation_carries_the_rolling_spring():
    """A loaded rolling spring (history u_r along e_y, n = e_x) and the pair turned
    rigidly about e_z (spins equal, velocities Omega x r): no relative rotation, so |u_r|
    and the moment magnitude stay, and u_r follows the pair (projected onto the new tangent
    plane and rescaled, exact for rotations about an axis normal to n)."""
    k, mu = 4e5, 0.05
    s = pair((0, 0, 0), (0, 0, 0), model(**{**SDS, "rolling_stiffness": k, "rolling_friction": mu}))
    u0 = 0.3 * mu * hertz_force(H0) / k  # well within the cap
    s.contacts = type(s.contacts)(np.array([[0, 1]]), np.zeros((1, 3), np.int64), np.zeros((1, 3)))
    s.extras["contacts/rolling_displacement"] = np.array([[0.0, u0, 0.0]])
    s.extras["contacts/twist_angle"] = np.zeros(1)
    omega = 2e3  # rad/s about z
    c = s.position.mean(axis=0)
    s.angular_velocity = np.array([[0, 0, omega]] * 2, float)
    s.velocity = np.cross([0, 0, omega], s.position - c)
    sim = Simulation(s, platform="Numba", dt=2e-8)
    sim.run(250)
    d = sim.backend.pull()
    r = d.rb[0] / np.linalg.norm(d.rb[0])
    u = d.extras["rolling_displacement"][0]
    angle = math.atan2(r[1], r[0])
    assert angle > 0.004  # the pair turned
    assert np.linalg.norm(u) == pytest.approx(u0, rel=1e-6)
    assert abs(u @ r) < 1e-9 * u0
    np.testing.assert_allclose(u / u0, [-math.sin(angle), math.cos(angle), 0], atol=1e-5)


# ------------------------------------------------------------ against the NumPy reference
def reference_steps(static, dyn, nsteps):
    """docs/ENGINE.md with contact_numpy.contact_update (its rolling_update): returns w, the
    torques and the rolling/twisting history after nsteps (no strain rate)."""
    from openmm_gran.contact.numpy_law import contact_torques, contact_update

    law = static.law()
    dt = static.dt
    m, inertia = static.mass[:, None], static.inertia[:, None]
    x, v, w = dyn.x.copy(), dyn.v.copy(), dyn.w.copy()
    F, T = dyn.force.copy(), dyn.torque.copy()
    fc, rb, L = dyn.fc.copy(), dyn.rb.copy(), dyn.lengths
    ur, tw = dyn.extras["rolling_displacement"].copy(), dyn.extras["twist_angle"].copy()
    pi, pj, img, c = dyn.pi, dyn.pj, dyn.img, dyn.consts
    for _ in range(nsteps):
        v += (dt / 2) * F / m
        w += (dt / 2) * T / inertia
        x = x + dt * v
        psi = dt * w
        r = x[pj] + img * L - x[pi]
        cu = contact_update(
            r,
            rb,
            fc,
            psi[pi],
            psi[pj],
            c,
            static.friction,
            static.damping_ratio,
            dt,
            law=law,
            ur=ur,
            tw=tw,
        )
        fc, rb = cu.force, r
        ur, tw = cu.rolling.rolling_displacement, cu.rolling.twist_angle
        F, T = np.zeros_like(x), np.zeros_like(x)
        np.add.at(F, pj, fc)
        np.add.at(F, pi, -fc)
        ti, tj = contact_torques(fc, cu.normal, cu.arm_i, cu.arm_j)
        np.add.at(T, pi, ti + cu.rolling.moment)
        np.add.at(T, pj, tj - cu.rolling.moment)
        v += (dt / 2) * F / m
        w += (dt / 2) * T / inertia
    return w, T, ur, tw, cu.rolling.at_cap


@pytest.mark.parametrize("twisting,seed", [("marshall", 3), ("sds", 3), ("marshall", 4)])
def test_numba_step_matches_numpy_reference(twisting, seed):
    """Numba against the NumPy update on the agitated dense packing, some contacts at the
    rolling or twisting cap: spins, torques and history to round-off."""
    kw = dict(twisting=twisting, rolling_damping=0.05)
    if twisting == "sds":
        kw.update(twisting_stiffness=0.5, twisting_damping=1e-6, twisting_friction=3e-7)
    s = rolled_dense(seed=seed, **kw)
    sim = Simulation(s, platform="Numba", chunk=20)
    sim.run(40)  # a loaded history to start from
    d = copy.deepcopy(sim.backend.pull())
    w, T, ur, tw, cap = reference_steps(sim.static, d, 20)
    sim.run(20)
    got = sim.backend.pull()
    assert cap.any() and (~cap[np.linalg.norm(ur, axis=1) > 0]).any()
    for a, b in (
        (got.w, w),
        (got.torque, T),
        (got.extras["rolling_displacement"], ur),
        (got.extras["twist_angle"], tw),
    ):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * np.abs(b).max())


# ------------------------------------------------------------- state files and resuming
def test_history_in_state_files_and_bit_exact_resume(tmp_path):
    """The history is written to /contacts/rolling_displacement (Nc, 3) and
    /contacts/twist_angle (Nc,), read back unchanged; a snapshot resumes bit for bit."""
    import h5py

    from openmm_gran.engine.snapshot import restore_snapshot, write_snapshot
    from openmm_gran.files.state_file import load_state, save_state

    s = rolled_dense()
    one = {"threads": 1}
    ref = Simulation(s, platform="Numba", properties=one)
    ref.run(600)
    run = Simulation(s, platform="Numba", properties=one)
    run.run(300)
    st = run.state()
    nc = len(st.contacts.pairs)
    assert st.extras["contacts/rolling_displacement"].shape == (nc, 3)
    assert st.extras["contacts/twist_angle"].shape == (nc,)
    assert np.abs(st.extras["contacts/rolling_displacement"]).max() > 0
    path = tmp_path / "s.h5"
    save_state(st, path)
    back = load_state(path)
    assert back.contact_model == st.contact_model
    for key in ("contacts/rolling_displacement", "contacts/twist_angle"):
        assert np.array_equal(back.extras[key], st.extras[key])
    # a Simulation from the file holds the same history on its contacts
    again = Simulation(back, platform="Numba", dt=run.dt).state()
    for key in ("contacts/rolling_displacement", "contacts/twist_angle"):
        assert np.array_equal(again.extras[key], st.extras[key])
    snap = tmp_path / "snap.h5"
    with h5py.File(snap, "w") as f:
        write_snapshot(f, run)
    resumed = Simulation(st, platform="Numba", dt=run.dt, properties=one)
    restore_snapshot(resumed, snap)
    resumed.run(300)
    a, b = ref.state(), resumed.state()
    assert np.array_equal(a.position, b.position)
    assert np.array_equal(a.angular_velocity, b.angular_velocity)
    for key in ("contacts/rolling_displacement", "contacts/twist_angle"):
        assert np.array_equal(a.extras[key], b.extras[key])


def test_bad_history_and_parameters_are_refused(tmp_path):
    import h5py

    from openmm_gran.files.state_file import load_state, save_state

    st = Simulation(rolled_dense(), platform="Numba").state()
    path = tmp_path / "s.h5"
    save_state(st, path)
    with h5py.File(path, "a") as f:
        del f["contacts/twist_angle"]
        f["contacts/twist_angle"] = np.zeros(3)
    with pytest.raises(StateError, match=r"/contacts/twist_angle has shape \(3,\)"):
        load_state(path)
    with pytest.raises(StateError, match="rolling_stiffness must be > 0"):
        ContactModel(rolling="sds").validate()
    with pytest.raises(StateError, match="rolling_length and rolling_friction"):
        ContactModel(**{**SDS, "rolling_length": 1e-5}).validate()
    with pytest.raises(StateError, match="twisting 'marshall' takes its constants"):
        ContactModel(tangential="none", twisting="marshall").validate()


# ------------------------------------------------------------------------------ probes
def test_probe_stiffness_of_a_grain_between_two_fixed_ones():
    """A free grain between two fixed grains on the x axis: its 6x6 block of K(1) is,
    by hand (lever arm R, contact axes n = e_x), translations diag(2K_N, 2K_T, 2K_T),
    twist 2 k_twist about x, and for (u_z, theta_y) and (u_y, theta_z) the blocks
    [[2K_T, 0], [0, 2 K_T R^2 + 2 K_R]] with K_R = k_roll R*^2 (the rolling springs of both
    contacts); K_R = k_twist = 0 without the resistance."""
    from probes.network import contact_network, layout_of
    from probes.stiffness import structural_stiffness

    k_roll, k_tw = 4e5, 0.5
    box = 20 * R
    c = box / 2
    x = np.array([[c - 2 * R + H0, c, c], [c, c, c], [c + 2 * R - H0, c, c]])
    mats = Materials(np.array([E]), np.array([NU]), np.array([2500.0]))
    blocks = {}
    for name, kw in (
        ("none", {}),
        (
            "rolling",
            {
                **SDS,
                "twisting": "sds",
                "rolling_stiffness": k_roll,
                "twisting_stiffness": k_tw,
                "twisting_friction": 1e-6,
            },
        ),
    ):
        s = State(
            radius=np.full(3, R),
            position=x,
            cell=np.diag([box] * 3),
            materials=mats,
            fixed=np.array([True, False, True]),
            contact_model=model(**kw),
        )
        net = contact_network(s)
        lay = layout_of(net)
        K = structural_stiffness(net, lay).toarray()
        dofs = np.concatenate([lay.trans(1), lay.rot(1)])
        blocks[name] = (K[np.ix_(dofs, dofs)], net)
    for name, kr, kt_w in (("none", 0.0, 0.0), ("rolling", k_roll * RSTAR**2, k_tw)):
        B, net = blocks[name]
        KN, KT = float(net.kn[0]), float(net.kt[0])
        want = np.zeros((6, 6))
        want[0, 0] = 2 * KN
        want[1, 1] = want[2, 2] = 2 * KT
        want[3, 3] = 2 * kt_w
        want[4, 4] = want[5, 5] = 2 * KT * R**2 + 2 * kr
        np.testing.assert_allclose(B, want, rtol=1e-12, atol=1e-12 * KN)


# ----------------------------------------------------------------- LAMMPS, stored reference
def test_rolled_pair_matches_stored_lammps_torques():
    """The torques of LAMMPS 2025 (rolling sds, twisting marshall) on a rolled and twisted
    pair, stored in data/lammps_rolled_pair.json by `python bench/lammps_rolling.py --lammps
    LMP --pair-reference data/lammps_rolled_pair.json`: the twist at its cap from the first
    step, the rolling in its spring, then at its cap. (No tangential force: opposite spins
    of equal beads do not slip.)"""
    import json

    from helpers import data_file

    ref = json.loads(data_file("lammps_rolled_pair.json").read_text())
    w0 = np.array([3.0, -2.0, 10.0])
    s = pair(w0, -w0, model(**SDS))
    s.position = np.array([[5e-3 - R + H0 / 2, 5e-3, 5e-3], [5e-3 + R - H0 / 2, 5e-3, 5e-3]])
    s.cell = np.diag([1e-2] * 3)
    sim = Simulation(s, platform="Numba", dt=ref["dt_s"], chunk=50)
    done = 0
    for k in (1, 10, 50, 100, 200, 300):
        sim.run(k - done)
        done = k
        t = sim.backend.pull().torque[0]
        want = np.array(ref["torque_0"][k])
        np.testing.assert_allclose(t, want, rtol=0, atol=1e-10 * np.abs(want).max())


def test_rolling_springs_leave_bravais_lattice_moduli_unchanged():
    """In a Bravais lattice (fcc) a homogeneous strain rotates every grain alike: no
    relative rotation, so the rolling and twisting springs, although present in K(1),
    leave the moduli exactly as without them."""
    from probes.lattices import fcc
    from probes.moduli import compute_moduli
    from probes.network import contact_network, layout_of
    from probes.stiffness import rotational_stiffness

    out = {}
    for name, kw in (("none", {}), ("rolling", {**SDS, "rolling_stiffness": 1e6})):
        st = fcc(2, overlap=1e-6)
        st.contact_model = dataclasses.replace(st.contact_model, **kw)
        net = contact_network(st)
        out[name] = (np.array(compute_moduli(net)["C"]), net)
    Kr = rotational_stiffness(out["rolling"][1], layout_of(out["rolling"][1]))
    assert abs(Kr).sum() > 0  # the springs are there
    C0, C1 = out["none"][0], out["rolling"][0]
    np.testing.assert_allclose(C1, C0, rtol=0, atol=1e-9 * np.abs(C0).max())


def test_moduli_with_rolling_springs_match_dem_increment():
    """dense_500 with rolling sds (k_roll = 1e6 N/m, a rolling dashpot, mu_roll = 1) and
    twisting sds (mu_twist = 1e-3 m), so that no contact reaches a cap, no rolling history:
    the moduli with K_R, k_twist in K(1) against the engine's stress response to a strain
    increment of 1e-6 (the method of tests/test_probes_dem_crosscheck.py), and both away
    from the moduli without the springs. (With twisting marshall, mu_t = (2/3) mu a is
    small enough that the increment takes some twists to their cap: an elastoplastic
    response that the elastic moduli do not describe.)"""
    from helpers import data_file
    from test_probes_dem_crosscheck import _dem_column

    from probes._load import load_state
    from probes.moduli import compute_moduli
    from probes.network import contact_network

    st = load_state(data_file("dense_500.h5"))
    C0 = np.array(compute_moduli(contact_network(st))["C"])
    st.contact_model = dataclasses.replace(
        st.contact_model,
        **{
            **SDS,
            "rolling_stiffness": 1e6,
            "rolling_damping": 0.05,
            "rolling_friction": 1.0,
            "twisting": "sds",
            "twisting_stiffness": 0.05,
            "twisting_damping": 1e-10,
            "twisting_friction": 1e-3,
        },
    )
    C = np.array(compute_moduli(contact_network(st))["C"])
    col = _dem_column(st, 0)
    # measured: DEM (538.4, 40.4, 40.1) MPa, moduli (537.9, 40.2, 39.9), without the
    # springs (474.4, 69.6, 68.3)
    np.testing.assert_allclose(col, C[:3, 0], rtol=0.02)
    assert np.max(np.abs(C[:3, 0] / C0[:3, 0] - 1)) > 0.05  # the springs matter


def test_probe_stiffness_of_a_disk_between_two_fixed_ones():
    """2D (disks, linear law): the free disk's (u_x, u_y, theta_z) block of K(1) is
    diag(2 K_N, 2 K_T, 2 K_T R^2 + 2 K_R), K_R = k_roll R*^2 (a disk cannot twist: the
    twisting springs do not enter)."""
    from probes.network import contact_network, layout_of
    from probes.stiffness import structural_stiffness

    kn, k_roll = 1e5, 3e4
    box = 20 * R
    c = box / 2
    x = np.array([[c - 2 * R + H0, c], [c, c], [c + 2 * R - H0, c]])
    for kw, kr in (
        ({}, 0.0),
        (
            {**SDS, "twisting": "sds", "rolling_stiffness": k_roll, "twisting_stiffness": 1.0},
            k_roll * RSTAR**2,
        ),
    ):
        m = dataclasses.replace(ContactModel.linear(kn), **kw)
        s = State(
            radius=np.full(3, R),
            position=x,
            cell=np.diag([box] * 2),
            dimension=2,
            materials=Materials.disks(),
            fixed=np.array([True, False, True]),
            contact_model=m,
        )
        net = contact_network(s)
        lay = layout_of(net)
        K = structural_stiffness(net, lay).toarray()
        dofs = np.concatenate([lay.trans(1), lay.rot(1)])
        KT = float(net.kt[0])
        want = np.diag([2 * kn, 2 * KT, 2 * KT * R**2 + 2 * kr])
        np.testing.assert_allclose(K[np.ix_(dofs, dofs)], want, rtol=1e-12, atol=1e-12 * kn)
