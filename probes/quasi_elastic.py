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

Constant lateral stress (``lateral="stress"``, ``--lateral stress``; [Roux-review] sect. 5.3,
the isotropic state at the start of a triaxial test at constant σ3): during the ramp and the
relaxation the other axes are servo-controlled to their initial normal stresses (the
engine's PI servo, ``cell.Loading.mixed`` with ("stress", σ0) controls, its time constant
``servo_relaxation`` P-wave crossing times, 0.7 as in protocols.triaxial); the cell shear
strains stay zero. The elastic prediction is then, with C_n = C[:d, :d] and S_n = inv(C_n),
dσ_axis = E_axis ε, E_axis = 1/S_n[axis, axis] (the Young modulus along the axis), and the
lateral strains ε_lat = (S_n[lat, axis]/S_n[axis, axis]) ε = -ν ε (compression positive: a
lateral extension under axial compression). The deviation is |dσ_axis - E_axis ε|/|E_axis ε|;
each step also reports the measured and predicted lateral strains, the lateral stress error
max |dσ_lat|/|dσ_axis| after the relaxation, and the deviator increase
dq/σ3 = (dσ_axis - mean dσ_lat)/σ3 (σ3 the mean initial lateral stress); each direction
``relative_deviator_limit`` (|dq/σ3| at the limit) and ``max_lateral_stress_error`` (over
the steps within the range). On data/dense_500.h5 (p = 1e5 Pa), a step of 1e-6 followed by
3000 relaxation steps leaves a lateral stress error of 4e-7 to 2e-6 of |dσ_axis| (2e-5 after
1000 steps), and the lateral strains agree with -ν ε within 0.3 %
(tests/test_quasi_elastic_lateral_stress.py). In 2D the lateral axis is the other one (axis
1: lateral 0), stresses in N/m.

Command line: ``python -m probes.quasi_elastic STATE.h5 --json [--axis 2 (3D), 1 (2D)]
[--amplitudes 1e-6,3e-6,...] [--relax-steps 3000] [--tol 0.05] [--lateral fixed|stress]
[--servo-relaxation 0.7] [--inertial-number 1e-4] [--out FILE.json]``.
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
#: lateral boundary conditions of the strain steps (module doc)
LATERAL = ("fixed", "stress")
#: the lateral servo's time constant, P-wave crossing times (protocols.triaxial's default)
SERVO_RELAXATION = 0.7


def strain_response(
    state: State,
    eps: float,
    axis: int | None = None,
    relax_steps: int = 3000,
    min_ramp: int = 1000,
    inertial_number: float = 1e-4,
    pre_steps: int = 1000,
    platform: str = "Numba",
    lateral: str = "fixed",
    servo_relaxation: float = SERVO_RELAXATION,
) -> dict:
    """Stress increment (the normal components: 3 in Pa, or 2 in N/m for disks) of the
    engine for a strain eps along ``axis`` (compression positive) applied to ``state``
    (module doc). ``lateral``: "fixed" (the other axes of the cell held fixed) or "stress"
    (the other axes servo-controlled to their initial normal stresses; ``servo_relaxation``
    is the servo's time constant in P-wave crossing times): then the result also has the
    lateral strains (compression positive), the lateral stress error and the deviator."""
    from openmm_gran.engine.cell import Loading
    from openmm_gran.engine.simulation import Simulation

    dim = int(getattr(state, "dimension", 3))
    axis = dim - 1 if axis is None else int(axis)
    _check_axis(axis, dim)
    _check_lateral(lateral)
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
    if lateral == "fixed":
        sim.set_loading(Loading.mixed([("strain_rate", r) for r in rates]))
        sim.run(nramp)
        sim.set_loading(Loading.fixed(dim))
    else:
        sim.set_loading(_servo_loading(s0, axis, rates[axis], servo_relaxation))
        sim.run(nramp)
        sim.set_loading(_servo_loading(s0, axis, 0.0, servo_relaxation))
    sim.run(relax_steps)
    de = sim.strain - e0
    eq = sim.equilibrium()
    out = dict(
        eps=float(de[axis]),
        dsigma=(np.diag(sim.stress()) - s0).tolist(),
        pressure=p,
        ramp_steps=nramp,
        relax_steps=relax_steps,
        kinetic_ratio=eq.kinetic_ratio,
        max_force_ratio=eq.max_force_ratio,
    )
    if lateral == "stress":
        out.update(_lateral_measures(np.array(out["dsigma"]), s0, de, axis))
    return out


