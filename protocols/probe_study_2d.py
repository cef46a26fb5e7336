"""The incremental stress-probe study of [Roux-review] Sect. 6 on disks, in one command.

    python -m protocols.probe_study_2d STATE.h5 --out DIR [--zeta 1.2,1.8]
        [--directions 16] [--amplitudes 0.002,0.004,0.008] [--inertial-number 1e-4]
        [--workers N | --scheduler ADDRESS] [--platform NAME] [--max-steps S] [--overwrite]

STATE.h5 is an equilibrated isotropic 2D state (protocols.assemble --dimension 2) under
the pressure P (N/m). The study:

1. **Biaxial test** (protocols.triaxial's loading in 2D): σ1 = P held by the servo, axis 2
   (y) compressed at the rate of the inertial number, until σ2 reaches ζ P for each
   *investigation point* ζ of ``--zeta``; there the strain rate is stopped and the sample
   equilibrated under σ1 = P, σ2 = ζ P with the full criteria (creep), then to the
   probes' criteria (stress within 1e-6, force ratio 1e-4, kinetic ratio 1e-10).
   The table (TABLE_COLUMNS of protocols.triaxial: q/P = (σ2 - σ1)/σ1,
   ε_v = 1 - (1 - ε1)(1 - ε2)) is DIR/biaxial.csv, the investigation states
   DIR/point-<ζ>.h5.
2. **Stress probes** at each point, as in [Roux-review] Fig. 27: ``--directions`` directions
   α_k = 2πk/K in the (σ1, σ2) plane, δσ = a σ1 (cos α, sin α) for each amplitude a of
   ``--amplitudes`` (relative to σ1), each applied to the investigation state by the
   stress servo on both axes and followed by a careful equilibration (normal stresses within
   2e-3 |δσ| of their targets, force ratio 1e-4, kinetic ratio 1e-10). The response is the
   strain increment δε = (δε1, δε2) (compression positive). The runs are independent and
   spread over Dask workers (openmm_gran.parallel, one engine thread each).
3. **Decomposition** ([Roux-review] Eqs. 37-38): the elastic part δε^E = M^E δσ with M^E
   the compliance of the contact network of the investigation state under the same control
   (normal stresses, no shear strain: the inverse of the normal 2x2 block of the 3x3 moduli
   of probes.moduli), the plastic part δε^P = δε - δε^E, the *flow direction* (mean unit
   δε^P of the probes that load, ξ.δσ > b), and ξ, E^P and the elastic-bubble threshold
   b >= 0 of Eq. 38, ||δε^P|| = (ξ.δσ - b)_+ / E^P (|ξ| = 1), fitted by least squares on
   every probe with the positive part (:func:`hinge_fit`: no prior choice of which probes
   are plastic; unloading probes keep small elastic misfits, ~10 % of δε^E on 1000 disks,
   which a fit on "plastic" probes only would take for plastic strain). The reference result: ξ
   orthogonal to (σ1, σ2), pointing to growing σ2/σ1, i.e. ξ_th = (-σ2, σ1)/|σ|; the angle between
   the fitted ξ and ξ_th is reported.
4. **Type I / type II** responses: type II strains are set by rearrangements of the
   contact network ([Roux-review] Fig. 28 right, Fig. 29b). A probe is classified type II
   when the backbone lost more than ``--rearrangement`` (default 5 %) of the contacts it had
   at the investigation point (contacts opened, counted on the (i, j, image) lists); the
   fraction, the plastic-to-elastic ratio ||δε^P||/||δε^E|| and κ ||δε||/(|δσ|/σ1) (which
   stays of order one for contact-deformation strains and grows with κ for rearrangements)
   are in the table, so other criteria can be applied.

Outputs in DIR: biaxial.csv, points.csv (one row per investigation point: ζ, P, κ, σ1,
σ2, q/P, ε_a, z*, M^E, flow direction and ξ angles, ξ_th angle, the angle between ξ and
ξ_th, E^P, b, number of plastic and type II probes), probes.csv (one row per probe),
study.json (all of it), point-<ζ>.h5, and the figures fig26_biaxial.png (q/P and ε_v
against ε_a, points marked), fig27_increments.png (the stress increments and the elastic
strain ellipse M^E δσ), fig28_decomposition.png (δε and δε^P per point, flow direction),
fig29_plastic.png (||δε^P|| against [ξ.δσ]_+). An existing DIR is refused unless
``--overwrite``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import common
from .common import ProtocolError, Tolerances

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Callable, Iterable, Sequence

    from openmm_gran.state.state import State

POINT_COLUMNS = [
    "zeta",
    "pressure",
    "kappa",
    "sigma_1",
    "sigma_2",
    "q_over_p",
    "eps_axial",
    "z_star",
    "ME_11",
    "ME_12",
    "ME_21",
    "ME_22",
    "flow_deg",
    "xi_deg",
    "xi_theory_deg",
    "xi_angle_to_theory_deg",
    "plastic_modulus",
    "bubble",
    "plastic_probes",
    "type2_probes",
    "probes",
]
PROBE_COLUMNS = [
    "zeta",
    "alpha_deg",
    "amplitude",
    "dsigma_1",
    "dsigma_2",
    "deps_1",
    "deps_2",
    "deps_el_1",
    "deps_el_2",
    "deps_pl_1",
    "deps_pl_2",
    "norm_deps_pl",
    "xi_dot_dsigma",
    "plastic_to_elastic",
    "kappa_strain",
    "opened_fraction",
    "type",
    "converged",
    "steps",
]


#: equilibrium of the investigation points before they are probed (relative stress error,
#: force ratio, kinetic ratio: Simulation.equilibrium)
PROBE_EQUILIBRIUM = dict(stress_tol=1e-6, force_tol=1e-4, kinetic_tol=1e-10)


# ------------------------------------------------------------------ investigation points
def investigation_points(
    state: State,
    zetas: Iterable[float],
    *,
    inertial_number: float = 1e-4,
    platform: str = "auto",
    tol: Tolerances | None = None,
    max_steps: int = 50_000_000,
    row_strain: float = 2e-4,
    progress: bool = False,
    log: Callable[[str], None] | None = None,
) -> tuple[list, list[tuple[float, State]]]:
    """Biaxial test of the 2D ``state`` at σ1 = its pressure, stopped and equilibrated at
    constant stresses where σ2/σ1 first reaches each ζ of ``zetas`` (increasing, > 1, -);
    stresses in N/m, compression positive; one table row per ``row_strain`` (-) of axial
    strain, the axis compressed at the rate of the ``inertial_number`` (-).
    Returns (table rows of protocols.triaxial.TABLE_COLUMNS, [(ζ, state), ...])."""
    from openmm_gran.engine.cell import Loading

    from .triaxial import _row, strain_rate_for

    zetas = _check_points(state, zetas)
    tol = tol or Tolerances()
    log = log or (lambda s: None)
    sim = common.make_sim(state, platform, Loading.fixed(2))
    p = float(sim.pressure())
    if not p > 0:
        raise ProtocolError("the initial state carries no stress (P <= 0)")
    sim.set_loading(Loading.isotropic(p, 1e-3, dimension=2))
    rep, _ = common.equilibrate(sim, tol, max_steps, progress=progress, desc="isotropic")
    if not rep.ok:
        raise ProtocolError("the initial state does not equilibrate at its pressure")
    rate = strain_rate_for(state, p, inertial_number)
    L0 = sim.lengths.copy()
    rows = [_row(sim, L0, 0)]
    points = []
    walk = dict(base=max(1, int(round(row_strain / (rate * sim.dt)))), steps=0, zeta_prev=1.0)
    walk["block"] = min(walk["base"], 50)  # the first response is stiff: q/P ~ kappa eps
    sim.set_loading(_biaxial_loading(p, rate, inertial_number))
    for z in zetas:
        _load_to(sim, z, p, L0, rows, walk, max_steps, progress)
        st = _equilibrate_point(sim, z, p, tol, max_steps, progress, log)
        rows.append(_row(sim, L0, 0, stop=1))
        points.append((z, st))
        sim.set_loading(_biaxial_loading(p, rate, inertial_number))
    return rows, points


def _check_points(state, zetas) -> list:
    if int(state.dimension) != 2:
        raise ProtocolError(
            "the stress-probe study of [Roux-review] Sect. 6 is on disks: "
            "give a 2D state (protocols.assemble --dimension 2)"
        )
    zetas = [float(z) for z in zetas]
    if not zetas or any(z <= 1 for z in zetas) or zetas != sorted(zetas):
        raise ProtocolError(f"--zeta: increasing stress ratios sigma2/sigma1 > 1, got {zetas}")
    return zetas


def _biaxial_loading(p, rate, inertial_number):
    import dataclasses

    from openmm_gran.engine.cell import Loading

    from .triaxial import SERVO_RELAXATION

    return dataclasses.replace(
        Loading.biaxial(p, rate, axis=1, max_inertial_number=10 * inertial_number),
        relaxation=SERVO_RELAXATION,
    )


def _load_to(sim, z, p, L0, rows, walk, max_steps, progress):
    """Compress axis 2 (the biaxial loading set on ``sim``) until σ2 >= z P, appending
    table rows; ``walk`` carries the block length and step count from point to point."""
    from .triaxial import _row

    while True:
        sim.run(walk["block"])
        walk["steps"] += walk["block"]
        rows.append(_row(sim, L0, 0))
        s = np.diag(sim.stress())
        zeta = s[1] / p  # the axial stress against its target z P
        if zeta >= z:
            return
        # next block: at most half the steps a linear extrapolation needs to reach z
        # (so the point is approached within a small fraction of the last increment)
        rise = (zeta - walk["zeta_prev"]) / walk["block"]
        walk["zeta_prev"] = zeta
        need = (z - zeta) / rise if rise > 0 else math.inf
        walk["block"] = int(max(20, min(walk["base"], 0.5 * need)))
        if walk["steps"] > max_steps:
            raise ProtocolError(
                f"σ2/σ1 = {s[1] / s[0]:.3f} after {walk['steps']} steps: "
                f"ζ = {z} not reached (peak below it?)"
            )
        if progress:
            print(
                f"\rbiaxial: ε_a = {rows[-1][0]:.5f}, ζ = {s[1] / s[0]:.4f}",
                end="",
                file=sys.stderr,
            )


def _equilibrate_point(sim, z, p, tol, max_steps, progress, log):
    """The investigation point σ1 = P, σ2 = z P: equilibrated with the full criteria
    (creep), then to the probes' criteria; returns its state."""
    from openmm_gran.engine.cell import Loading

    sim.set_loading(Loading.mixed([("stress", p), ("stress", z * p)], 1e-3))
    rep, n = common.equilibrate(sim, tol, max_steps, progress=progress, desc=f"point ζ={z:g}")
    log(
        f"investigation point ζ = {z:g}: σ2/σ1 = {sim.stress()[1, 1] / sim.stress()[0, 0]:.4f}, "
        f"{'equilibrium' if rep.ok else 'NOT equilibrated'} after {n} steps"
    )
    if not rep.ok:
        raise ProtocolError(
            f"investigation point ζ = {z}: no equilibrium within "
            f"{max_steps} steps (the sample fails there?)"
        )
    # then to the criteria of the probes, so that a probe measures its own response and
    # not the end of the creep (what is left of it is well below their increments)
    rep = sim.equilibrate(max_steps, **PROBE_EQUILIBRIUM)
    if not rep.ok:
        raise ProtocolError(
            f"investigation point ζ = {z}: the probes' equilibrium "
            f"criteria {PROBE_EQUILIBRIUM} not met within {max_steps} "
            f"steps"
        )
    st = common.sim_state(sim)
    st.extras["equilibrated"] = 1
    return st


