"""Binary collisions against theory: Hertz impact, damping, tangential spring + Coulomb."""

import math

import numpy as np
import pytest
from helpers import R, pair_state
from scipy.integrate import solve_ivp

from openmm_gran.engine.simulation import Simulation

E, NU, RHO = 70e9, 0.3, 2500.0
M = RHO * 4 / 3 * math.pi * R**3
MSTAR = M / 2
# Hertz constants written here from E and nu (not from the code's contact_numpy, so that a
# wrong E* in the code cannot pass on both sides): 1/E* = 2 (1 - nu^2)/E, R* = R/2.
ESTAR = 1.0 / (2 * (1 - NU**2) / E)
KH = 4 / 3 * ESTAR * math.sqrt(R / 2)


def hertz_theory(v0):
    """Maximum overlap and contact duration of an undamped Hertz impact (Landau-Lifshitz)."""
    hmax = (15 * MSTAR * v0**2 / (16 * ESTAR * math.sqrt(R / 2))) ** 0.4
    tc = 2.9432 * hmax / v0
    return hmax, tc


def collide(v0, damping=0.0, friction=0.0, vt=0.0, nsub=400):
    """Head-on (plus tangential vt along y) collision; returns a record of the run."""
    hmax, tc = hertz_theory(v0)
    s = pair_state(gap_x=0.2 * hmax, v_rel=(-v0, vt, 0.0), friction=friction, damping=damping)
    dt = tc / nsub
    sim = Simulation(s, platform="Numba", dt=dt, chunk=1)
    hs, times = [], []
    in_contact = False
    t_start = t_end = None
    for _k in range(4 * nsub):
        sim.run(1)
        x = sim.positions()
        h = 2 * R - np.linalg.norm(x[1] - x[0])
        if h > 0 and not in_contact:
            in_contact, t_start = True, sim.time
        if in_contact:
            hs.append(h)
            times.append(sim.time)
        if in_contact and h <= 0:
            t_end = sim.time
            break
    v = sim.velocities()
    return dict(
        hmax=max(hs),
        tc=t_end - t_start,
        v=v,
        w=sim.angular_velocities(),
        sim=sim,
        theory=(hmax, tc),
    )


@pytest.mark.parametrize("v0", [0.01, 0.3])
def test_hertz_impact_matches_theory(v0):
    r = collide(v0)
    hmax, tc = r["theory"]
    assert r["hmax"] == pytest.approx(hmax, rel=2e-3)
    assert r["tc"] == pytest.approx(tc, rel=2e-3)
    vrel = r["v"][1] - r["v"][0]
    assert vrel[0] == pytest.approx(v0, rel=1e-3)  # elastic: restitution 1


def restitution_ode(zeta):
    """Coefficient of restitution of the damped Hertz contact by accurate ODE integration:
    m* h'' = -k_H h^1.5 - 2 zeta sqrt(m* 1.5 k_H h^0.5) h', force clamped at >= 0."""
    v0 = 0.1

    def rhs(t, y):
        h, hd = y
        hp = max(h, 0.0)
        f = KH * hp**1.5 + 2 * zeta * math.sqrt(MSTAR * 1.5 * KH * math.sqrt(hp)) * hd
        return [hd, -max(f, 0.0) / MSTAR]

    ev = lambda t, y: y[0] if t > 0 else 1.0  # noqa: E731
    ev.terminal, ev.direction = True, -1
    sol = solve_ivp(rhs, [0, 1], [0.0, v0], events=ev, rtol=1e-11, atol=1e-16, max_step=1e-8)
    return -sol.y_events[0][0][1] / v0


@pytest.mark.parametrize("zeta", [0.1, 0.5])
def test_damped_restitution_matches_ode_and_is_velocity_independent(zeta):
    e_ode = restitution_ode(zeta)
    assert 0 < e_ode < 1
    for v0 in (0.01, 0.3):
        r = collide(v0, damping=zeta)
        e = (r["v"][1] - r["v"][0])[0] / v0
        assert e == pytest.approx(e_ode, rel=5e-3), (v0, e, e_ode)


