"""Trajectories: frames appended to ``/trajectory`` of an HDF5 file.

Layout (F frames of N grains; everything SI)::

    /trajectory                    attrs dt (s), every (steps between frames), n
    /trajectory/time               (F,)      s
    /trajectory/step               (F,)      int, steps since the start of the run
    /trajectory/position           (F, N, 3) m
    /trajectory/velocity           (F, N, 3) m/s
    /trajectory/angular_velocity   (F, N, 3) rad/s
    /trajectory/contacts/offsets   (F+1,)    int, contacts of frame k are rows
                                             offsets[k]:offsets[k+1] of the arrays below
    /trajectory/contacts/pairs     (total, 2) int, i < j
    /trajectory/contacts/image     (total, 3) int
    /trajectory/contacts/normal_force      (total,)   N
    /trajectory/contacts/tangential_force  (total, 3) N
    /trajectory/contacts/overlap           (total,)   m
    /trajectory/wall_position      (F, W)    m, the planes of the walls (a run with walls)
    /trajectory/wall_force         (F, W)    N, the normal force on each wall

All datasets are chunked, compressed and resizable along their first axis.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import h5py
import numpy as np

if TYPE_CHECKING:  # the annotations only
    from openmm_gran.engine.simulation import Simulation
    from openmm_gran.state.state import Contacts

GROUP = "trajectory"
_CONTACT_FIELDS = {  # name: (trailing shape, dtype)
    "pairs": ((2,), np.int64),
    "image": ((3,), np.int64),
    "normal_force": ((), np.float64),
    "tangential_force": ((3,), np.float64),
    "overlap": ((), np.float64),
}


class TrajectoryWriter:
    """Append frames to ``/trajectory`` of ``target`` (an open h5py File/Group, or a path
    opened in append mode and closed by :meth:`close`).

    ``n``: number of grains; ``every``: steps between frames (stored as an attribute);
    ``dt``: time step (s); ``contacts``: also keep the ragged per-frame contact arrays;
    ``compression``: "gzip" (portable, default) or "lzf" (faster, h5py only) or None.
    """

    def __init__(
        self,
        target: str | Path | h5py.Group,
        n: int,
        every: int,
        dt: float,
        contacts: bool = True,
        compression: str | None = "gzip",
    ):
        self._own = None
        if isinstance(target, (str, Path)):
            self._own = h5py.File(target, "a")
            target = self._own
        if GROUP in target:
            raise ValueError(f"{target.file.filename}: /{GROUP} already exists")
        self.n = int(n)
        self.group = g = target.create_group(GROUP)
        g.attrs["dt"] = np.float64(dt)
        g.attrs["every"] = np.int64(every)
        g.attrs["n"] = np.int64(n)
        self._comp = dict(compression=compression)
        if compression == "gzip":
            self._comp.update(compression_opts=4, shuffle=True)
        rows = max(1, min(256, 2**16 // max(1, 3 * self.n)))
        g.create_dataset("time", shape=(0,), maxshape=(None,), dtype=np.float64, chunks=(1024,))
        g.create_dataset("step", shape=(0,), maxshape=(None,), dtype=np.int64, chunks=(1024,))
        for name in ("position", "velocity", "angular_velocity"):
            g.create_dataset(
                name,
                shape=(0, self.n, 3),
                maxshape=(None, self.n, 3),
                dtype=np.float64,
                chunks=(rows, self.n, 3),
                **self._comp,
            )
        self.contacts = bool(contacts)
        if self.contacts:
            c = g.create_group("contacts")
            c.create_dataset(
                "offsets", data=np.zeros(1, np.int64), maxshape=(None,), chunks=(1024,)
            )
            for name, (tail, dtype) in _CONTACT_FIELDS.items():
                c.create_dataset(
                    name,
                    shape=(0,) + tail,
                    maxshape=(None,) + tail,
                    dtype=dtype,
                    chunks=(max(1, 8192 // max(1, int(np.prod(tail)))),) + tail,
                    **self._comp,
                )

    @property
    def frames(self) -> int:
        return len(self.group["time"])

    def append(
        self,
        time: float,
        position: np.ndarray,
        velocity: np.ndarray | None = None,
        angular_velocity: np.ndarray | None = None,
        contacts: Contacts | dict | None = None,
        step: int | None = None,
        walls: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> int:
        """Add one frame; ``contacts`` is an object (or dict) with pairs (Nc, 2) and
        optionally image, normal_force, tangential_force, overlap. Returns the frame index.
        Frames of a 2D run (positions, velocities (N, 2), angular velocities (N,)) are
        stored in the 3D layout with z = 0 and the spin along z (docs/FORMATS.md 5.1)."""
        from openmm_gran.state.planar import embed_angular, embed_vectors

        g = self.group
        k = self.frames
        arrays = {"position": position, "velocity": velocity, "angular_velocity": angular_velocity}
        for name, a in arrays.items():
            a = np.zeros((self.n, 3)) if a is None else np.asarray(a, np.float64)
            if name == "angular_velocity" and a.shape == (self.n,):
                a = embed_angular(a)
            elif a.shape == (self.n, 2):
                a = embed_vectors(a)
            if a.shape != (self.n, 3):
                raise ValueError(f"trajectory {name} has shape {a.shape}, expected ({self.n}, 3)")
            arrays[name] = a
        for name, a in arrays.items():
            d = g[name]
            d.resize(k + 1, axis=0)
            d[k] = a
        g["time"].resize(k + 1, axis=0)
        g["time"][k] = float(time)
        g["step"].resize(k + 1, axis=0)
        g["step"][k] = k * int(g.attrs["every"]) if step is None else int(step)
        if self.contacts:
            self._append_contacts(contacts)
        if walls is not None:
            self._append_walls(k, *walls)
        return k

    def _append_walls(self, k: int, position, force) -> None:
        """Frame k of wall_position and wall_force (W,), the datasets made at the first
        frame that has walls (NaN in the frames before it)."""
        g = self.group
        position = np.asarray(position, np.float64).reshape(-1)
        force = np.asarray(force, np.float64).reshape(-1)
        w = len(position)
        for name, a in (("wall_position", position), ("wall_force", force)):
            if name not in g:
                g.create_dataset(
                    name, data=np.full((k, w), np.nan), maxshape=(None, w), chunks=(1024, max(w, 1))
                )
            d = g[name]
            d.resize(k + 1, axis=0)
            d[k] = a

    def append_sim(self, sim: Simulation, step: int | None = None) -> int:
        """Add a frame from an :class:`openmm_gran.engine.simulation.Simulation`."""
        contacts = sim.contacts() if self.contacts else None
        walls = None
        if len(getattr(sim, "wall_positions", lambda: ())()):
            walls = (sim.wall_positions(), sim.wall_forces())
        return self.append(
            sim.time,
            sim.positions(),
            sim.velocities(),
            sim.angular_velocities(),
            contacts,
            step=step,
            walls=walls,
        )

    def _append_contacts(self, contacts) -> None:
        c = self.group["contacts"]
        offsets = c["offsets"]
        start = int(offsets[-1])
        get = (
            contacts.get
            if isinstance(contacts, dict)
            else (lambda key: getattr(contacts, key, None))
        )
        pairs = (
            np.zeros((0, 2), np.int64)
            if contacts is None
            else np.asarray(get("pairs"), np.int64).reshape(-1, 2)
        )
        nc = len(pairs)
        for name, (tail, dtype) in _CONTACT_FIELDS.items():
            a = pairs if name == "pairs" else (None if contacts is None else get(name))
            a = (
                np.zeros((nc,) + tail, dtype)
                if a is None
                else np.asarray(a, dtype).reshape((nc,) + tail)
            )
            d = c[name]
            d.resize(start + nc, axis=0)
            if nc:
                d[start:] = a
        offsets.resize(len(offsets) + 1, axis=0)
        offsets[-1] = start + nc

    def flush(self) -> None:
        self.group.file.flush()

    def close(self) -> None:
        if self._own is not None:
            self._own.close()
            self._own = None


def _open(source):
    if isinstance(source, (str, Path)):
        if not Path(source).exists():
            raise FileNotFoundError(f"{source}: no such file")
        from openmm_gran.files.state_file import h5_errors

        with h5_errors(source):
            return h5py.File(source, "r"), True
    return source, False


def _damaged(source):
    """h5py errors of a damaged file -> one StateError naming the file (io.h5_errors)."""
    from openmm_gran.files.state_file import h5_errors

    name = source if isinstance(source, (str, Path)) else source.file.filename
    return h5_errors(name, f"/{GROUP}")


def n_frames(source: str | Path | h5py.Group) -> int:
    """Number of frames in /trajectory of a file (path or open h5py object)."""
    f, own = _open(source)
    try:
        return _count(f, source)
    finally:
        if own:
            f.close()


def _count(f, source) -> int:
    with _damaged(source):
        has = GROUP in f
    if not has:
        raise ValueError(f"{f.file.filename}: no /{GROUP} group")
    with _damaged(source):
        return len(f[GROUP]["time"])


def read_frame(source: str | Path | h5py.Group, k: int) -> dict:
    """Frame ``k`` (negative counts from the end) of /trajectory as a dict with time,
    step, position, velocity, angular_velocity and, when stored, ``contacts`` (a dict of
    pairs, image, normal_force, tangential_force, overlap for that frame)."""
    f, own = _open(source)
    try:
        nf = _count(f, source)
        kk = k + nf if k < 0 else k
        if not 0 <= kk < nf:
            raise IndexError(f"frame {k} out of range: the trajectory has {nf} frames")
        with _damaged(source):
            g = f[GROUP]
            out = {"time": float(g["time"][kk]), "dt": float(g.attrs.get("dt", np.nan))}
            if "step" in g:
                out["step"] = int(g["step"][kk])
            for name in ("position", "velocity", "angular_velocity"):
                if name in g:
                    out[name] = g[name][kk]
            if "contacts" in g:
                c = g["contacts"]
                a, b = (int(x) for x in c["offsets"][kk : kk + 2])
                out["contacts"] = {name: c[name][a:b] for name in _CONTACT_FIELDS if name in c}
            for name in ("wall_position", "wall_force"):
                if name in g:
                    out[name] = g[name][kk]
            return out
    finally:
        if own:
            f.close()


def copy_frames(
    group: h5py.Group, writer: TrajectoryWriter, start: int = 0, stop: int | None = None
) -> int:
    """Append frames ``start:stop`` of the ``/trajectory`` group ``group`` (an open h5py
    group in this layout) to ``writer``, exactly (float64 copies, steps and times
    included; contacts when both sides keep them). Returns the number of frames copied."""
    nf = len(group["time"])
    stop = nf if stop is None else min(int(stop), nf)
    start = int(start)
    if stop <= start:
        return 0
    sl = slice(start, stop)
    time_ = group["time"][sl]
    step = group["step"][sl] if "step" in group else None
    arrays = {name: group[name][sl] for name in ("position", "velocity", "angular_velocity")}
    walls = (
        (group["wall_position"][sl], group["wall_force"][sl]) if "wall_position" in group else None
    )
    have_c = writer.contacts and "contacts" in group
    if have_c:
        c = group["contacts"]
        offsets = c["offsets"][start : stop + 1]
        a, b = int(offsets[0]), int(offsets[-1])
        fields = {name: c[name][a:b] for name in _CONTACT_FIELDS if name in c}
    for k in range(stop - start):
        contacts = None
        if have_c:
            lo, hi = int(offsets[k]) - a, int(offsets[k + 1]) - a
            contacts = {name: v[lo:hi] for name, v in fields.items()}
        writer.append(
            time_[k],
            arrays["position"][k],
            arrays["velocity"][k],
            arrays["angular_velocity"][k],
            contacts,
            step=None if step is None else int(step[k]),
            walls=None if walls is None else (walls[0][k], walls[1][k]),
        )
    return stop - start
