"""End-to-end tests of protocols.assemble (recipes A-D) and the assemble command.

Small samples (150 grains, 100 kPa) at a *higher* inertial number than the quasistatic
default (I = 1e-2 instead of 1e-3) and the loose equilibrium criteria of the engine tests
(1e-2, 1e-2, 1e-4), so that the four recipes take ~1 min on one core. The orderings of
[Roux-lectures-2]/[Roux-review] (A denser and better coordinated than D; C nearly as dense as A with a much lower
z*) are large effects that survive these settings.
"""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from pngcheck import assert_png

from openmm_gran.io import load_state, save_state
from protocols.assemble import assemble
from protocols.common import Tolerances

N = 150
P = 1e5
I_TEST = 1e-2
TOL = Tolerances.fast()


@pytest.fixture(scope="module")
def packings(tmp_path_factory):
    d = tmp_path_factory.mktemp("packings")
    out = {}
    for recipe in "ABCD":
        state, m = assemble(recipe, N, P, seed=3, platform="Numba", inertial_number=I_TEST,
                            tol=TOL)
        path = d / f"{recipe}.h5"
        save_state(state, path)
        out[recipe] = (path, m)
    return out


def test_all_recipes_reach_the_target_stress_with_final_friction(packings):
    for recipe, (path, m) in packings.items():
        s = load_state(path)
        assert m["equilibrated"], recipe
        assert s.contact_model.friction == pytest.approx(0.3), recipe
        np.testing.assert_allclose(np.diag(s.extras["cell/stress"]), P, rtol=TOL.stress,
                                   err_msg=recipe)
        for key in ("phi", "z", "z_star", "x0", "kappa", "inertial_number", "friction",
                    "damping_ratio"):
            assert np.isfinite(s.extras[key]), (recipe, key)
        assert s.extras["phi"] == pytest.approx(s.solid_fraction)
        assert s.extras["inertial_number"] == pytest.approx(I_TEST)
        assert s.extras["damping_ratio"] == pytest.approx(0.5)
        assert s.extras["protocol"]["recipe"] == recipe
        dim = s.extras["dimensionless"]
        assert dim["kappa"] == pytest.approx((70e9 / (1 - 0.09) / P) ** (2 / 3), rel=2e-2)


def test_A_is_denser_and_better_coordinated_than_D(packings):
    a, d = packings["A"][1], packings["D"][1]
    assert a["phi"] > d["phi"] + 0.02, (a["phi"], d["phi"])
    assert a["z_star"] > d["z_star"] + 0.8, (a["z_star"], d["z_star"])
    assert a["z_star"] > 5.6
    assert a["x0"] < 0.05


def test_C_is_nearly_as_dense_as_A_with_a_much_lower_coordination(packings):
    a, c, d = packings["A"][1], packings["C"][1], packings["D"][1]
    assert abs(c["phi"] - a["phi"]) < 0.015, (c["phi"], a["phi"])
    assert c["phi"] > d["phi"] + 0.02
    assert c["z_star"] < a["z_star"] - 0.8, (c["z_star"], a["z_star"])
    assert c["x0"] > a["x0"]


def test_B_lies_between(packings):
    a, b, d = packings["A"][1], packings["B"][1], packings["D"][1]
    assert d["phi"] < b["phi"] < a["phi"] + 0.005
    assert b["z_star"] > d["z_star"] + 0.5


def test_assemble_command_writes_state_and_never_overwrites(tmp_path):
    out = tmp_path / "D.h5"
    cmd = [sys.executable, "-m", "protocols.assemble", "--recipe", "D", "--grains", "60",
           "--pressure", "1e5", "--out", str(out), "--seed", "1", "--platform", "Numba",
           "--inertial-number", "1e-2", "--stress-tol", "1e-2", "--force-tol", "1e-2",
           "--kinetic-tol", "1e-4", "--quiet", "--table", str(tmp_path / "D.csv"),
           "--plot", str(tmp_path / "D.png")]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert_png(tmp_path / "D.png")
    assert "Φ=" in r.stdout and "z*=" in r.stdout and "κ=" in r.stdout
    s = load_state(out)
    assert s.n == 60 and s.contact_model.friction == pytest.approx(0.3)
    assert not (tmp_path / "D.checkpoint.h5").exists()
    header = (tmp_path / "D.csv").read_text().splitlines()[0]
    assert header.split(",")[:5] == ["stage", "step", "time", "pressure", "phi"]
    before = out.read_bytes()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2
    assert "exists" in r.stderr and "Traceback" not in r.stderr
    assert out.read_bytes() == before


