"""The `gran` command line: info numbers, run end-to-end, error handling."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import shared_data

from openmm_gran.cli.gran import describe_state, main
from openmm_gran.files.state_file import load_state, save_state
from openmm_gran.state.state import State

DENSE_500 = Path(shared_data("dense_500.h5"))
REPO = Path(__file__).resolve().parents[1]


def small_state() -> State:
    """Three touching grains in a row (periodic), 1 mm radius, 1 um overlaps."""
    x = np.array([[1.0, 2.0, 2.0], [2.999, 2.0, 2.0], [4.998, 2.0, 2.0]]) * 1e-3
    return State(radius=np.full(3, 1e-3), position=x, cell=np.diag([5.997e-3, 4e-3, 4e-3]))


def run_main(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


# ------------------------------------------------------------------ info
def test_info_dense_500_json(capsys):
    rc, out, err = run_main(capsys, "info", DENSE_500, "--json")
    assert rc == 0, err
    d = json.loads(out)
    assert d["n"] == 500
    assert d["solid_fraction"] == pytest.approx(0.635, abs=0.001)
    assert d["pressure"] == pytest.approx(1e5, rel=0.01)
    assert d["coordination"] == pytest.approx(6.1, abs=0.05)
    assert d["backbone_coordination"] == pytest.approx(6.2, abs=0.05)
    assert d["rattler_fraction"] == pytest.approx(0.016, abs=0.002)
    assert d["kappa"] == pytest.approx(8400, rel=0.01)
    assert d["mean_overlap_over_diameter"] == pytest.approx(2e-4, rel=0.1)
    # the stored (diagonal) stress of the file agrees with the recomputed one
    assert np.allclose(np.diag(d["stress"]), np.diag(d["stored_stress"]), rtol=1e-9)


def test_info_text(capsys):
    rc, out, _ = run_main(capsys, "info", DENSE_500)
    assert rc == 0
    for word in (
        "500",
        "solid fraction",
        "coordination",
        "rattler",
        "z*",
        "pressure",
        "kappa",
        "h/a",
    ):
        assert word in out


def test_info_hand_computed(tmp_path):
    s = small_state()
    d = describe_state(s)
    assert d["n_contacts"] == 3 and d["coordination"] == 2.0
    # frictional rule: every grain has 2 contacts, none is a rattler
    assert d["rattler_fraction"] == 0.0 and d["backbone_coordination"] == 2.0
    # a chain along x: only sigma_xx, = 3 F d / V with the Hertz force
    h = 1e-6
    E = 70e9 / (2 * (1 - 0.3**2))
    f = (4 / 3) * E * np.sqrt(0.5e-3) * h**1.5
    sxx = 3 * f * (2e-3 - h) / s.volume
    assert d["stress"][0][0] == pytest.approx(sxx, rel=1e-6)
    assert d["pressure"] == pytest.approx(sxx / 3, rel=1e-6)
    assert abs(d["stress"][1][1]) < 1e-9 * sxx
    s.contact_model.tangential = "none"
    d = describe_state(s)
    assert d["rattler_fraction"] == 1.0 and d["backbone_coordination"] == 0.0


def test_info_uses_stored_tangential_forces():
    s = small_state()
    base = describe_state(s)
    s.contacts.pairs = np.array([[0, 1]])
    s.contacts.image = np.array([[0, 0, 0]])
    s.contacts.tangential_force = np.array([[0.0, 0.5, 0.0]])
    d = describe_state(s)
    assert d["tangential_contacts_used"] == 1
    # sigma_yx = F_y r_x / V
    assert d["stress"][1][0] - base["stress"][1][0] == pytest.approx(
        0.5 * (2e-3 - 1e-6) / s.volume, rel=1e-6
    )


# ------------------------------------------------------------------ errors
def test_errors_exit_2_without_traceback(tmp_path, capsys):
    rc, _, err = run_main(capsys, "info", tmp_path / "missing.h5")
    assert rc == 2 and "missing.h5" in err and "Traceback" not in err
    bad = tmp_path / "bad.h5"
    s = small_state()
    save_state(s, bad)
    with h5py.File(bad, "a") as f:
        f["grains/radius"][1] = -1e-3
    rc, _, err = run_main(capsys, "info", bad)
    assert rc == 2 and "bad.h5" in err and "radius" in err
    with h5py.File(bad, "a") as f:
        del f["cell/matrix"]
    rc, _, err = run_main(capsys, "info", bad)
    assert rc == 2 and "cell/matrix" in err
    rc, _, err = run_main(capsys, "run", bad, "--out", tmp_path / "o.h5", "--steps", "-3")
    assert rc == 2 and "--steps" in err


def test_python_m_entry_point(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run(
        [sys.executable, "-m", "openmm_gran", "info", str(tmp_path / "x.h5")],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=120,
    )
    assert p.returncode == 2
    assert "x.h5" in p.stderr and "Traceback" not in p.stderr


# ------------------------------------------------------------------ run
def _fake_engine(monkeypatch):
    """Fail loudly if a Simulation is built (for the checks done before any work)."""
    from openmm_gran.engine import simulation as engine

    class Boom:
        def __init__(self, *a, **k):
            raise AssertionError("Simulation must not be built")

    monkeypatch.setattr(engine, "Simulation", Boom)


def test_run_refuses_existing_output_before_running(tmp_path, capsys, monkeypatch):
    _fake_engine(monkeypatch)
    inp = tmp_path / "in.h5"
    save_state(small_state(), inp)
    out = tmp_path / "out.h5"
    out.write_bytes(b"precious")
    rc, _, err = run_main(capsys, "run", inp, "--out", out, "--steps", 10)
    assert rc == 2 and "exists" in err and "--overwrite" in err
    assert out.read_bytes() == b"precious"
    rrd = tmp_path / "r.rrd"
    rrd.write_bytes(b"x")
    rc, _, err = run_main(
        capsys, "run", inp, "--out", tmp_path / "new.h5", "--steps", 10, "--rrd", rrd
    )
    assert rc == 2 and "r.rrd" in err and not (tmp_path / "new.h5").exists()


def test_run_end_to_end(tmp_path, capsys):
    out = tmp_path / "out.h5"
    rrd = tmp_path / "out.rrd"
    rc, _, err = run_main(
        capsys,
        "run",
        DENSE_500,
        "--out",
        out,
        "--steps",
        20,
        "--every",
        10,
        "--platform",
        "Numba",
        "--rrd",
        rrd,
    )
    assert rc == 0, err
    s0 = load_state(DENSE_500)
    s1 = load_state(out)
    assert s1.n == 500 and s1.step == 20
    with h5py.File(out, "r") as f:
        g = f["trajectory"]
        dt = float(g.attrs["dt"])
        assert dt > 0
        assert g["position"].shape == (3, 500, 3)
        assert g["velocity"].shape == (3, 500, 3)
        assert g["angular_velocity"].shape == (3, 500, 3)
        assert np.allclose(g["time"][:], [0, 10 * dt, 20 * dt], rtol=1e-12, atol=0)
        # first frame = initial state (positions up to the periodic wrap)
        d = g["position"][0] - s0.position
        L = s0.lengths
        assert np.allclose(d - np.rint(d / L) * L, 0, atol=1e-15)
        assert np.array_equal(g["velocity"][0], s0.velocity)
        assert np.array_equal(g["position"][-1], s1.position)
        off = g["contacts/offsets"][:]
        assert len(off) == 4 and off[0] == 0 and off[-1] == len(g["contacts/pairs"])
    assert s1.time == pytest.approx(20 * dt, rel=1e-12)
    assert "cell/stress" in s1.extras
    assert np.allclose(s1.lengths, s0.lengths, rtol=0, atol=0)  # cell held fixed
    assert rrd.stat().st_size > 0
    # the output is never replaced without --overwrite, and is with it
    before = out.read_bytes()
    rc, _, err = run_main(
        capsys, "run", DENSE_500, "--out", out, "--steps", 5, "--platform", "Numba"
    )
    assert rc == 2 and out.read_bytes() == before
    rc, _, err = run_main(
        capsys,
        "run",
        DENSE_500,
        "--out",
        out,
        "--steps",
        5,
        "--dt",
        "5e-8",
        "--platform",
        "Numba",
        "--overwrite",
    )
    assert rc == 0, err
    with h5py.File(out, "r") as f:
        assert f["trajectory"].attrs["dt"] == 5e-8
        assert len(f["trajectory/time"]) == 6  # default every = 1 for 5 steps
    assert sorted(os.listdir(tmp_path)) == ["out.h5", "out.rrd"]  # no temporary files


def _interactive_sigint():
    """In the child: SIGINT as a shell gives it (default, unblocked), whatever the test
    process inherited or left (an earlier test of the full suite left it undelivered)."""
    import signal

    signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT])
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_interrupted_run_keeps_the_state_reached(tmp_path):
    """SIGINT during `gran run`: exit 130, the output holds the frames so far and a whole
    state that can be continued."""
    import signal
    import subprocess
    import sys
    import time

    import h5py

    from openmm_gran.files.state_file import load_state

    src = Path(shared_data("dense_500.h5"))
    out = tmp_path / "out.h5"
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "openmm_gran",
            "run",
            str(src),
            "--out",
            str(out),
            "--steps",
            "100000000",
            "--every",
            "2000",
            "--platform",
            "Numba",
        ],
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_interactive_sigint,
    )
    # interrupt once the run is stepping (its temporary output exists), however long the
    # start (imports, compilation) takes on a loaded machine
    deadline = time.monotonic() + 180
    while not list(tmp_path.glob(".out.h5.*")) and time.monotonic() < deadline and p.poll() is None:
        time.sleep(0.2)
    time.sleep(3)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "interrupted" in err
    with h5py.File(out) as f:
        assert f["trajectory"].attrs["interrupted"]
        done = int(f["trajectory"].attrs["steps_done"])
        assert done > 0
    st = load_state(out)
    assert st.step == done
