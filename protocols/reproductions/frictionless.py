"""Reproduction ``triaxial-frictionless``: the stress-controlled triaxial test of frictionless
spheres of [Roux-lectures-1] (the slides "Triaxial tests on frictionless spheres" and their
conclusions). Run by ``python -m protocols.reproduce triaxial-frictionless``
(:mod:`protocols.reproduce`).

Steps (cached ``python -m protocols.*`` commands), per seed: a frictionless packing (recipe
A with final friction 0, :mod:`protocols.assemble` ``--friction 0``) at ``pressure``, then
the stress-controlled test of :mod:`protocols.triaxial` (``--stress-controlled --fabric``):
q/p raised in steps at constant p, equilibrium awaited at each step (at most
``max_steps_per_level`` time steps), the test ending at the first level without
equilibrium. The slides write σ1 = σ2 = p − q'/2, σ3 = p + q' and raise q'/p by 0.02; our q
is σzz − σxx = 3q'/2, so the spec's ``stress_ratio_step`` 0.03 is their step.

Measured per test, from its table (one row per level): the principal stress ratio
R = σzz/σxx, Φ, ε3 = ε_a, ε_v and χ = 3<n_z²> − 1 = 3 c~2 of the backbone contacts, each
against R. The internal friction angle φ, sin φ = (σzz − σxx)/(σzz + σxx), is bracketed by
the last level that reached equilibrium (φ_eq, measured stresses) and the first that did
not (φ_fail, its target): the quantity is their midpoint (φ_eq alone when every level held).
Quantities, mean ± standard deviation over the seeds: φ (published "~ 5 or 6 degrees"), the
change of Φ from the isotropic state to the last equilibrated level (published: "no
dilatancy, RCP density for different stress states"), and, supplementary without a
published number, ε_a and χ at the last equilibrated level and ε_v/ε_a there. Verdict
tolerances fixed before the runs (:data:`TOLERANCE`): φ within 1° of [5°, 6°]; |ΔΦ| at most
0.005.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from protocols.reproductions.steps import SpecError, Step, assemble_step
from protocols.reproductions.steps import sample_stats as _stats
from protocols.reproductions.steps import tolerance_args as _tol

NAME = "triaxial-frictionless"
LABELS = {
    "friction_angle_deg": (
        "internal friction angle φ (°), sin φ = (σzz − σxx)/(σzz + σxx), midpoint of the last "
        "equilibrated and the first failed level",
        "about 5–6° ([Roux-lectures-1], frictionless triaxial conclusions)",
    ),
    "delta_phi": (
        "Φ(last equilibrated level) − Φ(isotropic)",
        "0: no dilatancy, RCP density for all stress states ([Roux-lectures-1])",
    ),
    "eps_axial_last": ("ε3 at the last equilibrated level (supplementary)", "figure only"),
    "chi_last": ("χ = 3<n_z²> − 1 at the last equilibrated level (supplementary)", "figure only"),
    "dilatancy_ratio": ("ε_v/ε_a at the last equilibrated level (supplementary)", "≈ 0"),
}
PUBLISHED = dict(friction_angle_deg=(5.0, 6.0), delta_phi=0.0)
#: verdict tolerances (decided before the runs; module doc)
TOLERANCE = dict(friction_angle_deg=1.0, delta_phi=0.005)


def _tag(p, seed, n):
    return f"A0-P{p:g}-s{seed}-N{n}"


def plan(spec: dict) -> list[Step]:
    r, t = spec["reproduction"], spec.get("test")
    if not isinstance(t, dict):
        raise SpecError("needs a [test] section")
    p = float(t.get("pressure", 1e4))
    step, top = float(t.get("stress_ratio_step", 0.03)), float(t.get("max_stress_ratio", 0.6))
    if not (p > 0 and 0 < step < top):
        raise SpecError("[test] needs pressure > 0 and 0 < stress_ratio_step < max_stress_ratio")
    n, steps = r["grains"], []
    common = ["--platform", r.get("platform", "auto"), *_tol(r)]
    for seed in r["seeds"]:
        tag = _tag(p, seed, n)
        state = f"states/{tag}.h5"
        steps.append(assemble_step(f"assemble-{tag}", r, "A", p, seed, state, ["--friction", "0"]))
        out = f"{NAME}/tests/{tag}"
        steps.append(
            Step(
                f"stepwise-{tag}",
                "protocols.triaxial",
                [state, "--stress-controlled", "--max-stress-ratio", f"{top:g}"]
                + ["--stress-ratio-step", f"{step:g}", "--fabric"]
                + ["--max-steps", str(int(t.get("max_steps_per_level", 1_000_000)))]
                + ["--inertial-number", f"{r.get('test_inertial_number', 1e-3):g}", *common]
                + ["--checkpoint-every", "0", "--out", out + ".h5", "--table", out + ".csv"],
                [out + ".h5", out + ".csv"],
            )
        )
    return steps


def _sin_phi(ratio):
    """sin φ = (R − 1)/(R + 1) of a principal stress ratio R = σzz/σxx."""
    return (ratio - 1.0) / (ratio + 1.0)


def measure_test(table: str | Path, step: float) -> dict:
    """The levels of one stepwise test (rows) and its measures (module doc)."""
    from protocols.common import read_csv

    cols, data = read_csv(table)
    t = {k: data[:, i] for i, k in enumerate(cols)}
    lat = t["sigma_lateral"]
    levels = dict(
        R=t["sigma_zz"] / lat,
        target=np.arange(len(lat)) * step,
        phi=t["phi"],
        eps_axial=t["eps_axial"],
        eps_vol=t["eps_vol"],
        chi=3.0 * t["c2"],
        z_star=t["z_star"],
        equilibrium=t["stop"].astype(int),
    )
    ok = np.flatnonzero(levels["equilibrium"] == 1)
    last = int(ok[-1]) if len(ok) else 0
    phi_eq = math.degrees(math.asin(_sin_phi(levels["R"][last])))
    failed = len(ok) < len(lat)
    phi_fail = math.nan
    if failed:  # the target of the first level without equilibrium: q = η p, σ = p ± ...
        eta = float(levels["target"][last + 1])
        phi_fail = math.degrees(math.asin(eta / (2.0 + eta / 3.0)))
    ea = float(levels["eps_axial"][last])
    return dict(
        levels={k: v.tolist() for k, v in levels.items()},
        phi_eq_deg=phi_eq,
        phi_fail_deg=phi_fail,
        failed=failed,
        friction_angle_deg=0.5 * (phi_eq + phi_fail) if failed else phi_eq,
        delta_phi=float(levels["phi"][last] - levels["phi"][0]),
        eps_axial_last=ea,
        chi_last=float(levels["chi"][last]),
        dilatancy_ratio=float(levels["eps_vol"][last] / ea) if ea else math.nan,
        levels_equilibrated=len(ok),
    )


def _verdicts(q: dict) -> None:
    lo, hi = PUBLISHED["friction_angle_deg"]
    f, tol = q["friction_angle_deg"], TOLERANCE["friction_angle_deg"]
    f.update(published=[lo, hi], tolerance=tol)
    f["verdict"] = (
        "not run"
        if not f["n"]
        else ("agrees" if lo - tol <= f["mean"] <= hi + tol else "disagrees")
    )
    d = q["delta_phi"]
    d.update(published=0.0, tolerance=TOLERANCE["delta_phi"])
    d["verdict"] = (
        "not run"
        if not d["n"]
        else ("agrees" if abs(d["mean"]) <= TOLERANCE["delta_phi"] else "disagrees")
    )
    for k in ("eps_axial_last", "chi_last", "dilatancy_ratio"):
        q[k].update(published=None, verdict="supplementary")


def analyse(spec: dict, root: Path, outdir: Path, pdf: bool = False) -> dict:
    r, t = spec["reproduction"], spec.get("test") or {}
    p, step = float(t.get("pressure", 1e4)), float(t.get("stress_ratio_step", 0.03))
    tests = {}
    for seed in r["seeds"]:
        table = root / NAME / "tests" / f"{_tag(p, seed, r['grains'])}.csv"
        if table.exists():
            tests[seed] = measure_test(table, step)
    keys = ("friction_angle_deg", "delta_phi", "eps_axial_last", "chi_last", "dilatancy_ratio")
    q = {k: _stats([m[k] for m in tests.values()]) for k in keys}
    q["friction_angle_deg"]["bracket_deg"] = {
        s: [m["phi_eq_deg"], m["phi_fail_deg"]] for s, m in tests.items()
    }
    _verdicts(q)
    with open(outdir / f"{NAME}.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            ["seed", "level", "target_q_over_p", "R", "phi", "eps_axial", "eps_vol"]
            + ["chi", "z_star", "equilibrium"]
        )
        for s, m in tests.items():
            lv = m["levels"]
            for k in range(len(lv["R"])):
                w.writerow(
                    [s, k]
                    + [lv[c][k] for c in ("target", "R", "phi", "eps_axial")]
                    + [lv[c][k] for c in ("eps_vol", "chi", "z_star", "equilibrium")]
                )
    for path in [outdir / f"{NAME}.png"] + ([outdir / f"{NAME}.pdf"] if pdf else []):
        figure(tests, q, path, r, p)
    return dict(quantities=q, tests={str(s): m for s, m in tests.items()})


def figure(tests: dict, quantities: dict, path: str | Path, r: dict, p: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(11, 3.6), sharex=True)
    panels = (
        ("phi", "solid fraction Φ (-)"),
        ("eps_axial", "axial strain ε3 (-)"),
        ("chi", "fabric χ = 3<n_z²> − 1 (-)"),
    )
    lo, hi = (math.radians(x) for x in PUBLISHED["friction_angle_deg"])
    band = [(1 + math.sin(a)) / (1 - math.sin(a)) for a in (lo, hi)]
    for ax, (key, ylabel) in zip(axes, panels):
        for (seed, m), c in zip(tests.items(), ("C0", "C1", "C2", "C3", "C4")):
            lv = m["levels"]
            eq = np.asarray(lv["equilibrium"]) == 1
            R, y = np.asarray(lv["R"]), np.asarray(lv[key])
            ax.plot(R[eq], y[eq], "o-", color=c, ms=3, lw=1, label=f"seed {seed}")
            if (~eq).any():
                ax.plot(R[~eq], y[~eq], "x", color=c, ms=6, label=f"seed {seed}: no equilibrium")
        ax.axvspan(*band, color="C3", alpha=0.15, label="published φ = 5–6°")
        ax.set_xlabel("principal stress ratio σzz/σxx (-)")
        ax.set_ylabel(ylabel)
    axes[0].legend(fontsize=7)
    f = quantities["friction_angle_deg"]
    std = f" ± {f['std']:.1f}" if np.isfinite(f.get("std", math.nan)) else ""
    fig.suptitle(
        "Stress-controlled triaxial test of frictionless spheres ([Roux-lectures-1]): "
        f"{r['grains']} grains, p = {p / 1e3:g} kPa, {len(tests)} sample(s); "
        f"φ = {f['mean']:.1f}{std}° (published 5–6°)",
        fontsize=9,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    fig.savefig(path, dpi=80)
    plt.close(fig)
