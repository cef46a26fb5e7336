"""Figures of the protocols' tables and of the probes' curves (matplotlib, Agg).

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
in %; stresses in Pa (kPa on the axes) for spheres, in N/m for disks (2D states: the
triaxial and level tables say so by their NaN ``sigma_zz``; the assembly table does not,
and is told by ``dimension``, else its axis reads "Pa; N/m for disks"). Log axes draw the
positive values only (a first pressure of 0 is left out, not drawn at 1e-300).

The image format is that of the output's suffix (.png, .pdf, .svg, ... : every format of
matplotlib's Agg canvas; another suffix is refused), at ``dpi`` dots per inch (raster
formats). The default title says what the table is and its main parameter (e.g.
"triaxial compression at σ3 = 100 kPa"), not its file name.

    from openmm_gran.plotting import plot_table
    plot_table("triaxial.csv", "triaxial.pdf")

The probes' curves (density of states, response envelopes, W2 diagrams) are drawn in their
rerun recordings (``--rrd``), not yet as PNGs.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Sequence

    from matplotlib.figure import Figure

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


def table_kind(columns: Sequence[str]) -> str:
    """The kind of a protocol table from its column names (see module doc)."""
    cols = set(columns)
    for kind, need in _SIGNATURES.items():
        if all(c in cols for c in need):
            return kind
    raise PlotError(
        "unrecognised table: columns " + ", ".join(columns) + "; expected "
        "those of a triaxial, isotropic/oedometric, assembly or perturbation "
        "table (" + "; ".join(f"{k}: {', '.join(v)}" for k, v in _SIGNATURES.items()) + ")"
    )


def read_table(path: str | Path, kind: str | None = None) -> tuple[list[str], np.ndarray]:
    """(columns, data (rows, columns) float) of a CSV table with a header line. The header
    is checked to be that of a protocol table (``kind``, or any kind) before the rows, so
    that a file that is not a table is called so."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    if path.is_dir():
        raise PlotError(f"{path}: is a directory, not a CSV table")
    try:
        with open(path, encoding="utf-8") as f:
            header = f.readline().strip()
            has_rows = any(line.strip() for line in f)
    except UnicodeDecodeError:
        raise PlotError(f"{path}: not a text file, so not a CSV table of a protocol") from None
    if not header:
        raise PlotError(f"{path}: empty file (no header line)")
    columns = [c.strip() for c in header.split(",")]
    try:
        if kind is None:
            table_kind(columns)
        else:
            _check_kind(kind, columns)
    except PlotError as e:
        shown = header if len(header) <= 60 else header[:57] + "..."
        raise PlotError(
            f"{path}: not a protocol table: its first line {shown!r} is not the header of one ({e})"
        ) from None
    if not has_rows:
        raise PlotError(f"{path}: the table has no rows (only its header)")
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as e:
        raise PlotError(f"{path}: not a numeric CSV table ({e})") from None
    if data.size == 0:
        raise PlotError(f"{path}: the table has no rows")
    if data.shape[1] != len(columns):
        raise PlotError(f"{path}: {data.shape[1]} values per row but {len(columns)} column names")
    return columns, data


def plot_table(
    path: str | Path,
    out: str | Path,
    kind: str | None = None,
    overwrite: bool = False,
    title: str | None = None,
    dpi: float = 120,
    dimension: int | None = None,
) -> str:
    """Plot the CSV table ``path`` to the image ``out`` (format of its suffix); returns
    the kind of table. ``title``: default, what the table is (module doc)."""
    check_image_path(out)
    columns, data = read_table(path, kind)
    try:
        return plot_rows(
            columns,
            data,
            out,
            kind=kind,
            overwrite=overwrite,
            title=title,
            dpi=dpi,
            dimension=dimension,
        )
    except PlotError as e:
        raise PlotError(f"{path}: {e}") from None


def plot_rows(
    columns: Sequence[str],
    rows: Sequence[Sequence[float]] | np.ndarray,
    out: str | Path,
    kind: str | None = None,
    overwrite: bool = False,
    title: str | None = None,
    dpi: float = 120,
    dimension: int | None = None,
) -> str:
    """Plot rows (sequence of sequences, in the order of ``columns``) to the image ``out``;
    returns the kind of table."""
    check_image_path(out)
    fig, kind = table_figure(columns, rows, kind=kind, title=title, dimension=dimension)
    save_figure(fig, out, overwrite, dpi=dpi)
    return kind


def _check_kind(kind, columns):
    if kind not in TABLE_KINDS:
        raise PlotError(f"unknown table kind {kind!r} (choose from {', '.join(TABLE_KINDS)})")
    missing = [c for c in _SIGNATURES[kind] if c not in columns]
    if missing:
        raise PlotError(f"a {kind} table needs the columns {', '.join(missing)}")


