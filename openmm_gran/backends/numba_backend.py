"""Fast CPU backend: the time step of docs/ENGINE.md compiled with Numba, double precision.

Threads: the contact pass runs in parallel over pairs when asked (``threads`` argument,
or the environment variable OPENMM_GRAN_THREADS) and the system has at least
PARALLEL_MIN_PAIRS candidate pairs. The default is one thread: on a 2-core machine shared
with other work, two threads measured up to 2x *slower* (they wait for each other).

It reproduces the OpenMM custom-force backend to round-off (tests/test_openmm_backend.py)
and also keeps the energy book-keeping (dissipation, work of the cell) that the energy
balance test checks.
"""
from __future__ import annotations

import os

import numba as nb
import numpy as np

from .base import Backend, Dynamics, Static
from .numba_kernel import kernel

#: below this many candidate pairs the contact pass runs on one thread
PARALLEL_MIN_PAIRS = 8000
_EMPTY = np.zeros(1, np.int64)


class NumbaBackend(Backend):
    """CPU backend compiled with Numba (double precision)."""

    name = "Numba"
    precision = "double"
    tracks_energy = True

    def __init__(self, static: Static, threads: int | None = None):
        super().__init__(static)
        self._dyn: Dynamics | None = None
        env = os.environ.get("OPENMM_GRAN_THREADS")
        self.threads = min(int(threads or env or 1), nb.config.NUMBA_NUM_THREADS)

    def push(self, dyn: Dynamics) -> None:
        self._dyn = dyn
        self._csr = None  # the pairs of every grain (threads), built at the first use

    def advance(self, nsteps: int, strain_rate) -> tuple[int, bool]:
        d = self._dyn
        s = self.static
        c = d.consts
        k = kernel(s.law())
        energy = np.array([d.dissipated, d.cell_work])
        reach = 2.0 * float(s.radius.max()) + s.skin
        # threads only pay for large systems (and hurt on a loaded machine otherwise)
        threads = self.threads if len(d.pi) >= PARALLEL_MIN_PAIRS else 1
        nb.set_num_threads(threads)
        if threads > 1:
            if self._csr is None:
                self._csr = k.csr_of_pairs(d.pi, d.pj, len(d.x))
            start, entry = self._csr
        else:
            start = entry = _EMPTY
        done, rebuild = k._advance(
            d.x, d.v, d.w, d.force, d.torque, d.lengths, d.pi, d.pj, d.img, d.fc, d.rb,
            c.hertz, c.alpha_t, c.mstar, c.ri, c.rj, c.cap_force, c.cap_a, c.cap_rupture,
            s.mass, s.inertia, s.fixed, d.build_x, d.build_lengths, s.skin, reach,
            float(s.friction), float(s.damping_ratio), s.dt, int(nsteps),
            np.asarray(strain_rate, float), d.mid_step, energy, start, entry)
        d.mid_step = bool(rebuild)
        d.dissipated, d.cell_work = float(energy[0]), float(energy[1])
        d.step += int(done)
        d.time += int(done) * s.dt
        return int(done), bool(rebuild)

    def pull(self) -> Dynamics:
        return self._dyn
