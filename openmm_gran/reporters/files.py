"""Reporters that write files: trajectory frames, rerun recordings, CSV tables, and the
checkpoint of ``gran run``."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from openmm_gran.files.checkpoint import Interval
from openmm_gran.reporters.base import Reporter

if TYPE_CHECKING:  # the annotations only
    import h5py

    from openmm_gran.engine.simulation import Simulation
    from openmm_gran.files.checkpoint import RunCheckpoint
    from openmm_gran.files.trajectory import TrajectoryWriter

#: columns a TableReporter can write: name -> (unit in 3D, unit in 2D, measure of a Simulation)
TABLE_COLUMNS = {
    "step": ("-", "-", lambda s: s.step_count),
    "time": ("s", "s", lambda s: s.time),
    "pressure": ("Pa", "N/m", lambda s: s.pressure()),
    "solid_fraction": ("-", "-", lambda s: s.state_solid_fraction()),
    "coordination": ("-", "-", lambda s: 2.0 * len(s.contacts()) / len(s.static.radius)),
    "kinetic_energy": ("J", "J", lambda s: s.kinetic_energy()),
    "elastic_energy": ("J", "J", lambda s: s.elastic_energy()),
}


class TrajectoryReporter(Reporter):
    """A frame (time, positions, velocities, spins, and the contacts when the writer keeps
    them) appended to a :class:`openmm_gran.files.trajectory.TrajectoryWriter` every ``interval``
    steps from ``anchor``; the frame's step is counted from ``anchor``."""

    def __init__(self, writer: TrajectoryWriter, interval: int, anchor: int = 0):
        super().__init__(interval, anchor)
        self.writer = writer

    def report(self, sim: Simulation) -> None:
        w = self.writer
        contacts = sim.contacts() if w.contacts else None
        walls = None
        if len(sim.wall_positions()):  # a run with walls: their planes and forces
            walls = (sim.wall_positions(), sim.wall_forces())
        w.append(
            sim.time,
            sim.positions(),
            sim.velocities(),
            sim.angular_velocities(),
            contacts,
            step=sim.step_count - self.anchor,
            walls=walls,
        )


class RerunReporter(Reporter):
    """A rerun (.rrd) recording: grains coloured by coordination, the force network and
    the time series (:meth:`openmm_gran.files.recording.Recorder.log_simulation`) every
    ``interval`` steps. ``cell``: the box drawn (default: the simulation's drawing
    geometry); ``first``: log the current frame now."""

    def __init__(
        self,
        path: str | Path,
        interval: int,
        sim: Simulation | None = None,
        anchor: int = 0,
        cell: np.ndarray | None = None,
        overwrite: bool = False,
        first: bool = True,
    ):
        super().__init__(interval, anchor)
        from openmm_gran.files.recording import Recorder, drawing_geometry

        if cell is None and sim is not None:
            cell = np.diag(drawing_geometry(sim)[1])
        self.recorder = Recorder(path, cell=cell, overwrite=overwrite)
        if first and sim is not None:
            self.recorder.log_simulation(sim)

    def report(self, sim: Simulation) -> None:
        self.recorder.log_simulation(sim)

    def close(self) -> None:
        self.recorder.close()


class TableReporter(Reporter):
    """A CSV table of scalar measures every ``interval`` steps (the StateDataReporter of
    OpenMM): one header line naming each column with its unit, e.g. ``pressure[Pa]``
    (``[N/m]`` for disks), then one row per report, flushed as it is written. ``columns``:
    names of :data:`TABLE_COLUMNS`. An existing file is refused unless ``overwrite``."""

    def __init__(
        self,
        path: str | Path,
        interval: int,
        columns: Sequence[str] = (
            "step",
            "time",
            "pressure",
            "solid_fraction",
            "coordination",
            "kinetic_energy",
        ),
        anchor: int = 0,
        overwrite: bool = False,
        dimension: int = 3,
    ):
        unknown = [c for c in columns if c not in TABLE_COLUMNS]
        if unknown:
            raise ValueError(
                f"unknown table column(s) {', '.join(unknown)}; known: " + ", ".join(TABLE_COLUMNS)
            )
        super().__init__(interval, anchor)
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path} exists (pass overwrite to replace it)")
        self.columns = tuple(columns)
        k = 1 if dimension == 2 else 0
        header = [
            f"{c}[{TABLE_COLUMNS[c][k]}]" if TABLE_COLUMNS[c][k] != "-" else c for c in self.columns
        ]
        self._file = open(self.path, "w", encoding="utf-8")
        self._file.write(",".join(header) + "\n")
        self._file.flush()
        self.rows = 0

    def report(self, sim: Simulation) -> None:
        vals = [TABLE_COLUMNS[c][2](sim) for c in self.columns]
        self._file.write(",".join(_fmt(v) for v in vals) + "\n")
        self._file.flush()
        self.rows += 1

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()


def _fmt(v) -> str:
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    v = float(v)
    return repr(v) if math.isfinite(v) else ""


class CheckpointReporter(Reporter):
    """The checkpoint of a ``gran run`` (:class:`openmm_gran.files.checkpoint.RunCheckpoint`):
    after a chunk, when ``seconds`` of wall time have passed since the last one and the run
    is not finished, commit the frames of ``group`` and the state (bit-exact engine
    snapshot). ``start_step``: the step the run's count starts at; ``steps``: its length."""

    def __init__(
        self,
        checkpoint: RunCheckpoint,
        group: h5py.Group,
        seconds: float,
        start_step: int,
        steps: int,
    ):
        super().__init__(None)
        self.checkpoint = checkpoint
        self.group = group
        self.seconds = float(seconds)
        self.start_step = int(start_step)
        self.steps = int(steps)
        self._clock = Interval(self.seconds)  # the protocols' checkpoints' cadence too

    def done(self, sim: Simulation) -> int:
        return sim.step_count - self.start_step

    def report(self, sim: Simulation) -> None:
        if self.done(sim) < self.steps and self._clock.due():
            self.save(sim)

    def save(self, sim: Simulation) -> None:
        """Write the checkpoint now (a Ctrl-C keeps the work done this way)."""
        from openmm_gran.interrupts import deferred_interrupts

        with deferred_interrupts():  # a checkpoint is written whole
            self.checkpoint.save(sim, self.group, self.done(sim))
        self._clock.mark()
