"""Reproduction ``quasi-elastic``: the quasi-elastic range of the isotropic state at the start
of a triaxial test, measured at constant lateral stress σ3 ([Roux-review] sect. 5.3, citing
its ref. 38; the oedometric analogue is sect. 4.4, Figs. 19-20). Published: "elastic
ranges are of order 1e-6 or 1e-5, tend to grow like σ3^(2/3), and correspond to relative
deviator increases Δq/σ3 of the order of a few times 1e-2"; on unloading the range is wider,
"of order 1e-5 or 1e-4" (sect. 4.4). Run by ``python -m protocols.reproduce quasi-elastic``
(:mod:`protocols.reproduce`).

Steps (cached ``python -m`` commands), per recipe (A: the references' dense, well
coordinated isotropic state) and seed: the assembly at ``pressure`` (:mod:`protocols.assemble`,
I = ``assembly_inertial_number``), its isotropic compression by ``factor`` to
``max_pressure`` (:mod:`protocols.isotropic`, loading branch only; every level an
equilibrated state), and on the assembled state and every level the strain steps of
:mod:`probes.quasi_elastic` with ``--lateral stress`` along z in both directions (axial
compression ε > 0, "loading", and extension, "unloading"; the lateral axes servo-controlled
to σ3 during the ramp and the relaxation; the probe's ramp at I = ``[probe]
inertial_number``).

Definitions (fixed before the runs): the deviation of a step is |Δσ_zz − E_z ε|/|E_z ε|
(E_z the Young modulus along z of the static C at constant lateral stress); the range in a
direction is the strain where the deviation first exceeds ``tol`` (5 %), interpolated
linearly in log |ε| between the last amplitude within it and the first beyond (the grid's
last amplitude within, the probe's ``strain_limit``, is kept beside it); NaN when the
smallest amplitude already exceeds it or none does. Δq/σ3 at the limit is interpolated the
same way (log |Δq/σ3| against log |ε|). The growth exponent is the slope of log(range)
against log σ3 per seed. Verdict rules in :data:`TOLERANCE`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from protocols.reproductions.steps import SpecError, Step, write_rows

NAME = "quasi-elastic"
#: published values ([Roux-review] sect. 5.3 and 4.4)
PUBLISHED = dict(
    loading=(1e-6, 1e-5), unloading=(1e-5, 1e-4), exponent=2.0 / 3.0, deviator=(0.01, 0.1)
)
#: verdict tolerances (decided before the runs): a range agrees within a factor
#: ``band_factor`` of its published band; the exponent within ``exponent`` of 2/3; Δq/σ3
#: agrees inside the band of "a few times 1e-2" (0.01-0.1) itself
TOLERANCE = dict(band_factor=2.0, exponent=0.25)


def _kpa(p: float) -> str:
    return f"{p / 1e3:g}kPa"


def _labels(pressures, recipes="ABCD") -> dict:
    out = {}
    for rec in recipes:
        for p in pressures:
            k, kp = _kpa(p), f"σ3 = {p / 1e3:g} kPa"
            out[f"{rec}_loading_range_{k}"] = (
                f"{rec}: loading (axial compression) range, 5 % criterion, {kp}",
                "1e-6 to 1e-5 ([Roux-review] sect. 5.3)",
            )
            out[f"{rec}_unloading_range_{k}"] = (
                f"{rec}: unloading (axial extension) range, {kp}",
                "wider than loading, 1e-5 to 1e-4 (sect. 4.4, Fig. 20 right; 5.3)",
            )
            out[f"{rec}_deviator_at_limit_{k}"] = (
                f"{rec}: Δq/σ3 at the loading limit, {kp}",
                "a few times 1e-2 (sect. 5.3)",
            )
        out[f"{rec}_exponent_loading"] = (
            f"{rec}: loading range ∝ σ3^x, x (fit per seed)",
            "2/3 (sect. 5.3; Fig. 20 left)",
        )
        out[f"{rec}_exponent_unloading"] = (
            f"{rec}: unloading range ∝ σ3^x, x (suppl.)",
            "– (not published)",
        )
        out[f"{rec}_lateral_stress_error"] = (
            f"{rec}: servo, largest abs(Δσ_lat)/abs(Δσ_zz) over the steps within the range "
            "(suppl.)",
            "– (≪ 5 % needed)",
        )
    return out


#: the rows' labels for the usual pressures (1 kPa to 100 MPa by half decades)
LABELS = _labels([10 ** (k / 2) for k in range(6, 17)])


def _tag(recipe, seed, n, p):
    return f"{recipe}-s{seed}-N{n}-P{p:g}"


def _tol(r):
    t = r.get("tolerances") or {}
    return [
        a
        for k in ("stress", "force", "kinetic")
        if k in t
        for a in (f"--{k}-tol", f"{float(t[k]):g}")
    ]


def pressures(spec: dict) -> list[float]:
    """The pressures probed (Pa): the assembly's and the compression levels (loading)."""
    from protocols.common import ProtocolError
    from protocols.isotropic import pressure_levels

    r = spec["reproduction"]
    p0, pmax, f = (float(r[k]) for k in ("pressure", "max_pressure", "factor"))
    try:
        return [p0] + [p for p, _ in pressure_levels(p0, pmax, f, unload=False)]
    except ProtocolError as e:
        raise SpecError(str(e)) from None


