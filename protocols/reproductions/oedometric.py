"""Reproduction ``oedometric``: oedometric compression of the six states DHi, DHo, DLi, DLo,
LLi, LLo up to σ1 = 30 MPa and back ([Roux-review] sect. 3.1-3.2 and 4: Figs. 1, 3, 4, 7,
13, 16; issue 20 item 6(b), issue 24 group 5). Run by ``python -m protocols.reproduce
oedometric`` (:mod:`protocols.reproduce`).

Steps (cached ``python -m protocols.*`` commands), per seed and state: the assembly at
``pressure`` by recipe A (DH), C (DL) or D (LL), its gas compressed isotropically ("i") or
oedometrically ("o", ``--gas-compression oedometric``); then the oedometric cycle
(:mod:`protocols.oedometric`: lateral lengths fixed, σzz raised by ``factor`` up to
``max_axial_stress`` and back to the start, each level equilibrated and saved). The symmetry
axis, [Roux-review]'s direction 1, is z here.

Measured on the assembled state and every level (seconds each, here): σ1 = σzz and
K0 = (σxx + σyy)/(2 σzz) of the contact stress, z, x0, z*, Φ, e, the fabric c~2 = <n_z²> - 1/3
and the force anisotropy f~2 (Eqs. 16, 19; :func:`openmm_gran.analysis.measures.summary`, backbone
contacts), K0 from them by Eq. 20 (:func:`openmm_gran.analysis.measures.k0_estimate`, the
first-order form (2 - 3s)/(2 + 6s), s = c~2 + f~2; the transcript prints 2 + 3s in the
denominator, both are in the CSV), the moduli C of the backbone network
(:func:`probes.moduli.compute_moduli`) about z (:func:`probes.moduli.transversely_isotropic`:
C11 = C_zz, C22 = C_xx,yy, C44 the shear in the xy plane, C55 the axial-transverse shears),
and the affine (Voigt) estimate C^V of the same network (``C_voigt`` of
:func:`probes.estimates.estimates`), whence C44^V/C44 and the bulk modulus of Eq. 11.

The quantities and their verdict tolerances (:data:`TOL`, decided before the runs) are in
:data:`LABELS` and docs/REPRODUCTIONS.md (group 5).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from protocols.reproductions.steps import Step, write_rows
from protocols.reproductions.steps import sample_stats as _stats
from protocols.reproductions.steps import tolerance_args as _tol

#: state name -> recipe (DH: dense, high coordination; DL: dense, low; LL: loose, low)
RECIPE = {"DH": "A", "DL": "C", "LL": "D"}
STATES = ("DHi", "DHo", "DLi", "DLo", "LLi", "LLo")
#: states of small initial stress anisotropy, whose K0 exceeds 1 on unloading
#: ([Roux-review] sect. 3.2: "DHo, as well as initially isotropic systems DHi, DLi, LLi")
K0_ABOVE_1 = ("DHi", "DHo", "DLi", "LLi")
#: verdict tolerances, decided before the runs (docs/REPRODUCTIONS.md, group 5)
TOL = dict(k0_max=0.25, eq20_rel=0.10, c44v_rel=0.30, c11c22_abs=0.5, phi_abs=0.005, zstar_abs=0.2)
PUBLISHED = dict(k0_max=1.5, eq20_rel=0.0, c44v=3.5, c11c22=2.0)

LABELS = {
    "k0_unload_max": (
        "largest K0 on unloading, DHo, DHi, DLi, LLi (mean of the states' maxima)",
        "> 1, up to about 1.5 ([Roux-review] sect. 3.2, Fig. 7)",
    ),
    "k0_unload_max_top": (
        "largest K0 on unloading over those states",
        "about 1.5 ([Roux-review] sect. 3.2, Fig. 7)",
    ),
    "eq20_error": (
        "relative deviation of K0 from Eq. 20 (absolute value), all levels and states",
        "small: K0 'in good approximation' ([Roux-review] Eq. 20, Fig. 4)",
    ),
    "eq20_error_normal": (
        "(suppl.) the same against K0 of the normal forces alone",
        "Eq. 20 ignores the tangential forces ([Roux-review] sect. 3.2)",
    ),
    "c44v_max": (
        "largest C44^V/C44 (state, level)",
        "3.5, in DLo under low axial stress ([Roux-review] sect. 4.2, Fig. 13)",
    ),
    "c11c22_max_o": (
        "largest C11/C22 = C_zz/C_xx of the 'o' states",
        "about 2 ([Roux-review] sect. 5 on Fig. 21, 'compare with Fig. 16')",
    ),
    "dh_z_not_monotonic": (
        "DHi, DHo: largest drop of z between successive loading levels",
        "> 0: z 'does not increase monotonically' ([Roux-review] sect. 3.2, Fig. 1)",
    ),
    "o_minus_i_phi": (
        "Φ(o) - Φ(i) of the assembled states, per type",
        "≈ 0: 'does not significantly affect the density' ([Roux-review] sect. 3.1)",
    ),
    "o_minus_i_zstar": (
        "z*(o) - z*(i) of the assembled states, per type",
        "≈ 0: nor 'the coordination number' ([Roux-review] sect. 3.1)",
    ),
}


def _tag(state, p, seed, n):
    return f"{state}-P{p:g}-s{seed}-N{n}"


def _states(r):
    from protocols.reproductions.steps import SpecError

    states = r.get("states", list(STATES))
    bad = [s for s in states if s not in STATES]
    if bad or not states:
        raise SpecError(f"states must be among {', '.join(STATES)}, got {bad or states}")
    return states


def plan(spec: dict) -> list[Step]:
    from protocols.reproductions.steps import SpecError

    r = spec["reproduction"]
    p, smax = float(r.get("pressure", 1e4)), float(r.get("max_axial_stress", 3e7))
    if not 0 < p < smax:
        raise SpecError(f"needs 0 < pressure ({p:g} Pa) < max_axial_stress ({smax:g} Pa)")
    factor = float(r.get("factor", 10.0))
    if not factor > 1:
        raise SpecError(f"factor must be > 1, got {factor:g}")
    n, plat, steps = r["grains"], r.get("platform", "auto"), []
    for seed in r["seeds"]:
        for st in _states(r):
            tag = _tag(st, p, seed, n)
            state = f"states/oed-{tag}.h5"
            gas = "oedometric" if st.endswith("o") else "isotropic"
            steps.append(
                Step(
                    f"assemble-oed-{tag}",
                    "protocols.assemble",
                    [
                        "--recipe",
                        RECIPE[st[:2]],
                        "--grains",
                        str(n),
                        "--pressure",
                        f"{p:g}",
                        "--seed",
                        str(seed),
                        "--gas-compression",
                        gas,
                        "--inertial-number",
                        f"{r.get('assembly_inertial_number', 1e-3):g}",
                        "--platform",
                        plat,
                        *_tol(r),
                        "--out",
                        state,
                        "--table",
                        f"states/oed-{tag}.csv",
                    ],
                    [state, f"states/oed-{tag}.csv"],
                )
            )
            table = f"oedometric/levels/{tag}.csv"
            steps.append(
                Step(
                    f"oedometric-{tag}",
                    "protocols.oedometric",
                    [
                        state,
                        "--max-axial-stress",
                        f"{smax:g}",
                        "--factor",
                        f"{factor:g}",
                        "--inertial-number",
                        f"{r.get('compression_inertial_number', 1e-3):g}",
                        "--platform",
                        plat,
                        *_tol(r),
                        "--checkpoint-every",
                        "0",
                        "--out",
                        f"oedometric/levels/{tag}",
                        "--table",
                        table,
                    ],
                    [table, f"oedometric/levels/{tag}"],
                )
            )
    return steps


def measure_state(path: str | Path) -> dict:
    """The measures of one state file (module doc)."""
    from openmm_gran.analysis import measures
    from probes._load import load_state
    from probes.estimates import estimates
    from probes.moduli import compute_moduli, transversely_isotropic
    from probes.network import contact_network

    state = load_state(str(path))
    s = measures.summary(state, axis=2)
    cn = measures.contact_network(state)
    sig = np.diag(measures.network_stress(cn))
    # the stress of the normal forces alone: Eq. 20 ignores the tangential forces
    sn = np.diag(np.einsum("c,ca,cb->ab", cn.normal_force, cn.normal, cn.branch))
    net = contact_network(state)
    m = compute_moduli(net, axis=2)
    ti = transversely_isotropic(np.array(m["C"]), 2)
    tv = transversely_isotropic(np.array(estimates(net)["C_voigt"]), 2)
    c2f2 = s["c2"] + s["f2"]
    return dict(
        file=Path(path).name,
        sigma1=float(sig[2]),
        sigma_xx=float(sig[0]),
        sigma_yy=float(sig[1]),
        k0=float((sig[0] + sig[1]) / (2 * sig[2])),
        k0_normal=float((sn[0] + sn[1]) / (2 * sn[2])),
        phi=s["phi"],
        e=s["e"],
        z=s["z"],
        x0=s["x0"],
        z_star=s["z_star"],
        c2=s["c2"],
        A2=s["A2"],
        A4=s["A4"],
        f2=s["f2"],
        k0_eq20=s["k0_estimate"],
        k0_eq20_printed=float((2 - 3 * c2f2) / (2 + 3 * c2f2)),
        C11=ti["C11"],
        C12=ti["C12"],
        C22=ti["C22"],
        C23=ti["C23"],
        C44=ti["C44"],
        C55=ti["C55"],
        C44_voigt=tv["C44"],
        C11_voigt=tv["C11"],
        C22_voigt=tv["C22"],
        c11_c22=ti["C11"] / ti["C22"],
        c55_c44=ti["C55"] / ti["C44"],
        c44v_c44=tv["C44"] / ti["C44"],
        B_eq11=m.get("bulk_modulus_eq11", math.nan),
        zero_modes=m["zero_modes"],
    )


COLUMNS = [
    "state",
    "seed",
    "level",
    "branch",
    "file",
    "sigma1",
    "sigma_xx",
    "sigma_yy",
    "k0",
    "k0_normal",
    "k0_eq20",
    "k0_eq20_printed",
    "phi",
    "e",
    "z",
    "x0",
    "z_star",
    "c2",
    "A2",
    "A4",
    "f2",
    "C11",
    "C12",
    "C22",
    "C23",
    "C44",
    "C55",
    "C11_voigt",
    "C22_voigt",
    "C44_voigt",
    "c11_c22",
    "c55_c44",
    "c44v_c44",
    "B_eq11",
    "zero_modes",
]


def _level_files(root, tag):
    """(level index, branch, path): the assembled state, then the saved levels in order."""
    out = [(0, "assembled", root / "states" / f"oed-{tag}.h5")]
    for f in sorted((root / "oedometric" / "levels" / tag).glob("level-*.h5")):
        k, branch = f.stem.split("-")[1:3]
        out.append((int(k) + 1, "loading" if branch == "up" else "unloading", f))
    return out


def collect(spec: dict, root: Path) -> list[dict]:
    r = spec["reproduction"]
    p, rows = float(r.get("pressure", 1e4)), []
    for seed in r["seeds"]:
        for st in _states(r):
            tag = _tag(st, p, seed, r["grains"])
            if not (root / "states" / f"oed-{tag}.h5").exists():
                continue
            for k, branch, f in _level_files(root, tag):
                row = measure_state(f)
                row.update(state=st, seed=seed, level=k, branch=branch)
                rows.append(row)
    return rows


def _per_sample(rows, fn, states):
    """{state: [fn(rows of one sample) for each seed]} over the samples present."""
    out = {}
    for st in states:
        for seed in sorted({x["seed"] for x in rows}):
            sel = [x for x in rows if x["state"] == st and x["seed"] == seed]
            if sel:
                out.setdefault(st, []).append(fn(sel))
    return out


def _loading(sel):
    return [x for x in sel if x["branch"] in ("assembled", "loading")]


def _unloading(sel):
    return [x for x in sel if x["branch"] == "unloading"]


def k0_quantities(rows: list[dict]) -> dict:
    """K0 on unloading (largest per sample) for the states of small initial anisotropy,
    and the agreement of Eq. 20 with the measured K0 over every level."""
    q = {}
    per = _per_sample(
        rows, lambda s: max([x["k0"] for x in _unloading(s)], default=math.nan), K0_ABOVE_1
    )
    means = {st: _stats(v) for st, v in per.items()}
    if means:
        m = _stats([v["mean"] for v in means.values()])
        q["k0_unload_max"] = dict(**m, per_state=means, published=1.0, verdict=_verdict_k0(means))
        top = max(means.values(), key=lambda v: v["mean"] if np.isfinite(v["mean"]) else -1)
        q["k0_unload_max_top"] = dict(
            **top,
            state=[s for s, v in means.items() if v is top][0],
            published=PUBLISHED["k0_max"],
            tolerance=TOL["k0_max"],
            verdict=_verdict(top["mean"], PUBLISHED["k0_max"], TOL["k0_max"]),
        )
    err = [abs(x["k0_eq20"] - x["k0"]) / x["k0"] for x in rows if x["k0"] > 0]
    if err:
        e = _stats(err)
        e["note"] = (
            f"{len(rows)} states over {len({(x['state'], x['seed']) for x in rows})} "
            "samples; N counts states"
        )
        q["eq20_error"] = dict(
            **e,
            published=0.0,
            tolerance=TOL["eq20_rel"],
            verdict="agrees" if e["mean"] <= TOL["eq20_rel"] else "disagrees",
        )
        en = _stats(
            [
                abs(x["k0_eq20"] - x["k0_normal"]) / x["k0_normal"]
                for x in rows
                if x["k0"] > 0 and np.isfinite(x.get("k0_normal", math.nan))
            ]
        )
        en["note"] = (
            "K0 of the normal forces' stress alone: what Eq. 20 neglects is the "
            "tangential forces' part"
        )
        q["eq20_error_normal"] = dict(**en, published=0.0, verdict="supplementary")
    return q


def _verdict_k0(means) -> str:
    vals = [v["mean"] for v in means.values()]
    if not vals or not all(np.isfinite(vals)):
        return "not measured"
    return "agrees" if all(v > 1 for v in vals) else "disagrees"


def _verdict(mean, published, tol) -> str:
    if not np.isfinite(mean):
        return "not measured"
    return "agrees" if abs(mean - published) <= tol else "disagrees"


def moduli_quantities(rows: list[dict]) -> dict:
    """C44^V/C44 (largest over states and levels, per sample) and C11/C22 of the o
    states."""
    q = {}
    ok = [x for x in rows if x["zero_modes"] == 0 and np.isfinite(x["c44v_c44"])]
    if ok:
        per = {}
        for seed in sorted({x["seed"] for x in ok}):
            sel = [x for x in ok if x["seed"] == seed]
            best = max(sel, key=lambda x: x["c44v_c44"])
            per[seed] = best
        v = _stats([b["c44v_c44"] for b in per.values()])
        where = ", ".join(f"{b['state']} at σ1 = {b['sigma1']:.3g} Pa" for b in per.values())
        tol = TOL["c44v_rel"] * PUBLISHED["c44v"]
        q["c44v_max"] = dict(
            **v,
            note=f"per sample: {where}",
            published=PUBLISHED["c44v"],
            tolerance=tol,
            verdict=_verdict(v["mean"], PUBLISHED["c44v"], tol),
        )
    o = [x for x in ok if x["state"].endswith("o")]
    if o:
        per = [
            max(x["c11_c22"] for x in o if x["seed"] == s) for s in sorted({x["seed"] for x in o})
        ]
        v = _stats(per)
        q["c11c22_max_o"] = dict(
            **v,
            published=PUBLISHED["c11c22"],
            tolerance=TOL["c11c22_abs"],
            verdict=_verdict(v["mean"], PUBLISHED["c11c22"], TOL["c11c22_abs"]),
        )
    return q


def state_quantities(rows: list[dict]) -> dict:
    """DH's z not monotonic on loading; o against i at assembly (Φ, z*)."""
    q = {}
    drops = _per_sample(
        rows,
        lambda s: max(
            [a["z"] - b["z"] for a, b in zip(_loading(s), _loading(s)[1:])], default=math.nan
        ),
        ("DHi", "DHo"),
    )
    allv = [d for v in drops.values() for d in v]
    if allv:
        v = _stats(allv)
        v["note"] = "N counts samples of DHi and DHo"
        q["dh_z_not_monotonic"] = dict(
            **v, published=0.0, verdict="agrees" if v["mean"] > 0 else "disagrees"
        )
    for key, col, tol in (
        ("o_minus_i_phi", "phi", TOL["phi_abs"]),
        ("o_minus_i_zstar", "z_star", TOL["zstar_abs"]),
    ):
        per = {}
        for t in ("DH", "DL", "LL"):
            for seed in sorted({x["seed"] for x in rows}):
                a = [
                    x[col]
                    for x in rows
                    if x["state"] == t + "o" and x["seed"] == seed and x["branch"] == "assembled"
                ]
                b = [
                    x[col]
                    for x in rows
                    if x["state"] == t + "i" and x["seed"] == seed and x["branch"] == "assembled"
                ]
                if a and b:
                    per.setdefault(t, []).append(a[0] - b[0])
        if per:
            stats = {t: _stats(v) for t, v in per.items()}
            worst = max(abs(s["mean"]) for s in stats.values())
            v = _stats([d for vals in per.values() for d in vals])
            v["note"] = (
                "per type: "
                + ", ".join(f"{t} {s['mean']:+.3g}" for t, s in stats.items())
                + "; N counts pairs"
            )
            q[key] = dict(
                **v,
                per_type=stats,
                published=0.0,
                tolerance=tol,
                verdict="agrees" if worst <= tol else "disagrees",
            )
    return q


