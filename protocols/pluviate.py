"""Pluviation: beads rained under gravity onto a floor at a constant free-fall height and a
controlled mass flow rate ([Roux-lectures-2], "Pluviation: principle, control parameters"
and "Simulating the pluviation process: results"; contract section 8).

    python -m protocols.pluviate --grains N --fall-height H_STAR --flow-rate Q_STAR
        --out OUT.h5 [--seed S] [--pressure PA] [--width W] [--overwrite] ...

Control parameters ([Roux-lectures-2]): H_p* = H_p/a, the free-fall height over the bead
diameter a, and Q* = Q/(ρ_p sqrt(a g)), Q the mass flow rate per unit area (kg m^-2 s^-1).

The box: x and y periodic, of side W a (``--width``, default 8), z bounded by a floor wall
(z = 0, the grains above it) and a ceiling wall far above the rain (never touched in
practice; it only bounds the box). Glass beads (protocols.common: a = 1 mm nominal,
E = 70 GPa, ν = 0.3, ρ_p = 2500 kg/m^3, μ = 0.3 default, normal damping ratio 0.5),
diameters uniform in a (1 ± 0.05) so that the first layer on the flat floor does not
crystallise, gravity g = 9.81 m/s^2 along -z.

Discretisation of the rain (as LAMMPS ``fix pour``, in batches): a batch of
n_b = ceil(BATCH_COVER W^2) grains (a fifth of the cross-section in grain counts) is inserted
every Δt_b = n_b m / (Q W^2 a^2), so that the mean mass flux is exactly Q. The grains of a
batch are placed at random lateral positions, without overlap, in a layer just above the
current top of the deposit (top = the highest point of the grains touching a grain or the
floor): the bottom of each grain at c = min(H_p, a) above the top, and it moves down with
the speed sqrt(2 g (H_p - c)) of a grain released at rest at H_p above the top (the free
fall in vacuum above is exact, a parabola, and is not simulated). H_p* = 0: the grains are
laid at rest on the surface. Grains that find no room are carried to the next batch.

After the last batch the deposit is equilibrated under its weight: the engine's net force
criterion (max net force / mean normal contact force <= --force-tol), the kinetic energy
relative to the weight (kinetic energy <= --kinetic-tol x Σ m g a), and the floor force
equal to the total weight within --stress-tol. ``--pressure P``: the deposit is then
compressed oedometrically (lateral periodic lengths fixed) by a stress-controlled top wall
brought down onto it and holding σzz = P (walls/stress, the cell's servo), until the same
criteria hold with the floor carrying P W^2 a^2 + the weight.

``--periodic-pressure P`` (docs/PLUVIATION.md, "The periodic slab"): then the bulk slab (the
grains more than BULK_MARGIN a above the floor and below the top) is cut, freed of walls and
gravity, closed periodically along z (the period its thickness, lengthened just enough that
no pair across the seam overlaps more than the slab's deepest contact), its seam closed
oedometrically at its own lateral stress (``--periodic-seam``), compressed isotropically
to P in the stress-controlled cell (protocols.equilibrate.equilibrate_state) and written as
OUT-periodic.h5, with its measures as cut, closed and compressed, its moduli
(probes.moduli), transversely isotropic constants about z and wave speeds in OUT.json.

Outputs: OUT.h5 (the state), OUT.csv (the deposition, one row per batch, columns
TABLE_COLUMNS), OUT.json (the parameters, the final measures, the slab profiles of Φ and z
along z (openmm_gran.analysis.fabric.slab_profiles), P(|cos θ|) about z with its Legendre fits to
orders 4 and 6, over all contacts and over the bulk slab, keys in docs/OUTPUTS.md).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from openmm_gran.engine.walls import Walls
from openmm_gran.state.state import ContactModel, State

from . import common

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Callable

    from openmm_gran.engine.simulation import Simulation

G = 9.81
BATCH_COVER = 0.2  # grains per batch per a^2 of cross-section
POLYDISPERSITY = 0.05  # diameters uniform in a (1 ± this)
BULK_MARGIN = 2.0  # the bulk slab: more than this many a above the floor, below the top
MIN_SLAB = 3.0  # --periodic-pressure: the thinnest slab cut (bead diameters)
SEAM_CLOSINGS = ("oedometric", "isotropic")  # --periodic-seam (docs/PLUVIATION.md)
LOOSEST_PHI = 0.45  # looser than any frictional packing (bounds of the deposit height)
TABLE_COLUMNS = [
    "time",
    "inserted",
    "deposited",
    "height",
    "phi",
    "kinetic_energy",
    "kinetic_ratio",
    "floor_force_ratio",
]


@dataclass
class PluviationParams:
    """The control parameters (module doc); SI units, H_p* and Q* dimensionless."""

    grains: int
    fall_height: float
    flow_rate: float
    seed: int = 0
    pressure: float | None = None
    width: float = 8.0
    friction: float = common.FRICTION
    damping: float = common.DAMPING
    diameter: float = common.DIAMETER
    young: float = common.YOUNG
    periodic_pressure: float | None = None
    periodic_seam: str = "oedometric"

    def check(self) -> PluviationParams:
        if int(self.grains) != self.grains or self.grains < 2:
            raise common.ProtocolError(f"--grains must be an integer >= 2, got {self.grains}")
        common.positive("--fall-height", self.fall_height, allow_zero=True)
        common.positive("--flow-rate", self.flow_rate)
        common.positive("--pressure", self.pressure)
        common.positive("--friction", self.friction, allow_zero=True)
        common.positive("--damping", self.damping, allow_zero=True)
        common.positive("--young", self.young)
        if self.pressure is not None and self.pressure > 1e-3 * self.young:
            raise common.ProtocolError(
                f"--pressure {self.pressure:g} Pa is too high for beads of --young "
                f"{self.young:g} Pa (overlaps beyond the elastic range): keep P <= 1e-3 E"
            )
        if not (np.isfinite(self.width) and self.width >= 3):
            raise common.ProtocolError(f"--width must be >= 3 (bead diameters), got {self.width}")
        self._check_periodic()
        return self

    def _check_periodic(self) -> None:
        """--periodic-pressure: > 0, elastic, and a deposit thick enough to leave a slab of
        MIN_SLAB a between the margins even at its loosest (Φ = LOOSEST_PHI)."""
        if self.periodic_seam not in SEAM_CLOSINGS:
            raise common.ProtocolError(
                f"--periodic-seam must be one of "
                f"{', '.join(SEAM_CLOSINGS)}, got {self.periodic_seam!r}"
            )
        P = common.positive("--periodic-pressure", self.periodic_pressure)
        if P is None:
            return
        if P > 1e-3 * self.young:
            raise common.ProtocolError(
                f"--periodic-pressure {P:g} Pa is too high for beads of --young "
                f"{self.young:g} Pa (overlaps beyond the elastic range): keep P <= 1e-3 E"
            )
        r_max = 0.5 * (1 + POLYDISPERSITY)
        h_max = self.grains * 4 / 3 * math.pi * r_max**3 / (LOOSEST_PHI * self.width**2)
        if h_max - 2 * BULK_MARGIN < MIN_SLAB:
            raise common.ProtocolError(
                f"--periodic-pressure: {self.grains} grains on a {self.width:g} a wide floor "
                f"make a deposit at most {h_max:.2f} a high, too thin to leave a slab of "
                f"{MIN_SLAB:g} a between the margins of {BULK_MARGIN:g} a (more --grains or a "
                "smaller --width)"
            )


# ------------------------------------------------------------------ the box
def _box(p: PluviationParams, radius, position, velocity, ceiling: float) -> State:
    a, W = p.diameter, p.width * p.diameter
    return State(
        radius=radius,
        position=position,
        velocity=velocity,
        cell=np.diag([W, W, ceiling]),
        materials=common.glass(young=p.young),
        contact_model=ContactModel(friction=float(p.friction), damping_ratio=float(p.damping)),
        gravity=np.array([0.0, 0.0, -G]),
        periodic=np.array([True, True, False]),
        walls=Walls([2, 2], [0.0, ceiling - 0.01 * a], [1, -1], [0, 0]),
    )


def ceiling_height(p: PluviationParams) -> float:
    """Height of the box: the deposit at Φ = 0.45 (looser than any frictional packing),
    the free fall above it and 4 a of margin (no grain rises above its release point)."""
    a = p.diameter
    vol = p.grains * math.pi * a**3 / 6
    return vol / (0.45 * (p.width * a) ** 2) + p.fall_height * a + 4 * a


def time_step(p: PluviationParams, state: State) -> float:
    """The engine's default time step at the stiffness of the larger of 100 kPa and the
    peak Hertz force of a bead hitting the floor at sqrt(2 g H_p) (as a pressure)."""
    from openmm_gran.engine.cell import Loading
    from openmm_gran.engine.simulation import default_dt

    a = p.diameter
    m = common.DENSITY * math.pi * a**3 / 6
    R = a / 2
    e_star = 1.0 / (2 * (1 - common.POISSON**2) / p.young)
    v2 = 2 * G * p.fall_height * a
    delta = (15 * m * v2 / (16 * e_star * math.sqrt(R))) ** 0.4
    f_peak = 4.0 / 3.0 * e_star * math.sqrt(R) * delta**1.5
    p_ref = max(1e5, f_peak * 6 * 0.64 / (math.pi * a * a), p.pressure or 0.0)
    load = Loading.mixed([("strain_rate", 0.0), ("strain_rate", 0.0), ("stress", p_ref)], 1e-3)
    st = state.copy()
    st.walls = None
    st.periodic = None
    st.gravity = None
    return default_dt(st, load)


# ------------------------------------------------------------------ the rain
def deposit_top(
    x: np.ndarray, radius: np.ndarray, pairs: np.ndarray, floor: float = 0.0
) -> tuple[float, np.ndarray]:
    """(top of the deposit (m), mask of the deposited grains): the grains touching the floor
    (at height ``floor``, m) or a grain of the contact ``pairs``; top = the highest z + R
    among them (the floor when none), from the positions ``x`` (N, 3) and ``radius`` (N,) in
    m."""
    on = (x[:, 2] - radius) <= floor
    pairs = np.asarray(pairs).reshape(-1, 2)
    on[pairs.ravel()] = True
    top = float(np.max(x[on, 2] + radius[on])) if on.any() else floor
    return top, on


def place_batch(
    rng: np.random.Generator,
    n: int,
    radius_new: np.ndarray,
    x_old: np.ndarray | list,
    r_old: np.ndarray | list,
    top: float,
    W: float,
    clearance: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Random lateral positions of up to ``n`` new grains of radii ``radius_new`` with
    their bottom at ``clearance`` above ``top``, overlapping neither each other nor the
    grains at ``x_old`` (N, 3) of radii ``r_old`` (N,) (periodic in x, y, of width ``W``;
    lengths in m). Returns (positions (k, 3), indices (k,) of the
    radii placed), k <= n."""
    xs, rs = list(x_old), list(r_old)
    out, used = [], []
    for k in range(n):
        r = radius_new[k]
        z = top + clearance + r
        for _ in range(50):
            c = np.array([rng.uniform(0, W), rng.uniform(0, W), z])
            if xs:
                d = np.asarray(xs) - c
                d[:, :2] -= np.rint(d[:, :2] / W) * W
                if np.any(np.einsum("ij,ij->i", d, d) < (np.asarray(rs) + r) ** 2):
                    continue
            out.append(c)
            used.append(k)
            xs.append(c)
            rs.append(r)
            break
    return np.asarray(out).reshape(-1, 3), np.asarray(used, np.int64)


