"""# Disks and the stress-probe study of [Roux-review] Sect. 6

2D states are assemblies of disks, simulated as the planar case of the 3D engine with
the linear contact law of the 2D studies (K_N, K_T/K_N = 0.8235, μ = 0.3). In 2D the
stresses and stiffnesses are forces per unit length, **N/m**, and the stiffness number
is κ = K_N/P. This tutorial assembles disks by recipe A, runs the biaxial test (the 2D
`protocols.triaxial`), and the incremental stress-probe study of [Roux-review] Sect. 6
at one investigation point: probes of the stress in several directions, each
re-equilibrated, split into an elastic and a plastic response, with the plastic flow
direction and the yield direction ξ fitted (Eq. 38).

Size: 60 disks, one investigation point, 8 directions, one amplitude (1 % of σ1:
larger than the elastic "bubble", about 0.55 % of σ1 at ζ = 1.8 in docs/DISKS.md, so
that the probes that load the sample have a plastic part). The study of
docs/DISKS.md (1000 disks, two points, 16 directions, three amplitudes) takes about
20 CPU-minutes.
"""

# %%
import csv
import shlex
import subprocess
import sys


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


# %%
# ## Assemble 60 disks at κ = 1e4
#
# With K_N = 1e5 N/m (the default) the pressure is P = K_N/κ = 10 N/m.
print(
    run(
        "python -m protocols.assemble --dimension 2 --recipe A --grains 60 "
        "--kappa 1e4 --seed 1 --out disks.h5 --quiet"
    )
)

# %%
# ## The stress probes at σ2/σ1 = 1.8
#
# The study first runs the biaxial test (σ1 = P held on x, y compressed) to the
# investigation point ζ = σ2/σ1, then applies stress increments of 1 % of σ1 in 8
# directions of the (σ1, σ2) plane, re-equilibrates each, and splits each strain
# response into its elastic part (the moduli of the point) and a plastic part.
print(
    run(
        "python -m protocols.probe_study_2d disks.h5 --out study2d --zeta 1.8 "
        "--directions 8 --amplitudes 0.01 --inertial-number 1e-3 --quiet"
    )
)
point = next(csv.DictReader(open("study2d/points.csv")))
for k in (
    "zeta",
    "sigma_1",
    "sigma_2",
    "eps_axial",
    "z_star",
    "flow_deg",
    "xi_deg",
    "xi_theory_deg",
    "plastic_modulus",
    "plastic_probes",
    "probes",
):
    print(f"{k:16s} {point[k]}")
print("units: σ in N/m, angles in degrees, the plastic modulus E^P in N/m")
print(
    f"angle between the fitted and the theoretical ξ: "
    f"{abs((float(point['xi_deg']) - float(point['xi_theory_deg']) + 180) % 360 - 180):.1f}°"
)

# %%
# At this size, read the fitted directions with care: when this tutorial was written,
# 60 and 100 disks gave a ξ nearly opposite to the theory (175–178° away), the largest
# departures from the elastic response being those of the *unloading* probes (weak
# contacts opening), as docs/DISKS.md reports for 1000 disks at ζ = 1.2. The agreement
# of docs/DISKS.md (ξ within 0.3° of the theory at ζ = 1.8) was measured on 200 disks
# with 2 amplitudes, and within 4.4° on 1000 disks with 16 directions and 3 amplitudes:
# `--grains 1000`, `--directions 16 --amplitudes 0.002,0.004,0.008` and the default
# inertial number 1e-4.

# %%
# The figures of the study (numbered after the figures of [Roux-review] Sect. 6):
# the biaxial test, the stress increments, the elastic/plastic split, the plastic
# strains against the loading.
#
# ![biaxial test](study2d/fig26_biaxial.png)
#
# ![probe responses](study2d/fig28_decomposition.png)
