"""What every contact sub-model declares (see docs/ARCHITECTURE.md, "Contact model").

A sub-model is a small object with

* ``name``: the value of its attribute in the state file's ``/contact_model``;
* ``parameters``: {name: (unit, meaning)} of the ``ContactModel`` fields it reads;
* ``history``: what it needs carried from one step to the next (for the engine and the
  state file); most sub-models need none;
* ``formulas``: {slot: expression} in the language of :mod:`openmm_gran.models.expr`, over
  the kernel variables listed in ``KERNEL_VARIABLES``. Every backend (Numba, OpenMM Lepton,
  NumPy) is generated from these strings, so a formula exists once;
* ``stiffness``: what it contributes to the contact stiffness matrix of the probes.
"""
from __future__ import annotations

from dataclasses import dataclass, field

#: variables a formula may use, with their units (per pair unless noted)
KERNEL_VARIABLES = {
    "h": "overlap R_i + R_j - |r| (m), > 0 where a formula of the touching state is used",
    "ho": "overlap at the last step (m)",
    "g": "surface gap -h (m), > 0 where a formula of a distant bridge is used",
    "dn": "normal relative displacement of the step, Delta.n (m)",
    "kn": "normal stiffness K_N of the step (N/m)",
    "kh": "Hertz constant k_H = (4/3) E* sqrt(R*) (N/m^1.5)",
    "at": "tangential stiffness ratio K_T/K_N (-)",
    "ms": "reduced mass m* (kg)",
    "cf": "capillary force at contact F0 (N)",
    "ca": "capillary length squared 2V/(pi R~) (m^2)",
    "cd": "bridge rupture distance D0 (m)",
    "zeta": "damping ratio (global, -)",
    "gdt": "time step (global, s)",
}


@dataclass
class SubModel:
    """Base of the sub-models: declarations only (see the module docstring)."""

    name: str = "none"
    parameters: dict = field(default_factory=dict)
    history: tuple = ()
    formulas: dict = field(default_factory=dict)
    stiffness: str = ""

    @property
    def active(self) -> bool:
        return bool(self.formulas)

    def formula(self, slot: str) -> str:
        try:
            return self.formulas[slot]
        except KeyError:
            raise KeyError(f"sub-model {type(self).__name__}({self.name!r}) has no formula "
                           f"{slot!r}") from None