# ------------------------------------------------------------------ probes
def probe_response(
    state: State,
    dsigma: np.ndarray,
    platform: str = "Numba",
    max_steps: int = 200_000,
    stress_tol: float = 2e-3,
    force_tol: float = 1e-4,
    kinetic_tol: float = 1e-10,
    check_every: int = 500,
) -> dict:
    """Strain response (2,) of the 2D ``state`` to the principal stress increment
    ``dsigma`` (2,) N/m, compression positive: both normal stresses servo-controlled to
    σ0 + δσ (shear strain stays 0) and re-equilibrated (normal stresses within
    ``stress_tol`` |δσ|, force and kinetic criteria). Also the fraction of the backbone
    contacts of ``state`` that opened."""
    from openmm_gran.analysis.measures import backbone
    from openmm_gran.analysis.network import pair_keys
    from openmm_gran.engine.cell import Loading
    from openmm_gran.engine.simulation import Simulation

    t0 = time.perf_counter()
    sim = Simulation(state.copy(), platform=platform)
    c0 = sim.contacts()
    _, bb = backbone(c0.pairs, state.n, sim.law.frictionless, dimension=2)
    k0 = pair_keys(c0.pairs[bb, 0], c0.pairs[bb, 1], c0.image[bb], state.n)
    s0 = np.diag(sim.stress()).copy()
    e0 = sim.strain.copy()
    ds = np.asarray(dsigma, float).reshape(2)
    target = s0 + ds
    if np.any(target <= 0):
        raise ProtocolError(f"stress increment {ds.tolist()} leaves a non-positive stress")
    sim.set_loading(Loading.mixed([("stress", v) for v in target], 1e-3))
    rel = stress_tol * float(np.linalg.norm(ds)) / float(np.max(target))
    rep = sim.equilibrate(
        max_steps,
        stress_tol=max(rel, 1e-12),
        force_tol=force_tol,
        kinetic_tol=kinetic_tol,
        check_every=check_every,
    )
    c1 = sim.contacts()
    k1 = pair_keys(c1.pairs[:, 0], c1.pairs[:, 1], c1.image, state.n)
    opened = float(np.mean(~np.isin(k0, k1))) if len(k0) else 0.0
    return dict(
        strain=(sim.strain - e0).tolist(),
        stress_increment=(np.diag(sim.stress()) - s0).tolist(),
        converged=bool(rep.ok),
        steps=int(rep.step - state.step),
        opened_fraction=opened,
        seconds=time.perf_counter() - t0,
    )


