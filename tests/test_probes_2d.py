"""2D probes (disks in the plane z = 0, 3 DOFs per disk): rigidity and stiffness matrices,
rattlers, indeterminacy, moduli (3x3 over (11, 22, 12)), Voigt/Reuss bounds, modes.

Every network is built here from positions, independently of the engine: an
:class:`openmm_gran.analysis.network.ContactNetwork` with ``dimension = 2`` (branch vectors,
normals, overlaps computed in this file), turned into the probes' network by
:func:`probes.network.from_contacts`. The expected values are derived in the docstrings
(triangular lattice: counts, Bloch spectra, closed-form moduli) or computed independently
(finite differences of an energy written here, a tensor rotation, the 3D code).
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import scipy.optimize as so

from openmm_gran.analysis.network import ContactNetwork as Contacts
from probes.estimates import reuss_discrete, voigt_discrete
from probes.indeterminacy import network_indeterminacy, sparse_indeterminacy
from probes.modes import lowest_modes
from probes.moduli import compute_moduli, elastic_compliance, isotropic_averages, network_compliance
from probes.network import DofLayout, Pinning, ProbeNetwork, from_contacts, layout_of, pin
from probes.rigidity import indeterminacy, rigidity_matrix
from probes.stiffness import (
    contact_stiffness,
    geometric_stiffness,
    plastic_contacts,
    structural_stiffness,
)

KN = 1.0e5  # N/m (2D contact stiffness)
S3 = np.sqrt(3.0)


# ------------------------------------------------------------------ builders (independent)
def contacts_2d(pos, radius, L, pairs, image, kn=KN, kt=0.0, ft=None, friction=0.3):
    """An engine-type 2D contact network from positions (z = 0), linear law F_N = K_N h."""
    pos = np.asarray(pos, float)
    L2 = np.asarray(L, float)
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    image = np.asarray(image, np.int64).reshape(-1, 2)
    nc = len(pairs)
    r = np.zeros((nc, 3))
    r[:, :2] = pos[pairs[:, 1]] + image * L2 - pos[pairs[:, 0]]
    d = np.linalg.norm(r, axis=1)
    h = radius[pairs[:, 0]] + radius[pairs[:, 1]] - d
    img3 = np.zeros((nc, 3), np.int64)
    img3[:, :2] = image
    ft = np.zeros((nc, 3)) if ft is None else np.asarray(ft, float)
    return Contacts(
        len(radius),
        pairs,
        img3,
        r,
        r / d[:, None],
        h,
        kn * h,
        ft,
        np.full(nc, kt / kn),
        friction,
        float(np.prod(L2)),
        np.full(nc, kn),
        np.full(nc, kt),
        np.zeros(nc),
        np.zeros(nc, bool),
        frictionless=kt == 0.0,
        dimension=2,
    )


def net_2d(pos, radius, L, pairs, image, mass=None, **kw) -> ProbeNetwork:
    c = contacts_2d(pos, radius, L, pairs, image, **kw)
    return from_contacts(c, radius, L, position=pos, mass=mass)


def periodic_pairs(pos, radius, L):
    """All overlapping pairs (i < j, image of j in {-1, 0, 1}^2), brute force."""
    pairs, imgs = [], []
    for i in range(len(pos)):
        for j in range(i + 1, len(pos)):
            for ix in (-1, 0, 1):
                for iy in (-1, 0, 1):
                    d = np.linalg.norm(pos[j] + np.array([ix, iy]) * L - pos[i])
                    if d < radius[i] + radius[j]:
                        pairs.append((i, j))
                        imgs.append((ix, iy))
    return np.array(pairs).reshape(-1, 2), np.array(imgs).reshape(-1, 2)


def triangular(nx=6, ny=6, a=1e-3, overlap=1e-6):
    """Periodic triangular lattice of nx*ny equal disks, spacing a (ny even), R = (a + h)/2:
    row j at y = j a sqrt(3)/2, offset a/2 on odd rows; cell nx a by ny a sqrt(3)/2."""
    jj, ii = np.divmod(np.arange(nx * ny), nx)
    pos = np.stack([(ii + 0.5 * (jj % 2)) * a, jj * a * S3 / 2], axis=1)
    L = np.array([nx * a, ny * a * S3 / 2])
    radius = np.full(nx * ny, 0.5 * (a + overlap))
    pairs, img = periodic_pairs(pos, radius, L)
    return pos, radius, L, pairs, img


def random_tree(n=20, R=0.5e-3, overlap=1e-6, seed=1):
    """n disks, each touching one earlier disk (no loops), in a cell 1 m wide."""
    rng = np.random.default_rng(seed)
    pos = [np.array([0.5, 0.5])]
    pairs = []
    while len(pos) < n:
        p = int(rng.integers(len(pos)))
        ang = rng.uniform(0, 2 * np.pi)
        x = pos[p] + (2 * R - overlap) * np.array([np.cos(ang), np.sin(ang)])
        if np.sum(np.linalg.norm(np.array(pos) - x, axis=1) < 2 * R + 0.05 * R) == 1:
            pairs.append((p, len(pos)))
            pos.append(x)
    return (
        np.array(pos),
        np.full(n, R),
        np.array([1.0, 1.0]),
        np.array(pairs),
        np.zeros((n - 1, 2), int),
    )


def harmonic_energy_grad(x, radius, L, kn=KN):
    """E = sum 1/2 K_N h^2 over overlapping pairs (minimum image) and dE/dx (positions)."""
    p = x.reshape(-1, 2)
    i, j = np.triu_indices(len(p), 1)
    r = p[j] - p[i]
    r -= L * np.round(r / L)
    d = np.linalg.norm(r, axis=1)
    h = radius[i] + radius[j] - d
    c = h > 0
    e = 0.5 * kn * np.sum(h[c] ** 2)
    f = (kn * h[c] / d[c])[:, None] * r[c]  # force by i on j (repulsion)
    g = np.zeros_like(p)
    np.add.at(g, i[c], f)
    np.add.at(g, j[c], -f)
    return e, g.ravel()


def relaxed_packing(n=40, phi=0.88, seed=3):
    """Disks with radii uniform in [R, 13R/7] (003 sect. 6), random in a periodic square,
    relaxed to a minimum of the harmonic energy (force equilibrium) at packing fraction phi."""
    rng = np.random.default_rng(seed)
    R0 = 0.5e-3
    radius = rng.uniform(R0, 13 * R0 / 7, n)
    side = np.sqrt(np.pi * np.sum(radius**2) / phi)
    L = np.array([side, side])
    x0 = rng.uniform(0, side, (n, 2)).ravel()
    res = so.minimize(
        harmonic_energy_grad,
        x0,
        args=(radius, L),
        jac=True,
        method="L-BFGS-B",
        options=dict(maxiter=20000, gtol=1e-14, ftol=1e-300, maxcor=30),
    )
    pos = np.mod(res.x.reshape(-1, 2), L)
    pairs, img = periodic_pairs(pos, radius, L)
    return pos, radius, L, pairs, img


def relax_disks(radius, xr, phi, gtol: float, maxcor: int):
    """Minimise the harmonic overlap energy of disks of ``radius`` in a square periodic
    cell at packing fraction ``phi``, from reduced coordinates ``xr`` (L-BFGS-B).
    Returns (energy (J), positions wrapped into the cell (m), cell lengths (m))."""
    side = np.sqrt(np.pi * np.sum(radius**2) / phi)
    L = np.array([side, side])
    res = so.minimize(
        harmonic_energy_grad,
        (xr * side).ravel(),
        args=(radius, L),
        jac=True,
        method="L-BFGS-B",
        options=dict(maxiter=50000, gtol=gtol, ftol=1e-300, maxcor=maxcor),
    )
    return res.fun, np.mod(res.x.reshape(-1, 2), L), L


def packing_at_kappa(n=40, kappa=1e4, seed=3):
    """A relaxed packing (as :func:`relaxed_packing`) decompressed to the stiffness number
    kappa = K_N/P: relaxations at phi = 0.87, 0.86, then secant steps on P(phi) (linear near
    jamming for the linear law), each from the previous configuration scaled affinely,
    until P is within 20% of K_N/kappa. Returns (pos, radius, L, pairs, img, P)."""
    rng = np.random.default_rng(seed)
    R0 = 0.5e-3
    radius = rng.uniform(R0, 13 * R0 / 7, n)
    xr = rng.uniform(0, 1, (n, 2))

    def relax_at(phi, xr):
        _, pos, L = relax_disks(radius, xr, phi, gtol=1e-14, maxcor=30)
        side = L[0]
        pairs, img = periodic_pairs(pos, radius, L)
        c = contacts_2d(pos, radius, L, pairs, img)
        P = float(
            np.einsum("c,c->", c.normal_force, np.linalg.norm(c.branch, axis=1)) / (2 * np.prod(L))
        )
        return P, pos / side, (pos, radius, L, pairs, img, P)

    phis, Ps = [0.87, 0.86], []
    for ph in phis:
        P, xr, out = relax_at(ph, xr)
        Ps.append(P)
    target = KN / kappa
    for _ in range(10):
        ph = phis[-1] + (target - Ps[-1]) * (phis[-1] - phis[-2]) / (Ps[-1] - Ps[-2])
        P, xr, out = relax_at(ph, xr)
        phis.append(ph)
        Ps.append(P)
        if abs(P / target - 1) < 0.2:
            return out
    raise AssertionError(f"packing_at_kappa: P = {Ps} did not reach {target} N/m")


@pytest.fixture(scope="module")
def packing():
    return relaxed_packing()


def rot2(phi):
    c, s = np.cos(phi), np.sin(phi)
    return np.array([[c, -s], [s, c]])


def voigt_to_tensor(C):
    """2D fourth-order tensor C_ijkl from the engineering Voigt 3x3 (11, 22, 12): with
    gamma_3 = 2 e12, sigma_ij = C_ijkl e_kl gives C_ijkl = C_{I(ij) J(kl)}."""
    idx = {(0, 0): 0, (1, 1): 1, (0, 1): 2, (1, 0): 2}
    T = np.zeros((2, 2, 2, 2))
    for (i, j), I in idx.items():
        for (k, l), J in idx.items():
            T[i, j, k, l] = C[I, J]
    return T


def tensor_to_voigt(T):
    return np.array(
        [[T[a, b, c, d] for c, d in ((0, 0), (1, 1), (0, 1))] for a, b in ((0, 0), (1, 1), (0, 1))]
    )


# ------------------------------------------------------------------ rigidity matrix
def test_rigidity_rows_are_contact_kinematics():
    """Each row of G is the relative approach at a contact written out here:
    dU = u_i - u_j + (R_i th_i + R_j th_j) e_z x n + eps.r (compression positive), rows
    n.dU and t.dU with t = e_z x n, columns (u_x, u_y) per disk, th_z per disk, then
    (e11, e22, 2e12)."""
    pos, radius, L, pairs, img = relaxed_packing(n=12, phi=0.9, seed=5)
    net = net_2d(pos, radius, L, pairs, img, kt=0.5 * KN)
    lay = DofLayout(net.n, rotations=True, strain=True, dimension=2)
    assert lay.size == 3 * net.n + 3
    G = rigidity_matrix(net, lay, backbone_only=False).toarray()
    rng = np.random.default_rng(0)
    U = rng.normal(size=lay.size)
    u = U[: 2 * net.n].reshape(-1, 2)
    th = U[2 * net.n : 3 * net.n]
    e11, e22, g12 = U[3 * net.n :]
    eps = np.array([[e11, g12 / 2], [g12 / 2, e22]])
    for c in range(net.nc):
        i, j = net.i[c], net.j[c]
        n = net.normal[c, :2]
        t = np.array([-n[1], n[0]])
        dU = u[i] - u[j] + (radius[i] * th[i] + radius[j] * th[j]) * t + eps @ net.branch[c, :2]
        assert G[2 * c] @ U == pytest.approx(n @ dU, rel=1e-12, abs=1e-14)
        assert G[2 * c + 1] @ U == pytest.approx(t @ dU, rel=1e-12, abs=1e-14)


def test_triangular_lattice_ranks_by_hand():
    """Periodic triangular lattice, N sites, N_c = 3N bonds (z = 6), cell fixed.
    Bloch analysis: for q != 0 every bond direction gives a non-zero stretch (central) and
    the 2x2 (central) or 3x3 (with tangential rows and rotations) Bloch matrix is definite;
    at q = 0 only the 2 uniform translations leave every contact unchanged (a uniform
    rotation theta changes t.dU by 2 R theta). Hence k = 2 and
    frictionless: rank G = 2N - 2, h = N_c - rank = N + 2; with the 3 strains h = N - 1;
    frictional: rank G = 3N - 2, h = 2 N_c - rank = 3N + 2."""
    pos, radius, L, pairs, img = triangular()
    N = len(pos)
    assert len(pairs) == 3 * N
    for kt, f, m in ((0.0, 2, 1), (0.5 * KN, 3, 2)):
        net = net_2d(pos, radius, L, pairs, img, kt=kt)
        assert not net.rattler.any()
        G = rigidity_matrix(net, layout_of(net, strain=False))
        assert G.shape == (m * 3 * N, f * N)
        r = indeterminacy(G)
        assert (r["k"], r["h"], r["rank"]) == (2, m * 3 * N - (f * N - 2), f * N - 2)
        rs = sparse_indeterminacy(G)
        assert (rs["k"], rs["h"]) == (r["k"], r["h"]) and rs["identity_holds"]
        # the two zero modes are the uniform translations
        T = np.zeros((f * N, 2))
        T[0 : 2 * N : 2, 0] = T[1 : 2 * N : 2, 1] = 1.0
        assert np.abs(G @ T).max() == 0.0
    net = net_2d(pos, radius, L, pairs, img)
    r = indeterminacy(rigidity_matrix(net, layout_of(net, strain=True)))
    assert (r["k"], r["h"]) == (2, N - 1)


def test_tree_has_no_self_stress():
    """A tree of N disks and N - 1 contacts: G^T is injective (each leaf contact is the only
    one acting on its leaf), h = 0, k = dofs - rows: N + 1 frictionless (2N - (N - 1)),
    N + 2 frictional (3N - 2(N - 1)). Its rattler analysis removes every disk (leaves first)."""
    pos, radius, L, pairs, img = random_tree()
    N = len(pos)
    for kt, k in ((0.0, N + 1), (0.5 * KN, N + 2)):
        net = net_2d(pos, radius, L, pairs, img, kt=kt)
        assert net.rattler.all() and not net.active.any()
        G = rigidity_matrix(net, layout_of(net, strain=False), backbone_only=False)
        r = indeterminacy(G)
        assert (r["h"], r["k"]) == (0, k)
        rs = sparse_indeterminacy(G)
        assert (rs["h"], rs["k"]) == (0, k)


# ------------------------------------------------------------------ rattlers and pinning
def ring(n=8, R=0.5e-3, overlap=1e-6, tail=False):
    """n disks on a regular polygon, each touching its two neighbours; with ``tail`` one
    more disk touching disk 0 from outside."""
    d = 2 * R - overlap
    rho = d / (2 * np.sin(np.pi / n))
    ang = 2 * np.pi * np.arange(n) / n
    pos = 0.5 + rho * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    pairs = [(k, (k + 1) % n) if k < (k + 1) % n else ((k + 1) % n, k) for k in range(n)]
    if tail:
        pos = np.vstack([pos, pos[0] + d * np.array([1.0, 0.0])])
        pairs.append((0, n))
    return (
        pos,
        np.full(len(pos), R),
        np.array([1.0, 1.0]),
        np.array(pairs),
        np.zeros((len(pairs), 2), int),
    )


def test_disk_rattler_rules():
    """Rattlers of disks: fewer than 2 contacts frictional, fewer than d + 1 = 3 frictionless,
    removed iteratively. A ring of 2-coordinated disks is a backbone with friction and all
    rattlers without; a tail disk (1 contact) is a rattler in both, and the ring disk it
    touches (3 contacts) goes too without friction once its neighbours are removed."""
    pos, radius, L, pairs, img = ring(tail=True)
    fr = net_2d(pos, radius, L, pairs, img, kt=0.5 * KN)
    assert fr.rattler.tolist() == [False] * 8 + [True]
    assert int(fr.active.sum()) == 8
    fl = net_2d(pos, radius, L, pairs, img)
    assert fl.rattler.all()
    # a 2-coordinated disk keeps its rotation in 2D (no rolling axis to pin)
    p = pin(fr, strain=False, pin_translation=False)
    assert p.report["two_coordinated_spins_pinned"] == 0
    assert p.n_free == 3 * 8
    # frictional ring: 3 x 8 DOFs, 2 x 8 rows, no self-stress (h = 0), k = 8
    r = network_indeterminacy(fr)
    assert (r["h"], r["k"], r["m"]) == (0, 8, 2)
    assert r["h"] - r["k"] == r["H_predicted"]


def rattlers_by_hand(pairs, n, k):
    """Iterative removal of disks with fewer than k contacts among the remaining ones."""
    out = np.zeros(n, bool)
    while True:
        keep = ~(out[pairs[:, 0]] | out[pairs[:, 1]])
        cnt = np.bincount(pairs[keep].ravel(), minlength=n)
        new = ~out & (cnt < k)
        if not new.any():
            return out
        out |= new


def test_disk_rattlers_of_a_packing(packing):
    """On the relaxed packing the rattlers are those of the rule written here (2 with
    friction, 3 without), and the backbone does have 3-coordinated disks (so the frictionless
    threshold d + 1 = 3, not the 3D 4, is what is tested)."""
    pos, radius, L, pairs, img = packing
    for kt, k in ((0.5 * KN, 2), (0.0, 3)):
        net = net_2d(pos, radius, L, pairs, img, kt=kt)
        assert net.rattler.tolist() == rattlers_by_hand(pairs, len(pos), k).tolist()
    cnt = net.coordination_counts(net.active)
    assert np.sum((cnt == 3) & ~net.rattler) >= 3
    assert not np.array_equal(net.rattler, rattlers_by_hand(pairs, len(pos), 4))


def test_pinning_removes_free_motions(packing):
    """Pinned 2D network: the 2 translations of one disk; rotations kept with friction
    (3 DOFs per backbone disk), dropped without (2); rattlers' DOFs removed; 3 strains."""
    pos, radius, L, pairs, img = packing
    for kt in (0.0, 0.5 * KN):
        net = net_2d(pos, radius, L, pairs, img, kt=kt)
        nb = int((~net.rattler).sum())
        p = pin(net, strain=True)
        f = 3 if kt else 2
        assert p.n_free == f * nb - 2 + 3
        assert len(p.strain_cols) == 3
        K = (p.basis.T @ structural_stiffness(net, p.layout) @ p.basis).toarray()
        Kuu = np.delete(np.delete(K, p.strain_cols, 0), p.strain_cols, 1)
        assert np.linalg.eigvalsh(Kuu).min() > 1e-8 * KN  # no mechanism left