def add_grains(state: State, radius: np.ndarray, position: np.ndarray, speed: float) -> State:
    """``state`` with grains of ``radius`` (k,) at ``position`` (k, 3) appended (m; at rest
    but for the downward ``speed``, m/s); the contact and wall history of the grains already there
    is kept (their indices do not change)."""
    s = state.copy()
    k = len(radius)
    v = np.zeros((k, 3))
    v[:, 2] = -speed
    s2 = State(
        radius=np.r_[s.radius, radius],
        position=np.r_[s.position, position],
        velocity=np.r_[s.velocity, v],
        angular_velocity=np.r_[s.angular_velocity, np.zeros((k, 3))],
        cell=s.cell,
        materials=s.materials,
        contact_model=s.contact_model,
        contacts=s.contacts,
        time=s.time,
        step=s.step,
        gravity=s.gravity,
        periodic=s.periodic,
        walls=s.walls,
    )
    return s2


# ------------------------------------------------------------------ measures of a run
def weight(sim: Simulation) -> float:
    """The weight of the grains of ``sim``, m g (N)."""
    return float(np.sum(sim.static.mass) * G)


def deposition_row(sim: Simulation, inserted: int, diameter: float) -> list:
    """One row of TABLE_COLUMNS at the current time of ``sim``, ``inserted`` grains so far;
    ``diameter`` (m) scales the kinetic energy (E_k / (m g d))."""
    x = sim.positions()
    r = sim.static.radius
    top, on = deposit_top(x, r, sim.contacts().pairs)
    W2 = float(sim.lengths[0] * sim.lengths[1])
    vol = float(np.sum(4.0 / 3.0 * math.pi * r[on] ** 3))
    phi = vol / (W2 * top) if top > 0 else 0.0
    ke = sim.kinetic_energy()
    w = weight(sim)
    return [
        sim.time,
        inserted,
        int(on.sum()),
        top,
        phi,
        ke,
        ke / (w * diameter),
        float(sim.wall_forces()[0]) / w,
    ]


