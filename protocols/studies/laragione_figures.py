"""The figures of the [strain_probes] section (protocols.studies.laragione): the coordination
against γ/Θ0 with the fits (the paper's Fig. 3), the smallest W2 along the path, the
circular diagrams of W2 (Fig. 6) and the asymmetry of the tangent stiffness (Fig. 7)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the annotations only
    from pathlib import Path


def _plt():
    from openmm_gran.plotting import _plt as plt

    return plt()


def _save(fig, path):
    from openmm_gran.plotting import save_figure

    fig.tight_layout()
    save_figure(fig, path, overwrite=True)


def _title(spec, what):
    st = spec["study"]
    return (
        f"{what}\n{st.get('name', 'study')}, N = {st['grains']}, p0 = "
        f"{st['pressures'][0]:g} Pa, {len(st['seeds'])} realisation(s)"
    )


def figures(fdir: Path, spec: dict, runs: list, summary: dict) -> None:
    """The four figures (module doc) in the directory ``fdir``; ``runs``: (task, measures)
    of each strain_probes task; ``summary["paper"]``: the published values."""
    fdir.mkdir(parents=True, exist_ok=True)
    _coordination(fdir / "lara_coordination.png", spec, runs, summary["paper"])
    _w2_path(fdir / "lara_w2_path.png", spec, runs, summary["paper"])
    _diagrams(fdir / "lara_w2_diagrams.png", spec, runs)
    _asymmetry(fdir / "lara_asymmetry.png", spec, runs)


def _coordination(path, spec, runs, PAPER):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    gmax = spec["strain_probes"]["fit_max"]
    x = np.linspace(0, gmax, 101)
    for k, (t, m) in enumerate(runs):
        p = m["path"]
        ax.plot(p["gamma_over_theta0"], p["k"], color=f"C{k}", lw=0.7, label=f"DEM, seed {t.seed}")
        a, b, c = m["k_fit"]
        ax.plot(
            x,
            np.polyval(m["k_fit"], x),
            color=f"C{k}",
            ls="--",
            label=f"fit {a:.2f}, {b:.2f}, {c:.2f}",
        )
    ax.plot(
        x,
        np.polyval(PAPER["k_fit"], x),
        color="k",
        ls=":",
        lw=2,
        label="[LaRagione2024] Fig. 3 fit: 0.5, -1.6, 6",
    )
    ax.set_xlim(0, gmax)
    ax.set_xlabel("γ/Θ0 (-)")
    ax.set_ylabel("coordination k (contacts per grain)")
    ax.legend(fontsize=7)
    ax.set_title(_title(spec, "coordination along the constant-p path"), fontsize=9)
    _save(fig, path)


def _w2_path(path, spec, runs, PAPER):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for k, (t, m) in enumerate(runs):
        g = [s["gamma_over_theta0"] for s in m["stops"]]
        ax.plot(
            g,
            [_f(s["min_w2"]) for s in m["stops"]],
            "o-",
            color=f"C{k}",
            ms=3,
            label=f"DEM strain probes, seed {t.seed}",
        )
        ax.plot(
            g,
            [_f(s["static_min_w2"]) for s in m["stops"]],
            "x:",
            color=f"C{k}",
            ms=4,
            label=f"static stress probes, seed {t.seed}",
        )
        ax.plot(
            g,
            [_f(s.get("model_min_w2")) for s in m["stops"]],
            "-",
            color=f"C{k}",
            lw=2,
            alpha=0.4,
            label=f"model with this fit, seed {t.seed}",
        )
    ax.axvline(
        PAPER["dem_vanishing"],
        color="k",
        ls="--",
        lw=0.8,
        label="[LaRagione2024] DEM first W2 < 0: γ/Θ0 = 0.55",
    )
    ax.axvline(
        PAPER["model_vanishing"],
        color="k",
        ls=":",
        lw=0.8,
        label="[LaRagione2024] model: γ/Θ0 = 0.93",
    )
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("γ/Θ0 (-)")
    ax.set_ylabel("min over α of W2 / (|dσ| ρ) (-)")
    ax.legend(fontsize=6)
    ax.set_title(_title(spec, "smallest normalised second-order work, 110° ≤ α ≤ 160°"), fontsize=9)
    _save(fig, path)


def _diagrams(path, spec, runs):
    """Fig. 6: W2 / (|dσ| ρ) against α_ε, radius 1 + W2 (the circle r = 1 is W2 = 0),
    one curve per stop (up to 8, evenly picked) of the first realisation."""
    plt = _plt()
    t, m = runs[0]
    stops = [s for s in m["stops"] if s.get("w2")]
    pick = stops[:: max(1, -(-len(stops) // 8))]
    fig = plt.figure(figsize=(6.5, 6.2))
    ax = fig.add_axes([0.22, 0.12, 0.7, 0.7], projection="polar")
    circ = np.linspace(np.pi / 2, np.pi, 91)
    ax.plot(circ, np.ones_like(circ), color="k", lw=0.8, label="W2 = 0")
    cmap = plt.get_cmap("viridis")
    for k, s in enumerate(pick):
        a = np.radians(s["alphas"])
        w = np.asarray([_f(x) for x in s["w2"]])
        ax.plot(
            a,
            1 + w,
            "o-",
            ms=3,
            color=cmap(k / max(1, len(pick) - 1)),
            label=f"γ/Θ0 = {s['gamma_over_theta0']:.2f}",
        )
        neg = w <= 0
        ax.plot(a[neg], 1 + w[neg], "o", color="C3", ms=6, mfc="none")
    ax.set_thetamin(90)
    ax.set_thetamax(180)
    ax.set_rlim(0, 2.05)
    ax.set_xlabel("α_ε (degrees, Rendulic strain plane)")
    ax.set_ylabel("1 + W2/(|dσ|ρ)", labelpad=25)
    ax.legend(fontsize=7, loc="lower left", bbox_to_anchor=(-0.3, -0.12))
    fig.suptitle(
        _title(
            spec,
            f"W2 circular diagrams, seed {t.seed} (open red: W2 <= 0); "
            "[LaRagione2024] Fig. 6:\nfirst W2 < 0 at γ/Θ0 = 0.55, "
            "α_ε = 130°",
        ),
        fontsize=9,
    )
    from openmm_gran.plotting import save_figure

    save_figure(fig, path, overwrite=True, dpi=100)  # no tight_layout: it misplaces a quadrant


def _asymmetry(path, spec, runs):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    for k, (t, m) in enumerate(runs):
        g = [s["gamma_over_theta0"] for s in m["stops"]]
        ax.plot(
            g,
            [_f(s.get("asymmetry_ratio")) for s in m["stops"]],
            "o-",
            ms=3,
            color=f"C{k}",
            label=f"DEM probes, seed {t.seed}",
        )
        ax.plot(
            g,
            [_f(s.get("model_asymmetry_ratio")) for s in m["stops"]],
            "-",
            lw=2,
            alpha=0.4,
            color=f"C{k}",
            label=f"model with this fit, seed {t.seed}",
        )
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("γ/Θ0 (-)")
    ax.set_ylabel("(η4 - η5)/(η2 + η3) = (A3311 - A1133)/(η2 + η3) (-)")
    ax.legend(fontsize=7)
    ax.set_title(
        _title(spec, "asymmetry of the tangent stiffness (cf. [LaRagione2024] Fig. 7, η4)"),
        fontsize=9,
    )
    _save(fig, path)


def _f(v):
    return np.nan if v is None else float(v)
