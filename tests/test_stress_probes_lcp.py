"""The rate problem of the static stress probes as a linear complementarity problem
(probes.solvers.lemke, probes.stress_probes.StressProbe.solve; issue 26 item 1).

The states data/lara004_seed{1,2}_stop05.h5 are stop 5 of the laragione-004-small study
(seeds 1 and 2): the former fixed-point iteration on the sliding set cycled there."""

import itertools
import json
import subprocess
import sys

import numpy as np
import pytest
from helpers import data_file

from probes._load import load_state
from probes.network import contact_network
from probes.solvers import SolveError, lemke
from probes.stiffness import contact_stiffness, plastic_contacts, sliding_contacts, slip_sign
from probes.stress_probes import StressProbe, _plastic_stiffness, directions

SEED1 = str(data_file("lara004_seed1_stop05.h5"))
SEED2 = str(data_file("lara004_seed2_stop05.h5"))


def lcp_solutions(M, q, tol=1e-9):
    """Every solution of LCP(q, M) by enumeration of the 2^m complementary sets."""
    m = len(q)
    sc = max(np.abs(q).max(), 1e-300)
    out = []
    for k in range(m + 1):
        for S in itertools.combinations(range(m), k):
            S = list(S)
            z = np.zeros(m)
            if S:
                try:
                    z[S] = np.linalg.solve(M[np.ix_(S, S)], -q[S])
                except np.linalg.LinAlgError:
                    continue
            w = q + M @ z
            if (
                z.min() >= -tol * sc
                and w.min() >= -tol * sc
                and not any(np.allclose(z, y, rtol=1e-9, atol=tol * sc) for y in out)
            ):
                out.append(z)
    return out


@pytest.mark.parametrize("scale", [1.0, 1e-10, 1e8])
def test_lemke_solves_p_matrix_lcps_as_enumeration(scale):
    """M = S S^T + eps I + skew (positive definite symmetric part: a P-matrix, one solution
    for every q): Lemke's answer is the solution enumeration finds, for any scale of q
    (the tolerances are relative), degenerate q (zero entries) included."""
    rng = np.random.default_rng(4)
    for t in range(60):
        m = int(rng.integers(1, 9))
        S = rng.normal(size=(m, m))
        K = rng.normal(size=(m, m))
        M = S @ S.T + 0.05 * np.eye(m) + 0.8 * (K - K.T)
        q = rng.normal(size=m) * scale
        if t % 3 == 0:
            q[rng.integers(0, m)] = 0.0
        r = lemke(M, q)
        sols = lcp_solutions(M, q)
        assert len(sols) == 1
        assert r["status"] == "solution" and r["violation"] < 1e-10
        np.testing.assert_allclose(r["z"], sols[0], rtol=1e-8, atol=1e-10 * np.abs(q).max())
        np.testing.assert_allclose(r["w"], q + M @ r["z"], atol=1e-10 * np.abs(q).max())


def test_lemke_general_matrices_solution_or_ray():
    """Any M: Lemke terminates; a solution it returns is one (complementary, feasible), and
    where enumeration finds none it ends on a ray."""
    rng = np.random.default_rng(7)
    rays = 0
    for _ in range(200):
        m = int(rng.integers(1, 7))
        M = rng.normal(size=(m, m))
        q = rng.normal(size=m)
        r = lemke(M, q)
        sols = lcp_solutions(M, q)
        if r["status"] == "solution":
            assert r["violation"] < 1e-9
        else:
            rays += 1
        if not sols:
            assert r["status"] == "ray"
    assert rays > 0
    # the textbook infeasible one: w = -1 - z cannot be >= 0
    assert lemke(-np.eye(3), -np.ones(3))["status"] == "ray"


def _F(probe, ds):
    F = np.zeros(probe.Ke.shape[0])
    F[probe.sc] = probe.net.volume * np.asarray(ds)[: len(probe.sc)]
    return F


def check_rate_conditions(net, probe, ds, r, tol=1e-8):
    """Equilibrium K(status) U = F with the elastoplastic stiffness evaluated at the answer's
    own relative displacements (probes.stiffness.contact_stiffness), and the Coulomb rate
    conditions written here: at each contact at the Coulomb limit that is not held, either
    elastic (criterion s K_T dU_t - mu K_N dU_n <= 0, dF_t = K_T dU_t) or sliding with
    d(s F_t) = mu dF_N; nothing slides off the limit."""
    U = r["increment"]
    F = _F(probe, ds)
    dU = probe.Gf @ U
    sel = net.active
    m = 3 if net.dimension == 3 else 2
    d = dU.reshape(-1, m)
    kn, kt, s = net.kn[sel], net.kt[sel], slip_sign(net)
    crit = s * kt * d[:, 1] - net.friction * kn * d[:, 0]
    cand = sliding_contacts(net)[sel]
    held = np.isin(np.flatnonzero(sel), r["held_contacts"])
    slide = plastic_contacts(net, dU) & ~held
    ref = np.abs(crit[cand]).max(initial=1e-300)
    # sliding ones at the limit only; their count up to degenerate (criterion ~ 0) ones
    assert np.all(cand[slide])
    assert abs(int(slide.sum()) - r["sliding"]) <= int(np.sum(np.abs(crit[cand]) < tol * ref))
    assert np.all(crit[cand & ~held & ~slide] <= tol * ref)
    if held.any():
        # the stiffness with the sliding t-rows (s mu K_N, 0[, 0]) written here
        Kc = contact_stiffness(net).tolil()
        for c in np.flatnonzero(slide):
            Kc[m * c + 1, m * c + 1] = 0.0
            Kc[m * c + 1, m * c] = s[c] * net.friction * kn[c]
        Kc = Kc.tocsr()
    else:
        Kc = contact_stiffness(net, dU=dU)
    K = probe.Gf.T @ Kc @ probe.Gf
    assert np.linalg.norm(K @ U - F) <= tol * np.linalg.norm(F)
    # the incremental contact forces: sliding d(s F_t) = mu dF_N, elastic ones K_T dU_t
    df_n = kn * d[:, 0]
    df_t = np.where(slide, s * net.friction * df_n, kt * d[:, 1])
    assert np.all(
        s[cand & ~held] * df_t[cand & ~held] <= net.friction * df_n[cand & ~held] + tol * ref
    )
    return slide


