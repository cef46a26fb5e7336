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
resumption, the engine continues from the bit-exact snapshot of :mod:`openmm_gran.snapshot`
stored in state.h5 (candidate list in its order, unwrapped positions, forces, servo
integral), so that its neighbour-list rebuilds fall at the same steps and the trajectory
equals the uninterrupted run's to the last bit on a deterministic backend.
"""
from __future__ import annotations

import fcntl
import hashlib
import math
import os
import shutil
import time
import uuid
from pathlib import Path

import h5py
import numpy as np

from .snapshot import restore_snapshot, write_snapshot
from .io import atomic_h5, fsync_path, read_state, remove_stale_temporaries, write_state
from .trajectory import GROUP, TrajectoryWriter, copy_frames

FORMAT = "openmm-gran/run-checkpoint"
VERSION = 1

#: parameters that must be the same to resume (name: what the message calls it)
COMPATIBLE = {"input_sha256": "input file content", "steps": "--steps", "every": "--every",
              "dt_requested": "--dt", "platform": "platform", "contacts": "--no-contacts",
              "n": "number of grains"}


class CheckpointError(Exception):
    """A checkpoint that cannot be used (the message names the file and the problem)."""


def checkpoint_dir(out) -> Path:
    """``OUT.checkpoint/`` for ``OUT.h5`` (``OUT`` without a .h5 suffix: ``OUT.checkpoint``)."""
    out = Path(out)
    name = out.name[:-3] if out.name.endswith(".h5") else out.name
    return out.with_name(name + ".checkpoint")


def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class RunCheckpoint:
    """The checkpoint directory of one ``gran run`` output (module doc)."""

    def __init__(self, out):
        self.out = Path(out)
        self.dir = checkpoint_dir(out)
        self.state_path = self.dir / "state.h5"
        self.segments = 0          # segments committed
        self.frames = 0            # frames committed in segments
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
            raise CheckpointError(f"{self.dir}: holds no state.h5 (killed before its first "
                                  "checkpoint completed)")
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
            raise CheckpointError(f"{self.state_path}: format {out.get('format')!r}, "
                                  f"expected {FORMAT!r}")
        return out

    def describe(self) -> str:
        try:
            p = self.read_params()
        except CheckpointError as e:
            return str(e)
        when = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(float(p["written"])))
        return (f"step {p['done']} of {p['steps']}, {p['frames']} frames, written {when}")

    def mismatches(self, saved: dict, current: dict) -> list[str]:
        """Human-readable differences of the parameters that must agree to resume."""
        out = []
        for key, label in COMPATIBLE.items():
            a, b = saved.get(key), current.get(key)
            if isinstance(a, float) and isinstance(b, float) and math.isnan(a) \
                    and math.isnan(b):
                continue
            if a != b:
                if key == "dt_requested":
                    a = "the default" if a is None or (isinstance(a, float) and
                                                       math.isnan(a)) else f"{a!r} s"
                    b = "the default" if b is None or (isinstance(b, float) and
                                                       math.isnan(b)) else f"{b!r} s"
                elif key == "contacts":
                    a, b = ("contacts kept" if a else "--no-contacts",
                            "contacts kept" if b else "--no-contacts")
                elif key == "input_sha256":
                    a, b = f"sha256 {str(a)[:12]}...", f"sha256 {str(b)[:12]}..."
                out.append(f"{label}: {a} at the checkpoint, {b} now")
        return out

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
            raise CheckpointError(f"{self.dir}: another running process holds this "
                                  "checkpoint (lock); wait for it or stop it") from None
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

    def save(self, sim, group, done: int) -> None:
        """Commit the frames of the trajectory ``group`` (an open /trajectory group) not yet
        in a segment, then the state of ``sim`` (after ``done`` steps) with its bit-exact
        engine snapshot (:mod:`openmm_gran.snapshot`)."""
        state = sim.state()
        nf = len(group["time"])
        if nf > self.frames:
            a = group.attrs
            with atomic_h5(self.segment_path(self.segments), overwrite=True,
                           durable=True) as f:
                w = TrajectoryWriter(f, int(a["n"]), int(a["every"]), float(a["dt"]),
                                     contacts="contacts" in group)
                w.group.attrs["first_frame"] = np.int64(self.frames)
                copy_frames(group, w, self.frames, nf)
            self.segments += 1
            self.frames = nf
        with atomic_h5(self.state_path, overwrite=True, durable=True) as f:
            write_state(f, state)
            write_snapshot(f, sim)
            g = f.create_group("checkpoint")
            for k, v in self.params.items():
                g.attrs[k] = np.nan if v is None else v
            g.attrs["done"] = np.int64(done)
            g.attrs["frames"] = np.int64(self.frames)
            g.attrs["segments"] = np.int64(self.segments)
            g.attrs["written"] = float(time.time())

    # -------------------------------------------------------------- resuming
    def resume(self, log=None):
        """Lock, clean and read the checkpoint: returns (state, params). Orphan segments
        (committed after the last state) and temporary files of killed writes inside the
        directory are removed."""
        self.lock()
        p = self.read_params()
        for name in ("state.h5",):
            remove_stale_temporaries(self.dir / name, log)
        self.segments = int(p["segments"])
        self.frames = int(p["frames"])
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
                raise CheckpointError(f"{self.dir}: segment {self.segment_path(k).name} of "
                                      "the checkpoint is missing")
        try:
            with h5py.File(self.state_path, "r") as f:
                state = read_state(f, name=str(self.state_path))
        except OSError as e:
            raise CheckpointError(f"{self.state_path}: unreadable ({e})") from None
        state.extras.pop("checkpoint", None)
        p = {k: (None if isinstance(v, float) and math.isnan(v) and k == "dt_requested"
                 else v) for k, v in p.items()}
        self.params = {k: v for k, v in p.items()
                       if k not in ("done", "frames", "segments", "written")}
        return state, p

    def restore_engine(self, sim) -> None:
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
            raise CheckpointError(f"{self.dir}: the segments hold {n} frames, the state "
                                  f"counts {self.frames}")
        return n

    def remove(self) -> None:
        self.unlock()
        shutil.rmtree(self.dir, ignore_errors=True)
        fsync_path(self.dir.parent if str(self.dir.parent) else ".")