# ------------------------------------------------------------------ statics of a packing
def test_equilibrium_operator_and_stress(packing):
    """G^T maps contact forces to the load: on the relaxed (equilibrated) frictionless
    packing the disk components of G^T f vanish and the strain components are
    V (sigma11, sigma22, sigma12), sigma = (1/A) sum_c f r computed here."""
    pos, radius, L, pairs, img = packing
    net = net_2d(pos, radius, L, pairs, img)
    lay = layout_of(net, strain=True)
    G = rigidity_matrix(net, lay, backbone_only=False)
    f = net.fn
    load = G.T @ f
    fmax = f.max()
    assert np.abs(load[: lay.strain0]).max() < 1e-6 * fmax
    r = net.branch[:, :2]
    F = f[:, None] * net.normal[:, :2]
    sig = np.einsum("ca,cb->ab", F, r) / np.prod(L)
    assert load[lay.strain0 :] / np.prod(L) == pytest.approx(
        [sig[0, 0], sig[1, 1], sig[0, 1]], rel=1e-10, abs=1e-12 * sig[0, 0]
    )
    assert net.pressure() == pytest.approx(np.trace(sig) / 2, rel=1e-12)


def test_frictionless_packing_counts(packing):
    """Frictionless equilibrated disks (cell fixed, translations free): the backbone has
    no mechanism but the 2 translations (k = 2, jammed) and h = N_c - 2 n_b + 2 >= 1 (the
    actual forces are a self-stress); H_predicted = n_b (z* - 4)/2 = h - k."""
    pos, radius, L, pairs, img = packing
    net = net_2d(pos, radius, L, pairs, img)
    r = network_indeterminacy(net)
    nb = int((~net.rattler).sum())
    ncb = int(net.active.sum())
    assert r["k"] == 2
    assert r["h"] == ncb - 2 * nb + 2 >= 1
    assert r["h"] - r["k"] == pytest.approx(r["H_predicted"])
    assert r["isostatic_coordination"] == 4
    f = net.fn[net.active]
    G = rigidity_matrix(net, layout_of(net, strain=False))
    assert np.abs(G.T @ f).max() < 1e-6 * f.max()  # f is in Ker G^T