@pytest.fixture(scope="module")
def seed1():
    net = contact_network(load_state(SEED1))
    return net, StressProbe(net)


def test_seed1_stop5_directions_that_cycled_are_solved(seed1):
    """Directions 1, 2, 21, 30 of 36 (amplitude 1e-3 p) cycled with the former status
    iteration ('sliding status did not settle'): now a solution, pivots counted, equilibrium
    and Coulomb conditions checked here, no fallback."""
    net, probe = seed1
    p = float(np.trace(net.stress()) / 3)
    dirs = directions(36)
    for k in (1, 2, 21, 30):
        ds = 1e-3 * p * dirs[k]
        r = probe.solve(ds, return_increment=True, strict=True)
        assert r["held"] == 0 and r["status_iterations"] >= 1
        assert r["relative_residual"] < 1e-10 and r["coulomb_violation"] < 1e-10
        slide = check_rate_conditions(net, probe, ds, r)
        assert slide.sum() > 0


def _lcp_by_hand(net, probe, ds):
    """(M, q) of the rate problem written from dense matrices (module doc of
    probes.stress_probes): slips lambda of the limit contacts, U = K_e^-1 (F + W lambda),
    w = K_T lambda - c(U) >= 0 with c the criterion."""
    sel = net.active
    cand = np.flatnonzero(sliding_contacts(net)[sel])
    G = probe.Gf.toarray()
    Ke = probe.Ke.toarray()
    kn, kt, s = net.kn[sel][cand], net.kt[sel][cand], slip_sign(net)[cand]
    Gt, Gn = G[3 * cand + 1], G[3 * cand]
    W = Gt.T * (s * kt)
    A = (s * kt)[:, None] * Gt - net.friction * kn[:, None] * Gn
    Y = np.linalg.solve(Ke, np.column_stack([_F(probe, ds), W]))
    return np.diag(kt) - A @ Y[:, 1:], -A @ Y[:, 0], cand


def test_seed2_stop5_has_no_response_in_some_directions_and_the_fallback_is_flagged():
    """Seed 2, stop 5: in direction 0 no status satisfies equilibrium and Coulomb (all 2^13
    statuses enumerated from the LCP written here); the one contact whose sliding alone is
    unstable has det K(it sliding) of the opposite sign to det K_e (a negative-stiffness
    mode). strict: a SolveError naming the state and the direction. Default: the fallback
    holds that contact stuck, the answer satisfies the conditions at every other contact and
    is reported (held, held_contacts)."""
    net = contact_network(load_state(SEED2))
    probe = StressProbe(net)
    p = float(np.trace(net.stress()) / 3)
    ds = 1e-3 * p * directions(36)[0]
    M, q, cand = _lcp_by_hand(net, probe, ds)
    assert len(cand) == 13 and lcp_solutions(M, q) == []
    with pytest.raises(
        SolveError,
        match=r"lara004_seed2_stop05\.h5, direction 0 "
        r"\(alpha = 0 deg\).*no quasi-static response",
    ):
        probe.solve(ds, strict=True, label="lara004_seed2_stop05.h5, direction 0 (alpha = 0 deg)")
    r = probe.solve(ds, return_increment=True)
    assert r["held"] == 1
    c = r["held_contacts"][0]
    k = int(np.flatnonzero(np.flatnonzero(net.active)[cand] == c)[0])
    assert M[k, k] < 0
    Kc = probe.Gf.T @ _plastic_stiffness(net, {int(cand[k])}) @ probe.Gf
    assert np.linalg.slogdet(Kc.toarray())[0] == -np.linalg.slogdet(probe.Ke.toarray())[0]
    check_rate_conditions(net, probe, ds, r)
    # a direction with solutions (two here: non-unique) needs no fallback
    ds10 = 1e-3 * p * directions(36)[10]
    M10, q10, _ = _lcp_by_hand(net, probe, ds10)
    assert len(lcp_solutions(M10, q10)) >= 1
    r10 = probe.solve(ds10, return_increment=True, strict=True)
    assert r10["held"] == 0
    check_rate_conditions(net, probe, ds10, r10)


def test_cli_names_the_state_and_the_direction():
    """--strict: exit 2, one error line naming the state file and the direction; default:
    exit 0, the fallback directions listed in the JSON and in one note on stderr."""
    base = [sys.executable, "-m", "probes.stress_probes", SEED2, "--directions", "36"]
    p = subprocess.run(base + ["--strict"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert "lara004_seed2_stop05.h5, direction 0 (alpha = 0 deg)" in p.stderr
    q = subprocess.run(base + ["--json"], capture_output=True, text=True, timeout=300)
    assert q.returncode == 0, q.stderr
    out = json.loads(q.stdout)
    assert out["fallback_directions"] and 0 in out["fallback_directions"]
    assert all(out["probes"][k]["held"] for k in out["fallback_directions"])
    assert q.stderr.count("note:") == 1 and "held stuck" in q.stderr