def _check(spec: dict) -> None:
    r = spec["reproduction"]
    for key in ("pressure", "max_pressure", "factor"):
        if key not in r:
            raise SpecError(f"[reproduction] needs {key!r}")
    for rec in r.get("recipes", ["A"]):
        if rec not in ("A", "B", "C", "D"):
            raise SpecError(f"recipes: {rec!r} is not one of A, B, C, D")
    amps = spec.get("probe", {}).get("amplitudes", [])
    if not amps or min(amps) <= 0:
        raise SpecError("[probe] amplitudes must be a non-empty list of positive strains")


def _state_paths(spec: dict, recipe: str, seed: int) -> list[tuple[float, str]]:
    from protocols.isotropic import level_path

    r = spec["reproduction"]
    ps = pressures(spec)
    tag = _tag(recipe, seed, r["grains"], ps[0])
    out = [(ps[0], f"states/{tag}.h5")]
    for k, p in enumerate(ps[1:]):
        out.append((p, str(level_path(f"{NAME}/levels/{tag}", k, p, +1))))
    return out


def _probe_step(spec: dict, recipe: str, seed: int, p: float, state: str) -> Step:
    r, pr = spec["reproduction"], spec["probe"]
    tag = _tag(recipe, seed, r["grains"], p)
    out = f"{NAME}/probes/{tag}.json"
    args = [state, "--json", "--lateral", "stress", "--axis", "2"]
    args += ["--amplitudes", ",".join(f"{float(a):g}" for a in pr["amplitudes"])]
    args += ["--relax-steps", str(int(pr.get("relax_steps", 3000)))]
    args += ["--inertial-number", f"{float(pr.get('inertial_number', 1e-4)):g}"]
    args += ["--servo-relaxation", f"{float(pr.get('servo_relaxation', 0.7)):g}"]
    args += ["--tol", f"{float(pr.get('tol', 0.05)):g}", "--out", out]
    return Step(f"qe-probe-{tag}", "probes.quasi_elastic", args, [out])


def plan(spec: dict) -> list[Step]:
    _check(spec)
    r = spec["reproduction"]
    n, steps = r["grains"], []
    plat = ["--platform", r.get("platform", "auto")]
    for seed in r["seeds"]:
        for rec in r.get("recipes", ["A"]):
            paths = _state_paths(spec, rec, seed)
            tag = _tag(rec, seed, n, paths[0][0])
            state, table = paths[0][1], f"states/{tag}.csv"
            steps.append(
                Step(
                    f"assemble-{tag}",
                    "protocols.assemble",
                    ["--recipe", rec, "--grains", str(n), "--pressure", f"{paths[0][0]:g}"]
                    + ["--seed", str(seed), "--inertial-number"]
                    + [f"{r.get('assembly_inertial_number', 1e-3):g}", *plat, *_tol(r)]
                    + ["--out", state, "--table", table],
                    [state, table],
                )
            )
            if len(paths) > 1:
                lv, ltab = f"{NAME}/levels/{tag}", f"{NAME}/levels/{tag}.csv"
                steps.append(
                    Step(
                        f"qe-isotropic-{tag}",
                        "protocols.isotropic",
                        [state, "--max-pressure", f"{float(r['max_pressure']):g}"]
                        + ["--factor", f"{float(r['factor']):g}", "--no-unload"]
                        + ["--inertial-number"]
                        + [f"{r.get('compression_inertial_number', 1e-3):g}", *plat, *_tol(r)]
                        + ["--checkpoint-every", "0", "--out", lv, "--table", ltab],
                        [ltab, lv],
                    )
                )
            steps += [_probe_step(spec, rec, seed, p, s) for p, s in paths]
    return steps


