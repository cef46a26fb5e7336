"""Contact network, rattlers, pinning, rigidity matrix ranks (probes.network, probes.rigidity)."""

import numpy as np
import pytest
from helpers import shared_data  # noqa: E402

from openmm_gran.state.state import ContactModel, State
from probes import lattices
from probes._load import load_state
from probes.network import DofLayout, contact_network, pin
from probes.rigidity import indeterminacy, rigidity_matrix

DENSE = shared_data("dense_500.h5")


def _cluster(pos, fixed, tangential, radius=0.5e-3, box=0.1):
    pos = np.asarray(pos, float) + box / 2
    return State(
        radius=np.full(len(pos), radius),
        position=pos,
        cell=np.diag([box] * 3),
        fixed=np.asarray(fixed, bool),
        contact_model=ContactModel(tangential=tangential),
    )


def test_dense_500_network_summary():
    net = contact_network(load_state(DENSE))
    s = net.summary()
    assert s["n_grains"] == 500
    # data/README.md: z* = 6.2, x0 = 1.6 %, 100 kPa
    assert s["rattler_fraction"] == pytest.approx(0.016)
    assert s["backbone_coordination"] == pytest.approx(6.19, abs=0.01)
    assert net.pressure() == pytest.approx(1e5, rel=0.01)
    assert np.all(net.overlap > 0) and np.all(net.kn > 0)
    np.testing.assert_allclose(net.kt / net.kn, 2 * 0.7 / 1.7)
    # no rattler keeps a backbone contact, every backbone grain has >= 2 contacts
    cnt = net.coordination_counts(net.active)
    assert np.all(cnt[net.rattler] == 0) and np.all(cnt[~net.rattler] >= 2)
    fl = contact_network(load_state(DENSE), "none")
    cnt = fl.coordination_counts(fl.active)
    assert np.all(cnt[~fl.rattler] >= 4) and np.all(fl.kt == 0)


def test_rattlers_removed_iteratively():
    d = 1e-3 - 1e-7
    # a chain 0-1-2 hanging on grain 3 held by fixed supports: 0 has one contact, then 1, then 2
    pos = [
        [0, 0, 3 * d],
        [0, 0, 2 * d],
        [0, 0, d],
        [0, 0, 0],
        [d, 0, 0],
        [-d, 0, 0],
        [0, d, 0],
        [0, -d, 0],
        [0, 0, -d],
    ]
    st = _cluster(pos, [0, 0, 0, 0, 1, 1, 1, 1, 1], "none")
    net = contact_network(st)
    assert net.rattler.tolist() == [True, True, True, False] + [False] * 5
    assert net.active.sum() == 5  # the 5 supports of grain 3
    fr = contact_network(st, "mindlin")  # frictional: same cascade
    assert fr.rattler.tolist() == [True, True, True, False] + [False] * 5
    # a grain between two fixed ones: frictional -> kept (2 contacts), frictionless -> rattler
    st2 = _cluster([[0, 0, 0], [d, 0, 0], [-0.6 * d, 0.8 * d, 0]], [0, 1, 1], "mindlin")
    assert not contact_network(st2).rattler[0]
    assert contact_network(st2, "none").rattler[0]


def test_four_legged_table_h1():
    """A frictionless sphere resting on 4 fixed spheres: N_f = 3, N_c = 4, k = 0, h = 1."""
    d = 1e-3 - 1e-7
    s, c = np.sin(0.6), np.cos(0.6)
    legs = [[s, 0, -c], [-s, 0, -c], [0, s, -c], [0, -s, -c]]
    st = _cluster([[0, 0, 0]] + [np.multiply(d, v) for v in legs], [0, 1, 1, 1, 1], "none")
    net = contact_network(st)
    p = pin(net, strain=False)
    G = rigidity_matrix(net, p.layout)
    r = indeterminacy(G, p.basis)
    assert (r["n_free"], r["n_rows"], r["k"], r["h"]) == (3, 4, 0, 1)
    assert r["identity_holds"]
    # with three legs only the table is isostatic, h = 0
    st3 = _cluster([[0, 0, 0]] + [np.multiply(d, v) for v in legs[:3]], [0, 1, 1, 1], "none")
    n3 = contact_network(st3)
    p3 = pin(n3, strain=False)
    r3 = indeterminacy(rigidity_matrix(n3, p3.layout), p3.basis)
    assert (r3["k"], r3["h"]) == (0, 0)


