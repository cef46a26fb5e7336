"""Reproduction ``triaxial-AC``: triaxial compression of states A and C at σ3 = 100 kPa
([Roux-review] sect. 4, Figs. 22-24 and Fig. 9; the triaxial slides of [Roux-lectures-1]).
Run by ``python -m protocols.reproduce triaxial-AC`` (:mod:`protocols.reproduce`).

Steps (all ``python -m protocols.*`` commands, cached): per recipe (A, C) and seed, the
assembly at σ3 (I = ``assembly_inertial_number``) and, at I = ``test_inertial_number``,

* ``main``: the monotonic strain-controlled test to ``axial_strain``;
* ``regime1``: a monotonic run and one with the contact network frozen
  (``--frozen-contacts``) to the small strain of [Roux-review] Fig. 24, on fine rows, and
  a run with the load reversals of the spec (loading, unloading, reloading, ...);
* ``series`` (its own seeds): assemblies and tests at the other confining pressures
  (A: Fig. 22; C: Fig. 23); A's strains scale as (P/P0)^(2/3) (``scale_strains``).

Measured (definitions, decided before the runs; :func:`measure_main` etc.):

* ε_a(q/σ3 = 1): the first crossing of q/σ3 = 1, linearly interpolated between rows;
* the peak: the largest q/σ3 of the run and its strain; a maximum on the last row is
  reported as not reached;
* regime I extent: the first strain where the frozen-network deviator departs from the
  full one by more than 5 % of the full one (the 5 % of [Roux-review]'s quasielastic
  criterion), with the full run's q/σ3 there;
* unloading slope / initial slope: d(q/σ3)/dε_a fitted over the first
  ``SLOPE_ROWS`` rows after each load-to-unload reversal, divided by the one over the first
  ``SLOPE_ROWS`` rows of the test ([Roux-review]: "the slope of the unloading curves
  coincides with the initial elastic modulus": ratio 1);
* series: A's rescaled strain ε_a (P0/P)^(2/3) at q/σ3 = 0.5 and 1 per pressure, and the
  ratio of the largest to the smallest over the pressures (collapse: near 1); C's natural
  ε_a at q/σ3 = 1 and q/σ3 at the end of the run per pressure (insensitive to κ).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from protocols.reproductions.steps import Step, assemble_step
from protocols.reproductions.steps import tolerance_args as _tolerances

P0 = 1e5
SLOPE_ROWS = 5
#: tolerance of the verdicts (relative, or absolute for q/σ3 = 1.38): see docs/REPRODUCTIONS.md
#: rows of docs/REPRODUCTIONS.md: quantity key -> (what, published value and where)
LABELS = {
    "eps_q1_A": ("A: ε_a at q/σ3 = 1", "≈ 4e-4 ([Roux-review] sect. 4, text on Figs. 22-23)"),
    "eps_q1_C": ("C: ε_a at q/σ3 = 1", "≈ 8e-3 ([Roux-review] sect. 4, Fig. 23)"),
    "peak_A": ("A: peak q/σ3", "≈ 1.38 ([Roux-review] sect. 4; Fig. 9)"),
    "peak_C": ("C: peak q/σ3", "≈ 1.38 ([Roux-review] sect. 4)"),
    "regime1_strain_A": (
        "A: end of regime I, ε_a (frozen network departs by 5 %)",
        "≈ 3e-4 ([Roux-review] Fig. 24)",
    ),
    "regime1_q_A": ("A: end of regime I, q/σ3", "≈ 0.9 ([Roux-review] Fig. 24)"),
    "regime1_strain_C": (
        "C: end of regime I, ε_a (frozen network departs by 5 %)",
        "≈ 1e-4 ([Roux-review] Fig. 24)",
    ),
    "regime1_q_C": ("C: end of regime I, q/σ3", "≈ 0.15 ([Roux-review] Fig. 24)"),
    "regime1_strain_1pct_A": (
        "A: ε_a where the frozen network departs by 1 % (suppl.)",
        "≈ 3e-4 (Fig. 24)",
    ),
    "regime1_q_1pct_A": ("A: q/σ3 there (suppl.)", "≈ 0.9 (Fig. 24)"),
    "regime1_strain_1pct_C": (
        "C: ε_a where the frozen network departs by 1 % (suppl.)",
        "≈ 1e-4 (Fig. 24)",
    ),
    "regime1_q_1pct_C": ("C: q/σ3 there (suppl.)", "≈ 0.15 (Fig. 24)"),
    "unloading_slope_ratio_A": (
        "A: unloading slope / initial slope",
        "1 ([Roux-review] sect. 4, on Fig. 24)",
    ),
    "unloading_slope_ratio_C": (
        "C: unloading slope / initial slope",
        "1 ([Roux-review] sect. 4, on Fig. 24)",
    ),
    "unloading_slope_over_E_A": (
        "A: unloading slope / (E/σ3) of the stiffness matrix (suppl.)",
        "1 (elastic prediction, insets of Fig. 23)",
    ),
    "initial_slope_over_E_A": ("A: initial slope / (E/σ3) (suppl.)", "1 (Fig. 23 insets)"),
    "unloading_slope_over_E_C": (
        "C: unloading slope / (E/σ3) of the stiffness matrix (suppl.)",
        "1 (elastic prediction, insets of Fig. 23)",
    ),
    "initial_slope_over_E_C": ("C: initial slope / (E/σ3) (suppl.)", "1 (Fig. 23 insets)"),
    "collapse_A_q0.5": (
        "A, 10 kPa-1 MPa: spread (max/min) of ε_a (P0/P)^(2/3) at q/σ3 = 0.5",
        "1 (collapse; [Roux-review] Fig. 22 right)",
    ),
    "collapse_A_q1": (
        "A, 10 kPa-1 MPa: spread of ε_a (P0/P)^(2/3) at q/σ3 = 1",
        '≈ 1 (collapse "nearly up to 1"; Fig. 22)',
    ),
    "kappa_C_eps_q1": (
        "C, 10 kPa-1 MPa: spread of ε_a at q/σ3 = 1",
        "≈ 1 (insensitive to κ; [Roux-review] Fig. 23)",
    ),
    "kappa_C_q_end": (
        "C, 10 kPa-1 MPa: spread of q/σ3 at the end (ε_a = 1.5 %)",
        "≈ 1 (insensitive to κ; Fig. 23)",
    ),
}

PUBLISHED = {
    "A": dict(eps_q1=4e-4, peak=1.38, regime1=(3e-4, 0.9)),
    "C": dict(eps_q1=8e-3, peak=1.38, regime1=(1e-4, 0.15)),
}


def _tag(recipe, p, seed):
    return f"{recipe}-P{p:g}-s{seed}"


def _assembly(r: dict, recipe: str, p: float, seed: int) -> tuple[Step, str]:
    tag = _tag(recipe, p, seed)
    state = f"states/{tag}-N{r['grains']}.h5"
    return assemble_step(f"assemble-{tag}-N{r['grains']}", r, recipe, p, seed, state), state


def _test(
    r: dict, name: str, state: str, p: float, strain: float, row: float, extra=()
) -> tuple[Step, str]:
    table = f"triaxial-AC/runs/{name}.csv"
    step = Step(
        name,
        "protocols.triaxial",
        [
            state,
            "--lateral-stress",
            f"{p:g}",
            "--axial-strain",
            f"{strain:g}",
            "--row-strain",
            f"{row:g}",
            "--inertial-number",
            f"{r.get('test_inertial_number', 1e-4):g}",
            "--platform",
            r.get("platform", "auto"),
            *extra,
            "--checkpoint-every",
            "0",
            "--out",
            f"triaxial-AC/runs/{name}.h5",
            "--table",
            table,
        ],
        [table, f"triaxial-AC/runs/{name}.h5"],
    )
    return step, table


def _check_plan(main, reg, ser, s3) -> None:
    """SpecError for a missing [main] axial_strain, an unknown recipe, a value not positive."""
    from protocols.reproductions.steps import SpecError

    if not main or "axial_strain" not in main:
        raise SpecError("[main] needs axial_strain")
    bad = [x for x in main.get("recipes", ["A", "C"]) if x not in PUBLISHED]
    if bad:
        raise SpecError(f"[main] recipes: {bad} not among {sorted(PUBLISHED)}")
    if not s3 > 0:
        raise SpecError(f"sigma3 = {s3:g} Pa must be positive")
    for sec, g in (
        [("main", main)]
        + [(f"regime1.{k}", v) for k, v in reg.items()]
        + [(f"series.{k}", v) for k, v in (ser or {}).items() if isinstance(v, dict)]
    ):
        for key in ("axial_strain", "row_strain", "reversal_end"):
            if key in g and not float(g[key]) > 0:
                raise SpecError(f"[{sec}] {key} = {g[key]} must be positive")
        if any(not float(p) > 0 for p in g.get("pressures", [])):
            raise SpecError(f"[{sec}] pressures must be positive (Pa)")


def _series_steps(r, ser, N, tol) -> list[Step]:
    """The pressure series: an assembly and a test per recipe, pressure and seed (or none)."""
    steps = []
    if ser:
        for seed in ser.get("seeds", r["seeds"][:1]):
            for recipe in ("A", "C"):
                g = ser.get(recipe)
                if not g:
                    continue
                for p in g["pressures"]:
                    a, state = _assembly(r, recipe, p, seed)
                    f = (p / P0) ** (2 / 3) if g.get("scale_strains") else 1.0
                    steps.append(a)
                    steps.append(
                        _test(
                            r,
                            f"series-{_tag(recipe, p, seed)}-N{N}",
                            state,
                            p,
                            g["axial_strain"] * f,
                            g["row_strain"] * f,
                            tol,
                        )[0]
                    )
    return steps


def plan(spec: dict) -> list[Step]:
    """The steps, in the order they run (seed by seed, so a partial run has whole seeds)."""
    r = spec["reproduction"]
    s3 = float(r.get("sigma3", P0))
    main, reg, ser = spec.get("main"), spec.get("regime1", {}), spec.get("series")
    _check_plan(main, reg, ser, s3)
    N = r["grains"]
    steps: list[Step] = []
    tol = _tolerances(r)
    for seed in r["seeds"]:
        recipes = main.get("recipes", ["A", "C"])
        states = {}
        for recipe in recipes:  # assemblies first, then the cheap
            a, states[recipe] = _assembly(r, recipe, s3, seed)  # regime-I runs,
            steps.append(a)  # then the long monotonic tests
        for recipe in recipes:
            g = reg.get(recipe)
            tag = f"{_tag(recipe, s3, seed)}-N{N}"
            if g:
                row = g.get("row_strain", 1e-6)
                steps.append(
                    _test(r, f"full-{tag}", states[recipe], s3, g["axial_strain"], row, tol)[0]
                )
                steps.append(
                    _test(
                        r,
                        f"frozen-{tag}",
                        states[recipe],
                        s3,
                        g["axial_strain"],
                        row,
                        tol + ["--frozen-contacts"],
                    )[0]
                )
                if g.get("reversals"):
                    steps.append(
                        _test(
                            r,
                            f"reversals-{tag}",
                            states[recipe],
                            s3,
                            g["reversal_end"],
                            g.get("reversal_row_strain", row),
                            tol + ["--reversals", ",".join(f"{e:g}" for e in g["reversals"])],
                        )[0]
                    )
        for recipe in recipes:
            tag = f"{_tag(recipe, s3, seed)}-N{N}"
            steps.append(
                _test(
                    r,
                    f"main-{tag}",
                    states[recipe],
                    s3,
                    main["axial_strain"],
                    main.get("row_strain", 1e-4),
                    tol,
                )[0]
            )
    steps += _series_steps(r, ser, N, tol)
    return steps


# ------------------------------------------------------------------ analysis
def read_table(path: str | Path) -> dict:
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    out = {}
    for k in ("eps_axial", "q_over_sigma3", "eps_vol", "segment", "stop"):
        out[k] = np.array([float(r[k]) if r[k] not in ("", None) else math.nan for r in rows])
    return out


def first_crossing(eps: np.ndarray, y: np.ndarray, level: float) -> float:
    """The first ε where y reaches ``level``, linearly interpolated; nan if never."""
    idx = np.flatnonzero(y >= level)
    if not len(idx):
        return math.nan
    k = idx[0]
    if k == 0:
        return float(eps[0])
    e0, e1, y0, y1 = eps[k - 1], eps[k], y[k - 1], y[k]
    return float(e0 + (level - y0) * (e1 - e0) / (y1 - y0))


def measure_main(t: dict) -> dict:
    eps, q = t["eps_axial"], t["q_over_sigma3"]
    k = int(np.nanargmax(q))
    return dict(
        eps_q1=first_crossing(eps, q, 1.0),
        peak=float(q[k]),
        peak_strain=float(eps[k]),
        peak_reached=bool(k < len(q) - 1 and eps[-1] - eps[k] > 0.1 * eps[-1]),
    )


def regime1_extent(full: dict, frozen: dict, rel: float = 0.05) -> tuple[float, float]:
    """(ε_a, q/σ3 of the full run) where the frozen network's q first departs from the full
    one's by more than ``rel`` of it (rows of both runs at the same strains)."""
    n = min(len(full["eps_axial"]), len(frozen["eps_axial"]))
    e, qf, qz = full["eps_axial"][:n], full["q_over_sigma3"][:n], frozen["q_over_sigma3"][:n]
    ok = (qf > 0.02) & (np.abs(qz - qf) > rel * np.abs(qf))
    idx = np.flatnonzero(ok)
    if not len(idx):
        return math.nan, math.nan
    return float(e[idx[0]]), float(qf[idx[0]])


