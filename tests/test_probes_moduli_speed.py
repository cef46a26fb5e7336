"""The faster moduli path at large N (issue 23): the free DOFs numbered grain by grain
(probes.solvers.grain_major_columns), the multigrid's first level formed on b x b blocks
(probes.solvers.padded_bsr, _first_level) and the restriction stored as its own matrix,
against independent routes: the blocks of the default numbering permuted, pyamg's own
first level, the preconditioner of the old path, and a direct solve."""

import numpy as np
import pytest
import scipy.sparse as sp
from helpers import shared_data

from probes import lattices, solvers
from probes._load import load_state
from probes.moduli import compute_moduli, structural_blocks
from probes.network import contact_network, pin
from probes.solvers import (
    AmgPreconditioner,
    grain_major_columns,
    grain_of_free_dofs,
    network_near_null,
    padded_bsr,
)

DENSE = shared_data("dense_500.h5")


def _random_block_system(seed, n_blocks=60):
    """A random SPD matrix over blocks of 6 DOFs (some of 3 or 5, as a translation-pinned
    grain or a two-coordinated one), numbered block by block: G^T diag(k) G + a small
    shift, G's rows coupling the DOFs of two random blocks. Returns (A, block of each DOF,
    aggregate of each DOF (4 blocks each, shuffled), B (n, 6))."""
    rng = np.random.default_rng(seed)
    size = rng.choice([6, 6, 6, 6, 5, 3], n_blocks)
    block = np.repeat(np.arange(n_blocks), size)
    first = np.r_[0, np.cumsum(size)[:-1]]
    n = len(block)
    rows = []
    for _ in range(8 * n_blocks):
        a, b = rng.choice(n_blocks, 2, replace=False)
        g = np.zeros(n)
        g[first[a] : first[a] + size[a]] = rng.normal(size=size[a])
        g[first[b] : first[b] + size[b]] = rng.normal(size=size[b])
        rows.append(g)
    G = np.array(rows)
    A = G.T @ (rng.uniform(0.5, 2.0, len(G))[:, None] * G) + 1e-3 * np.eye(n)
    agg_block = rng.permutation(n_blocks) // 4
    return sp.csr_matrix(A), block, agg_block[block], rng.normal(size=(n, 6))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_padded_bsr_is_the_matrix_with_unit_padding(seed):
    A, block, _, _ = _random_block_system(seed)
    pos, first, b = solvers._block_positions(block)
    assert b == 6 and np.all(np.diff(pos) > 0)
    Ab = padded_bsr(A, pos, b)
    assert Ab.blocksize == (6, 6) and Ab.shape[0] == 6 * len(first)
    D = Ab.toarray()
    np.testing.assert_array_equal(D[np.ix_(pos, pos)], A.toarray())
    pad = np.setdiff1d(np.arange(D.shape[0]), pos)
    assert len(pad) == 6 * len(first) - A.shape[0]
    np.testing.assert_array_equal(D[np.ix_(pad, pad)], np.eye(len(pad)))
    assert not D[np.ix_(pad, pos)].any() and not D[np.ix_(pos, pad)].any()
    # not numbered block by block: no padding
    assert solvers._block_positions(block[::-1]) is None


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_block_first_level_equals_pyamgs(seed):
    """_sa_hierarchy with blocks (the first level formed here on the padded BSR matrix)
    against pyamg's own first level on the CSR matrix: the same P and coarse matrices."""
    A, block, agg, B = _random_block_system(seed)
    ref, Ac_ref, nnz_ref = solvers._sa_hierarchy(A, B, agg, None, 10, 10)
    got, Ac, nnz = solvers._sa_hierarchy(A, B, agg, block, 10, 10)
    assert len(got) == len(ref) >= 2 and nnz[0] == nnz_ref[0] == A.nnz
    for (a, p), (a_ref, p_ref) in zip(got, ref):
        a, a_ref = sp.csr_matrix(a).toarray(), sp.csr_matrix(a_ref).toarray()
        p, p_ref = sp.csr_matrix(p).toarray(), sp.csr_matrix(p_ref).toarray()
        assert a.shape == a_ref.shape and p.shape == p_ref.shape
        assert np.abs(a - a_ref).max() <= 1e-12 * np.abs(a_ref).max()
        assert np.abs(p - p_ref).max() <= 1e-12 * np.abs(p_ref).max()
    Ac, Ac_ref = sp.csr_matrix(Ac).toarray(), sp.csr_matrix(Ac_ref).toarray()
    assert np.abs(Ac - Ac_ref).max() <= 1e-12 * np.abs(Ac_ref).max()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_block_preconditioner_equals_the_old_one(seed):
    """The V-cycle (double precision) with and without dof_block: the same operator."""
    A, block, agg, B = _random_block_system(seed)
    R = np.random.default_rng(seed + 10).normal(size=(A.shape[0], 6))
    kw = dict(max_coarse=10, dtype=np.float64)
    old = AmgPreconditioner(A, B, agg, **kw)
    new = AmgPreconditioner(A, B, agg, dof_block=block, **kw)
    assert new.info["amg_unknowns"] == old.info["amg_unknowns"]
    assert new.info["amg_operator_complexity"] == pytest.approx(
        old.info["amg_operator_complexity"], rel=1e-12
    )
    z_old, z_new = old(R), new(R)
    assert np.abs(z_new - z_old).max() <= 1e-9 * np.abs(z_old).max()


