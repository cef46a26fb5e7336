"""OpenMMBackend against a plain NumPy implementation of the time step of docs/ENGINE.md.

The reference loop below is written from ENGINE.md with openmm_gran.contact.numpy_law only; it
shares no code with the backend.
"""

from __future__ import annotations

import copy
import os

import numpy as np
import openmm
import pytest

from openmm_gran.contact.numpy_law import (
    contact_torques,
    contact_update,
    lever_arms,
    pair_constants,
)
from openmm_gran.engine.backends.base import Dynamics, Static
from openmm_gran.engine.backends.openmm_backend import OpenMMBackend, available_platforms
from openmm_gran.engine.neighbors import find_pairs
from openmm_gran.state.state import Materials

R0 = 5e-4
DENSITY = 2500.0
DT = 1e-7
PLATFORMS = [p for p in ("Reference", "CPU") if p in available_platforms()] + [
    p for p in os.environ.get("OPENMM_GRAN_TEST_PLATFORMS", "").split(",") if p
]


# ------------------------------------------------------------------ configurations
def make_static(
    radius, friction=0.3, damping=0.1, tangential="mindlin", fixed=None, skin=1e-4, dt=DT
):
    n = len(radius)
    mass = DENSITY * (4.0 / 3.0) * np.pi * radius**3
    return Static(
        radius=radius,
        mass=mass,
        inertia=0.4 * mass * radius**2,
        fixed=np.zeros(n, bool) if fixed is None else fixed,
        material=np.zeros(n, np.int64),
        materials=Materials.glass(),
        friction=friction,
        damping_ratio=damping,
        tangential=tangential,
        dt=dt,
        skin=skin,
    )


def lattice(m, rng, spacing=2 * R0 - 1e-6, jitter=4e-7, polydisperse=0.0):
    """m^3 grains on a jittered simple cubic lattice, overlaps ~ 1e-6 m (some pairs apart)."""
    g = np.arange(m) * spacing
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    x = x + rng.uniform(-jitter, jitter, x.shape) + 0.3 * spacing
    radius = R0 * (1 + polydisperse * rng.uniform(-1, 1, len(x)))
    return x, radius, np.full(3, m * spacing)


def make_dynamics(static, x, lengths, rng, vscale=0.02, wscale=20.0, history=True):
    """Random velocities, ω and a random (partly sliding) tangential history."""
    radius = static.radius
    i, j, img, _ = find_pairs(x, radius, lengths, static.skin)
    assert len(i) > 0
    consts = pair_constants(i, j, radius, static.material, static.materials, static.mass)
    r = x[j] + img * lengths - x[i]
    n = len(x)
    v = rng.normal(0, vscale, (n, 3))
    w = rng.normal(0, wscale, (n, 3))
    v[static.fixed] = 0
    w[static.fixed] = 0
    rb = r + rng.normal(0, 2e-9, r.shape)
    d = np.linalg.norm(r, axis=1)
    h = consts.ri + consts.rj - d
    nrm = r / d[:, None]
    fn = consts.hertz * np.maximum(h, 0) ** 1.5
    fc = fn[:, None] * nrm
    if history:
        t = rng.normal(0, 1, r.shape)
        t -= np.einsum("ij,ij->i", t, nrm)[:, None] * nrm
        t /= np.linalg.norm(t, axis=1)[:, None]
        mag = static.friction * fn * rng.uniform(0.2, 1.2, len(fn))  # some beyond the cap
        fc += mag[:, None] * t
    fc[h <= 0] = 0
    force = np.zeros((n, 3))
    torque = np.zeros((n, 3))
    np.add.at(force, j, fc)
    np.add.at(force, i, -fc)
    ti, tj = contact_torques(fc, nrm, *lever_arms(h, consts.ri, consts.rj))
    np.add.at(torque, i, ti)
    np.add.at(torque, j, tj)
    return Dynamics(
        x=x.copy(),
        v=v,
        w=w,
        force=force,
        torque=torque,
        lengths=lengths.copy(),
        pi=i,
        pj=j,
        img=img,
        fc=fc,
        rb=rb,
        consts=consts,
        build_x=x.copy(),
        build_lengths=lengths.copy(),
    )


