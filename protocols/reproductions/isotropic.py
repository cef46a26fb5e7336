"""Reproduction ``isotropic-ABCD``: isotropic compression cycles of states A, B, C, D
([Roux-review] sect. 3.1-3.2, Figs. 5, 6, 11, 12; the moments of the normal forces, Eq. 12
and the text of sect. 3.2), the distribution of normal forces P(f) of the frictionless A0,
and recipe D against Agnolin & Roux 2007 ([Agnolin-Roux2007], arXiv 0705.3194: "with
μ = 0.3 packings stabilize in a loose state with Φ ≃ 0.593 and z* ≃ 4.5"). Run by
``python -m protocols.reproduce isotropic-ABCD`` (:mod:`protocols.reproduce`).

Steps (cached ``python -m protocols.*`` commands):

* ``[cycle]``, per recipe and seed: the assembly at ``pressure`` (I =
  ``assembly_inertial_number``) and its isotropic cycle (:mod:`protocols.isotropic`, factors
  sqrt(10)) to ``max_pressure`` and back;
* ``[frictionless]``, per seed: recipe A with friction 0 (A0), taken up to ``max_pressure``
  (loading branch): P(f) at each level;
* ``[d_causes]``, per seed: recipe D at ``grains`` and ``pressure`` with the defaults
  (``baseline``) and with each ``variants`` entry (extra options of
  :mod:`protocols.assemble`), one change at a time.

Measured on every state (analysis here, seconds): Φ, z, z*, x0
(:func:`openmm_gran.analysis.measures.summary`), the moments Z(1/3), Z(2), Z̃(5/3) over the backbone
contacts, B and G of the backbone network (:func:`probes.moduli.compute_moduli`) and the Voigt and
Reuss estimates of B (the closed formulas of [Roux-review] Eqs. 23-32,
:func:`probes.estimates.estimates`). Quantities and verdict rules (fixed before the runs) are in
:data:`RULES`.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from protocols.reproductions.steps import SpecError, Step, write_rows
from protocols.reproductions.steps import sample_stats as _stats
from protocols.reproductions.steps import tolerance_args as _tol

NAME = "isotropic-ABCD"
LABELS = {
    "phi_rise_A": (
        "A: Φ(P_max) − Φ(P0) on the cycle",
        "2–5e-2 to 100 MPa ([Roux-review] Fig. 5 left)",
    ),
    "phi_rise_B": ("B: Φ(P_max) − Φ(P0)", "2–5e-2 to 100 MPa (Fig. 5 left)"),
    "phi_rise_C": ("C: Φ(P_max) − Φ(P0)", "2–5e-2 to 100 MPa (Fig. 5 left)"),
    "phi_rise_D": ("D: Φ(P_max) − Φ(P0)", "2–5e-2 to 100 MPa (Fig. 5 left)"),
    "phi_irrev_A": (
        "A: Φ back at P0 − initial Φ",
        "≈ 0, 'very nearly reversed' (sect. 3.2, Fig. 5)",
    ),
    "phi_irrev_B": ("B: Φ back at P0 − initial Φ", "≈ 0 (Fig. 5)"),
    "phi_irrev_C": ("C: Φ back at P0 − initial Φ", "≈ 0 (Fig. 5)"),
    "phi_irrev_D": (
        "D: Φ back at P0 − initial Φ",
        "'only D exhibits a notable density change' (Fig. 5)",
    ),
    "phi_gap_AC": (
        "Φ_A − Φ_C at P0, before and after the cycle",
        "small, > 0, survives the cycle (sect. 3.2)",
    ),
    "zstar_change_A": (
        "A: z* back at P0 − initial z*",
        "< 0: 'considerably decreased' in highly coordinated systems (Fig. 6 left)",
    ),
    "zstar_change_B": ("B: z* back at P0 − initial z*", "< 0 (Fig. 6 left)"),
    "zstar_change_C": ("C: z* back at P0 − initial z*", "small (Fig. 6 left)"),
    "zstar_change_D": ("D: z* back at P0 − initial z*", "small (Fig. 6 left)"),
    "zstar_gap_AC": ("z*_A − z*_C after the cycle", "> 0: the A–C gap survives (Fig. 6 left)"),
    "B_phi": ("state B: Φ as assembled (10 kPa)", "≈ 0.625–0.628 ([Roux-review] sect. 3.1, 3.2)"),
    "B_z": ("state B: z as assembled (10 kPa)", "≈ 5.8 (sect. 3.1; z*_B ≃ 5.8 in sect. 3.2)"),
    "slope_B_A": ("A: d ln B / d ln P, loading branch", "≈ 1/3 (Eq. 22, Fig. 11 left)"),
    "slope_G_A": ("A: d ln G / d ln P, loading branch (suppl.)", "≥ 1/3 (Fig. 11 right)"),
    "slope_B_C": (
        "C: d ln B / d ln P, loading branch (suppl.)",
        "> 1/3 for poorly coordinated (Fig. 11)",
    ),
    "slope_B_D": ("D: d ln B / d ln P, loading branch (suppl.)", "> 1/3 (Fig. 11)"),
    "gr_vs_z": (
        "G/B against z* over all states: Spearman correlation",
        "> 0: 'G increases significantly faster with z' (Fig. 12)",
    ),
    "voigt_B": (
        "B^V/B − 1 (Voigt, Eqs. 23-29), A and B",
        "0 to 0.15 ('by less than 15 %', sect. 3.2, Fig. 12)",
    ),
    "reuss_B": ("B^R/B (Reuss, Eqs. 30-32), all states", "< 1 (sect. 3.2)"),
    "Z13": ("Z(1/3), frictional states", "0.92–0.96 (sect. 3.2)"),
    "Z2": ("Z(2), frictional states", "1.45–1.65 (sect. 3.2)"),
    "Zt53": ("Z̃(5/3), frictional states", "1.1–1.4 (sect. 3.2)"),
    "pf_narrowing": (
        "A0: Z(2) − 1 (variance of f/⟨f⟩) at P_max over that at P0",
        "< 1: P(f) narrows with pressure",
    ),
    "D_phi": (
        "recipe D: Φ, [d_causes] defaults (small: 500 grains, 10 kPa)",
        "≃ 0.593 ([Agnolin-Roux2007], abstract)",
    ),
    "D_zstar": ("recipe D: z*, [d_causes] defaults", "≃ 4.5 ([Agnolin-Roux2007], abstract)"),
    "D_dphi_damping": (
        "D: Φ change with the damping ratio 0.98 (default 0.5), same seeds",
        "– (diagnostic)",
    ),
    "D_dphi_criteria": ("D: Φ change with criteria 10× stricter (kinetic 100×)", "– (diagnostic)"),
    "D_dphi_gas": ("D: Φ change with an initial gas at Φ = 0.2 (default 0.35)", "– (diagnostic)"),
    "D_dphi_servo": ("D: Φ change with I = 1e-4 (default 1e-3)", "– (diagnostic)"),
}
#: the verdict rules (decided before the runs): key -> (low, high) of "agrees"
RULES = dict(
    phi_rise=(0.02, 0.05),
    phi_irrev=(-0.005, 0.005),
    phi_gap_AC=(0.0, 0.02),
    zstar_change_high=(-math.inf, -0.05),
    zstar_change_low=(-0.3, 0.3),
    zstar_gap_AC=(0.0, math.inf),
    B_phi=(0.620, 0.633),
    B_z=(5.6, 6.0),
    slope_B_A=(0.28, 0.39),
    gr_vs_z=(0.3, 1.0),
    voigt_B=(0.0, 0.15),
    reuss_B=(0.0, 1.0),
    Z13=(0.92, 0.96),
    Z2=(1.45, 1.65),
    Zt53=(1.1, 1.4),
    pf_narrowing=(0.0, 1.0),
    D_phi=(0.588, 0.598),
    D_zstar=(4.3, 4.7),
)
PUBLISHED_100MPA = 1e8


def _tag(label, p, seed, n):
    return f"{label}-P{p:g}-s{seed}-N{n}"


def _assemble(r, recipe, n, p, seed, state, extra=()):
    return [
        "--recipe",
        recipe,
        "--grains",
        str(n),
        "--pressure",
        f"{p:g}",
        "--seed",
        str(seed),
        "--inertial-number",
        f"{r.get('assembly_inertial_number', 1e-3):g}",
        "--platform",
        r.get("platform", "auto"),
        *_tol(r),
        *extra,
        "--out",
        state,
        "--table",
        state[:-3] + ".csv",
    ]


def chains(spec: dict) -> list[tuple]:
    """(family, label, recipe, extra assembly options, pressure, max_pressure, unload)."""
    out = []
    c = spec.get("cycle")
    if c:
        for rec in c.get("recipes", ["A", "B", "C", "D"]):
            out.append(
                ("cycle", rec, rec, [], float(c["pressure"]), float(c["max_pressure"]), True)
            )
    f = spec.get("frictionless")
    if f:
        out.append(
            (
                "frictionless",
                "A0",
                "A",
                ["--friction", "0"],
                float(f["pressure"]),
                float(f["max_pressure"]),
                False,
            )
        )
    return out


def d_variants(spec: dict) -> list[tuple[str, list]]:
    """[(variant name, extra options)]: the baseline first."""
    d = spec.get("d_causes")
    if not d:
        return []
    out = [("baseline", [])]
    for k, v in (d.get("variants") or {}).items():
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise SpecError(f"[d_causes] variants.{k} must be a list of option strings")
        out.append((k, v))
    return out


def _check(spec):
    r = spec["reproduction"]
    if not chains(spec) and not spec.get("d_causes"):
        raise SpecError("needs [cycle], [frictionless] and/or [d_causes]")
    for family, _label, recipe, _extra, p, pmax, _ in chains(spec):
        if recipe not in ("A", "B", "C", "D"):
            raise SpecError(f"[{family}] recipe {recipe!r} is not one of A, B, C, D")
        if not 0 < p < pmax:
            raise SpecError(
                f"[{family}] needs 0 < pressure ({p:g} Pa) < max_pressure ({pmax:g} Pa)"
            )
    d = spec.get("d_causes")
    if d:
        for key in ("grains", "seeds", "pressure"):
            if key not in d:
                raise SpecError(f"[d_causes] needs {key!r}")
    return r


def plan(spec: dict) -> list[Step]:
    r = _check(spec)
    n, steps = r["grains"], []
    for seed in r["seeds"]:
        for _family, label, recipe, extra, p, pmax, unload in chains(spec):
            tag = _tag(label, p, seed, n)
            state = f"states/{tag}.h5"
            steps.append(
                Step(
                    f"assemble-{tag}",
                    "protocols.assemble",
                    _assemble(r, recipe, n, p, seed, state, extra),
                    [state, f"states/{tag}.csv"],
                )
            )
            lv = f"{NAME}/levels/{tag}"
            steps.append(
                Step(
                    f"isotropic-{tag}",
                    "protocols.isotropic",
                    [
                        state,
                        "--max-pressure",
                        f"{pmax:g}",
                        *([] if unload else ["--no-unload"]),
                        "--inertial-number",
                        f"{r.get('compression_inertial_number', 1e-3):g}",
                        "--platform",
                        r.get("platform", "auto"),
                        *_tol(r),
                        "--checkpoint-every",
                        "0",
                        "--out",
                        lv,
                        "--table",
                        lv + ".csv",
                    ],
                    [lv + ".csv", lv],
                )
            )
    steps += _d_steps(spec, r)
    return steps


def _d_steps(spec, r):
    d = spec.get("d_causes")
    if not d:
        return []
    steps = []
    only = d.get("variant_seeds") or {}
    for name, extra in d_variants(spec):
        for seed in only.get(name, d["seeds"]):
            tag = f"D-{name}-P{float(d['pressure']):g}-s{seed}-N{d['grains']}"
            state = f"{NAME}/d_causes/{tag}.h5"
            steps.append(
                Step(
                    f"assemble-{tag}",
                    "protocols.assemble",
                    _assemble(r, "D", int(d["grains"]), float(d["pressure"]), seed, state, extra),
                    [state, state[:-3] + ".csv"],
                )
            )
    return steps


# ------------------------------------------------------------------ analysis
def measure_state(path: str | Path, forces: bool = False) -> dict:
    """Φ, coordinations, moments, B, G, Voigt and Reuss B of one state file (probes, seconds);
    ``forces``: also the normal forces of the backbone contacts (f/<f>) for P(f)."""
    from openmm_gran.analysis import measures
    from probes._load import load_state
    from probes.estimates import reuss_formula, voigt_formula
    from probes.moduli import compute_moduli
    from probes.network import contact_network

    state = load_state(str(path))
    s = measures.summary(state)
    net = contact_network(state)
    m = compute_moduli(net)
    row = dict(
        file=Path(path).name,
        pressure=float(net.pressure()),
        phi=s["phi"],
        z=s["z"],
        z_star=s["z_star"],
        x0=s["x0"],
        Z13=s["Z_1_3"],
        Z2=s["Z_2"],
        Zt53=s["Z_tilde_5_3"],
        B=float(m["bulk_modulus"]),
        G=float(m["shear_modulus"]),
        frictional=bool(net.frictional),
        Et=float(net.young_modulus / (1 - net.poisson_ratio**2)),
    )
    if net.frictional:
        row.update(BV=voigt_formula(net)["B_voigt_eq23"], BR=reuss_formula(net)["B_reuss_eq32"])
    else:
        row.update(BV=math.nan, BR=math.nan)
    if forces:
        fn = net.fn[net.active]
        row["f"] = (fn / fn.mean()).tolist()
    return row


def _level_files(root, tag):
    """The level states of a cycle in the order of the path (level index)."""
    files = (root / NAME / "levels" / tag).glob("level-*.h5")
    return sorted(files, key=lambda f: int(f.name.split("-")[1]))


def collect(spec: dict, root: Path) -> tuple[list[dict], list[dict]]:
    """Rows of every state of the cycles and A0 (path order), and of the D assemblies."""
    r = spec["reproduction"]
    rows = []
    for seed in r["seeds"]:
        for family, label, _recipe, _extra, p, _pmax, _unload in chains(spec):
            tag = _tag(label, p, seed, r["grains"])
            first = root / "states" / f"{tag}.h5"
            files = ([first] if first.exists() else []) + _level_files(root, tag)
            for k, f in enumerate(files):
                row = measure_state(f, forces=family == "frictionless")
                branch = "start" if k == 0 else ("up" if "-up-" in f.name else "down")
                row.update(family=family, recipe=label, seed=seed, order=k, branch=branch)
                rows.append(row)
    return rows, _collect_d(spec, root)


def _collect_d(spec, root):
    from openmm_gran.analysis import measures
    from openmm_gran.files.state_file import load_state

    d = spec.get("d_causes")
    if not d:
        return []
    out, only = [], d.get("variant_seeds") or {}
    for name, extra in d_variants(spec):
        for seed in only.get(name, d["seeds"]):
            f = (
                root
                / NAME
                / "d_causes"
                / f"D-{name}-P{float(d['pressure']):g}-s{seed}-N{d['grains']}.h5"
            )
            if f.exists():
                s = measures.summary(load_state(str(f)))
                out.append(
                    dict(
                        variant=name,
                        options=" ".join(extra),
                        seed=seed,
                        phi=s["phi"],
                        z=s["z"],
                        z_star=s["z_star"],
                        x0=s["x0"],
                    )
                )
    return out


def _verdict(q, rule, note=""):
    lo, hi = RULES[rule]
    m = q["mean"]
    q["rule"] = [lo, hi]
    q["verdict"] = (
        "not run" if not np.isfinite(m) else "agrees" if lo <= m <= hi else "disagrees"
    ) + (f" ({note})" if note else "")
    return q


def _paths(rows, recipe):
    """{seed: rows of one cycle in path order}."""
    out = {}
    for x in rows:
        if x["recipe"] == recipe:
            out.setdefault(x["seed"], []).append(x)
    return {s: sorted(v, key=lambda x: x["order"]) for s, v in out.items()}


def _loglog_slope(path, key):
    up = [x for x in path if x["branch"] in ("start", "up") and x[key] > 0]
    if len(up) < 2 or np.ptp([x["pressure"] for x in up]) == 0:
        return math.nan
    return float(
        np.polyfit(np.log([x["pressure"] for x in up]), np.log([x[key] for x in up]), 1)[0]
    )


def cycle_quantities(rows: list[dict], pmax: float) -> dict:
    """The quantities of Figs. 5, 6, 11, 12 and of the moments, from the cycle rows."""
    q, short = {}, pmax < PUBLISHED_100MPA * 0.99
    for rec in "ABCD":
        paths = _paths(rows, rec)
        if not paths:
            continue
        full = {s: p for s, p in paths.items() if p[-1]["branch"] == "down"}
        top = [max(p, key=lambda x: x["pressure"])["phi"] - p[0]["phi"] for p in paths.values()]
        q[f"phi_rise_{rec}"] = _verdict(_stats(top), "phi_rise")
        if short:
            q[f"phi_rise_{rec}"]["verdict"] = (
                f"not comparable (the cycle stops at {pmax / 1e6:g} MPa, published: to 100 MPa)"
            )
        q[f"phi_irrev_{rec}"] = _verdict(
            _stats([p[-1]["phi"] - p[0]["phi"] for p in full.values()]), "phi_irrev"
        )
        rule = "zstar_change_high" if rec in "AB" else "zstar_change_low"
        q[f"zstar_change_{rec}"] = _verdict(
            _stats([p[-1]["z_star"] - p[0]["z_star"] for p in full.values()]), rule
        )
        if rec in "ACD":
            key = "slope_B_A" if rec == "A" else None
            sl = _stats([_loglog_slope(p, "B") for p in paths.values()])
            q[f"slope_B_{rec}"] = _verdict(sl, key) if key else dict(sl, verdict="supplementary")
        if rec == "A":
            q["slope_G_A"] = dict(
                _stats([_loglog_slope(p, "G") for p in paths.values()]), verdict="supplementary"
            )
        if rec == "B":
            q["B_phi"] = _verdict(_stats([p[0]["phi"] for p in paths.values()]), "B_phi")
            q["B_z"] = _verdict(_stats([p[0]["z"] for p in paths.values()]), "B_z")
    _gaps(q, rows)
    _moduli_quantities(q, rows)
    return q


def _gaps(q, rows):
    a, c = _paths(rows, "A"), _paths(rows, "C")
    seeds = [s for s in a if s in c and a[s][-1]["branch"] == c[s][-1]["branch"] == "down"]
    if not seeds:
        return
    before = [a[s][0]["phi"] - c[s][0]["phi"] for s in seeds]
    after = [a[s][-1]["phi"] - c[s][-1]["phi"] for s in seeds]
    q["phi_gap_AC"] = _verdict(_stats(after, before=_stats(before)), "phi_gap_AC")
    q["phi_gap_AC"]["note"] = f"before the cycle {np.mean(before):.4f}"
    q["zstar_gap_AC"] = _verdict(
        _stats([a[s][-1]["z_star"] - c[s][-1]["z_star"] for s in seeds]), "zstar_gap_AC"
    )


def _spearman(x, y):
    from scipy.stats import spearmanr

    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3 or np.ptp(x[ok]) == 0 or np.ptp(y[ok]) == 0:
        return math.nan
    return float(spearmanr(x[ok], y[ok])[0])


def _moduli_quantities(q, rows):
    fr = [x for x in rows if x["family"] == "cycle"]
    if not fr:
        return
    zs = np.array([x["z_star"] for x in fr])
    gb = np.array([x["G"] / x["B"] for x in fr])
    q["gr_vs_z"] = _verdict(dict(_stats([_spearman(zs, gb)]), points=len(fr)), "gr_vs_z")
    hi = [x for x in fr if x["recipe"] in ("A", "B")]
    q["voigt_B"] = _verdict(
        dict(
            _stats([x["BV"] / x["B"] - 1 for x in hi]),
            note=f"N counts states (A, B, every level), over "
            f"{len({x['seed'] for x in hi})} samples",
        ),
        "voigt_B",
    )
    q["reuss_B"] = _verdict(
        dict(_stats([x["BR"] / x["B"] for x in fr]), note="N counts states (every level)"),
        "reuss_B",
    )
    for key in ("voigt_B", "reuss_B"):  # "every state": the verdict on the extremes
        v, (lo, hi) = q[key]["values"], RULES[key]
        if v:
            q[key].update(smallest=min(v), largest=max(v))
            q[key]["verdict"] = "agrees" if lo <= min(v) and max(v) <= hi else "disagrees"
            q[key]["note"] += f"; from {min(v):.3g} to {max(v):.3g}"
    for key in ("Z13", "Z2", "Zt53"):
        q[key] = _verdict(
            dict(_stats([x[key] for x in fr]), note="N counts states (A-D, every level)"), key
        )


def pf_quantities(rows: list[dict]) -> dict:
    a0 = _paths(rows, "A0")
    if not a0:
        return {}
    ratio = [(p[-1]["Z2"] - 1) / (p[0]["Z2"] - 1) for p in a0.values() if len(p) > 1]
    return {"pf_narrowing": _verdict(_stats(ratio), "pf_narrowing")}


def d_quantities(drows: list[dict]) -> dict:
    q = {}
    base = [x for x in drows if x["variant"] == "baseline"]
    if not base:
        return q
    q["D_phi"] = _verdict(_stats([x["phi"] for x in base]), "D_phi")
    q["D_zstar"] = _verdict(_stats([x["z_star"] for x in base]), "D_zstar")
    bphi = {x["seed"]: x["phi"] for x in base}
    for v in sorted({x["variant"] for x in drows} - {"baseline"}):
        sel = [x for x in drows if x["variant"] == v]
        d = [x["phi"] - bphi[x["seed"]] for x in sel if x["seed"] in bphi]
        q[f"D_dphi_{v}"] = dict(
            _stats(d),
            verdict="diagnostic",
            options=sel[0]["options"],
            phi=_stats([x["phi"] for x in sel]),
            z_star=_stats([x["z_star"] for x in sel]),
        )
    return q


COLUMNS = [
    "family",
    "recipe",
    "seed",
    "order",
    "branch",
    "file",
    "pressure",
    "phi",
    "z",
    "z_star",
    "x0",
    "Z13",
    "Z2",
    "Zt53",
    "B",
    "G",
    "BV",
    "BR",
]


def analyse(spec: dict, root: Path, outdir: Path, pdf: bool = False) -> dict:
    rows, drows = collect(spec, root)
    write_rows(outdir / f"{NAME}.csv", COLUMNS, rows)
    write_rows(
        outdir / f"{NAME}-d_causes.csv",
        ["variant", "options", "seed", "phi", "z", "z_star", "x0"],
        drows,
        extrasaction="raise",
    )
    c = spec.get("cycle") or {}
    q = cycle_quantities(rows, float(c.get("max_pressure", PUBLISHED_100MPA)))
    q.update(pf_quantities(rows))
    q.update(d_quantities(drows))
    for suffix in ["png"] + (["pdf"] if pdf else []):
        figure(rows, drows, outdir / f"{NAME}.{suffix}")
    for x in rows:
        x.pop("f", None)
    return dict(quantities=q, states=rows, d_causes=drows)


COLORS = dict(A="C0", B="C2", C="C1", D="C3", A0="k")


def _cycle_panel(ax, rows, key, ylabel):
    for rec in "ABCD":
        for i, path in enumerate(_paths(rows, rec).values()):
            up = [x for x in path if x["branch"] != "down"]
            down = [up[-1]] + [x for x in path if x["branch"] == "down"] if up else []
            kw = dict(color=COLORS[rec], ms=3, lw=1, alpha=0.8)
            ax.plot(
                [x["pressure"] for x in up],
                [x[key] for x in up],
                "o-",
                **kw,
                label=f"{rec} (loading)" if i == 0 else None,
            )
            ax.plot(
                [x["pressure"] for x in down],
                [x[key] for x in down],
                "s--",
                mfc="none",
                **kw,
                label=f"{rec} (unloading)" if i == 0 else None,
            )
    ax.set_xscale("log")
    ax.set_xlabel("P (Pa)")
    ax.set_ylabel(ylabel)


def _moduli_panel(ax, rows):
    for rec in "ABCD":
        sel = [x for x in rows if x["recipe"] == rec and x["branch"] != "down"]
        if sel:
            ax.loglog(
                [x["pressure"] for x in sel],
                [x["B"] for x in sel],
                "o",
                ms=3,
                color=COLORS[rec],
                label=f"B, {rec}",
            )
            ax.loglog(
                [x["pressure"] for x in sel],
                [x["G"] for x in sel],
                "^",
                ms=3,
                mfc="none",
                color=COLORS[rec],
                label=f"G, {rec}",
            )
    ps = np.array(sorted(x["pressure"] for x in rows if x["family"] == "cycle"))
    if len(ps):
        b0 = np.median(
            [x["B"] for x in rows if x["recipe"] == "A" and x["branch"] == "start"] or [1e8]
        )
        ax.loglog(
            ps[[0, -1]],
            1.3 * b0 * (ps[[0, -1]] / ps[0]) ** (1 / 3),
            "k:",
            label="slope 1/3 (Eq. 22)",
        )
    ax.set_xlabel("P (Pa)")
    ax.set_ylabel("B, G (Pa)")
    ax.set_title("moduli, loading branch (Fig. 11)", fontsize=8)


def _reduced_panel(ax, rows, key, voigt):
    for rec in "ABCD":
        sel = [x for x in rows if x["recipe"] == rec]
        if not sel:
            continue
        zp = [(x["z"] * x["phi"]) ** (2 / 3) for x in sel]

        def red(x, v):
            return v / (x["Et"] ** (2 / 3) * x["pressure"] ** (1 / 3))

        ax.plot(zp, [red(x, x[key]) for x in sel], "o", ms=3, color=COLORS[rec], label=rec)
        if voigt:
            ax.plot(
                zp,
                [red(x, x["BV"]) for x in sel],
                ".",
                ms=3,
                color=COLORS[rec],
                alpha=0.5,
                label=f"Voigt, {rec}" if rec == "A" else None,
            )
    ax.set_xlabel("(zΦ)^(2/3)")
    name = "b_r = B" if key == "B" else "g_r = G"
    ax.set_ylabel(f"{name}/(Ẽ^(2/3) P^(1/3))")
    ax.set_title(
        f"reduced {'bulk' if key == 'B' else 'shear'} modulus (Fig. 12)"
        + (", small dots: Voigt Eq. 23" if voigt else ""),
        fontsize=8,
    )


def _moments_panel(ax, rows):
    fr = [x for x in rows if x["family"] == "cycle"]
    for key, band, mk, lab in (
        ("Z13", (0.92, 0.96), "o", "Z(1/3)"),
        ("Z2", (1.45, 1.65), "s", "Z(2)"),
        ("Zt53", (1.1, 1.4), "^", "Z̃(5/3)"),
    ):
        c = {"Z13": "C0", "Z2": "C1", "Zt53": "C2"}[key]
        ax.axhspan(*band, color=c, alpha=0.15)
        ax.plot(
            [x["pressure"] for x in fr],
            [x[key] for x in fr],
            mk,
            ms=3,
            color=c,
            label=f"{lab} (band: published)",
        )
    ax.set_xscale("log")
    ax.set_xlabel("P (Pa)")
    ax.set_ylabel("reduced moment (–)")
    ax.set_title("force moments, A–D every level (sect. 3.2)", fontsize=8)


def _pf_panel(ax, rows):
    a0 = [x for x in rows if x["recipe"] == "A0" and "f" in x]
    if not a0:
        ax.set_visible(False)
        return
    ps = sorted({round(x["pressure"], -2) for x in a0})
    lo, hi = min(x["pressure"] for x in a0), max(x["pressure"] for x in a0)
    for p, ls in ((lo, "-"), (hi, "--")):
        f = np.concatenate([x["f"] for x in a0 if abs(x["pressure"] / p - 1) < 0.2])
        ax.hist(
            f,
            bins=30,
            range=(0, 4),
            density=True,
            histtype="step",
            ls=ls,
            lw=1.5,
            label=f"P ≈ {p:.3g} Pa ({len(f)} contacts)",
        )
    ax.set_xlabel("f = F_N/⟨F_N⟩")
    ax.set_ylabel("P(f)")
    ax.set_title(f"A0 (frictionless): P(f), {len(ps)} levels run", fontsize=8)


def _d_panel(ax, drows):
    if not drows:
        ax.set_visible(False)
        return
    names = list(dict.fromkeys(x["variant"] for x in drows))
    for i, v in enumerate(names):
        sel = [x for x in drows if x["variant"] == v]
        ax.plot([i] * len(sel), [x["phi"] for x in sel], "o", color="C3", ms=4)
        ax.plot([i - 0.2, i + 0.2], [np.mean([x["phi"] for x in sel])] * 2, "k-")
    ax.axhline(0.593, color="C0", lw=1.5, label="Agnolin & Roux 2007: Φ ≃ 0.593")
    ax.set_xticks(range(len(names)), names, fontsize=7)
    ax.set_ylabel("Φ of recipe D")
    ax.set_title("recipe D at 10 kPa, one change at a time (dots: seeds; bars: means)", fontsize=8)


def figure(rows: list[dict], drows: list[dict], path: str | Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 4, figsize=(15, 7))
    _cycle_panel(ax[0, 0], rows, "phi", "Φ")
    ax[0, 0].axhspan(0.625, 0.628, color="C2", alpha=0.25, label="published Φ_B 0.625–0.628")
    ax[0, 0].set_title("Φ on the isotropic cycle (Fig. 5 left)", fontsize=8)
    _cycle_panel(ax[0, 1], rows, "z_star", "z*")
    ax[0, 1].axhline(5.8, color="C2", ls=":", label="published z_B ≃ 5.8")
    ax[0, 1].set_title("z* on the cycle (Fig. 6 left)", fontsize=8)
    _moduli_panel(ax[0, 2], rows)
    _moments_panel(ax[0, 3], rows)
    _reduced_panel(ax[1, 0], rows, "B", True)
    _reduced_panel(ax[1, 1], rows, "G", False)
    _pf_panel(ax[1, 2], rows)
    _d_panel(ax[1, 3], drows)
    for a in ax.flat:
        if a.get_visible():
            a.legend(fontsize=6)
    n = len({x["seed"] for x in rows})
    fig.suptitle(
        f"Isotropic compression cycles of A–D ({n} samples), as [Roux-review] "
        "sect. 3.1–3.2, Figs. 5, 6, 11, 12; published values drawn in "
        "(bands, lines); recipe D against Agnolin & Roux 2007",
        fontsize=9,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    fig.savefig(path, dpi=65)
    plt.close(fig)
