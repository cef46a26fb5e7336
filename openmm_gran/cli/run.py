"""``gran run``: load a state, attach reporters, run (docs/FORMATS.md section 2).

The command is the one run loop of :meth:`openmm_gran.engine.simulation.Simulation.run` with the
reporters of :mod:`openmm_gran.reporters`: the trajectory frames of OUT (every ``--every``
steps from the run's start), the rerun recording (``--rrd``), the CSV table of measures
(``--table``), the progress bar, and the checkpoint ``OUT.checkpoint/``
(``--checkpoint-every``, :mod:`openmm_gran.files.checkpoint`) from which ``--resume`` continues
after any kill, to the last bit on a deterministic backend.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from openmm_gran.state.state import StateError

if TYPE_CHECKING:  # the annotations only
    import argparse

    from openmm_gran.engine.simulation import Simulation
    from openmm_gran.files.checkpoint import RunCheckpoint
    from openmm_gran.files.trajectory import TrajectoryWriter
    from openmm_gran.state.state import State

EXIT_INVALID_RESULT = 1


class RunError(Exception):
    """Bad input of ``gran run`` (a one-line message)."""


class _Stopped(Exception):
    """Ctrl-C/SIGTERM of a checkpointed run: the checkpoint is written, OUT is not."""


@dataclass
class _Plan:
    """What one ``gran run`` does, decided before any step is run."""

    out: Path
    steps: int
    every: int
    interval: float | None
    checkpointing: bool = False
    resuming: bool = False
    saved: dict | None = None
    start_step: int = 0
    params: dict = field(default_factory=dict)


def _say(message: str) -> None:
    print(f"gran run: {message}", file=sys.stderr)


def check_arguments(args: argparse.Namespace) -> None:
    if args.steps < 0:
        raise RunError(f"--steps must be >= 0, got {args.steps}")
    if args.every is not None and args.every < 1:
        raise RunError(f"--every must be >= 1, got {args.every}")
    if args.dt is not None and not (math.isfinite(args.dt) and args.dt > 0):
        raise RunError(f"--dt must be a positive number of seconds, got {args.dt}")
    s = args.checkpoint_every
    if s is not None and not (math.isfinite(s) and s >= 0):
        raise RunError(f"--checkpoint-every must be >= 0 seconds, got {s}")


def _run_id(path) -> str | None:
    """The run id recorded in /trajectory of a gran run output (None if absent)."""
    try:
        import h5py

        with h5py.File(path, "r") as f:
            v = f["trajectory"].attrs.get("run_id") if "trajectory" in f else None
    except OSError:
        return None
    return v.decode() if isinstance(v, bytes) else (None if v is None else str(v))


def _settle_checkpoint(args, ck, out: Path) -> str:
    """Decide what to do with OUT.checkpoint/: "fresh", "resume" or "complete" (OUT is
    the finished output of the checkpointed run: nothing to do)."""
    from openmm_gran.files.checkpoint import CheckpointError

    if ck.exists() and not ck.state_path.exists():
        try:  # killed before its first checkpoint: nothing to resume
            ck.lock()
        except CheckpointError as e:
            raise RunError(str(e)) from None
        ck.remove()
        _say(
            f"removed {ck.dir}: an interrupted run's checkpoint directory without any "
            "checkpoint (killed before the first one)"
        )
    if not ck.exists():
        if args.resume:
            _say(f"no checkpoint {ck.dir} to resume from: starting from the beginning")
        return "fresh"
    if args.resume:
        try:
            saved_id = ck.read_params().get("run_id")
        except CheckpointError:
            saved_id = None
        if out.exists() and saved_id is not None and _run_id(out) == saved_id:
            ck.remove()
            _say(
                f"{out} is the complete output of the checkpointed run; removed the "
                f"leftover checkpoint {ck.dir}"
            )
            return "complete"
        return "resume"
    if args.overwrite:
        _say(
            f"discarding the checkpoint {ck.dir} of an interrupted run "
            f"({ck.describe()}) as --overwrite asks"
        )
        ck.remove()
        return "fresh"
    raise RunError(
        f"{ck.dir}: a checkpoint of an interrupted run exists "
        f"({ck.describe()}); pass --resume to continue it or "
        "--overwrite to discard it and start afresh"
    )


def _check_outputs(args, plan: _Plan) -> None:
    """Every output is checked before any work is done."""
    from openmm_gran.files.state_file import check_writable

    check_writable(plan.out, args.overwrite)
    for opt, path in (("--rrd", args.rrd), ("--table", args.table)):
        if path is None:
            continue
        if plan.checkpointing:
            raise RunError(
                f"{opt} cannot be combined with --checkpoint-every/--resume "
                f"(it cannot be resumed); record a separate run"
            )
        check_writable(path, args.overwrite)
        if Path(path).resolve() == plan.out.resolve():
            raise RunError(f"{opt} and --out name the same file")
    if (
        args.rrd is not None
        and args.table is not None
        and Path(args.rrd).resolve() == Path(args.table).resolve()
    ):
        raise RunError("--rrd and --table name the same file")


def plan_run(args: argparse.Namespace, ck: RunCheckpoint) -> _Plan | None:
    """Validate the arguments and outputs and settle the checkpoint (None: nothing to do)."""
    from openmm_gran.files.checkpoint import file_sha256
    from openmm_gran.files.state_file import remove_stale_temporaries

    check_arguments(args)
    out = Path(args.out)
    plan = _Plan(
        out=out,
        steps=args.steps,
        every=args.every or max(1, args.steps // 100),
        interval=args.checkpoint_every,
    )
    # leftovers of killed runs: temporary files of OUT nobody holds any more
    if (out.parent if str(out.parent) else Path(".")).is_dir():
        remove_stale_temporaries(out, _say)
    action = _settle_checkpoint(args, ck, out)
    if action == "complete":
        return None
    plan.resuming = action == "resume"
    plan.checkpointing = plan.interval is not None or plan.resuming
    _check_outputs(args, plan)
    if not Path(args.input).exists():
        raise FileNotFoundError(f"{args.input}: no such file")
    plan.params = {
        "input": os.path.abspath(args.input),
        "steps": np.int64(plan.steps),
        "every": np.int64(plan.every),
        "dt_requested": args.dt,
        "contacts": not args.no_contacts,
    }
    if plan.checkpointing:
        plan.params["input_sha256"] = file_sha256(args.input)
    return plan


def _resume_simulation(args, ck, plan: _Plan):
    from openmm_gran.engine.simulation import Simulation
    from openmm_gran.files.checkpoint import CheckpointError

    try:
        cstate, saved = ck.resume(_say)
    except CheckpointError as e:
        raise RunError(f"cannot resume: {e}") from None
    sim = Simulation(cstate, platform=args.platform, dt=float(saved["dt"]))
    plan.params["platform"] = str(sim.platform)
    problems = ck.mismatches(
        saved, {k: (v.item() if isinstance(v, np.generic) else v) for k, v in plan.params.items()}
    )
    if problems:
        ck.unlock()
        raise RunError(
            f"{ck.dir}: cannot resume with other parameters: "
            + "; ".join(problems)
            + ". Rerun the original command with "
            "--resume, or pass --overwrite to discard the checkpoint"
        )
    try:
        ck.restore_engine(sim)
    except Exception as e:  # noqa: BLE001 - the state alone restarts physically exactly
        _say(
            f"{ck.state_path}: engine snapshot not restored ({e}); continuing from the "
            "state (equal to round-off)"
        )
    if plan.interval is None:
        plan.interval = float(saved.get("interval", 60.0))
    plan.start_step = int(saved["start_step"])
    plan.saved = saved
    _say(
        f"resuming from {ck.dir} at step {int(saved['done'])} of {plan.steps} "
        f"({int(saved['frames'])} frames)"
    )
    return sim


def make_simulation(
    args: argparse.Namespace, ck: RunCheckpoint, plan: _Plan
) -> tuple[Simulation, State]:
    """The Simulation of the run: from the checkpoint when resuming, else from IN."""
    from openmm_gran.engine.simulation import Simulation
    from openmm_gran.files.checkpoint import CheckpointError
    from openmm_gran.files.state_file import load_state

    state = load_state(args.input)
    plan.params["n"] = np.int64(state.n)
    plan.start_step = state.step
    if plan.resuming:
        return _resume_simulation(args, ck, plan), state
    sim = Simulation(state, platform=args.platform, dt=args.dt)
    plan.params["platform"] = str(sim.platform)
    if plan.checkpointing:
        try:
            ck.start(
                dict(
                    plan.params,
                    dt=float(sim.dt),
                    start_step=np.int64(plan.start_step),
                    interval=float(plan.interval),
                )
            )
        except CheckpointError as e:
            raise RunError(str(e)) from None
    return sim, state


def _open_trajectory(f, args, sim, ck, plan: _Plan, n: int):
    from openmm_gran.files.trajectory import TrajectoryWriter

    writer = TrajectoryWriter(f, n, plan.every, sim.dt, contacts=not args.no_contacts)
    g = writer.group
    g.attrs["platform"] = str(sim.platform)
    g.attrs["steps"] = np.int64(plan.steps)
    g.attrs["source"] = os.path.abspath(args.input)
    g.attrs["start_step"] = np.int64(plan.start_step)
    if plan.checkpointing:
        g.attrs["run_id"] = str(ck.params["run_id"])
    if plan.resuming:
        ck.restore_frames(writer)
        g.attrs["resumed_at_step"] = np.int64(plan.saved["done"])
    return writer


def attach_reporters(
    args: argparse.Namespace,
    sim: Simulation,
    writer: TrajectoryWriter,
    ck: RunCheckpoint,
    plan: _Plan,
    state: State,
) -> list:
    """The reporters of the run, in the order they report: trajectory, rerun, table,
    progress, checkpoint (after the frame it commits)."""
    from openmm_gran import reporters as rp

    a = plan.start_step
    reps = [rp.TrajectoryReporter(writer, plan.every, anchor=a)]
    if not plan.resuming:
        reps[0].report(sim)  # frame 0: the initial state
    if args.rrd is not None:
        reps.append(
            rp.RerunReporter(
                args.rrd, plan.every, sim=sim, anchor=a, cell=state.cell, overwrite=args.overwrite
            )
        )
    if args.table is not None:
        reps.append(
            rp.TableReporter(
                args.table, plan.every, anchor=a, overwrite=args.overwrite, dimension=sim.dimension
            )
        )
        reps[-1].report(sim)
    show = args.progress or (args.progress is None and sys.stderr.isatty() and plan.steps >= 1000)
    if show:
        initial = int(plan.saved["done"]) if plan.saved else 0
        reps.append(
            rp.ProgressReporter(
                plan.steps, desc="gran run", initial=initial, file=sys.stderr
            ).start(sim)
        )
    if plan.checkpointing:
        reps.append(rp.CheckpointReporter(ck, writer.group, plan.interval, a, plan.steps))
    sim.reporters.extend(reps)
    return reps


def _finish(f, sim, writer, plan: _Plan, interrupted: bool):
    """Write the run's end into OUT (open): steps done, the final state. Returns a
    problem message or None."""
    from openmm_gran.files.state_file import write_state

    g = writer.group
    g.attrs["steps_done"] = np.int64(sim.step_count - plan.start_step)
    g.attrs["interrupted"] = interrupted
    final = sim.state()
    problem = None
    try:
        final.validate()
    except StateError as e:
        problem = f"the final state is invalid ({e}); the run is unstable (try a smaller --dt)"
    write_state(f, final)
    return problem


def _execute(args, sim, ck, plan: _Plan, state):
    """Run with the reporters attached into OUT (written atomically). Returns
    (interrupted, problem, frames)."""
    from openmm_gran.files.state_file import atomic_h5

    reps = []
    try:
        with atomic_h5(plan.out, overwrite=args.overwrite) as f:
            writer = _open_trajectory(f, args, sim, ck, plan, state.n)
            reps = attach_reporters(args, sim, writer, ck, plan, state)
            interrupted = False
            try:
                sim.run(plan.steps - (sim.step_count - plan.start_step))
            except KeyboardInterrupt:
                if plan.checkpointing:
                    # keep the work done in the checkpoint; OUT appears only when complete
                    reps[-1].save(sim)
                    raise _Stopped from None
                # keep the work done: the file gets the frames so far and the state reached
                interrupted = True
            problem = _finish(f, sim, writer, plan, interrupted)
            return interrupted, problem, writer.frames
    finally:
        for r in reps:
            r.close()
            if r in sim.reporters:
                sim.reporters.remove(r)


def cmd_run(args: argparse.Namespace) -> int:
    """gran run: plan (every check before any step), make the Simulation, run with
    reporters, report."""
    from openmm_gran.files.checkpoint import RunCheckpoint

    ck = RunCheckpoint(Path(args.out))
    plan = plan_run(args, ck)
    if plan is None:
        return 0
    sim, state = make_simulation(args, ck, plan)
    done = lambda: sim.step_count - plan.start_step  # noqa: E731
    try:
        interrupted, problem, frames = _execute(args, sim, ck, plan, state)
    except _Stopped:
        ck.unlock()
        _say(
            f"interrupted after {done()} of {plan.steps} steps; checkpoint {ck.dir} "
            f"written ({ck.frames} frames); continue with the same command and --resume"
        )
        return 130
    if plan.checkpointing:
        ck.remove()
    if problem:
        _say(f"error: {problem}; written anyway to {plan.out}")
        return EXIT_INVALID_RESULT
    if interrupted:
        _say(
            f"interrupted after {done()} of {plan.steps} steps; wrote {plan.out} with "
            f"the state reached ({frames} frames): continue with "
            f"`gran run {plan.out} --out NEW.h5 --steps N`"
        )
        return 130
    print(
        f"wrote {plan.out}: {plan.steps} steps of {sim.dt:.4g} s on {sim.platform}, "
        f"{frames} frames",
        file=sys.stderr,
    )
    return 0
