"""Quasi-elastic range ([Roux-review] Sect. 5, Figs. 19-20; issue 3 "Results").

From an equilibrated state, the engine (openmm_gran Simulation, Numba) applies growing strain
increments eps along one axis, in the loading (compression, eps > 0) and unloading
(extension, eps < 0) directions, each from the same initial state: a strain-rate ramp at
inertial number at most ``inertial_number`` (and over at least ``min_ramp`` steps), then the
cell held fixed for ``relax_steps`` steps while the damped dynamics relaxes. The stress
increment is compared with the static prediction C[:, axis] eps (C from
:func:`probes.moduli.compute_moduli`, K(1), lever arms R): relative deviation
|dsigma - C[:, axis] eps| / |C[:, axis] eps| over the three normal stresses. The quasi-elastic
range in each direction is the largest amplitude up to which every tested amplitude deviates
by at most ``tol`` (5%), with the relative stress increment dsigma_axis/p reached there.

The initial state's contact history is used as stored (dense_500 has none: the tangential
forces of the increment start from zero, as the elastic K(1) assumes).

Disks (a state with ``dimension = 2``): the same, in the plane. ``axis`` is 0 or 1, the
stresses are in N/m, dsigma has the two normal components and is compared with
C[:2, axis] (C over (11, 22, 12), probes.moduli), the pressure is (σ11 + σ22)/2 and the
inertial number I = ε̇ sqrt(m/σ) (m per unit thickness, Loading.max_strain_rate).

Command line: ``python -m probes.quasi_elastic STATE.h5 --json [--axis 2 (3D), 1 (2D)]
[--amplitudes 1e-6,3e-6,...] [--relax-steps 3000] [--tol 0.05]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the annotations only: the module imports the engine lazily
    from collections.abc import Iterable
    from typing import Any

    from openmm_gran.state.state import State

DEFAULT_AMPLITUDES = (1e-6, 3e-6, 1e-5, 3e-5, 1e-4, 3e-4)


def strain_response(
    state: State,
    eps: float,
    axis: int | None = None,
    relax_steps: int = 3000,
    min_ramp: int = 1000,
    inertial_number: float = 1e-4,
    pre_steps: int = 1000,
    platform: str = "Numba",
) -> dict:
    """Stress increment (the normal components: 3 in Pa, or 2 in N/m for disks) of the
    engine for a strain eps along ``axis`` (compression positive) applied to ``state``
    (module doc)."""
    from openmm_gran.engine.cell import Loading
    from openmm_gran.engine.simulation import Simulation

    dim = int(getattr(state, "dimension", 3))
    axis = dim - 1 if axis is None else int(axis)
    _check_axis(axis, dim)
    sim = Simulation(state.copy(), platform=platform)
    if pre_steps:
        sim.run(pre_steps)  # settle the stored (rounded) forces, cell fixed
    s0 = np.diag(sim.stress()).copy()
    e0 = sim.strain.copy()
    p = float(np.trace(sim.stress()) / dim)
    m = float(np.mean(state.mass))
    a = float(2 * np.mean(state.radius))
    rate_max = Loading.isotropic(max(p, 1e-300), inertial_number, dimension=dim).max_strain_rate(
        max(p, 1e-300), m, a, dim
    )
    nramp = int(max(min_ramp, np.ceil(abs(eps) / (rate_max * sim.dt))))
    rates = [0.0] * dim
    rates[axis] = eps / (nramp * sim.dt)
    sim.set_loading(Loading.mixed([("strain_rate", r) for r in rates]))
    sim.run(nramp)
    sim.set_loading(Loading.fixed(dim))
    sim.run(relax_steps)
    de = sim.strain - e0
    eq = sim.equilibrium()
    return dict(
        eps=float(de[axis]),
        dsigma=(np.diag(sim.stress()) - s0).tolist(),
        pressure=p,
        ramp_steps=nramp,
        relax_steps=relax_steps,
        kinetic_ratio=eq.kinetic_ratio,
        max_force_ratio=eq.max_force_ratio,
    )


def _check_axis(axis: int, dim: int) -> None:
    from ._load import ProbeInputError

    if int(axis) not in range(dim):
        raise ProbeInputError(
            f"--axis {axis}: a {dim}D state has axes {', '.join(map(str, range(dim)))}"
        )


def quasi_elastic_range(
    state: State,
    C: np.ndarray | None = None,
    amplitudes: tuple[float, ...] = DEFAULT_AMPLITUDES,
    axis: int | None = None,
    tol: float = 0.05,
    directions: Iterable[str] = ("loading", "unloading"),
    **kw: Any,
) -> dict:
    """Quasi-elastic range along ``axis`` (default the last: z, or y for disks) in each of
    ``directions`` (module doc); C (Voigt 6x6, or 3x3 over (11, 22, 12) for disks) from
    probes.moduli unless given."""
    t0 = time.perf_counter()
    dim = int(getattr(state, "dimension", 3))
    axis = dim - 1 if axis is None else int(axis)
    _check_axis(axis, dim)
    if C is None:
        from .moduli import compute_moduli
        from .network import contact_network

        C = np.array(compute_moduli(contact_network(state))["C"])
    C = np.asarray(C)
    out = dict(axis=axis, tol=tol, C_column=C[:dim, axis].tolist())
    for d in directions:
        sign = 1.0 if d == "loading" else -1.0
        rows, limit, ok = [], None, True
        for amp in sorted(amplitudes):
            r = strain_response(state, sign * amp, axis, **kw)
            pred = C[:dim, axis] * r["eps"]
            dev = float(np.linalg.norm(np.array(r["dsigma"]) - pred) / np.linalg.norm(pred))
            r.update(
                amplitude=amp,
                deviation=dev,
                secant_modulus=r["dsigma"][axis] / r["eps"],
                relative_stress=r["dsigma"][axis] / r["pressure"],
            )
            rows.append(r)
            if ok and dev <= tol:
                limit = r
            else:
                ok = False
        out[d] = dict(
            responses=rows,
            strain_limit=None if limit is None else limit["amplitude"],
            relative_stress_limit=None if limit is None else abs(limit["relative_stress"]),
            exceeded_within_tested=not ok,
        )
    out["seconds"] = time.perf_counter() - t0
    return out


def main(argv: list[str] | None = None) -> int:
    from ._load import ProbeInputError, load_state
    from .solvers import SolveError

    ap = argparse.ArgumentParser(
        prog="python -m probes.quasi_elastic",
        description="Quasi-elastic strain range (DEM vs static C)",
    )
    ap.add_argument("state", help="state file (openmm-gran/state HDF5)")
    ap.add_argument(
        "--json", action="store_true", help="print one JSON object (keys: docs/OUTPUTS.md)"
    )
    ap.add_argument(
        "--axis",
        type=int,
        default=None,
        choices=[0, 1, 2],
        help="axis of the strain steps (0 = x, 1 = y, 2 = z; default: the "
        "last, z in 3D, y for disks)",
    )
    ap.add_argument(
        "--amplitudes",
        default=",".join(map(str, DEFAULT_AMPLITUDES)),
        help="comma-separated strain amplitudes (-, compression positive)",
    )
    ap.add_argument(
        "--relax-steps",
        type=int,
        default=3000,
        help="time steps of relaxation at fixed cell after each strain step",
    )
    ap.add_argument(
        "--tol",
        type=float,
        default=0.05,
        help="largest relative deviation from the static moduli C still called quasi-elastic (-)",
    )
    from openmm_gran.cli.arguments import use

    use(ap)
    args = ap.parse_args(argv)
    try:
        try:
            amps = [float(x) for x in args.amplitudes.split(",")]
        except ValueError as exc:
            raise ProbeInputError(f"--amplitudes: {exc}") from exc
        if not amps or min(amps) <= 0:
            raise ProbeInputError(f"--amplitudes must be positive, got {args.amplitudes}")
        state = load_state(args.state)
        out = quasi_elastic_range(
            state, amplitudes=amps, axis=args.axis, tol=args.tol, relax_steps=args.relax_steps
        )
        out["file"] = args.state
    except (ProbeInputError, SolveError) as exc:
        print(f"probes.quasi_elastic: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(out))
    else:
        for d in ("loading", "unloading"):
            print(f"{d}: quasi-elastic up to strain {out[d]['strain_limit']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
