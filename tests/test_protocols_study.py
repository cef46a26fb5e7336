"""protocols.study (docs/FORMATS.md section 3) on a Dask cluster started outside the
command, as a user of a SLURM or cloud cluster would (--scheduler).

The contract case (recipes A and D, 64 grains, two seeds, triaxial to 1 %, moduli; plus
static stress probes) at I = 1e-2 with the fast equilibrium criteria, so the numbers are
rough (about 50 s for the whole file on 2 cores);
the checks are those that hold whatever the sample size: the cache, the failures, the
thread policy, the file contents recomputed independently from the states and tables,
the bounds B_Reuss <= B <= B_Voigt, G <= G_Voigt, and A denser and better coordinated
than D ([Roux-review] 3.1).
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
import time

import numpy as np
import pytest
from pngcheck import assert_png

from openmm_gran.files.state_file import load_state
from protocols.study import build_tasks, check_spec

SPEC = """
[study]
name = "contract"
recipes = ["A", "D"]
grains = 64
pressures = [{pressures}]
seeds = [1, 2]
inertial_number = 1e-2
platform = "Numba"
tolerances = "fast"

[triaxial]
axial_strain = {strain}
inertial_number = 1e-2

[moduli]

[probes]
directions = 8
"""


@pytest.fixture(scope="module")
def cluster():
    from distributed import LocalCluster

    from openmm_gran.parallel import worker_env

    c = LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, env=worker_env(1)
    )
    yield c
    c.close()


def _run(tmp, address, pressures="1e4", strain="0.01"):
    spec = tmp / "spec.toml"
    spec.write_text(SPEC.format(pressures=pressures, strain=strain))
    t0 = time.perf_counter()
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "protocols.study",
            str(spec),
            "--out",
            str(tmp / "study"),
            "--scheduler",
            address,
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    wall = time.perf_counter() - t0
    last = (
        json.loads((tmp / "study" / "last_run.json").read_text())
        if (tmp / "study" / "last_run.json").exists()
        else None
    )
    return r, wall, last


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def study(cluster, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("study")
    first = _run(tmp, cluster.scheduler_address)
    assert first[0].returncode == 0, first[0].stderr[-3000:]
    second = _run(tmp, cluster.scheduler_address)
    return tmp, first, second


def test_contract_case_writes_four_rows_states_and_figures(study):
    tmp, (r, wall, last), _ = study
    out = tmp / "study"
    rows = _rows(out / "results.csv")
    assert [(x["recipe"], int(x["seed"])) for x in rows] == [("A", 1), ("A", 2), ("D", 1), ("D", 2)]
    assert len(last["computed"]) == 16 and not last["failed"] and not last["cached"]
    for x in rows:
        for k in (
            "pressure",
            "phi",
            "z_star",
            "x0",
            "bulk_modulus",
            "shear_modulus",
            "peak_q_over_sigma3",
            "eps_axial_at_peak",
            "kappa",
            "c2",
        ):
            assert math.isfinite(float(x[k])), (x["recipe"], x["seed"], k)
        assert x["failed_tasks"] == ""
        base = out / "states" / f"{x['recipe']}-P10000-seed{x['seed']}"
        s = load_state(f"{base}.h5")
        # Φ recomputed from the state's radii and cell
        phi = np.sum(4 / 3 * np.pi * s.radius**3) / abs(np.linalg.det(s.cell))
        assert float(x["phi"]) == pytest.approx(phi, rel=1e-9)
        assert s.contact_model.friction == pytest.approx(0.3)
        assert float(x["measured_pressure"]) == pytest.approx(1e4, rel=2e-2)
        # the peak recomputed from the triaxial table
        with open(f"{base}-triaxial.csv") as f:
            t = list(csv.DictReader(f))
        q = np.array([float(v["q_over_sigma3"]) for v in t])
        ea = np.array([float(v["eps_axial"]) for v in t])
        assert float(x["peak_q_over_sigma3"]) == pytest.approx(q.max(), rel=1e-9)
        assert float(x["eps_axial_at_peak"]) == pytest.approx(ea[q.argmax()], rel=1e-9)
        assert ea[-1] == pytest.approx(0.01, abs=2e-4)
        # variational bounds of probes.estimates (theorems for the same network)
        B, G = float(x["bulk_modulus"]), float(x["shear_modulus"])
        assert float(x["B_reuss"]) <= B * (1 + 1e-9) <= float(x["B_voigt"]) * (1 + 1e-9)
        assert G <= float(x["G_voigt_spin"]) * (1 + 1e-9)
    mean = {
        rc: np.mean(
            [[float(x["phi"]), float(x["z_star"])] for x in rows if x["recipe"] == rc], axis=0
        )
        for rc in "AD"
    }
    assert mean["A"][0] > mean["D"][0] and mean["A"][1] > mean["D"][1] + 0.5
    for name in ("states", "triaxial", "moduli", "stress_probes"):
        assert_png(out / "figures" / f"{name}.png")
    assert len(_rows(out / "stress_probes.csv")) == 4 * 8


def test_threads_one_per_task_in_the_worker_processes(study):
    tmp, (r, wall, last), _ = study
    pids = set()
    for f in (tmp / "study" / "tasks").glob("*/result.json"):
        th = json.loads(f.read_text())["threads"]
        assert th["numba"] == 1 and th["engine"] == 1 and th["blas"] <= 1, th
        assert th["dask_worker_threads"] == 1, th
        pids.add(th["pid"])
    assert 1 <= len(pids) <= 2  # the 2 worker processes of the cluster, nothing else


def test_second_invocation_recomputes_nothing(study):
    tmp, (r1, wall1, last1), (r2, wall2, last2) = study
    assert r2.returncode == 0, r2.stderr[-2000:]
    assert last2["computed"] == [] and len(last2["cached"]) == 16
    assert wall2 < 0.5 * wall1, (wall1, wall2)
    assert "0 to run" in r2.stderr


def test_changing_one_parameter_recomputes_only_its_dependants(study, cluster):
    tmp = study[0]
    r, wall, last = _run(tmp, cluster.scheduler_address, strain="0.005")
    assert r.returncode == 0, r.stderr[-2000:]
    assert sorted(last["computed"]) == sorted(
        f"triaxial[{rc} P=10000 seed={s}]" for rc in "AD" for s in (1, 2)
    )
    assert len(last["cached"]) == 12
    for x in _rows(tmp / "study" / "results.csv"):
        base = tmp / "study" / "states" / f"{x['recipe']}-P10000-seed{x['seed']}"
        with open(f"{base}-triaxial.csv") as f:
            t = list(csv.DictReader(f))
        assert float(t[-1]["eps_axial"]) == pytest.approx(0.005, abs=2e-4)


def test_a_failing_task_is_reported_by_name_and_the_others_are_kept(study, cluster):
    tmp = study[0]
    before = {(x["recipe"], x["seed"]): x for x in _rows(tmp / "study" / "results.csv")}
    r, wall, last = _run(tmp, cluster.scheduler_address, pressures="1e4, -1e3", strain="0.005")
    assert r.returncode == 4, r.stderr[-2000:]
    bad = sorted(f"assemble[{rc} P=-1000 seed={s}]" for rc in "AD" for s in (1, 2))
    assert last["failed"] == bad and last["computed"] == []
    assert len(last["skipped"]) == 12  # their triaxial, moduli and probe tasks
    for n in bad:
        assert f"FAILED {n}" in r.stderr and "pressure" in last["errors"][n]
    fails = _rows(tmp / "study" / "failures.csv")
    assert sorted(f["task"] for f in fails if f["status"] == "failed") == bad
    rows = _rows(tmp / "study" / "results.csv")
    assert len(rows) == 8
    for x in rows:
        if float(x["pressure"]) > 0:  # kept, unchanged
            assert x == before[(x["recipe"], x["seed"])]
        else:
            assert math.isnan(float(x["phi"])) and x["recipe"] in x["failed_tasks"]


def test_spec_errors_name_the_section_and_key():
    from protocols.common import ProtocolError

    base = {"study": {"recipes": ["A"], "grains": 8, "pressures": [1e4], "seeds": [1]}}
    with pytest.raises(ProtocolError, match=r"unknown key 'axial_strian' in \[triaxial\]"):
        check_spec(dict(base, triaxial={"axial_strian": 0.01}))
    with pytest.raises(ProtocolError, match=r"\[study\] needs 'seeds'"):
        check_spec({"study": {"recipes": ["A"], "grains": 8, "pressures": [1e4]}})
    with pytest.raises(ProtocolError, match=r"\[study\] grains: expected int"):
        check_spec({"study": dict(base["study"], grains="many")})
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "protocols.study",
            "/nonexistent/s.toml",
            "--out",
            "/nonexistent/out",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "no such spec file" in r.stderr


def test_keys_change_only_downstream_of_a_changed_parameter():
    base = {
        "study": {"recipes": ["A", "D"], "grains": 8, "pressures": [1e4], "seeds": [1, 2]},
        "triaxial": {"axial_strain": 0.01},
        "isotropic": {"max_pressure": 1e5},
        "moduli": {},
    }
    k0 = {t.name: t.key for t in build_tasks(check_spec(json.loads(json.dumps(base))))}
    iso = json.loads(json.dumps(base))
    iso["isotropic"]["inertial_number"] = 2e-3
    k1 = {t.name: t.key for t in build_tasks(check_spec(iso))}
    changed = {n for n in k0 if k0[n] != k1[n]}
    assert changed and all(n.startswith("isotropic[") or " isotropic level " in n for n in changed)
    # every isotropic cycle and every moduli task of its levels, nothing else
    assert len(changed) == 4 * (1 + 4)  # 1e4 -> 3.16e4 -> 1e5 -> 3.16e4 -> 1e4
    # 1e4 and 10000 are the same parameter
    same = json.loads(json.dumps(base))
    same["study"]["pressures"] = [10000]
    assert {t.name: t.key for t in build_tasks(check_spec(same))} == k0
