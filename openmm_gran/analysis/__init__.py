"""Measures of a state: the contact network (:mod:`~openmm_gran.analysis.network`),
density, coordination, rattlers, forces and stress (:mod:`~openmm_gran.analysis.measures`),
fabric, profiles and wave speeds (:mod:`~openmm_gran.analysis.fabric`). The linear algebra
of the network (rigidity, stiffness, moduli) is the ``probes`` package."""

from __future__ import annotations