def _probe_worker(args):
    from openmm_gran.parallel import limit_threads

    limit_threads(1)
    state, jobs, kw = args
    return [(key, probe_response(state, ds, **kw)) for key, ds in jobs]


def mixed_compliance(state: State) -> np.ndarray:
    """M^E (2x2, m/N) of the contact network of ``state`` under principal-stress control with
    zero shear strain: the inverse of the normal block of its 3x3 moduli (probes.moduli)."""
    from probes.moduli import compute_moduli, elastic_compliance
    from probes.network import contact_network

    C = np.asarray(compute_moduli(contact_network(state))["C"], float)
    return elastic_compliance(C[:2, :2])  # a floppy normal block is an error naming it


def hinge_fit(
    dsigma: np.ndarray, deps_pl: np.ndarray, angles: int = 3600, thresholds: int = 40
) -> dict:
    """ξ (unit), E^P (N/m) and the threshold b >= 0 (N/m) of Eq. 38 with its positive part,
    from the stress increments ``dsigma`` (K, 2) (N/m) and the plastic strains ``deps_pl``
    (K, 2) (-) of K probes (compression positive),
    ||δε^P|| = (ξ.δσ - b)_+ / E^P, fitted on every probe (no prior choice of the "plastic"
    ones): for each direction of ξ on a grid of ``angles`` and each b among ``thresholds``
    quantiles of the positive ξ.δσ, the least-squares 1/E^P (>= 0) of the probes with
    ξ.δσ > b, the others predicted 0; the best (ξ, b) minimises the residual. Also the flow
    direction: the sum of δε^P over the probes that load (ξ.δσ > b), normalised, so that the
    small elastic misfits of unloading probes do not blur it."""
    ds = np.asarray(dsigma, float)
    pl = np.asarray(deps_pl, float)
    y = np.linalg.norm(pl, axis=1)
    if len(y) < 3 or not np.any(y > 0):
        return {}
    best = None
    for th in np.linspace(0, 2 * np.pi, int(angles), endpoint=False):
        xi = np.array([math.cos(th), math.sin(th)])
        x = ds @ xi
        pos = np.sort(x[x > 0])
        if len(pos) < 2:
            continue
        cands = np.unique(
            np.concatenate([[0.0], np.quantile(pos[:-1], np.linspace(0, 1, int(thresholds)))])
        )
        for b in cands:
            on = x > b
            u = x[on] - b
            g = float(u @ y[on] / (u @ u)) if u @ u > 0 else 0.0
            g = max(g, 0.0)
            res = float(np.sum((y[on] - g * u) ** 2) + np.sum(y[~on] ** 2))
            if best is None or res < best[0]:
                best = (res, th, float(b), g)
    if best is None or best[3] <= 0:
        return {}
    res, th, b, g = best
    xi = np.array([math.cos(th), math.sin(th)])
    load = ds @ xi > b
    flow = pl[load].sum(0)
    out = dict(
        xi=xi.tolist(),
        plastic_modulus=1.0 / g,
        bubble=b,
        residual=math.sqrt(res / len(y)),
        loading=int(load.sum()),
    )
    if np.linalg.norm(flow) > 0:
        out["flow"] = (flow / np.linalg.norm(flow)).tolist()
    return out


