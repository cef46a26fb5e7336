"""Throughput benchmark: fixed-cell dynamics of the benchmark states.

    python -m openmm_gran.bench [--states DIR] [--platforms Numba,CUDA] [--sizes 500,4000,32000]
                               [--tile 1000000] [--seconds 10] [--json bench.json]

For each state and platform: particle-steps per second (N x steps / wall time, after a warm-up
that includes compilation and the first neighbour list), the precision used, the candidate
pairs, the peak memory of the process. States: the dense glass packings of data/
(100 kPa, dt = 0.05 sqrt(m/K_N) at the mean contact force); `--tile N` also builds a state of
about N grains by tiling the largest one periodically.
"""
from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

from .engine import Simulation
from .io import load_state
from .state import State


def tile(state: State, reps) -> State:
    """Periodic tiling of a state reps = (a, b, c) times."""
    L = state.lengths
    shifts = np.array([(i, j, k) for i in range(reps[0]) for j in range(reps[1])
                       for k in range(reps[2])], float) * L
    x = (state.position[None, :, :] + shifts[:, None, :]).reshape(-1, 3)
    rep = len(shifts)
    return State(radius=np.tile(state.radius, rep), position=x,
                 cell=np.diag(L * np.array(reps)), materials=state.materials,
                 velocity=np.tile(state.velocity, (rep, 1)),
                 angular_velocity=np.tile(state.angular_velocity, (rep, 1)),
                 material=np.tile(state.material, rep), fixed=np.tile(state.fixed, rep),
                 contact_model=state.contact_model)


def measure(state: State, platform: str, seconds: float) -> dict:
    t0 = time.perf_counter()
    sim = Simulation(state, platform=platform, chunk=100)
    sim.run(100)  # warm-up: compilation, first list
    setup = time.perf_counter() - t0
    steps = 100
    t = time.perf_counter()
    sim.run(steps)
    el = time.perf_counter() - t
    while el < seconds:
        k = max(100, int(steps * (seconds - el) / max(el, 1e-9)))
        k = min(k, 100 * steps)
        sim.run(k)
        steps += k
        el = time.perf_counter() - t
    d = sim.backend.pull()
    return {"platform": sim.platform, "precision": sim.backend.precision, "grains": state.n,
            "candidate_pairs": int(len(d.pi)), "contacts": int(len(sim.contacts())),
            "dt": sim.dt, "steps": steps, "seconds": el, "setup_seconds": setup,
            "particle_steps_per_second": state.n * steps / el,
            "steps_per_second": steps / el,
            "pressure": sim.pressure(),
            "max_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m openmm_gran.bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--states", default=str(Path(__file__).resolve().parents[1]
                                            / "data"), metavar="DIR",
                   help="directory of the states dense_N.h5 (default: the repository's "
                        "data/)")
    p.add_argument("--platforms", default="Numba",
                   help="comma-separated platforms to time (Numba, CUDA, OpenCL, CPU, "
                        "Reference)")
    p.add_argument("--sizes", default="500,4000,32000",
                   help="comma-separated numbers of grains N of the states timed")
    p.add_argument("--tile", type=int, default=0, metavar="N",
                   help="also a tiled state of about N grains")
    p.add_argument("--seconds", type=float, default=10.0, help="timed seconds per case")
    p.add_argument("--json", default="bench.json", metavar="FILE",
                   help="JSON file of the results (particle-steps/s, s, bytes)")
    from .clihelp import use
    use(p)
    args = p.parse_args(argv)
    states = {}
    for size in [s for s in args.sizes.split(",") if s]:
        f = Path(args.states) / f"dense_{size}.h5"
        if not f.exists():
            print(f"bench: {f} not found, skipped", file=sys.stderr)
            continue
        states[int(size)] = load_state(f)
    if args.tile:
        base = states[min(states)]
        k = max(1, round((args.tile / base.n) ** (1 / 3)))
        states[base.n * k ** 3] = tile(base, (k, k, k))
    results = []
    for plat in args.platforms.split(","):
        for n, st in sorted(states.items()):
            try:
                r = measure(st, plat, args.seconds)
            except Exception as e:  # report and go on: one platform may be missing
                print(f"bench: {plat} N={n}: {e}", file=sys.stderr)
                continue
            results.append(r)
            print(f"{r['platform']:>9} {r['precision']:>6}  N = {n:>8}  "
                  f"{r['particle_steps_per_second']:.3g} particle-steps/s  "
                  f"({r['steps_per_second']:.0f} steps/s, {r['candidate_pairs']} pairs, "
                  f"RSS {r['max_rss_gb']:.2f} GB)", flush=True)
    Path(args.json).write_text(json.dumps({"results": results}, indent=2))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