def test_frictionless_disks_isostatic_at_jamming():
    """At the jamming point, frictionless rigid disks are isostatic (001, z* = 4): the
    backbone of a packing relaxed just above its jamming density (found by bisection on
    the residual energy, then 1e-6 above it) has h = 1 (the force network only), i.e.
    N_c = 2 n_b - 1 and z* = 4 - 2/n_b (periodic cell, 2 global translations). (Seeds 0-5
    all give h = 1; at 2e-5 above jamming one of four 48-disk seeds had one more contact.)"""
    rng = np.random.default_rng(2)
    n = 32
    R0 = 0.5e-3
    radius = rng.uniform(R0, 13 * R0 / 7, n)
    x = rng.uniform(0, 1, (n, 2))  # reduced coordinates

    def relax(phi, xr):
        energy, pos, L = relax_disks(radius, xr, phi, gtol=1e-16, maxcor=40)
        return energy / (n * KN * R0**2), pos / L[0], L

    lo, hi = 0.80, 0.90
    e, x, _ = relax(hi, x)
    assert e > 1e-10
    xr_hi = x
    for _ in range(20):
        mid = 0.5 * (lo + hi)
        e, xm, _ = relax(mid, xr_hi)
        if e > 1e-14:
            hi, xr_hi = mid, xm
        else:
            lo = mid
    _, xr, L = relax(hi * (1 + 1e-6), xr_hi)
    pos = xr * L
    pairs, img = periodic_pairs(pos, radius, L)
    net = net_2d(pos, radius, L, pairs, img)
    nb = int((~net.rattler).sum())
    r = network_indeterminacy(net)
    assert r["k"] == 2
    assert r["h"] == 1
    assert net.summary()["backbone_coordination"] == pytest.approx(4 - 2 / nb, rel=1e-12)


