"""The contact-network probes against computations written out in the tests.

Conventions of probes (references 000, 003): U = (u_i, theta_i, gamma) with the engineering
Voigt strain gamma = (e11, e22, e33, 2e23, 2e13, 2e12), compression positive; G U is the
relative displacement of the contact point of i with respect to that of j ("approach of i
towards j") in the contact basis (n, t1, t2), t1 = F_T/|F_T|; the external load conjugate
to U is H f = G^T f, f the force of i on j, so that K = d(load)/dU.  SI units.

Nothing here uses the project's contact_numpy: K_N = (3/2) k_H h^0.5 with
k_H = (4/3) E* sqrt(R*), 1/E* = (1-nu_i^2)/E_i + (1-nu_j^2)/E_j, K_T = alpha_T K_N with
alpha_T = 4 G*/E*, 1/G* = 2(2-nu_i)(1+nu_i)/E_i + 2(2-nu_j)(1+nu_j)/E_j.
"""

import copy

import numpy as np
import pytest
from helpers import shared_data

from openmm_gran.state.state import ContactModel, Contacts, Materials, State
from probes._load import load_state
from probes.estimates import estimates
from probes.moduli import compute_moduli
from probes.network import DofLayout, contact_network
from probes.rigidity import rigidity_matrix
from probes.stiffness import geometric_stiffness, structural_stiffness

DENSE = shared_data("dense_500.h5")


def eps_tensor(g):
    """Symmetric strain tensor of the engineering Voigt vector g."""
    return np.array(
        [[g[0], g[5] / 2, g[4] / 2], [g[5] / 2, g[1], g[3] / 2], [g[4] / 2, g[3] / 2, g[2]]]
    )


def hand_stiffnesses(i, j, h, radius, E, nu):
    """K_N, K_T of contacts between grains of radii radius[i], radius[j] and moduli E, nu
    (arrays per grain), written from Hertz-Mindlin theory."""
    es = 1 / ((1 - nu[i] ** 2) / E[i] + (1 - nu[j] ** 2) / E[j])
    gs = 1 / (2 * (2 - nu[i]) * (1 + nu[i]) / E[i] + 2 * (2 - nu[j]) * (1 + nu[j]) / E[j])
    rs = radius[i] * radius[j] / (radius[i] + radius[j])
    kn = 1.5 * (4 / 3) * es * np.sqrt(rs) * np.sqrt(h)
    return kn, 4 * gs / es * kn


# ------------------------------------------------------------------ polydisperse networks
def cluster(radii, seed, box=0.05):
    """A random compact cluster: each grain placed touching (overlap ~1e-4 R) a random
    earlier one and overlapping no other by more than that; returns positions."""
    rng = np.random.default_rng(seed)
    x = [np.full(3, box / 2)]
    for k in range(1, len(radii)):
        while True:
            p = rng.integers(k)
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            xk = x[p] + d * (radii[p] + radii[k]) * (1 - 1e-4)
            dist = np.linalg.norm(np.array(x) - xk, axis=1)
            gap = dist - (radii[:k] + radii[k])
            if np.all(gap > -3e-4 * (radii[:k] + radii[k])) and np.sum(gap < 0) >= 1:
                x.append(xk)
                break
    return np.array(x)


@pytest.fixture(scope="module", params=["bidisperse", "polydisperse"])
def poly_state(request):
    n = 40
    rng = np.random.default_rng(7)
    if request.param == "bidisperse":
        radii = np.where(rng.random(n) < 0.5, 5e-4, 2.5e-4)
        mats = Materials(np.array([70e9]), np.array([0.3]), np.array([2500.0]))
        material = np.zeros(n, int)
    else:
        radii = rng.uniform(2e-4, 6e-4, n)
        mats = Materials(np.array([70e9, 200e9]), np.array([0.3, 0.28]), np.array([2500.0, 7800.0]))
        material = rng.integers(0, 2, n)
    x = cluster(radii, seed=3)
    st = State(
        radius=radii,
        position=x,
        cell=np.diag([0.05] * 3),
        materials=mats,
        material=material,
        contact_model=ContactModel(0.3, 0.0, "mindlin"),
    )
    net = contact_network(st)
    assert net.nc >= n - 1 and len(np.unique(np.round(net.radius, 9))) >= 2
    return st, net


