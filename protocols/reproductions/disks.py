"""Reproduction ``disks-kappa``: the biaxial test and the stress probes of disks at several
stiffness numbers ([Roux-review] sect. 6, Figs. 26-29: κ = 1e5, 1e4, 1e3), and the
increments of shear stress σ12, which "always cause plastic strains" (sect. 6, last
paragraph). Run by ``python -m protocols.reproduce disks-kappa`` (:mod:`protocols.reproduce`).

Steps (cached ``python -m protocols.*`` commands), per κ of ``kappas`` and seed: a 2D packing
(:mod:`protocols.assemble` ``--dimension 2``, recipe ``recipe``, the dense poorly coordinated
C of Fig. 26 by default) and the stress-probe study :mod:`protocols.probe_study_2d` at the
investigation points ``zeta`` (biaxial test at I = ``inertial_number``, dynamic probes in
the (σ1, σ2) plane, the decomposition of Eqs. 37-38).

Analysis here: per point, the angle between the fitted ξ and the theory (⊥ (σ1, σ2), growing
σ2/σ1), E^P/σ1 and the elastic bubble from the study's points.csv; and, on each
investigation state, static elastoplastic probes (:class:`probes.stress_probes.StressProbe`,
the contact network with Coulomb sliding as a rate problem; the cell of the engine is
orthorhombic, so shear stress increments are probed statically): δσ = ±a σ1 along σ12, and
for comparison along the unloading direction −(σ1, σ2)/|σ|. A probe is plastic when
||δε^P|| > ``PLASTIC_TOL`` ||δε^E|| (the 5 % of probe_study_2d). 2D stresses in N/m.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from protocols.reproductions.steps import SpecError, Step
from protocols.reproductions.steps import sample_stats as _stats

NAME = "disks-kappa"
PLASTIC_TOL = 0.05
LABELS = {
    "xi_angle": (
        "last investigation point (ζ = 1.8): angle of the fitted ξ to ⊥(σ1, σ2), degrees",
        "≈ 0 ('in good approximation … orthogonal', [Roux-review] sect. 6, Fig. 29)",
    ),
    "EP": ("last investigation point: E^P/σ1 (suppl.)", "– (Fig. 29a slopes)"),
    "shear_plastic": (
        "σ12 probes (static, ±a σ1) with plastic strain, fraction",
        "1: 'always cause plastic strains' (sect. 6, end)",
    ),
    "unloading_plastic": (
        "unloading probes −(σ1, σ2) with plastic strain, fraction (control)",
        "0 (elastic unloading, sect. 6)",
    ),
    "eps_zeta": (
        "ε_a at the investigation points, per κ (suppl.)",
        "type I strains ∝ 1/κ (sect. 5; Fig. 26)",
    ),
}
RULES = dict(xi_angle=(0.0, 10.0), shear_plastic=(0.95, 1.0), unloading_plastic=(0.0, 0.05))


def _tag(rec, kappa, seed, n):
    return f"{rec}2-k{kappa:g}-s{seed}-N{n}"


def _spec(spec):
    d = spec.get("disks")
    if not isinstance(d, dict):
        raise SpecError("needs a [disks] section")
    ks = d.get("kappas")
    if (
        not isinstance(ks, list)
        or not ks
        or not all(isinstance(k, (int, float)) and k > 0 for k in ks)
    ):
        raise SpecError("[disks] kappas must be a non-empty list of positive numbers")
    zs = d.get("zeta", [1.2, 1.8])
    if any(z <= 1 for z in zs) or zs != sorted(zs):
        raise SpecError(f"[disks] zeta must be increasing stress ratios > 1, got {zs}")
    return d


def plan(spec: dict) -> list[Step]:
    r, d = spec["reproduction"], _spec(spec)
    n, rec, steps = r["grains"], d.get("recipe", "C"), []
    for seed in r["seeds"]:
        for k in d["kappas"]:
            tag = _tag(rec, k, seed, n)
            state = f"states/{tag}.h5"
            steps.append(
                Step(
                    f"assemble-{tag}",
                    "protocols.assemble",
                    [
                        "--dimension",
                        "2",
                        "--recipe",
                        rec,
                        "--grains",
                        str(n),
                        "--kappa",
                        f"{k:g}",
                        "--seed",
                        str(seed),
                        "--inertial-number",
                        f"{r.get('assembly_inertial_number', 1e-3):g}",
                        "--platform",
                        r.get("platform", "auto"),
                        "--out",
                        state,
                        "--table",
                        f"states/{tag}.csv",
                    ],
                    [state, f"states/{tag}.csv"],
                )
            )
            out = f"{NAME}/study/{tag}"
            steps.append(
                Step(
                    f"study-{tag}",
                    "protocols.probe_study_2d",
                    [
                        state,
                        "--out",
                        out,
                        "--zeta",
                        ",".join(f"{z:g}" for z in d.get("zeta", [1.2, 1.8])),
                        "--directions",
                        str(d.get("directions", 16)),
                        "--amplitudes",
                        ",".join(f"{a:g}" for a in d.get("amplitudes", [2e-3, 4e-3, 8e-3])),
                        "--inertial-number",
                        f"{d.get('inertial_number', 1e-4):g}",
                        "--platform",
                        r.get("platform", "auto"),
                        "--workers",
                        "1",
                        "--quiet",
                    ],
                    [out],
                )
            )
    return steps


def static_probes(path: str | Path, amplitudes: list[float]) -> dict:
    """Plastic-to-elastic ratios of the static probes along ±σ12 and along the unloading
    direction of the state at ``path`` (module doc)."""
    from openmm_gran.files.state_file import load_state
    from probes.network import contact_network
    from probes.stress_probes import StressProbe

    net = contact_network(load_state(str(path)))
    sp = StressProbe(net, shear_free=True)
    s = np.array([net.stress()[0, 0], net.stress()[1, 1]])
    out = dict(shear=[], unloading=[], sliding_candidates=int(sp.candidates))
    for a in amplitudes:
        for sign in (1, -1):
            r = sp.solve([0.0, 0.0, sign * a * s[0]])
            out["shear"].append(_ratio(r))
        u = -a * s[0] * s / np.linalg.norm(s)
        out["unloading"].append(_ratio(sp.solve([u[0], u[1], 0.0])))
    return out


def _ratio(r):
    return float(
        np.linalg.norm(r["plastic_strain"]) / max(np.linalg.norm(r["elastic_strain"]), 1e-300)
    )


def _verdict(q, rule):
    lo, hi = RULES[rule]
    m = q["mean"]
    q["verdict"] = "not run" if not np.isfinite(m) else ("agrees" if lo <= m <= hi else "disagrees")
    return q


def collect(spec: dict, root: Path) -> list[dict]:
    r, d = spec["reproduction"], _spec(spec)
    rows = []
    amps = d.get("static_amplitudes", [1e-3, 4e-3])
    for seed in r["seeds"]:
        for k in d["kappas"]:
            tag = _tag(d.get("recipe", "C"), k, seed, r["grains"])
            sdir = root / NAME / "study" / tag
            if not (sdir / "study.json").exists():
                continue
            res = json.loads((sdir / "study.json").read_text())
            for pt in res["points"]:
                st = static_probes(sdir / f"point-{pt['zeta']:g}.h5", amps)
                rows.append(
                    dict(
                        pt,
                        kappa_measured=pt["kappa"],
                        kappa=float(k),
                        seed=seed,
                        tag=tag,
                        static=st,
                    )
                )
    return rows


def _per_kappa(rows, key, zeta=None):
    out = {}
    for x in rows:
        if zeta is None or abs(x["zeta"] - zeta) < 1e-9:
            out.setdefault(f"{x['kappa']:g}", []).append(x[key])
    return {k: _stats(v) for k, v in sorted(out.items(), key=lambda kv: float(kv[0]))}


def quantities(rows: list[dict], zeta_hi: float) -> dict:
    q = {}
    if not rows:
        return q
    ang = _stats(
        [x["xi_angle_to_theory_deg"] for x in rows if abs(x["zeta"] - zeta_hi) < 1e-9],
        per_kappa=_per_kappa(rows, "xi_angle_to_theory_deg", zeta_hi),
    )
    q["xi_angle"] = _verdict(ang, "xi_angle")
    ep = [dict(x, ep=x["plastic_modulus"] / x["sigma_1"]) for x in rows]
    q["EP"] = dict(
        _stats([x["ep"] for x in ep if abs(x["zeta"] - zeta_hi) < 1e-9]),
        per_kappa=_per_kappa(ep, "ep", zeta_hi),
        verdict="supplementary",
    )
    sh = [v > PLASTIC_TOL for x in rows for v in x["static"]["shear"]]
    un = [v > PLASTIC_TOL for x in rows for v in x["static"]["unloading"]]
    cand = sum(x["static"]["sliding_candidates"] for x in rows)
    note = (
        f"; {cand} contacts at the Coulomb limit over the {len(rows)} states"
        if cand
        else "; no contact at the Coulomb limit in any state: the static rate probes are "
        "elastic by construction"
    )
    for key, flags in (("shear_plastic", sh), ("unloading_plastic", un)):
        q[key] = _verdict(
            dict(
                _stats([float(np.mean(flags))]),
                probes=len(flags),
                candidates=cand,
                note=f"{sum(flags)} of {len(flags)} probes" + note,
            ),
            key,
        )
        if not cand:
            q[key]["verdict"] = "not measurable (static probes, no sliding candidates)"
    q["eps_zeta"] = dict(
        _stats([x["eps_axial"] for x in rows]),
        verdict="supplementary",
        per_kappa_zeta={
            f"{x['kappa']:g}, ζ={x['zeta']:g}, s{x['seed']}": x["eps_axial"] for x in rows
        },
    )
    return q


def analyse(spec: dict, root: Path, outdir: Path, pdf: bool = False) -> dict:
    d = _spec(spec)
    rows = collect(spec, root)
    q = quantities(rows, max(d.get("zeta", [1.2, 1.8])))
    for suffix in ["png"] + (["pdf"] if pdf else []):
        figure(spec, root, rows, outdir / f"{NAME}.{suffix}")
    return dict(quantities=q, points=rows)


def _biaxial(path):
    import csv

    with open(path) as fh:
        t = list(csv.DictReader(fh))
    return {
        k: np.array([float(r[k]) for r in t]) for k in ("eps_axial", "q_over_sigma3", "eps_vol")
    }


def figure(spec: dict, root: Path, rows: list[dict], path: str | Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 4))
    tags = list(dict.fromkeys((x["tag"], x["kappa"]) for x in rows))
    kappas, seen = sorted({t[1] for t in tags}), set()
    for tag, k in tags:
        b = _biaxial(root / NAME / "study" / tag / "biaxial.csv")
        c = f"C{kappas.index(k)}"
        lab = None if k in seen else f"κ = {k:g}"
        seen.add(k)
        ax[0].plot(b["eps_axial"], b["q_over_sigma3"], "-", color=c, lw=1, label=lab)
        ax[1].plot(b["eps_axial"], b["eps_vol"], "-", color=c, lw=1, label=lab)
        for x in rows:
            if x["tag"] == tag:
                ax[0].plot(x["eps_axial"], x["q_over_p"], "o", color=c, ms=4)
    ax[0].set(
        xscale="log",
        xlabel="ε_a (–)",
        ylabel="q/P = (σ2 − σ1)/σ1 (–)",
        title="biaxial test, investigation points (cf. Fig. 26)",
    )
    ax[1].set(
        xscale="log",
        xlabel="ε_a (–)",
        ylabel="ε_v = 1 − (1−ε1)(1−ε2) (–)",
        title="volumetric strain (cf. Fig. 26)",
    )
    for j, kind, mk in ((0, "shear", "o"), (1, "unloading", "s")):
        for x in rows:
            v = x["static"][kind]
            ax[2].semilogy(
                [x["kappa"] * (1 + 0.1 * (x["zeta"] - 1.5))] * len(v),
                np.maximum(v, 1e-6),
                mk,
                ms=4,
                mfc="none" if j else None,
                color=f"C{j + 3}",
                label=("±σ12 probes" if kind == "shear" else "unloading probes")
                if x is rows[0]
                else None,
            )
    ax[2].axhline(PLASTIC_TOL, color="k", ls=":", label="plastic threshold (5 %)")
    ax[2].set(
        xscale="log",
        xlabel="κ (–), points ζ = 1.2 left of 1.8",
        ylabel="||δε^P|| / ||δε^E|| (–)",
        title="static probes: σ12 'always plastic' (sect. 6)",
    )
    for a in ax:
        a.legend(fontsize=7)
    fig.suptitle(
        "Disks at κ = 1e3, 1e4, 1e5 ([Roux-review] sect. 6, Figs. 26-29); "
        "published: ξ ⊥ (σ1, σ2), σ12 increments always plastic",
        fontsize=9,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.savefig(path, dpi=70)
    plt.close(fig)
