"""The files of the project: state files (:mod:`~openmm_gran.files.state_file`),
trajectories (:mod:`~openmm_gran.files.trajectory`), rerun recordings
(:mod:`~openmm_gran.files.recording`), checkpoints (:mod:`~openmm_gran.files.checkpoint`)
and the exchange with OVITO, ParaView, LAMMPS and ASE (:mod:`~openmm_gran.files.exchange`).
docs/FORMATS.md describes them."""

from __future__ import annotations
