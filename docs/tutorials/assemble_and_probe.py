"""# Assemble a packing and probe its contact network

This tutorial makes a small packing of glass beads with recipe A (a frictionless
compression of a granular gas, then friction switched on and the packing
equilibrated), reads its state, and probes its contact network: the elastic moduli by
static condensation of the stiffness matrix, their Voigt and Reuss estimates, and the
lowest eigenmodes. Everything is done with the package's own commands, as in a shell.

Size: 60 grains, so that it runs in seconds. For numbers worth quoting, take
`--grains 4000` (the size of [Roux-review]) and several `--seed`s.
"""

# %%
# A helper that runs a command as a shell would, and prints the command and what it
# prints (each tutorial defines it, so that each script runs on its own).
import json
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
# ## Assemble
#
# Recipe A at 100 kPa. The pressure is in Pa (SI everywhere); the command prints the
# state it reached: solid fraction Φ, coordination z, backbone coordination z*,
# rattler fraction x0, and the stiffness number κ = (E*/((1-ν²)P))^(2/3).
print(
    run(
        "python -m protocols.assemble --recipe A --grains 60 --pressure 1e5 --seed 1 "
        "--out state.h5 --quiet"
    )
)

# %%
# ## Read the state
#
# `gran info STATE.h5` prints the same measures for a human (and the stress tensor);
# `--json` makes them easy to script (keys and units: docs/OUTPUTS.md).
info = json.loads(run("gran info state.h5 --json"))
print(
    f"N = {info['n']}, Φ = {info['solid_fraction']:.4f}, z = {info['coordination']:.3f}, "
    f"P = {info['pressure']:.4g} Pa, κ = {info['kappa']:.0f}"
)

# %%
# ## The elastic moduli of the contact network
#
# `probes.moduli` pins the rattlers, builds the stiffness matrix K = GᵀkG of the network
# and condenses it on the strain: C in Pa (Voigt notation, 6×6), the bulk and shear
# moduli B and G, and the Voigt (affine) and Reuss estimates ([Roux-review] Sect. 4).
m = json.loads(run("python -m probes.moduli state.h5 --json"))
P = m["pressure"]
print(f"P = {P:.4g} Pa, z = {m['coordination']:.3f}, z* = {m['backbone_coordination']:.3f}")
print(
    f"B = {m['bulk_modulus']:.4g} Pa  (Voigt {m['estimates']['B_voigt']:.4g}, "
    f"Reuss {m['estimates']['B_reuss']:.4g})"
)
print(f"G = {m['shear_modulus']:.4g} Pa  (Voigt {m['estimates']['G_voigt']:.4g})")
print(f"B/P = {m['bulk_modulus'] / P:.0f}, G/P = {m['shear_modulus'] / P:.0f}")
# the estimates bound the moduli: Reuss <= B <= Voigt
assert m["estimates"]["B_reuss"] <= m["bulk_modulus"] <= m["estimates"]["B_voigt"]

# %%
# ## The softest modes
#
# The lowest eigenvalues λ = ω² (s⁻²) of the mass-weighted stiffness matrix
# M^-1/2 K M^-1/2 of the pinned network, their frequencies (Hz) and participation
# ratios: a rigid network has no zero mode once the rattlers are pinned.
modes = json.loads(run("python -m probes.modes state.h5 --json --count 5"))
for lam, f, pr in zip(modes["eigenvalues"], modes["frequencies_hz"], modes["participation_ratios"]):
    print(f"λ = {lam:.4g} s⁻²   f = {f:.4g} Hz   participation ratio {pr:.2f}")
print("stability:", modes["stability"]["verdict"])
assert min(modes["eigenvalues"]) > 0
