"""Strain probes through the dynamics ([LaRagione2024] Sect. 3, Fig. 6).

From a state equilibrated at fixed cell (:func:`probes.stress_probes.equilibrated_state`,
tight criteria), a strain increment of size rho in the direction alpha of the Rendulic strain
plane is imposed on the cell (strains positive in compression, the convention of
:mod:`probes.fluctuation`)::

    dE_axial = rho sin(alpha),   dE_lateral (each) = rho cos(alpha) / sqrt(2)

at the strain rate of the inertial number ``inertial_number`` (Eq. 4 of [Roux-review]); the
cell is then held fixed and the packing re-equilibrates under the imposed strain through the
engine's dynamics (contacts open, close and slide as they will) until the force and kinetic
criteria hold (``force_tol``, ``kinetic_tol`` as in Simulation.equilibrium; no stress
criterion: the cell is strain controlled). The response is the stress increment dsigma
(6 components, Pa; the orthorhombic cell picks up shear stresses freely) and the second-order
work W2 = dsigma : dE (dE the measured cell strain increment, shear 0), normalised as the
paper's Fig. 6, W2 / (|dsigma| rho) with |.| the Frobenius norm of the tensor and rho = |dE|
measured. alpha in 110-160 degrees are the paper's forward (elastoplastic) probes:
axial compression with lateral extension (alpha = 125.26 degrees is isochoric).

Why strain probes converge where the stress probes of ``stress_probes --dynamic`` did not
(docs/PROBES.md, "Dynamic probes at the stops"): a creep-stop state of a frictional packing
under a deviator keeps creeping (intermittent slip events, force ratios back to 1e-4 and
kinetic ratios to 1e-8 every few thousand steps) while its stress is servo-controlled; the
stress probes asked for the normal stresses within 2e-3 |dsigma| of their targets, i.e.
2e-7 p for |dsigma| = 1e-4 p, while each slip event moves the stress by up to 1e-5 p
under the servo: the test passes only in the quiet windows between events, and the strain
measured then includes the creep (of the order of the probe's own strain). At fixed cell
there is no servo and no stress target: the criteria are those of a static equilibrium, and
the creep of the reference state is measured by a null probe (rho = 0, the same steps;
``null_probe``: its stress drift relative to the probes' |dsigma|, ``drift_ratio``), which
the response is not corrected for.

Command line: ``python -m probes.strain_probes STATE.h5 --json [--alphas 110:160:5]
[--rho 1e-6] [--inertial-number 1e-4] [--max-steps 100000] [--workers N]
[--scheduler ADDRESS]``; keys in docs/OUTPUTS.md. ``--workers`` spreads the directions
over Dask worker processes (:func:`openmm_gran.parallel.map_tasks`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Iterable
    from typing import Any

    from openmm_gran.state.state import State

#: the paper's forward probes (degrees)
FORWARD = tuple(float(a) for a in np.arange(110.0, 160.0 + 1e-9, 5.0))


def strain_direction(alpha_deg: float, rho: float = 1.0, axis: int = 2) -> np.ndarray:
    """The normal strain increment (3,) (-, compression positive) of direction
    ``alpha_deg`` (degrees) and magnitude ``rho`` (-): rho sin(alpha) along ``axis``,
    rho cos(alpha)/sqrt(2) along each of the two others."""
    a = math.radians(float(alpha_deg))
    e = np.full(3, rho * math.cos(a) / math.sqrt(2.0))
    e[axis] = rho * math.sin(a)
    return e


def _voigt(t) -> np.ndarray:
    t = np.asarray(t, float)
    return np.array([t[0, 0], t[1, 1], t[2, 2], t[1, 2], t[0, 2], t[0, 1]])


def _norm_voigt(v) -> float:
    """Frobenius norm of a symmetric tensor given as 6 Voigt components."""
    v = np.asarray(v, float)
    return float(math.sqrt(np.sum(v[:3] ** 2) + 2 * np.sum(v[3:] ** 2)))


def second_order_work(dsigma: np.ndarray, dstrain: np.ndarray) -> tuple[float, float]:
    """(W2 = dsigma : dE (J/m³ = Pa), W2 / (|dsigma| |dE|) (-)) for Voigt stress increments
    (Pa) and normal strains (3,) or Voigt strains with engineering shear (6,) (-), both
    compression positive."""
    ds = np.asarray(dsigma, float)
    de = np.zeros(6)
    de[: len(dstrain)] = np.asarray(dstrain, float)
    w = float(ds[:3] @ de[:3] + ds[3:] @ de[3:])
    n = _norm_voigt(ds) * math.sqrt(np.sum(de[:3] ** 2) + 0.5 * np.sum(de[3:] ** 2))
    return w, (w / n if n > 0 else math.nan)


def strain_response(
    state: State,
    alpha_deg: float,
    rho: float = 1e-6,
    platform: str = "Numba",
    inertial_number: float = 1e-4,
    max_steps: int = 100_000,
    force_tol: float = 1e-4,
    kinetic_tol: float = 1e-10,
    check_every: int = 500,
    axis: int = 2,
    frozen: bool = False,
) -> dict:
    """One strain probe (module doc) of the equilibrated ``state``; ``rho = 0`` is the
    null probe (the same ramp time, then the same re-equilibration). ``frozen``: freeze
    the contact list first (no contact forms). Returns the imposed and measured strain,
    dsigma (Voigt, Pa), W2, its normalised form, the steps and the final report."""
    from openmm_gran.engine.cell import Loading
    from openmm_gran.engine.simulation import Simulation

    t0 = time.perf_counter()
    sim = Simulation(state.copy(), platform=platform)
    if frozen:
        sim.freeze_contacts()
    s0, e0 = _voigt(sim.stress()), sim.strain.copy()
    p = float(np.mean(s0[:3]))
    a, m = 2.0 * float(state.radius.mean()), float(state.mass.mean())
    rate = float(inertial_number) * math.sqrt(a * p / m)
    n = max(1, int(math.ceil(max(rho, 1e-6) / (rate * sim.dt))))
    target = strain_direction(alpha_deg, rho, axis)
    # ε(t) = 1 - exp(-ė t) per axis: the rate that reaches the target in n steps
    rates = -np.log1p(-target) / (n * sim.dt)
    sim.set_loading(Loading.mixed([("strain_rate", float(r)) for r in rates]))
    sim.run(n)
    sim.set_loading(Loading.fixed())
    rep = sim.equilibrate(
        max_steps, force_tol=force_tol, kinetic_tol=kinetic_tol, check_every=check_every
    )
    de = sim.strain - e0
    ds = _voigt(sim.stress()) - s0
    w, wn = second_order_work(ds, de)
    return dict(
        alpha_deg=float(alpha_deg),
        rho=float(rho),
        target_strain=target.tolist(),
        strain=de.tolist(),
        stress_increment=ds.tolist(),
        second_order_work=w,
        normalized_second_order_work=wn,
        converged=bool(rep.ok),
        ramp_steps=n,
        steps=int(sim.step_count - state.step),
        max_force_ratio=rep.max_force_ratio,
        kinetic_ratio=rep.kinetic_ratio,
        seconds=time.perf_counter() - t0,
    )


def _worker(args):
    from openmm_gran.parallel import limit_threads

    limit_threads(1)  # one engine thread per Dask worker (openmm_gran.parallel)
    state, alphas, kw = args
    return [strain_response(state, a, **kw) for a in alphas]


def _run_all(state, tasks, kw, workers: int, scheduler) -> list:
    """The probes (alpha, rho) of ``tasks``, on Dask workers when asked, in order."""
    if workers > 1 or scheduler:
        from openmm_gran.parallel import map_tasks

        parts = map_tasks(
            _worker_pairs,
            [(state, tasks[w::workers], kw) for w in range(workers) if tasks[w::workers]],
            workers=None if scheduler else workers,
            scheduler=scheduler,
        )
        done = {}
        for w, part in enumerate(parts):
            for k, r in zip(range(w, len(tasks), workers), part):
                done[k] = r
        return [done[k] for k in range(len(tasks))]
    return _worker_pairs((state, tasks, kw))


def _worker_pairs(args):
    from openmm_gran.parallel import limit_threads

    limit_threads(1)
    state, tasks, kw = args
    return [strain_response(state, a, rho=r, **kw) for a, r in tasks]


def stiffness_fit(probes: list[dict]) -> dict:
    """The 2x2 tangent map M of the Rendulic plane, (dσ_axial, mean dσ_lateral) =
    M (dE_axial, mean dE_lateral), fitted by least squares over ``probes``; in the terms of
    [LaRagione2024] Eq. 37, M[0,1]/2 = A_3311 = η2 + η4 and M[1,0] = A_1133 = η2 + η5, so
    that asymmetry = (M[0,1]/2 - M[1,0]) is η4 - η5 (Pa), reported also relative to
    η2 + η3 = (A_1111 + A_1122)/2 = M[1,1]/2 (``asymmetry_ratio``)."""
    E = np.array([[r["strain"][2], (r["strain"][0] + r["strain"][1]) / 2] for r in probes])
    S = np.array(
        [
            [r["stress_increment"][2], (r["stress_increment"][0] + r["stress_increment"][1]) / 2]
            for r in probes
        ]
    )
    if len(E) < 2 or np.linalg.matrix_rank(E) < 2:
        return dict(tangent=None, asymmetry=None, asymmetry_ratio=None)
    M = np.linalg.lstsq(E, S, rcond=None)[0].T
    asym = float(M[0, 1] / 2 - M[1, 0])
    resid = float(np.linalg.norm(E @ M.T - S) / max(np.linalg.norm(S), 1e-300))
    return dict(
        tangent=M.tolist(), asymmetry=asym, asymmetry_ratio=asym / (M[1, 1] / 2), fit_residual=resid
    )


def strain_campaign(
    state: State,
    alphas: Iterable[float] = FORWARD,
    rho: float = 1e-6,
    workers: int = 1,
    scheduler: str | None = None,
    equilibrate: bool = True,
    null_probe: bool = True,
    **kw: Any,
) -> dict:
    """The strain probes of ``alphas`` (degrees) of one state (module doc), with the
    null probe; the state is first equilibrated at fixed cell (``equilibrate``, with the
    probes' criteria). Returns the probes, the smallest normalised W2 and its direction,
    the null probe's drift, :func:`stiffness_fit` and the timing."""
    from .stress_probes import equilibrated_state

    t0 = time.perf_counter()
    eq = None
    if equilibrate:
        ek = {k: kw[k] for k in ("platform", "force_tol", "kinetic_tol") if k in kw}
        state, eq = equilibrated_state(state, max_steps=kw.get("max_steps", 100_000), **ek)
    tasks = [(float(a), float(rho)) for a in alphas] + ([(0.0, 0.0)] if null_probe else [])
    rows = _run_all(state, tasks, kw, max(1, int(workers)), scheduler)
    probes, null = (rows[:-1], rows[-1]) if null_probe else (rows, None)
    w = [r["normalized_second_order_work"] for r in probes]
    k = int(np.nanargmin(w))
    out = dict(
        mode="strain",
        rho=float(rho),
        n_directions=len(probes),
        probes=probes,
        min_normalized_w2=float(w[k]),
        min_direction_deg=probes[k]["alpha_deg"],
        all_converged=all(r["converged"] for r in rows),
        pressure=float(np.trace(_stress_of(state)) / 3),
        initial_equilibrium=eq,
        workers=int(workers),
        **stiffness_fit(probes),
    )
    if null is not None:
        ref = float(np.median([_norm_voigt(r["stress_increment"]) for r in probes]))
        out["null_probe"] = null
        out["drift_ratio"] = _norm_voigt(null["stress_increment"]) / max(ref, 1e-300)
    out["seconds"] = time.perf_counter() - t0
    return out


def _stress_of(state) -> np.ndarray:
    from openmm_gran.analysis.measures import contact_network, network_stress

    return network_stress(contact_network(state))


def _alphas(text: str) -> list:
    """``a,b,c`` or ``start:stop:step`` (degrees)."""
    if ":" in text:
        a, b, s = (float(x) for x in text.split(":"))
        if not s > 0 or b < a:
            raise ValueError(f"--alphas {text!r}: need start <= stop and step > 0")
        return [float(x) for x in np.arange(a, b + 1e-9 * s, s)]
    return [float(x) for x in text.split(",")]


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m probes.strain_probes",
        description="Strain probes through the dynamics "
        "([LaRagione2024] Fig. 6): W2 of imposed "
        "strain increments in the Rendulic plane",
    )
    ap.add_argument("state", help="state file (openmm-gran/state HDF5), equilibrated")
    ap.add_argument(
        "--json", action="store_true", help="print one JSON object (keys: docs/OUTPUTS.md)"
    )
    ap.add_argument(
        "--alphas",
        default="110:160:5",
        help="directions alpha (deg) of the Rendulic strain plane, a,b,c or "
        "start:stop:step (default 110:160:5, the paper's)",
    )
    ap.add_argument(
        "--rho",
        type=float,
        default=1e-6,
        help="size of the strain increment (-), default 1e-6 (the paper's)",
    )
    ap.add_argument(
        "--inertial-number", type=float, default=1e-4, help="inertial number of the strain ramp (-)"
    )
    ap.add_argument(
        "--max-steps", type=int, default=100_000, help="most steps to re-equilibrate one probe"
    )
    ap.add_argument(
        "--force-tol",
        type=float,
        default=1e-4,
        help="equilibrium: largest net force / mean normal force (-)",
    )
    ap.add_argument(
        "--kinetic-tol", type=float, default=1e-10, help="equilibrium: kinetic / elastic energy (-)"
    )
    ap.add_argument("--platform", default="Numba", help="engine platform")
    ap.add_argument(
        "--workers",
        type=int,
        default=1,
        help="Dask worker processes over which the probes are spread",
    )
    ap.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="address or scheduler file of an existing Dask cluster",
    )
    return ap


