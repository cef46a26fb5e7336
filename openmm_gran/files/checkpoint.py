"""Checkpoints of ``gran run`` that survive a kill (docs/FORMATS.md section 2b).

Layout, next to the output ``OUT.h5``, a directory ``OUT.checkpoint/``::

    OUT.checkpoint/state.h5          the state at the checkpoint (openmm-gran/state v1:
                                     positions, velocities, contact history, servo
                                     integral, frozen list) + group /checkpoint whose
                                     attributes are the run's parameters (input file and its
                                     SHA-256, steps, every, dt, platform, contacts) and its
                                     progress (steps done, frames and segments committed,
                                     run id, wall-clock time of the checkpoint)
    OUT.checkpoint/frames-000000.h5  the trajectory frames written since the previous
    OUT.checkpoint/frames-000001.h5  checkpoint (/trajectory layout of trajectory.py), one
    ...                              segment per checkpoint
    OUT.checkpoint/lock              held (flock) by the process running the checkpoint

Every file is written under a temporary name, fsynced, renamed into place (os.replace) and
its directory fsynced; the segment is committed before the state that counts it, so that
after a kill at any instant ``state.h5`` names only complete segments (a segment written
after the last state is an orphan, removed on resume). A run writes its checkpoints at
chunk boundaries of the engine (every ``Simulation.chunk`` steps, counted from the frame
boundaries), where an uninterrupted run's chunks also end, so that a resumed run takes the
same chunks, the same frames and the same times; at the
resumption, the engine continues from the bit-exact snapshot of :mod:`openmm_gran.engine.snapshot`
stored in state.h5 (candidate list in its order, unwrapped positions, forces, servo
integral), so that its neighbour-list rebuilds fall at the same steps and the trajectory
equals the uninterrupted run's to the last bit on a deterministic backend.

The protocols (``python -m protocols.assemble``, ``protocols.triaxial``) keep one file
``OUT.checkpoint.h5`` instead (:class:`StateCheckpoint`, FORMATS §2b): a state file with
the bit-exact engine snapshot, the command's parameters (group ``/checkpoint_params``), the
engine platform (root attribute ``checkpoint_platform``) and the driver's progress. That
progress is a typed record, a dataclass per driver (``RunProgress`` here,
``AssemblyProgress``, ``TriaxialProgress``, ``StressControlledProgress`` in the
protocols), written and read back generically from its fields (:func:`progress_extras`,
:func:`read_progress`): each field under the key its metadata names (:func:`stored`; by
default ``checkpoint_<field>``), so that the files written before the records existed
resume unchanged. Both kinds of checkpoint are written by :func:`commit_state`, timed by
:class:`Interval`, and compare their parameters with :func:`differences`.
"""

from __future__ import annotations

import dataclasses
import fcntl
import hashlib
import math
import os
import shutil
import time
import typing
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import h5py
import numpy as np

from openmm_gran.engine.snapshot import restore_snapshot, write_snapshot
from openmm_gran.files.state_file import (
    atomic_h5,
    fsync_path,
    read_state,
    remove_stale_temporaries,
    write_state,
)
from openmm_gran.files.trajectory import GROUP, TrajectoryWriter, copy_frames

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Callable, Iterable
    from typing import Any, TypeVar

    from openmm_gran.engine.simulation import Simulation
    from openmm_gran.state.state import State

    _T = TypeVar("_T")

FORMAT = "openmm-gran/run-checkpoint"
VERSION = 1

#: parameters that must be the same to resume (name: what the message calls it)
COMPATIBLE = {
    "input_sha256": "input file content",
    "steps": "--steps",
    "every": "--every",
    "dt_requested": "--dt",
    "platform": "platform",
    "contacts": "--no-contacts",
    "n": "number of grains",
}


class CheckpointError(Exception):
    """A checkpoint that cannot be used (the message names the file and the problem)."""


def checkpoint_dir(out: str | Path) -> Path:
    """``OUT.checkpoint/`` for ``OUT.h5`` (``OUT`` without a .h5 suffix: ``OUT.checkpoint``)."""
    out = Path(out)
    name = out.name[:-3] if out.name.endswith(".h5") else out.name
    return out.with_name(name + ".checkpoint")


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# ------------------------------------------------------------------ progress records
#: the key of a progress field whose metadata names none
PREFIX = "checkpoint_"


