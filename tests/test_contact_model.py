"""The contact model of sub-models: one law for everyone, the formulas in every backend,
capillary cohesion against closed forms, restitution, the mu = 0 network, error rows."""

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import R, dense_500, pair_state, shared_data

from openmm_gran.contact import expr
from openmm_gran.engine.simulation import Simulation
from openmm_gran.files.state_file import load_state, save_state
from openmm_gran.state.state import ContactModel, StateError

ROOT = Path(__file__).resolve().parents[1]
E, NU, RHO = 70e9, 0.3, 2500.0
M = RHO * 4 / 3 * math.pi * R**3
GAMMA, THETA, VOLUME = 0.0725, 0.2, 1e-12  # water-like bridge, V = 1e-3 a^3


def capillary(**kw):
    return dict(
        cohesion="capillary", surface_tension=GAMMA, contact_angle=THETA, bridge_volume=VOLUME, **kw
    )


# closed forms of the capillary model, written here independently of the code
F0 = 2 * math.pi * R * GAMMA * math.cos(THETA)  # equal spheres: R~ = R
A_CAP = 2 * VOLUME / (math.pi * R)
D0 = (1 + THETA / 2) * VOLUME ** (1 / 3)


def f_gap(D):
    return -F0 * (1 - 1 / math.sqrt(1 + A_CAP / D**2))


def work_to_rupture_from(h0):
    """Work done against the bridge from overlap h0 > 0 to rupture: F0 h0 + int_0^D0 |F|."""
    return F0 * h0 + F0 * (D0 - math.sqrt(D0**2 + A_CAP) + math.sqrt(A_CAP))


# ------------------------------------------------------------------ expression language
def test_formulas_translate_to_the_same_numbers_everywhere():
    rng = np.random.default_rng(1)
    f = "select(step(h-ho), 1.0, sqrt(h/ho)) + max(kh, 2.0)*h**1.5 - abs(-dn)/min(ho, 3.0)"
    vals = dict(
        h=rng.uniform(0.1, 2, 50),
        ho=rng.uniform(0.1, 2, 50),
        kh=rng.uniform(0, 4, 50),
        dn=rng.normal(size=50),
    )
    ref = (
        np.where(vals["h"] >= vals["ho"], 1.0, np.sqrt(vals["h"] / vals["ho"]))
        + np.maximum(vals["kh"], 2.0) * vals["h"] ** 1.5
        - np.abs(vals["dn"]) / np.minimum(vals["ho"], 3.0)
    )
    npf = expr.numpy_function(f, tuple(vals))
    assert np.allclose(npf(*vals.values()), ref, rtol=1e-14)
    scalar = expr.translate(f, "scalar")
    for k in range(50):
        env = {n: float(v[k]) for n, v in vals.items()}
        assert eval(scalar, {"math": math}, env) == pytest.approx(ref[k], rel=1e-14)
    lep = expr.translate(f, "lepton")
    assert "^" in lep and "**" not in lep and "select(" in lep
    with pytest.raises(expr.ExpressionError, match="unsupported"):
        expr.translate("h if h > 0 else 0", "numpy")


# ------------------------------------------------------------------ one law for everyone
def _code_lines(path):
    """(line number, code) of a Python file with strings and comments blanked out."""
    import io
    import tokenize

    lines = {}
    with open(path, "rb") as f:
        for tok in tokenize.tokenize(f.readline):
            if tok.type in (tokenize.STRING, tokenize.COMMENT, tokenize.ENCODING):
                continue
            lines.setdefault(tok.start[0], []).append(tok.string)
    del io
    return {k: " ".join(v) for k, v in lines.items()}


def test_one_place_decides_frictionless_and_sliding():
    """Outside openmm_gran/contact/law.py no code decides 'frictionless' from the friction
    or the tangential model, or compares a tangential force with mu F_N."""
    pat_fr = re.compile(
        r"friction\s*==\s*0|friction\s*>\s*0\b|tangential\s*[!=]=\s*[\"']"
        r"|tangential\s*[!=]=\s*$"
    )
    pat_sl = re.compile(r"(>=|<=)[^=]*\b(friction|mu)\s*\*|\b(friction|mu)\s*\*[^=]*(>=|<=)")
    offenders = []
    for pkg in ("openmm_gran", "probes", "protocols"):
        for f in (ROOT / pkg).rglob("*.py"):
            if f.name == "law.py" and f.parent.name == "contact":
                continue
            for k, code in _code_lines(f).items():
                if pat_fr.search(code) or pat_sl.search(code):
                    offenders.append(f"{f.relative_to(ROOT)}:{k}: {code}")
    assert not offenders, "decisions outside the contact law:\n" + "\n".join(offenders)
    # and the check itself would catch one
    assert pat_fr.search("fr = sim . static . friction == 0")
    assert pat_sl.search("ft >= net . friction * net . fn * ( 1 - tol )")


