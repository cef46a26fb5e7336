"""Gravity against theory: free flight (velocity Verlet is exact for a constant force),
the work of gravity, a disk dropped on a floor (2D, linear law: impact speed sqrt(2gH),
contact time pi sqrt(m/K_N), peak overlap v sqrt(m/K_N), rebound height), and 2D piles at
rest whose floor carries their weight, for several seeds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from openmm_gran.engine.simulation import Simulation
from openmm_gran.engine.walls import Walls
from openmm_gran.state.state import ContactModel, State

R = 1e-3
G = 9.81


@pytest.mark.parametrize("platform", ["Numba", "Reference"])
def test_free_flight_is_the_parabola(platform):
    """No contact: x(t) = x0 + v0 t + g t^2/2 (exact for velocity Verlet up to
    round-off), along a periodic axis too (wrapped by the engine), and the work of gravity
    is m g . (x - x0)."""
    g = np.array([0.3, -1.0, -G])
    v0 = np.array([0.01, 0.02, 0.5])
    x0 = np.array([[5e-3, 5e-3, 5e-3]])
    st = State(
        radius=[R],
        position=x0,
        velocity=[v0],
        cell=np.diag([1e-2, 1e-2, 1e-1]),
        gravity=g,
        periodic=np.array([True, True, False]),
    )
    sim = Simulation(st, platform=platform, dt=1e-5, chunk=100)
    n = 1000
    sim.run(n)
    t = n * sim.dt
    x = x0[0] + v0 * t + 0.5 * g * t * t
    L = np.array([1e-2, 1e-2, 1e-1])
    d = sim.positions()[0] - x
    d[:2] -= np.rint(d[:2] / L[:2]) * L[:2]  # the periodic axes wrap
    np.testing.assert_allclose(d, 0, atol=1e-12)
    np.testing.assert_allclose(sim.velocities()[0], v0 + g * t, rtol=1e-10)
    if platform == "Numba":
        m = st.mass[0]
        assert sim.gravity_work == pytest.approx(m * g @ (v0 * t + 0.5 * g * t * t), rel=1e-9)
        assert sim.kinetic_energy() - 0.5 * m * v0 @ v0 == pytest.approx(sim.gravity_work, rel=1e-9)


def disk_on_floor(y, v=(0.0, 0.0), kn=100.0, zeta=0.0, friction=0.3):
    return State(
        radius=[R],
        position=[[4 * R, y]],
        velocity=[list(v)],
        cell=np.diag([8 * R, 40 * R]),
        dimension=2,
        contact_model=ContactModel.linear(kn, friction=friction, damping_ratio=zeta),
        gravity=np.array([0.0, -G, 0.0]),
        periodic=np.array([True, False, True]),
        walls=Walls([1], [0.0], [1], [0]),
    )


def test_disk_dropped_on_a_floor_2d():
    """Linear law, zeta = 0: impact speed sqrt(2gH), half a period pi sqrt(m/K) in contact,
    peak overlap v sqrt(m/K) (up to the weight, m g/K), rebound to H."""
    kn, H = 100.0, 5 * R
    st = disk_on_floor(R + H, kn=kn)
    m = st.mass[0]
    T = math.sqrt(m / kn)
    dt = T / 200
    sim = Simulation(st, platform="Numba", dt=dt, chunk=1000)
    v_in = math.sqrt(2 * G * H)
    sim.run(int(0.99 * math.sqrt(2 * H / G) / dt))
    while sim.wall_forces()[0] == 0.0:
        v_before = -sim.velocities()[0, 1]
        sim.run(1)
    assert v_before == pytest.approx(v_in, rel=1e-3)
    steps, ymin = 1, sim.positions()[0, 1]
    while sim.wall_forces()[0] > 0.0:
        sim.run(1)
        steps += 1
        ymin = min(ymin, sim.positions()[0, 1])
    # contact with gravity: x'' = -w^2 x - g about the shifted equilibrium
    w = 1 / T
    x_eq = G / w**2
    amp = math.hypot(v_in / w, x_eq)
    t_c = (math.pi + 2 * math.asin(x_eq / amp)) / w
    assert R - ymin == pytest.approx(amp + x_eq, rel=2e-3)
    assert steps * dt == pytest.approx(t_c, rel=1e-2)
    run = 0
    while sim.velocities()[0, 1] > 0:
        sim.run(100)
        run += 100
        assert run < 10**6
    assert sim.positions()[0, 1] - R == pytest.approx(H, rel=1e-3)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pile_of_disks_at_rest_floor_carries_the_weight(seed):
    """20 disks rained in a laterally periodic box on a floor come to rest (damped,
    frictional); the floor then carries their weight sum m g (averaged over a while: a
    disk may keep rolling along the flat floor or the top of the pile, nothing resists
    rolling), the lid nothing, and Newton's third law holds at every instant: the net
    vertical force on the grains is floor - weight."""
    rng = np.random.default_rng(seed)
    n, L = 20, 12 * R
    radii = R * rng.uniform(0.7, 1.0, n)
    x = np.c_[
        (np.arange(n) % 5 + 0.5) * L / 5 + rng.uniform(-0.1, 0.1, n) * R,
        1.2 * R + 2.2 * R * (np.arange(n) // 5),
    ]
    st = State(
        radius=radii,
        position=x,
        cell=np.diag([L, 20 * R]),
        dimension=2,
        velocity=rng.normal(0, 0.01, (n, 2)),
        contact_model=ContactModel.linear(300.0, friction=0.3, damping_ratio=0.7),
        gravity=np.array([0.0, -G, 0.0]),
        periodic=np.array([True, False, True]),
        walls=Walls([1, 1], [0.0, 20 * R], [1, -1], [0, 0]),
    )
    sim = Simulation(st, platform="Numba", chunk=2000)
    weight = float(np.sum(st.mass) * G)
    sim.run(60000)
    assert sim.kinetic_energy() < 1e-5 * weight * R
    f = []
    for _ in range(100):
        sim.run(200)
        f.append(sim.wall_forces())
        net = float(np.sum(sim.backend.pull().force[:, 1]))
        assert net == pytest.approx(f[-1][0] - f[-1][1] - weight, abs=1e-12 * weight)
    f = np.mean(f, axis=0)
    assert f[0] == pytest.approx(weight, rel=1e-4)
    assert f[1] == 0.0
    assert np.all(sim.positions()[:, 1] > 0.5 * radii)
