"""The error of bad input shared by every layer (state files, contact models, states)."""

from __future__ import annotations


class StateError(ValueError):
    """A state, state file or contact model that cannot be used (the message names the
    field and the problem)."""