def _deg(v) -> float:
    return float(np.degrees(np.arctan2(v[1], v[0])) % 360.0)


def _probe_row(zeta, alpha, amp, ds, de, el, pl, ratio, ks, t2, r) -> dict:
    """A probes.csv row of analyse_point (its xi_dot_dsigma filled in later)."""
    return dict(
        zeta=zeta,
        alpha_deg=alpha,
        amplitude=amp,
        dsigma_1=ds[0],
        dsigma_2=ds[1],
        deps_1=de[0],
        deps_2=de[1],
        deps_el_1=el[0],
        deps_el_2=el[1],
        deps_pl_1=pl[0],
        deps_pl_2=pl[1],
        norm_deps_pl=float(np.linalg.norm(pl)),
        xi_dot_dsigma=math.nan,
        plastic_to_elastic=ratio,
        kappa_strain=ks,
        opened_fraction=r["opened_fraction"],
        type=2 if t2 else 1,
        converged=int(r["converged"]),
        steps=r["steps"],
    )


def analyse_point(
    zeta: float,
    state: State,
    probes: Sequence[tuple[tuple[float, float], dict]],
    ME: np.ndarray,
    rearrangement: float = 0.05,
    plastic_tol: float = 0.05,
) -> tuple[dict, list]:
    """The decomposition of one investigation point (module doc, 3-4): a points.csv row
    and the probes.csv rows. ``zeta``: the point's stress ratio σ2/σ1 (-); ``state``: its
    investigation state (``cell/stress`` in N/m, compression positive); ``probes``:
    ((direction α in degrees, amplitude a relative to σ1 (-)), result of the probe) for
    each probe of the point; ``ME``: the mixed compliance M^E (2x2, m/N,
    :func:`mixed_compliance`); ``rearrangement``: the fraction of the backbone's contacts
    lost above which a probe is type II (-); ``plastic_tol``: the ratio
    ||δε^P||/||δε^E|| above which a converged probe counts as plastic (-)."""
    s = np.diag(np.asarray(state.extras["cell/stress"], float))[:2]
    p = float(s.mean())
    kappa = float(state.contact_model.normal_stiffness) / float(s[0])
    rows = []
    ds_all, pl_all, plastic = [], [], []
    for (alpha, amp), r in probes:
        ds = np.array(r["stress_increment"])
        de = np.array(r["strain"])
        el = ME @ ds
        pl = de - el
        ratio = float(np.linalg.norm(pl) / max(np.linalg.norm(el), 1e-300))
        ks = kappa * float(np.linalg.norm(de)) / max(float(np.linalg.norm(ds)) / s[0], 1e-300)
        t2 = r["opened_fraction"] > rearrangement
        rows.append(_probe_row(zeta, alpha, amp, ds, de, el, pl, ratio, ks, t2, r))
        ds_all.append(ds)
        pl_all.append(pl)
        plastic.append(ratio > plastic_tol and r["converged"])
    plastic = np.array(plastic, bool)
    pl_all = np.array(pl_all)
    conv = np.array([r["converged"] for r in rows], bool)
    fit = hinge_fit(np.array(ds_all)[conv], pl_all[conv]) if conv.any() else {}
    xi_th = np.array([-s[1], s[0]]) / np.linalg.norm(s)
    pt = dict(
        zeta=zeta,
        pressure=p,
        kappa=kappa,
        sigma_1=s[0],
        sigma_2=s[1],
        q_over_p=(s[1] - s[0]) / s[0],
        eps_axial=math.nan,
        z_star=math.nan,
        ME_11=ME[0, 0],
        ME_12=ME[0, 1],
        ME_21=ME[1, 0],
        ME_22=ME[1, 1],
        flow_deg=math.nan,
        xi_deg=math.nan,
        xi_theory_deg=_deg(xi_th),
        xi_angle_to_theory_deg=math.nan,
        plastic_modulus=math.nan,
        bubble=math.nan,
        plastic_probes=int(plastic.sum()),
        type2_probes=int(sum(r["type"] == 2 for r in rows)),
        probes=len(rows),
    )
    if fit.get("flow") is not None:
        pt["flow_deg"] = _deg(fit["flow"])
    if fit:
        xi = np.array(fit["xi"])
        pt.update(
            xi_deg=_deg(xi),
            plastic_modulus=fit["plastic_modulus"],
            bubble=fit["bubble"],
            xi_angle_to_theory_deg=float(np.degrees(np.arccos(np.clip(xi @ xi_th, -1.0, 1.0)))),
        )
        for r in rows:
            r["xi_dot_dsigma"] = float(xi @ np.array([r["dsigma_1"], r["dsigma_2"]]))
    return pt, rows


