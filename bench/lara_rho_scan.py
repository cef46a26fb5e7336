"""The strain probes of one stop state at three probe sizes rho (1e-6, 1e-5, 1e-4) and six
directions (docs/REPRODUCTIONS.md, "La Ragione 2024": what moves the disagreement).

    python bench/lara_rho_scan.py STOP.h5
"""

import sys
import time

from openmm_gran.files.state_file import load_state
from probes.strain_probes import strain_campaign

st = load_state(sys.argv[1])
for rho in (1e-6, 1e-5, 1e-4):
    c0 = time.process_time()
    c = strain_campaign(st, [110.0, 120.0, 130.0, 140.0, 150.0, 160.0], rho)
    print(
        rho,
        f"minW2 {c['min_normalized_w2']:.4f} at {c['min_direction_deg']:g}",
        [round(p["normalized_second_order_work"], 4) for p in c["probes"]],
        "steps",
        [p["steps"] for p in c["probes"]],
        f"drift {c['drift_ratio']:.3g}",
        f"asym {c['asymmetry_ratio']:.3g}",
        f"resid {c['fit_residual']:.3g}",
        f"cpu {time.process_time() - c0:.1f}",
        flush=True,
    )
