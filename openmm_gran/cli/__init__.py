"""The ``gran`` command line: :mod:`~openmm_gran.cli.gran` (the subcommands),
:mod:`~openmm_gran.cli.run` (``gran run``: load, attach reporters, run),
:mod:`~openmm_gran.cli.example` (``gran example``) and :mod:`~openmm_gran.cli.arguments` (the
argument types and help format shared by every command of the project)."""

from __future__ import annotations

from openmm_gran._moved import forward as _forward

__getattr__ = _forward(__name__, "openmm_gran.cli.gran")
