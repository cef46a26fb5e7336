"""Tuning of the lateral stress servo of protocols.triaxial (its ``servo_relaxation``).

    python bench/servo_tuning.py [--relaxations 0.35,0.5,0.7,1,2] [--grains 150]
        [--recipes A,D] [--inertial-number 1e-3] [--axial-strain 0.05] [--out-dir DIR]

For each recipe, a small sample is assembled at 100 kPa (I = 1e-2, loose criteria, as in
the tests; cached in OUT-DIR) and compressed triaxially at σ3 = 100 kPa to the axial strain
for each relaxation (the engine's PI servo time constant, in P-wave crossing times). Printed
per run, over the table rows after the first 10: the mean relative error of the lateral
stress σlat = (σxx + σyy)/2, its standard deviation, the standard deviation and maximum of
the errors of σxx and σyy, the peak q/σ3 and the final ε_v.

Measured (Numba; A, C, D of 150 grains, I = 1e-3, ε_a to 0.03-0.05; A of 30 and 60 grains):
relaxation 0.35 oscillates on A150 (std of σxx, σyy 5%, max 47%), 0.45 on A60 (std 74%);
0.5 std 0.5-0.8%; 0.7 std 0.9-1.3%, max 2-7%; 1.0 std 1.2-1.9%; the engine default 2.0 std
3-5%, max 13-25%, mean error 0.3-1.7%. Mean error of σlat at 0.5-1.0: below 0.1%.
protocols.triaxial uses 0.7.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from openmm_gran.files.state_file import load_state, save_state  # noqa: E402
from protocols.assemble import assemble  # noqa: E402
from protocols.common import Tolerances  # noqa: E402
from protocols.triaxial import TABLE_COLUMNS, triaxial  # noqa: E402

P = 1e5


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--relaxations", default="0.35,0.5,0.7,1,2")
    p.add_argument("--grains", type=int, default=150)
    p.add_argument("--recipes", default="A,D")
    p.add_argument("--inertial-number", type=float, default=1e-3)
    p.add_argument("--axial-strain", type=float, default=0.05)
    p.add_argument("--platform", default="Numba")
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--out-dir", default="bench_out/servo")
    args = p.parse_args(argv)
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tol = Tolerances.fast()
    for recipe in [r.strip().upper() for r in args.recipes.split(",") if r.strip()]:
        path = out / f"{recipe}{args.grains}-seed{args.seed}.h5"
        if not path.exists():
            s, _ = assemble(
                recipe,
                args.grains,
                P,
                seed=args.seed,
                platform=args.platform,
                inertial_number=1e-2,
                tol=tol,
            )
            save_state(s, path)
        state = load_state(path)
        for relax in [float(x) for x in args.relaxations.split(",")]:
            t0 = time.time()
            _, rows, _ = triaxial(
                state,
                P,
                args.axial_strain,
                inertial_number=args.inertial_number,
                platform=args.platform,
                tol=tol,
                servo_relaxation=relax,
            )
            t = np.asarray(rows, float)
            c = {k: t[10:, i] for i, k in enumerate(TABLE_COLUMNS)}
            lat = c["sigma_lateral"] / P - 1
            xy = np.concatenate([c["sigma_xx"], c["sigma_yy"]]) / P - 1
            print(
                f"{recipe}{args.grains} I={args.inertial_number:g} relaxation={relax:g}: "
                f"mean err σlat {lat.mean():+.4f}, std σlat {lat.std():.4f}, "
                f"std σxx,σyy {xy.std():.4f}, max {np.abs(xy).max():.3f}, "
                f"peak q/σ3 {t[:, 1].max():.3f}, final ε_v {t[-1, 2]:.4f} "
                f"({time.time() - t0:.1f} s)",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