def _slope(e, q):
    if len(e) < 2:
        return math.nan
    return float(np.polyfit(e, q, 1)[0])


def reversal_slopes(t: dict, rows: int = SLOPE_ROWS) -> dict:
    """Initial slope d(q/σ3)/dε_a (first ``rows`` rows after the start) and the slopes of
    the unloading branches (first ``rows`` rows after each loading-to-unloading flip)."""
    e, q, seg = t["eps_axial"], t["q_over_sigma3"], t["segment"]
    first = np.flatnonzero(seg == seg[0])
    e0 = np.concatenate([[0.0], e[first[:rows]]])
    q0 = np.concatenate([[q[0] if e[0] == 0 else 0.0], q[first[:rows]]])
    init = _slope(e0[1:] if e[0] == 0 else e0, q0[1:] if e[0] == 0 else q0)
    unload = []
    for s in np.unique(seg)[1:]:
        idx = np.flatnonzero(seg == s)
        prev = np.flatnonzero(seg == s - 1)
        if len(idx) < rows or not len(prev):
            continue
        de = e[idx[min(rows, len(idx)) - 1]] - e[prev[-1]]
        if de >= 0:  # a reloading branch
            continue
        ee = np.concatenate([[e[prev[-1]]], e[idx[:rows]]])
        qq = np.concatenate([[q[prev[-1]]], q[idx[:rows]]])
        unload.append(_slope(ee, qq))
    return dict(
        initial=init,
        unloading=unload,
        ratio=[u / init for u in unload] if init and np.isfinite(init) else [],
    )


