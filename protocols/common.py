"""Machinery shared by the protocols.

* glass-bead defaults of the reference studies (diameter 1 mm, E = 70 GPa, nu = 0.3,
  2500 kg/m^3, mu = 0.3) and the default normal damping ratio 0.5 (fraction of critical;
  irrelevant in the quasistatic limit, [Roux-review] section 2.1);
* :func:`equilibrate`: run a Simulation under its loading until the engine's equilibrium
  criteria hold, with a progress bar (pressure, solid fraction, stress error, rate), and
  periodic checkpoints;
* :func:`state_measures` / :func:`annotate`: the internal-state numbers (Phi, z, z*, x0, x2,
  kappa, I, mu, zeta) computed with :mod:`openmm_gran.analysis.measures` and written into the state
  (root attributes, and a ``/protocol`` group with the protocol parameters);
* :func:`freeze` / :func:`sim_state`: the frozen contact list option (``--frozen-contacts``,
  [Roux-review] Fig. 24) and states that record it;
* :class:`Perturbation` / :func:`perturb`: repeated random force perturbations of all
  grains (``--perturb-amplitude``, [Roux-lectures-2] creep in regime II), applied as impulses;
* :class:`Checkpoint`: the interruption-safe checkpoint file next to an output
  (:class:`openmm_gran.files.checkpoint.StateCheckpoint`);
* :func:`run_cli`: error handling of the commands (one-line message on stderr, exit 2;
  Ctrl-C/SIGTERM: exit 130 after the last checkpoint was written).
"""

from __future__ import annotations

import math
import os
import signal
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from openmm_gran.analysis import measures
from openmm_gran.files.checkpoint import StateCheckpoint, param_attr
from openmm_gran.files.state_file import check_writable
from openmm_gran.state.state import Materials, StateError

if TYPE_CHECKING:  # the annotations only
    import argparse
    from collections.abc import Callable, Iterable, Sequence
    from typing import Any

    from openmm_gran.engine.cell import Loading
    from openmm_gran.engine.simulation import EquilibriumReport, Simulation
    from openmm_gran.state.state import ContactModel, State

DIAMETER = 1e-3  # m
YOUNG = 70e9  # Pa
POISSON = 0.3
DENSITY = 2500.0  # kg/m^3
FRICTION = 0.3
DAMPING = 0.5  # normal viscous damping, fraction of critical
EXIT_USAGE = 2
EXIT_NOT_EQUILIBRATED = 3
EXIT_INTERRUPTED = 130


class ProtocolError(Exception):
    """A user error or an impossible request (the message names the problem)."""


class Interrupted(Exception):
    """Raised after Ctrl-C once the checkpoint has been written."""


def glass(young: float = YOUNG, poisson: float = POISSON, density: float = DENSITY) -> Materials:
    """One material of the protocols: Young's modulus ``young`` (Pa), Poisson's ratio
    ``poisson`` (-) and the grains' ``density`` (kg/m³); glass beads by default."""
    return Materials(
        np.array([float(young)]), np.array([float(poisson)]), np.array([float(density)])
    )


@dataclass
class RunOptions:
    """How a protocol runs, passed as one object: the engine ``platform``, the equilibrium
    tolerances ``tol`` (default `Tolerances()`), ``max_steps`` per stage, ``check_every``
    steps between equilibrium tests, ``progress`` bars, and ``log`` (callable(str)) for its
    messages (default: silent)."""

    platform: str = "auto"
    tol: Tolerances | None = None
    max_steps: int = 50_000_000
    check_every: int = 500
    progress: bool = False
    log: object = None

    def __post_init__(self):
        self.tol = self.tol or Tolerances()
        self.log = self.log or (lambda s: None)


@dataclass
class Tolerances:
    """Equilibrium criteria of the engine (Simulation.equilibrium): relative stress error,
    max net force / <F_N>, kinetic / elastic energy."""

    stress: float = 1e-3
    force: float = 1e-3
    kinetic: float = 1e-6

    @classmethod
    def fast(cls) -> Tolerances:
        """Looser criteria used by the quick tests (as in tests/test_engine.py)."""
        return cls(1e-2, 1e-2, 1e-4)


