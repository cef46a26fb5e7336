"""Tables and figures of a study (:mod:`protocols.study`), made from the task results.

Tables (CSV, SI units, compression positive; ``nan`` where a value is missing):

* ``results.csv``: one row per (recipe, pressure, seed), columns
  :data:`protocols.studies.files.RESULT_COLUMNS` (assembled state: Φ, e, z, z*, x0, x2, z**, κ,
  the measured pressure, the fabric c~2, A2, A4 and force anisotropy f~2 of [Roux-review]
  Eqs. 14-19 about z, the K0 estimate of Eq. 20, the contact stress ratio, Z(1/3),
  Z~(5/3); moduli B, G of probes.moduli and the discrete Voigt (B_voigt, G_voigt, with the
  optimal common spin G_voigt_spin) and Reuss (B_reuss) estimates of probes.estimates;
  triaxial peak q/σ3, ε_a and ε_v there, final values; static stress probes; the names of
  the failed or skipped tasks of the row);
* ``isotropic.csv``, ``oedometric.csv``: recipe, start pressure, seed, then the columns of
  protocols.isotropic.TABLE_COLUMNS per level, then the moduli of that level;
* ``stress_probes.csv``: one row per probe direction;
* ``second_order_work.csv`` ([fluctuation]): one row per creep stop of the triaxial tests:
  ε_a, γ/Θ0, Θ/Θ0, z, q/σ3, the smallest normalised second-order work of the stress probes
  and its stress and strain directions, the model's smallest one (forward directions) at
  the same γ/Θ0 with the coordination fit of that test.

Figures (``figures/``; mean over the seeds, error bars one standard deviation over the
seeds, i.e. the realisations):

* ``states.png``: Φ, z*, x0 of the assembled states against P;
* ``isotropic.png`` / ``oedometric.png``: Φ and z* (oedometric: and K0) along the cycles
  against P, loading and unloading branches ([Roux-review] Figs. 5, 6);
* ``triaxial.png``: q/σ3 and ε_v against ε_a ([Roux-review] Fig. 22);
* ``moduli.png``: B and G against P and against z*, with the Voigt and Reuss estimates
  ([Roux-review] Figs. 12-14);
* ``stress_probes.png``: response envelopes (strain increments in the Rendulic plane) and
  the normalised second-order work against the stress direction;
* ``second_order_work.png`` ([fluctuation], [LaRagione2024] Figs. 3 and 6): the smallest
  normalised second-order work along the triaxial path against γ/Θ0, measured by the stress
  probes at the creep stops and predicted by the model with the measured coordination fit,
  with both vanishing points marked; and the coordination k against γ/Θ0 with its fit and
  the paper's (0.5, -1.6, 6).
"""

from __future__ import annotations

import os
import shutil
import uuid
from collections import defaultdict
from pathlib import Path

import numpy as np

from protocols import common

NAN = float("nan")
LEVEL_MODULI = [
    "bulk_modulus",
    "shear_modulus",
    "B_voigt",
    "G_voigt",
    "G_voigt_spin",
    "B_reuss",
    "backbone_coordination",
]