def at_rest(sim: Simulation, tol: common.Tolerances, diameter: float, load: float = 0.0) -> bool:
    """The equilibrium criteria of the module doc (``diameter`` d, m: the kinetic energy
    against m g d); ``load``: the force of the top wall (N)."""
    rep = sim.equilibrium(1.0, tol.force, math.inf)
    w = weight(sim)
    floor = float(sim.wall_forces()[0])
    return bool(
        rep.max_force_ratio <= tol.force
        and rep.max_torque_ratio <= tol.force
        and sim.kinetic_energy() <= tol.kinetic * w * diameter
        and abs(floor - w - load) <= tol.stress * (w + load)
    )


def settle(
    sim: Simulation,
    opts: common.RunOptions,
    diameter: float,
    load: Callable[[Simulation], float] | None = None,
    desc: str = "settling",
) -> bool:
    """Run ``sim`` until :func:`at_rest` (``diameter`` in m; ``load``: callable(sim) ->
    expected top wall force, N) or opts.max_steps; returns whether it came to rest."""
    bar = None
    if opts.progress:
        from openmm_gran.reporters import progress_bar

        bar = progress_bar(None, desc=desc, dynamic_ncols=True)
    done = 0
    ok = False
    try:
        while done < opts.max_steps:
            if at_rest(sim, opts.tol, diameter, load(sim) if load else 0.0):
                ok = True
                break
            sim.run(opts.check_every)
            done += opts.check_every
            if bar is not None:
                bar.update(opts.check_every)
                w = weight(sim)
                bar.set_postfix_str(
                    f"E_k/(W a)={sim.kinetic_energy() / (w * diameter):.2g}"
                    f" floor/W={sim.wall_forces()[0] / w:.4f}",
                    refresh=False,
                )
    finally:
        if bar is not None:
            bar.close()
    return ok


