"""The reproduction ``disks-kappa`` (protocols.reproductions.disks, docs/REPRODUCTIONS.md
section 8): the static σ12 and unloading probes against the moduli of the network, the
quantities of constructed points, the plan; slow: the chain at the tiny size."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from openmm_gran.files.state_file import save_state
from protocols import reproduce
from protocols.reproductions import disks as rd

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def disk_state(tmp_path_factory):
    from protocols.assemble import assemble
    from protocols.common import Tolerances

    kn = 1e5
    state, _ = assemble(
        "C",
        40,
        kn / 1e4,
        seed=3,
        platform="Numba",
        inertial_number=1e-2,
        tol=Tolerances.fast(),
        dimension=2,
        normal_stiffness=kn,
        polydispersity=0.3,
        density=1.0,
    )
    path = tmp_path_factory.mktemp("disks") / "C.h5"
    save_state(state, path)
    return path


def test_static_probes_elastic_part_is_the_compliance_of_the_network(disk_state):
    from openmm_gran.files.state_file import load_state
    from probes.moduli import compute_moduli
    from probes.network import contact_network
    from probes.stress_probes import StressProbe

    net = contact_network(load_state(str(disk_state)))
    C = np.asarray(compute_moduli(net)["C"], float)
    s1 = net.stress()[0, 0]
    r = StressProbe(net, shear_free=True).solve([0.0, 0.0, 4e-3 * s1])
    np.testing.assert_allclose(
        r["elastic_strain"], np.linalg.solve(C, [0, 0, 4e-3 * s1]), rtol=1e-6, atol=1e-15
    )
    out = rd.static_probes(disk_state, [4e-3])
    assert len(out["shear"]) == 2 and len(out["unloading"]) == 1
    assert all(np.isfinite(out["shear"])) and all(v >= 0 for v in out["shear"])
    # ratio of plastic to elastic: the same as from the probe's own outputs
    assert out["shear"][0] == pytest.approx(
        np.linalg.norm(r["plastic_strain"]) / np.linalg.norm(r["elastic_strain"]), rel=1e-9
    )


def test_static_probes_without_sliding_are_elastic(disk_state, tmp_path):
    from openmm_gran.files.state_file import load_state

    s = load_state(str(disk_state))
    import dataclasses

    s.contact_model = dataclasses.replace(s.contact_model, friction=100.0)
    p = tmp_path / "rough.h5"
    save_state(s, p)
    out = rd.static_probes(p, [4e-3])
    assert out["sliding_candidates"] == 0
    assert max(out["shear"] + out["unloading"]) < 1e-6


def _pt(kappa, zeta, angle, shear, unloading, seed=1):
    return dict(
        kappa=kappa,
        seed=seed,
        tag=f"C2-k{kappa:g}-s{seed}-N40",
        zeta=zeta,
        xi_angle_to_theory_deg=angle,
        plastic_modulus=25.0,
        sigma_1=10.0,
        eps_axial=1e-3 * 1e4 / kappa,
        q_over_p=zeta - 1,
        static=dict(shear=shear, unloading=unloading, sliding_candidates=5),
    )


def test_quantities_of_constructed_points():
    rows = [
        _pt(1e3, 1.8, 4.0, [0.5, 0.7], [0.01]),
        _pt(1e4, 1.8, 6.0, [0.2, 0.01], [0.0]),
        _pt(1e4, 1.2, 50.0, [0.3, 0.3], [0.2]),
    ]
    q = rd.quantities(rows, 1.8)
    assert q["xi_angle"]["mean"] == pytest.approx(5.0) and q["xi_angle"]["verdict"] == "agrees"
    assert set(q["xi_angle"]["per_kappa"]) == {"1000", "10000"}
    assert q["EP"]["mean"] == pytest.approx(2.5)
    assert q["shear_plastic"]["mean"] == pytest.approx(5 / 6)  # one of 6 is elastic
    assert q["shear_plastic"]["verdict"] == "disagrees"
    assert q["unloading_plastic"]["mean"] == pytest.approx(1 / 3)


@pytest.mark.parametrize("size", ["tiny", "small", "full"])
def test_specs_plan(size):
    spec = reproduce.load_spec(reproduce.spec_path(rd.NAME, size), rd.NAME)
    steps = rd.plan(spec)
    per = len(spec["reproduction"]["seeds"]) * len(spec["disks"]["kappas"])
    assert len(steps) == 2 * per
    assert all("/work" not in s.display() and "/tmp" not in s.display() for s in steps)


def test_bad_kappas_are_refused(tmp_path, capsys):
    text = (
        reproduce.spec_path(rd.NAME, "tiny")
        .read_text()
        .replace("kappas = [1e3, 1e4]", "kappas = [-1e3]")
    )
    p = tmp_path / "bad.toml"
    p.write_text(text)
    rc = reproduce.main([rd.NAME, "--out", str(tmp_path / "o"), "--spec", str(p), "--list"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "kappas" in err[0]


@pytest.mark.slow
def test_chain_at_tiny_size(tmp_path):
    env = dict(
        os.environ,
        PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
        OPENMM_GRAN_THREADS="1",
        NUMBA_NUM_THREADS="1",
    )
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "protocols.reproduce",
            rd.NAME,
            "--out",
            str(tmp_path),
            "--size",
            "tiny",
            "--quiet",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads((tmp_path / rd.NAME / f"{rd.NAME}.json").read_text())
    assert {"xi_angle", "shear_plastic", "unloading_plastic"} <= set(res["quantities"])
    assert (tmp_path / rd.NAME / f"{rd.NAME}.png").stat().st_size < 150_000


def test_static_probes_without_candidates_are_not_a_verdict():
    rows = [_pt(1e3, 1.8, 4.0, [0.0, 0.0], [0.0])]
    rows[0]["static"]["sliding_candidates"] = 0
    q = rd.quantities(rows, 1.8)
    assert q["shear_plastic"]["verdict"].startswith("not measurable")