def stored(
    default: Any = dataclasses.MISSING,
    *,
    key: str | None = None,
    missing: Any = dataclasses.MISSING,
    none: Any = None,
    dump: Callable[[Any], Any] | None = None,
    load: Callable[[Any], Any] | None = None,
    default_factory: Any = dataclasses.MISSING,
) -> Any:
    """A field of a progress record, with how the checkpoint stores it: under ``key``
    (default ``checkpoint_<name>``); ``missing``: the value read when the file has no such
    key (default: the field's default); ``none``: the value that stands for None in the
    file (e.g. 0.0 for "no time step yet"); ``dump``/``load``: conversions of a value that
    is not a number, a string, a bool or an array (e.g. table rows)."""
    meta = {"key": key, "missing": missing, "none": none, "dump": dump, "load": load}
    return dataclasses.field(default=default, default_factory=default_factory, metadata=meta)


def not_stored(default: Any = None) -> Any:
    """A field of a progress record that the checkpoint does not store (e.g. the running
    Simulation)."""
    return dataclasses.field(default=default, metadata={"stored": False})


def _stored_fields(cls):
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.metadata.get("stored", True):
            yield f, f.metadata.get("key") or PREFIX + f.name, _base_type(hints[f.name])


def _base_type(hint):
    """float for ``float | None``, np.ndarray for ``np.ndarray | None`` ..."""
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    return (
        args[0]
        if typing.get_origin(hint) in (typing.Union, _UnionType) and len(args) == 1
        else hint
    )


_UnionType = type(int | None)


def progress_keys(cls: type) -> tuple:
    """The keys of the state extras a progress record class writes."""
    return tuple(key for _, key, _ in _stored_fields(cls))


def progress_extras(record: object) -> dict:
    """The state-extras items of a progress record (module doc): bools as 0/1, None as the
    field's ``none`` value (omitted if it has none), arrays as float arrays."""
    out = {}
    for f, key, kind in _stored_fields(type(record)):
        v, m = getattr(record, f.name), f.metadata
        if m.get("dump") is not None:
            v = m["dump"](v)
        elif v is None:
            v = m.get("none")
        elif kind in (bool, int):
            v = int(v)
        elif kind in (float, str):
            v = kind(v)
        elif kind is np.ndarray:
            v = np.asarray(v, float)
        if v is not None:
            out[key] = v
    return out


def stored_field(extras: dict, name: str, default: Any = None) -> Any:
    """The stored value of the progress field ``name`` in ``extras`` (as the file holds it,
    ``default`` when absent): what a driver checks before reading its whole record, such
    as the stage a checkpoint was written in."""
    v = extras.get(PREFIX + name, default)
    return v.decode() if isinstance(v, bytes) else v


def read_progress(cls: type[_T], extras: dict, pop: bool = True, **given: Any) -> _T:
    """The progress record of class ``cls`` stored in ``extras`` (its keys removed with
    ``pop``); ``given``: fields not read from the file."""
    values = {}
    for f, key, kind in _stored_fields(cls):
        m = f.metadata
        if key not in extras:
            miss = m.get("missing", dataclasses.MISSING)
            if miss is not dataclasses.MISSING:
                values[f.name] = miss
            continue
        v = extras.pop(key) if pop else extras[key]
        if m.get("load") is not None:
            v = m["load"](v)
        elif kind is bool:
            v = bool(int(v))
        elif kind in (int, float, str):
            v = kind(v.decode() if isinstance(v, bytes) else v)
        elif kind is np.ndarray:
            v = np.asarray(v, float)
        none = m.get("none")
        values[f.name] = (
            None if none is not None and not isinstance(v, np.ndarray) and v == none else v
        )
    values.update(given)
    return cls(**values)


@dataclass
class RunProgress:
    """Where a ``gran run`` is, as its checkpoint's ``/checkpoint`` attributes store it:
    the steps done, the frames and segments committed, the Unix time it was written."""

    done: int = stored(0, key="done")
    frames: int = stored(0, key="frames")
    segments: int = stored(0, key="segments")
    written: float = stored(0.0, key="written")


# ------------------------------------------------------------------ shared pieces
def commit_state(
    path: str | Path,
    state: State,
    sim: Simulation | None = None,
    group: str | None = None,
    attrs: dict | None = None,
) -> None:
    """Write the checkpoint file ``path`` kill-safe (temporary file, fsync, rename, fsync
    of the directory): ``state``, the bit-exact engine snapshot of ``sim`` when given, and
    ``attrs`` as the attributes of the group ``group`` (None values as NaN)."""
    with atomic_h5(path, overwrite=True, durable=True) as f:
        write_state(f, state)
        if sim is not None:
            write_snapshot(f, sim)
        if group is not None:
            g = f.create_group(group)
            for k, v in (attrs or {}).items():
                g.attrs[k] = np.nan if v is None else v


