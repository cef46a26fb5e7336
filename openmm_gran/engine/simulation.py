"""The DEM engine: `Simulation` runs a `State` under a `Loading` on a backend.

Data flow: State (file) -> Simulation: candidate pairs (neighbors.find_pairs, skin) and
their contact-law constants -> backend (Numba CPU, or OpenMM custom forces on
CUDA/OpenCL/CPU/Reference) runs chunks of steps -> between chunks Python measures the
stress, drives the cell (cell.Loading), rebuilds the neighbour list when the backend asks,
calls user callbacks -> Simulation.state() (file).

Python acts only between chunks (default 50 steps). Units SI; stresses positive in
compression; strains positive in compression (relative length reduction).

2D (a `State` with ``dimension = 2``): the disks run as the planar case of the 3D engine
(:mod:`openmm_gran.state.planar`: z = 0, rotations about z, a fixed third cell length that no
physics sees); the Simulation speaks 2D: positions and velocities (N, 2), angular
velocities (N,), stress (2, 2) in N/m (the cell area in place of the volume), lengths and
strains (2,), Loadings with 2 axes (Loading.biaxial, Loading.isotropic(P, dimension=2), or a
3-axis Loading whose third axis is strain rate 0), states written in 2D.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from openmm_gran.analysis.network import (
    ContactNetwork,
    branch_vectors,
    bridges_of_dynamics,
    contacts_of_dynamics,
    lookup,
    match_pairs,
    pair_keys,
    wrap,
)
from openmm_gran.contact import numpy_law as cnp
from openmm_gran.engine.backends.base import ROLLING_KEY, TWIST_KEY, Backend, Dynamics, Static
from openmm_gran.engine.cell import Loading
from openmm_gran.engine.neighbors import find_pairs
from openmm_gran.interrupts import deferred_interrupts as _deferred_interrupts
from openmm_gran.state import planar
from openmm_gran.state.state import Contacts, State

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Callable
    from pathlib import Path

    from openmm_gran.files.recording import Recorder

#: the engine's contacts are the one contact-network type of the project
ContactSet = ContactNetwork

OPENMM_PLATFORMS = ("CUDA", "OpenCL", "CPU", "Reference")
PLATFORMS = ("Numba",) + OPENMM_PLATFORMS


def available_platforms() -> list[str]:
    """Platforms usable on this machine: "Numba" and the OpenMM platforms present."""
    out = ["Numba"]
    try:
        import openmm

        for k in range(openmm.Platform.getNumPlatforms()):
            out.append(openmm.Platform.getPlatform(k).getName())
    except ImportError:  # pragma: no cover
        pass
    return out


def _cuda_works() -> bool:
    try:
        import openmm

        plat = openmm.Platform.getPlatformByName("CUDA")
        sys = openmm.System()
        sys.addParticle(1.0)
        openmm.Context(sys, openmm.VerletIntegrator(1e-3), plat)
        return True
    except Exception:
        return False


def make_backend(platform: str, static: Static, properties: dict | None = None) -> Backend:
    """Backend for a platform name: "auto" (CUDA if usable, else Numba; Numba for a law with
    rolling or twisting resistance, whose OpenMM forces are checked against Numba on the
    Reference and CPU platforms only: no GPU was at hand to check them on CUDA), "Numba", or an
    OpenMM platform name (custom-force backend). properties: OpenMM platform properties,
    or {"threads": n, "fused": bool} for Numba (NumbaBackend)."""
    name = (platform or "auto").strip()
    lower = name.lower()
    if lower == "auto":
        name = "CUDA" if _cuda_works() and not static.law().rolls else "Numba"
        lower = name.lower()
    if lower == "numba":
        from openmm_gran.engine.backends.numba_backend import NumbaBackend

        props = properties or {}
        return NumbaBackend(static, threads=props.get("threads"), fused=props.get("fused"))
    for p in OPENMM_PLATFORMS:
        if lower == p.lower():
            from openmm_gran.engine.backends.openmm_backend import OpenMMBackend

            return OpenMMBackend(static, platform=p, properties=properties)
    raise ValueError(
        f"unknown platform {platform!r}: choose one of "
        f"{', '.join(('auto',) + PLATFORMS)} (available here: "
        f"{', '.join(available_platforms())})"
    )


@dataclass
class EquilibriumReport:
    """The result of :meth:`Simulation.equilibrium`: whether it holds, and its three
    dimensionless ratios (-) at ``step``."""

    ok: bool
    stress_error: float  # max relative error on stress-controlled axes
    max_force_ratio: float  # max_i |F_i| / <F_N>
    max_torque_ratio: float  # max_i |T_i| / (<F_N> <R>)
    kinetic_ratio: float  # (translational + rotational KE) / elastic energy
    step: int


class Simulation:
    """A DEM run of a State.

    Parameters: state; platform ("auto", "Numba", "CUDA", "OpenCL", "CPU", "Reference");
    dt (s, default 0.05 sqrt(m/K_N) at the reference contact force, see `default_dt`);
    skin (m, default 0.1 mean diameter); loading (default: cell fixed); chunk (steps
    between two actions of Python); properties (OpenMM platform properties).
    """

    def __init__(
        self,
        state: State,
        platform: str = "auto",
        dt: float | None = None,
        skin: float | None = None,
        loading: Loading | None = None,
        chunk: int = 50,
        properties: dict | None = None,
    ):
        state.validate()
        self._initial_state = state
        #: 3 (spheres) or 2 (disks, run in the plane z = 0 of the 3D engine)
        self.dimension = int(state.dimension)
        #: (3,) bool: the periodic axes (a bounded axis is never wrapped nor strained)
        self.periodic = state.periodic_axes.copy()
        if self.dimension == 2:
            self.periodic[2] = True
        self.loading = self._check_loading(loading or Loading.fixed(self.dimension))
        self.chunk = int(chunk)
        r = state.radius
        self.mean_diameter = float(2 * r.mean())
        self.mean_mass = float(state.mass.mean())
        if skin is None:
            skin = 0.1 * self.mean_diameter
        if dt is None:
            dt = default_dt(state, self.loading)
        if not (dt > 0 and np.isfinite(dt)):
            raise ValueError(f"time step must be > 0 s, got {dt}")
        cm = state.contact_model
        self.static = Static(
            radius=r.copy(),
            mass=state.mass,
            inertia=state.inertia,
            fixed=state.fixed.copy(),
            material=state.material.copy(),
            materials=state.materials,
            friction=float(cm.friction),
            damping_ratio=float(cm.damping_ratio),
            tangential=cm.tangential,
            dt=float(dt),
            skin=float(skin),
            model=cm,
        )
        self.law = self.static.law()
        self._setup_walls(state)
        self.backend = make_backend(platform, self.static, properties)
        self.platform = self.backend.name
        self.reference_lengths = state.lengths.copy()
        self._strain_rate = np.zeros(3)  # compression rates of the current chunk
        integral = np.zeros(3)
        saved = np.asarray(state.extras.get("cell/servo_integral", np.zeros(3)), float).reshape(-1)
        integral[: len(saved)] = saved[:3]
        self._servo_integral = integral
        self._dyn = self._dynamics_from_state(state)
        self.rebuilds = 0
        self.backend.push(self._dyn)
        #: outputs of the runs (openmm_gran.reporters), in the order they report
        self.reporters: list = []
        self._frozen = None  # (i, j, image) of the frozen contact list, or None
        if "contacts/frozen_pairs" in state.extras:
            # images were written for the positions of the file; the engine wrapped them
            d = self.dimension
            fp = np.asarray(state.extras["contacts/frozen_pairs"], np.int64).reshape(-1, 2)
            fimg = np.asarray(
                state.extras.get("contacts/frozen_image", np.zeros((len(fp), d))), np.int64
            )
            shift = np.floor(state.position / state.lengths).astype(np.int64)
            self.freeze_contacts(True, fp, fimg.reshape(-1, d) + shift[fp[:, 1]] - shift[fp[:, 0]])
            # the forces of the first half kick are those of the frozen list only
            d = self.backend.pull()
            d.force, d.torque = _grain_forces(d, state.n)
            self.backend.push(d)

    # ------------------------------------------------------------ set-up
    def _cutoff(self) -> float:
        """Surface gap below which pairs are candidates (m): the skin, plus the range of
        distant interactions (capillary bridges) so that none is lost at a rebuild."""
        return self.static.skin + self.law.interaction_range(self.static.radius)

    def _check_loading(self, loading: Loading) -> Loading:
        """The loading as the engine applies it: 3 axes in 3D; 2 axes in 2D, where a
        3-axis loading is accepted only with a zero strain rate on the third axis."""
        n_ax = len(loading.axes)
        if self.dimension == 3:
            if n_ax != 3:
                raise ValueError(f"a 3D simulation needs a Loading with 3 axes, got {n_ax}")
            return self._check_bounded(loading)
        if n_ax == 2:
            return self._check_bounded(loading)
        if n_ax == 3:
            z = loading.axes[2]
            if z.kind != "strain_rate" or z.value != 0.0:
                raise ValueError(
                    f"a 2D simulation cannot load axis 3 (z, out of the plane): got {z}; "
                    "give a Loading with 2 axes (Loading.biaxial, Loading.isotropic(P, "
                    "dimension=2), Loading.mixed with 2 controls)"
                )
            import dataclasses

            return dataclasses.replace(loading, axes=tuple(loading.axes[:2]))
        raise ValueError(f"a 2D simulation needs a Loading with 2 axes, got {n_ax}")

    def _check_bounded(self, loading: Loading) -> Loading:
        """Refuse a Loading that would strain a bounded (non-periodic) axis."""
        for a, ctl in enumerate(loading.axes):
            if not self.periodic[a] and not (ctl.kind == "strain_rate" and ctl.value == 0):
                raise ValueError(
                    f"axis {a} is bounded (cell/periodic false: walls close it), and the "
                    f"Loading drives it ({ctl}): a bounded axis is never strained; drive "
                    "its walls instead (walls/velocity or walls/stress)"
                )
        return loading

    def _setup_walls(self, state: State) -> None:
        """Gravity and walls of the run (openmm_gran.engine.walls): Static.walls when the state
        has either, and the servo integral of the stress-controlled walls."""
        from openmm_gran.engine import walls as wl

        self._wall_integral = np.zeros(0)
        if not state.has_walls_or_gravity:
            return
        s = state
        if self.dimension == 2:
            s = state.copy()
            s.position = planar.embed_vectors(state.position)
        self.static.walls = wl.wall_static(s, self.law)
        nw = len(self.static.walls.axis)
        saved = np.asarray(state.extras.get("walls/servo_integral", np.zeros(nw)), float)
        self._wall_integral = saved.reshape(-1)[:nw].copy() if saved.size == nw else np.zeros(nw)

    def _planar_arrays(self, s: State):
        """Positions, velocities, angular velocities (N, 3), lengths (3,), contact history
        (pairs, image (Nc, 3), tangential force (Nc, 3)) of a state, in the engine's 3D
        form (a 2D state embedded at z = 0, openmm_gran.state.planar)."""
        c = s.contacts
        if self.dimension == 3:
            return (
                s.position,
                s.velocity,
                s.angular_velocity,
                s.lengths,
                (c.pairs, c.image, c.tangential_force),
            )
        L = planar.embed_lengths(s.lengths, s.radius, self._cutoff())
        return (
            planar.embed_vectors(s.position),
            planar.embed_vectors(s.velocity),
            planar.embed_angular(s.angular_velocity),
            L,
            planar.embedded_contacts(c),
        )

    def _dynamics_from_state(self, s: State) -> Dynamics:
        x_in, vel, omega, L, (c_pairs, c_image, c_tf) = self._planar_arrays(s)
        x, shift = self._wrap(x_in, L)
        i, j, img, _ = find_pairs(x, s.radius, L, self._cutoff(), periodic=self._bounded())
        r = branch_vectors(x, L, i, j, img)
        consts = self.law.pair_constants(i, j, s.radius, s.material, s.materials, s.mass)
        h, d = cnp.overlap_from_branch(r, consts.ri, consts.rj)
        n = r / np.where(d > 0, d, 1.0)[:, None]
        bridged = h > 0
        fb = s.extras.get("contacts/bridge_pairs")
        if fb is not None and len(fb):
            fb = np.asarray(fb, np.int64).reshape(-1, 2)
            bimg = np.asarray(
                s.extras.get("contacts/bridge_image", np.zeros((len(fb), s.dimension))), np.int64
            )
            if self.dimension == 2:
                bimg = planar.embed_images(bimg)
            bimg = bimg + shift[fb[:, 1]] - shift[fb[:, 0]]
            q = match_pairs(fb[:, 0], fb[:, 1], bimg, i, j, img, s.n)
            bridged |= q >= 0
        fn = self.law.normal_force(h, consts.hertz) + self.law.cohesion_force(h, bridged, consts)
        fc = fn[:, None] * n
        src = dst = np.zeros(0, np.int64)
        if len(c_pairs):
            old_img = c_image + shift[c_pairs[:, 1]] - shift[c_pairs[:, 0]]
            pos, found = lookup(
                pair_keys(c_pairs[:, 0], c_pairs[:, 1], old_img, s.n), pair_keys(i, j, img, s.n)
            )
            src, dst = np.nonzero(found)[0], pos[found]
            touch = h[dst] > 0
            src, dst = src[touch], dst[touch]
            ft = c_tf[src]
            nd = n[dst]
            ft = ft - np.einsum("ij,ij->i", ft, nd)[:, None] * nd  # tangential to n
            # the stored net normal force (damping included) makes a restart exact
            fn_old = s.extras.get("contacts/normal_force")
            f_n = fn[dst] if fn_old is None else np.asarray(fn_old, float)[src]
            fc[dst] = f_n[:, None] * nd + ft
        dyn = Dynamics(
            x=x,
            v=np.array(vel, float),
            w=np.array(omega, float),
            force=np.zeros_like(x),
            torque=np.zeros_like(x),
            lengths=L.copy(),
            pi=i,
            pj=j,
            img=img,
            fc=fc,
            rb=r,
            consts=consts,
            build_x=x.copy(),
            build_lengths=L.copy(),
            time=float(s.time),
            step=int(s.step),
        )
        self._rolling_history_of_state(dyn, s, src, dst)
        self._walls_of_state(dyn, s)
        dyn.force, dyn.torque = _grain_forces(dyn, s.n)
        self._add_wall_forces(dyn)
        dyn.v[self.static.fixed] = 0.0
        dyn.w[self.static.fixed] = 0.0
        return dyn

    def _rolling_history_of_state(self, dyn: Dynamics, s: State, src, dst) -> None:
        """The rolling displacement (P, 3) and twist angle (P,) of the pairs from the
        state's /contacts/rolling_displacement, /contacts/twist_angle (rows src of the
        state's contacts go to the pairs dst); zero where absent. Only with rolling or
        twisting resistance (the history lives in ``Dynamics.extras``)."""
        if not self.law.rolls:
            return
        P = len(dyn.pi)
        ur, tw = np.zeros((P, 3)), np.zeros(P)
        su = s.extras.get("contacts/" + ROLLING_KEY)
        st = s.extras.get("contacts/" + TWIST_KEY)
        if su is not None and len(src):
            su = np.asarray(su, float).reshape(-1, 3)
            ur[dst] = su[src]
        if st is not None and len(src):
            tw[dst] = np.asarray(st, float).reshape(-1)[src]
        dyn.extras[ROLLING_KEY], dyn.extras[TWIST_KEY] = ur, tw

    def _bounded(self):
        """The periodic axes for find_pairs: None when all are periodic (as before)."""
        return None if self.periodic.all() else self.periodic

    def _wrap(self, x, L):
        """Positions wrapped into the cell along the periodic axes only (network.wrap's
        arithmetic; a bounded coordinate is left as it is), and the shifts."""
        if self.periodic.all():
            return wrap(x, L)
        shift = np.floor(x / L).astype(np.int64)
        shift[:, ~self.periodic] = 0
        return x - shift * L, shift

    def _walls_of_state(self, dyn: Dynamics, s: State) -> None:
        """The walls' positions, velocities and (grain, wall) history into dyn."""
        ws = self.static.walls
        if ws is None:
            return
        from openmm_gran.engine import walls as wl

        wpos, wvel, wfc, wrb = wl.initial_history(s, ws, self.law, dyn.x)
        dyn.wall_position, dyn.wall_velocity, dyn.wall_fc, dyn.wall_rb = wpos, wvel, wfc, wrb

    def _add_wall_forces(self, dyn: Dynamics) -> None:
        ws = self.static.walls
        if ws is None or not ws.active:
            return
        from openmm_gran.engine import walls as wl

        f, t = wl.forces(dyn.wall_fc, dyn.wall_rb, ws, self.static.mass)
        dyn.force = dyn.force + f
        dyn.torque = dyn.torque + t

    def _rebuild(self) -> None:
        """New candidate list at the current positions; history carried over."""
        d = self.backend.pull()
        n = len(d.x)
        L = d.lengths
        d.x, shift = self._wrap(d.x, L)
        if self.static.walls is not None:  # the (grain, wall) branch vectors follow
            d.wall_rb = d.wall_rb - (shift * L)[:, None, :]
        old_img = d.img + shift[d.pj] - shift[d.pi]
        i, j, img, _ = find_pairs(
            d.x, self.static.radius, L, self._cutoff(), periodic=self._bounded()
        )
        if self._frozen is not None:
            fi, fj, fimg = self._frozen
            fimg = fimg + shift[fj] - shift[fi]
            self._frozen = (fi, fj, fimg)
            _, keep = lookup(pair_keys(i, j, img, n), pair_keys(fi, fj, fimg, n))
            i, j, img = i[keep], j[keep], img[keep]
        r = branch_vectors(d.x, L, i, j, img)
        fc = np.zeros((len(i), 3))
        rb = r.copy()
        if len(d.pi):
            pos, found = lookup(pair_keys(d.pi, d.pj, old_img, n), pair_keys(i, j, img, n))
            fc[pos[found]] = d.fc[found]
            rb[pos[found]] = d.rb[found]
            _carry_rolling_history(d, pos, found, len(i))
        d.pi, d.pj, d.img, d.fc, d.rb = i, j, img, fc, rb
        d.consts = self.law.pair_constants(
            i, j, self.static.radius, self.static.material, self.static.materials, self.static.mass
        )
        d.build_x = d.x.copy()
        d.build_lengths = L.copy()
        self.rebuilds += 1
        self.backend.push(d)

    # ------------------------------------------------------------ running
    @property
    def dt(self) -> float:
        """The time step (s)."""
        return self.static.dt

    @property
    def time(self) -> float:
        """The simulated time (s)."""
        return self.backend.pull().time

    @property
    def step_count(self) -> int:
        """The steps run (the state's step count included)."""
        return self.backend.step_count()

    def _advance_chunk(self, nsteps: int) -> None:
        self._update_strain_rate(nsteps)
        self._update_wall_velocities(nsteps)
        remaining = nsteps
        stalled = 0
        while remaining > 0:
            done, rebuild = self.backend.advance(remaining, -self._strain_rate)
            remaining -= done
            stalled = stalled + 1 if done == 0 else 0
            if stalled > 1:
                raise RuntimeError(
                    "the neighbour list is invalid right after a rebuild: grains move more "
                    f"than the skin ({self.static.skin:.3g} m) in one step; use a larger "
                    "skin or a smaller time step"
                )
            if rebuild:
                self._rebuild()
        if self.backend.mid_step():  # pragma: no cover - backends finish their steps
            raise RuntimeError("backend stopped in the middle of a step")

    def _update_strain_rate(self, nsteps: int) -> None:
        k = self.dimension
        rates = np.zeros(3)  # axis 3 of a 2D cell never moves
        if not self.loading.stress_axes.any():
            rates[:k] = [a.value for a in self.loading.axes]
            self._strain_rate = rates
            return
        d = self.backend.pull()
        sig = np.diag(self.stress())
        modulus = self._affine_modulus(d)[:k]
        rho = float(np.sum(self.static.mass) / self.volume)  # kg/m^3 (kg/m^2 in 2D)
        rates[:k], integral = self.loading.compression_rates(
            sig,
            modulus,
            d.lengths[:k],
            rho,
            nsteps * self.dt,
            self.mean_mass,
            self.mean_diameter,
            self._servo_integral[:k],
            dimension=k,
        )
        self._servo_integral = np.zeros(3)
        self._servo_integral[:k] = integral
        self._strain_rate = rates

    def _update_wall_velocities(self, nsteps: int) -> None:
        """The servo of the stress-controlled walls (walls.servo_velocities)."""
        ws = self.static.walls
        if ws is None or not np.isfinite(ws.stress).any():
            return
        from openmm_gran.engine import walls as wl

        d = self.backend.pull()
        k = self.dimension
        vel = np.array(d.wall_velocity, float)
        rho = float(np.sum(self.static.mass) / self.volume)
        v, self._wall_integral = wl.servo_velocities(
            ws,
            self.law,
            d.wall_fc,
            d.wall_rb,
            wl.face_areas(ws, d.lengths, k),
            d.lengths,
            rho,
            nsteps * self.dt,
            self.loading,
            self.mean_mass,
            self.mean_diameter,
            self._wall_integral,
            k,
        )
        servo = np.isfinite(ws.stress)
        vel[servo] = v[servo]
        self.backend.set_wall_velocities(vel)

    def wall_positions(self) -> np.ndarray:
        """(W,) positions of the walls' planes (m)."""
        return np.array(self.backend.pull().wall_position, float)

    def wall_forces(self) -> np.ndarray:
        """(W,) normal force on each wall (N, positive when the grains push it)."""
        ws = self.static.walls
        if ws is None:
            return np.zeros(0)
        from openmm_gran.engine import walls as wl

        return wl.wall_forces(self.backend.pull().wall_fc, ws)

    def wall_stresses(self) -> np.ndarray:
        """(W,) normal stress on each wall: force / area of the cell face (Pa; N/m in 2D)."""
        ws = self.static.walls
        if ws is None:
            return np.zeros(0)
        from openmm_gran.engine import walls as wl

        return self.wall_forces() / wl.face_areas(ws, self.backend.pull().lengths, self.dimension)

    def _affine_modulus(self, d: Dynamics) -> np.ndarray:
        r = d.rb
        h, _ = cnp.overlap_from_branch(r, d.consts.ri, d.consts.rj)
        kn = self.law.normal_stiffness(h, d.consts.hertz)
        dist2 = np.einsum("ij,ij->i", r, r)
        with np.errstate(invalid="ignore", divide="ignore"):
            w = np.where(h > 0, kn / np.where(dist2 > 0, dist2, 1.0), 0.0)
        return np.einsum("c,ca->a", w, r**4) / self.volume

    def record(self, path: str | Path, every: int = 1000, overwrite: bool = False) -> Recorder:
        """Record the run to a rerun file (.rrd): the current frame now, then one frame every
        `every` steps of later runs (grains, force network, time series): a
        :class:`~openmm_gran.reporters.RerunReporter` attached to ``reporters``. Returns its
        Recorder; call `close_recording()` (or let the process end) to finish the file."""
        from openmm_gran.reporters import RerunReporter

        self.close_recording()
        rep = RerunReporter(path, every, sim=self, overwrite=overwrite)
        self.reporters.append(rep)
        return rep.recorder

    def close_recording(self) -> None:
        """Close and detach the rerun recordings that `record` attached."""
        from openmm_gran.reporters import RerunReporter

        for rep in [r for r in self.reporters if isinstance(r, RerunReporter)]:
            rep.close()
            self.reporters.remove(rep)

    def run(
        self,
        nsteps: int,
        every: int | None = None,
        callback: Callable[[Simulation], None] | None = None,
        progress: bool = False,
        desc: str = "steps",
    ) -> None:
        """Advance nsteps: the one run loop of the project.

        Each chunk (at most ``chunk`` steps) ends at the nearest report of a reporter of
        ``self.reporters`` (:mod:`openmm_gran.reporters`); after it, every due reporter
        reports. A chunk and its reports run under one deferred-interrupt guard: Ctrl-C or
        SIGTERM stops at the end of the running chunk, after its reports, with a consistent
        state (KeyboardInterrupt). Shortcuts for a single call: callback(sim) every
        `every` steps; progress shows a bar with rate and ETA."""
        from openmm_gran.reporters import CallbackReporter, ProgressReporter

        nsteps = int(nsteps)
        if nsteps < 0:
            raise ValueError(f"number of steps must be >= 0, got {nsteps}")
        every = int(every) if every else None
        extra = []
        if progress:
            extra.append(ProgressReporter(nsteps, desc=desc).start(self))
        if callback is not None and every:
            extra.append(CallbackReporter(every, callback))
        try:
            self._run_loop(nsteps, extra + list(self.reporters))
        finally:
            for rep in extra:
                rep.close()

    def _run_loop(self, nsteps: int, reporters: list) -> None:
        done = 0
        while done < nsteps:
            step = self.step_count
            k = min(self.chunk, nsteps - done)
            for rep in reporters:
                n = rep.steps_to_next(step)
                if n:
                    k = min(k, n)
            with _deferred_interrupts():
                self._advance_chunk(k)
                done += k
                step = self.step_count
                for rep in reporters:
                    if rep.is_due(step):
                        rep.report(self)

    def run_until(
        self,
        predicate: Callable[[Simulation], bool],
        max_steps: int,
        check_every: int | None = None,
        progress: bool = False,
        desc: str = "steps",
    ) -> bool:
        """Run until predicate(sim) is true (checked every check_every steps, default
        chunk) or max_steps are done. Returns whether the predicate was met."""
        from openmm_gran.reporters import ProgressReporter

        check_every = int(check_every or self.chunk)
        bar = ProgressReporter(max_steps, desc=desc).start(self) if progress else None
        if bar is not None:
            self.reporters.insert(0, bar)
        done = 0
        try:
            while done < max_steps:
                if predicate(self):
                    return True
                k = min(check_every, max_steps - done)
                self.run(k)
                done += k
            return bool(predicate(self))
        finally:
            if bar is not None:
                self.reporters.remove(bar)
                bar.close()

    def equilibrate(
        self,
        max_steps: int,
        stress_tol: float = 1e-3,
        force_tol: float = 1e-3,
        kinetic_tol: float = 1e-6,
        check_every: int | None = None,
        progress: bool = False,
    ) -> EquilibriumReport:
        """Run under the current loading until `equilibrium` holds (or ``max_steps`` steps
        are done), checked every ``check_every`` steps; the three tolerances are
        dimensionless ratios, as in `equilibrium`."""
        self.run_until(
            lambda s: s.equilibrium(stress_tol, force_tol, kinetic_tol).ok,
            max_steps,
            check_every,
            progress,
            desc="equilibrating",
        )
        return self.equilibrium(stress_tol, force_tol, kinetic_tol)

    def equilibrium(
        self, stress_tol: float = 1e-3, force_tol: float = 1e-3, kinetic_tol: float = 1e-6
    ) -> EquilibriumReport:
        """The equilibrium test of protocols (the three tolerances dimensionless, -): stress
        within stress_tol (relative) of its target on stress-controlled axes (their mean
        stress for a `Loading.homothetic` loading); net force (torque) on
        every grain below force_tol times the mean normal contact force (times the mean radius);
        kinetic energy of the non-rattlers below kinetic_tol times the elastic energy (the free
        spins of the grains with two contacts left out: `measures.free_spin_energy`)."""
        d = self.backend.pull()
        c = self.contacts()
        # the targets of Loading.stress_targets (a constant mean stress moves them); the
        # error of the mean stress for a homothetic loading
        s_err = self.loading.stress_error(np.diag(self.stress()))
        if len(c) == 0:
            return EquilibriumReport(False, s_err, math.inf, math.inf, math.inf, d.step)
        fmean = float(np.mean(np.abs(c.normal_force)))  # net forces may be tensile (bridges)
        free = ~self.static.fixed
        fmax = float(np.max(np.linalg.norm(d.force[free], axis=1))) if free.any() else 0.0
        tmax = float(np.max(np.linalg.norm(d.torque[free], axis=1))) if free.any() else 0.0
        e_el = self.elastic_energy()
        # the free spins of two-contact grains carry no force and no contact damps them
        ke = self.kinetic_energy(
            exclude_rattlers=True, contacts=c, exclude_free_spins=not self.law.frictionless
        )
        kin = ke / e_el if e_el > 0 else math.inf
        f_ratio = fmax / fmean if fmean > 0 else math.inf
        t_ratio = tmax / (fmean * float(self.static.radius.mean())) if fmean > 0 else math.inf
        ok = (
            s_err <= stress_tol
            and f_ratio <= force_tol
            and t_ratio <= force_tol
            and kin <= kinetic_tol
        )
        return EquilibriumReport(bool(ok), s_err, f_ratio, t_ratio, kin, d.step)

    # ------------------------------------------------------------ control
    def set_loading(self, loading: Loading, keep_integral: bool = False) -> None:
        """Change the loading. The servo's integral term restarts from zero unless
        keep_integral (e.g. when only the targets move a little)."""
        self.loading = self._check_loading(loading)
        if not keep_integral:
            self._servo_integral = np.zeros(3)

    def freeze_contacts(
        self,
        frozen: bool = True,
        pairs: np.ndarray | None = None,
        image: np.ndarray | None = None,
    ) -> int:
        """Freeze the contact list (frozen=True): the pairs in contact now (or the given
        `pairs` (Nc, 2), i < j, with their periodic `image` (Nc, 3), (Nc, 2) in 2D, for the
        current positions) keep interacting (they may open and close again), no new contact forms —
        the fixed-network response of [Roux-review] Fig. 24. frozen=False lets contacts form again.
        The frozen list is saved with the state and restored on load. Returns the number of
        frozen pairs."""
        if not frozen:
            self._frozen = None
            self._rebuild()
            return 0
        if pairs is None:
            c = self.contacts()
            pairs, image = c.pairs, c.image
        pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
        image = (
            np.zeros((len(pairs), 3), np.int64)
            if image is None
            else np.asarray(image, np.int64).reshape(len(pairs), -1)
        )
        if image.shape[1] == 2 and self.dimension == 2:  # 2D images: z image 0
            image = planar.embed_images(image)
        if image.shape[1] != 3 or (self.dimension == 2 and np.any(image[:, 2] != 0)):
            raise ValueError(
                f"frozen contact images must have shape ({len(pairs)}, "
                f"{self.dimension}), got {image.shape}"
            )
        self._frozen = (pairs[:, 0].copy(), pairs[:, 1].copy(), image.copy())
        self._rebuild()
        return len(pairs)

    @property
    def contacts_frozen(self) -> bool:
        """The contact list is frozen (:meth:`freeze_contacts`)."""
        return self._frozen is not None

    def apply_impulses(self, impulses: np.ndarray, angular: np.ndarray | None = None) -> None:
        """Add impulses (N s, (N, 3)) to the grains, and optionally angular impulses
        (N m s): v += J/m, ω += J_ω/I, at a step boundary. Repeated small random impulses
        model the force perturbations of the creep tests of [Roux-lectures-2] (regime II)."""
        d = self.backend.pull()
        n = len(d.v)
        two = self.dimension == 2
        impulses = np.asarray(impulses, float)
        shape = (n, 2) if two else d.v.shape
        if impulses.shape != shape or not np.all(np.isfinite(impulses)):
            raise ValueError(f"impulses must be a finite array of shape {shape}")
        if two:
            impulses = planar.embed_vectors(impulses)
        free = ~self.static.fixed
        d.v[free] += impulses[free] / self.static.mass[free, None]
        if angular is not None:
            angular = np.asarray(angular, float)
            shape = (n,) if two else d.w.shape
            if angular.shape != shape or not np.all(np.isfinite(angular)):
                raise ValueError(f"angular impulses must be finite, shape {shape}")
            if two:
                angular = planar.embed_angular(angular)
            d.w[free] += angular[free] / self.static.inertia[free, None]
        self.backend.push(d)

    def set_friction(self, mu: float) -> None:
        """Change the friction coefficient ``mu`` (-) (e.g. switch friction on after a frictionless
        assembly). Existing tangential forces are kept (capped at the next step)."""
        if mu < 0:
            raise ValueError(f"friction must be >= 0, got {mu}")
        d = self.backend.pull()
        self.static.friction = float(mu)
        self.law = self.static.law()
        self.backend.push(d)

    def set_cohesion(self, cohesion: str = "none", **parameters: float) -> None:
        """Change the cohesion sub-model (e.g. remove the liquid bridges: "none"), with
        its parameters (surface_tension N/m, contact_angle rad, bridge_volume m^3).
        Existing bridges are removed when cohesion is switched off."""
        import dataclasses

        d = self.backend.pull()
        model = dataclasses.replace(self.static.contact_model(), cohesion=cohesion, **parameters)
        law_new = model.law()
        self.static.model = model
        self.law = law_new
        d.consts = law_new.pair_constants(
            d.pi,
            d.pj,
            self.static.radius,
            self.static.material,
            self.static.materials,
            self.static.mass,
        )
        if not law_new.cohesive:
            h, dist = cnp.overlap_from_branch(d.rb, d.consts.ri, d.consts.rj)
            d.fc[h <= 0] = 0.0  # no bridge survives; contact forces lose the attraction
        self.backend.push(d)
        self._rebuild()

    # ------------------------------------------------------------ measurements
    def positions(self) -> np.ndarray:
        """Positions (m), (N, 3) or (N, 2) in 2D."""
        x = self.backend.pull().x
        return planar.project_vectors(x) if self.dimension == 2 else x.copy()

    def velocities(self) -> np.ndarray:
        """Fluctuating velocities (m/s), (N, 3) or (N, 2) in 2D."""
        v = self.backend.pull().v
        return planar.project_vectors(v) if self.dimension == 2 else v.copy()

    def angular_velocities(self) -> np.ndarray:
        """Angular velocities (rad/s), (N, 3), or (N,) about z in 2D."""
        w = self.backend.pull().w
        return planar.project_angular(w) if self.dimension == 2 else w.copy()

    @property
    def lengths(self) -> np.ndarray:
        """Cell lengths (m), (3,) or (2,) in 2D."""
        return self.backend.pull().lengths[: self.dimension].copy()

    @property
    def volume(self) -> float:
        """Cell volume (m^3), the area L1 L2 (m^2) in 2D."""
        return float(np.prod(self.backend.pull().lengths[: self.dimension]))

    def state_solid_fraction(self) -> float:
        """Solid fraction now: sum (4/3) pi R^3 / V, or sum pi R^2 / A in 2D (-)."""
        r = self.static.radius
        grains = np.pi * np.sum(r**2) if self.dimension == 2 else (4.0 / 3.0) * np.pi * np.sum(r**3)
        return float(grains / self.volume)

    @property
    def strain(self) -> np.ndarray:
        """Cell strain since the start, compression positive: 1 - L/L_start per axis."""
        return 1.0 - self.lengths / self.reference_lengths

    @property
    def strain_rate(self) -> np.ndarray:
        """Compression strain rates (1/s) applied in the last chunk ((2,) in 2D)."""
        return self._strain_rate[: self.dimension].copy()

    def contacts(self) -> ContactNetwork:
        """The touching contacts now (`openmm_gran.analysis.network.ContactNetwork`): net normal
        forces (damping and cohesion included), tangential forces, K_N, K_T and the sliding
        status from the contact cnp."""
        return contacts_of_dynamics(
            self.backend.pull(), self.law, len(self.static.radius), dimension=self.dimension
        )

    def stress(self) -> np.ndarray:
        """Stress tensor (Pa, compression positive): contact + kinetic terms (Eq. 5 of
        [Roux-review]); in 2D the (2, 2) tensor (1/A)[sum m v v + sum Fc r] in N/m."""
        k = self.dimension
        kin = cnp.kinetic_stress(self.static.mass, self.backend.pull().v, self.volume)
        return self.contact_stress() + kin[:k, :k]

    def contact_stress(self) -> np.ndarray:
        """Contact part (1/V) sum_c Fc r_c (Pa; (2, 2) in N/m in 2D)."""
        d = self.backend.pull()
        k = self.dimension
        return cnp.contact_stress(d.fc, d.rb, self.volume)[:k, :k]

    def pressure(self) -> float:
        """Mean stress trace/d (Pa; N/m in 2D)."""
        return float(np.trace(self.stress()) / self.dimension)

    def kinetic_energy(
        self,
        exclude_rattlers: bool = False,
        contacts: ContactNetwork | None = None,
        exclude_free_spins: bool = False,
    ) -> float:
        """Translational + rotational kinetic energy (J), velocities relative to the
        affine flow; optionally of the force-carrying backbone only (rattlers, which may
        rattle in their cages for a long time, excluded, and the backbone's velocities taken
        relative to its centre of mass: its uniform translation balances the momentum of
        the rattlers and no contact damps it), and without the free spins of
        the backbone grains with two contacts (`measures.free_spin_energy`: a rotation
        that no contact resists or damps)."""
        d = self.backend.pull()
        keep = np.ones(len(d.v), bool)
        c = None
        v = d.v
        if exclude_rattlers or exclude_free_spins:
            from openmm_gran.analysis.measures import backbone

            c = contacts if contacts is not None else self.contacts()
            rat, bb = backbone(
                c.pairs, len(d.v), frictionless=self.law.frictionless, dimension=self.dimension
            )
            if exclude_rattlers:
                keep = ~rat
                m = self.static.mass[keep]
                if m.sum() > 0:
                    # the backbone's translation as a whole: a free motion of the periodic
                    # packing (momentum the rattlers carry is balanced by it), undamped
                    v = d.v - (m[:, None] * d.v[keep]).sum(0) / m.sum()
        e = 0.5 * (
            self.static.mass * np.einsum("ij,ij->i", v, v)
            + self.static.inertia * np.einsum("ij,ij->i", d.w, d.w)
        )
        if exclude_free_spins:
            from openmm_gran.analysis.measures import free_spin_energy

            e = e - free_spin_energy(
                c, self.static.radius, v, d.w, self.static.mass, self.static.inertia, bb
            )
        return float(np.sum(e[keep]))

    def elastic_energy(self) -> float:
        """Elastic energy stored in the contacts (J): normal (the law's: Hertz (2/5) k_H
        h^2.5, linear K_N h^2/2) plus
        tangential |F_T|²/(2K_T); the capillary bridges' potential is not included (see
        `bridge_energy`)."""
        d = self.backend.pull()
        h, _ = cnp.overlap_from_branch(d.rb, d.consts.ri, d.consts.rj)
        t = h > 0
        e = float(np.sum(self.law.normal_energy(h[t], d.consts.hertz[t])))
        if not self.law.frictionless and np.any(t):
            c = self.contacts()
            e += float(
                np.sum(
                    np.einsum("ij,ij->i", c.tangential_force, c.tangential_force)
                    / (2 * np.where(c.kt > 0, c.kt, np.inf))
                )
            )
        return e

    def bridge_energy(self) -> float:
        """Potential energy of the capillary bridges (J, <= 0; 0 without cohesion)."""
        if not self.law.cohesive:
            return 0.0
        d = self.backend.pull()
        h, _ = cnp.overlap_from_branch(d.rb, d.consts.ri, d.consts.rj)
        bridged = (h > 0) | np.any(d.fc != 0, axis=1)
        return float(np.sum(self.law.cohesion_energy(h, bridged, d.consts)))

    @property
    def dissipated_energy(self) -> float:
        """Energy dissipated since the start (J); tracked by the Numba backend only."""
        if not self.backend.tracks_energy:
            raise NotImplementedError(f"the {self.platform} backend does not track energy")
        return self.backend.pull().dissipated

    @property
    def wall_work(self) -> float:
        """Work done by the walls on the grains since the start (J); Numba backend only."""
        if not self.backend.tracks_energy:
            raise NotImplementedError(f"the {self.platform} backend does not track energy")
        return self.backend.pull().wall_work

    @property
    def gravity_work(self) -> float:
        """Work done by gravity on the grains since the start (J); Numba backend only."""
        if not self.backend.tracks_energy:
            raise NotImplementedError(f"the {self.platform} backend does not track energy")
        return self.backend.pull().gravity_work

    @property
    def cell_work(self) -> float:
        """Work done by the cell on the sample since the start (J); Numba backend only."""
        if not self.backend.tracks_energy:
            raise NotImplementedError(f"the {self.platform} backend does not track energy")
        return self.backend.pull().cell_work

    def dimensionless(self) -> dict:
        """Control numbers: stiffness number κ = (Ẽ/P)^(2/3) (Hertz, material 0) or
        K_N/(a^(d-2) P) (linear law; K_N/P in 2D, [Roux-lectures-1]), inertial number
        I = max|ε̇| sqrt(m/(a^(d-2) P)) (sqrt(m/(aP)) in 3D, sqrt(m/P) in 2D), friction μ,
        damping ratio ζ."""
        p = self.pressure()
        scale = self.mean_diameter ** (self.dimension - 2)  # a in 3D, 1 in 2D
        from openmm_gran.analysis.measures import stiffness_number

        kappa = stiffness_number(
            self.static.contact_model(),
            self.static.materials,
            p,
            self.mean_diameter,
            self.dimension,
        )
        rate = float(np.max(np.abs(self._strain_rate)))
        inertial = rate * math.sqrt(self.mean_mass / (scale * p)) if p > 0 else math.inf
        out = {
            "kappa": kappa,
            "inertial_number": inertial,
            "friction": self.static.friction,
            "damping_ratio": self.static.damping_ratio,
            "restitution": self.static.contact_model().restitution,
        }
        if self.law.cohesive:  # reduced pressure P* = P a^2 / F0 of the cohesive studies
            f0 = float(
                np.max(
                    self.law.pair_constants(
                        np.array([0]),
                        np.array([0]),
                        np.array([self.mean_diameter / 2]),
                        np.array([0]),
                        self.static.materials,
                        np.array([self.mean_mass]),
                    ).cap_force
                )
            )
            out["reduced_pressure"] = p * self.mean_diameter**2 / f0 if f0 > 0 else math.inf
        return out

    def state(self) -> State:
        """The current state (positions as the engine holds them, contacts with history and
        the measured stress, normal forces and overlaps as extras)."""
        d = self.backend.pull()
        c = self.contacts()
        s0 = self._initial_state
        k = self.dimension
        cell = np.diag(d.lengths[:k])
        st = State(
            radius=self.static.radius.copy(),
            position=self.positions(),
            cell=cell,
            materials=s0.materials,
            velocity=self.velocities(),
            angular_velocity=self.angular_velocities(),
            material=self.static.material.copy(),
            fixed=self.static.fixed.copy(),
            contact_model=self.static.contact_model(),
            contacts=Contacts(
                c.pairs.copy(), c.image[:, :k].copy(), c.tangential_force[:, :k].copy()
            ),
            time=d.time,
            step=d.step,
            dimension=k,
        )
        st.extras["cell/stress"] = self.stress()
        st.extras["cell/servo_integral"] = self._servo_integral[:k].copy()
        if self._frozen is not None:
            fi, fj, fimg = self._frozen
            st.extras["contacts/frozen_pairs"] = np.stack([fi, fj], axis=1)
            st.extras["contacts/frozen_image"] = fimg[:, :k].copy()
        st.extras["contacts/normal_force"] = c.normal_force.copy()
        if self.law.cohesive:
            bp, bimg = bridges_of_dynamics(d)
            st.extras["contacts/bridge_pairs"] = bp
            st.extras["contacts/bridge_image"] = bimg[:, :k]
        st.extras["contacts/overlap"] = c.overlap.copy()
        if self.law.rolls:
            h, _ = cnp.overlap_from_branch(d.rb, d.consts.ri, d.consts.rj)
            for key in (ROLLING_KEY, TWIST_KEY):
                st.extras["contacts/" + key] = np.asarray(d.extras[key])[h > 0].copy()
        st.extras["dimensionless"] = self.dimensionless()
        self._state_walls(st, d)
        return st

    def _state_walls(self, st: State, d: Dynamics) -> None:
        """Gravity, periodic axes and walls (with their history) of the state now."""
        s0 = self._initial_state
        st.gravity = None if s0.gravity is None else np.array(s0.gravity, float)
        st.periodic = None if s0.periodic is None else np.array(s0.periodic, bool)
        ws = self.static.walls
        if ws is None or s0.walls is None:
            return
        from openmm_gran.engine import walls as wl

        st.walls, fn = wl.walls_of_run(
            s0.walls, ws, d.wall_position, d.wall_velocity, d.wall_fc, d.wall_rb, self.dimension
        )
        st.extras["walls/contacts/normal_force"] = fn
        st.extras["walls/force"] = wl.wall_forces(d.wall_fc, ws)
        if np.isfinite(ws.stress).any():
            st.extras["walls/servo_integral"] = self._wall_integral.copy()


