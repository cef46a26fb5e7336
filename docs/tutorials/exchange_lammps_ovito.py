"""# Exchange with LAMMPS and OVITO

`gran export` writes a state (or every frame of its trajectory) for OVITO, ParaView, ASE
and LAMMPS, and `gran import` reads LAMMPS files back into a state: SI units in both
directions, radii, velocities, angular velocities and the contact network
(docs/EXCHANGE.md, docs/FORMATS.md §4). This tutorial exports the shipped 500-grain
state, reads the LAMMPS dump back with ASE (as OVITO would), draws it with matplotlib,
and makes a round trip through a LAMMPS data file.
"""

# %%
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np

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


state = Path(openmm_gran.__file__).parent / "benchdata" / "dense_500.h5"

# %%
# ## Export
#
# A LAMMPS text dump (OVITO opens it directly; the contacts go to a LAMMPS local dump
# beside it), an extended XYZ file (OVITO, ASE), a VTK unstructured grid (ParaView)
# and a LAMMPS data file (`read_data`, atom_style sphere).
for fmt, out in [
    ("lammps-dump", "dense.dump"),
    ("extxyz", "dense.xyz"),
    ("vtu", "dense.vtu"),
    ("lammps-data", "dense.data"),
]:
    run(f"gran export {state} --format {fmt} --out {out}")
for f in sorted(Path(".").iterdir()):
    print(f"{f.name:28s} {f.stat().st_size:>8d} bytes")
print(Path("dense.dump").read_text().splitlines()[:10])

# %%
# ## Read it as another program would
#
# ASE reads the extended XYZ file; the positions are in metres.
import ase.io  # noqa: E402

atoms = ase.io.read("dense.xyz")
print(atoms)
print("cell lengths (m):", atoms.cell.lengths())

# %%
# ## A view of the exported file
#
# Drawn with matplotlib from the exported extended XYZ file (not an OVITO render): the
# grains whose centres lie within half a diameter of the mid-plane y = L_y/2, as disks
# of their radius, coloured by their distance to that plane.
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

x = atoms.get_positions()
r = atoms.arrays["radius"]
L = atoms.cell.lengths()
d = 2 * r.mean()
dy = x[:, 1] - L[1] / 2
slab = np.abs(dy) < d / 2
norm = plt.Normalize(-d / 2 * 1e3, d / 2 * 1e3)
fig, ax = plt.subplots(figsize=(5.6, 4.6), dpi=100)
for (xi, _, zi), ri, yi in zip(x[slab], r[slab], dy[slab]):
    ax.add_patch(
        plt.Circle(
            (xi * 1e3, zi * 1e3), ri * 1e3, ec="k", lw=0.4, fc=plt.cm.coolwarm(norm(yi * 1e3))
        )
    )
ax.set(xlim=(0, L[0] * 1e3), ylim=(0, L[2] * 1e3), aspect="equal", xlabel="x (mm)", ylabel="z (mm)")
ax.set_title(
    f"dense_500.h5 exported to extended XYZ: the {slab.sum()} grains\n"
    "of the mid-plane slab y = L_y/2 ± d/2 (matplotlib view)",
    fontsize=10,
)
fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap="coolwarm"), ax=ax, label="y − L_y/2 (mm)")
fig.tight_layout()
fig.savefig("slab.png")

# %%
# ![slab of the exported packing](slab.png)
#
# ## Round trip through LAMMPS
#
# `gran import` reads the LAMMPS data file back; the grains come back at the same
# positions (the data file carries no contact history, so the tangential forces restart
# from zero).
print(run("gran import dense.data --format lammps-data --out back.h5"))
import h5py  # noqa: E402

with h5py.File(state) as a, h5py.File("back.h5") as b:
    dx = np.abs(a["grains/position"][()] - b["grains/position"][()]).max()
    dr = np.abs(a["grains/radius"][()] - b["grains/radius"][()]).max()
print(f"largest change of a position: {dx:.3g} m, of a radius: {dr:.3g} m")
assert dx < 1e-12 and dr < 1e-15
