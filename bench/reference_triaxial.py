"""Reference experiment of [Roux-lectures-2]/[Roux-review]: triaxial compression of states A and C
at σ3 = 100 kPa.

    python bench/reference_triaxial.py [--grains 4000] [--out-dir bench_out]
        [--platform auto] [--assembly-pressure 1e4] [--lateral-stress 1e5]
        [--axial-strain 0.15] [--assembly-inertial-number 1e-3]
        [--triaxial-inertial-number 1e-4] [--recipes A,C] [--seed 0] [--fast] [--resume]

For each recipe: assemble N grains (protocols.assemble, at --assembly-pressure, 10 kPa in
the references), then triaxial compression (protocols.triaxial, which first brings the
sample isotropically to σ3 and equilibrates it) to --axial-strain. Writes under OUT-DIR:
RECIPE.h5 (assembled), RECIPE-triaxial.h5 and RECIPE-triaxial.csv (curves), and
results.csv / results.json with one row per recipe: N, Φ, z*, x0 of the assembled state,
peak q/σ3 and the axial strain at the peak, the final q/σ3, ε_v, Φ, z*, wall times.

This is a long run (hours on a CPU at N = 4000 with the quasistatic inertial numbers; use a
GPU platform). ``--fast`` (I = 1e-2 / 1e-3, loose equilibrium criteria) is a smoke test.
Existing files are reused (an assembled RECIPE.h5 is not recomputed); ``--resume``
continues interrupted steps from their checkpoints.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from openmm_gran.files.state_file import load_state, save_state  # noqa: E402
from protocols import common  # noqa: E402
from protocols.assemble import assemble  # noqa: E402
from protocols.triaxial import TABLE_COLUMNS, triaxial  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    """The command line of the benchmark."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--grains", type=int, default=4000)
    p.add_argument("--out-dir", default="bench_out")
    p.add_argument("--platform", default="auto")
    p.add_argument("--assembly-pressure", type=float, default=1e4)
    p.add_argument("--lateral-stress", type=float, default=1e5)
    p.add_argument("--axial-strain", type=float, default=0.15)
    p.add_argument("--assembly-inertial-number", type=float, default=1e-3)
    p.add_argument("--triaxial-inertial-number", type=float, default=1e-4)
    p.add_argument("--recipes", default="A,C")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fast", action="store_true", help="smoke-test settings")
    p.add_argument("--resume", action="store_true")
    return p


def _assembled(recipe, path, args, ia, tol, log):
    """The state of recipe: read from path if there, else assembled and written there."""
    if path.exists():
        state = load_state(path)
        log(f"{recipe}: reusing {path}")
    else:
        ck = common.Checkpoint(path, 600.0)
        state, _ = assemble(
            recipe,
            args.grains,
            args.assembly_pressure,
            seed=args.seed,
            platform=args.platform,
            inertial_number=ia,
            tol=tol,
            progress=True,
            checkpoint=ck,
            resume=args.resume and ck.path.exists(),
            log=log,
        )
        save_state(state, path)
        ck.remove()
    return state


def main(argv=None) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tol = common.Tolerances.fast() if args.fast else common.Tolerances()
    ia = 1e-2 if args.fast else args.assembly_inertial_number
    it = 1e-3 if args.fast else args.triaxial_inertial_number
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    results = []
    for recipe in [r.strip().upper() for r in args.recipes.split(",") if r.strip()]:
        path = out / f"{recipe}.h5"
        t0 = time.time()
        state = _assembled(recipe, path, args, ia, tol, log)
        t_asm = time.time() - t0
        m = common.state_measures(state)
        t0 = time.time()
        tx = out / f"{recipe}-triaxial.h5"
        csv = out / f"{recipe}-triaxial.csv"
        ck = common.Checkpoint(tx, 600.0)
        final, rows, _ = triaxial(
            state,
            args.lateral_stress,
            args.axial_strain,
            inertial_number=it,
            platform=args.platform,
            tol=tol,
            progress=True,
            checkpoint=ck,
            resume=args.resume and ck.path.exists(),
            log=log,
        )
        save_state(final, tx, overwrite=True)
        common.write_csv(csv, TABLE_COLUMNS, rows, overwrite=True)
        ck.remove()
        t = np.asarray(rows, float)
        col = {c: t[:, k] for k, c in enumerate(TABLE_COLUMNS)}
        k = int(np.argmax(col["q_over_sigma3"]))
        results.append(
            {
                "recipe": recipe,
                "grains": state.n,
                "assembly_pressure": args.assembly_pressure,
                "phi": m["phi"],
                "z_star": m["z_star"],
                "x0": m["x0"],
                "z": m["z"],
                "peak_q_over_sigma3": float(col["q_over_sigma3"][k]),
                "eps_axial_at_peak": float(col["eps_axial"][k]),
                "final_q_over_sigma3": float(col["q_over_sigma3"][-1]),
                "final_eps_vol": float(col["eps_vol"][-1]),
                "final_phi": float(col["phi"][-1]),
                "final_z_star": float(col["z_star"][-1]),
                "assembly_inertial_number": ia,
                "triaxial_inertial_number": it,
                "wall_s_assembly": t_asm,
                "wall_s_triaxial": time.time() - t0,
            }
        )
        log(json.dumps(results[-1]))
    keys = list(results[0])
    common.write_csv(
        out / "results.csv", keys, [[r[k] for k in keys] for r in results], overwrite=True
    )
    (out / "results.json").write_text(json.dumps(results, indent=1))
    for r in results:
        print(
            f"{r['recipe']}: N={r['grains']} Φ={r['phi']:.4f} z*={r['z_star']:.3f} "
            f"x0={r['x0']:.3f}  peak q/σ3={r['peak_q_over_sigma3']:.3f} at "
            f"ε_a={r['eps_axial_at_peak']:.4f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
