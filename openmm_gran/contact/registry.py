"""Which sub-models exist, what parameters they own, and the one validation of a model.

A ``ContactModel`` names one sub-model per role (``normal``, ``tangential``, ``cohesion``;
the damping is always viscous) and carries the values of their parameters. Each sub-model
declares the parameters it owns (:class:`~openmm_gran.contact.base.Param`: name = the
ContactModel field and the state file's attribute, unit, default, rule); the law itself owns
the Coulomb coefficient ``friction``. From these declarations come:

* :func:`validate`: the refusal of a model (unknown sub-model, a value its sub-model
  refuses), one message naming the field;
* :func:`file_attributes`: the float attributes of the state file's ``/contact_model``
  (read and written generically by :mod:`openmm_gran.files.state_file`; the format is that of
  docs/FORMATS.md section 1);
* :data:`ROLES`: the names a state file may give each role.

A new sub-model is one class in its role's module, registered in that module's table
(``NORMAL``, ``TANGENTIAL``, ``COHESION``, ``ROLLING``, ``TWISTING``), with its ``params``; its
parameters are also fields of ``ContactModel`` (tests/test_contact_model.py checks that the
two lists are the same).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from openmm_gran.contact.base import Param, non_negative
from openmm_gran.contact.cohesion import COHESION
from openmm_gran.contact.damping import Viscous
from openmm_gran.contact.normal import NORMAL
from openmm_gran.contact.rolling import ROLLING
from openmm_gran.contact.tangential import TANGENTIAL
from openmm_gran.contact.twisting import TWISTING

if TYPE_CHECKING:  # the annotations only
    from openmm_gran.state.state import ContactModel

#: the roles a ContactModel names, and their sub-models (the state file's string attributes)
ROLES = {
    "normal": NORMAL,
    "tangential": TANGENTIAL,
    "cohesion": COHESION,
    "rolling": ROLLING,
    "twisting": TWISTING,
}

#: owned by the law: the Coulomb cap |F_T| <= mu F_N of every tangential model
FRICTION = Param("friction", "-", 0.3, "Coulomb coefficient mu", non_negative, "be >= 0")


def declared_params() -> dict:
    """{name: Param} of every parameter of every sub-model, and the law's ``friction``."""
    out = {FRICTION.name: FRICTION}
    for p in Viscous().params:
        out[p.name] = p
    for table in ROLES.values():
        for cls in table.values():
            for p in cls().params:
                out.setdefault(p.name, p)
    return out


def file_attributes() -> tuple:
    """The float attributes of /contact_model besides friction and damping_ratio."""
    return tuple(k for k in declared_params() if k not in ("friction", "damping_ratio"))


def selected(model: ContactModel) -> list:
    """The sub-models a (valid) model selects: damping, then one per role."""
    return [Viscous()] + [ROLES[role][getattr(model, role)]() for role in ROLES]


def refusal(model: ContactModel) -> str | None:
    """The first problem of ``model`` as a one-line message, or None when it is valid."""
    msg = FRICTION.check(model.friction)
    if msg:
        return msg
    msg = Viscous().validate(model)
    if msg:
        return msg
    for role, table in ROLES.items():
        name = getattr(model, role)
        if name not in table:
            return f"contact_model.{role} must be one of {tuple(table)}, got {name!r}"
        msg = table[name]().validate(model)
        if msg:
            return msg
    return None