class Interval:
    """Wall-clock cadence of a checkpoint: :meth:`due` when ``seconds`` (s of wall time)
    have passed since the start or the last :meth:`mark`."""

    def __init__(self, seconds: float):
        self.seconds = float(seconds)
        self._last = time.monotonic()

    def due(self) -> bool:
        return time.monotonic() - self._last >= self.seconds

    def mark(self) -> None:
        self._last = time.monotonic()


def show(v: Any) -> str:
    """A parameter value as a message shows it."""
    if v is None:
        return "(absent)"
    if isinstance(v, bytes):
        v = v.decode()
    a = np.asarray(v)
    return str(a.tolist()) if a.ndim else repr(a.item() if a.dtype != object else v)


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if a is None or b is None:
        return a is None and b is None
    return np.shape(a) == np.shape(b) and bool(np.all(np.asarray(a) == np.asarray(b)))


def differences(
    saved: dict,
    current: dict,
    keys: Iterable[str] | None = None,
    label: Callable[[str], str] | None = None,
    shown: Callable[[str, Any], str] | None = None,
) -> list:
    """``"name: A at the checkpoint, B now"`` for each parameter of ``keys`` (default:
    all of both) that differs; ``label(key)`` names it, ``shown(key, value)`` shows it."""
    label = label or (lambda k: k)
    shown = shown or (lambda k, v: show(v))
    keys = sorted(set(saved) | set(current)) if keys is None else keys
    return [
        f"{label(k)}: {shown(k, saved.get(k))} at the checkpoint, {shown(k, current.get(k))} now"
        for k in keys
        if not _same(saved.get(k), current.get(k))
    ]


def _shown_run_param(key, v) -> str:
    """A ``gran run`` parameter as its --resume refusal shows it."""
    if key == "dt_requested":
        return (
            "the default" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v!r} s"
        )
    if key == "contacts":
        return "contacts kept" if v else "--no-contacts"
    if key == "input_sha256":
        return f"sha256 {str(v)[:12]}..."
    return f"{v}"