# ------------------------------------------------------------------ measures
def is_frictionless(contact_model: ContactModel) -> bool:
    """Whether the contact law of ``contact_model`` is frictionless (the law decides)."""
    return bool(contact_model.law().frictionless)


def contact_measures(sim: Simulation) -> dict:
    """z, x0, z*, x2 of the current contacts of a Simulation (rattler rule from its
    current friction)."""
    c = sim.contacts()
    fr = sim.law.frictionless
    return measures.coordination_measures(
        c.pairs, len(sim.static.radius), fr, dimension=sim.dimension
    )


def state_measures(state: State) -> dict:
    """Phi, e, z, x0, z*, x2, z**, pressure, kappa of a state (frictional rattler rule when
    its friction is > 0)."""
    sig = state.extras.get("cell/stress")
    if int(state.extras.get("contacts_frozen", 0)):
        # a state of a run with a frozen contact list: pairs outside the list may overlap
        # without interacting, so the contacts are the engine's list, not the geometry
        pairs = np.asarray(state.contacts.pairs).reshape(-1, 2)
    else:
        net = measures.contact_network(state)
        pairs = net.pairs
        if sig is None:
            sig = measures.network_stress(net)
    if sig is None:
        sig = measures.network_stress(measures.contact_network(state))
    dim = int(state.dimension)
    cm = measures.coordination_measures(
        pairs, state.n, is_frictionless(state.contact_model), dimension=dim
    )
    phi = measures.solid_fraction(state)
    sig = np.asarray(sig)[:dim, :dim]
    p = float(np.trace(sig) / dim)
    kappa = measures.stiffness_number(
        state.contact_model, state.materials, p, 2.0 * float(state.radius.mean()), dim
    )
    out = {
        "phi": phi,
        "e": measures.void_ratio(phi),
        "z": cm["z"],
        "x0": cm["x0"],
        "z_star": cm["z_star"],
        "x2": cm["x2"],
        "z_star_star": cm["z_star_star"],
        "pressure": p,
        "kappa": kappa,
    }
    return out


def annotate(state: State, protocol: dict, inertial_number: float | None = None) -> dict:
    """Store the measures and the dimensionless numbers (kappa, I, mu, zeta) in
    ``state.extras`` (root attributes) and the protocol parameters in ``/protocol``;
    returns the measures."""
    m = state_measures(state)
    cm = state.contact_model
    m.update({"friction": float(cm.friction), "damping_ratio": float(cm.damping_ratio)})
    if inertial_number is not None:
        m["inertial_number"] = float(inertial_number)
    for k, v in m.items():
        state.extras[k] = float(v)
    dim = dict(state.extras.get("dimensionless") or {})
    dim.update(
        {"kappa": m["kappa"], "friction": m["friction"], "damping_ratio": m["damping_ratio"]}
    )
    if inertial_number is not None:
        dim["inertial_number"] = float(inertial_number)
    state.extras["dimensionless"] = dim
    state.extras["protocol"] = {k: _attr(v) for k, v in protocol.items() if v is not None}
    return m


_attr = param_attr  # a parameter as an HDF5 attribute (bools 0/1, lists as arrays)


def stress_unit(dimension: int = 3) -> str:
    """The unit of stresses and pressures: Pa in 3D, N/m (force per unit length) in 2D."""
    return "Pa" if int(dimension) == 3 else "N/m"


def format_measures(m: dict, dimension: int = 3) -> str:
    """One line of the measures ``m`` (annotate); the pressure in Pa, or N/m for disks."""
    unit = stress_unit(dimension)
    keys = [
        ("phi", "Φ", ".4f"),
        ("z", "z", ".3f"),
        ("z_star", "z*", ".3f"),
        ("x0", "x0", ".3f"),
        ("pressure", f"P[{unit}]", ".4g"),
        ("kappa", "κ", ".4g"),
        ("inertial_number", "I", ".2g"),
        ("friction", "μ", ".3g"),
        ("damping_ratio", "ζ", ".3g"),
    ]
    return "  ".join(f"{lab}={m[k]:{fmt}}" for k, lab, fmt in keys if k in m)


