"""Rolling ('sds') and twisting ('marshall', 'sds') resistance against theory: a pair rolled
and twisted by a known relative rotation (spring law, then the cap), the period and energy
of an elastic rolling spring, objectivity, the NumPy reference step, the history through
state files and snapshots. LAMMPS' definitions (openmm_gran/models/rolling.py, twisting.py)
are re-derived here from the formulas of LAMMPS' pair granular documentation."""
from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest

from helpers import R, random_rotation
from openmm_gran.engine import Simulation
from openmm_gran.state import ContactModel, Materials, State, StateError

E, NU = 70e9, 0.3
RSTAR = R / 2                        # LAMMPS' Reff = R_i R_j / (R_i + R_j), equal spheres
ESTAR = E / (2 * (1 - NU ** 2))
GSTAR = E / (4 * (2 - NU) * (1 + NU))
H0 = 1e-6                            # overlap of the pairs (m)


def hertz_force(h):
    return 4 / 3 * ESTAR * math.sqrt(RSTAR) * h ** 1.5


def pair(spin0, spin1, model: ContactModel, density=1e15, h=H0) -> State:
    """Two equal beads on the x axis (0 at left), overlap h, spins (rad/s) given; the huge
    density keeps the spins and the overlap constant over the test (relative changes
    < 1e-6)."""
    box = 20 * R
    c = box / 2
    x = np.array([[c - R + h / 2, c, c], [c + R - h / 2, c, c]])
    mats = Materials(np.array([E]), np.array([NU]), np.array([density]))
    return State(radius=np.array([R, R]), position=x, cell=np.diag([box] * 3), materials=mats,
                 angular_velocity=np.array([spin0, spin1], float), contact_model=model)


def model(**kw) -> ContactModel:
    return ContactModel(friction=0.3, damping_ratio=0.0, **kw)


#: the two kernel variants of these tests (each compiles once): rolling sds with twisting
#: marshall (LAMMPS' comparison, bench/lammps_rolling.py) or sds
SDS = dict(rolling="sds", rolling_stiffness=4e5, rolling_damping=0.0, rolling_friction=0.05,
           twisting="marshall")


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
    if cap == "length":   # the same cap as a length: p = mu_roll R*
        kw.update(rolling_friction=0.0, rolling_length=mu * RSTAR)
    sim = Simulation(pair((0, 0, w), (0, 0, -w), model(**kw)), platform="Numba", dt=dt)
    cap_moment = mu * RSTAR * hertz_force(H0)
    seen_spring = seen_cap = 0
    for n, tq, fn, _ in steps(sim, 400, 10):
        assert fn == pytest.approx(hertz_force(H0), rel=1e-5)   # the beads part slowly
        assert abs(tq[0]) < 1e-12 * cap_moment and abs(tq[1]) < 1e-12 * cap_moment
        cap_moment = mu * RSTAR * fn
        spring = 2 * k * RSTAR ** 2 * w * n * dt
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
        m = model(**{**SDS, "twisting": "sds"}, twisting_stiffness=0.5,
                  twisting_friction=3e-7)
    else:
        m = model(**SDS)
    sim = Simulation(pair((w, 0, 0), (-w, 0, 0), m), platform="Numba", dt=dt)
    seen = {"spring": 0, "cap": 0}
    for n, tq, fn, h in steps(sim, 400, 10):
        a = math.sqrt(h * RSTAR)     # the current contact radius (the beads part slowly)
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
    return State(radius=np.array([R, R]), position=x, cell=np.diag(L), materials=mats,
                 angular_velocity=np.array([(0, 0, spin), (0, 0, -spin)], float),
                 contact_model=model(**kw))


def test_elastic_rolling_spring_period_and_energy():
    """Grain 0 feels -2 K_R (theta_0 - theta_1) from each of its two contacts, theta_1 =
    -theta_0: I theta'' = -4 K_R theta, period 2 pi sqrt(I / (4 k R*^2)); the rotational
    energy and the springs' k|u|^2/2 exchange without loss."""
    k, w0 = 1e3, 5.0
    s = chain(w0, {**SDS, "rolling_stiffness": k, "rolling_friction": 10.0})
    sim = Simulation(s, platform="Numba", chunk=20)
    inertia = float(s.inertia[0])
    period = 2 * math.pi * math.sqrt(inertia / (4 * k * RSTAR ** 2))
    e0 = inertia * w0 ** 2                         # two grains, 2 * I w^2 / 2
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
    s = chain(w0, {**SDS, "rolling_stiffness": k, "rolling_damping": 1e-2,
                   "rolling_friction": 10.0})
    sim = Simulation(s, platform="Numba", chunk=50)
    inertia = float(s.inertia[0])
    e0 = inertia * w0 ** 2
    sim.run(3000)
    d = sim.backend.pull()
    u = d.extras["rolling_displacement"]
    e = inertia * np.sum(d.w[:, 2] ** 2) / 2 + 0.5 * k * np.sum(u * u)
    assert e < 0.5 * e0
    assert (e + sim.dissipated_energy) / e0 == pytest.approx(1.0, abs=2e-3)
