"""Release readiness: the one version (package, `gran --version`, pyproject, CITATION.cff,
CHANGELOG), the benchmark's states found without the repository's data/ (an installed
wheel), from any directory, and the built wheel itself in a fresh venv (bench/wheel_check.sh,
slow)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib

import openmm_gran
from openmm_gran import bench

ROOT = Path(__file__).resolve().parents[1]


def test_version_is_read_from_one_place():
    v = openmm_gran.__version__
    assert re.fullmatch(r"\d+\.\d+\.\d+([ab]\d+|rc\d+|\.dev\d+)?", v), v
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "version" not in meta["project"] and "version" in meta["project"]["dynamic"]
    assert meta["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "openmm_gran.__version__"}
    cff = (ROOT / "CITATION.cff").read_text()
    assert re.search(rf"^version: {re.escape(v)}$", cff, re.M), "CITATION.cff version"
    assert f"## [{v}]" in (ROOT / "CHANGELOG.md").read_text()


def test_gran_version_prints_the_package_version():
    out = subprocess.run(
        [sys.executable, "-m", "openmm_gran", "--version"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == f"gran (openmm-gran) {openmm_gran.__version__}"


def test_package_states_are_the_repository_states():
    """benchdata/ holds byte copies of data/: the benchmark times the same states either way."""
    shipped = sorted(p.name for p in bench.PACKAGE_DATA.glob("*.h5"))
    assert shipped == ["dense_4000.h5", "dense_500.h5"]
    for name in shipped:
        assert (bench.PACKAGE_DATA / name).read_bytes() == (ROOT / "data" / name).read_bytes()
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "benchdata/*.h5" in meta["tool"]["setuptools"]["package-data"]["openmm_gran"]


def test_state_lookup_without_the_repository(tmp_path, monkeypatch):
    monkeypatch.setattr(bench, "REPO_DATA", tmp_path / "no-data")
    assert bench.state_file(500) == bench.PACKAGE_DATA / "dense_500.h5"
    assert bench.state_file(32000) is None
    # an explicit --states directory is the only place looked at
    assert bench.state_file(500, str(tmp_path)) is None
    (tmp_path / "dense_500.h5").write_bytes(b"")
    assert bench.state_file(500, str(tmp_path)) == tmp_path / "dense_500.h5"
    monkeypatch.setattr(bench, "REPO_DATA", ROOT / "data")
    assert bench.state_file(32000) == ROOT / "data" / "dense_32000.h5"


def test_bench_runs_from_another_directory_without_data(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(bench, "REPO_DATA", tmp_path / "no-data")
    monkeypatch.chdir(tmp_path)
    rc = bench.main(["--sizes", "500,32000", "--seconds", "0.05", "--lammps", "none"])
    assert rc == 0
    d = json.loads((tmp_path / "bench.json").read_text())
    assert [r["grains"] for r in d["results"]] == [500]
    assert "dense_32000.h5 not found" in capsys.readouterr().err


def test_bench_refuses_bad_rounds_before_loading(tmp_path, monkeypatch):
    monkeypatch.setattr(bench, "_load_states", lambda *a: pytest.fail("states loaded"))
    with pytest.raises(SystemExit):
        bench.main(["--rounds", "0", "--json", str(tmp_path / "b.json")])


WHEEL_CHECK = ROOT / "bench" / "wheel_check.sh"


def test_wheel_check_script_parses():
    if shutil.which("bash") is None:
        pytest.skip("no bash")
    out = subprocess.run(["bash", "-n", str(WHEEL_CHECK)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


@pytest.mark.slow
def test_built_wheel_runs_in_a_fresh_venv(tmp_path):
    """Issue 25's Done-when: the wheel, installed in a fresh venv outside the repository, runs
    `gran example` and `python -m openmm_gran.bench --sizes 500` (minutes: the build, the
    venv and the Numba compilation of the fresh install; bench/wheel_check.sh)."""
    if shutil.which("bash") is None:
        pytest.skip("no bash")
    env = dict(os.environ, PYTHON=sys.executable, TMPDIR=str(tmp_path))
    env.pop("PYTHONPATH", None)
    out = subprocess.run(
        ["bash", str(WHEEL_CHECK)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=1800,
    )
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-4000:]
    assert "wheel_check: passed" in out.stdout
    for name in ("build", "install", "imports", "version", "example", "bench"):
        assert f"wheel_check: {name} ok" in out.stdout
    assert not list(tmp_path.glob("gran-wheel-check.*")), "temporaries left"
