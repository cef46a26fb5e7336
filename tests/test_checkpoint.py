"""Runs survive being killed (docs/FORMATS.md 2b): `gran run --checkpoint-every/--resume`.

A real subprocess is killed with SIGKILL once a checkpoint exists, resumed, and compared
with an uninterrupted run: same frames and frame times, positions to 1e-12 of the cell.
Leftovers (checkpoints, temporary files of killed writes) are reported and removed or
resumed; --resume with other parameters is refused.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import data_file, shared_data

from openmm_gran.cli.gran import main

DENSE_500 = shared_data("dense_500.h5")
STEPS, EVERY = "20000", "1000"


def run_main(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, err


def start_gran(*argv) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    return subprocess.Popen(
        [sys.executable, "-m", "openmm_gran", *map(str, argv)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
    )


def wait_for(path: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    """Poll until ``path`` exists (the process must still be running then)."""
    t0 = time.monotonic()
    while not path.exists():
        if proc.poll() is not None:
            err = proc.stderr.read()
            err = err.decode() if isinstance(err, bytes) else err
            pytest.fail(f"the run ended (status {proc.returncode}) before {path} appeared: {err}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            pytest.fail(f"{path} did not appear within {timeout} s")
        time.sleep(0.02)


def wrapped_diff(a, b, lengths):
    d = np.asarray(b) - np.asarray(a)
    return d - np.rint(d / lengths) * lengths


def compare_outputs(ref: Path, res: Path):
    """Same frames, frame steps and times; positions (every frame and final state) to 1e-12
    of the largest coordinate (modulo the cell: a restart may wrap a grain differently)."""
    with h5py.File(ref, "r") as a, h5py.File(res, "r") as b:
        L = np.diag(a["cell/matrix"][()])
        ta, tb = a["trajectory"], b["trajectory"]
        assert len(tb["time"]) == len(ta["time"])
        np.testing.assert_array_equal(tb["step"][()], ta["step"][()])
        np.testing.assert_array_equal(tb["time"][()], ta["time"][()])
        scale = np.abs(a["grains/position"][()]).max()
        d = wrapped_diff(ta["position"][()], tb["position"][()], L)
        assert np.abs(d).max() <= 1e-12 * scale, np.abs(d).max()
        d = wrapped_diff(a["grains/position"][()], b["grains/position"][()], L)
        assert np.abs(d).max() <= 1e-12 * scale, np.abs(d).max()
        assert b.attrs["step"] == a.attrs["step"] and b.attrs["time"] == a.attrs["time"]
        # contacts of the last frame: the same pairs
        ca, cb = ta["contacts"], tb["contacts"]
        assert ca["offsets"][-1] - ca["offsets"][-2] == cb["offsets"][-1] - cb["offsets"][-2]
        return len(ta["time"])


def test_gran_run_killed_then_resumed_equals_uninterrupted(tmp_path, capsys):
    ref, out = tmp_path / "ref.h5", tmp_path / "o.h5"
    common = ["--steps", STEPS, "--every", EVERY, "--platform", "Numba"]
    proc = start_gran("run", DENSE_500, "--out", out, *common, "--checkpoint-every", "0.2")
    ck = tmp_path / "o.checkpoint"
    wait_for(ck / "state.h5", proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert not out.exists()  # never half written under its name
    stray = list(tmp_path.glob(".o.h5.*.tmp"))
    assert stray, "the killed run's temporary output should be left behind"
    with h5py.File(ck / "state.h5", "r") as f:
        done = int(f["checkpoint"].attrs["done"])
    assert 0 < done < int(STEPS)

    # a run without --resume does not discard the checkpoint silently
    rc, err = run_main(capsys, "run", DENSE_500, "--out", out, *common)
    assert rc == 2 and "--resume" in err and "--overwrite" in err and "checkpoint" in err
    assert (ck / "state.h5").exists()
    # ... and it removes the killed run's temporary output, saying so
    assert "removed" in err and stray[0].name in err and not stray[0].exists()
    # other parameters: refused, naming the parameter
    rc, err = run_main(
        capsys,
        "run",
        DENSE_500,
        "--out",
        out,
        "--steps",
        "20001",
        "--every",
        EVERY,
        "--platform",
        "Numba",
        "--resume",
    )
    assert rc == 2 and "cannot resume" in err and "--steps" in err
    rc, err = run_main(
        capsys,
        "run",
        DENSE_500,
        "--out",
        out,
        "--steps",
        STEPS,
        "--every",
        "500",
        "--platform",
        "Numba",
        "--resume",
    )
    assert rc == 2 and "--every" in err
    rc, err = run_main(capsys, "run", DENSE_500, "--out", out, *common, "--dt", "5e-8", "--resume")
    assert rc == 2 and "--dt" in err
    assert (ck / "state.h5").exists()

    rc, err = run_main(
        capsys, "run", DENSE_500, "--out", out, *common, "--resume", "--checkpoint-every", "0.2"
    )
    assert rc == 0, err
    assert f"at step {done}" in err
    assert not ck.exists() and not list(tmp_path.glob(".o.h5.*.tmp"))
    with h5py.File(out, "r") as f:
        assert int(f["trajectory"].attrs["resumed_at_step"]) == done

    rc, err = run_main(capsys, "run", DENSE_500, "--out", ref, *common)
    assert rc == 0, err
    assert compare_outputs(ref, out) == int(STEPS) // int(EVERY) + 1


def test_sigterm_writes_a_checkpoint_then_overwrite_discards_it(tmp_path, capsys):
    out = tmp_path / "o.h5"
    args = [
        "run",
        DENSE_500,
        "--out",
        out,
        "--steps",
        "200000",
        "--every",
        "1000",
        "--platform",
        "Numba",
    ]
    proc = start_gran(*args, "--checkpoint-every", "30")
    # the first periodic checkpoint is 30 s away: SIGTERM (a cluster preempting the job)
    # makes the run write one at the end of the running chunk and stop without OUT
    time.sleep(0.5)
    while proc.poll() is None and not list(tmp_path.glob(".o.h5.*.tmp")):
        time.sleep(0.02)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err.decode()
    assert "--resume" in err.decode()
    assert (tmp_path / "o.checkpoint" / "state.h5").exists() and not out.exists()
    assert not list(tmp_path.glob(".o.h5.*.tmp"))
    rc, err = run_main(
        capsys, *args[:4], "--steps", "100", "--every", "50", "--platform", "Numba", "--overwrite"
    )
    assert rc == 0, err
    assert "discarding the checkpoint" in err
    assert not (tmp_path / "o.checkpoint").exists()


def test_stale_temporaries_removed_live_ones_kept(tmp_path, capsys):
    out = tmp_path / "o.h5"
    dead = tmp_path / ".o.h5.deadbeef.tmp"
    dead.write_bytes(b"\x89HDF\r\n\x1a\n truncated by a kill")
    live = tmp_path / ".o.h5.alive123.tmp"
    with h5py.File(live, "w"):  # a writer still running holds it
        rc, err = run_main(
            capsys,
            "run",
            DENSE_500,
            "--out",
            out,
            "--steps",
            "100",
            "--every",
            "50",
            "--platform",
            "Numba",
        )
        assert rc == 0, err
        assert not dead.exists() and dead.name in err and "killed" in err
        assert live.exists() and live.name not in err
    # an empty checkpoint directory (killed before its first checkpoint) is removed
    (tmp_path / "p.checkpoint").mkdir()
    (tmp_path / "p.checkpoint" / "lock").write_bytes(b"")
    rc, err = run_main(
        capsys,
        "run",
        DENSE_500,
        "--out",
        tmp_path / "p.h5",
        "--steps",
        "100",
        "--every",
        "50",
        "--platform",
        "Numba",
    )
    assert rc == 0, err
    assert "without any checkpoint" in err and not (tmp_path / "p.checkpoint").exists()
    # --resume without a checkpoint starts from the beginning (and says so)
    rc, err = run_main(
        capsys,
        "run",
        DENSE_500,
        "--out",
        tmp_path / "q.h5",
        "--steps",
        "100",
        "--every",
        "50",
        "--platform",
        "Numba",
        "--resume",
    )
    assert rc == 0 and "starting from the beginning" in err


# ------------------------------------------------------------------ protocols
FAST = [
    "--platform",
    "Numba",
    "--quiet",
    "--stress-tol",
    "1e-2",
    "--force-tol",
    "1e-2",
    "--kinetic-tol",
    "1e-4",
]
ASSEMBLE = [
    "--recipe",
    "A",
    "--grains",
    "40",
    "--pressure",
    "1e5",
    "--seed",
    "1",
    "--inertial-number",
    "1e-2",
] + FAST


def protocol_main(module, argv, capsys):
    import importlib

    rc = importlib.import_module(module).main([str(a) for a in argv])
    _, err = capsys.readouterr()
    return rc, err


def start_protocol(module, *argv) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    return subprocess.Popen(
        [sys.executable, "-m", module, *map(str, argv)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
    )


def kill_after_checkpoint(proc, ck: Path):
    wait_for(ck, proc)
    time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL, "the run ended before it could be killed"


@pytest.fixture(scope="module")
def assembled(tmp_path_factory):
    """An uninterrupted assembly (40 grains, recipe A) with its table: the reference of
    the killed one, and the input of the triaxial tests."""
    d = tmp_path_factory.mktemp("ref")
    from protocols import assemble

    rc = assemble.main(
        [
            str(a)
            for a in [
                "--out",
                d / "A.h5",
                "--table",
                d / "A.csv",
                *ASSEMBLE,
                "--checkpoint-every",
                "0",
            ]
        ]
    )
    assert rc == 0
    return d / "A.h5", d / "A.csv"


def test_assemble_killed_then_resumed_equals_uninterrupted(assembled, tmp_path, capsys):
    ref, ref_csv = assembled
    out, csv = tmp_path / "A.h5", tmp_path / "A.csv"
    argv = ["--out", out, "--table", csv, *ASSEMBLE, "--checkpoint-every", "0.2"]
    proc = start_protocol("protocols.assemble", *argv)
    ck = tmp_path / "A.checkpoint.h5"
    wait_for(ck, proc)
    time.sleep(0.3)  # past the forced first checkpoint, into periodic ones
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL, "the run ended before it could be killed"
    assert ck.exists() and not out.exists() and not csv.exists()
    # other parameters are refused, naming the parameter
    rc, err = protocol_main(
        "protocols.assemble",
        [*argv[:4], *ASSEMBLE[: -len(FAST)], "--damping", "0.4", *FAST, "--resume"],
        capsys,
    )
    assert rc == 2 and "damping" in err and "cannot resume" in err
    rc, err = protocol_main("protocols.assemble", argv + ["--resume"], capsys)
    assert rc == 0, err
    assert "resuming" in err and not ck.exists()
    from openmm_gran.files.state_file import load_state

    a, b = load_state(ref), load_state(out)
    assert b.step == a.step and b.time == a.time
    d = wrapped_diff(a.position, b.position, a.lengths)
    assert np.abs(d).max() <= 1e-12 * np.abs(a.position).max()
    np.testing.assert_allclose(b.lengths, a.lengths, rtol=1e-12, atol=0)
    ta = np.loadtxt(ref_csv, delimiter=",", skiprows=1)
    tb = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert tb.shape == ta.shape  # no row lost or repeated
    np.testing.assert_allclose(tb, ta, rtol=1e-12, atol=1e-12 * np.abs(ta).max())


TRIAXIAL = [
    "--lateral-stress",
    "1e5",
    "--axial-strain",
    "0.01",
    "--inertial-number",
    "2e-3",
    "--frozen-contacts",
] + FAST


def test_triaxial_killed_then_resumed_equals_uninterrupted(assembled, tmp_path, capsys):
    src = assembled[0]
    rc, err = protocol_main(
        "protocols.triaxial",
        [
            src,
            "--out",
            tmp_path / "ref.h5",
            "--table",
            tmp_path / "ref.csv",
            *TRIAXIAL,
            "--checkpoint-every",
            "0",
        ],
        capsys,
    )
    assert rc == 0, err
    out, csv = tmp_path / "tx.h5", tmp_path / "tx.csv"
    # an early first checkpoint: the whole run takes ~0.4 s of stepping here, and with
    # --checkpoint-every 0.2 it once finished (out.h5 written) before the kill arrived
    argv = [src, "--out", out, "--table", csv, *TRIAXIAL, "--checkpoint-every", "0.05"]
    proc = start_protocol("protocols.triaxial", *argv)
    kill_after_checkpoint(proc, tmp_path / "tx.checkpoint.h5")
    assert not out.exists() and not csv.exists()
    rc, err = protocol_main("protocols.triaxial", argv, capsys)  # no --resume: refused
    assert rc == 2 and "--resume" in err
    rc, err = protocol_main(
        "protocols.triaxial",
        [*argv[:5], "--lateral-stress", "2e5", *TRIAXIAL[2:], "--resume"],
        capsys,
    )
    assert rc == 2 and "lateral_stress" in err
    rc, err = protocol_main("protocols.triaxial", argv + ["--resume"], capsys)
    assert rc == 0, err
    assert "restored from the saved state" in err
    from openmm_gran.files.state_file import load_state

    a, b = load_state(tmp_path / "ref.h5"), load_state(out)
    d = wrapped_diff(a.position, b.position, a.lengths)
    assert np.abs(d).max() <= 1e-12 * np.abs(a.position).max()
    np.testing.assert_allclose(b.lengths, a.lengths, rtol=1e-12, atol=0)
    assert b.step == a.step
    # the frozen list is the one of the uninterrupted run (not re-frozen at the resume)
    np.testing.assert_array_equal(
        b.extras["contacts/frozen_pairs"], a.extras["contacts/frozen_pairs"]
    )
    ta = np.loadtxt(tmp_path / "ref.csv", delimiter=",", skiprows=1)
    tb = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert tb.shape == ta.shape
    np.testing.assert_allclose(tb, ta, rtol=1e-12, atol=1e-12 * np.abs(ta).max())


def test_resume_keeps_the_saved_frozen_list_open_pairs_included(tmp_path):
    """A frozen list whose pairs are partly open at the checkpoint is restored whole by
    the protocols' freeze() (it used to re-freeze only the pairs touching then)."""
    from helpers import dense_500

    from openmm_gran.engine.cell import Loading
    from openmm_gran.engine.simulation import Simulation
    from openmm_gran.files.state_file import load_state, save_state
    from protocols import common

    expand = Loading.mixed([("strain_rate", -30.0)] * 3)  # dilation opens contacts
    a = Simulation(dense_500(), platform="Numba", loading=expand)
    n0 = common.freeze(a, True)
    a.run(300)
    touching = len(a.contacts())
    assert touching < n0 - 10, (touching, n0)  # many frozen pairs are open now
    save_state(a.state(), tmp_path / "ck.h5")
    b = Simulation(load_state(tmp_path / "ck.h5"), platform="Numba", loading=expand, dt=a.dt)
    assert common.freeze(b, True) == n0
    key = lambda s: set(map(tuple, s.extras["contacts/frozen_pairs"].tolist()))  # noqa: E731
    assert key(b.state()) == key(a.state()) and len(key(a.state())) == n0