def test_bad_recipe_is_refused(tmp_path):
    out = tmp_path / "never.h5"
    r = subprocess.run([sys.executable, "-m", "protocols.assemble", "--recipe", "E",
                        "--grains", "10", "--pressure", "1e5", "--out", str(out)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "recipe" in r.stderr and not out.exists()


def test_recipe_L_wet_consolidation_then_dry(packings, tmp_path):
    """Recipe L at 150 grains: the wet packing (capillary bridges, P* = 1 at the target
    pressure) ends loose, cohesionless, at μ = 0.3 and the target stress; the capillary
    force follows from P* = P a²/F0; the loosest of the recipes' states here."""
    state, m = assemble("L", N, P, seed=3, platform="Numba", inertial_number=I_TEST, tol=TOL,
                        reduced_pressure=1.0, drying_steps=2)
    assert m["equilibrated"]
    cm = state.contact_model
    assert cm.cohesion == "none" and cm.friction == pytest.approx(0.3)
    assert "contacts/bridge_pairs" not in state.extras
    prot = state.extras["protocol"]
    a = 1e-3
    assert prot["capillary_force"] == pytest.approx(P * a * a / 1.0)
    assert prot["surface_tension"] == pytest.approx(P * a / np.pi)   # F0 = π a γ (θ = 0)
    assert prot["drying_steps"] == 2
    assert prot["consolidation_pressure"] == pytest.approx(P)
    assert prot["final_stage"] == "drying" and "unloading_pressures" not in prot
    np.testing.assert_allclose(np.diag(state.extras["cell/stress"]), P, rtol=TOL.stress)
    phis = {r: packings[r][1]["phi"] for r in "ABCD"}
    assert m["phi"] < min(phis.values()) + 0.005, (m["phi"], phis)
    assert m["phi"] < phis["A"] - 0.02
    assert m["z_star"] < packings["A"][1]["z_star"] - 0.8


def test_recipe_L_dried_at_high_pressure_then_uncompressed(tmp_path):
    """Recipe L with P_c = 4 P: wet stages at P_c (P* there, F0 = P_c a²/P*), menisci
    removed at P_c, the dry packing uncompressed in stages of at most a factor 2 (here
    P_c -> 2 P -> P), the time step that of P_c; /protocol says what was done."""
    log = []
    state, m = assemble("L", N, P, seed=3, platform="Numba", inertial_number=I_TEST, tol=TOL,
                        reduced_pressure=1.0, drying_steps=1, consolidation_pressure=4 * P,
                        log=log.append)
    assert m["equilibrated"]
    assert state.contact_model.cohesion == "none"
    stages = [s.split(":")[1] for s in log if s.startswith("L:") and "equilibri" in s]
    assert stages == ["consolidate", "dry1", "removal", "unload1", "final"], stages
    prot = state.extras["protocol"]
    assert prot["consolidation_pressure"] == pytest.approx(4 * P)
    assert prot["capillary_force"] == pytest.approx(4 * P * 1e-6)
    assert prot["final_stage"] == "unloading"
    np.testing.assert_allclose(prot["unloading_pressures"], [2 * P, P])
    from openmm_gran.engine import default_dt
    from openmm_gran.cell import Loading
    assert prot["dt"] < default_dt(state, Loading.isotropic(P))
    np.testing.assert_allclose(np.diag(state.extras["cell/stress"]), P, rtol=TOL.stress)