# ---------------------------------------------------------------- helpers
def default_dt(state: State, loading: Loading | None = None, factor: float = 0.05) -> float:
    """0.05 sqrt(m/K_N) with m the mean grain mass and K_N the normal sub-model's
    reference stiffness: that of the linear law (contact_model.normal_stiffness), or, for
    Hertz, the stiffness at the
    reference contact force: the larger of the mean force of the current contacts and
    the force π a² P/(z Φ) at the largest target stress (z = 6, Φ = 0.64), or at 100 kPa
    when the state has neither contacts nor a stress target (s)."""
    r = state.radius
    a = 2 * r.mean()
    m = state.mass.mean()
    cm = state.contact_model
    normal = cm.law().normal
    if not normal.needs_materials:  # constant stiffness: 0.05 sqrt(m/K_N), any dimension
        return float(factor * math.sqrt(m / normal.reference_stiffness(cm, None, 0.0, a)))
    i, j, img, dist = find_pairs(state.position, r, state.lengths, 0.0, periodic=state.periodic)
    h = r[i] + r[j] - dist
    consts = cnp.pair_constants(i, j, r, state.material, state.materials, state.mass)
    f_mean = float(np.mean(cnp.normal_force(h, consts.hertz))) if len(i) else 0.0
    p_target = 0.0
    if loading is not None and loading.stress_axes.any():
        p_target = float(np.nanmax(loading.targets))
    if f_mean == 0.0 and p_target == 0.0:
        p_target = 1e5
    f_ref = max(f_mean, math.pi * a * a * p_target / (6 * 0.64))
    kn = normal.reference_stiffness(cm, state.materials, f_ref, a)
    return float(factor * math.sqrt(m / kn))


