"""bench/probes_bench.py: the A/B mode runs both trees alternately and compares results."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BENCH = str(ROOT / "bench" / "probes_bench.py")


def test_probes_bench_ab_same_tree(tmp_path):
    """A/B of the tree against itself: one pair per round, A then B, the same moduli bit
    for bit (relative difference 0), CPU times and load averages recorded."""
    out = tmp_path / "ab.json"
    p = subprocess.run(
        [
            sys.executable,
            BENCH,
            "--cases",
            "moduli_500",
            "--ab",
            str(ROOT),
            "--rounds",
            "1",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 0, p.stderr
    doc = json.loads(out.read_text())
    assert [(r["case"], r["side"]) for r in doc["results"]] == [
        ("moduli_500", "a"),
        ("moduli_500", "b"),
    ]
    assert all(r["cpu_seconds"] > 0 and "load_average_after" in r for r in doc["results"])
    (s,) = doc["ab_summary"]
    assert s["pairs"] == 1 and s["max_relative_difference"] == 0.0
    assert s["cpu_seconds"]["ratio_median"] > 0 and len(s["load_average"]) == 2


def test_probes_bench_ab_refuses_a_tree_without_probes(tmp_path):
    p = subprocess.run(
        [
            sys.executable,
            BENCH,
            "--cases",
            "moduli_500",
            "--ab",
            str(tmp_path),
            "--out",
            str(tmp_path / "x.json"),
        ],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 2 and "no probes/ package" in p.stderr
    assert not (tmp_path / "x.json").exists()
