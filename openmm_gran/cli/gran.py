"""The ``gran`` command line (also ``python -m openmm_gran``).

    gran run IN.h5 --out OUT.h5 --steps N [--dt S] [--every K] [--platform NAME]
             [--rrd FILE] [--table F.csv] [--overwrite] [--no-contacts] [--progress]
             [--checkpoint-every SECONDS] [--resume]
    gran info STATE.h5 [--json]
    gran export IN.h5 --format lammps-dump|extxyz|vtu|lammps-data --out FILE [--frame all|state|K]
    gran import FILE --format lammps-data|lammps-dump --out OUT.h5 [--young PA ...]
    gran plot TABLE.csv [--out FIG.png|FIG.pdf|FIG.svg] [--dpi DPI] [--title TEXT]

``run`` continues the dynamics of IN with the cell held fixed and writes OUT.h5: the final
state (``openmm-gran/state`` v1) plus ``/trajectory`` sampled every K steps, the first frame
being the initial state (see :mod:`openmm_gran.files.trajectory`). Outputs are never replaced
unless ``--overwrite`` is given, and appear only once complete. With
``--checkpoint-every`` the run keeps a checkpoint ``OUT.checkpoint/`` from which
``--resume`` continues after any kill (SIGKILL included); see :mod:`openmm_gran.files.checkpoint`.

``info`` prints N, the solid fraction Φ, the coordination z = 2Nc/N, the rattler fraction
x0, the backbone coordination z*, the stress tensor and pressure P of the contact forces
(computed from the overlaps with the Hertz law, tangential forces from /contacts), the
stiffness number κ = (Ẽ/P)^(2/3) and the mean overlap h/a (a = diameter).

``export`` / ``import``: exchange with OVITO, ASE, ParaView and LAMMPS (docs/FORMATS.md
section 4, :mod:`openmm_gran.files.exchange`). ``plot``: a figure of a protocol's CSV table in
the format of the output's suffix, the kind of table recognised from its columns
(:mod:`openmm_gran.plotting`).

Bad inputs give a one-line message on standard error and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import threading
from pathlib import Path

import numpy as np

from openmm_gran.cli.arguments import integer
from openmm_gran.state.state import State, StateError

EXIT_USAGE = 2
EXIT_INVALID_RESULT = 1


class CLIError(Exception):
    """A user error detected by the command line itself (message is printed as is)."""


# ============================================================== gran info
def describe_state(state: State) -> dict:
    """The numbers printed by ``gran info`` (SI units), as a dict.

    Contacts are the pairs with overlap h > 0 (:func:`measures.contact_network`: elastic
    Hertz normal forces, tangential forces from ``state.contacts`` matched on (i, j,
    image)); rattlers by iterative removal of grains with fewer than 2 contacts (4 when
    frictionless: mu = 0 or tangential "none"), see :func:`measures.coordination_measures`.
    """
    from openmm_gran.analysis import measures
    from openmm_gran.contact import numpy_law as cnp

    dim = int(state.dimension)
    frictionless = state.contact_model.law().frictionless
    net = measures.contact_network(state)
    cm = measures.coordination_measures(
        net.pairs, state.n, frictionless=frictionless, dimension=dim
    )
    sigma = measures.network_stress(net)[:dim, :dim]
    sigma_kin = cnp.kinetic_stress(state.mass, state.velocity, state.volume)
    pressure = float(np.trace(sigma) / dim)
    E = float(state.materials.young_modulus[0])
    nu = float(state.materials.poisson_ratio[0])
    e_tilde = E / (1 - nu**2)
    kappa = measures.stiffness_number(
        state.contact_model, state.materials, pressure, 2.0 * float(state.radius.mean()), dim
    )
    nc = net.n_contacts
    if nc:
        diameter = state.radius[net.pairs[:, 0]] + state.radius[net.pairs[:, 1]]
        h_over_a = float(np.mean(net.overlap / diameter))
    else:
        h_over_a = 0.0
    used = int(np.sum(np.any(net.tangential_force != 0, axis=1))) if nc else 0
    z_star = cm["z_star"]
    return {
        "file_time": float(state.time),
        "dimension": dim,
        "n": int(state.n),
        "solid_fraction": float(state.solid_fraction),
        "cell_lengths": [float(v) for v in state.lengths],
        "n_contacts": int(nc),
        "coordination": float(cm["z"]),
        "rattler_fraction": float(cm["x0"]),
        "rattler_min_contacts": dim + 1 if frictionless else 2,
        "backbone_coordination": float(z_star) if math.isfinite(z_star) else 0.0,
        "pressure": pressure,
        "stress": sigma.tolist(),
        "kinetic_stress": sigma_kin.tolist(),
        "stored_stress": (
            np.asarray(state.extras["cell/stress"], float).tolist()
            if "cell/stress" in state.extras
            else None
        ),
        "tangential_contacts_used": used,
        "kappa": float(kappa),
        "e_tilde": e_tilde,
        "mean_overlap_over_diameter": h_over_a,
        "friction": float(state.contact_model.friction),
        "damping_ratio": float(state.contact_model.damping_ratio),
        "tangential": state.contact_model.tangential,
        "cohesion": state.contact_model.cohesion,
        "rolling": state.contact_model.rolling,
        "twisting": state.contact_model.twisting,
    }


def _fmt_tensor(s) -> str:
    s = np.asarray(s)
    return "\n".join("    [" + "  ".join(f"{v: .6e}" for v in row) + "]" for row in s)


def cmd_info(args: argparse.Namespace) -> int:
    from openmm_gran.files.state_file import load_state

    state = load_state(args.state)
    info = describe_state(state)
    if args.json:
        json.dump(_jsonable(info), sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    p = info["pressure"]
    two = info["dimension"] == 2
    unit = "N/m" if two else "Pa"
    from openmm_gran.contact.normal import NORMAL

    kappa_def = NORMAL[state.contact_model.normal].kappa_definition[2 if two else 3]
    lines = [
        f"file                 {args.state}" + ("   (2D: disks)" if two else ""),
        f"grains N             {info['n']}",
        f"time                 {info['file_time']:.6g} s",
        "cell lengths         " + " x ".join(f"{v:.6g}" for v in info["cell_lengths"]) + " m",
        f"solid fraction Phi   {info['solid_fraction']:.5f}",
        f"contacts Nc          {info['n_contacts']}",
        f"coordination z       {info['coordination']:.4f}",
        f"rattler fraction x0  {info['rattler_fraction']:.4f}"
        f"   (grains with < {info['rattler_min_contacts']} contacts, iteratively)",
        f"backbone z*          {info['backbone_coordination']:.4f}",
        f"pressure P           {p:.6g} {unit}",
        f"stress ({unit}, compression positive):",
        _fmt_tensor(info["stress"]),
        f"stiffness kappa      {info['kappa']:.6g}   {kappa_def}",
        f"mean h/a             {info['mean_overlap_over_diameter']:.4g}   (a = diameter)",
        f"contact model        mu = {info['friction']:g}, damping ratio = "
        f"{info['damping_ratio']:g}, tangential = {info['tangential']}, "
        f"cohesion = {info['cohesion']}",
    ]
    lines += _rolling_lines(state.contact_model)
    print("\n".join(lines))
    return 0


def _rolling_lines(m) -> list:
    """The rolling and twisting resistance of a model for `gran info` (none: no line)."""
    out = []
    if m.rolling != "none":
        cap = (
            f"p = {m.rolling_length:g} m"
            if m.rolling_length > 0
            else f"mu_roll = {m.rolling_friction:g}"
        )
        out.append(
            f"rolling              {m.rolling}: k_roll = {m.rolling_stiffness:g} N/m, "
            f"gamma_roll = {m.rolling_damping:g} N s/m, {cap}"
        )
    if m.twisting == "sds":
        out.append(
            f"twisting             sds: k_twist = {m.twisting_stiffness:g} N m/rad, "
            f"gamma_twist = {m.twisting_damping:g} N m s/rad, "
            f"mu_twist = {m.twisting_friction:g}"
        )
    elif m.twisting != "none":
        out.append(f"twisting             {m.twisting} (constants of the tangential model)")
    return out


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None  # JSON has no NaN/Infinity (e.g. kappa at zero pressure)
    return v


# ============================================================== gran run
def cmd_run(args: argparse.Namespace) -> int:
    """``gran run``: load, attach reporters, run (:mod:`openmm_gran.cli.run`)."""
    from openmm_gran.cli.run import RunError
    from openmm_gran.cli.run import cmd_run as run

    try:
        return run(args)
    except RunError as e:
        raise CLIError(str(e)) from None


# ============================================================== gran export / import
def cmd_export(args: argparse.Namespace) -> int:
    from openmm_gran.files import exchange

    frame = args.frame
    if frame not in ("all", "state"):
        try:
            frame = int(frame)
        except ValueError:
            raise CLIError(f"--frame must be all, state or an integer, got {frame!r}") from None
    res = exchange.export(
        args.input,
        args.format,
        args.out,
        frames=frame,
        contacts=not args.no_contacts,
        overwrite=args.overwrite,
    )
    if res["note"]:
        print(f"gran export: note: {res['note']}", file=sys.stderr)
    nc = res["contacts"]
    extra = (
        "" if nc is None else f", {nc[0]} contacts" + (" in the first frame" if len(nc) > 1 else "")
    )
    print(
        f"wrote {', '.join(res['files'])}: {res['frames']} frame(s) of {res['grains']} "
        f"grains{extra}",
        file=sys.stderr,
    )
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    from openmm_gran.files import exchange
    from openmm_gran.files.state_file import check_writable, save_state

    check_writable(args.out, args.overwrite)
    if args.restitution is not None:
        from openmm_gran.contact.damping import damping_ratio_from_restitution

        args.damping_ratio = damping_ratio_from_restitution(
            args.restitution, "hertz" if args.dimension == 3 else "linear"
        )
    state = exchange.import_lammps(
        args.input,
        args.format,
        young=args.young,
        poisson=args.poisson,
        density=args.density,
        friction=args.friction,
        damping_ratio=args.damping_ratio,
        tangential=args.tangential,
        frame=args.frame,
        dimension=args.dimension,
        normal_stiffness=args.normal_stiffness,
    )
    save_state(state, args.out, overwrite=args.overwrite)
    print(
        f"wrote {args.out}: {state.n} grains, {len(state.materials.density)} "
        f"material(s), solid fraction {state.solid_fraction:.5f}, cell "
        + " x ".join(f"{v:.6g}" for v in state.lengths)
        + " m",
        file=sys.stderr,
    )
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from openmm_gran.files.state_file import check_writable
    from openmm_gran.plotting import check_image_path, plot_table

    out = args.out or str(Path(args.table).with_suffix(".png"))
    check_image_path(out)
    if not (math.isfinite(args.dpi) and args.dpi > 0):
        raise CLIError(f"--dpi must be > 0, got {args.dpi:g}")
    check_writable(out, args.overwrite)
    kind = plot_table(
        args.table,
        out,
        kind=args.kind,
        overwrite=args.overwrite,
        title=args.title,
        dpi=args.dpi,
        dimension=args.dimension,
    )
    print(f"wrote {out} ({kind} table)", file=sys.stderr)
    return 0


# ============================================================== parser
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="gran",
        description="openmm-gran: DEM of granular "
        "materials on OpenMM (state files: openmm-gran/state v1).",
    )
    from openmm_gran import __version__

    p.add_argument(
        "--version",
        action="version",
        version=f"gran (openmm-gran) {__version__}",
        default=None,  # nothing to default: it prints and exits
        help="print the version of openmm-gran and exit",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    _add_run(sub)
    _add_example(sub)
    _add_info(sub)
    _add_export(sub)
    _add_import(sub)
    _add_plot(sub)
    from openmm_gran.cli.arguments import use

    return use(p)


def _add_run_output_options(r) -> None:
    """gran run: checkpoints and resume, the table, contacts in the output, the progress bar."""
    r.add_argument(
        "--checkpoint-every",
        type=float,
        default=None,
        metavar="SECONDS",
        help="write the checkpoint OUT.checkpoint/ (state and frames so far) "
        "at least this often (wall-clock seconds, at chunk boundaries); after a "
        "kill, the same command with --resume continues from it",
    )
    r.add_argument(
        "--resume",
        action="store_true",
        help="continue from the checkpoint OUT.checkpoint/ of an interrupted "
        "run (the same parameters are required); starts afresh if there is none",
    )
    r.add_argument(
        "--table",
        default=None,
        metavar="FILE.csv",
        help="also write a CSV table of measures every K steps (step, time, "
        "pressure, solid fraction, coordination, kinetic energy; units in the "
        "header)",
    )
    r.add_argument(
        "--no-contacts",
        action="store_true",
        help="do not store per-frame contacts in /trajectory/contacts",
    )
    r.add_argument(
        "--progress",
        action="store_true",
        default=None,
        help="show a progress bar (default: when stderr is a terminal)",
    )


def _add_run(sub) -> None:
    r = sub.add_parser(
        "run",
        help="continue the dynamics of a state with the cell fixed",
        description="Continue the dynamics of IN with the cell held fixed; "
        "write the final state and /trajectory to OUT.",
    )
    r.add_argument("input", metavar="IN.h5", help="input state file")
    r.add_argument("--out", required=True, metavar="OUT.h5", help="output state file")
    r.add_argument(
        "--steps",
        required=True,
        type=integer,
        metavar="N",
        help="number of time steps (required; 100000 or 1e5)",
    )
    r.add_argument(
        "--dt",
        type=float,
        default=None,
        metavar="SECONDS",
        help="time step (default: 0.05 sqrt(m/K_N), chosen by the engine)",
    )
    r.add_argument(
        "--every",
        type=integer,
        default=None,
        metavar="K",
        help="steps between trajectory frames (default: steps/100)",
    )
    r.add_argument(
        "--platform",
        default="auto",
        metavar="NAME",
        help="auto (default: CUDA if usable, else Numba), Numba, CUDA, OpenCL, CPU or Reference",
    )
    r.add_argument(
        "--rrd",
        default=None,
        metavar="FILE",
        help="also write a rerun recording (grains, force network, scalars)",
    )
    r.add_argument(
        "--overwrite",
        action="store_true",
        help="replace existing outputs (and discard a checkpoint of OUT)",
    )
    _add_run_output_options(r)
    r.set_defaults(func=cmd_run)


def _add_example(sub) -> None:
    e = sub.add_parser(
        "example",
        help="assemble a small packing to a pressure (quick start)",
        description="Assemble N glass beads from a granular gas by "
        "frictionless isotropic compression to PRESSURE, switch friction on, "
        "equilibrate, and write OUT/example.h5 and OUT/example.rrd.",
    )
    e.add_argument(
        "--grains",
        type=integer,
        default=300,
        metavar="N",
        help="number of glass beads (diameter 1 mm)",
    )
    e.add_argument(
        "--pressure",
        type=float,
        default=1e4,
        metavar="PA",
        help="isotropic pressure of the final state (Pa)",
    )
    e.add_argument(
        "--out",
        default="example_out",
        metavar="DIR",
        help="output directory (example.h5, example.rrd)",
    )
    e.add_argument("--seed", type=int, default=0, help="random seed of the initial gas")
    e.add_argument(
        "--platform",
        default="auto",
        metavar="NAME",
        help="auto (CUDA if usable, else Numba), Numba, CUDA, OpenCL, CPU or Reference",
    )
    e.add_argument(
        "--inertial-number",
        type=float,
        default=1e-2,
        metavar="I",
        help="bound of the inertial number while compressing (default 1e-2, "
        "quick; the reference studies use 1e-3 and below)",
    )
    e.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    e.set_defaults(func=_cmd_example)


def _add_info(sub) -> None:
    i = sub.add_parser("info", help="summary of a state file (Φ, z, x0, z*, P, κ, ...)")
    i.add_argument("state", metavar="STATE.h5", help="state file (openmm-gran/state v1)")
    i.add_argument("--json", action="store_true", help="print one JSON object")
    i.set_defaults(func=cmd_info)


def _add_export(sub) -> None:
    from openmm_gran.files.exchange import EXPORT_FORMATS

    x = sub.add_parser(
        "export",
        help="write a state or trajectory for OVITO, ASE, ParaView",
        description="Export the state of IN.h5, or every frame of its "
        "/trajectory, with radii, velocities, angular velocities and the "
        "contact network (normal and tangential forces); SI units. "
        "lammps-dump: LAMMPS text dump (OVITO, ASE) + FILE.contacts.dump "
        "(LAMMPS local dump of the contacts); extxyz: extended XYZ (OVITO, "
        "ASE; no contacts); vtu: VTK unstructured grid (ParaView) + "
        "FILE.contacts.vtu, or for a trajectory FILE.pvd and FILE_frames/; "
        "lammps-data: LAMMPS data file (atom_style sphere) of one frame. "
        "See docs/FORMATS.md section 4.",
    )
    x.add_argument("input", metavar="IN.h5", help="state file (with or without /trajectory)")
    x.add_argument(
        "--format", required=True, choices=EXPORT_FORMATS, help="output format (required)"
    )
    x.add_argument("--out", required=True, metavar="FILE", help="output file (required)")
    x.add_argument(
        "--frame",
        default="all",
        metavar="all|state|K",
        help="all: every /trajectory frame (the state when there is none); "
        "state: the state stored in IN.h5; K: trajectory frame K (negative "
        "from the end)",
    )
    x.add_argument(
        "--no-contacts", action="store_true", help="do not write the contact network file"
    )
    x.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    x.set_defaults(func=cmd_export)


def _add_import_material_options(m) -> None:
    """gran import: the materials and the contact law given to the imported grains."""
    m.add_argument(
        "--young",
        type=float,
        default=70e9,
        metavar="PA",
        help="Young's modulus E of every material (Pa)",
    )
    m.add_argument(
        "--poisson",
        type=float,
        default=0.3,
        metavar="NU",
        help="Poisson ratio of every material (-)",
    )
    m.add_argument(
        "--density",
        type=float,
        default=None,
        metavar="RHO",
        help="grain density (kg/m^3); default: the file's density column (or "
        "mass / volume); required when the file has neither",
    )
    m.add_argument(
        "--friction", type=float, default=0.3, metavar="MU", help="Coulomb friction coefficient (-)"
    )
    damp = m.add_mutually_exclusive_group()
    damp.add_argument(
        "--damping-ratio",
        type=float,
        default=0.0,
        metavar="ZETA",
        help="normal viscous damping, fraction of critical (-)",
    )
    damp.add_argument(
        "--restitution",
        type=float,
        default=None,
        metavar="E",
        help="coefficient of restitution (0 < e <= 1) instead of "
        "--damping-ratio (converted for the Hertz contact; for the "
        "linear law with --dimension 2)",
    )
    m.add_argument(
        "--tangential",
        default=None,
        choices=("mindlin", "linear", "none"),
        help="tangential contact law (default mindlin; linear for disks)",
    )


def _add_import(sub) -> None:
    from openmm_gran.files.exchange import IMPORT_FORMATS

    m = sub.add_parser(
        "import",
        help="make a state file from a LAMMPS data or dump file",
        description="Make a state file (openmm-gran/state v1) from a LAMMPS "
        "granular data file or text dump (atom_style sphere, units si, "
        "periodic orthorhombic box). One material per distinct (type, "
        "density); the elastic constants and contact model are not in "
        "LAMMPS files and are given here (defaults: glass beads).",
    )
    m.add_argument("input", metavar="FILE", help="LAMMPS data file or text dump")
    m.add_argument(
        "--format", required=True, choices=IMPORT_FORMATS, help="input format (required)"
    )
    m.add_argument("--out", required=True, metavar="OUT.h5", help="output state file (required)")
    _add_import_material_options(m)
    m.add_argument(
        "--dimension",
        type=int,
        default=3,
        choices=(2, 3),
        help="2: a LAMMPS 'dimension 2' file (disks at one z, areal densities) "
        "made into a 2D state with the linear law (needs --normal-stiffness)",
    )
    m.add_argument(
        "--normal-stiffness",
        type=float,
        default=None,
        metavar="KN",
        help="with --dimension 2: the normal contact stiffness K_N (N/m)",
    )
    m.add_argument(
        "--frame",
        type=int,
        default=-1,
        metavar="K",
        help="frame of a dump to import (negative from the end)",
    )
    m.add_argument("--overwrite", action="store_true", help="replace an existing OUT.h5")
    m.set_defaults(func=cmd_import)


def _add_plot(sub) -> None:
    from openmm_gran.plotting import TABLE_KINDS

    pl = sub.add_parser(
        "plot",
        help="plot a protocol's CSV table (PNG, PDF, SVG, ...)",
        description="Plot a CSV table written by a protocol (triaxial: "
        "q/sigma3 and eps_v against eps_a; isotropic / oedometric: Phi, "
        "z* and e against P; ...), recognising the kind of table from its "
        "columns. The image format is that of the suffix of --out.",
    )
    pl.add_argument("table", metavar="TABLE.csv", help="CSV table of a protocol")
    pl.add_argument(
        "--out",
        default=None,
        metavar="FIG.png",
        help="output image, in the format of its suffix (.png, .pdf, .svg, "
        ".eps, ...; default: TABLE.png beside the table)",
    )
    pl.add_argument(
        "--kind",
        default=None,
        choices=TABLE_KINDS,
        help="kind of table (default: recognised from the columns)",
    )
    pl.add_argument(
        "--dpi",
        type=float,
        default=120,
        metavar="DPI",
        help="resolution of raster images (dots per inch)",
    )
    pl.add_argument(
        "--title",
        default=None,
        help="figure title (default: what the table is and its main "
        "parameter, e.g. 'triaxial compression at σ3 = 100 kPa')",
    )
    pl.add_argument(
        "--dimension",
        type=int,
        default=None,
        choices=(2, 3),
        help="dimension of the states of the table, for the stress unit (3: "
        "Pa, 2: N/m); default: from the table (its sigma_zz column is NaN "
        "in 2D); an assembly table, which cannot tell, is labelled "
        "'Pa; N/m for disks'",
    )
    pl.add_argument("--overwrite", action="store_true", help="replace an existing image")
    pl.set_defaults(func=cmd_plot)


def _cmd_example(args) -> int:
    from openmm_gran.cli.example import run_example

    run_example(
        args.grains,
        args.pressure,
        args.out,
        seed=args.seed,
        platform=args.platform,
        inertial_number=args.inertial_number,
        overwrite=args.overwrite,
    )
    return 0


def _terminate(signum, frame):  # SIGTERM: unwind so that temporary files are removed
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        return int(args.func(args) or 0)
    except (
        CLIError,
        StateError,
        FileNotFoundError,
        FileExistsError,
        ValueError,
        IsADirectoryError,
        PermissionError,
    ) as e:
        print(f"gran {args.command}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:  # e.g. `gran info X.h5 | head`
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except OSError as e:
        print(f"gran {args.command}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"gran {args.command}: interrupted; no output written", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
