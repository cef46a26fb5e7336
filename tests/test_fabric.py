"""openmm_gran.analysis.fabric: P(cos θ) and its Legendre fits, slab profiles of Φ and z, wave
speeds, each against a computation written here."""

import numpy as np
import pytest
from test_transverse_isotropy import CONST, ti_stiffness

from openmm_gran.analysis import measures
from openmm_gran.analysis.fabric import (
    legendre_coefficients,
    orientation_distribution,
    slab_profiles,
    wave_speeds,
)
from openmm_gran.state.packing import granular_gas
from probes import lattices


def _sample_normals(A2, A4, n, axis, seed):
    """n unit normals whose x = |n_axis| has the density 1 + A2 Q2 + A4 Q4 on [0, 1]
    (rejection sampling), random azimuth and sign."""
    rng = np.random.default_rng(seed)

    def q(x):
        return 1 + A2 * (3 * x**2 - 1) + A4 * (35 * x**4 - 30 * x**2 + 3)

    top = q(np.linspace(0, 1, 2001)).max()
    xs = []
    while sum(len(a) for a in xs) < n:
        x = rng.random(4 * n)
        xs.append(x[rng.random(4 * n) * top < q(x)])
    x = np.concatenate(xs)[:n] * rng.choice([-1.0, 1.0], n)
    phi = rng.uniform(0, 2 * np.pi, n)
    s = np.sqrt(1 - x**2)
    lat = np.stack([s * np.cos(phi), s * np.sin(phi)], 1)
    out = np.empty((n, 3))
    out[:, axis] = x
    out[:, [k for k in range(3) if k != axis]] = lat
    return out


@pytest.mark.parametrize("axis,seed", [(2, 1), (0, 2), (2, 3)])
def test_known_legendre_coefficients_recovered(axis, seed):
    A2, A4, n = 0.18, -0.05, 200_000
    nrm = _sample_normals(A2, A4, n, axis, seed)
    d = orientation_distribution(nrm, axis, bins=25)
    x = np.abs(nrm[:, axis])
    # standard errors of the moment estimators, computed from the sample
    se2 = 5 / 2 * np.std((3 * x**2 - 1) / 2) / np.sqrt(n)
    se4 = 9 / 8 * np.std((35 * x**4 - 30 * x**2 + 3) / 8) / np.sqrt(n)
    se6 = 13 / 16 * np.std((231 * x**6 - 315 * x**4 + 105 * x**2 - 5) / 16) / np.sqrt(n)
    for order in ("order4", "order6"):
        assert abs(d[order]["A2"] - A2) < 4 * se2
        assert abs(d[order]["A4"] - A4) < 4 * se4
    assert abs(d["order6"]["A6"]) < 4 * se6  # the density has no order 6
    assert d["order4"]["A2"] == d["order6"]["A2"]  # orthogonal projections
    # [Roux-review] Eqs. 15, 17 as measures.orientation_coefficients writes them
    oc = measures.orientation_coefficients(nrm, axis)
    assert d["order4"]["A2"] == pytest.approx(oc["A2"], rel=1e-10)
    assert d["order4"]["A4"] == pytest.approx(oc["A4"], rel=1e-10)
    dens = np.array(d["density"])
    assert np.sum(dens * np.diff(d["edges"])) == pytest.approx(1.0)
    # the histogram follows the fit within its counting noise
    xc = np.array(d["centres"])
    expected = 1 + A2 * (3 * xc**2 - 1) + A4 * (35 * xc**4 - 30 * xc**2 + 3)
    assert d["order4"]["rms_deviation"] < 0.03 and np.abs(dens - expected).max() < 0.06


def test_aligned_and_isotropic_limits():
    # every normal along the axis: x = 1, P_l(1) = 1, A_l = (2l + 1)/k_l exactly
    c = legendre_coefficients(np.ones(10), 6)
    assert c == pytest.approx({"A2": 5 / 2, "A4": 9 / 8, "A6": 13 / 16}, rel=1e-14)
    # isotropic: uniform x; the coefficients vanish within their noise
    x = np.random.default_rng(5).random(100_000)
    assert all(abs(v) < 0.02 for v in legendre_coefficients(x, 6).values())
    with pytest.raises(ValueError, match="axis"):
        orientation_distribution(np.eye(3), 3)


def _shifted_cubic(n, axis):
    st = lattices.simple_cubic(n)
    a = st.cell[0, 0] / n
    st.position[:, axis] += a / 4  # layer planes at the centres of the odd slabs
    return st, a


@pytest.mark.parametrize("axis", [0, 2])
def test_profiles_of_a_simple_cubic_lattice(axis):
    """Slabs of half a lattice spacing: a slab centred on a layer holds the middle zone of
    its spheres, the next one the two outer zones, in closed form; z = 6 everywhere."""
    n = 3
    st, a = _shifted_cubic(n, axis)
    R = float(st.radius[0])
    prof = slab_profiles(st, axis, n_slabs=2 * n)
    mid = np.pi * (R**2 * a / 2 - 2 * (a / 4) ** 3 / 3)  # |t| <= a/4
    outer = 4 / 3 * np.pi * R**3 - mid
    slab = n * n * a * a * a / 2
    phi = np.array(prof["phi"])
    np.testing.assert_allclose(phi[1::2], n * n * mid / slab, rtol=1e-12)
    np.testing.assert_allclose(phi[0::2], n * n * outer / slab, rtol=1e-12)
    assert np.mean(phi) == pytest.approx(4 / 3 * np.pi * R**3 / a**3, rel=1e-12)
    assert prof["z"][1::2] == [6.0] * n and prof["grains"][1::2] == [n * n] * n
    assert prof["grains"][0::2] == [0] * n  # no centre in the even slabs


