"""Loading protocols of the reference studies, each a module runnable as
``python -m protocols.NAME --help`` and a function callable from Python:

* :mod:`protocols.assemble`   -- states A, B, C, D from a granular gas (isotropic, equilibrated)
* :mod:`protocols.triaxial`   -- strain-rate controlled triaxial compression at constant
  lateral stress (load reversals, creep stops)
* :mod:`protocols.isotropic`  -- isotropic compression cycle by factors of sqrt(10)
* :mod:`protocols.oedometric` -- oedometric compression / unloading with K0 recorded
* :mod:`protocols.equilibrate` -- equilibration at constant stress, optionally followed by
  random force perturbations (creep)

Options shared by the loadings: ``--frozen-contacts`` (triaxial, isotropic, oedometric:
the contact list frozen when the loading starts, [Roux-review] Fig. 24) and the random force
perturbations ``--perturb-amplitude`` (equilibrate, triaxial creep stops; [Roux-lectures-2]).

Conventions as in :mod:`openmm_gran`: SI units, stresses and strains positive in
compression. Shared machinery (glass defaults, equilibration loop with progress bar,
checkpoints, measures written into states, CLI error handling) is in
:mod:`protocols.common`.
"""

from __future__ import annotations

import openmm_gran  # noqa: F401,E402  (the module paths of before the subpackages)
