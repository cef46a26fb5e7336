"""What every contact sub-model declares (see docs/ARCHITECTURE.md, "Contact model").

A sub-model is a small object with

* ``name``: the value of its attribute in the state file's ``/contact_model``;
* ``params``: the :class:`Param` declarations of the ``ContactModel`` fields it owns (name
  = the field and the file attribute, unit, default, meaning, and the rule a value must
  satisfy when this sub-model is selected); ``parameters`` is their {name: (unit, meaning)}
  summary (with the inputs it reads but does not own, such as the grains' materials);
* ``history``: what it needs carried from one step to the next (for the engine and the
  state file); most sub-models need none;
* ``formulas``: {slot: expression} in the language of :mod:`openmm_gran.contact.expr`, over
  the kernel variables listed in ``KERNEL_VARIABLES``. Every backend (Numba, OpenMM Lepton,
  NumPy) is generated from these strings, so a formula exists once;
* ``stiffness``: what it contributes to the contact stiffness matrix of the probes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the annotations only
    from openmm_gran.state.state import ContactModel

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


@dataclass(frozen=True)
class Param:
    """A contact-model parameter owned by a sub-model: ``name`` (the ContactModel field and
    the /contact_model attribute of the state file), ``unit``, ``default``, ``meaning``;
    ``ok(value)`` says whether a value is valid while the sub-model is selected, and
    ``rule`` ends the message that refuses one (``contact_model.NAME must RULE, got V``)."""

    name: str
    unit: str
    default: float
    meaning: str
    ok: Callable[[float], bool] = math.isfinite
    rule: str = "be a finite number"

    def check(self, value: float) -> str | None:
        """The refusal message of ``value``, or None when it is valid."""
        try:
            good = bool(self.ok(float(value)))
        except (TypeError, ValueError):
            good = False
        return None if good else f"contact_model.{self.name} must {self.rule}, got {value}"


def non_negative(v: float) -> bool:
    return math.isfinite(v) and v >= 0


def positive(v: float) -> bool:
    return math.isfinite(v) and v > 0


@dataclass
class SubModel:
    """Base of the sub-models: declarations only (see the module docstring)."""

    name: str = "none"
    params: tuple = ()
    #: inputs it reads but does not own: {name: (unit, meaning)}
    reads: dict = field(default_factory=dict)
    history: tuple = ()
    formulas: dict = field(default_factory=dict)
    stiffness: str = ""

    @property
    def parameters(self) -> dict:
        """{name: (unit, meaning)} of what it owns and reads (for docs and `describe`)."""
        out = {p.name: (p.unit, p.meaning) for p in self.params}
        out.update(self.reads)
        return out

    def validate(self, model: ContactModel) -> str | None:
        """The first refusal of the ``model``'s values of its parameters, or None."""
        for p in self.params:
            msg = p.check(getattr(model, p.name))
            if msg:
                return msg
        return None

    @property
    def active(self) -> bool:
        return bool(self.formulas)

    def formula(self, slot: str) -> str:
        try:
            return self.formulas[slot]
        except KeyError:
            raise KeyError(
                f"sub-model {type(self).__name__}({self.name!r}) has no formula {slot!r}"
            ) from None
