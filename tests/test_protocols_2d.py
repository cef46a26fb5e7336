"""2D protocols: disk assembly (recipes A and C, `--dimension 2 --kappa`) and the biaxial test
(protocols.triaxial on a 2D state), checked against counts and formulas written here.

Small samples (80 disks, kappa = 1e4) at I = 1e-2 and the loose criteria of the engine
tests, so that the module takes well under a minute on one core.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from openmm_gran.files.state_file import load_state, save_state
from protocols.assemble import assemble
from protocols.common import Tolerances
from protocols.triaxial import TABLE_COLUMNS, triaxial

N = 80
KAPPA = 1e4
KN = 1e5
TOL = Tolerances.fast()


def _contacts(state):
    """Touching pairs of a 2D state by brute force over the 9 periodic images (here, not
    the project's neighbour search)."""
    x, r, L = state.position, state.radius, state.lengths
    pairs = []
    for i in range(state.n):
        for j in range(i + 1, state.n):
            d = x[j] - x[i]
            d -= L * np.round(d / L)
            if np.linalg.norm(d) < r[i] + r[j]:
                pairs.append((i, j))
    return np.array(pairs).reshape(-1, 2)


def _z_star(pairs, n, min_contacts):
    """Backbone coordination: grains with fewer than ``min_contacts`` contacts removed
    repeatedly (written here: 3 for frictionless disks, 2 for frictional ones)."""
    alive = np.ones(n, bool)
    keep = np.ones(len(pairs), bool)
    while True:
        cnt = np.bincount(pairs[keep].ravel(), minlength=n)
        drop = alive & (cnt < min_contacts)
        if not drop.any():
            break
        alive &= ~drop
        keep &= alive[pairs[:, 0]] & alive[pairs[:, 1]]
    return 2.0 * keep.sum() / alive.sum(), 1.0 - alive.mean()


@pytest.fixture(scope="module")
def disks(tmp_path_factory):
    d = tmp_path_factory.mktemp("disks")
    out = {}
    for recipe, mu in (("A", 0.0), ("C", 0.3)):
        state, m = assemble(
            recipe,
            N,
            KN / KAPPA,
            seed=2,
            platform="Numba",
            inertial_number=1e-2,
            tol=TOL,
            dimension=2,
            normal_stiffness=KN,
            polydispersity=0.3,
            friction=mu,
            density=1.0,
        )
        path = d / f"{recipe}.h5"
        save_state(state, path)
        out[recipe] = (path, m)
    return out


def test_disk_assembly_meets_the_target_and_the_2d_conventions(disks):
    for recipe, (path, m) in disks.items():
        s = load_state(path)
        assert s.dimension == 2 and s.position.shape == (N, 2)
        assert m["equilibrated"], recipe
        # radii uniform in [R_min, 13 R_min / 7]
        assert s.radius.max() / s.radius.min() <= 13 / 7 + 1e-12
        assert s.radius.max() / s.radius.min() > 1.6
        P = KN / KAPPA
        np.testing.assert_allclose(np.diag(s.extras["cell/stress"]), P, rtol=TOL.stress)
        assert s.extras["kappa"] == pytest.approx(KAPPA, rel=2 * TOL.stress)
        # area fraction, from the radii and the cell, here
        phi = np.pi * np.sum(s.radius**2) / np.prod(s.lengths)
        assert s.extras["phi"] == pytest.approx(phi, rel=1e-12)
        assert 0.78 < phi < 0.87, (recipe, phi)  # dense disk packings


def test_frictionless_disks_are_nearly_isostatic_and_C_is_poorly_coordinated(disks):
    sa = load_state(disks["A"][0])
    pairs = _contacts(sa)
    za, _ = _z_star(pairs, N, 3)
    # frictionless rigid disks: z* -> 4 (isostatic; 2 N_c = 4 N' - 2 for the periodic
    # backbone) from above as kappa grows; kappa = 1e4 adds ~1e-2
    assert 3.9 < za < 4.15, za
    assert disks["A"][1]["z_star"] == pytest.approx(za, abs=1e-12)
    sc = load_state(disks["C"][0])
    zc, x0c = _z_star(_contacts(sc), N, 2)
    assert disks["C"][1]["z_star"] == pytest.approx(zc, abs=1e-12)
    assert zc < za  # frictional: well below the frictionless isostatic value
    assert sc.contact_model.friction == pytest.approx(0.3)


def test_biaxial_table_columns_follow_their_definitions(disks, tmp_path):
    s = load_state(disks["C"][0])
    P = KN / KAPPA
    final, rows, _ = triaxial(
        s, P, 0.01, inertial_number=1e-3, platform="Numba", row_strain=1e-3, tol=TOL
    )
    t = np.asarray(rows, float)
    c = {k: t[:, i] for i, k in enumerate(TABLE_COLUMNS)}
    assert len(t) >= 10 and final.dimension == 2
    # axis 2 (y) compressed, axis 1 (x) lateral
    np.testing.assert_allclose(c["eps_axial"], c["eps_y"], rtol=0, atol=1e-15)
    assert c["eps_axial"][-1] == pytest.approx(0.01, rel=1e-3)
    np.testing.assert_allclose(
        c["q_over_sigma3"], (c["sigma_yy"] - c["sigma_xx"]) / c["sigma_xx"], rtol=1e-12
    )
    np.testing.assert_allclose(c["eps_vol"], 1 - (1 - c["eps_x"]) * (1 - c["eps_y"]), atol=1e-12)
    assert np.all(np.isnan(c["sigma_zz"]))
    np.testing.assert_allclose(c["p"], 0.5 * (c["sigma_xx"] + c["sigma_yy"]), rtol=1e-12)
    # the lateral stress held at P by the servo (mean over the path)
    assert np.mean(c["sigma_xx"][1:]) == pytest.approx(P, rel=0.05)
    # the deviator grows from 0 to a plastic plateau of order the friction-limited q/P
    assert abs(c["q_over_sigma3"][0]) <= 2.5 * TOL.stress  # both stresses within tol
    assert 0.2 < c["q_over_sigma3"].max() < 3


def test_assemble_command_2d_contract(tmp_path):
    out = tmp_path / "A2.h5"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "protocols.assemble",
            "--dimension",
            "2",
            "--recipe",
            "A",
            "--grains",
            "30",
            "--kappa",
            "1e3",
            "--out",
            str(out),
            "--seed",
            "1",
            "--friction",
            "0",
            "--inertial-number",
            "1e-2",
            "--stress-tol",
            "1e-2",
            "--force-tol",
            "1e-2",
            "--kinetic-tol",
            "1e-4",
            "--quiet",
            "--platform",
            "Numba",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    s = load_state(out)
    assert s.dimension == 2 and s.contact_model.friction == 0.0
    assert s.contact_model.normal == "linear"
    assert s.extras["kappa"] == pytest.approx(1e3, rel=2e-2)
    bad = subprocess.run(
        [
            sys.executable,
            "-m",
            "protocols.assemble",
            "--dimension",
            "2",
            "--recipe",
            "D",
            "--grains",
            "30",
            "--kappa",
            "1e3",
            "--out",
            str(tmp_path / "D2.h5"),
        ],
        capture_output=True,
        text=True,
    )
    assert bad.returncode != 0 and "2D" in bad.stderr
    nokappa = subprocess.run(
        [
            sys.executable,
            "-m",
            "protocols.assemble",
            "--dimension",
            "2",
            "--recipe",
            "A",
            "--grains",
            "30",
            "--out",
            str(tmp_path / "x.h5"),
        ],
        capture_output=True,
        text=True,
    )
    assert nokappa.returncode != 0 and "--kappa" in nokappa.stderr


def test_hinge_fit_recovers_a_known_flow_rule():
    """||de^P|| = (xi.ds - b)_+/E^P with a known xi, E^P, b and a flow direction, plus
    elastic misfits of the unloading probes (10 % of their size, along the flow): the fit
    on all probes returns xi, E^P, b and the flow direction."""
    from protocols.probe_study_2d import hinge_fit

    xi = np.array([np.cos(2.3), np.sin(2.3)])
    u = np.array([-0.6, 0.8])
    ep, b = 250.0, 0.01
    a = np.linspace(0, 2 * np.pi, 32, endpoint=False)
    ds = 0.08 * np.stack([np.cos(a), np.sin(a)], axis=1)
    mag = np.maximum(ds @ xi - b, 0) / ep
    pl = mag[:, None] * u
    pl[mag == 0] += 2e-6 * np.sign(ds[mag == 0] @ xi)[:, None] * u  # misfits
    f = hinge_fit(ds, pl)
    assert np.degrees(np.arccos(np.clip(np.array(f["xi"]) @ xi, -1, 1))) < 0.5
    assert f["plastic_modulus"] == pytest.approx(ep, rel=2e-2)
    assert f["bubble"] == pytest.approx(b, abs=3e-3)
    np.testing.assert_allclose(f["flow"], u, atol=1e-6)


def test_probe_study_decomposes_dem_strains_with_the_network_compliance(disks, tmp_path):
    """003 Sect. 6 on a small frictional disk state: the investigation point is reached;
    probes pointing to decreasing sigma2/sigma1 are elastic (DEM strain = M^E dsigma within
    a few %, M^E the inverse normal block of the 3x3 moduli); xi points to growing
    sigma2/sigma1; the files and figures are written."""
    from probes.moduli import compute_moduli
    from probes.network import contact_network
    from protocols.probe_study_2d import run_study, write_outputs

    s = load_state(disks["C"][0])
    res = run_study(
        s,
        zetas=(1.3,),
        directions=8,
        amplitudes=(0.004,),
        inertial_number=1e-3,
        platform="Numba",
        max_steps=100_000,
    )
    (pt,) = res["points"]
    # the point: sigma1 = P, sigma2 = 1.3 P, reached along the biaxial path
    assert pt["sigma_2"] / pt["sigma_1"] == pytest.approx(1.3, rel=2.5 * 1e-3)
    assert pt["sigma_1"] == pytest.approx(KN / KAPPA, rel=1.2 * TOL.stress)  # P of the state
    t = np.asarray(res["biaxial"], float)
    assert t[:-1, TABLE_COLUMNS.index("sigma_yy")].max() >= 1.3 * KN / KAPPA
    st = res["states"][0]
    C = np.asarray(compute_moduli(contact_network(st))["C"], float)
    ME = np.linalg.inv(C[:2, :2])
    np.testing.assert_allclose(
        [[pt["ME_11"], pt["ME_12"]], [pt["ME_21"], pt["ME_22"]]], ME, rtol=1e-12
    )
    xi_th = np.array([-pt["sigma_2"], pt["sigma_1"]])
    elastic = 0
    for r in res["probes"]:
        assert r["converged"]
        ds = np.array([r["dsigma_1"], r["dsigma_2"]])
        de = np.array([r["deps_1"], r["deps_2"]])
        np.testing.assert_allclose(
            de, [r["deps_el_1"] + r["deps_pl_1"], r["deps_el_2"] + r["deps_pl_2"]], rtol=1e-12
        )
        if ds @ xi_th < -0.5 * np.linalg.norm(ds) * np.linalg.norm(xi_th):
            # unloading the stress ratio: the contact network responds elastically
            np.testing.assert_allclose(de, ME @ ds, rtol=0.1, atol=0.05 * np.abs(ME @ ds).max())
            elastic += 1
    assert elastic >= 2
    if np.isfinite(pt["xi_deg"]):
        xi = np.array([np.cos(np.radians(pt["xi_deg"])), np.sin(np.radians(pt["xi_deg"]))])
        assert xi @ xi_th > 0
    write_outputs(res, tmp_path / "study")
    for f in (
        "biaxial.csv",
        "points.csv",
        "probes.csv",
        "study.json",
        "fig26_biaxial.png",
        "fig27_increments.png",
        "fig28_decomposition.png",
        "fig29_plastic.png",
    ):
        assert (tmp_path / "study" / f).stat().st_size > 0, f


def test_rigid_disk_limit_intervals_and_stress_steps(disks):
    """Intervals between rearrangements from hand-made rows, then the stress-controlled
    biaxial steps of a frictionless disk packing: the q/p of each step, rearrangements
    flagged exactly where the backbone contact list changed, z* near 4; frictional states
    refused."""
    from protocols.rigid_disk_limit import intervals, stability_ranges

    # rows: q/p, z*, changed, rearrangement, equilibrated, steps
    rows = [
        [0.01, 4, 0, 0, 1, 10],
        [0.02, 4, 3, 1, 1, 10],
        [0.03, 4, 0, 0, 1, 10],
        [0.04, 4, 0, 0, 1, 10],
        [0.05, 4, 2, 1, 1, 10],
        [0.06, 4, 1, 1, 0, 10],
    ]
    np.testing.assert_allclose(intervals(rows), [0.02, 0.03])
    s = load_state(disks["A"][0])
    steps = stability_ranges(s, step=0.02, max_stress_ratio=0.06, platform="Numba", tol=TOL)
    assert [r[0] for r in steps] == pytest.approx([0.02, 0.04, 0.06])
    for r in steps:
        assert r[3] == int(r[2] > 0)
        if r[4]:
            assert 3.8 < r[1] < 4.3  # frictionless disks stay nearly isostatic
    with pytest.raises(Exception, match="frictionless 2D"):
        stability_ranges(load_state(disks["C"][0]), step=0.02, max_stress_ratio=0.02)


def test_equilibrate_command_holds_a_disk_packing_at_its_own_or_a_new_pressure(disks, tmp_path):
    """protocols.equilibrate on disks: two stress axes in N/m (the state's own diagonal
    stress by default, or --pressure); 3 values are refused, naming the 2D state, and so are
    the perturbations (their table is 3D)."""
    path, m = disks["C"]
    st = load_state(path)
    sig0 = np.diag(st.extras["cell/stress"])[:2]
    out = tmp_path / "eq.h5"
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "protocols.equilibrate",
            str(path),
            "--out",
            str(out),
            "--pressure",
            str(1.2 * sig0.mean()),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr
    assert "P[N/m]" in p.stdout
    eq = load_state(out)
    assert eq.dimension == 2 and eq.extras["equilibrated"] == 1
    sig = np.diag(eq.extras["cell/stress"])[:2]
    assert np.abs(sig / (1.2 * sig0.mean()) - 1).max() < 2e-3
    for bad, word in (
        (["--stresses", "1,1,1"], "2 values"),
        (["--perturb-amplitude", "0.1"], "2D"),
    ):
        q = subprocess.run(
            [
                sys.executable,
                "-m",
                "protocols.equilibrate",
                str(path),
                "--out",
                str(tmp_path / "bad.h5"),
                "--quiet",
            ]
            + bad,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert q.returncode == 2 and word in q.stderr and "Traceback" not in q.stderr
        assert not (tmp_path / "bad.h5").exists()


def test_isotropic_and_oedometric_cycles_of_disks(disks, tmp_path):
    """The stress-level cycles on disks: isotropic on both axes, oedometric along y with x
    fixed; stresses in N/m, sigma_zz NaN, K0 = σxx/σyy; eps_vol = 1 - A/A0, checked against
    the solid fractions (Φ A is the disks' area)."""
    from protocols.isotropic import TABLE_COLUMNS as COLS
    from protocols.isotropic import isotropic_cycle
    from protocols.oedometric import oedometric_cycle

    path, m = disks["C"]
    st = load_state(path)
    sig0 = np.diag(st.extras["cell/stress"])
    p0 = float(sig0.mean())
    _, rows, states = isotropic_cycle(
        st, 2.0 * p0, factor=2.0, start_pressure=p0, platform="Numba", tol=TOL
    )
    assert [r[1] for r in rows] == [1, -1]
    phi0 = st.solid_fraction
    for r, _s in zip(rows, states):
        row = dict(zip(COLS, r))
        assert np.isnan(row["sigma_zz"]) and row["equilibrated"] == 1
        assert row["pressure"] == pytest.approx(row["target"], rel=1e-2)
        assert row["pressure"] == pytest.approx(0.5 * (row["sigma_xx"] + row["sigma_yy"]))
        assert row["k0"] == pytest.approx(row["sigma_xx"] / row["sigma_yy"])
        assert row["eps_vol"] == pytest.approx(1 - phi0 / row["phi"], abs=1e-9)
    assert rows[0][10] > 0  # compressed at twice the pressure
    _, rows, states = oedometric_cycle(
        st, 2.0 * sig0[1], factor=2.0, start_stress=sig0[1], platform="Numba", tol=TOL, unload=False
    )
    row = dict(zip(COLS, rows[0]))
    assert row["sigma_yy"] == pytest.approx(2.0 * sig0[1], rel=1e-2)
    assert row["k0"] == pytest.approx(row["sigma_xx"] / row["sigma_yy"])
    assert np.isnan(row["sigma_zz"])
    L0, L1 = np.diag(st.cell), np.diag(states[0].cell)
    assert L1[0] == pytest.approx(L0[0], rel=1e-12) and L1[1] < L0[1]
