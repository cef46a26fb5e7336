"""Profile of the OpenMM backend on one platform: where a step's time goes.

    python bench/openmm_profile.py [--sizes 500,4000] [--platform CPU] [--steps 20] [--repeat 3]

For each benchmark state (data/dense_N.h5, fixed cell): Context creation (System, Lepton
compile of the passes, bonds), the cost of a step (min over repeats of `steps` steps), of
each force group alone (getState(getForces=True, groups={g})), and of the integrator (step
minus the force groups), the particle and bond counts. Times are CPU
times of the process (least of the repeats); Threads=1 on the CPU platform (its
bonded custom forces and CustomIntegrator run on the Reference kernels, one thread). The load
average is printed: on a shared machine compare only figures taken in one run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from openmm_gran.engine.simulation import Simulation  # noqa: E402
from openmm_gran.files.state_file import load_state  # noqa: E402


def best(fn, repeat):
    """Least CPU time of the process over ``repeat`` calls (s): on a shared machine the CPU
    time of a one-thread run is far less disturbed by the other jobs than the wall time."""
    t = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        t.append(time.process_time() - t0)
    return min(t)


def profile(n: int, platform: str, steps: int, repeat: int) -> dict:
    st = load_state(ROOT / "data" / f"dense_{n}.h5")
    props = {"Threads": "1"} if platform == "CPU" else None
    t0 = time.perf_counter()
    sim = Simulation(st, platform=platform, chunk=steps, properties=props)
    setup = time.perf_counter() - t0
    be = sim.backend
    ctx, it = be.context, be.integrator
    t0 = time.perf_counter()
    be._build(be._dyn)
    build = time.perf_counter() - t0
    t0 = time.process_time()
    be._build(be._dyn)
    build_cpu = time.process_time() - t0
    be.push(be._dyn)
    sim.run(2)
    ctx, it = be.context, be.integrator
    system = ctx.getSystem()
    groups = sorted({system.getForce(k).getForceGroup() for k in range(system.getNumForces())})
    per_group = {}
    # getState(forces) copies every particle's force: its cost, measured with an empty group
    empty = best(lambda: ctx.getState(getForces=True, groups={30}), repeat)
    for g in groups:
        per_group[g] = best(lambda g=g: ctx.getState(getForces=True, groups={g}), repeat) - empty
    step = best(lambda: it.step(steps), repeat) / steps
    out = {
        "grains": n,
        "pairs": be.npair,
        "particles": system.getNumParticles(),
        "forces": system.getNumForces(),
        "setup_s": setup,
        "context_s": build,
        "context_cpu_s": build_cpu,
        "step_s": step,
        "steps_per_s": 1.0 / step,
        "group_s": per_group,
        "integrator_s": step - sum(per_group.values()),
        "loadavg": os.getloadavg(),
    }
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", default="500,4000")
    p.add_argument("--platform", default="CPU")
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--repeat", type=int, default=3)
    a = p.parse_args(argv)
    for n in (int(s) for s in a.sizes.split(",")):
        r = profile(n, a.platform, a.steps, a.repeat)
        print(json.dumps(r, default=float), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