def crossing(rows: list[dict], tol: float, key: str = "relative_deviator") -> dict:
    """Where the deviation of ``rows`` (one direction, growing amplitudes) first exceeds
    ``tol``: the strain (-, > 0) interpolated linearly in log amplitude, and |``key``|
    there interpolated in log-log; NaN when the first amplitude already exceeds ``tol``
    or none does. ``grid_limit``: the last amplitude before the first excess (None)."""
    a = [float(r["amplitude"]) for r in rows]
    dev = [float(r["deviation"]) for r in rows]
    j = next((i for i, d in enumerate(dev) if not d <= tol), None)
    nan = dict(strain=math.nan, value=math.nan, grid_limit=None if j in (None, 0) else a[j - 1])
    if j is None:
        nan.update(grid_limit=a[-1], beyond_tested=True)
        return nan
    if j == 0:
        nan.update(below_tested=True)
        return nan
    t = (tol - dev[j - 1]) / (dev[j] - dev[j - 1])
    la = math.log(a[j - 1]) + t * (math.log(a[j]) - math.log(a[j - 1]))
    v0, v1 = (abs(float(rows[i][key])) for i in (j - 1, j))
    lv = math.log(v0) + t * (math.log(v1) - math.log(v0))
    return dict(strain=math.exp(la), value=math.exp(lv), grid_limit=a[j - 1])


def _stats(v) -> dict:
    vals = [float(x) for x in v]
    ok = np.array([x for x in vals if np.isfinite(x)], float)
    return dict(
        mean=float(ok.mean()) if len(ok) else math.nan,
        std=float(ok.std(ddof=1)) if len(ok) > 1 else math.nan,
        n=int(len(ok)),
        values=vals,
    )


def _band_verdict(mean: float, band, factor: float) -> str:
    if not np.isfinite(mean):
        return "not measured"
    return "agrees" if band[0] / factor <= mean <= band[1] * factor else "disagrees"


def measure(spec: dict, root: Path) -> list[dict]:
    """One row per (recipe, seed, pressure, direction) from the probes' JSON files."""
    r, tol = spec["reproduction"], float(spec["probe"].get("tol", 0.05))
    rows = []
    for seed in r["seeds"]:
        for rec in r.get("recipes", ["A"]):
            for p, _state in _state_paths(spec, rec, seed):
                f = root / NAME / "probes" / f"{_tag(rec, seed, r['grains'], p)}.json"
                if not f.exists():
                    continue
                out = json.loads(f.read_text())
                for d in ("loading", "unloading"):
                    res = out[d]["responses"]
                    c = crossing(res, tol)
                    inside = [
                        x for x in res if c["grid_limit"] and x["amplitude"] <= c["grid_limit"]
                    ]
                    rows.append(
                        dict(
                            recipe=rec,
                            seed=seed,
                            pressure=p,
                            sigma3=float(res[0]["sigma3"]),
                            direction=d,
                            range=c["strain"],
                            deviator_at_limit=c["value"],
                            grid_limit=c["grid_limit"],
                            strain_limit=out[d]["strain_limit"],
                            relative_deviator_limit=out[d]["relative_deviator_limit"],
                            lateral_stress_error=max(
                                (x["lateral_stress_error"] for x in inside), default=math.nan
                            ),
                            young_modulus=out["prediction"]["young_modulus"],
                            amplitudes=[x["amplitude"] for x in res],
                            deviations=[x["deviation"] for x in res],
                        )
                    )
    return rows


def _exponents(rows: list[dict], rec: str, direction: str) -> dict:
    """Slope of log(range) against log σ3 per seed (seeds with two finite ranges or more)."""
    fits = {}
    for seed in sorted({x["seed"] for x in rows}):
        sel = [
            x
            for x in rows
            if x["recipe"] == rec and x["seed"] == seed and x["direction"] == direction
        ]
        pts = [(x["sigma3"], x["range"]) for x in sel if np.isfinite(x["range"])]
        if len(pts) >= 2:
            lx, ly = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
            fits[seed] = float(np.polyfit(lx, ly, 1)[0])
        else:
            fits[seed] = math.nan
    return fits


