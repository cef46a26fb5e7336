"""The checks of bench/long_run.py on a short run (the 1e6-step figures: docs/VALIDATION.md).

A frictionless undamped packing (data/dense_500.h5, agitated) at fixed volume, with a
small skin so that the neighbour list is rebuilt tens of times in 3000 steps: the total
energy stays within the O(dt^2) band of velocity Verlet and does not drift, the momentum
stays 0, and a brute-force all-pairs search at random steps finds no contact the engine
misses. The brute-force comparison itself is checked on hand-made configurations.
"""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("long_run", ROOT / "bench" / "long_run.py")
long_run = importlib.util.module_from_spec(spec)
spec.loader.exec_module(long_run)


def test_brute_force_search_and_comparison_by_hand():
    """Three beads in a cell of 10 mm: 0-1 overlap by 1 um across the periodic boundary,
    1-2 are 1 um apart; a list missing 0-1 or holding 1-2 is caught."""
    L = np.full(3, 10e-3)
    R = np.full(3, 0.5e-3)
    x = np.array(
        [[0.2e-3, 5e-3, 5e-3], [10e-3 - 0.799e-3, 5e-3, 5e-3], [10e-3 - 0.799e-3, 6.001e-3, 5e-3]]
    )
    brute = long_run.brute_force_contacts(x, R, L)
    assert set(brute) == {(0, 1)}
    assert brute[(0, 1)] == pytest.approx(1e-6, rel=1e-6)
    ok = long_run.compare_contacts(brute, {(0, 1): brute[(0, 1)]})
    assert ok["missed"] == 0 and ok["spurious"] == 0 and ok["common"] == 1
    bad = long_run.compare_contacts(brute, {(1, 2): 1e-9})
    assert bad["missed"] == 1 and bad["spurious"] == 1 and bad["missed_pairs"] == [(0, 1)]
    off = long_run.compare_contacts(brute, {(0, 1): 2e-6})
    assert off["max_overlap_difference"] == pytest.approx(1e-6, rel=1e-6)


@pytest.mark.parametrize("seed", [0, 1])
def test_short_long_run(tmp_path, seed):
    out = tmp_path / "lr"
    args = [
        "--steps",
        "3000",
        "--out",
        str(out),
        "--seed",
        str(seed),
        "--checks",
        "15",
        "--records",
        "30",
        "--skin",
        "2e-6",
    ]
    assert long_run.main(args) == 0
    res = json.loads((out / "long_run.json").read_text())
    sm = res["summary"]
    assert sm["rebuilds"] >= 10, "the run must exercise the neighbour list"
    assert sm["checks"] == 15 and sm["contacts_checked"] > 10000
    assert sm["missed_contacts"] == 0 and sm["spurious_contacts"] == 0
    assert sm["max_overlap_difference"] < 1e-15
    # energy in the Verlet band, no drift; the Numba book's "dissipation" (trapezoidal
    # work minus the change of stored energy, O(dt^2) per step by construction,
    # docs/ENGINE.md) stays in the same band: nothing dissipates
    assert abs(sm["final_dissipated_fraction"]) < 2e-4
    assert sm["max_abs_relative_energy_error"] < 1e-3
    assert abs(sm["energy_drift_between_halves"]) < 2e-5
    assert sm["max_relative_momentum"] < 1e-13
    assert 0.3 < sm["initial_kinetic_fraction"] < 0.4  # KE = 0.5 E_el, E = 1.5 E_el
    for name in ("long_run.svg", "long_run.pdf"):
        assert (out / name).stat().st_size > 1000
    svg = (out / "long_run.svg").read_text()
    assert "relative energy error" in svg and "steps" in svg
    # nothing is overwritten without --overwrite
    assert long_run.main(args) == 2
    assert long_run.main(args + ["--overwrite", "--steps", "10", "--checks", "2"]) == 0


@pytest.mark.parametrize(
    "bad, message",
    [
        (["--steps", "0"], "--steps"),
        (["--skin", "-1"], "--skin"),
        (["--state", "missing.h5"], "no such file"),
        (["--agitation", "0"], "--agitation"),
    ],
)
def test_bad_input_is_refused_in_one_line(tmp_path, capsys, bad, message):
    assert long_run.main(["--out", str(tmp_path / "o")] + bad) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "o").exists()