# ------------------------------------------------------------------ running
def stress_error(sim: Simulation) -> float:
    """Max relative error on the stress-controlled axes of the current loading, against
    the targets its servo holds (`Loading.stress_error`: that of their mean stress for a
    homothetic loading; at constant mean stress, against (d p - σ_strained)/(number of
    stress axes))."""
    return sim.loading.stress_error(np.diag(sim.stress()))


def equilibrate(
    sim: Simulation,
    tol: Tolerances,
    max_steps: int,
    check_every: int = 500,
    progress: bool = False,
    desc: str = "equilibrating",
    checkpoint: Callable[[Simulation], None] | None = None,
    on_check: Callable[[Simulation], None] | None = None,
    anchor: int | None = None,
) -> tuple[EquilibriumReport, int]:
    """Run ``sim`` under its loading until Simulation.equilibrium(tol) holds or max_steps.

    The (costly) full equilibrium test runs only when the cheap stress test passes, every
    ``check_every`` steps counted from ``anchor`` (default: the step it starts at), which it
    leaves in ``sim.equilibrate_anchor``. ``checkpoint``: a callable(sim) called between
    blocks (it decides itself whether to write). ``on_check``: callable(sim) after each
    block (e.g. a recorder).

    Resuming: a checkpoint written on Ctrl-C stops in the middle of a block. Passing the
    anchor it stored makes the resumed run finish that block before its first test, so
    that the tests (and thus the step at which the equilibration stops, and the rows of
    ``on_check``) fall on the same steps as in the uninterrupted run.
    Returns (EquilibriumReport, steps done since the anchor)."""
    bar = None
    if progress:
        from openmm_gran.reporters import progress_bar

        # no honest ETA for an equilibration: steps, rate, and the current P, Φ, error
        bar = progress_bar(None, desc=desc, dynamic_ncols=True)
    start = int(sim.step_count)
    anchor = start if anchor is None else int(anchor)
    sim.equilibrate_anchor = anchor
    done = start - anchor
    # resumed in the middle of a block: the rest of it first, then the usual cadence
    rest = (-done) % check_every if done > 0 else 0
    rep = None
    err = float("nan")
    try:
        while True:
            if not rest:
                err = stress_error(sim)
                if err <= tol.stress:
                    rep = sim.equilibrium(tol.stress, tol.force, tol.kinetic)
                    if rep.ok:
                        break
            if done >= max_steps:
                break
            k = int(min(rest or check_every, max_steps - done))
            rest = 0
            sim.run(k)
            done += k
            if bar is not None:
                bar.update(k)
                phi = sim.state_solid_fraction()
                bar.set_postfix_str(
                    f"P={sim.pressure():.4g} Pa Φ={phi:.4f} err={err:.2g}", refresh=False
                )
            if on_check is not None:  # before the checkpoint, which stores its rows
                on_check(sim)
            if checkpoint is not None:
                checkpoint(sim)
    finally:
        if bar is not None:
            # no total for an equilibration: the bar says why it stopped
            if rep is not None and rep.ok:
                bar.set_postfix_str(f"equilibrium reached after {done} steps", refresh=False)
            elif done >= max_steps:
                bar.set_postfix_str(
                    f"stopped: --max-steps {max_steps} reached without equilibrium", refresh=False
                )
            else:
                bar.set_postfix_str("interrupted", refresh=False)
            bar.close()
    if rep is None or not rep.ok:
        rep = sim.equilibrium(tol.stress, tol.force, tol.kinetic)
    return rep, done


def make_sim(state: State, platform: str, loading: Loading, dt: float | None = None) -> Simulation:
    """The Simulation of ``state`` under ``loading`` on ``platform``; ``dt``: the time step
    (s; default: 0.05 sqrt(m/K_N), `openmm_gran.engine.simulation.default_dt`)."""
    from openmm_gran.engine.simulation import Simulation

    return Simulation(state, platform=platform, loading=loading, dt=dt)


