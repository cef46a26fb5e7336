"""Property-based test of the static probe solver (issue 26): random small disk networks
(relaxed packings of tests/test_probes_2d.py), random friction and tangential stiffness,
random contacts put at the Coulomb limit with random slip signs, random stress increments.
StressProbe.solve terminates, its answer satisfies equilibrium K(status) U = F and the
Coulomb rate conditions (checked in tests/test_stress_probes_lcp.py's check_rate_conditions,
written independently of the solver), and the fallback (contacts held stuck) is used only
where the rate problem has no solution (every status enumerated)."""

from functools import cache

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from test_probes_2d import KN, contacts_2d, relaxed_packing
from test_stress_probes_lcp import check_rate_conditions, lcp_solutions

from openmm_gran.state.state import ContactModel
from probes.network import from_contacts
from probes.stiffness import sliding_contacts, slip_sign
from probes.stress_probes import StressProbe


@cache
def packing(n, seed):
    return relaxed_packing(n=n, seed=seed)


def lcp_2d(net, probe, ds):
    """(M, q) of the rate problem from dense matrices (2 rows (n, t) per contact)."""
    sel = net.active
    cand = np.flatnonzero(sliding_contacts(net)[sel])
    G = probe.Gf.toarray()
    kn, kt, s = net.kn[sel][cand], net.kt[sel][cand], slip_sign(net)[cand]
    Gt, Gn = G[2 * cand + 1], G[2 * cand]
    W = Gt.T * (s * kt)
    A = (s * kt)[:, None] * Gt - net.friction * kn[:, None] * Gn
    F = np.zeros(G.shape[1])
    F[probe.sc] = net.volume * ds
    Y = np.linalg.solve(probe.Ke.toarray(), np.column_stack([F, W]))
    return np.diag(kt) - A @ Y[:, 1:], -A @ Y[:, 0]


@settings(
    max_examples=30, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
@given(
    n=st.sampled_from([16, 24]),
    seed=st.sampled_from([1, 2]),
    mu=st.floats(0.05, 1.0),
    alpha=st.floats(0.2, 1.0),
    n_limit=st.integers(1, 12),
    pick=st.integers(0, 2**32 - 1),
    a=st.floats(0.0, 2 * np.pi),
    b=st.floats(-np.pi / 2, np.pi / 2),
)
def test_static_probe_solver_terminates_and_satisfies_equilibrium_and_coulomb(
    n, seed, mu, alpha, n_limit, pick, a, b
):
    pos, radius, L, pairs, img = packing(n, seed)
    c = contacts_2d(pos, radius, L, pairs, img, kt=alpha * KN, friction=mu)
    rng = np.random.default_rng(pick)
    lim = np.zeros(len(pairs), bool)
    lim[rng.choice(len(pairs), min(n_limit, len(pairs)), replace=False)] = True
    s = np.where(rng.random(len(pairs)) < 0.5, -1.0, 1.0)
    t = np.zeros((len(pairs), 3))
    t[:, 0], t[:, 1] = -c.normal[:, 1], c.normal[:, 0]
    c.tangential_force = np.where(lim[:, None], (s * mu * c.normal_force)[:, None] * t, 0.0)
    net = from_contacts(
        c, radius, L, position=pos, law=ContactModel(friction=mu, tangential="linear").law()
    )
    probe = StressProbe(net)
    # a unit direction of (dsigma11, dsigma22, dsigma12), 1e-3 p (N/m)
    ds = np.array([np.cos(b) * np.cos(a), np.cos(b) * np.sin(a), np.sin(b)])
    ds *= 1e-3 * net.pressure()
    r = probe.solve(ds, return_increment=True)
    event(f"sliding {'> 0' if r['sliding'] else '0'}, held {r['held']}")
    assert r["relative_residual"] < 1e-8 and r["coulomb_violation"] < 1e-8
    check_rate_conditions(net, probe, ds, r)
    if r["held"]:
        M, q = lcp_2d(net, probe, ds)
        assert lcp_solutions(M, q) == [], "fallback used where the rate problem has a solution"
