"""Draws docs/figures/repro-pluviation.png from the OUT.json of protocols.pluviate runs:
    python docs/figures/repro-pluviation.py OUT_H0.json OUT_H20.json FIG.png
left: Φ per slab against the height z/a; right: P(|cos θ|) of the bulk contacts with its
Legendre fits to orders 4 (solid) and 6 (dotted), as in 001 "Final state (simulations):
contact orientations"."""

import json
import sys

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from openmm_gran.analysis.fabric import legendre_density  # noqa: E402


def main(paths, out):
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(8, 3.4))
    x = np.linspace(0, 1, 101)
    for path, colour in zip(paths, ("C0", "C3")):
        d = json.load(open(path))
        p = d["parameters"]
        lab = f"H_p*={p['fall_height']:g}, Q*={p['flow_rate']:g}"
        pr = d["profiles"]
        a = p["diameter"]
        ax1.plot(pr["phi"], np.asarray(pr["centres"]) / a, "o-", color=colour, label=lab)
        o = d["bulk"]["orientation"]
        ax2.step(o["centres"], o["density"], where="mid", color=colour, label=lab)
        c4 = {k: v for k, v in o["order4"].items() if k.startswith("A")}
        c6 = {k: v for k, v in o["order6"].items() if k.startswith("A")}
        ax2.plot(x, legendre_density(x, c4), "-", color=colour, lw=1)
        ax2.plot(x, legendre_density(x, c6), ":", color=colour, lw=1)
    ax1.set_xlabel("solid fraction Φ of the slab (-)")
    ax1.set_ylabel("height z/a (-)")
    ax1.set_title("Φ profile of the deposit")
    ax1.legend(fontsize=7)
    ax2.set_xlabel("|cos θ| (θ: contact normal to vertical) (-)")
    ax2.set_ylabel("P(|cos θ|) (-)")
    ax2.set_title("bulk contact orientations\n(fits: order 4 solid, 6 dotted; cf. 001)", fontsize=9)
    ax2.axhline(1.0, color="grey", lw=0.5)
    ax2.legend(fontsize=7)
    fig.suptitle("Pluviated deposits, 500 beads, μ = 0.3 (this code)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=80)


if __name__ == "__main__":
    main(sys.argv[1:-1], sys.argv[-1])
