"""Stiffness matrices and elastic moduli (probes.stiffness, probes.moduli, probes.estimates)."""

import json
import subprocess
import sys

import numpy as np
import pytest
from helpers import shared_data  # noqa: E402

from openmm_gran.contact.numpy_law import normal_energy, pair_constants
from probes import lattices
from probes._load import load_state
from probes.estimates import estimates
from probes.moduli import compute_moduli, isotropic_averages
from probes.network import DofLayout, contact_network
from probes.stiffness import geometric_stiffness, structural_stiffness

DENSE = shared_data("dense_500.h5")


@pytest.fixture(scope="module")
def dense():
    return load_state(DENSE)


@pytest.fixture(scope="module")
def dense_moduli(dense):
    net = contact_network(dense)
    return net, compute_moduli(net)


def _lattice_constants(net):
    d = np.linalg.norm(net.branch, axis=1).mean()
    return net.kn.mean(), net.kt.mean(), d


def test_simple_cubic_closed_form():
    """sc, frictional: C11 = K_N/d, C12 = 0, C44 = K_T/(2d) (affine, exact by symmetry)."""
    net = contact_network(lattices.simple_cubic(3, overlap=2e-7))
    C = np.array(compute_moduli(net)["C"])
    kn, kt, d = _lattice_constants(net)
    ref = np.zeros((6, 6))
    ref[:3, :3] = np.eye(3) * kn / d
    ref[3:, 3:] = np.eye(3) * kt / (2 * d)
    np.testing.assert_allclose(C, ref, atol=1e-9 * kn / d)


@pytest.mark.parametrize("tangential", ["mindlin", "none"])
def test_fcc_closed_form(tangential):
    """fcc, nearest-neighbour distance d: C11 = sqrt2 (K_N+K_T)/d, C12 = (K_N-K_T)/(sqrt2 d),
    C44 = (K_N+K_T)/(sqrt2 d); frictionless K_T = 0 (Cauchy relation C12 = C44)."""
    net = contact_network(lattices.fcc(2, overlap=3e-7, tangential=tangential))
    m = compute_moduli(net)
    C = np.array(m["C"])
    kn, kt, d = _lattice_constants(net)
    s2 = np.sqrt(2.0)
    ref = np.zeros((6, 6))
    ref[:3, :3] = (kn - kt) / (s2 * d)
    ref[np.arange(3), np.arange(3)] = s2 * (kn + kt) / d
    ref[3:, 3:] = np.eye(3) * (kn + kt) / (s2 * d)
    np.testing.assert_allclose(C, ref, atol=1e-9 * kn / d)
    B, G = isotropic_averages(C)
    assert m["bulk_modulus"] == pytest.approx(B)
    # Hertz: K_N = 1.5 k_H h^0.5 with k_H = (4/3) E* sqrt(R/2)
    E, nu, R = 70e9, 0.3, 0.5e-3
    kH = 4 / 3 * E / (2 * (1 - nu**2)) * np.sqrt(R / 2)
    assert kn == pytest.approx(1.5 * kH * np.sqrt(3e-7), rel=1e-12)


def test_dense_symmetry_and_bounds(dense_moduli):
    net, m = dense_moduli
    C = np.array(m["C"])
    assert np.abs(C - C.T).max() < 1e-10 * np.abs(C).max()
    assert np.all(np.linalg.eigvalsh(C) > 0)
    assert m["solver"]["relative_residual"] < 1e-8
    e = estimates(net)
    B, G = m["bulk_modulus"], m["shear_modulus"]
    # values measured on this network (the bounds themselves are recomputed by hand in
    # test_theory_probes.py): B_R = 178.7 MPa < B = 206.4 MPa < B_V = 215.6 MPa,
    # G = 206.3 MPa < G_V(spin) = 289.0 MPa < G_V = 289.2 MPa
    assert B == pytest.approx(206.39e6, rel=1e-3)
    assert G == pytest.approx(206.32e6, rel=1e-3)
    assert e["B_reuss"] == pytest.approx(178.70e6, rel=1e-3)
    assert e["B_voigt"] == pytest.approx(215.60e6, rel=1e-3)
    assert e["G_voigt_spin"] == pytest.approx(289.02e6, rel=1e-3)
    assert e["B_reuss"] < B < e["B_voigt"]
    assert G < e["G_voigt_spin"] <= e["G_voigt"] * (1 + 1e-12)
    # C <= C_voigt as quadratic forms, and B_reuss <= 1/S_P(sigma direction)
    assert np.linalg.eigvalsh(np.array(e["C_voigt"]) - C).min() > -1e-9 * np.abs(C).max()
    s = np.array(e["stress_direction"])
    assert e["B_reuss"] <= 1.0 / (s @ np.linalg.solve(C, s))
    # closed formulas of [Roux-review] close to the discrete ones for this monodisperse packing
    assert e["B_voigt_eq23"] == pytest.approx(e["B_voigt"], rel=0.02)
    assert e["B_reuss_eq32"] == pytest.approx(e["B_reuss"], rel=0.02)
    assert m["pressure"] == pytest.approx(1e5, rel=0.01)