def elastic_slope(state_path: str | Path, sigma3: float) -> float:
    """E/σ3, E = 9BG/(3B + G) the Young modulus of the assembled state's contact network
    (:func:`probes.moduli.compute_moduli`): the slope d(q/σ3)/dε_a of the elastic response
    at constant lateral stress (the straight lines in the insets of [Roux-review] Fig. 23)."""
    from probes._load import load_state
    from probes.moduli import compute_moduli
    from probes.network import contact_network

    m = compute_moduli(contact_network(load_state(str(state_path))))
    b, g = m["bulk_modulus"], m["shear_modulus"]
    return float(9 * b * g / (3 * b + g) / sigma3)


def _stats(values) -> dict:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    return dict(
        mean=float(v.mean()) if len(v) else math.nan,
        std=float(v.std(ddof=1)) if len(v) > 1 else math.nan,
        n=int(len(v)),
        values=[float(x) for x in values],
    )


def _verdict(mean, published, rel=None, absolute=None) -> str:
    if not np.isfinite(mean):
        return "not measured"
    tol = absolute if absolute is not None else rel * abs(published)
    return "agrees" if abs(mean - published) <= tol else "disagrees"


#: verdict tolerances, decided before the runs (docs/REPRODUCTIONS.md): strains within a
#: factor 2 (the references read them off log-scale figures and say "near"), q/σ3 at the
#: peak within ±0.1, q/σ3 at the end of regime I within ±50 %, the unloading/initial
#: slope ratio within ±20 %, collapse and κ
#: insensitivity: largest/smallest over the pressures below 1.3
TOL = dict(strain_factor=2.0, peak_abs=0.1, slope_rel=0.2, spread=1.3)


