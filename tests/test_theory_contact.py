"""The contact law of the engine against theory written out in the tests.

Every constant is computed here from E, nu, R and the density, without the project's
contact_numpy module (a shared helper would let a wrong constant pass both sides):

    E* = 1/((1-nu_1^2)/E_1 + (1-nu_2^2)/E_2),  R* = R_1 R_2/(R_1+R_2),
    k_H = (4/3) E* sqrt(R*),  F_N = k_H h^1.5,  K_N = (3/2) k_H h^0.5,
    K_T = alpha_T K_N with alpha_T = 2(1-nu)/(2-nu) for one material (Mindlin),
    normal damping F_d = -2 zeta sqrt(m* K_N) dh_sep/dt,

and the engine is driven only through Simulation (positions, velocities, contacts()).
Conventions (docs/ENGINE.md): n points from grain i to grain j (i < j), the contact force
and its tangential part F_T are the force exerted by i on j, h is the overlap. SI units.

"Kinematically driven" grains: a grain of density 1e15 kg/m^3 (mass ~1e5 kg) pressed by
forces of ~1 N moves by < 1e-15 m and turns by < 1e-12 rad over the few hundred steps of a
test, so its velocity, set with apply_impulses, prescribes its motion.
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from openmm_gran.engine.simulation import Simulation
from openmm_gran.state.state import ContactModel, Contacts, Materials, State

BOX = 0.02  # periodic cube (m), large enough for the grains to be isolated
HEAVY = 1e15  # kg/m^3, see the module docstring


def estar(E1, nu1, E2, nu2):
    return 1.0 / ((1 - nu1**2) / E1 + (1 - nu2**2) / E2)


def hertz_constant(E1, nu1, E2, nu2, R1, R2):
    """k_H = (4/3) E* sqrt(R*) (N/m^1.5)."""
    return 4.0 / 3.0 * estar(E1, nu1, E2, nu2) * math.sqrt(R1 * R2 / (R1 + R2))


def sphere_mass(rho, R):
    return rho * 4.0 / 3.0 * math.pi * R**3


def two_grains(
    R0,
    R1,
    x0,
    x1,
    E=(70e9, 70e9),
    nu=(0.3, 0.3),
    rho=(2500.0, 2500.0),
    v=None,
    friction=0.3,
    damping=0.0,
    fixed=(False, False),
    tangential_force=None,
):
    """Two grains (materials 0 and 1) in a periodic cube of side BOX."""
    mats = Materials(np.array(E, float), np.array(nu, float), np.array(rho, float))
    contacts = Contacts()
    if tangential_force is not None:
        contacts = Contacts(
            np.array([[0, 1]]),
            np.zeros((1, 3), np.int64),
            np.asarray(tangential_force, float).reshape(1, 3),
        )
    return State(
        radius=np.array([R0, R1]),
        position=np.array([x0, x1], float),
        cell=np.diag([BOX] * 3),
        materials=mats,
        material=np.array([0, 1]),
        velocity=None if v is None else np.asarray(v, float),
        fixed=np.array(fixed),
        contact_model=ContactModel(friction, damping, "mindlin"),
        contacts=contacts,
    )


def set_velocity(sim, grain, v, mass):
    """Give ``grain`` the velocity v (m/s) at the current step boundary."""
    J = np.zeros((2, 3))
    J[grain] = mass * (np.asarray(v, float) - sim.velocities()[grain])
    sim.apply_impulses(J)


# --------------------------------------------------------------------------- Mindlin
def test_mindlin_load_shear_unload_matches_rescaled_spring():
    """Normal loading to h0, tangential displacement u_t at fixed h0, then normal unloading
    along the normal at fixed tangential displacement (grain 0 fixed, grain 1 driven).

    Closed forms (one material, alpha = 2(1-nu)/(2-nu)):
    * tangential loading at fixed h0: F_T = -K_T(h0) u_t (opposes the displacement of j);
    * unloading at fixed u_t with the rescaled spring S' = S sqrt(h/h_o):
      |F_T| = K_T(h) u_t = 1.5 alpha k_H sqrt(h) u_t while below the cap, then
      |F_T| = mu k_H h^1.5, the switch being at h* = 1.5 alpha u_t / mu.
    Without the rescale |F_T| would stay at K_T(h0) u_t until mu F_N reached it (11% above
    the rescaled value at h = 0.8 h0).  The whole path is also integrated step by step here
    from the engine's positions with the update of docs/ENGINE.md (rotations neglected:
    they are < 1e-12 rad)."""
    R, E, nu, mu = 5e-4, 70e9, 0.3, 0.3
    kH = hertz_constant(E, nu, E, nu, R, R)
    alpha = 2 * (1 - nu) / (2 - nu)
    c = np.full(3, BOX / 2)
    s = two_grains(R, R, c, c + [2 * R, 0, 0], rho=(HEAVY, HEAVY), friction=mu, fixed=(True, False))
    m1 = sphere_mass(HEAVY, R)
    dt = 1e-7
    sim = Simulation(s, platform="Numba", dt=dt, chunk=1)
    h0, ut, h_end = 1e-6, 1.2e-7, 2e-7
    n1, n2, n3 = 200, 200, 400
    x_prev = sim.positions()
    S = np.zeros(3)
    rows = []  # (phase, h, engine F_T, stepwise F_T)

    def advance(phase, nsteps):
        nonlocal x_prev, S
        for _ in range(nsteps):
            sim.run(1)
            x = sim.positions()
            r, rb = x[1] - x[0], x_prev[1] - x_prev[0]
            d, db = np.linalg.norm(r), np.linalg.norm(rb)
            n, no = r / d, rb / db
            h, ho = 2 * R - d, 2 * R - db
            # the update of docs/ENGINE.md, written out independently
            Sm = np.linalg.norm(S)
            S1 = S + np.cross(np.cross(no, n), S)
            S1 -= (S1 @ n) * n
            if Sm > 0:
                S1 *= Sm / np.linalg.norm(S1)
            if 0 < h < ho:
                S1 *= math.sqrt(h / ho)
            kt = alpha * 1.5 * kH * math.sqrt(max(h, 0))
            D = r - rb
            Dt = D - (D @ n) * n
            Str = S1 - kt * Dt
            cap = mu * kH * max(h, 0) ** 1.5
            S = Str * (cap / np.linalg.norm(Str)) if np.linalg.norm(Str) > cap else Str
            cs = sim.contacts()
            assert len(cs) == 1
            rows.append((phase, h, cs.tangential_force[0].copy(), S.copy()))
            x_prev = x

    set_velocity(sim, 1, [-h0 / (n1 * dt), 0, 0], m1)
    advance(1, n1)
    set_velocity(sim, 1, [0, ut / (n2 * dt), 0], m1)
    advance(2, n2)
    x = sim.positions()
    n_end = (x[1] - x[0]) / np.linalg.norm(x[1] - x[0])
    h_b = 2 * R - np.linalg.norm(x[1] - x[0])
    set_velocity(sim, 1, (h_b - h_end) / (n3 * dt) * n_end, m1)  # recede along n
    advance(3, n3)

    ft_engine = np.array([r[2] for r in rows])
    ft_step = np.array([r[3] for r in rows])
    scale = np.abs(ft_step).max()
    np.testing.assert_allclose(ft_engine, ft_step, rtol=0, atol=1e-7 * scale)

    # closed forms
    ph = np.array([r[0] for r in rows])
    h = np.array([r[1] for r in rows])
    assert np.all(np.abs(ft_engine[ph == 1]) < 1e-9 * scale)
    end2 = np.flatnonzero(ph == 2)[-1]
    assert h[end2] == pytest.approx(h0, rel=1e-4)
    kt0 = alpha * 1.5 * kH * math.sqrt(h0)
    # direction and size: -K_T u_t along y (force by the fixed grain 0 on grain 1)
    np.testing.assert_allclose(ft_engine[end2], [0, -kt0 * ut, 0], rtol=0, atol=2e-4 * kt0 * ut)
    hs = h[ph == 3]
    mag = np.linalg.norm(ft_engine[ph == 3], axis=1)
    h_star = 1.5 * alpha * ut / mu
    expected = np.where(hs > h_star, alpha * 1.5 * kH * np.sqrt(hs) * ut, mu * kH * hs**1.5)
    near = np.abs(hs - h_star) < 0.02 * h_star  # switch step: either branch within 2 steps
    np.testing.assert_allclose(mag[~near], expected[~near], rtol=2e-4)
    assert hs.min() < 0.5 * h_star < h_star < 0.6 * h0  # both branches are exercised
    # unloading at fixed u_t keeps F_T along -y
    ft3 = ft_engine[ph == 3]
    np.testing.assert_allclose(ft3[:, 1], -mag, rtol=1e-6)


# --------------------------------------------------------------------------- lever arm
def test_torque_lever_arm_from_hertz_geometry():
    """Two grains of one material, radii 0.5 mm and 0.3 mm, overlap h = 0.05 R_1, carrying
    a tangential force F_T. Hertz: each sphere is indented by h/2 (equal compliances
    (1-nu^2)/E), so the contact point lies at l_k = R_k - h/2 from centre k and the torque
    on grain j is l_j (-n) x F_c, on grain i l_i n x (-F_c).  With R instead of R - h/2
    the torque on grain 1 would be 2.5% larger.  The torques are read from the change of
    the angular velocities of kinematically frozen (heavy) grains:
    ω_{k+1} - ω_k = dt T / I with I = (2/5) m R^2."""
    R0, R1, nu, E = 5e-4, 3e-4, 0.3, 70e9
    h = 0.05 * R1
    n = np.array([0.48, 0.6, 0.64])
    n /= np.linalg.norm(n)
    x0 = np.full(3, BOX / 2)
    x1 = x0 + (R0 + R1 - h) * n
    kH = hertz_constant(E, nu, E, nu, R0, R1)
    fn = kH * h**1.5
    t = np.cross(n, [1.0, 0, 0])
    t /= np.linalg.norm(t)
    ft = 0.5 * 0.3 * fn * t  # inside the Coulomb cone
    s = two_grains(R0, R1, x0, x1, rho=(HEAVY, HEAVY), tangential_force=ft)
    dt = 1e-7
    sim = Simulation(s, platform="Numba", dt=dt, chunk=1)
    w = []
    for _ in range(4):
        sim.run(1)
        w.append(sim.angular_velocities())
    dw = np.diff(np.array(w), axis=0).mean(axis=0)  # (2, 3) per step
    fc = fn * n + ft  # force by 0 on 1
    l0, l1 = R0 - h / 2, R1 - h / 2
    T0 = np.cross(l0 * n, -fc)  # contact point of 0 at +l0 n, force -fc on 0
    T1 = np.cross(-l1 * n, fc)  # contact point of 1 at -l1 n, force +fc on 1
    I0 = 0.4 * sphere_mass(HEAVY, R0) * R0**2
    I1 = 0.4 * sphere_mass(HEAVY, R1) * R1**2
    np.testing.assert_allclose(dw[0] * I0 / dt, T0, rtol=1e-6)
    np.testing.assert_allclose(dw[1] * I1 / dt, T1, rtol=1e-6)
    # the test discriminates R from R - h/2 by far more than its tolerance
    assert np.linalg.norm(np.cross(-R1 * n, fc) - T1) > 1e-2 * np.linalg.norm(T1)


# --------------------------------------------------------------------------- direction of F_T
def test_sliding_friction_opposes_relative_sliding():
    """Grain 1 pressed on a fixed grain 0 and driven at constant velocity v_t in an oblique
    tangential direction: once sliding, the force of 0 on 1 is F_T = -mu F_N v_t/|v_t|
    (opposes the slip of the contact point of 1) and its torque turns grain 1 so as to
    roll along v_t: T_1 = (-l_1 n) x F_T."""
    R, E, nu, mu = 5e-4, 70e9, 0.3, 0.3
    h0 = 1e-6
    kH = hertz_constant(E, nu, E, nu, R, R)
    c = np.full(3, BOX / 2)
    s = two_grains(
        R, R, c, c + [2 * R - h0, 0, 0], rho=(HEAVY, HEAVY), friction=mu, fixed=(True, False)
    )
    dt = 1e-7
    sim = Simulation(s, platform="Numba", dt=dt, chunk=1)
    e = np.array([0.0, 0.6, -0.8])
    set_velocity(sim, 1, 0.1 * e, sphere_mass(HEAVY, R))
    sim.run(100)  # 1e-6 m of travel: beyond the elastic range (~2.4e-7 m)
    w_a = sim.angular_velocities()[1]
    sim.run(1)
    w_b = sim.angular_velocities()[1]
    cs = sim.contacts()
    x = sim.positions()
    n = (x[1] - x[0]) / np.linalg.norm(x[1] - x[0])
    hh = 2 * R - np.linalg.norm(x[1] - x[0])
    fn = kH * hh**1.5
    assert cs.sliding[0]
    et = e - (e @ n) * n
    et /= np.linalg.norm(et)
    np.testing.assert_allclose(cs.tangential_force[0], -mu * fn * et, rtol=0, atol=1e-6 * fn)
    torque = (w_b - w_a) * 0.4 * sphere_mass(HEAVY, R) * R**2 / dt
    expect = np.cross(-(R - hh / 2) * n, cs.force[0])
    np.testing.assert_allclose(torque, expect, rtol=0, atol=1e-5 * np.linalg.norm(expect))


# --------------------------------------------------------------------------- Hertz impact
def _collide(R0, R1, E, nu, rho, v0, damping=0.0, nsub=400):
    """Head-on collision along x, grain 1 approaching grain 0 at v0; returns the record
    (overlaps, times, positions, velocities) and the theory of the undamped impact."""
    es = estar(E[0], nu[0], E[1], nu[1])
    rs = R0 * R1 / (R0 + R1)
    m0, m1 = sphere_mass(rho[0], R0), sphere_mass(rho[1], R1)
    ms = m0 * m1 / (m0 + m1)
    hmax = (15 * ms * v0**2 / (16 * es * math.sqrt(rs))) ** 0.4  # Landau-Lifshitz
    tc = 2.9432 * hmax / v0
    c = np.full(3, BOX / 2)
    gap = 0.2 * hmax
    x0, x1 = c, c + [R0 + R1 + gap, 0, 0]
    v = np.array([[m1 * v0 / (m0 + m1), 0, 0], [-m0 * v0 / (m0 + m1), 0, 0]])  # zero momentum
    s = two_grains(R0, R1, x0, x1, E=E, nu=nu, rho=rho, v=v, friction=0.0, damping=damping)
    sim = Simulation(s, platform="Numba", dt=tc / nsub, chunk=1)
    rec = dict(h=[], t=[], x=[], v=[], diss=[])  # every step, from the start
    started = False
    for _ in range(4 * nsub):
        sim.run(1)
        x, vv = sim.positions(), sim.velocities()
        h = R0 + R1 - np.linalg.norm(x[1] - x[0])
        rec["h"].append(h)
        rec["t"].append(sim.time)
        rec["x"].append(x)
        rec["v"].append(vv)
        rec["diss"].append(sim.dissipated_energy)
        started = started or h > 0
        if started and h <= 0:
            break
    rec = {k: np.array(a) for k, a in rec.items()}
    rec.update(hmax=hmax, tc=tc, mstar=ms, v0=v0, sim=sim, kH=4 / 3 * es * math.sqrt(rs))
    return rec


UNEQUAL = dict(R0=5e-4, R1=3e-4, E=(70e9, 200e9), nu=(0.3, 0.28), rho=(2500.0, 7800.0))


@pytest.mark.parametrize("case", ["glass", "glass-steel"])
def test_hertz_impact_with_constants_from_E_nu(case):
    """Undamped head-on impact: maximum overlap and contact duration of Hertz theory with
    E*, R*, m* computed here (equal glass beads; glass bead 0.5 mm on steel bead 0.3 mm)."""
    p = (
        dict(R0=5e-4, R1=5e-4, E=(70e9, 70e9), nu=(0.3, 0.3), rho=(2500.0, 2500.0))
        if case == "glass"
        else UNEQUAL
    )
    r = _collide(v0=0.1, **p)
    assert r["h"].max() == pytest.approx(r["hmax"], rel=1e-4)  # measured: 1.6e-6
    inside = np.flatnonzero(r["h"] > 0)
    duration = r["t"][inside[-1] + 1] - r["t"][inside[0]]
    assert duration == pytest.approx(r["tc"], rel=5e-3)  # 2 steps of tc/400
    vrel = r["v"][-1][1] - r["v"][-1][0]
    assert vrel[0] == pytest.approx(0.1, rel=1e-3)


def _restitution_ode(zeta, kH, ms, v0=0.1):
    """e of m* h'' = -k_H h^1.5 - 2 zeta sqrt(m* 1.5 k_H h^0.5) h', force >= 0."""

    def rhs(t, y):
        h, hd = y
        hp = max(h, 0.0)
        f = kH * hp**1.5 + 2 * zeta * math.sqrt(ms * 1.5 * kH * math.sqrt(hp)) * hd
        return [hd, -max(f, 0.0) / ms]

    ev = lambda t, y: y[0] if t > 0 else 1.0  # noqa: E731
    ev.terminal, ev.direction = True, -1
    sol = solve_ivp(rhs, [0, 1], [0.0, v0], events=ev, rtol=1e-11, atol=1e-16, max_step=1e-8)
    return -sol.y_events[0][0][1] / v0