# ------------------------------------------------------------------ moduli
def lattice_moduli(kn, kt):
    """Triangular lattice, spacing a, one disk per area sqrt(3) a^2/2, bonds along
    phi = 0, 60, 120 degrees; affine strain (exact here: every site is a centre of inversion,
    so the affine field balances every force and, sum_k cos 2phi_k = sum_k sin 2phi_k = 0,
    every torque; no rotation relaxes). Energy per site
    W = 1/2 sum_k [K_N a^2 (n.e.n)^2 + K_T a^2 (t.e.n)^2], with
    sum_k n n n n = (3/8)(dd + dd + dd) and t.e.n = sin(2phi)(e22 - e11)/2 + cos(2phi) e12:
    W/A = 1/2 [lambda (tr e)^2 + 2 mu e:e] with
    lambda = sqrt(3)(K_N - K_T)/4, mu = sqrt(3)(K_N + K_T)/4 (N/m); central springs alone give
    lambda = mu = sqrt(3) K_N/4. C = [[lam+2mu, lam, 0], [lam, lam+2mu, 0], [0, 0, mu]]."""
    lam, mu = S3 * (kn - kt) / 4, S3 * (kn + kt) / 4
    return np.array([[lam + 2 * mu, lam, 0], [lam, lam + 2 * mu, 0], [0, 0, mu]])


@pytest.mark.parametrize("alpha", [0.0, 0.5])
def test_triangular_lattice_moduli_closed_form(alpha):
    pos, radius, L, pairs, img = triangular()
    net = net_2d(pos, radius, L, pairs, img, kt=alpha * KN)
    out = compute_moduli(net)
    C = np.array(out["C"])
    assert C.shape == (3, 3)
    Cth = lattice_moduli(KN, alpha * KN)
    assert np.abs(C - Cth).max() < 1e-9 * KN
    lam, mu = Cth[0, 1], Cth[2, 2]
    assert out["bulk_modulus"] == pytest.approx(lam + mu, rel=1e-9)  # = sqrt(3) K_N / 2
    assert out["bulk_modulus"] == pytest.approx(S3 * KN / 2, rel=1e-9)
    assert out["shear_modulus"] == pytest.approx(mu, rel=1e-9)
    assert out["dimension"] == 2
    # 2D isotropic compliance: area strain per unit isotropic stress = 1/B
    assert out["S_P"] == pytest.approx(1 / (lam + mu), rel=1e-9)
    M = network_compliance(net)
    assert np.abs(M @ Cth - np.eye(3)).max() < 1e-9
    assert np.array(out["compliance"]) == pytest.approx(M, rel=1e-12)
    # affine: the Voigt bound is attained
    assert np.abs(np.array(voigt_discrete(net)["C_voigt"]) - Cth).max() < 1e-9 * KN


def test_isotropic_averages_2d_are_the_isotropic_projection():
    """B, G of a 3x3 C are those of the isotropic tensor closest to it: the projection
    computed here with the 2D isotropic basis J = (1/2) dd, K = I - J (I the symmetric
    identity): C_iso = 2B J + 2G K, coefficients (C::J)/(J::J)/2, (C::K)/(K::K)/2."""
    rng = np.random.default_rng(2)
    A = rng.normal(size=(3, 3))
    C = A @ A.T + 3 * np.eye(3)
    T = voigt_to_tensor(C)
    d = np.eye(2)
    I4 = 0.5 * (np.einsum("ik,jl->ijkl", d, d) + np.einsum("il,jk->ijkl", d, d))
    J = 0.5 * np.einsum("ij,kl->ijkl", d, d)
    K = I4 - J
    ip = lambda X, Y: np.einsum("ijkl,ijkl->", X, Y)  # noqa: E731
    B = ip(T, J) / ip(J, J) / 2
    Gm = ip(T, K) / ip(K, K) / 2
    assert isotropic_averages(C) == pytest.approx((B, Gm), rel=1e-12)


@pytest.mark.parametrize("phi,seed,alpha", [(0.88, 3, 0.5), (0.85, 7, 1.0), (0.92, 9, 0.2)])
def test_voigt_reuss_bounds_symmetry_random_packing(phi, seed, alpha):
    """Frictional relaxed packings (K_T = alpha K_N, F_T = 0): C symmetric; C <= C^V
    (affine), C <= C^V_spin (optimal common spin) as quadratic forms; Reuss: the
    complementary energy of the trial forces (dP/P) f bounds that of the network,
    s.M.s <= S_P^R with M = C^-1, s = (sigma11, sigma22, sigma12)/P, P = tr(sigma)/2
    (a bound along the current stress only: the current forces are the one self-balanced
    trial field at hand, so there is no full-matrix Reuss bound to test)."""
    pos, radius, L, pairs, img = relaxed_packing(phi=phi, seed=seed)
    net = net_2d(pos, radius, L, pairs, img, kt=alpha * KN)
    out = compute_moduli(net)
    C = np.array(out["C"])
    assert np.abs(C - C.T).max() < 1e-10 * np.abs(C).max()
    assert np.linalg.eigvalsh(C).min() > 0
    v = voigt_discrete(net)
    for key in ("C_voigt", "C_voigt_spin"):
        CV = np.array(v[key])
        assert np.linalg.eigvalsh(0.5 * (CV + CV.T) - C).min() > -1e-10 * np.abs(C).max()
        assert np.linalg.eigvalsh(CV - C).max() > 1e-3 * np.abs(C).max()  # not attained
    assert v["B_voigt"] >= out["bulk_modulus"] and v["G_voigt"] >= out["shear_modulus"]
    ru = reuss_discrete(net)
    sig = net.stress()
    P = np.trace(sig) / 2
    s = np.array([sig[0, 0], sig[1, 1], sig[0, 1]]) / P
    assert ru["stress_direction"] == pytest.approx(s.tolist(), rel=1e-12, abs=1e-14)
    assert s @ elastic_compliance(C) @ s <= ru["S_P_reuss"]
    # the trial field by hand: sum F_N^2/K_N over A P^2
    assert ru["S_P_reuss"] == pytest.approx(np.sum(net.fn**2 / KN) / (np.prod(L) * P**2), rel=1e-12)


