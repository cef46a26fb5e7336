"""The static moduli against the engine's stress response to a strain increment of 1e-6 on
the same equilibrated state (issue 3, "Tests that must exist").

dense_500 (frictional, mu = 0.3, Hertz-Mindlin) is equilibrated (max force ratio 2.5e-5 as
stored, ~1e-7 after 1000 steps at fixed cell, checked below) and has no tangential history, so the
increment's tangential forces start from zero: K_T dU_t with the fresh-contact Mindlin stiffness,
which is what the elastic K(1) assumes, and none reaches the Coulomb limit at 1e-6. The cell is
strained by 1e-6 along one axis over 1000 steps (strain-rate loading, the other axes fixed), then
held fixed for 3000 steps while the damped dynamics relaxes (kinetic/elastic energy ~1e-14); the
stress increments divided by the strain give one column of C. The stiffness matrices use lever arms
R, the engine R - h/2 (O(h/R) ~ 2e-4 difference); Hertz non-linearity at dh/h ~ 5e-3 and
K(2) ~ P/C ~ 2e-4 are also far below the 2% tolerance.
"""

import numpy as np
import pytest
from helpers import shared_data  # noqa: E402

from openmm_gran.engine.cell import Loading
from openmm_gran.engine.simulation import Simulation
from probes._load import load_state
from probes.estimates import estimates
from probes.moduli import compute_moduli
from probes.network import contact_network

DENSE = shared_data("dense_500.h5")


@pytest.fixture(scope="module")
def state_and_moduli():
    st = load_state(DENSE)
    net = contact_network(st)
    return st, net, np.array(compute_moduli(net)["C"])


def _dem_column(st, axis, eps=1e-6, nramp=1000, nrelax=3000):
    sim = Simulation(st.copy(), platform="Numba")
    sim.run(1000)  # brief equilibration at fixed cell (the file's forces are rounded)
    eq = sim.equilibrium()
    assert eq.max_force_ratio < 1e-5 and eq.kinetic_ratio < 1e-10
    s0 = np.diag(sim.stress()).copy()
    e0 = sim.strain.copy()
    rates = [0.0, 0.0, 0.0]
    rates[axis] = eps / (nramp * sim.dt)
    sim.set_loading(Loading.mixed([("strain_rate", r) for r in rates]))
    sim.run(nramp)
    sim.set_loading(Loading.fixed())
    sim.run(nrelax)
    de = sim.strain - e0
    assert de[axis] == pytest.approx(eps, rel=1e-3)
    assert np.all(np.abs(np.delete(de, axis)) < 1e-12)
    assert sim.equilibrium().kinetic_ratio < 1e-10
    return (np.diag(sim.stress()) - s0) / de[axis]


@pytest.mark.parametrize("axis", [0, 2])
def test_static_moduli_match_dem_increment(state_and_moduli, axis):
    st, net, C = state_and_moduli
    col = _dem_column(st, axis)
    np.testing.assert_allclose(col, C[:3, axis], rtol=0.02)
    # the test discriminates: the affine (Voigt) column is off by far more than 2%
    CV = np.array(estimates(net)["C_voigt"])
    assert abs(col[axis] / CV[axis, axis] - 1) > 0.1
