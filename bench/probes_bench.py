"""Benchmark of the probes (issues 3, 23, "Performance"): moduli, the lowest 20 eigenmodes
and the stress probes' set-up and solve, at N = 500, 4000, 32,000 and 100,000. Prints one
JSON object and writes it to --out.

Cases KIND_N: ``moduli``, ``modes`` (the default path: shift-invert on an exact
factorisation up to FACTOR_MAX DOFs), ``modes-amg`` (LOBPCG + AMG, the path of the code
before issue 23), ``stress`` (probes.stress_probes.StressProbe set-up, then one stress
increment). ``--factor scipy`` runs every case with the SciPy fallback factorisation
(PROBES_FACTOR=scipy), ``--factor default`` with PARDISO where pypardiso is installed.

States: data/dense_500.h5 as it is (N = 500) or tiled periodically (2x2x2 -> 4000,
4x4x4 -> 32,000, 5x5x8 -> 100,000 grains; the tiled network is the same packing repeated,
with no tangential history). Each case runs in a fresh subprocess so that its peak memory
(resource.getrusage maxrss of the child) is its own.

    python bench/probes_bench.py [--cases modes_500,stress_4000,...] [--factor scipy]
                                 [--out F.json]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

DENSE = os.environ.get("PROBES_BENCH_STATE", str(Path(__file__).resolve().parents[1] / "data" / "dense_500.h5"))
TILES = {500: (1, 1, 1), 4000: (2, 2, 2), 32000: (4, 4, 4), 100000: (5, 5, 8)}
# s (issue 13; issue 23: modes 1 s / 3 s / 60 s, stress-probe set-up 2 s, moduli 1e5 20 s)
TARGETS = {"moduli_4000": 2.0, "moduli_100000": 20.0, "modes_500": 1.0, "modes_4000": 3.0,
           "modes_100000": 60.0, "stress_4000": 2.0}
RSS_TARGETS = {"moduli_100000": 1536.0}     # MiB (ru_maxrss / 1024; issue 13: 1.5 GB)


def _state(n):
    from probes._load import load_state
    from probes.lattices import tile

    st = load_state(DENSE)
    return st if TILES[n] == (1, 1, 1) else tile(st, TILES[n])


def run_case(name: str) -> dict:
    import resource

    import numpy as np

    kind, n = name.split("_")
    n = int(n)
    st = _state(n)
    t0 = time.perf_counter()
    from probes.network import contact_network

    net = contact_network(st)
    t_net = time.perf_counter() - t0
    out = dict(case=name, n_grains=st.n, n_contacts=int(net.active.sum()))
    if kind == "moduli":
        from probes.moduli import compute_moduli

        m = compute_moduli(net)
        out.update(bulk_modulus=m["bulk_modulus"], shear_modulus=m["shear_modulus"],
                   solver=m["solver"], relative_residual=m["solver"]["relative_residual"])
    elif kind == "stress":
        from probes.stress_probes import StressProbe

        t1 = time.perf_counter()
        sp_ = StressProbe(net)
        out["setup_seconds"] = time.perf_counter() - t1
        out["factorization"] = sp_.lu.lu.backend
        out["factor_entries"] = sp_.lu.lu.factor_entries
        d = np.zeros(sp_.n_strain)
        d[:net.dimension] = -1.0
        d[net.dimension - 1] = 2.0 * (net.dimension - 1)        # a deviatoric increment
        t1 = time.perf_counter()
        r = sp_.solve(d * 1e3)
        out["solve_seconds"] = time.perf_counter() - t1
        out.update(strain=r["strain"], compliance_diagonal=np.diag(sp_.ME).tolist(),
                   relative_residual=r["relative_residual"])
        # the set-up is what the target is about (issue 23)
        out["target_basis"] = "setup_seconds"
    else:
        from probes.modes import lowest_modes

        r = lowest_modes(net, count=20, **(dict(factor_max=0) if kind == "modes-amg" else {}))
        out.update(eigenvalues=r["eigenvalues"], method=r["method"],
                   relative_residual=r["max_relative_residual"], solver=r.get("solver"))
    out["network_seconds"] = t_net
    out["seconds"] = time.perf_counter() - t0
    out["target_seconds"] = TARGETS.get(name)
    out["within_target"] = bool(out[out.get("target_basis", "seconds")]
                                <= TARGETS.get(name, np.inf))
    out["max_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    if name in RSS_TARGETS:
        out["target_max_rss_mb"] = RSS_TARGETS[name]
        out["within_rss_target"] = bool(out["max_rss_mb"] <= RSS_TARGETS[name])
    return out


def _has_pypardiso() -> bool:
    import importlib.util

    return importlib.util.find_spec("pypardiso") is not None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python bench/probes_bench.py")
    ap.add_argument("--cases", default="modes_500,modes_4000,stress_4000,moduli_4000,"
                                       "moduli_100000")
    ap.add_argument("--out", default="probes_bench.json")
    ap.add_argument("--blas-threads", default="1",
                    help="OPENBLAS_NUM_THREADS of the cases unless already set (default 1: "
                         "on a shared 2-core machine threaded BLAS on the small dense blocks "
                         "of LOBPCG is oversubscribed and up to 15x slower)")
    ap.add_argument("--factor", choices=["default", "scipy"], default="default",
                    help="factorisation backend of the direct solves (PROBES_FACTOR): "
                         "default (PARDISO where pypardiso is installed) or scipy")
    ap.add_argument("--case", help=argparse.SUPPRESS)     # child process: one case
    args = ap.parse_args(argv)
    if args.case:
        print(json.dumps(run_case(args.case)))
        return 0
    results = []
    for name in args.cases.split(","):
        t = time.perf_counter()
        env = dict(os.environ)
        env.setdefault("OPENBLAS_NUM_THREADS", args.blas_threads)
        env.setdefault("MKL_NUM_THREADS", args.blas_threads)
        if args.factor == "scipy":
            env["PROBES_FACTOR"] = "scipy"
        p = subprocess.run([sys.executable, __file__, "--case", name], capture_output=True,
                           text=True, env=env)
        if p.returncode != 0:
            results.append(dict(case=name, error=p.stderr.strip().splitlines()[-1:]))
        else:
            results.append(json.loads(p.stdout.strip().splitlines()[-1]))
        results[-1]["wall_seconds_with_startup"] = time.perf_counter() - t
        print(json.dumps(results[-1]), flush=True)
    import platform

    doc = dict(results=results, cpu_count=os.cpu_count(), python=platform.python_version(),
               load_average=os.getloadavg(), state=os.path.basename(DENSE),
               factor=args.factor, pypardiso=_has_pypardiso(),
               openblas_num_threads=os.environ.get("OPENBLAS_NUM_THREADS", args.blas_threads))
    with open(args.out, "w") as f:
        json.dump(doc, f, indent=1)
    return 0 if all("error" not in r for r in results) else 1


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    sys.exit(main())
