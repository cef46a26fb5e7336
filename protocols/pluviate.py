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

import numpy as np

from openmm_gran.engine.walls import Walls
from openmm_gran.state.state import ContactModel, State

from . import common

G = 9.81
BATCH_COVER = 0.2  # grains per batch per a^2 of cross-section
POLYDISPERSITY = 0.05  # diameters uniform in a (1 ± this)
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
        return self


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
def deposit_top(x, radius, pairs, floor: float = 0.0) -> tuple[float, np.ndarray]:
    """(top of the deposit, mask of the deposited grains): the grains touching the floor or
    a grain; top = the highest z + R among them (the floor when none)."""
    on = (x[:, 2] - radius) <= floor
    pairs = np.asarray(pairs).reshape(-1, 2)
    on[pairs.ravel()] = True
    top = float(np.max(x[on, 2] + radius[on])) if on.any() else floor
    return top, on


def place_batch(rng, n: int, radius_new, x_old, r_old, top: float, W: float, clearance):
    """Random lateral positions of up to ``n`` new grains of radii ``radius_new`` with
    their bottom at ``clearance`` above ``top``, overlapping neither each other nor the
    grains ``x_old`` (periodic in x, y). Returns (positions (k, 3), indices (k,) of the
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


def add_grains(state: State, radius, position, speed: float) -> State:
    """``state`` with grains appended (at rest but for the downward ``speed``); the contact
    and wall history of the grains already there is kept (their indices do not change)."""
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
def weight(sim) -> float:
    return float(np.sum(sim.static.mass) * G)


def deposition_row(sim, inserted: int, diameter: float) -> list:
    """One row of TABLE_COLUMNS at the current time of ``sim``."""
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


def at_rest(sim, tol: common.Tolerances, diameter: float, load: float = 0.0) -> bool:
    """The equilibrium criteria of the module doc; ``load``: the force of the top wall."""
    rep = sim.equilibrium(1.0, tol.force, math.inf)
    w = weight(sim)
    floor = float(sim.wall_forces()[0])
    return bool(
        rep.max_force_ratio <= tol.force
        and rep.max_torque_ratio <= tol.force
        and sim.kinetic_energy() <= tol.kinetic * w * diameter
        and abs(floor - w - load) <= tol.stress * (w + load)
    )


def settle(sim, opts: common.RunOptions, diameter: float, load=None, desc="settling"):
    """Run ``sim`` until :func:`at_rest` (``load``: callable(sim) -> expected top wall force)
    or opts.max_steps; returns whether it came to rest."""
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
def rain_plan(p: PluviationParams, rng) -> tuple[np.ndarray, State, dict]:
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


def rain(p: PluviationParams, opts: common.RunOptions):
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


def compress(sim, p: PluviationParams, opts: common.RunOptions):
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


def bulk_contacts(state, margin: float):
    """Unit normals of the grain-grain contacts of ``state`` whose both grains lie more
    than ``margin`` above the floor and below the top of the deposit (the bulk slab)."""
    from openmm_gran.analysis import measures

    net = measures.contact_network(state)
    top, _ = deposit_top(state.position, state.radius, net.pairs)
    z = np.asarray(state.position)[:, 2]
    inside = (z > margin) & (z < top - margin)
    pairs = np.asarray(net.pairs).reshape(-1, 2)
    keep = inside[pairs[:, 0]] & inside[pairs[:, 1]]
    return np.asarray(net.normal)[keep], inside, top


def analyse(state, p: PluviationParams, slabs: int = 8) -> dict:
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
    normals, inside, _ = bulk_contacts(state, 2 * a)
    W2 = float(state.lengths[0] * state.lengths[1])
    bulk = dict(bounds=[2 * a, top - 2 * a], grains=int(inside.sum()), contacts=len(normals))
    if top > 4 * a and len(normals):
        prof = fabric.slab_profiles(state, 2, 1, bounds=(2 * a, top - 2 * a))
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


# ------------------------------------------------------------------ command line
def _add_deposit_options(ap) -> None:
    """The beads, the rain and the deposit: N, H_p*, Q*, the output, the seed, the lid."""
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
    ap.add_argument(
        "--width",
        type=float,
        default=8.0,
        metavar="W",
        help="lateral period of the box in bead diameters (default 8)",
    )


def _add_material_options(ap) -> None:
    """The contact law of the beads and the walls, and the platform."""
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
    ap.add_argument(
        "--platform",
        default="auto",
        help="Numba, CUDA, OpenCL, CPU, Reference or auto (default: CUDA if usable, else Numba)",
    )


def _add_rest_options(ap) -> None:
    """When the deposit is at rest, when to give up, and the outputs."""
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
    ap.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m protocols.pluviate",
        description="Pluviation: glass beads rained under gravity at a constant free-fall "
        "height H_p* = H_p/a and reduced flow rate Q* = Q/(ρ_p sqrt(a g)) onto "
        "a floor in a laterally periodic box, equilibrated under their weight "
        "([Roux-lectures-2], 'Pluviation'); optionally compressed oedometrically.",
    )
    _add_deposit_options(ap)
    _add_material_options(ap)
    _add_rest_options(ap)
    from openmm_gran.cli.arguments import HelpFormatter, numbers

    ap.formatter_class = HelpFormatter
    numbers(ap)
    return ap


def output_paths(out) -> tuple[Path, Path, Path]:
    out = Path(out)
    if out.suffix != ".h5":
        raise common.ProtocolError(f"--out must end in .h5, got {out}")
    return out, out.with_suffix(".csv"), out.with_suffix(".json")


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
    ).check()
    if not (args.max_steps >= 1):
        raise common.ProtocolError(f"--max-steps must be >= 1, got {args.max_steps}")
    paths = output_paths(args.out)
    common.check_outputs(paths, args.overwrite)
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
    )
    state.extras["protocol"] = {k: common._attr(v) for k, v in asdict(p).items() if v is not None}
    state.extras["protocol"]["name"] = "pluviate"
    for k in ("phi", "z", "z_star"):
        if k in res["bulk"]:
            state.extras[f"bulk_{k}"] = float(res["bulk"][k])
    save_state(state, paths[0], overwrite=args.overwrite)
    common.write_csv(paths[1], TABLE_COLUMNS, rows, args.overwrite)
    _write_json(paths[2], res, args.overwrite)
    b = res["bulk"]
    log(
        f"deposit: height {res['height_over_a']:.2f} a, Φ(bulk)={b.get('phi', float('nan')):.4f}"
        f" z(bulk)={b.get('z', float('nan')):.3f}, A2={res['orientation']['order4']['A2']:.4f}"
        f" A4={res['orientation']['order4']['A4']:.4f}; wrote {', '.join(map(str, paths))}"
    )
    if not ok:
        print(
            "python -m protocols.pluviate: warning: not at rest after --max-steps "
            f"{args.max_steps} (outputs written, at_rest false)",
            file=sys.stderr,
        )
        return common.EXIT_NOT_EQUILIBRATED
    return 0


def _write_json(path, res, overwrite) -> None:
    from openmm_gran.files.state_file import check_writable

    check_writable(path, overwrite)
    tmp = Path(path).with_name(f".{Path(path).name}.tmp")
    tmp.write_text(json.dumps(res, indent=1, default=float))
    tmp.replace(path)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return common.run_cli("python -m protocols.pluviate", _main, args)


if __name__ == "__main__":
    sys.exit(main())