def _probe_jobs(points, directions, amps) -> list:
    """The probes of every point: ((point, direction in degrees, amplitude), stress increment)."""
    jobs = []
    for ip, (_z, st) in enumerate(points):
        s1 = float(np.diag(st.extras["cell/stress"])[0])
        for k in range(int(directions)):
            al = 2 * math.pi * k / int(directions)
            for a in amps:
                jobs.append(
                    (
                        (ip, 360.0 * k / int(directions), a),
                        a * s1 * np.array([math.cos(al), math.sin(al)]),
                    )
                )
    return jobs


def _run_probes(jobs, points, kw, workers, scheduler, progress) -> dict:
    """The responses of the probes, by key: on Dask workers, or one after the other here."""
    n = max(1, int(workers))
    if n > 1 or scheduler:
        from openmm_gran.parallel import map_tasks

        parts = []
        for ip, (_z, st) in enumerate(points):
            mine = [j for j in jobs if j[0][0] == ip]
            chunks = [mine[w::n] for w in range(n)]
            parts += map_tasks(
                _probe_worker,
                [(st, c, kw) for c in chunks if c],
                workers=None if scheduler else n,
                scheduler=scheduler,
            )
        done = dict(kv for part in parts for kv in part)
    else:
        done = {}
        for ip, (_z, st) in enumerate(points):
            mine = [j for j in jobs if j[0][0] == ip]
            for key, ds in mine:
                done[key] = probe_response(st, ds, **kw)
                if progress:
                    print(f"\rprobes: {len(done)}/{len(jobs)}", end="", file=sys.stderr)
    return done