def test_rotation_invariance(dense, dense_moduli):
    """A 90 degree rotation (x, y, z) -> (y, z, x) of the packing permutes C; B, G unchanged."""
    _, m = dense_moduli
    st = dense.copy()
    perm = [1, 2, 0]
    st.position = dense.position[:, perm]
    st.cell = np.diag(np.diag(dense.cell)[perm])
    m2 = compute_moduli(contact_network(st))
    assert m2["bulk_modulus"] == pytest.approx(m["bulk_modulus"], rel=1e-9)
    assert m2["shear_modulus"] == pytest.approx(m["shear_modulus"], rel=1e-9)
    # C'_IJ = C_perm(I) perm(J): new axis a is old axis perm[a]
    vp = [1, 2, 0, 4, 5, 3]  # Voigt: 23->31(=13), 13->21(=12), 12->32(=23)
    C, C2 = np.array(m["C"]), np.array(m2["C"])
    np.testing.assert_allclose(C2, C[np.ix_(vp, vp)], rtol=1e-8, atol=1e-9 * np.abs(C).max())


def test_amg_matches_direct(dense, dense_moduli):
    net, m = dense_moduli
    m2 = compute_moduli(net, direct_max=0)
    assert m2["solver"]["method"] == "amg-pcg"
    assert m2["solver"]["relative_residual"] < 1e-6 and max(m2["solver"]["cg_iterations"]) < 100
    np.testing.assert_allclose(m2["C"], m["C"], rtol=1e-6, atol=1e-6 * np.abs(m["C"]).max())


def test_frictionless_dense(dense):
    net = contact_network(dense, "none")
    m = compute_moduli(net)
    assert m["pinning"]["rotations_pinned_frictionless"] == int((~net.rattler).sum())
    # nearly isostatic frictionless backbone: G << B ([Roux-review] Fig. 14), B near Reuss; values
    # measured on this network: B = 183.6 MPa, G = 9.75 MPa (G/B = 0.053), B_R = 178.7 MPa
    assert m["bulk_modulus"] == pytest.approx(183.55e6, rel=1e-3)
    assert m["shear_modulus"] == pytest.approx(9.745e6, rel=1e-2)
    e = estimates(net)
    assert e["B_reuss"] < m["bulk_modulus"] < e["B_voigt"]
    assert m["bulk_modulus"] / e["B_reuss"] - 1 == pytest.approx(0.0271, abs=2e-3)


def test_geometric_stiffness_is_hertz_hessian():
    """Frictionless: U.(K1+K2).U equals the second derivative of the Hertz energy along U
    (strain DOFs included), computed by finite differences."""
    st = lattices.fcc(2, overlap=2e-5, tangential="none")  # large h: K2/K1 ~ h/r
    rng = np.random.default_rng(0)
    st.position = st.position + rng.normal(size=st.position.shape) * 1e-6
    net = contact_network(st)
    lay = DofLayout(net.n, rotations=False, strain=True)
    K = structural_stiffness(net, lay) + geometric_stiffness(net, lay)
    assert abs(K - K.T).max() < 1e-9 * abs(K).max()
    c = pair_constants(net.i, net.j, st.radius, st.material, st.materials, st.mass)

    def energy(U):
        u = U[: 3 * net.n].reshape(-1, 3)
        g = U[lay.strain0 :]
        eps = np.array(
            [[g[0], g[5] / 2, g[4] / 2], [g[5] / 2, g[1], g[3] / 2], [g[4] / 2, g[3] / 2, g[2]]]
        )
        r = net.branch - (u[net.i] - u[net.j] + net.branch @ eps.T)
        h = net.radius[net.i] + net.radius[net.j] - np.linalg.norm(r, axis=1)
        return normal_energy(h, c.hertz).sum()

    for _ in range(3):
        U = rng.normal(size=lay.size)
        U[: 3 * net.n] *= 1e-7
        U[lay.strain0 :] *= 1e-4
        s = 1e-2
        fd = (energy(s * U) - 2 * energy(0 * U) + energy(-s * U)) / s**2
        assert U @ (K @ U) == pytest.approx(fd, rel=2e-5)
        K1 = structural_stiffness(net, lay)
        assert abs(U @ (K1 @ U) - fd) > 1e-3 * abs(fd)  # K2 matters at this U
        assert U @ (K1 @ U) > fd  # K2 negative ([Roux-lectures-1])


def test_cli_json_and_errors(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "probes.moduli", DENSE, "--json", "--tangential", "none"],
        capture_output=True,
        text=True,
        check=True,
    )
    d = json.loads(out.stdout)
    for k in (
        "C",
        "bulk_modulus",
        "shear_modulus",
        "pressure",
        "coordination",
        "backbone_coordination",
        "rattler_fraction",
    ):
        assert k in d
    assert np.array(d["C"]).shape == (6, 6)
    assert d["tangential"] == "none"
    bad = tmp_path / "bad.h5"
    bad.write_text("not hdf5")
    for path in (str(bad), str(tmp_path / "missing.h5")):
        r = subprocess.run(
            [sys.executable, "-m", "probes.moduli", path, "--json"], capture_output=True, text=True
        )
        assert r.returncode == 2 and r.stdout == ""
        assert path in r.stderr and "Traceback" not in r.stderr
