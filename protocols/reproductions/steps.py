"""Steps of the reproductions (:mod:`protocols.reproduce`): one protocol command each,
run in a subprocess, cached in the output directory, timed.

A step is a ``python -m MODULE ARGS`` command line whose outputs lie under the
reproduction's directory. It is run once: its record ``DIR/steps/NAME.json`` (the command,
the exit status, wall and CPU seconds of the child process) is written when it succeeded,
and a later invocation with the same command finds the record and the outputs and skips
it (a changed command runs again: the old outputs are replaced, they are the driver's own).
CPU seconds are those of the child (``resource.getrusage(RUSAGE_CHILDREN)``), so the
cost of a reproduction is the sum of its steps' CPU times however loaded the machine is.
"""

from __future__ import annotations

import csv
import json
import os
import resource
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the annotations only
    from collections.abc import Iterable


class StepError(Exception):
    """A step failed; the message names it and its log."""


class SpecError(Exception):
    """A spec file that cannot be used (the message names the key)."""


@dataclass
class Step:
    name: str  # unique within a reproduction; the record's file name
    module: str  # python -m MODULE
    args: list[str]  # arguments (paths relative to the reproduction directory)
    outputs: list[str] = field(default_factory=list)  # every relative path it writes

    def argv(self) -> list[str]:
        return [sys.executable, "-m", self.module, *self.args]

    def display(self) -> str:
        return " ".join(["python", "-m", self.module, *self.args])


def _child_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_step(step: Step, root: Path, threads: int = 1, quiet: bool = False) -> dict:
    """Run ``step`` in directory ``root`` (or take its cached record); returns the record."""
    steps_dir = root / "steps"
    steps_dir.mkdir(parents=True, exist_ok=True)
    rec_path = steps_dir / f"{step.name}.json"
    if rec_path.exists():
        try:
            rec = json.loads(rec_path.read_text())
        except (OSError, ValueError):
            rec = None
        if (
            rec
            and rec.get("command") == step.display()
            and all((root / o).exists() for o in step.outputs)
        ):
            rec["cached"] = True
            return rec
    for o in step.outputs:  # the driver's own outputs (files or
        p = root / o  # directories): a changed step reruns
        if p.is_dir():
            shutil.rmtree(p)
        for q in (p, p.with_suffix(".checkpoint.h5")):  # and an interrupted run's
            if q.exists() and q.is_file() and q.suffix == p.suffix:  # checkpoint
                q.unlink()
        p.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    for var in (
        "OPENMM_GRAN_THREADS",
        "NUMBA_NUM_THREADS",
        "OMP_NUM_THREADS",
        "OPENBLAS_NUM_THREADS",
        "MKL_NUM_THREADS",
    ):
        env[var] = str(threads)
    # the checkout's root (protocols/reproductions/steps.py -> ..): the steps import the
    # project (and the tests' helpers) from it even where it is not installed
    here = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = here + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    log = steps_dir / f"{step.name}.log"
    if not quiet:
        print(f"[{step.name}] {step.display()}", file=sys.stderr, flush=True)
    cpu0, t0 = _child_cpu(), time.perf_counter()
    with open(log, "w") as fh:
        args = step.argv() + (
            [] if "--quiet" in step.args or step.module.startswith("probes") else ["--quiet"]
        )
        rc = subprocess.call(args, cwd=root, env=env, stdout=fh, stderr=subprocess.STDOUT)
    wall, cpu = time.perf_counter() - t0, _child_cpu() - cpu0
    if rc != 0:
        tail = log.read_text().strip().splitlines()[-1:] or [""]
        raise StepError(
            f"step {step.name} failed (exit {rc}): {tail[0]} (log: {log.relative_to(root)})"
        )
    rec = dict(
        name=step.name,
        command=step.display(),
        rc=rc,
        wall_s=round(wall, 3),
        cpu_s=round(cpu, 3),
        cached=False,
    )
    rec_path.write_text(json.dumps(rec, indent=1))
    return rec


def write_rows(
    path: Path, columns: list[str], rows: Iterable[dict], extrasaction: str = "ignore"
) -> None:
    """The table of a reproduction's analysis: ``rows`` (dicts) under the header ``columns``,
    as CSV (keys outside ``columns`` left out, unless ``extrasaction`` is "raise")."""
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, columns, extrasaction=extrasaction)
        w.writeheader()
        w.writerows(rows)


def tolerance_args(r: dict) -> list[str]:
    """The equilibrium options (--stress-tol, --force-tol, --kinetic-tol) of a spec's
    ``tolerances`` table (none: the protocols' defaults)."""
    t = r.get("tolerances") or {}
    return [
        a
        for k in ("stress", "force", "kinetic")
        if k in t
        for a in (f"--{k}-tol", f"{float(t[k]):g}")
    ]


def sample_stats(values: Iterable[float | None], **extra: object) -> dict:
    """Mean, standard deviation (ddof 1; NaN for one sample), N and the finite values of
    ``values`` (None and NaN left out), with ``extra`` keys added."""
    import math

    import numpy as np

    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    return dict(
        mean=float(v.mean()) if len(v) else math.nan,
        std=float(v.std(ddof=1)) if len(v) > 1 else math.nan,
        n=int(len(v)),
        values=[float(x) for x in v],
        **extra,
    )


def assemble_step(
    name: str,
    r: dict,
    recipe: str,
    pressure: float,
    seed: int,
    state: str,
    extra: Iterable[str] = (),
) -> Step:
    """The step ``name`` assembling ``state`` (its table beside it, .csv) by ``recipe`` at
    ``pressure`` (Pa) with the seed, the spec's grains, assembly inertial number (default
    1e-3), platform and tolerances (``r``, the [reproduction] table), then ``extra`` options."""
    table = state[:-3] + ".csv"
    args = ["--recipe", recipe, "--grains", str(r["grains"]), "--pressure", f"{pressure:g}"]
    args += ["--seed", str(seed), "--inertial-number"]
    args += [
        f"{r.get('assembly_inertial_number', 1e-3):g}",
        "--platform",
        r.get("platform", "auto"),
    ]
    args += [*tolerance_args(r), *extra, "--out", state, "--table", table]
    return Step(name, "protocols.assemble", args, [state, table])