def table_dimension(
    columns: Sequence[str], data: np.ndarray, dimension: int | None = None
) -> int | None:
    """2 or 3, the dimension of the states of a table: ``dimension`` when given, else 2
    when its ``sigma_zz`` column is all NaN (the 2D tables), 3 when it has numbers, None
    when the table has no such column (assembly, perturbation)."""
    if dimension is not None:
        if int(dimension) not in (2, 3):
            raise PlotError(f"dimension must be 2 or 3, got {dimension}")
        return int(dimension)
    if "sigma_zz" in columns:
        return 2 if np.all(np.isnan(data[:, list(columns).index("sigma_zz")])) else 3
    return None


def stress_unit_label(dimension: int | None) -> str:
    """The unit of stresses on an axis: Pa (3D), N/m (2D), both when not known."""
    return {3: "Pa", 2: "N/m"}.get(dimension, "Pa; N/m for disks")


def default_title(kind: str, col: dict, dimension: int | None) -> str:
    """What the table is, with its main parameter (module doc)."""
    unit = stress_unit_label(dimension)
    if kind == "triaxial":
        lat = col.get("sigma_lateral")
        name = "biaxial compression" if dimension == 2 else "triaxial compression"
        if lat is None or not np.isfinite(lat[0]):
            return name
        sym = "σ1" if dimension == 2 else "σ3"
        return f"{name} at {sym} = {_stress(lat[0], dimension)}"
    if kind == "levels":
        p = col["target"] if "target" in col else col["pressure"]
        return (
            f"stress levels (isotropic or oedometric cycle), {len(p)} levels from "
            f"{_stress(np.min(p), dimension)} to {_stress(np.max(p), dimension)}"
        )
    if kind == "assembly":
        p = col["pressure"]
        return (
            f"assembly: final P = {p[-1]:.4g} {unit}, Φ = {col['phi'][-1]:.4f}, "
            f"z = {col['z'][-1]:.3f}"
        )
    if kind == "perturbation":
        return f"random force perturbations: {len(col['kick'])} kicks"
    return kind


def _stress(v, dimension):
    v = float(v)
    if dimension == 3 and abs(v) >= 1e3:
        return f"{v / 1e3:.4g} kPa"
    return f"{v:.4g} {stress_unit_label(dimension)}"


def table_figure(
    columns: Sequence[str],
    rows: Sequence[Sequence[float]] | np.ndarray,
    kind: str | None = None,
    title: str | None = None,
    dimension: int | None = None,
) -> tuple[Figure, str]:
    """(matplotlib Figure, kind) of a table (see module doc); the caller closes it.
    ``dimension``: of the states of the table (units of the stresses; default: from the
    table, :func:`table_dimension`); ``title``: default :func:`default_title`."""
    data = np.asarray(rows, float).reshape(-1, len(columns))
    if len(data) == 0:
        raise PlotError("the table has no rows")
    kind = kind or table_kind(columns)
    _check_kind(kind, columns)
    dim = table_dimension(columns, data, dimension)
    col = {c: data[:, k] for k, c in enumerate(columns)}
    plt = _plt()
    fig = {
        "triaxial": _triaxial,
        "levels": _levels,
        "assembly": _assembly,
        "perturbation": _perturbation,
    }[kind](plt, col, dim)
    fig.suptitle(title or default_title(kind, col, dim))
    fig.tight_layout()
    return fig, kind


def image_formats() -> dict:
    """{suffix: description} of the image formats the figures can be written in."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    return dict(FigureCanvasAgg(Figure()).get_supported_filetypes())


def check_image_path(out: str | Path) -> str:
    """The format of the image ``out`` from its suffix; PlotError for a suffix that is
    not an image format (the figure would be written in another format than its name
    says)."""
    suffix = Path(out).suffix.lower().lstrip(".")
    formats = image_formats()
    if suffix not in formats:
        what = f"suffix .{suffix}" if suffix else "no suffix"
        raise PlotError(
            f"{out}: {what}, not an image format; name the figure with one of "
            + ", ".join("." + k for k in sorted(formats))
        )
    return suffix


def save_figure(fig: Figure, out: str | Path, overwrite: bool = False, dpi: float = 120) -> None:
    """Write a matplotlib figure to ``out`` atomically, in the format of its suffix
    (:func:`check_image_path`), and close it."""
    from openmm_gran.files.state_file import _commit, check_writable

    out = Path(out)
    try:
        fmt = check_image_path(out)
        if not (np.isfinite(dpi) and dpi > 0):
            raise PlotError(f"dpi must be > 0, got {dpi}")
        check_writable(out, overwrite)
    except BaseException:
        _plt().close(fig)
        raise
    directory = out.parent if str(out.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{out.name}.", suffix=".tmp")
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=dpi, format=fmt)
        _commit(tmp, out, overwrite)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    finally:
        _plt().close(fig)


def _positive(x, y):
    """The points of a log axis: those with y > 0 (finite)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    keep = np.isfinite(y) & (y > 0)
    return x[keep], y[keep]