def _servo_loading(s0: np.ndarray, axis: int, rate: float, relaxation: float):
    """Loading.mixed: ``axis`` at the strain rate ``rate`` (1/s, compression positive), the
    other axes servo-controlled to their stresses s0 (Pa, or N/m in 2D), the servo's time
    constant ``relaxation`` P-wave crossing times (protocols.triaxial does the same)."""
    import dataclasses

    from openmm_gran.engine.cell import Loading

    ctl = [("stress", float(s)) for s in s0]
    ctl[axis] = ("strain_rate", float(rate))
    return dataclasses.replace(Loading.mixed(ctl), relaxation=float(relaxation))


def _lateral_measures(ds: np.ndarray, s0: np.ndarray, de: np.ndarray, axis: int) -> dict:
    """At constant lateral stress: the lateral strains (compression positive), the largest
    lateral stress change relative to |dsigma_axis|, the deviator increase
    dq = dsigma_axis - mean(dsigma_lateral) and dq/sigma3 (sigma3 the mean initial lateral
    stress)."""
    lat = [i for i in range(len(s0)) if i != axis]
    sigma3 = float(np.mean(s0[lat]))
    dq = float(ds[axis] - np.mean(ds[lat]))
    return dict(
        lateral_axes=lat,
        lateral_strain=[float(de[i]) for i in lat],
        lateral_stress_error=float(np.max(np.abs(ds[lat])) / abs(ds[axis])),
        sigma3=sigma3,
        deviator_increase=dq,
        relative_deviator=dq / sigma3,
    )


def constant_stress_prediction(C: np.ndarray, axis: int, dimension: int = 3) -> dict:
    """Elastic response to a strain along ``axis`` at constant lateral stress and zero cell
    shear strains: with C_n = C[:d, :d] (the normal block of the Voigt C, Pa, or N/m over
    (11, 22, 12) in 2D) and S_n = inv(C_n), the Young modulus E_axis = 1/S_n[axis, axis]
    (dsigma_axis = E_axis eps) and the lateral strain ratios S_n[lat, axis]/S_n[axis, axis]
    (eps_lat = ratio eps = -nu eps, nu the Poisson ratios -S_n[lat, axis]/S_n[axis, axis];
    compression positive: an axial compression eps > 0 gives a lateral extension eps_lat < 0)."""
    d = int(dimension)
    S = np.linalg.inv(np.asarray(C, float)[:d, :d])
    lat = [i for i in range(d) if i != axis]
    return dict(
        young_modulus=float(1.0 / S[axis, axis]),
        lateral_axes=lat,
        lateral_ratio=[float(S[i, axis] / S[axis, axis]) for i in lat],
        poisson_ratio=[float(-S[i, axis] / S[axis, axis]) for i in lat],
    )


def _check_lateral(lateral: str) -> None:
    from ._load import ProbeInputError

    if lateral not in LATERAL:
        raise ProbeInputError(f"--lateral {lateral!r}: expected one of {', '.join(LATERAL)}")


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
    lateral: str = "fixed",
    **kw: Any,
) -> dict:
    """Quasi-elastic range along ``axis`` (default the last: z, or y for disks) in each of
    ``directions`` (module doc); C (Voigt 6x6, or 3x3 over (11, 22, 12) for disks) from
    probes.moduli unless given. ``lateral`` "fixed" compares dsigma with C[:, axis] eps;
    "stress" (lateral stresses held) compares dsigma_axis with E_axis eps
    (:func:`constant_stress_prediction`) and adds the lateral strains, the lateral stress
    error and the deviator increase dq/sigma3 (strains and stresses compression positive)."""
    t0 = time.perf_counter()
    dim = int(getattr(state, "dimension", 3))
    axis = dim - 1 if axis is None else int(axis)
    _check_axis(axis, dim)
    _check_lateral(lateral)
    if C is None:
        from .moduli import compute_moduli
        from .network import contact_network

        C = np.array(compute_moduli(contact_network(state))["C"])
    C = np.asarray(C)
    out = dict(axis=axis, tol=tol, C_column=C[:dim, axis].tolist())
    pred = None
    if lateral == "stress":
        pred = constant_stress_prediction(C, axis, dim)
        out.update(lateral=lateral, prediction=pred)
    for d in directions:
        sign = 1.0 if d == "loading" else -1.0
        rows = [
            _response_row(state, sign * amp, amp, axis, C, pred, lateral, kw)
            for amp in sorted(amplitudes)
        ]
        out[d] = _limits(rows, tol, lateral)
    out["seconds"] = time.perf_counter() - t0
    return out


