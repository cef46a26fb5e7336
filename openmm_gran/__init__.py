"""openmm-gran: DEM of elastic-frictional spheres on OpenMM (see docs/ARCHITECTURE.md)."""

from __future__ import annotations

from openmm_gran import _moved
from openmm_gran.engine.cell import AxisControl, Loading  # noqa: F401
from openmm_gran.state.state import ContactModel, Contacts, Materials, State, StateError  # noqa: F401

__version__ = "0.1.0"

_moved.install()  # the module paths of before the subpackages (openmm_gran._moved)


def __getattr__(name):  # lazy: keep `import openmm_gran` light (no numba/openmm import)
    if name in ("Simulation", "available_platforms", "default_dt"):
        from openmm_gran.engine import simulation as engine

        return getattr(engine, name)
    if name in ("load_state", "save_state"):
        from openmm_gran.files import state_file as io

        return getattr(io, name)
    raise AttributeError(name)