def analyse(spec: dict, root: Path, outdir: Path, pdf: bool = False) -> dict:
    rows = collect(spec, root)
    write_rows(outdir / "oedometric.csv", COLUMNS, rows)
    quantities = {}
    if rows:
        quantities.update(state_quantities(rows))
        quantities.update(k0_quantities(rows))
        quantities.update(moduli_quantities(rows))
        figure(rows, spec, outdir / "oedometric.png")
        if pdf:
            figure(rows, spec, outdir / "oedometric.pdf")
    return dict(quantities=quantities, states=rows)


_STYLE = {
    "DHi": ("C0", "o"),
    "DHo": ("C0", "s"),
    "DLi": ("C1", "o"),
    "DLo": ("C1", "s"),
    "LLi": ("C2", "o"),
    "LLo": ("C2", "s"),
}


def _curves(ax, rows, ycol, xcol="sigma1", unload=True):
    """Mean over the samples of ``ycol`` per state and level against the mean σ1 (loading
    solid, unloading dashed); error bars: the standard deviation over the samples."""
    for st in STATES:
        sel = [x for x in rows if x["state"] == st]
        if not sel:
            continue
        color, mk = _STYLE[st]
        for branch, ls in (("loading", "-"), ("unloading", "--")):
            if branch == "unloading" and not unload:
                continue
            pts = [
                x for x in sel if (x["branch"] in ("assembled", "loading")) == (branch == "loading")
            ]
            if branch == "unloading" and pts:  # from the top of the loading branch
                top = max(x["level"] for x in sel if x["branch"] != "unloading")
                pts += [x for x in sel if x["level"] == top]
            levels = sorted({x["level"] for x in pts})
            xs = [np.mean([x[xcol] for x in pts if x["level"] == k]) for k in levels]
            ys = [[x[ycol] for x in pts if x["level"] == k] for k in levels]
            ax.errorbar(
                xs,
                [np.mean(y) for y in ys],
                yerr=[np.std(y, ddof=1) if len(y) > 1 else 0 for y in ys],
                color=color,
                marker=mk,
                ms=3,
                ls=ls,
                lw=1,
                capsize=2,
                label=st if branch == "loading" else None,
            )