def write_outputs(
    out: Path, spec: dict, tasks: list, results: dict, failures: dict, spec_text: str | None = None
) -> None:
    from protocols.studies.files import RESULT_COLUMNS

    out = Path(out)
    if spec_text is not None:
        _atomic_text(out / "spec.toml", spec_text)
    groups = _index(tasks, results)
    failed_by = defaultdict(list)
    for t in tasks:
        if t.name in failures:
            failed_by[(t.recipe, t.pressure, t.seed)].append(t.name)
    cols = list(RESULT_COLUMNS["study"])
    for sec in ("moduli", "triaxial", "probes", "fluctuation"):
        if sec in spec:
            cols += RESULT_COLUMNS[sec]
    cols += RESULT_COLUMNS["tail"]
    rows = []
    st = spec["study"]
    for recipe in st["recipes"]:
        for p in st["pressures"]:
            for seed in st["seeds"]:
                g = groups.get((recipe, p, seed), {})
                rows.append(
                    _result_row(
                        cols, recipe, p, seed, st["grains"], g, failed_by.get((recipe, p, seed), [])
                    )
                )
    common.write_csv(out / "results.csv", cols, rows, overwrite=True)
    fails = [
        [t.name, t.kind, t.key, failures[t.name][0], failures[t.name][1]]
        for t in tasks
        if t.name in failures
    ]
    _write_rows(out / "failures.csv", ["task", "kind", "key", "status", "error"], fails)
    cycles = {}
    for path in ("isotropic", "oedometric"):
        if path in spec:
            cycles[path] = _cycle_table(out, path, spec, groups)
    probes = _probe_table(out, spec, groups) if "probes" in spec else None
    sow = _second_order_work_table(out, spec, groups) if "fluctuation" in spec else None
    _link_states(out, tasks, results)
    fig = out / "figures"
    fig.mkdir(exist_ok=True)
    _fig_states(fig / "states.png", cols, rows, spec)
    for path, (ccols, crows) in cycles.items():
        if crows:
            _fig_cycle(fig / f"{path}.png", path, ccols, crows, spec)
    if "triaxial" in spec:
        _fig_triaxial(fig / "triaxial.png", out, spec, groups)
    if "moduli" in spec:
        _fig_moduli(fig / "moduli.png", cols, rows, cycles, spec)
    if probes:
        _fig_probes(fig / "stress_probes.png", spec, groups)
    if sow:
        _fig_second_order_work(fig / "second_order_work.png", spec, groups)


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _write_rows(path: Path, columns, rows) -> None:
    """CSV with quoted free-text fields (task names and errors contain commas)."""
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(columns)
    w.writerows(rows)
    _atomic_text(path, buf.getvalue())


def _index(tasks, results):
    """(recipe, pressure, seed) -> {(kind, path, level): (task, result)}."""
    g = defaultdict(dict)
    for t in tasks:
        if t.name in results:
            g[(t.recipe, t.pressure, t.seed)][(t.kind, t.path, t.level)] = (t, results[t.name])
    return g


def _m(g, kind, path="", level=None):
    v = g.get((kind, path, level))
    return v[1].get("measures", {}) if v else {}


def _num(v):
    return NAN if v is None else v


def _result_row(cols, recipe, p, seed, grains, g, failed):
    a = _m(g, "assemble")
    asm_res = g.get(("assemble", "", None), (None, {}))[1]
    mo = _m(g, "moduli")
    tx = _m(g, "triaxial")
    tx_res = g.get(("triaxial", "", None), (None, {}))[1]
    pr = _m(g, "probes")
    fl = _m(g, "fluctuation")
    v = dict(
        recipe=recipe,
        pressure=p,
        seed=seed,
        grains=grains,
        measured_pressure=a.get("pressure"),
        assembly_steps=a.get("steps"),
        assembly_seconds=asm_res.get("seconds"),
        equilibrated=a.get("equilibrated"),
        triaxial_steps=tx.get("steps"),
        triaxial_seconds=tx_res.get("seconds"),
        failed_tasks=";".join(failed),
    )
    for k in (
        "phi",
        "e",
        "z",
        "z_star",
        "x0",
        "x2",
        "z_star_star",
        "kappa",
        "c2",
        "A2",
        "A4",
        "f2",
        "k0_estimate",
        "stress_ratio",
        "Z_1_3",
        "Z_tilde_5_3",
    ):
        v[k] = a.get(k)
    for k in ("bulk_modulus", "shear_modulus", "B_voigt", "G_voigt", "G_voigt_spin", "B_reuss"):
        v[k] = mo.get(k)
    for k in (
        "peak_q_over_sigma3",
        "eps_axial_at_peak",
        "eps_vol_at_peak",
        "q_over_sigma3_final",
        "eps_vol_final",
    ):
        v[k] = tx.get(k)
    for k in ("min_normalized_second_order_work", "plastic_directions", "plastic_modulus"):
        v[k] = pr.get(k)
    for k in (
        "theta0",
        "theta0_overlap",
        "k0",
        "k_fit_a",
        "k_fit_b",
        "k_fit_c",
        "k_fit_rms",
        "w2_vanishing_measured",
        "w2_direction_measured",
        "w2_vanishing_model",
        "w2_direction_model",
    ):
        v[k] = fl.get(k)
    row = []
    for c in cols:
        x = v.get(c)
        if isinstance(x, bool):
            x = int(x)
        row.append(x if isinstance(x, str) else _num(x))
    return row


