"""Tests of openmm_gran.analysis.measures on configurations whose answers are known by
construction."""

from __future__ import annotations

from math import gamma
from pathlib import Path

import numpy as np
import pytest

from openmm_gran.analysis import measures as M
from openmm_gran.state.state import ContactModel, Contacts, Materials, State

R = 0.5e-3  # grain radius (m)
D = 2 * R
E, NU = 70e9, 0.3
DATA = Path(__file__).resolve().parents[1] / "data" / "dense_500.h5"


def lattice_state(kind: str, cells: int, squeeze: float = 1e-4, friction: float = 0.3):
    """Simple cubic ("sc") or fcc lattice of touching grains, spacing reduced by `squeeze`."""
    if kind == "sc":
        basis = np.zeros((1, 3))
        a = D
    else:
        basis = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
        a = D * np.sqrt(2.0)
    a *= 1.0 - squeeze
    g = np.stack(np.meshgrid(*[np.arange(cells)] * 3, indexing="ij"), -1).reshape(-1, 3)
    x = ((g[:, None, :] + basis[None]) * a).reshape(-1, 3)
    # a small offset, so that some contacts cross the periodic boundary with image != 0
    x += 0.3 * a
    n = len(x)
    return State(
        radius=np.full(n, R),
        position=x,
        cell=np.eye(3) * cells * a,
        contact_model=ContactModel(friction=friction),
    ), a


def hertz_force(h):
    """Hertz force of two equal glass spheres, written out independently of contact_numpy."""
    estar = E / (2 * (1 - NU**2))
    return 4.0 / 3.0 * estar * np.sqrt(R / 2) * h**1.5


def q2(x):
    return 3 * x**2 - 1


def q4(x):
    return 35 * x**4 - 30 * x**2 + 3


def sample_density(a2, a4, m=20000):
    """Stratified samples x in [0, 1] of the density P(x) = 1 + a2 Q2 + a4 Q4 (inverse CDF)."""
    grid = np.linspace(0, 1, 200001)
    p = 1 + a2 * q2(grid) + a4 * q4(grid)
    assert p.min() > 0
    cdf = np.concatenate([[0], np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(grid))])
    cdf /= cdf[-1]
    return np.interp((np.arange(m) + 0.5) / m, cdf, grid)


def normals_from_x(x, axis=2, seed=0):
    """Unit vectors with |n_axis| = x, random signs and azimuths."""
    rng = np.random.default_rng(seed)
    phi = rng.uniform(0, 2 * np.pi, len(x))
    s = np.sqrt(1 - x**2)
    n = np.empty((len(x), 3))
    others = [k for k in range(3) if k != axis]
    n[:, axis] = x * rng.choice([-1, 1], len(x))
    n[:, others[0]] = s * np.cos(phi)
    n[:, others[1]] = s * np.sin(phi)
    return n


# ------------------------------------------------------------------------------ lattices
@pytest.mark.parametrize("kind, z, a4", [("sc", 6, 21 / 32), ("fcc", 12, -21 / 128)])
def test_lattice_coordination_fabric_forces(kind, z, a4):
    st, a = lattice_state(kind, 3 if kind == "fcc" else 4)
    net = M.contact_network(st)
    assert net.n_contacts == z * st.n // 2
    np.testing.assert_array_equal(M.contact_counts(net.pairs, st.n), z)
    assert M.coordination(net.pairs, st.n) == z
    assert np.any(np.abs(net.image).sum(axis=1) > 0)  # periodic contacts were found
    for fr in (True, False):
        cm = M.coordination_measures(net.pairs, st.n, frictionless=fr)
        assert cm["x0"] == 0 and cm["z_star"] == z and cm["x2"] == 0
    np.testing.assert_allclose(M.fabric_tensor(net.normal), np.eye(3) / 3, atol=1e-12)
    for axis in range(3):
        oc = M.orientation_coefficients(net.normal, axis)
        assert abs(oc["c2"]) < 1e-12 and abs(oc["A2"]) < 1e-12
        assert oc["A4"] == pytest.approx(a4, abs=1e-12)  # cubic lattices are not isotropic
    # all overlaps equal: Hertz forces equal to the closed form, Z(alpha) = 1
    h = D - (a if kind == "sc" else a / np.sqrt(2))
    np.testing.assert_allclose(net.overlap, h, rtol=1e-6)
    np.testing.assert_allclose(net.normal_force, hertz_force(h), rtol=1e-6)
    for alpha in (1 / 3, 2.0, 5 / 3):
        assert M.force_moment(net.normal_force, alpha) == pytest.approx(1.0, abs=1e-9)
    assert M.z_tilde(net.normal_force, net.tangential_force, net.alpha_t) == pytest.approx(1.0)
    assert M.force_anisotropy(net.normal, net.normal_force) == pytest.approx(0.0, abs=1e-9)
    # stress of a cubic lattice from first principles; Eq. 6 of [Roux-review] (up to h/a)
    sig = M.network_stress(net)
    if kind == "sc":
        expected = hertz_force(h) / a**2  # one contact along x per grain and cell a^3
    else:
        expected = 4 * 4 * hertz_force(h) * (a / np.sqrt(2)) * 0.5 / a**3
    np.testing.assert_allclose(np.diag(sig), expected, rtol=1e-6)
    assert np.max(np.abs(sig - np.diag(np.diag(sig)))) < 1e-9 * expected
    s = M.summary(st)
    assert s["pressure"] == pytest.approx(expected, rel=1e-6)
    assert s["pressure_eq6"] == pytest.approx(expected, rel=2e-4)
    assert s["z"] == z and s["Z_2"] == pytest.approx(1.0) and s["stress_ratio"] == pytest.approx(1)
    assert s["phi"] == pytest.approx(
        (np.pi / 6 if kind == "sc" else np.pi / (3 * np.sqrt(2))) / (1 - 1e-4) ** 3, rel=1e-12
    )
    assert s["e"] == pytest.approx((1 - s["phi"]) / s["phi"])