def test_law_answers():
    law = ContactModel(friction=0.0, tangential="mindlin").law()
    assert law.frictionless and not law.cohesive
    assert not law.sliding(np.array([1.0]), np.array([[0.0, 0.0, 0.0]])).any()
    law = ContactModel(friction=0.5).law()
    s = law.sliding(np.array([1.0, 1.0, 0.0]), np.array([0.5, 0.4999, 0.0]))
    assert s.tolist() == [True, False, False]
    assert ContactModel(**capillary()).law().cohesive


def test_moduli_of_a_state_with_zero_friction_are_frictionless(tmp_path):
    """mu = 0 with tangential "mindlin" (as a frictionless assembly leaves it): the network
    has no tangential stiffness, so every probe sees the frictionless network."""
    from probes.moduli import compute_moduli
    from probes.network import contact_network

    st = load_state(shared_data("dense_500.h5"))
    st.contact_model = ContactModel(friction=0.0, tangential="mindlin")
    path = tmp_path / "mu0.h5"
    save_state(st, path)
    net0 = contact_network(st)
    net_none = contact_network(load_state(shared_data("dense_500.h5")), "none")
    assert not net0.frictional and np.all(net0.kt == 0)
    assert net0.rattler.sum() == net_none.rattler.sum()  # frictionless rattler rule
    m0 = compute_moduli(net0)
    m1 = compute_moduli(net_none)
    assert m0["shear_modulus"] == pytest.approx(m1["shear_modulus"], rel=1e-10)
    assert m0["shear_modulus"] < 0.1 * m0["bulk_modulus"]  # nearly isostatic: G << B
    out = subprocess.run(
        [sys.executable, "-m", "probes.moduli", str(path), "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    g = json.loads(out.stdout)["shear_modulus"]
    assert g == pytest.approx(m1["shear_modulus"], rel=1e-8)
    assert 5e6 < g < 2e7  # 9.7 MPa, not the 206 MPa
    for cmd in ("probes.indeterminacy",):
        a = json.loads(
            subprocess.run(
                [sys.executable, "-m", cmd, str(path), "--json"],
                capture_output=True,
                text=True,
                check=True,
            ).stdout
        )
        b = json.loads(
            subprocess.run(
                [sys.executable, "-m", cmd, str(path), "--json", "--tangential", "none"],
                capture_output=True,
                text=True,
                check=True,
            ).stdout
        )
        for d in (a, b):
            for row in d["states"]:
                row.pop("seconds", None)
        assert a == b


# ------------------------------------------------------------------ restitution
def test_restitution_coefficient_against_an_independent_collision():
    """The zeta <-> e map against a dimensional ODE written here (Hertz + viscous damping
    2 zeta sqrt(m* K_N), force never tensile), and the engine's own collision."""
    from scipy.integrate import solve_ivp

    from openmm_gran.contact.damping import damping_ratio_from_restitution

    estar = 1 / (2 * (1 - NU**2) / E)
    kh = 4 / 3 * estar * math.sqrt(R / 2)
    ms = M / 2
    e_target = 0.6
    zeta = damping_ratio_from_restitution(e_target)
    assert ContactModel(damping_ratio=zeta).restitution == pytest.approx(e_target, abs=1e-9)

    def rhs(t, y):
        h, v = y
        hp = max(h, 0.0)
        f = kh * hp**1.5 + 2 * zeta * math.sqrt(ms * 1.5 * kh * math.sqrt(hp)) * v
        return [v, -max(f, 0.0) / ms]

    ev = lambda t, y: y[0] if t > 1e-9 else 1.0  # noqa: E731
    ev.terminal, ev.direction = True, -1
    v0 = 0.2
    sol = solve_ivp(rhs, (0, 1e-3), [0.0, v0], events=ev, rtol=1e-10, atol=1e-16)
    assert -sol.y[1, -1] / v0 == pytest.approx(e_target, rel=1e-5)
    # the engine with a model given by its restitution coefficient
    cm = ContactModel.with_restitution(e_target, friction=0.0)
    s = pair_state(gap_x=1e-7, v_rel=(-v0, 0, 0), friction=0.0)
    s.contact_model = cm
    sim = Simulation(s, platform="Numba", dt=2e-8, chunk=10)
    sim.run(3000)
    v = sim.velocities()
    assert (v[1, 0] - v[0, 0]) / v0 == pytest.approx(e_target, rel=2e-3)
    with pytest.raises(ValueError, match="restitution"):
        ContactModel.with_restitution(1.5)


# ------------------------------------------------------------------ capillary cohesion
def bridged_pair(gap, v_sep=0.0, platform="Numba", bridge=True, dt=2e-8, **model):
    s = pair_state(gap_x=gap, v_rel=(v_sep, 0, 0), friction=0.0)
    s.contact_model = ContactModel(friction=model.pop("friction", 0.0), **capillary(**model))
    if bridge:
        s.extras["contacts/bridge_pairs"] = np.array([[0, 1]])
        s.extras["contacts/bridge_image"] = np.zeros((1, 3), np.int64)
    return Simulation(s, platform=platform, dt=dt, chunk=10)


def pair_force(sim):
    d = sim.backend.pull()
    x = sim.positions()
    n = (x[1] - x[0]) / np.linalg.norm(x[1] - x[0])
    return float(np.sum(d.fc, axis=0) @ n)


@pytest.mark.parametrize("platform", ["Numba", "Reference"])
def test_capillary_force_at_contact_and_at_a_gap(platform):
    # in contact: Hertz repulsion minus F0
    def gap(sim):  # the gap after the step (the grains move a little in it)
        x = sim.positions()
        return np.linalg.norm(x[1] - x[0]) - 2 * R

    sim = bridged_pair(-2e-7, platform=platform)
    sim.run(1)
    estar = 1 / (2 * (1 - NU**2) / E)
    hertz = 4 / 3 * estar * math.sqrt(R / 2) * (-gap(sim)) ** 1.5
    assert pair_force(sim) == pytest.approx(hertz - F0, rel=1e-9)
    for D in (0.05 * D0, 0.5 * D0, 0.95 * D0):
        sim = bridged_pair(D, platform=platform)
        sim.run(1)
        assert pair_force(sim) == pytest.approx(f_gap(gap(sim)), rel=1e-9)
    sim = bridged_pair(1.05 * D0, platform=platform)  # beyond rupture: no force
    sim.run(1)
    assert pair_force(sim) == 0.0
    sim = bridged_pair(0.5 * D0, platform=platform, bridge=False)  # no bridge formed yet
    sim.run(1)
    assert pair_force(sim) == 0.0


def test_bridge_ruptures_at_the_rupture_distance_and_reforms_only_at_contact():
    v = 0.05
    sim = bridged_pair(0.9 * D0, v_sep=v, dt=1e-7)
    last_gap = None
    for _ in range(400):
        sim.run(10)
        x = sim.positions()
        gap = np.linalg.norm(x[1] - x[0]) - 2 * R
        if pair_force(sim) != 0.0:
            last_gap = gap
        else:
            break
    assert last_gap == pytest.approx(D0, abs=3 * v * 10 * 1e-7 + 1e-9)
    assert gap > D0
    # come back: no force below D0 until the grains touch again
    d = sim.backend.pull()
    d.v[:] = -d.v
    sim.backend.push(d)
    seen_gaps = []
    for _ in range(700):
        sim.run(50)
        x = sim.positions()
        gap = np.linalg.norm(x[1] - x[0]) - 2 * R
        if gap > 0:
            assert pair_force(sim) == 0.0
            seen_gaps.append(gap)
        else:
            break
    assert min(seen_gaps) < 0.2 * D0
    assert gap <= 0 and pair_force(sim) != 0.0  # touching: Hertz and the new bridge


@pytest.mark.parametrize("platform", ["Numba", "Reference"])
def test_energy_of_a_bridge_separating_from_contact(platform):
    """Undamped, frictionless pair starting at overlap h0 with a bridge, separating: the
    kinetic energy lost up to rupture equals the closed-form work of the bridge minus the
    Hertz energy released (the force is conservative while the bridge lasts)."""
    h0, v = 1e-7, 0.3
    s = pair_state(gap_x=-h0, v_rel=(v, 0, 0), friction=0.0)
    s.contact_model = ContactModel(friction=0.0, damping_ratio=0.0, **capillary())
    sim = Simulation(s, platform=platform, dt=5e-8, chunk=200)
    ke0 = 0.5 * M * np.sum(sim.velocities() ** 2)
    estar = 1 / (2 * (1 - NU**2) / E)
    e_hertz = 0.4 * 4 / 3 * estar * math.sqrt(R / 2) * h0**2.5
    for _ in range(200):
        sim.run(200)
        x = sim.positions()
        if np.linalg.norm(x[1] - x[0]) - 2 * R > 1.2 * D0:
            break
    ke1 = 0.5 * M * np.sum(sim.velocities() ** 2)
    w = work_to_rupture_from(h0)
    assert ke0 - ke1 == pytest.approx(w - e_hertz, rel=2e-3)
    if platform == "Numba":  # conservative: nothing dissipated by the book-keeping
        assert abs(sim.dissipated_energy) < 2e-3 * w


def test_a_collision_with_bridge_formation_dissipates_the_bridge_energy():
    """Approach at a gap (no bridge), elastic impact (the bridge forms at contact), separation
    to rupture: the cycle loses F0 [D0 - sqrt(D0^2 + a) + sqrt(a)] of kinetic energy, and the
    engine's book-keeping counts it as dissipated."""
    v = 0.3
    s = pair_state(gap_x=0.3 * D0, v_rel=(-v, 0, 0), friction=0.0)
    s.contact_model = ContactModel(friction=0.0, damping_ratio=0.0, **capillary())
    sim = Simulation(s, platform="Numba", dt=5e-8, chunk=200)
    ke0 = 0.5 * M * np.sum(sim.velocities() ** 2)
    touched = False
    for _ in range(400):
        sim.run(200)
        x = sim.positions()
        gap = np.linalg.norm(x[1] - x[0]) - 2 * R
        touched |= len(sim.contacts()) > 0 or gap < 0
        if touched and gap > 1.2 * D0:
            break
    assert touched and gap > 1.2 * D0
    ke1 = 0.5 * M * np.sum(sim.velocities() ** 2)
    w_cycle = work_to_rupture_from(0.0)
    assert ke0 - ke1 == pytest.approx(w_cycle, rel=3e-3)
    assert sim.dissipated_energy == pytest.approx(w_cycle, rel=3e-3)


def test_cohesive_cluster_backends_agree_and_restart_exactly(tmp_path):
    rng = np.random.default_rng(4)
    st = dense_500(friction=0.3, damping=0.3)
    st.contact_model = ContactModel(friction=0.3, damping_ratio=0.3, **capillary())
    keep = np.linalg.norm(st.position - st.position.mean(0), axis=1) < 2.2e-3
    from openmm_gran.state.state import State

    x = st.position[keep]
    out = (x - x.mean(0)) / np.linalg.norm(x - x.mean(0), axis=1)[:, None]
    sub = State(
        radius=st.radius[keep],
        position=x,
        cell=st.cell,
        materials=st.materials,
        contact_model=st.contact_model,  # touching, then flying apart
        velocity=0.05 * out + rng.normal(0, 5e-3, (keep.sum(), 3)),
    )
    a = Simulation(sub, platform="Numba", dt=5e-8, chunk=20)
    b = Simulation(sub, platform="Reference", dt=5e-8, chunk=20)
    a.run(400)
    b.run(400)
    assert np.max(np.abs(a.positions() - b.positions())) < 1e-12 * np.max(np.abs(a.positions()))
    da, db = a.backend.pull(), b.backend.pull()
    assert np.allclose(da.fc, db.fc, rtol=1e-8, atol=1e-12 * F0)
    # bridges between distant grains exist and survive a state file
    from openmm_gran.analysis.network import bridges_of_dynamics

    assert len(bridges_of_dynamics(da)[0]) > 0
    save_state(a.state(), tmp_path / "c.h5")
    c = Simulation(load_state(tmp_path / "c.h5"), platform="Numba", dt=5e-8, chunk=20)
    a.run(300)
    c.run(300)
    assert np.max(np.abs(a.positions() - c.positions())) < 1e-12


def test_removing_the_menisci():
    sim = bridged_pair(0.5 * D0)
    sim.run(1)
    assert pair_force(sim) != 0.0
    sim.set_cohesion("none")
    sim.run(1)
    assert pair_force(sim) == 0.0 and not sim.law.cohesive
    assert sim.state().contact_model.cohesion == "none"


def test_bad_capillary_parameters_are_named():
    with pytest.raises(StateError, match="bridge_volume"):
        ContactModel(cohesion="capillary", surface_tension=0.07).validate()
    with pytest.raises(StateError, match="cohesion"):
        ContactModel(cohesion="glue").validate()


# ------------------------------------------------------------------ OpenMM contexts
def test_openmm_friction_and_impulses_change_the_context_in_place():
    s = dense_500(friction=0.3, damping=0.2)
    keep = np.linalg.norm(s.position - s.position.mean(0), axis=1) < 1.6e-3
    from openmm_gran.state.state import State

    sub = State(
        radius=s.radius[keep],
        position=s.position[keep],
        cell=s.cell,
        materials=s.materials,
        contact_model=s.contact_model,
    )
    sim = Simulation(sub, platform="Reference", dt=5e-8, chunk=10, skin=2e-4)
    sim.run(20)
    made = sim.backend.contexts_created
    sim.set_friction(0.2)
    sim.apply_impulses(np.full((sub.n, 3), 1e-12))
    sim.run(20)
    assert sim.backend.contexts_created == made
    # and the result equals Numba doing the same
    ref = Simulation(sub, platform="Numba", dt=5e-8, chunk=10, skin=2e-4)
    ref.run(20)
    ref.set_friction(0.2)
    ref.apply_impulses(np.full((sub.n, 3), 1e-12))
    ref.run(20)
    assert np.max(np.abs(sim.positions() - ref.positions())) < 1e-12


# ------------------------------------------------------------------ error messages
@pytest.mark.parametrize(
    "field,row,value,word",
    [
        ("position", 3, np.nan, "NaN"),
        ("position", 137, np.inf, "infinite"),
        ("velocity", 42, -np.inf, "infinite"),
        ("radius", 7, np.nan, "NaN"),
    ],
)
def test_nan_and_inf_are_reported_at_their_row(field, row, value, word):
    st = load_state(shared_data("dense_500.h5"))
    arr = getattr(st, field)
    if arr.ndim == 2:
        arr[row, 1] = value
    else:
        arr[row] = value
    with pytest.raises(
        StateError,
        match=rf"grains/{field} contains {word} values "
        rf"\(first at row {row}\)",
    ):
        st.validate()


def test_contact_model_fields_are_the_declared_parameters():
    """Every ContactModel field is a role naming a sub-model or a parameter that a
    sub-model (or the law: friction) declares, and the reader and writer of state files
    take exactly those attributes: adding a parameter without declaring it fails here."""
    import dataclasses

    from openmm_gran.contact.registry import ROLES, declared_params, file_attributes
    from openmm_gran.files import state_file as io
    from openmm_gran.state.state import ContactModel

    fields = {f.name: f.default for f in dataclasses.fields(ContactModel)}
    params = declared_params()
    assert set(fields) == set(params) | set(ROLES)
    for name, p in params.items():  # the declared default is the dataclass default
        assert fields[name] == p.default, name
        assert p.unit and p.meaning
    assert (
        set(io._MODEL_FLOATS)
        == set(file_attributes())
        == set(params) - {"friction", "damping_ratio"}
    )
    assert set(io._MODEL_CHOICES) == set(ROLES)


def test_each_declared_rule_refuses_a_bad_value():
    """The generic validation runs the rule of the selected sub-model's parameters only."""
    from openmm_gran.state.state import ContactModel, StateError

    bad = {"friction": -1.0, "damping_ratio": -0.1}
    for k, v in bad.items():
        with pytest.raises(StateError, match=f"contact_model.{k} must be >= 0"):
            ContactModel(**{k: v}).validate()
    with pytest.raises(StateError, match="normal_stiffness must be > 0 N/m"):
        ContactModel(normal="linear", tangential="linear").validate()
    ContactModel(normal="hertz", normal_stiffness=0.0).validate()  # unused: not checked
    with pytest.raises(StateError, match="contact_angle must lie in"):
        ContactModel(
            cohesion="capillary", surface_tension=0.07, bridge_volume=1e-12, contact_angle=2.0
        ).validate()
    ContactModel(cohesion="none", contact_angle=2.0).validate()
    with pytest.raises(StateError, match="tangential 'mindlin' rescales"):
        ContactModel(normal="linear", normal_stiffness=1e5).validate()
    with pytest.raises(StateError, match=r"contact_model.cohesion must be one of"):
        ContactModel(cohesion="glue").validate()