def _cycle_table(out, path, spec, groups):
    from protocols.isotropic import TABLE_COLUMNS

    cols = ["recipe", "start_pressure", "seed"] + TABLE_COLUMNS
    if "moduli" in spec and spec["moduli"]["levels"]:
        cols += LEVEL_MODULI
    rows = []
    st = spec["study"]
    for recipe in st["recipes"]:
        for p in st["pressures"]:
            for seed in st["seeds"]:
                g = groups.get((recipe, p, seed), {})
                v = g.get((path, path, None))
                if not v:
                    continue
                for r in v[1]["rows"]:
                    row = [recipe, p, seed] + list(r)
                    if len(cols) > len(TABLE_COLUMNS) + 3:
                        mo = _m(g, "moduli", path, int(r[0]))
                        row += [_num(mo.get(k)) for k in LEVEL_MODULI]
                    rows.append(row)
    common.write_csv(out / f"{path}.csv", cols, rows, overwrite=True)
    return cols, rows


def _probe_table(out, spec, groups):
    cols = [
        "recipe",
        "pressure",
        "seed",
        "alpha_deg",
        "deps_axial",
        "deps_lateral",
        "deps_axial_plastic",
        "deps_lateral_plastic",
        "normalized_second_order_work",
    ]
    rows = []
    st = spec["study"]
    for recipe in st["recipes"]:
        for p in st["pressures"]:
            for seed in st["seeds"]:
                m = _m(groups.get((recipe, p, seed), {}), "probes")
                for k, al in enumerate(m.get("alpha_deg", [])):
                    rows.append(
                        [
                            recipe,
                            p,
                            seed,
                            al,
                            *m["strain_plane"][k],
                            *m["plastic_plane"][k],
                            m["normalized_second_order_work"][k],
                        ]
                    )
    common.write_csv(out / "stress_probes.csv", cols, rows, overwrite=True)
    return rows


SOW_COLUMNS = [
    "recipe",
    "pressure",
    "seed",
    "stop",
    "eps_axial",
    "gamma_over_theta0",
    "theta_over_theta0",
    "z",
    "q_over_sigma3",
    "min_normalized_w2",
    "stress_direction_deg",
    "strain_direction_deg",
    "model_min_normalized_w2",
]


def _second_order_work_table(out, spec, groups):
    rows = []
    st = spec["study"]
    for recipe in st["recipes"]:
        for p in st["pressures"]:
            for seed in st["seeds"]:
                m = _m(groups.get((recipe, p, seed), {}), "fluctuation")
                if not m:
                    continue
                mg = [x["gamma_over_theta0"] for x in m["model"]]
                mw = [x["min_normalized_w2"] for x in m["model"]]
                for x in m["measured"]:
                    g = x["gamma_over_theta0"]
                    wm = float(np.interp(g, mg, mw)) if mg and mg[0] <= g <= mg[-1] else NAN
                    rows.append([recipe, p, seed] + [x[c] for c in SOW_COLUMNS[3:-1]] + [wm])
    common.write_csv(out / "second_order_work.csv", SOW_COLUMNS, rows, overwrite=True)
    return rows