# ------------------------------------------------------------ NumPy reference step
def reference_steps(static: Static, dyn: Dynamics, nsteps: int, erate):
    """ENGINE.md, literally: returns x, v, w, force, torque, lengths, fc, rb."""
    dt = static.dt
    m = static.mass[:, None]
    inertia = static.inertia[:, None]
    free = ~static.fixed
    x, v, w = dyn.x.copy(), dyn.v.copy(), dyn.w.copy()
    F, T = dyn.force.copy(), dyn.torque.copy()
    L = dyn.lengths.copy()
    fc, rb = dyn.fc.copy(), dyn.rb.copy()
    pi, pj, img, c = dyn.pi, dyn.pj, dyn.img, dyn.consts
    erate = np.asarray(erate, float)
    for k in range(nsteps):
        if not (k == 0 and dyn.mid_step):
            v[free] += (dt / 2) * F[free] / m[free]
            w[free] += (dt / 2) * T[free] / inertia[free]
        L_new = L * (1 + erate * dt)
        x = (L_new / L) * x
        L = L_new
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
            static.tangential,
        )
        fc, rb = cu.force, r
        F = np.zeros_like(x)
        T = np.zeros_like(x)
        np.add.at(F, pj, fc)
        np.add.at(F, pi, -fc)
        ti, tj = contact_torques(fc, cu.normal, cu.arm_i, cu.arm_j)
        np.add.at(T, pi, ti)
        np.add.at(T, pj, tj)
        v[free] += (dt / 2) * F[free] / m[free]
        w[free] += (dt / 2) * T[free] / inertia[free]
    return dict(x=x, v=v, w=w, force=F, torque=T, lengths=L, fc=fc, rb=rb)


def rel_err(a, b):
    a, b = np.asarray(a), np.asarray(b)
    scale = np.max(np.abs(b))
    return float(np.max(np.abs(a - b)) / scale) if scale > 0 else float(np.max(np.abs(a)))


def assert_close(
    got: Dynamics, ref: dict, tol, fields=("x", "v", "w", "fc", "rb", "force", "torque", "lengths")
):
    errs = {k: rel_err(getattr(got, k), ref[k]) for k in fields}
    bad = {k: e for k, e in errs.items() if not e <= tol}
    assert not bad, f"relative errors above {tol}: {bad} (all: {errs})"


def dense_case(seed=0, m=3, **kw):
    rng = np.random.default_rng(seed)
    x, radius, lengths = lattice(m, rng, polydisperse=0.002)
    static = make_static(radius, **kw)
    dyn = make_dynamics(static, x, lengths, rng)
    return static, dyn


# ------------------------------------------------------------------------- tests
@pytest.mark.parametrize("platform", PLATFORMS)
def test_matches_numpy_reference(platform):
    static, dyn = dense_case(seed=1, m=2)
    # the case must exercise every branch: contacts, non-touching candidates, sliding
    r = dyn.branch_vectors()
    h = dyn.consts.ri + dyn.consts.rj - np.linalg.norm(r, axis=1)
    assert (h > 0).any() and (h <= 0).any()
    erate = np.array([30.0, -20.0, 5.0])
    be = OpenMMBackend(static, platform)
    be.push(dyn)
    done, rebuild = be.advance(1, erate)
    assert (done, rebuild) == (1, False)
    assert_close(be.pull(), reference_steps(static, dyn, 1, erate), 1e-10)
    done, rebuild = be.advance(9, erate)
    assert (done, rebuild) == (9, False)
    got = be.pull()
    ref = reference_steps(static, dyn, 10, erate)
    assert_close(got, ref, 1e-10)
    assert got.step == 10 and got.time == pytest.approx(10 * DT)
    assert np.all(np.isfinite(got.force))
    # the tangential history was active: some contact slides, some sticks
    cu_n = np.einsum("ij,ij->i", got.fc, got.rb / np.linalg.norm(got.rb, axis=1)[:, None])
    assert np.any(np.linalg.norm(got.fc, axis=1) ** 2 - cu_n**2 > 0)


