"""The command lines on bad input (issue 26): damaged state files, 2D states with 3D
defaults, units of 2D outputs, files left by refused or interrupted runs, figure formats,
unknown contact-model attributes, negative numbers and integers as option values.

Every check runs before any simulation (or on a tiny one), so the module takes seconds.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import struct
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import data_file

from openmm_gran.files.state_file import load_state, save_state
from openmm_gran.state.state import ContactModel, Materials, State, StateError

REPO = Path(__file__).resolve().parents[1]
KN = 1e5  # N/m, the 2D linear law
R = 5e-4  # m


def cli(*argv, cwd=None, timeout=120):
    """Run ``python -m MODULE ARGS`` with this checkout first on the path."""
    env = dict(
        os.environ,
        PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
        OPENMM_GRAN_THREADS="1",
        NUMBA_NUM_THREADS="1",
    )
    return subprocess.run(
        [sys.executable, "-m", *map(str, argv)],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        timeout=timeout,
    )


def one_line_error(p, *words):
    """Exit status 2, one line on stderr naming ``words``, no traceback."""
    err = p.stderr.strip()
    assert p.returncode == 2, (p.returncode, p.stderr[-2000:])
    assert "Traceback" not in p.stderr, p.stderr[-2000:]
    assert len(err.splitlines()) == 1, err
    for w in words:
        assert w in err, (w, err)
    return err


def triangular_disks(nx=6, ny=6, overlap=1e-3, friction=0.3, tangential="linear"):
    """Equal disks of radius R on a triangular lattice, nearest neighbours overlapping by
    ``overlap`` x 2R, in an orthorhombic periodic cell (ny even): the 2D crystal whose
    bulk modulus with central springs K_N is sqrt(3) K_N / 2 (a Bravais lattice: no
    non-affine relaxation)."""
    l = 2 * R * (1 - overlap)
    h = l * math.sqrt(3) / 2
    x = np.array(
        [[(i + 0.5 * (j % 2) + 0.25) * l, (j + 0.5) * h] for j in range(ny) for i in range(nx)]
    )
    cm = ContactModel.linear(KN, friction=friction)
    cm.tangential = tangential
    return State(
        radius=np.full(len(x), R),
        position=x,
        cell=np.diag([nx * l, ny * h]),
        materials=Materials.disks(1.0),
        contact_model=cm,
        dimension=2,
    )


@pytest.fixture(scope="module")
def disks(tmp_path_factory):
    path = tmp_path_factory.mktemp("disks") / "C2.h5"
    save_state(triangular_disks(), path)
    return path


# ================================================================ item 4: damaged files
def _state_with_trajectory(path):
    """dense_500 with a 3-frame /trajectory (TrajectoryWriter)."""
    from openmm_gran.files.trajectory import TrajectoryWriter

    s = load_state(data_file("dense_500.h5"))
    save_state(s, path)
    w = TrajectoryWriter(str(path), s.n, 10, 1e-6, contacts=False)
    for k in range(3):
        w.append(k * 1e-5, s.position, s.velocity, s.angular_velocity, None, step=10 * k)
    w.close()
    return s


def _overwrite(path, item, nbytes=4000):
    """Overwrite ``nbytes`` bytes from the object header of ``item`` (mid-file)."""
    with h5py.File(path, "r") as f:
        addr = h5py.h5o.get_info(f[item].id).addr
    assert 0 < addr < os.path.getsize(path)
    with open(path, "r+b") as f:
        f.seek(addr)
        f.write(bytes(range(256)) * (nbytes // 256) + b"\xff" * (nbytes % 256))


@pytest.fixture(scope="module")
def damaged(tmp_path_factory):
    d = tmp_path_factory.mktemp("damaged")
    state_hit, traj_hit = d / "state_hit.h5", d / "traj_hit.h5"
    _state_with_trajectory(state_hit)
    _state_with_trajectory(traj_hit)
    _overwrite(state_hit, "grains/position")
    _overwrite(traj_hit, "trajectory")
    return state_hit, traj_hit


def test_damaged_state_is_one_line_error_in_load_state(damaged):
    state_hit, _ = damaged
    with pytest.raises(StateError) as e:
        load_state(state_hit)
    msg = str(e.value)
    assert str(state_hit) in msg and "damaged" in msg and "\n" not in msg


@pytest.mark.parametrize(
    "argv",
    [
        ["openmm_gran", "info", "{f}"],
        ["openmm_gran", "run", "{f}", "--out", "{d}/out.h5", "--steps", "10"],
        ["openmm_gran", "export", "{f}", "--format", "extxyz", "--out", "{d}/x.xyz"],
        [
            "protocols.triaxial",
            "{f}",
            "--axial-strain",
            "0.001",
            "--out",
            "{d}/t.h5",
            "--table",
            "{d}/t.csv",
        ],
        ["probes.moduli", "{f}"],
    ],
    ids=["info", "run", "export", "triaxial", "moduli"],
)
def test_damaged_state_file_commands(damaged, tmp_path, argv):
    f = damaged[0]
    p = cli(*[a.format(f=f, d=tmp_path) for a in argv], cwd=tmp_path)
    one_line_error(p, f.name)
    assert sorted(os.listdir(tmp_path)) == []  # nothing written


def test_damaged_trajectory(damaged, tmp_path):
    _, f = damaged
    # the state itself is intact: info reads it; export of the frames names the file
    p = cli("openmm_gran", "info", f, "--json")
    assert p.returncode == 0, p.stderr
    p = cli("openmm_gran", "export", f, "--format", "extxyz", "--out", tmp_path / "x.xyz")
    one_line_error(p, f.name, "trajectory")
    assert not (tmp_path / "x.xyz").exists()


def test_study_out_is_a_file(tmp_path):
    out = tmp_path / "results.txt"
    out.write_text("mine\n")
    p = cli("protocols.study", tmp_path / "spec.toml", "--out", out)
    one_line_error(p, "results.txt", "is a file")
    assert out.read_text() == "mine\n"


def test_plot_of_a_text_file_says_it_is_not_a_table(tmp_path, capsys):
    from openmm_gran.cli.gran import main

    notes = tmp_path / "notes.txt"
    notes.write_text("sample C2: biaxial test at 10 N/m\n")
    assert main(["plot", str(notes), "--out", str(tmp_path / "n.png")]) == 2
    err = capsys.readouterr().err
    assert "notes.txt" in err and "not a protocol table" in err and "no rows" not in err
    binary = tmp_path / "state.h5"
    save_state(triangular_disks(), binary)
    assert main(["plot", str(binary), "--out", str(tmp_path / "b.png")]) == 2
    assert "not a text file" in capsys.readouterr().err
    assert sorted(os.listdir(tmp_path)) == ["notes.txt", "state.h5"]


# ================================================================ item 8: unknown model
def _with_model_attrs(src, dst, **attrs):
    s = load_state(src)
    save_state(s, dst)
    with h5py.File(dst, "a") as f:
        for k, v in attrs.items():
            f["contact_model"].attrs[k] = v


def test_unknown_contact_model_attributes_are_refused(tmp_path):
    # (rolling and twisting exist since issue 21; LAMMPS' heat sub-model does not)
    path = tmp_path / "heat.h5"
    _with_model_attrs(
        data_file("dense_500.h5"), path, heat="area", heat_conductivity=1.0, heat_capacity=840.0
    )
    with pytest.raises(StateError) as e:
        load_state(path)
    for name in ("heat", "heat_conductivity", "heat_capacity"):
        assert name in str(e.value)
    p = cli("openmm_gran", "info", path)
    one_line_error(p, "heat_conductivity", "/contact_model")


@pytest.mark.parametrize(
    "key,value",
    [
        ("normal", "jkr"),
        ("tangential", "mindlin-deresiewicz"),
        ("cohesion", "van_der_waals"),
        ("tangential", ""),
    ],
)
def test_unknown_sub_model_names_are_refused(tmp_path, key, value):
    path = tmp_path / "m.h5"
    _with_model_attrs(data_file("dense_500.h5"), path, **{key: value})
    with pytest.raises(StateError, match=f"attribute {key} of /contact_model is {value!r}"):
        load_state(path, validate=False)


def test_every_written_model_still_reads(tmp_path):
    """The files the code writes (3D Hertz-Mindlin, capillary, 2D linear) and the data/
    files keep loading, with the model they were written with."""
    for name in ("dense_500.h5", "dense_4000.h5", "dense_32000.h5"):
        assert load_state(data_file(name), validate=False).contact_model.tangential == "mindlin"
    s = load_state(data_file("dense_500.h5"))
    models = [
        ContactModel(0.3, 0.5, "mindlin"),
        ContactModel(
            0.3,
            0.5,
            "linear",
            cohesion="capillary",
            surface_tension=0.07,
            contact_angle=0.1,
            bridge_volume=1e-12,
            tangential_ratio=0.5,
        ),
        ContactModel(0.0, 0.0, "none"),
    ]
    for k, cm in enumerate(models):
        s.contact_model = cm
        save_state(s, tmp_path / f"{k}.h5")
        assert load_state(tmp_path / f"{k}.h5").contact_model == cm
    d = triangular_disks()
    save_state(d, tmp_path / "2d.h5")
    assert load_state(tmp_path / "2d.h5").contact_model == d.contact_model


# ================================================================ item 2: 2D defaults
def test_triaxial_on_disks_needs_a_lateral_stress_in_n_per_m(disks, tmp_path):
    p = cli(
        "protocols.triaxial",
        disks,
        "--axial-strain",
        "0.001",
        "--out",
        tmp_path / "o.h5",
        "--table",
        tmp_path / "o.csv",
        "--platform",
        "Numba",
    )
    one_line_error(p, "give --lateral-stress in N/m for a 2D state")
    assert sorted(os.listdir(tmp_path)) == []


def test_lateral_stress_defaults():
    from protocols.common import ProtocolError
    from protocols.triaxial import LATERAL_STRESS_3D, lateral_stress_default

    assert lateral_stress_default(None, 3) == LATERAL_STRESS_3D == 1e5
    assert lateral_stress_default(12.5, 2) == 12.5
    assert lateral_stress_default(None, 2, stress_controlled=True) is None
    with pytest.raises(ProtocolError, match="N/m"):
        lateral_stress_default(None, 2)


def test_stress_probe_amplitude_help_gives_the_2d_unit():
    """Static probes are linear: the amplitude only scales the response; in 2D it is read
    in N/m, and the help says so."""
    p = cli("probes.stress_probes", "--help")
    assert p.returncode == 0
    text = " ".join(p.stdout.split())
    assert re.search(r"--amplitude.*N/m", text), text


# ================================================================ item 3: units of 2D outputs
def test_moduli_of_disks_are_printed_in_n_per_m(disks):
    p = cli("probes.moduli", disks, "--tangential", "none")
    assert p.returncode == 0, p.stderr
    out = p.stdout.strip()
    assert " Pa" not in out and out.count("N/m") == 3, out
    B = float(re.search(r"B = (\S+) N/m", out).group(1))
    # triangular lattice of central springs: B = sqrt(3) K_N / 2 (2D, N/m)
    assert B == pytest.approx(math.sqrt(3) * KN / 2, rel=1e-5)
    # P = sqrt(3) f / l with f = K_N h on each of the 6 bonds of a disk
    l = 2 * R * (1 - 1e-3)
    P = float(re.search(r"P = (\S+) N/m", out).group(1))
    assert P == pytest.approx(math.sqrt(3) * KN * (2 * R - l) / l, rel=1e-5)


def test_2d_figures_label_stresses_in_n_per_m():
    from openmm_gran.plotting import table_figure
    from protocols.assemble import TABLE_COLUMNS as ASSEMBLY
    from protocols.isotropic import TABLE_COLUMNS as LEVELS
    from protocols.triaxial import TABLE_COLUMNS as TRIAXIAL

    # assembly: P starts at exactly 0 (the gas); the log axis draws the positive values
    t = np.linspace(0, 1, 20)
    p = np.concatenate([[0.0], np.logspace(-2, 1, 19)])
    rows = np.column_stack(
        [
            np.zeros(20),
            np.arange(20),
            t,
            p,
            np.linspace(0.4, 0.8, 20),
            np.linspace(0, 4, 20),
            np.zeros(20),
        ]
    )
    fig, _ = table_figure(ASSEMBLY, rows, dimension=2)
    ax = fig.axes[0]
    assert "(N/m)" in ax.get_ylabel() and "Pa" not in ax.get_ylabel()
    y = ax.get_lines()[0].get_ydata()
    assert np.all(y > 0) and len(y) == 19
    assert ax.get_ylim()[0] > 1e-4, ax.get_ylim()  # not 1e-300
    assert "N/m" in fig._suptitle.get_text()
    fig, _ = table_figure(ASSEMBLY, rows)  # dimension unknown: both
    assert "N/m for disks" in fig.axes[0].get_ylabel()
    # levels of disks (sigma_zz NaN): P in N/m, not kPa; K0 = σxx/σyy
    lv = np.zeros((3, len(LEVELS)))
    c = {k: i for i, k in enumerate(LEVELS)}
    lv[:, c["pressure"]] = lv[:, c["target"]] = [10, 31.6, 100]
    lv[:, c["direction"]] = 1
    lv[:, c["sigma_zz"]] = np.nan
    fig, _ = table_figure(LEVELS, lv)
    assert fig.axes[-1].get_xlabel() == "mean pressure P (N/m)"
    np.testing.assert_allclose(fig.axes[0].get_lines()[0].get_xdata(), [10, 31.6, 100])
    assert r"\sigma_{xx}/\sigma_{yy}" in fig.axes[-1].get_ylabel()
    # a biaxial table: its title gives σ1 in N/m
    tx = np.zeros((3, len(TRIAXIAL)))
    c = {k: i for i, k in enumerate(TRIAXIAL)}
    tx[:, c["sigma_zz"]] = np.nan
    tx[:, c["sigma_lateral"]] = 10.0
    fig, _ = table_figure(TRIAXIAL, tx)
    assert fig._suptitle.get_text() == "biaxial compression at σ1 = 10 N/m"


def test_protocol_titles_and_messages_use_the_2d_unit(disks):
    from protocols.common import ProtocolError
    from protocols.isotropic import isotropic_cycle, pressure_levels
    from protocols.triaxial import plot_title

    assert plot_title("C2.h5", 2, 10.0) == "biaxial: C2.h5, σ1 = 10 N/m"
    assert plot_title("A.h5", 3, 1e5) == "triaxial: A.h5, σ3 = 100000 Pa"
    with pytest.raises(
        ProtocolError,
        match=r"\(5 N/m\) must exceed the start pressure "
        r"\(10 N/m\)",
    ):
        pressure_levels(10.0, 5.0, unit="N/m")
    s = load_state(disks)
    with pytest.raises(ProtocolError, match="N/m"):  # refused before any run
        isotropic_cycle(s, 1.0, start_pressure=10.0)


# ================================================================ item 5: files left behind
def test_example_refused_leaves_no_directory(tmp_path):
    out = tmp_path / "ex"
    for argv in (
        ["--pressure", "-5"],
        ["--pressure", "-1e4"],
        ["--pressure=-1e4"],
        ["--grains", "1"],
        ["--inertial-number", "0"],
    ):
        p = cli("openmm_gran", "example", "--out", out, *argv)
        one_line_error(p, argv[0].split("=")[0])
        assert "expected one argument" not in p.stderr
        assert not out.exists(), argv


def test_example_interrupted_leaves_nothing(tmp_path, monkeypatch, capsys):
    """Ctrl-C while compressing: neither example.rrd (begun at the start) nor the directory
    made for it stays; the next run is not refused."""
    from openmm_gran.cli.gran import main
    from openmm_gran.engine import simulation as engine

    started = {}

    def interrupted(self, *a, **k):
        started["rrd"] = [p.name for p in (tmp_path / "ex").iterdir()]
        raise KeyboardInterrupt

    monkeypatch.setattr(engine.Simulation, "run_until", interrupted)
    assert (
        main(["example", "--grains", "20", "--out", str(tmp_path / "ex"), "--platform", "Numba"])
        == 130
    )
    assert "no output written" in capsys.readouterr().err
    assert started["rrd"], "the recording was begun before the interruption"
    assert not (tmp_path / "ex").exists()
    # an existing directory is kept, with what it held
    (tmp_path / "ex").mkdir()
    (tmp_path / "ex" / "mine.txt").write_text("x")
    assert (
        main(["example", "--grains", "20", "--out", str(tmp_path / "ex"), "--platform", "Numba"])
        == 130
    )
    assert sorted(os.listdir(tmp_path / "ex")) == ["mine.txt"]


def test_isotropic_refused_leaves_no_directory(disks, tmp_path):
    out = tmp_path / "levels"
    p = cli(
        "protocols.isotropic",
        disks,
        "--max-pressure",
        "1",
        "--start-pressure",
        "10",
        "--out",
        out,
        "--table",
        tmp_path / "t.csv",
    )
    one_line_error(p, "N/m")
    assert not out.exists()


# ================================================================ item 6: figures
def _triaxial_csv(path):
    from protocols import common
    from protocols.triaxial import TABLE_COLUMNS

    rows = np.zeros((5, len(TABLE_COLUMNS)))
    c = {k: i for i, k in enumerate(TABLE_COLUMNS)}
    rows[:, c["eps_axial"]] = np.linspace(0, 0.01, 5)
    rows[:, c["q_over_sigma3"]] = np.linspace(0, 1, 5)
    rows[:, c["sigma_lateral"]] = 1e5
    rows[:, c["sigma_zz"]] = 1e5
    common.write_csv(path, TABLE_COLUMNS, rows.tolist(), overwrite=False)


def _png_size(path):
    with open(path, "rb") as f:
        head = f.read(24)
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", head[16:24])


def test_plot_format_from_the_suffix_dpi_and_title(tmp_path, capsys, monkeypatch):
    from openmm_gran import plotting
    from openmm_gran.cli.gran import main

    csv = tmp_path / "t.csv"
    _triaxial_csv(csv)
    assert main(["plot", str(csv), "--out", str(tmp_path / "x.pdf")]) == 0
    assert (tmp_path / "x.pdf").read_bytes()[:5] == b"%PDF-"
    assert main(["plot", str(csv), "--out", str(tmp_path / "x.svg")]) == 0
    assert b"<svg" in (tmp_path / "x.svg").read_bytes()[:2000]
    assert main(["plot", str(csv), "--out", str(tmp_path / "x.txt")]) == 2
    assert "not an image format" in capsys.readouterr().err
    assert not (tmp_path / "x.txt").exists()
    for dpi in (50, 200):
        assert (
            main(["plot", str(csv), "--out", str(tmp_path / f"d{dpi}.png"), "--dpi", str(dpi)]) == 0
        )
    w50, h50 = _png_size(tmp_path / "d50.png")
    w200, h200 = _png_size(tmp_path / "d200.png")
    assert w200 == pytest.approx(4 * w50, rel=0.02) and h200 == pytest.approx(4 * h50, rel=0.02)
    assert main(["plot", str(csv), "--out", str(tmp_path / "d0.png"), "--dpi", "0"]) == 2
    # titles: what the table is, not its file name; --title replaces it
    titles = []
    real = plotting.save_figure
    monkeypatch.setattr(
        plotting,
        "save_figure",
        lambda fig, *a, **k: (titles.append(fig._suptitle.get_text()), real(fig, *a, **k)),
    )
    assert main(["plot", str(csv), "--out", str(tmp_path / "t1.png")]) == 0
    assert main(["plot", str(csv), "--out", str(tmp_path / "t2.png"), "--title", "run 7"]) == 0
    assert titles == ["triaxial compression at σ3 = 100 kPa", "run 7"]


def test_protocol_plot_suffix_checked_before_the_run(disks, tmp_path):
    p = cli(
        "protocols.triaxial",
        disks,
        "--lateral-stress",
        "10",
        "--axial-strain",
        "0.001",
        "--out",
        tmp_path / "o.h5",
        "--table",
        tmp_path / "o.csv",
        "--plot",
        tmp_path / "fig.tiff2",
    )
    assert p.returncode == 2 and "not an image format" in p.stderr
    assert sorted(os.listdir(tmp_path)) == []


# ================================================================ item 10: small ones
def test_negative_numbers_are_values_for_every_command(tmp_path):
    p = cli(
        "protocols.equilibrate",
        data_file("dense_500.h5"),
        "--out",
        tmp_path / "o.h5",
        "--pressure",
        "-1e4",
    )
    one_line_error(p, "--pressure must be > 0")
    from openmm_gran.cli.arguments import use

    for text, value in (("-1e4", -1e4), ("-2.5E-3", -2.5e-3), ("-.5", -0.5), ("-3", -3.0)):
        ap = use(argparse.ArgumentParser())
        ap.add_argument("--x", type=float)
        assert ap.parse_args(["--x", text]).x == value


def test_integer_options_take_integral_floats():
    from openmm_gran.cli.gran import build_parser

    p = build_parser()
    a = p.parse_args(["run", "in.h5", "--out", "o.h5", "--steps", "1e5", "--every", "2.5e3"])
    assert a.steps == 100000 and isinstance(a.steps, int) and a.every == 2500
    with pytest.raises(SystemExit):
        p.parse_args(["run", "in.h5", "--out", "o.h5", "--steps", "1.5"])


def test_isotropic_takes_out_and_the_old_out_dir(capsys):
    from protocols.isotropic import build_parser

    p = build_parser()
    for opt in ("--out", "--out-dir"):
        a = p.parse_args(["in.h5", "--max-pressure", "1e6", opt, "D", "--table", "t.csv"])
        assert a.out_dir == "D"
    text = p.format_help()
    assert "--out DIR" in text and "--out-dir" not in text
    from protocols.oedometric import build_parser as oedo

    assert "--out-dir" not in oedo().format_help()


COMMANDS = [
    "openmm_gran.cli.gran",
    "protocols.assemble",
    "protocols.triaxial",
    "protocols.isotropic",
    "protocols.oedometric",
    "protocols.equilibrate",
    "protocols.study",
    "probes.moduli",
    "probes.stress_probes",
]


@pytest.mark.parametrize("module", COMMANDS)
def test_help_shows_no_internal_names(module):
    """A metavar argparse makes from an internal ``dest`` (POLYDISPERSITY_GIVEN) is not
    what the user types: every option whose metavar is left to argparse has the dest of
    its own name."""
    from test_cli_help import parser_of

    from openmm_gran.cli.arguments import iter_options

    bad = []
    for cmd, a in iter_options(parser_of(module)):
        if not a.option_strings or a.nargs == 0 or a.metavar is not None or a.choices:
            continue
        names = {o.lstrip("-").replace("-", "_") for o in a.option_strings}
        if a.dest not in names:
            bad.append(f"{cmd} {a.option_strings[0]} shows {a.dest.upper()}")
    assert not bad, bad