def rotated(net: ProbeNetwork, phi: float) -> ProbeNetwork:
    Q = np.eye(3)
    Q[:2, :2] = rot2(phi)
    import dataclasses

    c = dataclasses.replace(
        net.contacts,
        branch=net.branch @ Q.T,
        normal=net.normal @ Q.T,
        tangential_force=net.ft @ Q.T,
    )
    return dataclasses.replace(net, contacts=c, position=net.position @ Q.T)


def test_objectivity_rotated_network(packing):
    """Rotating the network by phi (branch vectors, normals, forces) rotates C as a 2D
    fourth-order tensor, C'_ijkl = Q_ia Q_jb Q_kc Q_ld C_abcd, and leaves B, P invariant."""
    pos, radius, L, pairs, img = packing
    ft = np.zeros((len(pairs), 3))
    net = net_2d(pos, radius, L, pairs, img, kt=0.5 * KN, ft=ft)
    C = np.array(compute_moduli(net)["C"])
    phi = 0.7
    Q = rot2(phi)
    Cr = np.array(compute_moduli(rotated(net, phi))["C"])
    T = np.einsum("ia,jb,kc,ld,abcd->ijkl", Q, Q, Q, Q, voigt_to_tensor(C))
    assert np.abs(Cr - tensor_to_voigt(T)).max() < 1e-9 * np.abs(C).max()
    assert isotropic_averages(Cr) == pytest.approx(isotropic_averages(C), rel=1e-9)


def test_in_plane_moduli_equal_those_of_the_3d_code(packing):
    """The same disks viewed as a 3D network (spheres centred in z = 0, cell depth Lz):
    in-plane contacts decouple the in-plane DOFs (u_x, u_y, theta_z, e11, e22, 2e12) from
    the out-of-plane ones (u_z, theta_x, theta_y, e33, 2e23, 2e13): the in-plane block of the
    3D K(1) condensed by the 3D code equals the 2D C times A/V = 1/Lz. The 3D pinning itself
    cannot be used: out of the plane each contact has one constraint (t2 = e_z) for three
    DOFs per grain, so the out-of-plane block has mechanisms and the 3D Kuu is singular;
    the test pins them (keeps the in-plane columns of the 3D layout) instead."""
    import dataclasses

    import scipy.sparse as sp

    pos, radius, L, pairs, img = packing
    rng = np.random.default_rng(4)
    c = contacts_2d(pos, radius, L, pairs, img, kt=0.5 * KN)
    net2 = from_contacts(c, radius, L, position=pos)
    C2 = np.array(compute_moduli(net2)["C"])
    Lz = 3e-3
    net3 = dataclasses.replace(net2, lengths=np.array([L[0], L[1], Lz]), dimension=3)
    lay = DofLayout(net3.n, rotations=True, strain=True, dimension=3)
    alive = np.flatnonzero(~net3.rattler)
    p2 = pin(net2, strain=True)
    g0 = p2.report["translation_pinned_grain"]
    cols = [lay.trans(g)[:2] for g in alive if g != g0] + [lay.rot(alive)[:, 2]]
    cols = np.concatenate([np.ravel(x) for x in cols] + [lay.strain0 + np.array([0, 1, 5])])
    P = sp.csr_matrix(
        (np.ones(len(cols)), (cols, np.arange(len(cols)))), shape=(lay.size, len(cols))
    )
    p3 = Pinning(lay, P, dict(p2.report), np.arange(len(cols) - 3, len(cols)))
    C3 = np.array(compute_moduli(net3, pinning=p3)["C"])
    assert C3.shape == (3, 3)
    assert np.abs(C3 * Lz - C2).max() < 1e-9 * np.abs(C2).max()
    # and the out-of-plane rows of the 3D G do not touch the in-plane columns
    G3 = rigidity_matrix(net3, lay).toarray()
    t2rows = G3[2::3]
    assert np.abs(t2rows[:, cols]).max() == 0.0
    del rng


def test_geometric_stiffness_is_the_harmonic_hessian(packing):
    """Frictionless disks with the linear law F_N = K_N h: K(1) + K(2) is the Hessian of
    E(U) = sum_c K_N h_c(U)^2 / 2 over (u~, gamma), with r_c(U) = r_c - (u_i - u_j)
    - eps.r_c (compression positive) written here; checked on random directions by
    central second differences."""
    pos, radius, L, pairs, img = packing
    net = net_2d(pos, radius, L, pairs, img)
    lay = DofLayout(net.n, rotations=False, strain=True, dimension=2)
    K = (structural_stiffness(net, lay) + geometric_stiffness(net, lay)).toarray()
    i, j = net.i, net.j
    r0 = net.branch[:, :2]
    s = radius[i] + radius[j]

    def energy(U):
        u = U[: 2 * net.n].reshape(-1, 2)
        e11, e22, g12 = U[2 * net.n :]
        eps = np.array([[e11, g12 / 2], [g12 / 2, e22]])
        r = r0 - (u[i] - u[j]) - r0 @ eps.T
        h = s - np.linalg.norm(r, axis=1)
        return 0.5 * KN * np.sum(h**2)

    rng = np.random.default_rng(7)
    scale = np.r_[np.full(2 * net.n, 1e-6), np.full(3, 1e-3)]
    for _ in range(6):
        v, w = rng.normal(size=(2, lay.size)) * scale
        eps = 1e-3
        fd = (
            energy(eps * (v + w))
            - energy(eps * (v - w))
            - energy(eps * (w - v))
            + energy(-eps * (v + w))
        ) / (4 * eps**2)
        assert v @ K @ w == pytest.approx(fd, rel=1e-5)
    assert np.abs(K - K.T).max() < 1e-9 * np.abs(K).max()


def test_large_system_solvers_agree_with_direct(packing):
    """The paths used above the direct-solver size (AMG-preconditioned CG for C, LOBPCG
    with AMG for the modes, both with the 2D rigid-body near-nullspace of each aggregate:
    u_x, u_y and the rotation about z) give the direct results."""
    pos, radius, L, pairs, img = packing
    m = np.pi * radius**2 * 2500.0  # kg per unit thickness (any density)
    net = net_2d(pos, radius, L, pairs, img, kt=0.5 * KN, mass=m)
    a = compute_moduli(net)
    b = compute_moduli(net, direct_max=10)
    assert b["solver"]["method"] == "amg-pcg" and a["solver"]["method"] == "direct"
    assert np.abs(np.array(a["C"]) - np.array(b["C"])).max() < 1e-6 * np.abs(a["C"]).max()
    d = lowest_modes(net, count=4)
    e = lowest_modes(net, count=4, dense_max=10, factor_max=0)
    assert e["method"] == "lobpcg-amg"
    assert e["eigenvalues"] == pytest.approx(d["eigenvalues"], rel=1e-6)