def _link_states(out: Path, tasks, results) -> None:
    """DIR/states/: hard links (copies where links fail) to the task states."""
    new = out / f".states-{uuid.uuid4().hex[:8]}"
    new.mkdir()
    for t in tasks:
        if t.name not in results or t.kind in ("moduli", "probes", "fluctuation", "strain_probes"):
            continue
        base = f"{t.recipe}-P{t.pressure:g}-seed{t.seed}"
        src = out / "tasks" / t.key
        if t.kind == "assemble":
            pairs = [(src / "state.h5", new / f"{base}.h5")]
        elif t.kind == "triaxial":
            pairs = [
                (src / "state.h5", new / f"{base}-triaxial.h5"),
                (src / "table.csv", new / f"{base}-triaxial.csv"),
            ]
            for f in results[t.name].get("files", {}).get("stops", []):
                pairs.append((src / f, new / f"{base}-triaxial-{Path(f).name}"))
        else:
            d = new / f"{base}-{t.kind}"
            d.mkdir()
            pairs = [(src / "table.csv", d / "table.csv")] + [
                (src / f, d / Path(f).name) for f in results[t.name]["files"]["levels"]
            ]
        for a, b in pairs:
            if not a.exists():
                continue
            try:
                os.link(a, b)
            except OSError:
                shutil.copy2(a, b)
    old = out / "states"
    # another run on DIR may swap its own states/ in at the same time: retry (the last
    # one wins; both hold links to the same task files)
    for attempt in range(20):
        trash = out / f".states-old-{uuid.uuid4().hex[:8]}"
        try:
            os.rename(old, trash)
        except FileNotFoundError:
            pass
        try:
            os.rename(new, old)
            break
        except OSError:  # ENOTEMPTY/EEXIST: the other run's states/ came in
            if attempt == 19:
                raise
        finally:
            shutil.rmtree(trash, ignore_errors=True)


# ------------------------------------------------------------------ figures
def _plt():
    from openmm_gran.plotting import _plt as plt

    return plt()


def _save(fig, path):
    from openmm_gran.plotting import save_figure

    fig.tight_layout()
    save_figure(fig, path, overwrite=True)


def _stats(values):
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    if len(v) == 0:
        return NAN, NAN
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0


def _colours(recipes):
    cyc = ["C0", "C3", "C2", "C1", "C4", "C5"]
    return {r: cyc[k % len(cyc)] for k, r in enumerate(recipes)}


def _title(spec, what):
    st = spec["study"]
    return (
        f"{st.get('name', 'study')}: {what}, N = {st['grains']}, "
        f"mean ± s.d. over {len(st['seeds'])} seed(s)"
    )


def _fig_states(path, cols, rows, spec):
    plt = _plt()
    c = {k: i for i, k in enumerate(cols)}
    st = spec["study"]
    col = _colours(st["recipes"])
    fig, axs = plt.subplots(1, 3, figsize=(12, 3.6))
    for ax, key, lab in zip(axs, ("phi", "z_star", "x0"), ("Φ", "z*", "x0")):
        for r in st["recipes"]:
            xs, ms, ss = [], [], []
            for p in st["pressures"]:
                m, s = _stats(
                    [
                        row[c[key]]
                        for row in rows
                        if row[c["recipe"]] == r and row[c["pressure"]] == p
                    ]
                )
                xs.append(p)
                ms.append(m)
                ss.append(s)
            ax.errorbar(xs, ms, yerr=ss, marker="o", capsize=3, color=col[r], label=r)
        if len(st["pressures"]) > 1:
            ax.set_xscale("log")
        ax.set_xlabel("P (Pa)")
        ax.set_ylabel(lab)
    axs[0].legend(title="recipe")
    fig.suptitle(_title(spec, "assembled states"))
    _save(fig, path)


def _level_groups(ccols, crows, recipe, key):
    """[(target, direction, mean P, mean y, sd y)] over seeds, per level."""
    c = {k: i for i, k in enumerate(ccols)}
    by = defaultdict(list)
    for r in crows:
        if r[0] == recipe:
            by[(r[1], int(r[c["level"]]))].append(r)
    out = []
    for (_p0, _lev), rs in sorted(by.items()):
        pm, _ = _stats([x[c["pressure"]] for x in rs])
        ym, ys = _stats([x[c[key]] for x in rs])
        zm, zs = _stats([x[c["z_star"]] for x in rs])
        out.append((rs[0][c["target"]], int(rs[0][c["direction"]]), pm, ym, ys, zm, zs))
    return out