def _strain_verdict(mean, published):
    if not np.isfinite(mean):
        return "not measured"
    f = TOL["strain_factor"]
    return "agrees" if published / f <= mean <= published * f else "disagrees"


def analyse(spec: dict, root: Path, outdir: Path, pdf: bool = False) -> dict:
    r = spec["reproduction"]
    s3, N = float(r.get("sigma3", P0)), r["grains"]
    runs = root / "triaxial-AC" / "runs"
    main, reg, ser = spec["main"], spec.get("regime1", {}), spec.get("series")
    curves, q, per = {}, {}, {}
    for recipe in main.get("recipes", ["A", "C"]):
        m = _recipe_runs(recipe, r["seeds"], s3, N, runs, root, reg, curves)
        per[recipe] = m["main"]
        _recipe_quantities(q, recipe, m)
    if ser:
        for recipe in ("A", "C"):
            if ser.get(recipe):
                _series_quantities(q, recipe, ser, r, s3, N, runs, curves)
    figure(curves, q, spec, outdir / "triaxial-AC.png")
    if pdf:
        figure(curves, q, spec, outdir / "triaxial-AC.pdf")
    return dict(quantities=q, per_sample=per, tolerances=TOL)


def _recipe_runs(recipe, seeds, s3, N, runs, root, reg, curves) -> dict:
    """The measures of one recipe's runs (main tests, regime I, reversals) over the seeds;
    the tables go into ``curves``."""
    m = dict(main=[], ext=[], ratios=[], over_e=[], init_e=[])
    for seed in seeds:
        tag = f"{_tag(recipe, s3, seed)}-N{N}"
        if (runs / f"main-{tag}.csv").exists():
            t = read_table(runs / f"main-{tag}.csv")
            curves.setdefault(("main", recipe), []).append(t)
            m["main"].append(measure_main(t))
        if recipe in reg and (runs / f"frozen-{tag}.csv").exists():
            full = read_table(runs / f"full-{tag}.csv")
            frozen = read_table(runs / f"frozen-{tag}.csv")
            curves.setdefault(("full", recipe), []).append(full)
            curves.setdefault(("frozen", recipe), []).append(frozen)
            m["ext"].append(regime1_extent(full, frozen) + regime1_extent(full, frozen, 0.01))
        if reg.get(recipe, {}).get("reversals") and (runs / f"reversals-{tag}.csv").exists():
            rv = read_table(runs / f"reversals-{tag}.csv")
            curves.setdefault(("reversals", recipe), []).append(rv)
            sl = reversal_slopes(rv)
            m["ratios"].extend(sl["ratio"])
            e_pred = elastic_slope(root / "states" / f"{tag}.h5", s3)
            m["over_e"].extend(u / e_pred for u in sl["unloading"])
            m["init_e"].append(sl["initial"] / e_pred)
    return m