# ------------------------------------------------------------------ the protocol
def rain_plan(p: PluviationParams, rng: np.random.Generator) -> tuple[np.ndarray, State, dict]:
    """The radii (placed grains first), the box with the first batch, and the batches'
    discretisation (module doc): batch_size, batch_steps, time_step, ... (OUT.json)."""
    a = p.diameter
    W = p.width * a
    radius = 0.5 * a * rng.uniform(1 - POLYDISPERSITY, 1 + POLYDISPERSITY, int(p.grains))
    m = common.DENSITY * math.pi * a**3 / 6
    n_b = max(1, math.ceil(BATCH_COVER * p.width**2))
    q = p.flow_rate * common.DENSITY * math.sqrt(a * G)  # kg m^-2 s^-1
    clearance = min(p.fall_height * a, a)
    speed = math.sqrt(2 * G * max(p.fall_height * a - clearance, 0.0))
    H = ceiling_height(p)
    first, used = place_batch(rng, n_b, radius, [], [], 0.0, W, clearance)
    radius = np.r_[radius[used], np.delete(radius, used)]
    state = _box(p, radius[: len(first)], first, np.tile([0, 0, -speed], (len(first), 1)), H)
    dt = time_step(p, state)
    steps = max(1, int(round(n_b * m / (q * W * W) / dt)))
    info = dict(
        batch_size=n_b,
        batch_steps=steps,
        batch_interval=steps * dt,
        time_step=dt,
        flow_rate_si=q,
        release_speed=speed,
        clearance=clearance,
        width=W,
        box_height=H,
    )
    return radius, state, info


def rain(p: PluviationParams, opts: common.RunOptions) -> tuple[Simulation, list, dict]:
    """Deposit the p.grains beads (module doc). Returns (Simulation, table rows, info)."""
    from openmm_gran.engine.simulation import Simulation

    p.check()
    rng = np.random.default_rng(int(p.seed))
    a = p.diameter
    radius, state, info = rain_plan(p, rng)
    first = state.position
    W, n_b, steps, dt = info["width"], info["batch_size"], info["batch_steps"], info["time_step"]
    speed, clearance, q = info["release_speed"], info["clearance"], info["flow_rate_si"]
    opts.log(
        f"pluviation: {p.grains} grains, batches of {n_b} every {steps} steps "
        f"({steps * dt:.3g} s, dt={dt:.3g} s), Q={q:.4g} kg/m^2/s, release speed "
        f"{speed:.3g} m/s at {clearance / a:.2g} a above the top"
    )
    rows = []
    bar = None
    if opts.progress:
        from openmm_gran.reporters import progress_bar

        bar = progress_bar(int(p.grains), desc="raining", unit="grain")
        bar.update(len(first))
    try:
        n = len(first)
        while True:
            sim = Simulation(state, platform=opts.platform, dt=dt)
            sim.run(steps)
            rows.append(deposition_row(sim, n, a))
            if n >= p.grains:
                break
            state = sim.state()
            top, _ = deposit_top(state.position, state.radius, state.contacts.pairs)
            k = min(n_b, p.grains - n)
            new, used = place_batch(
                rng, k, radius[n : n + k], state.position, state.radius, top, W, clearance
            )
            # the radii placed first, those that found no room wait for the next batch
            rest = np.delete(np.arange(n, len(radius)), used)
            radius = np.r_[radius[:n], radius[n + used], radius[rest]]
            state = add_grains(state, radius[n : n + len(new)], new, speed)
            n += len(new)
            if bar is not None:
                bar.update(len(new))
    finally:
        if bar is not None:
            bar.close()
    # the flux obtained: the mass inserted over the k batch intervals of the rain
    # (batches that found no room in full, in a rain too dense for its release speed,
    # lower it)
    t_last = rows[-1][0]
    mass = float(np.sum(common.DENSITY * 4 / 3 * math.pi * radius**3))
    info["flow_rate_achieved"] = mass / (W * W * t_last) / (common.DENSITY * math.sqrt(a * G))
    info["rain_volume_fraction"] = q / (common.DENSITY * speed) if speed > 0 else None
    return sim, rows, info


def compress(
    sim: Simulation, p: PluviationParams, opts: common.RunOptions
) -> tuple[Simulation, bool]:
    """Oedometric compression of the deposit of ``sim`` to σzz = p.pressure by a
    stress-controlled lid (module doc). Returns the Simulation of the compressed deposit
    and whether it came to rest."""
    from openmm_gran.engine.simulation import Simulation

    st = sim.state()
    top, _ = deposit_top(st.position, st.radius, st.contacts.pairs)
    top = max(top, float(np.max(st.position[:, 2] + st.radius)))
    w = st.walls
    st.walls = Walls(
        w.axis,
        [w.position[0], top + 1e-3 * p.diameter],
        w.side,
        w.material,
        stress=[np.nan, float(p.pressure)],
        contact_pairs=w.contact_pairs,
        tangential_force=w.tangential_force,
    )
    out = Simulation(st, platform=opts.platform, dt=time_step(p, st))
    area = float(out.lengths[0] * out.lengths[1])
    ok = settle(
        out,
        opts,
        p.diameter,
        load=lambda s: float(p.pressure) * area,
        desc=f"compressing to {p.pressure:g} Pa",
    )
    return out, ok


def bulk_grains(
    state: State, margin: float, pairs: np.ndarray | None = None
) -> tuple[np.ndarray, float]:
    """(mask of the grains whose centres lie more than ``margin`` (m) above the floor and below
    the top of the deposit (the bulk slab), top); ``pairs``: the contacts (default: the
    state's contact network)."""
    if pairs is None:
        from openmm_gran.analysis import measures

        pairs = measures.contact_network(state).pairs
    top, _ = deposit_top(state.position, state.radius, pairs)
    z = np.asarray(state.position)[:, 2]
    return (z > margin) & (z < top - margin), top


