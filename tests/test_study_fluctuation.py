"""The [LaRagione2024] comparison as a study ([fluctuation], studies/laragione-004-small.toml):
Θ0 of Eq. 42 against a lattice where the average-strain contact deflection is known, the
reduced strains, the coordination fit, the first crossing, and a tiny study whose outputs
are recomputed here from its states and tables and from ``python -m probes.fluctuation``."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pngcheck import assert_png

from openmm_gran.files.state_file import load_state
from probes import fluctuation as fl
from probes import lattices
from protocols.common import ProtocolError
from protocols.study import build_tasks, check_spec, run_study

ROOT = Path(__file__).resolve().parents[1]


def test_theta0_of_eq42_is_three_overlaps_over_d_on_a_cubic_lattice():
    """Simple cubic lattice, every contact along an axis with overlap h: p = F/a^2 with the
    Hertz force F = (2/3) G D^1/2 h^3/2 / (1 - nu) (written here from E*, R*) and a = D - h,
    n = 1/a^3, k0 = 6. Eq. 42 (with D^3) then gives Theta0 = 3h/D (1 + O(h/D)): the
    average-strain deflection D Theta0/3 is the overlap."""
    from protocols.studies.tasks import fluctuation_reference

    R, h = 0.5e-3, 2e-7
    st = lattices.simple_cubic(4, radius=R, overlap=h)
    E = float(st.materials.young_modulus[0])
    nu = float(st.materials.poisson_ratio[0])
    D, a = 2 * R, 2 * R - h
    Es, Rs = E / (2 * (1 - nu**2)), R / 2
    F = 4 / 3 * Es * np.sqrt(Rs) * h**1.5
    p = F / a**2
    th = fl.theta0_from_pressure(p, 1 / a**3, E / (2 * (1 + nu)), nu, D, 6.0)
    assert th == pytest.approx(3 * h / D, rel=3 * h / D)
    ref = fluctuation_reference(st)  # from the state: measured p, n, k0, D, G
    assert ref["k0"] == pytest.approx(6.0)
    assert ref["pressure"] == pytest.approx(p, rel=1e-9)
    assert ref["theta0"] == pytest.approx(th, rel=1e-9)
    assert ref["theta0_overlap"] == pytest.approx(3 * h / D, rel=1e-12)
    with pytest.raises(ValueError, match="k0"):
        fl.theta0_from_pressure(p, 1.0, 1.0, 0.3, 1.0, 0.0)


def test_reduced_strains_follow_the_paper_definitions():
    """E33 = -eps_a, E11 = -eps_l: gamma = -(E33 - E11)/2, Theta = -(E33 + 2 E11)."""
    r = fl.reduced_path([0.01, 0.002], [-0.004, -0.0005], 1e-3)
    np.testing.assert_allclose(r["gamma_over_theta0"], [7.0, 1.25])
    np.testing.assert_allclose(r["theta_over_theta0"], [2.0, 1.0])


def test_coordination_fit_recovers_a_known_quadratic_within_its_range():
    rng = np.random.default_rng(1)
    g = np.linspace(0, 5, 400)
    k = 0.5 * g**2 - 1.6 * g + 6 + rng.normal(0, 0.02, g.size)
    k[g > 3] += 5.0  # outside fit_max: must not matter
    (A, B, C), rms = fl.fit_coordination(g, k, 3.0)
    assert (A, B, C) == pytest.approx((0.5, -1.6, 6.0), abs=0.02)
    assert rms == pytest.approx(0.02, rel=0.2)
    with pytest.raises(ValueError, match="3 or more"):
        fl.fit_coordination([0.1, 0.2], [6, 6], 3.0)


def test_first_crossing_interpolates_between_the_bracketing_samples():
    c = fl.first_crossing([0.2, 0.4, 0.6, 0.8], [0.5, 0.3, -0.1, -0.3])
    assert c["found"] and c["index"] == 2 and c["bracket"] == [0.4, 0.6]
    assert c["g"] == pytest.approx(0.4 + 0.2 * 0.3 / 0.4)
    assert not fl.first_crossing([0.1, 0.2], [0.3, 0.1])["found"]
    assert fl.first_crossing([0.1, 0.2], [-0.3, 0.1])["g"] == 0.1


def test_cosine_normalised_w2_vanishes_where_the_papers_normalisation_does():
    """The normalisations differ by a positive factor: same sign in every forward
    direction, and the smallest one crosses zero at first_vanishing's gamma/Theta0."""
    for g in (0.3, 0.9, 1.4):
        eta = np.array(fl.state_at(g)["eta"])
        al, c = fl.forward_cosines(eta)
        assert np.all(np.abs(c) <= 1 + 1e-12)
        assert np.array_equal(np.sign(c), np.sign(fl.w2(eta, al)))
    g0 = fl.first_vanishing()["gamma_over_theta0"]
    path = fl.model_path((0.5, -1.6, 6.0), 6.0, [g0 - 0.01, g0 + 0.01])
    assert path[0]["min_normalized_w2"] > 0 > path[1]["min_normalized_w2"]


