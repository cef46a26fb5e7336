"""Candidate contact pairs in an orthorhombic periodic cell.

``find_pairs(x, radius, lengths, skin)`` returns every pair (i < j, image) whose surfaces are
closer than ``skin``: |x_j + image*L - x_i| < R_i + R_j + skin. ``image`` is the periodic image
of j relative to i for the positions *as given* (unwrapped positions are fine: the image is
computed from the raw coordinate difference). Pairs are sorted by (i, j).

The search is a cell list compiled with Numba (`openmm_gran.engine.cell_list`): cubic-ish bins of
side at least the cut-off 2 R_max + skin, each grain compared with the grains of the 27 bins around
its own (fewer when an axis has only one or two bins). The number of bins is bounded by
about 2 N whatever the shape of the cell: an axis along which all grains lie within one
cut-off (a single layer of grains in a flat cell, L3 >> L1, L2) gets a single bin, and the
longest axes are coarsened until the bound holds, so no array of L3/cut-off empty bins is
ever allocated. Cells smaller than two cut-offs along an axis (several images of one grain
within reach) go to an O(N^2) search over all images (tiny test systems). Without Numba
loaded, SciPy's periodic k-d tree gives the same pairs (``method``).
"""

from __future__ import annotations

import sys

import numpy as np

#: below this many grains the cell list runs on one thread (else on numba's current count)
PARALLEL_MIN_GRAINS = 20000