def _recipe_quantities(q, recipe, m) -> None:
    pub, ms, ext = PUBLISHED[recipe], m["main"], m["ext"]
    st = _stats([x["eps_q1"] for x in ms])
    q[f"eps_q1_{recipe}"] = dict(
        **st, published=pub["eps_q1"], verdict=_strain_verdict(st["mean"], pub["eps_q1"])
    )
    pk = _stats([x["peak"] for x in ms])
    reached = bool(ms) and all(x["peak_reached"] for x in ms)
    q[f"peak_{recipe}"] = dict(
        **pk,
        published=pub["peak"],
        peak_strain=_stats([x["peak_strain"] for x in ms]),
        peak_reached=reached,
        verdict=(
            _verdict(pk["mean"], pub["peak"], absolute=TOL["peak_abs"])
            if reached
            else "not reached (maximum on the last rows)"
            if ms
            else "not run"
        ),
    )
    if ext:
        se, sq = _stats([e[0] for e in ext]), _stats([e[1] for e in ext])
        q[f"regime1_strain_{recipe}"] = dict(
            **se,
            published=pub["regime1"][0],
            verdict=_strain_verdict(se["mean"], pub["regime1"][0]),
        )
        q[f"regime1_q_{recipe}"] = dict(
            **sq,
            published=pub["regime1"][1],
            verdict=_verdict(sq["mean"], pub["regime1"][1], rel=0.5),
        )
        # supplementary (not a verdict): the same with a 1 % departure
        q[f"regime1_strain_1pct_{recipe}"] = dict(
            **_stats([e[2] for e in ext]), published=pub["regime1"][0], verdict="supplementary"
        )
        q[f"regime1_q_1pct_{recipe}"] = dict(
            **_stats([e[3] for e in ext]), published=pub["regime1"][1], verdict="supplementary"
        )
    if m["ratios"]:
        sr = _stats(m["ratios"])
        q[f"unloading_slope_ratio_{recipe}"] = dict(
            **sr,
            published=1.0,
            verdict=_verdict(sr["mean"], 1.0, rel=TOL["slope_rel"]),
            note=f"N counts unloading branches, over {len(ext)} samples",
        )
        q[f"unloading_slope_over_E_{recipe}"] = dict(
            **_stats(m["over_e"]),
            published=1.0,
            verdict="supplementary",
            note=f"N counts unloading branches, over {len(ext)} samples",
        )
        q[f"initial_slope_over_E_{recipe}"] = dict(
            **_stats(m["init_e"]), published=1.0, verdict="supplementary"
        )