def test_rigidity_matrix_polydisperse_contact_point_kinematics(poly_state):
    """G U against the relative displacement of the contact points computed here: the
    contact point of i moves by u_i + theta_i x (R_i n) - eps.x_c, that of j by
    u_j + theta_j x (-R_j n) - eps.x_c', whose difference along the branch is eps.r; the
    approach vector is (u_i - u_j) + (R_i theta_i + R_j theta_j) x n + eps.r.  With unequal
    radii, using R_i for grain j's rotation changes the tangential rows."""
    st, net = poly_state
    lay = DofLayout(net.n, rotations=True, strain=True)
    G = rigidity_matrix(net, lay, backbone_only=False)
    rng = np.random.default_rng(2)
    for _ in range(3):
        U = rng.normal(size=lay.size)
        u = U[: 3 * net.n].reshape(-1, 3)
        th = U[lay.rot0 : lay.strain0].reshape(-1, 3)
        eps = eps_tensor(U[lay.strain0 :])
        i, j, n, r = net.i, net.j, net.normal, net.branch
        Ri, Rj = st.radius[i], st.radius[j]
        cp_i = u[i] + np.cross(th[i], Ri[:, None] * n)  # contact point of i
        cp_j = u[j] + np.cross(th[j], -Rj[:, None] * n)  # contact point of j
        vec = cp_i - cp_j + r @ eps.T
        dU = (G @ U).reshape(-1, 3)
        np.testing.assert_allclose(
            dU[:, 0], np.einsum("ca,ca->c", vec, n), rtol=1e-12, atol=1e-12 * np.abs(vec).max()
        )
        # tangential rows (t1, t2) are an orthonormal tangent basis: compare magnitudes
        vt = vec - np.einsum("ca,ca->c", vec, n)[:, None] * n
        np.testing.assert_allclose(
            np.hypot(dU[:, 1], dU[:, 2]), np.linalg.norm(vt, axis=1), rtol=1e-9
        )


def test_structural_stiffness_polydisperse_energy(poly_state):
    """U.K(1).U = sum_c K_N (dU.n)^2 + K_T |dU_t|^2 with K_N, K_T from E, nu, R of each
    pair written here (unequal radii and, polydisperse, unequal materials)."""
    st, net = poly_state
    lay = DofLayout(net.n, rotations=True, strain=True)
    net = copy.deepcopy(net)
    net.active = np.ones(net.nc, bool)
    K1 = structural_stiffness(net, lay)
    E = st.materials.young_modulus[st.material]
    nu = st.materials.poisson_ratio[st.material]
    kn, kt = hand_stiffnesses(net.i, net.j, net.overlap, st.radius, E, nu)
    rng = np.random.default_rng(5)
    U = rng.normal(size=lay.size)
    u = U[: 3 * net.n].reshape(-1, 3)
    th = U[lay.rot0 : lay.strain0].reshape(-1, 3)
    i, j, n, r = net.i, net.j, net.normal, net.branch
    vec = (
        u[i]
        - u[j]
        + np.cross(st.radius[i, None] * th[i] + st.radius[j, None] * th[j], n)
        + r @ eps_tensor(U[lay.strain0 :]).T
    )
    vn = np.einsum("ca,ca->c", vec, n)
    vt2 = np.einsum("ca,ca->c", vec, vec) - vn**2
    assert U @ (K1 @ U) == pytest.approx(np.sum(kn * vn**2 + kt * vt2), rel=1e-10)


# ------------------------------------------------------------------ geometric stiffness
def _rotate(v, axis, angle):
    a = axis / np.linalg.norm(axis)
    return v * np.cos(angle) + np.cross(a, v) * np.sin(angle) + a * (a @ v) * (1 - np.cos(angle))


