"""Gravity and planar walls (docs/FORMATS.md "Gravity and walls", docs/ENGINE.md "Walls").

A wall is the plane x[axis] = position; the grains are on the side x[axis] > position
(``side`` +1, a floor when axis = 2) or below it (``side`` -1). A grain touches a wall when
its distance to the plane is below its radius; the contact is the grain-grain contact law
with the wall as a sphere of infinite radius and infinite mass (R* = R, m* = m, E* and G*
from the grain's and the wall's materials), as LAMMPS ``fix wall/gran granular``. The
wall is the "i" side of the contact: its normal n = side e_axis points into the grains, the
branch vector is r = x - position e_axis (its tangential components are the grain's
coordinates), the contact force is the force exerted by the wall on the grain.

The engine keeps the history of every (grain, wall) combination (dense arrays (N, W, 3) of
the last contact force and branch vector): no candidate list, no validity criterion, W is a
handful. A wall moves along its axis at its ``velocity`` (m/s), or, when ``stress`` is
finite, at the velocity the servo of :func:`servo_velocities` gives between chunks (the
cell's proportional-integral law, bounded by the same inertial number).

This module holds the data (`Walls`), its validation, the per-(grain, wall) constants, and
the NumPy forms the engine uses between chunks; the kernels are in
``engine/backends/numba_walls.py`` and the OpenMM backend's wall forces.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from openmm_gran.errors import StateError

if TYPE_CHECKING:  # the annotations only
    from openmm_gran.contact.law import ContactLaw
    from openmm_gran.engine.cell import Loading
    from openmm_gran.state.state import State


@dataclass
class Walls:
    """Planar walls (W,) and their contact history (Nw,) (the file's ``/walls``,
    docs/FORMATS.md section 6): wall k is the plane x[``axis``] = ``position`` (m), the grains
    on its ``side`` (+1: x[axis] > position), of ``material`` (a row of the materials), moving
    at ``velocity`` (m/s, along its axis) unless a finite ``stress`` is its target; the
    history's tangential forces (N) are those exerted by the wall on the grain."""

    axis: np.ndarray
    position: np.ndarray
    side: np.ndarray
    material: np.ndarray
    velocity: np.ndarray | None = None
    #: target normal stress (Pa; N/m in 2D), NaN where the wall is velocity-controlled
    stress: np.ndarray | None = None
    #: (grain, wall) rows of the tangential history, and that history (N, (Nw, 3))
    contact_pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    tangential_force: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def __post_init__(self):
        self.axis = np.asarray(self.axis).reshape(-1)
        w = len(self.axis)
        self.position = np.asarray(self.position, float).reshape(-1)
        self.side = np.asarray(self.side).reshape(-1)
        self.material = np.asarray(self.material).reshape(-1)
        self.velocity = (
            np.zeros(w) if self.velocity is None else np.asarray(self.velocity, float).reshape(-1)
        )
        self.stress = (
            np.full(w, np.nan)
            if self.stress is None
            else np.asarray(self.stress, float).reshape(-1)
        )
        self.contact_pairs = np.asarray(self.contact_pairs).reshape(-1, 2)
        self.tangential_force = np.asarray(self.tangential_force, float)

    def __len__(self) -> int:
        return len(self.axis)

    def copy(self) -> Walls:
        """A copy with its own arrays."""
        return Walls(
            self.axis.copy(),
            self.position.copy(),
            self.side.copy(),
            self.material.copy(),
            self.velocity.copy(),
            self.stress.copy(),
            self.contact_pairs.copy(),
            self.tangential_force.copy(),
        )

    @property
    def normal(self) -> np.ndarray:
        """(W, 3) unit normals side e_axis, pointing into the grains."""
        n = np.zeros((len(self), 3))
        n[np.arange(len(self)), self.axis.astype(np.int64)] = self.side
        return n

    @property
    def stress_controlled(self) -> np.ndarray:
        """(W,) bool: the walls with a target stress (finite ``stress``)."""
        return np.isfinite(self.stress)


# ------------------------------------------------------------------ validation
def _finite(name, a):
    a = np.asarray(a, float)
    if a.size and not np.all(np.isfinite(a)):
        k = int(np.argmax(~np.isfinite(a.reshape(a.shape[0], -1)).any(axis=-1)))
        what = "NaN" if np.isnan(a).any() else "infinite"
        raise StateError(f"{name} contains {what} values (first at row {k})")