def _range_quantities(rows: list[dict], rec: str, p: float) -> dict:
    """The loading and unloading ranges and Δq/σ3 at the loading limit at one pressure."""
    sel = {
        d: [x for x in rows if x["recipe"] == rec and x["pressure"] == p and x["direction"] == d]
        for d in ("loading", "unloading")
    }
    k, f = _kpa(p), TOLERANCE["band_factor"]
    out = {}
    lo = _stats([x["range"] for x in sel["loading"]])
    out[f"{rec}_loading_range_{k}"] = dict(
        **lo,
        published=None,
        published_range=list(PUBLISHED["loading"]),
        tolerance=f"factor {f:g} of the band",
        verdict=_band_verdict(lo["mean"], PUBLISHED["loading"], f),
        grid_limits=[x["grid_limit"] for x in sel["loading"]],
    )
    un = _stats([x["range"] for x in sel["unloading"]])
    pairs = [
        (a["range"], b["range"])
        for a in sel["loading"]
        for b in sel["unloading"]
        if a["seed"] == b["seed"]
    ]
    wider = [bool(b > a) for a, b in pairs if np.isfinite(a) and np.isfinite(b)]
    v = _band_verdict(un["mean"], PUBLISHED["unloading"], f)
    if v == "agrees" and not (wider and all(wider)):
        v = "disagrees"
    out[f"{rec}_unloading_range_{k}"] = dict(
        **un,
        published=None,
        published_range=list(PUBLISHED["unloading"]),
        tolerance=f"factor {f:g} of the band, and wider than loading in every sample",
        verdict=v,
        wider_than_loading=wider,
        note=f"wider than loading in {sum(wider)} of {len(wider)} samples",
        grid_limits=[x["grid_limit"] for x in sel["unloading"]],
    )
    dq = _stats([x["deviator_at_limit"] for x in sel["loading"]])
    band = PUBLISHED["deviator"]
    out[f"{rec}_deviator_at_limit_{k}"] = dict(
        **dq,
        published=None,
        published_range=list(band),
        tolerance="inside the band",
        verdict="not measured"
        if not np.isfinite(dq["mean"])
        else ("agrees" if band[0] <= dq["mean"] <= band[1] else "disagrees"),
    )
    return out


def quantities(rows: list[dict], spec: dict) -> dict:
    """Every quantity with its published value and verdict (rules: :data:`TOLERANCE`)."""
    q = {}
    for rec in spec["reproduction"].get("recipes", ["A"]):
        for p in pressures(spec):
            q.update(_range_quantities(rows, rec, p))
        for d in ("loading", "unloading"):
            fits = _exponents(rows, rec, d)
            x = _stats(fits.values())
            entry = dict(**x, per_seed_fit=fits)
            if d == "loading":
                pub, tol = PUBLISHED["exponent"], TOLERANCE["exponent"]
                ok = np.isfinite(x["mean"]) and abs(x["mean"] - pub) <= tol
                entry.update(
                    published=pub,
                    tolerance=tol,
                    verdict=("agrees" if ok else "disagrees")
                    if np.isfinite(x["mean"])
                    else "not measured",
                )
            else:
                entry.update(published=None, verdict="supplementary")
            q[f"{rec}_exponent_{d}"] = entry
        err = _stats([x["lateral_stress_error"] for x in rows if x["recipe"] == rec])
        q[f"{rec}_lateral_stress_error"] = dict(
            **err,
            max=float(np.nanmax(err["values"])) if err["n"] else math.nan,
            published=None,
            verdict="supplementary",
            note=f"largest {np.nanmax(err['values']):.2g}" if err["n"] else "none",
        )
    return q


COLUMNS = [
    "recipe",
    "seed",
    "pressure",
    "sigma3",
    "direction",
    "range",
    "grid_limit",
    "strain_limit",
    "deviator_at_limit",
    "relative_deviator_limit",
    "lateral_stress_error",
    "young_modulus",
]


