"""Dynamic directional stress probes through the engine (probes.stress_probes, issue 3 (b)).

dense_500 (mu = 0.3, damping 0.5, no tangential history), equilibrated at fixed cell, probed
with stress increments of 1e-4 p: the engine's strain response must be the elastic one,
C^-1 dsigma (the full compliance applied to the 6 measured stress components, the shear
stresses included that the orthorhombic cell picks up) and the mixed-control static answer,
within 2%; the answer must not depend on the number of worker processes."""

import json
import subprocess
import sys

import numpy as np
import pytest
from helpers import shared_data  # noqa: E402

from probes._load import load_state
from probes.moduli import compute_moduli
from probes.network import contact_network
from probes.stress_probes import directions, dynamic_campaign

DENSE = shared_data("dense_500.h5")


@pytest.fixture(scope="module")
def campaign():
    return dynamic_campaign(load_state(DENSE), count=4, amplitudes=(1e-4,), workers=1)


def test_small_dynamic_probes_are_elastic(campaign):
    (c,) = campaign["campaigns"]
    p = campaign["pressure"]
    assert c["all_converged"] and len(c["probes"]) == 4
    C = np.array(compute_moduli(contact_network(load_state(DENSE)))["C"])
    Cinv = np.linalg.inv(C)
    # mixed control (normal stresses prescribed, shear strain zero): inverse of C's
    # normal block; the full compliance is the inverse of C
    np.testing.assert_allclose(
        campaign["elastic_compliance_mixed"], np.linalg.inv(C[:3, :3]), rtol=1e-6
    )
    np.testing.assert_allclose(
        campaign["elastic_compliance"], Cinv, rtol=1e-6, atol=1e-9 * np.abs(Cinv).max()
    )
    for _k, (r, d) in enumerate(zip(c["probes"], directions(4))):
        e = np.array(r["strain"])
        ds = np.array(r["stress_increment"])
        # the servo reached the prescribed normal increment
        np.testing.assert_allclose(ds[:3], 1e-4 * p * d[:3], atol=5e-3 * 1e-4 * p)
        assert np.all(e[3:] == 0)  # orthorhombic cell
        pred = Cinv @ ds
        assert np.abs(pred[3:]).max() < 0.02 * np.abs(pred[:3]).max()
        assert np.linalg.norm(e - pred) < 0.02 * np.linalg.norm(pred)
        assert r["compliance_deviation"] < 0.02 and r["static_deviation"] < 0.02
        assert r["plastic_fraction"] < 0.02 and r["normalized_second_order_work"] > 0.9
    # axial compression (alpha = 0): axial strain positive, lateral strains negative;
    # lateral compression (alpha = 90): the reverse
    e0, e1 = (np.array(c["probes"][k]["strain"]) for k in (0, 1))
    assert e0[2] > 0 and e0[0] < 0 and e0[1] < 0
    assert e1[2] < 0 and e1[0] > 0 and e1[1] > 0
    # strain direction ([LaRagione2024] convention: axial = rho sin, lateral = rho cos)
    ax, la = c["probes"][0]["strain_plane"]
    assert np.isclose(c["probes"][0]["strain_direction_deg"], np.degrees(np.arctan2(ax, la)) % 360)
    assert c["plastic_directions"] == 0 and "plastic_modulus" not in c


def test_dynamic_cli_workers_and_rrd(campaign, tmp_path):
    rrd = tmp_path / "dyn.rrd"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "probes.stress_probes",
            DENSE,
            "--dynamic",
            "--directions",
            "4",
            "--amplitudes",
            "1e-4",
            "--workers",
            "2",
            "--json",
            "--rrd",
            str(rrd),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    two = json.loads(r.stdout)
    assert two["workers"] == 2 and two["mode"] == "dynamic"
    for p, q in zip(campaign["campaigns"][0]["probes"], two["campaigns"][0]["probes"]):
        np.testing.assert_allclose(q["strain"], p["strain"], rtol=1e-9, atol=1e-20)
        np.testing.assert_allclose(q["stress_increment"], p["stress_increment"], rtol=1e-9)
        assert q["steps"] == p["steps"]
    from test_probes_rerun import rrd_columns

    cols = rrd_columns(rrd)
    for name in (
        "strain_envelope",
        "w2_diagram",
        "w2_zero",
        "stress_directions",
        "w2",
        "plastic_fraction",
        "strain_direction_deg",
    ):
        assert f"/probes/dynamic_a0/{name}" in cols, name
    w2 = [x[0] for x in cols["/probes/dynamic_a0/w2"]["Scalars:scalars"]]
    np.testing.assert_allclose(
        w2, [q["normalized_second_order_work"] for q in two["campaigns"][0]["probes"]], rtol=1e-12
    )
    env = cols["/probes/dynamic_a0/strain_envelope"]["LineStrips2D:strips"][0][0]
    assert len(env) == 5 and np.allclose(env[0], env[-1])  # closed, 4 directions


def test_dynamic_cli_rejects_bad_input(tmp_path):
    base = [sys.executable, "-m", "probes.stress_probes", DENSE, "--dynamic"]
    r = subprocess.run(base + ["--amplitudes", "1e-4,x"], capture_output=True, text=True)
    assert r.returncode == 2 and "amplitudes" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run(base + ["--amplitudes=-1e-4"], capture_output=True, text=True)
    assert r.returncode == 2 and "positive" in r.stderr
    (tmp_path / "x.rrd").write_bytes(b"x")
    r = subprocess.run(base + ["--rrd", str(tmp_path / "x.rrd")], capture_output=True, text=True)
    assert r.returncode == 2 and "exists" in r.stderr
