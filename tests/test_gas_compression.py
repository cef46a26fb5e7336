"""``--gas-compression oedometric`` (protocols.assemble, contract section 8): the granular
gas compressed along z only, the lateral cell lengths fixed, to σzz = P_A: the "o" states
of [Roux-review] sect. 3.1. The default (isotropic) is unchanged.

Small samples at I = 1e-2 and the loose criteria (as tests/test_protocols_assemble.py)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from test_protocols_assemble import _spec

from openmm_gran.state.packing import granular_gas
from protocols.assemble import assemble, recipe_stages
from protocols.common import Tolerances

P = 1e5
TOL = Tolerances.fast()


def _oedometric(recipe, seed, n=40):
    state, m = assemble(
        recipe,
        n,
        P,
        seed=seed,
        platform="Numba",
        inertial_number=1e-2,
        tol=TOL,
        gas_compression="oedometric",
    )
    gas = granular_gas(n, 0.35, 1e-3, 0.0, seed)  # the recipe's initial gas
    return state, m, np.diag(gas.cell)


def _check_oedometric(state, m, gas_lengths, lateral_factor=1.0, anisotropic=True):
    L = np.diag(state.cell)
    # lateral strains zero (C's homothetic dilation aside), z compressed
    np.testing.assert_allclose(L[:2], gas_lengths[:2] * lateral_factor, rtol=1e-12)
    assert L[2] < 0.7 * gas_lengths[2]
    sig = np.diag(state.extras["cell/stress"])
    assert m["equilibrated"]
    assert sig[2] == pytest.approx(P, rel=TOL.stress)  # σzz reaches P_A
    if anisotropic:  # σxx, σyy < σzz (K0 < 1)
        assert sig[0] < sig[2] and sig[1] < sig[2]
    assert state.extras["protocol"]["gas_compression"] == "oedometric"
    assert state.contact_model.friction == pytest.approx(0.3)


def test_oedometric_gas_compression_D():
    state, m, gas = _oedometric("D", 1)
    _check_oedometric(state, m, gas)


@pytest.mark.slow
@pytest.mark.parametrize("recipe", ["A", "C", "D"])
@pytest.mark.parametrize("seed", [2, 3])
def test_oedometric_gas_compression_seeds(recipe, seed):
    """DHo, DLo, LLo for two more seeds (C's dilation is homothetic: lateral x 1.01).
    σxx, σyy < σzz is asserted for the frictional compression (D -> LLo) only: the gas of A
    and C is compressed without friction, whose packings hold little deviator (K0 near 1,
    [Roux-review]: DHo has "small initial stress anisotropy"), and at 40 grains one lateral
    stress exceeded σzz in 3 of these 4 runs (measured: 1.11 σzz in C seed 2, 1.05 in A
    seed 3, 1.29 in C seed 3)."""
    state, m, gas = _oedometric(recipe, seed)
    _check_oedometric(state, m, gas, 1.01 if recipe == "C" else 1.0, anisotropic=recipe == "D")


def test_stages_loadings():
    """Every compression stage is oedometric with the option, isotropic without it."""
    for recipe in "ABCDL":
        iso = _spec(recipe)
        assert iso.gas_compression == "isotropic"
        assert "gas_compression" not in iso.params(TOL)  # the default's file unchanged
        oed = _spec(recipe, gas_compression="oedometric")
        assert oed.params(TOL)["gas_compression"] == "oedometric"
        for a, b in zip(recipe_stages(iso), recipe_stages(oed)):
            assert a.name == b.name
            if a.loading is None:
                assert b.loading is None  # C's agitation, fixed cell
                continue
            assert list(a.loading.stress_axes) == [True] * 3
            assert list(b.loading.stress_axes) == [False, False, True]
            assert [c.value for c in b.loading.axes[:2]] == [0.0, 0.0]
            p = a.loading.targets[0]
            assert np.all(a.loading.targets == p) and b.loading.targets[2] == p
            assert b.loading.max_inertial_number == a.loading.max_inertial_number


def test_bad_gas_compression_refused(tmp_path):
    out = tmp_path / "never.h5"
    base = [
        sys.executable,
        "-m",
        "protocols.assemble",
        "--recipe",
        "A",
        "--grains",
        "10",
        "--out",
        str(out),
    ]
    r = subprocess.run(
        base + ["--pressure", "1e5", "--gas-compression", "triaxial"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "--gas-compression" in r.stderr and not out.exists()
    r = subprocess.run(
        base + ["--dimension", "2", "--kappa", "1e3", "--gas-compression", "oedometric"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "3D" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not out.exists()
