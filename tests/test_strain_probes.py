"""Strain probes through the dynamics (probes.strain_probes, [LaRagione2024] Fig. 6).

On an elastic network (dense_500 at 100 kPa, equilibrated at fixed cell, friction raised so
that no contact slides, contact list frozen) a strain increment of 1e-6 in any direction of
the Rendulic plane must return the stress increment C dE with C from probes.moduli (static
condensation of the same network), within 2%; the second-order work is checked against
dsigma : dE computed here, and it is positive in every direction of an elastic network."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from helpers import shared_data

from probes._load import load_state
from probes.moduli import compute_moduli
from probes.network import contact_network
from probes.strain_probes import (
    second_order_work,
    stiffness_fit,
    strain_campaign,
    strain_direction,
    strain_response,
)
from probes.stress_probes import equilibrated_state

DENSE = shared_data("dense_500.h5")


@pytest.fixture(scope="module")
def elastic():
    st = load_state(DENSE)
    cm = st.contact_model
    st.contact_model = cm.__class__(**{**cm.__dict__, "friction": 50.0})
    st, _ = equilibrated_state(st)
    C = np.array(compute_moduli(contact_network(st))["C"])
    return st, C


def test_strain_direction_convention():
    e = strain_direction(125.2643896827547, 1.0)  # tan(alpha) = -sqrt(2)
    assert abs(e.sum()) < 1e-12  # isochoric
    e = strain_direction(130.0, 1e-6)
    assert e[2] == pytest.approx(1e-6 * math.sin(math.radians(130)))
    assert e[0] == e[1] == pytest.approx(1e-6 * math.cos(math.radians(130)) / math.sqrt(2))
    assert e[0] < 0 < e[2] and np.linalg.norm(e) == pytest.approx(1e-6)


@pytest.mark.parametrize("alpha", [130.0, 200.0, 320.0])
def test_strain_probe_of_an_elastic_network_is_C_dE(elastic, alpha):
    st, C = elastic
    r = strain_response(st, alpha, rho=1e-6, frozen=True)
    assert r["converged"]
    de = np.array(r["strain"])
    np.testing.assert_allclose(de, strain_direction(alpha, 1e-6), rtol=1e-3, atol=1e-12)
    gamma = np.zeros(6)
    gamma[:3] = de
    pred = C @ gamma
    ds = np.array(r["stress_increment"])
    assert np.linalg.norm(ds - pred) < 0.02 * np.linalg.norm(pred), (ds, pred)
    # W2 = dsigma : dE (shear strain zero), and its normalisation by |dsigma| rho
    w = float(np.dot(ds[:3], de))
    nrm = math.sqrt(np.sum(ds[:3] ** 2) + 2 * np.sum(ds[3:] ** 2)) * np.linalg.norm(de)
    assert r["second_order_work"] == pytest.approx(w, rel=1e-12)
    assert r["normalized_second_order_work"] == pytest.approx(w / nrm, rel=1e-12)
    assert r["second_order_work"] > 0  # elastic: positive definite


def test_second_order_work_counts_shear_once_per_component():
    ds = np.array([1.0, 2.0, 3.0, 0.5, 0.0, 0.0])
    w, wn = second_order_work(ds, [0.0, 0.0, 1.0, 0.2, 0.0, 0.0])  # 2e23 = 0.2
    assert w == pytest.approx(3.0 + 0.5 * 0.2)
    assert wn == pytest.approx(w / (math.sqrt(14 + 2 * 0.25) * math.sqrt(1 + 0.02)))


def test_stiffness_fit_recovers_an_asymmetric_map():
    M = np.array([[3.0, 1.6], [0.5, 2.2]])
    probes = []
    for a in (110, 130, 150):
        e = strain_direction(a, 1e-6)
        el = e[0]
        s_ax, s_lat = M @ np.array([e[2], el])
        probes.append(dict(strain=e.tolist(), stress_increment=[s_lat, s_lat, s_ax, 0, 0, 0]))
    f = stiffness_fit(probes)
    np.testing.assert_allclose(f["tangent"], M, rtol=1e-9)
    assert f["asymmetry"] == pytest.approx(1.6 / 2 - 0.5)
    assert f["asymmetry_ratio"] == pytest.approx((1.6 / 2 - 0.5) / 1.1)


def test_strain_probes_command_on_workers(tmp_path):
    """The command line on 2 Dask workers: JSON keys, the same answer as one process."""
    cmd = [
        sys.executable,
        "-m",
        "probes.strain_probes",
        DENSE,
        "--json",
        "--alphas",
        "120,150",
        "--workers",
        "2",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for k in (
        "probes",
        "min_normalized_w2",
        "min_direction_deg",
        "null_probe",
        "drift_ratio",
        "all_converged",
        "tangent",
        "asymmetry",
    ):
        assert k in out
    assert [p["alpha_deg"] for p in out["probes"]] == [120.0, 150.0]
    one = strain_campaign(load_state(DENSE), [120.0, 150.0])
    for a, b in zip(out["probes"], one["probes"]):
        np.testing.assert_allclose(
            a["stress_increment"], b["stress_increment"], rtol=1e-9, atol=1e-9
        )
    bad = subprocess.run(cmd[:4] + ["--rho", "-1"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--rho" in bad.stderr
