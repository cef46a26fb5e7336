"""Benchmark of the probes (issue 3, "Performance"): moduli for N = 4000 and N = 100,000, the
lowest 20 eigenmodes for N = 4000. Prints one JSON object and writes it to --out.

States: data/dense_500.h5 tiled periodically (2x2x2 -> 4000, 5x5x8 -> 100,000
grains; the tiled network is the same packing repeated, with no tangential history).
Each case runs in a fresh subprocess so that its peak memory (resource.getrusage maxrss of
the child) is its own.

    python bench/probes_bench.py [--cases moduli_4000,moduli_100000,modes_4000] [--out F.json]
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
TILES = {4000: (2, 2, 2), 100000: (5, 5, 8)}
TARGETS = {"moduli_4000": 2.0, "moduli_100000": 30.0, "modes_4000": 30.0}   # s (issue 13)
RSS_TARGETS = {"moduli_100000": 1536.0}     # MiB (ru_maxrss / 1024; issue 13: 1.5 GB)


def _state(n):
    from probes._load import load_state
    from probes.lattices import tile

    return tile(load_state(DENSE), TILES[n])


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
    else:
        from probes.modes import lowest_modes

        r = lowest_modes(net, count=20)
        out.update(eigenvalues=r["eigenvalues"][:5], method=r["method"],
                   relative_residual=r["max_relative_residual"], solver=r.get("solver"))
    out["network_seconds"] = t_net
    out["seconds"] = time.perf_counter() - t0
    out["target_seconds"] = TARGETS.get(name)
    out["within_target"] = bool(out["seconds"] <= TARGETS.get(name, np.inf))
    out["max_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    if name in RSS_TARGETS:
        out["target_max_rss_mb"] = RSS_TARGETS[name]
        out["within_rss_target"] = bool(out["max_rss_mb"] <= RSS_TARGETS[name])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python bench/probes_bench.py")
    ap.add_argument("--cases", default="moduli_4000,modes_4000,moduli_100000")
    ap.add_argument("--out", default="probes_bench.json")
    ap.add_argument("--blas-threads", default="1",
                    help="OPENBLAS_NUM_THREADS of the cases unless already set (default 1: "
                         "on a shared 2-core machine threaded BLAS on the small dense blocks "
                         "of LOBPCG is oversubscribed and up to 15x slower)")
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
               load_average=os.getloadavg(), state=DENSE,
               openblas_num_threads=os.environ.get("OPENBLAS_NUM_THREADS", args.blas_threads))
    with open(args.out, "w") as f:
        json.dump(doc, f, indent=1)
    return 0 if all("error" not in r for r in results) else 1


if __name__ == "__main__":
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    sys.exit(main())