def test_damped_unequal_collision_restitution_and_dissipation():
    """Damped (zeta = 0.3) glass-steel collision:
    * restitution coefficient = that of the damped Hertz ODE with k_H, m* from E, nu here;
    * energy dissipated = direct sum over the steps of the damping force times the
      relative normal displacement, sum_k c_k (Δh_k)^2/dt with c = 2 zeta sqrt(m* K_N(h_k))
      (the damping force is what F_N = max(F_el + F_d, 0) adds to F_el), computed from the
      engine's positions with the damping law written here;
    * both equal the kinetic energy lost, (1/2) m* (v0^2 - v_f^2), and the engine's
      dissipated_energy (its book-keeping)."""
    zeta, v0 = 0.3, 0.1
    r = _collide(v0=v0, damping=zeta, nsub=800, **UNEQUAL)
    ms, kH = r["mstar"], r["kH"]
    vrel = r["v"][-1][1] - r["v"][-1][0]
    e = vrel[0] / v0  # grain 1 recedes along +x after the bounce
    assert e == pytest.approx(_restitution_ode(zeta, kH, ms, v0), rel=1.5e-3)  # meas. 4e-4
    x = r["x"]
    sep = np.linalg.norm(x[:, 1] - x[:, 0], axis=1)
    dsep = np.diff(sep)  # change of centre distance over each step
    r["h"] = r["h"][1:]
    h = r["h"]
    dt = r["sim"].dt
    touching = h > 0
    hp = np.where(touching, h, 0.0)
    f_el = kH * hp**1.5
    f_d = -2 * zeta * np.sqrt(ms * 1.5 * kH * np.sqrt(hp)) * dsep / dt
    f_damp = np.maximum(f_el + f_d, 0.0) - f_el  # damping part actually applied
    direct = float(np.sum(np.where(touching, -f_damp * dsep, 0.0)))
    lost = 0.5 * ms * (v0**2 - vrel[0] ** 2)
    assert direct == pytest.approx(lost, rel=3e-3)  # measured 1.1e-3 (first order in dt)
    assert r["diss"][-1] == pytest.approx(lost, rel=1e-3)
    assert lost > 0.3 * 0.5 * ms * v0**2  # strongly damped: the test is not vacuous