def test_rigid_body_modes_2d():
    """The near-nullspace given to AMG in 2D: for an isolated aggregate (a frictional ring),
    the translations leave every contact unchanged, and the rigid rotation
    u = w e_z x (x - x_root), theta_z = w changes the normal approach by 0 and the tangential
    one by w (R_i + R_j - |r|) = w h (lever arms R, probes.rigidity) - computed here."""
    import scipy.sparse as sp

    from probes.solvers import rigid_body_modes

    pos, radius, L, pairs, img = ring(n=8, overlap=2e-5)
    net = net_2d(pos, radius, L, pairs, img, kt=0.5 * KN)
    lay = layout_of(net, strain=False)
    B = rigid_body_modes(
        net.position,
        net.lengths,
        lay,
        sp.eye(lay.size, format="csc"),
        np.zeros(net.n, int),
        np.array([3]),
    )
    assert B.shape == (3 * net.n, 3)
    dU = rigidity_matrix(net, lay) @ B
    assert np.abs(dU[:, :2]).max() < 1e-18
    assert np.abs(dU[0::2, 2]).max() < 1e-15
    assert dU[1::2, 2] == pytest.approx(net.overlap[net.active], rel=1e-9)


def test_2d_cell_depth_is_not_a_volume():
    """A 2D network given three cell lengths keeps the area L_x L_y as its volume (the z
    length of a 2D state is no part of the stresses): the lattice moduli are unchanged."""
    pos, radius, L, pairs, img = triangular()
    c = contacts_2d(pos, radius, L, pairs, img)
    net = from_contacts(c, radius, np.r_[L, 0.123], position=pos)
    assert net.volume == pytest.approx(np.prod(L), rel=1e-15)
    assert np.abs(np.array(compute_moduli(net)["C"]) - lattice_moduli(KN, 0.0)).max() < 1e-9 * KN


def test_geometric_stiffness_tangential_2d_vs_finite_difference():
    """A disk pair (radii 0.5 and 0.3 mm) with F_N and F_T = f_t t, t = e_z x n: the
    contact forces held at fixed magnitudes and transported with the pair give
    F(U) = F_N n(U) + f_t e_z x n(U) (in 2D the rotations about z do not pivot F_T about n);
    its central difference must equal the force rows of K(2): +dF on disk i, -dF on j."""
    R0, R1, h = 5e-4, 3e-4, 1e-5
    n0 = np.array([0.8, 0.6])
    x0 = np.array([0.5, 0.5])
    x1 = x0 + (R0 + R1 - h) * n0
    radius = np.array([R0, R1])
    fn = KN * h
    lay = DofLayout(2, rotations=True, strain=False, dimension=2)

    def make(ft_mag):
        ft = np.zeros((1, 3))
        ft[0, :2] = ft_mag * np.array([-n0[1], n0[0]])
        net = net_2d(
            np.array([x0, x1]), radius, np.array([1.0, 1.0]), [(0, 1)], [(0, 0)], kt=0.5 * KN, ft=ft
        )
        net.active[:] = True  # an isolated pair: keep it
        net.rattler[:] = False
        return net

    K2n = geometric_stiffness(make(0.0), lay).toarray()
    K2t = geometric_stiffness(make(0.2 * fn), lay).toarray() - K2n

    def force(U, FN, FT):
        u = U[:4].reshape(2, 2)
        r = x1 + u[1] - x0 - u[0]
        n = r / np.linalg.norm(r)
        return FN * n + FT * np.array([-n[1], n[0]])

    rng = np.random.default_rng(0)
    for _ in range(3):
        U = rng.normal(size=6) * 1e-7
        U[4:] *= 1e3
        e = 1e-2
        for K, FN, FT in ((K2n, fn, 0.0), (K2t, 0.0, 0.2 * fn)):
            dF = (force(e * U, FN, FT) - force(-e * U, FN, FT)) / (2 * e)
            np.testing.assert_allclose(K[0:2] @ U, dF, rtol=0, atol=1e-6 * np.abs(dF).max())
            np.testing.assert_allclose(K[2:4] @ U, -dF, rtol=0, atol=1e-6 * np.abs(dF).max())


def test_elastoplastic_sign_in_2d():
    """A contact at the Coulomb limit with F_T = -mu F_N t (t = e_z x n): a tangential
    increment along +t unloads it (elastic), one along -t slides (plastic) and then
    dF_t = -mu K_N dU_n, so that |F_T| follows mu F_N."""
    from openmm_gran.state.state import ContactModel

    pos = np.array([[0.4, 0.5], [0.4 + 0.999e-3, 0.5]])
    radius = np.full(2, 0.5e-3)
    mu = 0.3
    c = contacts_2d(pos, radius, np.array([1.0, 1.0]), [(0, 1)], [(0, 0)], kt=0.5 * KN, friction=mu)
    ft = np.zeros((1, 3))
    ft[0, 1] = -mu * c.normal_force[0]  # t = e_z x e_x = e_y
    c.tangential_force = ft
    law = ContactModel(friction=mu, tangential="linear").law()
    net = from_contacts(c, radius, [1.0, 1.0], position=pos, law=law, rattler_rule="frictional")
    net.active = np.ones(1, bool)
    assert net.sliding.tolist() == [True]
    dn = 1e-9
    assert plastic_contacts(net, np.array([dn, +1e-9])).tolist() == [False]
    assert plastic_contacts(net, np.array([dn, -1e-9])).tolist() == [True]
    Kc = contact_stiffness(net, dU=np.array([dn, -1e-9])).toarray()
    assert Kc == pytest.approx(np.array([[KN, 0], [-mu * KN, 0]]))
    Ke = contact_stiffness(net, dU=np.array([dn, +1e-9])).toarray()
    assert Ke == pytest.approx(np.diag([KN, 0.5 * KN]))


# ------------------------------------------------------------------ modes
def bloch_spectrum(kn, kt, R, a, m, nx, ny):
    """omega^2 of the periodic triangular lattice from its Bloch matrices (derived here):
    per site the bonds delta_k = a (cos phi_k, sin phi_k), phi_k = 0, 60, 120 degrees; for a
    Bloch amplitude (u, theta) e^{i q.x}, the approach at bond k is
    b_N.(u, theta) = (1 - e_k) u.n and b_T.(u, theta) = (1 - e_k) u.t + R (1 + e_k) theta,
    e_k = exp(i q.delta_k); K(q) = sum_k K_N conj(b_N) b_N^T + K_T conj(b_T) b_T^T,
    M = diag(m, m, m R^2 / 2) (frictionless: (u) only, M = m). Allowed q: exp(i q.L_a) = 1,
    q = 2 pi (m1/Lx, m2/Ly), m1 < nx, m2 < ny (N distinct wave vectors)."""
    Lx, Ly = nx * a, ny * a * S3 / 2
    phis = np.deg2rad([0, 60, 120])
    f = 3 if kt else 2
    mass = np.array([m, m, 0.5 * m * R**2])[:f]
    out = []
    for m1 in range(nx):
        for m2 in range(ny):
            q = 2 * np.pi * np.array([m1 / Lx, m2 / Ly])
            K = np.zeros((f, f), complex)
            for p in phis:
                n = np.array([np.cos(p), np.sin(p)])
                t = np.array([-n[1], n[0]])
                e = np.exp(1j * a * q @ n)
                bN = np.r_[(1 - e) * n, 0][:f]
                K += kn * np.outer(bN.conj(), bN)
                if kt:
                    bT = np.r_[(1 - e) * t, R * (1 + e)]
                    K += kt * np.outer(bT.conj(), bT)
            w = 1 / np.sqrt(mass)
            out += list(np.linalg.eigvalsh(w[:, None] * K * w[None, :]))
    return np.sort(out)