def test_spec_needs_triaxial_stops_and_checks_them():
    base = {"study": {"recipes": ["A"], "grains": 20, "pressures": [1e5], "seeds": [1]}}
    with pytest.raises(ProtocolError, match="needs \\[triaxial\\] with stops"):
        check_spec(dict(base, fluctuation={}))
    with pytest.raises(ProtocolError, match="stops must increase"):
        check_spec(
            dict(base, triaxial={"axial_strain": 0.01, "stops": [0.002, 0.001]}, fluctuation={})
        )
    with pytest.raises(ProtocolError, match="more than row_strain"):
        check_spec(
            dict(base, triaxial={"axial_strain": 0.01, "stops": [0.001, 0.00105]}, fluctuation={})
        )
    with pytest.raises(ProtocolError, match="lie in"):
        check_spec(dict(base, triaxial={"axial_strain": 0.01, "stops": [0.02]}, fluctuation={}))
    # a triaxial test without stops keeps the task key it had before stops existed
    a = build_tasks(check_spec(dict(base, triaxial={"axial_strain": 0.01})))
    b = build_tasks(check_spec(dict(base, triaxial={"axial_strain": 0.01, "stops": []})))
    assert [t.key for t in a] == [t.key for t in b]
    s = check_spec(
        dict(base, triaxial={"axial_strain": 0.01, "stops": [0.001, 0.002]}, fluctuation={})
    )
    kinds = [t.kind for t in build_tasks(s)]
    assert kinds == ["assemble", "triaxial", "fluctuation"]


def test_ready_made_spec_is_valid():
    from protocols.study import load_spec

    s = load_spec(ROOT / "studies" / "laragione-004-small.toml")
    assert s["study"]["recipes"] == ["A"] and len(s["triaxial"]["stops"]) >= 5
    assert "fluctuation" in s


