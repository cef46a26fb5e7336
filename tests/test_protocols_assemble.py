"""End-to-end tests of protocols.assemble (recipes A-D) and the assemble command.

Small samples (150 grains, 100 kPa) at a *higher* inertial number than the quasistatic
default (I = 1e-2 instead of 1e-3) and the loose equilibrium criteria of the engine tests
(1e-2, 1e-2, 1e-4), so that the four recipes take ~1 min on one core. The orderings of
[Roux-lectures-2]/[Roux-review] (A denser and better coordinated than D; C nearly as dense as A with
a much lower z*) are large effects that survive these settings.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from pngcheck import assert_png

from openmm_gran.files.state_file import load_state, save_state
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
        state, m = assemble(recipe, N, P, seed=3, platform="Numba", inertial_number=I_TEST, tol=TOL)
        path = d / f"{recipe}.h5"
        save_state(state, path)
        out[recipe] = (path, m)
    return out


def test_all_recipes_reach_the_target_stress_with_final_friction(packings):
    for recipe, (path, m) in packings.items():
        s = load_state(path)
        assert m["equilibrated"], recipe
        assert s.contact_model.friction == pytest.approx(0.3), recipe
        np.testing.assert_allclose(
            np.diag(s.extras["cell/stress"]), P, rtol=TOL.stress, err_msg=recipe
        )
        for key in (
            "phi",
            "z",
            "z_star",
            "x0",
            "kappa",
            "inertial_number",
            "friction",
            "damping_ratio",
        ):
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
    cmd = [
        sys.executable,
        "-m",
        "protocols.assemble",
        "--recipe",
        "D",
        "--grains",
        "60",
        "--pressure",
        "1e5",
        "--out",
        str(out),
        "--seed",
        "1",
        "--platform",
        "Numba",
        "--inertial-number",
        "1e-2",
        "--stress-tol",
        "1e-2",
        "--force-tol",
        "1e-2",
        "--kinetic-tol",
        "1e-4",
        "--quiet",
        "--table",
        str(tmp_path / "D.csv"),
        "--plot",
        str(tmp_path / "D.png"),
    ]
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
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "protocols.assemble",
            "--recipe",
            "E",
            "--grains",
            "10",
            "--pressure",
            "1e5",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "recipe" in r.stderr and not out.exists()


def test_recipe_L_wet_consolidation_then_dry(packings, tmp_path):
    """Recipe L at 150 grains: the wet packing (capillary bridges, P* = 1 at the target
    pressure) ends loose, cohesionless, at μ = 0.3 and the target stress; the capillary
    force follows from P* = P a²/F0; the loosest of the recipes' states here."""
    state, m = assemble(
        "L",
        N,
        P,
        seed=3,
        platform="Numba",
        inertial_number=I_TEST,
        tol=TOL,
        reduced_pressure=1.0,
        drying_steps=2,
    )
    assert m["equilibrated"]
    cm = state.contact_model
    assert cm.cohesion == "none" and cm.friction == pytest.approx(0.3)
    assert "contacts/bridge_pairs" not in state.extras
    prot = state.extras["protocol"]
    a = 1e-3
    assert prot["capillary_force"] == pytest.approx(P * a * a / 1.0)
    assert prot["surface_tension"] == pytest.approx(P * a / np.pi)  # F0 = π a γ (θ = 0)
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
    state, m = assemble(
        "L",
        N,
        P,
        seed=3,
        platform="Numba",
        inertial_number=I_TEST,
        tol=TOL,
        reduced_pressure=1.0,
        drying_steps=1,
        consolidation_pressure=4 * P,
        log=log.append,
    )
    assert m["equilibrated"]
    assert state.contact_model.cohesion == "none"
    stages = [s.split(":")[1] for s in log if s.startswith("L:") and "equilibri" in s]
    assert stages == ["consolidate", "dry1", "removal", "unload1", "final"], stages
    prot = state.extras["protocol"]
    assert prot["consolidation_pressure"] == pytest.approx(4 * P)
    assert prot["capillary_force"] == pytest.approx(4 * P * 1e-6)
    assert prot["final_stage"] == "unloading"
    np.testing.assert_allclose(prot["unloading_pressures"], [2 * P, P])
    from openmm_gran.engine.cell import Loading
    from openmm_gran.engine.simulation import default_dt

    assert prot["dt"] < default_dt(state, Loading.isotropic(P))
    np.testing.assert_allclose(np.diag(state.extras["cell/stress"]), P, rtol=TOL.stress)