def analyse(spec: dict, root: Path, outdir: Path, pdf: bool = False) -> dict:
    rows = measure(spec, root)
    write_rows(outdir / f"{NAME}.csv", COLUMNS, rows)
    q = quantities(rows, spec)
    figure(rows, q, outdir / f"{NAME}.png")
    if pdf:
        figure(rows, q, outdir / f"{NAME}.pdf")
    return dict(quantities=q, samples=rows)


def figure(rows: list[dict], q: dict, path: str | Path) -> None:
    """Left: the range against σ3 (log-log), loading and unloading, per seed, with the
    published bands and a σ3^(2/3) line. Right: the deviation against |ε| (first seed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(8.0, 3.9))
    _range_panel(ax, rows)
    _deviation_panel(bx, rows)
    recs = ", ".join(sorted({x["recipe"] for x in rows}))
    fig.suptitle(
        f"Quasi-elastic range of isotropic states {recs} at constant lateral stress σ3 "
        "([Roux-review] sect. 5.3)\nstrain steps along z from equilibrium, x and y "
        "servo-controlled to σ3; filled: loading (compression), open: unloading",
        fontsize=9,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.92))
    fig.savefig(path, dpi=75)
    plt.close(fig)


def _range_panel(ax, rows: list[dict]) -> None:
    ps = sorted({x["sigma3"] for x in rows}) or [1e4, 1e6]
    span = [min(ps) / 1.5, max(ps) * 1.5]
    for d, c, a in (("loading", "C0", 0.15), ("unloading", "C3", 0.12)):
        lo, hi = PUBLISHED[d]
        ax.fill_between(span, lo, hi, color=c, alpha=a, label=f"published, {d}: {lo:g}–{hi:g}")
    seeds = sorted({(x["recipe"], x["seed"]) for x in rows})
    for (rec, seed), mk in zip(seeds, "osd^v<>ph"):
        for d, c, fill in (("loading", "C0", True), ("unloading", "C3", False)):
            sel = [x for x in rows if (x["recipe"], x["seed"], x["direction"]) == (rec, seed, d)]
            sel.sort(key=lambda x: x["sigma3"])
            ax.plot(
                [x["sigma3"] for x in sel],
                [x["range"] for x in sel],
                mk + "-",
                color=c,
                mfc=c if fill else "none",
                ms=5,
                lw=0.8,
                label=f"{rec} seed {seed}, {d}",
            )
    lo = [x for x in rows if x["direction"] == "loading" and np.isfinite(x["range"])]
    if lo:  # the published slope through the geometric mean of the measured loading ranges
        mid = float(np.exp(np.mean(np.log([x["sigma3"] for x in lo]))))
        ref = float(np.exp(np.mean(np.log([x["range"] for x in lo]))))
        xs = np.array(span)
        ax.plot(xs, ref * (xs / mid) ** (2 / 3), "k--", lw=1, label="∝ σ3^(2/3) (published)")
    ax.set(xscale="log", yscale="log", xlabel="σ3 (Pa)", ylabel="quasi-elastic range |ε| (-)")
    ax.set_title("range (deviation from E_z ε reaches 5 %)", fontsize=9)
    ax.legend(fontsize=6, loc="upper left")


def _deviation_panel(bx, rows: list[dict]) -> None:
    first = min(((x["recipe"], x["seed"]) for x in rows), default=None)
    colours = {p: f"C{i}" for i, p in enumerate(sorted({x["pressure"] for x in rows}))}
    for x in rows:
        if (x["recipe"], x["seed"]) != first:
            continue
        unload = x["direction"] == "unloading"
        bx.plot(
            x["amplitudes"],
            x["deviations"],
            "--" if unload else "-",
            marker="o",
            mfc="none" if unload else colours[x["pressure"]],
            ms=3,
            color=colours[x["pressure"]],
            label=f"{x['pressure'] / 1e3:g} kPa, {x['direction']}",
        )
    bx.axhline(0.05, color="k", lw=0.8, label="5 % criterion")
    bx.set(xscale="log", yscale="log", xlabel="|ε| (-)", ylabel="|Δσ_zz − E_z ε| / |E_z ε| (-)")
    who = f" ({first[0]} seed {first[1]})" if first else ""
    bx.set_title(f"deviation from the elastic prediction{who}", fontsize=9)
    bx.legend(fontsize=6)