def validate_state(state: State) -> None:
    """StateError naming the first problem of the gravity, periodic and wall items of a
    State (called by State.validate when any of them is present)."""
    d = state.dimension
    g = state.gravity_vector
    if g.shape != (3,):
        raise StateError(f"cell/gravity has shape {g.shape}, expected (3,)")
    _finite("cell/gravity", g)
    per = state.periodic_axes
    if per.shape != (3,):
        raise StateError(f"cell/periodic has shape {per.shape}, expected (3,)")
    if d == 2 and g[2] != 0:
        raise StateError(
            f"cell/gravity has a z component {g[2]} in a 2D state (disks "
            "in the plane z = 0): it must be 0"
        )
    w = state.walls
    if w is None:
        return
    _check_walls(w, state)
    _check_wall_history(w, state)
    _check_grain_sides(w, state)


def _check_walls(w: Walls, state: State) -> None:
    nw = len(w)
    d = state.dimension
    for name in ("position", "side", "material", "velocity", "stress"):
        a = getattr(w, name)
        if a.shape != (nw,):
            raise StateError(f"walls/{name} has shape {a.shape}, expected ({nw},)")
    for name in ("position", "velocity"):
        _finite(f"walls/{name}", getattr(w, name))
    if np.any(np.isinf(w.stress)):
        raise StateError("walls/stress contains infinite values (NaN: velocity-controlled)")
    ok = np.isin(w.axis, np.arange(d))
    if not ok.all():
        k = int(np.argmin(ok))
        raise StateError(
            f"walls/axis of wall {k} is {w.axis[k]}: expected 0"
            f"{', 1 or 2' if d == 3 else ' or 1 (a 2D state)'}"
        )
    if not np.isin(w.side, (-1, 1)).all():
        k = int(np.argmin(np.isin(w.side, (-1, 1))))
        raise StateError(
            f"walls/side of wall {k} is {w.side[k]}: expected +1 (grains "
            "above the plane) or -1 (below)"
        )
    m = len(state.materials.density)
    if nw and (w.material.min() < 0 or w.material.max() >= m):
        raise StateError(
            f"walls/material refers to rows outside /materials (0..{m - 1}): "
            f"{w.material.min()}..{w.material.max()}"
        )
    per = state.periodic_axes
    for k in range(nw):
        if per[int(w.axis[k])]:
            raise StateError(
                f"wall {k} is on axis {int(w.axis[k])}, which is periodic "
                "(cell/periodic): a wall needs a bounded axis"
            )
    if np.any(w.stress[np.isfinite(w.stress)] <= 0):
        raise StateError("walls/stress must be > 0 (compression) where finite")


def _check_wall_history(w: Walls, state: State) -> None:
    nc = len(w.contact_pairs)
    if w.tangential_force.shape != (nc, 3):
        raise StateError(
            f"walls/contacts/tangential_force has shape "
            f"{w.tangential_force.shape}, expected ({nc}, 3)"
        )
    _finite("walls/contacts/tangential_force", w.tangential_force)
    p = w.contact_pairs
    if nc and (p[:, 0].min() < 0 or p[:, 0].max() >= state.n):
        raise StateError("walls/contacts/pairs refers to grains that do not exist")
    if nc and (p[:, 1].min() < 0 or p[:, 1].max() >= len(w)):
        raise StateError("walls/contacts/pairs refers to walls that do not exist")
    if state.dimension == 2 and nc and np.any(w.tangential_force[:, 2] != 0):
        raise StateError("walls/contacts/tangential_force has z components in a 2D state")


def _check_grain_sides(w: Walls, state: State) -> None:
    """Refuse a grain behind a wall, or overlapping it by more than its radius."""
    x = np.asarray(state.position, float)
    for k in range(len(w)):
        a = int(w.axis[k])
        dist = w.side[k] * (x[:, a] - w.position[k])
        bad = dist <= 0
        if bad.any():
            g = int(np.argmax(bad))
            raise StateError(
                f"grain {g} is behind wall {k} (its centre at x[{a}] = "
                f"{x[g, a]:.6g} m, the wall at {w.position[k]:.6g} m with the "
                f"grains on the side {'+' if w.side[k] > 0 else '-'}): it "
                "overlaps the wall by more than its radius"
            )


# ------------------------------------------------------------------ engine data
@dataclass
class WallStatic:
    """What the backends need of the walls and gravity for a run (embedded in 3D)."""

    gravity: np.ndarray  # (3,) m/s^2
    axis: np.ndarray  # (W,) int64
    side: np.ndarray  # (W,) float +-1
    stress: np.ndarray  # (W,) target (Pa; N/m in 2D), NaN: velocity-controlled
    # per (grain, wall) constants (N, W): k_H (or K_N), K_T/K_N, m* = m, R, capillary
    kh: np.ndarray
    at: np.ndarray
    ms: np.ndarray
    rad: np.ndarray
    cf: np.ndarray
    ca: np.ndarray
    cd: np.ndarray

    @property
    def active(self) -> bool:
        """Whether the run has walls or gravity (otherwise the kernels skip them)."""
        return len(self.axis) > 0 or bool(np.any(self.gravity != 0))

    @property
    def normal(self) -> np.ndarray:
        """(W, 3) unit normals side e_axis, pointing into the grains."""
        n = np.zeros((len(self.axis), 3))
        n[np.arange(len(self.axis)), self.axis] = self.side
        return n