def _response_row(state, eps, amp, axis, C, pred, lateral, kw) -> dict:
    """One strain step and its deviation from the elastic prediction (module doc)."""
    dim = int(getattr(state, "dimension", 3))
    r = strain_response(state, eps, axis, lateral=lateral, **kw)
    if lateral == "fixed":
        p = C[:dim, axis] * r["eps"]
        dev = float(np.linalg.norm(np.array(r["dsigma"]) - p) / np.linalg.norm(p))
    else:
        p = pred["young_modulus"] * r["eps"]
        dev = float(abs(r["dsigma"][axis] - p) / abs(p))
        r["predicted_lateral_strain"] = [k * r["eps"] for k in pred["lateral_ratio"]]
    r.update(
        amplitude=amp,
        deviation=dev,
        secant_modulus=r["dsigma"][axis] / r["eps"],
        relative_stress=r["dsigma"][axis] / r["pressure"],
    )
    return r


def _limits(rows: list[dict], tol: float, lateral: str) -> dict:
    """The largest amplitude up to which every row deviates by at most ``tol``."""
    limit, ok = None, True
    for r in rows:
        if ok and r["deviation"] <= tol:
            limit = r
        else:
            ok = False
    out = dict(
        responses=rows,
        strain_limit=None if limit is None else limit["amplitude"],
        relative_stress_limit=None if limit is None else abs(limit["relative_stress"]),
        exceeded_within_tested=not ok,
    )
    if lateral == "stress":
        out["relative_deviator_limit"] = None if limit is None else abs(limit["relative_deviator"])
        inside = [r for r in rows if limit is not None and r["amplitude"] <= limit["amplitude"]]
        out["max_lateral_stress_error"] = max(
            (r["lateral_stress_error"] for r in inside or rows), default=None
        )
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
    _add_lateral_options(ap)
    from openmm_gran.cli.arguments import use

    use(ap)
    args = ap.parse_args(argv)
    try:
        amps, kw = _checked_options(args)
        state = load_state(args.state)
        out = quasi_elastic_range(
            state,
            amplitudes=amps,
            axis=args.axis,
            tol=args.tol,
            relax_steps=args.relax_steps,
            **kw,
        )
        out["file"] = args.state
    except (ProbeInputError, SolveError) as exc:
        print(f"probes.quasi_elastic: error: {exc}", file=sys.stderr)
        return 2
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(out, fh)
    if args.json:
        print(json.dumps(out))
    else:
        for d in ("loading", "unloading"):
            print(f"{d}: quasi-elastic up to strain {out[d]['strain_limit']}")
    return 0


def _add_lateral_options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument(
        "--lateral",
        default="fixed",
        help="lateral axes during the strain steps: fixed (cell held) or stress "
        "(servo-controlled to their initial stresses, constant sigma3)",
    )
    ap.add_argument(
        "--servo-relaxation",
        type=float,
        default=None,
        help="with --lateral stress: time constant of the lateral stress servo in P-wave "
        f"crossing times (default {SERVO_RELAXATION}, as protocols.triaxial)",
    )
    ap.add_argument(
        "--inertial-number",
        type=float,
        default=None,
        help="bound on the inertial number of the strain-rate ramp (-; default 1e-4)",
    )
    ap.add_argument("--out", default=None, help="also write the JSON object to this file")


def _checked_options(args: argparse.Namespace) -> tuple[list[float], dict]:
    """The amplitudes and the keywords of quasi_elastic_range, checked before any run."""
    from ._load import ProbeInputError

    _check_lateral(args.lateral)
    try:
        amps = [float(x) for x in args.amplitudes.split(",")]
    except ValueError as exc:
        raise ProbeInputError(f"--amplitudes: {exc}") from exc
    if not amps or min(amps) <= 0:
        raise ProbeInputError(f"--amplitudes must be positive, got {args.amplitudes}")
    kw: dict = {}
    if args.lateral != "fixed":
        kw["lateral"] = args.lateral
    for key in ("servo_relaxation", "inertial_number"):
        value = getattr(args, key)
        if value is None:
            continue
        if not np.isfinite(value) or value <= 0:
            raise ProbeInputError(f"--{key.replace('_', '-')} must be positive, got {value}")
        kw[key] = value
    return amps, kw


if __name__ == "__main__":
    sys.exit(main())
