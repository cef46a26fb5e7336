"""Objectivity of the compiled kernels (Numba, OpenMM Reference and CPU), not only of the
NumPy form of the contact law (tests/test_engine.py).

A pair and a five-grain cluster, in contact with a tangential force history below the
Coulomb cap, are driven through a rigid motion: an orbit of the centres about the centre
of mass, the same spin of every grain (so that the whole configuration rotates as one
rigid body, with a component of the rotation along the contact normals: a twist), plus a
uniform translation. Every step is imposed kinematically: before the step the velocities
are set so that the drift of docs/ENGINE.md (x += dt (v + dt F/2m), psi = dt (w + dt T/2I))
lands exactly on the rotated configuration. A rigid motion creates no relative
displacement of the contact points (the law's Delta is O(psi^3)), so after a rotation Q:

* every contact force (normal and tangential history) is Q times its initial value;
* every grain force and torque is Q times its initial value;
* the overlaps and |F_T| are unchanged, F_T stays orthogonal to the normal.

The reference values are the initial forces rotated by Q (computed here), not another
backend's output.
"""

import numpy as np
import pytest
from helpers import R, random_rotation

from openmm_gran.engine.simulation import Simulation, available_platforms
from openmm_gran.state.state import ContactModel, Contacts, State

PLATFORMS = ["Numba"] + [p for p in ("Reference", "CPU") if p in available_platforms()]
BOX = 40 * R
NSTEPS = 300
ANGLE = 0.6  # rad, total rotation
DT = 1e-7  # s (the motion is imposed: dt only scales the velocities)


def rotation(vec):
    t = np.linalg.norm(vec)
    if t == 0:
        return np.eye(3)
    k = vec / t
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(t) * kx + (1 - np.cos(t)) * kx @ kx


def cluster(n, seed):
    """n equal beads, each overlapping a previous one by 2e-4 of the diameter; the
    contacts (found here by brute force) carry tangential forces of random direction at
    0.4 mu F_N (F_N = Hertz force, computed here from E, nu)."""
    rng = np.random.default_rng(seed)
    x = np.zeros((n, 3))
    for k in range(1, n):
        while True:
            d = rng.normal(size=3)
            p = x[rng.integers(k)] + d / np.linalg.norm(d) * 2 * R * (1 - 2e-4)
            if np.all(np.linalg.norm(x[:k] - p, axis=1) > 2 * R * (1 - 3e-4)):
                x[k] = p
                break
    x += BOX / 2
    mu = 0.5
    E, nu = 70e9, 0.3
    kh = 4.0 / 3.0 * (E / (2 * (1 - nu**2))) * np.sqrt(R / 2)
    pairs, tf = [], []
    for i in range(n):
        for j in range(i + 1, n):
            r = x[j] - x[i]
            h = 2 * R - np.linalg.norm(r)
            if h > 0:
                nrm = r / np.linalg.norm(r)
                t = rng.normal(size=3)
                t -= (t @ nrm) * nrm
                pairs.append((i, j))
                tf.append(0.4 * mu * kh * h**1.5 * t / np.linalg.norm(t))
    assert len(pairs) >= n - 1
    s = State(
        radius=np.full(n, R),
        position=x,
        cell=np.diag([BOX] * 3),
        contact_model=ContactModel(mu, 0.3, "mindlin"),
        contacts=Contacts(
            np.array(pairs, np.int64), np.zeros((len(pairs), 3), np.int64), np.array(tf)
        ),
    )
    return s


def drive_rigidly(sim, x0, axis, velocity, nsteps, angle):
    """Impose the rigid motion x_k = c + k V dt + Q(k psi)(x0 - c), every grain spinning
    at psi/dt about `axis`. Returns the total rotation matrix."""
    m = sim.static.mass[:, None]
    inertia = sim.static.inertia[:, None]
    c = (m * x0).sum(0) / m.sum()
    step = axis / np.linalg.norm(axis) * angle / nsteps
    for k in range(nsteps):
        target = c + (k + 1) * velocity * DT + (x0 - c) @ rotation((k + 1) * step).T
        d = sim.backend.pull()
        d.v = (target - d.x) / DT - 0.5 * DT * d.force / m
        d.w = np.tile(step / DT, (len(x0), 1)) - 0.5 * DT * d.torque / inertia
        sim.backend.push(d)
        sim.run(1)
    return rotation(nsteps * step)


