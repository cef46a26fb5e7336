"""Cell controller: named loadings, servo at its targets, strain-rate bound."""

import math

import numpy as np
import pytest
from helpers import dense_500

from openmm_gran.engine.cell import AxisControl, Loading
from openmm_gran.engine.simulation import Simulation


def test_triaxial_servo_holds_lateral_stress():
    """Triaxial compression of dense_500 at inertial number 3e-4: the PI servo holds the
    lateral stresses at 100 kPa. What remains is the stress noise of a 500-grain sample
    sheared at finite I, which grows with I (measured after 6500 steps: at I = 1e-3 std
    1.8 kPa, max 4.7 kPa; at I = 3e-4 std 0.39 kPa, max 1.3 kPa, mean offset 0.2 kPa), so
    the bounds below are 2-3 times the measured values at I = 3e-4."""
    s = dense_500(friction=0.3, damping=0.5)
    m = s.mass.mean()
    a = 2 * s.radius.mean()
    rate = 3e-4 * math.sqrt(1e5 * a / m)  # inertial number 3e-4
    sim = Simulation(s, platform="Numba", loading=Loading.triaxial(1e5, rate))
    lateral, axial = [], []
    for _k in range(40):
        sim.run(500)
        sig = np.diag(sim.stress())
        lateral.append(sig[:2])
        axial.append((sim.strain[2], sig[2]))
    eps = sim.strain
    # strain-rate axis exact: L <- L (1 - rate dt) every step
    assert 1 - eps[2] == pytest.approx((1 - rate * sim.dt) ** sim.step_count, rel=1e-12)
    lat = np.array(lateral[13:])
    assert np.abs(lat - 1e5).max() < 3e3, (lat.min(), lat.max())
    assert lat.std() < 1e3
    assert abs(lat.mean() - 1e5) < 600  # no steady lag (integral action)
    q = np.array([x[1] for x in axial]) - 1e5
    assert q[-1] > 1e4  # deviator builds up under axial compression (measured 23 kPa)
    assert np.all(np.abs(sim.strain_rate[:2]) <= 2 * rate * (1 + 1e-12))


def test_oedometric_keeps_lateral_lengths_and_isotropic_reaches_target():
    s = dense_500(friction=0.3, damping=0.5)
    sim = Simulation(s, platform="Numba", loading=Loading.oedometric(5.0))
    L0 = sim.lengths
    sim.run(2000)
    np.testing.assert_array_equal(sim.lengths[:2], L0[:2])
    assert sim.strain[2] > 0 and np.diag(sim.stress())[2] > np.diag(sim.stress())[0]
    sim.set_loading(Loading.isotropic(2e5, 1e-2))
    rep = sim.equilibrate(200_000, stress_tol=2e-3, force_tol=1e-2, kinetic_tol=1e-4)
    assert rep.ok, rep
    np.testing.assert_allclose(np.diag(sim.stress()), 2e5, rtol=2e-3)


def test_loading_errors():
    with pytest.raises(ValueError, match="kind"):
        AxisControl("pressure", 1.0)
    with pytest.raises(ValueError, match="> 0 Pa"):
        Loading.isotropic(-5.0)
