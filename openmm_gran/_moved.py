"""The module paths of before the package was laid out in subpackages (0.1), kept
importable: ``import openmm_gran.io`` gives the module :mod:`openmm_gran.files.state_file`
itself (the same module object, so a monkeypatch or an ``isinstance`` sees one class), with a
``DeprecationWarning`` naming the new path. ``python -m`` of an old path runs the new module.

The table is :data:`MOVED` (and the subpackages renamed whole, :data:`MOVED_PACKAGES`);
docs/ARCHITECTURE.md draws the layout.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

#: old module path -> new module path
MOVED = {
    "openmm_gran.state": "openmm_gran.state.state",
    "openmm_gran.packing": "openmm_gran.state.packing",
    "openmm_gran.planar": "openmm_gran.state.planar",
    "openmm_gran.contact_numpy": "openmm_gran.contact.numpy_law",
    "openmm_gran.models.contact_law": "openmm_gran.contact.law",
    "openmm_gran.engine": "openmm_gran.engine.simulation",
    "openmm_gran.cell": "openmm_gran.engine.cell",
    "openmm_gran.walls": "openmm_gran.engine.walls",
    "openmm_gran.neighbors": "openmm_gran.engine.neighbors",
    "openmm_gran.cell_list": "openmm_gran.engine.cell_list",
    "openmm_gran.snapshot": "openmm_gran.engine.snapshot",
    "openmm_gran.network": "openmm_gran.analysis.network",
    "openmm_gran.measures": "openmm_gran.analysis.measures",
    "openmm_gran.fabric": "openmm_gran.analysis.fabric",
    "openmm_gran.io": "openmm_gran.files.state_file",
    "openmm_gran.trajectory": "openmm_gran.files.trajectory",
    "openmm_gran.recording": "openmm_gran.files.recording",
    "openmm_gran.exchange": "openmm_gran.files.exchange",
    "openmm_gran.checkpoint": "openmm_gran.files.checkpoint",
    "openmm_gran.cli": "openmm_gran.cli.gran",
    "openmm_gran.clihelp": "openmm_gran.cli.arguments",
    "openmm_gran.gran_run": "openmm_gran.cli.run",
    "openmm_gran.example": "openmm_gran.cli.example",
    "protocols.study_files": "protocols.studies.files",
    "protocols.study_lara": "protocols.studies.laragione",
    "protocols.study_lara_figures": "protocols.studies.laragione_figures",
    "protocols.study_report": "protocols.studies.report",
    "protocols.study_tasks": "protocols.studies.tasks",
    "protocols.reproduce_disks": "protocols.reproductions.disks",
    "protocols.reproduce_ga": "protocols.reproductions.ga",
    "protocols.reproduce_isotropic": "protocols.reproductions.isotropic",
    "protocols.reproduce_oedometric": "protocols.reproductions.oedometric",
    "protocols.reproduce_steps": "protocols.reproductions.steps",
    "protocols.reproduce_triaxial": "protocols.reproductions.triaxial",
}
#: old package -> new package (their modules keep their names)
MOVED_PACKAGES = {
    "openmm_gran.models": "openmm_gran.contact",
    "openmm_gran.backends": "openmm_gran.engine.backends",
}


def new_path(name: str) -> str | None:
    """The new path of an old module path ``name`` (None: not moved)."""
    if name in MOVED:
        return MOVED[name]
    for old, new in MOVED_PACKAGES.items():
        if name == old or name.startswith(old + "."):
            return new + name[len(old) :]
    return None


class _Alias(importlib.abc.Loader):
    """Loads an old path as the module of its new path (and runs it for ``python -m``)."""

    def __init__(self, old: str, new: str):
        self.old, self.new = old, new

    def create_module(self, spec):
        warnings.warn(f"{self.old} is now {self.new}", DeprecationWarning, stacklevel=2)
        module = importlib.import_module(self.new)
        self._spec = module.__spec__  # restored in exec_module (import sets __spec__)
        return module

    def exec_module(self, module) -> None:
        module.__spec__ = self._spec

    def get_code(self, fullname):  # python -m OLD
        return importlib.util.find_spec(self.new).loader.get_code(self.new)

    def is_package(self, fullname) -> bool:
        spec = importlib.util.find_spec(self.new)
        return spec.submodule_search_locations is not None


class _Finder(importlib.abc.MetaPathFinder):
    """Before the real finders, for the old paths of :data:`MOVED` only (so that
    ``openmm_gran.models.normal`` is not found a second time inside the renamed package).
    An old module that became the package of its new module (``openmm_gran.engine`` ->
    ``openmm_gran.engine.simulation``) is that package: it forwards the old names itself."""

    def find_spec(self, fullname, path=None, target=None):
        new = new_path(fullname)
        if new is None or new == fullname or new.startswith(fullname + "."):
            return None
        real = importlib.util.find_spec(new)
        if real is None:
            return None
        return importlib.util.spec_from_loader(
            fullname,
            _Alias(fullname, new),
            origin=real.origin,
            is_package=real.submodule_search_locations is not None,
        )


def install() -> None:
    """Put the finder of the old paths on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.insert(0, _Finder())


def forward(package: str, module: str):
    """A module ``__getattr__`` for ``package`` (an old module path that is now a
    package): the names of before come from ``module``, imported when first asked for."""

    def __getattr__(name):
        if name.startswith("__"):
            raise AttributeError(name)
        mod = importlib.import_module(module)
        try:
            return getattr(mod, name)
        except AttributeError:
            raise AttributeError(f"module {package!r} has no attribute {name!r}") from None

    return __getattr__