@pytest.mark.parametrize("alpha", [0.0, 0.5])
def test_triangular_lattice_modes_bloch(alpha):
    """The whole spectrum of the pinned lattice (translations deflated) against the Bloch
    spectrum minus its two q = 0 zero modes; mass m, disk inertia m R^2 / 2 (per unit
    thickness)."""
    nx = ny = 4
    a, h = 1e-3, 1e-6
    pos, radius, L, pairs, img = triangular(nx, ny, a, h)
    m = 2.5e-3  # kg per unit thickness, any value
    net = net_2d(pos, radius, L, pairs, img, kt=alpha * KN, mass=np.full(len(pos), m))
    nf = (3 if alpha else 2) * len(pos)
    out = lowest_modes(net, count=nf - 2)
    lam = np.array(out["eigenvalues"])
    ref = bloch_spectrum(KN, alpha * KN, radius[0], a, m, nx, ny)
    assert np.abs(ref[:2]).max() < 1e-9 * ref.max()
    assert np.abs(lam - ref[2:]).max() < 1e-9 * ref.max()
    assert out["stability"]["verdict"] == "stable"


def test_modes_need_2d_masses(packing):
    pos, radius, L, pairs, img = packing
    net = net_2d(pos, radius, L, pairs, img)
    with pytest.raises(ValueError, match="2D network needs its grain masses"):
        lowest_modes(net, count=3)


def test_2d_network_checks():
    """A 2D network with an out-of-plane component, or a volume that is not the cell
    area, is refused with a message naming it."""
    pos, radius, L, pairs, img = triangular(4, 4)
    c = contacts_2d(pos, radius, L, pairs, img)
    c.branch[0, 2] = 1e-6
    with pytest.raises(ValueError, match="branch has non-zero z"):
        from_contacts(c, radius, L)
    c = contacts_2d(pos, radius, L, pairs, img)
    c.volume = 2 * c.volume
    with pytest.raises(ValueError, match="cell area"):
        from_contacts(c, radius, L)
    with pytest.raises(ValueError, match="dimension must be 2"):
        DofLayout(3, dimension=1)


# ------------------------------------------------------------------ a 2D state (engine)
def _state_2d_or_skip(tmp_path):
    """A triangular-lattice 2D State written to a file, or skip when the engine does not
    know 2D states yet (issue 9, part 1)."""
    from openmm_gran.state.state import ContactModel, Materials, State

    pos, radius, L, _, _ = triangular(6, 6)
    if not (hasattr(ContactModel, "linear") and hasattr(Materials, "disks")):
        pytest.skip(
            "the engine has no 2D contact law yet (ContactModel.linear, "
            "Materials.disks: issue 9, part 1)"
        )
    try:
        st = State(
            radius=radius,
            position=pos,
            cell=np.diag(L),
            dimension=2,
            materials=Materials.disks(),
            contact_model=ContactModel.linear(KN),
        )
    except TypeError as exc:
        pytest.skip(f"openmm_gran.state.state.State does not accept dimension=2 yet ({exc})")
    from openmm_gran.files.state_file import save_state

    path = tmp_path / "tri2d.h5"
    save_state(st, str(path))
    return st, path


