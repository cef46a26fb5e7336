"""protocols.pluviate: the deposit ends at rest on the floor (the floor carries the weight,
computed here from the radii and the density), every grain is inserted, the rain has the
requested mass flux, the profiles account for every grain, the table is monotone, bad
input is refused before anything runs, and OUT.json has its keys (docs/OUTPUTS.md)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from openmm_gran.files.state_file import load_state
from protocols import common
from protocols import pluviate as pl

G = 9.81
A = 1e-3
# a soft bead (E = 1 MPa) keeps the runs to a few seconds: the statics tested do not
# depend on E; the tolerances are the quick tests' ones
FAST = [
    "--grains",
    "30",
    "--width",
    "4",
    "--young",
    "1e6",
    "--platform",
    "Numba",
    "--force-tol",
    "1e-2",
    "--kinetic-tol",
    "1e-4",
    "--stress-tol",
    "1e-2",
    "--max-steps",
    "3000000",
    "--quiet",
]


def run_cli(*args, cwd=None):
    env = dict(os.environ, OPENMM_GRAN_THREADS="1", NUMBA_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, "-m", "protocols.pluviate", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
    )


@pytest.fixture(scope="module")
def deposit(tmp_path_factory):
    out = tmp_path_factory.mktemp("pluv") / "dep.h5"
    r = run_cli(*FAST, "--fall-height", "2", "--flow-rate", "4", "--seed", "3", "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out


def test_deposit_at_rest_floor_carries_the_weight(deposit):
    st = load_state(deposit)
    assert st.n == 30
    weight = float(np.sum(common.DENSITY * 4 / 3 * math.pi * st.radius**3) * G)
    res = json.loads(deposit.with_suffix(".json").read_text())
    assert res["at_rest"] is True
    assert res["floor_force_over_weight"] == pytest.approx(1.0, abs=1e-2)
    # every grain on the floor or on another grain, none in flight or above the top
    z = st.position[:, 2]
    assert np.all(z - st.radius > -0.1 * st.radius)
    assert np.all(z + st.radius <= res["height"] * (1 + 1e-9))
    assert np.max(np.linalg.norm(st.velocity, axis=1)) < 0.01 * math.sqrt(G * A)
    assert res["discretisation"]["width"] == pytest.approx(st.lengths[0])
    assert res["floor_force"] == pytest.approx(weight, rel=1e-2)


def test_table_monotone_and_complete(deposit):
    cols, data = common.read_csv(deposit.with_suffix(".csv"))
    assert cols == pl.TABLE_COLUMNS
    ins = data[:, cols.index("inserted")]
    assert np.all(np.diff(ins) >= 0) and ins[-1] == 30
    assert np.all(np.diff(data[:, cols.index("time")]) > 0)
    dep = data[:, cols.index("deposited")]
    assert dep[-1] == 30 and np.all(dep <= ins)
    assert data[-1, cols.index("floor_force_ratio")] == pytest.approx(1.0, abs=1e-2)


def test_json_keys_and_profiles_account_for_the_grains(deposit):
    res = json.loads(deposit.with_suffix(".json").read_text())
    for k in (
        "parameters",
        "discretisation",
        "height",
        "profiles",
        "orientation",
        "bulk",
        "phi_mean",
        "at_rest",
        "floor_force_over_weight",
    ):
        assert k in res
    o = res["orientation"]
    assert set(o["order4"]) >= {"A2", "A4", "rms_deviation"}
    assert set(o["order6"]) >= {"A2", "A4", "A6"}
    assert res["parameters"]["fall_height"] == 2 and res["parameters"]["flow_rate"] == 4
    # the slabs of [0, top] hold the whole solid volume (grains may dip into the floor
    # by their tiny overlap only)
    st = load_state(deposit)
    pr = res["profiles"]
    dz = np.diff(pr["edges"])
    vol = float(np.sum(np.asarray(pr["phi"]) * dz) * st.lengths[0] * st.lengths[1])
    assert vol == pytest.approx(float(np.sum(4 / 3 * math.pi * st.radius**3)), rel=1e-3)
    assert sum(pr["grains"]) == 30


def test_rain_has_the_requested_flux_and_release_speed():
    """A dilute rain (volume fraction Q/(ρ v) ~ 0.1 at release): the mass inserted over
    the rain's duration is Q W^2 (Q = Q* ρ sqrt(a g)), the grains leave at
    sqrt(2 g (H_p - a)) after the unsimulated part of their fall; the release speed
    is the one of the fall from H_p."""
    p = pl.PluviationParams(grains=20, fall_height=5, flow_rate=0.3, width=4, young=1e6)
    sim, rows, info = pl.rain(p, common.RunOptions(platform="Numba"))
    mass = float(np.sum(sim.static.mass))
    q = 0.3 * common.DENSITY * math.sqrt(A * G)
    assert mass / ((4 * A) ** 2 * rows[-1][0]) == pytest.approx(q, rel=1e-2)
    assert info["flow_rate_achieved"] == pytest.approx(0.3, rel=1e-2)
    assert info["release_speed"] == pytest.approx(math.sqrt(2 * G * 4 * A))
    assert rows[-1][1] == 20 and sim.static.radius.size == 20


def test_too_dense_rain_reports_the_flux_it_achieved():
    """Q* = 3 at H_p* = 5 asks for a rain denser than close packing at the release point
    (Q/(ρ v) > 1): the batches find no room in full and the flux achieved, reported, is
    well below the one asked."""
    p = pl.PluviationParams(grains=20, fall_height=5, flow_rate=3, width=4, young=1e6)
    sim, rows, info = pl.rain(p, common.RunOptions(platform="Numba"))
    assert info["rain_volume_fraction"] > 1
    mass = float(np.sum(sim.static.mass))
    achieved = mass / ((4 * A) ** 2 * rows[-1][0]) / (common.DENSITY * math.sqrt(A * G))
    assert info["flow_rate_achieved"] == pytest.approx(achieved)
    assert achieved < 0.8 * 3


def test_pressure_lid_holds_its_stress_and_the_floor_carries_it():
    """--pressure: the stress-controlled lid reaches σzz = P and, at rest, the floor
    carries P W^2 plus the weight; the lateral period is unchanged (oedometric)."""
    p = pl.PluviationParams(
        grains=30, fall_height=2, flow_rate=1, width=4, young=1e6, pressure=100.0, seed=1
    )
    opts = common.RunOptions(platform="Numba", tol=common.Tolerances.fast(), max_steps=3_000_000)
    sim, _, _ = pl.rain(p, opts)
    assert pl.settle(sim, opts, A)
    sim, ok = pl.compress(sim, p, opts)
    assert ok
    area = (4 * A) ** 2
    assert sim.wall_stresses()[1] == pytest.approx(100.0, rel=1e-2)
    weight = float(np.sum(sim.static.mass)) * G
    assert sim.wall_forces()[0] == pytest.approx(100.0 * area + weight, rel=1e-2)
    np.testing.assert_allclose(sim.lengths[:2], 4 * A)


def test_zero_fall_height_lays_the_grains_at_rest_on_the_top():
    p = pl.PluviationParams(grains=10, fall_height=0, flow_rate=1, width=4)
    radius, state, info = pl.rain_plan(p, np.random.default_rng(0))
    assert info["release_speed"] == 0 and info["clearance"] == 0
    np.testing.assert_allclose(state.position[:, 2], state.radius)  # on the floor
    np.testing.assert_array_equal(state.velocity, 0)
    np.testing.assert_array_equal(radius[: state.n], state.radius)  # placed radii first
    d = state.position[:, None, :2] - state.position[None, :, :2]
    d -= np.rint(d / state.lengths[:2]) * state.lengths[:2]
    gap = np.hypot(d[..., 0], d[..., 1]) - (state.radius[:, None] + state.radius[None, :])
    assert np.all(gap[~np.eye(state.n, dtype=bool)] >= 0)  # no overlap


def test_rain_gains_no_energy():
    """Glass beads: the kinetic energy never exceeds the work of gravity since the
    release, Σ m g (H_p + height) (each grain falls at most from H_p above the top):
    inserting a grain with the radius drawn for another one overlaps its neighbours and
    makes the packing explode (a bug this catches)."""
    p = pl.PluviationParams(grains=16, fall_height=2, flow_rate=4, width=4, seed=0)
    sim, rows, info = pl.rain(p, common.RunOptions(platform="Numba"))
    for r in rows:
        bound = p.fall_height + info["box_height"] / A
        assert r[pl.TABLE_COLUMNS.index("kinetic_ratio")] <= bound
    assert np.max(np.linalg.norm(sim.velocities(), axis=1)) < math.sqrt(2 * G * info["box_height"])


@pytest.mark.parametrize(
    "args, message",
    [
        (["--grains", "1"], "--grains"),
        (["--fall-height", "-1"], "--fall-height"),
        (["--flow-rate", "0"], "--flow-rate"),
        (["--flow-rate", "nan"], "--flow-rate"),
        (["--pressure", "-5"], "--pressure"),
        (["--width", "2"], "--width"),
        (["--pressure", "1e8"], "--pressure"),
    ],
)
def test_bad_input_refused_in_one_line(tmp_path, args, message):
    base = {"--grains": "30", "--fall-height": "2", "--flow-rate": "1"}
    for k, v in zip(args[::2], args[1::2]):
        base[k] = v
    flat = [x for kv in base.items() for x in kv]
    if "--width" in args:
        flat += ["--width", args[args.index("--width") + 1]]
    if "--pressure" in args:
        flat += ["--pressure", args[args.index("--pressure") + 1]]
    r = run_cli(*flat, "--out", str(tmp_path / "x.h5"), "--quiet")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0]
    assert not list(tmp_path.iterdir())


def test_existing_outputs_not_overwritten(tmp_path):
    (tmp_path / "x.csv").write_text("mine")
    r = run_cli(
        "--grains",
        "30",
        "--fall-height",
        "2",
        "--flow-rate",
        "1",
        "--out",
        str(tmp_path / "x.h5"),
        "--quiet",
    )
    assert r.returncode == 2 and "x.csv" in r.stderr
    assert (tmp_path / "x.csv").read_text() == "mine"
    assert not (tmp_path / "x.h5").exists()