# ------------------------------------------------------------------ frozen contact list
def freeze(sim: Simulation, frozen: bool, log: Callable[[str], None] | None = None) -> int | None:
    """Freeze the contact list of ``sim`` when ``frozen`` (Simulation.freeze_contacts: the
    pairs touching now keep interacting and may open and close again, no new contact
    forms; the fixed-network response of [Roux-review] Fig. 24). Returns the number of frozen
    pairs (None when not frozen).

    The engine saves the frozen list with the state (extras ``contacts/frozen_pairs``,
    ``contacts/frozen_image``) and restores it when a Simulation is made from that state.
    A Simulation whose list is already frozen (a run resumed from a checkpoint or a saved
    level) keeps the restored list exactly, pairs that are open at that moment included;
    only a Simulation without one freezes the pairs touching now."""
    if not frozen:
        return None
    if sim.contacts_frozen:
        n = len(sim.state().extras["contacts/frozen_pairs"])
        if log is not None:
            log(f"contact list frozen: {n} pairs restored from the saved state")
        return n
    n = sim.freeze_contacts(True)
    if log is not None:
        log(f"contact list frozen: {n} contacts, no new contact can form")
    return n


def sim_state(sim: Simulation) -> State:
    """sim.state(), flagged ``contacts_frozen`` = 1 when its contact list is frozen (then
    :func:`state_measures` counts the contacts of the engine's list, not the geometric
    overlaps: pairs outside a frozen list may interpenetrate without interacting)."""
    st = sim.state()
    if sim.contacts_frozen:
        st.extras["contacts_frozen"] = 1
    return st


# ------------------------------------------------------------------ random perturbations
@dataclass(frozen=True)
class Perturbation:
    """Repeated small random force perturbations of all grains ([Roux-lectures-2], "Sensitivity to
    perturbations and creep": creep in regime II, undetectable in regime I).

    ``kicks`` times, every ``every`` time steps, each free grain i receives a random force
    F_i of magnitude ``amplitude`` x <F_N> (the mean normal contact force at that moment)
    in an isotropically random direction, minus the mean over the free grains (no net
    force, so that the sample as a whole does not drift). F_i is held during the interval
    Δt = every x dt until the next draw, lumped into an impulse J_i = F_i Δt applied at
    the start of the interval (Simulation.apply_impulses): a force noise of relative
    amplitude ``amplitude`` and correlation time Δt. Forces only, no torques. ``seed``
    makes the sequence reproducible; the random draws do not depend on the amplitude
    (amplitude 0 is exactly a plain run of kicks x every steps).
    """

    amplitude: float
    every: int = 50
    kicks: int = 100
    seed: int = 0

    def __post_init__(self):
        positive("--perturb-amplitude", self.amplitude, allow_zero=True)
        if int(self.every) != self.every or self.every < 1:
            raise ProtocolError(f"--perturb-every must be an integer >= 1, got {self.every}")
        if int(self.kicks) != self.kicks or self.kicks < 1:
            raise ProtocolError(f"--perturb-kicks must be an integer >= 1, got {self.kicks}")

    def as_dict(self) -> dict:
        return {
            "perturb_amplitude": float(self.amplitude),
            "perturb_every": int(self.every),
            "perturb_kicks": int(self.kicks),
            "perturb_seed": int(self.seed),
        }


PERTURBATION_COLUMNS = [
    "kick",
    "step",
    "time",
    "eps_x",
    "eps_y",
    "eps_z",
    "eps_vol",
    "p",
    "sigma_xx",
    "sigma_yy",
    "sigma_zz",
    "kinetic_after_kick",
    "kinetic_ratio",
]


