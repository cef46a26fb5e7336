"""The step budget of recipe A (issue 23 item 4): the servo of the frictionless compression.

Measured at 500 grains, 10 kPa, seed 7 (docs/RECIPES.md, "Recipe A: the homothetic
frictionless compression"): once the pressure was reached, the per-axis integral terms of
the stress servo wound up in opposite directions (deviatoric strain rates up to ±1.2 s^-1,
40 % of the bound ε̇_max of I = 1e-3): a frictionless packing holds a deviatoric stress
of a few % of P at rest but yields to any attempt to remove it, so the servo sheared it
for 1.2e6 steps before the per-axis stresses were within 1e-3 of P. Recipe A's (and C's)
frictionless ``compress`` stage is now homothetic (`Loading.homothetic`: one strain rate
servo-controlled to the mean stress); the ``final`` stage, with friction, makes the stress
isotropic by an elastic strain of ~1e-4 in a few thousand steps.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from test_protocols_assemble import _spec

from openmm_gran.engine.cell import Loading
from protocols import assemble as asm
from protocols.common import Tolerances

TOL = Tolerances.fast()
#: one chunk of the servo on a sample like recipe A's at 10 kPa (SI units)
SERVO = dict(
    modulus=np.full(3, 4e8),
    lengths=np.full(3, 7.4e-3),
    density=1600.0,
    chunk_time=4e-6,
    mean_mass=1.3e-6,
    mean_diameter=1e-3,
)


def test_frictionless_compression_is_homothetic_in_the_recipes_data():
    """A and C (frictionless compression, final μ = 0.3) compress homothetically; their
    other stages, B and D, a frictionless final state, disks and the oedometric gas
    compression keep one servo per axis (their runs unchanged)."""
    for recipe in "AC":
        st = asm.recipe_stages(_spec(recipe))
        assert st[0].name == "compress" and st[0].loading.homothetic, recipe
        assert not any(s.loading.homothetic for s in st[1:] if s.loading is not None), recipe
    for spec in (
        _spec("B"),
        _spec("D"),
        _spec("A", friction=0.0),
        _spec("A", gas_compression="oedometric"),
        _spec("A", dimension=2),
    ):
        assert not any(s.loading.homothetic for s in asm.recipe_stages(spec)), spec
    assert not Loading.isotropic(1e4).homothetic  # the engine's default is unchanged


def test_homothetic_servo_never_shears():
    """σ = P (1 + δ, 1 - δ, 1 - δ/2): the per-axis servo strains x and y in opposite
    directions, the homothetic one strains every axis alike, by the servo's rate for the
    mean error; its stress error is that of the mean stress."""
    P, d = 1e4, 0.03
    sig = P * np.array([1 + d, 1 - d, 1 - d / 2])
    axes = Loading.isotropic(P)
    homo = Loading(axes.axes, axes.max_inertial_number, homothetic=True)
    r_axes, i_axes = axes.compression_rates(sig, **SERVO)
    r_homo, i_homo = homo.compression_rates(sig, **SERVO)
    assert r_axes[0] < 0 < r_axes[1]
    assert np.ptp(r_homo) == 0.0 and np.ptp(i_homo) == 0.0
    assert r_homo[0] == pytest.approx(np.mean(r_axes), rel=1e-12)
    assert r_homo[0] > 0  # the mean stress is below P: compress
    assert axes.stress_error(sig) == pytest.approx(d, rel=1e-12)
    assert homo.stress_error(sig) == pytest.approx(d / 6, rel=1e-12)


@functools.cache
def _assemble(homothetic: bool):
    """60 grains of recipe A at 10 kPa, I = 1e-2, the loose criteria (measured: 7 s with
    one servo per axis, 2.5 s homothetic, on one core)."""
    old = asm.HOMOTHETIC_COMPRESSION
    asm.HOMOTHETIC_COMPRESSION = homothetic
    log = []
    try:
        state, m = asm.assemble(
            "A", 60, 1e4, seed=7, platform="Numba", inertial_number=1e-2, tol=TOL, log=log.append
        )
    finally:
        asm.HOMOTHETIC_COMPRESSION = old
    return state, m, log


def _shape(state) -> float:
    """The spread of the log cell lengths (-): 0 for a cubic cell."""
    return float(np.ptp(np.log(state.lengths)))


def test_per_axis_servo_shears_the_small_frictionless_packing():
    """With one servo per axis (before) the cell of the frictionless compression is sheared
    by percents (measured 0.11 here, 0.04-0.19 at 40-60 grains, seeds 5-7)."""
    state, m, _ = _assemble(False)
    assert m["equilibrated"]
    assert _shape(state) > 1e-2


def test_homothetic_compression_keeps_the_cell_cubic_and_ends_earlier():
    """Homothetic, the cell stays cubic up to the final stage's elastic strain (measured
    1.4e-5), the compression ends earlier (114,000 steps against 340,000 here), and the
    state is an isostatic packing (z* ~ 6) equilibrated at P on every axis."""
    state, m, log = _assemble(True)
    assert m["equilibrated"] and _shape(state) < 1e-4
    assert m["steps"] < _assemble(False)[1]["steps"]
    assert 0.61 < m["phi"] < 0.65 and abs(m["z_star"] - 6.0) < 0.2
    np.testing.assert_allclose(np.diag(state.extras["cell/stress"]), 1e4, rtol=TOL.stress)
    final = [line for line in log if line.startswith("A:final: equilibrium after")]
    assert final and int(final[0].split()[3]) <= 20_000


def test_protocols_stress_error_is_the_servos_own():
    """protocols.common.stress_error measures the error against the targets the servo
    holds: at constant mean stress p the lateral target is (3 p - σ_axial)/2, not p (a
    state that holds p has no error); otherwise the per-axis targets, as before."""
    from types import SimpleNamespace

    from protocols.common import stress_error

    p = 1e5
    held = np.diag([0.85 * p, 0.85 * p, 1.3 * p])
    off = np.diag([0.80 * p, 0.90 * p, 1.3 * p])
    cp = Loading.constant_pressure(p, 0.01)
    sim = lambda sig, loading: SimpleNamespace(stress=lambda: sig, loading=loading)  # noqa: E731
    assert stress_error(sim(held, cp)) == 0.0
    assert stress_error(sim(off, cp)) == pytest.approx(0.05 / 0.85, rel=1e-12)
    iso = Loading.isotropic(p)
    assert stress_error(sim(off, iso)) == pytest.approx(0.3, rel=1e-12)