def wall_static(state: State, law: ContactLaw) -> WallStatic:
    """The WallStatic of a State under a ContactLaw: the pair constants of each grain
    with each wall as the grain-grain ones with R_wall, m_wall -> infinity."""
    from openmm_gran.contact.cohesion import capillary_constants
    from openmm_gran.contact.law import effective_moduli

    w = state.walls
    n = state.n
    nw = 0 if w is None else len(w)
    R = np.repeat(state.radius[:, None], nw, axis=1)
    m = np.repeat(state.mass[:, None], nw, axis=1)
    mats = state.materials
    E = np.asarray(mats.young_modulus, float)
    nu = np.asarray(mats.poisson_ratio, float)
    gm = state.material[:, None]
    wm = (np.zeros(0, np.int64) if w is None else w.material.astype(np.int64))[None, :]
    with np.errstate(invalid="ignore"):
        estar, gstar = effective_moduli(E[gm], nu[gm], E[wm], nu[wm])
    model = law.model
    if law.normal.needs_materials:
        kh = (4.0 / 3.0) * estar * np.sqrt(R)
    else:
        kh = np.full((n, nw), float(model.normal_stiffness))
    ratio = model.tangential_ratio
    if ratio > 0 and ((law.tangential.name == "linear") or not law.tangential.active):
        at = np.full((n, nw), float(ratio))
    else:
        at = np.nan_to_num(4.0 * gstar / estar, nan=0.0)
    z = np.zeros((n, nw))
    cf, ca, cd = z, z.copy(), z.copy()
    if law.cohesive:  # R~ = 2 R_i R_j/(R_i + R_j) -> 2R: the constants of two radii 2R
        cf, ca, cd = capillary_constants(
            2 * R, 2 * R, model.surface_tension, model.contact_angle, model.bridge_volume
        )
    g = np.zeros(3) if state.gravity is None else np.asarray(state.gravity, float)
    axis = np.zeros(0, np.int64) if w is None else w.axis.astype(np.int64)
    side = np.zeros(0) if w is None else w.side.astype(float)
    stress = np.zeros(0) if w is None else w.stress.astype(float)
    c = lambda a: np.ascontiguousarray(a, float).reshape(n, nw)  # noqa: E731
    return WallStatic(g.copy(), axis, side, stress, c(kh), c(at), c(m), c(R), c(cf), c(ca), c(cd))


def branch(x: np.ndarray, wpos: np.ndarray, ws: WallStatic) -> np.ndarray:
    """(N, W, 3) branch vectors r = x - position e_axis (m) of every (grain, wall)."""
    r = np.repeat(np.asarray(x, float)[:, None, :], len(ws.axis), axis=1)
    for k, a in enumerate(ws.axis):
        r[:, k, a] = r[:, k, a] - wpos[k]
    return r


def overlap(r: np.ndarray, ws: WallStatic) -> np.ndarray:
    """(N, W) overlaps h = R - side (r . e_axis) (m); > 0 where the grain touches."""
    return ws.rad - np.einsum("gwa,wa->gw", r, ws.normal)


