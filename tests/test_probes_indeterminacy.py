"""Sparse degrees of indeterminacy and g_a vs z* (probes.indeterminacy)."""

import json
import subprocess
import sys

import numpy as np
import pytest
from helpers import shared_data  # noqa: E402

from openmm_gran.state.state import ContactModel, State
from probes import lattices
from probes._load import load_state
from probes.indeterminacy import (
    count_below,
    dilute,
    fit_ga,
    network_indeterminacy,
    reduced_shear_modulus,
    sparse_indeterminacy,
)
from probes.moduli import compute_moduli
from probes.network import DofLayout, contact_network, pin
from probes.rigidity import indeterminacy, rigidity_matrix

DENSE = shared_data("dense_500.h5")


def test_count_below_is_inertia():
    rng = np.random.default_rng(0)
    Q, _ = np.linalg.qr(rng.normal(size=(40, 40)))
    lam = np.r_[np.zeros(7), 10.0 ** rng.uniform(-4, 1, 33)]
    A = (Q * lam) @ Q.T
    import scipy.sparse as sp

    assert count_below(sp.csc_matrix(A), 1e-9) == 7
    assert count_below(sp.csc_matrix(A), 1.0) == int(np.sum(lam < 1.0))


def _table(nlegs):
    d = 1e-3 - 1e-7
    s, c = np.sin(0.6), np.cos(0.6)
    legs = [[s, 0, -c], [-s, 0, -c], [0, s, -c], [0, -s, -c]][:nlegs]
    pos = np.array([[0, 0, 0]] + [np.multiply(d, v) for v in legs]) + 0.05
    return State(
        radius=np.full(len(pos), 0.5e-3),
        position=pos,
        cell=np.diag([0.1] * 3),
        fixed=np.array([0] + [1] * nlegs, bool),
        contact_model=ContactModel(tangential="none"),
    )


@pytest.mark.parametrize("case", ["table4", "table3", "tree", "sc", "fcc_none", "fcc_mindlin"])
def test_sparse_matches_dense_svd(case):
    if case.startswith("table"):
        net = contact_network(_table(int(case[-1])))
        p = pin(net, strain=False)
        G, basis = rigidity_matrix(net, p.layout), p.basis
    elif case == "tree":
        net = contact_network(lattices.random_tree(12, seed=3))
        G, basis = rigidity_matrix(net, DofLayout(net.n, strain=False), False), None
    elif case == "sc":
        net = contact_network(lattices.simple_cubic(3, tangential="none"))
        G, basis = rigidity_matrix(net, DofLayout(net.n, rotations=False)), None
    else:
        net = contact_network(lattices.fcc(2, tangential=case.split("_")[1]))
        p = pin(net)
        G, basis = rigidity_matrix(net, p.layout), p.basis
    s, d = sparse_indeterminacy(G, basis), indeterminacy(G, basis)
    assert (s["k"], s["h"], s["rank"]) == (d["k"], d["h"], d["rank"])
    assert s["identity_holds"] and s["k_gap_ok"] and s["h_gap_ok"]
    if case == "table4":
        assert (s["k"], s["h"]) == (0, 1)


@pytest.mark.parametrize("tangential", ["none", "mindlin"])
def test_dense_500_indeterminacy_matches_eqs_33_35(tangential):
    """Periodic, translations free, cell fixed: h = m Nc - Nf + k with k = 3, i.e. H of
    Eq. 33 (frictionless) or Eq. 35 (frictional, z**) plus the 3 global translations."""
    net = contact_network(load_state(DENSE), tangential)
    r = network_indeterminacy(net)
    assert r["k"] == 3 and r["identity_holds"] and r["k_gap_ok"] and r["h_gap_ok"]
    H = r["H_eq33"] if tangential == "none" else r["H_eq35"]
    assert r["h"] == pytest.approx(H + 3, abs=1e-6)
    if tangential == "none":
        p = pin(net, strain=False, pin_translation=False)
        d = indeterminacy(rigidity_matrix(net, p.layout), p.basis)
        assert (d["k"], d["h"]) == (r["k"], r["h"])


def test_ga_vanishes_with_indeterminacy():
    """Randomly diluted frictionless backbone: G (and g_a) decreases linearly with h and the
    fit g_a = c (z* - z0) extrapolates to z0 = 6, i.e. H = 0 ([Roux-review] Fig. 14, Eq. 33)."""
    net = contact_network(load_state(DENSE), "none")
    z, ga, h, G = [], [], [], []
    for d in (0, 10, 20, 30, 40):
        b = dilute(net, d, seed=1)
        r = network_indeterminacy(b)
        m = compute_moduli(b)
        z.append(r["z_for_fit"])
        h.append(r["h"])
        G.append(m["shear_modulus"])
        ga.append(reduced_shear_modulus(b, m["shear_modulus"]))
    assert h == sorted(h, reverse=True) and G == sorted(G, reverse=True)
    assert np.corrcoef(h, G)[0, 1] > 0.97
    f = fit_ga(z, ga)
    assert f["z0"] == pytest.approx(6.0, abs=0.03) and f["slope"] > 0


def test_indeterminacy_cli(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "probes.indeterminacy", DENSE, "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    d = json.loads(out.stdout)
    s = d["states"][0]
    assert s["k"] == 3 and s["h"] > 0 and s["identity_holds"] and s["g_a"] > 0
    r = subprocess.run(
        [sys.executable, "-m", "probes.indeterminacy", str(tmp_path / "x.h5")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "x.h5" in r.stderr and "Traceback" not in r.stderr
