"""The plastic compaction of cohesive packings (reproduction ``cohesive-compaction``,
protocols/reproductions/cohesive.py) and the assembly options it needs
(protocols.assemble ``keep_menisci``, ``rolling_length``).

Fast: the analysis against values computed here on constructed inputs (the linear range of
a constructed 1/Φ(ln P*) curve, the force statistics of a constructed force set, F0 and P*
against the capillary formula), the options' refusals, the plan of the specs.
Physics (a 30-grain wet state, seconds): the wet state keeps its bridges and has tensile
forces at low P*, its P* is the one asked for, and an isotropic compression keeps its
cohesion; the rolling resistance is set on the state as a length.
Slow: the tiny chain end to end, and its second run that recomputes nothing.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from protocols import reproduce
from protocols.common import ProtocolError, Tolerances
from protocols.reproductions import cohesive as rc

REPO = Path(__file__).resolve().parent.parent
NAME = "cohesive-compaction"


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("OPENMM_GRAN_THREADS", "1")
    env.setdefault("NUMBA_NUM_THREADS", "1")
    return env


# ------------------------------------------------------------------ definitions
def test_linear_range_of_a_constructed_curve():
    """1/Φ = 2.2 - 0.05 ln P* from P* = 0.1 to 100 (sqrt(10) apart), then a plateau at
    1e3 and 1e4: the range is the straight part, its slope and P* range exact."""
    ps = 10.0 ** np.arange(-1.0, 2.01, 0.5)
    y = list(2.2 - 0.05 * np.log(ps))
    ps = np.concatenate([ps, [1e3, 1e4]])
    y += [y[-1] - 0.002, y[-1] - 0.003]  # far below the line's 2.2 - 0.05 ln P*
    fit = rc.linear_range(np.log(ps), y, max_residual=0.01)
    assert fit["slope"] == pytest.approx(-0.05, rel=1e-9)
    assert fit["intercept"] == pytest.approx(2.2, rel=1e-9)
    assert (fit["lo"], fit["hi"], fit["points"]) == (0, 6, 7)
    np.testing.assert_allclose(fit["ps_range"], [0.1, 100.0], rtol=1e-12)
    assert fit["decades"] == pytest.approx(3.0)
    assert fit["max_residual"] < 1e-12


def test_linear_range_is_nan_when_nothing_is_straight():
    ln_ps = np.log([0.1, 1.0, 10.0, 100.0])
    fit = rc.linear_range(ln_ps, [2.0, 1.5, 2.0, 1.5], max_residual=0.01)
    assert math.isnan(fit["slope"]) and fit["points"] == 0 and fit["decades"] == 0.0


def test_force_summary_of_a_constructed_set():
    """Contacts -1, -2, 3, 4, 5 N and one distant bridge -0.5 N."""
    s = rc.force_summary([-1.0, -2.0, 3.0, 4.0, 5.0], [-0.5])
    assert (s["n_contacts"], s["n_distant"]) == (5, 1)
    assert s["tensile_fraction"] == pytest.approx(3 / 6)
    assert s["tensile_fraction_contacts"] == pytest.approx(2 / 5)
    assert s["mean_tensile"] == pytest.approx(-3.5 / 3)
    assert s["mean_compressive"] == pytest.approx(4.0)
    assert s["compensation"] == pytest.approx(3.5 / 12)
    only = rc.force_summary([1.0, 2.0])
    assert only["tensile_fraction"] == 0.0 and math.isnan(only["mean_tensile"])


def test_capillary_force_and_reduced_pressure_against_the_formula():
    """F0 = 2 π R~ γ cos θ with R~ = 2 R_i R_j/(R_i + R_j) = R for equal grains (the
    bridge force at contact, openmm_gran.contact.cohesion), P* = P a²/F0."""
    from openmm_gran.contact.cohesion import capillary_constants
    from openmm_gran.state.state import ContactModel

    a, gamma, theta = 1e-3, 0.0123, 0.3
    cm = ContactModel(
        cohesion="capillary", surface_tension=gamma, contact_angle=theta, bridge_volume=1e-12
    )
    f0 = 2 * math.pi * (a / 2) * gamma * math.cos(theta)
    assert rc.capillary_force(cm, a) == pytest.approx(f0, rel=1e-14)
    f0_model, _, _ = capillary_constants(np.array([a / 2]), np.array([a / 2]), gamma, theta, 1e-12)
    assert f0_model[0] == pytest.approx(f0, rel=1e-14)
    assert rc.reduced_pressure(2e4, a, f0) == pytest.approx(2e4 * a * a / f0, rel=1e-14)
    assert math.isnan(rc.capillary_force(ContactModel(), a))


# ------------------------------------------------------------------ the options
def _wet(tmp_path=None, **kw):
    from protocols.assemble import assemble

    return assemble(
        "L",
        30,
        1e3,
        seed=1,
        platform="Numba",
        inertial_number=3e-2,
        tol=Tolerances.fast(),
        reduced_pressure=0.1,
        keep_menisci=True,
        **kw,
    )


@pytest.fixture(scope="module")
def wet_state():
    return _wet()


def test_wet_state_keeps_its_bridges_and_has_tensile_forces(wet_state):
    """--keep-menisci: the capillary model and its bridges stay, F0 = P a²/P* (γ = F0/(π a),
    θ = 0), P* = 0.1 measured back from the state, and tensile forces exist."""
    from openmm_gran.analysis.network import contacts_of_state

    state, m = wet_state
    a, p = 1e-3, 1e3
    assert m["equilibrated"]
    cm = state.contact_model
    assert cm.cohesion == "capillary" and cm.rolling == "none"
    prot = state.extras["protocol"]
    assert prot["keep_menisci"] == 1 and prot["final_stage"] == "wet"
    f0 = p * a * a / 0.1
    assert prot["capillary_force"] == pytest.approx(f0)
    assert cm.surface_tension == pytest.approx(f0 / (math.pi * a))
    assert rc.capillary_force(cm, 2 * state.radius.mean()) == pytest.approx(f0)
    assert rc.reduced_pressure(m["pressure"], a, f0) == pytest.approx(0.1, rel=0.02)
    net = contacts_of_state(state)
    s = rc.force_summary(net.normal_force, rc.distant_bridge_forces(state))
    assert s["tensile_fraction"] > 0.1, s
    assert np.all(net.cohesion_force == pytest.approx(-f0))  # every contact is bridged
    assert s["mean_tensile"] >= -f0 * (1 + 1e-9)  # no pull beyond F0


def test_isotropic_compression_keeps_the_cohesion(wet_state):
    """protocols.isotropic on the wet state: one level at 10 P0, P* = 1 there, the bridges
    and the capillary model kept."""
    from protocols.isotropic import isotropic_cycle

    state, _ = wet_state
    _, rows, levels = isotropic_cycle(
        state,
        1e4,
        factor=10.0,
        unload=False,
        inertial_number=3e-2,
        platform="Numba",
        tol=Tolerances.fast(),
    )
    st = levels[-1]
    assert st.contact_model.cohesion == "capillary"
    assert "contacts/bridge_pairs" in st.extras
    f0 = rc.capillary_force(st.contact_model, 1e-3)
    assert rc.reduced_pressure(rows[-1][3], 1e-3, f0) == pytest.approx(1.0, rel=0.02)
    assert rows[-1][4] > state.extras["phi"] - 1e-3  # no dilation under growing P*


def test_rolling_length_is_set_as_a_length_in_every_stage():
    """--rolling-length 0.005: sub-model sds, p = 0.005 a (m), k_roll the Hertz K_N at the
    reference force of the pressure, written in /protocol; kept by the final state."""
    from protocols.assemble import assemble

    state, m = assemble(
        "D",
        30,
        1e4,
        seed=2,
        platform="Numba",
        inertial_number=3e-2,
        tol=Tolerances.fast(),
        rolling_length=0.005,
    )
    cm = state.contact_model
    assert cm.rolling == "sds" and cm.rolling_friction == 0.0
    assert cm.rolling_length == pytest.approx(0.005e-3)
    E = 70e9 / (1 - 0.3**2)
    force = math.pi * 1e-6 * 1e4 / (6 * 0.64)
    k = 3 ** (1 / 3) / 2 * E ** (2 / 3) * 1e-3 ** (1 / 3) * force ** (1 / 3)
    assert cm.rolling_stiffness == pytest.approx(k, rel=1e-12)
    mass = 2500.0 * math.pi * 1e-9 / 6
    assert cm.rolling_damping == pytest.approx(2 * 0.5 * math.sqrt(0.8 * mass * k), rel=1e-12)
    prot = state.extras["protocol"]
    assert prot["rolling_length_over_a"] == 0.005 and prot["rolling"] == "sds"
    assert m["equilibrated"] and "contacts/rolling_displacement" in state.extras


@pytest.mark.parametrize(
    "kw,word",
    [
        (dict(recipe="D", keep_menisci=True), "--keep-menisci"),
        (dict(keep_menisci=True, consolidation_pressure=1e5), "--consolidation-pressure"),
        (dict(rolling_length=-0.1), "--rolling-length"),
        (dict(recipe="A", dimension=2, rolling_length=0.005), "--rolling-length"),
    ],
)
def test_bad_options_are_refused_before_anything_runs(kw, word):
    from protocols.assemble import assemble

    recipe = kw.pop("recipe", "L")
    with pytest.raises(ProtocolError, match=word):
        assemble(recipe, 30, 1e3, platform="Numba", **kw)


def test_the_command_line_takes_the_options(tmp_path):
    from protocols.assemble import build_parser

    a = build_parser().parse_args(
        ["--recipe", "L", "--grains", "10", "--pressure", "1e3", "--out", "x.h5"]
        + ["--keep-menisci", "--rolling-length", "0.005"]
    )
    assert a.keep_menisci and a.rolling_length == 0.005
    a = build_parser().parse_args(["--recipe", "D", "--grains", "10", "--out", "x.h5"])
    assert not a.keep_menisci and a.rolling_length == 0.0


# ------------------------------------------------------------------ the plan
def test_specs_plan_declare_their_outputs_and_carry_no_machine_paths(capsys):
    assert NAME in reproduce.REPRODUCTIONS and NAME in reproduce.MODULES
    machine = tuple(f"/{d}/" for d in ("work", "tmp"))
    for size in reproduce.SIZES:
        path = reproduce.spec_path(NAME, size)
        assert not any(d in path.read_text() for d in machine)
        spec = reproduce.load_spec(path, NAME)
        steps = rc.plan(spec)
        assert len(steps) == 2 * 4 * len(spec["reproduction"]["seeds"])
        for s in steps:
            written = [s.args[i + 1] for i, a in enumerate(s.args) if a in ("--out", "--table")]
            assert written and set(written) <= set(s.outputs), (s.name, written, s.outputs)
            assert s.name.split("-", 1)[1].startswith("coh-")  # no clash with other names
        assert reproduce.main([NAME, "--out", "unused", "--size", size, "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines and all(line.startswith("python -m protocols.") for line in lines)
    # the same F0 in the wet chains (P0, P*0) and in the dried one (Pmax, P*max)
    spec = reproduce.load_spec(reproduce.spec_path(NAME, "small"), NAME)
    c = spec["cohesive"]
    dried = [s for s in rc.plan(spec) if "dried" in s.name and s.module.endswith("assemble")]
    args = dried[0].args
    pc = float(args[args.index("--consolidation-pressure") + 1])
    ps = float(args[args.index("--reduced-pressure") + 1])
    assert pc / ps == pytest.approx(c["start_pressure"] / c["start_reduced_pressure"])


# ------------------------------------------------------------------ whole chain
@pytest.mark.slow
def test_chain_at_tiny_size_and_cached_second_run(tmp_path):
    cmd = [sys.executable, "-m", "protocols.reproduce", NAME, "--out", str(tmp_path)]
    cmd += ["--size", "tiny", "--quiet"]
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / NAME / f"{NAME}.json").read_text())
    assert set(res["quantities"]) == set(rc.LABELS)
    assert all("verdict" in q for q in res["quantities"].values())
    assert res["cost"]["cpu_s_steps"] > 0
    kinds = {x["kind"] for x in res["states"]}
    assert kinds == {"wet", "cohesionless", "dried"}
    assert (tmp_path / NAME / f"{NAME}.png").stat().st_size > 1000
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    again = json.loads((tmp_path / NAME / f"{NAME}.json").read_text())
    assert again["cost"]["steps_cached"] == again["cost"]["steps"]
    assert again["quantities"].keys() == res["quantities"].keys()
