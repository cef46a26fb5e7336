"""Rolling (sds) and twisting (marshall, sds) resistance on the OpenMM backend
(engine/backends/openmm_rolling.py): the Reference and CPU platforms against the Numba
backend and against the analytic spring law and cap of tests/test_rolling.py."""

import math

import numpy as np
import pytest
from test_rolling import GSTAR, H0, RSTAR, SDS, hertz_force, model, pair, rolled_dense, steps

from openmm_gran.engine.simulation import Simulation

PLATFORMS = ["Reference", "CPU"]


def torques(state, platform, n=400, every=10):
    sim = Simulation(state, platform=platform, dt=1e-7)
    return sim, list(steps(sim, n, every))


@pytest.mark.parametrize("platform", PLATFORMS)
def test_rolled_pair_spring_law_then_cap_as_numba(platform):
    """Opposite spins about z: M_0 = -2 k R*^2 w t e_z until |M| = mu_roll R* F_N; the same
    torques as the Numba backend at every 10th step, and the same history at the end."""
    w, dt, k, mu = 10.0, 1e-7, SDS["rolling_stiffness"], SDS["rolling_friction"]
    st = pair((0, 0, w), (0, 0, -w), model(**SDS))
    a_sim, a = torques(st, "Numba")
    b_sim, b = torques(st, platform)
    seen = {"spring": 0, "cap": 0}
    for (n, ta, fa, _), (m, tb, fb, _) in zip(a, b):
        assert n == m
        np.testing.assert_allclose(tb, ta, rtol=0, atol=1e-9 * np.abs(ta).max())
        assert fb == pytest.approx(fa, rel=1e-12)
        spring, cap = 2 * k * RSTAR**2 * w * n * dt, mu * RSTAR * fb
        if spring < 0.99 * cap:
            assert -tb[2] == pytest.approx(spring, rel=1e-5)
            seen["spring"] += 1
        elif spring > 1.01 * cap:
            assert -tb[2] == pytest.approx(cap, rel=1e-6)
            seen["cap"] += 1
    assert min(seen.values()) >= 5, seen
    da, db = a_sim.backend.pull(), b_sim.backend.pull()
    np.testing.assert_allclose(db.torque[1], -db.torque[0], rtol=1e-12)
    ua, ub = da.extras["rolling_displacement"], db.extras["rolling_displacement"]
    np.testing.assert_allclose(ub, ua, rtol=0, atol=1e-9 * np.abs(ua).max())
    assert ub[0, 1] == pytest.approx(-mu * hertz_force(H0) / k, rel=1e-4)


@pytest.mark.parametrize("kind", ["marshall", "sds"])
def test_twisted_pair_spring_then_cap_as_numba(kind):
    """Opposite spins about the normal: M_t = -k_t theta along n_L, capped at mu_t F_N
    (marshall: k_t = 4 G* a^2, mu_t = (2/3) mu a), on Reference as on Numba."""
    w, dt = 0.01, 1e-7
    kw = (
        dict(SDS)
        if kind == "marshall"
        else {**SDS, "twisting": "sds", "twisting_stiffness": 0.5, "twisting_friction": 3e-7}
    )
    st = pair((w, 0, 0), (-w, 0, 0), model(**kw))
    a_sim, a = torques(st, "Numba")
    b_sim, b = torques(st, "Reference")
    seen = {"spring": 0, "cap": 0}
    for (n, ta, _, _), (_, tb, fb, h) in zip(a, b):
        np.testing.assert_allclose(tb, ta, rtol=0, atol=1e-9 * np.abs(ta).max())
        ac = math.sqrt(h * RSTAR)
        kt, mut = (
            (0.5 * 8 * GSTAR * ac * ac, 2 / 3 * 0.3 * ac) if kind == "marshall" else (0.5, 3e-7)
        )
        spring, cap = 2 * kt * w * n * dt, mut * fb
        if spring < 0.99 * cap:
            assert -tb[0] == pytest.approx(spring, rel=1e-5)
            seen["spring"] += 1
        elif spring > 1.01 * cap:
            assert -tb[0] == pytest.approx(cap, rel=1e-6)
            seen["cap"] += 1
    assert min(seen.values()) >= 5, seen
    ta = a_sim.backend.pull().extras["twist_angle"]
    tb = b_sim.backend.pull().extras["twist_angle"]
    assert ta[0] != 0
    np.testing.assert_allclose(tb, ta, rtol=0, atol=1e-9 * np.abs(ta).max())


def assert_runs_agree(a, b, steps=True):
    """Positions to 1e-12 of the cell, velocities and spins to 1e-9 of their largest values
    (tests/helpers.numba_and_openmm_agree); the rolling/twisting history to 1e-7 of its
    largest value: the twist angle at the marshall cap goes as 1/sqrt(h), and h (~1e-4 R)
    carries the positions' round-off (measured 8.5e-9 of the largest angle after 300 steps
    on Reference)."""
    da, db = a.backend.pull(), b.backend.pull()
    assert a.step_count == b.step_count or not steps
    scale = np.abs(da.x).max()
    np.testing.assert_allclose(db.x, da.x, rtol=0, atol=1e-12 * scale)
    for name in ("v", "w"):
        va, vb = getattr(da, name), getattr(db, name)
        np.testing.assert_allclose(vb, va, rtol=0, atol=1e-9 * np.abs(va).max())
    sa, sb = a.state(), b.state()
    assert np.array_equal(sa.contacts.pairs, sb.contacts.pairs)
    for key in ("contacts/rolling_displacement", "contacts/twist_angle"):
        ha, hb = sa.extras[key], sb.extras[key]
        assert np.abs(ha).max() > 0
        np.testing.assert_allclose(hb, ha, rtol=0, atol=1e-7 * np.abs(ha).max())


#: CPU marked slow (about 20 s): the rolled pair runs on both platforms, and CPU = Reference
#: is checked on its own (test_openmm_backend.py::test_reference_and_cpu_agree)
@pytest.mark.parametrize("platform", ["Reference", pytest.param("CPU", marks=pytest.mark.slow)])
def test_agitated_packing_agrees_with_numba(platform):
    """data/dense_500.h5 agitated, rolling sds (with a dashpot) + twisting marshall, 300
    steps in chunks of 50, some contacts at the rolling cap."""
    s = rolled_dense(rolling_damping=0.05)
    runs = []
    for plat in ("Numba", platform):
        sim = Simulation(s, platform=plat, chunk=50)
        sim.run(300)
        runs.append(sim)
    assert_runs_agree(*runs)
    ur = runs[1].state().extras["contacts/rolling_displacement"]
    assert (np.linalg.norm(ur, axis=1) > 0).sum() > 100


def test_saved_and_resumed_state_continues_the_run(tmp_path):
    """A run saved after 150 steps, loaded and resumed for 150 more: Reference as Numba
    through the same file path (the history is in the file)."""
    from openmm_gran.files.state_file import load_state, save_state

    s = rolled_dense(
        twisting="sds", twisting_stiffness=0.5, twisting_damping=1e-6, twisting_friction=3e-7
    )
    runs = []
    for plat in ("Numba", "Reference"):
        first = Simulation(s, platform=plat, chunk=50)
        first.run(150)
        path = tmp_path / f"half_{plat}.h5"
        save_state(first.state(), path)
        back = load_state(path)
        assert np.abs(back.extras["contacts/twist_angle"]).max() > 0
        resumed = Simulation(back, platform=plat, chunk=50, dt=first.dt)
        resumed.run(150)
        runs.append(resumed)
    assert_runs_agree(*runs)
