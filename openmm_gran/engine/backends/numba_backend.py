"""Fast CPU backend: the time step of docs/ENGINE.md compiled with Numba, double precision.

Layout. At every `push` (start, neighbour-list rebuild, impulses ...) the backend copies
the state into its own arrays: grains in a spatial (Morton) order of cells of about one
interaction range (`neighbors.spatial_order`) of their positions at the last list build (so
that a resumed checkpoint sums in the order of the uninterrupted run), pairs sorted by their first
then second grain in that order, indices as uint32 and images as int8 when they fit. Neighbouring
grains then sit close in memory, whatever the order of the file. `pull` copies the state back into
the engine's `Dynamics` in its own order (only when steps ran since the last pull), so the
engine never sees the permutation.

Threads: the pass over the pairs and the pass over the grains are split over numba's threads
when asked (``threads`` argument, or the environment variable OPENMM_GRAN_THREADS) and the
system has at least PARALLEL_MIN_PAIRS candidate pairs: each thread takes a segment of the
pairs cut between grains. Every pair and every grain is computed on its own and the sums per
grain run in a fixed order, so that any number of threads gives bit for bit the same run.
The default is one thread: on a 2-core machine shared with other work, two threads can be
slower than one (they wait for each other).

It reproduces the OpenMM custom-force backend to round-off (tests/test_openmm_backend.py)
and also keeps the energy book-keeping (dissipation, work of the cell) that the energy
balance test checks.

Where the time goes (dense glass beads at 100 kPa, 4.4 candidate pairs per grain, 69 % in
contact; docs/ARCHITECTURE.md, "Numba step: where the time goes", and docs/PERFORMANCE.md):
the SIMD pass over the pairs is about 17-23 ns per pair-step (75-100 ns per particle-step);
the pairs are taken in chunks of `numba_kernel.CHUNK` and each chunk is summed per grain
while it is in the cache, so that the per-pair torques and energy terms never go to memory
(the two-pass step before issue 23 wrote and re-read 64 bytes per pair: at N = 32000 its
per-step traffic no longer fitted the cache). The velocity-Verlet pass is about 10 ns per
particle-step. A list rebuild (cell list, history carried over by the engine, the spatial
order and the CSR here) costs 2 ms at N = 500, 14 to 20 ms at N = 4000, 100 to 160 ms at
N = 32000 (about 30 steps), and is rare in dense states.
"""

from __future__ import annotations

import os

import numba as nb
import numpy as np

from openmm_gran.engine.backends.base import ROLLING_KEY, TWIST_KEY, Backend, Dynamics, Static
from openmm_gran.engine.backends.numba_kernel import CHUNK, kernel
from openmm_gran.engine.neighbors import spatial_order

#: below this many candidate pairs the contact pass runs on one thread
PARALLEL_MIN_PAIRS = 8000
_CONSTS = ("hertz", "alpha_t", "mstar", "ri", "rj", "cap_force", "cap_a", "cap_rupture")


