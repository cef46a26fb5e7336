"""Exact restart through the state file: 2N steps == N steps, save, load, N steps."""

import numpy as np
import pytest
from helpers import dense_500

from openmm_gran.engine.cell import Loading
from openmm_gran.engine.simulation import Simulation
from openmm_gran.files.state_file import load_state, save_state


@pytest.mark.parametrize("platform", ["Numba"])
def test_exact_restart(tmp_path, platform):
    rng = np.random.default_rng(1)
    s = dense_500(friction=0.3, damping=0.5)
    s.velocity = rng.normal(scale=0.02, size=(s.n, 3))
    s.angular_velocity = rng.normal(scale=20.0, size=(s.n, 3))
    n = 400
    a = Simulation(s, platform=platform)
    a.run(2 * n)
    b = Simulation(s, platform=platform)
    b.run(n)
    assert b.contacts().sliding.any(), "history with sliding contacts must survive the file"
    save_state(b.state(), tmp_path / "half.h5")
    c = Simulation(load_state(tmp_path / "half.h5"), platform=platform, dt=b.dt)
    c.run(n)
    x_a, x_c = a.positions(), c.positions()
    # positions may be wrapped differently: compare modulo the cell
    d = x_c - x_a
    d -= np.rint(d / a.lengths) * a.lengths
    assert np.max(np.abs(d)) <= 1e-12 * np.max(np.abs(x_a))
    # velocities: same to round-off (the restarted run sums forces in another pair order)
    np.testing.assert_allclose(
        c.velocities(), a.velocities(), rtol=0, atol=1e-8 * np.abs(a.velocities()).max()
    )
    np.testing.assert_allclose(
        c.angular_velocities(),
        a.angular_velocities(),
        rtol=0,
        atol=1e-8 * np.abs(a.angular_velocities()).max(),
    )
    assert c.time == pytest.approx(a.time, rel=1e-12)
    assert c.step_count == a.step_count


def test_restart_under_a_moving_cell(tmp_path):
    s = dense_500(friction=0.3, damping=0.5)
    ld = Loading.triaxial(1e5, 5.0)
    a = Simulation(s, platform="Numba", loading=ld)
    a.run(600)
    b = Simulation(s, platform="Numba", loading=ld)
    b.run(300)
    save_state(b.state(), tmp_path / "half.h5")
    c = Simulation(load_state(tmp_path / "half.h5"), platform="Numba", loading=ld, dt=b.dt)
    c.run(300)
    np.testing.assert_allclose(c.lengths, a.lengths, rtol=1e-12)
    np.testing.assert_allclose(c.stress(), a.stress(), rtol=1e-6, atol=1e-6 * 1e5)


def test_frozen_contact_list_survives_the_file(tmp_path):
    s = dense_500()
    a = Simulation(
        s, platform="Numba", skin=2e-5, loading=Loading.mixed([("strain_rate", 30.0)] * 3)
    )
    n = a.freeze_contacts()
    a.run(500)
    save_state(a.state(), tmp_path / "frozen.h5")
    b = Simulation(
        load_state(tmp_path / "frozen.h5"),
        platform="Numba",
        skin=2e-5,
        loading=Loading.mixed([("strain_rate", 30.0)] * 3),
        dt=a.dt,
    )
    assert b.contacts_frozen
    a.run(1500)
    b.run(1500)
    assert set(map(tuple, b.contacts().pairs.tolist())) == set(
        map(tuple, a.contacts().pairs.tolist())
    )
    assert len(b.backend.pull().pi) <= n
