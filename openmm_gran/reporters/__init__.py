"""Reporters: the outputs of a run, attached to ``Simulation.reporters``.

The pattern of OpenMM's ``Simulation.reporters``: ``Simulation.run`` is the one run loop of
the project; before each chunk it asks every reporter how many steps remain to its next
report (:meth:`Reporter.steps_to_next`) and ends the chunk there; after the chunk it calls
:meth:`Reporter.report` of each reporter that is due. The chunk and its reports run under
one deferred-interrupt guard, so that Ctrl-C/SIGTERM always finds a whole step *and* the
outputs of that step written.

A reporter with an ``interval`` reports every ``interval`` steps counted from its
``anchor`` step; one without reports after every chunk (progress, time-based
checkpoints). A new output is one class:

    class Energy(Reporter):
        def __init__(self, every):
            super().__init__(every)
            self.rows = []
        def report(self, sim):
            self.rows.append((sim.step_count, sim.kinetic_energy()))

    sim.reporters.append(Energy(1000))
    sim.run(10_000)

Reporters of this package: :class:`TrajectoryReporter` (frames in HDF5),
:class:`RerunReporter` (.rrd recording), :class:`TableReporter` (CSV of scalars),
:class:`ProgressReporter` (the one place that builds a progress bar, :func:`progress_bar`),
:class:`LogReporter` (a line of measures every so often), :class:`CheckpointReporter`
(the ``gran run`` checkpoint, :mod:`openmm_gran.files.checkpoint`), :class:`CallbackReporter`.
"""

from __future__ import annotations

from openmm_gran.reporters.base import CallbackReporter, Reporter
from openmm_gran.reporters.files import (
    CheckpointReporter,
    RerunReporter,
    TableReporter,
    TrajectoryReporter,
)
from openmm_gran.reporters.progress import LogReporter, ProgressReporter, progress_bar

__all__ = [
    "Reporter",
    "CallbackReporter",
    "ProgressReporter",
    "LogReporter",
    "progress_bar",
    "TrajectoryReporter",
    "RerunReporter",
    "TableReporter",
    "CheckpointReporter",
]