def perturb(
    sim: Simulation, pert: Perturbation, on_kick: Callable[[Simulation], None] | None = None
) -> list:
    """Run ``pert.kicks`` x ``pert.every`` steps of ``sim`` under its current loading with
    the random impulses of ``pert`` (Perturbation). Strains are counted from the lengths
    at the start of the phase (compression positive). Rows of PERTURBATION_COLUMNS, one
    per kick, taken at the end of its interval; kinetic_after_kick / kinetic_ratio: kinetic
    energy (all grains) over the elastic energy just after the kick / at the end of the
    interval. ``on_kick``: callable(sim) after each interval. Returns the rows."""
    rng = np.random.default_rng(int(pert.seed))
    free = ~np.asarray(sim.static.fixed, bool)
    L0 = sim.lengths
    rows = []
    for k in range(int(pert.kicks)):
        g = rng.standard_normal((len(free), 3))
        c = sim.contacts()
        fmean = float(np.mean(c.normal_force)) if len(c) else 0.0
        u = g / np.linalg.norm(g, axis=1)[:, None]
        f = float(pert.amplitude) * fmean * u
        f[~free] = 0.0
        if free.any():
            f[free] -= f[free].mean(axis=0)
        sim.apply_impulses(f * (int(pert.every) * sim.dt))
        e_el = sim.elastic_energy()
        ke0 = sim.kinetic_energy() / e_el if e_el > 0 else math.inf
        sim.run(int(pert.every))
        e_el = sim.elastic_energy()
        ke1 = sim.kinetic_energy() / e_el if e_el > 0 else math.inf
        L = sim.lengths
        sig = np.diag(sim.stress())
        eps = 1.0 - L / L0
        rows.append(
            [
                k + 1,
                sim.step_count,
                sim.time,
                eps[0],
                eps[1],
                eps[2],
                1.0 - float(np.prod(L) / np.prod(L0)),
                float(sig.mean()),
                sig[0],
                sig[1],
                sig[2],
                ke0,
                ke1,
            ]
        )
        if on_kick is not None:
            on_kick(sim)
    return rows


def add_perturbation_arguments(p: argparse.ArgumentParser, where: str) -> None:
    g = p.add_argument_group(
        "random force perturbations ([Roux-lectures-2], creep in regime II)",
        f"Applied {where}: N times, every K steps, random forces of "
        "magnitude A x <F_N> (random directions, no net force) held "
        "for K steps, as impulses F K dt; then the sample is "
        "equilibrated again.",
    )
    g.add_argument(
        "--perturb-amplitude",
        type=float,
        default=None,
        metavar="A",
        help="relative amplitude of the random forces, fraction of the mean "
        "normal contact force (default: no perturbation)",
    )
    g.add_argument(
        "--perturb-every",
        type=int,
        default=50,
        metavar="K",
        help="time steps between two kicks (default 50)",
    )
    g.add_argument(
        "--perturb-kicks", type=int, default=100, metavar="N", help="number of kicks (default 100)"
    )
    g.add_argument("--perturb-seed", type=int, default=0, help="random seed (default 0)")


def perturbation_from_args(args: argparse.Namespace) -> Perturbation | None:
    if args.perturb_amplitude is None:
        return None
    return Perturbation(
        args.perturb_amplitude, args.perturb_every, args.perturb_kicks, args.perturb_seed
    )


def add_frozen_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--frozen-contacts",
        action="store_true",
        help="freeze the contact list when the loading starts: existing "
        "contacts may open (and close again), no new contact forms "
        "(fixed-network response, [Roux-review] Fig. 24)",
    )


def with_contact_model(
    state: State, friction: float, damping: float | None = None, **model: Any
) -> State:
    """A copy of ``state`` with its friction coefficient (-) (and damping ratio, -, and any
    other ContactModel field given in ``model``, e.g. cohesion="none", in the field's unit)
    changed; the other fields are kept."""
    import dataclasses

    s = state.copy()
    cm = s.contact_model
    s.contact_model = dataclasses.replace(
        cm,
        friction=float(friction),
        damping_ratio=cm.damping_ratio if damping is None else float(damping),
        **model,
    )
    return s


# ------------------------------------------------------------------ files
class Checkpoint(StateCheckpoint):
    """The protocols' checkpoint file ``OUT.checkpoint.h5``
    (:class:`openmm_gran.files.checkpoint.StateCheckpoint`), refusing with ProtocolError."""

    error = ProtocolError