def _fig_cycle(path, kind, ccols, crows, spec):
    plt = _plt()
    st = spec["study"]
    col = _colours(st["recipes"])
    keys = [("phi", "Φ"), ("z_star", "z*")] + ([("k0", "K0")] if kind == "oedometric" else [])
    fig, axs = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.6))
    for ax, (key, lab) in zip(axs, keys):
        for r in st["recipes"]:
            pts = _level_groups(ccols, crows, r, key)
            for d, ls, mk in ((1, "-", "o"), (-1, "--", "s")):
                q = [x for x in pts if x[1] == d]
                if d < 0 and pts:  # unloading starts at the top level
                    top = [x for x in pts if x[1] == 1]
                    q = top[-1:] + q
                if not q:
                    continue
                xi = 2 if kind == "isotropic" else 0  # measured P, or the σzz level
                ax.errorbar(
                    [x[xi] for x in q],
                    [x[3] for x in q],
                    yerr=[x[4] for x in q],
                    ls=ls,
                    marker=mk,
                    capsize=2,
                    color=col[r],
                    ms=4,
                    label=f"{r} {'loading' if d > 0 else 'unloading'}",
                )
        ax.set_xscale("log")
        ax.set_xlabel("P (Pa)" if kind == "isotropic" else "σzz (Pa)")
        ax.set_ylabel(lab)
    axs[0].legend(fontsize=7)
    fig.suptitle(_title(spec, f"{kind} cycle"))
    _save(fig, path)


def _fig_triaxial(path, out, spec, groups):
    from protocols.triaxial import TABLE_COLUMNS

    plt = _plt()
    st = spec["study"]
    col = _colours(st["recipes"])
    emax = spec["triaxial"]["axial_strain"]
    grid = np.linspace(0.0, emax, 201)
    fig, axs = plt.subplots(1, 2, figsize=(10, 3.8))
    ci = {k: i for i, k in enumerate(TABLE_COLUMNS)}
    styles = ["-", "--", ":", "-."]
    for r in st["recipes"]:
        for ip, p in enumerate(st["pressures"]):
            curves = {"q_over_sigma3": [], "eps_vol": []}
            for seed in st["seeds"]:
                v = groups.get((r, p, seed), {}).get(("triaxial", "", None))
                if not v:
                    continue
                t = np.loadtxt(
                    out / "tasks" / v[0].key / "table.csv", delimiter=",", skiprows=1, ndmin=2
                )
                ea = t[:, ci["eps_axial"]]
                for k in curves:
                    curves[k].append(np.interp(grid, ea, t[:, ci[k]]))
            if not curves["q_over_sigma3"]:
                continue
            for ax, k in zip(axs, curves):
                y = np.array(curves[k])
                m = y.mean(0)
                s = y.std(0, ddof=1) if len(y) > 1 else np.zeros_like(m)
                lab = f"{r}, σ3 = {p:g} Pa" if len(st["pressures"]) > 1 else r
                ax.plot(
                    100 * grid,
                    100 * m if k == "eps_vol" else m,
                    color=col[r],
                    ls=styles[ip % 4],
                    label=lab,
                )
                f = 100.0 if k == "eps_vol" else 1.0
                ax.fill_between(100 * grid, f * (m - s), f * (m + s), color=col[r], alpha=0.2)
    axs[0].set_ylabel("q/σ3")
    axs[1].set_ylabel("ε_v (%), compression > 0")
    for ax in axs:
        ax.set_xlabel("ε_a (%)")
    axs[0].legend()
    fig.suptitle(_title(spec, "triaxial compression"))
    _save(fig, path)


def _moduli_points(cols, rows, cycles, spec):
    """[(recipe, group id, P, z*, B, G, B_voigt, G_voigt_spin, B_reuss)] per state."""
    c = {k: i for i, k in enumerate(cols)}
    pts = []
    for r in rows:
        pts.append(
            (
                r[c["recipe"]],
                ("assembled", r[c["pressure"]]),
                r[c["measured_pressure"]],
                r[c["z_star"]],
                r[c["bulk_modulus"]],
                r[c["shear_modulus"]],
                r[c["B_voigt"]],
                r[c["G_voigt_spin"]],
                r[c["B_reuss"]],
            )
        )
    for path, (ccols, crows) in cycles.items():
        if "bulk_modulus" not in ccols:
            continue
        k = {n: i for i, n in enumerate(ccols)}
        for r in crows:
            pts.append(
                (
                    r[0],
                    (path, r[1], int(r[k["level"]])),
                    r[k["pressure"]],
                    r[k["backbone_coordination"]],
                    r[k["bulk_modulus"]],
                    r[k["shear_modulus"]],
                    r[k["B_voigt"]],
                    r[k["G_voigt_spin"]],
                    r[k["B_reuss"]],
                )
            )
    return pts


