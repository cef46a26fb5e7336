"""Quasi-elastic steps at constant lateral stress (probes.quasi_elastic, lateral="stress"):
the constant-σ3 prediction against the isotropic formulas, the servo holding σ3 on a real
state, the lateral strains, the fixed-cell output unchanged, the command line's refusal."""

import subprocess
import sys

import numpy as np
import pytest
from helpers import disks_40, shared_data  # noqa: E402

from probes._load import load_state
from probes.quasi_elastic import constant_stress_prediction, quasi_elastic_range

DENSE = shared_data("dense_500.h5")


def _isotropic_C(B, G):
    C = np.zeros((6, 6))
    C[:3, :3] = B - 2 * G / 3
    C[np.arange(3), np.arange(3)] = B + 4 * G / 3
    C[np.arange(3, 6), np.arange(3, 6)] = G
    return C


@pytest.mark.parametrize("axis", [0, 2])
def test_young_modulus_and_poisson_of_an_isotropic_C(axis):
    B, G = 2.0e8, 1.2e8
    E = 9 * B * G / (3 * B + G)
    nu = (3 * B - 2 * G) / (2 * (3 * B + G))
    p = constant_stress_prediction(_isotropic_C(B, G), axis)
    assert p["young_modulus"] == pytest.approx(E, rel=1e-12)
    assert p["lateral_axes"] == [i for i in range(3) if i != axis]
    assert p["poisson_ratio"] == pytest.approx([nu, nu], rel=1e-12)
    assert p["lateral_ratio"] == pytest.approx([-nu, -nu], rel=1e-12)  # lateral extension


def test_2d_isotropic_prediction():
    """Disks: C over (11, 22, 12) in N/m, C11 = B + G, C12 = B - G: E = 4BG/(B + G),
    ν = (B - G)/(B + G)."""
    B, G = 3.0e5, 1.0e5
    C = np.array([[B + G, B - G, 0], [B - G, B + G, 0], [0, 0, G]])
    p = constant_stress_prediction(C, 1, dimension=2)
    assert p["young_modulus"] == pytest.approx(4 * B * G / (B + G), rel=1e-12)
    assert p["lateral_axes"] == [0]
    assert p["lateral_ratio"] == pytest.approx([-(B - G) / (B + G)], rel=1e-12)


@pytest.fixture(scope="module")
def dense():
    return load_state(DENSE)


@pytest.fixture(scope="module")
def stress_result(dense):
    return quasi_elastic_range(dense, amplitudes=(1e-6,), axis=2, lateral="stress")


def test_servo_holds_sigma3_and_the_step_is_elastic(stress_result):
    """dense_500 (p = 1e5 Pa), steps of ±1e-6 along z, 3000 relaxation steps: the lateral
    stresses stay at σ3 to 1e-4 of |dσ_zz| (measured 4e-7 to 2e-6) and dσ_zz = E_z ε within
    5 % (measured 0.07 %, 0.14 %)."""
    out = stress_result
    assert out["lateral"] == "stress" and out["prediction"]["lateral_axes"] == [0, 1]
    for d, sign in (("loading", 1), ("unloading", -1)):
        r = out[d]["responses"][0]
        assert sign * r["eps"] > 0
        assert r["lateral_stress_error"] < 1e-4
        assert out[d]["max_lateral_stress_error"] == r["lateral_stress_error"]
        assert r["deviation"] < 0.05 and r["kinetic_ratio"] < 1e-10
        assert out[d]["strain_limit"] == 1e-6
        E = out["prediction"]["young_modulus"]
        assert r["dsigma"][2] == pytest.approx(E * r["eps"], rel=0.05)
        assert r["sigma3"] == pytest.approx(1e5, rel=0.01)
        # dq/σ3 = (dσ_zz - mean dσ_lat)/σ3 ≈ E ε/σ3 (about 5e-3 here)
        assert r["relative_deviator"] == pytest.approx(E * r["eps"] / r["sigma3"], rel=0.05)
        assert out[d]["relative_deviator_limit"] == abs(r["relative_deviator"])


def test_lateral_strains_follow_the_poisson_prediction(stress_result):
    """Measured lateral strains: opposite to ε (compression positive) and within 10 % of
    -ν ε (measured within 0.3 %)."""
    for d in ("loading", "unloading"):
        r = stress_result[d]["responses"][0]
        meas, pred = np.array(r["lateral_strain"]), np.array(r["predicted_lateral_strain"])
        assert np.all(np.sign(meas) == -np.sign(r["eps"]))
        assert np.all(np.sign(pred) == -np.sign(r["eps"]))
        assert np.abs(meas / pred - 1).max() < 0.10


def test_fixed_is_the_default_and_unchanged(dense):
    """lateral="fixed" gives what the call without ``lateral`` gives (as before the option),
    with the same keys as before (no constant-stress keys)."""
    kw = dict(amplitudes=(1e-6,), axis=2, directions=("loading",))
    a = quasi_elastic_range(dense, **kw)
    b = quasi_elastic_range(dense, lateral="fixed", **kw)
    a.pop("seconds"), b.pop("seconds")
    assert a == b
    assert set(a) == {"axis", "tol", "C_column", "loading"}
    assert set(a["loading"]) == {
        "responses",
        "strain_limit",
        "relative_stress_limit",
        "exceeded_within_tested",
    }
    assert "lateral_strain" not in a["loading"]["responses"][0]


def test_disks_at_constant_lateral_stress():
    """40 disks (N/m): axis 1 strained, axis 0 held at its stress."""
    out = quasi_elastic_range(disks_40(), amplitudes=(1e-6,), axis=1, lateral="stress")
    assert out["prediction"]["lateral_axes"] == [0]
    for d in ("loading", "unloading"):
        r = out[d]["responses"][0]
        assert len(r["dsigma"]) == 2 and len(r["lateral_strain"]) == 1
        assert r["lateral_stress_error"] < 1e-3
        assert r["deviation"] < 0.05
        assert np.sign(r["lateral_strain"][0]) == -np.sign(r["eps"])


@pytest.mark.parametrize(
    "args,word",
    [(["--lateral", "sideways"], "--lateral"), (["--servo-relaxation", "-1"], "servo")],
)
def test_cli_refuses_a_bad_lateral_option_before_running(args, word, tmp_path):
    """The state file does not exist: the option is refused before it is read."""
    r = subprocess.run(
        [sys.executable, "-m", "probes.quasi_elastic", str(tmp_path / "none.h5"), *args],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and word in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and r.stdout == ""
