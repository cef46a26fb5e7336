"""Reproduction ``critical-ADL``: the approach to the critical state of the initially dense
(A), intermediate (D) and loose (L) states in triaxial compression at σ3 = P0 = 100 kPa
([Roux-review] Sect. 3.3, "Approach to the critical state for large strains", Figs. 9-10;
[Roux-lectures-1], the slides "Critical state" and "Approach to critical state: internal
variables"). Run by ``python -m protocols.reproduce critical-ADL`` (:mod:`protocols.reproduce`).

Steps (cached ``python -m protocols.*`` commands), per seed and recipe: the state assembled
(:mod:`protocols.assemble`) at its ``pressure`` (default σ3; recipe L at the 10 kPa of its
definition by default, then compressed isotropically to σ3 by :mod:`protocols.isotropic`),
then the strain-controlled triaxial test to ``axial_strain`` (default 0.3) at the
inertial number ``test_inertial_number`` with the fabric columns (:mod:`protocols.triaxial`
``--fabric``). Optional ``[rate_check]``: the same test of some recipes and seeds at another
inertial number, to show whether the plateau depends on it.

Measured per run, as means over the rows with ε_a ≥ ``plateau_from`` (default 0.25, where
[Roux-review] says the curves reach their asymptotes): q/σ3, Φ, z* and the fabric
c~2 = <n_z²> - 1/3 (Eq. 16; the axis 1 of [Roux-review] is our z). Quantities: per recipe
the mean ± standard deviation over the seeds; the spread (largest minus smallest recipe
mean) of the plateau q/σ3 and Φ, published as common to the three states; c~2 ≈ 0.07 and
z* ≈ 4.5-4.7 (Sect. 5: "z* ~ 4.5-4.7 for σ3 = 100 kPa"). Verdict tolerances, fixed before
the runs (:data:`TOLERANCE`): spreads at most 0.1 in q/σ3 (the ±0.1 of the peak in
``triaxial-AC``) and 0.01 in Φ; c~2 within ±0.02 of 0.07; z* within 0.2 of [4.5, 4.7].
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from protocols.reproductions.steps import SpecError, Step, assemble_step, write_rows
from protocols.reproductions.steps import sample_stats as _stats
from protocols.reproductions.steps import tolerance_args as _tol

LABELS = {
    "q_spread": (
        "plateau q/σ3 (ε_a ≥ 0.25): largest minus smallest of A, D, L",
        "0: a common plateau ([Roux-review] Fig. 9)",
    ),
    "phi_spread": (
        "plateau Φ (ε_a ≥ 0.25): largest minus smallest of A, D, L",
        "0: a common critical Φ ([Roux-review] Fig. 9)",
    ),
    "c2": (
        "plateau fabric c~2 = <n_z²> − 1/3, all recipes",
        "≈ 0.07 for A, D and L ([Roux-review] Fig. 10, Sect. 3.3)",
    ),
    "z_star": (
        "plateau z*, all recipes",
        "4.5–4.7 at σ3 = 100 kPa ([Roux-review] Sect. 5, Fig. 10)",
    ),
}
LABELS["rate_check"] = (
    "rate check: plateau at the other inertial number minus the main run's (supplementary)",
    "no rate dependence expected in the quasistatic limit ([Roux-lectures-1])",
)
for _r in "ADL":
    LABELS[f"q_{_r}"] = (f"plateau q/σ3 of {_r}", "common to A, D, L (Fig. 9)")
    LABELS[f"phi_{_r}"] = (f"plateau Φ of {_r}", "common to A, D, L (Fig. 9)")
PUBLISHED = dict(c2=0.07, z_star=(4.5, 4.7))
#: verdict tolerances (decided before the runs; module doc)
TOLERANCE = dict(q_spread=0.1, phi_spread=0.01, c2=0.02, z_star=0.2)
#: recipe L's assembly pressure when the spec gives none: the 10 kPa of its definition
L_PRESSURE = 1e4


def _tag(recipe, seed, n, inertial=None):
    base = f"{recipe}-s{seed}-N{n}"
    return base if inertial is None else f"{base}-I{inertial:g}"


def _recipes(spec) -> dict:
    """{recipe: assembly pressure (Pa)} of the [critical] section."""
    c = spec.get("critical")
    if not isinstance(c, dict) or not c.get("recipes"):
        raise SpecError("needs a [critical] section with recipes = [...]")
    sig3 = float(spec["reproduction"].get("sigma3", 1e5))
    out = {}
    for rec in c["recipes"]:
        if rec not in ("A", "B", "C", "D", "L"):
            raise SpecError(f"[critical] recipe {rec!r} is not one of A, B, C, D, L")
        p = float(c.get("pressures", {}).get(rec, L_PRESSURE if rec == "L" else sig3))
        if not 0 < p <= sig3:
            raise SpecError(f"[critical] pressure of {rec} must be in (0, σ3 = {sig3:g}] Pa")
        out[rec] = p
    return out


def _assembly_steps(r, rec, p, seed, sig3) -> tuple[list[Step], str]:
    """The assembly (and, below σ3, the isotropic compression) of one state; its path."""
    from protocols.isotropic import level_path

    n, tag = r["grains"], _tag(rec, seed, r["grains"])
    state = f"states/{rec}-P{p:g}-s{seed}-N{n}.h5"
    common = ["--platform", r.get("platform", "auto"), *_tol(r)]
    steps = [assemble_step(f"assemble-{rec}-P{p:g}-s{seed}-N{n}", r, rec, p, seed, state)]
    if p >= sig3:
        return steps, state
    out = f"critical-ADL/compressed/{tag}"
    steps.append(
        Step(
            f"compress-{tag}",
            "protocols.isotropic",
            [state, "--start-pressure", f"{p:g}", "--max-pressure", f"{sig3:g}"]
            + ["--factor", f"{sig3 / p:.12g}", "--no-unload", "--checkpoint-every", "0"]
            + ["--inertial-number", f"{r.get('assembly_inertial_number', 1e-3):g}", *common]
            + ["--out", out, "--table", out + ".csv"],
            [out, out + ".csv"],
        )
    )
    return steps, str(level_path(out, 0, sig3, +1))  # one level: p0 x factor = σ3


def _test_step(r, c, rec, seed, state, inertial) -> Step:
    tag = _tag(rec, seed, r["grains"], None if inertial is None else inertial)
    i = float(r.get("test_inertial_number", 1e-3) if inertial is None else inertial)
    out = f"critical-ADL/tests/{tag}"
    return Step(
        f"triaxial-{tag}",
        "protocols.triaxial",
        [state, "--lateral-stress", f"{float(r.get('sigma3', 1e5)):g}"]
        + ["--axial-strain", f"{float(c.get('axial_strain', 0.3)):g}"]
        + ["--row-strain", f"{float(c.get('row_strain', 1e-3)):g}", "--fabric"]
        + ["--inertial-number", f"{i:g}", "--platform", r.get("platform", "auto"), *_tol(r)]
        + ["--checkpoint-every", "0", "--out", out + ".h5", "--table", out + ".csv"],
        [out + ".h5", out + ".csv"],
    )


def plan(spec: dict) -> list[Step]:
    r, c = spec["reproduction"], spec.get("critical") or {}
    recipes, sig3 = _recipes(spec), float(r.get("sigma3", 1e5))
    if not 0 < float(c.get("axial_strain", 0.3)) < 1:
        raise SpecError("[critical] axial_strain must be in (0, 1)")
    if float(c.get("plateau_from", 0.25)) >= float(c.get("axial_strain", 0.3)):
        raise SpecError("[critical] plateau_from must be below axial_strain")
    rate = spec.get("rate_check") or {}
    steps, states = [], {}
    for seed in r["seeds"]:
        for rec, p in recipes.items():
            s, states[rec, seed] = _assembly_steps(r, rec, p, seed, sig3)
            steps += s
            steps.append(_test_step(r, c, rec, seed, states[rec, seed], None))
    for rec in rate.get("recipes", []):
        for seed in rate.get("seeds", r["seeds"][:1]):
            if (rec, seed) not in states:
                raise SpecError(f"[rate_check] {rec}, seed {seed}: not in [critical]")
            steps.append(
                _test_step(r, c, rec, seed, states[rec, seed], float(rate["inertial_number"]))
            )
    return steps


#: the plateau measures and their table columns
_KEYS = dict(q="q_over_sigma3", phi="phi", z_star="z_star", c2="c2")


def plateau(table: str | Path, start: float) -> dict:
    """Means over the rows of a triaxial table with eps_axial >= ``start``: q/σ3, Φ, z*, c2
    (and the number of rows), with the final axial strain and the peak q/σ3."""
    from protocols.common import read_csv

    cols, data = read_csv(table)
    t = {k: data[:, i] for i, k in enumerate(cols)}
    sel = t["eps_axial"] >= start
    out = {k: float(np.mean(t[c][sel])) if sel.any() else math.nan for k, c in _KEYS.items()}
    out.update(
        rows=int(sel.sum()),
        eps_final=float(t["eps_axial"][-1]),
        q_peak=float(t["q_over_sigma3"].max()),
    )
    return out


def _runs(spec, root) -> list[dict]:
    """One record per finished test: recipe, seed, inertial number, plateau, table path."""
    r, c = spec["reproduction"], spec.get("critical") or {}
    start, n = float(c.get("plateau_from", 0.25)), r["grains"]
    rate = spec.get("rate_check") or {}
    runs = []
    wanted = [(rec, s, None) for s in r["seeds"] for rec in _recipes(spec)]
    wanted += [
        (rec, s, float(rate["inertial_number"]))
        for rec in rate.get("recipes", [])
        for s in rate.get("seeds", r["seeds"][:1])
    ]
    for rec, seed, inertial in wanted:
        table = root / "critical-ADL" / "tests" / f"{_tag(rec, seed, n, inertial)}.csv"
        if table.exists():
            i = float(r.get("test_inertial_number", 1e-3)) if inertial is None else inertial
            runs.append(
                dict(recipe=rec, seed=seed, inertial_number=i, rate_check=inertial is not None)
                | plateau(table, start)
                | dict(table=str(table))
            )
    return runs


def _spread_quantity(main, key, recipes) -> dict:
    """Largest minus smallest recipe mean of plateau ``key``, with the per-recipe values."""
    per = {rec: _stats([x[key] for x in main if x["recipe"] == rec]) for rec in recipes}
    means = [v["mean"] for v in per.values() if np.isfinite(v["mean"])]
    spread = float(max(means) - min(means)) if len(means) == len(recipes) > 1 else math.nan
    tol = TOLERANCE[f"{key}_spread"]
    return dict(
        mean=spread,
        std=math.nan,
        n=len(means),
        values=[spread] if np.isfinite(spread) else [],
        published=0.0,
        tolerance=tol,
        verdict="not run"
        if not np.isfinite(spread)
        else ("agrees" if spread <= tol else "disagrees"),
        per_recipe=per,
    )


def quantities(spec: dict, runs: list[dict]) -> dict:
    """The quantities of the module doc from the plateau records of the main runs."""
    recipes = list(_recipes(spec))
    main = [x for x in runs if not x["rate_check"]]
    out = {}
    for rec in recipes:
        for key in ("q", "phi"):
            sel = [x[key] for x in main if x["recipe"] == rec]
            out[f"{key}_{rec}"] = _stats(sel, published=None, verdict="")
    out["q_spread"] = _spread_quantity(main, "q", recipes)
    out["phi_spread"] = _spread_quantity(main, "phi", recipes)
    c2 = _stats([x["c2"] for x in main], published=PUBLISHED["c2"], tolerance=TOLERANCE["c2"])
    ok = np.isfinite(c2["mean"]) and abs(c2["mean"] - PUBLISHED["c2"]) <= TOLERANCE["c2"]
    c2["verdict"] = "not run" if not c2["n"] else ("agrees" if ok else "disagrees")
    out["c2"] = c2
    lo, hi = PUBLISHED["z_star"]
    z = _stats([x["z_star"] for x in main], published=[lo, hi], tolerance=TOLERANCE["z_star"])
    ok = (
        np.isfinite(z["mean"]) and lo - TOLERANCE["z_star"] <= z["mean"] <= hi + TOLERANCE["z_star"]
    )
    z["verdict"] = "not run" if not z["n"] else ("agrees" if ok else "disagrees")
    out["z_star"] = z
    checks = [x for x in runs if x["rate_check"]]
    if checks:
        out["rate_check"] = _rate_check(main, checks)
    return out


def _rate_check(main, checks) -> dict:
    """The plateau at the other inertial number beside the same recipe and seed's main run
    (supplementary, no verdict)."""
    rows = []
    for x in checks:
        ref = [m for m in main if m["recipe"] == x["recipe"] and m["seed"] == x["seed"]]
        if ref:
            rows.append(
                {
                    "recipe": x["recipe"],
                    "seed": x["seed"],
                    "I": x["inertial_number"],
                    "I_main": ref[0]["inertial_number"],
                    **{f"d_{k}": x[k] - ref[0][k] for k in _KEYS},
                }
            )
    note = "; ".join(
        f"{x['recipe']} seed {x['seed']}, I = {x['I']:g} minus I = {x['I_main']:g}: "
        f"q/σ3 {x['d_q']:+.3f}, Φ {x['d_phi']:+.4f}, z* {x['d_z_star']:+.2f}, "
        f"c~2 {x['d_c2']:+.4f}"
        for x in rows
    )
    return dict(
        mean=math.nan, std=math.nan, n=len(rows), values=[], rows=rows, note=note, verdict=""
    )


def analyse(spec: dict, root: Path, outdir: Path, pdf: bool = False) -> dict:
    runs = _runs(spec, root)
    cols = ["recipe", "seed", "inertial_number", "rows", "q", "phi", "z_star", "c2"]
    write_rows(outdir / "critical-ADL.csv", cols + ["q_peak", "eps_final"], runs)
    q = quantities(spec, runs)
    c = spec.get("critical") or {}
    for path in [outdir / "critical-ADL.png"] + ([outdir / "critical-ADL.pdf"] if pdf else []):
        figure(runs, q, path, float(c.get("plateau_from", 0.25)), spec["reproduction"])
    return dict(quantities=q, runs=runs)


def figure(runs: list[dict], quantities: dict, path: str | Path, start: float, r: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from protocols.common import read_csv

    fig, axes = plt.subplots(2, 2, figsize=(9, 6.4), sharex=True)
    panels = [
        ("q_over_sigma3", "q/σ3 (-)"),
        ("phi", "solid fraction Φ (-)"),
        ("z_star", "backbone coordination z* (-)"),
        ("c2", "fabric c~2 = <n_z²> − 1/3 (-)"),
    ]
    colours = dict(A="C0", B="C4", C="C2", D="C1", L="C3")
    seen = set()
    for x in runs:
        cols, data = read_csv(x["table"])
        t = {k: data[:, i] for i, k in enumerate(cols)}
        style = ":" if x["rate_check"] else "-"
        lab = f"{x['recipe']}, I = {x['inertial_number']:g}"
        for ax, (key, _ylabel) in zip(axes.flat, panels):
            ax.plot(
                t["eps_axial"],
                t[key],
                style,
                color=colours.get(x["recipe"], "k"),
                lw=1,
                label=None if lab in seen else lab,
            )
        seen.add(lab)
    lo, hi = PUBLISHED["z_star"]
    axes[1, 0].axhspan(lo, hi, color="0.85", label="published z* 4.5–4.7 (Sect. 5)")
    axes[1, 1].axhline(PUBLISHED["c2"], color="k", lw=1.5, label="published c~2 ≈ 0.07 (Fig. 10)")
    end = max([x["eps_final"] for x in runs], default=start)
    for ax, (_key, ylabel) in zip(axes.flat, panels):
        ax.axvspan(start, end, color="C7", alpha=0.12)
        ax.set_xlim(0, end * 1.02)
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=7)
    for ax in axes[1]:
        ax.set_xlabel("axial strain ε_a (-)")
    n = len({x["seed"] for x in runs if not x["rate_check"]})
    fig.suptitle(
        f"Triaxial compression to the critical state at σ3 = {float(r.get('sigma3', 1e5)) / 1e3:g}"
        f" kPa, states A, D, L, {r['grains']} grains, {n} sample(s) each "
        "([Roux-review] Figs. 9–10)\nshaded: the plateau ε_a ≥ "
        f"{start:g} averaged; dotted: the rate check",
        fontsize=9,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.savefig(path, dpi=80)
    plt.close(fig)