class RunCheckpoint:
    """The checkpoint directory of one ``gran run`` output (module doc)."""

    def __init__(self, out: str | Path):
        self.out = Path(out)
        self.dir = checkpoint_dir(out)
        self.state_path = self.dir / "state.h5"
        self.segments = 0  # segments committed
        self.frames = 0  # frames committed in segments
        self.params: dict = {}
        self._lock_fd = None

    # -------------------------------------------------------------- inspection
    def exists(self) -> bool:
        return self.dir.exists()

    def segment_path(self, k: int) -> Path:
        return self.dir / f"frames-{k:06d}.h5"

    def read_params(self) -> dict:
        """The /checkpoint attributes of state.h5 (CheckpointError if unreadable)."""
        if not self.state_path.exists():
            raise CheckpointError(
                f"{self.dir}: holds no state.h5 (killed before its first checkpoint completed)"
            )
        try:
            with h5py.File(self.state_path, "r") as f:
                if "checkpoint" not in f:
                    raise CheckpointError(f"{self.state_path}: no /checkpoint group")
                a = dict(f["checkpoint"].attrs)
        except OSError as e:
            raise CheckpointError(f"{self.state_path}: unreadable ({e})") from None
        out = {}
        for k, v in a.items():
            if isinstance(v, bytes):
                v = v.decode()
            elif isinstance(v, np.generic):
                v = v.item()
            out[k] = v
        if out.get("format") != FORMAT:
            raise CheckpointError(
                f"{self.state_path}: format {out.get('format')!r}, expected {FORMAT!r}"
            )
        return out

    def describe(self) -> str:
        try:
            p = self.read_params()
        except CheckpointError as e:
            return str(e)
        when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(float(p["written"])))
        return f"step {p['done']} of {p['steps']}, {p['frames']} frames, written {when}"

    def mismatches(self, saved: dict, current: dict) -> list[str]:
        """Human-readable differences of the parameters that must agree to resume."""
        return differences(saved, current, COMPATIBLE, COMPATIBLE.get, _shown_run_param)

    # -------------------------------------------------------------- locking
    def lock(self) -> None:
        """Create the directory and hold its lock (CheckpointError if another live
        process holds it). Released when the process ends, however it ends."""
        self.dir.mkdir(exist_ok=True)
        fd = os.open(self.dir / "lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise CheckpointError(
                f"{self.dir}: another running process holds this "
                "checkpoint (lock); wait for it or stop it"
            ) from None
        self._lock_fd = fd

    def unlock(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    # -------------------------------------------------------------- writing
    def start(self, params: dict) -> None:
        """A fresh checkpoint for a run with ``params`` (the directory must not hold one)."""
        self.lock()
        self.params = dict(params, format=FORMAT, version=VERSION, run_id=uuid.uuid4().hex)
        self.segments = 0
        self.frames = 0

    def save(self, sim: Simulation, group: h5py.Group, done: int) -> None:
        """Commit the frames of the trajectory ``group`` (an open /trajectory group) not yet
        in a segment, then the state of ``sim`` (after ``done`` steps) with its bit-exact
        engine snapshot (:mod:`openmm_gran.engine.snapshot`)."""
        state = sim.state()
        nf = len(group["time"])
        if nf > self.frames:
            a = group.attrs
            with atomic_h5(self.segment_path(self.segments), overwrite=True, durable=True) as f:
                w = TrajectoryWriter(
                    f, int(a["n"]), int(a["every"]), float(a["dt"]), contacts="contacts" in group
                )
                w.group.attrs["first_frame"] = np.int64(self.frames)
                copy_frames(group, w, self.frames, nf)
            self.segments += 1
            self.frames = nf
        progress = RunProgress(int(done), self.frames, self.segments, float(time.time()))
        commit_state(
            self.state_path,
            state,
            sim,
            "checkpoint",
            dict(self.params, **progress_extras(progress)),
        )

    # -------------------------------------------------------------- resuming
    def resume(self, log: Callable[[str], None] | None = None) -> tuple[State, dict]:
        """Lock, clean and read the checkpoint: returns (state, params). Orphan segments
        (committed after the last state) and temporary files of killed writes inside the
        directory are removed."""
        self.lock()
        p = self.read_params()
        for name in ("state.h5",):
            remove_stale_temporaries(self.dir / name, log)
        progress = read_progress(RunProgress, dict(p))
        self.segments, self.frames = progress.segments, progress.frames
        for seg in sorted(self.dir.glob("frames-*.h5")):
            try:
                k = int(seg.stem.split("-")[1])
            except (IndexError, ValueError):
                continue
            if k >= self.segments:
                seg.unlink()
                if log is not None:
                    log(f"removed {seg}: frames written after the last complete checkpoint")
        for k in range(self.segments + 1):
            remove_stale_temporaries(self.segment_path(k), log)
        for k in range(self.segments):
            if not self.segment_path(k).exists():
                raise CheckpointError(
                    f"{self.dir}: segment {self.segment_path(k).name} of the checkpoint is missing"
                )
        try:
            with h5py.File(self.state_path, "r") as f:
                state = read_state(f, name=str(self.state_path))
        except OSError as e:
            raise CheckpointError(f"{self.state_path}: unreadable ({e})") from None
        state.extras.pop("checkpoint", None)
        p = {
            k: (None if isinstance(v, float) and math.isnan(v) and k == "dt_requested" else v)
            for k, v in p.items()
        }
        self.params = {k: v for k, v in p.items() if k not in progress_keys(RunProgress)}
        return state, p

    def restore_engine(self, sim: Simulation) -> None:
        """Continue ``sim`` (made from the checkpoint's state) with the exact engine data
        of the checkpoint."""
        restore_snapshot(sim, self.state_path)

    def restore_frames(self, writer: TrajectoryWriter) -> int:
        """Append the committed frames to ``writer``; returns how many."""
        n = 0
        for k in range(self.segments):
            with h5py.File(self.segment_path(k), "r") as f:
                n += copy_frames(f[GROUP], writer)
        if n != self.frames:
            raise CheckpointError(
                f"{self.dir}: the segments hold {n} frames, the state counts {self.frames}"
            )
        return n

    def remove(self) -> None:
        self.unlock()
        shutil.rmtree(self.dir, ignore_errors=True)
        fsync_path(self.dir.parent if str(self.dir.parent) else ".")


# ------------------------------------------------------------------ the protocols' file
def checkpoint_file(out: str | Path) -> Path:
    """``OUT.checkpoint.h5`` for ``OUT.h5``: the protocols' checkpoint (module doc)."""
    out = Path(out)
    name = out.name[:-3] if out.name.endswith(".h5") else out.name
    return out.with_name(name + ".checkpoint.h5")


def param_attr(v: Any) -> Any:
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    if isinstance(v, (list, tuple)):
        return np.asarray(v, float)
    return v


class StateCheckpoint:
    """A state file next to the output, rewritten every ``interval`` seconds of wall
    time (and on demand), from which ``--resume`` continues. The progress stored with it
    is a progress record (a dataclass of :func:`stored` fields), a dict of state extras,
    or a callable returning either. Removed when the run completes.

    Each write goes to a temporary file that is fsynced and renamed into place
    (:func:`commit_state`), so that after a kill at any instant (SIGKILL included) the
    file holds the last complete checkpoint. ``params`` (a dict of the command's
    parameters: numbers, strings, lists of numbers) are stored in the group
    ``/checkpoint_params`` and :meth:`load` refuses a checkpoint made with other ones;
    the engine platform that ran it is stored too (:meth:`check_platform`). Refusals
    raise ``error`` (a subclass may name its own exception)."""

    error = CheckpointError

    def __init__(
        self,
        out: str | Path,
        interval: float = 60.0,
        enabled: bool = True,
        params: dict | None = None,
    ):
        self.path = checkpoint_file(out)
        self.interval = float(interval)
        self.enabled = enabled
        self.params = {k: param_attr(v) for k, v in (params or {}).items() if v is not None}
        self._clock = Interval(self.interval)
        self.written = 0
        self.loaded_platform = None

    def __call__(
        self, sim: Simulation, progress: object | None = None, force: bool = False
    ) -> None:
        """Write the checkpoint of ``sim`` with ``progress`` if ``force`` or due."""
        if not self.enabled or not (force or self._clock.due()):
            return
        state = sim.state()
        state.extras["checkpoint_platform"] = str(sim.platform)
        self.save(state, progress, sim=sim)

    def save(
        self, state: State, progress: object | None = None, sim: Simulation | None = None
    ) -> None:
        """Write ``state`` (with ``progress``); with ``sim``, also the bit-exact engine
        snapshot of the Simulation it is the state of (openmm_gran.engine.snapshot)."""
        if not self.enabled:
            return
        progress = progress() if callable(progress) else progress
        if dataclasses.is_dataclass(progress):
            progress = progress_extras(progress)
        state.extras.update(progress or {})
        if self.params:
            state.extras["checkpoint_params"] = dict(self.params)
        state.validate()
        commit_state(self.path, state, sim)
        self._clock.mark()
        self.written += 1

    def restore(self, sim: Simulation, log: Callable[[str], None] | None = None) -> None:
        """Continue ``sim``, just made from the loaded checkpoint state, with the exact
        engine data of the checkpoint when it has them (a checkpoint written between
        stages holds a state only, from which the uninterrupted run also made a new
        Simulation)."""
        from openmm_gran.engine.snapshot import has_snapshot

        self.check_platform(sim)
        if has_snapshot(self.path):
            restore_snapshot(sim, self.path)

    def load(self) -> State:
        """The state of the checkpoint, its parameters checked against ``params``."""
        from openmm_gran.files.state_file import load_state

        if not self.path.exists():
            raise self.error(f"{self.path}: no checkpoint to resume from")
        state = load_state(self.path)
        saved = state.extras.pop("checkpoint_params", None) or {}
        problems = differences(saved, self.params) if self.params else []
        if problems:
            raise self.error(
                f"{self.path}: cannot resume with other parameters: "
                + "; ".join(problems)
                + ". Rerun the original command "
                "with --resume, or pass --overwrite to start afresh"
            )
        self.loaded_platform = state.extras.pop("checkpoint_platform", None)
        return state

    def check_platform(self, sim: Simulation) -> None:
        """Refuse to continue a checkpoint on another engine platform than the one that
        wrote it (the round-off, hence the trajectory, would differ)."""
        if self.loaded_platform is not None and str(self.loaded_platform) != sim.platform:
            raise self.error(
                f"{self.path}: the checkpoint was computed on "
                f"{self.loaded_platform}, this run would use {sim.platform}; "
                f"pass --platform {self.loaded_platform} to resume it"
            )

    def remove(self) -> None:
        if self.path.exists():
            self.path.unlink()
