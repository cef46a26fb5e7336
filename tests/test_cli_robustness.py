"""The command lines on bad input (issue 26): damaged state files, unknown contact-model
attributes.

Every check runs before any simulation (or on a tiny one), so the module takes seconds.
"""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from helpers import data_file

from openmm_gran.io import load_state, save_state
from openmm_gran.state import ContactModel, Materials, State, StateError

REPO = Path(__file__).resolve().parents[1]
KN = 1e5            # N/m, the 2D linear law
R = 5e-4            # m


def cli(*argv, cwd=None, timeout=120):
    """Run ``python -m MODULE ARGS`` with this checkout first on the path."""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               OPENMM_GRAN_THREADS="1", NUMBA_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", *map(str, argv)], capture_output=True,
                          text=True, env=env, cwd=cwd, timeout=timeout)


def one_line_error(p, *words):
    """Exit status 2, one line on stderr naming ``words``, no traceback."""
    err = p.stderr.strip()
    assert p.returncode == 2, (p.returncode, p.stderr[-2000:])
    assert "Traceback" not in p.stderr, p.stderr[-2000:]
    assert len(err.splitlines()) == 1, err
    for w in words:
        assert w in err, (w, err)
    return err


def triangular_disks(nx=6, ny=6, overlap=1e-3, friction=0.3, tangential="linear"):
    """Equal disks of radius R on a triangular lattice, nearest neighbours overlapping by
    ``overlap`` x 2R, in an orthorhombic periodic cell (ny even): the 2D crystal whose
    bulk modulus with central springs K_N is sqrt(3) K_N / 2 (a Bravais lattice: no
    non-affine relaxation)."""
    l = 2 * R * (1 - overlap)
    h = l * math.sqrt(3) / 2
    x = np.array([[(i + 0.5 * (j % 2) + 0.25) * l, (j + 0.5) * h]
                  for j in range(ny) for i in range(nx)])
    cm = ContactModel.linear(KN, friction=friction)
    cm.tangential = tangential
    return State(radius=np.full(len(x), R), position=x, cell=np.diag([nx * l, ny * h]),
                 materials=Materials.disks(1.0), contact_model=cm, dimension=2)


@pytest.fixture(scope="module")
def disks(tmp_path_factory):
    path = tmp_path_factory.mktemp("disks") / "C2.h5"
    save_state(triangular_disks(), path)
    return path


# ================================================================ item 4: damaged files
def _state_with_trajectory(path):
    """dense_500 with a 3-frame /trajectory (TrajectoryWriter)."""
    from openmm_gran.trajectory import TrajectoryWriter

    s = load_state(data_file("dense_500.h5"))
    save_state(s, path)
    w = TrajectoryWriter(str(path), s.n, 10, 1e-6, contacts=False)
    for k in range(3):
        w.append(k * 1e-5, s.position, s.velocity, s.angular_velocity, None, step=10 * k)
    w.close()
    return s


