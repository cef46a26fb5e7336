"""# A triaxial test with strain reversals

A dense packing of 500 glass beads at 100 kPa (the benchmark state shipped with the
package, made by recipe A) is compressed axially at constant lateral stress σ3, with
the loading direction reversed twice. The table gives the deviator ratio q/σ3, the
volumetric strain ε_v, Φ and z* against the axial strain ε_a (strains are relative
length reductions, positive in compression); the figure is drawn by `--plot`.

Size: 0.2 % of axial strain at the inertial number I = 1e-3, enough to see the nearly
elastic reloading after a reversal, in about a minute. [Roux-review] Sect. 4 goes to a
few per cent at I = 1e-4 on 4000 grains: `--axial-strain 0.05 --inertial-number 1e-4`.
"""

# %%
import csv
import shlex
import subprocess
import sys
from pathlib import Path

import openmm_gran


def run(cmd: str) -> str:
    print(f"$ {cmd}")
    args = shlex.split(cmd)
    if args[0] == "python":
        args[0] = sys.executable
    out = subprocess.run(args, capture_output=True, text=True)
    text = (out.stdout + out.stderr).strip()
    if out.returncode != 0:
        raise RuntimeError(f"{cmd} failed (exit {out.returncode}):\n{text}")
    return out.stdout


# the shipped state (also data/dense_500.h5 in a source checkout)
state = Path(openmm_gran.__file__).parent / "benchdata" / "dense_500.h5"

# %%
# ## The test
#
# σ3 = 100 kPa (Pa), the axial strain goes to 0.1 %, back to 0.05 % and on to 0.2 %.
print(
    run(
        f"python -m protocols.triaxial {state} --lateral-stress 1e5 "
        "--axial-strain 0.002 --reversals 0.001,0.0005 --inertial-number 1e-3 "
        "--out tx.h5 --table tx.csv --plot triaxial.png --quiet"
    )
)

# %%
# ## The table
#
# One row every `--row-strain` of axial strain; the columns are in docs/FORMATS.md.
rows = list(csv.DictReader(open("tx.csv")))
print(list(rows[0]))
for r in rows[:: max(1, len(rows) // 12)]:
    print(
        f"segment {r['segment']}  ε_a = {float(r['eps_axial']):.5f}  "
        f"q/σ3 = {float(r['q_over_sigma3']):.4f}  ε_v = {float(r['eps_vol']):+.2e}  "
        f"σ_lateral = {float(r['sigma_lateral']):.4g} Pa"
    )

# %%
# The lateral stress is servo-controlled, and the servo's strain rate is bounded by the
# inertial number: at I = 1e-3 it lags behind the changes of the axial loading, most
# after a reversal. The spread below moves with `--inertial-number` (the default 1e-4
# is 10 times slower and 10 times more steps); quote results at the default.
lat = [float(r["sigma_lateral"]) for r in rows]
print(
    f"σ_lateral: {min(lat):.4g} to {max(lat):.4g} Pa for the target 1e5 Pa "
    f"({100 * (min(lat) / 1e5 - 1):+.1f} % to {100 * (max(lat) / 1e5 - 1):+.1f} %)"
)

# %%
# The figure written by `--plot` (the same as `gran plot tx.csv`):
#
# ![triaxial test with reversals](triaxial.png)
