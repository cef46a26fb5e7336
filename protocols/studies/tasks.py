"""The tasks of a study (:mod:`protocols.study`), as run on a Dask worker.

:func:`execute` runs one task: it limits the threads (:func:`openmm_gran.parallel.limit_threads`),
runs the protocol or probe in a temporary directory ``TASKS/.tmp-KEY-HOST-PID-*``, writes
``result.json`` there last (fsynced), and renames the directory to ``TASKS/KEY`` (atomic on
one file system): a task directory whose ``result.json`` parses and whose files are
readable (:func:`check_result`) is complete. The task directory holds

===========  ================================================================
assemble     state.h5 (protocols.assemble), result.json (measures, fabric)
triaxial     state.h5 (final), table.csv (protocols.triaxial.TABLE_COLUMNS),
             stops/stop-KK.h5 (the creep-stop states, when the spec gives stops)
isotropic    levels/level-KK-*.h5, table.csv (protocols.isotropic.TABLE_COLUMNS)
oedometric   levels/level-KK-*.h5, table.csv (same columns, K0 in ``k0``)
moduli       result.json only (probes.moduli + probes.estimates)
probes       result.json only (static stress probes, probes.stress_probes)
fluctuation  result.json only (static stress probes of the creep-stop states, Θ0, γ/Θ0
             path, coordination fit, model and measured vanishing of the second-order
             work; probes.fluctuation)
strain_probes result.json only (strain probes through the dynamics and static stress
             probes of the creep stops of the constant-pressure path; protocols.studies.laragione)
===========  ================================================================

Inputs are paths of files of other tasks (a shared file system between the client and the
workers: the study directory). SI units throughout; compression positive.

Several runs on one study directory (a resubmitted cluster job while the old one still
runs, two jobs of one campaign): each task is computed under an exclusive lock,
``fcntl.flock`` on ``TASKS/.locks/KEY.lock``, held by the worker process computing it
(Dask runs each task in a worker *process*, so the lock is that process's, and the kernel
releases it when the process dies, SIGKILL included). A task whose lock is held is live:

* its temporary directory is never removed (:func:`remove_leftovers` removes only the
  ``.tmp-KEY-*`` directories whose lock it could take: the leftovers of dead runs);
* it is not computed twice: :func:`execute` returns ``{"busy": owner}`` at once instead
  of waiting (a waiting worker would hold up the tasks queued behind it), and the driver
  (protocols.study) goes on with the other tasks and submits the held one again every few
  seconds: it then finds the result in ``TASKS/KEY`` (``reused`` in the returned dict), or,
  if the holder died meanwhile, takes the lock, removes the leftovers and computes the
  task itself.

The lock file holds the owner (host, pid) for the messages; lock files are left in place
(removing them would race with a process about to lock them). On a network file system the
lock is only as good as its ``flock``: Linux NFS (v4, or v3 with lockd) maps it to a
whole-file POSIX lock seen by every client; some parallel file systems (Lustre mounted
without ``-o flock``, ``localflock``) give node-local locks or none. When the file system
refuses ``flock`` the task runs unlocked, with a warning: then do not run two studies on
one directory at once.

A task killed in the middle loses little: the assemble and triaxial tasks (those without
creep stops) keep a checkpoint ``TASKS/.resume-KEY.checkpoint.h5`` (:func:`task_checkpoint`, the
protocols' checkpoint file of :mod:`openmm_gran.files.checkpoint`, every ``CHECKPOINT_EVERY``
seconds), from which the next run computing the task continues, through the same steps as an
uninterrupted task; one that cannot be continued (another platform) is discarded with a
warning. It is removed once the result is in place.

A result that does not parse (a result.json or an HDF5 file of the task truncated by a
crash or a full disk) is not trusted: :func:`check_result` says what is wrong, the driver
warns in one line, and the task is computed again (the bad directory is removed under the
task's lock).
"""

from __future__ import annotations

