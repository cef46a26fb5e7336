"""A/B of the Numba step between source trees: time per particle-step, and the state's bits.

Each measurement runs in a fresh process whose ``PYTHONPATH`` is one tree (a checkout, or a
``git archive REV | tar -x -C DIR`` of an earlier revision), on the benchmark states of
``python -m openmm_gran.bench`` (dense glass beads at 100 kPa, fixed cell; N above 32,000
is the 4000-grain state tiled). The trees alternate within every round and the order is
reversed from one round to the next, so that the two codes see the same minutes of a
machine whose speed drifts (docs/PERFORMANCE.md); the medians and minima over the rounds
are printed and written (JSON). The time is the CPU time of ``Simulation.run`` after a
100-step warm-up (compilation, first list), or the wall time with ``--wall`` (threads).

``--bits K`` instead runs K steps once per tree and prints a SHA-1 of the positions,
velocities, spins, forces, torques and contact history, and the dissipated energy: equal
hashes mean the same bits of the state.

    python bench/step_ab.py --trees A,B --sizes 4000,32000,108000 --rounds 5 --json F
    python bench/step_ab.py --trees A,B --sizes 4000 --bits 1500
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

#: steps timed per size (about 1.5-3 s of CPU each)
STEPS = {4000: 3000, 32000: 500, 108000: 200}

CHILD = r"""
import hashlib, json, os, sys, time
import numpy as np
from openmm_gran.bench import state_file, tile
from openmm_gran.engine.simulation import Simulation
from openmm_gran.files.state_file import load_state
n, steps, bits = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "bits"
st = load_state(state_file(4000)) if n > 32000 else load_state(state_file(n))
if n > 32000:
    k = round((n / 4000) ** (1 / 3))
    st = tile(st, (k, k, k))
sim = Simulation(st, platform="Numba", chunk=100)
sim.run(100)
if bits:
    sim.run(steps)
    d = sim.backend.pull()
    h = hashlib.sha1()
    for a in (d.x, d.v, d.w, d.force, d.torque, d.fc, d.rb):
        h.update(np.ascontiguousarray(a).tobytes())
    print(json.dumps({"n": st.n, "sha1": h.hexdigest(), "dissipated": sim.dissipated_energy}))
else:
    c, w = time.process_time(), time.perf_counter()
    sim.run(steps)
    c, w = time.process_time() - c, time.perf_counter() - w
    t = w if os.environ.get("STEP_AB_WALL") else c
    print(json.dumps({"n": st.n, "ns": t / (st.n * steps) * 1e9}))
"""


def _child(tree: str, n: int, steps: int, mode: str, threads: int, wall: bool) -> dict:
    env = dict(os.environ, PYTHONPATH=os.path.abspath(tree), OMP_NUM_THREADS="1")
    env.update(OPENMM_GRAN_THREADS=str(threads), NUMBA_NUM_THREADS=str(threads))
    if wall:
        env["STEP_AB_WALL"] = "1"
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(n), str(steps), mode],
        env=env,
        capture_output=True,
        text=True,
        cwd=os.path.abspath(tree),
    )
    if out.returncode:
        raise SystemExit(f"step_ab: {tree}, N = {n}: {out.stderr.strip().splitlines()[-1]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trees", required=True, help="comma-separated source trees (A,B,...)")
    p.add_argument("--labels", help="comma-separated names of the trees in the output")
    p.add_argument("--sizes", default="4000,32000", help="grains: 4000, 32000, 108000")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--wall", action="store_true", help="wall time instead of CPU time")
    p.add_argument("--bits", type=int, default=0, help="hash the state after this many steps")
    p.add_argument("--json", help="write the measurements here")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    trees = [t for t in args.trees.split(",") if t]
    labels = args.labels.split(",") if args.labels else trees
    if len(labels) != len(trees):
        raise SystemExit("step_ab: --labels must name every tree")
    sizes = [int(s) for s in args.sizes.split(",") if s]
    for n in sizes:
        if n not in STEPS:
            raise SystemExit(f"step_ab: N = {n} is not one of {sorted(STEPS)}")
    if args.bits:
        for n in sizes:
            for t, lab in zip(trees, labels):
                print(n, lab, _child(t, n, args.bits, "bits", args.threads, False), flush=True)
        return 0
    res: dict[str, list[float]] = {}
    for r in range(args.rounds):
        order = list(zip(trees, labels))
        for n in sizes:
            for t, lab in order if r % 2 == 0 else order[::-1]:
                ns = _child(t, n, STEPS[n], "time", args.threads, args.wall)["ns"]
                res.setdefault(f"{n} {lab}", []).append(ns)
                print(f"round {r + 1}  N = {n:6d}  {lab}: {ns:.1f} ns", flush=True)
    summary = {
        k: {"median": statistics.median(v), "min": min(v), "rounds": v} for k, v in res.items()
    }
    for k, s in summary.items():
        print(f"{k}: median {s['median']:.1f} ns, min {s['min']:.1f} ns per particle-step")
    if args.json:
        meta = {"threads": args.threads, "time": "wall" if args.wall else "cpu", "trees": labels}
        with open(args.json, "w") as f:
            json.dump({"meta": meta, "ns_per_particle_step": summary}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