def _series_values(recipe, g, p, seeds, s3, N, runs, curves) -> list:
    """(A: rescaled strains at q/σ3 = 0.5 and 1; C: strain at q/σ3 = 1, q/σ3 at the end)
    of the series runs at pressure ``p``, one pair per seed."""
    vals = []
    for seed in seeds:
        name = (
            f"series-{_tag(recipe, p, seed)}-N{N}"
            if p != s3
            else f"main-{_tag(recipe, p, seed)}-N{N}"
        )
        path = runs / f"{name}.csv"
        if not path.exists():
            continue
        t = read_table(path)
        curves.setdefault(("series", recipe, p), []).append(t)
        f = (p / P0) ** (2 / 3) if g.get("scale_strains") else 1.0
        if recipe == "A":
            vals.append(
                (
                    first_crossing(t["eps_axial"] / f, t["q_over_sigma3"], 0.5),
                    first_crossing(t["eps_axial"] / f, t["q_over_sigma3"], 1.0),
                )
            )
        else:
            k = np.flatnonzero(t["eps_axial"] <= g["axial_strain"] + 1e-12)
            vals.append(
                (
                    first_crossing(t["eps_axial"], t["q_over_sigma3"], 1.0),
                    float(t["q_over_sigma3"][k[-1]]),
                )
            )
    return vals


def _series_quantities(q, recipe, ser, r, s3, N, runs, curves) -> None:
    g = ser[recipe]
    seeds = ser.get("seeds", r["seeds"][:1])
    pressures = sorted(set(g["pressures"]) | {s3})
    by_p = {p: _series_values(recipe, g, p, seeds, s3, N, runs, curves) for p in pressures}
    keys = (
        ((0, "collapse_A_q0.5"), (1, "collapse_A_q1"))
        if recipe == "A"
        else ((0, "kappa_C_eps_q1"), (1, "kappa_C_q_end"))
    )
    for j, key in keys:
        m = {p: _stats([v[j] for v in vals]) for p, vals in by_p.items() if vals}
        means = [x["mean"] for x in m.values() if np.isfinite(x["mean"])]
        spread = max(means) / min(means) if len(means) > 1 else math.nan
        q[key] = dict(
            per_pressure={f"{p:g}": x for p, x in m.items()},
            spread=spread,
            mean=spread,
            std=math.nan,
            n=len(means),
            published=1.0,
            verdict=(
                "agrees"
                if np.isfinite(spread) and spread <= TOL["spread"]
                else "disagrees"
                if np.isfinite(spread)
                else "not measured"
            ),
        )


def _mean_curve(tables, key="q_over_sigma3"):
    n = min(len(t["eps_axial"]) for t in tables)
    e = tables[0]["eps_axial"][:n]
    y = np.array([t[key][:n] for t in tables])
    return e, y.mean(0), (y.std(0, ddof=1) if len(tables) > 1 else np.zeros(n))