@pytest.mark.parametrize("seed", [1, 2])
def test_profiles_of_a_gas_against_monte_carlo(seed):
    """A random gas: Φ per slab against the fraction of random points inside a grain (an
    independent estimate), and the total solid volume conserved, periodic or bounded."""
    st = granular_gas(150, 0.3, 1e-3, 0.2, seed)
    L = np.diag(st.cell)
    prof = slab_profiles(st, 2, n_slabs=4)
    vol = np.sum(np.array(prof["phi"]) * L[0] * L[1] * L[2] / 4)
    assert vol == pytest.approx(np.sum(4 / 3 * np.pi * st.radius**3), rel=1e-12)
    rng = np.random.default_rng(seed + 10)
    pts = rng.random((60_000, 3)) * L
    inside = np.zeros(len(pts), bool)
    for c, r in zip(st.position, st.radius):
        dx = pts - c
        dx -= L * np.round(dx / L)
        inside |= np.einsum("ij,ij->i", dx, dx) < r * r
    k = np.minimum((pts[:, 2] / (L[2] / 4)).astype(int), 3)
    mc = np.array([inside[k == j].mean() for j in range(4)])
    se = np.sqrt(mc * (1 - mc) / np.bincount(k, minlength=4))
    assert np.all(np.abs(np.array(prof["phi"]) - mc) < 4 * se)
    # bounded: the slabs tile [lo, hi]; parts outside are not counted
    lo, hi = 0.25 * L[2], 0.75 * L[2]
    b = slab_profiles(st, 2, n_slabs=2, bounds=(lo, hi))
    sel = (pts[:, 2] >= lo) & (pts[:, 2] < hi)
    assert not b["periodic"]
    assert np.mean(b["phi"]) == pytest.approx(inside[sel].mean(), abs=4 * se.max())


def _iso(B, G):
    C = np.zeros((6, 6))
    C[:3, :3] = B - 2 * G / 3
    C[np.arange(3), np.arange(3)] = B + 4 * G / 3
    C[np.arange(3, 6), np.arange(3, 6)] = G
    return C


def test_wave_speeds_isotropic_and_transversely_isotropic():
    rho, B, G = 1600.0, 2.1e8, 1.3e8
    for axis in range(3):
        w = wave_speeds(_iso(B, G), rho, axis)
        vp, vs = np.sqrt((B + 4 * G / 3) / rho), np.sqrt(G / rho)
        assert w["along"]["V_P"] == pytest.approx(vp) and w["across"]["V_P"] == pytest.approx(vp)
        for k in ("V_SV", "V_SH"):
            assert w["across"][k] == pytest.approx(vs)
        assert w["along"]["V_S"] == pytest.approx(vs)
        C = ti_stiffness(axis, **CONST)
        lat = [k for k in range(3) if k != axis]
        shear = {frozenset((1, 2)): 3, frozenset((0, 2)): 4, frozenset((0, 1)): 5}
        c44 = C[shear[frozenset(lat)], shear[frozenset(lat)]]
        c55 = C[shear[frozenset((axis, lat[0]))], shear[frozenset((axis, lat[0]))]]
        w = wave_speeds(C, rho, axis)
        assert w["along"]["V_P"] == pytest.approx(np.sqrt(C[axis, axis] / rho), rel=1e-12)
        assert w["along"]["V_S"] == pytest.approx(np.sqrt(c55 / rho), rel=1e-12)
        assert w["across"]["V_P"] == pytest.approx(np.sqrt(C[lat[0], lat[0]] / rho), rel=1e-12)
        assert w["across"]["V_SV"] == pytest.approx(np.sqrt(c55 / rho), rel=1e-12)
        assert w["across"]["V_SH"] == pytest.approx(np.sqrt(c44 / rho), rel=1e-12)
    with pytest.raises(ValueError, match="density"):
        wave_speeds(_iso(B, G), 0.0)


def test_wave_speeds_2d_isotropic():
    lam, mu, rho = 3e4, 2e4, 0.8  # N/m and kg/m^2
    C = np.array([[lam + 2 * mu, lam, 0], [lam, lam + 2 * mu, 0], [0, 0, mu]])
    w = wave_speeds(C, rho, 1)
    assert w["along"]["V_P"] == pytest.approx(np.sqrt((lam + 2 * mu) / rho))
    assert w["across"]["V_SV"] == pytest.approx(np.sqrt(mu / rho))


def test_command_json_keys_documented_and_errors(tmp_path):
    import json
    import re
    import subprocess
    import sys
    from pathlib import Path

    from helpers import data_file

    doc = (Path(__file__).resolve().parents[1] / "docs" / "OUTPUTS.md").read_text()
    part = doc.split("## `python -m openmm_gran.analysis.fabric", 1)[1].split("\n## ", 1)[0]
    documented = set(re.findall(r"`([A-Za-z_0-9]+)`", part))
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "openmm_gran.analysis.fabric",
            str(data_file("dense_500.h5")),
            "--slabs",
            "4",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    keys = (
        set(out)
        | set(out["orientation"])
        | set(out["profiles"])
        | set(out["orientation"]["order6"])
    )
    assert keys <= documented, keys - documented
    assert len(out["profiles"]["phi"]) == 4 and out["orientation"]["n"] > 0
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "openmm_gran.analysis.fabric",
            str(data_file("dense_500.h5")),
            "--bounds",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "--bounds" in r.stderr and "Traceback" not in r.stderr
