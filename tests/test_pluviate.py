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
        (["--periodic-pressure", "-5"], "--periodic-pressure"),
        (["--periodic-pressure", "1e8"], "--periodic-pressure"),
        # 30 grains on the default 8 a floor: at most 0.6 a high, no slab between the margins
        (["--periodic-pressure", "1000"], "too thin"),
        (["--periodic-pressure", "100", "--periodic-seam", "glue"], "--periodic-seam"),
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


def test_existing_periodic_state_not_overwritten(tmp_path):
    (tmp_path / "x-periodic.h5").write_text("mine")
    r = run_cli(
        "--grains",
        "80",
        "--width",
        "3",
        "--fall-height",
        "2",
        "--flow-rate",
        "1",
        "--periodic-pressure",
        "100",
        "--out",
        str(tmp_path / "x.h5"),
        "--quiet",
    )
    assert r.returncode == 2 and "x-periodic.h5" in r.stderr
    assert (tmp_path / "x-periodic.h5").read_text() == "mine"
    assert not (tmp_path / "x.h5").exists()


# ------------------------------------------------------------------ --periodic-pressure
SLAB_P = 100.0  # Pa: ~ twice the weight's stress at the bottom of the soft deposit below


@pytest.fixture(scope="module")
def slab(tmp_path_factory):
    """80 soft beads on a 3 a floor (about 7 a high, a slab of about 4 a between the
    margins), the slab compressed to SLAB_P."""
    out = tmp_path_factory.mktemp("slab") / "dep.h5"
    fast = [x if x != "30" else "80" for x in FAST]
    fast[fast.index("--width") + 1] = "3"
    r = run_cli(
        *fast,
        "--fall-height",
        "2",
        "--flow-rate",
        "4",
        "--seed",
        "3",
        "--periodic-pressure",
        str(SLAB_P),
        "--out",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    return out


def test_seam_height_of_two_aligned_grains():
    """Two grains of diameter a on one vertical, 0.1 a from the top and bottom faces of a
    slab t thick: across the seam they touch at the period t + 0.8 a (+ the overlap
    allowed); laterally a apart, they never meet and the period is the thickness."""
    r = np.array([A / 2, A / 2])
    t = 4 * A
    x = np.array([[0.0, 0.0, t - 0.1 * A], [0.0, 0.0, 0.1 * A]])
    assert pl.seam_height(x, r, 3 * A, t, 0.0) == pytest.approx(t + 0.8 * A)
    assert pl.seam_height(x, r, 3 * A, t, 0.01 * A) == pytest.approx(t + 0.79 * A)
    x[1, 0] = 1.5 * A  # the lateral minimum image: 1.5 a away either way
    assert pl.seam_height(x, r, 3 * A, t, 0.0) == pytest.approx(t)


def test_cut_slab_is_periodic_without_walls_or_gravity(slab):
    """The slab cut from the deposit: its grains are the bulk ones (more than 2 a above
    the floor and below the top), periodic along every axis, no wall, no gravity, every
    grain inside the cell, the deposit's contacts inside the slab kept, and no pair across
    the seam deeper than the slab's deepest contact."""
    from openmm_gran.analysis import measures

    dep = load_state(slab)
    cut, info = pl.cut_periodic(dep, 2 * A)
    inside, top = pl.bulk_grains(dep, 2 * A)
    assert cut.n == inside.sum() == info["grains"] > 10
    np.testing.assert_array_equal(np.sort(cut.radius), np.sort(dep.radius[inside]))
    assert cut.walls is None and cut.gravity is None and bool(np.all(cut.periodic_axes))
    L = cut.lengths
    assert np.all(cut.position >= 0) and np.all(cut.position < L)
    assert L[2] == pytest.approx(info["cell_height"]) and L[2] >= top - 4 * A
    assert info["thickness"] == pytest.approx(top - 4 * A)
    net_dep = measures.contact_network(dep)
    pairs = np.asarray(net_dep.pairs)
    own = inside[pairs[:, 0]] & inside[pairs[:, 1]]
    net = measures.contact_network(cut)
    assert len(net.pairs) >= own.sum()
    assert float(np.max(net.overlap)) <= float(np.max(net_dep.overlap[own])) * (1 + 1e-9)
    assert len(cut.contacts.pairs) and np.max(cut.contacts.pairs) < cut.n
    saved = load_state(pl.periodic_path(slab))
    assert saved.walls is None and saved.gravity is None and saved.n == cut.n
    assert np.all(saved.position >= 0) and np.all(saved.position < saved.lengths)


def test_periodic_slab_at_the_target_pressure(slab):
    """The written slab carries the target pressure on each axis within --stress-tol (the
    stress of its contact forces, computed here), and OUT.json reports it."""
    from openmm_gran.analysis import measures

    st = load_state(pl.periodic_path(slab))
    sig = np.diag(measures.network_stress(measures.contact_network(st)))
    np.testing.assert_allclose(sig, SLAB_P, rtol=1e-2)
    per = json.loads(slab.with_suffix(".json").read_text())["periodic"]
    assert per["equilibrated"] is True and per["pressure_target"] == SLAB_P
    assert per["compressed"]["pressure"] == pytest.approx(SLAB_P, rel=1e-2)
    assert per["state"] == pl.periodic_path(slab).name
    for k in ("phi", "z", "z_star", "A2", "A4", "A6"):
        assert k in per["cut"] and k in per["compressed"]
    vol = float(np.sum(4 / 3 * math.pi * st.radius**3)) / float(np.prod(st.lengths))
    assert per["compressed"]["phi"] == pytest.approx(vol, rel=1e-9)


def test_moduli_of_the_slab_are_those_of_probes_moduli(slab):
    path = pl.periodic_path(slab)
    env = dict(os.environ, OPENMM_GRAN_THREADS="1", NUMBA_NUM_THREADS="1")
    r = subprocess.run(
        [sys.executable, "-m", "probes.moduli", str(path), "--json"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert r.returncode == 0, r.stderr
    ref = json.loads(r.stdout)
    m = json.loads(slab.with_suffix(".json").read_text())["periodic"]["moduli"]
    np.testing.assert_allclose(m["C"], ref["C"], rtol=1e-9, atol=1e-9 * np.max(ref["C"]))
    C = np.asarray(m["C"])
    assert m["longitudinal_ratio"] == pytest.approx(C[2, 2] / ((C[0, 0] + C[1, 1]) / 2))
    assert m["transversely_isotropic"]["C11"] == pytest.approx(C[2, 2])


def test_wave_speeds_are_those_of_the_christoffel_matrix(slab):
    """ρ = ρ_p Φ of the slab; along z the Christoffel matrix is Γ_ik = C_i3k3 (Voigt:
    [[C55, C45, C35], [C45, C44, C34], [C35, C34, C33]]): ρ V_P^2 is its eigenvalue
    polarised along z, ≈ C33 (up to the small couplings C34, C35), and the two others
    are ρ V_S^2; across (along x): Γ = [[C11, C16, C15], [C16, C66, C56], [C15, C56, C55]]."""
    st = load_state(pl.periodic_path(slab))
    m = json.loads(slab.with_suffix(".json").read_text())["periodic"]["moduli"]
    C = np.asarray(m["C"])
    phi = float(np.sum(4 / 3 * math.pi * st.radius**3)) / float(np.prod(st.lengths))
    rho = common.DENSITY * phi
    assert m["density"] == pytest.approx(rho, rel=1e-9)
    G = np.array(
        [[C[4, 4], C[3, 4], C[2, 4]], [C[3, 4], C[3, 3], C[2, 3]], [C[2, 4], C[2, 3], C[2, 2]]]
    )
    G = 0.5 * (G + G.T)
    w, v = np.linalg.eigh(G)
    p = int(np.argmax(np.abs(v[2])))
    along = m["wave_speeds"]["along"]
    assert rho * along["V_P"] ** 2 == pytest.approx(w[p], rel=1e-9)
    assert rho * along["V_P"] ** 2 == pytest.approx(C[2, 2], rel=0.05)
    shear = np.sqrt(np.delete(w, p) / rho)
    np.testing.assert_allclose(sorted(along["V_S_modes"]), sorted(shear), rtol=1e-9)
    Gx = np.array(
        [[C[0, 0], C[0, 5], C[0, 4]], [C[0, 5], C[5, 5], C[4, 5]], [C[0, 4], C[4, 5], C[4, 4]]]
    )
    wx, vx = np.linalg.eigh(0.5 * (Gx + Gx.T))
    px = int(np.argmax(np.abs(vx[0])))
    across_x = m["wave_speeds"]["across_each"][0]
    assert across_x["direction"] == 0
    assert rho * across_x["V_P"] ** 2 == pytest.approx(wx[px], rel=1e-9)


def test_seam_closed_oedometrically_before_the_compression(slab):
    """The default --periodic-seam oedometric: the seam is first closed with the lateral
    lengths of the cut unchanged and σzz at the slab's own lateral stress (within
    --stress-tol), denser than the cut; then compressed to SLAB_P."""
    per = json.loads(slab.with_suffix(".json").read_text())["periodic"]
    assert per["seam_closing"] == "oedometric"
    closed = per["closed"]
    assert closed["equilibrated"] is True
    cut, _ = pl.cut_periodic(load_state(slab), 2 * A)
    np.testing.assert_allclose(closed["lengths"][:2], cut.lengths[:2], rtol=1e-12)
    assert closed["lengths"][2] < cut.lengths[2]
    assert closed["stress"][2] == pytest.approx(closed["seam_stress"], rel=1e-2)
    assert closed["phi"] > per["cut"]["phi"]


def test_periodic_keys_documented(slab):
    """Every key of OUT.json's ``periodic`` (and of its cut, closed, compressed, moduli)
    is named in its row of docs/OUTPUTS.md."""
    import re
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "OUTPUTS.md").read_text()
    row = next(line for line in doc.splitlines() if line.startswith("| `periodic` |"))
    named = set(re.findall(r"`([A-Za-z_0-9]+)`", row))
    per = json.loads(slab.with_suffix(".json").read_text())["periodic"]
    keys = set(per) | set(per["cut"]) | set(per["closed"]) | set(per["compressed"])
    keys |= set(per["moduli"]) | set(per["moduli"]["wave_speeds"])
    assert keys - named == set(), keys - named


def test_isotropic_seam_closing_reaches_the_pressure(slab):
    """--periodic-seam isotropic: no oedometric stage (``closed`` null), the slab compressed
    straight from the cut to SLAB_P, the same pressure test."""
    from openmm_gran.analysis import measures

    p = pl.PluviationParams(
        grains=80,
        fall_height=2,
        flow_rate=4,
        width=3,
        young=1e6,
        periodic_pressure=SLAB_P,
        periodic_seam="isotropic",
    ).check()
    opts = common.RunOptions(platform="Numba", tol=common.Tolerances.fast(), max_steps=3_000_000)
    st, info, ok = pl.periodic_compression(load_state(slab), p, opts)
    assert ok and info["closed"] is None and info["seam_closing"] == "isotropic"
    sig = np.diag(measures.network_stress(measures.contact_network(st)))
    np.testing.assert_allclose(sig, SLAB_P, rtol=1e-2)
    assert st.walls is None and st.gravity is None
