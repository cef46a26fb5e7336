"""Throughput benchmark: fixed-cell dynamics of the benchmark states.

    python -m openmm_gran.bench [--states DIR] [--platforms Numba,CUDA] [--sizes 500,4000,32000]
                               [--tile 1000000] [--seconds 10] [--json bench.json]
                               [--threads 1,2] [--lammps auto|none|PATH] [--ranks 1,2]
                               [--rounds 3]

For each state and platform: particle-steps per second (N x steps / wall time, after a warm-up
that includes compilation and the first neighbour list), the precision used, the candidate
pairs, the peak memory of the process. States: the dense glass packings of data/
(100 kPa, dt = 0.05 sqrt(m/K_N) at the mean contact force); `--tile N` also builds a state of
about N grains by tiling the largest one periodically.

LAMMPS side by side (`--lammps`, default `auto`: the `lmp` of the `lammps` Python package,
`pip install 'lammps[mpi]'`, or `lmp` on PATH): for each size with a LAMMPS data file in
bench/lammps/ (dense_N.data or dense_N.data.gz) the same dynamics is run with bench/lammps/
in.b1.lmp (pair granular hertz/material + mindlin/force, the same dt, skin and damping) on 1
MPI rank and, with `mpirun` next to `lmp`, on each count of `--ranks`; its cost per step is
LAMMPS' "Loop time" of the timed run (setup excluded). The Numba backend is timed with each
thread count of `--threads` (OPENMM_GRAN_THREADS), and the ratio openmm-gran / LAMMPS is
printed for equal counts of threads and ranks, measured in the same run. The load of the
machine (os.getloadavg) is printed and written with the results: on a shared machine compare
only ratios taken in one run. With `--rounds R` every Numba and LAMMPS case is measured R
times, the two codes alternating, and the median of the R ratios is printed (and written as
"median_ratios"): the speed of a shared virtual machine drifts by tens of per cent within
minutes, for both codes.
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from openmm_gran.engine.simulation import Simulation
from openmm_gran.files.state_file import load_state
from openmm_gran.state.state import State


def tile(state: State, reps: tuple[int, int, int]) -> State:
    """Periodic tiling of a state reps = (a, b, c) times: a·b·c·N grains in a cell of
    lengths (a L1, b L2, c L3) m, velocities and spins copied."""
    L = state.lengths
    shifts = (
        np.array(
            [(i, j, k) for i in range(reps[0]) for j in range(reps[1]) for k in range(reps[2])],
            float,
        )
        * L
    )
    x = (state.position[None, :, :] + shifts[:, None, :]).reshape(-1, 3)
    rep = len(shifts)
    return State(
        radius=np.tile(state.radius, rep),
        position=x,
        cell=np.diag(L * np.array(reps)),
        materials=state.materials,
        velocity=np.tile(state.velocity, (rep, 1)),
        angular_velocity=np.tile(state.angular_velocity, (rep, 1)),
        material=np.tile(state.material, rep),
        fixed=np.tile(state.fixed, rep),
        contact_model=state.contact_model,
    )


#: LAMMPS files of the benchmark (bench/lammps/README.md)
LAMMPS_DIR = Path(__file__).resolve().parents[1] / "bench" / "lammps"
#: LAMMPS coeff_restitution equivalent to the normal damping ratio 0.5 of the states
LAMMPS_ECOEF = {0.5: 0.12788099647664924}


def find_lammps(spec: str = "auto") -> Path | None:
    """The LAMMPS executable: PATH, or for "auto" the `lmp` of the lammps Python package
    (or on PATH); None for "none" or when there is none."""
    if spec == "none":
        return None
    if spec != "auto":
        p = Path(spec)
        if not p.exists():
            raise FileNotFoundError(f"LAMMPS executable {spec} not found")
        return p
    cand = Path(sys.executable).parent / "lmp"
    for c in (cand, shutil.which("lmp"), shutil.which("lmp_serial"), shutil.which("lmp_mpi")):
        if c and Path(c).exists():
            return Path(c)
    return None


def lammps_data(n: int, workdir: Path) -> Path | None:
    """bench/lammps/dense_N.data (decompressed into workdir from .data.gz), or None."""
    plain = LAMMPS_DIR / f"dense_{n}.data"
    if plain.exists():
        return plain
    gz = LAMMPS_DIR / f"dense_{n}.data.gz"
    if not gz.exists():
        return None
    out = workdir / f"dense_{n}.data"
    with gzip.open(gz, "rb") as f, open(out, "wb") as g:
        shutil.copyfileobj(f, g)
    return out


def measure_lammps(
    lmp: Path,
    data: Path,
    n: int,
    dt: float,
    ecoef: float,
    ranks: int,
    seconds: float,
    steps_guess: int,
) -> dict:
    """Particle-steps/s of LAMMPS on ``ranks`` MPI ranks (one OpenMP thread each), from the
    "Loop time" of a timed run of about ``seconds`` s (wall time) after a warm-up run;
    ``dt``: the time step (s), ``n``: the grains of ``data``."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    libdir = Path(sys.executable).resolve().parents[1] / "lib"
    if (lmp.parent.parent / "lib").exists():
        libdir = lmp.parent.parent / "lib"
    env["LD_LIBRARY_PATH"] = f"{libdir}:{env.get('LD_LIBRARY_PATH', '')}"
    cmd = [str(lmp)]
    if ranks > 1:
        mpirun = lmp.parent / "mpirun"
        if not mpirun.exists():
            mpirun = shutil.which("mpirun")
        if not mpirun:
            raise RuntimeError("no mpirun next to lmp nor on PATH")
        cmd = [str(mpirun), "-np", str(ranks)] + cmd
    steps = max(100, int(steps_guess))
    cmd += [
        "-log",
        "none",
        "-in",
        str(LAMMPS_DIR / "in.b1.lmp"),
        "-var",
        "data",
        str(data),
        "-var",
        "dt",
        repr(dt),
        "-var",
        "ecoef",
        repr(ecoef),
        "-var",
        "nsteps",
        str(steps),
        "-var",
        "warm",
        "10",
    ]
    out = subprocess.run(
        cmd,
        capture_output=True,
        text=True,
        env=env,
        cwd=data.parent,
        timeout=max(600, 20 * seconds),
    )
    loops = re.findall(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps", out.stdout)
    if out.returncode != 0 or len(loops) < 2:
        raise RuntimeError(
            f"LAMMPS failed (exit {out.returncode}): {(out.stdout + out.stderr)[-500:]}"
        )
    t, procs, k = float(loops[-1][0]), int(loops[-1][1]), int(loops[-1][2])
    return {
        "code": "LAMMPS",
        "ranks": procs,
        "grains": n,
        "steps": k,
        "seconds": t,
        "particle_steps_per_second": n * k / t,
        "steps_per_second": k / t,
    }


def gpu_memory_gb() -> float | None:
    """GPU memory used by this process (GB, nvidia-smi), None without an NVIDIA GPU."""
    exe = shutil.which("nvidia-smi")
    if not exe:
        return None
    try:
        out = subprocess.run(
            [exe, "--query-compute-apps=pid,used_memory", "--format=csv,noheader,nounits"],
            capture_output=True,
            text=True,
            timeout=30,
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    used = [
        float(m)
        for pid, m in (ln.split(",")[:2] for ln in out.splitlines() if "," in ln)
        if int(pid) == os.getpid()
    ]
    return sum(used) / 1024 if used else None


def measure(state: State, platform: str, seconds: float) -> dict:
    """Particle-steps per second of fixed-cell dynamics of ``state`` on ``platform``, timed
    for about ``seconds`` s after a 100-step warm-up (compilation, first list); also one
    timed list rebuild (s), the precision, pairs, contacts, dt (s), pressure (Pa; N/m in
    2D), threads, peak RSS and GPU memory (GB)."""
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
    # one neighbour-list rebuild, timed: new candidate list (cell list), history carried
    # over, and the backend's new System/Context (OpenMM; forced even if the list is equal)
    if hasattr(sim.backend, "_built_for"):
        sim.backend._built_for = None
    t = time.perf_counter()
    sim._rebuild()
    rebuild = time.perf_counter() - t
    sim.run(1)
    return {
        "platform": sim.platform,
        "rebuild_seconds": rebuild,
        "gpu_memory_gb": gpu_memory_gb(),
        "precision": sim.backend.precision,
        "grains": state.n,
        "candidate_pairs": int(len(d.pi)),
        "contacts": int(len(sim.contacts())),
        "dt": sim.dt,
        "steps": steps,
        "seconds": el,
        "setup_seconds": setup,
        "particle_steps_per_second": state.n * steps / el,
        "steps_per_second": steps / el,
        "pressure": sim.pressure(),
        "threads": getattr(sim.backend, "threads", None),
        "max_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
    }


def _measure_platforms(
    states: dict, platforms: list[str], threads: list[int], seconds: float
) -> list[dict]:
    """measure() for every platform, state and (Numba) thread count, printed."""
    results = []
    for plat in platforms:
        for n, st in sorted(states.items()):
            for th in threads if plat == "Numba" else [None]:
                if th is not None:
                    os.environ["OPENMM_GRAN_THREADS"] = str(th)
                try:
                    r = measure(st, plat, seconds)
                except Exception as e:  # report and go on: one platform may be missing
                    print(f"bench: {plat} N={n}: {e}", file=sys.stderr)
                    continue
                results.append(r)
                print(
                    f"{r['platform']:>9} {r['precision']:>6}  N = {n:>8}  "
                    f"{r['particle_steps_per_second']:.3g} particle-steps/s  "
                    f"({r['steps_per_second']:.0f} steps/s, {r['candidate_pairs']} pairs, "
                    f"threads {r['threads'] or '-'}, RSS {r['max_rss_gb']:.2f} GB, GPU "
                    f"{r['gpu_memory_gb'] if r['gpu_memory_gb'] is not None else '-'} GB, "
                    f"rebuild {r['rebuild_seconds']:.2f} s)",
                    flush=True,
                )
    return results


def _measure_lammps(states, lmp, ranks, seconds, results) -> list[dict]:
    """measure_lammps() for every state with a LAMMPS data file and every rank count."""
    lammps = []
    with tempfile.TemporaryDirectory() as tmp:
        for n, st in sorted(states.items()):
            data = lammps_data(n, Path(tmp))
            zeta = float(st.contact_model.damping_ratio)
            if data is None or zeta not in LAMMPS_ECOEF:
                print(
                    f"bench: no LAMMPS data file for N = {n} (or damping ratio "
                    f"{zeta} has no LAMMPS equivalent here): skipped",
                    file=sys.stderr,
                )
                continue
            mine = [r for r in results if r["grains"] == n]
            dt = mine[0]["dt"] if mine else Simulation(st, platform="Numba").dt
            for k in ranks:
                guess = (mine[0]["steps_per_second"] if mine else 1e7 / n) * seconds
                try:
                    r = measure_lammps(lmp, data, n, dt, LAMMPS_ECOEF[zeta], k, seconds, guess)
                except Exception as e:
                    print(f"bench: LAMMPS N={n} ranks={k}: {e}", file=sys.stderr)
                    continue
                lammps.append(r)
                print(
                    f"   LAMMPS double  N = {n:>8}  "
                    f"{r['particle_steps_per_second']:.3g} particle-steps/s  "
                    f"({r['steps_per_second']:.0f} steps/s, {k} MPI rank(s))",
                    flush=True,
                )
    return lammps


def _ratios(results, lammps) -> list[dict]:
    """openmm-gran (Numba) / LAMMPS for equal counts of threads and ranks."""
    out = []
    for lr in lammps:
        for r in results:
            if (
                r["grains"] == lr["grains"]
                and r["platform"] == "Numba"
                and r["threads"] == lr["ranks"]
            ):
                out.append(
                    {
                        "grains": lr["grains"],
                        "threads": r["threads"],
                        "ranks": lr["ranks"],
                        "ratio": r["particle_steps_per_second"] / lr["particle_steps_per_second"],
                    }
                )
    return out


#: the repository's data/ (a source checkout); an installed wheel has none
REPO_DATA = Path(__file__).resolve().parents[1] / "data"
#: the benchmark states shipped inside the package (dense_500, dense_4000; identical to data/)
PACKAGE_DATA = Path(__file__).resolve().parent / "benchdata"


def state_file(size: int, states: str | None = None) -> Path | None:
    """The file dense_<size>.h5: in ``states`` when given, otherwise in the repository's
    data/ (a source checkout) and then in the package's benchdata/ (an installed wheel);
    None when there is none."""
    dirs = [Path(states)] if states else [REPO_DATA, PACKAGE_DATA]
    for d in dirs:
        f = d / f"dense_{size}.h5"
        if f.is_file():
            return f
    return None


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m openmm_gran.bench`` (module doc)."""
    p = argparse.ArgumentParser(
        prog="python -m openmm_gran.bench",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--states",
        default=None,
        metavar="DIR",
        help="directory of the states dense_N.h5 (default: the repository's "
        "data/, else the states shipped in the package: N = 500, 4000; "
        "--tile 32000 builds the largest from them)",
    )
    p.add_argument(
        "--platforms",
        default="Numba",
        help="comma-separated platforms to time (Numba, CUDA, OpenCL, CPU, Reference)",
    )
    p.add_argument(
        "--sizes",
        default="500,4000,32000",
        help="comma-separated numbers of grains N of the states timed",
    )
    p.add_argument(
        "--tile", type=int, default=0, metavar="N", help="also a tiled state of about N grains"
    )
    p.add_argument("--seconds", type=float, default=10.0, help="timed seconds per case")
    p.add_argument(
        "--json",
        default="bench.json",
        metavar="FILE",
        help="JSON file of the results (particle-steps/s, s, bytes)",
    )
    p.add_argument(
        "--threads",
        default="1",
        help="comma-separated Numba thread counts (OPENMM_GRAN_THREADS) timed",
    )
    p.add_argument(
        "--lammps",
        default="auto",
        metavar="auto|none|PATH",
        help="LAMMPS executable for the side-by-side ratio (auto: the lammps "
        "Python package's lmp, or lmp on PATH)",
    )
    p.add_argument(
        "--ranks", default="1", help="comma-separated LAMMPS MPI rank counts (mpirun next to lmp)"
    )
    p.add_argument(
        "--rounds",
        type=int,
        default=1,
        help="measure the Numba and LAMMPS cases this many times, alternating, "
        "and print the median of the ratios of each round (on a shared "
        "machine the speed of both codes drifts with the load)",
    )
    from openmm_gran.cli.arguments import use

    use(p)
    return p


def _load_states(sizes: str, states_dir: str | None, tile_n: int) -> dict:
    """{N: State} of the sizes found (a missing one is named and skipped), plus the tiled
    state of about ``tile_n`` grains."""
    states = {}
    for size in [s for s in sizes.split(",") if s]:
        f = state_file(int(size), states_dir)
        if f is None:
            where = states_dir or f"{REPO_DATA} or {PACKAGE_DATA}"
            print(f"bench: dense_{size}.h5 not found in {where}, skipped", file=sys.stderr)
            continue
        states[int(size)] = load_state(f)
    if tile_n and states:
        base = states[min(states)]
        k = max(1, round((tile_n / base.n) ** (1 / 3)))
        states[base.n * k**3] = tile(base, (k, k, k))
    return states


def _run_rounds(args, states, threads, lmp, ranks):
    """Every round: the platforms (OpenMM in the first round only: the rounds are there
    for the Numba / LAMMPS ratios), LAMMPS, the ratios of the round, printed."""
    results, lammps, ratios = [], [], []
    for rnd in range(args.rounds):
        if args.rounds > 1:
            print(f"round {rnd + 1} of {args.rounds}", flush=True)
        plats = [q for q in args.platforms.split(",") if q and (rnd == 0 or q == "Numba")]
        res = _measure_platforms(states, plats, threads, args.seconds)
        lam = _measure_lammps(states, lmp, ranks, args.seconds, res) if lmp else []
        for r in res + lam:
            r["round"] = rnd + 1
        results += res
        lammps += lam
        for q in _ratios(res, lam):
            q["round"] = rnd + 1
            ratios.append(q)
            print(
                f"ratio openmm-gran (Numba, {q['threads']} thread(s)) / LAMMPS "
                f"({q['ranks']} rank(s)), N = {q['grains']}: {q['ratio']:.2f}"
            )
    return results, lammps, ratios


def _median_ratios(ratios) -> list[dict]:
    """The median over the rounds of the ratios of each (N, threads), printed."""
    summary = []
    for key in sorted({(q["grains"], q["threads"]) for q in ratios}):
        qs = [q["ratio"] for q in ratios if (q["grains"], q["threads"]) == key]
        summary.append(
            {"grains": key[0], "threads": key[1], "ratios": qs, "median": float(np.median(qs))}
        )
        print(
            f"median ratio over {len(qs)} rounds, N = {key[0]}, {key[1]} thread(s) / "
            f"rank(s): {np.median(qs):.2f}  (rounds: "
            f"{', '.join(f'{x:.2f}' for x in qs)})"
        )
    return summary


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark (module doc); writes the JSON file of ``--json`` and returns 0."""
    p = build_parser()
    args = p.parse_args(argv)
    if args.rounds < 1:
        p.error(f"--rounds must be >= 1, got {args.rounds}")
    states = _load_states(args.sizes, args.states, args.tile)
    load = os.getloadavg()
    print(
        f"load average (1, 5, 15 min): {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on "
        f"{os.cpu_count()} cores",
        flush=True,
    )
    threads = [int(t) for t in args.threads.split(",") if t]
    lmp = find_lammps(args.lammps)
    if lmp is None:
        print(
            "bench: no LAMMPS executable (pip install 'lammps[mpi]', or --lammps PATH): no ratios",
            file=sys.stderr,
        )
    ranks = [int(k) for k in args.ranks.split(",") if k]
    results, lammps, ratios = _run_rounds(args, states, threads, lmp, ranks)
    summary = _median_ratios(ratios) if args.rounds > 1 else []
    load_end = os.getloadavg()
    print(f"load average at the end: {load_end[0]:.2f} {load_end[1]:.2f} {load_end[2]:.2f}")
    Path(args.json).write_text(
        json.dumps(
            {
                "results": results,
                "lammps": lammps,
                "ratios": ratios,
                "median_ratios": summary,
                "load_average": {"start": load, "end": load_end},
                "cores": os.cpu_count(),
            },
            indent=2,
        )
    )
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