def test_geometric_stiffness_tangential_force_vs_finite_difference():
    """A pair (radii 0.5 and 0.3 mm) with a normal force F_N and a tangential force F_T.
    Geometric stiffness = change of the load H f with the contact forces held at fixed
    magnitudes and transported with the pair (000): F_N n follows n; F_T follows the rolling
    rotation of n (the rotation taking n to n + dn) and the mean pivoting
    (theta_i + theta_j).n/2 about n.  That force field is written here with finite
    rotations and differentiated by central differences; the force rows of K(2) must equal
    +dF for grain i and -dF for grain j, for the F_N part and for the F_T part separately.
    F_T . n = 0 at every U: the F_T part of dF has the normal component -F_T.dn."""
    R0, R1, h, box = 5e-4, 3e-4, 1e-5, 0.02
    n0 = np.array([0.6, 0.3, 0.2])
    n0 /= np.linalg.norm(n0)
    x0 = np.full(3, box / 2)
    x1 = x0 + (R0 + R1 - h) * n0
    t = np.cross(n0, [0, 0, 1.0])
    t /= np.linalg.norm(t)

    def make(ft_mag):
        st = State(
            radius=np.array([R0, R1]),
            position=np.array([x0, x1]),
            cell=np.diag([box] * 3),
            contact_model=ContactModel(0.3, 0.0, "mindlin"),
            contacts=Contacts(np.array([[0, 1]]), np.zeros((1, 3), int), (ft_mag * t)[None]),
        )
        net = contact_network(st)
        net.active[:] = True  # an isolated pair: keep it although both are "rattlers"
        net.rattler[:] = False
        return net

    fn = make(0.0).fn[0]
    lay = DofLayout(2, rotations=True, strain=False)
    K2n = geometric_stiffness(make(0.0), lay).toarray()
    ftv = 0.2 * fn * t
    K2 = geometric_stiffness(make(0.2 * fn), lay).toarray()
    K2t = K2 - K2n

    def force(U, FN, FT):
        u, th = U[:6].reshape(2, 3), U[6:].reshape(2, 3)
        r = x1 + u[1] - x0 - u[0]
        n = r / np.linalg.norm(r)
        axis = np.cross(n0, n)
        ft = (
            FT
            if np.linalg.norm(axis) == 0
            else _rotate(FT, axis, np.arctan2(np.linalg.norm(axis), n0 @ n))
        )
        ft = _rotate(ft, n, 0.5 * (th[0] + th[1]) @ n)
        return FN * n + ft

    rng = np.random.default_rng(0)
    for _ in range(3):
        U = rng.normal(size=12) * 1e-7
        U[6:] *= 1e3  # rotations ~1e-4 rad: R theta ~ u
        e = 1e-2
        for K, FN, FT in ((K2n, fn, 0 * ftv), (K2t, 0.0, ftv)):
            dF = (force(e * U, FN, FT) - force(-e * U, FN, FT)) / (2 * e)
            np.testing.assert_allclose(K[0:3] @ U, dF, rtol=0, atol=1e-6 * np.abs(dF).max())
            np.testing.assert_allclose(K[3:6] @ U, -dF, rtol=0, atol=1e-6 * np.abs(dF).max())
        dFt = (force(e * U, 0, ftv) - force(-e * U, 0, ftv)) / (2 * e)
        assert np.abs(dFt).max() > 1e-3 * np.abs(K2n[0:3] @ U).max()  # not negligible here


# ------------------------------------------------------------------ Voigt and Reuss
@pytest.fixture(scope="module")
def dense_with_ft():
    """dense_500 with random tangential forces (|F_T| <= 0.8 mu F_N, seeded) on every
    contact: the F_T terms of the Reuss bound and of Z~(5/3) then matter."""
    st = load_state(DENSE)
    net0 = contact_network(st)
    rng = np.random.default_rng(11)
    n = net0.normal
    v = rng.normal(size=n.shape)
    v -= np.einsum("ca,ca->c", v, n)[:, None] * n
    v /= np.linalg.norm(v, axis=1)[:, None]
    ft = v * (0.8 * 0.3 * net0.fn * rng.random(len(n)))[:, None]
    st.contacts = Contacts(np.stack([net0.i, net0.j], 1), net0.image.astype(np.int64), ft)
    net = contact_network(st)
    return st, net


