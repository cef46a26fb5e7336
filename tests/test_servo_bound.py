"""The stress servo's inertial-number bound on the strain rate (openmm_gran/engine/cell.py).

A dilute gas (no contact, so no affine modulus) under a stress target far from its kinetic
stress saturates the servo: every stress-controlled axis is then driven at exactly the
bound. The bound is derived here from the definition of the inertial number, not from
`Loading.max_strain_rate`:

* 3D, Eq. 4 of [Roux-review]: I = eps_dot sqrt(m / (a P)), so eps_dot_max = I sqrt(a P / m);
* 2D (docs/ENGINE.md, "2D"): I = eps_dot sqrt(m / P) with P in N/m, eps_dot_max = I sqrt(P / m);

with m and a "the mean grain mass and diameter" (cell.py docstring): m = <rho (4/3) pi R^3>
(spheres) or <rho_a pi R^2> (disks), a = 2 <R>, computed from the radii and the density of
the material. Polydisperse gases make the mean mass differ from the mass of the mean
diameter, so that the choice of m is tested too.
"""

import math

import numpy as np
import pytest

from openmm_gran.engine.cell import Loading
from openmm_gran.engine.simulation import Simulation
from openmm_gran.state.packing import granular_gas, granular_gas_2d
from openmm_gran.state.state import ContactModel


def mean_mass_3d(state):
    rho = float(state.materials.density[0])
    return float(np.mean(rho * 4.0 / 3.0 * math.pi * state.radius**3))


def mean_mass_2d(state):
    rho_a = float(state.materials.density[0])
    return float(np.mean(rho_a * math.pi * state.radius**2))


def gas_3d(seed, speed):
    s = granular_gas(
        40,
        0.05,
        diameter=1e-3,
        polydispersity=0.4,
        seed=seed,
        contact_model=ContactModel(0.3, 0.0, "mindlin"),
    )
    s.velocity = np.random.default_rng(seed).normal(scale=speed, size=(s.n, 3))
    return s


def gas_2d(seed, speed):
    s = granular_gas_2d(
        40,
        ContactModel.linear(1e4, friction=0.3),
        packing_fraction=0.08,
        diameter=1e-3,
        polydispersity=0.4,
        seed=seed,
    )
    s.velocity = np.random.default_rng(seed).normal(scale=speed, size=(s.n, 2))
    return s


def run_and_check(sim, expected_rate, nsteps, chunk):
    """Run chunk by chunk; every chunk's compression rates must equal expected_rate (per
    axis), and the cell lengths must follow L = L0 prod(1 - eps_dot dt)."""
    L0 = sim.lengths.copy()
    factor = np.ones_like(L0)
    for _ in range(nsteps // chunk):
        sim.run(chunk)
        np.testing.assert_allclose(sim.strain_rate, expected_rate, rtol=1e-12, atol=0)
        factor *= (1.0 - np.asarray(expected_rate) * sim.dt) ** chunk
    assert len(sim.contacts()) == 0, "the gas must stay contactless (no affine modulus)"
    np.testing.assert_allclose(sim.lengths, L0 * factor, rtol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("inertial", [1e-3, 1e-2])
def test_isotropic_compression_of_a_gas_saturates_at_the_inertial_bound(seed, inertial):
    s = gas_3d(seed, speed=1e-3)
    P = 1e5  # Pa, far above the gas's kinetic pressure
    sim = Simulation(s, platform="Numba", loading=Loading.isotropic(P, inertial), chunk=25)
    assert sim.pressure() < 1e-6 * P
    m = mean_mass_3d(s)
    a = 2.0 * float(np.mean(s.radius))
    rate = inertial * math.sqrt(a * P / m)  # Eq. 4 of [Roux-review] solved for eps_dot
    run_and_check(sim, [rate] * 3, 200, 25)
    # the engine reports the inertial number it imposed, the same definition
    assert sim.dimensionless()["inertial_number"] == pytest.approx(
        inertial * math.sqrt(P / sim.pressure()), rel=1e-9
    )


@pytest.mark.parametrize("seed", [0, 1])
def test_decompression_of_a_hot_gas_saturates_at_minus_the_bound(seed):
    """Kinetic pressure above the target: the cell expands at the bound, set by the
    target stress."""
    s = gas_3d(seed, speed=0.1)
    sim0 = Simulation(s, platform="Numba")
    P_kin = sim0.pressure()
    P = 0.05 * P_kin
    sim = Simulation(s, platform="Numba", loading=Loading.isotropic(P, 1e-3), chunk=25)
    rate = 1e-3 * math.sqrt(2.0 * float(np.mean(s.radius)) * P / mean_mass_3d(s))
    run_and_check(sim, [-rate] * 3, 100, 25)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_2d_isotropic_compression_of_a_gas_saturates_at_the_2d_bound(seed):
    s = gas_2d(seed, speed=1e-3)
    P = 10.0  # N/m
    sim = Simulation(s, platform="Numba", loading=Loading.isotropic(P, 1e-3, dimension=2), chunk=25)
    assert sim.pressure() < 1e-6 * P
    rate = 1e-3 * math.sqrt(P / mean_mass_2d(s))  # I = eps_dot sqrt(m/P), P in N/m
    run_and_check(sim, [rate] * 2, 200, 25)


def test_lateral_axes_follow_the_bound_or_twice_the_axial_rate():
    """Triaxial loading of the gas: the lateral (stress) axes are bounded by
    max(I sqrt(a P/m), 2 |axial rate|) (docs/ENGINE.md)."""
    s = gas_3d(1, speed=1e-3)
    P = 1e5
    bound = 1e-3 * math.sqrt(2.0 * float(np.mean(s.radius)) * P / mean_mass_3d(s))
    for axial in (0.1 * bound, 3.0 * bound):
        sim = Simulation(
            s,
            platform="Numba",
            loading=Loading.triaxial(P, axial, max_inertial_number=1e-3),
            chunk=25,
        )
        lateral = max(bound, 2 * axial)
        run_and_check(sim, [lateral, lateral, axial], 100, 25)


def test_2d_biaxial_lateral_axis_bound():
    s = gas_2d(1, speed=1e-3)
    P = 10.0
    bound = 1e-3 * math.sqrt(P / mean_mass_2d(s))
    sim = Simulation(
        s,
        platform="Numba",
        loading=Loading.biaxial(P, 0.2 * bound, max_inertial_number=1e-3),
        chunk=25,
    )
    run_and_check(sim, [bound, 0.2 * bound], 100, 25)
