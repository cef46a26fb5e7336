"""The contact model, made of sub-models (in the way LAMMPS' granular package composes
normal, damping, tangential, rolling and twisting models):

* :mod:`.normal` — Hertz;
* :mod:`.damping` — viscous, as a damping ratio or a coefficient of restitution;
* :mod:`.tangential` — Mindlin (K_T rescaled on unloading), linear, none; Coulomb friction;
* :mod:`.cohesion` — none, capillary (pendular liquid bridges);
* :mod:`.rolling` — none, sds (LAMMPS' rolling resistance; the cap also as a length p);
* :mod:`.twisting` — none, marshall, sds (LAMMPS' twisting resistance);
* :mod:`.law` — `ContactLaw`, their composition, which answers "frictionless / sliding /
  cohesive" for the engine, the measures and the probes;
* :mod:`.expr` — the expression language in which the formulas are written once and from
  which the Numba kernel, the OpenMM passes and the NumPy update are generated.
"""

from __future__ import annotations

from openmm_gran.contact.law import SLIDING_TOL, ContactLaw, PairConstants, at_coulomb_limit

__all__ = ["ContactLaw", "PairConstants", "SLIDING_TOL", "at_coulomb_limit"]
