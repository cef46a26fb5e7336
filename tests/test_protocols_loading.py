"""End-to-end tests of the loading protocols: triaxial (command, lateral stress servo,
reversals, creep stops, interruption and resume, recording, stress-controlled variant),
isotropic cycle (z* of A drops over a cycle to 10 MPa), oedometric compression, equilibrate
command, frozen contact lists and random force perturbations.

One dense frictional state A (150 grains, 100 kPa) is assembled once, quickly (I = 1e-2,
loose equilibrium criteria); the loadings run at I = 1e-3 (triaxial; the quasistatic
default is 1e-4) or 1e-2 (stress levels) on short paths, to stay within the test budget.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from pngcheck import assert_png

from openmm_gran.files.state_file import load_state, save_state
from protocols import common
from protocols.assemble import assemble
from protocols.common import Interrupted, Tolerances
from protocols.isotropic import isotropic_cycle, level_path
from protocols.oedometric import oedometric_cycle
from protocols.triaxial import TABLE_COLUMNS, stop_path, triaxial

P = 1e5
TOL = Tolerances.fast()


@pytest.fixture(scope="module")
def dense(tmp_path_factory):
    state, _ = assemble("A", 150, P, seed=3, platform="Numba", inertial_number=1e-2, tol=TOL)
    path = tmp_path_factory.mktemp("dense") / "A.h5"
    save_state(state, path)
    return path


def _table(path):
    cols, data = common.read_csv(path)
    return cols, {c: data[:, k] for k, c in enumerate(cols)}


def test_triaxial_command_table_and_curve(dense, tmp_path):
    out, csv = tmp_path / "tx.h5", tmp_path / "tx.csv"
    cmd = [
        sys.executable,
        "-m",
        "protocols.triaxial",
        str(dense),
        "--lateral-stress",
        "1e5",
        "--axial-strain",
        "0.01",
        "--out",
        str(out),
        "--table",
        str(csv),
        "--inertial-number",
        "1e-3",
        "--platform",
        "Numba",
        "--quiet",
        "--stress-tol",
        "1e-2",
        "--force-tol",
        "1e-2",
        "--kinetic-tol",
        "1e-4",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "peak q/σ3" in r.stdout
    cols, t = _table(csv)
    for c in ("eps_axial", "q_over_sigma3", "eps_vol", "phi", "z_star"):
        assert c in cols
    eps = t["eps_axial"]
    assert eps[0] == 0 and eps[-1] == pytest.approx(0.01, abs=2e-6)
    assert np.all(np.diff(eps) > 0) and np.max(np.diff(eps)) <= 1e-4 * (1 + 1e-9)
    q = t["q_over_sigma3"]
    assert abs(q[0]) < 0.02  # starts isotropic
    assert q.max() > 0.6  # dense sample: large deviator early
    lat = t["sigma_lateral"]
    # the lateral stress servo holds sigma3 while the sample dilates: no steady lag (the
    # engine's PI servo; measured mean error ~1e-4, row-to-row fluctuations ~0.5%) and no
    # oscillation (a servo too fast oscillates with errors of 10-80%)
    err = np.concatenate([t["sigma_xx"][5:], t["sigma_yy"][5:]]) / 1e5 - 1
    assert abs(np.mean(lat[5:] / 1e5 - 1)) < 0.005
    assert np.std(err) < 0.02 and np.max(np.abs(err)) < 0.1, (np.std(err), err.max())
    np.testing.assert_allclose(q, (t["sigma_zz"] - lat) / lat, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(t["phi"] * (1 - t["eps_vol"]), t["phi"][0], rtol=1e-9)
    assert t["eps_vol"][-1] < 0  # dense: dilatant
    s = load_state(out)
    assert s.contact_model.friction == pytest.approx(0.3)
    assert 1 - s.lengths[2] / load_state(dense).lengths[2] == pytest.approx(0.01, abs=1e-3)
    # never overwrite
    before = csv.read_bytes()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "exists" in r.stderr
    assert csv.read_bytes() == before


class _InterruptAfter:
    """A recording stand-in that raises KeyboardInterrupt (Ctrl-C) at frame k."""

    def __init__(self, k):
        self.k = k
        self.n = 0

    def frame(self, sim, **kw):
        self.n += 1
        if self.n == self.k:
            raise KeyboardInterrupt


def test_triaxial_interrupted_then_resumed(dense, tmp_path):
    state = load_state(dense)
    ck = common.Checkpoint(tmp_path / "tx.h5", interval=1e9)
    kw = dict(inertial_number=1e-3, platform="Numba", tol=TOL)
    with pytest.raises(Interrupted, match="resume"):
        triaxial(state, P, 0.004, checkpoint=ck, recording=_InterruptAfter(15), **kw)
    assert ck.path.exists()
    saved = load_state(ck.path)  # the checkpoint is a usable state
    assert 0.001 < 1 - saved.lengths[2] / saved.extras["triaxial/L0"][2] < 0.002
    final, rows, _ = triaxial(None, P, 0.004, checkpoint=ck, resume=True, **kw)
    t = np.asarray(rows)
    eps = t[:, TABLE_COLUMNS.index("eps_axial")]
    assert np.all(np.diff(eps) > 0) and eps[-1] == pytest.approx(0.004, abs=2e-6)
    assert len(rows) == pytest.approx(41, abs=2)
    assert t[:, TABLE_COLUMNS.index("q_over_sigma3")].max() > 0.5


def test_triaxial_reversal_and_creep_stop(dense, tmp_path):
    state = load_state(dense)
    out = tmp_path / "tx.h5"
    final, rows, stops = triaxial(
        state,
        P,
        0.003,
        reversals=[0.002, 0.001],
        stops=[0.0015],
        inertial_number=1e-3,
        platform="Numba",
        tol=TOL,
        stop_out=out,
    )
    t = np.asarray(rows)
    eps = t[:, TABLE_COLUMNS.index("eps_axial")]
    q = t[:, TABLE_COLUMNS.index("q_over_sigma3")]
    seg = t[:, TABLE_COLUMNS.index("segment")]
    assert eps.max() == pytest.approx(0.003, abs=2e-6)
    assert eps[seg == 0].max() == pytest.approx(0.002, abs=2e-6)
    assert eps[seg == 1].min() == pytest.approx(0.001, abs=2e-6)
    assert q[seg == 1].min() < q[seg == 0].max() - 0.5  # unloading lowers q
    assert len(stops) == 1 and stop_path(out, 0.0015).exists()
    st = load_state(stop_path(out, 0.0015))
    assert st.extras["equilibrated"] == 1
    sig = st.extras["cell/stress"]
    assert sig[0, 0] == pytest.approx(P, rel=TOL.stress)
    assert t[:, TABLE_COLUMNS.index("stop")].sum() == 1


def test_isotropic_cycle_saves_levels_and_returns_density(dense, tmp_path):
    state = load_state(dense)
    final, rows, states = isotropic_cycle(
        state, 1e6, inertial_number=1e-2, out_dir=tmp_path, platform="Numba", tol=TOL
    )
    t = np.asarray(rows, float)
    targets = t[:, 2]
    np.testing.assert_allclose(targets, [P * 10**0.5, 1e6, P * 10**0.5, P], rtol=1e-9)
    np.testing.assert_allclose(t[:, 3], targets, rtol=TOL.stress)
    assert np.all(t[:, 15] == 1)
    phi0 = state.solid_fraction
    assert t[1, 4] > phi0 + 1e-3  # denser at 1 MPa
    assert abs(t[-1, 4] - phi0) < 2e-3  # nearly reversible in Φ
    for k, (p, d) in enumerate([(P * 10**0.5, 1), (1e6, 1), (P * 10**0.5, -1), (P, -1)]):
        assert level_path(tmp_path, k, p, d).exists()
    # resume after the last level: nothing left to do, rows rebuilt from the files
    _, rows2, states2 = isotropic_cycle(
        state, 1e6, inertial_number=1e-2, out_dir=tmp_path, platform="Numba", tol=TOL, resume=True
    )
    assert states2 == [] and len(rows2) == 4


def test_oedometric_compression_records_k0(dense, tmp_path):
    state = load_state(dense)
    final, rows, _ = oedometric_cycle(
        state, 1e6, unload=False, inertial_number=1e-2, platform="Numba", tol=TOL
    )
    t = np.asarray(rows, float)
    np.testing.assert_allclose(t[:, 13], t[:, 2], rtol=TOL.stress)  # σzz at level
    k0 = t[:, 14]
    assert np.all((k0 > 0.2) & (k0 < 1.0)), k0
    np.testing.assert_allclose(final.lengths[:2], state.lengths[:2], rtol=1e-12)
    assert final.lengths[2] < state.lengths[2]


def test_equilibrate_command(dense, tmp_path):
    out = tmp_path / "eq.h5"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "protocols.equilibrate",
            str(dense),
            "--out",
            str(out),
            "--pressure",
            "2e5",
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
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    s = load_state(out)
    np.testing.assert_allclose(np.diag(s.extras["cell/stress"]), 2e5, rtol=1e-2)
    assert s.extras["equilibrated"] == 1
    assert "z*=" in r.stdout


# ------------------------------------------------------------------ isotropic cycle of A
def test_isotropic_cycle_of_A_returns_phi_while_z_star_drops(dense):
    """[Roux-review] section 3.2 / [Roux-lectures-2]: over a cycle 100 kPa -> 10 MPa -> 100 kPa the
    dense, well coordinated state A comes back to nearly the same Φ, but with fewer force-carrying
    contacts (measured at 150 grains: Φ 0.6306 -> 0.6306, z* 6.11 -> 6.56 at 10 MPa ->
    5.66). Quasistatic settings (I = 1e-3, the default equilibrium criteria)."""
    state = load_state(dense)
    z0 = common.state_measures(state)["z_star"]
    _, rows, _ = isotropic_cycle(state, 1e7, inertial_number=1e-3, platform="Numba")
    t = np.asarray(rows, float)
    assert np.all(t[:, 15] == 1)
    np.testing.assert_allclose(t[:, 3], t[:, 2], rtol=1e-3)
    phi, z_star = t[:, 4], t[:, 8]
    top = int(np.argmax(t[:, 2]))
    assert t[top, 2] == pytest.approx(1e7) and phi[top] > state.solid_fraction + 5e-3
    assert z_star[top] > z0 + 0.2  # more contacts at 10 MPa
    assert abs(phi[-1] - state.solid_fraction) < 2e-3
    assert z_star[-1] < z0 - 0.2, (z0, z_star[-1])  # but fewer after the cycle


# ------------------------------------------------------------------ frozen contact list
def _pair_set(state):
    p = np.sort(np.asarray(state.contacts.pairs), axis=1)
    return set(map(tuple, p))


def test_frozen_contacts_isotropic_compression_forms_no_contact(dense):
    """Compressed 100 kPa -> 10 MPa, the free sample gains contacts (z 6.07 -> 6.56); with
    the contact list frozen z cannot increase and every contact is one of the start."""
    state = load_state(dense)
    z0 = common.state_measures(state)["z"]
    kw = dict(factor=10.0, unload=False, inertial_number=1e-2, platform="Numba", tol=TOL)
    _, free, _ = isotropic_cycle(state, 1e7, **kw)
    final, frozen, states = isotropic_cycle(state, 1e7, frozen_contacts=True, **kw)
    free, frozen = np.asarray(free, float), np.asarray(frozen, float)
    assert free[-1, 6] > z0 + 0.2, (z0, free[-1, 6])
    assert np.all(frozen[:, 6] <= z0 + 1e-12), (z0, frozen[:, 6])
    assert np.all(frozen[:, 15] == 1)
    np.testing.assert_allclose(frozen[:, 3], frozen[:, 2], rtol=TOL.stress)
    assert _pair_set(final) <= _pair_set(state)
    assert frozen[-1, 4] > free[-1, 4]  # the fixed network is softer: denser at 10 MPa
    assert final.extras["protocol"]["frozen_contacts"] == 1
    assert final.extras["protocol"]["frozen_count"] == len(state.contacts.pairs)


def test_triaxial_and_oedometric_commands_with_frozen_contacts(dense, tmp_path):
    common_args = [
        "--platform",
        "Numba",
        "--quiet",
        "--stress-tol",
        "1e-2",
        "--force-tol",
        "1e-2",
        "--kinetic-tol",
        "1e-4",
        "--frozen-contacts",
    ]
    out, csv = tmp_path / "tx.h5", tmp_path / "tx.csv"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "protocols.triaxial",
            str(dense),
            "--lateral-stress",
            "1e5",
            "--axial-strain",
            "0.004",
            "--out",
            str(out),
            "--table",
            str(csv),
            "--inertial-number",
            "1e-3",
            "--plot",
            str(tmp_path / "tx.png"),
        ]
        + common_args,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert "contact list frozen" in r.stderr
    assert_png(tmp_path / "tx.png")
    _, t = _table(csv)
    assert np.all(t["z"] <= t["z"][0] + 1e-12)
    s0, s = load_state(dense), load_state(out)
    assert _pair_set(s) <= _pair_set(s0)
    assert s.extras["protocol"]["frozen_contacts"] == 1
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "protocols.oedometric",
            str(dense),
            "--max-axial-stress",
            "1e6",
            "--factor",
            "10",
            "--no-unload",
            "--out-dir",
            str(tmp_path / "oedo"),
            "--table",
            str(tmp_path / "oedo.csv"),
            "--inertial-number",
            "1e-2",
            "--plot",
            str(tmp_path / "oedo.png"),
        ]
        + common_args,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert_png(tmp_path / "oedo.png")
    _, t = _table(tmp_path / "oedo.csv")
    assert t["sigma_zz"][-1] == pytest.approx(1e6, rel=1e-2)
    assert t["z"][-1] <= common.state_measures(s0)["z"] + 1e-12
    levels = sorted((tmp_path / "oedo").glob("level-*.h5"))
    assert len(levels) == len(t["z"])
    assert _pair_set(load_state(levels[-1])) <= _pair_set(s0)


# ------------------------------------------------------------------ recording, stress control
def test_triaxial_command_rrd_and_stress_controlled(dense, tmp_path):
    rrd = tmp_path / "tx.rrd"
    base = [
        "--platform",
        "Numba",
        "--quiet",
        "--stress-tol",
        "1e-2",
        "--force-tol",
        "1e-2",
        "--kinetic-tol",
        "1e-4",
    ]
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "protocols.triaxial",
            str(dense),
            "--lateral-stress",
            "1e5",
            "--axial-strain",
            "0.001",
            "--out",
            str(tmp_path / "tx.h5"),
            "--table",
            str(tmp_path / "tx.csv"),
            "--inertial-number",
            "1e-3",
            "--rrd",
            str(rrd),
        ]
        + base,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert rrd.stat().st_size > 1000
    from helpers import rrd_reader

    summary = str(rrd_reader()(str(rrd)).store().summary())
    for entity in (
        "/grains",
        "/contacts/forces",
        "/scalars/q_over_sigma3",
        "/scalars/eps_vol",
        "/scalars/z_star",
    ):
        assert entity in summary, entity
    # frictionless stress-controlled variant ([Roux-lectures-2]): q/p raised at constant p, in
    # steps (0.05) well above the stress tolerance (1e-2), so that each step must move the cell
    frictionless = tmp_path / "A0.h5"
    save_state(common.with_contact_model(load_state(dense), 0.0), frictionless)
    csv = tmp_path / "sc.csv"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "protocols.triaxial",
            str(frictionless),
            "--stress-controlled",
            "--max-stress-ratio",
            "0.15",
            "--stress-ratio-step",
            "0.05",
            "--out",
            str(tmp_path / "sc.h5"),
            "--table",
            str(csv),
        ]
        + base,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    _, t = _table(csv)
    ratio = np.array([0.0, 0.05, 0.10, 0.15])
    assert np.all(t["stop"] == 1) and len(t["stop"]) == 4  # equilibrium at each step
    p = t["p"]
    np.testing.assert_allclose(p, p[0], rtol=1e-2)
    np.testing.assert_allclose(t["sigma_zz"], p[0] * (1 + 2 * ratio / 3), rtol=1e-2)
    np.testing.assert_allclose(t["sigma_xx"], p[0] * (1 - ratio / 3), rtol=1e-2)
    np.testing.assert_allclose(t["q_over_sigma3"], ratio / (1 - ratio / 3), atol=2e-2)
    assert np.all(np.diff(t["eps_axial"]) > 0)  # a larger q/p shortens the sample
    s = load_state(tmp_path / "sc.h5")
    assert s.contact_model.friction == 0.0


# ------------------------------------------------------------------ random perturbations
def test_perturbation_amplitude_zero_is_a_plain_run_and_a_seed_reproduces(dense):
    from openmm_gran.engine.cell import Loading

    state = load_state(dense)

    def run(amplitude=None, seed=0):
        sim = common.make_sim(state, "Numba", Loading.isotropic(P))
        if amplitude is None:
            sim.run(5 * 100)
            return sim, None
        return sim, common.perturb(sim, common.Perturbation(amplitude, 100, 5, seed))

    plain, _ = run()
    zero, rows0 = run(0.0)
    np.testing.assert_array_equal(zero.positions(), plain.positions())
    np.testing.assert_array_equal(zero.velocities(), plain.velocities())
    assert zero.step_count == plain.step_count == state.step + 500
    kicked, rows = run(0.1, seed=1)
    again, rows_again = run(0.1, seed=1)
    other, _ = run(0.1, seed=2)
    np.testing.assert_array_equal(kicked.positions(), again.positions())
    np.testing.assert_array_equal(np.asarray(rows), np.asarray(rows_again))
    assert not np.array_equal(kicked.positions(), other.positions())
    assert not np.array_equal(kicked.positions(), plain.positions())
    k0 = np.asarray(rows0, float)[:, common.PERTURBATION_COLUMNS.index("kinetic_after_kick")]
    k1 = np.asarray(rows, float)[:, common.PERTURBATION_COLUMNS.index("kinetic_after_kick")]
    # amplitude 0.1 <F_N> held 100 steps: kinetic energy ~1e-2 of the elastic energy per
    # kick, against ~1e-5 left by the loose equilibrium of the fixture
    assert np.all(k1 > 1e-3) and np.all(k1 > 30 * k0), (k0, k1)
    # no net force: the centre of mass does not drift (apart from the wrapped positions)
    v = kicked.velocities()
    m = kicked.static.mass
    assert np.linalg.norm((m[:, None] * v).sum(0)) < 1e-6 * np.sum(m * np.linalg.norm(v, axis=1))


def test_creep_stop_with_perturbations_creeps(dense, tmp_path):
    """Before the peak (ε = 5e-4, q/σ3 = 0.84-0.92 for this 150-grain A, with the
    homothetic compression or one servo per axis; at ε = 1e-3 the homothetic sample is
    past its peak, q/σ3 = 0.92 at 9e-4, and creeps without kicks) random kicks of 0.1 <F_N>
    make A creep (axial strain > 1e-3) far more than the same stop without kicks (the
    residual of the loose equilibrium criteria)."""
    state = load_state(dense)
    creep = {}
    for a in (0.0, 0.1):
        _, rows, stops = triaxial(
            state,
            P,
            0.0012,
            stops=[0.0005],
            inertial_number=1e-3,
            platform="Numba",
            tol=TOL,
            stop_out=tmp_path / f"{a}.h5",
            perturbation=common.Perturbation(a, 50, 100, seed=1),
        )
        t = np.asarray(rows)
        flag = t[:, TABLE_COLUMNS.index("stop")]
        assert sorted(flag[flag > 0]) == [1, 2]
        st = load_state(stop_path(tmp_path / f"{a}.h5", 0.0005))
        assert st.extras["equilibrated"] == 1
        tab = st.extras["perturbation/table"]
        assert tab.shape == (100, len(common.PERTURBATION_COLUMNS))
        assert st.extras["protocol"]["perturb_amplitude"] == pytest.approx(a)
        creep[a] = st.extras["perturbation/creep_strain"]
        np.testing.assert_allclose(st.extras["cell/stress"][0, 0], P, rtol=TOL.stress)
        eps_a = t[:, TABLE_COLUMNS.index("eps_axial")]
        e1, e2 = eps_a[flag == 1][0], eps_a[flag == 2][0]  # creep: 1 - L/L(stop)
        assert e2 - e1 == pytest.approx(creep[a][2] * (1 - e1), rel=1e-9, abs=1e-15)
    assert creep[0.1][2] > 5 * abs(creep[0.0][2]) and creep[0.1][2] > 1e-3, creep


def test_equilibrate_command_with_perturbations(dense, tmp_path):
    out, csv = tmp_path / "eq.h5", tmp_path / "kicks.csv"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "protocols.equilibrate",
            str(dense),
            "--out",
            str(out),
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
            "--perturb-amplitude",
            "0.1",
            "--perturb-every",
            "50",
            "--perturb-kicks",
            "20",
            "--perturb-seed",
            "4",
            "--table",
            str(csv),
            "--plot",
            str(tmp_path / "kicks.png"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert_png(tmp_path / "kicks.png")
    assert "creep strain" in r.stdout
    cols, t = _table(csv)
    assert cols == common.PERTURBATION_COLUMNS and len(t["kick"]) == 20
    np.testing.assert_array_equal(t["kick"], np.arange(1, 21))
    assert np.all(np.diff(t["step"]) == 50)
    assert np.all(t["kinetic_after_kick"] > 1e-3)
    s = load_state(out)
    assert s.extras["equilibrated"] == 1
    np.testing.assert_allclose(np.diag(s.extras["cell/stress"]), P, rtol=1e-2)
    assert s.extras["perturbation/creep_strain"].shape == (3,)
    assert s.extras["protocol"]["perturb_kicks"] == 20
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "protocols.equilibrate",
            str(dense),
            "--out",
            str(tmp_path / "x.h5"),
            "--table",
            str(tmp_path / "x.csv"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "--perturb-amplitude" in r.stderr


# ------------------------------------------------------------------ stress-controlled options
class _Called(Exception):
    pass


def _stress_controlled_kwargs(monkeypatch, tmp_path, *extra):
    """The arguments `python -m protocols.triaxial --stress-controlled ...` passes to
    stress_controlled (stopped there)."""
    from helpers import data_file

    from protocols import triaxial as tx

    got = {}

    def fake(state, max_stress_ratio, **kw):
        got.update(kw, max_stress_ratio=max_stress_ratio)
        raise _Called

    monkeypatch.setattr(tx, "stress_controlled", fake)
    with pytest.raises(_Called):
        tx.main(
            [
                str(data_file("dense_500.h5")),
                "--stress-controlled",
                "--max-stress-ratio",
                "0.2",
                "--out",
                str(tmp_path / "sc.h5"),
                "--table",
                str(tmp_path / "sc.csv"),
                "--quiet",
                *extra,
            ]
        )
    return got


def test_stress_controlled_honours_inertial_number(monkeypatch, tmp_path):
    """--inertial-number reaches the stress-controlled test (it was dropped, every level
    being equilibrated at I <= 1e-3 whatever was asked); without it, 1e-3 as before."""
    assert (
        _stress_controlled_kwargs(monkeypatch, tmp_path, "--inertial-number", "0.02")[
            "inertial_number"
        ]
        == 0.02
    )
    assert _stress_controlled_kwargs(monkeypatch, tmp_path)["inertial_number"] == 1e-3


def test_stress_controlled_refuses_lateral_stress(tmp_path, capsys):
    """--lateral-stress with --stress-controlled (which holds the state's p) is refused in
    one line before anything runs (it was silently ignored)."""
    from helpers import data_file

    from protocols import triaxial as tx

    rc = tx.main(
        [
            str(data_file("dense_500.h5")),
            "--stress-controlled",
            "--max-stress-ratio",
            "0.2",
            "--lateral-stress",
            "1e5",
            "--out",
            str(tmp_path / "sc.h5"),
            "--table",
            str(tmp_path / "sc.csv"),
            "--quiet",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "--lateral-stress does not apply to --stress-controlled" in err
    assert len(err.strip().splitlines()) == 1
    assert not list(tmp_path.iterdir())
    # the strain-controlled default of --inertial-number is unchanged
    args = tx.build_parser().parse_args(
        [
            str(data_file("dense_500.h5")),
            "--axial-strain",
            "0.01",
            "--out",
            "o.h5",
            "--table",
            "o.csv",
        ]
    )
    tx.check_stress_controlled_options(args)
    assert args.inertial_number == 1e-4