def _overwrite(path, item, nbytes=4000):
    """Overwrite ``nbytes`` bytes from the object header of ``item`` (mid-file)."""
    with h5py.File(path, "r") as f:
        addr = h5py.h5o.get_info(f[item].id).addr
    assert 0 < addr < os.path.getsize(path)
    with open(path, "r+b") as f:
        f.seek(addr)
        f.write(bytes(range(256)) * (nbytes // 256) + b"\xff" * (nbytes % 256))


@pytest.fixture(scope="module")
def damaged(tmp_path_factory):
    d = tmp_path_factory.mktemp("damaged")
    state_hit, traj_hit = d / "state_hit.h5", d / "traj_hit.h5"
    _state_with_trajectory(state_hit)
    _state_with_trajectory(traj_hit)
    _overwrite(state_hit, "grains/position")
    _overwrite(traj_hit, "trajectory")
    return state_hit, traj_hit


def test_damaged_state_is_one_line_error_in_load_state(damaged):
    state_hit, _ = damaged
    with pytest.raises(StateError) as e:
        load_state(state_hit)
    msg = str(e.value)
    assert str(state_hit) in msg and "damaged" in msg and "\n" not in msg


@pytest.mark.parametrize("argv", [
    ["openmm_gran", "info", "{f}"],
    ["openmm_gran", "run", "{f}", "--out", "{d}/out.h5", "--steps", "10"],
    ["openmm_gran", "export", "{f}", "--format", "extxyz", "--out", "{d}/x.xyz"],
    ["protocols.triaxial", "{f}", "--axial-strain", "0.001", "--out", "{d}/t.h5", "--table",
     "{d}/t.csv"],
    ["probes.moduli", "{f}"],
], ids=["info", "run", "export", "triaxial", "moduli"])
def test_damaged_state_file_commands(damaged, tmp_path, argv):
    f = damaged[0]
    p = cli(*[a.format(f=f, d=tmp_path) for a in argv], cwd=tmp_path)
    one_line_error(p, f.name)
    assert sorted(os.listdir(tmp_path)) == []      # nothing written


def test_damaged_trajectory(damaged, tmp_path):
    _, f = damaged
    # the state itself is intact: info reads it; export of the frames names the file
    p = cli("openmm_gran", "info", f, "--json")
    assert p.returncode == 0, p.stderr
    p = cli("openmm_gran", "export", f, "--format", "extxyz", "--out", tmp_path / "x.xyz")
    one_line_error(p, f.name, "trajectory")
    assert not (tmp_path / "x.xyz").exists()


def test_study_out_is_a_file(tmp_path):
    out = tmp_path / "results.txt"
    out.write_text("mine\n")
    p = cli("protocols.study", tmp_path / "spec.toml", "--out", out)
    one_line_error(p, "results.txt", "is a file")
    assert out.read_text() == "mine\n"


# ================================================================ item 8: unknown model
def _with_model_attrs(src, dst, **attrs):
    s = load_state(src)
    save_state(s, dst)
    with h5py.File(dst, "a") as f:
        for k, v in attrs.items():
            f["contact_model"].attrs[k] = v


def test_unknown_contact_model_attributes_are_refused(tmp_path):
    path = tmp_path / "rolling.h5"
    _with_model_attrs(data_file("dense_500.h5"), path, rolling="sds",
                      rolling_stiffness=1e3, rolling_damping=0.1, rolling_friction=0.05)
    with pytest.raises(StateError) as e:
        load_state(path)
    for name in ("rolling", "rolling_stiffness", "rolling_damping", "rolling_friction"):
        assert name in str(e.value)
    p = cli("openmm_gran", "info", path)
    one_line_error(p, "rolling_stiffness", "/contact_model")


@pytest.mark.parametrize("key,value", [("normal", "jkr"), ("tangential", "mindlin-deresiewicz"),
                                       ("cohesion", "van_der_waals"), ("tangential", "")])
def test_unknown_sub_model_names_are_refused(tmp_path, key, value):
    path = tmp_path / "m.h5"
    _with_model_attrs(data_file("dense_500.h5"), path, **{key: value})
    with pytest.raises(StateError, match=f"attribute {key} of /contact_model is {value!r}"):
        load_state(path, validate=False)


def test_every_written_model_still_reads(tmp_path):
    """The files the code writes (3D Hertz-Mindlin, capillary, 2D linear) and the data/
    files keep loading, with the model they were written with."""
    for name in ("dense_500.h5", "dense_4000.h5", "dense_32000.h5"):
        assert load_state(data_file(name), validate=False).contact_model.tangential == "mindlin"
    s = load_state(data_file("dense_500.h5"))
    models = [ContactModel(0.3, 0.5, "mindlin"),
              ContactModel(0.3, 0.5, "linear", cohesion="capillary", surface_tension=0.07,
                           contact_angle=0.1, bridge_volume=1e-12, tangential_ratio=0.5),
              ContactModel(0.0, 0.0, "none")]
    for k, cm in enumerate(models):
        s.contact_model = cm
        save_state(s, tmp_path / f"{k}.h5")
        assert load_state(tmp_path / f"{k}.h5").contact_model == cm
    d = triangular_disks()
    save_state(d, tmp_path / "2d.h5")
    assert load_state(tmp_path / "2d.h5").contact_model == d.contact_model