def _pct(v):
    return 100.0 * np.asarray(v, float)


def _triaxial(plt, c, dim=None):
    fig, ax = plt.subplots(2, 2, figsize=(10, 7.5), sharex=True)
    ea = _pct(c["eps_axial"])
    stop = c.get("stop", np.zeros_like(ea))
    ax[0, 0].plot(ea, c["q_over_sigma3"], "-", color="C0", lw=1.2)
    if np.any(stop > 0):
        ax[0, 0].plot(
            ea[stop > 0], c["q_over_sigma3"][stop > 0], "o", color="C3", ms=4, label="creep stop"
        )
        ax[0, 0].legend()
    if dim == 2:  # a 2D (biaxial) table
        ax[0, 0].set_ylabel(r"$q/P = (\sigma_2-\sigma_1)/\sigma_1$ (-)")
        ax[0, 1].set_ylabel(
            r"$\varepsilon_v = 1-(1-\varepsilon_1)(1-\varepsilon_2)$ "
            "(%, compression > 0)"
        )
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


def _levels(plt, c, dim=None):
    fig, ax = plt.subplots(2, 2, figsize=(10, 7.5), sharex=True)
    # 3D: kPa; disks: N/m as they are
    p = c["pressure"] / 1e3 if dim != 2 else np.asarray(c["pressure"], float)
    for mask, label, style in _branches(c):
        mask = mask & np.isfinite(p) & (p > 0)  # a log axis: positive pressures only
        if not mask.any():
            continue
        ax[0, 0].plot(p[mask], c["phi"][mask], style, ms=4, label=label)
        ax[0, 1].plot(p[mask], c["z_star"][mask], style, ms=4, label=f"z*, {label}")
        if "z" in c:
            ax[0, 1].plot(p[mask], c["z"][mask], style, ms=3, alpha=0.5, label=f"z, {label}")
        if "e" in c:
            ax[1, 0].plot(p[mask], c["e"][mask], style, ms=4, label=label)
        ax[1, 1].plot(p[mask], c["k0"][mask], style, ms=4, label=label)
    ax[0, 0].set_ylabel(r"solid fraction $\Phi$ (-)")
    ax[0, 1].set_ylabel("coordination z*, z (-)")
    ax[1, 0].set_ylabel("void ratio e (-)")
    if dim == 2:
        ax[1, 1].set_ylabel(r"$K_0 = \sigma_{xx}/\sigma_{yy}$ (-)")
    else:
        ax[1, 1].set_ylabel(r"$K_0 = (\sigma_{xx}+\sigma_{yy})/(2\sigma_{zz})$ (-)")
    for a in ax.ravel():
        a.set_xscale("log")
        a.grid(alpha=0.3, which="both")
        a.legend(fontsize=8)
    for a in ax[1]:
        a.set_xlabel("mean pressure P (N/m)" if dim == 2 else "mean pressure P (kPa)")
    return fig


def _assembly(plt, c, dim=None):
    fig, ax = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    t = c["time"]
    ax[0].semilogy(*_positive(t, c["pressure"]), color="C0")
    ax[0].set_ylabel(f"pressure P ({stress_unit_label(dim)})")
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


def _perturbation(plt, c, dim=None):
    fig, ax = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    k = c["kick"]
    ax[0].plot(k, _pct(c["eps_vol"]), label=r"$\varepsilon_v$")
    if "eps_z" in c:
        ax[0].plot(k, _pct(c["eps_z"]), label=r"$\varepsilon_z$")
    ax[0].set_ylabel("creep strain (%, compression > 0)")
    ax[0].legend()
    ax[1].semilogy(*_positive(k, c["kinetic_ratio"]), label="end of interval")
    if "kinetic_after_kick" in c:
        ax[1].semilogy(*_positive(k, c["kinetic_after_kick"]), label="after kick")
    ax[1].set_ylabel("kinetic / elastic energy (-)")
    ax[1].set_xlabel("kick number (-)")
    ax[1].legend()
    for a in ax:
        a.grid(alpha=0.3)
    return fig