def _panel_main(ax, curves) -> None:
    """Upper left: q/σ3 of the main runs of A and C, mean ± std, against the published values."""
    import matplotlib.ticker

    a = ax[0, 0]
    for recipe, c in (("A", "C0"), ("C", "C1")):
        tabs = curves.get(("main", recipe))
        if not tabs:
            continue
        e, m, s = _mean_curve(tabs)
        ok = e > 0
        a.plot(e[ok], m[ok], color=c, label=f"{recipe}: mean of {len(tabs)}")
        a.fill_between(e[ok], (m - s)[ok], (m + s)[ok], color=c, alpha=0.2)
        a.plot(
            PUBLISHED[recipe]["eps_q1"],
            1.0,
            "*",
            color=c,
            ms=12,
            mec="k",
            label=f"{recipe} published: q/σ3 = 1 at {PUBLISHED[recipe]['eps_q1']:g}",
        )
    a.axhline(1.38, color="k", ls="--", lw=1, label="published peak 1.38 (A and C)")
    a.set_xscale("log")
    a.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    a.set_xlabel("ε_a")
    a.set_ylabel("q/σ3")
    a.set_title("σ3 = 100 kPa ([Roux-review] sect. 4, Figs. 22, 23, 9)", fontsize=9)
    a.legend(fontsize=7)


def _panels_regime_one(ax, curves, spec) -> None:
    """Upper right (A) and lower left (C): regime I, reversals and the frozen network."""
    for a, recipe in ((ax[0, 1], "A"), (ax[1, 0], "C")):
        for kind, style, lab in (
            ("full", "-", "full"),
            ("frozen", ":", "frozen network"),
            ("reversals", "-", "reversals"),
        ):
            tabs = curves.get((kind, recipe))
            if not tabs:
                continue
            t = tabs[0]
            a.plot(
                t["eps_axial"],
                t["q_over_sigma3"],
                style,
                lw=1.2 if kind != "reversals" else 0.8,
                label=f"{lab} (seed {spec['reproduction']['seeds'][0]})",
            )
        e1, q1 = PUBLISHED[recipe]["regime1"]
        a.plot(
            e1,
            q1,
            "*",
            color="C3",
            ms=12,
            mec="k",
            label=f"published end of regime I ({e1:g}, {q1:g})",
        )
        a.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
        a.set_xlabel("ε_a")
        a.set_ylabel("q/σ3")
        a.set_title(
            f"{recipe}: regime I, reversals and frozen network ([Roux-review] Fig. 24)", fontsize=9
        )
        a.legend(fontsize=7)


def _panel_series(ax, curves, spec) -> None:
    """Lower right: the pressure series (A with its strains rescaled)."""
    import matplotlib.ticker

    a = ax[1, 1]
    any_series = False
    for key, tabs in curves.items():
        if key[0] != "series":
            continue
        any_series = True
        recipe, p = key[1], key[2]
        g = spec["series"][recipe]
        f = (p / P0) ** (2 / 3) if g.get("scale_strains") else 1.0
        t = tabs[0]
        a.plot(
            t["eps_axial"] / f,
            t["q_over_sigma3"],
            "-" if recipe == "A" else "--",
            lw=1,
            label=f"{recipe} {p / 1e3:g} kPa" + (" (ε/(P/P0)^(2/3))" if f != 1 else ""),
        )
    if any_series:
        a.axhline(1.0, color="k", lw=0.5)
        a.set_xscale("log")
        a.set_xlim(1e-5, None)
        a.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        a.legend(fontsize=6)
        a.set_title(
            "published: A collapses up to q/σ3 ≈ 1 (Fig. 22);\nC insensitive to κ (Fig. 23)",
            fontsize=8,
        )
    else:
        a.text(0.5, 0.5, "pressure series not run at this size", ha="center", transform=a.transAxes)
    a.set_xlabel("ε_a (A: ε_a (P0/P)^(2/3), P0 = 100 kPa)")
    a.set_ylabel("q/σ3")


def figure(curves: dict, q: dict, spec: dict, path: str | Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, ax = plt.subplots(2, 2, figsize=(10, 7.5))
    _panel_main(ax, curves)
    _panels_regime_one(ax, curves, spec)
    _panel_series(ax, curves, spec)
    r = spec["reproduction"]
    n = max((len(curves.get(("main", x), [])) for x in "AC"), default=0)
    fig.suptitle(
        f"Triaxial compression of A and C, {r['grains']} grains, {n} samples "
        "(bands: ± std): stars and dashed line are the published values",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=70)
    plt.close(fig)