def test_oblique_sliding_impact_obeys_coulomb_impulse():
    """Sliding throughout the contact (v_t >> 7 mu v_n): the tangential impulse is mu times
    the normal impulse, momentum and spin change by those impulses, and the final slip
    velocity of the contact points is the rigid-body Coulomb value v_t - 7 mu J_N / m.
    Undamped: with damping the contact sticks at its very start, where the viscous force
    dominates F_N."""
    mu, v0, vt = 0.3, 0.1, 1.0
    hmax, tc = hertz_theory(v0)
    s = pair_state(gap_x=0.2 * hmax, v_rel=(-v0, vt, 0.0), friction=mu, damping=0.0)
    sim = Simulation(s, platform="Numba", dt=tc / 400, chunk=1)
    jn = jt = 0.0
    impulse = np.zeros(3)
    spin = np.zeros(3)
    v_start = sim.velocities()
    for _k in range(2000):
        sim.run(1)
        c = sim.contacts()
        if len(c) == 0:
            if jn > 0:
                break
            continue
        assert c.sliding[0]
        jn += c.normal_force[0] * sim.dt
        jt += np.linalg.norm(c.tangential_force[0]) * sim.dt
        impulse += c.force[0] * sim.dt
        spin += -R * np.cross(c.normal[0], c.force[0]) * sim.dt
    v, w = sim.velocities(), sim.angular_velocities()
    assert jt / jn == pytest.approx(mu, rel=1e-9)
    np.testing.assert_allclose(M * (v[1] - v_start[1]), impulse, rtol=1e-3, atol=1e-6 * jn)
    np.testing.assert_allclose(M * (v[0] - v_start[0]), -impulse, rtol=1e-3, atol=1e-6 * jn)
    inertia = 0.4 * M * R**2
    np.testing.assert_allclose(inertia * w[1], spin, rtol=1e-3, atol=1e-6 * jn * R)
    np.testing.assert_allclose(w[0], w[1], rtol=1e-9)
    slip = (v[1, 1] - v[0, 1]) - R * (w[0, 2] + w[1, 2])
    assert slip == pytest.approx(vt - 7 * mu * jn / M, rel=1e-2)


def test_tangential_spring_then_coulomb_sliding():
    """A pressed pair sheared at constant tangential velocity: F_T = K_T * displacement
    while elastic, then |F_T| = mu F_N exactly while sliding."""
    mu = 0.3
    h0 = 1e-6
    s = pair_state(gap_x=-h0, friction=mu, damping=0.0, density=1e12)
    s.fixed = np.array([True, False])
    vt = 1e-2
    s.velocity[:] = 0
    s.velocity[1, 1] = vt
    sim = Simulation(s, platform="Numba", dt=1e-7, chunk=1)
    alpha = 2 * (1 - NU) / (2 - NU)
    slid = False
    for _k in range(400):
        sim.run(1)
        c = sim.contacts()
        assert len(c) == 1
        ft = np.linalg.norm(c.tangential_force[0])
        fn = c.normal_force[0]
        kt = alpha * 1.5 * KH * math.sqrt(c.overlap[0])
        disp = sim.positions()[1, 1] - s.position[1, 1]
        # direction: the force of the fixed grain 0 on grain 1 opposes its motion (+y),
        # projected on the tangent plane of the current normal
        n = c.normal[0]
        ty = np.array([0.0, 1.0, 0.0]) - n[1] * n
        np.testing.assert_allclose(
            c.tangential_force[0], -ft * ty / np.linalg.norm(ty), rtol=0, atol=1e-9 * ft
        )
        if ft < mu * fn * (1 - 1e-9):
            assert not slid, "sliding stopped while the motion went on"
            assert ft == pytest.approx(kt * disp, rel=2e-2)
        else:
            slid = True
            assert ft == pytest.approx(mu * fn, rel=1e-12)
            assert fn == pytest.approx(KH * c.overlap[0] ** 1.5, rel=1e-9)
    assert slid