def _carry_rolling_history(d: Dynamics, pos, found, n_pairs: int) -> None:
    """Carry the rolling/twisting history (Dynamics.extras) of the old pairs ``found`` to
    the new pairs ``pos[found]`` of a rebuild (zero for new pairs)."""
    for key, shape in ((ROLLING_KEY, (n_pairs, 3)), (TWIST_KEY, (n_pairs,))):
        old = d.extras.get(key)
        if old is None:
            continue
        new = np.zeros(shape)
        new[pos[found]] = np.asarray(old)[found]
        d.extras[key] = new


def _grain_forces(d: Dynamics, n: int):
    r = d.rb
    dist = np.sqrt(np.einsum("ij,ij->i", r, r))
    nrm = r / np.where(dist > 0, dist, 1.0)[:, None]
    h, _ = cnp.overlap_from_branch(r, d.consts.ri, d.consts.rj)
    ti, tj = cnp.contact_torques(d.fc, nrm, *cnp.lever_arms(h, d.consts.ri, d.consts.rj))
    force = np.zeros((n, 3))
    torque = np.zeros((n, 3))
    np.add.at(force, d.pj, d.fc)
    np.add.at(force, d.pi, -d.fc)
    np.add.at(torque, d.pi, ti)
    np.add.at(torque, d.pj, tj)
    return force, torque