# --------------------------------------------------------------------------- kinetic stress
def test_kinetic_stress_of_a_gas_is_compressive():
    """A dilute gas (no contacts) with known velocities: sigma = (1/V) sum_i m_i v_i v_i
    (003 Eq. 5). Compression positive: a gas pushes outwards on the walls, so its pressure
    P = 2 E_kin/(3V) (ideal gas) is positive."""
    rng = np.random.default_rng(4)
    n, R = 8, 5e-4
    g = np.array([[a, b, c] for a in (0.25, 0.75) for b in (0.25, 0.75) for c in (0.25, 0.75)])
    x = g * BOX
    v = rng.normal(scale=0.3, size=(n, 3))
    st = State(
        radius=np.full(n, R),
        position=x,
        cell=np.diag([BOX] * 3),
        velocity=v,
        materials=Materials(np.array([70e9]), np.array([0.3]), np.array([2500.0])),
    )
    sim = Simulation(st, platform="Numba")
    m = sphere_mass(2500.0, R)
    V = BOX**3
    expected = m * np.einsum("ia,ib->ab", v, v) / V
    np.testing.assert_allclose(sim.stress(), expected, rtol=1e-12)
    ekin = 0.5 * m * np.sum(v * v)
    assert sim.pressure() == pytest.approx(2 * ekin / (3 * V), rel=1e-12)
    assert sim.pressure() > 0
    # and after free flight (no collisions in 100 steps) nothing changes
    sim.run(100)
    np.testing.assert_allclose(sim.stress(), expected, rtol=1e-12)
