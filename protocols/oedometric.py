"""Oedometric compression and unloading with K0 = σ_lateral/σ_axial recorded ([Roux-review] section
3.2, Figs. 1, 3-4, 7).

    python -m protocols.oedometric IN.h5 --max-axial-stress PA --out DIR --table OUT.csv
        [--factor F] [--start-stress PA] [--no-unload] [--inertial-number I]
        [--frozen-contacts] [--platform NAME] [--resume] [--overwrite]

The cell lengths along x and y are held fixed (ε2 = ε3 = 0) while σzz is servo-controlled
through levels raised from the initial axial stress σ0 (or --start-stress) by factors F
(default sqrt(10)) up to --max-axial-stress, then back down to σ0 (unloading). At each level
the sample is equilibrated with the engine's criteria and saved as
DIR/level-KK-{up,down}-S.h5 (``--out DIR``; ``--out-dir``, its former name, is still
accepted). The table (columns of protocols.isotropic.TABLE_COLUMNS, with
``target`` the axial stress level) records K0 = (σxx + σyy)/(2 σzz) in column ``k0``, and
phi, e (void ratio), z, x0, z*, kappa (of σzz... of the mean pressure), eps_vol = ε_axial.
``--frozen-contacts``: the contact list of the initial state is frozen for the whole cycle
(no new contact forms, existing ones may open; [Roux-review] Fig. 24). ``--resume`` continues after
the last saved level (freezing, with --frozen-contacts, the contacts touching there).

Disks (a 2D state): the axial axis is y (as in the biaxial test), x is held fixed, stresses
in N/m, K0 = σxx/σyy, ``sigma_zz`` NaN in the table.
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import TYPE_CHECKING

import numpy as np

from openmm_gran.engine.cell import Loading

from . import common
from .isotropic import add_out_argument, pressure_levels, run_levels_command, stress_levels

if TYPE_CHECKING:  # the annotations only
    from typing import Any

    from openmm_gran.state.state import State

AXIS = 2  # the axial axis in 3D (z); disks: 1 (y), as in the biaxial test


def oedometric_loading(
    axial_stress: float, inertial_number: float = 1e-3, dimension: int = 3
) -> Loading:
    """Lateral lengths fixed, the axial stress (Pa; N/m for disks) servo-controlled."""
    axis = AXIS if int(dimension) == 3 else 1
    controls = [("strain_rate", 0.0)] * int(dimension)
    controls[axis] = ("stress", float(axial_stress))
    return Loading.mixed(controls, inertial_number)


def oedometric_cycle(
    state: State,
    max_axial_stress: float,
    *,
    factor: float = math.sqrt(10.0),
    start_stress: float | None = None,
    unload: bool = True,
    inertial_number: float = 1e-3,
    **kw: Any,
) -> tuple[State, list, list[State]]:
    """Oedometric compression cycle (module doc): axial stress levels from
    ``start_stress`` (default the state's axial stress σ0) by ``factor`` (-) up to
    ``max_axial_stress`` (Pa; N/m for disks; compression positive) and back down when
    ``unload``. Returns (final, rows, level states)."""
    common.positive("--inertial-number", inertial_number)
    s0 = start_stress
    dim = int(getattr(state, "dimension", 3))
    axis = AXIS if dim == 3 else 1
    if s0 is None:
        sig = state.extras.get("cell/stress")
        if sig is None:
            from openmm_gran.analysis import measures

            sig = measures.network_stress(measures.contact_network(state))
        s0 = float(np.asarray(sig)[axis, axis])
    levels = pressure_levels(
        s0,
        float(max_axial_stress),
        factor,
        unload,
        common.stress_unit(dim),
        ("--max-axial-stress", "the start axial stress"),
    )
    return stress_levels(
        state,
        levels,
        lambda s: oedometric_loading(s, inertial_number, dim),
        inertial_number=inertial_number,
        protocol="oedometric",
        axis=axis,
        **kw,
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m protocols.oedometric",
        description="Oedometric compression/unloading cycle along z "
        "with K0 recorded, state saved at each level.",
    )
    p.add_argument("input", metavar="IN.h5", help="initial state file (openmm-gran/state)")
    p.add_argument(
        "--max-axial-stress",
        type=float,
        required=True,
        metavar="PA",
        help="highest axial stress level σzz (Pa; for a 2D state σyy, in N/m; required)",
    )
    add_out_argument(p)
    p.add_argument(
        "--table", required=True, metavar="OUT.csv", help="CSV table, one row per level (required)"
    )
    p.add_argument(
        "--factor",
        type=float,
        default=math.sqrt(10.0),
        help="ratio of two successive axial stress levels (-)",
    )
    p.add_argument(
        "--start-stress",
        type=float,
        default=None,
        metavar="PA",
        help="first level σ0 (Pa; N/m for a 2D state); default: the measured "
        "axial stress of IN.h5 (σzz; σyy for disks)",
    )
    p.add_argument(
        "--no-unload",
        action="store_true",
        help="loading branch only (default: load, then unload back to σ0)",
    )
    common.add_plot_argument(p, "the table (Φ, z*, e, K0 against P)")
    common.add_frozen_argument(p)
    common.add_common_arguments(p, 1e-3)
    return p


def _main(args) -> int:
    return run_levels_command(
        args,
        lambda st, t, s0, **kw: oedometric_cycle(st, t, start_stress=s0, **kw),
        args.max_axial_stress,
        args.start_stress,
        lambda r, dim: (
            (f"σzz={r[13]:.4g} Pa" if dim == 3 else f"σyy={r[12]:.4g} N/m")
            + f" K0={r[14]:.3f} e={r[5]:.4f} z*={r[8]:.3f}"
        ),
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return common.run_cli("python -m protocols.oedometric", _main, args)


if __name__ == "__main__":
    sys.exit(main())
