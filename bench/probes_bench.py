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
                                 [--out F.json] [--ab DIR --rounds 3]

A/B (``--ab DIR``): DIR is another checkout of the code (e.g. ``git archive BASE | tar -x -C
DIR``); every case runs ``--rounds`` times alternately with this tree's probes (A) and DIR's
(B), each in its own process, so that both sides see the same minutes of a shared, drifting
machine. Each run records its wall and process CPU time (``cpu_seconds``: user + system of
the child, less sensitive to the load than the wall time) and the load average when it
ended; the summary gives per case the medians, the ratios A/B and the largest relative
difference of the results (eigenvalues, moduli, stress-probe strain) between A and B.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

DENSE = os.environ.get(
    "PROBES_BENCH_STATE", str(Path(__file__).resolve().parents[1] / "data" / "dense_500.h5")
)
TILES = {500: (1, 1, 1), 4000: (2, 2, 2), 32000: (4, 4, 4), 100000: (5, 5, 8)}
# s (issue 13; issue 23: modes 1 s / 3 s / 60 s, stress-probe set-up 2 s, moduli 1e5 20 s)
TARGETS = {
    "moduli_4000": 2.0,
    "moduli_100000": 20.0,
    "modes_500": 1.0,
    "modes_4000": 3.0,
    "modes_100000": 60.0,
    "stress_4000": 2.0,
}
RSS_TARGETS = {"moduli_100000": 1536.0}  # MiB (ru_maxrss / 1024; issue 13: 1.5 GB)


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
    t0, c0 = time.perf_counter(), time.process_time()
    from probes.network import contact_network

    net = contact_network(st)
    t_net = time.perf_counter() - t0
    out = dict(case=name, n_grains=st.n, n_contacts=int(net.active.sum()))
    if kind == "moduli":
        from probes.moduli import compute_moduli

        m = compute_moduli(net)
        out.update(
            bulk_modulus=m["bulk_modulus"],
            shear_modulus=m["shear_modulus"],
            solver=m["solver"],
            relative_residual=m["solver"]["relative_residual"],
        )
    elif kind == "stress":
        from probes.stress_probes import StressProbe

        t1, c1 = time.perf_counter(), time.process_time()
        sp_ = StressProbe(net)
        out["setup_seconds"] = time.perf_counter() - t1
        out["setup_cpu_seconds"] = time.process_time() - c1
        out["factorization"] = sp_.lu.lu.backend
        out["factor_entries"] = sp_.lu.lu.factor_entries
        d = np.zeros(sp_.n_strain)
        d[: net.dimension] = -1.0
        d[net.dimension - 1] = 2.0 * (net.dimension - 1)  # a deviatoric increment
        t1 = time.perf_counter()
        r = sp_.solve(d * 1e3)
        out["solve_seconds"] = time.perf_counter() - t1
        out.update(
            strain=r["strain"],
            compliance_diagonal=np.diag(sp_.ME).tolist(),
            relative_residual=r["relative_residual"],
        )
        # the set-up is what the target is about (issue 23)
        out["target_basis"] = "setup_seconds"
    else:
        from probes.modes import lowest_modes

        r = lowest_modes(net, count=20, **(dict(factor_max=0) if kind == "modes-amg" else {}))
        out.update(
            eigenvalues=r["eigenvalues"],
            method=r["method"],
            relative_residual=r["max_relative_residual"],
            solver=r.get("solver"),
        )
    out["network_seconds"] = t_net
    out["seconds"] = time.perf_counter() - t0
    out["cpu_seconds"] = time.process_time() - c0
    out["target_seconds"] = TARGETS.get(name)
    out["within_target"] = bool(
        out[out.get("target_basis", "seconds")] <= TARGETS.get(name, np.inf)
    )
    out["max_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    if name in RSS_TARGETS:
        out["target_max_rss_mb"] = RSS_TARGETS[name]
        out["within_rss_target"] = bool(out["max_rss_mb"] <= RSS_TARGETS[name])
    return out


def _child(name: str, code: str, env: dict) -> dict:
    """One case in a fresh process importing the probes of the tree ``code``."""
    t = time.perf_counter()
    env = dict(
        env,
        PYTHONPATH=os.pathsep.join([code] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])),
    )
    p = subprocess.run(
        [sys.executable, __file__, "--case", name, "--code", code],
        capture_output=True,
        text=True,
        env=env,
    )
    if p.returncode != 0:
        r = dict(case=name, error=p.stderr.strip().splitlines()[-1:])
    else:
        r = json.loads(p.stdout.strip().splitlines()[-1])
    r["wall_seconds_with_startup"] = time.perf_counter() - t
    r["load_average_after"] = os.getloadavg()[0]
    r["code"] = code
    return r


#: the results compared between A and B, per case kind
_RESULT_KEYS = {
    "modes": ["eigenvalues"],
    "modes-amg": ["eigenvalues"],
    "moduli": ["bulk_modulus", "shear_modulus"],
    "stress": ["strain"],
}