def bulk_contacts(state: State, margin: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Unit normals of the grain-grain contacts of ``state`` whose both grains lie more
    than ``margin`` (m) above the floor and below the top of the deposit (the bulk slab)."""
    from openmm_gran.analysis import measures

    net = measures.contact_network(state)
    inside, top = bulk_grains(state, margin, net.pairs)
    pairs = np.asarray(net.pairs).reshape(-1, 2)
    keep = inside[pairs[:, 0]] & inside[pairs[:, 1]]
    return np.asarray(net.normal)[keep], inside, top


def analyse(state: State, p: PluviationParams, slabs: int = 8) -> dict:
    """The measures of OUT.json (docs/OUTPUTS.md, "protocols.pluviate")."""
    from openmm_gran.analysis import fabric, measures

    a = p.diameter
    net = measures.contact_network(state)
    top, _ = deposit_top(state.position, state.radius, net.pairs)
    out = dict(
        height=top,
        height_over_a=top / a,
        profiles=fabric.slab_profiles(state, 2, slabs, bounds=(0.0, top)),
    )
    out["orientation"] = fabric.orientation_distribution(np.asarray(net.normal), 2)
    m = BULK_MARGIN * a
    normals, inside, _ = bulk_contacts(state, m)
    W2 = float(state.lengths[0] * state.lengths[1])
    bulk = dict(bounds=[m, top - m], grains=int(inside.sum()), contacts=len(normals))
    if top > 2 * m and len(normals):
        prof = fabric.slab_profiles(state, 2, 1, bounds=(m, top - m))
        bulk.update(
            phi=prof["phi"][0],
            z=prof["z"][0],
            z_star=prof["z_star"][0],
            x0=prof["x0"][0],
            orientation=fabric.orientation_distribution(normals, 2),
        )
    out["bulk"] = bulk
    r = np.asarray(state.radius)
    out["phi_mean"] = float(np.sum(4 / 3 * math.pi * r**3) / (W2 * top))
    return out


# ------------------------------------------------------------------ the periodic slab
def seam_height(
    position: np.ndarray, radius: np.ndarray, width: float, thickness: float, overlap: float
) -> float:
    """The smallest period along z, >= ``thickness``, at which no grain overlaps an image of
    another across the seam by more than ``overlap`` (m): max over the ordered pairs (i, j)
    of z_i - z_j + sqrt((R_i + R_j - overlap)^2 - d_xy^2), d_xy their lateral distance
    (minimum image of the lateral period ``width``)."""
    x = np.asarray(position, float)
    r = np.asarray(radius, float)
    d = x[:, None, :2] - x[None, :, :2]
    d -= np.rint(d / width) * width
    dxy2 = np.einsum("ijk,ijk->ij", d, d)
    reach2 = (r[:, None] + r[None, :] - overlap) ** 2 - dxy2
    dz = x[:, None, 2] - x[None, :, 2]
    need = np.where(reach2 > 0, dz + np.sqrt(np.maximum(reach2, 0.0)), -np.inf)
    np.fill_diagonal(need, -np.inf)
    return float(max(thickness, need.max()))


def cut_periodic(state: State, margin: float) -> tuple[State, dict]:
    """The bulk slab of the deposit ``state`` (:func:`bulk_grains`) closed periodically
    along z: no walls, no gravity, the grains shifted down by the lower bound of the slab,
    the period along z the slab thickness, lengthened to :func:`seam_height` so that the
    grains meeting across the seam overlap no more than the slab's own deepest contact.
    The contact history of the slab's pairs is kept. Returns (state, info)."""
    from openmm_gran.analysis import measures
    from openmm_gran.state.state import Contacts

    net = measures.contact_network(state)
    inside, top = bulk_grains(state, margin, net.pairs)
    lo, hi = margin, top - margin
    keep = np.flatnonzero(inside)
    if hi - lo < MIN_SLAB * 2 * float(np.mean(state.radius)) or len(keep) < 2:
        raise common.ProtocolError(
            f"--periodic-pressure: the deposit is {top:.3g} m high, too thin to leave a slab "
            f"of {MIN_SLAB:g} a between the margins of {margin:.3g} m"
        )
    x = np.asarray(state.position, float)[keep].copy()
    x[:, 2] -= lo
    r = np.asarray(state.radius, float)[keep]
    pairs = np.asarray(net.pairs).reshape(-1, 2)
    own = inside[pairs[:, 0]] & inside[pairs[:, 1]]
    overlap = float(np.max(net.overlap[own])) if own.any() else 0.0
    W = float(state.lengths[0])
    H = seam_height(x, r, W, hi - lo, overlap)
    new = np.full(state.n, -1, np.int64)
    new[keep] = np.arange(len(keep))
    c = state.contacts
    ci = np.asarray(c.pairs).reshape(-1, 2)
    ck = inside[ci[:, 0]] & inside[ci[:, 1]] if len(ci) else np.zeros(0, bool)
    contacts = Contacts(
        new[ci[ck]], np.asarray(c.image)[ck].copy(), np.asarray(c.tangential_force)[ck].copy()
    )
    ang = state.angular_velocity
    st = State(
        radius=r,
        position=x,
        velocity=np.asarray(state.velocity)[keep].copy(),
        angular_velocity=None if ang is None else np.asarray(ang)[keep].copy(),
        cell=np.diag([W, float(state.lengths[1]), H]),
        materials=state.materials,
        contact_model=state.contact_model,
        contacts=contacts,
    )
    info = dict(
        bounds=[lo, hi],
        thickness=hi - lo,
        cell_height=H,
        seam_gap=H - (hi - lo),
        seam_overlap=overlap,
        grains=len(keep),
    )
    return st, info


def periodic_measures(state: State) -> dict:
    """Φ, z, z*, x0, pressure, κ (protocols.common.state_measures) and the P(|cos θ|) fits
    about z of all the contacts (A2, A4 of the order-4 fit, A6 of the order-6 one)."""
    from openmm_gran.analysis import fabric, measures

    out = {k: float(v) for k, v in common.state_measures(state).items()}
    normals = np.asarray(measures.contact_network(state).normal)
    if len(normals):
        o = fabric.orientation_distribution(normals, 2)
        out.update(
            contacts=len(normals), A2=o["order4"]["A2"], A4=o["order4"]["A4"], A6=o["order6"]["A6"]
        )
    return out


def periodic_moduli(state: State) -> dict:
    """probes.moduli of the periodic slab (its C, as ``python -m probes.moduli`` gives it),
    the transversely isotropic constants about z, the ratio C33/C11 of the longitudinal
    moduli along z and across (``longitudinal_ratio`` = C_LL/C_TT of
    probes.moduli.transversely_isotropic) and the wave speeds along z and across it
    (openmm_gran.analysis.fabric.wave_speeds at the density ρ_p Φ of the packing)."""
    from openmm_gran.analysis.fabric import wave_speeds
    from probes.moduli import compute_moduli
    from probes.network import contact_network

    net = contact_network(state)
    if not net.active.sum():
        raise common.ProtocolError(
            "--periodic-pressure: the compressed slab has no backbone contacts (no moduli)"
        )
    m = compute_moduli(net, axis=2)  # its transversely_isotropic and density are about z
    C = np.asarray(m["C"])
    ti = m["transversely_isotropic"]
    rho = float(m["density"])
    out = dict(
        C=C.tolist(),
        transversely_isotropic=ti,
        longitudinal_ratio=ti["C11"] / ti["C22"],
        C33_over_C11=float(C[2, 2] / C[0, 0]),
        bulk_modulus=m["bulk_modulus"],
        shear_modulus=m["shear_modulus"],
        zero_modes=m["zero_modes"],
        density=rho,
        backbone_coordination=m["backbone_coordination"],
        rattler_fraction=m["rattler_fraction"],
        pressure=m["pressure"],
    )
    out["wave_speeds"] = wave_speeds(C, rho, 2) if not m["zero_modes"] else None
    return out


def close_seam(cut: State, opts: common.RunOptions) -> tuple[State, dict]:
    """The seam of the slab ``cut`` closed oedometrically: the lateral lengths fixed, σzz
    servoed to the mean lateral stress the slab carries as cut (its own), equilibrated with
    the criteria of opts.tol. Returns (state, dict: seam_stress, steps, equilibrated,
    lengths, stress and the measures of :func:`periodic_measures`)."""
    from openmm_gran.analysis import measures
    from openmm_gran.engine.cell import Loading

    sig = np.diag(measures.network_stress(measures.contact_network(cut)))
    s0 = float(np.mean(sig[:2]))
    if not s0 > 0:
        raise common.ProtocolError(
            "--periodic-seam oedometric: the slab as cut carries no "
            "lateral stress to close its seam at"
        )
    load = Loading.mixed([("strain_rate", 0.0), ("strain_rate", 0.0), ("stress", s0)], 1e-3)
    sim = common.make_sim(cut, opts.platform, load)
    rep, steps = common.equilibrate(
        sim, opts.tol, opts.max_steps, progress=opts.progress, desc="closing the seam"
    )
    st = sim.state()
    info = dict(
        seam_stress=s0,
        steps=int(steps),
        equilibrated=bool(rep.ok),
        lengths=np.asarray(st.lengths, float).tolist(),
        stress=np.diag(np.asarray(st.extras["cell/stress"], float)).tolist(),
    )
    info.update(periodic_measures(st))
    return st, info


def periodic_compression(
    state: State, p: PluviationParams, opts: common.RunOptions
) -> tuple[State, dict, bool]:
    """Cut the bulk slab of the deposit ``state`` (:func:`cut_periodic`), close its seam
    (p.periodic_seam "oedometric": :func:`close_seam` first; "isotropic": by the
    compression itself), compress it isotropically to p.periodic_pressure in the
    stress-controlled periodic cell with the equilibration of protocols.equilibrate (the
    same criteria, opts.tol), and measure it as cut, closed and compressed, with its moduli.
    Returns (compressed state, dict for OUT.json, ok)."""
    from .equilibrate import equilibrate_state

    P = float(p.periodic_pressure)
    cut, info = cut_periodic(state, BULK_MARGIN * p.diameter)
    opts.log(
        f"periodic slab: {info['grains']} grains, {info['thickness'] / p.diameter:.2f} a "
        f"thick, cell height {info['cell_height'] / p.diameter:.2f} a; seam closed "
        f"{p.periodic_seam}, compressed isotropically to {P:g} Pa"
    )
    info.update(seam_closing=p.periodic_seam, cut=periodic_measures(cut), closed=None)
    ok = True
    if p.periodic_seam == "oedometric":
        cut, info["closed"] = close_seam(cut, opts)
        ok = info["closed"]["equilibrated"]
    st, rep = equilibrate_state(
        cut,
        [P, P, P],
        platform=opts.platform,
        tol=opts.tol,
        max_steps=opts.max_steps,
        progress=opts.progress,
    )
    info.update(
        pressure_target=P,
        equilibrated=bool(rep.ok and ok),
        steps=int(st.extras["protocol"]["steps"]),
        stress=np.diag(np.asarray(st.extras["cell/stress"], float)).tolist(),
        lengths=np.asarray(st.lengths, float).tolist(),
    )
    info["compressed"] = periodic_measures(st)
    info["moduli"] = periodic_moduli(st)
    st.extras["protocol"] = {k: common._attr(v) for k, v in asdict(p).items() if v is not None}
    st.extras["protocol"]["name"] = "pluviate-periodic"
    return st, info, bool(rep.ok and ok)


# ------------------------------------------------------------------ command line
def _add_deposit_options(ap) -> None:
    """The deposit: size, rain, outputs, the lid compression."""
    ap.add_argument(
        "--grains", type=int, required=True, metavar="N", help="number of beads (required)"
    )
    ap.add_argument(
        "--fall-height",
        type=float,
        required=True,
        metavar="H_STAR",
        help="free-fall height over the top of the deposit, in bead diameters "
        "H_p* = H_p/a (-, >= 0; required)",
    )
    ap.add_argument(
        "--flow-rate",
        type=float,
        required=True,
        metavar="Q_STAR",
        help="reduced mass flow rate per unit area Q* = Q/(ρ_p sqrt(a g)) (-, > 0; required)",
    )
    ap.add_argument(
        "--out",
        required=True,
        metavar="OUT.h5",
        help="final state; OUT.csv (deposition table) and OUT.json (profiles, fabric) beside it",
    )
    ap.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    ap.add_argument(
        "--pressure",
        type=float,
        default=None,
        metavar="PA",
        help="then compress oedometrically under a stress-controlled top wall "
        "to σzz = PA (Pa; default: no compression)",
    )


def _add_periodic_options(ap) -> None:
    """The periodic slab cut from the deposit (--periodic-pressure)."""
    ap.add_argument(
        "--periodic-pressure",
        type=float,
        default=None,
        metavar="PA",
        help="then cut the bulk slab (2 a above the floor, 2 a below the top), "
        "close it periodically along z without walls or gravity, compress "
        "it isotropically to PA (Pa) in the stress-controlled cell and "
        "measure its moduli and wave speeds: OUT-periodic.h5, key "
        "'periodic' of OUT.json (default: not done)",
    )
    ap.add_argument(
        "--periodic-seam",
        default="oedometric",
        metavar="|".join(SEAM_CLOSINGS),
        help="how the seam of --periodic-pressure is closed: oedometric (first, "
        "the lateral lengths fixed and σzz at the slab's own lateral "
        "stress; default) or isotropic (by the compression to PA itself)",
    )


def _add_material_options(ap) -> None:
    """The box and the beads."""
    ap.add_argument(
        "--width",
        type=float,
        default=8.0,
        metavar="W",
        help="lateral period of the box in bead diameters (default 8)",
    )
    ap.add_argument(
        "--friction",
        type=float,
        default=common.FRICTION,
        help=f"intergranular friction μ (default {common.FRICTION})",
    )
    ap.add_argument(
        "--damping",
        type=float,
        default=common.DAMPING,
        help=f"normal damping ratio ζ (default {common.DAMPING})",
    )
    ap.add_argument(
        "--young",
        type=float,
        default=common.YOUNG,
        metavar="PA",
        help=f"Young modulus of the beads and the walls (default glass, "
        f"{common.YOUNG:g} Pa; a softer value shortens the run: the time "
        "step grows as E^-0.4)",
    )


def _add_rest_options(ap) -> None:
    """The platform and the criteria of rest."""
    ap.add_argument(
        "--platform",
        default="auto",
        help="Numba, CUDA, OpenCL, CPU, Reference or auto (default: CUDA if usable, else Numba)",
    )
    ap.add_argument(
        "--stress-tol",
        type=float,
        default=1e-3,
        help="at rest: |floor force - weight (- lid force)| / that force (default 1e-3)",
    )
    ap.add_argument(
        "--force-tol",
        type=float,
        default=1e-3,
        help="at rest: max net force / mean normal force (default 1e-3)",
    )
    ap.add_argument(
        "--kinetic-tol",
        type=float,
        default=1e-6,
        help="at rest: kinetic energy / (total weight x a) (default 1e-6)",
    )
    ap.add_argument(
        "--max-steps",
        type=int,
        default=50_000_000,
        help="give up settling (and compressing) after this many time steps",
    )


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m protocols.pluviate",
        description="Pluviation: glass beads rained under gravity at a constant free-fall "
        "height H_p* = H_p/a and reduced flow rate Q* = Q/(ρ_p sqrt(a g)) onto "
        "a floor in a laterally periodic box, equilibrated under their weight "
        "([Roux-lectures-2], 'Pluviation'); optionally compressed oedometrically.",
    )
    _add_deposit_options(ap)
    _add_periodic_options(ap)
    _add_material_options(ap)
    _add_rest_options(ap)
    ap.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    from openmm_gran.cli.arguments import HelpFormatter, numbers

    ap.formatter_class = HelpFormatter
    numbers(ap)
    return ap