def _cases():
    """Every platform on a pair and on the cluster; the OpenMM ones beyond one pair (CPU)
    and one cluster (Reference) are marked slow (an OpenMM Context costs ~10 s each)."""
    keep = {("CPU", 2, 0), ("Reference", 5, 2)}
    for platform in PLATFORMS:
        for n, seed in [(2, 0), (2, 1), (5, 2), (5, 3)]:
            slow = platform != "Numba" and (platform, n, seed) not in keep
            yield pytest.param(platform, n, seed, marks=[pytest.mark.slow] if slow else [])


@pytest.mark.parametrize("platform, n, seed", list(_cases()))
def test_rigid_rotation_rotates_forces_torques_and_history(platform, n, seed):
    s = cluster(n, seed)
    sim = Simulation(s, platform=platform, dt=DT, chunk=1)
    d0 = sim.backend.pull()
    fc0, f0, t0, rb0 = d0.fc.copy(), d0.force.copy(), d0.torque.copy(), d0.rb.copy()
    c0 = sim.contacts()
    ft0 = np.linalg.norm(c0.tangential_force, axis=1)
    assert len(c0) >= n - 1 and np.all(ft0 > 0.1 * c0.normal_force)
    rng = np.random.default_rng(seed + 10)
    axis = random_rotation(seed) @ np.array([0.3, -0.5, 0.8])
    q = drive_rigidly(sim, s.position.copy(), axis, rng.normal(scale=1e-3, size=3), NSTEPS, ANGLE)
    d = sim.backend.pull()
    # the motion was imposed exactly: the branch vectors are the rotated ones
    np.testing.assert_allclose(d.rb, rb0 @ q.T, rtol=0, atol=1e-12 * R)
    assert sim.rebuilds >= 1  # the history also went through list rebuilds
    c = sim.contacts()
    np.testing.assert_array_equal(c.pairs, c0.pairs)
    assert not c.sliding.any()
    np.testing.assert_allclose(c.overlap, c0.overlap, rtol=1e-9)
    # normal force: the same expansion leaves Delta_n = d psi^4/24, which only the viscous
    # term 2 zeta sqrt(m* K_N) Delta_n/dt sees
    psi = ANGLE / NSTEPS
    dist = np.linalg.norm(c.branch, axis=1)
    zeta, mstar = s.contact_model.damping_ratio, s.mass[0] / 2
    viscous = 2 * zeta * np.sqrt(mstar * c.kn) * dist * psi**4 / 24 / DT
    assert np.all(
        np.abs(c.normal_force - c0.normal_force) <= 1.5 * viscous + 1e-12 * c0.normal_force
    )
    # The step's relative displacement of a rigidly rotated contact is not exactly 0:
    # with the mid-step normal, Delta = (r - rb) - d psi x (n + n_o)/2 leaves
    # d (psi^3/12) k x r/d + O(psi^4) (Taylor expansion of the rotation of r by psi about
    # k), so the tangential force drifts by at most K_T d psi^3/12 per step. The kernels
    # must rotate the history within that bound (measured: just below it, and it scales
    # as psi^2 at fixed total angle).
    bound = NSTEPS * c.kt * dist * psi**3 / 12
    tol = 1.2 * bound + 1e-9 * np.abs(fc0).max()
    err = np.linalg.norm(c.tangential_force - c0.tangential_force @ q.T, axis=1)
    assert np.all(err <= tol), (err, bound)
    err = np.linalg.norm(d.fc - fc0 @ q.T, axis=1)
    assert np.all(err <= tol), (err, bound)
    assert np.all(
        np.abs(np.einsum("ij,ij->i", c.tangential_force, c.normal)) < 1e-9 * np.abs(fc0).max()
    )
    # grain forces and torques: sums of the contact forces (lever arms <= R)
    per_grain = np.zeros(n)
    np.add.at(per_grain, c.pairs[:, 0], tol)
    np.add.at(per_grain, c.pairs[:, 1], tol)
    assert np.all(np.linalg.norm(d.force - f0 @ q.T, axis=1) <= per_grain)
    assert np.all(np.linalg.norm(d.torque - t0 @ q.T, axis=1) <= R * per_grain)
    # the check is not empty: the history is large against the bound, and has a torque
    assert np.all(ft0 > 50 * tol)
    assert np.abs(t0).max() > 0.1 * np.abs(fc0).max() * R
