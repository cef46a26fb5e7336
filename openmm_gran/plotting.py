"""PNG figures of the protocols' tables and of the probes' curves (matplotlib, Agg).

Tables (CSV written by the protocols) are recognised from their columns
(:func:`table_kind`):

=============  ==================================================  =========================
kind           recognised by the columns                           panels
=============  ==================================================  =========================
triaxial       eps_axial, q_over_sigma3, eps_vol                   q/σ3, ε_v, Φ and z*
                                                                   against ε_a
levels         level, direction, pressure, phi, z_star, k0         Φ, z and z*, e, K0 against
                                                                   P (log scale); loading
                                                                   and unloading branches
               (protocols.isotropic and protocols.oedometric)
assembly       stage, step, time, pressure, phi, z                 P, Φ, z against time
perturbation   kick, eps_vol, p, kinetic_ratio                     ε_v, ε_z; kinetic/elastic
                                                                   energy against kick
=============  ==================================================  =========================

Strains in the tables are relative length reductions (compression positive) and are drawn
in %; stresses in Pa (kPa on the axes).

    from openmm_gran.plotting import plot_table
    plot_table("triaxial.csv", "triaxial.png")

The probes' curves (density of states, response envelopes, W2 diagrams) are drawn in their
rerun recordings (``--rrd``), not yet as PNGs.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

import numpy as np

TABLE_KINDS = ("triaxial", "levels", "assembly", "perturbation")

_SIGNATURES = {
    "triaxial": ("eps_axial", "q_over_sigma3", "eps_vol"),
    "levels": ("level", "direction", "pressure", "phi", "z_star", "k0"),
    "assembly": ("stage", "step", "time", "pressure", "phi", "z"),
    "perturbation": ("kick", "eps_vol", "p", "kinetic_ratio"),
}


class PlotError(ValueError):
    """The table cannot be plotted (the message names the file and the problem)."""


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def table_kind(columns) -> str:
    """The kind of a protocol table from its column names (see module doc)."""
    cols = set(columns)
    for kind, need in _SIGNATURES.items():
        if all(c in cols for c in need):
            return kind
    raise PlotError("unrecognised table: columns " + ", ".join(columns) + "; expected "
                    "those of a triaxial, isotropic/oedometric, assembly or perturbation "
                    "table (" + "; ".join(f"{k}: {', '.join(v)}"
                                           for k, v in _SIGNATURES.items()) + ")")


def read_table(path):
    """(columns, data (rows, columns) float) of a CSV table with a header line."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    with open(path) as f:
        header = f.readline().strip()
    if not header:
        raise PlotError(f"{path}: empty file (no header line)")
    columns = [c.strip() for c in header.split(",")]
    with open(path) as f:
        f.readline()
        if not any(line.strip() for line in f):
            raise PlotError(f"{path}: the table has no rows")
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as e:
        raise PlotError(f"{path}: not a numeric CSV table ({e})") from None
    if data.size == 0:
        raise PlotError(f"{path}: the table has no rows")
    if data.shape[1] != len(columns):
        raise PlotError(f"{path}: {data.shape[1]} values per row but {len(columns)} "
                        "column names")
    return columns, data


def plot_table(path, out, kind: str | None = None, overwrite: bool = False,
               title: str | None = None) -> str:
    """Plot the CSV table ``path`` to the PNG ``out``; returns the kind of table."""
    columns, data = read_table(path)
    try:
        return plot_rows(columns, data, out, kind=kind, overwrite=overwrite,
                         title=title or Path(path).name)
    except PlotError as e:
        raise PlotError(f"{path}: {e}") from None


def plot_rows(columns, rows, out, kind: str | None = None, overwrite: bool = False,
              title: str | None = None) -> str:
    """Plot rows (sequence of sequences, in the order of ``columns``) to the PNG ``out``;
    returns the kind of table."""
    fig, kind = table_figure(columns, rows, kind=kind, title=title)
    save_figure(fig, out, overwrite)
    return kind


def table_figure(columns, rows, kind: str | None = None, title: str | None = None):
    """(matplotlib Figure, kind) of a table (see module doc); the caller closes it."""
    data = np.asarray(rows, float).reshape(-1, len(columns))
    if len(data) == 0:
        raise PlotError("the table has no rows")
    kind = kind or table_kind(columns)
    if kind not in TABLE_KINDS:
        raise PlotError(f"unknown table kind {kind!r} (choose from {', '.join(TABLE_KINDS)})")
    missing = [c for c in _SIGNATURES[kind] if c not in columns]
    if missing:
        raise PlotError(f"a {kind} table needs the columns {', '.join(missing)}")
    col = {c: data[:, k] for k, c in enumerate(columns)}
    plt = _plt()
    fig = {"triaxial": _triaxial, "levels": _levels, "assembly": _assembly,
           "perturbation": _perturbation}[kind](plt, col)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig, kind


def save_figure(fig, out, overwrite: bool = False, dpi: int = 120) -> None:
    """Write a matplotlib figure to the PNG ``out`` atomically and close it."""
    from .io import _commit, check_writable

    out = Path(out)
    check_writable(out, overwrite)
    directory = out.parent if str(out.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{out.name}.", suffix=".png")
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=dpi, format="png")
        _commit(tmp, out, overwrite)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    finally:
        _plt().close(fig)


def _pct(v):
    return 100.0 * np.asarray(v, float)


