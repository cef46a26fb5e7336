"""Static elastoplastic directional stress probes (probes.stress_probes)."""

import json
import subprocess
import sys

import numpy as np
import pytest
from helpers import shared_data  # noqa: E402

from probes._load import load_state
from probes.moduli import compute_moduli
from probes.network import contact_network
from probes.stiffness import contact_stiffness, plastic_contacts, sliding_contacts
from probes.stress_probes import StressProbe, directions, probe_campaign

DENSE = shared_data("dense_500.h5")


@pytest.fixture(scope="module")
def net():
    return contact_network(load_state(DENSE))


def test_elastic_state_probes_are_elastic(net):
    """dense_500 has no tangential force: no contact at the Coulomb limit, every probe is
    elastic and the stress-controlled compliance is the inverse of the strain-controlled C."""
    C = np.array(compute_moduli(net)["C"])
    out = probe_campaign(net, count=8, amplitude=50.0)
    ME = np.array(out["elastic_compliance"])
    np.testing.assert_allclose(ME, np.linalg.inv(C), rtol=1e-8, atol=1e-10 * np.abs(ME).max())
    assert out["sliding_candidates"] == 0 and out["plastic_directions"] == 0
    for r in out["probes"]:
        np.testing.assert_allclose(
            r["strain"], ME @ np.array(r["stress_increment"]), rtol=1e-8, atol=1e-12
        )
        assert r["sliding"] == 0 and r["normalized_second_order_work"] > 0.5
    d = directions(16)
    assert np.allclose(np.linalg.norm(d, axis=1), 1) and np.allclose(d[:, 0], d[:, 1])


def test_sliding_status_is_consistent(net):
    """10% of the backbone contacts put at the Coulomb limit (seeded): the returned increment
    solves K(dU) U = F with the contact stiffness evaluated at its own dU (the sliding set is
    a fixed point), some directions slide and give plastic strain, none beyond the
    candidates."""
    n2 = contact_network(load_state(DENSE))
    rng = np.random.default_rng(0)
    a = np.flatnonzero(n2.active)
    sel = rng.choice(a, len(a) // 10, replace=False)
    t = np.cross(n2.normal[sel], rng.normal(size=(len(sel), 3)))
    n2.ft[sel] = n2.friction * n2.fn[sel, None] * t / np.linalg.norm(t, axis=1)[:, None]
    probe = StressProbe(n2)
    assert probe.candidates == len(sel)
    cand = sliding_contacts(n2)[n2.active]
    plastic_seen = 0
    for _k, d in enumerate(directions(8)):
        ds = 100.0 * d
        r = probe.solve(ds, return_increment=True)
        F = np.zeros(probe.Ke.shape[0])
        F[probe.sc] = n2.volume * ds
        U = r["increment"]
        dU = probe.Gf @ U
        pl = plastic_contacts(n2, dU)
        assert pl.sum() == r["sliding"] and np.all(cand[pl])
        K = probe.Gf.T @ contact_stiffness(n2, dU=dU) @ probe.Gf
        assert np.linalg.norm(K @ U - F) < 1e-8 * np.linalg.norm(F)
        np.testing.assert_allclose(U[probe.sc], r["strain"], rtol=1e-9, atol=1e-18)
        plastic_seen += r["sliding"] > 0
        if r["sliding"] == 0:
            assert np.abs(r["plastic_strain"]).max() < 1e-9 * np.abs(r["strain"]).max()
    assert plastic_seen >= 4


def test_stress_probes_cli_workers():
    base = [sys.executable, "-m", "probes.stress_probes", DENSE, "--json", "--directions", "4"]
    one = json.loads(subprocess.run(base, capture_output=True, text=True, check=True).stdout)
    two = json.loads(
        subprocess.run(base + ["--workers", "2"], capture_output=True, text=True, check=True).stdout
    )
    assert len(one["probes"]) == len(two["probes"]) == 4 and two["workers"] == 2
    for p, q in zip(one["probes"], two["probes"]):
        np.testing.assert_allclose(p["strain"], q["strain"], rtol=1e-10)
    r = subprocess.run(base[:3] + ["/nonexistent.h5"], capture_output=True, text=True)
    assert r.returncode == 2 and "nonexistent.h5" in r.stderr


# ------------------------------------------------------------------ disks
def test_disk_campaign_spans_the_sigma1_sigma2_plane_and_is_elastic(tmp_path):
    """The static campaign on disks: directions (cos a, sin a, 0) over (11, 22, 12) in N/m,
    plane coordinates (axial, lateral) = (22, 11); this packing has F_T = 0, so every probe
    is elastic and its strain is C^-1 dsigma with C of the 3x3 moduli (computed here);
    the command takes the 2D state, refuses --axis and --dynamic."""
    from helpers import disks_40

    from openmm_gran.files.state_file import save_state

    st = disks_40()
    net = contact_network(st)
    C = np.array(compute_moduli(net)["C"])
    out = probe_campaign(net, count=8, amplitude=2.0)
    assert out["dimension"] == 2 and out["plastic_directions"] == 0
    for k, r in enumerate(out["probes"]):
        a = 2 * np.pi * k / 8
        ds = np.array(r["stress_increment"])
        np.testing.assert_allclose(ds, [2 * np.cos(a), 2 * np.sin(a), 0.0], atol=1e-12)
        e = np.linalg.solve(C, ds)
        np.testing.assert_allclose(r["strain"], e, rtol=1e-7, atol=1e-9 * np.abs(e).max())
        assert r["stress_plane"] == pytest.approx([ds[1], ds[0]])
        assert r["strain_plane"] == pytest.approx([e[1], e[0]])
        assert r["normalized_second_order_work"] > 0.5
    path = tmp_path / "disks.h5"
    save_state(st, path)
    p = subprocess.run(
        [sys.executable, "-m", "probes.stress_probes", str(path), "--json", "--directions", "4"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["dimension"] == 2
    for bad in (["--axis", "1"], ["--dynamic"]):
        q = subprocess.run(
            [sys.executable, "-m", "probes.stress_probes", str(path)] + bad,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert q.returncode == 2 and bad[0] in q.stderr and "Traceback" not in q.stderr