def test_uniaxial_contacts():
    """A column of grains along z: all normals are +-e_z."""
    m = 5
    a = D * (1 - 1e-4)
    x = np.zeros((m, 3))
    x[:, 2] = np.arange(m) * a
    st = State(radius=np.full(m, R), position=x, cell=np.diag([3 * D, 3 * D, m * a]))
    net = M.contact_network(st)
    assert net.n_contacts == m
    np.testing.assert_allclose(M.fabric_tensor(net.normal), np.diag([0, 0, 1.0]), atol=1e-14)
    oc = M.orientation_coefficients(net.normal, axis=2)
    assert oc["c2"] == pytest.approx(2 / 3) and oc["A2"] == pytest.approx(2.5)
    assert oc["A4"] == pytest.approx(9 / 8)
    ox = M.orientation_coefficients(net.normal, axis=0)
    assert ox["A2"] == pytest.approx(-5 / 4) and ox["A4"] == pytest.approx(27 / 64)
    # frictional: two opposite contacts can carry force; frictionless: all rattlers
    cf = M.coordination_measures(net.pairs, m, frictionless=False)
    assert cf["x0"] == 0 and cf["z_star"] == 2 and cf["x2"] == 1
    assert cf["z_star_star"] == pytest.approx(2 + 2 / 3)
    c0 = M.coordination_measures(net.pairs, m, frictionless=True)
    assert c0["x0"] == 1 and np.isnan(c0["z_star"])


@pytest.mark.parametrize("a2, a4", [(0.0, 0.0), (0.3, 0.0), (-0.2, 0.05), (0.15, -0.04)])
def test_legendre_coefficients_recover_a_known_density(a2, a4):
    n = normals_from_x(sample_density(a2, a4), axis=1)
    oc = M.orientation_coefficients(n, axis=1)
    assert oc["A2"] == pytest.approx(a2, abs=2e-4)
    assert oc["A4"] == pytest.approx(a4, abs=2e-4)
    assert oc["c2"] == pytest.approx(4 * a2 / 15, abs=1e-4)


# ------------------------------------------------------------------------------- rattlers
def test_rattlers_iterative_removal():
    core = [(i, j) for i in range(5) for j in range(i + 1, 5)]  # K5: degree 4
    pairs = core + [
        (0, 5),
        (1, 5),
        (5, 10),  # d = 5
        (0, 6),
        (6, 7),
        (7, 8),  # chain 6-7-8
        (0, 9),
        (1, 9),
        (2, 9),
        (3, 9),  # e = 9 (4 contacts)
        (1, 10),
        (2, 10),
        (3, 10),  # f = 10 (with d: 4)
        (2, 11),
        (3, 11),
    ]  # g = 11 (2 contacts)
    pairs = np.array(pairs)  # 12 is isolated
    n = 13
    assert M.coordination(pairs, n) == pytest.approx(50 / 13)
    rat = M.rattlers(pairs, n, frictionless=False)
    assert set(np.flatnonzero(rat)) == {6, 7, 8, 12}  # the chain needs three passes
    cf = M.coordination_measures(pairs, n, frictionless=False)
    assert cf["x0"] == pytest.approx(4 / 13) and cf["z_star"] == pytest.approx(44 / 9)
    assert cf["x2"] == pytest.approx(1 / 13) and cf["n_backbone_contacts"] == 22
    assert cf["z_star_star"] == pytest.approx(44 / 9 + 2 / 13 / (3 * 9 / 13))
    rat0 = M.rattlers(pairs, n, frictionless=True)
    assert set(np.flatnonzero(rat0)) == {5, 6, 7, 8, 10, 11, 12}  # f falls once d is gone
    c0 = M.coordination_measures(pairs, n, frictionless=True)
    assert c0["z_star"] == pytest.approx(28 / 6) and c0["x0"] == pytest.approx(7 / 13)