def test_fixed_grains_and_push_pull_roundtrip():
    rng = np.random.default_rng(5)
    x, radius, lengths = lattice(2, rng)
    fixed = np.zeros(len(x), bool)
    fixed[[0, 3]] = True
    static = make_static(radius, fixed=fixed)
    dyn = make_dynamics(static, x, lengths, rng)
    be = OpenMMBackend(static, "Reference")
    be.push(dyn)
    got = be.pull()
    for k in ("x", "v", "w", "force", "torque", "fc", "rb", "lengths"):
        assert np.array_equal(getattr(got, k), getattr(dyn, k)), k
    be.advance(5, np.zeros(3))
    got = be.pull()
    assert np.all(got.v[fixed] == 0) and np.all(got.w[fixed] == 0)
    assert_close(got, reference_steps(static, dyn, 5, np.zeros(3)), 1e-10)
    # pushing the pulled state continues the same trajectory
    be.push(got)
    be.advance(3, np.zeros(3))
    assert_close(be.pull(), reference_steps(static, dyn, 8, np.zeros(3)), 1e-10)


def test_reference_and_cpu_agree():
    # OpenMM's CPU platform ships with every OpenMM build: its absence is an error
    assert "CPU" in available_platforms(), f"OpenMM has no CPU platform: {available_platforms()}"
    static, dyn = dense_case(seed=2, m=2)
    erate = np.array([-10.0, 10.0, 0.0])
    out = {}
    for platform in ("Reference", "CPU"):
        be = OpenMMBackend(static, platform)
        be.push(dyn)
        be.advance(20, erate)
        out[platform] = be.pull()
    assert_close(out["CPU"], vars(out["Reference"]), 1e-12)


@pytest.mark.parametrize("how", ["mu0", "none"])
def test_frictionless(how):
    kw = dict(friction=0.0) if how == "mu0" else dict(tangential="none")
    static, dyn = dense_case(seed=3, m=2, **kw)
    be = OpenMMBackend(static, "Reference")
    be.push(dyn)
    be.advance(5, np.array([1.0, 2.0, -3.0]))
    got = be.pull()
    ref = reference_steps(static, dyn, 5, np.array([1.0, 2.0, -3.0]))
    # torques are pure round-off here (n×Fc with Fc ∥ n): checked against |F| R below
    assert_close(got, ref, 1e-10, fields=("x", "v", "w", "fc", "rb", "force", "lengths"))
    # central forces: no tangential part, no torque
    n = got.rb / np.linalg.norm(got.rb, axis=1)[:, None]
    fn = np.einsum("ij,ij->i", got.fc, n)
    assert np.max(np.abs(got.fc - fn[:, None] * n)) <= 1e-14 * np.max(np.abs(got.fc))
    assert np.max(np.abs(got.torque)) <= 1e-14 * np.max(np.abs(got.force)) * R0


def test_unknown_platform():
    static, _ = dense_case(seed=4, m=2)
    with pytest.raises(ValueError) as exc:
        OpenMMBackend(static, "NoSuchPlatform")
    for name in available_platforms():
        assert name in str(exc.value)


def test_rebuild_requested_and_state_restored():
    """A chunk that would invalidate the neighbour list is not run past the limit."""
    static, dyn = dense_case(seed=6, m=2, skin=2e-8)
    be = OpenMMBackend(static, "Reference")
    be.push(dyn)
    done, rebuild = be.advance(50, np.zeros(3))
    assert rebuild and 0 <= done < 50
    got = be.pull()
    assert got.step == done
    assert_close(got, reference_steps(static, dyn, done, np.zeros(3)), 1e-10)
    u = got.x - got.build_x * got.lengths / got.build_lengths
    assert 2 * np.max(np.linalg.norm(u, axis=1)) < static.skin


