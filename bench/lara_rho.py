"""The strain probes of one realisation of a finished laragione-004 study again, with another
probe size rho (docs/REPRODUCTIONS.md, "La Ragione 2024": what moves the disagreement).

    python bench/lara_rho.py RHO OUT.json [STUDY_DIR] [SEED]

It runs protocols.studies.laragione.run_task on the cached stop states of STUDY_DIR (default
laragione-004) with [strain_probes] rho = RHO and prints the smallest W2 per stop."""

import json
import sys
from pathlib import Path

from protocols.studies.laragione import run_task
from protocols.studies.tasks import _probes, fluctuation_reference, json_ready
from protocols.study import build_tasks, load_spec

spec = load_spec("studies/laragione-004.toml")
tasks = build_tasks(spec)
d = Path(sys.argv[3] if len(sys.argv) > 3 else "laragione-004") / "tasks"
by = {t.name: t for t in tasks}
seed = int(sys.argv[4]) if len(sys.argv) > 4 else 1
t = [x for x in tasks if x.kind == "strain_probes" and x.seed == seed][0]
inputs = {r: str(d / by[n].key / f) for r, (n, f) in t.deps.items()}
params = dict(t.params, rho=float(sys.argv[1]))
res = run_task(params, inputs, Path("."), fluctuation_reference, _probes)
Path(sys.argv[2]).write_text(json.dumps(json_ready(res), indent=1))
m = res["measures"]
print("dem", m["dem_vanishing"], "model", m["model_vanishing"], m["model_direction_deg"])
for s in m["stops"]:
    print(
        round(s["gamma_over_theta0"], 3),
        s["min_w2"] and round(s["min_w2"], 4),
        s["min_w2_direction_deg"],
        s.get("asymmetry_ratio"),
        s.get("converged"),
    )