def _max_rel_diff(a: dict, b: dict) -> float | None:
    import numpy as np

    diffs = []
    for k in _RESULT_KEYS.get(a["case"].split("_")[0], []):
        if k in a and k in b:
            x, y = np.atleast_1d(a[k]).astype(float), np.atleast_1d(b[k]).astype(float)
            diffs.append(float(np.max(np.abs(x - y)) / max(np.max(np.abs(y)), 1e-300)))
    return max(diffs) if diffs else None


def _ab_summary(name: str, runs_a: list, runs_b: list) -> dict:
    """Medians of A and B, the ratios A/B pair by pair, the largest result difference."""
    import numpy as np

    ok = [(a, b) for a, b in zip(runs_a, runs_b) if "error" not in a and "error" not in b]
    out = dict(case=name, pairs=len(ok))
    for key in ("seconds", "cpu_seconds", "max_rss_mb"):
        va = [a[key] for a, _ in ok]
        vb = [b[key] for _, b in ok]
        if ok:
            out[key] = dict(
                a_median=float(np.median(va)),
                b_median=float(np.median(vb)),
                ratio_median=float(np.median(np.divide(va, vb))),
                a=va,
                b=vb,
            )
    out["max_relative_difference"] = max([_max_rel_diff(a, b) or 0.0 for a, b in ok], default=None)
    out["load_average"] = [r["load_average_after"] for r in runs_a + runs_b]
    out["method_a"] = [a.get("method", a.get("factorization")) for a, _ in ok][:1]
    out["method_b"] = [b.get("method", b.get("factorization")) for _, b in ok][:1]
    return out


def _has_pypardiso() -> bool:
    import importlib.util

    return importlib.util.find_spec("pypardiso") is not None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python bench/probes_bench.py")
    ap.add_argument("--cases", default="modes_500,modes_4000,stress_4000,moduli_4000,moduli_100000")
    ap.add_argument("--out", default="probes_bench.json")
    ap.add_argument(
        "--blas-threads",
        default="1",
        help="OPENBLAS_NUM_THREADS of the cases unless already set (default 1: "
        "on a shared 2-core machine threaded BLAS on the small dense blocks "
        "of LOBPCG is oversubscribed and up to 15x slower)",
    )
    ap.add_argument(
        "--factor",
        choices=["default", "scipy"],
        default="default",
        help="factorisation backend of the direct solves (PROBES_FACTOR): "
        "default (PARDISO where pypardiso is installed) or scipy",
    )
    ap.add_argument(
        "--ab",
        metavar="DIR",
        help="another checkout of the code: run each case alternately with this "
        "tree (A) and DIR (B), --rounds times",
    )
    ap.add_argument("--rounds", type=int, default=1, help="runs of each case (per side)")
    ap.add_argument("--case", help=argparse.SUPPRESS)  # child process: one case
    ap.add_argument("--code", help=argparse.SUPPRESS)  # child: the tree it imports
    args = ap.parse_args(argv)
    if args.case:
        print(json.dumps(run_case(args.case)))
        return 0
    if args.rounds < 1:
        ap.error(f"--rounds must be >= 1, got {args.rounds}")
    if args.ab and not os.path.isdir(os.path.join(args.ab, "probes")):
        ap.error(f"--ab {args.ab}: no probes/ package there (a checkout of the code)")
    env = dict(os.environ)
    env.setdefault("OPENBLAS_NUM_THREADS", args.blas_threads)
    env.setdefault("MKL_NUM_THREADS", args.blas_threads)
    if args.factor == "scipy":
        env["PROBES_FACTOR"] = "scipy"
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    results, summary = [], []
    for name in args.cases.split(","):
        runs = dict(a=[], b=[])
        for _ in range(args.rounds):
            for side, code in [("a", here)] + ([("b", args.ab)] if args.ab else []):
                runs[side].append(dict(_child(name, code, env), side=side))
                results.append(runs[side][-1])
                print(json.dumps(results[-1]), flush=True)
        if args.ab:
            summary.append(_ab_summary(name, runs["a"], runs["b"]))
            print(json.dumps(summary[-1]), flush=True)
    import platform

    doc = dict(
        results=results,
        ab_summary=summary,
        code_a=here,
        code_b=args.ab,
        cpu_count=os.cpu_count(),
        python=platform.python_version(),
        load_average=os.getloadavg(),
        state=os.path.basename(DENSE),
        factor=args.factor,
        pypardiso=_has_pypardiso(),
        openblas_num_threads=os.environ.get("OPENBLAS_NUM_THREADS", args.blas_threads),
    )
    with open(args.out, "w") as f:
        json.dump(doc, f, indent=1)
    return 0 if all("error" not in r for r in results) else 1


if __name__ == "__main__":
    if "--code" in sys.argv:  # a child: the probes of that tree (A/B)
        sys.path.insert(0, sys.argv[sys.argv.index("--code") + 1])
    else:
        sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    sys.exit(main())