def _triaxial(plt, c):
    fig, ax = plt.subplots(2, 2, figsize=(10, 7.5), sharex=True)
    ea = _pct(c["eps_axial"])
    stop = c.get("stop", np.zeros_like(ea))
    ax[0, 0].plot(ea, c["q_over_sigma3"], "-", color="C0", lw=1.2)
    if np.any(stop > 0):
        ax[0, 0].plot(ea[stop > 0], c["q_over_sigma3"][stop > 0], "o", color="C3", ms=4,
                      label="creep stop")
        ax[0, 0].legend()
    if "sigma_zz" in c and np.all(np.isnan(c["sigma_zz"])):     # a 2D (biaxial) table
        ax[0, 0].set_ylabel(r"$q/P = (\sigma_2-\sigma_1)/\sigma_1$ (-)")
        ax[0, 1].set_ylabel(r"$\varepsilon_v = 1-(1-\varepsilon_1)(1-\varepsilon_2)$ "
                            "(%, compression > 0)")
    else:
        ax[0, 0].set_ylabel(r"$q/\sigma_3 = (\sigma_{zz}-\sigma_3)/\sigma_3$ (-)")
        ax[0, 1].set_ylabel(r"volumetric strain $\varepsilon_v$ (%, compression > 0)")
    ax[0, 1].plot(ea, _pct(c["eps_vol"]), "-", color="C1", lw=1.2)
    ax[0, 1].axhline(0.0, color="0.6", lw=0.8)
    ax[1, 0].plot(ea, c["phi"], "-", color="C2", lw=1.2)
    ax[1, 0].set_ylabel(r"solid fraction $\Phi$ (-)")
    ax[1, 1].plot(ea, c["z_star"], "-", color="C4", lw=1.2, label="z* (backbone)")
    if "z" in c:
        ax[1, 1].plot(ea, c["z"], "--", color="C5", lw=1.0, label="z (all grains)")
    ax[1, 1].set_ylabel("coordination number (-)")
    ax[1, 1].legend()
    for a in ax[1]:
        a.set_xlabel(r"axial strain $\varepsilon_a$ (%, compression > 0)")
    for a in ax.ravel():
        a.grid(alpha=0.3)
    return fig


def _branches(c):
    d = c["direction"]
    return [(d > 0, "loading", "-o"), (d < 0, "unloading", "--s")]


def _levels(plt, c):
    fig, ax = plt.subplots(2, 2, figsize=(10, 7.5), sharex=True)
    p = c["pressure"] / 1e3
    for mask, label, style in _branches(c):
        if not mask.any():
            continue
        ax[0, 0].plot(p[mask], c["phi"][mask], style, ms=4, label=label)
        ax[0, 1].plot(p[mask], c["z_star"][mask], style, ms=4, label=f"z*, {label}")
        if "z" in c:
            ax[0, 1].plot(p[mask], c["z"][mask], style, ms=3, alpha=0.5,
                          label=f"z, {label}")
        if "e" in c:
            ax[1, 0].plot(p[mask], c["e"][mask], style, ms=4, label=label)
        ax[1, 1].plot(p[mask], c["k0"][mask], style, ms=4, label=label)
    ax[0, 0].set_ylabel(r"solid fraction $\Phi$ (-)")
    ax[0, 1].set_ylabel("coordination z*, z (-)")
    ax[1, 0].set_ylabel("void ratio e (-)")
    ax[1, 1].set_ylabel(r"$K_0 = (\sigma_{xx}+\sigma_{yy})/(2\sigma_{zz})$ (-)")
    for a in ax.ravel():
        a.set_xscale("log")
        a.grid(alpha=0.3, which="both")
        a.legend(fontsize=8)
    for a in ax[1]:
        a.set_xlabel("mean pressure P (kPa)")
    return fig


def _assembly(plt, c):
    fig, ax = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    t = c["time"]
    ax[0].semilogy(t, np.maximum(c["pressure"], 1e-300), color="C0")
    ax[0].set_ylabel("pressure P (Pa)")
    ax[1].plot(t, c["phi"], color="C2")
    ax[1].set_ylabel(r"solid fraction $\Phi$ (-)")
    ax[2].plot(t, c["z"], color="C4")
    ax[2].set_ylabel("coordination z (-)")
    ax[2].set_xlabel("time t (s)")
    stage = c["stage"]
    for k in np.flatnonzero(np.diff(stage) != 0):
        for a in ax:
            a.axvline(t[k + 1], color="0.6", lw=0.8, ls=":")
    for a in ax:
        a.grid(alpha=0.3)
    return fig


def _perturbation(plt, c):
    fig, ax = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    k = c["kick"]
    ax[0].plot(k, _pct(c["eps_vol"]), label=r"$\varepsilon_v$")
    if "eps_z" in c:
        ax[0].plot(k, _pct(c["eps_z"]), label=r"$\varepsilon_z$")
    ax[0].set_ylabel("creep strain (%, compression > 0)")
    ax[0].legend()
    ax[1].semilogy(k, np.maximum(c["kinetic_ratio"], 1e-300), label="end of interval")
    if "kinetic_after_kick" in c:
        ax[1].semilogy(k, np.maximum(c["kinetic_after_kick"], 1e-300), label="after kick")
    ax[1].set_ylabel("kinetic / elastic energy (-)")
    ax[1].set_xlabel("kick number (-)")
    ax[1].legend()
    for a in ax:
        a.grid(alpha=0.3)
    return fig