TINY = """
[study]
name = "tiny 004"
recipes = ["A"]
grains = 40
pressures = [1e5]
seeds = [3]
inertial_number = 1e-2
platform = "Numba"
tolerances = "fast"

[triaxial]
axial_strain = 0.0024
inertial_number = 1e-3
row_strain = 2e-5
stops = [0.0001, 0.0002, 0.0003]

[fluctuation]
directions = 12
"""


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tiny004")
    (tmp / "spec.toml").write_text(TINY)
    from protocols.study import load_spec

    t0 = time.perf_counter()
    summary = run_study(
        load_spec(tmp / "spec.toml"), tmp / "out", workers=1, progress=False, log=lambda s: None
    )
    return tmp / "out", summary, time.perf_counter() - t0


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_tiny_study_measured_and_model_vanishing_side_by_side(tiny):
    from probes.network import contact_network
    from probes.stress_probes import probe_campaign

    out, summary, wall = tiny
    assert not summary["failed"] and not summary["skipped"], summary["errors"]
    row = _rows(out / "results.csv")[0]
    fluct = next(
        json.loads(p.read_text())
        for p in (out / "tasks").glob("*/result.json")
        if json.loads(p.read_text())["kind"] == "fluctuation"
    )["measures"]
    # Θ0 recomputed from the assembled state (Eq. 42 with the measured p, n, z, D, G)
    st = load_state(out / "states" / "A-P100000-seed3.h5")
    net = contact_network(st)
    E, nu = st.materials.young_modulus[0], st.materials.poisson_ratio[0]
    V = abs(np.linalg.det(st.cell))
    p = np.trace(net.stress()) / 3
    k0 = 2 * net.nc / st.n
    D = 2 * st.radius.mean()
    th0 = (27 * np.sqrt(3) * (1 - nu) * p / (st.n / V * E / (2 * (1 + nu)) * D**3 * k0)) ** (2 / 3)
    assert float(row["theta0"]) == pytest.approx(th0, rel=1e-9)
    assert float(row["k0"]) == pytest.approx(k0, rel=1e-12)
    # γ/Θ0 of each stop recomputed from the triaxial table's stop rows
    tab = _rows(out / "states" / "A-P100000-seed3-triaxial.csv")
    stops = [r for r in tab if float(r["stop"]) == 1]
    sow = _rows(out / "second_order_work.csv")
    states = sorted((out / "states").glob("A-P100000-seed3-triaxial-stop-*.h5"))
    assert len(sow) == len(stops) == len(states) >= 2
    for s, r in zip(sow, stops):
        g = (float(r["eps_axial"]) - 0.5 * (float(r["eps_x"]) + float(r["eps_y"]))) / 2 / th0
        assert float(s["gamma_over_theta0"]) == pytest.approx(g, rel=1e-9)
    # the coordination fit recomputed from the table (z against γ/Θ0, 0 <= γ/Θ0 <= 3)
    ea = np.array([float(r["eps_axial"]) for r in tab])
    el = np.array([0.5 * (float(r["eps_x"]) + float(r["eps_y"])) for r in tab])
    z = np.array([float(r["z"]) for r in tab])
    g = (ea - el) / 2 / th0
    sel = (g >= 0) & (g <= 3.0)
    fit = np.polyfit(g[sel], z[sel], 2)
    got = [float(row[k]) for k in ("k_fit_a", "k_fit_b", "k_fit_c")]
    np.testing.assert_allclose(got, fit, rtol=1e-9, atol=1e-9)
    # the measured W2 of the last stop recomputed by probing its state here
    c = probe_campaign(
        contact_network(load_state(states[-1])),
        12,
        1e-3 * np.trace(contact_network(load_state(states[-1])).stress()) / 3,
    )
    w = min(x["normalized_second_order_work"] for x in c["probes"])
    assert float(sow[-1]["min_normalized_w2"]) == pytest.approx(w, rel=1e-6, abs=1e-9)
    # the measured vanishing point from the table's rows, as first_crossing defines it
    gs = [float(s["gamma_over_theta0"]) for s in sow]
    ws = [float(s["min_normalized_w2"]) for s in sow]
    cross = fl.first_crossing(gs, ws)
    if cross["found"]:
        assert float(row["w2_vanishing_measured"]) == pytest.approx(cross["g"], rel=1e-12)
    else:
        assert math.isnan(float(row["w2_vanishing_measured"]))
    # the model's vanishing point is the command's, with that fit and k0 = the fit's C
    # (--k-fit=..., the form a fit whose first coefficient is negative needs)
    cmd = subprocess.run(
        [
            sys.executable,
            "-m",
            "probes.fluctuation",
            "--json",
            "--k-fit=" + ",".join(repr(x) for x in got),
            "--k0",
            repr(got[2]),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert cmd.returncode == 0, cmd.stderr
    model = json.loads(cmd.stdout)
    if model["found"]:
        assert float(row["w2_vanishing_model"]) == pytest.approx(
            model["gamma_over_theta0"], rel=1e-9
        )
        assert float(row["w2_direction_model"]) == pytest.approx(model["direction_deg"], rel=1e-9)
    else:
        assert math.isnan(float(row["w2_vanishing_model"]))
    assert fluct["model"] and all(m["k"] > 0 for m in fluct["model"])
    assert_png(out / "figures" / "second_order_work.png")
