#!/usr/bin/env bash
# One-call GPU check for a lent device machine (no network; Python 3.12, CUDA 13 driver,
# numba, scipy, h5py present). In one call of at most 10 minutes it
#   1. installs the carried wheels (bench/wheels/, git-ignored) into a venv with
#      --no-index: openmm 8.6.1 (cp312, manylinux_2_34), openmm-cuda-13, pytest and its deps;
#   2. checks that the engine imports without pyamg, rerun-sdk, dask (absent there);
#   3. runs the CUDA agreement tests in double precision (OPENMM_GRAN_TEST_PLATFORMS=CUDA);
#   4. runs the throughput benchmark on CUDA at N = 32,000 and ~1e6 (tiled), with GPU and
#      host memory and a timed list rebuild, and the Numba baseline with all cores (same call).
# Results go to ${OUT:-gpu_out}/ (tests_cuda.txt, bench_gpu.json, bench_gpu.txt).
#
# Prepare the wheels on a machine with network (about 19 MB):
#   pip download --only-binary=:all: --python-version 3.12 --platform manylinux_2_34_x86_64 \
#       --no-deps openmm==8.6.1 openmm-cuda-13 -d bench/wheels
#   pip download --only-binary=:all: --python-version 3.12 --platform manylinux_2_34_x86_64 \
#       pytest -d bench/wheels
# then carry bench/wheels with the working tree (device `run`: carry ["bench/wheels"]).
#
# Environment: OUT (results), VENV (default ${TMPDIR:-/tmp}/gran-gpu-venv), SECONDS_PER_CASE
# (default 10), TILE (default 1000000), PLATFORMS (default CUDA), STEPS_ONLY=1 skips the tests.
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-gpu_out}
VENV=${VENV:-${TMPDIR:-/tmp}/gran-gpu-venv}
SECS=${SECONDS_PER_CASE:-10}
TILE=${TILE:-1000000}
PLATFORMS=${PLATFORMS:-CUDA}
mkdir -p "$OUT"
log() { echo "== $(date +%T) $*" | tee -a "$OUT/gpu_check.log"; }

log "uptime: $(uptime)"
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version \
    --format=csv | tee "$OUT/gpu.txt"

log "install the carried wheels (no network)"
ls bench/wheels/*.whl >/dev/null 2>&1 || { echo "no wheels in bench/wheels/ (see the header)"; exit 2; }
python3 -m venv --system-site-packages "$VENV" || exit 2
PY="$VENV/bin/python"
"$PY" -m pip install -q --no-index --find-links bench/wheels openmm==8.6.1 openmm-cuda-13 \
    $("$PY" -c "import pytest" 2>/dev/null || echo pytest) 2>&1 | tail -3
"$PY" -m openmm.testInstallation 2>&1 | tee "$OUT/openmm_install.txt" | tail -8
export PYTHONPATH=$PWD

log "engine import path without pyamg, rerun, dask"
"$PY" - <<'EOF' 2>&1 | tee "$OUT/imports.txt"
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("pyamg", "rerun", "dask", "distributed"):
            raise ImportError(f"{name} blocked (not on the device machines)")
sys.meta_path.insert(0, Block())
import openmm_gran, openmm_gran.engine.simulation, openmm_gran.bench, openmm_gran.engine.backends.openmm_backend
print("engine imports without pyamg/rerun/dask: ok")
EOF

if [ "${STEPS_ONLY:-0}" != 1 ]; then
    log "CUDA agreement tests (double precision)"
    OPENMM_GRAN_TEST_PLATFORMS=CUDA timeout 240 "$PY" -m pytest -q -p no:cacheprovider \
        tests/test_openmm_backend.py tests/test_backends_agree.py -k "CUDA" 2>&1 \
        | tee "$OUT/tests_cuda.txt" | tail -5
fi

log "throughput: $PLATFORMS and Numba ($(nproc) threads), N = 32000 and ~$TILE (tiled)"
timeout 330 "$PY" -m openmm_gran.bench --platforms "$PLATFORMS,Numba" --sizes 32000 \
    --tile "$TILE" --seconds "$SECS" --threads "$(nproc)" --lammps none \
    --json "$OUT/bench_gpu.json" 2>&1 | tee "$OUT/bench_gpu.txt"
log "done"
