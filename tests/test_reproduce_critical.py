"""The reproductions critical-ADL ([Roux-review] Figs. 9-10) and triaxial-frictionless
([Roux-lectures-1], frictionless triaxial tests): their measures against values computed
here on constructed tables, the verdicts, and each chain at the tiny size (real protocol
runs; numbers not asserted at that size) with the second invocation recomputing nothing."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest
from helpers import repo_env

from protocols import common
from protocols.reproductions import critical, frictionless
from protocols.triaxial import columns_for

critical_plan = critical.plan


def _table(path, columns, values: dict) -> None:
    n = len(next(iter(values.values())))
    rows = [[values.get(c, np.zeros(n))[k] for c in columns] for k in range(n)]
    common.write_csv(path, columns, rows, overwrite=True)


def test_plateau_is_the_mean_over_the_large_strains(tmp_path):
    eps = np.linspace(0, 0.3, 301)
    q = 1.0 + 0.4 * np.exp(-eps / 0.05) + 0.01 * np.sin(eps * 400)
    phi = 0.60 - 0.02 * np.exp(-eps / 0.05)
    c2 = 0.07 * (1 - np.exp(-eps / 0.02))
    cols = columns_for(False, True)
    _table(
        tmp_path / "t.csv",
        cols,
        dict(eps_axial=eps, q_over_sigma3=q, phi=phi, z_star=4.6 + 0 * eps, c2=c2),
    )
    m = critical.plateau(tmp_path / "t.csv", 0.25)
    sel = eps >= 0.25
    assert m["rows"] == sel.sum() == 51
    assert m["q"] == pytest.approx(q[sel].mean(), rel=1e-12)
    assert m["phi"] == pytest.approx(phi[sel].mean(), rel=1e-12)
    assert m["c2"] == pytest.approx(c2[sel].mean(), rel=1e-12)
    assert m["q_peak"] == pytest.approx(q.max()) and m["eps_final"] == pytest.approx(0.3)


def _run(recipe, seed, q, phi, c2=0.07, z=4.6):
    return dict(recipe=recipe, seed=seed, rate_check=False, q=q, phi=phi, c2=c2, z_star=z)


def test_critical_verdicts_on_constructed_plateaus():
    spec = {
        "reproduction": {"grains": 10, "seeds": [1, 2]},
        "critical": {"recipes": ["A", "D", "L"]},
    }
    common_state = [_run(r, s, 0.95 + 0.01 * s, 0.598) for r in "ADL" for s in (1, 2)]
    q = critical.quantities(spec, common_state)
    assert q["q_spread"]["verdict"] == "agrees" and q["q_spread"]["mean"] == pytest.approx(0)
    assert q["c2"]["verdict"] == "agrees" and q["z_star"]["verdict"] == "agrees"
    apart = [
        _run(
            r, 1, 0.95 + (0.2 if r == "A" else 0), 0.598 + (0.02 if r == "L" else 0), c2=0.03, z=5.2
        )
        for r in "ADL"
    ]
    q = critical.quantities(spec, apart)
    assert q["q_spread"]["mean"] == pytest.approx(0.2)
    assert q["q_spread"]["verdict"] == "disagrees"
    assert q["phi_spread"]["mean"] == pytest.approx(0.02)
    assert q["phi_spread"]["verdict"] == "disagrees"
    assert q["c2"]["verdict"] == "disagrees" and q["z_star"]["verdict"] == "disagrees"


def test_friction_angle_brackets_the_failed_level(tmp_path):
    """Levels of q/p = 0, 0.1, 0.2 equilibrated, 0.3 not: φ_eq from the measured stresses
    of the level 0.2, φ_fail from the target 0.3 (σzz = p + 2q/3, σxx = p - q/3)."""
    p, eta = 1e4, np.array([0.0, 0.1, 0.2, 0.3])
    szz, sxx = p * (1 + 2 * eta / 3), p * (1 - eta / 3)
    cols = columns_for(False, True)
    _table(
        tmp_path / "s.csv",
        cols,
        dict(
            sigma_zz=szz,
            sigma_xx=sxx,
            sigma_lateral=sxx,
            phi=np.array([0.64, 0.64, 0.641, 0.6]),
            eps_axial=np.array([0, 1e-3, 3e-3, 0.05]),
            eps_vol=np.array([0, 1e-5, 2e-5, 1e-3]),
            c2=np.array([0.0, 0.01, 0.02, 0.05]),
            stop=np.array([1, 1, 1, 0]),
        ),
    )
    m = frictionless.measure_test(tmp_path / "s.csv", 0.1)
    sin_eq = (szz[2] - sxx[2]) / (szz[2] + sxx[2])
    sin_fail = (szz[3] - sxx[3]) / (szz[3] + sxx[3])
    assert m["phi_eq_deg"] == pytest.approx(math.degrees(math.asin(sin_eq)), rel=1e-12)
    assert m["phi_fail_deg"] == pytest.approx(math.degrees(math.asin(sin_fail)), rel=1e-12)
    assert m["friction_angle_deg"] == pytest.approx(0.5 * (m["phi_eq_deg"] + m["phi_fail_deg"]))
    assert m["delta_phi"] == pytest.approx(0.001) and m["chi_last"] == pytest.approx(0.06)
    assert m["levels_equilibrated"] == 3 and m["failed"]


_env = repo_env


@pytest.mark.slow  # as the other reproductions' chains (docs/TESTING.md)
@pytest.mark.parametrize("name", ["critical-ADL", "triaxial-frictionless"])
def test_chain_at_tiny_size(tmp_path, name):
    cmd = [sys.executable, "-m", "protocols.reproduce", name, "--out", str(tmp_path)]
    cmd += ["--size", "tiny", "--quiet"]
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / name / f"{name}.json").read_text())
    assert res["quantities"] and res["cost"]["cpu_s_steps"] > 0
    assert all(q.get("verdict") != "not run" for q in res["quantities"].values())
    assert (tmp_path / name / f"{name}.png").stat().st_size > 1000
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    again = json.loads((tmp_path / name / f"{name}.json").read_text())
    assert again["cost"]["steps_cached"] == again["cost"]["steps"]


@pytest.mark.parametrize(
    "critical,message",
    [
        ({"recipes": ["A", "X"]}, "recipe 'X'"),
        ({"recipes": ["L"], "pressures": {"L": 2e5}}, "pressure of L"),
        ({"recipes": ["A"], "axial_strain": 0.2, "plateau_from": 0.25}, "plateau_from"),
        ({}, "[critical]"),
    ],
)
def test_critical_spec_errors_name_the_key(critical, message):
    from protocols.reproductions.steps import SpecError

    spec = {"reproduction": {"grains": 10, "seeds": [1], "sigma3": 1e5}, "critical": critical}
    with pytest.raises(SpecError, match=re.escape(message)):
        critical_plan(spec)


def test_l_below_sigma3_is_compressed_before_its_test():
    spec = {
        "reproduction": {"grains": 10, "seeds": [1], "sigma3": 1e5},
        "critical": {"recipes": ["L"], "pressures": {"L": 1e4}},
    }
    steps = critical_plan(spec)
    assert [s.module for s in steps] == [
        "protocols.assemble",
        "protocols.isotropic",
        "protocols.triaxial",
    ]
    level = steps[1].args[steps[1].args.index("--out") + 1]
    assert steps[2].args[0].startswith(level + "/") and "--fabric" in steps[2].args


def test_frictionless_plan_uses_the_slides_step_and_no_friction():
    spec = {
        "reproduction": {"grains": 10, "seeds": [1, 2]},
        "test": {"pressure": 1e4, "stress_ratio_step": 0.03, "max_stress_ratio": 0.3},
    }
    steps = frictionless.plan(spec)
    assert len(steps) == 4
    assert all("--friction" in s.args and "0" in s.args for s in steps[::2])
    assert all(s.args[s.args.index("--stress-ratio-step") + 1] == "0.03" for s in steps[1::2])
