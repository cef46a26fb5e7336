"""Independent check of a packing's solid fraction and backbone coordination.

    python bench/check_state.py STATE.h5 [--frictionless] [--json]

Reads the state file with h5py only and uses no code of the project: contacts are the pairs
with a positive overlap R_i + R_j - |r| > 0 under the minimum-image convention of the
orthorhombic cell (brute force over all pairs, in blocks), rattlers are removed iteratively
(grains with fewer than 2 contacts with the remaining grains, d + 1 with --frictionless:
4 for spheres, 3 for disks), and

    Φ = sum (4/3) π R³ / V (disks: sum π R² / A),  z = 2 Nc / N,  x0 = rattlers / N,
    z* = 2 Nc* / (N (1 - x0)).

A 2D state (root attribute ``dimension = 2``, positions (N, 2)) is read as disks.

Used to check the acceptance numbers of the assembly recipes (e.g. state L: Φ = 0.571 ±
0.005, z* ≈ 4.7 at 10 kPa, [Roux-review] Sect. 3.1) by a route that shares nothing with the
engine's neighbour search and measures.
"""

from __future__ import annotations

import argparse
import json
import sys

import h5py
import numpy as np


def contacts(x, radius, lengths, block=256):
    """(i, j) with i < j of the overlapping pairs (minimum image)."""
    n = len(x)
    out_i, out_j = [], []
    for a in range(0, n, block):
        xa = x[a : a + block]
        d = x[None, :, :] - xa[:, None, :]
        d -= lengths * np.round(d / lengths)
        dist = np.sqrt(np.sum(d * d, axis=-1))
        over = radius[a : a + block, None] + radius[None, :] - dist
        ii, jj = np.nonzero(over > 0)
        ii = ii + a
        keep = jj > ii
        out_i.append(ii[keep])
        out_j.append(jj[keep])
    return np.concatenate(out_i), np.concatenate(out_j)


def backbone(n, i, j, min_contacts):
    alive = np.ones(n, bool)
    active = np.ones(len(i), bool)
    while True:
        counts = np.bincount(i[active], minlength=n) + np.bincount(j[active], minlength=n)
        drop = alive & (counts < min_contacts)
        if not drop.any():
            return alive, active
        alive &= ~drop
        active &= alive[i] & alive[j]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("state")
    p.add_argument(
        "--frictionless",
        action="store_true",
        help="rattler rule of frictionless grains (< 4 contacts; < 3 for disks)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    a = p.parse_args(argv)
    with h5py.File(a.state, "r") as f:
        dim = int(f.attrs.get("dimension", 3))
        x = f["grains/position"][()]
        radius = f["grains/radius"][()]
        cell = f["cell/matrix"][()]
    lengths = np.diag(cell)
    if np.any(np.abs(cell - np.diag(lengths)) > 0):
        print("only orthorhombic cells are handled", file=sys.stderr)
        return 2
    x = x - lengths * np.floor(x / lengths)
    n = len(radius)
    i, j = contacts(x, radius, lengths)
    alive, active = backbone(n, i, j, dim + 1 if a.frictionless else 2)
    x0 = 1.0 - alive.mean()
    grains = np.pi * radius**2 if dim == 2 else 4 / 3 * np.pi * radius**3
    out = dict(
        n=int(n),
        dimension=dim,
        phi=float(np.sum(grains) / np.prod(lengths)),
        z=float(2 * len(i) / n),
        x0=float(x0),
        z_star=float(2 * active.sum() / alive.sum()) if alive.any() else 0.0,
    )
    if a.json:
        print(json.dumps(out))
    else:
        print(
            "  ".join(
                f"{k}={v:.4f}" if isinstance(v, float) else f"{k}={v}" for k, v in out.items()
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
