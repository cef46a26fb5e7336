"""The [strain_probes] study section (protocols.studies.laragione, studies/laragione-004.toml):
the spec checks, and a tiny chain (assembly of the paper's material, the constant-pressure
path with creep stops, strain and static probes at each stop, the outputs) whose numbers
are recomputed here from its tables and from the model."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from pngcheck import assert_png

from probes import fluctuation as fl
from protocols.common import ProtocolError
from protocols.study import build_tasks, check_spec, load_spec, run_study

ROOT = Path(__file__).resolve().parents[1]


def _spec(**tx):
    return {
        "study": dict(
            name="tiny lara",
            recipes=["A"],
            grains=30,
            pressures=[2e5],
            seeds=[1],
            inertial_number=1e-2,
            platform="Numba",
            tolerances="fast",
        ),
        "assembly": dict(
            young=6.96e9, poisson=0.2, friction=0.5, diameter=2e-4, polydispersity=0.05
        ),
        "triaxial": dict(
            dict(
                constant_pressure=True,
                axial_strain=0.0012,
                inertial_number=1e-3,
                row_strain=1e-4,
                stops=[0.0004, 0.0008],
            ),
            **tx,
        ),
        "strain_probes": dict(alphas=[120, 150], max_steps=30000, static_directions=4, fit_max=2.0),
    }


def test_spec_checks():
    s = check_spec(_spec())
    assert s["strain_probes"]["rho"] == 1e-6 and s["strain_probes"]["alphas"] == [120.0, 150.0]
    kinds = [t.kind for t in build_tasks(s)]
    assert kinds == ["assemble", "triaxial", "strain_probes"]
    bad = _spec(constant_pressure=False)
    with pytest.raises(ProtocolError, match="constant_pressure"):
        check_spec(bad)
    bad = _spec()
    bad["strain_probes"]["rho"] = -1.0
    with pytest.raises(ProtocolError, match="rho"):
        check_spec(bad)
    # the paper's spec and the cluster's parse; the small one keeps its keys
    for name in ("laragione-004.toml", "laragione-004-full.toml"):
        full = load_spec(ROOT / "studies" / name)
        assert full["triaxial"]["constant_pressure"] and full["assembly"]["friction"] == 0.5
        assert full["strain_probes"]["alphas"] == [float(a) for a in range(110, 161, 5)]


@pytest.mark.slow  # measured 20 s CPU (45 s wall at load 10): assembly, path, probes, Dask
def test_tiny_chain(tmp_path):
    spec = check_spec(_spec())
    summ = run_study(spec, tmp_path, workers=1, progress=False)
    assert not summ["failed"] and not summ["skipped"], summ["errors"]
    js = json.loads((tmp_path / "laragione.json").read_text())
    (run,) = js["realisations"]
    assert js["paper"]["dem_vanishing"] == 0.55
    task = [t for t in build_tasks(spec) if t.kind == "strain_probes"][0]
    m = json.loads((tmp_path / "tasks" / task.key / "result.json").read_text())["measures"]
    tx = [t for t in build_tasks(spec) if t.kind == "triaxial"][0]
    from protocols import common

    cols, data = common.read_csv(tmp_path / "tasks" / tx.key / "table.csv")
    t = {c: data[:, k] for k, c in enumerate(cols)}
    # γ/Θ0 along the path and the coordination fit, recomputed from the table
    g = t["gamma"] / m["theta0"]
    np.testing.assert_allclose(m["path"]["gamma_over_theta0"], g, rtol=1e-12)
    sel = (g >= 0) & (g <= 2.0)
    np.testing.assert_allclose(m["k_fit"], np.polyfit(g[sel], t["k"][sel], 2), rtol=1e-9)
    assert run["k_fit"] == m["k_fit"]
    van = fl.first_vanishing(tuple(m["k_fit"]), m["k_fit"][2], 3.0)
    assert run["model_vanishing"] == van["gamma_over_theta0"]
    stops = m["stops"]
    assert len(stops) == 2 and all(s["converged"] for s in stops)
    for s in stops:
        assert s["min_w2"] == min(s["w2"]) and len(s["w2"]) == 2
        assert -1 <= s["min_w2"] <= 1 and -1 <= s["static_min_w2"] <= 1
    # the DEM crossing from the stops' smallest W2
    cr = fl.first_crossing([s["gamma_over_theta0"] for s in stops], [s["min_w2"] for s in stops])
    assert run["dem_found"] == cr["found"] and run["dem_vanishing"] == cr["g"]
    with open(tmp_path / "strain_probes.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 and float(rows[1]["min_w2"]) == pytest.approx(stops[1]["min_w2"])
    for name in ("coordination", "w2_path", "w2_diagrams", "asymmetry"):
        assert_png(tmp_path / "figures" / f"lara_{name}.png")
