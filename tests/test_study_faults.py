"""Faults of the study layer (protocols.study, protocols.studies.tasks; issue 26 items 7, 10):
two drivers on one directory, a task held by a live run, leftovers of dead runs, a
truncated result in the cache, a Dask worker killed with SIGKILL during a task, the driver
killed and restarted, and the worker logs of --quiet.

To keep them fast, the assembled state is put in the cache by the test (a copy of
data/dense_500.h5 under the key of the spec's assemble task, as a finished run leaves it),
so that the driver runs only static stress probes of it (``probes``: a few seconds with
many directions) and moduli. Every driver is a real ``python -m protocols.study`` with its
own LocalCluster (one worker process).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest
from helpers import data_file

from protocols.studies.tasks import RUNNERS, TaskLock, check_result, remove_leftovers
from protocols.study import build_tasks, check_spec

ROOT = Path(__file__).resolve().parents[1]
SPEC = """
[study]
recipes = ["A"]
grains = 500
pressures = [1e5]
seeds = [1]
platform = "Numba"
tolerances = "fast"
{sections}
"""
PROBES = "[probes]\ndirections = {n}\n"


def _spec(tmp: Path, sections: str) -> tuple[Path, dict]:
    text = SPEC.format(sections=sections)
    f = tmp / "spec.toml"
    f.write_text(text)
    import tomllib

    return f, {t.name: t for t in build_tasks(check_spec(tomllib.loads(text)))}


def _cache_assembly(out: Path, tasks: dict) -> None:
    """The assemble task as a finished run leaves it: TASKS/KEY/{state.h5, result.json}."""
    t = tasks["assemble[A P=100000 seed=1]"]
    d = out / "tasks" / t.key
    d.mkdir(parents=True)
    shutil.copy(data_file("dense_500.h5"), d / "state.h5")
    (d / "result.json").write_text(
        json.dumps(
            {
                "kind": "assemble",
                "key": t.key,
                "measures": {"phi": 0.64},
                "seconds": 0.0,
                "files": {"state": "state.h5"},
            }
        )
    )


def _env(**extra) -> dict:
    return dict(
        os.environ, PYTHONPATH=str(ROOT), OPENMM_GRAN_THREADS="1", NUMBA_NUM_THREADS="1", **extra
    )


def _start(spec: Path, out: Path, **env) -> subprocess.Popen:
    # own session: the test can end the driver and the worker processes it started
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "protocols.study",
            str(spec),
            "--out",
            str(out),
            "--workers",
            "1",
            "--quiet",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(**env),
        start_new_session=True,
    )


def _finish(proc: subprocess.Popen, timeout: float = 120.0) -> str:
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate()
        pytest.fail(f"the study hung (> {timeout} s): {err[-3000:]}")
    finally:
        _end_group(proc)
    return err


def _end_group(proc: subprocess.Popen) -> None:
    """Kill what is left of the process group the test started (orphaned workers)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def _wait_tmp(tasks_dir: Path, key: str, proc: subprocess.Popen, timeout=120.0) -> Path:
    """The temporary directory of task ``key`` once a worker has made it."""
    t0 = time.monotonic()
    while True:
        found = sorted(tasks_dir.glob(f".tmp-{key}-*"))
        if found:
            return found[0]
        if proc.poll() is not None:
            pytest.fail(f"the study ended before task {key} started: {proc.stderr.read()}")
        if time.monotonic() - t0 > timeout:
            _end_group(proc)
            pytest.fail(f"task {key} did not start within {timeout} s")
        time.sleep(0.02)


def _last(out: Path) -> dict:
    return json.loads((out / "last_run.json").read_text())


def _counts(err: str) -> tuple[int, int, int]:
    """(computed, cached, computed by another run) of a driver's summary line."""
    m = re.search(
        r"study: (\d+) computed, (\d+) cached, (?:(\d+) computed by another "
        r"run, )?\d+ failed",
        err,
    )
    assert m, err[-2000:]
    return int(m.group(1)), int(m.group(2)), int(m.group(3) or 0)


def _tmp_pid(tmp: Path) -> int:
    m = re.fullmatch(r"\.tmp-[0-9a-f]{16}-.+-(\d+)-[0-9a-f]{8}", tmp.name)
    assert m, f"{tmp.name}: the temporary name should carry the owner's host and pid"
    return int(m.group(1))