def test_agrees_with_numba_backend():
    from openmm_gran.engine.backends.numba_backend import NumbaBackend

    static, dyn = dense_case(seed=7, m=3)  # 27 grains, periodic, every grain in contact
    erate = np.array([20.0, -10.0, -10.0])
    out = []
    ref = reference_steps(static, dyn, 50, erate)
    for be in (OpenMMBackend(static, "Reference"), NumbaBackend(static)):
        be.push(copy.deepcopy(dyn))  # a backend may work in the pushed arrays
        done = 0
        while done < 50:
            k, rebuild = be.advance(50 - done, erate)
            assert not rebuild
            done += k
        out.append(be.pull())
    assert_close(out[0], vars(out[1]), 1e-9)
    assert_close(out[0], ref, 1e-9)


def test_no_nan_in_any_force_group():
    """The derivative expressions Lepton generates stay finite (touching, apart, S = 0)."""
    static, dyn = dense_case(seed=8, m=2)
    dyn.fc[::3] = 0.0  # zero history on some contacts
    be = OpenMMBackend(static, "Reference")
    be.push(dyn)
    be.advance(2, np.array([1.0, 0.0, -1.0]))
    ngroups = be.context.getSystem().getNumForces()
    for g in range(1, ngroups + 1):
        f = be.context.getState(getForces=True, groups={g}).getForces(asNumpy=True)._value
        assert np.all(np.isfinite(f)), f"NaN/inf in the forces of group {g}"
    pos = be.context.getState(getPositions=True).getPositions(asNumpy=True)._value
    assert np.all(np.isfinite(pos))


def test_mid_step_push_skips_first_half_kick():
    static, dyn = dense_case(seed=9, m=2)
    dyn.mid_step = True
    be = OpenMMBackend(static, "Reference")
    be.push(dyn)
    assert be.pull().mid_step
    be.advance(3, np.zeros(3))
    got = be.pull()
    assert not got.mid_step
    assert_close(got, reference_steps(static, dyn, 3, np.zeros(3)), 1e-10)


@pytest.mark.parametrize("friction", [0.3, 0.0])
def test_layout_stays_lean(friction):
    """What a step costs on the CPU platform is set by the layout (docstring of
    openmm_backend): per-DOF computations (each a loop over every DOF of every particle, with
    two random draws per DOF in the Reference kernels), per-DOF variables (copied for every DOF
    and computation), helper particles per pair, force groups (one evaluation each). Guard
    the counts against a regression."""
    rng = np.random.default_rng(2)
    x, radius, lengths = lattice(2, rng)
    fixed = np.zeros(len(x), bool)
    fixed[1] = True
    static = make_static(radius, friction=friction, fixed=fixed)
    dyn = make_dynamics(static, x, lengths, rng)
    be = OpenMMBackend(static, "Reference")
    be.push(dyn)
    it, system = be.integrator, be.context.getSystem()
    per_dof = [it.getComputationStep(k) for k in range(it.getNumComputations())]
    per_dof = [c for c in per_dof if c[0] == openmm.CustomIntegrator.ComputePerDof]
    passes = 4 if friction else 3  # value passes; + the apply pass
    assert len(per_dof) == 2 + passes  # kick, drift, one assignment per value pass
    assert it.getNumPerDofVariables() == 2
    n, npair = len(static.radius), len(dyn.pi)
    assert system.getNumParticles() == 3 * n + 4 * npair
    groups = {system.getForce(k).getForceGroup() for k in range(system.getNumForces())}
    assert groups == set(range(1, passes + 2))
    # fixed grains (and their rotation helpers) are massless: no integrator work on them
    mass = np.array([system.getParticleMass(k)._value for k in range(2 * n)])
    assert np.array_equal(mass == 0, np.concatenate([fixed, fixed]))