import errno
import json
import math
import os
import shutil
import socket
import sys
import time
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Callable
    from typing import Any

    from openmm_gran.state.state import State
    from protocols.common import Checkpoint

#: bump a kind's version when its code changes what it computes: the keys change, so the
#: tasks of that kind (and their dependants) are recomputed
VERSIONS = {
    "assemble": 1,
    "triaxial": 1,
    "isotropic": 1,
    "oedometric": 1,
    "moduli": 1,
    "probes": 1,
    "fluctuation": 1,
    "strain_probes": 1,
}

#: fields of measures.summary kept with an assembled state (fabric and force statistics)
FABRIC_KEYS = (
    "c2",
    "A2",
    "A4",
    "f2",
    "k0_estimate",
    "stress_ratio",
    "Z_1_3",
    "Z_tilde_5_3",
    "mean_normal_force",
    "sliding_fraction",
    "mobilization",
    "n_contacts",
)


LOCK_DIR = ".locks"
_NO_FLOCK = (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL)
_WARNED: list = []


class TaskLock:
    """The exclusive lock of one task (module doc): ``fcntl.flock`` on
    ``TASKS/.locks/KEY.lock``, taken by :meth:`try_acquire` (never waits) and let go by
    :meth:`release` or the death of the process."""

    def __init__(self, tasks_dir: str | Path, key: str):
        self.path = Path(tasks_dir) / LOCK_DIR / f"{key}.lock"
        self.key = key
        self._fd = None
        self.unsupported = False

    def try_acquire(self) -> bool:
        """Take the lock if it is free (True), else False (held by a live process)."""
        import fcntl

        if self._fd is not None:
            return True
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return False
        except OSError as exc:
            if exc.errno not in _NO_FLOCK:
                os.close(fd)
                raise
            self.unsupported = True  # the file system has no flock: run unlocked
            if not _WARNED:  # once per process
                _WARNED.append(1)
                print(
                    f"study: warning: {self.path.parent}: the file system refuses file "
                    f"locks ({exc.strerror}); the tasks run unlocked: do not run two "
                    "studies on this directory at once",
                    file=sys.stderr,
                    flush=True,
                )
        self._fd = fd
        try:
            os.ftruncate(fd, 0)
            os.write(fd, f"{socket.gethostname()} {os.getpid()} {time.time():.0f}\n".encode())
        except OSError:
            pass
        return True

    def owner(self) -> str:
        """'host pid' of the last process that took the lock ('' if unknown)."""
        try:
            return " ".join(self.path.read_text().split()[:2])
        except OSError:
            return ""

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor releases the flock
            self._fd = None


def _tmp_key(name: str) -> str | None:
    """The task key of a temporary directory name ``.tmp-KEY-...`` (None if not one)."""
    if not name.startswith(".tmp-") or len(name) < 5 + 16:
        return None
    key = name[5:21]
    return key if all(c in "0123456789abcdef" for c in key) else None


def remove_leftovers(
    tasks_dir: str | Path, key: str | None = None, log: Callable[[str], None] | None = None
) -> list[str]:
    """Remove the temporary directories ``.tmp-KEY-*`` of dead runs: those whose task lock
    is free (taken here for the removal; a live run's are kept). ``key``: that task only
    (its lock already held by the caller). Returns the names removed."""
    tasks_dir = Path(tasks_dir)
    by_key: dict = {}
    for d in tasks_dir.glob(".tmp-*"):
        k = _tmp_key(d.name)
        if k is not None and (key is None or k == key):
            by_key.setdefault(k, []).append(d)
    removed = []
    for k, dirs in sorted(by_key.items()):
        lock = None
        if key is None:
            lock = TaskLock(tasks_dir, k)
            if not lock.try_acquire():
                if log is not None:
                    log(
                        f"study: task {k} is being computed by another run "
                        f"({lock.owner() or 'owner unknown'}): its temporary directory "
                        "is kept"
                    )
                continue
        try:
            for d in dirs:
                shutil.rmtree(d, ignore_errors=True)
                removed.append(d.name)
                if log is not None:
                    log(f"study: removed {d.name}, left by a killed run")
        finally:
            if lock is not None:
                lock.release()
    return removed