def initial_history(
    state: State,
    ws: WallStatic,
    law: ContactLaw,
    x: np.ndarray,
    shift_lengths: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(wpos, wvel, wfc (N, W, 3), wrb (N, W, 3)) of a State's walls for the engine, at
    the (wrapped, embedded) positions x: the branch vectors at these positions, the
    elastic normal force (or the stored net one, extras "walls/contacts/normal_force") plus
    the stored tangential force where the grain touches."""
    w = state.walls
    n, nw = len(x), len(ws.axis)
    if w is None:
        return np.zeros(0), np.zeros(0), np.zeros((n, 0, 3)), np.zeros((n, 0, 3))
    wpos = w.position.astype(float).copy()
    rb = branch(x, wpos, ws)
    h = overlap(rb, ws)
    nrm = ws.normal
    fn = np.where(h > 0, law.normal_force(np.maximum(h, 0.0), ws.kh), 0.0)
    p = w.contact_pairs.astype(np.int64)
    stored = state.extras.get("walls/contacts/normal_force")
    ft = np.zeros((n, nw, 3))
    if len(p):
        tf = np.asarray(w.tangential_force, float)
        nn = nrm[p[:, 1]]
        ft[p[:, 0], p[:, 1]] = tf - np.einsum("ka,ka->k", tf, nn)[:, None] * nn
        if stored is not None and len(np.asarray(stored).reshape(-1)) == len(p):
            fn[p[:, 0], p[:, 1]] = np.asarray(stored, float).reshape(-1)
    ft[h <= 0] = 0.0
    fc = fn[:, :, None] * nrm[None, :, :] + ft
    fc[h <= 0] = 0.0
    return wpos, w.velocity.astype(float).copy(), fc, rb


def forces(
    wfc: np.ndarray, wrb: np.ndarray, ws: WallStatic, mass: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) force and torque of the walls' contact forces (and gravity) on the grains:
    F = sum_w Fc + m g, T = -l n x Fc with the lever arm l = R - h/2."""
    n = len(mass)
    force = np.zeros((n, 3))
    torque = np.zeros((n, 3))
    h = overlap(wrb, ws)
    lever = np.where(h > 0, ws.rad - 0.5 * h, 0.0)
    nrm = ws.normal
    for k in range(len(ws.axis)):
        force += wfc[:, k]
        torque += -lever[:, k, None] * np.cross(nrm[k], wfc[:, k])
    if np.any(ws.gravity != 0):
        force += mass[:, None] * ws.gravity[None, :]
    return force, torque


def wall_forces(wfc: np.ndarray, ws: WallStatic) -> np.ndarray:
    """(W,) normal force on each wall (N, positive when the grains push it): the sum of
    the normal components of the contact forces of its grains."""
    return np.einsum("gwa,wa->w", wfc, ws.normal) if len(ws.axis) else np.zeros(0)


def walls_of_run(
    w0: Walls,
    ws: WallStatic,
    wpos: np.ndarray,
    wvel: np.ndarray,
    wfc: np.ndarray,
    wrb: np.ndarray,
    dimension: int,
) -> tuple[Walls, np.ndarray]:
    """The Walls of the engine's current state: positions, velocities, the (grain, wall)
    history of the touching combinations (tangential part, and the net normal force)."""
    h = overlap(wrb, ws)
    g, k = np.nonzero(h > 0)
    nrm = ws.normal
    fc = wfc[g, k]
    fnorm = np.einsum("ka,ka->k", fc, nrm[k])
    ft = fc - fnorm[:, None] * nrm[k]
    if dimension == 2:
        ft[:, 2] = 0.0
    out = Walls(
        w0.axis.copy(),
        np.array(wpos, float),
        w0.side.copy(),
        w0.material.copy(),
        np.array(wvel, float),
        w0.stress.copy(),
        np.stack([g, k], axis=1).astype(np.int64),
        ft,
    )
    return out, fnorm


def servo_velocities(
    ws: WallStatic,
    law: ContactLaw,
    wfc: np.ndarray,
    wrb: np.ndarray,
    area: np.ndarray,
    lengths: np.ndarray,
    density: float,
    chunk_time: float,
    loading: Loading,
    mean_mass: float,
    mean_diameter: float,
    integral: np.ndarray,
    dimension: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Velocities (m/s) of the stress-controlled walls for the next chunk, and the new
    integral term: the cell's proportional-integral law (`cell.Loading.compression_rates`)
    on the wall's axis, with the wall's normal stress F/A (A: the area of the cell face,
    its length in 2D) and the modulus L_axis sum K_N / A of its contacts (the stiffness of
    the wall if the grains behind its contacts were held: an upper bound, no overshoot).
    The compression rate times L_axis is the wall's speed towards the grains."""
    from openmm_gran.engine.cell import AxisControl, Loading

    nw = len(ws.axis)
    vel = np.zeros(nw)
    integral = np.array(integral, float).reshape(nw)
    h = overlap(wrb, ws)
    fw = wall_forces(wfc, ws)
    for k in np.nonzero(np.isfinite(ws.stress))[0]:
        t = h[:, k] > 0
        kn = float(np.sum(law.normal_stiffness(h[t, k], ws.kh[t, k]))) if t.any() else 0.0
        a = int(ws.axis[k])
        one = Loading(
            (AxisControl("stress", float(ws.stress[k])),) * 2,
            loading.max_inertial_number,
            loading.relaxation,
        )
        two = lambda v: np.array([v, v], float)  # noqa: E731 (a 2-axis Loading of one)
        rate, integ = one.compression_rates(
            two(fw[k] / area[k]),
            two(lengths[a] * kn / area[k]),
            two(lengths[a]),
            density,
            chunk_time,
            mean_mass,
            mean_diameter,
            two(integral[k]),
            dimension=dimension,
        )
        vel[k] = ws.side[k] * rate[0] * lengths[a]
        integral[k] = integ[0]
    return vel, integral


def face_areas(ws: WallStatic, lengths: np.ndarray, dimension: int) -> np.ndarray:
    """(W,) area of the cell face of each wall (m^2; its length in m in 2D)."""
    L = np.asarray(lengths, float)[:dimension]
    return np.array([float(np.prod(np.delete(L, a))) for a in ws.axis])