def _fig_moduli(path, cols, rows, cycles, spec):
    plt = _plt()
    st = spec["study"]
    col = _colours(st["recipes"])
    pts = _moduli_points(cols, rows, cycles, spec)
    fig, axs = plt.subplots(2, 2, figsize=(10, 7.5))
    for r in st["recipes"]:
        by = defaultdict(list)
        for x in pts:
            if x[0] == r:
                by[x[1]].append(x)
        agg = []
        for _gid, xs in by.items():
            agg.append([_stats([x[i] for x in xs]) for i in range(2, 9)])
        agg = [a for a in agg if np.isfinite(a[2][0])]
        if not agg:
            continue
        agg.sort(key=lambda a: a[0][0])
        P = np.array([a[0][0] for a in agg])
        Z = np.array([a[1] for a in agg])
        for row, (im, name, iv, ir) in enumerate(((2, "B", 4, 6), (3, "G", 5, None))):
            M = np.array([a[im] for a in agg])
            V = np.array([a[iv] for a in agg])
            for ax, x, xerr in ((axs[row, 0], P, None), (axs[row, 1], Z[:, 0], Z[:, 1])):
                ax.errorbar(
                    x,
                    M[:, 0],
                    yerr=M[:, 1],
                    xerr=xerr,
                    ls="none",
                    marker="o",
                    ms=4,
                    capsize=2,
                    color=col[r],
                    label=f"{r}: {name}",
                )
                ax.plot(
                    x,
                    V[:, 0],
                    ls="none",
                    marker="v",
                    mfc="none",
                    color=col[r],
                    label=f"{r}: Voigt" + (" (common spin)" if name == "G" else ""),
                )
                if ir is not None:
                    R = np.array([a[ir] for a in agg])
                    ax.plot(
                        x,
                        R[:, 0],
                        ls="none",
                        marker="^",
                        mfc="none",
                        color=col[r],
                        label=f"{r}: Reuss",
                    )
    ps = [x[2] for x in pts if x[2] is not None and np.isfinite(x[2]) and x[2] > 0]
    wide = bool(ps) and max(ps) > 1.5 * min(ps)
    for row, name in enumerate(("B", "G")):
        if wide:  # several decades: log-log, as in [Roux-review]
            axs[row, 0].set_xscale("log")
            axs[row, 0].set_yscale("log")
        axs[row, 0].set_xlabel("P (Pa)")
        if wide:
            axs[row, 1].set_yscale("log")
        axs[row, 1].set_xlabel("z*")
        for ax in axs[row]:
            ax.set_ylabel(f"{name} (Pa)")
    if axs[0, 0].get_legend_handles_labels()[0]:  # none when every moduli task failed
        axs[0, 0].legend(fontsize=7)
    fig.suptitle(_title(spec, "elastic moduli (assembled states and cycle levels)"))
    _save(fig, path)


def _fig_probes(path, spec, groups):
    plt = _plt()
    st = spec["study"]
    col = _colours(st["recipes"])
    fig, axs = plt.subplots(1, 2, figsize=(10, 4.2))
    styles = ["-", "--", ":", "-."]
    for r in st["recipes"]:
        for ip, p in enumerate(st["pressures"]):
            for js, seed in enumerate(st["seeds"]):
                m = _m(groups.get((r, p, seed), {}), "probes")
                if not m:
                    continue
                e = np.array(m["strain_plane"] + m["strain_plane"][:1])
                lab = f"{r} P={p:g}" if js == 0 else None
                axs[0].plot(
                    e[:, 1], e[:, 0], color=col[r], ls=styles[ip % 4], lw=1, label=lab, marker="."
                )
                a = np.array(m["alpha_deg"])
                axs[1].plot(
                    a,
                    m["normalized_second_order_work"],
                    color=col[r],
                    ls=styles[ip % 4],
                    lw=1,
                    label=lab,
                    marker=".",
                )
    axs[0].set_xlabel("(dε_xx + dε_yy)/√2")
    axs[0].set_ylabel("dε_axial")
    axs[0].set_aspect("equal", adjustable="datalim")
    axs[1].set_xlabel("stress direction α (deg)")
    axs[1].set_ylabel("dσ:dε / (|dσ||dε|)")
    axs[1].axhline(0.0, color="k", lw=0.5)
    axs[0].legend(fontsize=7)
    fig.suptitle(
        _title(spec, "static stress probes: response envelopes").replace(
            "mean ± s.d. over", "one curve per seed,"
        )
    )
    _save(fig, path)


