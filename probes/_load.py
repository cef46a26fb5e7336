"""Reading state files for the probes: :func:`openmm_gran.files.state_file.load_state`, with its
errors (missing file, unreadable HDF5, missing or malformed field) turned into ProbeInputError,
whose message names the file and the problem."""

from __future__ import annotations

from openmm_gran.state.state import State, StateError


class ProbeInputError(Exception):
    """Bad input (file, field, value): the message names the problem."""


def load_state(path: str) -> State:
    """Load and validate a state file; raise ProbeInputError naming the problem."""
    from openmm_gran.files.state_file import load_state as _io_load

    try:
        return _io_load(path)
    except (StateError, OSError, KeyError, ValueError, TypeError) as exc:
        msg = str(exc)
        raise ProbeInputError(msg if str(path) in msg else f"{path}: {msg}") from exc


def require_backbone(net, path) -> None:
    """ProbeInputError unless the contact network ``net`` (probes.network.contact_network)
    has backbone contacts; the message says why it has none: no overlapping pairs at all, or
    every grain a rattler under the rule of its contact law (a frictionless network, mu = 0
    or tangential none, needs d + 1 contacts per grain: a packing assembled with friction is
    usually well below that, and then has no frictionless backbone)."""
    if net.active.sum() > 0:
        return
    if net.nc == 0:
        raise ProbeInputError(f"{path}: no backbone contacts (no overlaps h > 0)")
    from .network import rattler_min_contacts

    k = rattler_min_contacts(net.dimension, net.frictional)
    law = "frictional" if net.frictional else "frictionless (mu = 0 or tangential none)"
    raise ProbeInputError(
        f"{path}: no backbone left: the {net.nc} touching pairs all go with the rattlers, "
        f"grains with fewer than {k} contacts being removed iteratively as the {law} "
        f"law requires (z = {2.0 * net.nc / net.n:.3f}); such a network carries no "
        "load and has no moduli"
    )
