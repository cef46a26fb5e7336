"""The engine: the :class:`~openmm_gran.engine.simulation.Simulation` and its one run loop
(reporters, checkpoints), the stress-controlled cell (:mod:`~openmm_gran.engine.cell`), gravity
and walls (:mod:`~openmm_gran.engine.walls`), neighbour lists (:mod:`~openmm_gran.engine.neighbors`,
:mod:`~openmm_gran.engine.cell_list`), exact snapshots (:mod:`~openmm_gran.engine.snapshot`)
and the backends that step the grains (:mod:`openmm_gran.engine.backends`: Numba, OpenMM).

``from openmm_gran.engine import Simulation`` (the module of before 0.2) still works."""

from __future__ import annotations

from openmm_gran._moved import forward as _forward

__getattr__ = _forward(__name__, "openmm_gran.engine.simulation")