def _main(args) -> dict:
    from ._load import ProbeInputError, load_state

    try:
        alphas = _alphas(args.alphas)
    except ValueError as exc:
        raise ProbeInputError(f"--alphas: {exc}") from None
    for name, v in (
        ("--rho", args.rho),
        ("--inertial-number", args.inertial_number),
        ("--force-tol", args.force_tol),
        ("--kinetic-tol", args.kinetic_tol),
    ):
        if not (np.isfinite(v) and v > 0):
            raise ProbeInputError(f"{name} must be > 0, got {v}")
    if not alphas:
        raise ProbeInputError("--alphas: no direction")
    if args.workers < 1 or args.max_steps < 1:
        raise ProbeInputError("--workers and --max-steps must be >= 1")
    state = load_state(args.state)
    if int(getattr(state, "dimension", 3)) != 3:
        raise ProbeInputError(f"{args.state}: strain probes are for 3D states (spheres)")
    out = strain_campaign(
        state,
        alphas,
        args.rho,
        args.workers,
        args.scheduler,
        platform=args.platform,
        inertial_number=args.inertial_number,
        max_steps=args.max_steps,
        force_tol=args.force_tol,
        kinetic_tol=args.kinetic_tol,
    )
    out["file"] = args.state
    return out


def main(argv: list[str] | None = None) -> int:
    from openmm_gran.cli.arguments import use
    from openmm_gran.parallel import ParallelError

    from ._load import ProbeInputError
    from .solvers import SolveError

    ap = build_parser()
    use(ap)
    args = ap.parse_args(argv)
    try:
        out = _main(args)
    except (ProbeInputError, SolveError, ParallelError, OSError) as exc:
        print(f"probes.strain_probes: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"{out['n_directions']} strain probes (rho = {out['rho']:g}): min normalised "
            f"W2 = {out['min_normalized_w2']:.4g} at alpha = {out['min_direction_deg']:g} "
            f"deg; all converged: {out['all_converged']}; null-probe drift "
            f"{out.get('drift_ratio', float('nan')):.3g} of |dsigma|"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
