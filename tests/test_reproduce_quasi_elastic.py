"""The quasi-elastic reproduction (protocols.reproductions.quasi_elastic): its plan, the
crossing of the 5 % criterion on rows computed here, the whole chain at the tiny size."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from protocols import reproduce
from protocols.reproductions import quasi_elastic as rq
from protocols.reproductions.steps import SpecError

REPO = Path(__file__).resolve().parent.parent


def _spec(size="small"):
    return reproduce.load_spec(reproduce.spec_path("quasi-elastic", size), "quasi-elastic")


def test_plan_assembles_compresses_and_probes_at_constant_sigma3():
    spec = _spec()
    steps = rq.plan(spec)
    r = spec["reproduction"]
    assert rq.pressures(spec) == pytest.approx([1e4, 1e5, 1e6])
    assert len(steps) == len(r["seeds"]) * (2 + 3)
    probes = [s for s in steps if s.module == "probes.quasi_elastic"]
    assert len(probes) == 3 * len(r["seeds"])
    for s in probes:
        a = s.args
        assert a[a.index("--lateral") + 1] == "stress" and "--out" in a
        assert float(a[a.index("--inertial-number") + 1]) <= 1e-4
    iso = [s for s in steps if s.module == "protocols.isotropic"]
    assert all("--no-unload" in s.args for s in iso)
    bad = json.loads(json.dumps(spec))
    bad["probe"]["amplitudes"] = []
    with pytest.raises(SpecError, match="amplitudes"):
        rq.plan(bad)
    bad = json.loads(json.dumps(spec))
    bad["reproduction"]["max_pressure"] = 1e3
    with pytest.raises(SpecError, match="max-pressure"):
        rq.plan(bad)


def _rows(devs, amps=(1e-6, 1e-5, 1e-4)):
    return [dict(amplitude=a, deviation=d, relative_deviator=1e3 * a) for a, d in zip(amps, devs)]


def test_crossing_is_interpolated_in_log_strain():
    c = rq.crossing(_rows([0.01, 0.03, 0.07]), 0.05)
    assert c["grid_limit"] == 1e-5
    assert c["strain"] == pytest.approx(10**-4.5)  # halfway between 0.03 and 0.07
    assert c["value"] == pytest.approx(1e3 * 10**-4.5)
    first = rq.crossing(_rows([0.06, 0.01, 0.01]), 0.05)
    assert math.isnan(first["strain"]) and first["below_tested"]
    none = rq.crossing(_rows([0.01, 0.02, 0.03]), 0.05)
    assert math.isnan(none["strain"]) and none["grid_limit"] == 1e-4


@pytest.mark.slow
def test_chain_at_tiny_size(tmp_path):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("OPENMM_GRAN_THREADS", "1")
    env.setdefault("NUMBA_NUM_THREADS", "1")
    cmd = [sys.executable, "-m", "protocols.reproduce", "quasi-elastic", "--out", str(tmp_path)]
    cmd += ["--size", "tiny", "--quiet", "--markdown"]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "quasi-elastic"
    res = json.loads((out / "quasi-elastic.json").read_text())
    q = res["quantities"]
    for key in (
        "A_loading_range_10kPa",
        "A_unloading_range_1000kPa",
        "A_deviator_at_limit_100kPa",
        "A_exponent_loading",
        "A_lateral_stress_error",
    ):
        assert {"mean", "std", "n", "values", "verdict", "published"} <= set(q[key]), key
    assert res["cost"]["cpu_s_steps"] > 0 and len(res["samples"]) == 6
    assert (out / "quasi-elastic.png").stat().st_size > 1000
    assert (out / "quasi-elastic.csv").exists()
    assert r.stdout.count("\n| ") + r.stdout.startswith("| ") == len(q)
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    again = json.loads((out / "quasi-elastic.json").read_text())
    assert again["cost"]["steps_cached"] == again["cost"]["steps"] == 5
    assert again["quantities"].keys() == q.keys()