def test_voigt_reuss_discrete_by_hand(dense_with_ft):
    """Discrete Voigt bound: C^V = (1/V) sum_c M_c^T (K_N nn + K_T (1 - nn)) M_c with the
    affine approach M_c gamma = eps(gamma).r; optimal common spin: all theta equal,
    approach += (R_i + R_j) theta x n, minimised over theta (Schur complement).
    Discrete Reuss: S_P^R = sum_c (F_N^2/K_N + |F_T|^2/K_T) / (V P^2), P = tr(sigma)/3,
    sigma = (1/V) sum_c f_c r_c.  K_N, K_T written here (Hertz-Mindlin)."""
    st, net = dense_with_ft
    a = net.active
    i, j, n, r = net.i[a], net.j[a], net.normal[a], net.branch[a]
    fn, ft = net.fn[a], net.ft[a]
    E = st.materials.young_modulus[st.material]
    nu = st.materials.poisson_ratio[st.material]
    kn, kt = hand_stiffnesses(i, j, net.overlap[a], st.radius, E, nu)
    V = float(np.prod(st.lengths))
    M = np.stack([r @ eps_tensor(g).T for g in np.eye(6)], axis=2)  # (c, 3, 6)
    Kc = kn[:, None, None] * n[:, :, None] * n[:, None, :] + kt[:, None, None] * (
        np.eye(3) - n[:, :, None] * n[:, None, :]
    )
    CV = np.einsum("cai,cab,cbj->ij", M, Kc, M) / V
    s = st.radius[i] + st.radius[j]
    cross = np.array([[[0, -c[2], c[1]], [c[2], 0, -c[0]], [-c[1], c[0], 0]] for c in n])
    A = -s[:, None, None] * cross  # A theta = s theta x n = -s (n x theta)
    Kww = np.einsum("cai,cab,cbj->ij", A, Kc, A)
    Kwe = np.einsum("cai,cab,cbj->ij", A, Kc, M)
    CVs = CV - Kwe.T @ np.linalg.solve(Kww, Kwe) / V

    def iso(C):
        B = (C[0, 0] + C[1, 1] + C[2, 2] + 2 * (C[0, 1] + C[0, 2] + C[1, 2])) / 9
        G = (
            C[0, 0]
            + C[1, 1]
            + C[2, 2]
            - C[0, 1]
            - C[0, 2]
            - C[1, 2]
            + 3 * (C[3, 3] + C[4, 4] + C[5, 5])
        ) / 15
        return B, G

    f = fn[:, None] * n + ft
    sig = np.einsum("ca,cb->ab", f, r) / V
    P = np.trace(sig) / 3
    SP = np.sum(fn**2 / kn + np.sum(ft**2, 1) / kt) / (V * P**2)
    e = estimates(net)
    scale = np.abs(CV).max()
    np.testing.assert_allclose(e["C_voigt"], CV, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(e["C_voigt_spin"], CVs, rtol=0, atol=1e-9 * scale)
    assert e["B_voigt"] == pytest.approx(iso(CV)[0], rel=1e-10)
    assert e["G_voigt"] == pytest.approx(iso(CV)[1], rel=1e-10)
    assert e["G_voigt_spin"] == pytest.approx(iso(CVs)[1], rel=1e-9)
    assert e["S_P_reuss"] == pytest.approx(SP, rel=1e-10)
    assert e["B_reuss"] == pytest.approx(1 / SP, rel=1e-10)
    # the terms under test matter far beyond the tolerances
    SP0 = np.sum(fn**2 / kn) / (V * P**2)
    assert SP / SP0 - 1 > 1e-3
    assert iso(CV)[1] / iso(CVs)[1] - 1 > 1e-4  # measured 4.6e-4 (nearly isotropic)


def test_voigt_reuss_closed_formulas_of_003(dense_with_ft):
    """003 Eqs. 12-13 and 23-32 evaluated here on the backbone of the same network:
    z = 2 N_c/N, Phi, E~ = E/(1-nu^2), alpha_T = (2-2nu)/(2-nu), P from the contact
    stress, f_N = F_N/<F_N>, A_a = <f^(1/3) n_a^2>, B_ab = <f^(1/3) n_a^2 n_b^2>."""
    st, net = dense_with_ft
    a = net.active
    fn, n, ft = net.fn[a], net.normal[a], net.ft[a]
    nu = float(st.materials.poisson_ratio[0])
    Et = float(st.materials.young_modulus[0]) / (1 - nu**2)
    alpha = (2 - 2 * nu) / (2 - nu)
    z = 2 * a.sum() / st.n
    phi = np.sum(4 / 3 * np.pi * st.radius**3) / np.prod(st.lengths)
    f = fn[:, None] * n + ft
    P = np.trace(np.einsum("ca,cb->ab", f, net.branch[a])) / (3 * np.prod(st.lengths))
    Z13 = np.mean(fn ** (1 / 3)) / np.mean(fn) ** (1 / 3)
    BV = Z13 / 2 * (z * phi * Et / (3 * np.pi)) ** (2 / 3) * P ** (1 / 3)  # Eq. 23
    GV = (6 + 9 * alpha) / 10 * BV
    C0 = (
        3 ** (4 / 3) / (2 * np.pi ** (2 / 3)) * (z * phi) ** (2 / 3) * Et ** (2 / 3) * P ** (1 / 3)
    )  # Eq. 24
    fr = (fn / fn.mean()) ** (1 / 3)
    A = np.array([np.mean(fr * n[:, k] ** 2) for k in range(3)])  # Eq. 25
    Bm = np.array([[np.mean(fr * n[:, p] ** 2 * n[:, q] ** 2) for q in range(3)] for p in range(3)])
    C = np.zeros((6, 6))
    for p in range(3):
        C[p, p] = C0 * ((1 - alpha) * Bm[p, p] + alpha * A[p])  # Eq. 26
        for q in range(3):
            if q != p:
                C[p, q] = C0 * (1 - alpha) * Bm[p, q]  # Eq. 27
    no_spin = []
    for I, (p, q) in {3: (1, 2), 4: (0, 2), 5: (0, 1)}.items():
        no_spin.append(C0 * ((1 - alpha) * Bm[p, q] + 0.25 * alpha * (A[p] + A[q])))  # Eq. 28
        C[I, I] = C0 * ((1 - alpha) * Bm[p, q] + alpha * A[p] * A[q] / (A[p] + A[q]))  # 29
    rtn = np.linalg.norm(ft, axis=1) / fn
    Zt = np.mean(fn ** (5 / 3) * (1 + rtn**2 / alpha)) / np.mean(fn) ** (5 / 3)  # Eq. 13
    SP = 2 * (3 * np.pi / (z * phi)) ** (2 / 3) * Zt / (Et ** (2 / 3) * P ** (1 / 3))  # 32
    e = estimates(net)
    assert e["B_voigt_eq23"] == pytest.approx(BV, rel=1e-10)
    assert e["G_voigt_eq23"] == pytest.approx(GV, rel=1e-10)
    assert e["C0"] == pytest.approx(C0, rel=1e-10)
    np.testing.assert_allclose(e["C_voigt_eq26_29"], C, rtol=1e-10, atol=1e-12 * C0)
    np.testing.assert_allclose(e["C44_voigt_eq28_no_spin"], no_spin, rtol=1e-10)
    assert e["Z_tilde_5_3"] == pytest.approx(Zt, rel=1e-10)
    assert e["S_P_reuss_eq32"] == pytest.approx(SP, rel=1e-10)
    assert Zt / (np.mean(fn ** (5 / 3)) / np.mean(fn) ** (5 / 3)) - 1 > 1e-3  # F_T matters
    # the closed forms follow the discrete bounds of the same (nearly isotropic,
    # monodisperse) network to a few percent (measured: 0.3% and 0.6%)
    assert BV == pytest.approx(e["B_voigt"], rel=0.02)
    assert 1 / SP == pytest.approx(e["B_reuss"], rel=0.02)


def test_dense_500_moduli_between_independent_bounds():
    """dense_500 (no tangential history): B between the Reuss and Voigt bounds computed by
    hand above; measured B = 206.4 MPa, B_V = 215.6 MPa, B_R = 178.7 MPa (this network)."""
    st = load_state(DENSE)
    net = contact_network(st)
    m = compute_moduli(net)
    a = net.active
    E = st.materials.young_modulus[st.material]
    nu = st.materials.poisson_ratio[st.material]
    kn, kt = hand_stiffnesses(net.i[a], net.j[a], net.overlap[a], st.radius, E, nu)
    n, r = net.normal[a], net.branch[a]
    V = float(np.prod(st.lengths))
    P = np.einsum("c,ca,ca->", net.fn[a], n, r) / (3 * V)
    BR = 1 / (np.sum(net.fn[a] ** 2 / kn) / (V * P**2))
    # Voigt bulk modulus: isotropic strain eps = (e/3) 1 gives approach (e/3) r, so
    # B_V = (1/9V) sum K_N (n.r)^2 (the tangential part vanishes for an isotropic strain)
    BV = np.sum(kn * np.einsum("ca,ca->c", n, r) ** 2) / (9 * V)
    B = m["bulk_modulus"]
    assert BR == pytest.approx(178.7e6, rel=1e-3)
    assert BV == pytest.approx(215.6e6, rel=1e-3)
    assert BR < B < BV
    assert B == pytest.approx(206.4e6, rel=1e-3)