def output_paths(out: str | Path) -> tuple[Path, Path, Path]:
    out = Path(out)
    if out.suffix != ".h5":
        raise common.ProtocolError(f"--out must end in .h5, got {out}")
    return out, out.with_suffix(".csv"), out.with_suffix(".json")


def periodic_path(out: str | Path) -> Path:
    """OUT-periodic.h5: the periodic slab of --periodic-pressure."""
    out = Path(out)
    return out.with_name(f"{out.stem}-periodic.h5")


def _main(args) -> int:
    from openmm_gran.files.state_file import save_state

    p = PluviationParams(
        args.grains,
        args.fall_height,
        args.flow_rate,
        args.seed,
        args.pressure,
        args.width,
        args.friction,
        args.damping,
        young=args.young,
        periodic_pressure=args.periodic_pressure,
        periodic_seam=args.periodic_seam,
    ).check()
    if not (args.max_steps >= 1):
        raise common.ProtocolError(f"--max-steps must be >= 1, got {args.max_steps}")
    paths = output_paths(args.out)
    extra = [periodic_path(args.out)] if p.periodic_pressure is not None else []
    common.check_outputs([*paths, *extra], args.overwrite)
    log = (lambda m: None) if args.quiet else (lambda m: print(m, file=sys.stderr))
    opts = common.RunOptions(
        platform=args.platform,
        tol=common.tolerances(args),
        max_steps=args.max_steps,
        progress=not args.quiet,
        log=log,
    )
    sim, rows, info = rain(p, opts)
    ok = settle(sim, opts, p.diameter, desc="settling under the weight")
    rows.append(deposition_row(sim, p.grains, p.diameter))
    if ok and p.pressure is not None:
        sim, ok = compress(sim, p, opts)
    state = sim.state()
    res = analyse(state, p)
    res.update(
        parameters=asdict(p),
        discretisation=info,
        at_rest=bool(ok),
        table=str(paths[1].name),
        state=str(paths[0].name),
        steps=int(sim.step_count),
        lid_stress=(float(sim.wall_stresses()[1]) if p.pressure else None),
        floor_force=float(sim.wall_forces()[0]),
        floor_force_over_weight=float(sim.wall_forces()[0]) / weight(sim),
        periodic=None,
    )
    slab, ok_periodic = None, True
    if ok and extra:
        slab, res["periodic"], ok_periodic = periodic_compression(state, p, opts)
        res["periodic"]["state"] = extra[0].name
    state.extras["protocol"] = {k: common._attr(v) for k, v in asdict(p).items() if v is not None}
    state.extras["protocol"]["name"] = "pluviate"
    for k in ("phi", "z", "z_star"):
        if k in res["bulk"]:
            state.extras[f"bulk_{k}"] = float(res["bulk"][k])
    save_state(state, paths[0], overwrite=args.overwrite)
    if slab is not None:
        save_state(slab, extra[0], overwrite=args.overwrite)
    common.write_csv(paths[1], TABLE_COLUMNS, rows, args.overwrite)
    _write_json(paths[2], res, args.overwrite)
    _log_result(log, res, paths + tuple(extra if slab is not None else ()))
    if not ok or not ok_periodic:
        what = "the deposit" if not ok else "the periodic slab"
        print(
            f"python -m protocols.pluviate: warning: {what} not at rest after --max-steps "
            f"{args.max_steps} (outputs written, at_rest or periodic.equilibrated false)",
            file=sys.stderr,
        )
        return common.EXIT_NOT_EQUILIBRATED
    return 0


def _log_result(log, res, paths) -> None:
    b = res["bulk"]
    log(
        f"deposit: height {res['height_over_a']:.2f} a, Φ(bulk)={b.get('phi', float('nan')):.4f}"
        f" z(bulk)={b.get('z', float('nan')):.3f}, A2={res['orientation']['order4']['A2']:.4f}"
        f" A4={res['orientation']['order4']['A4']:.4f}; wrote {', '.join(map(str, paths))}"
    )
    per = res.get("periodic")
    if per:
        c, m = per["compressed"], per["moduli"]
        log(
            f"periodic slab at {per['pressure_target']:g} Pa: Φ={c['phi']:.4f} z={c['z']:.3f} "
            f"A2={c.get('A2', float('nan')):.4f}, C33/C11={m['longitudinal_ratio']:.3f}"
        )


def _write_json(path, res, overwrite) -> None:
    from openmm_gran.files.state_file import check_writable

    check_writable(path, overwrite)
    tmp = Path(path).with_name(f".{Path(path).name}.tmp")
    tmp.write_text(json.dumps(res, indent=1, default=float))
    tmp.replace(path)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return common.run_cli("python -m protocols.pluviate", _main, args)


if __name__ == "__main__":
    sys.exit(main())