def check_result(task_dir: str | Path, key: str) -> tuple[dict | None, str | None]:
    """(result, problem) of a task directory: (dict, None) when complete, (None, None) when
    absent, (None, 'what is wrong') when present but unreadable: result.json missing or not
    parsing, of another task, or a file it lists missing or (HDF5) not opening."""
    d = Path(task_dir)
    if not d.exists():
        return None, None
    f = d / "result.json"
    try:
        res = json.loads(f.read_text())
    except FileNotFoundError:
        return None, f"{f.name} missing"
    except (OSError, ValueError) as exc:  # JSONDecodeError, UnicodeDecodeError
        return None, f"{f.name} does not parse ({type(exc).__name__}: {exc})"
    if not isinstance(res, dict) or res.get("key", key) != key:
        return None, f"{f.name} is not the result of task {key}"
    files = res.get("files", {}) if isinstance(res.get("files", {}), dict) else {}
    names = []
    for v in files.values():
        names += v if isinstance(v, list) else [v]
    for name in names:
        p = d / str(name)
        if not p.exists():
            return None, f"{name} missing"
        if p.suffix == ".h5":
            import h5py

            try:
                with h5py.File(p, "r"):
                    pass
            except OSError as exc:
                return None, f"{name} does not parse ({str(exc).splitlines()[0]})"
    return res, None