# ------------------------------------------------------------------ unit level
def test_check_result_finds_truncated_json_and_hdf5(tmp_path):
    d = tmp_path / "k"
    d.mkdir()
    key = "0123456789abcdef"
    assert check_result(d.with_name("absent"), key) == (None, None)
    assert "result.json missing" in check_result(d, key)[1]
    shutil.copy(data_file("dense_500.h5"), d / "state.h5")
    full = json.dumps({"kind": "assemble", "key": key, "files": {"state": "state.h5"}})
    (d / "result.json").write_text(full[: len(full) // 2])  # cut by a crash
    assert "does not parse" in check_result(d, key)[1]
    (d / "result.json").write_text(full)
    res, problem = check_result(d, key)
    assert problem is None and res["key"] == key
    assert "is not the result" in check_result(d, "fedcba9876543210")[1]
    with open(d / "state.h5", "r+b") as f:  # truncated HDF5
        f.truncate(os.path.getsize(d / "state.h5") // 2)
    res, problem = check_result(d, key)
    assert res is None and "state.h5 does not parse" in problem
    (d / "state.h5").unlink()
    assert "state.h5 missing" in check_result(d, key)[1]


def test_leftovers_removed_only_when_their_lock_is_free(tmp_path):
    live = tmp_path / ".tmp-aaaaaaaaaaaaaaaa-node1-4242-0badcafe"
    dead = tmp_path / ".tmp-bbbbbbbbbbbbbbbb-node2-4343-deadbeef"
    old = tmp_path / ".tmp-cccccccccccccccc-1234abcd"  # name of earlier versions
    for d in (live, dead, old):
        d.mkdir()
        (d / "state.h5").write_bytes(b"partial")
    # the live run is another process holding the lock (flock: per open file, so a
    # separate process is the honest test)
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time\n"
            "from protocols.studies.tasks import TaskLock\n"
            f"l = TaskLock({str(tmp_path)!r}, 'aaaaaaaaaaaaaaaa'); assert l.try_acquire()\n"
            "print('locked', flush=True); time.sleep(60)",
        ],
        stdout=subprocess.PIPE,
        text=True,
        env=_env(),
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        msgs = []
        removed = remove_leftovers(tmp_path, log=msgs.append)
        assert sorted(removed) == sorted([dead.name, old.name])
        assert live.exists() and not dead.exists() and not old.exists()
        assert any("being computed by another run" in m and str(holder.pid) in m for m in msgs), (
            msgs
        )
        lock = TaskLock(tmp_path, "aaaaaaaaaaaaaaaa")
        assert not lock.try_acquire()  # held by the live process
    finally:
        holder.kill()
        holder.wait()
    # the holder died (SIGKILL): the kernel released its lock, its directory is a leftover
    assert lock.try_acquire()
    lock.release()
    assert remove_leftovers(tmp_path) == [live.name] and not live.exists()


# ------------------------------------------------------------------ drivers
def test_a_live_task_of_another_run_is_neither_removed_nor_recomputed(tmp_path):
    """The other run is simulated by the test: it holds the lock of the moduli task and
    has its temporary directory; the driver must keep that directory, compute the rest,
    wait, and take the other run's result. A dead run's leftover is removed."""
    spec, tasks = _spec(tmp_path, "[moduli]\n" + PROBES.format(n=8))
    out = tmp_path / "study"
    _cache_assembly(out, tasks)
    tdir = out / "tasks"
    mod, pro = tasks["moduli[A P=100000 seed=1]"], tasks["probes[A P=100000 seed=1]"]
    lock = TaskLock(tdir, mod.key)
    assert lock.try_acquire()
    live = tdir / f".tmp-{mod.key}-othernode-777-0badcafe"
    live.mkdir()
    dead = tdir / f".tmp-{pro.key}-othernode-778-deadbeef"
    dead.mkdir()
    proc = _start(spec, out)
    try:
        t0 = time.monotonic()
        while not (tdir / pro.key / "result.json").exists():
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() - t0 < 120, "the probes task did not finish"
            time.sleep(0.05)
        time.sleep(1.0)  # the driver has had time to do wrong things
        assert live.exists(), "the driver removed a live run's temporary directory"
        assert not (tdir / mod.key).exists(), "the driver computed a task held by a live run"
        assert proc.poll() is None  # it waits for the live run
        # the live run completes its task, as execute() does, and lets go of the lock
        res = RUNNERS["moduli"](
            mod.params,
            {"state": str(tdir / tasks["assemble[A P=100000 seed=1]"].key / "state.h5")},
            live,
        )
        res.update(kind="moduli", key=mod.key, seconds=0.0, host="othernode")
        (live / "result.json").write_text(json.dumps(res))
        os.rename(live, tdir / mod.key)
    finally:
        lock.release()
    err = _finish(proc)
    assert proc.returncode == 0, err[-3000:]
    last = _last(out)
    assert last["computed"] == [pro.name] and last["by_other_run"] == [mod.name], last
    assert json.loads((tdir / mod.key / "result.json").read_text())["host"] == "othernode"
    assert f"removed {dead.name}" in err and not dead.exists()
    assert not list(tdir.glob(".tmp-*"))


@pytest.mark.slow  # ~15-25 s; the fast version: test_a_live_task_of_another_run_...
def test_two_drivers_on_one_directory_compute_each_task_once(tmp_path):
    """Two real drivers, the second started while the first computes (issue 26 item 7: the
    second one used to delete the first one's task in progress and compute it again)."""
    spec, tasks = _spec(tmp_path, PROBES.format(n=256))
    out = tmp_path / "study"
    _cache_assembly(out, tasks)
    pro = tasks["probes[A P=100000 seed=1]"]
    first = _start(spec, out)
    second = None
    try:
        _wait_tmp(out / "tasks", pro.key, first)
        second = _start(spec, out)
        err2 = _finish(second)
        err1 = _finish(first)
    finally:
        _end_group(first)
        if second is not None:
            _end_group(second)
    assert first.returncode == 0, err1[-3000:]
    assert second.returncode == 0, err2[-3000:]
    # DIR/last_run.json is the last writer's: read each driver's own summary line
    # the probes task computed once in all, by the first driver; the second took it
    assert _counts(err1) == (1, 1, 0), err1[-2000:]
    assert _counts(err2) in ((0, 1, 1), (0, 2, 0)), err2[-2000:]
    res, problem = check_result(out / "tasks" / pro.key, pro.key)
    assert problem is None and len(res["measures"]["alpha_deg"]) == 256
    assert not list((out / "tasks").glob(".tmp-*"))


def test_truncated_result_in_the_cache_is_recomputed_with_a_warning(tmp_path):
    spec, tasks = _spec(tmp_path, "[moduli]\n")
    out = tmp_path / "study"
    _cache_assembly(out, tasks)
    mod = tasks["moduli[A P=100000 seed=1]"]
    d = out / "tasks" / mod.key
    d.mkdir()
    (d / "result.json").write_text('{"kind": "moduli", "key": "' + mod.key + '", "meas')
    err = _finish(_start(spec, out))
    assert "Traceback" not in err, err[-3000:]
    last = _last(out)
    assert last["computed"] == [mod.name] and not last["failed"], (last, err[-2000:])
    warn = [line for line in err.splitlines() if "warning" in line and mod.name in line]
    assert len(warn) == 1 and "does not parse" in warn[0], err
    res, problem = check_result(d, mod.key)
    assert problem is None and res["measures"]["bulk_modulus"] > 0
    # the truncated state of a cached assembly: the assembly is not trusted either
    # (--list reads the cache as the driver does)
    asm = tasks["assemble[A P=100000 seed=1]"]
    st = out / "tasks" / asm.key / "state.h5"
    with open(st, "r+b") as f:
        f.truncate(st.stat().st_size - 100)
    r = subprocess.run(
        [sys.executable, "-m", "protocols.study", str(spec), "--out", str(out), "--list"],
        capture_output=True,
        text=True,
        env=_env(),
    )
    assert r.returncode == 0, r.stderr
    assert re.search(rf"{asm.key}\s+to run\s+{re.escape(asm.name)}", r.stdout), r.stdout
    assert re.search(rf"{mod.key}\s+cached\s+{re.escape(mod.name)}", r.stdout), r.stdout


@pytest.mark.parametrize("allowed_failures", [pytest.param(3, marks=pytest.mark.slow), 0])
def test_a_worker_killed_during_a_task_is_retried_or_reported(tmp_path, allowed_failures):
    """SIGKILL of the worker process computing a task: the nanny starts a new worker and
    the task runs again (Dask's allowed-failures, default 3), or, with none allowed, the
    task is reported as failed by name; the study never hangs."""
    spec, tasks = _spec(tmp_path, PROBES.format(n=128))
    out = tmp_path / "study"
    _cache_assembly(out, tasks)
    pro = tasks["probes[A P=100000 seed=1]"]
    proc = _start(spec, out, DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES=str(allowed_failures))
    try:
        tmp = _wait_tmp(out / "tasks", pro.key, proc)
        pid = _tmp_pid(tmp)
        assert pid != proc.pid
        os.kill(pid, signal.SIGKILL)
        err = _finish(proc)
    finally:
        _end_group(proc)
    last = _last(out)
    if allowed_failures:
        assert proc.returncode == 0, err[-3000:]
        assert last["computed"] == [pro.name], last
        assert check_result(out / "tasks" / pro.key, pro.key)[1] is None
        assert not tmp.exists()  # the killed worker's leftover removed on the retry
    else:
        assert proc.returncode == 4, err[-3000:]
        assert last["failed"] == [pro.name], last
        assert f"FAILED {pro.name}" in err and "KilledWorker" in err
        assert "Compute Failed" not in err and "Traceback" not in err  # --quiet: one line


@pytest.mark.slow  # ~25 s: the driver, its cluster and a restart
def test_driver_killed_then_restarted_finishes_the_study(tmp_path):
    spec, tasks = _spec(tmp_path, "[moduli]\n" + PROBES.format(n=128))
    out = tmp_path / "study"
    _cache_assembly(out, tasks)
    pro = tasks["probes[A P=100000 seed=1]"]
    proc = _start(spec, out)
    try:
        _wait_tmp(out / "tasks", pro.key, proc)
        os.kill(proc.pid, signal.SIGKILL)  # the driver only: its workers are orphans
        proc.wait(timeout=30)
        again = _start(spec, out)
        err = _finish(again)
    finally:
        _end_group(proc)
    assert again.returncode == 0, err[-3000:]
    last = _last(out)
    done = last["computed"] + last["by_other_run"] + last["cached"]
    assert sorted(done) == sorted(tasks), last
    for t in tasks.values():
        assert check_result(out / "tasks" / t.key, t.key)[1] is None
    assert not list((out / "tasks").glob(".tmp-*"))


def test_sigterm_stops_the_driver_keeping_finished_tasks(tmp_path):
    spec, tasks = _spec(tmp_path, "[moduli]\n" + PROBES.format(n=256))
    out = tmp_path / "study"
    _cache_assembly(out, tasks)
    pro = tasks["probes[A P=100000 seed=1]"]
    proc = _start(spec, out)
    try:
        _wait_tmp(out / "tasks", pro.key, proc)
        proc.send_signal(signal.SIGTERM)
        err = _finish(proc, timeout=60)
    finally:
        _end_group(proc)
    assert proc.returncode == 130, err[-3000:]
    last_line = err.strip().splitlines()[-1]
    assert "interrupted" in last_line and "same command" in last_line, err[-2000:]
    assert "Traceback" not in err, err[-3000:]


def test_quiet_failed_task_is_one_line_and_the_traceback_a_file(tmp_path):
    """Issue 26 item 10: a failing task used to be logged by the Dask worker as "Compute
    Failed" with a repr-escaped traceback, --quiet or not."""
    f = tmp_path / "spec.toml"
    f.write_text(SPEC.format(sections="").replace("pressures = [1e5]", "pressures = [-1e3]"))
    err = _finish(_start(f, tmp_path / "study"))
    assert "Compute Failed" not in err and "Traceback" not in err and "\\n" not in err, err
    failed = [line for line in err.splitlines() if "FAILED" in line]
    assert len(failed) == 1 and "assemble[A P=-1000 seed=1]" in failed[0], err
    assert "--pressure must be > 0" in failed[0]
    tb = Path(failed[0].split("(traceback: ")[1].rstrip(")"))
    text = tb.read_text()
    assert text.startswith("assemble[A P=-1000 seed=1]\n")
    assert "Traceback (most recent call last):\n" in text and "ProtocolError" in text


# ------------------------------------------------------------------ resumable tasks
SMALL = """
[study]
recipes = ["A"]
grains = 30
pressures = [1e4]
seeds = [2]
platform = "Numba"
tolerances = "fast"
inertial_number = 1e-2
"""


@pytest.mark.slow  # ~30 s on a quiet machine (three small assemblies); the fast
#                            version: test_a_task_is_given_its_checkpoint_and_resumes_from_it
def test_an_interrupted_assemble_task_continues_from_its_checkpoint(tmp_path, monkeypatch):
    """A task stopped in the middle (its worker killed, here Ctrl-C after the third
    equilibrium check) leaves TASKS/.resume-KEY.checkpoint.h5; computed again, it continues
    from there to the same state, bit for bit, as the uninterrupted task; the checkpoint is
    then removed."""
    import numpy as np
    import tomllib

    from protocols import assemble as asm
    from protocols.common import Interrupted
    from protocols.studies.tasks import execute, task_checkpoint

    (task,) = build_tasks(check_spec(tomllib.loads(SMALL)))
    ref = execute(task.kind, task.params, {}, str(tmp_path / "ref"), task.key)
    tasks = tmp_path / "tasks"
    calls = []
    on_check = asm.StageRunner._on_check

    def stop_at_third(self, sim):
        calls.append(sim.step_count)
        if len(calls) == 3:
            raise KeyboardInterrupt
        on_check(self, sim)

    monkeypatch.setattr(asm.StageRunner, "_on_check", stop_at_third)
    with pytest.raises(Interrupted):
        execute(task.kind, task.params, {}, str(tasks), task.key)
    ck = task_checkpoint(tasks, task.key)
    assert ck.path.exists() and not (tasks / task.key).exists()
    assert not list(tasks.glob(".tmp-*"))
    monkeypatch.setattr(asm.StageRunner, "_on_check", on_check)
    res = execute(task.kind, task.params, {}, str(tasks), task.key)
    assert not ck.path.exists() and check_result(tasks / task.key, task.key)[0] is not None
    assert res["measures"] == ref["measures"]
    with (
        h5py.File(tmp_path / "ref" / task.key / "state.h5") as a,
        h5py.File(tasks / task.key / "state.h5") as b,
    ):
        for item in ("grains/position", "grains/velocity", "cell/matrix"):
            np.testing.assert_array_equal(b[item][()], a[item][()])
        assert a.attrs["step"] == b.attrs["step"] and a.attrs["step"] > calls[-1]


def test_a_task_is_given_its_checkpoint_and_resumes_from_it(tmp_path, monkeypatch, capsys):
    """The wiring of resumable tasks: an assemble task runs with its checkpoint, resumes
    when one is there, starts afresh (with a warning) when it cannot be continued, and
    the checkpoint is gone once the task is done; a moduli task has none."""
    import tomllib

    from openmm_gran.files.state_file import load_state
    from protocols.common import Interrupted, ProtocolError
    from protocols.studies.tasks import RESUMABLE, execute, resumable, task_checkpoint

    (task,) = build_tasks(check_spec(tomllib.loads(SMALL)))
    seen = []

    def fake(params, inputs, out, checkpoint=None, resume=False):
        seen.append((checkpoint.path.name, resume))
        if len(seen) == 1:  # killed after its first checkpoint
            checkpoint.save(load_state(data_file("dense_500.h5")))
            raise Interrupted("stopped")
        if len(seen) == 2:  # a checkpoint of another platform, say
            raise ProtocolError("the checkpoint was computed on CUDA")
        (out / "state.h5").write_bytes(b"")
        return {"files": {}}

    monkeypatch.setitem(RUNNERS, "assemble", fake)
    with pytest.raises(Interrupted):
        execute(task.kind, task.params, {}, str(tmp_path), task.key)
    ck = task_checkpoint(tmp_path, task.key)
    assert ck.path.exists() and ck.path.name == f".resume-{task.key}.checkpoint.h5"
    execute(task.kind, task.params, {}, str(tmp_path), task.key)
    assert seen == [(ck.path.name, False), (ck.path.name, True), (ck.path.name, False)]
    assert "cannot be continued" in capsys.readouterr().err
    assert not ck.path.exists() and (tmp_path / task.key / "result.json").exists()
    assert set(RESUMABLE) == {"assemble", "triaxial"}
    # a triaxial test with creep stops keeps their states in memory: not resumable
    assert resumable("triaxial", {"stops": []}) and not resumable("triaxial", {"stops": [1e-3]})
    assert not resumable("moduli", {}) and not resumable("probes", {})
