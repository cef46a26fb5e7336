"""Equilibration at constant stress, with the criteria of the engine.

    python -m protocols.equilibrate IN.h5 --out OUT.h5 [--pressure PA |
        --stresses SXX,SYY,SZZ] [--friction MU] [--inertial-number I] [--platform NAME]
        [--stress-tol T] [--force-tol T] [--kinetic-tol T] [--max-steps N] [--overwrite]
        [--perturb-amplitude A [--perturb-every K] [--perturb-kicks N] [--perturb-seed S]
         [--table KICKS.csv]]

All three axes are stress controlled (both, in N/m, for a 2D state): to --pressure
(isotropic), to the principal stresses --stresses (three, or two for disks), or by default
to the diagonal stress the state carries (its /cell/stress, else the stress of its contact
forces). ``--friction`` changes the friction
coefficient first (e.g. 0 -> 0.3 after a frictionless assembly). The run stops when the
relative stress error, the largest net force (torque) on a grain relative to <F_N>, and the
kinetic/elastic energy ratio of the non-rattlers are all below their tolerances; the state
is written with the measures (Φ, z, z*, x0, κ, I, μ, ζ) and the attribute equilibrated.
Exit status 3 when the criteria are not met within --max-steps (the state is still written).

Random force perturbations ([Roux-lectures-2], "Sensitivity to perturbations and creep": repeated
random forces on all grains make the sample creep in regime II, not in regime I):
``--perturb-amplitude A`` adds, after the equilibration, N kicks (``--perturb-kicks``,
default 100), every K time steps (``--perturb-every``, default 50), of random forces of
magnitude A <F_N> in random directions on all grains (no net force), each held for K steps
and applied as the impulse F K dt (protocols.common.Perturbation), at the same constant
stresses; then the sample is equilibrated again. The creep strain (per axis, compression
positive, from the first equilibrium to the last) is printed and stored as
/perturbation/creep_strain, the per-kick rows (common.PERTURBATION_COLUMNS: strains, stresses,
kinetic/elastic energy) as /perturbation/table and, with ``--table``, as a CSV file.
``--perturb-seed`` makes the sequence reproducible; amplitude 0 is a plain run of N K steps.
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

import numpy as np

from openmm_gran.analysis import measures
from openmm_gran.engine.cell import Loading
from openmm_gran.files.state_file import load_state, save_state

from . import common
from .common import ProtocolError, Tolerances

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Sequence

    from openmm_gran.engine.simulation import EquilibriumReport
    from openmm_gran.state.state import State


def equilibrate_state(
    state: State,
    stresses: Sequence[float] | None = None,
    *,
    friction: float | None = None,
    platform: str = "auto",
    inertial_number: float = 1e-3,
    tol: Tolerances | None = None,
    max_steps: int = 50_000_000,
    perturbation: common.Perturbation | None = None,
    progress: bool = False,
) -> tuple[State, EquilibriumReport]:
    """Equilibrate ``state`` at constant stresses (3 values, Pa; for disks 2, N/m; default:
    its own diagonal stress); with ``perturbation`` (common.Perturbation), then apply its
    random kicks at the same stresses and equilibrate again (module doc). Returns (state,
    report)."""
    tol = tol or Tolerances()
    dim = int(getattr(state, "dimension", 3))
    unit = common.stress_unit(dim)
    if dim == 2 and perturbation is not None:
        raise ProtocolError(
            "--perturb-amplitude: the random force perturbations (and their "
            "table of x, y, z strains) are written for 3D states; this "
            "state is 2D"
        )
    if friction is not None:
        common.positive("--friction", friction, allow_zero=True)
        state = common.with_contact_model(state, friction)
    if stresses is None:
        sig = state.extras.get("cell/stress")
        if sig is None:
            sig = measures.network_stress(measures.contact_network(state))
        stresses = np.diag(np.asarray(sig, float))[:dim]
    stresses = [float(s) for s in stresses]
    if len(stresses) != dim or min(stresses) <= 0:
        raise ProtocolError(
            f"target stresses must be {dim} values > 0 {unit} (one per axis "
            f"of this {dim}D state), got {stresses} (a state without contact "
            "forces needs --pressure or --stresses)"
        )
    loading = Loading.mixed([("stress", s) for s in stresses], inertial_number)
    sim = common.make_sim(state, platform, loading)
    rep, steps = common.equilibrate(sim, tol, max_steps, progress=progress)
    extras = {}
    params = {"protocol": "equilibrate", "stresses": stresses, "steps": steps}
    if perturbation is not None:
        L_eq = sim.lengths
        rows = common.perturb(sim, perturbation)
        rep, steps2 = common.equilibrate(
            sim, tol, max_steps, progress=progress, desc="after perturbation"
        )
        extras = {
            "perturbation/creep_strain": 1.0 - sim.lengths / L_eq,
            "perturbation/table": np.asarray(rows, float),
        }
        params.update(perturbation.as_dict())
        params["steps_after_perturbation"] = steps2
    st = sim.state()
    st.extras["equilibrated"] = int(rep.ok)
    st.extras.update(extras)
    common.annotate(st, params, inertial_number=inertial_number)
    return st, rep


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m protocols.equilibrate",
        description="Equilibrate a state at constant stress.",
    )
    p.add_argument("input", metavar="IN.h5", help="initial state file (openmm-gran/state)")
    p.add_argument(
        "--out", required=True, metavar="OUT.h5", help="equilibrated state (HDF5, required)"
    )
    p.add_argument(
        "--pressure",
        type=float,
        default=None,
        metavar="PA",
        help="isotropic target stress (Pa; N/m for a 2D state); default: the "
        "diagonal stress the state carries, unless --stresses",
    )
    p.add_argument(
        "--stresses",
        default=None,
        metavar="SXX,SYY,SZZ",
        help="principal stress targets (Pa, compression positive; for a 2D "
        "state SXX,SYY in N/m); default: --pressure",
    )
    p.add_argument(
        "--friction",
        type=float,
        default=None,
        metavar="MU",
        help="friction coefficient of the equilibrated state (-); default: that of IN.h5",
    )
    common.add_perturbation_arguments(p, "after the equilibration")
    p.add_argument(
        "--table",
        default=None,
        help="with --perturb-amplitude: CSV table of the kicks (one row each)",
    )
    common.add_plot_argument(
        p, "the kicks of --perturb-amplitude (creep strain, kinetic energy against kick)"
    )
    common.add_common_arguments(p, 1e-3)
    return p


def _main(args) -> int:
    tol = common.tolerances(args)
    pert = common.perturbation_from_args(args)
    if args.table and pert is None:
        raise ProtocolError("--table records the kicks of --perturb-amplitude")
    if args.plot and pert is None:
        raise ProtocolError("--plot draws the kicks of --perturb-amplitude")
    common.check_outputs([args.out, args.table, args.plot], args.overwrite)
    stresses = None
    if args.pressure is not None and args.stresses:
        raise ProtocolError("give --pressure or --stresses, not both")
    if args.pressure is not None:
        common.positive("--pressure", args.pressure)
    elif args.stresses:
        stresses = common.parse_floats(args.stresses, "--stresses")
    state = load_state(args.input)
    if args.pressure is not None:
        stresses = [args.pressure] * int(getattr(state, "dimension", 3))
    st, rep = equilibrate_state(
        state,
        stresses,
        friction=args.friction,
        platform=args.platform,
        inertial_number=args.inertial_number,
        tol=tol,
        max_steps=args.max_steps,
        perturbation=pert,
        progress=not args.quiet,
    )
    save_state(st, args.out, overwrite=args.overwrite)
    if pert is not None:
        if args.table:
            common.write_csv(
                args.table,
                common.PERTURBATION_COLUMNS,
                st.extras["perturbation/table"],
                args.overwrite,
            )
        common.write_plot(
            args.plot,
            common.PERTURBATION_COLUMNS,
            st.extras["perturbation/table"],
            args.overwrite,
            title=f"random force perturbations, amplitude {pert.amplitude:g}",
        )
        e = st.extras["perturbation/creep_strain"]
        print(
            f"perturbation: {pert.kicks} kicks of amplitude {pert.amplitude:g} <F_N> "
            f"every {pert.every} steps: creep strain ε = {e[0]:.3g}, {e[1]:.3g}, "
            f"{e[2]:.3g}, ε_v = {1 - np.prod(1 - e):.3g}"
        )
    m = {
        k: st.extras[k]
        for k in (
            "phi",
            "z",
            "z_star",
            "x0",
            "pressure",
            "kappa",
            "inertial_number",
            "friction",
            "damping_ratio",
        )
    }
    print(
        ("equilibrium: " if rep.ok else "NOT equilibrated: ")
        + common.format_measures(m, int(getattr(st, "dimension", 3)))
    )
    return 0 if rep.ok else common.EXIT_NOT_EQUILIBRATED


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return common.run_cli("python -m protocols.equilibrate", _main, args)


if __name__ == "__main__":
    sys.exit(main())
