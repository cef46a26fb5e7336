"""Backends that advance the dynamics (docs/ENGINE.md): all implement `Backend`."""

from __future__ import annotations

from openmm_gran.engine.backends.base import Backend, Dynamics, Static  # noqa: F401
