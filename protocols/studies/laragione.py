"""The [strain_probes] section of a study: [LaRagione2024] as the paper made it (Sect. 2-3,
Figs. 3, 6, 7), on the constant-pressure path of [triaxial] ``constant_pressure = true``.

One ``strain_probes`` task per triaxial test: at every creep stop, strain probes through the
dynamics (:mod:`probes.strain_probes`: strain increments rho in the directions ``alphas`` of
the Rendulic strain plane, re-equilibrated at fixed cell, W2 / (|dσ| rho)) and, as a second
column, the static elastoplastic stress probes of the frozen network
(:mod:`probes.stress_probes`, ``static_directions`` directions); along the path Θ0 of the
assembled state ([LaRagione2024] Eq. 42, :func:`protocols.studies.tasks.fluctuation_reference`),
γ/Θ0, the coordination fit k = a (γ/Θ0)^2 + b γ/Θ0 + c (Fig. 3; the paper's 0.5, -1.6, 6)
over 0 <= γ/Θ0 <= ``fit_max``, the model of :mod:`probes.fluctuation` with that fit (its
first W2 = 0 up to ``g_max``) and the DEM's first W2 <= 0 (the first stop whose smallest
W2 over the probes is <= 0, interpolated linearly in γ/Θ0 from the stop before; or none up
to the last stop, with the smallest W2 found). The asymmetry of the tangent stiffness (Fig. 7)
is measured as η4 - η5 = A_3311 - A_1133 of the 2x2 map fitted to the probes
(:func:`probes.strain_probes.stiffness_fit`), relative to η2 + η3, beside the model's.

Outputs (:func:`write_outputs`, rewritten at every invocation): ``DIR/strain_probes.csv``
(one row per realisation and stop, :data:`STOP_COLUMNS` and the W2 of each direction),
``DIR/laragione.json`` (per realisation and pooled: the fit, the model's and the DEM's
vanishing, beside the paper's numbers :data:`PAPER`), and the figures
``DIR/figures/lara_coordination.png``, ``lara_w2_path.png``, ``lara_w2_diagrams.png``
(Fig. 6), ``lara_asymmetry.png`` (Fig. 7).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Callable

    from openmm_gran.state.state import State
    from protocols.study import Task

#: the keys of [strain_probes] and their defaults (SI units; angles in degrees)
KEYS = {
    "alphas": list,
    "rho": float,
    "inertial_number": float,
    "max_steps": int,
    "force_tol": float,
    "kinetic_tol": float,
    "static_directions": int,
    "static_relative_amplitude": float,
    "fit_max": float,
    "g_max": float,
}
DEFAULTS = dict(
    alphas=[float(a) for a in range(110, 161, 5)],
    rho=1e-6,
    inertial_number=1e-4,
    max_steps=100_000,
    force_tol=1e-4,
    kinetic_tol=1e-10,
    static_directions=36,
    static_relative_amplitude=1e-3,
    fit_max=1.2,
    g_max=3.0,
)
#: [LaRagione2024]: the coordination fit (Fig. 3), the DEM's first W2 < 0 (Fig. 6), the
#: model's (Sect. 3)
PAPER = dict(
    k_fit=[0.5, -1.6, 6.0],
    dem_vanishing=0.55,
    dem_direction_deg=130.0,
    model_vanishing=0.93,
    model_direction_deg=150.0,
)
STOP_COLUMNS = [
    "recipe",
    "pressure",
    "seed",
    "stop",
    "eps_axial",
    "gamma_over_theta0",
    "theta_over_theta0",
    "q_over_p0",
    "q_n_over_p0",
    "q_t_over_p0",
    "k",
    "phi_hat_over_phi_iso",
    "min_w2",
    "min_w2_direction_deg",
    "static_min_w2",
    "asymmetry_ratio",
    "model_asymmetry_ratio",
    "model_min_w2",
    "drift_ratio",
    "converged",
    "steps_max",
]


def check_spec(spec: dict, where: str, error: type[Exception]) -> None:
    """Fill the defaults of [strain_probes] and check it (``error``: the exception)."""
    if "strain_probes" not in spec:
        return
    s = spec["strain_probes"]
    for k, v in DEFAULTS.items():
        s.setdefault(k, list(v) if isinstance(v, list) else v)
    t = spec.get("triaxial")
    if t is None or not t.get("stops") or not t.get("constant_pressure"):
        raise error(
            f"{where}: [strain_probes] probes the creep stops of the constant-"
            "pressure path: it needs [triaxial] with stops and constant_pressure "
            "= true"
        )
    try:
        s["alphas"] = [float(a) for a in s["alphas"]]
    except (TypeError, ValueError):
        raise error(f"{where}: [strain_probes] alphas must be numbers (degrees)") from None
    if len(s["alphas"]) < 2:
        raise error(f"{where}: [strain_probes] alphas needs 2 or more directions")
    for k in (
        "rho",
        "inertial_number",
        "force_tol",
        "kinetic_tol",
        "static_relative_amplitude",
        "fit_max",
        "g_max",
    ):
        if not (math.isfinite(s[k]) and s[k] > 0):
            raise error(f"{where}: [strain_probes] {k} must be > 0, got {s[k]}")
    if s["static_directions"] < 4 or s["max_steps"] < 1:
        raise error(f"{where}: [strain_probes] static_directions must be >= 4 and max_steps >= 1")


def tasks(spec: dict, tag: str, grp: dict, asm: Task, tx: Task, task_cls: type[Task]) -> list[Task]:
    """The strain_probes task of the triaxial test ``tx`` (module doc) on the state of the
    assembly task ``asm``; ``task_cls``: protocols.study.Task (passed in: this module is
    imported by protocols.study)."""
    s = dict(spec["strain_probes"], platform=spec["study"]["platform"])
    return [
        task_cls(
            f"strain_probes[{tag}]",
            "strain_probes",
            s,
            {
                "state": (asm.name, "state.h5"),
                "table": (tx.name, "table.csv"),
                "stops": (tx.name, "stops"),
            },
            **grp,
        )
    ]


# ------------------------------------------------------------------ the task
def run_task(
    params: dict,
    inputs: dict,
    out: Path,
    reference: Callable[[State], dict],
    static: Callable[..., dict],
) -> dict:
    """The strain_probes task (module doc); ``reference`` and ``static`` are
    studies.tasks.fluctuation_reference and the static probes task."""
    from openmm_gran.files.state_file import load_state
    from probes import fluctuation as fl
    from protocols.triaxial import columns_for

    ref = reference(load_state(inputs["state"]))
    p0 = ref["pressure"]
    t = np.loadtxt(inputs["table"], delimiter=",", skiprows=1, ndmin=2)
    c = {name: t[:, k] for k, name in enumerate(columns_for(True))}
    g = c["gamma"] / ref["theta0"]
    fit, rms = fl.fit_coordination(g, c["k"], params["fit_max"])
    van = fl.first_vanishing(fit, fit[2], params["g_max"])
    rows = np.flatnonzero(c["stop"] == 1)
    sdir = Path(inputs["stops"])
    files = sorted(sdir.glob("stop-*.h5")) if sdir.is_dir() else []
    if len(rows) != len(files) or len(files) < 2:
        raise RuntimeError(
            f"strain_probes: {len(rows)} creep-stop rows in the table, "
            f"{len(files)} stop states in {sdir} (2 or more needed)"
        )
    stops = []
    for k, (r, f) in enumerate(zip(rows, files)):
        row = {name: float(c[name][r]) for name in c}
        stops.append(_probe_stop(k, f, row, g[r], ref, p0, fit, params, static, out))
    cross = _crossing([s["gamma_over_theta0"] for s in stops], [s["min_w2"] for s in stops])
    if cross["found"]:
        cross["direction_deg"] = stops[cross["index"]]["min_w2_direction_deg"]
    scross = _crossing([s["gamma_over_theta0"] for s in stops], [s["static_min_w2"] for s in stops])
    return {
        "measures": dict(
            theta0=ref["theta0"],
            k0=ref["k0"],
            pressure=p0,
            k_fit=list(fit),
            k_fit_rms=rms,
            model_vanishing=van["gamma_over_theta0"],
            model_direction_deg=van["direction_deg"],
            dem_vanishing=cross,
            static_vanishing=scross,
            stops=stops,
            path=dict(
                gamma_over_theta0=g.tolist(),
                k=c["k"].tolist(),
                theta_over_theta0=(c["theta"] / ref["theta0"]).tolist(),
                q_over_p0=(c["q"] / (2 * p0)).tolist(),
                q_n_over_p0=(c["q_n"] / (2 * p0)).tolist(),
                q_t_over_p0=(c["q_t"] / (2 * p0)).tolist(),
            ),
        )
    }


def _crossing(g, w) -> dict:
    """probes.fluctuation.first_crossing over the finite samples, with the smallest W2
    found and the last γ/Θ0 probed."""
    from probes import fluctuation as fl

    ok = [(a, b) for a, b in zip(g, w) if b is not None and np.isfinite(b)]
    if not ok:
        return dict(found=False, g=None, index=None, smallest=None, last=None)
    res = fl.first_crossing([a for a, _ in ok], [b for _, b in ok])
    if res["found"]:
        res["index"] = [k for k, x in enumerate(w) if x is not None and np.isfinite(x)][
            res["index"]
        ]
    res["smallest"] = float(min(b for _, b in ok))
    res["last"] = float(ok[-1][0])
    return res


def _probe_stop(k, f, row, g, ref, p0, fit, params, static, out) -> dict:
    """The strain and static probes of one stop state ``f``, with the model there."""
    from openmm_gran.files.state_file import load_state
    from probes.solvers import SolveError
    from probes.strain_probes import strain_campaign

    th0 = ref["theta0"]
    res = dict(
        stop=k,
        file=f.name,
        eps_axial=row["eps_axial"],
        gamma_over_theta0=float(g),
        theta_over_theta0=row["theta"] / th0,
        q_over_p0=row["q"] / (2 * p0),
        q_n_over_p0=row["q_n"] / (2 * p0),
        q_t_over_p0=row["q_t"] / (2 * p0),
        k=row["k"],
        phi_hat_over_phi_iso=row["phi_hat_over_phi_iso"],
    )
    try:
        camp = strain_campaign(
            load_state(str(f)),
            params["alphas"],
            params["rho"],
            platform=params["platform"],
            inertial_number=params["inertial_number"],
            max_steps=params["max_steps"],
            force_tol=params["force_tol"],
            kinetic_tol=params["kinetic_tol"],
        )
        res.update(
            min_w2=camp["min_normalized_w2"],
            min_w2_direction_deg=camp["min_direction_deg"],
            w2=[p["normalized_second_order_work"] for p in camp["probes"]],
            alphas=[p["alpha_deg"] for p in camp["probes"]],
            converged=camp["all_converged"],
            drift_ratio=camp.get("drift_ratio"),
            asymmetry_ratio=camp["asymmetry_ratio"],
            tangent=camp["tangent"],
            steps_max=max(p["steps"] for p in camp["probes"]),
            seconds=camp["seconds"],
        )
    except SolveError as exc:  # the stop did not come to rest: recorded, not fatal
        res.update(min_w2=None, min_w2_direction_deg=None, converged=False, error=str(exc))
    sp = static(
        dict(
            directions=params["static_directions"],
            axis=2,
            relative_amplitude=params["static_relative_amplitude"],
            tangential=None,
        ),
        {"state": str(f)},
        out,
    )["measures"]
    res["static_min_w2"] = sp["min_normalized_second_order_work"]
    res.update(_model_at(g, fit, params["alphas"]))
    return res


def _model_at(g, fit, alphas) -> dict:
    """The model of probes.fluctuation at γ/Θ0 = g with the fit: the smallest normalised
    W2 over ``alphas`` and (η4 - η5)/(η2 + η3)."""
    from probes import fluctuation as fl

    if np.polyval(fit, g) <= 0:
        return dict(model_min_w2=None, model_asymmetry_ratio=None)
    st = fl.state_at(float(g), tuple(fit), fit[2])
    eta = np.array(st["eta"])
    _, cosw = fl.forward_cosines(eta, np.asarray(alphas, float))
    return dict(
        model_min_w2=float(np.min(cosw)),
        model_asymmetry_ratio=float((eta[3] - eta[4]) / (eta[1] + eta[2])),
    )


# ------------------------------------------------------------------ outputs
def write_outputs(out: str | Path, spec: dict, tasks_: list, results: dict) -> None:
    """strain_probes.csv, laragione.json and the figures (module doc)."""
    if "strain_probes" not in spec:
        return
    out = Path(out)
    runs = [
        (t, results[t.name]["measures"])
        for t in tasks_
        if t.kind == "strain_probes" and t.name in results
    ]
    alphas = spec["strain_probes"]["alphas"]
    cols = STOP_COLUMNS + [f"w2_{a:g}" for a in alphas]
    rows = []
    for t, m in runs:
        for s in m["stops"]:
            w = dict(zip(s.get("alphas", []), s.get("w2", [])))
            rows.append(
                [t.recipe, t.pressure, t.seed]
                + [s.get(c) for c in STOP_COLUMNS[3:]]
                + [w.get(a) for a in alphas]
            )
    _csv(out / "strain_probes.csv", cols, rows)
    summary = _summary(runs)
    tmp = out / ".laragione.json.tmp"
    tmp.write_text(json.dumps(summary, indent=1, default=_jsonable))
    tmp.replace(out / "laragione.json")
    if runs:
        from protocols.studies.laragione_figures import figures

        figures(out / "figures", spec, runs, summary)


def _jsonable(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    raise TypeError(type(v).__name__)


def _csv(path: Path, cols, rows) -> None:
    def fmt(v):
        if isinstance(v, (bool, np.bool_)):
            return str(int(v))
        if isinstance(v, (float, np.floating)):
            return repr(float(v)) if math.isfinite(float(v)) else "nan"
        return "nan" if v is None else str(v)

    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(
        ",".join(cols) + "\n" + "".join(",".join(fmt(v) for v in r) + "\n" for r in rows)
    )
    tmp.replace(path)


def _summary(runs) -> dict:
    """Per realisation and pooled (mean ± s.d. over the realisations): the fit, the
    model's and the DEM's vanishing (module doc), beside PAPER."""
    per = []
    for t, m in runs:
        d, s = m["dem_vanishing"], m["static_vanishing"]
        per.append(
            dict(
                seed=t.seed,
                recipe=t.recipe,
                pressure=t.pressure,
                theta0=m["theta0"],
                k0=m["k0"],
                k_fit=m["k_fit"],
                k_fit_rms=m["k_fit_rms"],
                model_vanishing=m["model_vanishing"],
                model_direction_deg=m["model_direction_deg"],
                dem_vanishing=d.get("g"),
                dem_direction_deg=d.get("direction_deg"),
                dem_found=d["found"],
                dem_smallest_w2=d.get("smallest"),
                dem_last_probed=d.get("last"),
                static_vanishing=s.get("g"),
                static_smallest_w2=s.get("smallest"),
                all_converged=all(x.get("converged") for x in m["stops"]),
            )
        )

    def ms(key):
        v = [x[key] for x in per if x[key] is not None]
        if not v:
            return None
        v = np.asarray(v, float)
        return dict(
            mean=v.mean(axis=0).tolist(),
            sd=(v.std(axis=0, ddof=1).tolist() if len(v) > 1 else None),
            n=len(v),
        )

    pooled = {
        k: ms(k)
        for k in (
            "theta0",
            "k_fit",
            "model_vanishing",
            "model_direction_deg",
            "dem_vanishing",
            "dem_direction_deg",
            "dem_smallest_w2",
            "static_vanishing",
            "static_smallest_w2",
        )
    }
    pooled["dem_found"] = f"{sum(x['dem_found'] for x in per)} of {len(per)}"
    return dict(paper=PAPER, realisations=per, pooled=pooled)
