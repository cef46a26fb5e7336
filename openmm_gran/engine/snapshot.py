"""Bit-exact snapshots of a running Simulation, for checkpoints.

A state file (docs/FORMATS.md section 1) restarts a run *physically* exactly: a Simulation
made from it builds a new neighbour list, wraps the positions into the cell and rebuilds
the contact forces from the stored normal and tangential parts, which changes the order of
the floating-point sums and the round-off; in a sheared, servo-controlled sample that
round-off grows to ~1e-11 of the cell over a hundred thousand steps. A checkpoint stores,
next to the state, the engine's complete mutable data (the backend's
:class:`~openmm_gran.engine.backends.base.Dynamics`: unwrapped positions, velocities, the last
forces and torques, the candidate list in its order with its contact forces and branch
vectors, the positions and cell at the last build, time, step, energy book-keeping, the
walls' positions, velocities and (grain, wall) history; the servo integrals (cell,
walls), the strain rates of the last chunk, the frozen list), so that a resumed
run continues with the very same numbers: the same neighbour-list rebuilds at the same
steps, and a final state equal to an uninterrupted run's to the last bit on a
deterministic backend (Numba with one thread; OpenMM Reference/CPU/CUDA where their
kernels are deterministic).

The snapshot is the HDF5 group ``/engine_snapshot`` of a checkpoint (the state reader
skips it). Every field of Dynamics is stored generically (arrays as datasets, numbers as
attributes, dataclass fields such as the pair constants as sub-groups), so the layout
follows the engine's. It is only ever read by the same version of the code that wrote it
for the same run; a snapshot that does not fit the Simulation (other N, other platform,
other time step, another step) raises SnapshotError and the caller falls back on the
state file.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import h5py
import numpy as np

from openmm_gran.engine.backends.base import Dynamics

if TYPE_CHECKING:  # the annotations only
    from pathlib import Path

    from openmm_gran.engine.simulation import Simulation

GROUP = "engine_snapshot"


class SnapshotError(Exception):
    """A snapshot that cannot be restored into this Simulation."""


def _write_obj(g: h5py.Group, obj) -> None:
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            _write_obj(g.create_group(f.name), v)
        elif isinstance(v, dict):
            sub = g.create_group(f.name)
            sub.attrs["__dict__"] = 1
            for k, x in v.items():
                if isinstance(x, np.ndarray):
                    sub.create_dataset(str(k), data=x)
                elif isinstance(x, (bool, int, float, np.generic)):
                    sub.attrs[str(k)] = x
                else:
                    raise SnapshotError(
                        f"cannot store Dynamics.extras[{k!r}] of type {type(x).__name__}"
                    )
        elif isinstance(v, np.ndarray):
            g.create_dataset(f.name, data=v)
        elif isinstance(v, (bool, int, float, np.generic)):
            g.attrs[f.name] = v
        else:
            raise SnapshotError(f"cannot store Dynamics field {f.name} of type {type(v).__name__}")


def _read_obj(g: h5py.Group, cls):
    kw = {}
    for f in dataclasses.fields(cls):
        if f.name in g and isinstance(g[f.name], h5py.Group):
            sub = g[f.name]
            if "__dict__" in sub.attrs:
                kw[f.name] = {
                    **{k: v[()] for k, v in sub.items()},
                    **{k: _scalar(v) for k, v in sub.attrs.items() if k != "__dict__"},
                }
            else:
                kw[f.name] = _read_obj(sub, _field_type(cls, f))
        elif f.name in g:
            kw[f.name] = g[f.name][()]
        elif f.name in g.attrs:
            kw[f.name] = _scalar(g.attrs[f.name])
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise SnapshotError(f"snapshot lacks {cls.__name__}.{f.name}")
    return cls(**kw)


def _field_type(cls, f):
    import typing

    hints = typing.get_type_hints(cls)
    return hints[f.name]


def _scalar(v):
    return v.item() if isinstance(v, np.generic) else v


def write_snapshot(root: h5py.Group, sim: Simulation) -> None:
    """Store the engine data of ``sim`` in ``root/engine_snapshot``."""
    g = root.create_group(GROUP)
    d = sim.backend.pull()
    _write_obj(g.create_group("dynamics"), d)
    g.attrs["platform"] = str(sim.platform)
    g.attrs["dt"] = float(sim.dt)
    g.attrs["n"] = np.int64(len(d.x))
    g.attrs["rebuilds"] = np.int64(sim.rebuilds)
    g.create_dataset("servo_integral", data=np.asarray(sim._servo_integral, float))
    g.create_dataset("strain_rate", data=np.asarray(sim._strain_rate, float))
    g.create_dataset("reference_lengths", data=np.asarray(sim.reference_lengths, float))
    # the walls' servo (their positions, velocities and history are Dynamics fields)
    g.create_dataset("wall_integral", data=np.asarray(sim._wall_integral, float))
    if sim._frozen is not None:
        fi, fj, fimg = sim._frozen
        f = g.create_group("frozen")
        f.create_dataset("i", data=fi)
        f.create_dataset("j", data=fj)
        f.create_dataset("image", data=fimg)


def has_snapshot(path: str | Path) -> bool:
    with h5py.File(path, "r") as f:
        return GROUP in f


def restore_snapshot(sim: Simulation, path: str | Path) -> None:
    """Replace the engine data of ``sim`` (just made from the state of the same checkpoint
    file ``path``) by the snapshot stored there. SnapshotError if it does not fit."""
    with h5py.File(path, "r") as f:
        if GROUP not in f:
            raise SnapshotError(f"{path}: no /{GROUP}")
        g = f[GROUP]
        if str(_scalar(g.attrs["platform"])) != sim.platform:
            raise SnapshotError(
                f"{path}: snapshot of platform {g.attrs['platform']}, the run uses {sim.platform}"
            )
        if float(g.attrs["dt"]) != sim.dt:
            raise SnapshotError(
                f"{path}: snapshot with time step {g.attrs['dt']} s, the run uses {sim.dt} s"
            )
        now = sim.backend.pull()
        d = _read_obj(g["dynamics"], Dynamics)
        if len(d.x) != len(now.x) or d.step != now.step:
            raise SnapshotError(
                f"{path}: snapshot of {len(d.x)} grains at step {d.step} "
                f"does not fit a run of {len(now.x)} at step {now.step}"
            )
        servo = g["servo_integral"][()]
        rate = g["strain_rate"][()]
        ref = g["reference_lengths"][()]
        frozen = None
        if "frozen" in g:
            fr = g["frozen"]
            frozen = (fr["i"][()], fr["j"][()], fr["image"][()])
        rebuilds = int(g.attrs["rebuilds"])
        wall_integral = g["wall_integral"][()] if "wall_integral" in g else None
    sim.backend.push(d)
    sim._servo_integral = servo
    sim._strain_rate = rate
    sim.reference_lengths = ref
    sim._frozen = frozen
    sim.rebuilds = rebuilds
    if wall_integral is not None:
        sim._wall_integral = wall_integral