def discard(task_dir: str | Path) -> None:
    """Remove a task directory (unreadable result; the caller holds the task's lock)."""
    task_dir = Path(task_dir)
    trash = task_dir.with_name(f".tmp-{task_dir.name}-bad-{uuid.uuid4().hex[:8]}")
    try:
        os.rename(task_dir, trash)
    except FileNotFoundError:
        return
    shutil.rmtree(trash, ignore_errors=True)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def execute(
    kind: str, params: dict, inputs: dict, tasks_dir: str, key: str, threads: int = 1
) -> dict:
    """Run one task (module doc) and return its result dict (also in TASKS/KEY/result.json).
    A task that another run has finished meanwhile: its result, with ``reused`` = the host
    that computed it. A task that another live run is computing (its lock held):
    ``{"busy": "HOST PID", "key": key}`` at once, nothing done (the driver asks again
    later)."""
    from openmm_gran.parallel import limit_threads

    final = Path(tasks_dir) / key
    res, _ = check_result(final, key)
    if res is not None:  # done meanwhile by another run
        return dict(res, reused=str(res.get("host") or "another run"))
    lock = TaskLock(tasks_dir, key)
    if not lock.try_acquire():  # a live run computes it: not twice
        return {"busy": lock.owner() or "another run", "key": key}
    try:
        res, problem = check_result(final, key)
        if res is not None:  # finished by the run that held the lock
            task_checkpoint(tasks_dir, key).remove()  # a leftover of a killed one
            return dict(res, reused=str(res.get("host") or "another run"))
        if problem is not None:
            print(
                f"study: warning: {final}: {problem}; computing task {key} again",
                file=sys.stderr,
                flush=True,
            )
            discard(final)
        remove_leftovers(tasks_dir, key)  # ours to remove: we hold the lock
        ck = task_checkpoint(tasks_dir, key) if resumable(kind, params) else None
        th = limit_threads(threads)
        tmp = Path(tasks_dir) / (
            f".tmp-{key}-{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        )
        tmp.mkdir(parents=True)
        try:
            t0 = time.perf_counter()
            result = _run(kind, params, inputs, tmp, ck)
            result.update(
                kind=kind,
                key=key,
                params=params,
                inputs=inputs,
                seconds=time.perf_counter() - t0,
                threads=th,
                host=socket.gethostname(),
                finished=time.time(),
            )
            (tmp / "result.json").write_text(json.dumps(json_ready(result), indent=1))
            _fsync(tmp / "result.json")
            try:
                os.rename(tmp, final)
            except OSError:  # finished first by a run without locks (module doc)
                shutil.rmtree(tmp, ignore_errors=True)
            if ck is not None:
                ck.remove()
            return result
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    finally:
        lock.release()


#: the tasks that keep a checkpoint while they run (the protocols' checkpoint file of
#: openmm_gran.files.checkpoint): computed again after their worker was killed, they continue
#: from it, through the same steps as an uninterrupted task (bit for bit on Numba)
RESUMABLE = ("assemble", "triaxial")


def resumable(kind: str, params: dict) -> bool:
    """Whether a task keeps a checkpoint: assemble, and triaxial without creep stops (the
    stop states of a test are kept in memory until it ends, so that a resumed test would
    lose those before its checkpoint)."""
    return kind in RESUMABLE and not (kind == "triaxial" and params.get("stops"))


#: seconds between two checkpoints of a running task
CHECKPOINT_EVERY = 60.0


def task_checkpoint(
    tasks_dir: str | Path, key: str, interval: float = CHECKPOINT_EVERY
) -> Checkpoint:
    """The checkpoint ``TASKS/.resume-KEY.checkpoint.h5`` of task ``key`` (the key names
    its parameters and inputs: nothing else to compare on resuming)."""
    from protocols.common import Checkpoint

    return Checkpoint(Path(tasks_dir) / f".resume-{key}.h5", interval)


def _run(kind: str, params: dict, inputs: dict, out: Path, ck) -> dict:
    """Run the task, continuing from its checkpoint ``ck`` when one is there (one that
    cannot be continued, e.g. computed on another platform, is discarded with a warning)."""
    if ck is None:
        return RUNNERS[kind](params, inputs, out)
    from openmm_gran.files.state_file import remove_stale_temporaries
    from protocols.common import ProtocolError

    remove_stale_temporaries(ck.path)
    if ck.path.exists():
        try:
            return RUNNERS[kind](params, inputs, out, checkpoint=ck, resume=True)
        except ProtocolError as e:
            print(
                f"study: warning: {ck.path}: cannot be continued ({e}); computing the "
                f"{kind} task from the beginning",
                file=sys.stderr,
                flush=True,
            )
            ck.remove()
    return RUNNERS[kind](params, inputs, out, checkpoint=ck, resume=False)


def json_ready(v: Any) -> Any:
    """JSON-ready: numpy scalars/arrays to Python, non-finite floats to None."""
    if isinstance(v, dict):
        return {str(k): json_ready(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_ready(x) for x in v]
    if isinstance(v, np.ndarray):
        return json_ready(v.tolist())
    if isinstance(v, (np.bool_, bool)):
        return bool(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(float(v)) else None
    return v


def _tol(params):
    from protocols.common import Tolerances

    return Tolerances(**params["tolerances"])


def _assemble(params, inputs, out: Path, checkpoint=None, resume: bool = False) -> dict:
    from openmm_gran.analysis import measures
    from openmm_gran.files.state_file import save_state
    from protocols.assemble import assemble

    state, m = assemble(
        params["recipe"],
        params["grains"],
        params["pressure"],
        seed=params["seed"],
        platform=params["platform"],
        inertial_number=params["inertial_number"],
        tol=_tol(params),
        max_steps=params["max_steps"],
        checkpoint=checkpoint,
        resume=resume,
        **params.get("options", {}),
    )
    save_state(state, out / "state.h5")
    summ = measures.summary(state)
    m.update({k: summ[k] for k in FABRIC_KEYS if k in summ})
    return {"measures": m, "files": {"state": "state.h5"}}


def _triaxial(params, inputs, out: Path, checkpoint=None, resume: bool = False) -> dict:
    from openmm_gran.files.state_file import load_state, save_state
    from protocols import common
    from protocols.studies.files import stop_file
    from protocols.triaxial import TABLE_COLUMNS, columns_for, triaxial

    state = load_state(inputs["state"])
    stops = params.get("stops", [])
    cp = bool(params.get("constant_pressure", False))
    final, table, stop_states = triaxial(
        state,
        params["lateral_stress"],
        params["axial_strain"],
        inertial_number=params["inertial_number"],
        platform=params["platform"],
        row_strain=params["row_strain"],
        stops=stops,
        tol=_tol(params),
        max_steps=params["max_steps"],
        checkpoint=checkpoint,
        resume=resume,
        constant_pressure=cp,
    )
    save_state(final, out / "state.h5")
    common.write_csv(out / "table.csv", columns_for(cp), table, overwrite=False)
    files = {"state": "state.h5", "table": "table.csv"}
    if stops:  # the stops reached (one passed while creeping at another is not)
        (out / "stops").mkdir()
        files["stops"] = [stop_file(k) for k in range(len(stop_states))]
        for f, st in zip(files["stops"], stop_states):
            save_state(st, out / f)
    t = np.asarray(table, float).reshape(-1, len(columns_for(cp)))
    c = {name: t[:, k] for k, name in enumerate(TABLE_COLUMNS)}
    k = int(np.argmax(c["q_over_sigma3"]))
    m = {
        "peak_q_over_sigma3": c["q_over_sigma3"][k],
        "eps_axial_at_peak": c["eps_axial"][k],
        "eps_vol_at_peak": c["eps_vol"][k],
        "q_over_sigma3_final": c["q_over_sigma3"][-1],
        "eps_vol_final": c["eps_vol"][-1],
        "z_star_final": c["z_star"][-1],
        "phi_final": c["phi"][-1],
        "steps": int(c["step"][-1] - c["step"][0]),
        "rows": len(t),
    }
    return {"measures": m, "files": files}


def _levels(params, inputs, out: Path, oedometric: bool) -> dict:
    from openmm_gran.files.state_file import load_state
    from protocols import common
    from protocols.isotropic import TABLE_COLUMNS, isotropic_cycle
    from protocols.oedometric import oedometric_cycle

    state = load_state(inputs["state"])
    kw = dict(
        factor=params["factor"],
        unload=params["unload"],
        inertial_number=params["inertial_number"],
        out_dir=out / "levels",
        platform=params["platform"],
        tol=_tol(params),
        max_steps=params["max_steps"],
    )
    (out / "levels").mkdir()
    if oedometric:
        _, rows, _ = oedometric_cycle(
            state, params["max_stress"], start_stress=params["start"], **kw
        )
    else:
        _, rows, _ = isotropic_cycle(
            state, params["max_stress"], start_pressure=params["start"], **kw
        )
    common.write_csv(out / "table.csv", TABLE_COLUMNS, rows, overwrite=False)
    files = sorted(str(p.relative_to(out)) for p in (out / "levels").glob("level-*.h5"))
    return {
        "columns": TABLE_COLUMNS,
        "rows": [list(map(float, r)) for r in rows],
        "files": {"table": "table.csv", "levels": files},
        "measures": {
            "equilibrated_levels": int(sum(r[15] for r in rows)),
            "levels": len(rows),
            "steps": int(sum(r[16] for r in rows)),
        },
    }


def _moduli(params, inputs, out: Path) -> dict:
    from openmm_gran.files.state_file import load_state
    from probes.estimates import estimates
    from probes.moduli import compute_moduli
    from probes.network import contact_network

    net = contact_network(load_state(inputs["state"]), params["tangential"])
    if net.active.sum() == 0:
        raise ValueError(f"{inputs['state']}: no backbone contacts, no moduli")
    mo = compute_moduli(net, geometric=params["geometric"])
    est = estimates(net)
    keep = (
        "bulk_modulus",
        "shear_modulus",
        "pressure",
        "coordination",
        "backbone_coordination",
        "rattler_fraction",
        "solid_fraction",
        "C",
    )
    m = {k: mo[k] for k in keep}
    for k in (
        "B_voigt",
        "G_voigt",
        "B_voigt_spin",
        "G_voigt_spin",
        "B_reuss",
        "B_voigt_eq23",
        "G_voigt_eq23",
        "B_reuss_eq32",
    ):
        if k in est:
            m[k] = est[k]
    m["relative_residual"] = mo["solver"].get("relative_residual")
    return {"measures": m}


def _probes(params, inputs, out: Path) -> dict:
    from openmm_gran.files.state_file import load_state
    from probes.network import contact_network
    from probes.stress_probes import probe_campaign

    net = contact_network(load_state(inputs["state"]), params["tangential"])
    p = float(np.trace(net.stress()) / 3.0)
    c = probe_campaign(
        net,
        params["directions"],
        params["relative_amplitude"] * p,
        params["axis"],
        label=str(inputs["state"]),
    )
    rows = c["probes"]
    m = {
        "pressure": p,
        "amplitude": c["amplitude"],
        "alpha_deg": [r["alpha_deg"] for r in rows],
        "strain_plane": [r["strain_plane"] for r in rows],
        "plastic_plane": [r["plastic_plane"] for r in rows],
        "normalized_second_order_work": [r["normalized_second_order_work"] for r in rows],
        "plastic_directions": c["plastic_directions"],
        "plastic_modulus": c.get("plastic_modulus"),
        "flow_direction": c.get("flow_direction"),
        "min_normalized_second_order_work": min(r["normalized_second_order_work"] for r in rows),
    }
    return {"measures": m}


def _measured_stops(params, stop_rows, files, c, g, red, out) -> list:
    """The W2 probes of each creep-stop state: its least normalized W2 and the directions."""
    measured = []
    for k, (r, f) in enumerate(zip(stop_rows, files)):
        pr = _probes(
            dict(
                directions=params["directions"],
                axis=2,
                relative_amplitude=params["relative_amplitude"],
                tangential=params["tangential"],
            ),
            {"state": str(f)},
            out,
        )["measures"]
        w = np.asarray(pr["normalized_second_order_work"], float)
        i = int(np.argmin(w))
        e = pr["strain_plane"][i]
        measured.append(
            dict(
                stop=k,
                file=f.name,
                eps_axial=float(c["eps_axial"][r]),
                eps_vol=float(c["eps_vol"][r]),
                q_over_sigma3=float(c["q_over_sigma3"][r]),
                gamma_over_theta0=float(g[r]),
                theta_over_theta0=float(red["theta_over_theta0"][r]),
                z=float(c["z"][r]),
                min_normalized_w2=float(w[i]),
                stress_direction_deg=float(pr["alpha_deg"][i]),
                strain_direction_deg=float(np.degrees(np.arctan2(*e)) % 360.0),
                probes={
                    k2: pr[k2]
                    for k2 in (
                        "alpha_deg",
                        "strain_plane",
                        "normalized_second_order_work",
                        "plastic_directions",
                    )
                },
            )
        )
    return measured


def _fluctuation(params, inputs, out: Path) -> dict:
    """[LaRagione2024] comparison (protocols.study module doc, [fluctuation])."""
    from openmm_gran.files.state_file import load_state
    from probes import fluctuation as fl
    from protocols.triaxial import TABLE_COLUMNS

    state = load_state(inputs["state"])
    m = fluctuation_reference(state)
    t = np.loadtxt(inputs["table"], delimiter=",", skiprows=1, ndmin=2)
    c = {name: t[:, k] for k, name in enumerate(TABLE_COLUMNS)}
    red = fl.reduced_path(c["eps_axial"], 0.5 * (c["eps_x"] + c["eps_y"]), m["theta0"])
    g = red["gamma_over_theta0"]
    fit, rms = fl.fit_coordination(g, c["z"], params["fit_max"])
    k0_model = fit[2]  # the fit at gamma = 0: Theta = Theta0 there
    van = fl.first_vanishing(fit, k0_model, params["g_max"])
    path = fl.model_path(fit, k0_model, np.linspace(0.0, params["g_max"], 61))
    stop_rows = np.flatnonzero(c["stop"] == 1)
    files = (
        sorted(Path(inputs["stops"]).glob("stop-*.h5")) if Path(inputs["stops"]).is_dir() else []
    )
    if len(stop_rows) != len(files):
        raise RuntimeError(
            f"fluctuation: the triaxial table has {len(stop_rows)} creep-stop "
            f"rows and {inputs['stops']} {len(files)} stop states"
        )
    if len(files) < 2:
        raise RuntimeError(
            f"fluctuation: {len(files)} creep-stop states in {inputs['stops']}"
            " (2 or more needed: give more [triaxial] stops, or a lower "
            "triaxial inertial number so that the creep at a stop does not "
            "pass the next ones)"
        )
    measured = _measured_stops(params, stop_rows, files, c, g, red, out)
    cross = fl.first_crossing(
        [x["gamma_over_theta0"] for x in measured], [x["min_normalized_w2"] for x in measured]
    )
    at = measured[cross["index"]] if cross["found"] else None
    m.update(
        k_fit_a=fit[0],
        k_fit_b=fit[1],
        k_fit_c=fit[2],
        k_fit_rms=rms,
        k0_model=k0_model,
        w2_vanishing_measured=cross["g"],
        w2_bracket_measured=cross["bracket"],
        w2_direction_measured=at["strain_direction_deg"] if at else None,
        w2_vanishing_model=van["gamma_over_theta0"],
        w2_direction_model=van["direction_deg"],
        measured=measured,
        model=path,
        path=dict(
            gamma_over_theta0=g.tolist(),
            z=c["z"].tolist(),
            theta_over_theta0=red["theta_over_theta0"].tolist(),
        ),
    )
    return {"measures": m}


def fluctuation_reference(state: State) -> dict:
    """Θ0 of [LaRagione2024] Eq. 42 (probes.fluctuation.theta0_from_pressure) for an
    isotropic state: its measured pressure p (Pa), number density n = N/V, coordination
    k0 = z (contacts with h > 0 per grain, all grains), mean diameter D and the grains'
    shear modulus G = E/(2(1 + ν)); also Θ0 from the mean overlap, 3 <h/(R_i + R_j)>
    (Eq. 17 at γ = 0 with the contact deflection δ = h), for comparison."""
    from probes import fluctuation as fl
    from probes.network import contact_network

    mats = state.materials
    used = np.unique(state.material)
    if len(used) != 1:
        raise ValueError(
            f"fluctuation: the model is for one grain material, the state uses {len(used)}"
        )
    E = float(mats.young_modulus[used[0]])
    nu = float(mats.poisson_ratio[used[0]])
    net = contact_network(state)
    n_grains = len(state.radius)
    V = float(np.prod(net.lengths))
    p = float(np.trace(net.stress()) / 3.0)
    k0 = 2.0 * net.nc / n_grains
    D = 2.0 * float(np.mean(state.radius))
    th0 = fl.theta0_from_pressure(p, n_grains / V, E / (2 * (1 + nu)), nu, D, k0)
    th0_h = 3.0 * float(np.mean(net.overlap / (net.radius[net.i] + net.radius[net.j])))
    return dict(
        theta0=th0,
        theta0_overlap=th0_h,
        k0=k0,
        pressure=p,
        diameter=D,
        number_density=n_grains / V,
        young_modulus=E,
        poisson_ratio=nu,
    )


def _strain_probes(params, inputs, out: Path) -> dict:
    """[LaRagione2024] as the paper made it (protocols.studies.laragione)."""
    from protocols.studies.laragione import run_task

    return run_task(params, inputs, out, fluctuation_reference, _probes)


RUNNERS = {
    "assemble": _assemble,
    "triaxial": _triaxial,
    "isotropic": lambda p, i, o: _levels(p, i, o, False),
    "oedometric": lambda p, i, o: _levels(p, i, o, True),
    "moduli": _moduli,
    "probes": _probes,
    "fluctuation": _fluctuation,
    "strain_probes": _strain_probes,
}