def find_pairs(
    x: np.ndarray,
    radius: np.ndarray,
    lengths: np.ndarray,
    skin: float,
    method: str = "auto",
    periodic: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return (i, j, image, distance) of all pairs with surface gap < skin (m).

    periodic: (3,) bool, the periodic axes (None: all). Along a bounded axis no image is
    ever used (image 0), positions need not lie in [0, L), and L plays no part.

    i < j (int64), image (P, 3) int64, distance |x_j + image*L - x_i| (m), sorted by (i, j).
    method: "cells" (the Numba cell list), "kdtree" (SciPy's periodic k-d tree, the same
    pairs), or "auto": the cell list when Numba is already loaded (the engine's processes),
    else the k-d tree, so that callers that never run the engine (probes, state validation)
    do not pay Numba's import.
    """
    if method not in ("auto", "cells", "kdtree"):
        raise ValueError(f"method must be auto, cells or kdtree, got {method!r}")
    if periodic is not None and not np.all(periodic) and len(x) >= 2:
        return _bounded_pairs(x, radius, lengths, skin, method, periodic)
    x = np.ascontiguousarray(x, dtype=np.float64)
    radius = np.ascontiguousarray(radius, dtype=np.float64)
    lengths = np.asarray(lengths, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3 or len(radius) != len(x):
        raise ValueError(f"positions must be (N, 3) with N radii, got {x.shape} and {radius.shape}")
    if len(x) < 2:
        e = np.zeros(0, np.int64)
        return e, e, np.zeros((0, 3), np.int64), np.zeros(0)
    cutoff = 2.0 * float(np.max(radius)) + float(skin)
    if np.any(cutoff * 2 > lengths):
        return _find_pairs_bruteforce(x, radius, lengths, skin)
    wrapped = x - np.floor(x / lengths) * lengths
    wrapped = np.where(wrapped >= lengths, wrapped - lengths, wrapped)
    if method == "kdtree" or (method == "auto" and "numba" not in sys.modules):
        return _kdtree_pairs(x, wrapped, radius, lengths, float(skin), cutoff)
    import numba as nb

    from openmm_gran.engine.cell_list import _cell_pairs

    nbin = cell_bins(wrapped, lengths, cutoff)
    threads = nb.get_num_threads()
    if len(x) < PARALLEL_MIN_GRAINS and threads > 1:
        # small systems: one thread (waking a pool costs more than the search)
        nb.set_num_threads(1)
    try:
        # candidates with a margin of 1e-12 on the reach; the final test below is the k-d
        # tree path's, in the same arithmetic, so both give the same pairs and the same
        # distances to the last bit (default_dt depends on them)
        i, j, img, _ = _cell_pairs(x, wrapped, radius, lengths, float(skin) + 1e-12 * cutoff, nbin)
    finally:
        nb.set_num_threads(threads)
    return _measured(x, radius, lengths, float(skin), i, j, img)


def _bounded_pairs(x, radius, lengths, skin, method, periodic):
    """find_pairs with bounded axes: along each, the positions are moved into a search
    length of twice their extent plus two cut-offs, in which the nearest image is always
    the grain itself (image 0); distances are then measured on the positions as given."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    radius = np.ascontiguousarray(radius, dtype=np.float64)
    L = np.array(lengths, dtype=np.float64)
    xs = x.copy()
    cutoff = 2.0 * float(np.max(radius)) + float(skin)
    for a in np.nonzero(~np.asarray(periodic, bool).reshape(3))[0]:
        lo = float(np.min(x[:, a]))
        xs[:, a] = x[:, a] - lo + cutoff
        L[a] = 2.0 * (float(np.ptp(x[:, a])) + 2.0 * cutoff)
    i, j, img, _ = find_pairs(xs, radius, L, skin, method)
    return _measured(x, radius, L, float(skin), i, j, img)


def _measured(x, radius, lengths, skin, i, j, image):
    """(i, j, image, distance) of the candidates closer than the reach, distances as
    |x_j + image L - x_i| in one fixed arithmetic (NumPy); order kept."""
    d = x[j] - x[i]
    r = d + image * lengths
    dist = np.sqrt(np.einsum("ij,ij->i", r, r))
    keep = dist < radius[i] + radius[j] + skin
    return i[keep], j[keep], image[keep], dist[keep]


def _kdtree_pairs(x, wrapped, radius, lengths, skin, cutoff):
    """The same pairs with SciPy's periodic k-d tree."""
    from scipy.spatial import cKDTree

    tree = cKDTree(wrapped, boxsize=lengths)
    pairs = tree.query_pairs(cutoff, output_type="ndarray")
    if len(pairs) == 0:
        e = np.zeros(0, np.int64)
        return e, e, np.zeros((0, 3), np.int64), np.zeros(0)
    i = np.minimum(pairs[:, 0], pairs[:, 1]).astype(np.int64)
    j = np.maximum(pairs[:, 0], pairs[:, 1]).astype(np.int64)
    image = -np.rint((x[j] - x[i]) / lengths).astype(np.int64)
    order = np.lexsort((j, i))
    return _measured(x, radius, lengths, skin, i[order], j[order], image[order])


def cell_bins(wrapped: np.ndarray, lengths: np.ndarray, cutoff: float) -> np.ndarray:
    """Bins per axis of the cell list: floor(L/cut-off) (``lengths`` L and ``cutoff`` in m,
    ``wrapped`` the positions in the cell), 1 along an axis where all grains lie within one cut-off,
    the longest axes halved until there are at most 2 N + 27."""
    n = len(wrapped)
    nbin = np.maximum(1, np.floor(lengths / cutoff)).astype(np.int64)
    for a in range(3):
        if np.ptp(wrapped[:, a]) < cutoff:
            nbin[a] = 1
    while np.prod(nbin.astype(float)) > 2 * n + 27:
        a = int(np.argmax(nbin))
        nbin[a] = max(1, nbin[a] // 2)
    return nbin


def _find_pairs_bruteforce(x, radius, lengths, skin):
    """Small cells (cutoff > L/2): all images within reach, O(N^2). Used by tiny tests."""
    n = len(x)
    out_i, out_j, out_img, out_d = [], [], [], []
    cutoff = 2.0 * float(np.max(radius)) + float(skin)
    reach = np.ceil(cutoff / lengths).astype(int)
    shifts = np.array(
        [
            (a, b, c)
            for a in range(-reach[0], reach[0] + 1)
            for b in range(-reach[1], reach[1] + 1)
            for c in range(-reach[2], reach[2] + 1)
        ]
    )
    iu, ju = np.triu_indices(n, k=1)
    d0 = x[ju] - x[iu]
    base = -np.rint(d0 / lengths).astype(np.int64)
    for s in shifts:
        img = base + s
        r = d0 + img * lengths
        dist = np.sqrt(np.einsum("ij,ij->i", r, r))
        keep = dist < radius[iu] + radius[ju] + skin
        out_i.append(iu[keep])
        out_j.append(ju[keep])
        out_img.append(img[keep])
        out_d.append(dist[keep])
    i = np.concatenate(out_i).astype(np.int64)
    j = np.concatenate(out_j).astype(np.int64)
    img = np.concatenate(out_img).reshape(-1, 3)
    d = np.concatenate(out_d)
    order = np.lexsort((img[:, 2], img[:, 1], img[:, 0], j, i))
    return i[order], j[order], img[order], d[order]


def spatial_order(x: np.ndarray, lengths: np.ndarray, cell: float) -> np.ndarray:
    """A permutation of the grains that keeps neighbours close in memory: the Morton
    (Z-order) key of the cubic cells of side about ``cell`` (m) holding the (wrapped)
    positions, ties kept in the given order. Cheap for any cell shape (only keys: no
    array over the cells, so a flat cell with L3 >> L1, L2 costs nothing more)."""
    x = np.asarray(x, dtype=np.float64)
    lengths = np.asarray(lengths, dtype=np.float64)
    if len(x) == 0:
        return np.zeros(0, np.int64)
    n = np.clip(np.floor(lengths / cell), 1, 2**21 - 1).astype(np.int64)
    ci = np.floor((x / lengths - np.floor(x / lengths)) * n).astype(np.int64)
    ci = np.clip(ci, 0, n - 1)
    key = np.zeros(len(x), np.int64)
    for b in range(21):
        for a in range(3):
            key |= ((ci[:, a] >> b) & 1) << (3 * b + a)
    return np.argsort(key, kind="stable")
