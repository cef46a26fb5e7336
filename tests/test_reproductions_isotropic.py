"""The reproduction ``isotropic-ABCD`` (protocols.reproductions.isotropic, docs/REPRODUCTIONS.md
section 2): the measures against values computed here, the quantities of constructed
cycles, the plan of the specs; slow: the whole chain at the tiny size."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from protocols import reproduce
from protocols.reproductions import isotropic as ri

REPO = Path(__file__).resolve().parent.parent
DATA = REPO / "data"


def _row(recipe, seed, order, branch, p, phi, z_star, B=None, G=None, **kw):
    B = 1e8 * (p / 1e4) ** (1 / 3) if B is None else B
    G = 0.6 * B if G is None else G
    row = dict(
        family="cycle",
        recipe=recipe,
        seed=seed,
        order=order,
        branch=branch,
        pressure=p,
        phi=phi,
        z=z_star,
        z_star=z_star,
        B=B,
        G=G,
        BV=1.1 * B,
        BR=0.9 * B,
        Z13=0.94,
        Z2=1.5,
        Zt53=1.2,
        Et=7.7e10,
    )
    row.update(kw)
    return row


def _cycle(recipe, seed, phi0, z0, dphi, dz, end_phi=0.0):
    """A cycle 1e4 -> 1e7 -> 1e4: Φ rises by dphi at the top, ends end_phi above; z* ends dz."""
    ps = [1e4, 1e5, 1e6, 1e7]
    rows = [_row(recipe, seed, 0, "start", 1e4, phi0, z0)]
    for k, p in enumerate(ps[1:], 1):
        rows.append(_row(recipe, seed, k, "up", p, phi0 + dphi * k / 3, z0 + 0.1 * k))
    for k, p in enumerate(reversed(ps[:-1]), 4):
        last = p == 1e4
        rows.append(
            _row(
                recipe,
                seed,
                k,
                "down",
                p,
                phi0 + (end_phi if last else dphi * (6 - k) / 3),
                z0 + (dz if last else 0.1 * (6 - k)),
            )
        )
    return rows


def test_cycle_quantities_of_constructed_paths():
    rows = []
    for s in (1, 2):
        rows += _cycle("A", s, 0.636, 6.1, 0.03, -0.5, end_phi=0.001)
        rows += _cycle("C", s, 0.633, 4.7, 0.03, 0.05, end_phi=0.002)
    q = ri.cycle_quantities(rows, 1e8)
    assert q["phi_rise_A"]["mean"] == pytest.approx(0.03)
    assert q["phi_rise_A"]["verdict"] == "agrees"
    assert q["phi_irrev_C"]["mean"] == pytest.approx(0.002)
    assert q["zstar_change_A"]["mean"] == pytest.approx(-0.5)
    assert q["zstar_change_A"]["verdict"] == "agrees"  # falls: high coordination
    assert q["phi_gap_AC"]["mean"] == pytest.approx(0.636 + 0.001 - 0.633 - 0.002)
    assert q["zstar_gap_AC"]["mean"] == pytest.approx(6.1 - 0.5 - 4.7 - 0.05)
    assert q["slope_B_A"]["mean"] == pytest.approx(1 / 3, rel=1e-9)  # B ∝ P^(1/3) built in
    assert q["voigt_B"]["mean"] == pytest.approx(0.1)
    assert q["reuss_B"]["mean"] == pytest.approx(0.9)
    # a cycle that stops at 10 MPa is not compared with the published rise to 100 MPa
    assert "not comparable" in ri.cycle_quantities(rows, 1e7)["phi_rise_A"]["verdict"]
    # every state counts for Voigt and Reuss: one Reuss estimate above B disagrees
    one = [dict(x, BR=1.05 * x["B"]) if k == 3 else x for k, x in enumerate(rows)]
    assert ri.cycle_quantities(one, 1e8)["reuss_B"]["verdict"] == "disagrees"
    # z* rising on A's cycle disagrees
    up = [dict(x, z_star=x["z_star"] + (1.0 if x["order"] == 6 else 0)) for x in rows]
    assert ri.cycle_quantities(up, 1e8)["zstar_change_A"]["verdict"] == "disagrees"


def test_shear_over_bulk_growing_with_z_is_a_positive_correlation():
    rows = [
        _row("A", 1, k, "up", 1e4 * 10**k, 0.63, z, G=0.1 * z * 1e8)
        for k, z in enumerate([4.5, 5.0, 5.5, 6.0])
    ]
    for x in rows:
        x["B"] = 1e8
    q = ri.cycle_quantities(rows, 1e8)
    assert q["gr_vs_z"]["mean"] == pytest.approx(1.0)
    for x in rows:
        x["G"] = 1e8 * (7 - x["z_star"])
    assert ri.cycle_quantities(rows, 1e8)["gr_vs_z"]["mean"] == pytest.approx(-1.0)


def test_measures_of_a_state_against_its_contact_forces():
    row = ri.measure_state(DATA / "dense_500.h5", forces=True)
    f = np.asarray(row["f"])
    assert f.mean() == pytest.approx(1.0)
    # the moments of the summary are those of the backbone forces the probes use
    assert row["Z2"] == pytest.approx(np.mean(f**2), rel=1e-9)
    assert row["Z13"] == pytest.approx(np.mean(f ** (1 / 3)), rel=1e-9)
    # Reuss below B (Eq. 32 is a lower bound for the isotropic cycle's states), B and G > 0
    assert 0 < row["BR"] < row["B"] and row["G"] > 0
    # B of an isotropic packing: dP = B dε_v; Hertz: B ≈ 3P/(2 ε_contact) scale, P^(1/3) law
    red = row["B"] / (row["Et"] ** (2 / 3) * row["pressure"] ** (1 / 3))
    assert 0.2 < red < 2


def test_pf_narrowing_is_the_variance_ratio():
    rows = [
        dict(_row("A0", 1, 0, "start", 1e4, 0.64, 6.2, Z2=1.6), family="frictionless"),
        dict(_row("A0", 1, 1, "up", 1e7, 0.65, 6.8, Z2=1.3), family="frictionless"),
    ]
    q = ri.pf_quantities(rows)["pf_narrowing"]
    assert q["mean"] == pytest.approx(0.3 / 0.6) and q["verdict"] == "agrees"


def test_d_variants_are_measured_against_the_baseline_seed_by_seed():
    d = [
        dict(variant="baseline", options="", seed=s, phi=p, z=4.3, z_star=4.6, x0=0.1)
        for s, p in ((7, 0.578), (8, 0.588))
    ]
    d += [
        dict(variant="damping", options="--damping 0.98", seed=s, phi=p, z=4.3, z_star=4.6, x0=0.1)
        for s, p in ((7, 0.581), (8, 0.586))
    ]
    q = ri.d_quantities(d)
    assert q["D_phi"]["mean"] == pytest.approx(0.583) and q["D_phi"]["verdict"] == "disagrees"
    assert q["D_dphi_damping"]["values"] == pytest.approx([0.003, -0.002])


@pytest.mark.parametrize("size", ["tiny", "small", "full"])
def test_specs_plan(size):
    spec = reproduce.load_spec(reproduce.spec_path(ri.NAME, size), ri.NAME)
    steps = ri.plan(spec)
    names = [s.name for s in steps]
    assert len(names) == len(set(names))
    for s in steps:
        assert "/work" not in s.display() and "/tmp" not in s.display()
    d = spec["d_causes"]
    for v, _ in ri.d_variants(spec):
        seeds = (d.get("variant_seeds") or {}).get(v, d["seeds"])
        assert sum(n.startswith(f"assemble-D-{v}-") for n in names) == len(seeds)


def test_a_variant_that_is_not_a_list_of_options_is_refused(tmp_path, capsys):
    text = (
        reproduce.spec_path(ri.NAME, "tiny")
        .read_text()
        .replace('variants = { damping = ["--damping", "0.98"] }', "variants = { damping = 0.98 }")
    )
    p = tmp_path / "bad.toml"
    p.write_text(text)
    rc = reproduce.main([ri.NAME, "--out", str(tmp_path / "o"), "--spec", str(p), "--list"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "variants.damping" in err[0]


@pytest.mark.slow
def test_chain_at_tiny_size(tmp_path):
    env = dict(
        os.environ,
        PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
        OPENMM_GRAN_THREADS="1",
        NUMBA_NUM_THREADS="1",
    )
    cmd = [
        sys.executable,
        "-m",
        "protocols.reproduce",
        ri.NAME,
        "--out",
        str(tmp_path),
        "--size",
        "tiny",
        "--quiet",
    ]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    import json

    res = json.loads((tmp_path / ri.NAME / f"{ri.NAME}.json").read_text())
    assert {"phi_irrev_A", "B_phi", "pf_narrowing", "D_phi", "D_dphi_damping"} <= set(
        res["quantities"]
    )
    assert (tmp_path / ri.NAME / f"{ri.NAME}.png").stat().st_size < 150_000
    assert all(math.isfinite(x["B"]) for x in res["states"])


def test_analysis_on_copied_states(tmp_path):
    """The analysis and the figure on a directory laid out as the steps leave it (the
    states are copies of one packing: the chain, not the numbers)."""
    import shutil

    spec = reproduce.load_spec(reproduce.spec_path(ri.NAME, "tiny"), ri.NAME)
    spec["cycle"]["recipes"] = ["A"]
    n = spec["reproduction"]["grains"]
    src = DATA / "dense_500.h5"
    (tmp_path / "states").mkdir()
    for label, levels in (
        ("A", ["level-00-up-1e+06Pa.h5", "level-01-down-1e+05Pa.h5"]),
        ("A0", ["level-00-up-1e+06Pa.h5"]),
    ):
        tag = ri._tag(label, 1e5, 1, n)
        shutil.copy(src, tmp_path / "states" / f"{tag}.h5")
        d = tmp_path / ri.NAME / "levels" / tag
        d.mkdir(parents=True)
        for lv in levels:
            shutil.copy(src, d / lv)
    dd = tmp_path / ri.NAME / "d_causes"
    dd.mkdir()
    for v in ("baseline", "damping"):
        shutil.copy(src, dd / f"D-{v}-P100000-s1-N{n}.h5")
    out = tmp_path / "out"
    out.mkdir()
    res = ri.analyse(spec, tmp_path, out)
    q = res["quantities"]
    assert [x["branch"] for x in res["states"] if x["recipe"] == "A"] == ["start", "up", "down"]
    assert q["phi_irrev_A"]["mean"] == 0 and q["zstar_change_A"]["verdict"] == "disagrees"
    assert q["D_dphi_damping"]["values"] == [0.0]
    assert q["D_phi"]["mean"] == pytest.approx(res["d_causes"][0]["phi"])
    assert (out / f"{ri.NAME}.png").stat().st_size < 150_000
    rows = reproduce.markdown_rows(res, ri.LABELS).splitlines()
    assert len(rows) == len(q) and all(r.startswith("| ") for r in rows)