def test_moduli_cli_on_a_2d_state(tmp_path):
    """python -m probes.moduli on a 2D state: the 3x3 C of the network (K_N, K_T of the
    state's contact law) equals the triangular-lattice closed form."""
    from probes.network import contact_network

    st, path = _state_2d_or_skip(tmp_path)
    net = contact_network(st)
    assert net.dimension == 2
    kn, kt = float(net.kn.mean()), float(net.kt.mean())
    assert np.ptp(net.kn) <= 1e-12 * kn
    p = subprocess.run(
        [sys.executable, "-m", "probes.moduli", str(path), "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["dimension"] == 2
    from test_outputs_doc import documented_keys

    doc = documented_keys("## `python -m probes.moduli STATE.h5 --json`")
    assert set(out) - doc == {"shear_modulus_C33"}  # the 2D key of the prose
    C = np.array(out["C"])
    assert np.abs(C - lattice_moduli(kn, kt)).max() < 1e-6 * kn
    for mod in ("probes.indeterminacy", "probes.modes"):
        q = subprocess.run(
            [sys.executable, "-m", mod, str(path), "--json"],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert q.returncode == 0, (mod, q.stderr)


def test_2d_moduli_match_dem_strain_increment():
    """Issue 9: the 2D moduli of a frictional disk packing against the stress response of
    the engine to a strain increment of 1e-6 on the same state (the 2D form of
    test_probes_dem_crosscheck). The packing (40 disks, radii in [R, 13R/7]) is relaxed
    here at kappa = K_N/P ~ 1e4 with the linear law, so it is in equilibrium with F_T = 0;
    the state gets mu = 0.3 and the linear law's K_T. The cell is strained along one axis over
    1000 steps (strain rate), held fixed for 3000 steps (damped relaxation); the stress
    increments over the strain give one column of C (three components, (11, 22, 12)).
    Differences expected: lever arms R vs R - h/2 and the prestress terms (K(2), the change
    of area in sigma = (1/A) sum f r), all O(1/kappa) ~ 1e-4 of C11."""
    from openmm_gran.state.state import ContactModel, Materials, State

    if not (hasattr(ContactModel, "linear") and hasattr(Materials, "disks")):
        pytest.skip(
            "the engine has no 2D contact law yet (ContactModel.linear, "
            "Materials.disks: issue 9, part 1)"
        )
    pos, radius, L, pairs, img, P = packing_at_kappa()
    try:
        st = State(
            radius=radius,
            position=pos,
            cell=np.diag(L),
            dimension=2,
            materials=Materials.disks(),
            contact_model=ContactModel.linear(KN, friction=0.3),
        )
    except TypeError as exc:
        pytest.skip(f"openmm_gran.state.state.State does not accept dimension=2 yet ({exc})")
    from openmm_gran.engine.cell import Loading
    from openmm_gran.engine.simulation import Simulation
    from probes.network import contact_network

    net = contact_network(st)
    assert net.dimension == 2 and net.frictional
    assert 5e3 < KN / net.pressure() < 2e4
    C = np.array(compute_moduli(net)["C"])
    CV = np.array(voigt_discrete(net)["C_voigt"])
    eps, nramp, nrelax = 1e-6, 1000, 3000
    for axis in (0, 1):
        sim = Simulation(st.copy(), platform="Numba")
        sim.run(1000)
        eq = sim.equilibrium()
        assert eq.max_force_ratio < 1e-6 and eq.kinetic_ratio < 1e-12
        s0 = sim.stress().copy()
        e0 = sim.strain.copy()
        rates = [0.0, 0.0]
        rates[axis] = eps / (nramp * sim.dt)
        sim.set_loading(Loading.mixed([("strain_rate", r) for r in rates]))
        sim.run(nramp)
        sim.set_loading(Loading.fixed(2))
        sim.run(nrelax)
        de = sim.strain - e0
        assert de[axis] == pytest.approx(eps, rel=1e-3)
        assert abs(de[1 - axis]) < 1e-12
        assert sim.equilibrium().kinetic_ratio < 1e-12
        ds = (sim.stress() - s0) / de[axis]
        col = np.array([ds[0, 0], ds[1, 1], ds[0, 1]])
        assert np.abs(col - C[:, axis]).max() < 2e-3 * C[axis, axis]
        assert col[1 - axis] == pytest.approx(C[1 - axis, axis], rel=0.01)
        # the test discriminates: the affine (Voigt) column is off by far more
        assert abs(col[axis] / CV[axis, axis] - 1) > 0.1


# ------------------------------------------------------------------ static stress probes
def test_stress_probe_2d_elastic_and_mixed_control(packing):
    """StressProbe in 2D without sliding contacts: the strain of a stress increment
    (dsigma11, dsigma22, dsigma12) is C^-1 dsigma (C by static condensation, another path);
    with the shear strain held at zero the normal block of M^E is inv(C[:2, :2])."""
    from probes.stress_probes import StressProbe

    pos, radius, L, pairs, img = packing
    net = net_2d(pos, radius, L, pairs, img, kt=0.5 * KN)
    C = np.array(compute_moduli(net)["C"])
    pr = StressProbe(net)
    ds = np.array([3.0, -1.0, 0.5])  # N/m
    r = pr.solve(ds)
    assert r["sliding"] == 0
    assert np.array(r["strain"]) == pytest.approx(np.linalg.solve(C, ds), rel=1e-8)
    assert pr.ME == pytest.approx(np.linalg.inv(C), rel=1e-8)
    pm = StressProbe(net, shear_free=False)
    assert pm.ME[:2, :2] == pytest.approx(np.linalg.inv(C[:2, :2]), rel=1e-8)
    assert np.all(pm.ME[2] == 0) and np.all(pm.ME[:, 2] == 0)


def test_stress_probe_2d_sliding_contacts_consistent(packing):
    """Contacts at the Coulomb limit with F_T = s mu F_N t, s = +1 or -1 (t = e_z x n): after
    a stress increment, every contact the probe lets slide is loaded plastically by the
    criterion written here, s K_T dU_t - mu K_N dU_n > 0, every other limit contact is not,
    the sliding ones follow d|F_T| = mu dF_N, and the increment balances the load."""
    from openmm_gran.state.state import ContactModel
    from probes.stress_probes import StressProbe

    pos, radius, L, pairs, img = packing
    mu = 0.3
    c = contacts_2d(pos, radius, L, pairs, img, kt=0.5 * KN, friction=mu)
    rng = np.random.default_rng(8)
    lim = rng.random(len(pairs)) < 0.15
    s = np.where(rng.random(len(pairs)) < 0.5, -1.0, 1.0)
    t = np.zeros((len(pairs), 3))
    t[:, 0], t[:, 1] = -c.normal[:, 1], c.normal[:, 0]
    c.tangential_force = np.where(lim[:, None], (s * mu * c.normal_force)[:, None] * t, 0.0)
    law = ContactModel(friction=mu, tangential="linear").law()
    net = from_contacts(c, radius, L, position=pos, law=law)
    a = net.active
    assert net.sliding[a].tolist() == lim[a].tolist() and (s[a & lim] < 0).any()
    pr = StressProbe(net)
    nslid = []
    for ds in ([1.0, 0.0, 0.0], [0.0, -1.0, 0.3], [-0.5, 0.5, -0.2]):
        r = pr.solve(np.array(ds), return_increment=True)
        dU = rigidity_matrix(net, pr.pinning.layout) @ (pr.pinning.basis @ r["increment"])
        dU = dU.reshape(-1, 2)
        crit = s[a] * KN * 0.5 * dU[:, 1] - mu * KN * dU[:, 0]
        slide = lim[a] & (crit > 0)
        assert int(slide.sum()) == r["sliding"]
        assert r["relative_residual"] < 1e-8
        # incremental forces: elastic ones K dU, sliding ones df_t = s mu K_N dU_n
        df_n = KN * dU[:, 0]
        df_t = np.where(slide, s[a] * mu * df_n, 0.5 * KN * dU[:, 1])
        load = rigidity_matrix(net, pr.pinning.layout).T @ np.stack([df_n, df_t], axis=1).ravel()
        P = pr.pinning.basis
        F = P.T @ load
        F_exp = np.zeros(P.shape[1])
        F_exp[pr.pinning.strain_cols] = net.volume * np.array(ds)
        assert np.abs(F - F_exp).max() < 1e-7 * net.volume * np.abs(ds).max()
        nslid.append(r["sliding"])
    assert max(nslid) > 0


def test_floppy_frictionless_network_reports_zero_modes_and_no_compliance(tmp_path):
    """The 40-disk packing relaxed with friction, probed frictionless (mu = 0): z* = 3.95
    is below the frictionless isostatic 4, the network has mechanisms (k > 0 by the rank of
    the rigidity matrix, probes.indeterminacy) coupled to the strain, so C has zero modes: the
    moduli report them and no compliance (its inverse would be round-off), the static stress
    probes refuse with a message, while the frictional network has none."""
    from helpers import disks_40

    from openmm_gran.files.state_file import save_state

    floppy = tmp_path / "floppy.h5"
    save_state(disks_40(friction=0.0), floppy)
    stiff = tmp_path / "stiff.h5"
    save_state(disks_40(friction=0.3), stiff)

    def run(mod, path, *extra):
        return subprocess.run(
            [sys.executable, "-m", mod, str(path), *extra],
            capture_output=True,
            text=True,
            timeout=300,
        )

    ind = json.loads(run("probes.indeterminacy", floppy, "--json").stdout)["states"][0]
    assert ind["k"] > 0
    m = json.loads(run("probes.moduli", floppy, "--json").stdout)
    C = np.array(m["C"])
    sv = np.linalg.svd(C, compute_uv=False)
    assert 1 <= m["zero_modes"] <= ind["k"] and sv[-1] < 1e-12 * sv[0]
    assert "compliance" not in m and "young_moduli" not in m and m["bulk_modulus"] > 0
    p = run("probes.stress_probes", floppy, "--json", "--directions", "4")
    assert p.returncode == 2 and "floppy" in p.stderr and "Traceback" not in p.stderr
    s = json.loads(run("probes.moduli", stiff, "--json").stdout)
    assert s["zero_modes"] == 0 and "compliance" in s


def test_empty_frictionless_backbone_is_explained(tmp_path):
    """A ring of 8 touching disks: a frictional backbone (2 contacts each), but under the
    frictionless rule (fewer than 3 contacts: rattler) nothing is left; the probes say that,
    not "no overlaps"."""
    from openmm_gran.files.state_file import save_state
    from openmm_gran.state.state import ContactModel, Materials, State

    pos, radius, L, pairs, img = ring()
    path = tmp_path / "ring.h5"
    save_state(
        State(
            radius=radius,
            position=pos,
            cell=np.diag(L),
            dimension=2,
            materials=Materials.disks(),
            contact_model=ContactModel.linear(KN, friction=0.0),
        ),
        path,
    )
    for mod in ("probes.moduli", "probes.modes", "probes.indeterminacy", "probes.stress_probes"):
        p = subprocess.run(
            [sys.executable, "-m", mod, str(path), "--json"],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert p.returncode == 2, (mod, p.stdout)
        assert "no backbone left" in p.stderr and "8 touching pairs" in p.stderr, mod
        assert "fewer than 3 contacts" in p.stderr and "Traceback" not in p.stderr, mod
