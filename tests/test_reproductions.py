"""The reproductions (protocols.reproduce, docs/REPRODUCTIONS.md).

Fast: the measurement definitions against curves computed here (crossings, the end of
regime I, reversal slopes), the [Roux-lectures-1] g_a against the probes' normalisation
(the Hertz identity), the analysis chain on computed tables, the command's refusals.
Slow: each reproduction's whole chain at the tiny size (real protocol runs; the numbers
are not asserted at that size), and the second invocation that recomputes nothing.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import repo_env

from protocols import reproduce
from protocols.reproductions import triaxial as rt

REPO = Path(__file__).resolve().parent.parent
DATA = REPO / "data"


_env = repo_env


# ------------------------------------------------------------------ definitions
def test_first_crossing_of_a_line_is_exact():
    eps = np.linspace(0, 1e-3, 11)
    q = 2500.0 * eps  # q/σ3 = 1 at 4e-4, between rows
    assert rt.first_crossing(eps, q, 1.0) == pytest.approx(4e-4, rel=1e-12)
    assert math.isnan(rt.first_crossing(eps, q, 5.0))


def test_peak_on_the_last_row_is_not_a_peak():
    eps = np.linspace(0, 0.03, 301)
    rising = {"eps_axial": eps, "q_over_sigma3": 1.38 * (1 - np.exp(-eps / 0.002))}
    m = rt.measure_main(rising)
    assert not m["peak_reached"]
    bump = {"eps_axial": eps, "q_over_sigma3": 1.38 * np.exp(-(((eps - 0.01) / 0.005) ** 2))}
    m = rt.measure_main(bump)
    assert m["peak_reached"] and m["peak"] == pytest.approx(1.38, abs=1e-3)
    assert m["peak_strain"] == pytest.approx(0.01, abs=1e-4)


def test_regime1_extent_is_the_first_departure_beyond_5_percent():
    eps = np.arange(0, 1e-3 + 1e-9, 1e-5)
    full = 3000.0 * eps
    e1 = 3e-4  # frozen network: softer beyond e1
    frozen = np.where(eps <= e1, full, 3000.0 * e1 + 300.0 * (eps - e1))
    # departure (full - frozen)/full = 0.9 (1 - e1/eps) > 0.05 first at eps > e1/(1 - 0.05/0.9)
    expect = eps[np.flatnonzero(eps > e1 / (1 - 0.05 / 0.9))[0]]
    e, q = rt.regime1_extent(
        {"eps_axial": eps, "q_over_sigma3": full}, {"eps_axial": eps, "q_over_sigma3": frozen}
    )
    assert e == pytest.approx(expect) and q == pytest.approx(3000.0 * expect)


@pytest.mark.parametrize("k_unload", [4000.0, 2000.0])
def test_reversal_slopes_of_a_bilinear_path(k_unload):
    """Load with slope K0 (then softer), unload with k_unload: ratio = k_unload / K0."""
    K0, row = 4000.0, 1e-6
    up = np.arange(0, 1e-4 + row / 2, row)
    q_up = np.where(up <= 2e-5, K0 * up, K0 * 2e-5 + 1000.0 * (up - 2e-5))
    down = np.arange(1e-4 - row, 5e-5 - row / 2, -row)
    q_down = q_up[-1] - k_unload * (1e-4 - down)
    t = {
        "eps_axial": np.concatenate([up, down]),
        "q_over_sigma3": np.concatenate([q_up, q_down]),
        "segment": np.concatenate([np.zeros(len(up)), np.ones(len(down))]),
    }
    s = rt.reversal_slopes(t)
    assert s["initial"] == pytest.approx(K0, rel=1e-9)
    assert s["ratio"] == [pytest.approx(k_unload / K0, rel=1e-9)]


def test_ga_of_the_lectures_against_the_probes_normalisation():
    """Hertz: K_N = 3^(1/3) Ẽ^(2/3) a^(1/3) F^(1/3)/2 and P = z Φ <F>/(π a²) give
    G a/(Φ <K_N>) = 2 (1 - x0) g_a / (3π)^(1/3) for monodisperse beads (module doc of
    probes.indeterminacy); the two normalisations are computed independently."""
    from protocols.reproductions.ga import measure_state

    r = measure_state(DATA / "dense_500.h5")
    expect = 2 * (1 - r["x0"]) / (3 * math.pi) ** (1 / 3)
    assert r["x0"] > 0  # the (1 - x0) factor is exercised
    assert r["g_a_probes"] / r["g_a"] == pytest.approx(expect, rel=3e-3)
    # without the (1 - x0) factor the identity would fail by x0 = 1.6 %
    assert abs(r["g_a_probes"] / r["g_a"] - expect / (1 - r["x0"])) > 5e-3


def test_ga_is_refused_for_disks():
    from probes.indeterminacy import reduced_shear_modulus_lectures

    class Net:
        dimension = 2

    with pytest.raises(ValueError, match="3D"):
        reduced_shear_modulus_lectures(Net(), 1.0)


# ------------------------------------------------------------------ analysis chain
def _write_table(path, eps, q, segment=None):
    path.parent.mkdir(parents=True, exist_ok=True)
    seg = np.zeros(len(eps)) if segment is None else segment
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["eps_axial", "q_over_sigma3", "eps_vol", "segment", "stop"])
        for e, y, s in zip(eps, q, seg):
            w.writerow([e, y, 0.0, int(s), 0])


def test_triaxial_analysis_on_computed_tables(tmp_path):
    """The analysis of the tiny spec's outputs (tables computed here): every quantity,
    the figure and verdicts consistent with the computed curves."""
    spec = reproduce.load_spec(reproduce.spec_path("triaxial-AC", "tiny"), "triaxial-AC")
    runs = tmp_path / "triaxial-AC" / "runs"
    (tmp_path / "states").mkdir()
    eps = np.linspace(0, 0.03, 301)
    for recipe, scale in (("A", 4e-4), ("C", 8e-3)):
        tag = f"{recipe}-P100000-s1-N40"
        shutil.copy(DATA / "dense_500.h5", tmp_path / "states" / f"{tag}.h5")
        q = 1.38 * np.tanh(eps / scale / 1.62) * np.exp(-(((eps - 0.02) / 0.05) ** 2) * 0)
        q = np.where(eps < 0.02, q, q[200] * (1 - (eps - 0.02)))
        _write_table(runs / f"main-{tag}.csv", eps, q)
        fine = np.linspace(0, 2e-4, 21)
        _write_table(runs / f"full-{tag}.csv", fine, 3000 * fine)
        _write_table(runs / f"frozen-{tag}.csv", fine, np.minimum(3000 * fine, 0.3))
        path = np.concatenate([np.linspace(0, 1e-4, 11), np.linspace(9e-5, 5e-5, 5)])
        qq = np.concatenate([3000 * path[:11], 0.3 - 3000 * (1e-4 - path[11:])])
        _write_table(
            runs / f"reversals-{tag}.csv", path, qq, np.concatenate([np.zeros(11), np.ones(5)])
        )
        for p in (1e6,):
            f = (p / 1e5) ** (2 / 3) if recipe == "A" else 1.0
            _write_table(runs / f"series-{recipe}-P{p:g}-s1-N40.csv", eps * f, q)
    out = tmp_path / "triaxial-AC"
    res = rt.analyse(spec, tmp_path, out)
    qn = res["quantities"]
    # the computed curve reaches q/σ3 = 1 where tanh(x/1.62) = 1/1.38
    for recipe, scale in (("A", 4e-4), ("C", 8e-3)):
        expect = scale * 1.62 * math.atanh(1 / 1.38)
        assert qn[f"eps_q1_{recipe}"]["mean"] == pytest.approx(expect, rel=0.05)
        assert qn[f"unloading_slope_ratio_{recipe}"]["mean"] == pytest.approx(1.0)
        assert qn[f"regime1_q_{recipe}"]["mean"] == pytest.approx(0.3 / 0.95, rel=0.1)
        # the slopes against E/σ3 of the state's stiffness matrix, computed here
        from probes._load import load_state
        from probes.moduli import compute_moduli
        from probes.network import contact_network

        m = compute_moduli(contact_network(load_state(str(DATA / "dense_500.h5"))))
        e = (
            9
            * m["bulk_modulus"]
            * m["shear_modulus"]
            / (3 * m["bulk_modulus"] + m["shear_modulus"])
            / 1e5
        )
        assert qn[f"unloading_slope_over_E_{recipe}"]["mean"] == pytest.approx(3000 / e)
    assert qn["collapse_A_q0.5"]["spread"] == pytest.approx(1.0, abs=0.02)
    assert qn["collapse_A_q0.5"]["verdict"] == "agrees"
    assert (out / "triaxial-AC.png").stat().st_size > 1000


# ------------------------------------------------------------------ the command
def test_bad_spec_is_one_line_error(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[reproduction]\nname = "triaxial-AC"\nseeds = [1]\n')
    rc = reproduce.main(["triaxial-AC", "--out", str(tmp_path / "o"), "--spec", str(bad)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "grains" in err[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "name, section, text, word",
    [
        ("triaxial-AC", "[main]", 'recipes = ["A", "X"]\naxial_strain = 0.01', "recipes"),
        ("triaxial-AC", "[main]", "axial_strain = -0.01", "axial_strain"),
        (
            "ga-zstar",
            "[frictional]",
            'recipes = ["D"]\npressure = 1e5\nmax_pressure = 1e4',
            "max_pressure",
        ),
    ],
)
def test_bad_values_are_refused_before_anything_runs(tmp_path, capsys, name, section, text, word):
    bad = tmp_path / "bad.toml"
    bad.write_text(
        f'[reproduction]\nname = "{name}"\ngrains = 40\nseeds = [1]\n{section}\n{text}\n'
    )
    rc = reproduce.main([name, "--out", str(tmp_path / "o"), "--spec", str(bad)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and word in err[0], err
    assert not (tmp_path / "o").exists()


def test_another_spec_in_dir_is_refused(tmp_path, capsys):
    out = tmp_path / "o"
    (out / "triaxial-AC").mkdir(parents=True)
    (out / "triaxial-AC" / "spec.json").write_text(json.dumps({"reproduction": {"grains": 1}}))
    rc = reproduce.main(["triaxial-AC", "--out", str(out), "--size", "tiny"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--overwrite" in err[0]
    assert not (out / "steps").exists()  # nothing ran


MACHINE_DIRS = tuple(f"/{d}/" for d in ("work", "tmp"))  # this machine's, not to be cited


def test_specs_plan_and_carry_no_machine_paths(capsys):
    for name in reproduce.REPRODUCTIONS:
        for size in reproduce.SIZES:
            path = reproduce.spec_path(name, size)
            text = path.read_text()
            assert not any(d in text for d in MACHINE_DIRS)
            assert reproduce.main([name, "--out", "unused", "--size", size, "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    # protocol runs, and the probes.quasi_elastic steps of quasi-elastic
    assert lines and all(l.startswith(("python -m protocols.", "python -m probes.")) for l in lines)
    assert not any(d in l for l in lines for d in MACHINE_DIRS)


# ------------------------------------------------------------------ whole chains
@pytest.mark.slow
@pytest.mark.parametrize("name", ["ga-zstar", "triaxial-AC"])
def test_chain_at_tiny_size(tmp_path, name):
    cmd = [
        sys.executable,
        "-m",
        "protocols.reproduce",
        name,
        "--out",
        str(tmp_path),
        "--size",
        "tiny",
        "--quiet",
    ]
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / name / f"{name}.json").read_text())
    assert res["quantities"] and res["cost"]["cpu_s_steps"] > 0
    assert (tmp_path / name / f"{name}.png").stat().st_size > 1000
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    again = json.loads((tmp_path / name / f"{name}.json").read_text())
    assert again["cost"]["steps_cached"] == again["cost"]["steps"]
    assert again["quantities"].keys() == res["quantities"].keys()


def test_a_changed_step_replaces_its_own_outputs_and_a_same_one_is_cached(tmp_path):
    from protocols.reproductions.steps import Step, run_step

    def step(text):
        return Step("s", "tests.test_reproductions_helper", ["out/a.txt", text], ["out/a.txt"])

    r1 = run_step(step("one"), tmp_path, quiet=True)
    assert not r1["cached"] and (tmp_path / "out/a.txt").read_text() == "one"
    assert run_step(step("one"), tmp_path, quiet=True)["cached"]
    r2 = run_step(step("two"), tmp_path, quiet=True)  # the helper refuses existing files
    assert not r2["cached"] and (tmp_path / "out/a.txt").read_text() == "two"
    assert r2["cpu_s"] >= 0 and r2["command"].endswith("out/a.txt two")


def test_every_written_path_is_a_declared_output():
    """A changed step reruns only if it may replace what it wrote: whatever follows --out
    or --table in a planned command is among the step's outputs."""
    for name in reproduce.REPRODUCTIONS:
        spec = reproduce.load_spec(reproduce.spec_path(name, "small"), name)
        mod = reproduce._module(name)
        for s in mod.plan(spec):
            written = [s.args[i + 1] for i, a in enumerate(s.args) if a in ("--out", "--table")]
            assert written and set(written) <= set(s.outputs), (s.name, written, s.outputs)
