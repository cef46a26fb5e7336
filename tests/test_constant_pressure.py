"""The constant-mean-pressure strain path of [LaRagione2024] Sect. 2
(Loading.constant_pressure, protocols.triaxial --constant-pressure): the servo's targets, p
held at p0 while the axial strain grows (several seeds), the table columns γ, Θ, q_N, q_T,
k, Φ̂/Φ_iso against computations written here from the final state's contacts."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from helpers import shared_data

from openmm_gran.engine.cell import Loading
from openmm_gran.files.state_file import load_state, save_state
from protocols import common
from protocols.common import Tolerances
from protocols.triaxial import CP_COLUMNS, TABLE_COLUMNS, columns_for, triaxial

P0 = 2e5
TOL = Tolerances.fast()


def test_constant_pressure_targets_hold_the_trace():
    load = Loading.constant_pressure(2e5, 5.0)
    assert load.stress_axes.tolist() == [True, True, False]
    sig = np.array([1.9e5, 1.2e5, 3.1e5])
    t = load.stress_targets(sig)
    assert np.isnan(t[2])
    # the lateral targets are equal, and with them tr σ / 3 = p0
    assert t[0] == t[1] == pytest.approx((3 * 2e5 - 3.1e5) / 2)
    assert (t[0] + t[1] + sig[2]) / 3 == pytest.approx(2e5)
    # the servo drives the lateral axes towards these targets (the more compressed x
    # axis extends more than y), on top of the isochoric feed forward -ε̇_axial/2: with
    # errors of opposite signs the PI terms cancel in the mean
    sig = np.array([1.45e5 + 2e4, 1.45e5 - 2e4, 3.1e5])
    rates, _ = load.compression_rates(sig, np.full(3, 1e8), np.ones(3), 1500.0, 1e-3, 1e-6, 1e-3)
    assert rates[2] == 5.0 and rates[0] < -2.5 < rates[1]
    assert rates[0] + rates[1] == pytest.approx(-5.0, rel=1e-12)
    # 2D: one lateral axis, target 2 p0 - σ_axial
    l2 = Loading.constant_pressure(10.0, 1.0, axis=1, dimension=2)
    assert l2.stress_targets([7.0, 12.0])[0] == pytest.approx(8.0)


def test_other_loadings_keep_their_targets():
    for load in (
        Loading.triaxial(1e5, 1.0),
        Loading.isotropic(1e5),
        Loading.mixed([("stress", 1e5), ("strain_rate", 0.0), ("stress", 2e5)]),
    ):
        assert load.mean_stress is None
        t = load.stress_targets(np.array([3e5, 4e5, 5e5]))
        np.testing.assert_array_equal(np.isnan(t), np.isnan(load.targets))
        np.testing.assert_array_equal(t[~np.isnan(t)], load.targets[~np.isnan(t)])
    with pytest.raises(ValueError, match="stress must be > 0"):
        Loading.constant_pressure(-1.0, 1.0)


@pytest.fixture(scope="module")
def states():
    """Dense states of the paper's material (data/README.md: recipe A, 120 grains,
    p0 = 200 kPa, μ = 0.5), three seeds."""
    return {seed: load_state(shared_data(f"lara004_paper120_seed{seed}.h5")) for seed in (1, 2, 3)}


def _independent_q_parts(state):
    """q_N, q_T (Pa) of a state from its geometric contacts: (1/V) sum F n r and
    (1/V) sum F_T r, zz minus the mean of xx, yy."""
    from openmm_gran.analysis.measures import contact_network

    net = contact_network(state)
    fn = net.normal_force[:, None] * net.normal
    parts = []
    for f in (fn, net.tangential_force):
        s = np.einsum("ca,cb->ab", f, net.branch) / net.volume
        parts.append(s[2, 2] - (s[0, 0] + s[1, 1]) / 2)
    return parts, net


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_constant_pressure_path_holds_p_while_the_axial_strain_grows(states, seed):
    final, rows, _ = triaxial(
        states[seed],
        P0,
        0.004,
        inertial_number=1e-3,
        platform="Numba",
        row_strain=2e-4,
        tol=TOL,
        constant_pressure=True,
    )
    cols = columns_for(True)
    t = {c: np.array([r[k] for r in rows]) for k, c in enumerate(cols)}
    assert len(rows[0]) == len(cols) == len(TABLE_COLUMNS) + len(CP_COLUMNS)
    assert t["eps_axial"][-1] == pytest.approx(0.004, abs=1e-6)
    p = (t["sigma_xx"] + t["sigma_yy"] + t["sigma_zz"]) / 3
    dev = np.abs(p - P0) / P0
    print(
        f"seed {seed}: |p - p0|/p0 max {dev.max():.4f} mean {dev.mean():.4f}, "
        f"q/p0 final {t['q'][-1] / P0:.3f}, lateral {t['sigma_lateral'][-1]:.4g}"
    )
    assert dev.max() < 0.01 and dev.mean() < 0.005
    # a deviator builds up and the lateral stresses drop below p0 (not the σ3 path)
    assert t["q"][-1] > 0.3 * P0
    assert t["sigma_lateral"][-1] < P0 - 0.1 * t["q"][-1]
    # γ, Θ from the strains (compression positive)
    el = (t["eps_x"] + t["eps_y"]) / 2
    np.testing.assert_allclose(t["gamma"], (t["eps_axial"] - el) / 2, atol=1e-15)
    np.testing.assert_allclose(t["theta"], t["eps_axial"] + 2 * el, atol=1e-15)
    # q_N + q_T = q, but for the kinetic stress (quasistatic: tiny)
    np.testing.assert_allclose(t["q_n"] + t["q_t"], t["q"], atol=2e-3 * P0)
    np.testing.assert_allclose(t["k"], t["z"], rtol=1e-12)
    # the last row against the final state's contacts, computed here: the state's network
    # carries the elastic forces, the engine's the viscous part too (the sample is being
    # strained): 0.5% of q apart at most, where q_T is 20-30% of q
    (qn, qt), net = _independent_q_parts(final)
    q = t["q"][-1]
    assert qt > 0.1 * q
    assert t["q_n"][-1] == pytest.approx(qn, abs=5e-3 * q)
    assert t["q_t"][-1] == pytest.approx(qt, abs=5e-3 * q)
    n = net.normal
    hat = 3 * (np.mean(n[:, 2] ** 2) - np.mean((n[:, 0] ** 2 + n[:, 1] ** 2) / 2))
    assert t["phi_hat_over_phi_iso"][-1] == pytest.approx(hat, abs=1e-12)
    assert t["phi_hat_over_phi_iso"][-1] > t["phi_hat_over_phi_iso"][0]


@pytest.mark.slow  # two subprocesses: ~20 s on the shared machine
def test_constant_pressure_command(states, tmp_path):
    src = tmp_path / "in.h5"
    save_state(states[1], src)
    out, csv = tmp_path / "cp.h5", tmp_path / "cp.csv"
    cmd = [
        sys.executable,
        "-m",
        "protocols.triaxial",
        str(src),
        "--lateral-stress",
        "2e5",
        "--axial-strain",
        "0.0008",
        "--constant-pressure",
        "--stops",
        "0.0004",
        "--out",
        str(out),
        "--table",
        str(csv),
        "--inertial-number",
        "1e-3",
        "--platform",
        "Numba",
        "--quiet",
        "--stress-tol",
        "1e-2",
        "--force-tol",
        "1e-2",
        "--kinetic-tol",
        "1e-4",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    cols, data = common.read_csv(csv)
    assert cols == columns_for(True)
    t = {c: data[:, k] for k, c in enumerate(cols)}
    stop = t["stop"] == 1
    assert stop.sum() == 1
    # the creep stop holds p too
    p = (t["sigma_xx"] + t["sigma_yy"] + t["sigma_zz"]) / 3
    assert abs(p[stop][0] - P0) / P0 < 1.5e-2
    st = load_state(str(out.with_name("cp.stop-0.00040.h5")))
    assert int(st.extras["equilibrated"]) == 1
    r = subprocess.run(
        cmd[:-7] + ["--stress-controlled", "--max-stress-ratio", "0.1", "--overwrite"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode != 0 and "--constant-pressure" in r.stderr