def figure(rows: list[dict], spec: dict, path: str | Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 3, figsize=(11, 6.6))
    panels = [
        (ax[0, 0], "z", "coordination number z", "Fig. 1 left"),
        (ax[0, 1], "x0", "rattler fraction x0", "Fig. 1 right"),
        (ax[0, 2], "k0", "K0 = σ2/σ1", "Figs. 4, 7"),
        (ax[1, 0], "c2", "fabric c~2 = <n_z²> − 1/3", "Fig. 3"),
        (ax[1, 1], "c11_c22", "C11/C22 = C_zz/C_xx", "Fig. 16"),
    ]
    for a, col, label, where in panels:
        _curves(a, rows, col)
        a.set_xscale("log")
        a.set_xlabel("axial stress σ1 = σzz (Pa)")
        a.set_ylabel(label)
        a.set_title(f"{label} ([Roux-review] {where})", fontsize=8)
    _published(ax, rows)
    a = ax[1, 2]
    for st in STATES:
        sel = [x for x in rows if x["state"] == st and x["zero_modes"] == 0]
        if sel:
            a.plot(
                [x["z_star"] for x in sel],
                [x["c44v_c44"] for x in sel],
                _STYLE[st][1],
                color=_STYLE[st][0],
                ms=3,
                label=st,
            )
    a.axhline(PUBLISHED["c44v"], color="C3", lw=1.2, label="published max 3.5 (DLo, low σ1)")
    a.set_xlabel("z* (backbone coordination)")
    a.set_ylabel("C44^V / C44")
    a.set_title("C44^V/C44 against z* ([Roux-review] Fig. 13 right)", fontsize=8)
    for a in ax.flat:
        a.legend(fontsize=6, ncol=2)
    r = spec["reproduction"]
    fig.suptitle(
        f"Oedometric compression to {float(r.get('max_axial_stress', 3e7)):.3g} Pa "
        f"and back, {r['grains']} grains, {len({x['seed'] for x in rows})} seed(s): "
        "mean ± std over "
        "the samples; solid: loading, dashed: unloading; red: published values "
        "([Roux-review] sect. 3-4)",
        fontsize=8,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    fig.savefig(path, dpi=60)
    plt.close(fig)


def _published(ax, rows):
    """The published values the text of [Roux-review] gives, drawn in: z* ≈ 6 (DH) and
    ≈ 4.6 (DL, LL), x0 ≈ 10 % (poorly coordinated) at low stress (sect. 3.1); K0 up to
    about 1.5 on unloading (sect. 3.2); C11/C22 up to about 2 (sect. 5 on Figs. 16, 21);
    and, dotted, K0 from Eq. 20 of the measured c~2, f~2 (Fig. 4)."""
    lo = min(x["sigma1"] for x in rows)
    ax[0, 0].plot(
        [lo, lo],
        [6.0, 4.6],
        "r*",
        ms=8,
        label="published z* (not z) ≈ 6 (DH), 4.6 (DL, LL), sect. 3.1",
    )
    ax[0, 1].plot([lo], [0.10], "r*", ms=8, label="x0 ≈ 10 % (DL, LL)")
    ax[0, 2].axhline(1.5, color="C3", lw=1.2, label="published: up to ≈ 1.5 (unloading)")
    ax[0, 2].axhline(1.0, color="k", lw=0.5)
    _curves_eq20(ax[0, 2], rows)
    ax[1, 1].axhline(PUBLISHED["c11c22"], color="C3", lw=1.2, label="published: up to ≈ 2")


def _curves_eq20(a, rows):
    for st in STATES:
        sel = sorted(
            [x for x in rows if x["state"] == st and x["seed"] == rows[0]["seed"]],
            key=lambda x: x["level"],
        )
        if sel:
            a.plot(
                [x["sigma1"] for x in sel],
                [x["k0_eq20"] for x in sel],
                ":",
                color=_STYLE[st][0],
                lw=1,
            )
    a.plot([], [], "k:", label="Eq. 20 from c~2, f~2 (1st seed)")
