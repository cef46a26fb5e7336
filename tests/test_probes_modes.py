"""Eigenmodes and stability (probes.modes)."""

import json
import subprocess
import sys

import numpy as np
import pytest
from helpers import shared_data  # noqa: E402

from probes import lattices
from probes._load import load_state
from probes.modes import lowest_modes
from probes.network import contact_network

DENSE = shared_data("dense_500.h5")


def _fcc_bloch_spectrum(n, kn, m, a):
    """All omega^2 of the periodic n x n x n fcc (cubic constant a) with central springs
    kn between nearest neighbours: D(q) = (kn/m) sum_12 (1 - cos q.r) n n^T, q = 2 pi k/(n a).
    k over {0..2n-1}^3 covers the Brillouin zone exactly twice (the cube of side 4 pi/a holds
    2 cells of the bcc reciprocal lattice), so every value appears twice."""
    nb = (
        np.array(
            [[s1, s2, 0] for s1 in (1, -1) for s2 in (1, -1)]
            + [[s1, 0, s2] for s1 in (1, -1) for s2 in (1, -1)]
            + [[0, s1, s2] for s1 in (1, -1) for s2 in (1, -1)],
            float,
        )
        * a
        / 2
    )
    nn = nb / np.linalg.norm(nb, axis=1)[:, None]
    k = np.stack(np.meshgrid(*[np.arange(2 * n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    q = 2 * np.pi * k / (n * a)
    c = 1 - np.cos(q @ nb.T)  # (nq, 12)
    Dq = kn / m * np.einsum("qc,ca,cb->qab", c, nn, nn)
    lam = np.sort(np.linalg.eigvalsh(Dq).ravel())
    assert np.allclose(lam[0::2], lam[1::2], rtol=1e-9, atol=1e-6 * lam.max())
    return lam[0::2]


def _fcc(n):
    st = lattices.fcc(n, overlap=3e-7, tangential="none")
    net = contact_network(st)
    kn = net.kn.mean()
    assert np.allclose(net.kn, kn)
    a = np.sqrt(2.0) * (2 * 0.5e-3 - 3e-7)
    return net, _fcc_bloch_spectrum(n, kn, st.mass[0], a)


def test_fcc_full_spectrum_dense():
    net, ref = _fcc(2)  # 32 grains, 96 DOFs, 3 translations deflated
    r = lowest_modes(net, count=10**6)
    lam = np.array(r["eigenvalues"])
    assert r["method"] == "dense-eigh" and len(lam) == 93
    np.testing.assert_allclose(lam, ref[3:], rtol=1e-9, atol=1e-9 * ref.max())
    assert r["density_of_states"]["complete"]
    assert r["stability"]["verdict"] == "stable"
    # lattice modes (plane or standing waves, mixed within degenerate sets) are extended:
    # participation ratio far above that of one grain (1/32)
    assert min(r["participation_ratios"]) > 0.15


def test_fcc_lowest_modes_lobpcg():
    net, ref = _fcc(3)  # 108 grains, 324 DOFs
    r = lowest_modes(net, count=12, dense_max=0, factor_max=0)
    assert r["method"] == "lobpcg-amg"
    assert r["max_relative_residual"] < 1e-5
    np.testing.assert_allclose(r["eigenvalues"], ref[3:15], rtol=1e-5)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fcc_lowest_modes_shift_invert(seed):
    """Shift-invert Lanczos on the exact (grounded) factorisation: the degenerate lattice
    spectrum (multiplicities up to 6 among the lowest) to round-off, for any start vector."""
    net, ref = _fcc(3)  # 108 grains, 324 DOFs, 3 translations deflated
    r = lowest_modes(net, count=12, dense_max=0, factor_max=10**6, seed=seed, tol=1e-9)
    assert r["method"] == "shift-invert" and r["solver"]["grounded_dofs"] == 3
    assert r["max_relative_residual"] <= 1e-9
    np.testing.assert_allclose(r["eigenvalues"], ref[3:15], rtol=1e-10)


def test_shift_invert_backends_agree():
    """The modes with PARDISO and with the SciPy fallback factorisation agree to 1e-10."""
    pytest.importorskip("pypardiso")
    from probes import solvers

    if solvers.factor_backend() != "pardiso":  # PROBES_FACTOR=scipy: no PARDISO side
        pytest.skip("PARDISO not used (PROBES_FACTOR=scipy or no MKL library)")
    net, ref = _fcc(3)
    a = lowest_modes(net, count=10, dense_max=0, factor_max=10**6)
    assert a["solver"]["factorization"] == "pardiso"
    solvers._PARDISO[:] = [None]  # as if pypardiso were absent
    try:
        b = lowest_modes(net, count=10, dense_max=0, factor_max=10**6)
    finally:
        solvers._PARDISO.clear()
    assert b["solver"]["factorization"] == "scipy-splu"
    np.testing.assert_allclose(a["eigenvalues"], b["eigenvalues"], rtol=1e-10)
    np.testing.assert_allclose(a["eigenvalues"], ref[3:13], rtol=1e-10)


def test_unstable_geometric_modes_beyond_dense():
    """K(1) + K(2) indefinite (unstable sc chains): the factorisation is refused as not
    positive definite and the iterative path finds the negative eigenvalues of the dense
    solver."""
    net = contact_network(lattices.simple_cubic(3, overlap=2e-6, tangential="none"))
    d = lowest_modes(net, count=5, geometric=True)
    r = lowest_modes(net, count=5, geometric=True, dense_max=0, factor_max=10**6)
    assert d["method"] == "dense-eigh" and r["method"] != "shift-invert"
    assert r["stability"]["verdict"] == "unstable"
    np.testing.assert_allclose(r["eigenvalues"][0], d["eigenvalues"][0], rtol=1e-5)


def test_dense_lobpcg_matches_dense_and_geometric_softens():
    net = contact_network(load_state(DENSE), "none")
    d = lowest_modes(net, count=8)
    it = lowest_modes(net, count=8, dense_max=0, factor_max=0)
    assert d["method"] == "dense-eigh" and it["method"] == "lobpcg-amg"
    si = lowest_modes(net, count=8, dense_max=0, factor_max=10**6)
    assert si["method"] == "shift-invert"
    np.testing.assert_allclose(si["eigenvalues"], d["eigenvalues"], rtol=1e-10)
    np.testing.assert_allclose(si["participation_ratios"], d["participation_ratios"], rtol=1e-6)
    np.testing.assert_allclose(it["eigenvalues"], d["eigenvalues"], rtol=1e-6)
    np.testing.assert_allclose(it["participation_ratios"], d["participation_ratios"], rtol=1e-3)
    assert d["stability"]["verdict"] == "stable"
    # second-order work over the probes is bounded below by lambda_min and attains it
    s = d["stability"]
    assert s["second_order_work_min"] == pytest.approx(s["smallest_eigenvalue"], rel=1e-8)
    assert s["second_order_work_min_random"] > s["smallest_eigenvalue"]
    # frictionless K(2) is negative semi-definite: every eigenvalue decreases (Weyl)
    g = lowest_modes(net, count=8, geometric=True)
    assert np.all(np.array(g["eigenvalues"]) < np.array(d["eigenvalues"]))
    # ... by at most ||K(2)|| (Weyl), of relative order P/C ~ 1e-4 of the typical stiffness,
    # which is the order of the lowest eigenvalues themselves (the soft modes feel K(2))
    shift = np.array(d["eigenvalues"]) - np.array(g["eigenvalues"])
    assert shift.max() < 1e-3 * d["stability"]["diagonal_scale"]


def test_simple_cubic_marginal_then_unstable_with_k2():
    """Frictionless sc: K(1) has the sliding-line mechanisms (zero modes, marginal); the
    compressive forces make them unstable with K(2) (buckling of straight chains)."""
    net = contact_network(lattices.simple_cubic(3, overlap=2e-6, tangential="none"))
    r1 = lowest_modes(net, count=5)
    assert r1["stability"]["verdict"] == "marginal"
    r2 = lowest_modes(net, count=5, geometric=True)
    assert r2["stability"]["verdict"] == "unstable"
    assert r2["stability"]["smallest_eigenvalue"] < 0 and r2["negative_eigenvalues"] > 0


def test_modes_cli(tmp_path):
    rrd = tmp_path / "modes.rrd"
    out = subprocess.run(
        [sys.executable, "-m", "probes.modes", DENSE, "--json", "--count", "4", "--rrd", str(rrd)],
        capture_output=True,
        text=True,
        check=True,
    )
    d = json.loads(out.stdout)
    assert len(d["eigenvalues"]) == 4 and d["stability"]["verdict"] == "stable"
    assert d["tangential"] == "mindlin" and rrd.stat().st_size > 1000
    r = subprocess.run(
        [sys.executable, "-m", "probes.modes", DENSE, "--json", "--rrd", str(rrd)],
        capture_output=True,
        text=True,
    )  # exists: refused
    assert r.returncode == 2 and "exists" in r.stderr and r.stdout == ""
    r = subprocess.run(
        [sys.executable, "-m", "probes.modes", str(tmp_path / "no.h5")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "no.h5" in r.stderr and "Traceback" not in r.stderr


def _clusters(lam, rel=1e-6):
    """Index ranges of the groups of (numerically) equal eigenvalues of a sorted lam."""
    cut = np.flatnonzero(np.diff(lam) > rel * np.abs(lam[1:])) + 1
    return np.split(np.arange(len(lam)), cut)


def _subspace_gaps(Xa, Xb, lam):
    """sin of the largest principal angle between the spans of the columns of Xa and Xb
    for each group of equal eigenvalues (the projectors' distance ||P_a - P_b||_2), the
    last group left out (its copies may continue beyond the count)."""
    out = []
    for g in _clusters(np.asarray(lam))[:-1]:
        Qa = np.linalg.qr(Xa[:, g])[0]
        Qb = np.linalg.qr(Xb[:, g])[0]
        out.append(np.linalg.norm(Qb - Qa @ (Qa.T @ Qb), 2))
    return np.array(out)


def test_dense_500_default_is_shift_invert_equal_to_lobpcg():
    """dense_500 with Mindlin tangential stiffness (2952 free DOFs, above dense_max): the
    default is shift-invert on the exact factorisation (issue 23) and gives the eigenvalues
    of LOBPCG + AMG (the path before it) to 1e-10 relative, its eigenvectors within the
    accuracy LOBPCG claims (residual / relative gap), and its own residuals to 1e-10."""
    net = contact_network(load_state(DENSE))
    a = lowest_modes(net, count=20, return_vectors=True)
    b = lowest_modes(net, count=20, factor_max=0, return_vectors=True)
    assert a["method"] == "shift-invert" and b["method"] == "lobpcg-amg"
    assert a["solver"]["n_free"] > 2500 and a["max_relative_residual"] < 1e-10
    la, lb = np.array(a["eigenvalues"]), np.array(b["eigenvalues"])
    np.testing.assert_allclose(la, lb, rtol=1e-10)
    gap = np.min(np.diff(la) / la[1:])
    bound = 10 * b["max_relative_residual"] / gap
    assert np.all(_subspace_gaps(a["_vectors"], b["_vectors"], la) < bound)
    np.testing.assert_allclose(a["participation_ratios"], b["participation_ratios"], rtol=1e-3)
    assert a["stability"]["verdict"] == b["stability"]["verdict"] == "stable"


@pytest.mark.parametrize("seed", [0, 5])
def test_fcc_shift_invert_eigenspaces_equal_dense(seed):
    """The degenerate fcc spectrum (the 30 lowest: 12 equal, then a set of more than 18):
    shift-invert Lanczos, with the deflation pass that finds the copies a single
    start vector misses, spans the eigenspaces of the dense solver (projectors to 1e-8)."""
    net, ref = _fcc(3)
    d = lowest_modes(net, count=30, return_vectors=True)
    s = lowest_modes(net, count=30, dense_max=0, seed=seed, tol=1e-9, return_vectors=True)
    assert d["method"] == "dense-eigh" and s["solver"]["eigensolver"] == "arpack-lanczos"
    np.testing.assert_allclose(s["eigenvalues"], ref[3:33], rtol=1e-10)
    np.testing.assert_allclose(s["eigenvalues"], d["eigenvalues"], rtol=1e-10)
    gaps = _subspace_gaps(s["_vectors"], d["_vectors"], d["eigenvalues"])
    assert len(gaps) >= 1 and gaps.max() < 1e-8


@pytest.mark.slow
def test_dense_500_shift_invert_equals_dense_eigh():
    """The reference: LAPACK on the whole 2952 x 2952 dynamical matrix (slow: ~10-40 s)
    against shift-invert, eigenvalues to 1e-10 and eigenspaces to 1e-8."""
    net = contact_network(load_state(DENSE))
    a = lowest_modes(net, count=20, return_vectors=True)
    d = lowest_modes(net, count=20, dense_max=10**4, return_vectors=True)
    assert a["method"] == "shift-invert" and d["method"] == "dense-eigh"
    np.testing.assert_allclose(a["eigenvalues"], d["eigenvalues"], rtol=1e-10)
    assert _subspace_gaps(a["_vectors"], d["_vectors"], a["eigenvalues"]).max() < 1e-8


def test_modes_cli_refuses_existing_rrd_before_computing(tmp_path, monkeypatch, capsys):
    """An existing --rrd file is refused (one line, exit 2) before any eigenmode is
    computed, not after the whole computation."""
    from probes import modes

    rrd = tmp_path / "m.rrd"
    rrd.write_bytes(b"keep")

    def boom(*a, **k):
        raise AssertionError("lowest_modes called before the --rrd check")

    monkeypatch.setattr(modes, "lowest_modes", boom)
    assert modes.main([DENSE, "--json", "--rrd", str(rrd)]) == 2
    err = capsys.readouterr().err
    assert "exists" in err and str(rrd) in err and len(err.strip().splitlines()) == 1
    assert rrd.read_bytes() == b"keep"
