#!/usr/bin/env bash
# The release check (issue 25): the built wheel, installed in a fresh venv outside the
# repository, runs `gran example` and `python -m openmm_gran.bench --sizes 500`.
#
#   bash bench/wheel_check.sh            # venv with --system-site-packages (no downloads
#                                        # of numpy, scipy, numba, h5py, openmm, ...)
#   WHEEL_CHECK_VENV=plain bash bench/wheel_check.sh   # a bare venv: pip installs the
#                                        # dependencies too (pip's cache, the index)
#   PYTHON=python3.12 bash bench/wheel_check.sh        # the interpreter of the venv
#
# Steps: copy the source (the files git tracks or would track: no build/, no egg-info, no
# stale files) into a temporary directory, build the wheel there, check its contents against
# the source (every module of openmm_gran, probes, protocols; benchdata/*.h5 byte-equal),
# make the venv, install the wheel, then from an empty directory: check that every module
# imports from the venv's site-packages (an editable install of this project in the system
# site-packages must not supply any of them), run `gran --version`, a short `gran example`
# and a short `python -m openmm_gran.bench --sizes 500`, and check their outputs and that the
# benchmark's state is the one shipped in the wheel. Prints the seconds of each step; removes
# its temporary directory (kept with WHEEL_CHECK_KEEP=1).
set -euo pipefail

REPO=$(cd "$(dirname "$0")/.." && pwd -P)
PY=${PYTHON:-python3}
VENV_KIND=${WHEEL_CHECK_VENV:-system}
case "$VENV_KIND" in system|plain) ;; *)
  echo "wheel_check: WHEEL_CHECK_VENV must be system or plain, got $VENV_KIND" >&2; exit 2;;
esac