class NumbaBackend(Backend):
    """CPU backend compiled with Numba (double precision)."""

    name = "Numba"
    precision = "double"
    tracks_energy = True

    def __init__(self, static: Static, threads: int | None = None, fused: bool | None = None):
        super().__init__(static)
        self._dyn: Dynamics | None = None
        self._stale = False
        env = os.environ.get("OPENMM_GRAN_THREADS")
        self.threads = min(int(threads or env or 1), nb.config.NUMBA_NUM_THREADS)
        #: the j-side sums in the pass over the pairs (one segment) or gathered after it
        #: (numba_kernel._advance); None: in the pass exactly when one thread runs (both
        #: give the same bits)
        self.fused = fused
        #: pairs per chunk of the one-pass step (numba_kernel.CHUNK)
        self.chunk = CHUNK

    def push(self, dyn: Dynamics) -> None:
        """Take the state: copy it into the backend's spatial order (see module doc)."""
        self._dyn = dyn
        self._stale = False
        s = self.static
        n = len(dyn.x)
        cell = 2.0 * float(s.radius.max()) + s.skin if n else 1.0
        # the order of the positions at the last list build (not the current ones): every
        # push between two builds (a checkpoint restored, impulses, a friction change) then
        # gives the same order, hence the same sums, as the push at the build itself
        g = spatial_order(dyn.build_x, dyn.build_lengths, cell)
        inv = np.empty(n, np.int64)
        inv[g] = np.arange(n)
        pi, pj = inv[dyn.pi], inv[dyn.pj]
        p = np.argsort(pi * max(n, 1) + pj, kind="stable")  # by (pi, pj)
        pinv = np.empty(len(p), np.int64)
        pinv[p] = np.arange(len(p))
        itype = np.uint32 if n < 2**32 - 1 else np.uint64  # unsigned: see numba_kernel
        img = np.take(dyn.img, p, axis=0)
        if len(img) == 0 or np.abs(img).max() < 127:
            img = img.astype(np.int8)
        # arrays of pairs by component, (3, P): unit-stride rows for the SIMD pair pass
        rows = lambda a: np.ascontiguousarray(np.take(a, p, axis=0).T)  # noqa: E731
        self._ginv, self._pinv = inv, pinv
        take = lambda a, idx: np.ascontiguousarray(np.take(a, idx, axis=0))  # noqa: E731
        self._x = take(dyn.x, g)
        self._v = take(dyn.v, g)
        self._w = take(dyn.w, g)
        self._force = take(dyn.force, g)
        self._torque = take(dyn.torque, g)
        self._build_x = take(dyn.build_x, g)
        self._mass = take(s.mass, g)
        self._inertia = take(s.inertia, g)
        self._fixed = take(s.fixed, g)
        self._pi = np.take(pi, p).astype(itype)
        self._pj = np.take(pj, p).astype(itype)
        self._img = np.ascontiguousarray(img.T)
        self._fc = rows(dyn.fc)
        self._rb = rows(dyn.rb)
        self._consts = [take(getattr(dyn.consts, k), p) for k in _CONSTS]
        # the kernel reads the radii per grain, not per pair (numba_kernel._pairs)
        self._rad = take(np.asarray(s.radius, float), g)
        if not (
            np.array_equal(self._consts[3], self._rad[self._pi])
            and np.array_equal(self._consts[4], self._rad[self._pj])
        ):
            raise RuntimeError("pair constants ri, rj differ from the grains' radii")
        self._rt = _rolling_rows(dyn, s, p)
        self._csr = None  # the pairs of every grain, built at the first step
        # [energy stored in the contacts, mu] at the end of the last call: NaN, the arrays
        # are new (numba_kernel._advance)
        self._stored = np.full(2, np.nan)
        self._push_walls(dyn, g, take)

    def _push_walls(self, dyn: Dynamics, g, take) -> None:
        """The walls' arrays in the backend's grain order (numba_walls)."""
        ws = self.static.walls
        self._use_walls = ws is not None and ws.active
        nw = 0 if ws is None else len(ws.axis)
        n = len(dyn.x)
        if ws is None:
            z = np.zeros((n, 0))
            self._wall_args = (
                np.zeros(3),
                np.zeros(0, np.int64),
                np.zeros(0),
                np.zeros(0),
                np.zeros(0),
                np.zeros((n, 0, 3)),
                np.zeros((n, 0, 3)),
                *([z] * 7),
            )
            return
        wfc = np.asarray(dyn.wall_fc, float).reshape(n, nw, 3)
        wrb = np.asarray(dyn.wall_rb, float).reshape(n, nw, 3)
        self._wall_args = (
            np.asarray(ws.gravity, float),
            np.asarray(ws.axis, np.int64),
            np.asarray(ws.side, float),
            np.array(dyn.wall_position, float),
            np.array(dyn.wall_velocity, float),
            take(wfc, g),
            take(wrb, g),
            *[take(getattr(ws, k), g) for k in ("kh", "at", "ms", "rad", "cf", "ca", "cd")],
        )

    def advance(self, nsteps: int, strain_rate: np.ndarray) -> tuple[int, bool]:
        """Up to ``nsteps`` steps of the compiled kernel at the constant strain rates (1/s,
        per axis, rates of L/L, extension positive); (steps done, needs rebuild) as
        :meth:`Backend.advance`."""
        d = self._dyn
        s = self.static
        k = kernel(s.law())
        energy = np.array([d.dissipated, d.cell_work, d.wall_work, d.gravity_work])
        wa = self._wall_args
        wa[4][:] = np.asarray(d.wall_velocity, float)  # the servo sets them between chunks
        reach = 2.0 * float(s.radius.max()) + s.skin
        # threads only pay for large systems (and hurt on a loaded machine otherwise)
        threads = self.threads if len(d.pi) >= PARALLEL_MIN_PAIRS else 1
        nb.set_num_threads(threads)
        if self._csr is None:
            self._csr = k.csr_of_pairs(self._pi, self._pj, len(self._x))
        self._stale = True
        done, rebuild = k._advance(
            self._x,
            self._v,
            self._w,
            self._force,
            self._torque,
            d.lengths,
            self._pi,
            self._pj,
            self._img,
            self._fc,
            self._rb,
            *self._consts,
            self._mass,
            self._inertia,
            self._fixed,
            self._build_x,
            d.build_lengths,
            s.skin,
            reach,
            float(s.friction),
            float(s.damping_ratio),
            s.dt,
            int(nsteps),
            np.asarray(strain_rate, float),
            d.mid_step,
            energy,
            *self._csr,
            self._use_walls,
            *wa,
            threads == 1 if self.fused is None else bool(self.fused),
            int(self.chunk),
            int(threads),
            self._rad,
            self._stored,
            *self._rt,
        )
        d.mid_step = bool(rebuild)
        d.dissipated, d.cell_work = float(energy[0]), float(energy[1])
        d.wall_work, d.gravity_work = float(energy[2]), float(energy[3])
        d.step += int(done)
        d.time += int(done) * s.dt
        return int(done), bool(rebuild)

    def set_wall_velocities(self, velocity: np.ndarray) -> None:
        """Velocities (W,) of the walls (m/s, along their axes) for the next chunks; no new
        push: `advance` copies Dynamics.wall_velocity into the kernel's array."""
        self.pull().wall_velocity = np.array(velocity, float)

    def step_count(self) -> int:
        """`Backend.step_count` without a pull: `advance` counts on the engine's Dynamics
        itself (a pull only copies arrays back)."""
        return int(self._dyn.step)

    def mid_step(self) -> bool:
        """`Backend.mid_step` without a pull (as `step_count`)."""
        return bool(self._dyn.mid_step)

    def pull(self) -> Dynamics:
        """The state in the engine's order (copied back from the backend's arrays when
        steps ran since the last pull)."""
        d = self._dyn
        if self._stale:
            g, p = self._ginv, self._pinv
            d.x[:] = np.take(self._x, g, axis=0)
            d.v[:] = np.take(self._v, g, axis=0)
            d.w[:] = np.take(self._w, g, axis=0)
            d.force[:] = np.take(self._force, g, axis=0)
            d.torque[:] = np.take(self._torque, g, axis=0)
            d.fc[:] = np.take(self._fc, p, axis=1).T
            d.rb[:] = np.take(self._rb, p, axis=1).T
            if self._rt:
                d.extras[ROLLING_KEY] = np.take(self._rt[0], p, axis=1).T.copy()
                d.extras[TWIST_KEY] = np.take(self._rt[1], p).copy()
            if self.static.walls is not None:
                wa = self._wall_args
                d.wall_position = wa[3].copy()
                d.wall_fc = np.take(wa[5], g, axis=0)
                d.wall_rb = np.take(wa[6], g, axis=0)
            self._stale = False
        return d


def _rolling_rows(dyn: Dynamics, s: Static, p) -> tuple:
    """The rolling/twisting arguments of the kernel in the backend's pair order (see
    numba_kernel._RT_ARGS): () when the law has neither."""
    law = s.law()
    if not law.rolls:
        return ()
    P = len(p)
    ur = dyn.extras.get(ROLLING_KEY)
    tw = dyn.extras.get(TWIST_KEY)
    ur = np.zeros((P, 3)) if ur is None else np.asarray(ur, float)
    tw = np.zeros(P) if tw is None else np.asarray(tw, float)
    m = law.model
    return (
        np.ascontiguousarray(np.take(ur, p, axis=0).T),
        np.ascontiguousarray(np.take(tw, p)),
        float(m.rolling_stiffness),
        float(m.rolling_damping),
        float(m.rolling_friction),
        float(m.rolling_length),
        float(m.twisting_stiffness),
        float(m.twisting_damping),
        float(m.twisting_friction),
    )
