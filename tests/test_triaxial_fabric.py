"""The fabric columns of the triaxial table (``--fabric``): c2 = <n_a²> - 1/3 and the force
anisotropy f2 of the backbone contacts ([Roux-review] Eqs. 16, 19), against the same
quantities computed in the test from the saved state, on both loading paths."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from openmm_gran.analysis import measures
from openmm_gran.files.state_file import load_state, save_state
from protocols import common
from protocols.assemble import assemble
from protocols.common import Tolerances
from protocols.triaxial import (
    CP_COLUMNS,
    FABRIC_COLUMNS,
    TABLE_COLUMNS,
    _saved_rows,
    _table_dump,
    columns_for,
)

FAST = ["--platform", "Numba", "--quiet", "--stress-tol", "1e-2", "--force-tol", "1e-2"]
FAST += ["--kinetic-tol", "1e-4"]


@pytest.fixture(scope="module")
def frictionless(tmp_path_factory):
    tol = Tolerances.fast()
    state, _ = assemble("A", 150, 1e5, seed=5, platform="Numba", inertial_number=1e-2, tol=tol)
    path = tmp_path_factory.mktemp("fabric") / "A0.h5"
    save_state(common.with_contact_model(state, 0.0), path)
    return path


def _run(args):
    r = subprocess.run(
        [sys.executable, "-m", "protocols.triaxial", *map(str, args), *FAST],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    return r


def _fabric_by_hand(state, axis=2):
    """c2 and f2 of the backbone contacts of ``state``, from the contact geometry."""
    net = measures.contact_network(state)
    frictionless = state.contact_model.friction == 0.0
    _, keep = measures.backbone(net.pairs, state.n, frictionless, dimension=3)
    n = np.asarray(net.normal)[keep]
    fn = np.asarray(net.normal_force)[keep]
    c2 = float(np.mean(n[:, axis] ** 2) - 1.0 / 3.0)
    return c2, measures.force_anisotropy(n, fn, axis)


def test_columns_only_with_the_flag():
    assert columns_for(False) == TABLE_COLUMNS
    assert columns_for(True) == TABLE_COLUMNS + CP_COLUMNS
    assert columns_for(False, True) == TABLE_COLUMNS + FABRIC_COLUMNS
    assert columns_for(True, True) == TABLE_COLUMNS + CP_COLUMNS + FABRIC_COLUMNS


def test_checkpoint_table_keeps_the_fabric_columns():
    width = len(columns_for(False, True))
    rows = [[float(k + c) for c in range(width)] for k in range(3)]
    for r in rows:
        for c in ("step", "segment", "stop"):
            r[TABLE_COLUMNS.index(c)] = int(r[TABLE_COLUMNS.index(c)])
    back = _saved_rows(_table_dump(rows))
    assert back == rows and all(len(r) == width for r in back)


def test_stress_controlled_fabric_matches_the_final_state(frictionless, tmp_path):
    out, csv = tmp_path / "sc.h5", tmp_path / "sc.csv"
    _run(
        [frictionless, "--stress-controlled", "--max-stress-ratio", "0.1"]
        + ["--stress-ratio-step", "0.05", "--fabric", "--out", out, "--table", csv]
    )
    cols, data = common.read_csv(csv)
    assert cols == columns_for(False, True)
    t = {c: data[:, k] for k, c in enumerate(cols)}
    assert np.all(t["stop"] == 1)
    c2, f2 = _fabric_by_hand(load_state(out))
    np.testing.assert_allclose(t["c2"][-1], c2, rtol=1e-6, atol=1e-9)
    # the engine's normal forces include the viscous part (small at equilibrium); the
    # state's network has the elastic ones only
    np.testing.assert_allclose(t["f2"][-1], f2, rtol=1e-2, atol=1e-4)
    # an isotropic start: the fabric moments are those of a few hundred random normals
    assert abs(t["c2"][0]) < 0.05
    # the axial load orients the forces first: f2 grows with q/p
    assert t["f2"][-1] > t["f2"][0]


def test_strain_controlled_fabric_columns(frictionless, tmp_path):
    out, csv = tmp_path / "tx.h5", tmp_path / "tx.csv"
    _run(
        [frictionless, "--lateral-stress", "1e5", "--axial-strain", "0.002"]
        + ["--inertial-number", "1e-3", "--row-strain", "5e-4", "--fabric"]
        + ["--out", out, "--table", csv]
    )
    cols, data = common.read_csv(csv)
    assert cols == columns_for(False, True)
    t = {c: data[:, k] for k, c in enumerate(cols)}
    assert np.all(np.isfinite(t["c2"])) and np.all(np.isfinite(t["f2"]))
    c2, f2 = _fabric_by_hand(load_state(out))
    np.testing.assert_allclose(t["c2"][-1], c2, rtol=1e-6, atol=1e-9)
    # the engine's normal forces include the viscous part (small at equilibrium); the
    # state's network has the elastic ones only
    np.testing.assert_allclose(t["f2"][-1], f2, rtol=5e-2)  # while straining: more viscous
