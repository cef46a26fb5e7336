"""The cheaper moduli path (issue 13, "Probe cost"): the blocks of K(1) formed from the pinned
rigidity matrix equal those of the full P^T K(1) P, the single-precision multigrid cycle
leaves the solution and the true residual those of double precision, the direct solver's
symmetric mode, and the command's start-up imports."""

import subprocess
import sys

import numpy as np
import pytest
import scipy.sparse as sp
from helpers import shared_data  # noqa: E402

from probes import lattices
from probes._load import load_state
from probes.moduli import compute_moduli, split_blocks, structural_blocks
from probes.network import contact_network, pin
from probes.rigidity import rigidity_matrix
from probes.solvers import SolveError, network_near_null, solve_spd

DENSE = shared_data("dense_500.h5")


def _reference_blocks(net):
    """P^T (G^T Kc G) P written out here, then split into u / strain blocks."""
    pinning = pin(net, strain=True)
    G = rigidity_matrix(net, pinning.layout)
    sel = net.active
    if net.frictional:
        k = np.stack([net.kn[sel], net.kt[sel], net.kt[sel]], axis=1).ravel()
    else:
        k = net.kn[sel]
    K = G.T @ sp.diags(k) @ G
    P = pinning.basis
    return pinning, split_blocks(P.T @ K @ P, pinning.strain_cols)


@pytest.mark.parametrize("which", ["dense_frictional", "fcc_frictionless"])
def test_structural_blocks_equal_the_full_product(which):
    if which == "dense_frictional":
        net = contact_network(load_state(DENSE))
    else:
        net = contact_network(lattices.fcc(3, tangential="none"))
    assert net.frictional == (which == "dense_frictional")
    pinning, ref = _reference_blocks(net)
    got = structural_blocks(net, pinning)
    scale = abs(ref[0]).max()
    assert got[0].shape == ref[0].shape
    assert abs(got[0] - ref[0]).max() <= 1e-12 * scale
    for a, b in zip(got[1:], ref[1:]):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * scale)


def test_single_precision_cycle_gives_the_double_precision_solution():
    """Kuu of dense_500 (2949 unknowns) solved by AMG-PCG with the cycle in float32 and in
    float64, and by sparse LU: the same X, true residuals below the CG tolerance, computed
    here afresh from an untouched copy of the matrix."""
    net = contact_network(load_state(DENSE))
    pinning = pin(net, strain=True)
    Kuu, Kue, _, _ = structural_blocks(net, pinning)
    nn, agg = network_near_null(net, pinning)
    B = -Kue
    ref = Kuu.copy()
    X_lu, info_lu = solve_spd(Kuu, B, direct_max=10**6)
    assert info_lu["method"] == "direct"
    out = {}
    for dt in (np.float32, np.float64):
        A = Kuu.copy()
        X, info = solve_spd(
            A,
            B,
            direct_max=0,
            rtol=1e-10,
            near_null=nn,
            dof_aggregate=agg,
            overwrite_a=True,
            amg_dtype=dt,
        )
        assert info["method"] == "amg-pcg" and info["amg_precision"] == np.dtype(dt).name
        true = np.linalg.norm(ref @ X - B, axis=0) / np.linalg.norm(B, axis=0)
        assert true.max() < 1e-9
        assert info["relative_residual"] == pytest.approx(true.max(), rel=1e-3)
        out[dt] = (X, info["cg_iterations"])
    scale = np.abs(X_lu).max()
    for X, _ in out.values():
        assert np.abs(X - X_lu).max() < 1e-7 * scale
    # single precision in the cycle costs no extra iterations here
    assert max(out[np.float32][1]) <= max(out[np.float64][1]) + 1
    # without overwrite_a the caller's matrix is left as it was
    A = Kuu.copy()
    solve_spd(A, B, direct_max=0, near_null=nn, dof_aggregate=agg)
    assert abs(A - ref).max() == 0


def test_moduli_by_cg_equal_moduli_by_lu():
    net = contact_network(load_state(DENSE))
    lu = compute_moduli(net)
    cg = compute_moduli(net, direct_max=0)
    assert lu["solver"]["method"] == "direct" and cg["solver"]["method"] == "amg-pcg"
    np.testing.assert_allclose(cg["C"], lu["C"], rtol=0, atol=1e-8 * np.abs(lu["C"]).max())


def test_symmetric_mode_lu_refuses_a_singular_matrix_and_is_exact_otherwise():
    rng = np.random.default_rng(3)
    M = sp.random(300, 300, density=0.02, random_state=4)
    A = sp.csr_matrix(M @ M.T + sp.eye(300))
    B = rng.normal(size=(300, 2))
    X, info = solve_spd(A, B, direct_max=1000)
    np.testing.assert_allclose(A @ X, B, atol=1e-10 * np.abs(B).max())
    S = sp.csr_matrix(sp.diags(np.r_[np.ones(299), 0.0]) @ A @ sp.diags(np.r_[np.ones(299), 0.0]))
    with pytest.raises(SolveError):
        solve_spd(S, B, direct_max=1000)


def _imports(args):
    """Modules imported by ``python -X importtime -m probes.moduli ARGS``."""
    p = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "probes.moduli", *args],
        capture_output=True,
        text=True,
    )
    mods = {
        line.rsplit("|", 1)[-1].strip()
        for line in p.stderr.splitlines()
        if line.startswith("import time:")
    }
    return p, mods


def test_help_imports_neither_scipy_nor_h5py_nor_pyamg():
    p, mods = _imports(["--help"])
    assert p.returncode == 0 and "probes.moduli" in p.stdout
    for heavy in ("scipy.sparse", "h5py", "pyamg", "rerun", "dask", "matplotlib", "numba"):
        assert heavy not in mods, heavy


def test_small_run_imports_no_multigrid_rerun_dask_or_matplotlib():
    p, mods = _imports([DENSE, "--json"])
    assert p.returncode == 0, p.stderr[-2000:]
    assert "scipy.sparse" in mods and "h5py" in mods  # what the run needs
    for unused in ("pyamg", "rerun", "dask", "distributed", "matplotlib", "numba"):
        assert unused not in mods, unused
