"""Reproduction ``cohesive-compaction``: the plastic compaction of cohesive powders under
growing reduced pressure P* = P a²/F0 ([Roux-lectures-1], the slides "Plastic compaction of
cohesive system", "Cohesive system under high P*", "... under low P* after pressure cycle",
"How can one obtain truly loose packings of beads?"; the simulations behind them: Gilabert,
Roux & Castellanos 2007, arXiv 0705.3295, in 2D with P* = P a/F0). Run by
``python -m protocols.reproduce cohesive-compaction`` (:mod:`protocols.reproduce`).

Cohesion model. The references' F0 is the maximum tensile force of a short-range attraction
"akin to the van der Waals force" (Gilabert et al.); this project has the capillary
(pendular bridge) sub-model only (:mod:`openmm_gran.contact.cohesion`), whose F0 is the
bridge force at contact, F0 = π a γ cos θ for two grains of diameter a, and whose bridges
pull until their rupture distance. P* = P a²/F0 with a the mean diameter (3D).

Steps (cached ``python -m protocols.*`` commands), per seed, with F0 = P0 a²/P*0 in every
chain (``[cohesive]``: P0 ``start_pressure`` Pa, P*0 ``start_reduced_pressure``, P*max
``max_reduced_pressure``, Pmax = P0 P*max/P*0, levels by ``factor``):

* (a), (b): a wet state (recipe L ``--keep-menisci``: the gas compressed to P0 with the
  bridges, equilibrated, menisci kept) for each rolling-resistance length p/a of
  ``rolling_lengths`` (``--rolling-length``), then an isotropic cycle P0 -> Pmax -> P0
  (:mod:`protocols.isotropic`, the bridges and the rolling resistance kept);
* (c): the cohesionless reference, recipe D at P0 (direct compression of the dry gas, μ = 0.3:
  the "no cohesion" preparation; L's final state is itself the product of a wet history, so
  it is not the reference of (d)), compressed to Pmax (loading branch);
* (d): "dried at high pressure then uncompressed": recipe L consolidated and dried at
  ``--consolidation-pressure`` Pmax with ``--reduced-pressure`` P*max (the same F0), the menisci
  removed there and the dry packing uncompressed to P0, then compressed to Pmax again.

Measures of every state (:func:`measure_state`, seconds): P, P*, Φ, 1/Φ, e, z, x0, and the
normal forces (net: elastic + capillary; :func:`openmm_gran.analysis.network.contacts_of_state`)
of the contacts (h > 0) and of the distant bridges (h <= 0, attractive), summarised by
:func:`force_summary`: the tensile fraction (normal force < 0, over contacts and distant
bridges), the mean tensile and compressive forces, and the compensation |ΣF<0| / ΣF>0.

Linear range (:func:`linear_range`): on the loading branch, the widest run of consecutive
levels (at least 3) whose least-squares line of 1/Φ against ln P* leaves every point within
``MAX_RESIDUAL`` in 1/Φ; its slope d(1/Φ)/d ln P* (= de/d ln P*) and its P* range. Verdicts
(thresholds fixed in :data:`TOLERANCE` before the runs): docs/COHESIVE.md.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from protocols.reproductions.steps import SpecError, Step, write_rows
from protocols.reproductions.steps import sample_stats as _stats
from protocols.reproductions.steps import tolerance_args as _tol

if TYPE_CHECKING:  # the annotations only
    from numpy.typing import ArrayLike

    from openmm_gran.state.state import ContactModel, State

NAME = "cohesive-compaction"
#: largest |residual| (in 1/Φ, -) of a point of the linear range
MAX_RESIDUAL = 0.01
#: verdict thresholds, fixed before any run (docs/COHESIVE.md)
TOLERANCE = dict(
    linear_decades=2.0,  # the linear range spans at least this many decades of P*
    tensile_high=0.05,  # "repulsive forces only": tensile fraction below this at P*max
    tensile_rise=0.1,  # after the cycle: tensile fraction above that at P*max by this much
    rr_start=0.02,  # RR influence: |Δ(1/Φ)| at P*0 at least this, or
    rr_slope=0.2,  # |Δslope|/|slope| at least this
    high_density=0.01,  # at P*max: |Φ_cohesive - Φ_cohesionless| within this
)
LABELS = {
    "linear_slope": (
        "p/a = 0: d(1/Φ)/d ln P* over the linear range (loading)",
        "1/Φ (void ratio) linear in ln P*, Δ(1/Φ) ∝ −Δ ln P* ([Roux-lectures-1])",
    ),
    "linear_decades": (
        "p/a = 0: decades of P* of the linear range (residual ≤ 0.01 in 1/Φ)",
        "'correct pressure range where plastic collapse occurs' (no number)",
    ),
    "rr_slope": (
        "p/a = 0.005: d(1/Φ)/d ln P* over its linear range",
        "'note influence of small RR' (no number, no sign)",
    ),
    "rr_start_shift": (
        "1/Φ(p/a = 0.005) − 1/Φ(p/a = 0) at P*0",
        "'note influence of small RR'",
    ),
    "tensile_high": (
        "tensile fraction of the normal forces at P*max (p/a = 0)",
        "'repulsive forces only' (agree if < 0.05)",
    ),
    "tensile_high_contacts": (
        "the same, contacts only (the distant bridges left out; no verdict)",
        "'repulsive forces only'",
    ),
    "tensile_after_cycle": (
        "tensile fraction back at P*0 after the cycle (p/a = 0)",
        "'compensation of tensile and compressive forces', tensile more numerous",
    ),
    "phi_high_vs_cohesionless": (
        "Φ(cohesive, P*max) − Φ(cohesionless D, same P)",
        "'similar ... density as in cohesionless systems' (agree if within ±0.01)",
    ),
    "dried_vs_cohesionless": (
        "Φ(dried at Pmax, uncompressed to P0) − Φ(D at P0)",
        "< 0: 'dried at high pressure then uncompressed' is looser (glass beads)",
    ),
}


def _cohesive(spec: dict) -> dict:
    c = dict(spec.get("cohesive") or {})
    try:
        out = dict(
            p0=float(c.get("start_pressure", 1e3)),
            ps0=float(c.get("start_reduced_pressure", 0.1)),
            psmax=float(c.get("max_reduced_pressure", 1e3)),
            factor=float(c.get("factor", math.sqrt(10.0))),
            rolling=[float(x) for x in c.get("rolling_lengths", [0.0, 0.005])],
        )
    except (TypeError, ValueError) as e:
        raise SpecError(f"[cohesive]: {e}") from None
    if not (out["p0"] > 0 and 0 < out["ps0"] < out["psmax"] and out["factor"] > 1):
        raise SpecError(
            "[cohesive] needs start_pressure > 0, 0 < start_reduced_pressure < "
            "max_reduced_pressure and factor > 1"
        )
    if not out["rolling"] or min(out["rolling"]) < 0:
        raise SpecError("[cohesive] rolling_lengths: a non-empty list of p/a >= 0")
    out["pmax"] = out["p0"] * out["psmax"] / out["ps0"]
    return out


def chains(spec: dict) -> list[tuple[str, str, list[str], bool]]:
    """(label, kind, assembly options, unload) of the chains of one seed: "wet" (one per
    p/a), "cohesionless" (recipe D) and "dried" (recipe L dried at Pmax)."""
    c, d = _cohesive(spec), dict(spec.get("dried") or {})
    p0 = f"{c['p0']:g}"
    out = []
    for pa in c["rolling"]:
        opts = ["--recipe", "L", "--keep-menisci", "--reduced-pressure", f"{c['ps0']:g}"]
        opts += ["--pressure", p0] + (["--rolling-length", f"{pa:g}"] if pa > 0 else [])
        out.append((f"coh-wet-ps{c['ps0']:g}-pa{pa:g}-P{p0}", "wet", opts, True))
    out.append((f"coh-D-P{p0}", "cohesionless", ["--recipe", "D", "--pressure", p0], False))
    dried = ["--recipe", "L", "--pressure", p0, "--consolidation-pressure", f"{c['pmax']:g}"]
    dried += ["--reduced-pressure", f"{c['psmax']:g}"]
    for key in ("drying_steps", "unloading_factor"):
        if key in d:
            dried += [f"--{key.replace('_', '-')}", f"{d[key]:g}"]
    out.append((f"coh-dried-Pc{c['pmax']:g}-ps{c['psmax']:g}-P{p0}", "dried", dried, False))
    return out


def plan(spec: dict) -> list[Step]:
    r = spec["reproduction"]
    c = _cohesive(spec)
    n, steps = r["grains"], []
    common = ["--platform", r.get("platform", "auto"), *_tol(r)]
    for seed in r["seeds"]:
        for label, _kind, opts, unload in chains(spec):
            tag = f"{label}-s{seed}-N{n}"
            state = f"states/{tag}.h5"
            steps.append(
                Step(
                    f"assemble-{tag}",
                    "protocols.assemble",
                    [*opts, "--grains", str(n), "--seed", str(seed), "--inertial-number"]
                    + [f"{r.get('assembly_inertial_number', 1e-3):g}", *common]
                    + ["--out", state, "--table", f"states/{tag}.csv"],
                    [state, f"states/{tag}.csv"],
                )
            )
            levels, table = f"{NAME}/levels/{tag}", f"{NAME}/levels/{tag}.csv"
            args = [state, "--max-pressure", f"{c['pmax']:g}", "--factor", f"{c['factor']:g}"]
            args += [] if unload else ["--no-unload"]
            args += ["--inertial-number", f"{r.get('compression_inertial_number', 1e-3):g}"]
            args += [*common, "--checkpoint-every", "0", "--out", levels, "--table", table]
            steps.append(Step(f"isotropic-{tag}", "protocols.isotropic", args, [table, levels]))
    return steps


# ------------------------------------------------------------------ measures
def capillary_force(contact_model: ContactModel, diameter: float) -> float:
    """F0 = π a γ cos θ (N), the bridge force at contact of two grains of diameter ``diameter``
    (m) under the capillary model of ``contact_model``; NaN without cohesion."""
    if contact_model.cohesion != "capillary":
        return math.nan
    g, th = float(contact_model.surface_tension), float(contact_model.contact_angle)
    return math.pi * float(diameter) * g * math.cos(th)


def reduced_pressure(pressure: float, diameter: float, f0: float) -> float:
    """P* = P a²/F0 (-): ``pressure`` P (Pa), ``diameter`` a (m), ``f0`` F0 (N)."""
    return float(pressure) * float(diameter) ** 2 / float(f0)


def force_summary(contact_forces: ArrayLike, distant_forces: ArrayLike = ()) -> dict:
    """Statistics of the net normal forces (N, repulsion positive) of the contacts and of
    the distant bridges (attractive, < 0): ``tensile_fraction`` the fraction < 0 of all,
    ``tensile_fraction_contacts`` that of the contacts only, ``mean_tensile`` and
    ``mean_compressive`` (N; NaN when none), ``compensation`` = |ΣF<0| / ΣF>0 (-)."""
    fc = np.asarray(contact_forces, float).ravel()
    fd = np.asarray(distant_forces, float).ravel()
    f = np.concatenate([fc, fd])
    neg, pos = f[f < 0], f[f > 0]
    return dict(
        n_contacts=int(len(fc)),
        n_distant=int(len(fd)),
        tensile_fraction=float(len(neg) / len(f)) if len(f) else math.nan,
        tensile_fraction_contacts=float(np.mean(fc < 0)) if len(fc) else math.nan,
        mean_tensile=float(neg.mean()) if len(neg) else math.nan,
        mean_compressive=float(pos.mean()) if len(pos) else math.nan,
        compensation=float(abs(neg.sum()) / pos.sum()) if len(pos) else math.nan,
    )


def distant_bridge_forces(state: State) -> np.ndarray:
    """The capillary forces (N, < 0) of the bridges of ``state`` between pairs that do not
    touch (extras ``contacts/bridge_pairs``, ``contacts/bridge_image``)."""
    from openmm_gran.analysis.network import branch_vectors, overlap_from_branch

    bp = state.extras.get("contacts/bridge_pairs")
    if bp is None or not len(bp) or state.contact_model.cohesion != "capillary":
        return np.zeros(0)
    bp = np.asarray(bp, np.int64).reshape(-1, 2)
    img = np.asarray(state.extras.get("contacts/bridge_image", np.zeros((len(bp), 3))), float)
    i, j = bp[:, 0], bp[:, 1]
    r = branch_vectors(np.asarray(state.position), np.asarray(state.lengths), i, j, img)
    h, _ = overlap_from_branch(r, state.radius[i], state.radius[j])
    law = state.contact_model.law()
    consts = law.pair_constants(i, j, state.radius, state.material, state.materials, state.mass)
    f = law.cohesion_force(h, np.ones(len(h), bool), consts)
    return np.asarray(f, float)[h <= 0]


def measure_state(path: str | Path, p0: float, ps0: float) -> dict:
    """P (Pa), P* (-), Φ, 1/Φ, e, z, x0 and the :func:`force_summary` of one state file.
    F0 is the state's own (:func:`capillary_force`) when it has bridges, else the chain's
    F0 = P0 a²/P*0 (``p0`` Pa, ``ps0`` -, a the state's mean diameter), so that every chain
    shares one P* axis."""
    from openmm_gran.analysis.network import contacts_of_state
    from openmm_gran.files.state_file import load_state
    from protocols.common import state_measures

    st = load_state(str(path))
    m = state_measures(st)
    a = 2.0 * float(np.mean(st.radius))
    f0_state = capillary_force(st.contact_model, a)
    f0 = f0_state if math.isfinite(f0_state) else float(p0) * a * a / float(ps0)
    net = contacts_of_state(st)
    out = dict(
        file=Path(path).name,
        pressure=float(m["pressure"]),
        reduced_pressure=reduced_pressure(m["pressure"], a, f0),
        f0=f0,
        cohesive=bool(math.isfinite(f0_state)),
        phi=float(m["phi"]),
        inv_phi=1.0 / float(m["phi"]),
        e=float(m["e"]),
        z=float(m["z"]),
        x0=float(m["x0"]),
        **force_summary(net.normal_force, distant_bridge_forces(st)),
    )
    out["mean_tensile_over_f0"] = out["mean_tensile"] / f0
    out["mean_compressive_over_f0"] = out["mean_compressive"] / f0
    return out


def linear_range(
    ln_ps: ArrayLike, y: ArrayLike, max_residual: float = MAX_RESIDUAL, min_points: int = 3
) -> dict:
    """The widest run of consecutive points (at least ``min_points``; widest in ln P*, then
    the most points, then the smallest residual) whose least-squares line y = s ln P* + b
    leaves every |residual| <= ``max_residual``: slope s, intercept b, first and last
    indices ``lo``, ``hi``, the P* range, its decades, points and largest |residual|.
    ``ln_ps`` must increase. NaN fields when no run qualifies."""
    x, y = np.asarray(ln_ps, float), np.asarray(y, float)
    best, key_best = None, None
    for lo in range(len(x)):
        for hi in range(lo + min_points - 1, len(x)):
            s, b = np.polyfit(x[lo : hi + 1], y[lo : hi + 1], 1)
            res = float(np.max(np.abs(y[lo : hi + 1] - (s * x[lo : hi + 1] + b))))
            if res > max_residual:
                continue
            key = (round(x[hi] - x[lo], 12), hi - lo, -res)
            if key_best is None or key > key_best:
                best, key_best = (lo, hi, float(s), float(b), res), key
    if best is None:
        nan = math.nan
        return dict(
            slope=nan,
            intercept=nan,
            lo=-1,
            hi=-1,
            ps_range=[nan, nan],
            decades=0.0,
            points=0,
            max_residual=nan,
        )
    lo, hi, s, b, res = best
    return dict(
        slope=s,
        intercept=b,
        lo=lo,
        hi=hi,
        ps_range=[float(np.exp(x[lo])), float(np.exp(x[hi]))],
        decades=float((x[hi] - x[lo]) / math.log(10.0)),
        points=hi - lo + 1,
        max_residual=res,
    )


# ------------------------------------------------------------------ analysis
def _rows(spec: dict, root: Path) -> list[dict]:
    """One row per state: the assembled one (level -1, direction 0) and every level."""
    r, c = spec["reproduction"], _cohesive(spec)
    rows = []
    for seed in r["seeds"]:
        for label, kind, opts, _unload in chains(spec):
            tag = f"{label}-s{seed}-N{r['grains']}"
            pa = 0.0
            if "--rolling-length" in opts:
                pa = float(opts[opts.index("--rolling-length") + 1])
            files = [(root / "states" / f"{tag}.h5", -1, 0)]
            for f in sorted((root / NAME / "levels" / tag).glob("level-*.h5")):
                k, d = int(f.name.split("-")[1]), f.name.split("-")[2]
                files.append((f, k, 1 if d == "up" else -1))
            for f, k, d in files:
                if not f.exists():
                    continue
                row = measure_state(f, c["p0"], c["ps0"])
                row.update(chain=label, kind=kind, p_over_a=pa, seed=seed, level=k, direction=d)
                rows.append(row)
    return rows


def _branch(rows, kind, seed, pa=None, direction=1):
    """The rows of one chain and seed: the loading branch (the assembled state and the
    levels up) or, ``direction`` -1, the unloading one; sorted by level."""
    sel = [
        x
        for x in rows
        if x["kind"] == kind and x["seed"] == seed and (pa is None or x["p_over_a"] == pa)
    ]
    if direction > 0:
        return sorted([x for x in sel if x["direction"] >= 0], key=lambda x: x["level"])
    return sorted([x for x in sel if x["direction"] < 0], key=lambda x: x["level"])


def _fit_branch(up: list[dict]) -> dict | None:
    """:func:`linear_range` of 1/Φ against ln P* on a loading branch (None: < 3 points)."""
    if len(up) < 3:
        return None
    return linear_range([math.log(x["reduced_pressure"]) for x in up], [x["inv_phi"] for x in up])


def _per_seed(spec: dict, rows: list[dict]) -> dict:
    """The values of the quantities of each seed (NaN where a run is missing)."""
    c, nan = _cohesive(spec), math.nan
    pa0 = c["rolling"][0]
    pa1 = next((p for p in c["rolling"] if p != pa0), None)
    out = {}
    for seed in spec["reproduction"]["seeds"]:
        v = {}
        up_a = _branch(rows, "wet", seed, pa0)
        fit = _fit_branch(up_a)
        v["fit_a"] = fit
        v["linear_slope"] = fit["slope"] if fit else nan
        v["linear_decades"] = fit["decades"] if fit else nan
        if pa1 is not None:
            up_b = _branch(rows, "wet", seed, pa1)
            fit_b = _fit_branch(up_b)
            v["fit_b"] = fit_b
            v["rr_slope"] = fit_b["slope"] if fit_b else nan
            ok = up_a and up_b
            v["rr_start_shift"] = up_b[0]["inv_phi"] - up_a[0]["inv_phi"] if ok else nan
        top = up_a[-1] if len(up_a) > 1 else None
        v["tensile_high"] = top["tensile_fraction"] if top else nan
        v["tensile_high_contacts"] = top["tensile_fraction_contacts"] if top else nan
        down = _branch(rows, "wet", seed, pa0, -1)
        v["tensile_after_cycle"] = down[-1]["tensile_fraction"] if down else nan
        v["compensation_after_cycle"] = down[-1]["compensation"] if down else nan
        d_up = _branch(rows, "cohesionless", seed)
        dr_up = _branch(rows, "dried", seed)
        same = top and len(d_up) == len(up_a)
        v["phi_high_vs_cohesionless"] = top["phi"] - d_up[-1]["phi"] if same else nan
        v["dried_vs_cohesionless"] = dr_up[0]["phi"] - d_up[0]["phi"] if d_up and dr_up else nan
        out[seed] = v
    return out


PUBLISHED = dict(
    linear_slope="< 0 (Δ(1/Φ) ∝ −Δ ln P*)",
    linear_decades=f">= {TOLERANCE['linear_decades']:g} decades",
    rr_slope="an influence of the small RR",
    rr_start_shift="an influence of the small RR",
    tensile_high=f"< {TOLERANCE['tensile_high']:g} (repulsive forces only)",
    tensile_high_contacts="(reported)",
    tensile_after_cycle=f"> tensile_high + {TOLERANCE['tensile_rise']:g} (compensation)",
    phi_high_vs_cohesionless=f"within ±{TOLERANCE['high_density']:g}",
    dried_vs_cohesionless="< 0",
)


def _verdicts(q: dict) -> None:
    """Add each quantity's verdict (thresholds of :data:`TOLERANCE`, fixed before the runs)."""
    t, mean = TOLERANCE, {k: v["mean"] for k, v in q.items()}

    def say(key, ok):
        if key in q:
            q[key]["verdict"] = (
                "not run" if not math.isfinite(mean[key]) else ("agrees" if ok else "disagrees")
            )

    say("linear_slope", mean.get("linear_slope", math.nan) < 0)
    say("linear_decades", mean.get("linear_decades", math.nan) >= t["linear_decades"])
    if "rr_slope" in q:
        d_slope = mean["rr_slope"] - mean["linear_slope"]
        rel = abs(d_slope) / abs(mean["linear_slope"]) if mean["linear_slope"] else math.inf
        shift = abs(mean["rr_start_shift"])
        influence = shift >= t["rr_start"] or rel >= t["rr_slope"]
        q["rr_slope"]["note"] = (
            f"Δslope = {d_slope:+.3g} ({rel:.0%} of the p/a = 0 slope); an influence if "
            f"Δ(1/Φ) at P*0 beyond ±{t['rr_start']:g} or Δslope beyond ±{t['rr_slope']:.0%}"
        )
        say("rr_slope", influence)
        say("rr_start_shift", influence)
    say("tensile_high", mean.get("tensile_high", math.nan) < t["tensile_high"])
    if "tensile_high_contacts" in q:
        q["tensile_high_contacts"]["verdict"] = "reported"
    say(
        "tensile_after_cycle",
        mean.get("tensile_after_cycle", math.nan)
        >= mean.get("tensile_high", math.nan) + t["tensile_rise"],
    )
    if "tensile_after_cycle" in q:
        q["tensile_after_cycle"]["note"] = (
            f"{'more' if mean['tensile_after_cycle'] > 0.5 else 'fewer'} tensile than "
            f"compressive forces; −ΣF<0 / ΣF>0 = {q['_compensation']['mean']:.3g}"
        )
    say(
        "phi_high_vs_cohesionless",
        abs(mean.get("phi_high_vs_cohesionless", math.nan)) <= t["high_density"],
    )
    say("dried_vs_cohesionless", mean.get("dried_vs_cohesionless", math.nan) < 0)


COLUMNS = [
    "kind", "chain", "p_over_a", "seed", "level", "direction", "file", "pressure",
    "reduced_pressure", "f0", "phi", "inv_phi", "e", "z", "x0", "n_contacts", "n_distant",
    "tensile_fraction", "tensile_fraction_contacts", "mean_tensile", "mean_compressive",
    "mean_tensile_over_f0", "mean_compressive_over_f0", "compensation",
]  # fmt: skip


def analyse(spec: dict, root: Path, outdir: Path, pdf: bool = False) -> dict:

    rows = _rows(spec, root)
    write_rows(outdir / f"{NAME}.csv", COLUMNS, rows)
    per_seed = _per_seed(spec, rows)
    keys = [k for k in LABELS if any(k in v for v in per_seed.values())]
    q = {k: _stats([v.get(k) for v in per_seed.values()], published=PUBLISHED[k]) for k in keys}
    q["_compensation"] = _stats([v.get("compensation_after_cycle") for v in per_seed.values()])
    _verdicts(q)
    comp = q.pop("_compensation")
    fits = {str(s): {k: v[k] for k in ("fit_a", "fit_b") if k in v} for s, v in per_seed.items()}
    c = _cohesive(spec)
    figure(rows, per_seed, c, outdir / f"{NAME}.png")
    if pdf:
        figure(rows, per_seed, c, outdir / f"{NAME}.pdf")
    return dict(
        quantities=q,
        compensation_after_cycle=comp,
        fits=fits,
        tolerance=TOLERANCE,
        max_residual=MAX_RESIDUAL,
        cohesion=dict(
            references="short-range attraction of maximum tensile force F0 (Gilabert et al.)",
            here="capillary bridges, F0 = π a γ cos θ (openmm_gran.contact.cohesion)",
            start_pressure_pa=c["p0"],
            start_reduced_pressure=c["ps0"],
            max_pressure_pa=c["pmax"],
            max_reduced_pressure=c["psmax"],
        ),
        states=rows,
    )


def _plot_wet(axes, rows: list[dict], per_seed: dict, c: dict) -> None:
    """1/Φ (axes[0]) and the tensile fraction (axes[1]) against P* of the wet chains,
    loading (filled, solid) and unloading (open, dashed), and the linear fits."""
    colors = {pa: f"C{k}" for k, pa in enumerate(c["rolling"])}
    first_seed = next(iter(per_seed), None)
    for seed, v in per_seed.items():
        for pa in c["rolling"]:
            col, first = colors[pa], seed == first_seed
            for d, style in ((1, "-o"), (-1, "--s")):
                br = _branch(rows, "wet", seed, pa, d)
                if d < 0 and br:  # the cycle: from the top level down
                    br = [_branch(rows, "wet", seed, pa)[-1], *br]
                ps = [x["reduced_pressure"] for x in br]
                kw = dict(color=col, mfc=col if d > 0 else "none", ms=4, lw=1)
                kw["label"] = (
                    f"p/a = {pa:g}, {'loading' if d > 0 else 'unloading'}" if first else None
                )
                axes[0].plot(ps, [x["inv_phi"] for x in br], style, **kw)
                axes[1].plot(ps, [x["tensile_fraction"] for x in br], style, **kw)
            fit = v.get("fit_a" if pa == c["rolling"][0] else "fit_b")
            if fit and math.isfinite(fit["slope"]):
                xs = np.geomspace(*fit["ps_range"], 20)
                lab = f"linear range, slope {fit['slope']:.3f}" if seed == first_seed else None
                y = fit["slope"] * np.log(xs) + fit["intercept"]
                axes[0].plot(
                    xs, y, ":", color="k" if pa == c["rolling"][0] else "0.5", lw=1.5, label=lab
                )
    axes[1].axhline(TOLERANCE["tensile_high"], color="C3", lw=1, label="0.05 threshold")


def _plot_dry(ax, rows: list[dict], per_seed: dict) -> None:
    """Φ against P (kPa) of the cohesionless (D) and dried (L at Pmax) chains, loading."""
    for kind, col, lab in (
        ("cohesionless", "C2", "D: no cohesion"),
        ("dried", "C4", "L dried at Pmax, uncompressed"),
    ):
        for k, seed in enumerate(per_seed):
            br = _branch(rows, kind, seed)
            ax.plot(
                [x["pressure"] / 1e3 for x in br],
                [x["phi"] for x in br],
                "-o",
                color=col,
                ms=4,
                lw=1,
                label=lab if k == 0 else None,
            )


def figure(rows: list[dict], per_seed: dict, c: dict, path: str | Path) -> None:
    """1/Φ and the tensile fraction against P* (wet chains, loading and unloading, the
    linear fits), Φ against P (kPa) of the cohesionless and dried chains."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 9})
    fig, axes = plt.subplots(1, 3, figsize=(10, 4.2))
    _plot_wet(axes, rows, per_seed, c)
    _plot_dry(axes[2], rows, per_seed)
    for ax in axes:
        ax.set_xscale("log")
        ax.legend(fontsize=7.5)
        ax.grid(alpha=0.3)
    axes[0].set(xlabel="P* = P a²/F0 (-)", ylabel="1/Φ (-)", title="wet: 1/Φ against P*")
    axes[1].set(
        xlabel="P* = P a²/F0 (-)",
        ylabel="tensile fraction (-)",
        title="wet: fraction of tensile forces",
    )
    axes[2].set(xlabel="P (kPa)", ylabel="Φ (-)", title="dry: Φ against P (loading)")
    fig.suptitle(
        f"Plastic compaction of cohesive packings (capillary F0; P*0 = {c['ps0']:g} at "
        f"P0 = {c['p0'] / 1e3:g} kPa, to P*max = {c['psmax']:g}), {len(per_seed)} seed(s)",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    fig.savefig(path, dpi=70)
    plt.close(fig)
