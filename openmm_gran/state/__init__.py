"""The data of a run: the :class:`~openmm_gran.state.state.State` (grains, cell, contact
model, contacts with their history, walls, gravity), the initial granular gases
(:mod:`~openmm_gran.state.packing`) and the embedding of 2D disks in the plane z = 0
(:mod:`~openmm_gran.state.planar`). Nothing here runs dynamics: that is
:mod:`openmm_gran.engine`.

``from openmm_gran.state import State`` (the module of before 0.2) still works."""

from __future__ import annotations

from openmm_gran._moved import forward as _forward

__getattr__ = _forward(__name__, "openmm_gran.state.state")