@pytest.mark.parametrize("which", ["dense_frictional", "fcc_frictionless", "dense_tiled"])
def test_grain_major_blocks_are_the_permuted_blocks(which):
    """structural_blocks in the grain-by-grain numbering: the default blocks permuted, and
    each grain's DOFs next to each other."""
    if which == "fcc_frictionless":
        net = contact_network(lattices.fcc(3, tangential="none"))
    else:
        st = load_state(DENSE)
        net = contact_network(lattices.tile(st, (2, 1, 1)) if which == "dense_tiled" else st)
    pinning = pin(net, strain=True)
    free = pinning.free_cols
    cols = grain_major_columns(pinning.basis, pinning.layout, free)
    assert np.array_equal(np.sort(cols), free)
    g = grain_of_free_dofs(pinning.basis[:, cols], pinning.layout)
    assert np.all(np.diff(g) >= 0)
    ref = structural_blocks(net, pinning)
    got = structural_blocks(net, pinning, cols=cols)
    perm = np.searchsorted(free, cols)  # row of the default numbering of each new row
    scale = abs(ref[0]).max()
    assert abs(got[0] - ref[0][perm][:, perm]).max() <= 1e-12 * scale
    np.testing.assert_allclose(got[1], ref[1][perm], rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(got[3], ref[3], rtol=0, atol=1e-12 * scale)


@pytest.mark.parametrize("tiles", [(1, 1, 1), (2, 1, 1), (1, 2, 1)])
def test_moduli_of_the_block_path_equal_a_direct_solve(tiles):
    """compute_moduli by AMG-PCG (grain-by-grain numbering, block first level) against the
    direct solve and against the old CG path (default numbering, pyamg's first level)."""
    st = load_state(DENSE)
    net = contact_network(lattices.tile(st, tiles) if tiles != (1, 1, 1) else st)
    lu = compute_moduli(net, direct_max=10**7)
    cg = compute_moduli(net, direct_max=0)
    assert lu["solver"]["method"] == "direct" and cg["solver"]["method"] == "amg-pcg"
    assert cg["solver"]["relative_residual"] <= 1e-7
    scale = np.abs(lu["C"]).max()
    np.testing.assert_allclose(cg["C"], lu["C"], rtol=0, atol=1e-8 * scale)
    for key in ("bulk_modulus", "shear_modulus"):
        assert cg[key] == pytest.approx(lu[key], rel=1e-9)
    # the old path: the same moduli to the accuracy of the CG (rtol 1e-8)
    pinning = pin(net, strain=True)
    Kuu, Kue, Keu, Kee = structural_blocks(net, pinning)
    nn, agg = network_near_null(net, pinning)
    X, info = solvers.solve_spd(
        Kuu, -Kue, direct_max=0, near_null=nn, dof_aggregate=agg, amg_dtype=np.float32
    )
    C_old = (Kee + Keu @ X) / net.volume
    np.testing.assert_allclose(cg["C"], C_old, rtol=0, atol=1e-8 * scale)
