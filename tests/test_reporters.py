"""Reporters (openmm_gran.reporters) and the one run loop of Simulation.run."""

from __future__ import annotations

import csv
import io
import os
import signal

import numpy as np
import pytest
from helpers import dense_500, disks_40, shared_data

from openmm_gran.cli.gran import main
from openmm_gran.engine.simulation import Simulation
from openmm_gran.reporters import (
    CallbackReporter,
    LogReporter,
    ProgressReporter,
    Reporter,
    TableReporter,
)


class Steps(Reporter):
    """Records the steps at which it reports."""

    def __init__(self, interval=None, anchor=0):
        super().__init__(interval, anchor)
        self.steps = []

    def report(self, sim):
        self.steps.append(sim.step_count)


def test_interval_reporters_see_exactly_their_steps_and_cut_the_chunks():
    sim = Simulation(dense_500(), platform="Numba", chunk=50)
    every70, every30_from5, chunks = Steps(70), Steps(30, anchor=5), Steps()
    sim.reporters += [every70, every30_from5, chunks]
    sim.run(300)
    assert every70.steps == [70, 140, 210, 280]
    assert every30_from5.steps == list(range(5, 301, 30))
    # a chunk ends at every report of either, and at most `chunk` steps after the last end
    ends = sorted(
        set([50 * k for k in range(1, 7)]) | set(every70.steps) | set(every30_from5.steps)
    )
    assert chunks.steps[-1] == 300
    assert set(every70.steps + every30_from5.steps) <= set(chunks.steps)
    assert np.max(np.diff([0] + chunks.steps)) <= 50
    assert len(chunks.steps) >= len(set(every70.steps + every30_from5.steps))
    assert ends[-1] == 300


def test_reporters_do_not_change_the_dynamics_of_a_fixed_cell():
    """Only the chunk boundaries move; the time step of a fixed cell does not see them."""
    a = Simulation(dense_500(), platform="Numba", chunk=50)
    a.run(400)
    b = Simulation(dense_500(), platform="Numba", chunk=50)
    b.reporters.append(Steps(33))
    b.run(400)
    np.testing.assert_array_equal(a.positions(), b.positions())
    np.testing.assert_array_equal(a.velocities(), b.velocities())


def test_callback_shortcut_is_a_callback_reporter():
    seen = []
    sim = Simulation(dense_500(), platform="Numba")
    sim.run(200, every=60, callback=lambda s: seen.append(s.step_count))
    assert seen == [60, 120, 180]
    assert sim.reporters == []  # the shortcut is not left attached
    r = CallbackReporter(25, lambda s: seen.append(-s.step_count))
    sim.reporters.append(r)
    sim.run(50)
    assert seen[-2:] == [-225, -250]


def test_bad_interval_is_refused():
    with pytest.raises(ValueError, match="interval"):
        Steps(0)


def test_interrupt_arrives_after_the_reports_of_its_chunk():
    """SIGINT raised inside a report: the other reporters of that chunk still report,
    then KeyboardInterrupt stops the run at that step."""

    class Kill(Reporter):
        def report(self, sim):
            os.kill(os.getpid(), signal.SIGINT)

    sim = Simulation(dense_500(), platform="Numba", chunk=50)
    after = Steps(100)
    sim.reporters += [Kill(100), after]
    # Python's own SIGINT handler, whatever an earlier test left installed
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    blocked = signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT])
    try:
        with pytest.raises(KeyboardInterrupt):
            sim.run(1000)
    finally:
        signal.signal(signal.SIGINT, previous)
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
    assert sim.step_count == 100
    assert after.steps == [100]


def test_progress_reporter_counts_the_steps():
    sim = Simulation(dense_500(), platform="Numba", chunk=50)
    bar = ProgressReporter(230, desc="t", file=io.StringIO()).start(sim)
    sim.reporters.append(bar)
    sim.run(230)
    assert bar.bar.n == 230
    bar.close()


def test_table_reporter_units_and_rows_2d(tmp_path, capsys):
    sim = Simulation(disks_40(), platform="Numba", chunk=20)
    path = tmp_path / "t.csv"
    tab = TableReporter(path, 40, dimension=2)
    log = LogReporter(interval=60)
    sim.reporters += [tab, log]
    sim.run(120)
    tab.close()
    rows = list(csv.reader(path.open()))
    assert rows[0] == [
        "step",
        "time[s]",
        "pressure[N/m]",
        "solid_fraction",
        "coordination",
        "kinetic_energy[J]",
    ]
    assert [int(r[0]) for r in rows[1:]] == [40, 80, 120]
    assert float(rows[-1][2]) == pytest.approx(sim.pressure(), rel=1e-12)
    assert float(rows[-1][1]) == pytest.approx(120 * sim.dt, rel=1e-12)
    err = capsys.readouterr().err
    assert err.count("step ") == 2 and "N/m" in err and " Pa " not in err
    with pytest.raises(FileExistsError):
        TableReporter(path, 10)
    with pytest.raises(ValueError, match="unknown table column"):
        TableReporter(tmp_path / "u.csv", 10, columns=("step", "temperature"))


def test_gran_run_table(tmp_path, capsys):
    out, tab = tmp_path / "o.h5", tmp_path / "o.csv"
    rc = main(
        [
            "run",
            shared_data("dense_500.h5"),
            "--out",
            str(out),
            "--steps",
            "300",
            "--every",
            "100",
            "--table",
            str(tab),
        ]
    )
    assert rc == 0, capsys.readouterr().err
    rows = list(csv.reader(tab.open()))
    assert rows[0][2] == "pressure[Pa]"
    assert [int(r[0]) for r in rows[1:]] == [0, 100, 200, 300]
    rc = main(
        [
            "run",
            shared_data("dense_500.h5"),
            "--out",
            str(tmp_path / "p.h5"),
            "--steps",
            "300",
            "--table",
            str(tmp_path / "p.csv"),
            "--checkpoint-every",
            "10",
        ]
    )
    assert rc == 2 and "--table cannot be combined" in capsys.readouterr().err
    assert not (tmp_path / "p.csv").exists()