def check_outputs(
    paths: Iterable[str | Path | None],
    overwrite: bool,
    resume: bool = False,
    checkpoint: StateCheckpoint | None = None,
    log: Callable[[str], None] | None = None,
) -> bool:
    """Refuse early to replace any existing output (FileExistsError) unless overwrite;
    refuse to start afresh over an existing checkpoint unless resume or overwrite.
    Temporary files of killed writes of the outputs and of the checkpoint
    (``.NAME.<random>.tmp``) are removed, each with a message to ``log`` (default: stderr).
    Returns whether to resume: ``resume`` and a checkpoint exists (``--resume`` without a
    checkpoint starts from the beginning, saying so), so that a job killed at any time can
    be rerun with the same command line."""
    from openmm_gran.files.state_file import remove_stale_temporaries

    if log is None:
        log = lambda m: print(m, file=sys.stderr)  # noqa: E731
    for p in list(paths) + ([checkpoint.path] if checkpoint is not None else []):
        if p is not None and Path(p).parent.is_dir():
            remove_stale_temporaries(p, log)
    for p in paths:
        if p is not None:
            check_writable(p, overwrite)
    exists = checkpoint is not None and checkpoint.enabled and checkpoint.path.exists()
    if exists and not (resume or overwrite):
        raise FileExistsError(
            f"{checkpoint.path}: a checkpoint of an interrupted run "
            "exists; pass --resume to continue it or --overwrite to "
            "start afresh"
        )
    if exists and overwrite and not resume:
        log(
            f"discarding the checkpoint {checkpoint.path} of an interrupted run as --overwrite asks"
        )
        checkpoint.remove()
    if resume and not exists:
        where = checkpoint.path if checkpoint is not None else "the checkpoint"
        log(f"no checkpoint {where} to resume from (--resume): starting from the beginning")
    return bool(resume and exists)