# ------------------------------------------------------------------ stress-controlled path
# issue 26 item 9: a stress-controlled test stopped after 15 minutes wrote nothing. Four
# levels of q/p (0, 0.1, 0.2, 0.3) on the frictionless 500-grain state, ~4500 steps each
STRESS = [
    data_file("dense_500.h5"),
    "--stress-controlled",
    "--max-stress-ratio",
    "0.3",
    "--stress-ratio-step",
    "0.1",
    "--platform",
    "Numba",
    "--quiet",
]


def start_single_thread(*argv) -> subprocess.Popen:
    """protocols.triaxial in a subprocess on one engine thread (bit-exact reruns)."""
    env = dict(
        os.environ,
        PYTHONPATH=str(Path(__file__).resolve().parents[1]),
        OPENMM_GRAN_THREADS="1",
        NUMBA_NUM_THREADS="1",
    )
    return subprocess.Popen(
        [sys.executable, "-m", "protocols.triaxial", *map(str, argv)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def run_single_thread(*argv) -> tuple[int, str]:
    p = start_single_thread(*argv)
    _, err = p.communicate(timeout=300)
    return p.returncode, err


def assert_same_run(ref_h5, ref_csv, h5, csv):
    """Bit for bit: the table's text and the final state's positions, lengths, step."""
    assert Path(csv).read_text() == Path(ref_csv).read_text()
    with h5py.File(ref_h5, "r") as a, h5py.File(h5, "r") as b:
        np.testing.assert_array_equal(b["grains/position"][()], a["grains/position"][()])
        np.testing.assert_array_equal(b["cell/matrix"][()], a["cell/matrix"][()])
        assert b.attrs["step"] == a.attrs["step"]


@pytest.fixture(scope="module")
def stress_reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("stress_ref")
    rc, err = run_single_thread(
        *STRESS, "--out", d / "ref.h5", "--table", d / "ref.csv", "--checkpoint-every", "0"
    )
    assert rc == 0, err
    assert len(np.loadtxt(d / "ref.csv", delimiter=",", skiprows=1)) == 4
    return d / "ref.h5", d / "ref.csv"


def test_stress_controlled_killed_then_resumed_equals_uninterrupted(stress_reference, tmp_path):
    out, csv = tmp_path / "sc.h5", tmp_path / "sc.csv"
    argv = [*STRESS, "--out", out, "--table", csv, "--checkpoint-every", "0.05"]
    proc = start_single_thread(*argv)
    ck = tmp_path / "sc.checkpoint.h5"
    wait_for(ck, proc)
    time.sleep(0.5)  # into the periodic checkpoints of a level
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL, "the run ended before it could be killed"
    assert ck.exists() and not out.exists() and not csv.exists()
    rc, err = run_single_thread(*argv)  # no --resume: refused
    assert rc == 2 and "--resume" in err
    rc, err = run_single_thread(*[a if a != "0.3" else "0.4" for a in argv], "--resume")
    assert rc == 2 and "cannot resume" in err and "max_stress_ratio" in err
    rc, err = run_single_thread(*argv, "--resume")
    assert rc == 0, err
    assert "resuming the stress-controlled test" in err and not ck.exists()
    assert_same_run(*stress_reference, out, csv)


def test_stress_controlled_sigterm_checkpoints_inside_a_level_and_resumes(
    stress_reference, tmp_path
):
    out, csv = tmp_path / "sc.h5", tmp_path / "sc.csv"
    argv = [*STRESS, "--out", out, "--table", csv, "--checkpoint-every", "600"]
    proc = start_single_thread(*argv)
    for line in proc.stderr:  # the second level is done
        if line.startswith("q/p = 0.10"):
            break
    else:
        pytest.fail(f"the run ended (status {proc.wait()}) before its second level")
    time.sleep(0.3)  # into the third one (~1 s)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "checkpoint" in err and "--resume" in err, err
    ck = tmp_path / "sc.checkpoint.h5"
    assert ck.exists() and not out.exists() and not csv.exists()
    from openmm_gran.files.state_file import load_state

    ex = load_state(ck).extras
    # written where SIGTERM came: inside level 2 (q/p = 0.2), two levels in its table
    assert int(ex["checkpoint_level"]) == 2 and int(ex["checkpoint_anchor"]) >= 0
    assert np.asarray(ex["triaxial/table"]).reshape(-1, 19).shape[0] == 2
    rc, err = run_single_thread(*argv, "--resume")
    assert rc == 0, err
    assert_same_run(*stress_reference, out, csv)


# ------------------------------------------------------------------ one checkpoint mechanism
# data/legacy/*.checkpoint.h5: protocol checkpoints written by the code before the typed
# progress records (main 83b42bc: hand-written `checkpoint_*` extras), 2 grains each
LEGACY = Path(data_file("dense_500.h5")).parent / "legacy"
TRIAXIAL_PARAMS = {
    "input_sha256": "0123abcd",
    "lateral_stress": 1e5,
    "reversals": [0.002, 0.001],
    "frozen_contacts": False,
    "stops": None,
}


def test_triaxial_checkpoint_of_the_previous_layout_resumes():
    """A triaxial checkpoint written before the progress records reads back field by field,
    and the record writes the same items again (the layout users' files have)."""
    from types import SimpleNamespace

    from openmm_gran.files.state_file import load_state
    from protocols import common
    from protocols.triaxial import INT_COLUMNS, TABLE_COLUMNS, TriaxialProgress

    ck = common.Checkpoint(LEGACY / "triaxial.h5", params=TRIAXIAL_PARAMS)
    state = ck.load()
    assert ck.loaded_platform == "Numba"
    pr = TriaxialProgress.restore(state)
    assert (
        pr.segment,
        pr.stops_done,
        pr.consolidated,
        pr.steps_total,
        pr.dt,
        pr.block_left,
        pr.block_eps,
        pr.stage,
    ) == (1, 1, True, 12345, 3.25e-8, 300, 0.0021, "triaxial")
    np.testing.assert_array_equal(pr.L0, [5e-3, 5e-3, 5.1e-3])
    rows = [[0.001 * k] + [float(k)] * (len(TABLE_COLUMNS) - 1) for k in range(3)]
    # the integer columns come back as ints (the CSV of a resumed run is the same text)
    assert pr.table == [
        [int(v) if c in INT_COLUMNS else v for c, v in zip(TABLE_COLUMNS, r)] for r in rows
    ]
    assert all(type(r[TABLE_COLUMNS.index(c)]) is int for r in pr.table for c in INT_COLUMNS)
    assert not any(k.startswith("checkpoint_") or k.startswith("triaxial/") for k in state.extras)
    raw = load_state(ck.path).extras
    again = pr.extras(SimpleNamespace(step_count=40000, dt=3.25e-8), 500, 39800)
    assert sorted(again) == sorted(
        k
        for k in raw
        if k.startswith(("checkpoint_", "triaxial/"))
        and k not in ("checkpoint_params", "checkpoint_platform")
    )
    for k, v in again.items():
        np.testing.assert_array_equal(np.asarray(raw[k]), np.asarray(v), err_msg=k)
    with pytest.raises(
        common.ProtocolError, match=r"lateral_stress: 100000.0 at the checkpoint, 200000.0 now"
    ):
        common.Checkpoint(
            LEGACY / "triaxial.h5", params=dict(TRIAXIAL_PARAMS, lateral_stress=2e5)
        ).load()


def test_assembly_and_stress_controlled_checkpoints_of_the_previous_layout_resume():
    from openmm_gran.files.checkpoint import read_progress
    from protocols import common
    from protocols.assemble import AssemblyProgress
    from protocols.triaxial import StressControlledProgress

    state = common.Checkpoint(
        LEGACY / "assembly.h5", params={"recipe": "C", "pressure": 1e4}
    ).load()
    table = []
    pr, anchor = AssemblyProgress.restore(
        state, "C", ["compress", "agitate", "recompress", "final"], "ck", table
    )
    assert (pr.stage, pr.recipe, pr.dt, pr.agitate_start, anchor) == (
        "recompress",
        "C",
        3e-8,
        31000,
        -1,
    )
    assert table == [[0, 10, 1e-6, 5.0, 0.5, 4.0, 0.1], [2, 20, 2e-6, 6.0, 0.6, 5.0, 0.01]]
    state = common.Checkpoint(LEGACY / "stress.h5").load()
    sc = read_progress(StressControlledProgress, state.extras)
    assert (sc.stage, sc.mean_stress, sc.dt, sc.level, sc.anchor, len(sc.table)) == (
        "stress-controlled",
        1.25e5,
        3.25e-8,
        2,
        39000,
        2,
    )
    assert isinstance(sc.table[1][1], float) and sc.table[1][1] == 1.0
    assert not any(k.startswith(("checkpoint_", "triaxial/")) for k in state.extras)


def test_progress_records_round_trip_through_a_state_file(tmp_path):
    """A record written into a state file comes back equal; absent keys take the declared
    value for files older than the field; None is stored as the declared stand-in."""
    from openmm_gran.files.checkpoint import progress_extras, progress_keys, read_progress
    from openmm_gran.files.state_file import load_state, save_state
    from openmm_gran.state.state import State
    from protocols.triaxial import TriaxialProgress

    st = State(
        radius=np.full(2, 5e-4),
        position=np.array([[1e-3, 1e-3, 1e-3], [2.2e-3, 1e-3, 1e-3]]),
        cell=np.diag([5e-3] * 3),
    )
    pr = TriaxialProgress(
        segment=3,
        stops_done=2,
        consolidated=False,
        steps_total=7,
        dt=None,
        block_left=4,
        block_eps=-0.5,
        L0=np.ones(3),
    )
    st.extras.update(progress_extras(pr))
    assert st.extras["checkpoint_dt"] == 0.0 and st.extras["checkpoint_consolidated"] == 0
    save_state(st, tmp_path / "s.h5")
    back = read_progress(TriaxialProgress, load_state(tmp_path / "s.h5").extras)
    assert back.dt is None and back.table == [] and back.consolidated is False
    assert (back.segment, back.stops_done, back.steps_total, back.block_left, back.block_eps) == (
        3,
        2,
        7,
        4,
        -0.5,
    )
    assert type(back.segment) is int and type(back.block_eps) is float
    old = read_progress(TriaxialProgress, {"triaxial/L0": np.ones(3)})
    assert old.consolidated is True and old.segment == 0  # before the field existed
    assert set(progress_keys(TriaxialProgress)) == set(progress_extras(pr))


def test_one_checkpoint_implementation():
    """The protocols' checkpoint file is openmm_gran.files.checkpoint's (it only names its error),
    and the gran run checkpoint directory writes through the same commit."""
    import inspect

    from openmm_gran.files import checkpoint
    from protocols import common

    assert issubclass(common.Checkpoint, checkpoint.StateCheckpoint)
    assert set(vars(common.Checkpoint)) <= {"__module__", "__doc__", "error", "__qualname__"}
    assert "commit_state(" in inspect.getsource(checkpoint.RunCheckpoint.save)
    assert "commit_state(" in inspect.getsource(checkpoint.StateCheckpoint.save)