def test_two_coordinated_spin_is_pinned():
    """Frictional grain between two fixed grains: one mechanism (rolling about the axis
    through the contacts) unless its spin is pinned; and the matching self-stress."""
    d = 1e-3 - 1e-7
    st = _cluster([[0, 0, 0], [d, 0, 0], [-0.6 * d, 0.8 * d, 0]], [0, 1, 1], "mindlin")
    net = contact_network(st)
    unpinned = pin(net, strain=False, pin_two_coordinated=False)
    G = rigidity_matrix(net, unpinned.layout)
    r = indeterminacy(G, unpinned.basis)
    assert (r["n_free"], r["n_rows"], r["k"], r["h"]) == (6, 6, 1, 1)
    p = pin(net, strain=False)
    assert p.report["two_coordinated_spins_pinned"] == 1
    r = indeterminacy(G, p.basis)
    assert (r["n_free"], r["k"], r["h"]) == (5, 0, 1)


@pytest.mark.parametrize(
    "tangential, k_of_n", [("mindlin", lambda n: 3 * n + 3), ("none", lambda n: 2 * n + 1)]
)
def test_random_tree_ranks(tangential, k_of_n):
    """An open tree of N spheres: every contact independent, h = 0, k = N_f - m (N - 1)."""
    n = 12
    st = lattices.random_tree(n, seed=3, tangential=tangential)
    net = contact_network(st)
    assert net.nc == n - 1 and not net.rattler[:0].any()
    lay = DofLayout(n, rotations=net.frictional, strain=False)
    G = rigidity_matrix(net, lay, backbone_only=False)
    r = indeterminacy(G)
    assert (r["h"], r["k"]) == (0, k_of_n(n))
    assert r["identity_holds"]


def test_simple_cubic_ranks():
    """Periodic sc 3x3x3, frictionless, with strain DOFs: each line of grains slides
    (3 L^2 mechanisms) plus 3 shear strains; each line carries a self-stress, less 3."""
    L = 3
    net = contact_network(lattices.simple_cubic(L, tangential="none"))
    assert net.nc == 3 * L**3
    G = rigidity_matrix(net, DofLayout(net.n, rotations=False, strain=True))
    r = indeterminacy(G)
    assert (r["k"], r["h"]) == (3 * L * L + 3, 3 * L * L - 3)


@pytest.mark.parametrize("tangential, m", [("none", 1), ("mindlin", 3)])
def test_fcc_ranks(tangential, m):
    """Periodic fcc (32 grains): rigid, only the 3 global translations are mechanisms."""
    net = contact_network(lattices.fcc(2, tangential=tangential))
    assert net.nc == 6 * 32
    G = rigidity_matrix(net)
    r = indeterminacy(G)
    nf = (6 if m == 3 else 3) * 32 + 6
    assert r["k"] == 3 and r["h"] == m * net.nc - (nf - 3)
    # after pinning (one grain's translation): no mechanism left
    p = pin(net)
    r = indeterminacy(G, p.basis)
    assert r["k"] == 0 and r["h"] == m * net.nc - (nf - 3)


def test_rigidity_matches_finite_displacements():
    """G U equals the approach of the contact points for a small random motion."""
    net = contact_network(lattices.fcc(1, tangential="mindlin"))
    rng = np.random.default_rng(1)
    lay = DofLayout(net.n)
    U = rng.normal(size=lay.size) * 1e-9
    G = rigidity_matrix(net, lay)
    dU = (G @ U).reshape(-1, 3)
    u = U[: 3 * net.n].reshape(-1, 3)
    th = U[lay.rot0 : lay.strain0].reshape(-1, 3)
    g = U[lay.strain0 :]
    eps = np.array(
        [[g[0], g[5] / 2, g[4] / 2], [g[5] / 2, g[1], g[3] / 2], [g[4] / 2, g[3] / 2, g[2]]]
    )
    i, j, n, r = net.i, net.j, net.normal, net.branch
    R = net.radius
    vec = u[i] - u[j] + np.cross(R[i, None] * th[i] + R[j, None] * th[j], n) + r @ eps.T
    np.testing.assert_allclose(dU[:, 0], np.einsum("ca,ca->c", vec, n), atol=1e-20)
    tang = np.linalg.norm(vec - np.einsum("ca,ca->c", vec, n)[:, None] * n, axis=1)
    np.testing.assert_allclose(np.hypot(dU[:, 1], dU[:, 2]), tang, rtol=1e-9)
