"""Property-based tests (hypothesis) of the contact law, where a handful of examples cannot
cover the space of radii, materials, overlaps, histories and motions.

* objectivity: the NumPy contact update (the reference the kernels are tested against)
  commutes with any rigid rotation Q of its inputs, sliding, damping and unloading included;
* action-reaction: one step of the compiled kernels (Numba, OpenMM Reference) on a random
  pair with random history: F_i + F_j = 0 and T_i + T_j + r x F_j = 0 (no net force, no net
  moment: lever arms l_i + l_j = d);
* energy bookkeeping of random elastic collisions (no damping, any friction, unequal
  radii and materials, oblique impacts with spins): kinetic energy before = kinetic energy
  after + dissipated energy (the Numba backend's book), dissipation >= 0, momentum and
  angular momentum conserved, and, frictionless, no dissipation and the Hertz contact
  duration t_c = 2.943 (15 m* / (16 E* sqrt R*))^(2/5) v_n^(-1/5) (computed here).
"""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from openmm_gran.contact import numpy_law as cnp
from openmm_gran.engine.simulation import Simulation, available_platforms
from openmm_gran.state.state import ContactModel, Contacts, Materials, State

SETTINGS = dict(
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def unit(v):
    return v / np.linalg.norm(v)


def tangent(n, v):
    """Unit vector orthogonal to the unit vector n, along the part of v orthogonal to n
    (or any orthogonal direction when v is nearly parallel to n)."""
    t = v - (v @ n) * n
    if np.linalg.norm(t) < 1e-3 * np.linalg.norm(v):
        t = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    return unit(t)


vectors = (
    st.lists(st.floats(-1, 1), min_size=3, max_size=3)
    .map(np.array)
    .filter(lambda v: np.linalg.norm(v) > 0.1)
)
quaternions = (
    st.lists(st.floats(-1, 1), min_size=4, max_size=4)
    .map(np.array)
    .filter(lambda q: np.linalg.norm(q) > 0.1)
)


def rotation_of(q):
    w, x, y, z = unit(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def two_materials(E, nu, rho=2500.0):
    return Materials(np.array(E, float), np.array(nu, float), np.full(2, rho))


@st.composite
def contact_situations(draw):
    """A pair with the state of the last step (branch vector, force with a tangential
    part up to 1.5 mu F_N: sliding happens) and the rotation increments of this step."""
    ri, rj = draw(st.floats(2e-4, 1e-3)), draw(st.floats(2e-4, 1e-3))
    E = [draw(st.floats(1e9, 2e11)), draw(st.floats(1e9, 2e11))]
    nu = [draw(st.floats(0.0, 0.45)), draw(st.floats(0.0, 0.45))]
    mats = two_materials(E, nu)
    mass = np.array([draw(st.floats(1e-7, 1e-5)), draw(st.floats(1e-7, 1e-5))])
    c = cnp.pair_constants(
        np.array([0]), np.array([1]), np.array([ri, rj]), np.array([0, 1]), mats, mass
    )
    rs = ri * rj / (ri + rj)
    h_o = draw(st.floats(1e-6, 1e-2)) * rs
    n_o = unit(draw(vectors))
    rb = (ri + rj - h_o) * n_o
    step = draw(st.floats(0.0, 1e-3)) * rs * unit(draw(vectors))  # relative motion
    r = rb + step
    fn_o = cnp.normal_force(np.array([h_o]), c.hertz)[0]
    t = tangent(n_o, draw(vectors))
    mu = draw(st.one_of(st.just(0.0), st.floats(1e-3, 1.0)))
    fc = fn_o * n_o + draw(st.floats(0.0, 1.5)) * max(mu, 0.1) * fn_o * t
    psi_i = draw(st.floats(0.0, 1e-2)) * unit(draw(vectors))
    psi_j = draw(st.floats(0.0, 1e-2)) * unit(draw(vectors))
    zeta = draw(st.floats(0.0, 0.9))
    dt = draw(st.floats(1e-8, 1e-6))
    return dict(
        r=r[None],
        rb=rb[None],
        fc=fc[None],
        psi_i=psi_i[None],
        psi_j=psi_j[None],
        c=c,
        mu=mu,
        zeta=zeta,
        dt=dt,
    )


@settings(max_examples=300, **SETTINGS)
@given(contact_situations(), quaternions)
def test_contact_update_commutes_with_rotations(s, q):
    Q = rotation_of(q)
    a = cnp.contact_update(
        s["r"], s["rb"], s["fc"], s["psi_i"], s["psi_j"], s["c"], s["mu"], s["zeta"], s["dt"]
    )
    b = cnp.contact_update(
        s["r"] @ Q.T,
        s["rb"] @ Q.T,
        s["fc"] @ Q.T,
        s["psi_i"] @ Q.T,
        s["psi_j"] @ Q.T,
        s["c"],
        s["mu"],
        s["zeta"],
        s["dt"],
    )
    scale = np.abs(s["fc"]).max() + np.abs(a.force).max()
    # round-off of the rotated inputs (a few eps of the centre distance d) is amplified
    # by the conditioning of the law: d/h in the Hertz force, K_T and the viscous
    # coefficient 2 zeta sqrt(m* K_N)/dt on the displacement of the step
    c = s["c"]
    d = float(np.linalg.norm(s["r"]))
    h_o = float(c.ri[0] + c.rj[0]) - float(np.linalg.norm(s["rb"]))
    h = min(x for x in (float(a.overlap[0]), h_o) if x > 0)  # the contact may open
    kn = 1.5 * float(c.hertz[0]) * np.sqrt(h)
    stiff = float(c.alpha_t[0]) * kn + 2 * s["zeta"] * np.sqrt(float(c.mstar[0]) * kn) / s["dt"]
    ftol = 1e-10 * scale + 1e-14 * (d / h) * scale + 1e-14 * d * stiff
    np.testing.assert_allclose(b.force, a.force @ Q.T, rtol=0, atol=ftol)
    np.testing.assert_allclose(b.tangential, a.tangential @ Q.T, rtol=0, atol=ftol)
    np.testing.assert_allclose(b.normal, a.normal @ Q.T, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.overlap, a.overlap, rtol=0, atol=1e-14 * d)
    np.testing.assert_allclose(b.normal_force, a.normal_force, rtol=0, atol=ftol)
    # energies: the force tolerance times the displacements they multiply
    e = float(np.abs(a.elastic_energy).max()) + 0.4 * float(c.hertz[0]) * h_o**2.5
    # the step's displacement of the contact points: the translation plus the rotations
    move = float(np.linalg.norm(s["r"] - s["rb"])) + float(
        c.ri[0] * np.linalg.norm(s["psi_i"]) + c.rj[0] * np.linalg.norm(s["psi_j"])
    )
    etol = (1e-10 + 1e-14 * d / h) * (e + scale * move) + ftol * (h + move)
    np.testing.assert_allclose(b.elastic_energy, a.elastic_energy, rtol=0, atol=etol)
    np.testing.assert_allclose(b.dissipated, a.dissipated, rtol=0, atol=etol)
    # Coulomb: |F_T| <= mu F_N, F_T orthogonal to n
    ft = np.linalg.norm(a.tangential, axis=1)
    assert np.all(ft <= s["mu"] * a.normal_force * (1 + 1e-12) + 1e-300)
    assert abs(float(a.tangential[0] @ a.normal[0])) <= 1e-10 * scale


# --------------------------------------------------------------------- action-reaction
# OpenMM Reference builds a Context per example (seconds each on a loaded machine): slow
PAIR_PLATFORMS = ["Numba"] + [
    pytest.param(p, marks=pytest.mark.slow) for p in ("Reference",) if p in available_platforms()
]


@st.composite
def pair_states(draw):
    """Two unequal beads of two materials in contact in a large box, with a tangential
    history (up to 1.5 mu F_N), random velocities and spins."""
    ri, rj = draw(st.floats(2e-4, 1e-3)), draw(st.floats(2e-4, 1e-3))
    box = 20 * 1e-3
    n = unit(draw(vectors))
    rs = ri * rj / (ri + rj)
    h = draw(st.floats(1e-5, 5e-3)) * rs
    x = np.array([np.full(3, box / 2), box / 2 + (ri + rj - h) * n])
    E = [draw(st.floats(5e9, 1e11)), draw(st.floats(5e9, 1e11))]
    nu = [draw(st.floats(0.05, 0.45)), draw(st.floats(0.05, 0.45))]
    mats = two_materials(E, nu, rho=draw(st.floats(1000.0, 8000.0)))
    mu = draw(st.floats(0.05, 1.0))
    c = cnp.pair_constants(
        np.array([0]), np.array([1]), np.array([ri, rj]), np.array([0, 1]), mats, np.ones(2)
    )
    fn = cnp.normal_force(np.array([h]), c.hertz)[0]
    t = tangent(n, draw(vectors))
    ft = draw(st.floats(0.0, 1.5)) * mu * fn * t
    # dt well inside the stability limit of this pair; the grains move by at most 0.1 h
    # in the (up to 5) steps: the pair stays in contact
    m = mats.density * 4 / 3 * np.pi * np.array([ri, rj]) ** 3
    kn = 1.5 * float(c.hertz[0]) * np.sqrt(h)
    dt = 0.02 * np.sqrt(m.min() / kn)
    vscale = draw(st.floats(1e-3, 2e-2)) * h / dt
    v = vscale * np.array([draw(vectors), draw(vectors)])
    w = vscale / rs * np.array([draw(vectors), draw(vectors)])
    return State(
        radius=np.array([ri, rj]),
        position=x,
        cell=np.diag([box] * 3),
        materials=mats,
        material=np.array([0, 1]),
        velocity=v,
        angular_velocity=w,
        contact_model=ContactModel(mu, draw(st.floats(0.0, 0.9)), "mindlin"),
        contacts=Contacts(np.array([[0, 1]]), np.zeros((1, 3), np.int64), ft[None]),
    ), dt


@pytest.mark.parametrize("platform", PAIR_PLATFORMS)
@settings(max_examples=20, **SETTINGS)
@given(s=pair_states(), nsteps=st.integers(1, 5))
def test_kernel_step_has_no_net_force_or_moment(platform, s, nsteps):
    s, dt = s
    sim = Simulation(s, platform=platform, chunk=nsteps, dt=dt)
    sim.run(nsteps)
    d = sim.backend.pull()
    fc = d.fc[0]
    assert sim.contacts().overlap[0] > 0
    # strong damping of an opening contact may cancel the force (no tension): nothing to see
    assume(np.linalg.norm(fc) > 0)
    scale = np.linalg.norm(fc)
    np.testing.assert_allclose(d.force[0] + d.force[1], 0.0, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(d.force[1], fc, rtol=0, atol=1e-12 * scale)
    r = d.rb[0]
    moment = d.torque[0] + d.torque[1] + np.cross(r, d.force[1])
    np.testing.assert_allclose(moment, 0.0, rtol=0, atol=1e-11 * scale * np.linalg.norm(r))


# --------------------------------------------------------------------- collisions
def hertz_duration(state, vn):
    """Contact duration of a frictionless elastic Hertz impact (Johnson 1985 Sect. 11.4):
    t_c = 2.943 (15 m* / (16 E* sqrt(R*)))^(2/5) vn^(-1/5)."""
    E = state.materials.young_modulus[state.material]
    nu = state.materials.poisson_ratio[state.material]
    estar = 1.0 / np.sum((1 - nu**2) / E)
    ri, rj = state.radius
    rstar = ri * rj / (ri + rj)
    m = state.mass
    mstar = m[0] * m[1] / (m[0] + m[1])
    return 2.943 * (15 * mstar / (16 * estar * math.sqrt(rstar))) ** 0.4 * vn**-0.2


@st.composite
def collisions(draw):
    """An oblique impact of two unequal beads of two materials, with spins; the beads
    start 3 steps (dt = t_c/400) from contact."""
    ri, rj = draw(st.floats(2e-4, 1e-3)), draw(st.floats(2e-4, 1e-3))
    E = [draw(st.floats(5e9, 1e11)), draw(st.floats(5e9, 1e11))]
    nu = [draw(st.floats(0.05, 0.45)), draw(st.floats(0.05, 0.45))]
    rho = [draw(st.floats(1000.0, 8000.0)), draw(st.floats(1000.0, 8000.0))]
    mats = Materials(np.array(E), np.array(nu), np.array(rho))
    mu = draw(st.sampled_from([0.0, 0.0, 0.1, 0.3, 0.8]))
    vn = draw(st.floats(0.01, 1.0))
    e = unit(draw(vectors))
    vt = draw(st.floats(0.0, 2.0)) * vn * tangent(e, draw(vectors))
    box = 40e-3

    def state(gap):
        x = np.array([np.full(3, box / 2), box / 2 + (ri + rj + gap) * e])
        return State(
            radius=np.array([ri, rj]),
            position=x,
            cell=np.diag([box] * 3),
            materials=mats,
            material=np.array([0, 1]),
            contact_model=ContactModel(mu, 0.0, "mindlin" if mu > 0 else "none"),
        )

    dt = hertz_duration(state(0.0), vn) / 400
    s = state(3 * vn * dt)
    m = s.mass
    vrel = -vn * e + vt
    drift = draw(st.floats(0, 1)) * vn * unit(draw(vectors))
    s.velocity = np.array([-m[1] / m.sum() * vrel, m[0] / m.sum() * vrel]) + drift
    s.angular_velocity = (
        draw(st.floats(0.0, 2.0))
        * vn
        / np.array([[ri], [rj]])
        * np.array([unit(draw(vectors)), unit(draw(vectors))])
    )
    return s, vn, dt


def kinetic(sim):
    v, w = sim.velocities(), sim.angular_velocities()
    return 0.5 * float(
        np.sum(sim.static.mass * np.einsum("ij,ij->i", v, v))
        + np.sum(sim.static.inertia * np.einsum("ij,ij->i", w, w))
    )


def momenta(sim):
    m, inertia = sim.static.mass[:, None], sim.static.inertia[:, None]
    x, v, w = sim.positions(), sim.velocities(), sim.angular_velocities()
    return (m * v).sum(0), (m * np.cross(x, v) + inertia * w).sum(0)


@settings(max_examples=40, **SETTINGS)
@given(collisions())
def test_random_elastic_collisions_keep_the_energy_books(case):
    s, vn, dt = case
    tc = hertz_duration(s, vn)
    sim = Simulation(s, platform="Numba", dt=dt, chunk=1)
    ke0 = kinetic(sim)
    p0, l0 = momenta(sim)
    touched, steps_in_contact = False, 0
    for _ in range(4000):
        sim.run(1)
        if np.any(sim.backend.pull().fc != 0):
            touched = True
            steps_in_contact += 1
        elif touched:
            break
    assert touched and not len(sim.contacts()), "the collision must be over"
    ke1, diss = kinetic(sim), sim.dissipated_energy
    p1, l1 = momenta(sim)
    pscale = float(np.sum(s.mass * np.linalg.norm(s.velocity, axis=1)))
    np.testing.assert_allclose(p1, p0, rtol=0, atol=1e-12 * pscale)
    lscale = float(
        np.sum(s.mass * np.linalg.norm(np.cross(s.position, s.velocity), axis=1))
        + np.sum(s.inertia * np.linalg.norm(s.angular_velocity, axis=1))
    )
    np.testing.assert_allclose(l1, l0, rtol=0, atol=1e-9 * lscale)
    # the books close (velocity Verlet: O(dt^2))
    assert abs(ke1 + diss - ke0) <= 1e-4 * ke0, (ke0, ke1, diss)
    assert diss >= -1e-4 * ke0
    if s.contact_model.friction == 0:
        assert abs(diss) <= 1e-6 * ke0
        assert abs(ke1 - ke0) <= 1e-4 * ke0
        assert steps_in_contact * dt == pytest.approx(tc, rel=0.01)