def _fig_second_order_work(path, spec, groups):
    """[LaRagione2024] comparison (module doc)."""
    plt = _plt()
    st = spec["study"]
    col = _colours(st["recipes"])
    fig, axs = plt.subplots(1, 2, figsize=(11, 4.2))
    styles = ["-", "--", ":", "-."]
    gmax = spec["fluctuation"]["g_max"]
    paper = np.linspace(0.0, gmax, 101)
    n = 0
    for r in st["recipes"]:
        for ip, p in enumerate(st["pressures"]):
            for js, seed in enumerate(st["seeds"]):
                m = _m(groups.get((r, p, seed), {}), "fluctuation")
                if not m:
                    continue
                n += 1
                lab = f"{r} P={p:g} seed {seed}"
                ls = styles[(ip * len(st["seeds"]) + js) % 4]
                g = [x["gamma_over_theta0"] for x in m["measured"]]
                w = [x["min_normalized_w2"] for x in m["measured"]]
                axs[0].plot(g, w, color=col[r], ls=ls, marker="o", ms=4, label=f"DEM probes, {lab}")
                mg = [x["gamma_over_theta0"] for x in m["model"]]
                mw = [x["min_normalized_w2"] for x in m["model"]]
                axs[0].plot(
                    mg,
                    mw,
                    color=col[r],
                    ls=ls,
                    lw=2.2,
                    alpha=0.5,
                    label=f"model, k fit {m['k_fit_a']:.2f}, {m['k_fit_b']:.2f}, "
                    f"{m['k_fit_c']:.2f}",
                )
                for key, mk in (("w2_vanishing_measured", "v"), ("w2_vanishing_model", "s")):
                    if m.get(key) is not None:
                        axs[0].axvline(m[key], color=col[r], ls=ls, lw=0.8)
                        axs[0].plot([m[key]], [0.0], marker=mk, color=col[r], ms=8, mfc="none")
                pth = m["path"]
                axs[1].plot(
                    pth["gamma_over_theta0"],
                    pth["z"],
                    color=col[r],
                    ls=ls,
                    lw=0.8,
                    label=f"measured, {lab}",
                )
                axs[1].plot(
                    paper,
                    np.polyval([m["k_fit_a"], m["k_fit_b"], m["k_fit_c"]], paper),
                    color=col[r],
                    ls=ls,
                    lw=2,
                    alpha=0.6,
                    label="its fit",
                )
    axs[1].plot(
        paper,
        np.polyval([0.5, -1.6, 6.0], paper),
        color="k",
        ls=":",
        label="[LaRagione2024] fit 0.5, -1.6, 6",
    )
    axs[0].axhline(0.0, color="k", lw=0.5)
    axs[0].set_xlabel("γ/Θ0")
    axs[0].set_ylabel("min dσ:dε / (|dσ||dε|)")
    axs[0].set_title("second-order work (∇ measured, □ model: first zero)", fontsize=9)
    axs[0].set_xlim(0.0, gmax)
    axs[1].set_xlabel("γ/Θ0")
    axs[1].set_ylabel("coordination k (contacts per grain)")
    axs[1].set_xlim(0.0, gmax)
    for ax in axs:
        ax.legend(fontsize=6)
    fig.suptitle(
        _title(spec, "[LaRagione2024] second-order work along the triaxial path").replace(
            "mean ± s.d. over", "one curve per realisation,"
        )
    )
    _save(fig, path)
