"""The throughput benchmark's book-keeping (not its speed: speed is measured by running it).

The ratio to LAMMPS pairs each Numba case with the LAMMPS case of the same size and equal
count of threads and MPI ranks; with --rounds the cases are measured again and the median of
the per-round ratios is reported."""

import json

from openmm_gran import bench


def test_ratios_pair_equal_threads_and_ranks():
    res = [
        {"grains": 4000, "platform": "Numba", "threads": 1, "particle_steps_per_second": 6.0},
        {"grains": 4000, "platform": "Numba", "threads": 2, "particle_steps_per_second": 9.0},
        {
            "grains": 4000,
            "platform": "OpenMM-CPU",
            "threads": None,
            "particle_steps_per_second": 1.0,
        },
        {"grains": 500, "platform": "Numba", "threads": 1, "particle_steps_per_second": 8.0},
    ]
    lam = [
        {"grains": 4000, "ranks": 1, "particle_steps_per_second": 4.0},
        {"grains": 4000, "ranks": 2, "particle_steps_per_second": 6.0},
    ]
    q = bench._ratios(res, lam)
    assert sorted((r["threads"], r["ranks"], r["ratio"]) for r in q) == [(1, 1, 1.5), (2, 2, 1.5)]


def test_rounds_write_every_round_and_the_median(tmp_path, monkeypatch):
    """Two rounds without LAMMPS: every Numba case is measured twice and tagged with its
    round; no ratio is invented."""
    out = tmp_path / "b.json"
    rc = bench.main(
        [
            "--sizes",
            "500",
            "--seconds",
            "0.05",
            "--lammps",
            "none",
            "--rounds",
            "2",
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    d = json.loads(out.read_text())
    assert [r["round"] for r in d["results"]] == [1, 2]
    assert all(r["particle_steps_per_second"] > 0 for r in d["results"])
    assert d["ratios"] == [] and d["median_ratios"] == []


def test_median_of_the_round_ratios(tmp_path, monkeypatch):
    """With a (stand-in) LAMMPS whose speed drifts between rounds, the median of the
    per-round ratios is printed and written."""
    speeds = iter([1.0, 100.0, 2.0])
    monkeypatch.setattr(bench, "find_lammps", lambda spec: "lmp")
    monkeypatch.setattr(
        bench,
        "_measure_lammps",
        lambda states, lmp, ranks, sec, res: [
            {
                "grains": 500,
                "ranks": 1,
                "particle_steps_per_second": res[0]["particle_steps_per_second"] / next(speeds),
            }
        ],
    )
    out = tmp_path / "b.json"
    bench.main(["--sizes", "500", "--seconds", "0.05", "--rounds", "3", "--json", str(out)])
    d = json.loads(out.read_text())
    assert [round(q["ratio"], 9) for q in d["ratios"]] == [1.0, 100.0, 2.0]
    assert d["median_ratios"][0]["median"] == 2.0