def run_study(
    state: State,
    zetas: Iterable[float] = (1.2, 1.8),
    directions: int = 16,
    amplitudes: Iterable[float] = (2e-3, 4e-3, 8e-3),
    *,
    inertial_number: float = 1e-4,
    platform: str = "auto",
    workers: int = 1,
    scheduler: str | None = None,
    max_steps: int = 200_000,
    rearrangement: float = 0.05,
    tol: Tolerances | None = None,
    progress: bool = False,
    log: Callable[[str], None] | None = None,
) -> dict:
    """The whole study (module doc) of the 2D ``state``: investigation points at the stress
    ratios ``zetas`` (σ2/σ1, -), ``directions`` probe directions and the ``amplitudes`` of
    the stress increments (relative to σ1, -); returns its results (study.json)."""
    log = log or (lambda s: None)
    t0 = time.perf_counter()
    if int(directions) < 4:
        raise ProtocolError(f"--directions must be >= 4, got {directions}")
    amps = [float(a) for a in amplitudes]
    if not amps or any(a <= 0 for a in amps):
        raise ProtocolError(f"--amplitudes must be > 0 (relative to sigma1), got {amps}")
    rows, points = investigation_points(
        state,
        zetas,
        inertial_number=inertial_number,
        platform=platform,
        tol=tol,
        progress=progress,
        log=log,
    )
    probe_platform = "Numba" if platform == "auto" else platform
    jobs = _probe_jobs(points, directions, amps)
    kw = dict(platform=probe_platform, max_steps=int(max_steps))
    log(
        f"{len(jobs)} stress probes ({len(points)} points x {directions} directions x "
        f"{len(amps)} amplitudes)"
    )
    done = _run_probes(jobs, points, kw, workers, scheduler, progress)
    point_rows, probe_rows = [], []
    from .triaxial import TABLE_COLUMNS

    stop_rows = [r for r in rows if r[TABLE_COLUMNS.index("stop")] == 1]
    for ip, (z, st) in enumerate(points):
        ME = mixed_compliance(st)
        mine = [((key[1], key[2]), done[key]) for key in sorted(done) if key[0] == ip]
        pt, pr = analyse_point(z, st, mine, ME, rearrangement)
        pt["eps_axial"] = stop_rows[ip][TABLE_COLUMNS.index("eps_axial")]
        pt["z_star"] = stop_rows[ip][TABLE_COLUMNS.index("z_star")]
        point_rows.append(pt)
        probe_rows += pr
    return dict(
        biaxial=rows,
        points=point_rows,
        probes=probe_rows,
        states=[st for _, st in points],
        directions=int(directions),
        amplitudes=amps,
        inertial_number=float(inertial_number),
        rearrangement=float(rearrangement),
        seconds=time.perf_counter() - t0,
    )


# ------------------------------------------------------------------ outputs
def write_outputs(res: dict, out: Path, overwrite: bool = False) -> None:
    from openmm_gran.files.state_file import save_state
    from protocols.studies.tasks import json_ready

    from .triaxial import TABLE_COLUMNS

    out.mkdir(parents=True, exist_ok=True)
    common.write_csv(out / "biaxial.csv", TABLE_COLUMNS, res["biaxial"], overwrite)
    common.write_csv(
        out / "points.csv",
        POINT_COLUMNS,
        [[r[k] for k in POINT_COLUMNS] for r in res["points"]],
        overwrite,
    )
    common.write_csv(
        out / "probes.csv",
        PROBE_COLUMNS,
        [[r[k] for k in PROBE_COLUMNS] for r in res["probes"]],
        overwrite,
    )
    for pt, st in zip(res["points"], res["states"]):
        save_state(st, out / f"point-{pt['zeta']:g}.h5", overwrite=overwrite)
    js = {k: v for k, v in res.items() if k != "states"}
    (out / "study.json").write_text(json.dumps(json_ready(js), indent=1))
    figures(res, out)


