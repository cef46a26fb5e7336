#!/usr/bin/env bash
# Reference runs of the refactors that must not change a number: one 300-grain assembly per
# recipe, a short triaxial test with stops and a reversal, `gran run` uninterrupted and
# checkpointed + killed + resumed, moduli and modes. Compare two output directories with
#   python bench/compare_runs.py DIR_BEFORE DIR_AFTER
# Usage: bash bench/reference_runs.sh OUTDIR   (about 10 minutes on one core)
set -euo pipefail
out=${1:?usage: reference_runs.sh OUTDIR}
mkdir -p "$out"
export OPENMM_GRAN_THREADS=1 NUMBA_NUM_THREADS=1
gran="python -m openmm_gran"
fast="--inertial-number 1e-2 --stress-tol 1e-2 --force-tol 1e-2 --kinetic-tol 1e-4 --quiet"
for r in A B C D L; do
  python -m protocols.assemble --recipe "$r" --grains 300 --pressure 1e4 --seed 1 \
    --max-steps 60000 $fast --out "$out/$r.h5" --table "$out/$r.csv" || echo "assemble $r: rc $?"
done
python -m protocols.assemble --dimension 2 --recipe A --grains 200 --kappa 1e4 --seed 1 \
  --max-steps 60000 $fast --out "$out/A2.h5" --table "$out/A2.csv" || echo "assemble A2: rc $?"
python -m protocols.triaxial "$out/A.h5" --lateral-stress 1e4 --axial-strain 0.004 \
  --stops 0.001,0.002 --reversals 0.003 $fast --max-steps 20000 \
  --out "$out/tx.h5" --table "$out/tx.csv" || echo "triaxial: rc $?"
$gran run data/dense_500.h5 --out "$out/run.h5" --steps 20000 --every 500 --rrd "$out/run.rrd"
# checkpointed, killed after its first checkpoint, resumed: the same bits as run.h5
( $gran run data/dense_500.h5 --out "$out/run_ck.h5" --steps 20000 --every 500 \
    --checkpoint-every 0 & pid=$!
  for i in $(seq 600); do [ -f "$out/run_ck.checkpoint/state.h5" ] && break; sleep 0.05; done
  sleep 0.5
  kill -9 $pid 2>/dev/null || true; wait $pid 2>/dev/null || true )
$gran run data/dense_500.h5 --out "$out/run_ck.h5" --steps 20000 --every 500 --checkpoint-every 0 --resume
$gran run data/dense_500.h5 --out "$out/run_tab.h5" --steps 2000 --every 500 --table "$out/run_tab.csv" 2>/dev/null || true
python -m probes.moduli data/dense_500.h5 --json > "$out/moduli.json"
python -m probes.modes data/dense_500.h5 --json --count 10 > "$out/modes.json"
python -m probes.moduli "$out/A2.h5" --json > "$out/moduli2.json" || true