# -------------------------------------------------------------------------- force measures
def test_force_moments_of_exponential_distribution():
    m = 200000
    f = -np.log(1 - (np.arange(m) + 0.5) / m) * 0.7  # exponential, mean 0.7 N
    assert M.force_moment(f, 2.0) == pytest.approx(2.0, rel=2e-3)
    assert M.force_moment(f, 1 / 3) == pytest.approx(gamma(4 / 3), rel=1e-3)
    assert M.force_moment(f, 1.0) == pytest.approx(1.0)
    edges, pdf = M.force_distribution(f, bins=40, range=(0, 4))
    c = 0.5 * (edges[1:] + edges[:-1])
    inside = np.mean(f / f.mean() < 4)
    np.testing.assert_allclose(pdf * inside, np.exp(-c), rtol=0.03)


def test_z_tilde_and_mobilization():
    fn = np.full(10, 2.0)
    mu = 0.3
    ft = np.zeros((10, 3))
    ft[:, 0] = 0.5 * mu * fn
    ft[:4, 0] = mu * fn[:4]  # 4 sliding contacts
    ft[4, 0] = 0.9999 * mu * fn[4]  # within tol: counted as sliding
    alpha_t = 2 * (1 - NU) / (2 - NU)
    r = np.linalg.norm(ft, axis=1) / fn
    assert M.z_tilde(fn, ft, alpha_t) == pytest.approx(np.mean(1 + r**2 / alpha_t))
    slide, mob = M.friction_mobilization(fn, ft, mu, tol=1e-3)
    assert slide == pytest.approx(0.5)
    assert mob == pytest.approx((4 + 0.9999 + 5 * 0.5) / 10)
    assert np.isnan(M.friction_mobilization(fn, ft, 0.0)[0])
    # Z~ weighs F_N^{5/3}: two forces 1 and 3 without tangential force
    assert M.z_tilde(np.array([1.0, 3.0]), np.zeros(2), 0.8) == pytest.approx(
        (1 + 3 ** (5 / 3)) / 2 / 2 ** (5 / 3)
    )


def test_force_anisotropy_isotropic_fabric():
    """Uniform orientations, F = F0 (1 + b Q2(|n1|)): F(x) = 1 + b Q2, f2 = 4b/15."""
    m = 20000
    x = (np.arange(m) + 0.5) / m
    n = normals_from_x(x)
    b = 0.2
    f = 3.0 * (1 + b * q2(x))
    for order in (2, 4):
        assert M.force_anisotropy(n, f, order=order) == pytest.approx(4 * b / 15, abs=1e-6)
    assert abs(M.orientation_coefficients(n)["c2"]) < 1e-8


def test_force_anisotropy_is_not_the_force_weighted_fabric():
    """Anisotropic fabric, equal forces: f2 = 0 exactly (normalization of Eq. 18)."""
    n = normals_from_x(sample_density(0.4, 0.0))
    f = np.full(len(n), 1.3)
    assert M.force_anisotropy(n, f) == pytest.approx(0.0, abs=1e-12)
    weighted = M.fabric_tensor(n, f)[2, 2] - 1 / 3
    assert weighted == pytest.approx(4 * 0.4 / 15, abs=1e-4)  # what a naive f2 would give
    # both anisotropic: F(x) = (1 + b Q2)/(1 + b <Q2>), f2 = int F x^2 - 1/3
    b, a2 = -0.15, 0.4
    x = np.abs(n[:, 2])
    f = 1 + b * q2(x)
    exact = (1 / 3 + 4 * b / 15) / (1 + b * 4 * a2 / 5) - 1 / 3
    assert M.force_anisotropy(n, f) == pytest.approx(exact, abs=2e-4)


