"""Isotropic compression cycle ([Roux-review] section 3.2, Figs. 5-6; [Roux-lectures-2] "Solid
fraction and coordination number in isotropic pressure cycle").

    python -m protocols.isotropic IN.h5 --max-pressure PA --out DIR --table OUT.csv
        [--factor F] [--start-pressure PA] [--no-unload] [--inertial-number I]
        [--frozen-contacts] [--platform NAME] [--resume] [--overwrite]

The pressure is raised from the initial pressure P0 of the state (or --start-pressure) by
factors ``F`` (default sqrt(10)) up to --max-pressure (100 MPa in the references, the last
level is exactly the maximum) and brought back down to P0 through the same levels. At each
level the stress servo (strain rate bounded by the inertial number, default 1e-3) brings the
cell to the level, the sample is equilibrated with the engine's criteria, and the state is
saved as DIR/level-KK-{up,down}-P.h5 (``--out DIR``; ``--out-dir``, its former name, is
still accepted). The table has one row per level: level, direction
(+1 up, -1 down), target pressure, measured pressure, phi, e, z, x0, z_star, kappa, eps_vol
(1 - V/V0), equilibrated, steps.

Disks (a 2D state): the same cycle on the two axes, pressures in N/m (P = (σxx + σyy)/2; the
level file names keep their "Pa" suffix), ``sigma_zz`` NaN in the table, K0 = σxx/σyy.

``--frozen-contacts``: the contact list of the initial state is frozen for the whole cycle
(Simulation.freeze_contacts: contacts may open and close again, no new contact forms; the
fixed-network response of [Roux-review] Fig. 24); z can then only decrease.

Interruption: every level is a saved, equilibrated state; ``--resume`` skips the levels whose
files exist in DIR and continues from the last one with the time step of the run and, with
--frozen-contacts, the frozen list saved with that level's state (pairs open then included).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from openmm_gran.engine.cell import Loading
from openmm_gran.files.state_file import check_writable, load_state, save_state

from . import common
from .common import ProtocolError, Tolerances

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Callable
    from typing import Any

    from openmm_gran.state.state import State

TABLE_COLUMNS = [
    "level",
    "direction",
    "target",
    "pressure",
    "phi",
    "e",
    "z",
    "x0",
    "z_star",
    "kappa",
    "eps_vol",
    "sigma_xx",
    "sigma_yy",
    "sigma_zz",
    "k0",
    "equilibrated",
    "steps",
]


def pressure_levels(
    p0: float,
    p_max: float,
    factor: float = math.sqrt(10.0),
    unload: bool = True,
    unit: str = "Pa",
    names: tuple[str, str] = ("--max-pressure", "the start pressure"),
) -> list[tuple[float, int]]:
    """[(pressure, direction)]: p0 F, p0 F^2, ... up to p_max (included), then back down to
    p0 through the same levels. ``unit`` (Pa, N/m for disks) and ``names`` (of p_max and
    p0) are those of the messages."""
    common.positive(names[1], p0)
    if not factor > 1:
        raise ProtocolError(f"--factor must be > 1, got {factor}")
    if not p_max > p0:
        raise ProtocolError(f"{names[0]} ({p_max:g} {unit}) must exceed {names[1]} ({p0:g} {unit})")
    up = []
    p = p0
    while p * factor < p_max * (1 - 1e-9):
        p *= factor
        up.append(p)
    up.append(float(p_max))
    levels = [(p, +1) for p in up]
    if unload:
        levels += [(p, -1) for p in reversed([p0] + up[:-1])]
    return levels


def level_path(out_dir: str | Path, k: int, p: float, direction: int) -> Path:
    """The state file of level ``k`` at the stress ``p`` (Pa; N/m for disks, whose names
    keep the "Pa" suffix), ``direction`` +1 up, -1 down."""
    return Path(out_dir) / f"level-{k:02d}-{'up' if direction > 0 else 'down'}-{p:.4g}Pa.h5"


def _resume_point(state, levels, out_dir, resume, V0, unit, log):
    """With resume: the first level not written yet, the state of the last one written, its V0."""
    start = 0
    if resume and out_dir is not None:
        for k, (p, d) in enumerate(levels):
            if level_path(out_dir, k, p, d).exists():
                start = k + 1
        if start:
            state = load_state(level_path(out_dir, start - 1, *levels[start - 1]))
            V0 = float(state.extras.get("cycle_initial_volume", V0))
            log(f"resuming after level {start - 1} ({levels[start - 1][0]:.4g} {unit})")
    return start, state, V0


def _annotate_level(st, protocol, k, p, d, frozen_contacts, n_frozen, inertial_number):
    """The attributes of a level state: its protocol, level, target, direction, frozen contacts."""
    common.annotate(
        st,
        {
            "protocol": protocol,
            "level": k,
            "target": p,
            "direction": d,
            "frozen_contacts": int(bool(frozen_contacts)),
            "frozen_count": n_frozen,
        },
        inertial_number=inertial_number,
    )


def stress_levels(
    state: State,
    levels: list[tuple[float, int]],
    loading_for: Callable[[float], Loading],
    *,
    out_dir: str | Path | None = None,
    platform: str = "auto",
    tol: Tolerances | None = None,
    max_steps: int = 50_000_000,
    inertial_number: float = 1e-3,
    progress: bool = False,
    resume: bool = False,
    overwrite: bool = False,
    protocol: str = "isotropic",
    axis: int = 2,
    frozen_contacts: bool = False,
    log: Callable[[str], None] | None = None,
) -> tuple[State, list, list[State]]:
    """Drive ``state`` through stress levels [(value, direction)] (value in Pa, N/m for
    disks, compression positive; direction +1 loading, -1 unloading), equilibrating at each:
    ``loading_for(value)`` gives the Loading. Saves each level to out_dir (if given).
    ``frozen_contacts``: freeze the contact list of the starting state for all levels.
    Returns (final state, rows of TABLE_COLUMNS, list of level states)."""
    tol = tol or Tolerances()
    log = log or (lambda s: None)
    unit = common.stress_unit(getattr(state, "dimension", 3))
    V0 = state.volume
    start, state, V0 = _resume_point(state, levels, out_dir, resume, V0, unit, log)
    rows = []
    if out_dir is not None:
        _make_out_dir(out_dir, list(enumerate(levels))[start:], overwrite)
        for k in range(start):
            s = load_state(level_path(out_dir, k, *levels[k]))
            rows.append(
                _level_row(s, k, *levels[k], V0, bool(s.extras.get("equilibrated", 1)), 0, axis)
            )
    states = []
    dt = float(state.extras.get("cycle_dt", 0.0)) or None if start else None
    sim = (
        common.make_sim(state, platform, loading_for(levels[start][0]), dt)
        if start < len(levels)
        else None
    )
    n_frozen = common.freeze(sim, frozen_contacts, log) if sim is not None else None
    for k in range(start, len(levels)):
        p, d = levels[k]
        sim.set_loading(loading_for(p))
        rep, steps = common.equilibrate(
            sim, tol, max_steps, progress=progress, desc=f"{protocol} {p:.3g} {unit}"
        )
        st = common.sim_state(sim)
        st.extras["equilibrated"] = int(rep.ok)
        st.extras["cycle_initial_volume"] = float(V0)
        st.extras["cycle_dt"] = float(sim.dt)  # a resumed cycle keeps its time step
        _annotate_level(st, protocol, k, p, d, frozen_contacts, n_frozen, inertial_number)
        row = _level_row(st, k, p, d, V0, rep.ok, steps, axis)
        rows.append(row)
        log(
            f"{protocol} level {k} ({'up' if d > 0 else 'down'}) {p:.4g} {unit}: "
            f"{'equilibrium' if rep.ok else 'NOT equilibrated'} after {steps} steps, "
            f"Φ={row[4]:.4f} z*={row[8]:.3f} x0={row[7]:.3f}"
        )
        if out_dir is not None:
            save_state(st, level_path(out_dir, k, p, d), overwrite=overwrite)
        states.append(st)
    final = states[-1] if states else state
    return final, rows, states


def _make_out_dir(out_dir, levels, overwrite: bool) -> None:
    """Make ``out_dir`` (when missing) and check that the files of ``levels`` [(k, (value,
    direction))] can be written; a refusal leaves no directory behind."""
    out_dir = Path(out_dir)
    made = not out_dir.exists()
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        for k, (p, d) in levels:
            check_writable(level_path(out_dir, k, p, d), overwrite)
    except BaseException:
        if made:
            with contextlib.suppress(OSError):
                out_dir.rmdir()
        raise


def _level_row(st, k, p, d, V0, ok, steps, axis=2):
    """One row of TABLE_COLUMNS. Disks: stresses in N/m, sigma_zz NaN, K0 = σ_lateral/σ_axial
    with the one lateral axis, eps_vol = 1 - A/A0."""
    m = common.state_measures(st)
    dim = int(getattr(st, "dimension", 3))
    sig = np.diag(np.asarray(st.extras.get("cell/stress", np.diag([m["pressure"]] * dim))))
    others = [a for a in range(dim) if a != axis]
    k0 = float(np.mean(sig[others])) / sig[axis] if sig[axis] else float("nan")
    szz = sig[2] if dim == 3 else float("nan")
    return [
        k,
        d,
        p,
        m["pressure"],
        m["phi"],
        m["e"],
        m["z"],
        m["x0"],
        m["z_star"],
        m["kappa"],
        1.0 - st.volume / V0,
        sig[0],
        sig[1],
        szz,
        k0,
        int(bool(ok)),
        int(steps),
    ]


def isotropic_cycle(
    state: State,
    max_pressure: float,
    *,
    factor: float = math.sqrt(10.0),
    start_pressure: float | None = None,
    unload: bool = True,
    inertial_number: float = 1e-3,
    **kw: Any,
) -> tuple[State, list, list[State]]:
    """Isotropic compression cycle (module doc): levels from ``start_pressure`` (default
    the state's pressure P0) by ``factor`` (-) up to ``max_pressure`` (Pa; N/m for disks;
    compression positive) and back down when ``unload``. Returns (final, rows, level
    states)."""
    common.positive("--inertial-number", inertial_number)
    p0 = start_pressure
    proto = state.extras.get("protocol") or {}
    if p0 is None and "target_pressure" in proto:  # an assembled state: its target
        p0 = float(proto["target_pressure"])
    dim = int(getattr(state, "dimension", 3))
    if p0 is None:
        sig = state.extras.get("cell/stress")
        p0 = (
            float(np.trace(np.asarray(sig)[:dim, :dim]) / dim)
            if sig is not None
            else common.state_measures(state)["pressure"]
        )
    levels = pressure_levels(p0, float(max_pressure), factor, unload, common.stress_unit(dim))
    return stress_levels(
        state,
        levels,
        lambda p: Loading.isotropic(p, inertial_number, dimension=dim),
        inertial_number=inertial_number,
        protocol="isotropic",
        axis=dim - 1,
        **kw,
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m protocols.isotropic",
        description="Isotropic compression cycle by factors of "
        "sqrt(10), state saved at each level.",
    )
    p.add_argument("input", metavar="IN.h5", help="initial state file (openmm-gran/state)")
    p.add_argument(
        "--max-pressure",
        type=float,
        required=True,
        metavar="PA",
        help="highest pressure level (Pa; N/m for a 2D state; required)",
    )
    add_out_argument(p)
    p.add_argument(
        "--table", required=True, metavar="OUT.csv", help="CSV table, one row per level (required)"
    )
    p.add_argument(
        "--factor",
        type=float,
        default=math.sqrt(10.0),
        help="ratio of two successive pressure levels (-)",
    )
    p.add_argument(
        "--start-pressure",
        type=float,
        default=None,
        metavar="PA",
        help="P0 (Pa; N/m for a 2D state; default: the target pressure of IN.h5 "
        "if it was assembled by protocols.assemble, else its measured "
        "pressure)",
    )
    p.add_argument("--no-unload", action="store_true", help="loading branch only")
    common.add_plot_argument(p, "the table (Φ, z*, e, K0 against P)")
    common.add_frozen_argument(p)
    common.add_common_arguments(p, 1e-3)
    return p


def add_out_argument(p: argparse.ArgumentParser) -> None:
    """``--out DIR``, the directory of the level states (``--out-dir``, its former name,
    accepted and left out of the help)."""
    from openmm_gran.cli.arguments import hide_alias

    hide_alias(
        p.add_argument(
            "--out",
            "--out-dir",
            dest="out_dir",
            required=True,
            metavar="DIR",
            help="directory of the level states (required; made if missing)",
        ),
        "--out-dir",
    )


def run_levels_command(
    args: argparse.Namespace,
    cycle: Callable[..., tuple[State, list, list[State]]],
    target: float,
    start: float | None,
    describe: Callable[[list, int], str],
) -> int:
    """Shared body of the level-cycle commands (isotropic, oedometric): run
    ``cycle(state, target, start, **options)``, write the table, print one line per level
    (``describe(row)``), exit status 0 if every level reached equilibrium."""
    tol = common.tolerances(args)
    out_dir = Path(args.out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ProtocolError(f"--out {out_dir}: is a file, not a directory for the level states")
    check_writable(args.table, args.overwrite)
    if getattr(args, "plot", None):
        check_writable(args.plot, args.overwrite)
    state = load_state(args.input)
    _, rows, _ = cycle(
        state,
        target,
        start,
        factor=args.factor,
        unload=not args.no_unload,
        inertial_number=args.inertial_number,
        out_dir=out_dir,
        platform=args.platform,
        tol=tol,
        max_steps=args.max_steps,
        progress=not args.quiet,
        resume=args.resume,
        overwrite=args.overwrite,
        frozen_contacts=args.frozen_contacts,
        log=lambda s: print(s, file=sys.stderr),
    )
    common.write_csv(args.table, TABLE_COLUMNS, rows, args.overwrite)
    dim = int(getattr(state, "dimension", 3))
    common.write_plot(
        getattr(args, "plot", None),
        TABLE_COLUMNS,
        rows,
        args.overwrite,
        title=f"{Path(args.input).name}: stress levels ({common.stress_unit(dim)})",
        dimension=dim,
    )
    for r in rows:
        print(f"level {r[0]:2d} {'up  ' if r[1] > 0 else 'down'} {describe(r, dim)}")
    return 0 if all(r[15] for r in rows) else common.EXIT_NOT_EQUILIBRATED


def _main(args) -> int:
    return run_levels_command(
        args,
        lambda st, t, s0, **kw: isotropic_cycle(st, t, start_pressure=s0, **kw),
        args.max_pressure,
        args.start_pressure,
        lambda r, dim: (
            f"P={r[3]:.4g} {common.stress_unit(dim)} Φ={r[4]:.4f} "
            f"z={r[6]:.3f} z*={r[8]:.3f} x0={r[7]:.3f}"
        ),
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return common.run_cli("python -m protocols.isotropic", _main, args)


if __name__ == "__main__":
    sys.exit(main())
