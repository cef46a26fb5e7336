"""The neighbour search (openmm_gran.engine.neighbors: the Numba cell list and the SciPy k-d tree)
against the O(N^2) search over all images, in cubic, elongated and flat cells (a single
layer of grains with L3 >> L1, L2), and the spatial order of the Numba backend."""

import subprocess
import sys

import numpy as np
import pytest

from openmm_gran.engine.neighbors import (
    _find_pairs_bruteforce,
    cell_bins,
    find_pairs,
    spatial_order,
)


def _random_grains(n, lengths, rmin, rmax, seed, flat=False):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 1, (n, 3)) * lengths
    if flat:
        x[:, 2] = 0.0
    # unwrapped positions: some grains several periods away
    x += rng.integers(-2, 3, (n, 3)) * lengths * (0 if flat else 1)
    return x, rng.uniform(rmin, rmax, n)


def _as_set(i, j, img):
    return {(a, b) + tuple(m) for a, b, m in zip(i.tolist(), j.tolist(), img.tolist())}


@pytest.mark.parametrize("method", ["cells", "kdtree"])
@pytest.mark.parametrize(
    "lengths, flat",
    [
        (np.array([1.0, 1.0, 1.0]), False),
        (np.array([0.5, 0.7, 2.3]), False),  # elongated, 4..20 bins per axis
        (np.array([0.25, 0.3, 0.26]), False),  # two bins along an axis (2 x cut-off < L)
        (np.array([1.2, 1.0, 1000.0]), True),  # flat: one layer, L3 >> L1, L2
    ],
)
def test_search_finds_the_pairs_of_the_all_images_search(lengths, flat, method):
    x, r = _random_grains(700, lengths, 0.02, 0.05, seed=3, flat=flat)
    skin = 0.01
    i, j, img, d = find_pairs(x, r, lengths, skin, method=method)
    bi, bj, bimg, bd = _find_pairs_bruteforce(x, r, lengths, skin)
    assert len(i) > 100
    assert _as_set(i, j, img) == _as_set(bi, bj, bimg)
    assert np.all(i < j)
    order = np.lexsort((j, i))
    np.testing.assert_array_equal(order, np.arange(len(i)))  # sorted by (i, j)
    rr = x[j] + img * lengths - x[i]
    np.testing.assert_allclose(d, np.linalg.norm(rr, axis=1), rtol=0, atol=1e-14 * lengths.max())
    assert np.all(d < r[i] + r[j] + skin)
    # both methods: the same pairs and distances to the last bit (the default time step
    # depends on them: a run must not depend on which search ran)
    other = find_pairs(x, r, lengths, skin, method="kdtree" if method == "cells" else "cells")
    for u, v in zip((i, j, img, d), other):
        np.testing.assert_array_equal(u, v)


def test_flat_cell_allocates_no_empty_bins_along_the_long_axis():
    """One layer of 20000 disks in a cell with L3 = 1e6 cut-offs: a single bin along z and
    at most 2N + 27 bins in all."""
    n = 20000
    lengths = np.array([1.0, 1.0, 1e4])
    x, r = _random_grains(n, lengths, 0.002, 0.004, seed=5, flat=True)
    cut = 2 * r.max() + 0.001
    nbin = cell_bins(x, lengths, cut)
    assert nbin[2] == 1 and np.prod(nbin) <= 2 * n + 27
    i, j, img, d = find_pairs(x, r, lengths, 0.001, method="cells")
    assert len(i) > 0 and np.all(img[:, 2] == 0)
    k = find_pairs(x, r, lengths, 0.001, method="kdtree")
    assert _as_set(i, j, img) == _as_set(*k[:3])


def test_bins_are_bounded_for_a_long_cell_of_a_few_grains():
    lengths = np.array([1.0, 1.0, 1e9])
    x = np.array([[0.1, 0.1, 0.0], [0.15, 0.1, 5e8], [0.13, 0.1, 1e9 - 0.01]])
    nbin = cell_bins(x, lengths, 0.06)
    assert np.prod(nbin) <= 2 * 3 + 27
    i, j, img, d = find_pairs(x, np.full(3, 0.02), lengths, 0.02, method="cells")
    assert _as_set(i, j, img) == {(0, 2, 0, 0, -1)}  # across the boundary along z
    np.testing.assert_allclose(d, [np.hypot(0.03, 0.01)], rtol=1e-6)  # ulp(1e9) ~ 1e-7


def test_spatial_order_is_a_permutation_that_keeps_neighbours_close():
    lengths = np.array([1.0, 1.0, 1.0])
    x, r = _random_grains(4000, lengths, 0.02, 0.03, seed=1)
    g = spatial_order(x, lengths, 0.07)
    np.testing.assert_array_equal(np.sort(g), np.arange(len(x)))
    inv = np.empty_like(g)
    inv[g] = np.arange(len(g))
    i, j, _, _ = find_pairs(x, r, lengths, 0.01, method="cells")
    assert np.mean(np.abs(inv[i] - inv[j])) < 0.25 * np.mean(np.abs(i - j))
    flat = spatial_order(np.c_[x[:, :2], np.zeros(len(x))], np.array([1.0, 1.0, 1e6]), 0.07)
    np.testing.assert_array_equal(np.sort(flat), np.arange(len(x)))


def test_neighbors_does_not_import_numba_unless_the_cell_list_runs():
    code = (
        "import sys, numpy as np; from openmm_gran.engine.neighbors import find_pairs; "
        "find_pairs(np.random.rand(50, 3), np.full(50, 0.05), np.ones(3), 0.01); "
        "print('numba' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
