"""Quasi-elastic range from engine strain increments (probes.quasi_elastic)."""

import subprocess
import sys

import numpy as np
import pytest
from helpers import disks_40, shared_data  # noqa: E402

from probes._load import load_state
from probes.quasi_elastic import quasi_elastic_range

DENSE = shared_data("dense_500.h5")


@pytest.fixture(scope="module")
def result():
    return quasi_elastic_range(load_state(DENSE), amplitudes=(1e-6, 1e-5, 1e-4), axis=2)


def test_small_increments_are_elastic(result):
    for d in ("loading", "unloading"):
        r = result[d]["responses"]
        assert r[0]["deviation"] < 0.02 and r[0]["kinetic_ratio"] < 1e-10
        assert result[d]["strain_limit"] >= 1e-5


def test_range_is_bounded_and_consistent(result):
    """Extension by 1e-4 (Delta sigma/p ~ -0.4) leaves the quasi-elastic range (contacts
    unload and slide: softer); the limit is the last amplitude of the within-5% run."""
    un = result["unloading"]
    assert un["responses"][-1]["deviation"] > 0.05 and un["exceeded_within_tested"]
    assert un["responses"][-1]["secant_modulus"] < un["responses"][0]["secant_modulus"]
    for d in ("loading", "unloading"):
        rows = result[d]["responses"]
        lim = result[d]["strain_limit"]
        assert all(r["deviation"] <= 0.05 for r in rows if r["amplitude"] <= lim)
        sign = 1 if d == "loading" else -1
        assert all(sign * r["eps"] > 0 for r in rows)


def test_cli_rejects_bad_amplitudes():
    r = subprocess.run(
        [sys.executable, "-m", "probes.quasi_elastic", DENSE, "--amplitudes", "1e-6,abc"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "amplitudes" in r.stderr and "Traceback" not in r.stderr


# ------------------------------------------------------------------ disks
@pytest.fixture(scope="module")
def disks():
    return disks_40()


def test_disks_small_steps_follow_the_2d_moduli_and_large_ones_do_not(disks):
    """In 2D the steps are along x or y, dsigma has the two normal components (N/m) and is
    compared with C[:2, axis] of the 3x3 moduli; checked here against C computed in the
    test. An extension of 1e-3 (ten times the contact deflections, 1/kappa ~ 1e-4) opens
    the contacts: far outside the range."""
    from probes.moduli import compute_moduli
    from probes.network import contact_network

    C = np.array(compute_moduli(contact_network(disks))["C"])
    assert C.shape == (3, 3)
    out = quasi_elastic_range(
        disks,
        amplitudes=(1e-6, 1e-3),
        axis=0,
        directions=("loading", "unloading"),
        relax_steps=3000,
    )
    assert out["C_column"] == pytest.approx(C[:2, 0].tolist())
    for d in ("loading", "unloading"):
        small = out[d]["responses"][0]
        assert len(small["dsigma"]) == 2
        col = np.array(small["dsigma"]) / small["eps"]
        assert np.abs(col - C[:2, 0]).max() < 0.01 * C[0, 0]
        assert out[d]["strain_limit"] == 1e-6
    big = out["unloading"]["responses"][1]
    assert big["deviation"] > 0.5 and out["unloading"]["exceeded_within_tested"]
    assert big["pressure"] == pytest.approx(float(np.trace(disks_stress(disks))) / 2, rel=0.05)


def disks_stress(state):
    from openmm_gran.engine.simulation import Simulation

    return Simulation(state.copy(), platform="Numba").stress()


def test_cli_refuses_an_axis_the_disks_do_not_have(disks, tmp_path):
    from openmm_gran.files.state_file import save_state

    path = tmp_path / "disks.h5"
    save_state(disks, path)
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "probes.quasi_elastic",
            str(path),
            "--axis",
            "2",
            "--amplitudes",
            "1e-6",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "--axis 2" in r.stderr and "2D" in r.stderr
    assert "Traceback" not in r.stderr
