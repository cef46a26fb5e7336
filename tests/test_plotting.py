"""Figures: `gran plot TABLE.csv`, the kinds of tables, units on the axes, valid PNGs."""

from __future__ import annotations

import numpy as np
import pytest
from pngcheck import assert_png

from openmm_gran.cli.gran import main
from openmm_gran.plotting import PlotError, table_figure, table_kind
from protocols import common
from protocols.assemble import TABLE_COLUMNS as ASSEMBLY
from protocols.isotropic import TABLE_COLUMNS as LEVELS
from protocols.triaxial import TABLE_COLUMNS as TRIAXIAL


def triaxial_rows(n=101):
    """A dense-sand-like curve: q/σ3 rising to a peak then softening, dilatant ε_v."""
    ea = np.linspace(0, 0.05, n)
    q = 1.6 * ea / (0.004 + ea) * (1 - 2 * ea)
    ev = 0.002 * np.sin(60 * ea) - 0.3 * np.maximum(ea - 0.005, 0)
    rows = np.zeros((n, len(TRIAXIAL)))
    col = {c: k for k, c in enumerate(TRIAXIAL)}
    rows[:, col["eps_axial"]] = ea
    rows[:, col["q_over_sigma3"]] = q
    rows[:, col["eps_vol"]] = ev
    rows[:, col["phi"]] = 0.64 * (1 - ev)
    rows[:, col["z_star"]] = 6.2 - 20 * ea
    rows[:, col["z"]] = 6.0 - 20 * ea
    rows[:, col["sigma_lateral"]] = 1e5
    return rows


def level_rows():
    p = 1e4 * 10 ** (0.5 * np.array([0, 1, 2, 3, 4, 3, 2, 1, 0]))
    rows = np.zeros((len(p), len(LEVELS)))
    col = {c: k for k, c in enumerate(LEVELS)}
    rows[:, col["level"]] = np.arange(len(p))
    rows[:, col["direction"]] = [1, 1, 1, 1, 1, -1, -1, -1, -1]
    rows[:, col["target"]] = rows[:, col["pressure"]] = p
    rows[:, col["phi"]] = 0.63 + 0.002 * np.log10(p)
    rows[:, col["e"]] = 1 / rows[:, col["phi"]] - 1
    rows[:, col["z"]] = 5.8 + 0.1 * np.log10(p)
    rows[:, col["z_star"]] = 6.0 + 0.1 * np.log10(p)
    rows[:, col["k0"]] = 1.0
    rows[:, col["equilibrated"]] = 1
    return rows


def test_kinds_recognised_from_the_columns():
    assert table_kind(TRIAXIAL) == "triaxial"
    assert table_kind(LEVELS) == "levels"
    assert table_kind(ASSEMBLY) == "assembly"
    assert table_kind(common.PERTURBATION_COLUMNS) == "perturbation"
    with pytest.raises(PlotError, match="unrecognised table: columns a, b"):
        table_kind(["a", "b"])


def test_axes_carry_units():
    fig, kind = table_figure(TRIAXIAL, triaxial_rows())
    labels = [(a.get_xlabel(), a.get_ylabel()) for a in fig.axes]
    assert kind == "triaxial"
    assert all("(%" in x for x, _ in labels[2:])  # ε_a in %
    assert all(y.rstrip().endswith(")") for _, y in labels)  # every y label has its unit
    assert any("q/\\sigma_3" in y for _, y in labels)
    # the curve drawn is the table's
    line = fig.axes[0].get_lines()[0]
    np.testing.assert_allclose(line.get_xdata(), 100 * triaxial_rows()[:, 0])
    fig, kind = table_figure(LEVELS, level_rows())
    assert kind == "levels"
    assert all(a.get_xscale() == "log" for a in fig.axes)
    assert "P (kPa)" in fig.axes[-1].get_xlabel()
    # loading and unloading drawn as separate branches
    assert len(fig.axes[0].get_lines()) == 2


@pytest.mark.parametrize("columns, rows", [(TRIAXIAL, triaxial_rows()), (LEVELS, level_rows())])
def test_gran_plot_writes_a_png(tmp_path, capsys, columns, rows):
    csv = tmp_path / "t.csv"
    common.write_csv(csv, columns, rows.tolist(), overwrite=False)
    assert main(["plot", str(csv)]) == 0
    assert_png(tmp_path / "t.png")
    out = tmp_path / "fig.png"
    assert main(["plot", str(csv), "--out", str(out)]) == 0
    assert_png(out)
    # never replaced without --overwrite
    assert main(["plot", str(csv), "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["plot", str(csv), "--out", str(out), "--overwrite"]) == 0


def test_gran_plot_errors(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    assert main(["plot", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.csv" in err and "unrecognised table" in err
    assert not (tmp_path / "bad.png").exists()
    empty = tmp_path / "empty.csv"
    empty.write_text(",".join(TRIAXIAL) + "\n")
    assert main(["plot", str(empty)]) == 2
    assert "no rows" in capsys.readouterr().err