def figures(res: dict, out: Path) -> None:
    """The four figures beside [Roux-review] Figs. 26-29 (module doc)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    _fig26(res, out, plt)
    _fig27(res, out, plt)
    _fig28(res, out, plt)
    _fig29(res, out, plt)


def _fig26(res, out, plt):
    from .triaxial import TABLE_COLUMNS

    t = np.asarray(res["biaxial"], float)
    c = {k: t[:, i] for i, k in enumerate(TABLE_COLUMNS)}
    pts = res["points"]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.6))
    ax[0].plot(c["eps_axial"], c["q_over_sigma3"], "-k", lw=1)
    ax[1].plot(c["eps_axial"], c["eps_vol"], "-k", lw=1)
    for p in pts:
        ax[0].plot(p["eps_axial"], p["q_over_p"], "o", label=f"ζ = {p['zeta']:g}")
    ax[0].set(xlabel="ε_a", ylabel="q/P = (σ2 - σ1)/σ1", title="biaxial test (cf. Fig. 26)")
    ax[1].set(xlabel="ε_a", ylabel="ε_v = 1 - (1-ε1)(1-ε2)")
    ax[0].legend()
    fig.tight_layout()
    fig.savefig(out / "fig26_biaxial.png", dpi=110)
    plt.close(fig)


def _fig27(res, out, plt):
    pts = res["points"]
    pr = res["probes"]
    amps = sorted({r["amplitude"] for r in pr})
    fig, axs = plt.subplots(len(pts), 2, figsize=(8, 3.8 * len(pts)), squeeze=False)
    for ip, p in enumerate(pts):
        ME = np.array([[p["ME_11"], p["ME_12"]], [p["ME_21"], p["ME_22"]]])
        for a in amps:
            rr = [r for r in pr if r["zeta"] == p["zeta"] and r["amplitude"] == a]
            ds = np.array([[r["dsigma_1"], r["dsigma_2"]] for r in rr]) / p["sigma_1"]
            axs[ip, 0].plot(ds[:, 0], ds[:, 1], "o-", ms=3, label=f"a = {a:g}")
            ee = np.array([ME @ (d * p["sigma_1"]) for d in ds])
            de = np.array([[r["deps_1"], r["deps_2"]] for r in rr])
            axs[ip, 1].plot(ee[:, 0], ee[:, 1], "-", lw=1)
            axs[ip, 1].plot(de[:, 0], de[:, 1], "o", ms=3)
        axs[ip, 0].set(xlabel="δσ1/σ1", ylabel="δσ2/σ1", title=f"ζ = {p['zeta']:g}: δσ")
        axs[ip, 1].set(
            xlabel="δε1", ylabel="δε2", title="δε (points), elastic M^E δσ (lines) (cf. Fig. 27)"
        )
        axs[ip, 0].set_aspect("equal")
        axs[ip, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig27_increments.png", dpi=110)
    plt.close(fig)


def _fig28(res, out, plt):
    pts, pr = res["points"], res["probes"]
    amps = sorted({r["amplitude"] for r in pr})
    fig, axs = plt.subplots(1, len(pts), figsize=(4.2 * len(pts), 4), squeeze=False)
    for ip, p in enumerate(pts):
        a0 = amps[-1]
        rr = [r for r in pr if r["zeta"] == p["zeta"] and r["amplitude"] == a0]
        for r in rr:
            axs[0, ip].plot([0, r["deps_pl_1"]], [0, r["deps_pl_2"]], "-r", lw=0.8)
            axs[0, ip].plot([0, r["deps_el_1"]], [0, r["deps_el_2"]], "-b", lw=0.8)
        if math.isfinite(p["flow_deg"]):
            m = max(max(abs(r["deps_pl_1"]), abs(r["deps_pl_2"])) for r in rr) or 1.0
            f = np.radians(p["flow_deg"])
            axs[0, ip].plot(
                [0, m * math.cos(f)], [0, m * math.sin(f)], "--k", lw=1.5, label="flow direction"
            )
            axs[0, ip].legend(fontsize=7)
        axs[0, ip].set(
            xlabel="δε1",
            ylabel="δε2",
            title=f"ζ = {p['zeta']:g}, a = {a0:g}: δε^E (blue), δε^P (red)",
        )
        axs[0, ip].set_aspect("equal", adjustable="datalim")
    fig.suptitle("elastic and plastic parts (cf. Fig. 28)")
    fig.tight_layout()
    fig.savefig(out / "fig28_decomposition.png", dpi=110)
    plt.close(fig)


def _fig29(res, out, plt):
    pts, pr = res["points"], res["probes"]
    fig, ax = plt.subplots(figsize=(5, 4))
    for p in pts:
        rr = [r for r in pr if r["zeta"] == p["zeta"] and math.isfinite(r["xi_dot_dsigma"])]
        if not rr:
            continue
        x = np.array([max(r["xi_dot_dsigma"], 0.0) for r in rr]) / p["sigma_1"]
        y = np.array([r["norm_deps_pl"] for r in rr])
        t2 = np.array([r["type"] == 2 for r in rr])
        ax.plot(x[~t2], y[~t2], "o", ms=4, label=f"ζ = {p['zeta']:g} type I")
        if t2.any():
            ax.plot(x[t2], y[t2], "s", ms=4, mfc="none", label=f"ζ = {p['zeta']:g} type II")
    ax.set(xlabel="[ξ·δσ]+ / σ1", ylabel="||δε^P||", title="cf. Fig. 29")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig29_plastic.png", dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------ CLI
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m protocols.probe_study_2d",
        description="The incremental stress-probe study of "
        "[Roux-review] Sect. 6 on a 2D disk state "
        "(module doc).",
    )
    p.add_argument("state", help="equilibrated isotropic 2D state (HDF5)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument(
        "--zeta",
        default="1.2,1.8",
        help="investigation points: stress ratios sigma2/sigma1 (default 1.2,1.8)",
    )
    p.add_argument("--directions", type=int, default=16, help="directions (default 16)")
    p.add_argument(
        "--amplitudes",
        default="0.002,0.004,0.008",
        help="stress-increment amplitudes relative to sigma1 (default 0.002,0.004,0.008)",
    )
    p.add_argument(
        "--inertial-number",
        type=float,
        default=1e-4,
        help="biaxial test strain rate (default 1e-4)",
    )
    p.add_argument(
        "--rearrangement",
        type=float,
        default=0.05,
        help="type II when more than this fraction of the backbone contacts opened (default 0.05)",
    )
    p.add_argument(
        "--max-steps",
        type=int,
        default=200_000,
        help="most steps to re-equilibrate one probe (default 200000)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="Dask worker processes for the probes (default 1: in-process)",
    )
    p.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler")
    p.add_argument("--platform", default="auto", help="engine platform (default auto)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing DIR")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    return p


def _main(args) -> int:
    from openmm_gran.files.state_file import load_state

    out = Path(args.out)
    if out.exists() and any(out.iterdir()) and not args.overwrite:
        raise ProtocolError(
            f"{out} exists and is not empty (give --overwrite to replace its files)"
        )
    state = load_state(args.state)
    try:
        zetas = [float(z) for z in args.zeta.split(",")]
        amps = [float(a) for a in args.amplitudes.split(",")]
    except ValueError as exc:
        raise ProtocolError(f"--zeta/--amplitudes: comma-separated numbers ({exc})") from None
    res = run_study(
        state,
        zetas,
        args.directions,
        amps,
        inertial_number=args.inertial_number,
        platform=args.platform,
        workers=args.workers,
        scheduler=args.scheduler,
        max_steps=args.max_steps,
        rearrangement=args.rearrangement,
        progress=not args.quiet,
        log=lambda s: print(s, file=sys.stderr),
    )
    write_outputs(res, out, overwrite=True)
    for p in res["points"]:
        print(
            f"ζ = {p['zeta']:g}: flow {p['flow_deg']:.1f}°, ξ {p['xi_deg']:.1f}° "
            f"(theory {p['xi_theory_deg']:.1f}°, off by "
            f"{p['xi_angle_to_theory_deg']:.1f}°), E^P/σ1 = "
            f"{p['plastic_modulus'] / p['sigma_1']:.4g}, {p['plastic_probes']} plastic, "
            f"{p['type2_probes']} type II of {p['probes']}"
        )
    print(f"written: {out} ({res['seconds']:.0f} s)")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return common.run_cli("python -m protocols.probe_study_2d", _main, args)


if __name__ == "__main__":
    sys.exit(main())