def write_csv(
    path: str | Path, columns: list[str], rows: Iterable[Sequence[object]], overwrite: bool
) -> None:
    """Write a CSV table atomically (temporary file renamed into place)."""
    import tempfile

    path = Path(path)
    check_writable(path, overwrite)
    fd, tmp = tempfile.mkstemp(
        dir=path.parent if str(path.parent) else ".", prefix=f".{path.name}.", suffix=".tmp"
    )
    try:
        with os.fdopen(fd, "w") as f:
            f.write(",".join(columns) + "\n")
            for r in rows:
                f.write(",".join(_fmt(v) for v in r) + "\n")
        os.chmod(tmp, 0o644)
        if overwrite:
            os.replace(tmp, path)
        else:
            os.link(tmp, path)
            os.unlink(tmp)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _fmt(v) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, (bool, np.bool_)):
        return str(int(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return repr(float(v))


def read_csv(path: str | Path) -> tuple[list[str], np.ndarray]:
    """(columns, array) of a table written by write_csv."""
    with open(path) as f:
        cols = f.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return cols, data


def parse_floats(text: str | None, name: str) -> list[float]:
    if not text:
        return []
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ProtocolError(f"{name}: expected comma-separated numbers, got {text!r}") from None


def positive(name: str, value: float | None, allow_zero: bool = False) -> float | None:
    if value is None:
        return value
    if not np.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        raise ProtocolError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {value}")
    return value


class Recording:
    """Optional rerun recording (``--rrd``): grains, force chains, and curves."""

    def __init__(self, path: str | Path | None, overwrite: bool = False, every_s: float = 0.0):
        self.rec = None
        if path:
            from openmm_gran.files.recording import Recorder

            self.rec = Recorder(path, overwrite=overwrite, application_id="openmm-gran-protocols")

    def frame(self, sim: Simulation, **scalars: float) -> None:
        if self.rec is None:
            return
        self.rec.log_simulation(sim)
        if scalars:
            self.rec.log_scalars(sim.time, **scalars)

    def close(self) -> None:
        if self.rec is not None:
            self.rec.close()


# ------------------------------------------------------------------ CLI
def _terminate(signum, frame):
    raise KeyboardInterrupt


def run_cli(
    prog: str, func: Callable[[argparse.Namespace], int | None], args: argparse.Namespace
) -> int:
    """Call func(args) -> int with the commands' error policy."""
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        return int(func(args) or 0)
    except (
        ProtocolError,
        StateError,
        FileNotFoundError,
        FileExistsError,
        ValueError,
        IsADirectoryError,
        PermissionError,
    ) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except Interrupted as e:
        print(f"{prog}: interrupted: {e}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; no output written", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _plot_path(text: str) -> str:
    """``type=`` of --plot: the suffix must be an image format (checked when the command
    line is read, not after the run)."""
    import argparse

    from openmm_gran.plotting import PlotError, check_image_path

    try:
        check_image_path(text)
    except PlotError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def add_plot_argument(p: argparse.ArgumentParser, what: str = "the CSV table") -> None:
    """``--plot FIG.png``: draw the table as a figure (openmm_gran.plotting), in the
    format of the suffix (.png, .pdf, .svg, ...)."""
    p.add_argument(
        "--plot",
        default=None,
        metavar="FIG.png",
        type=_plot_path,
        help=f"also draw {what} as a figure (matplotlib, units on the axes, "
        "the format of the suffix: .png, .pdf, .svg, ...; the same as "
        "`gran plot TABLE.csv`); default: no figure",
    )


def write_plot(
    path: str | Path,
    columns: Sequence[str],
    rows: Sequence[Sequence[float]] | np.ndarray,
    overwrite: bool,
    title: str | None = None,
    dimension: int | None = None,
) -> None:
    """Write the figure of ``--plot`` (nothing when ``path`` is None); ``dimension``: of
    the states (stresses in Pa, or N/m for disks)."""
    if not path:
        return
    from openmm_gran.plotting import plot_rows

    plot_rows(columns, rows, path, overwrite=overwrite, title=title, dimension=dimension)
    print(f"wrote {path}", file=sys.stderr)


def add_common_arguments(p: argparse.ArgumentParser, inertial_default: float) -> None:
    p.add_argument(
        "--platform",
        default="auto",
        help="Numba, CUDA, OpenCL, CPU, Reference or auto (default: CUDA if usable, else Numba)",
    )
    p.add_argument(
        "--inertial-number",
        type=float,
        default=inertial_default,
        help=f"bound on the inertial number I (-) (default {inertial_default:g})",
    )
    p.add_argument(
        "--stress-tol",
        type=float,
        default=1e-3,
        help="equilibrium: relative stress error (default 1e-3)",
    )
    p.add_argument(
        "--force-tol",
        type=float,
        default=1e-3,
        help="equilibrium: max net force / mean normal force (default 1e-3)",
    )
    p.add_argument(
        "--kinetic-tol",
        type=float,
        default=1e-6,
        help="equilibrium: kinetic / elastic energy (default 1e-6)",
    )
    from openmm_gran.cli.arguments import HelpFormatter, integer, numbers

    p.add_argument(
        "--max-steps",
        type=integer,
        default=50_000_000,
        help="give up equilibrating after this many time steps per stage",
    )
    p.add_argument(
        "--checkpoint-every",
        type=float,
        default=60.0,
        metavar="SECONDS",
        help="write the checkpoint OUT.checkpoint.h5 every so many seconds "
        "(default 60; 0 disables checkpoints)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted run from OUT.checkpoint.h5 (the same "
        "parameters are required; starts afresh if there is none)",
    )
    p.add_argument(
        "--rrd",
        default=None,
        metavar="FILE.rrd",
        help="write a rerun recording to this .rrd file (default: none)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.formatter_class = HelpFormatter
    numbers(p)  # "--pressure -1e4" is a value (refused by its check), not an option


def tolerances(args: argparse.Namespace) -> Tolerances:
    for name in ("stress_tol", "force_tol", "kinetic_tol"):
        positive("--" + name.replace("_", "-"), getattr(args, name))
    return Tolerances(args.stress_tol, args.force_tol, args.kinetic_tol)