def test_k0_estimate_against_stress_of_constructed_network():
    """sigma_2/sigma_1 = <F n2^2>/<F n1^2> (central forces, equal grains) vs Eq. 20."""
    a2, b = 0.04, 0.05
    n = normals_from_x(sample_density(a2, 0.0), axis=0, seed=3)
    x = np.abs(n[:, 0])
    f = 1 + b * q2(x)
    c2 = M.orientation_coefficients(n, 0)["c2"]
    f2 = M.force_anisotropy(n, f, axis=0)
    sig = M.fabric_tensor(n, f)
    k0 = 0.5 * (sig[1, 1] + sig[2, 2]) / sig[0, 0]
    s = c2 + f2
    assert 0.02 < s < 0.04
    # with s = <F n1^2>/<F> - 1/3 the formula is exact (trace identity) ...
    assert M.k0_estimate(sig[0, 0] - 1 / 3, 0.0) == pytest.approx(k0, rel=1e-12)
    # ... and s = c2 + f2 holds to first order: the error is O(s^2) (about 6 s^2 here)
    assert M.k0_estimate(c2, f2) == pytest.approx(k0, abs=8 * s**2)
    assert abs((2 - 3 * s) / (2 + 3 * s) - k0) > 1.2 * s  # the misprinted form is O(s) off
    assert M.k0_estimate(0.0, 0.0) == 1.0


# ------------------------------------------------------------------------ network details
def test_contact_network_tangential_history():
    st, a = lattice_state("sc", 4)
    net = M.contact_network(st)
    wrap = np.flatnonzero(np.abs(net.image).sum(axis=1) > 0)[0]
    k = [0, wrap]
    ft = np.array([[0.0, 1e-3, 0.0], [2e-3, 0.0, 0.0], [5.0, 5.0, 5.0]])
    pairs = np.vstack([net.pairs[k], [[0, st.n - 1]]])  # last pair does not touch
    image = np.vstack([net.image[k], [[0, 0, 0]]])
    st.contacts = Contacts(pairs[[1, 0, 2]], image[[1, 0, 2]], ft[[1, 0, 2]])
    net2 = M.contact_network(st)
    np.testing.assert_array_equal(net2.pairs, net.pairs)
    np.testing.assert_allclose(net2.tangential_force[k], ft[:2])
    others = np.ones(net.n_contacts, bool)
    others[k] = False
    assert np.all(net2.tangential_force[others] == 0)
    # a contact listed with another image is another contact
    st.contacts = Contacts(net.pairs[[wrap]], np.zeros((1, 3), np.int64), ft[[0]])
    assert np.all(M.contact_network(st).tangential_force == 0)


# ------------------------------------------------------------------ displacement fluctuation
def test_displacement_fluctuation():
    st, a = lattice_state("fcc", 3)
    rng = np.random.default_rng(1)
    st.position += rng.normal(scale=1e-6, size=st.position.shape)  # keeps every contact
    eps = np.array([1e-3, -4e-4, -5e-4])  # compression positive
    b = st.copy()
    b.cell = st.cell * (1 - eps)[None, :]
    shift = np.array([3e-5, -2e-4, 1e-3])
    b.position = st.position * (1 - eps) + shift  # + translation
    b.position -= np.floor(b.position / b.lengths) * b.lengths  # rewrapped
    assert M.displacement_fluctuation(st, b) == pytest.approx(0.0, abs=1e-20)
    # one grain moved by d on top of the affine motion
    d = np.array([2e-6, -1e-6, 3e-6])
    b.position[7] += d
    n = st.n
    expected = np.sum(d**2) * (1 - 1 / n) / (n * D**2 * np.sum(eps**2))
    assert M.displacement_fluctuation(st, b) == pytest.approx(expected, rel=1e-6)
    mask = np.zeros(n, bool)
    mask[[7, 8]] = True
    assert M.displacement_fluctuation(
        st, b, mask=mask, remove_translation=False, length=1.0
    ) == pytest.approx(
        (np.sum((shift + d) ** 2) + np.sum(shift**2)) / (2 * np.sum(eps**2)), rel=1e-6
    )
    with pytest.raises(ValueError, match="zero strain"):
        M.displacement_fluctuation(st, st.copy())
    small = State(radius=st.radius[:5], position=st.position[:5], cell=b.cell)
    with pytest.raises(ValueError, match="same grains"):
        M.displacement_fluctuation(st, small)


# ------------------------------------------------------------------------- real packing
def load_h5(path):
    import h5py

    with h5py.File(path, "r") as f:
        cm = f["contact_model"].attrs
        st = State(
            radius=f["grains/radius"][()],
            position=f["grains/position"][()],
            cell=f["cell/matrix"][()],
            materials=Materials(
                f["materials/young_modulus"][()],
                f["materials/poisson_ratio"][()],
                f["materials/density"][()],
            ),
            contact_model=ContactModel(
                float(cm.get("friction", 0.3)),
                float(cm.get("damping_ratio", 0.0)),
                str(cm.get("tangential", "mindlin")),
            ),
        )
        stress = f["cell/stress"][()] if "cell/stress" in f else None
    return st, stress