def _spec(recipe, **kw):
    from protocols.assemble import ASSEMBLY_FRICTION, AssemblySpec

    base = dict(
        recipe=recipe,
        grains=100,
        pressure=1e4,
        seed=1,
        inertial_number=1e-3,
        damping=0.5,
        friction=0.3,
        assembly_friction=ASSEMBLY_FRICTION[recipe],
        polydispersity=0.0,
        diameter=1e-3,
        young=70e9,
        poisson=0.3,
        density=2500.0,
        gas_fraction=0.35,
        dilation=0.01,
        agitation=0.3,
        agitation_time=5.0,
        reduced_pressure=1.0,
        bridge_volume=1e-3,
        drying_steps=3,
        drying_factor=2.0,
        consolidation_pressure=None,
        unloading_factor=2.0,
        contact_angle=0.0,
        dimension=3,
        normal_stiffness=1e5,
    )
    base.update(kw)
    s = AssemblySpec(**base)
    s.check()
    return s


def test_recipes_are_data():
    """The stages of each recipe, as data: names, frictions, the wet stages of L (F0
    halved at each drying stage), and L's unloading stages geometric with ratio <= 2."""
    from protocols.assemble import recipe_stages

    names = {r: [s.name for s in recipe_stages(_spec(r))] for r in "ABCD"}
    assert names["A"] == names["B"] == names["D"] == ["compress", "final"]
    assert names["C"] == ["compress", "agitate", "recompress", "final"]
    st = recipe_stages(_spec("B"))
    assert st[0].friction == 0.02 and st[1].friction == 0.3 and st[0].checkpoint_first
    L = recipe_stages(_spec("L"))
    assert [s.name for s in L] == ["consolidate", "dry1", "dry2", "dry3", "final"]
    g = [s.wet["surface_tension"] for s in L[:4]]
    assert np.allclose(np.array(g[1:]) / g[:-1], 0.5, rtol=1e-14)
    # F0 = pi a gamma cos(theta) gives P* = P a^2 / F0 = 1 at the consolidation
    assert np.pi * 1e-3 * g[0] == pytest.approx(1e4 * 1e-6, rel=1e-12)
    assert all(s.fast for s in L[:-1]) and not L[-1].fast and L[-1].remove_menisci
    U = recipe_stages(_spec("L", consolidation_pressure=1e5))
    names = [s.name for s in U]
    assert names[4:] == ["removal", "unload1", "unload2", "unload3", "final"]
    p = [s.loading.targets[0] for s in U[4:]]
    assert p[0] == 1e5 and p[-1] == 1e4
    ratios = np.array(p[:-1]) / np.array(p[1:])
    assert np.all(ratios <= 2.0 + 1e-12) and np.allclose(ratios, ratios[0])


def test_assembly_progress_round_trip():
    """What a checkpoint stores of an assembly comes back as it was written."""
    from openmm_gran.state.state import State
    from protocols.assemble import AssemblyProgress

    st = State(
        radius=np.full(2, 5e-4),
        position=np.array([[1e-3, 1e-3, 1e-3], [3e-3, 1e-3, 1e-3]]),
        cell=np.diag([5e-3] * 3),
    )
    st.step = 1234
    table = [[0, 10, 1e-6, 5.0, 0.5, 4.0, 0.1], [1, 20, 2e-6, 6.0, 0.6, 5.0, 0.01]]
    pr = AssemblyProgress("recompress", "C", dt=3e-8, agitate_start=1000)
    st.extras.update(pr.extras(table))
    out = []
    back, anchor = AssemblyProgress.restore(
        st, "C", ["compress", "agitate", "recompress", "final"], "ck.h5", out
    )
    assert (back.stage, back.recipe, back.dt, back.agitate_start) == ("recompress", "C", 3e-8, 1000)
    assert anchor == -1 and out == table
    assert not any(k.startswith("checkpoint_") for k in st.extras)
    st.extras.update(pr.extras(None))
    with pytest.raises(Exception, match="checkpoint of recipe C, not A"):
        AssemblyProgress.restore(
            st, "A", ["compress", "agitate", "recompress", "final"], "ck.h5", None
        )
