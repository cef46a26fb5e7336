"""Reproduction ``ga-zstar``: the reduced shear modulus g_a against z* (frictionless) and
z** (frictional C, D) ([Roux-review] Fig. 14 and Eqs. 33-35; [Roux-lectures-1], the slide
"G has anomalous scaling with pressure"). Run by ``python -m protocols.reproduce ga-zstar``
(:mod:`protocols.reproduce`).

Steps (cached ``python -m protocols.*`` commands), per seed: a frictionless packing
(recipe A with final friction 0, ``[frictionless]``) and frictional packings (recipes C, D,
``[frictional]``) assembled at their pressure, each taken up an isotropic compression
(:mod:`protocols.isotropic`, loading branch only) by factors sqrt(10) to ``max_pressure``.
The assembled state and every level are then analysed here (seconds): the shear modulus G
of the backbone network (:func:`probes.moduli.compute_moduli`, the state's contact model:
K_T = 0 without friction), z*, x0, x2, z** = z* + 2 x2/(3(1 - x0)) (Eq. 34) and

    g_a = G z^(1/3) / (Ẽ^(2/3) P^(1/3) Z(1/3) (1 - x0) Φ^(2/3))

the definition of [Roux-lectures-1] (:func:`probes.indeterminacy.reduced_shear_modulus_lectures`;
z = contacts per grain, Ẽ = E/(1 - ν²), Z(1/3) = <F_N^(1/3)>/<F_N>^(1/3)), with the
normalisation of ``probes.indeterminacy`` (G a/(Φ <K_N>)) beside it. Fitted: the line
g_a = c (z* - z0) through the frictionless states, and through the frictional ones against
z**, per seed; the published z0 are 6 and 4.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from protocols.reproductions.steps import Step, assemble_step, write_rows
from protocols.reproductions.steps import sample_stats as _stats
from protocols.reproductions.steps import tolerance_args as _tol

LABELS = {
    "z0_frictionless": (
        "frictionless: z* where the fitted g_a vanishes",
        "6 ([Roux-review] Fig. 14 left, Eq. 33; [Roux-lectures-1])",
    ),
    "z0_frictional": (
        "frictional C, D: z** where the fitted g_a vanishes",
        "4 ([Roux-review] Fig. 14 right, Eqs. 34-35)",
    ),
}
PUBLISHED = dict(frictionless=6.0, frictional=4.0)
#: verdict tolerances on z0 (decided before the runs): see docs/REPRODUCTIONS.md
TOLERANCE = dict(frictionless=0.1, frictional=0.3)


def _tag(label, p, seed, n):
    return f"{label}-P{p:g}-s{seed}-N{n}"


def _chains(spec):
    """(family, label, recipe, extra assembly options, pressure, max_pressure) per packing."""
    out = []
    f = spec.get("frictionless")
    if f:
        out.append(
            (
                "frictionless",
                f.get("recipe", "A") + "0",
                f.get("recipe", "A"),
                ["--friction", "0"],
                float(f["pressure"]),
                float(f["max_pressure"]),
            )
        )
    g = spec.get("frictional")
    if g:
        for rec in g.get("recipes", ["C", "D"]):
            out.append(("frictional", rec, rec, [], float(g["pressure"]), float(g["max_pressure"])))
    return out


def plan(spec: dict) -> list[Step]:
    from protocols.reproductions.steps import SpecError

    r = spec["reproduction"]
    chains = _chains(spec)
    if not chains:
        raise SpecError("needs [frictionless] and/or [frictional]")
    for family, _label, recipe, _extra, p, pmax in chains:
        if recipe not in "ABCD" or len(recipe) != 1:
            raise SpecError(f"[{family}] recipe {recipe!r} is not one of A, B, C, D")
        if not 0 < p < pmax:
            raise SpecError(
                f"[{family}] needs 0 < pressure ({p:g} Pa) < max_pressure ({pmax:g} Pa)"
            )
    n, steps = r["grains"], []
    for seed in r["seeds"]:
        for _family, label, recipe, extra, p, pmax in chains:
            tag = _tag(label, p, seed, n)
            state = f"states/{tag}.h5"
            steps.append(assemble_step(f"assemble-{tag}", r, recipe, p, seed, state, extra))
            table = f"ga-zstar/levels/{tag}.csv"
            steps.append(
                Step(
                    f"isotropic-{tag}",
                    "protocols.isotropic",
                    [
                        state,
                        "--max-pressure",
                        f"{pmax:g}",
                        "--no-unload",
                        "--inertial-number",
                        f"{r.get('compression_inertial_number', 1e-3):g}",
                        "--platform",
                        r.get("platform", "auto"),
                        *_tol(r),
                        "--checkpoint-every",
                        "0",
                        "--out",
                        f"ga-zstar/levels/{tag}",
                        "--table",
                        table,
                    ],
                    [table, f"ga-zstar/levels/{tag}"],
                )
            )
    return steps


def measure_state(path: str | Path) -> dict:
    """G, the coordinations and both normalisations of g_a of one state file."""
    from probes._load import load_state
    from probes.indeterminacy import reduced_shear_modulus, reduced_shear_modulus_lectures
    from probes.moduli import compute_moduli
    from probes.network import contact_network

    net = contact_network(load_state(str(path)))
    m = compute_moduli(net)
    s = net.summary()
    G = float(m["shear_modulus"])
    zss = s.get(
        "corrected_coordination_zss",
        s["backbone_coordination"]
        + 2 * s["two_coordinated_fraction"] / (3 * (1 - s["rattler_fraction"])),
    )
    return dict(
        file=Path(path).name,
        pressure=net.pressure(),
        phi=float(net.solid_fraction),
        z=s["coordination"],
        z_star=s["backbone_coordination"],
        x0=s["rattler_fraction"],
        x2=s["two_coordinated_fraction"],
        z_ss=float(zss),
        G=G,
        g_a=reduced_shear_modulus_lectures(net, G),
        g_a_probes=reduced_shear_modulus(net, G),
        frictional=bool(net.frictional),
    )


def _fit(x, y):
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 2 or np.ptp(x[ok]) == 0:
        return dict(slope=math.nan, z0=math.nan)
    c, b = np.polyfit(x[ok], y[ok], 1)
    return dict(slope=float(c), z0=float(-b / c))


def analyse(spec: dict, root: Path, outdir: Path, pdf: bool = False) -> dict:
    r = spec["reproduction"]
    n = r["grains"]
    rows = []
    for seed in r["seeds"]:
        for family, label, _recipe, _extra, p, _pmax in _chains(spec):
            tag = _tag(label, p, seed, n)
            files = [root / "states" / f"{tag}.h5"]
            files += sorted((root / "ga-zstar" / "levels" / tag).glob("level-*-up-*.h5"))
            for f in files:
                row = measure_state(f)
                row.update(family=family, recipe=label, seed=seed)
                rows.append(row)
    cols = [
        "family",
        "recipe",
        "seed",
        "file",
        "pressure",
        "phi",
        "z",
        "z_star",
        "x0",
        "x2",
        "z_ss",
        "G",
        "g_a",
        "g_a_probes",
    ]
    write_rows(outdir / "ga-zstar.csv", cols, rows)
    quantities = {}
    for family, xkey in (("frictionless", "z_star"), ("frictional", "z_ss")):
        fits = {}
        for seed in r["seeds"]:
            sel = [x for x in rows if x["family"] == family and x["seed"] == seed]
            if sel:
                fits[seed] = _fit([x[xkey] for x in sel], [x["g_a"] for x in sel])
        if not fits:
            continue
        z0 = _stats([f["z0"] for f in fits.values()])
        pub, tol = PUBLISHED[family], TOLERANCE[family]
        verdict = (
            "agrees" if np.isfinite(z0["mean"]) and abs(z0["mean"] - pub) <= tol else "disagrees"
        )
        sel = [x for x in rows if x["family"] == family]
        quantities[f"z0_{family}"] = dict(
            **z0,
            published=pub,
            tolerance=tol,
            verdict=verdict,
            per_seed_fit=fits,
            samples=len(r["seeds"]),
            points=len(sel),
            x=xkey,
            x_range=[float(min(x[xkey] for x in sel)), float(max(x[xkey] for x in sel))],
            g_a_range=[float(min(x["g_a"] for x in sel)), float(max(x["g_a"] for x in sel))],
        )
    figure(rows, quantities, outdir / "ga-zstar.png")
    if pdf:
        figure(rows, quantities, outdir / "ga-zstar.pdf")
    return dict(quantities=quantities, states=rows)


def figure(rows: list[dict], quantities: dict, path: str | Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.8))
    for ax, family, xkey, xlabel, pub in (
        (axes[0], "frictionless", "z_star", "z*", 6.0),
        (axes[1], "frictional", "z_ss", "z** = z* + 2x₂/(3(1−x₀))", 4.0),
    ):
        sel = [x for x in rows if x["family"] == family]
        for rec, mk in zip(sorted({x["recipe"] for x in sel}), "osd^v"):
            pts = [x for x in sel if x["recipe"] == rec]
            ax.plot([x[xkey] for x in pts], [x["g_a"] for x in pts], mk, ms=4, label=rec, alpha=0.8)
        q = quantities.get(f"z0_{family}")
        if q and np.isfinite(q["mean"]):
            xs = np.array([min(pub, q["mean"]) - 0.1, max(x[xkey] for x in sel) + 0.1])
            for f in q["per_seed_fit"].values():
                ax.plot(xs, f["slope"] * (xs - f["z0"]), ":", color="0.4", lw=1)
            std = f" ± {q['std']:.2f}" if np.isfinite(q["std"]) else ""
            ax.set_title(
                f"{family}: fitted z0 = {q['mean']:.2f}{std} (published {pub:g})", fontsize=9
            )
        ax.axvline(pub, color="C3", lw=1.5, label=f"published: g_a = 0 at {pub:g}")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("g_a")
        ax.legend(fontsize=7)
    n = len({x["seed"] for x in rows})
    fig.suptitle(
        "g_a = G z^(1/3) / (Ẽ^(2/3) P^(1/3) Z(1/3) (1−x₀) Φ^(2/3)) ([Roux-lectures-1]) "
        "against coordination, as in [Roux-review] Fig. 14\n"
        f"{n} sample(s) per state, isotropic compression by √10; dotted: linear "
        "fits per sample; red: published vanishing points",
        fontsize=8,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.9))
    fig.savefig(path, dpi=80)
    plt.close(fig)