def test_dense_500():
    st, stress = load_h5(DATA)
    s = M.summary(st)
    assert s["phi"] == pytest.approx(0.635, abs=1e-3)
    assert s["x0"] == pytest.approx(0.016, abs=0.004)
    assert s["z_star"] == pytest.approx(6.2, abs=0.05)
    assert 6.0 < s["z_star"] < 6.4 and s["z"] < s["z_star"]
    # the pressure of the contact forces is the one stored with the state (100 kPa)
    assert s["pressure"] == pytest.approx(np.trace(stress) / 3, rel=1e-6)
    net = M.contact_network(st)
    np.testing.assert_allclose(np.diag(M.network_stress(net)), np.diag(stress), rtol=1e-6)
    assert s["pressure_eq6"] == pytest.approx(s["pressure"], rel=2e-3)
    # ranges of [Roux-review] (Sect. 3.2) for such packings; isotropic within sampling noise
    assert 0.92 < s["Z_1_3"] < 0.96 and 1.45 < s["Z_2"] < 1.65
    assert 1.1 < s["Z_tilde_5_3"] < 1.4
    for k in ("c2", "f2"):
        assert abs(s[k]) < 0.02
    assert s["k0_estimate"] == pytest.approx(1, abs=0.05)
    assert s["stress_ratio"] == pytest.approx(1, abs=0.01)
    assert s["sliding_fraction"] == 0 and s["mobilization"] == 0  # no tangential history
    assert all(np.isfinite(v) for v in s.values() if isinstance(v, float))


def test_free_spin_energy_is_the_undamped_rotation_about_the_contact_axis():
    """A grain with two contacts: the rigid motion that leaves both contact points at rest
    is counted whole; a motion that moves a contact point keeps its other part."""
    from openmm_gran.analysis.measures import free_spin_energy
    from openmm_gran.analysis.network import ContactNetwork

    rng = np.random.default_rng(3)
    R = np.array([1.0, 0.9, 1.1])
    n1 = np.array([1.0, 0.2, -0.3])
    n1 /= np.linalg.norm(n1)
    n2 = np.array([-0.4, 1.0, 0.5])
    n2 /= np.linalg.norm(n2)
    h = np.array([1e-3, 2e-3])
    # grain 0 touches 1 along n1 and 2 along n2 (normals from 0 to the neighbour)
    net = ContactNetwork(
        3,
        np.array([[0, 1], [0, 2]]),
        np.zeros((2, 3), int),
        np.stack([n1 * (R[0] + R[1] - h[0]), n2 * (R[0] + R[2] - h[1])]),
        np.stack([n1, n2]),
        h,
        np.ones(2),
        np.zeros((2, 3)),
        np.zeros(2),
        0.3,
        1.0,
    )
    m = np.array([2.0, 1.5, 2.5])
    inertia = 0.4 * m * R**2
    p1, p2 = (R[0] - h[0] / 2) * n1, (R[0] - h[1] / 2) * n2
    # the spin, written independently: an angular velocity along p2 - p1 and the centre
    # velocity that keeps p1 (hence p2) at rest
    w0 = 0.7 * (p2 - p1) / np.linalg.norm(p2 - p1)
    v0 = -np.cross(w0, p1)
    assert np.allclose(v0 + np.cross(w0, p1), 0) and np.allclose(v0 + np.cross(w0, p2), 0)
    v = np.zeros((3, 3))
    w = np.zeros((3, 3))
    v[0], w[0] = v0, w0
    e = free_spin_energy(net, R, v, w, m, inertia)
    ke = 0.5 * (m[0] * v0 @ v0 + inertia[0] * w0 @ w0)
    assert e[0] == pytest.approx(ke, rel=1e-12) and e[1] == e[2] == 0
    # a generic motion: what is left is the smallest kinetic energy over v - a v_m, w - a e
    v[0], w[0] = rng.normal(size=3), rng.normal(size=3)
    e = free_spin_energy(net, R, v, w, m, inertia)
    a = np.linspace(-5, 5, 200001)
    left = 0.5 * (
        m[0] * np.sum((v[0] - a[:, None] * v0 / 0.7) ** 2, axis=1)
        + inertia[0] * np.sum((w[0] - a[:, None] * w0 / 0.7) ** 2, axis=1)
    )
    ke = 0.5 * (m[0] * v[0] @ v[0] + inertia[0] * w[0] @ w[0])
    assert ke - e[0] == pytest.approx(left.min(), rel=1e-6)
