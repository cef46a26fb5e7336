"""# A small study on Dask, then the same on a SLURM cluster

A *study* is a campaign of runs described by a TOML spec: every combination of its
recipes, pressures and seeds is assembled, and each state goes through the protocols
and probes the spec names. Each run is a task on dask.distributed, cached under
`DIR/tasks/KEY/`: running the command again recomputes nothing, and changing one
parameter recomputes only what depends on it (docs/STUDIES.md, docs/FORMATS.md §3).

Size: recipe A, 40 grains, 2 seeds, the moduli of each state; one Dask worker. The
shipped specs of `studies/` are the real ones. A sample this small and monodisperse can
crystallise (when this tutorial was written, one of two 40-grain samples ended as a
perfect FCC crystal, Φ = 0.7408 and z = 12): the spec gives the diameters a spread of
±20 % (`polydispersity`), which prevents it.
"""

# %%
import csv
import json
import shlex
import subprocess
import sys
from pathlib import Path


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
# ## The spec
#
# SI units: the pressures in Pa. `tolerances = "fast"` relaxes the equilibrium criteria
# (relative stress error 1e-2, force ratio 1e-2, kinetic ratio 1e-4).
spec = """
[study]
name = "tutorial"
recipes = ["A"]
grains = 40
pressures = [1e5]
seeds = [1, 2]
inertial_number = 1e-2
platform = "Numba"
tolerances = "fast"

[assembly]
polydispersity = 0.2

[moduli]
"""
Path("tutorial.toml").write_text(spec)

# %%
# ## Run it on a local Dask cluster
#
# `--workers 1`: one worker process (the default is one per core). `results.csv` has
# one row per recipe, pressure and seed.
print(run("python -m protocols.study tutorial.toml --out study --workers 1 --quiet"))
rows = list(csv.DictReader(open("study/results.csv")))
for r in rows:
    print(
        f"recipe {r['recipe']}  P = {float(r['pressure']):.3g} Pa  seed {r['seed']}:  "
        f"Φ = {float(r['phi']):.4f}  z* = {float(r['z_star']):.3f}  "
        f"x0 = {float(r['x0']):.3f}  B = {float(r['bulk_modulus']):.4g} Pa  "
        f"G = {float(r['shear_modulus']):.4g} Pa  (Voigt {float(r['G_voigt']):.4g} Pa)"
    )
    assert float(r["phi"]) < 0.70, "a crystal: see the text above"
first = json.loads(Path("study/last_run.json").read_text())
print("computed:", first["computed"])

# %%
# Running the same command again recomputes nothing: every task is in the cache.
print(run("python -m protocols.study tutorial.toml --out study --workers 1 --quiet"))
again = json.loads(Path("study/last_run.json").read_text())
print("cached:", again["cached"], " computed:", again["computed"])
assert again["computed"] == []

# %%
# ## The same study on a SLURM cluster
#
# With [dask-jobqueue](https://jobqueue.dask.org), a Python session on the login node
# holds a cluster of SLURM jobs whose workers run the tasks; the study is pointed at its
# scheduler with `--scheduler`, and DIR must be on a file system the nodes share. The
# cluster is described here and its job script printed; nothing is submitted (no
# `cluster.scale`), so this runs without SLURM.
from dask_jobqueue import SLURMCluster  # noqa: E402

cluster = SLURMCluster(
    cores=16,
    processes=16,
    memory="64GB",
    walltime="24:00:00",
    queue="normal",  # your partition; account="..." if needed
    job_script_prologue=["export OPENMM_GRAN_THREADS=1 OMP_NUM_THREADS=1"],
)
print(cluster.job_script())
address = cluster.scheduler_address
cluster.close()

# %%
# Then, from the same session (or any shell that can reach the scheduler), with 4 nodes:
#
# ```python
# cluster.scale(jobs=4)          # 4 nodes x 16 worker processes, 1 thread each
# ```
#
# ```
# python -m protocols.study tutorial.toml --out /shared/tutorial --scheduler tcp://HOST:PORT
# ```
print(f"python -m protocols.study tutorial.toml --out /shared/tutorial --scheduler {address}")