WORK=$(cd "$(mktemp -d -t gran-wheel-check.XXXXXX)" && pwd -P)
cleanup() {
  if [[ "${WHEEL_CHECK_KEEP:-0}" == 1 ]]; then echo "wheel_check: kept $WORK"
  else rm -rf "$WORK"; fi
}
trap cleanup EXIT
case "$WORK/" in "$REPO"/*)
  echo "wheel_check: the temporary directory $WORK is inside the repository" >&2; exit 2;;
esac
SRC=$WORK/src DIST=$WORK/dist VENV=$WORK/venv RUN=$WORK/run LOGS=$WORK/logs
mkdir -p "$SRC" "$DIST" "$RUN" "$LOGS"

TIMES=()
# step NAME COMMAND...: run COMMAND, its output in LOGS/NAME.log (the tail printed on failure)
step() {
  local name=$1; shift
  local t0=$EPOCHREALTIME rc=0
  # set -e again inside the subshell (set +e around it only to catch its status), so that a
  # failing command fails its step
  set +e
  ( set -e; "$@" ) >"$LOGS/$name.log" 2>&1
  rc=$?
  set -e
  local dt
  dt=$(awk -v a="$t0" -v b="$EPOCHREALTIME" 'BEGIN { printf "%.1f", b - a }')
  TIMES+=("$(printf '%-10s %7s s' "$name" "$dt")")
  if (( rc != 0 )); then
    echo "wheel_check: step $name failed (exit $rc) after $dt s; the end of its output:" >&2
    tail -c 4000 "$LOGS/$name.log" | tr '\r' '\n' | tail -n 40 >&2
    exit 1
  fi
  echo "wheel_check: $name ok ($dt s)"
}

copy_source() {
  if git -C "$REPO" rev-parse --is-inside-work-tree >/dev/null 2>&1; then
    # tracked and untracked-but-not-ignored files that exist (a deleted file is not copied)
    (cd "$REPO" && git ls-files -z --cached --others --exclude-standard \
      | "$PY" -c 'import os, sys
names = [n for n in sys.stdin.buffer.read().split(b"\0") if n and os.path.isfile(n)]
sys.stdout.buffer.write(b"\0".join(names))' \
      | tar --null -T - -cf -) | tar -xf - -C "$SRC"
  else
    (cd "$REPO" && tar --exclude=./build --exclude='*.egg-info' --exclude=./.git -cf - .) \
      | tar -xf - -C "$SRC"
  fi
}

build_wheel() {
  # no download where the interpreter's setuptools can build it (pyproject: setuptools>=77);
  # else an isolated build (python -m build, else pip), which fetches setuptools
  if "$PY" -c 'import setuptools, sys
sys.exit(int(setuptools.__version__.split(".")[0]) < 77)' 2>/dev/null; then
    echo "build: pip wheel --no-build-isolation (setuptools of $PY)"
    (cd "$SRC" && "$PY" -m pip wheel --no-deps --no-build-isolation -w "$DIST" .)
  elif "$PY" -c 'import build' 2>/dev/null; then
    echo "build: python -m build --wheel (isolated: $PY's setuptools is older than 77)"
    "$PY" -m build --wheel --outdir "$DIST" "$SRC"
  else
    echo "build: pip wheel (isolated: $PY's setuptools is older than 77)"
    (cd "$SRC" && "$PY" -m pip wheel --no-deps -w "$DIST" .)
  fi
  ls "$DIST"/openmm_gran-*.whl
}

check_wheel() {
  "$PY" - "$SRC" "$DIST"/openmm_gran-*.whl <<'EOF'
import sys, zipfile
from pathlib import Path
src, whl = Path(sys.argv[1]), sys.argv[2]
z = zipfile.ZipFile(whl)
names = set(z.namelist())
want = {p.relative_to(src).as_posix() for top in ("openmm_gran", "probes", "protocols")
        for p in (src / top).rglob("*.py")}
missing = sorted(want - names)
assert not missing, f"modules of the source missing from the wheel: {missing}"
data = sorted(p.relative_to(src).as_posix() for p in (src / "openmm_gran/benchdata").glob("*.h5"))
assert data, "no openmm_gran/benchdata/*.h5 in the source"
for name in data:
    assert name in names, f"{name} missing from the wheel"
    assert z.read(name) == (src / name).read_bytes(), f"{name} differs from the source"
stale = sorted(n for n in names if n.endswith(".py") and n not in want
               and not n.split("/")[0].endswith(".dist-info"))
assert not stale, f"modules in the wheel that the source lacks: {stale}"
print(f"{whl}: {len(want)} modules, package data {data}")
EOF
}

# without its own pip where the interpreter's pip can install into it (pip >= 22.3: --python):
# bootstrapping pip into a venv takes longer than the rest of the install
if "$PY" -m pip --help 2>/dev/null | grep -q -- '--python '; then
  VENV_OPTS=(--without-pip) PIP=("$PY" -m pip --python "$VENV/bin/python")
else
  VENV_OPTS=() PIP=("$VENV/bin/python" -m pip)
fi
[[ "$VENV_KIND" == system ]] && VENV_OPTS+=(--system-site-packages)
make_venv() {
  "$PY" -m venv "${VENV_OPTS[@]}" "$VENV"
}

install_wheel() {
  if [[ "$VENV_KIND" == system ]]; then
    "${PIP[@]}" install --no-deps "$DIST"/openmm_gran-*.whl
  else
    "${PIP[@]}" install "$DIST"/openmm_gran-*.whl
  fi
}

# every module of the three packages imported from the empty directory; each loaded module of
# theirs must come from the venv's site-packages (an editable install's meta-path finder in
# the system site-packages would otherwise supply a module the wheel lacks)
check_imports() {
  (cd "$RUN" && "$VENV/bin/python" - <<'EOF'
import importlib, pkgutil, sys, sysconfig, warnings
from pathlib import Path
site = Path(sysconfig.get_paths()["purelib"]).resolve()
tops = ("openmm_gran", "probes", "protocols")
import openmm_gran
print("openmm_gran", openmm_gran.__version__, "from", openmm_gran.__file__)
warnings.simplefilter("ignore", DeprecationWarning)
count = 0
for top in tops:
    pkg = importlib.import_module(top)
    for info in pkgutil.walk_packages(pkg.__path__, top + "."):
        importlib.import_module(info.name)
        count += 1
outside = sorted(f"{name}: {getattr(m, '__file__', None)}" for name, m in sys.modules.items()
                 if name.split(".")[0] in tops and getattr(m, "__file__", None)
                 and site not in Path(m.__file__).resolve().parents)
assert not outside, f"modules imported from outside {site}: {outside}"
print(f"{count} modules imported, all from {site}")
EOF
  )
}

gran_version() {
  (cd "$RUN" && "$VENV/bin/gran" --version) | tee "$RUN/version.txt"
  local want
  want=$("$VENV/bin/python" -c 'import openmm_gran; print(openmm_gran.__version__)')
  [[ "$(cat "$RUN/version.txt")" == "gran (openmm-gran) $want" ]]
}

# 100 grains and a 10 times larger inertial number than the default: tens of seconds
gran_example() {
  (cd "$RUN" && "$VENV/bin/gran" example --grains 100 --inertial-number 0.1 --out ex)
  test -s "$RUN/ex/example.h5" && test -s "$RUN/ex/example.rrd"
  (cd "$RUN" && "$VENV/bin/python" -c 'from openmm_gran import load_state
s = load_state("ex/example.h5"); assert s.n == 100, s.n; print("ex/example.h5:", s.n, "grains")')
}

bench_500() {
  (cd "$RUN" && "$VENV/bin/python" -m openmm_gran.bench --sizes 500 --seconds 1 \
    --lammps none --json bench.json)
  (cd "$RUN" && "$VENV/bin/python" - <<'EOF'
import json, sysconfig
from pathlib import Path
from openmm_gran import bench
site = Path(sysconfig.get_paths()["purelib"]).resolve()
results = json.loads(Path("bench.json").read_text())["results"]
assert [r["grains"] for r in results] == [500], results
assert results[0]["particle_steps_per_second"] > 0
# the state timed is the one shipped in the wheel: no data/ beside the installed package
used = bench.state_file(500)
assert not bench.REPO_DATA.exists(), bench.REPO_DATA
assert used == bench.PACKAGE_DATA / "dense_500.h5" and site in used.resolve().parents, used
print("bench.json: N = 500 timed from", used)
EOF
  )
}

echo "wheel_check: $REPO, venv: $VENV_KIND, python: $("$PY" -c 'import sys; print(sys.executable)')"
T_ALL=$EPOCHREALTIME
step copy copy_source
step build build_wheel
step contents check_wheel
step venv make_venv
step install install_wheel
step imports check_imports
step version gran_version
step example gran_example
step bench bench_500
echo "wheel_check: passed; seconds per step:"
printf '  %s\n' "${TIMES[@]}"
awk -v a="$T_ALL" -v b="$EPOCHREALTIME" 'BEGIN { printf "  %-10s %7.1f s\n", "total", b - a }'
